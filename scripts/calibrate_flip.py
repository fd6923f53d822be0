"""BENCHMARKS.md section 4: choose refine's ``flip_margin`` on held-apart *train* shapes (never the test split).

    python scripts/calibrate_flip.py --model runs/cpu-p2p-res/model.safetensors \\
        --names benchy3d,casting,feline,skull --variants clean,med,gradient --out benchmarks/calibrate_flip.tsv

Runs the fast refinement once per cloud, then scores every margin from the
same votes: oriented RMSE against the CND-modified target, per cloud, and
how many clouds end up more than 1 degree worse than the initialiser.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

MARGINS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--names", default="benchy3d,casting,feline,skull")
    ap.add_argument("--variants", default="clean,med,gradient")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--cache", default="runs/cache")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/calibrate_flip.tsv")
    a = ap.parse_args(argv)

    from ocmg_o3d.eval import metrics
    from ocmg_o3d.net import training
    from ocmg_o3d.refine import DEFAULT_BATCH, _inference_net, _refine_cloud, _resolve_model

    net = _inference_net(_resolve_model(a.model))
    clouds = training.load_training_clouds("train", names=a.names.split(","), variants=a.variants.split(","),
                                           n_points=a.points, seed=a.seed, cache_dir=a.cache)
    rows = []
    for c in clouds:
        n, vote, _ = _refine_cloud(c.points, c.init, net, "fast", DEFAULT_BATCH, a.seed, 0.0, True, parts=True)
        sub = np.random.default_rng(0).choice(len(c.points), size=min(5000, len(c.points)), replace=False)
        r_init = metrics.rmse(metrics.angle_errors(c.init[sub], c.target[sub], oriented=True))
        r_u = metrics.rmse(metrics.angle_errors(n[sub], c.target[sub], oriented=False))
        per = [metrics.rmse(metrics.angle_errors((n * np.where(vote < -m, -1.0, 1.0)[:, None])[sub], c.target[sub],
                                                 oriented=True)) for m in MARGINS]
        rows.append((c.name, r_init, r_u, per))
        print(c.name, f"init {r_init:.2f}", f"unoriented {r_u:.2f}", " ".join(f"{m}:{p:.2f}" for m, p in zip(MARGINS, per)),
              flush=True)
    lines = ["cloud\tinit_o\tnet_u\t" + "\t".join(f"m{m}" for m in MARGINS)]
    lines += [f"{name}\t{ri:.3f}\t{ru:.3f}\t" + "\t".join(f"{p:.3f}" for p in per) for name, ri, ru, per in rows]
    mean = np.mean([r[3] for r in rows], axis=0)
    worse = [sum(r[3][i] > r[1] + 1.0 for r in rows) for i in range(len(MARGINS))]
    lines.append("mean\t" + f"{np.mean([r[1] for r in rows]):.3f}\t{np.mean([r[2] for r in rows]):.3f}\t"
                 + "\t".join(f"{m:.3f}" for m in mean))
    lines.append("worse_by_1deg\t\t\t" + "\t".join(str(w) for w in worse))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-2:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
