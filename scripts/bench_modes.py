"""BENCHMARKS.md section 5: seconds vs error of the inference modes, on 2 CPU cores in one process.

Runs Open3D PCA+MST baselines, the initialiser and ``ocmg`` in each mode on
the same protocol clouds, one after the other in this process (torch uses
all cores), and writes a table and a seconds-vs-oriented-RMSE plot. The
``ocmg`` rows run the whole default path (initialiser included, and the check
of the refined signs on noisy closed clouds), so their seconds are end to end;
an ``ocmg@X`` row reuses ``X``'s normals and is charged its time.

    python scripts/bench_modes.py --names fertility,mechpart,spot --variants med,gradient \\
        --estimators o3d-k96,o3d-k30,init,ocmg,ocmg-balanced --out benchmarks/modes
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="", help="comma-separated shape names (default: the first --limit)")
    ap.add_argument("--limit", type=int, default=3)
    ap.add_argument("--variants", default="med,gradient")
    ap.add_argument("--estimators", default="o3d-k96,o3d-k30,init,ocmg,ocmg-balanced")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None)
    ap.add_argument("--baseline", default="o3d-k96")
    ap.add_argument("--out", default="out/modes")
    a = ap.parse_args(argv)

    import torch

    from ocmg_o3d.eval import bench, protocol

    shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
    if not a.names:
        shapes = shapes[: a.limit]
    ests = a.estimators.split(",")
    variants = a.variants.split(",")
    rows, _ = bench.run_benchmark(shapes, ests, variants=variants, n_points=a.points, seed=a.seed, jobs=1,
                                  model=a.model)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=0))
    summary = []
    for e in ests:
        er = [r for r in rows if r["estimator"] == e]
        summary.append({"estimator": e, "sec_per_100k": float(np.mean([r["seconds"] * 1e5 / r["n_points"] for r in er])),
                        "rmse_u": float(np.mean([r["rmse_u"] for r in er])),
                        "rmse_o": float(np.mean([r["rmse_o"] for r in er]))})
    base = next(s for s in summary if s["estimator"] == a.baseline)
    lines = [f"Clouds: {', '.join(sorted({r['shape'] for r in rows}))} x {', '.join(variants)} "
             f"({a.points} points, seed {a.seed}); one process, torch threads {torch.get_num_threads()}.", "",
             f"| Method | sec / 100K | x {a.baseline} | RMSE unoriented | RMSE oriented |", "|---|---|---|---|---|"]
    for s in summary:
        lines.append(f"| {s['estimator']} | {s['sec_per_100k']:.1f} | {s['sec_per_100k'] / base['sec_per_100k']:.2f} | "
                     f"{s['rmse_u']:.2f} | {s['rmse_o']:.2f} |")
    (out / "modes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for s in summary:
        ax.scatter(s["sec_per_100k"], s["rmse_o"], s=40)
        ax.annotate(s["estimator"], (s["sec_per_100k"], s["rmse_o"]), textcoords="offset points", xytext=(5, 4),
                    fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("seconds per 100K points (2 cores, end to end)")
    ax.set_ylabel("oriented RMSE (degrees)")
    ax.set_title("speed vs error")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "modes.png", dpi=110)
    print(f"wrote {out / 'modes.md'}, {out / 'modes.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
