"""BENCHMARKS.md section 5: the default's seconds with the Poisson check's iteration threshold and without it.

    python scripts/poisson_iterations_cost.py --clouds cad_part:gradient --repeats 3 \\
        --out benchmarks/poisson_min_against/cost.md
    python scripts/poisson_iterations_cost.py --clouds cad_part:low --rules default,none --repeats 2 \\
        --out benchmarks/poisson_min_against/cost_cad_part_low.md

For each ``SHAPE:VARIANT`` of ``--shapes`` (100K points, protocol seed
``--seed``), in one process and interleaved ``--repeats`` times: Open3D
PCA+MST k=96, then :func:`ocmg_o3d.refine.refine_normals_array` with its
defaults under each of ``--rules``: ``default`` (the check's ``min_against`` at
:data:`ocmg_o3d.poisson_check.MIN_AGAINST`), an integer (that ``min_against``;
1: any sample point against the first surface starts the iterations, the rule
before it) or ``none`` (no iterations: the votes against the first surface,
``max_iter=0``). Prints and writes each run's seconds, the ratios to Open3D in
the same repeat and on the sums, each rule's oriented RMSE on all points
against the exact normals, and how many points' signs differ from the first
rule's.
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
    ap.add_argument("--rules", default="default,1", help="comma-separated: default, an integer min_against, none")
    ap.add_argument("--out", default="out/poisson_iterations_cost.md")
    a = ap.parse_args(argv)

    import numpy as np
    import torch

    from ocmg_o3d import poisson_check
    from ocmg_o3d.eval import bench, metrics, protocol
    from ocmg_o3d.refine import refine_normals_array

    o3d = bench.get_estimator("o3d-k96").fn
    defaults = poisson_check.poisson_votes.__kwdefaults__
    shipped = dict(defaults)
    rules = {"o3d-k96": None}
    for r in a.rules.split(","):
        if r == "default":
            rules[f"default, min_against {shipped['min_against']}"] = {}
        elif r == "none":
            rules["no iterations (max_iter 0)"] = {"max_iter": 0}
        else:
            rules[f"min_against {int(r)}" + (" (before)" if int(r) == 1 else "")] = {"min_against": int(r)}
    lines = [f"{a.points} points, seed {a.seed}, one process, torch threads {torch.get_num_threads()}, "
             f"{a.repeats} interleaved repeats.", "",
             "| cloud | run | seconds per repeat | x o3d-k96 per repeat | x o3d-k96 on the sums | oriented RMSE | "
             "signs differing from the first rule's |",
             "|---|---|---|---|---|---|---|"]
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
                for key, change in rules.items():
                    t0 = time.perf_counter()
                    if change is None:
                        outs[key] = o3d(sample.points, a.seed)
                    else:
                        defaults.update(shipped, **change)
                        outs[key] = refine_normals_array(sample.points, seed=a.seed, return_confidence=False)
                    secs[key].append(time.perf_counter() - t0)
        finally:
            defaults.update(shipped)
        base = np.array(secs["o3d-k96"])
        first = outs[list(rules)[1]]
        for key, s in secs.items():
            s = np.array(s)
            rmse = metrics.rmse(metrics.angle_errors(outs[key], sample.normals, oriented=True))
            differ = "" if rules[key] is None else int(np.count_nonzero(np.einsum("ij,ij->i", outs[key], first) < 0))
            lines.append(f"| {item} | {key} | {', '.join(f'{x:.1f}' for x in s)} | "
                         f"{', '.join(f'{x:.2f}' for x in s / base)} | {s.sum() / base.sum():.3f} | {rmse:.4f} | "
                         f"{differ} |")
        runs = [k for k in rules if rules[k] is not None]
        same = all(np.array_equal(outs[k], first) for k in runs[1:])
        lines.append(f"| {item} | same normals with every rule | {same} | | | | |")
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
