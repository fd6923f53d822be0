"""BENCHMARKS.md section 4d: models scored by the training code's validation on held-apart train shapes.

    python scripts/validate_models.py --variants med,high --models shipped,runs/medhigh-ft/model.safetensors

The same clouds and queries as ``ocmg-o3d train``'s validation (seed 0, 500
queries per cloud, unoriented / oriented RMSE against the CND targets, the
network's own query normal and signs), so a model's number is comparable
with a training run's log.
"""
from __future__ import annotations

import argparse


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--val-names", default="benchy3d,casting,feline,skull",
                    help="held-apart train shapes (ocmg-o3d train's default)")
    ap.add_argument("--variants", default="med,high")
    ap.add_argument("--models", default="shipped", help="comma-separated: shipped, a shipped name or a weights file")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--queries", type=int, default=500)
    ap.add_argument("--cache", default=None, help="initial-normal cache folder (ocmg-o3d train --cache)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    import torch

    from ocmg_o3d.net import training
    from ocmg_o3d.refine import _resolve_model

    torch.set_num_threads(a.threads)
    val = training.load_training_clouds("train", names=a.val_names.split(","), variants=a.variants.split(","),
                                        n_points=a.points, seed=a.seed, cache_dir=a.cache, progress=False)
    settings = training.TrainSettings(seed=a.seed, val_queries=a.queries)
    print("| model | val unoriented (net) | val unoriented (init) | net / init | val oriented (net signs) |")
    print("|---|---|---|---|---|")
    for m in a.models.split(","):
        net = _resolve_model(None if m == "shipped" else m)
        r = training._validate(net, training._dilated(val, net.config), settings, "cpu")
        print(f"| {m} | {r['val_rmse_net_u']:.3f} | {r['val_rmse_init_u']:.3f} | "
              f"{r['val_rmse_net_u'] / r['val_rmse_init_u']:.4f} | {r['val_rmse_net_o']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
