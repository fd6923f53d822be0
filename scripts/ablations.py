"""BENCHMARKS.md section 4c: ablations of the CPU model (the paper's Table, part (a) and (e)), each trained with the same budget.

    python scripts/ablations.py --steps 450 --out runs/ablations --cache runs/cache --threads 2 \\
        --eval-names abc_00994122,genus3,pcpnet_cube_analytic_sharp,smooth_feature --eval-points 100000 \\
        --table benchmarks/ablations.md

Trains, one after another and each resumable (rerun the same command after
an interruption), the shipped configuration and three ablations on the
*train* split with identical settings, seed and step budget:

- ``full``: the shipped recipe (``cpu-p2p-res``, MST-signed initial normals, CND-modified targets);
- ``no-mst``: without MST initialisation (PCA directions with seeded random signs, in training and evaluation);
- ``no-aug``: without the feature-space augmentation (one sign head, ``cpu-p2p-res-noaug``);
- ``no-cnd``: without the CND-modified loss (each point's own annotated normal as the target).

At the shipped budget the ``full`` row is the shipped model itself:
``--steps 3600 --reuse-full ocmg_o3d/weights/ocmg_cpu.safetensors`` takes it (and its recorded
validation numbers) instead of training it again, after checking that its recorded settings match
(training is deterministic: the first 50 steps of a fresh ``full`` run reproduced the shipped run's
logged losses exactly).

Then scores each on test-split clouds (never trained on) with the protocol's
metrics (:func:`ocmg_o3d.eval.metrics.score`), one patch per query (the paper's
protocol, not the shipped fast mode's propagation), in two ways: the
unoriented prediction signed like the initial normal (what the shipped
``flip_margin=1`` does) and the network's own orientation (its sign heads).
Writes a markdown table and a JSON of every number.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

ABLATIONS = {  # name: (config, init_signs, targets)
    "full": ("cpu-p2p-res", "mst", "cnd"),
    "no-mst": ("cpu-p2p-res", "random", "cnd"),
    "no-aug": ("cpu-p2p-res-noaug", "mst", "cnd"),
    "no-cnd": ("cpu-p2p-res", "mst", "annotated"),
}


def _train_all(a, names) -> dict:
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.net import training

    all_names = [s.name for s in protocol.list_shapes("train", names=a.names.split(",") if a.names else None)]
    val_names = training.default_val_names(all_names)
    train_names = [n for n in all_names if n not in set(val_names)]
    common = dict(variants=protocol.VARIANTS, n_points=a.points, seed=a.seed, cache_dir=a.cache)
    loaded = {}

    def clouds(init_signs, targets):
        key = ("mst" if init_signs == "random" else init_signs, targets)
        if key not in loaded:  # random signs are derived from the MST-signed clouds (same directions)
            loaded[key] = (training.load_training_clouds("train", names=train_names, targets=targets, **common),
                           training.load_training_clouds("train", names=val_names, targets=targets, **common))
        tr, va = loaded[key]
        if init_signs == "random":
            tr, va = ([replace(c, init=training.random_signs(c.init, c.name, a.seed)) for c in cs] for cs in (tr, va))
        return tr, va

    if not val_names:
        raise SystemExit(f"no validation shapes among {all_names} (every 8th from the 4th is held apart)")
    results = {}
    for name in names:
        config, init_signs, targets = ABLATIONS[name]
        st = training.TrainSettings(config=config, steps=a.steps, batch_size=64, lr=a.lr, seed=a.seed,
                                    checkpoint_minutes=5.0, val_every=0, init_signs=init_signs, targets=targets)
        if name == "full" and a.reuse_full:
            results[name] = reused_run(Path(a.reuse_full), st)
            print(name, results[name], flush=True)
            continue
        tr, va = clouds(init_signs, targets)
        t0 = time.monotonic()
        res = training.train(tr, Path(a.out) / name, st, val_clouds=va, resume=True)
        res["train_seconds_this_call"] = time.monotonic() - t0
        print(name, res, flush=True)
        results[name] = res
    return results


#: settings that do not change a run's trajectory (batches are seeded by step; validation draws its own)
TRAJECTORY_NEUTRAL = ("val_every", "checkpoint_minutes")


def reused_run(weights: Path, settings) -> dict:
    """The recorded result of finished weights ``weights`` (.safetensors with its .json), if trained like ``settings``.

    Lets the ``full`` row reuse the shipped model (the same recipe, seed and budget: its training is
    deterministic, batches being seeded by step) instead of training it again. Raises ``ValueError`` if the
    weights were trained otherwise (any setting but :data:`TRAJECTORY_NEUTRAL` differing) or lack the record.
    """
    from dataclasses import asdict

    from ocmg_o3d.net.training import recorded_settings

    meta_path = weights.with_suffix(".json")
    if not weights.is_file() or not meta_path.is_file():
        raise ValueError(f"--reuse-full needs {weights} and {meta_path}")
    meta = json.loads(meta_path.read_text())
    if "settings" not in meta:
        raise ValueError(f"{meta_path} records no training settings")
    stored = recorded_settings(meta["settings"])
    wanted = asdict(settings)
    diff = {k: (stored.get(k), v) for k, v in wanted.items() if k not in TRAJECTORY_NEUTRAL and stored.get(k) != v}
    if diff:
        raise ValueError(f"{weights} was trained with other settings (stored, wanted): {diff}")
    val = {k: v for k, v in meta.items() if k.startswith("val_rmse_")}
    return {"step": settings.steps, "finished": True, **val, "weights": str(weights), "reused": True}


def _query_normals(net, s, start, queries, seed):
    """The network's oriented normal and its unoriented normal signed like ``start``, per query (one patch each)."""
    import torch

    from ocmg_o3d.net.patches import build_batch, prepare_cloud

    cloud = prepare_cloud(s.points, start)
    rng = np.random.default_rng([seed, 1])
    net_o, kept = [], []
    with torch.inference_mode():
        for i in range(0, len(queries), 32):
            q = queries[i: i + 32]
            b = build_batch(cloud, q, net.config.n_patch, net.config.n_sample, rng=rng, n_point_init=net.n_point_init())
            out = net(torch.from_numpy(b["patch"]), torch.from_numpy(b["sample"]), torch.from_numpy(b["init"]),
                      torch.from_numpy(b["point_init"]) if "point_init" in b else None)
            n_o = np.einsum("bij,bj->bi", b["frame"], out["normal"].double().numpy())
            n_u = np.einsum("bij,bj->bi", b["frame"], out["normal_u"].double().numpy())
            net_o.append(n_o)
            kept.append(n_u * np.where((n_u * start[q]).sum(axis=1) < 0, -1.0, 1.0)[:, None])
    return np.concatenate(net_o), np.concatenate(kept)


