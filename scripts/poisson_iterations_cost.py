"""BENCHMARKS.md section 5: the default's seconds with the Poisson check's iteration threshold and without it.

    python scripts/poisson_iterations_cost.py --clouds cad_part:gradient --repeats 3 \\
        --out benchmarks/poisson_min_against/cost.md

For each ``SHAPE:VARIANT`` of ``--shapes`` (100K points, protocol seed
``--seed``), in one process and interleaved ``--repeats`` times: Open3D
PCA+MST k=96, then :func:`ocmg_o3d.refine.refine_normals_array` with its
defaults, once with the check's ``min_against`` at
:data:`ocmg_o3d.poisson_check.MIN_AGAINST` (the default) and once at 1 (any
sample point against the first surface starts the iterations: the rule
before it). Prints and writes each run's seconds, the ratios to Open3D in the
same repeat and on the sums, and whether the two rules gave the same normals.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--clouds", default="cad_part:gradient", help="comma-separated SHAPE:VARIANT")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/poisson_iterations_cost.md")
    a = ap.parse_args(argv)

    import numpy as np
    import torch

    from ocmg_o3d import poisson_check
    from ocmg_o3d.eval import bench, protocol
    from ocmg_o3d.refine import refine_normals_array

    o3d = bench.get_estimator("o3d-k96").fn
    defaults = poisson_check.poisson_votes.__kwdefaults__
    shipped = defaults["min_against"]
    rules = {"o3d-k96": None, f"default, min_against {shipped}": shipped, "min_against 1 (before)": 1}
    lines = [f"{a.points} points, seed {a.seed}, one process, torch threads {torch.get_num_threads()}, "
             f"{a.repeats} interleaved repeats.", "",
             "| cloud | run | seconds per repeat | x o3d-k96 per repeat | x o3d-k96 on the sums |",
             "|---|---|---|---|---|"]
    warm = False
    for item in a.clouds.split(","):
        name, variant = item.split(":")
        (shape,) = protocol.list_shapes(a.shapes, names=[name])
        sample = next(iter(protocol.make_variants(shape, [variant], n_points=a.points, seed=a.seed)))
        if not warm:  # imports and the model's first load, outside the timings
            refine_normals_array(sample.points[:5000], seed=a.seed, return_confidence=False)
            warm = True
        secs, outs = {k: [] for k in rules}, {}
        try:
            for _ in range(a.repeats):
                for key, least in rules.items():
                    t0 = time.perf_counter()
                    if least is None:
                        o3d(sample.points, a.seed)
                    else:
                        defaults["min_against"] = least
                        outs[key] = refine_normals_array(sample.points, seed=a.seed, return_confidence=False)
                    secs[key].append(time.perf_counter() - t0)
        finally:
            defaults["min_against"] = shipped
        base = np.array(secs["o3d-k96"])
        for key, s in secs.items():
            s = np.array(s)
            lines.append(f"| {item} | {key} | {', '.join(f'{x:.1f}' for x in s)} | "
                         f"{', '.join(f'{x:.2f}' for x in s / base)} | {s.sum() / base.sum():.3f} |")
        a_, b_ = (outs[k] for k in list(rules)[1:])
        lines.append(f"| {item} | same normals with both rules | {bool(np.array_equal(a_, b_))} "
                     f"(largest difference {float(np.abs(a_ - b_).max()):.3g}) | | |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
