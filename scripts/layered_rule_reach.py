"""BENCHMARKS.md section 7: which clouds the second one-layer test of a "closed" component reaches.

    python scripts/layered_rule_reach.py --shapes test,train --scans --out benchmarks/occluded_share/reach_scans.json

With the origin passing as the sensor, a component called closed is one layer (it then faces the origin) when
its occluded share is under ``_OCCLUDED_MAX``, or under ``_LAYERED_OCCLUDED_MAX`` with every sign region
one-sided (``_LAYERED_ONE_SIDED``). For the virtual scans of ``--shapes`` (``--scans``; the scan benchmark's
seeds, at most ``--max-points``), the protocol clouds of ``--names`` (``--variants``, 100K points) and the real
frames of ``--real`` (at ``--sizes``), runs the initialiser without a viewpoint and records each closed
component's occluded share and, where the second test runs, its one-sidedness and verdict.
"""
from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test,train")
    ap.add_argument("--scans", action="store_true", help="the virtual scans of each mesh")
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--names", default="", help="protocol clouds of these shapes (comma-separated; '' for none)")
    ap.add_argument("--variants", default="clean,low,med,high,stripe,gradient")
    ap.add_argument("--real", default="", help="folder of real frames (.pcd); '' to skip")
    ap.add_argument("--sizes", default="100000:0,200000:1,all")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/layered_rule_reach.json")
    a = ap.parse_args(argv)

    import numpy as np

    import ocmg_o3d.initializer as ini
    from ocmg_o3d.cloud_io import read_cloud
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.scan_bench import make_scans

    warnings.simplefilter("ignore")
    share_fn, sensor_fn = ini._occluded_share, ini.origin_is_sensor
    seen: list[dict] = []

    def share_spy(points, origin, nn):
        v = share_fn(points, origin, nn)
        seen.append({"points": len(points), "share": v})
        return v

    def sensor_spy(points, *args, **kw):
        ok, stats = sensor_fn(points, *args, **kw)
        if seen and seen[-1]["points"] == len(points) and "one_sided" not in seen[-1]:
            seen[-1]["one_sided"] = stats["one_sided"]  # the second test, on this component
        return ok, stats

    clouds = []
    for split in a.shapes.split(",") if a.scans else []:
        for shape in protocol.list_shapes(split):
            for kind, s in make_scans(shape, seed=a.seed, max_points=a.max_points).items():
                clouds.append((f"{shape.name}/{kind}", s.points))
    for name in [x for x in a.names.split(",") if x]:
        (shape,) = [s for sp in ("train", "test") for s in protocol.list_shapes(sp) if s.name == name][:1]
        for s in protocol.make_variants(shape, a.variants.split(","), seed=a.seed):
            clouds.append((f"{name}/{s.variant}", s.points))
    if a.real:
        for f in sorted(Path(a.real).glob("*.pcd")):
            full = read_cloud(f, invalid="drop").point.positions.numpy().astype(np.float64)
            for spec in a.sizes.split(","):
                if spec == "all":
                    clouds.append((f"{f.name}/all", full))
                else:
                    size, draw = (int(x) for x in spec.split(":"))
                    idx = np.sort(np.random.default_rng(draw).choice(len(full), min(size, len(full)), replace=False))
                    clouds.append((f"{f.name}/{size}:{draw}", full[idx]))
    rows = []
    ini._occluded_share, ini.origin_is_sensor = share_spy, sensor_spy
    try:
        for name, pts in clouds:
            seen.clear()
            o = ini._initial_normals(pts, seed=a.seed, poisson_signs=True)
            if o.info.orientation == "guess":  # the origin did not pass: the shares were the one-view test's
                seen.clear()
            comps = [dict(c, opened=c["share"] < ini._OCCLUDED_MAX or c.get("one_sided", 0.0) >= ini._LAYERED_ONE_SIDED)
                     for c in seen]
            row = {"cloud": name, "points": len(pts), "orientation": o.info.orientation, "closed_components": comps,
                   "second_test_ran": sum("one_sided" in c for c in comps),
                   "second_test_opened": sum("one_sided" in c and c["opened"] for c in comps)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    finally:
        ini._occluded_share, ini.origin_is_sensor = share_fn, sensor_fn
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))
    ran = [r for r in rows if r["second_test_ran"]]
    print(f"{len(rows)} clouds; {sum(bool(r['closed_components']) for r in rows)} with a closed component the "
          f"origin test looked at; the second test ran on {len(ran)}, opened a component on "
          f"{sum(r['second_test_opened'] > 0 for r in rows)}: " + ", ".join(r["cloud"] for r in ran))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