def _evaluate(a, names) -> dict:
    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.net import training
    from ocmg_o3d.net.checkpoint import load_weights
    from ocmg_o3d.initializer import estimate_initial_normals
    from ocmg_o3d.refine import _inference_net

    def weights(n):
        return Path(a.reuse_full) if n == "full" and a.reuse_full else Path(a.out) / n / "model.safetensors"

    nets = {n: _inference_net(load_weights(weights(n))) for n in names}
    variants = a.eval_variants.split(",")
    rows = []
    shapes = protocol.list_shapes("test", names=a.eval_names.split(","))
    for s in tqdm(((s for shp in shapes for s in protocol.make_variants(shp, variants, n_points=a.eval_points,
                                                                          seed=a.seed))),
                  total=len(shapes) * len(variants), desc="evaluate"):
        s = replace(s, eval_idx=s.eval_idx[: a.eval_queries])
        init = estimate_initial_normals(s.points, seed=a.seed)
        rows.append({"model": "init", "shape": s.shape, "variant": s.variant, "signs": "init",
                     **metrics.score(init, s).as_dict()})
        for name, net in nets.items():
            start = (training.random_signs(init, f"{s.shape}/{s.variant}", a.seed)
                     if ABLATIONS[name][1] == "random" else init)
            n_net, n_kept = _query_normals(net, s, start, s.eval_idx, a.seed)
            for signs, nq in (("kept", n_kept), ("net", n_net)):
                full = start.copy()
                full[s.eval_idx] = nq
                rows.append({"model": name, "shape": s.shape, "variant": s.variant, "signs": signs,
                             **metrics.score(full, s).as_dict()})
    return {"rows": rows, "variants": variants}


