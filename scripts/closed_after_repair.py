"""BENCHMARKS.md section 4zd: which clouds the initialiser's second closed test (after the sign repair) reaches.

For every protocol cloud of ``--shapes`` (``--variants``, 100K points, seed 0) and, with ``--scans``, every
virtual scan of the same meshes (view, frame, merged; the scan benchmark's seeds, at most ``--max-points``), runs
``estimate_initial_normals`` (no viewpoint) with ``ocmg_o3d.initializer._encloses`` wrapped, and records per cloud
the orientation rule taken, how many components enclosed a volume after the MST, how many were tested again after
the repair and how many of those enclosed one then (the clouds the change of section 4zd acts on), the noise
statistic and the seconds. One JSON line per cloud on stdout, all rows in ``--out``.

    python scripts/closed_after_repair.py --shapes test,train --scans --part 0 --parts 2 --out out/car0.json
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="comma-separated protocol splits or shape sets")
    ap.add_argument("--names", default="", help="comma-separated shape names within them (default: all)")
    ap.add_argument("--variants", default="clean,low,stripe,gradient",
                    help="protocol variants (the repair runs on low-noise clouds only); '' for none")
    ap.add_argument("--scans", action="store_true", help="also the virtual scans of each mesh")
    ap.add_argument("--max-points", type=int, default=50_000, help="scan size cap (the scan benchmark's)")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--part", type=int, default=0, help="this process takes every --parts-th cloud job from --part")
    ap.add_argument("--parts", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)

    import ocmg_o3d.initializer as ini
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.scan_bench import make_scans

    warnings.simplefilter("ignore")  # open clouds warn that their sign is a guess: recorded below instead
    real = ini._encloses
    calls: list[bool] = []

    def spy(normals, area):
        res = real(normals, area)
        calls.append(bool(res))
        return res

    ini._encloses = spy
    variants = [v for v in a.variants.split(",") if v]
    jobs = []
    for split in a.shapes.split(","):
        for shape in protocol.list_shapes(split, names=[x for x in a.names.split(",") if x] or None):
            jobs += [(split, shape, v) for v in variants]
            if a.scans:
                jobs.append((split, shape, None))
    rows = []
    try:
        for split, shape, variant in jobs[a.part::a.parts]:
            if variant is None:
                clouds = {k: s.points for k, s in make_scans(shape, seed=a.seed, max_points=a.max_points).items()}
            else:
                s = next(iter(protocol.make_variants(shape, [variant], n_points=a.points, seed=a.seed)))
                clouds = {variant: s.points}
            for name, pts in clouds.items():
                calls.clear()
                t0 = time.perf_counter()
                _, info = ini.estimate_initial_normals(pts, seed=a.seed, return_info=True)
                first, again = calls[:info.n_components], calls[info.n_components:]
                row = dict(split=split, shape=shape.name, cloud=name, orientation=info.orientation,
                           n_components=info.n_components, open_points=info.open_points, mst_closed=sum(first),
                           retested=len(again), closed_after_repair=sum(again), poisson_points=info.poisson_points,
                           noise_statistic=float(info.noise_statistic), seconds=time.perf_counter() - t0)
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        ini._encloses = real
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))
    hit = [r for r in rows if r["closed_after_repair"]]
    print(f"{len(rows)} clouds, {sum(r['retested'] > 0 for r in rows)} tested again after the repair, "
          f"{len(hit)} closed by it: " + ", ".join(f"{r['shape']}/{r['cloud']}" for r in hit))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
