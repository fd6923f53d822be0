"""BENCHMARKS.md section 4d: models scored by the training code's validation on held-apart train shapes.

    python scripts/validate_models.py --variants med,high --models shipped,runs/medhigh-ft/model.safetensors

The same clouds and queries as ``ocmg-o3d train``'s validation (``--seed``, 0
by default, 500 queries per cloud, unoriented / oriented RMSE against the CND
targets, the network's own query normal and signs), so a model's number is
comparable with the log of a training run of the same seed, variants and
``--init-selector``. ``--groups clean+stripe+gradient,low+med+high`` adds a row
per group of variants (RMSE over those clouds' queries).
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
    ap.add_argument("--groups", default="",
                    help="comma-separated groups of variants joined by '+' (clean+stripe+gradient,low+med+high): "
                         "a row for each besides all clouds")
    ap.add_argument("--init-selector", default="",
                    help="a weights file whose scale selector replaces the initial normals (ocmg-o3d train's option)")
    a = ap.parse_args(argv)
    import numpy as np
    import torch

    from ocmg_o3d.eval.metrics import rmse
    from ocmg_o3d.net import training
    from ocmg_o3d.refine import _resolve_model

    torch.set_num_threads(a.threads)
    val = training.load_training_clouds("train", names=a.val_names.split(","), variants=a.variants.split(","),
                                        n_points=a.points, seed=a.seed, cache_dir=a.cache, progress=False,
                                        init_selector=a.init_selector)
    settings = training.TrainSettings(seed=a.seed, val_queries=a.queries)
    groups = [g.split("+") for g in a.groups.split(",")] if a.groups else []
    print("| model | clouds | val unoriented (net) | val unoriented (init) | net / init | val oriented (net signs) |")
    print("|---|---|---|---|---|---|")
    for m in a.models.split(","):
        net = _resolve_model(None if m == "shipped" else m)
        r = training._validate(net, training._dilated(val, net.config), settings, "cpu", by_cloud=True)
        rows = [("all", r["val_rmse_net_u"], r["val_rmse_init_u"], r["val_rmse_net_o"])]
        for g in groups:  # RMSE over the queries of the clouds whose variant is in the group
            ang = [v for name, v in r["by_cloud"].items() if name.split("/")[-1] in g]
            if ang:
                cat = {k: np.concatenate([v[k] for v in ang]) for k in ("net_u", "init_u", "net_o")}
                rows.append(("+".join(g), rmse(cat["net_u"]), rmse(cat["init_u"]), rmse(cat["net_o"])))
        for label, nu, iu, no in rows:
            print(f"| {m} | {label} | {nu:.3f} | {iu:.3f} | {nu / iu:.4f} | {no:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