def _table(train_res, ev, names, a) -> str:
    def mean(model, signs, key):
        v = [r[key] for r in ev["rows"] if r["model"] == model and r["signs"] == signs]
        return float(np.mean(v)) if v else float("nan")

    lines = [f"Same budget for every row: {a.steps} steps of 64 patches, lr {a.lr}, seed {a.seed}, cosine schedule, "
             f"train split at {a.points} points (validation: held-apart train shapes, 500 queries per cloud, RMSE "
             f"against the CND-modified target, the network's own sign per query). Test: {a.eval_names} x "
             f"{','.join(ev['variants'])} at {a.eval_points} points, one patch per query on the first {a.eval_queries} "
             "points of the protocol's evaluation subset, mean over clouds of the protocol metrics (degrees). "
             "'signs kept': the unoriented prediction signed like the initial normal (what the shipped flip_margin=1 "
             "does); 'net signs': the network's own orientation (sign heads).", "",
             "| model | val unoriented | val oriented (net signs) | test RMSE unoriented | test RMSE oriented, "
             "signs kept | test RMSE oriented, net signs | test CND oriented, signs kept | "
             "test CND oriented, net signs |", "|---|---|---|---|---|---|---|---|"]
    lines.append(f"| init (start) | {train_res[names[0]].get('val_rmse_init_u', float('nan')):.2f} | "
                 f"{train_res[names[0]].get('val_rmse_init_o', float('nan')):.2f} | {mean('init', 'init', 'rmse_u'):.2f} | "
                 f"{mean('init', 'init', 'rmse_o'):.2f} | - | {mean('init', 'init', 'cnd_o'):.2f} | - |")
    for n in names:
        r = train_res[n]
        lines.append(f"| {n} | {r.get('val_rmse_net_u', float('nan')):.2f} | {r.get('val_rmse_net_o', float('nan')):.2f} | "
                     f"{mean(n, 'kept', 'rmse_u'):.2f} | {mean(n, 'kept', 'rmse_o'):.2f} | {mean(n, 'net', 'rmse_o'):.2f} | "
                     f"{mean(n, 'kept', 'cnd_o'):.2f} | {mean(n, 'net', 'cnd_o'):.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=450)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--points", type=int, default=100_000, help="training cloud size")
    ap.add_argument("--names", default="", help="train-split shapes to use (default: all)")
    ap.add_argument("--out", default="runs/ablations")
    ap.add_argument("--cache", default=None, help="folder caching the training clouds' initial normals")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--reuse-full", default=None, metavar="WEIGHTS",
                    help="take the 'full' row from these weights (.safetensors with its .json record) instead of "
                         "training it again, if they were trained with the same settings, e.g. the shipped "
                         "ocmg_o3d/weights/ocmg_cpu.safetensors with --steps 3600")
    ap.add_argument("--only", default=",".join(ABLATIONS), help="comma-separated subset of " + ",".join(ABLATIONS))
    ap.add_argument("--eval-names", default="abc_00994122,genus3,pcpnet_cube_analytic_sharp,smooth_feature")
    ap.add_argument("--eval-variants", default=",".join(("clean", "low", "med", "high", "stripe", "gradient")))
    ap.add_argument("--eval-points", type=int, default=100_000)
    ap.add_argument("--eval-queries", type=int, default=2000, help="queries per test cloud (of its 5000)")
    ap.add_argument("--table", default="out/ablations.md")
    a = ap.parse_args(argv)
    names = a.only.split(",")
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        raise SystemExit(f"unknown ablations {unknown}; known: {', '.join(ABLATIONS)}")
    if a.threads is not None:
        import torch

        torch.set_num_threads(a.threads)
    train_res = _train_all(a, names)
    ev = _evaluate(a, names)
    table = _table(train_res, ev, names, a)
    out = Path(a.table)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    out.with_suffix(".json").write_text(json.dumps({"settings": vars(a), "train": train_res, **ev}, indent=1,
                                                   default=str))
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
