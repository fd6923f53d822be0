"""BENCHMARKS.md section 4e (and 4h, 4i, 4k): train the per-point scale selector and attach it to a model (train split)

    python scripts/train_scale_selector.py --model shipped --out ocmg_o3d/weights/ocmg_cpu.safetensors \\
        --seeds 0,1 --cache runs/cache --fits-cache runs/fits --queries 8000 --steps 32000 --batch-size 4096

For every train-split cloud (100K points, all six protocol variants, each
seed of ``--seeds``) except the held-apart validation shapes, the plane fits
of :func:`ocmg_o3d.net.scales.multiscale_fits` at ``--queries`` seeded random
points, with the annotated normals as targets; a
:class:`~ocmg_o3d.net.scales.ScaleSelector` is fitted on them
(:func:`~ocmg_o3d.net.scales.fit_selector`). The held-apart shapes (seed 0,
the protocol's 5000-point evaluation subset) give a table of the
initialiser's and the selector's unoriented RMSE per variant. The model of
``--model`` (its network weights unchanged) is written to ``--out`` with the
selector inside (config ``scale_hidden``, and ``scale_steps`` from
``--agg-steps``, ``scale_context`` from ``--context``), its ``.json`` and ``.sha256``. With ``--fits-cache`` each
cloud's fits are kept in that folder, so later runs with other sizes or
schedules skip computing them (the fits, not the training, take most of the
time). ``--context`` adds the fits' neighbour-agreement features, ``--loss``
picks the loss, ``--members`` trains an ensemble one member after the other,
and ``--ensemble-of`` averages members trained by earlier runs (the shipped
selector: three such files, section 4i). ``--scan-views`` / ``--scan-merged`` add
virtual depth-camera scans of the training meshes to the training fits
(:func:`ocmg_o3d.net.training.load_scan_clouds`, the initial normals facing
each point's sensor, 8000 random points per scan), and ``--val-scans`` adds
three frames and one merged scan of each held-apart mesh (every point) to the
validation table (section 4k). ``--as-scan-selector`` writes the selector
into the model's second slot (``scan_scale_selector``), used where a sensor is
known, and keeps ``--model``'s own.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np


def _rmse_u(n: np.ndarray, g: np.ndarray) -> float:
    from ocmg_o3d.eval.metrics import angle_errors, rmse

    return rmse(angle_errors(n, g, oriented=False))


def _cached_fits(fits_cache, stem: str, agg_steps: int, context: int, compute, small=()):
    """``compute()`` -> ``(n, f, init, g)`` at a cloud's queries; with ``fits_cache`` (a folder) read from /
    written to ``stem`` plus the fit options (``_a``, ``_c``, ``_s``) and ``.npz`` there."""
    from ocmg_o3d.net.scales import AGG_STEPS

    if fits_cache is None:
        return compute()
    key = Path(fits_cache) / (f"{stem}{'' if agg_steps == AGG_STEPS else f'_a{agg_steps}'}"
                              f"{f'_c{context}' if context else ''}"
                              f"{'_s' + '-'.join(map(str, small)) if small else ''}.npz")
    if key.is_file():
        z = np.load(key)
        return z["n"], z["f"], z["init"], z["g"]
    n, f, init, g = compute()
    key.parent.mkdir(parents=True, exist_ok=True)
    np.savez(key, n=n, f=f, init=init, g=g)
    return n, f, init, g


def _samples(names, variants, seeds, queries, cache, eval_subset, progress, fits_cache, agg_steps, context,
             small=()):
    """Per cloud: (shape, variant, fit normals, features, initial normals, targets) at its queries.

    With ``fits_cache`` (a folder), each cloud's arrays are read from / written to an ``.npz`` named after the
    shape, variant, seed and queries, so that selectors of other sizes and schedules train on the same fits
    without recomputing them."""
    from tqdm import tqdm

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import noise_statistic
    from ocmg_o3d.net.scales import multiscale_fits
    from ocmg_o3d.net.training import cached_initial_normals

    shapes = protocol.list_shapes("train", names=names)
    out = []
    with tqdm(total=len(shapes) * len(variants) * len(seeds), desc="plane fits", disable=not progress) as bar:
        for seed in seeds:
            for shape in shapes:
                for s in protocol.make_variants(shape, variants, n_points=100_000, seed=seed):
                    def compute(s=s, seed=seed):
                        p = s.points
                        # the cache of ocmg-o3d train --cache: initial normals without sign repair, as in training
                        init = cached_initial_normals(s, seed=seed, cache_dir=cache, sign_repair=False)
                        noise = noise_statistic(np.unique(p, axis=0), seed=seed)
                        q = (protocol.eval_subset(len(p)) if eval_subset else
                             np.random.default_rng([seed, 7]).choice(len(p), min(queries, len(p)), replace=False))
                        n, f = multiscale_fits(p, init, noise=noise, at=q, steps=agg_steps, context=context,
                                               small=small)
                        return n, f, init[q], s.normals[q]

                    stem = f"{s.shape}_{s.variant}_s{seed}_{'eval' if eval_subset else f'q{queries}'}"
                    fits = _cached_fits(fits_cache, stem, agg_steps, context, compute, small)
                    out.append((s.shape, s.variant, *fits))
                    bar.update()
    return out


def _scan_samples(names, views, merged, queries, cache, eval_all, progress, fits_cache, agg_steps, context,
                  seed=0, small=()):
    """:func:`_samples` for virtual depth-camera scans of the meshes ``names``
    (:func:`ocmg_o3d.net.training.load_scan_clouds`: ``views`` single frames and ``merged`` merged scans per mesh,
    the initial normals facing each point's sensor, the CND-modified targets). Variants ``scan-view`` and
    ``scan-merged``; ``eval_all``: every point of a scan is a query (validation), else ``queries`` random ones."""
    from ocmg_o3d.initializer import noise_statistic
    from ocmg_o3d.net.scales import multiscale_fits
    from ocmg_o3d.net.training import load_scan_clouds

    out = []
    clouds = load_scan_clouds("train", views=views, merged=merged, seed=seed, names=names, cache_dir=cache,
                              progress=progress)
    for c in clouds:
        shape, kind = c.name.split("/")

        def compute(c=c):
            p = c.points
            noise = noise_statistic(np.unique(p, axis=0), seed=seed)
            q = (np.arange(len(p)) if eval_all else
                 np.random.default_rng([seed, 7]).choice(len(p), min(queries, len(p)), replace=False))
            n, f = multiscale_fits(p, c.init, noise=noise, at=q, steps=agg_steps, context=context, tree=c.tree,
                                   small=small)
            return n, f, c.init[q], c.target[q]

        stem = f"{shape}_{kind}_s{seed}_{'all' if eval_all else f'q{queries}'}"
        fits = _cached_fits(fits_cache, stem, agg_steps, context, compute, small)
        out.append((shape, kind.rstrip("0123456789"), *fits))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="shipped", help="shipped, a shipped name or a weights file")
    ap.add_argument("--out", required=True, help="weights file to write (.safetensors)")
    ap.add_argument("--val-names", default="benchy3d,casting,feline,skull",
                    help="held-apart train shapes (ocmg-o3d train's default)")
    ap.add_argument("--variants", default="clean,low,med,high,stripe,gradient")
    ap.add_argument("--seeds", default="0,1", help="protocol seeds of the training clouds")
    ap.add_argument("--queries", type=int, default=2000, help="random points per training cloud")
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--steps", type=int, default=8000)
    ap.add_argument("--seed", type=int, default=0, help="selector initialisation and batches")
    ap.add_argument("--cache", default=None, help="initial-normal cache folder (ocmg-o3d train --cache)")
    ap.add_argument("--fits-cache", default=None,
                    help="folder of per-cloud plane fits (.npz), read when present and written otherwise "
                         "(keyed by shape, variant, seed, queries, --agg-steps and --context: empty it when the "
                         "fits' code changes)")
    ap.add_argument("--agg-steps", type=int, default=None,
                    help="wide fits per point (the config's scale_steps; default ocmg_o3d.net.scales.AGG_STEPS)")
    ap.add_argument("--context", type=int, default=0,
                    help="neighbours of the fits' agreement features (the config's scale_context; 0: none)")
    ap.add_argument("--small-ks", default="",
                    help="comma-separated sizes of plane fits of fewer points added after the wide ones (the "
                         "config's scale_small, or scan_scale_small with --as-scan-selector; BENCHMARKS.md 4u)")
    ap.add_argument("--loss", choices=("cosine", "angle"), default="cosine",
                    help="1 - |cos| or the squared unoriented angle (ocmg_o3d.net.scales.fit_selector)")
    ap.add_argument("--members", type=int, default=1,
                    help="selectors trained one after the other (seeds --seed, --seed + 1, ...) whose weights are "
                         "averaged (the config's scale_members)")
    ap.add_argument("--ensemble-of", default=None,
                    help="comma-separated model files of this script (one member each, the same fits and features): "
                         "average their selectors instead of training one")
    ap.add_argument("--scan-views", type=int, default=0,
                    help="virtual depth-camera frames per training mesh added to the training fits (and validated)")
    ap.add_argument("--scan-merged", type=int, default=0, help="merged three-frame scans per training mesh, the same")
    ap.add_argument("--val-scans", action="store_true",
                    help="also validate on three frames and one merged scan of each held-apart mesh")
    ap.add_argument("--as-scan-selector", action="store_true",
                    help="write the selector as the model's second one, for points whose sensor is known "
                         "(config scan_scale_members), keeping --model's own selector")
    ap.add_argument("--batch-size", type=int, default=2048)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    import json

    import torch
    from safetensors import safe_open

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.net.checkpoint import save_weights
    from ocmg_o3d.net.network import OCMGNet
    from ocmg_o3d.net.scales import AGG_STEPS, ensemble, fit_selector
    from ocmg_o3d.refine import _resolve_model, shipped_weights_path

    warnings.simplefilter("ignore")  # open shapes warn that their global sign is a guess; unoriented here
    torch.set_num_threads(a.threads)
    t0 = time.time()
    val_names = a.val_names.split(",")
    train_names = [s.name for s in protocol.list_shapes("train") if s.name not in set(val_names)]
    variants, seeds = a.variants.split(","), [int(s) for s in a.seeds.split(",")]
    progress = not a.no_progress
    if a.agg_steps is None:
        a.agg_steps = AGG_STEPS
    small = tuple(int(k) for k in a.small_ks.split(",") if k.strip())
    members = None
    if a.ensemble_of:  # the members' own fits and features, not the options
        files = a.ensemble_of.split(",")
        sel = ensemble([_resolve_model(f).scale_selector for f in files])
        a.hidden, a.context, a.agg_steps, small = sel.hidden, sel.context, sel.steps, sel.small
        train_queries, members = None, []
        for f in files:  # what each member's file records about its training
            with safe_open(f, "pt") as fh:
                members.append(json.loads((fh.metadata() or {}).get("extra", "{}")).get("scale_selector", {})
                               .get("command", f))
    else:
        train = _samples(train_names, variants, seeds, a.queries, a.cache, False, progress, a.fits_cache,
                         a.agg_steps, a.context, small)
        if a.scan_views or a.scan_merged:
            train += _scan_samples(train_names, a.scan_views, a.scan_merged, a.queries, a.cache, False, progress,
                                   a.fits_cache, a.agg_steps, a.context, small=small)
        cat = [np.concatenate([t[i] for t in train]) for i in (2, 3, 4, 5)]
        train = None
        train_queries = int(len(cat[0]))
        sel = ensemble([fit_selector(*cat, hidden=a.hidden, steps=a.steps, batch_size=a.batch_size, lr=a.lr,
                                     seed=a.seed + i, context=a.context, loss=a.loss, progress=progress,
                                     small=small)
                        for i in range(a.members)])
    val = _samples(val_names, variants, [0], a.queries, a.cache, True, progress, a.fits_cache, a.agg_steps, a.context,
                   small)
    if a.val_scans:  # the held-apart meshes' scans: validated whether or not the selector trained on scans
        val += _scan_samples(val_names, 3, 1, a.queries, a.cache, True, progress, a.fits_cache, a.agg_steps,
                             a.context, small=small)
    rows = {}
    with torch.inference_mode():
        for shape, variant, n, f, init, g in val:
            out = sel(*(torch.from_numpy(np.asarray(x, np.float32)) for x in (n, f, init))).double().numpy()
            rows.setdefault(variant, []).append((_rmse_u(init, g), _rmse_u(out, g)))
    table = ["| variant | init | selector | selector / init | per shape (" + ", ".join(val_names) + ") |",
             "|---|---|---|---|---|"]
    for v in [v for v in variants + ["scan-view", "scan-merged"] if v in rows]:
        r = np.array(rows[v])
        table.append(f"| {v} | {r[:, 0].mean():.3f} | {r[:, 1].mean():.3f} | {r[:, 1].mean() / r[:, 0].mean():.4f} | "
                     + ", ".join(f"{x:.3f}" for x in r[:, 1] / r[:, 0]) + " |")
    print("\n".join(table))
    net = _resolve_model(None if a.model == "shipped" else a.model)
    src = shipped_weights_path() if a.model == "shipped" else Path(a.model)
    if src.suffix == "":
        src = shipped_weights_path(a.model)
    with safe_open(str(src), "pt") as fh:  # keep what the source file records about its network
        kept = json.loads((fh.metadata() or {}).get("extra", "{}"))
    slot = "scan_scale_selector" if a.as_scan_selector else "scale_selector"
    if a.as_scan_selector:  # the model's own selector stays; this one joins it for points with a sensor
        c = net.config
        if net.scale_selector is None or (c.scale_hidden, c.scale_steps, c.scale_context) != (
                a.hidden, a.agg_steps, a.context) or small != tuple(c.scale_small)[: len(small)]:
            raise SystemExit(f"--as-scan-selector: the model's selector (hidden {c.scale_hidden}, steps "
                             f"{c.scale_steps}, context {c.scale_context}, small {list(c.scale_small)}) must have "
                             f"this one's sizes ({a.hidden}, {a.agg_steps}, {a.context}) and small fits starting "
                             f"with {list(small)}")
        new = OCMGNet(replace(c, scan_scale_members=sel.members, scan_scale_small=small))
    else:  # a scan selector the new fits do not start with cannot stay
        keep_scan = tuple(net.config.scan_scale_small) == small[: len(net.config.scan_scale_small)]
        if net.config.scan_scale_members and not keep_scan:
            raise SystemExit(f"the model's scan selector reads small fits {list(net.config.scan_scale_small)}, "
                             f"which {list(small)} do not start with")
        new = OCMGNet(replace(net.config, scale_hidden=a.hidden, scale_steps=a.agg_steps,
                              scale_context=a.context, scale_members=sel.members, scale_small=small))
    state = {k: v for k, v in net.state_dict().items() if not k.startswith(f"{slot}.")}
    state.update({f"{slot}.{k}": v for k, v in sel.state_dict().items()})
    new.load_state_dict(state, strict=True)
    record = {"command": "python scripts/train_scale_selector.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "train_shapes": train_names, "val_shapes": val_names, "variants": variants, "agg_steps": a.agg_steps,
              "context": a.context, "members": sel.members, "small": list(small)}
    if members is not None:  # each member's own training is in its command
        record["ensemble_of"] = members
    else:
        record.update({"seeds": seeds, "loss": a.loss, "queries_per_cloud": a.queries, "train_queries": train_queries,
                       "steps": a.steps, "batch_size": a.batch_size, "lr": a.lr, "seed": a.seed,
                       "scan_views": a.scan_views, "scan_merged": a.scan_merged})
    record.update({"minutes": round((time.time() - t0) / 60, 1), "validation": table})
    extra = {**{k: v for k, v in kept.items() if k != slot}, slot: record}
    digest = save_weights(new, a.out, extra=extra)
    print(f"wrote {a.out} (sha256 {digest[:12]}...) in {(time.time() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
