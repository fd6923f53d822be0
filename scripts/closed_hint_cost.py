"""BENCHMARKS.md section 6: the cost of the closed-surface hint of tiled clouds, against the whole tiled run.

    python scripts/closed_hint_cost.py --shape gap_analytic --variant clean --points 1000000 \\
        --tile 500000 --out benchmarks/walls/tiles/hint_cost.json

A cloud larger than ``max_tile_points`` is refined in tiles; before the tiles
run, :func:`ocmg_o3d.initializer.closed_points` runs the initialiser (without
its sign passes) on a random sample of at most 200K points to say which points
lie on closed surfaces. This script times that call inside one
``refine_normals_array`` run (a wrapper around it, in the same process) and
reports its seconds beside the whole run's, with the oriented RMSE of the
result against the shape's exact normals.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="gap_analytic", help="a built-in analytic shape")
    ap.add_argument("--variant", default="clean")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--tile", type=int, default=500_000, help="max_tile_points")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the numbers here as JSON")
    a = ap.parse_args(argv)

    import numpy as np

    from ocmg_o3d import initializer, refine
    from ocmg_o3d.eval import metrics, protocol

    (s,) = protocol.make_variants(a.shape, (a.variant,), n_points=a.points, seed=a.seed)
    spent = []
    inner = initializer.closed_points

    def timed(*args, **kw):
        t = time.perf_counter()
        out = inner(*args, **kw)
        spent.append((time.perf_counter() - t, float(np.mean(out))))
        return out

    initializer.closed_points = timed
    try:
        t0 = time.perf_counter()
        normals = refine.refine_normals_array(s.points, max_tile_points=a.tile, seed=a.seed)[0]
        total = time.perf_counter() - t0
    finally:
        initializer.closed_points = inner
    if not spent:
        raise SystemExit(f"closed_points did not run: {a.points} points are not more than --tile {a.tile}")
    angles = metrics.angle_errors(normals, s.normals, oriented=True)
    row = {"shape": a.shape, "variant": a.variant, "points": a.points, "tile": a.tile, "seed": a.seed,
           "hint_seconds": spent[0][0], "closed_share": spent[0][1], "total_seconds": total,
           "hint_fraction": spent[0][0] / total, "rmse_o": metrics.rmse(angles),
           "reversed_pct": float(100.0 * np.mean(angles > 90.0))}
    print(json.dumps(row, indent=1))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(row, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
