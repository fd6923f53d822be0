"""BENCHMARKS.md section 4r: the cost of the signs across thin walls, in the initialiser, in one process.

    python scripts/time_walls.py --clouds twelve:clean,gap_analytic:clean --repeats 3 --out benchmarks/walls/time.md

For each cloud of the protocol (``NAME:VARIANT``, 100K points, seed 0) the
initialiser runs with and without the walls' pass (``wall_signs``), in turns,
``--repeats`` times each; the table gives the median seconds of each and their
ratio, the seconds of the pass itself (:func:`ocmg_o3d.walls.wall_signs`,
timed inside the run) and the oriented RMSE of both.
"""
from __future__ import annotations

import argparse
import time
import warnings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clouds", default="twelve:clean,gap_analytic:clean")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)

    import numpy as np

    from ocmg_o3d import initializer, walls
    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.eval.shapes import ANALYTIC_SHAPES, HARD_SHAPES

    passes = []
    real = walls.wall_signs

    def timed(*args, **kw):
        t = time.perf_counter()
        out = real(*args, **kw)
        passes.append(time.perf_counter() - t)
        return out

    walls.wall_signs = timed
    rows = ["| cloud | without (s) | with (s) | ratio | the pass itself (s) | oriented RMSE without / with |",
            "|---|---|---|---|---|---|"]
    warnings.simplefilter("ignore")
    try:
        for spec in a.clouds.split(","):
            name, variant = spec.split(":")
            shape = name if name in ANALYTIC_SHAPES + HARD_SHAPES else protocol.list_shapes("test", names=[name])[0]
            (s,) = protocol.make_variants(shape, (variant,), n_points=a.points, seed=a.seed)
            secs = {False: [], True: []}
            own, err = [], {}
            for _ in range(a.repeats):
                for on in (False, True):
                    passes.clear()
                    t = time.perf_counter()
                    o = initializer._initial_normals(s.points, seed=a.seed, poisson_signs=True, wall_signs=on)
                    secs[on].append(time.perf_counter() - t)
                    if on:
                        own.append(sum(passes))
                    err[on] = metrics.score(o.normals, s).rmse_o
            off, on = float(np.median(secs[False])), float(np.median(secs[True]))
            rows.append(f"| {spec} | {off:.2f} | {on:.2f} | {on / off:.3f} | {float(np.median(own)):.2f} | "
                        f"{err[False]:.2f} / {err[True]:.2f} |")
            print(rows[-1], flush=True)
    finally:
        walls.wall_signs = real
    with open(a.out, "w") as f:
        f.write(f"Initialiser with / without the walls' pass, {a.points} points, seed {a.seed}, median of "
                f"{a.repeats} runs each, in turns, one process.\n\n" + "\n".join(rows) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
