"""BENCHMARKS.md section 7: the occluded share that tells a "closed" component from one layer seen from the origin.

    python scripts/occluded_shares.py --scans ../shared/data/scans --out benchmarks/occluded_share/shares.json

Two sets of measurements of :func:`ocmg_o3d.initializer._occluded_share`
(the share of a component's points more than ``_LAYER_DEPTH`` of its diagonal
behind the nearest point of their image cell, seen from the origin; with the
origin as the sensor, a component called closed whose share is under
``_OCCLUDED_MAX`` is taken as one layer and faces the origin):

- each real frame of ``--scans`` (NaNs dropped) at ``--sizes`` points (seeded
  draws; ``all``: every point): the initialiser's orientation, the % of points
  facing the sensor at the origin, and the share of each component the
  initialiser called closed;
- closed analytic shapes (``--shapes``, ``--variants``, ``--points`` points,
  centred) seen from ``--distances`` diagonals in ``--views`` seeded directions:
  the share of the whole shape (what a closed object must keep above the
  threshold to keep pointing outward), its one-sidedness per sign region with
  the initialiser's normals (``origin_is_sensor``'s share, as the second
  one-layer test takes it), and whether each test would call it one layer.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", default="../shared/data/scans", help="folder of real frames (.pcd); '' to skip")
    ap.add_argument("--frames", default="five_people.pcd,frame_20121214T142255.814212.pcd,"
                    "frame_20121214T142256.068683.pcd,frame_20121214T142256.332395.pcd")
    ap.add_argument("--sizes", default="100000:0,200000:1,all", help="POINTS:DRAW or 'all', comma-separated")
    ap.add_argument("--shapes", default="sphere_analytic,torus_analytic,cube_analytic_sharp,cube_analytic_smooth")
    ap.add_argument("--variants", default="clean,low,high,stripe,gradient")
    ap.add_argument("--points", type=int, default=30_000)
    ap.add_argument("--distances", default="0.6,1,3,10,50", help="camera distances in shape diagonals")
    ap.add_argument("--views", type=int, default=3, help="seeded directions per distance")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/occluded_shares.json")
    a = ap.parse_args(argv)

    import numpy as np
    from scipy.spatial import cKDTree

    from ocmg_o3d import initializer
    from ocmg_o3d.cloud_io import read_cloud
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.viewpoint import origin_is_sensor

    result = {"threshold": initializer._OCCLUDED_MAX, "frames": [], "closed_shapes": []}
    seen = []
    share = initializer._occluded_share

    def recording(points, origin, nn):
        v = share(points, origin, nn)
        seen.append({"points": len(points), "share": v})
        return v

    if a.scans:
        initializer._occluded_share = recording
        try:
            for name in a.frames.split(","):
                full = read_cloud(Path(a.scans) / name, invalid="drop").point.positions.numpy().astype(np.float64)
                for spec in a.sizes.split(","):
                    if spec == "all":
                        p, draw = full, None
                    else:
                        size, draw = (int(x) for x in spec.split(":"))
                        p = full[np.sort(np.random.default_rng(draw).choice(len(full), size, replace=False))]
                    seen.clear()
                    o = initializer._initial_normals(p, seed=a.seed, poisson_signs=True)
                    facing = float(100 * ((o.normals * -p).sum(axis=1) > 0).mean())
                    row = {"frame": name, "points": len(p), "draw": draw, "orientation": o.info.orientation,
                           "facing_pct": facing, "closed_components": list(seen)}
                    result["frames"].append(row)
                    print(f"{name} {len(p)} (draw {draw}): {o.info.orientation}, {facing:.3f} % facing; closed "
                          f"components' shares {[round(s['share'], 4) for s in seen]}", flush=True)
        finally:
            initializer._occluded_share = share
    rng = np.random.default_rng(a.seed)
    for name in a.shapes.split(","):
        for variant in a.variants.split(","):
            (s,) = protocol.make_variants(name, (variant,), n_points=a.points, seed=a.seed)
            p = s.points - s.points.mean(axis=0)
            diag = float(np.linalg.norm(np.ptp(p, axis=0)))
            normals = initializer.estimate_initial_normals(p, seed=a.seed)
            dist, nbrs = cKDTree(p).query(p, k=initializer._REPAIR_K + 1)
            nn = float(np.median(dist[:, 1]))
            area = dist[:, initializer._GRAPH_K] ** 2  # the initialiser's area proxy
            regions = initializer._sign_regions(p, normals, np.zeros(len(p), dtype=np.int64), nbrs)
            shares = []
            for dist in (float(d) for d in a.distances.split(",")):
                for _ in range(a.views):
                    d = rng.normal(size=3)
                    place = d / np.linalg.norm(d) * dist * diag
                    v = share(p, place, nn)
                    one = origin_is_sensor(p, normals, area, regions, origin=place)[1]["one_sided"]
                    first = v < initializer._OCCLUDED_MAX
                    second = (not first and v < initializer._LAYERED_OCCLUDED_MAX
                              and one >= initializer._LAYERED_ONE_SIDED)
                    shares.append({"distance": dist, "share": v, "one_sided": one, "first_test_opens": first,
                                   "second_test_opens": second})
            result["closed_shapes"].append({"shape": name, "variant": variant, "regions": int(regions.max()) + 1,
                                            "shares": shares})
            v, one = [x["share"] for x in shares], [x["one_sided"] for x in shares]
            print(f"{name} {variant}: share {min(v):.3f}-{max(v):.3f}, one-sided {min(one):.3f}-{max(one):.3f}; "
                  f"one layer by the first test {sum(x['first_test_opens'] for x in shares)}, by the second "
                  f"{sum(x['second_test_opens'] for x in shares)} of {len(v)}", flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
