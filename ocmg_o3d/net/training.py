"""Resumable training of OCMG-Net.

Every batch is a pure function of ``(seed, step)``: the clouds, query points,
global draws and augmentations of step ``s`` come from
``numpy.random.default_rng([seed, s])``. Together with the model, optimiser
and scheduler state in the checkpoint, this makes a resumed run continue
exactly as an uninterrupted run of the same seed would.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["TrainSettings", "INIT_SIGNS", "cached_initial_normals", "TARGETS", "recorded_settings", "random_signs", "default_val_names",
           "load_training_clouds", "load_scan_clouds", "train"]


@dataclass(frozen=True)
class TrainSettings:
    """Everything a training run depends on (stored in its checkpoints).

    Attributes
    ----------
    config : str
        A name in :data:`ocmg_o3d.net.network.CONFIGS` (``cpu``, ``cpu-p2p``, ``paper``).
    steps : int
        Total optimiser steps (the cosine schedule spans them).
    batch_size : int
        Patches per step (paper: 64).
    clouds_per_batch : int
        Distinct clouds a batch draws its queries from.
    lr, weight_decay : float
        AdamW settings (paper: lr 5e-4, cosine decay).
    seed : int
    checkpoint_minutes : float
        Wall-clock interval between checkpoints.
    val_every : int
        Steps between validations (0: only at the end).
    val_queries : int
        Query points per validation cloud.
    device : str
        ``"cpu"`` or ``"cuda"``.
    init_signs : {"mst", "random"}
        Signs of the clouds' initial normals (recorded here; applied by
        :func:`load_training_clouds`). ``random`` is the paper's ablation
        "without MST initialisation": PCA directions, seeded random signs.
    targets : {"cnd", "annotated"}
        Training targets: the CND-modified one (normal of the nearest clean
        point) or, for the ablation "without the CND-modified loss", each
        point's annotated normal (that of the clean point it was displaced from).
    init_from : str
        Fine-tune: a weights file (``.safetensors`` with its ``.sha256``) of
        the same config (up to its name and ``patch_span``) that a fresh run starts from; ``""`` starts from
        random weights. A resumed run continues from its checkpoint. A file
        that also carries scale selectors (the shipped model) gives its
        network's tensors only.
    init_selector : str
        Train on what the network sees at inference: each cloud's initial
        normals replaced by the scale selector of this weights file or
        shipped model name (:func:`ocmg_o3d.net.scales.select_scales`,
        applied by :func:`load_training_clouds`); ``""``: the initial normals
        as they are.
    """

    config: str = "cpu"
    steps: int = 20_000
    batch_size: int = 64
    clouds_per_batch: int = 4
    lr: float = 5e-4
    weight_decay: float = 1e-4
    seed: int = 0
    checkpoint_minutes: float = 5.0
    val_every: int = 1000
    val_queries: int = 500
    device: str = "cpu"
    init_signs: str = "mst"
    targets: str = "cnd"
    init_from: str = ""
    init_selector: str = ""


#: Values of the :class:`TrainSettings` ablation fields.
INIT_SIGNS = ("mst", "random")
TARGETS = ("cnd", "annotated")


def recorded_settings(stored: dict) -> dict:
    """Settings as recorded in a checkpoint or weights record, with keys added later filled by their defaults.

    Records older than the ablation switches lack ``init_signs`` and ``targets`` (and older than
    fine-tuning, ``init_from``; older than ``init_selector``, that); they were trained with
    :class:`TrainSettings`' defaults.
    """
    return {"init_signs": TrainSettings.init_signs, "targets": TrainSettings.targets,
            "init_from": TrainSettings.init_from, "init_selector": TrainSettings.init_selector, **stored}


def random_signs(normals: np.ndarray, name: str, seed: int) -> np.ndarray:
    """``normals`` with each row's sign drawn at random (seeded by ``seed`` and ``name``)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
    return normals * np.where(rng.random(len(normals)) < 0.5, -1.0, 1.0)[:, None]


def default_val_names(names: Sequence[str]) -> list:
    """The shapes ``ocmg-o3d train`` holds apart for validation by default: every 8th (by name), from the 4th."""
    return list(names)[3::8]


def _cache_key(*parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def load_training_clouds(source: str, *, variants: Sequence[str], n_points: int, seed: int,
                         names: Sequence[str] | None = None, cache_dir=None, progress: bool = True,
                         init_signs: str = "mst", targets: str = "cnd", init_sign_repair: bool = False,
                         init_selector: str = ""):
    """Protocol clouds with initial normals and CND-modified targets, as :class:`PreparedCloud`.

    Parameters
    ----------
    source : str
        A shape-set spec for :func:`ocmg_o3d.eval.protocol.list_shapes` (``train``,
        ``analytic``, a mesh folder) or ``pcpnet:FOLDER:LIST`` for a PCPNet
        folder and one of its list files.
    variants : sequence of str
        Protocol variants to generate (mesh sources).
    n_points, seed : int
    names : sequence of str, optional
        Only these shapes.
    cache_dir : path, optional
        Initial normals are cached there (they take seconds per cloud).
    init_signs, targets : str
        See :class:`TrainSettings` (the ablations).
    init_sign_repair : bool, default False
        ``sign_repair`` of :func:`ocmg_o3d.estimate_initial_normals`. The
        default is the initialiser the shipped model was trained with, which
        predates the sign repair.
    init_selector : str, default ""
        A weights file or shipped model name whose scale selector replaces
        each cloud's initial normals (:class:`TrainSettings`); cached in
        ``cache_dir`` too, keyed by the file's sha256.
    """
    if init_signs not in INIT_SIGNS:
        raise ValueError(f"init_signs must be one of {INIT_SIGNS}; got {init_signs!r}")
    if targets not in TARGETS:
        raise ValueError(f"targets must be one of {TARGETS}; got {targets!r}")
    from tqdm import tqdm

    from ..eval import pcpnet, protocol
    from .patches import prepare_cloud

    if source.startswith("pcpnet:"):
        _, folder, lst = source.split(":", 2)
        samples = list(pcpnet.samples_from_folder(folder, pcpnet.read_list(Path(folder) / lst)))
        if names:
            samples = [s for s in samples if s.shape in set(names)]
        it = iter(samples)
        total = len(samples)
    else:
        shapes = protocol.list_shapes(source, names=names)
        it = (s for shp in shapes for s in protocol.make_variants(shp, variants, n_points=n_points, seed=seed))
        total = len(shapes) * len(variants)
    selector = _Selector(init_selector) if init_selector else None
    clouds = []
    for s in tqdm(it, total=total, desc="initial normals", disable=not progress):
        init = cached_initial_normals(s, seed=seed, cache_dir=cache_dir, sign_repair=init_sign_repair)
        name = f"{s.shape}/{s.variant}"
        if init_signs == "random":
            init = random_signs(init, name, seed)
        if targets == "annotated":
            c = prepare_cloud(s.points, init, target=s.normals, name=name)
        else:
            c = prepare_cloud(s.points, init, clean_points=s.clean_points, clean_normals=s.clean_normals, name=name)
        if selector is not None:  # on the recentred cloud, as refine_normals runs it
            c.init = selector.normals(s, c, seed=seed, cache_dir=cache_dir)
        clouds.append(c)
    return clouds


def cached_initial_normals(sample, *, seed: int, cache_dir=None, sign_repair: bool = False) -> np.ndarray:
    """:func:`ocmg_o3d.initializer.estimate_initial_normals` of a protocol sample, read from / written to
    ``cache_dir`` (``ocmg-o3d train --cache``) when given.

    Parameters
    ----------
    sample : protocol sample
        Its ``shape``, ``variant`` and ``points`` ``(N, 3)`` name the cache file.
    seed : int
    cache_dir : str or Path, optional
        No caching when None.
    sign_repair : bool, default False
        Passed to the initialiser; part of the cache key (keys written before the repair existed stay valid).

    Returns
    -------
    ndarray, shape (N, 3), float64
    """
    from ..initializer import estimate_initial_normals

    path = None
    if cache_dir is not None:
        parts = (sample.shape, sample.variant, len(sample.points), seed, float(sample.points[:8].sum())) + (
            ("sign_repair",) if sign_repair else ())
        path = Path(cache_dir) / f"{sample.shape}_{sample.variant}_{_cache_key(*parts)}.npy"
        if path.is_file():
            return np.load(path)
    init = estimate_initial_normals(sample.points, sign_repair=sign_repair, poisson_signs=False, seed=seed)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, init)
    return init


class _Selector:
    """The scale selector of a weights file or shipped model name, applied to training clouds (cached)."""

    def __init__(self, model: str):
        from ..refine import _resolve_model, weights_file
        from .checkpoint import sha256_of

        path = weights_file(model)
        self.net = _resolve_model(path)
        if self.net.scale_selector is None:
            raise ValueError(f"init_selector {model!r} has no scale selector (config scale_hidden 0)")
        self.digest = sha256_of(path)

    def normals(self, sample, cloud, *, seed: int, cache_dir=None) -> np.ndarray:
        """The selector's normals of ``cloud`` (a :class:`PreparedCloud` of protocol ``sample``)."""
        from .scales import MIN_POINTS, select_scales

        if len(cloud.points) < MIN_POINTS:  # inference keeps the initial normals there too
            return cloud.init
        path = None
        if cache_dir is not None:
            key = _cache_key("selected-centred", sample.shape, sample.variant, len(sample.points), seed,
                             float(sample.points[:8].sum()), float(cloud.init[:8].sum()), self.digest)
            path = Path(cache_dir) / f"{sample.shape}_{sample.variant}_{key}.npy"
            if path.is_file():
                return np.load(path)
        out = select_scales(cloud.points, cloud.init, self.net.scale_selector, seed=seed, tree=cloud.tree)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path, out)
        return out


def load_scan_clouds(source: str, *, views: int = 3, merged: int = 1, merged_views: int = 3,
                     max_points: int | None = 50_000, seed: int = 0, names: Sequence[str] | None = None,
                     cache_dir=None, progress: bool = True):
    """Virtual depth-camera scans of meshes, with initial normals and CND-modified targets.

    Per mesh: ``views`` single frames and ``merged`` merged scans of ``merged_views``
    frames each, from seeded camera positions (:mod:`ocmg_o3d.eval.scans`: 640 x 480,
    f = 525 px, Kinect noise, rays beyond 80 degrees of incidence dropped). The
    initial normals are the initialiser's with the sensor given (each point faces
    the camera that saw it), as a user with a scan gets them. The target of a
    point is the normal of its nearest noise-free hit (the same rays cast without
    noise), as for the protocol clouds.

    Parameters
    ----------
    source : str
        A shape-set spec of meshes for :func:`ocmg_o3d.eval.protocol.list_shapes`
        (``train``, a mesh folder); analytic shapes have no mesh and are refused.
    views, merged, merged_views : int
        Scans per mesh (see above). Defaults 3, 1, 3.
    max_points : int or None, default 50000
        Scans with more hits are subsampled to this many (seeded).
    seed : int, default 0
        Seeds the camera positions, rolls, noise and subsampling. The positions are
        drawn from a stream other than the scan benchmark's.
    names : sequence of str, optional
        Only these meshes.
    cache_dir : path, optional
        Initial normals are cached there.

    Returns
    -------
    list of PreparedCloud
        Named ``SHAPE/scan-view<i>`` and ``SHAPE/scan-merged<i>``.
    """
    if min(views, merged, merged_views) < 0 or views + merged == 0 or (merged and merged_views < 1):
        raise ValueError(f"need views >= 0, merged >= 0 (not both 0) and merged_views >= 1; got views={views}, "
                         f"merged={merged}, merged_views={merged_views}")
    from tqdm import tqdm

    from ..eval import protocol, scans
    from ..initializer import estimate_initial_normals
    from .patches import prepare_cloud

    shapes = protocol.list_shapes(source, names=names)
    clouds = []
    bar = tqdm(total=len(shapes) * (views + merged), desc="scan clouds", disable=not progress)
    for shape in shapes:
        if not hasattr(shape, "arrays"):
            raise ValueError(f"shape {shape.name!r} has no mesh to scan")
        v, f = shape.arrays()
        base = protocol.shape_seed(shape.name, seed) % (2 ** 31)
        rng = np.random.default_rng([base, 0x5CA7])  # not the benchmark's stream of positions
        pos = scans.view_positions(views + merged * merged_views, rng)
        jobs = [(f"scan-view{i}", pos[i:i + 1]) for i in range(views)]
        jobs += [(f"scan-merged{i}", pos[views + i * merged_views: views + (i + 1) * merged_views])
                 for i in range(merged)]
        for j, (kind, where) in enumerate(jobs):
            s_seed = (base + 7919 * (j + 1)) % (2 ** 31)
            noisy = scans.merged_scan(v, f, where, seed=s_seed, name=shape.name)
            clean = scans.merged_scan(v, f, where, seed=s_seed, noise=False, name=shape.name)
            pts, sens, cpts, cnrm = noisy.points, noisy.sensors, clean.points, clean.normals
            if max_points and len(pts) > max_points:
                idx = np.sort(np.random.default_rng(s_seed).choice(len(pts), max_points, replace=False))
                pts, sens = pts[idx], sens[idx]
            name = f"{shape.name}/{kind}"
            init = None
            path = None
            if cache_dir is not None:
                key = _cache_key("scan", name, max_points, seed, float(pts[:8].sum()))
                path = Path(cache_dir) / f"{shape.name}_{kind}_{key}.npy"
                if path.is_file():
                    init = np.load(path)
            if init is None:
                init = estimate_initial_normals(pts, viewpoint=sens, seed=seed)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    np.save(path, init)
            clouds.append(prepare_cloud(pts, init, clean_points=cpts, clean_normals=cnrm, name=name))
            bar.update()
    bar.close()
    return clouds


def _batch(clouds, settings: TrainSettings, cfg, step: int, *, augment: bool = True):
    from .hierarchy import HierarchicalFusion
    from .patches import build_batch

    n_kept = HierarchicalFusion.kept(cfg.n_patch, cfg.hier_ratios)
    rng = np.random.default_rng([settings.seed, step])
    per = settings.batch_size // settings.clouds_per_batch
    sizes = [per] * settings.clouds_per_batch
    sizes[-1] += settings.batch_size - per * settings.clouds_per_batch
    parts = []
    for size in sizes:
        c = clouds[int(rng.integers(len(clouds)))]
        q = rng.integers(len(c.points), size=size)
        parts.append(build_batch(c, q, cfg.n_patch, cfg.n_sample, rng=rng, augment=augment, with_target=True,
                                 n_point_targets=n_kept if cfg.patch_to_patch else 0,
                                 n_point_init=n_kept if cfg.patch_to_patch and cfg.init_residual else 0))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _dilated(clouds, cfg) -> list:
    """``clouds`` with the patch dilation of ``cfg.patch_span`` (see :func:`ocmg_o3d.net.patches.patch_dilation`)."""
    from .patches import patch_dilation, with_dilation

    if not cfg.patch_span:
        return list(clouds)
    return [with_dilation(c, patch_dilation(c.points, cfg.n_patch, cfg.patch_span)) for c in clouds]


def _fine_tune_start(path, cfg) -> dict:
    """The network tensors of weights file ``path`` for fine-tuning as ``cfg``: the stored config may differ
    from ``cfg`` only in the fields that leave the tensors' shapes intact (``name``, ``patch_span``, the
    hierarchy's neighbour counts ``hier_k``) and in its scale selectors, whose tensors are left out."""
    from dataclasses import replace

    from .checkpoint import load_weights
    from .network import SELECTOR_FIELDS, SELECTOR_PREFIXES

    net = load_weights(path)
    same = replace(net.config, name=cfg.name, patch_span=cfg.patch_span, hier_k=cfg.hier_k,
                   **{f: getattr(cfg, f) for f in SELECTOR_FIELDS})
    if same != cfg:
        raise ValueError(f"{Path(path).name} holds config {net.config.name!r}, which differs from {cfg.name!r} "
                         "in more than its name, patch_span, hier_k and scale selectors")
    return {k: v for k, v in net.state_dict().items() if not k.startswith(SELECTOR_PREFIXES)}


def _lr_lambda(total: int):
    return lambda s: 0.5 * (1.0 + math.cos(math.pi * min(s, total) / max(total, 1)))


#: queries per forward pass of the validation
_VAL_CHUNK = 50


def _validate(net, clouds, settings: TrainSettings, device, *, by_cloud: bool = False) -> dict:
    """Unoriented / oriented RMSE of the network and of the initial normals on fixed queries.

    ``clouds`` carry the patch dilation of ``net.config`` (:func:`_dilated`; :func:`train` applies it once).
    With ``by_cloud``, also ``"by_cloud"``: each cloud's name mapped to its angle errors (degrees) by key
    (``net_u``, ``net_o``, ``init_u``, ``init_o``), for RMSEs over any group of clouds."""
    import torch

    from ..eval.metrics import angle_errors, rmse
    from .patches import build_batch

    net.eval()
    ang = {"net_u": [], "net_o": [], "init_u": [], "init_o": []}
    with torch.inference_mode():
        for i, c in enumerate(clouds):
            rng = np.random.default_rng([settings.seed, 10 ** 9 + i])
            q = rng.choice(len(c.points), size=min(settings.val_queries, len(c.points)), replace=False)
            b = build_batch(c, q, net.config.n_patch, net.config.n_sample, rng=rng, with_target=True,
                            n_point_init=net.n_point_init())
            # built once (the same random draws for any chunk size), run in chunks: one forward of all the
            # queries grew superlinearly (two 1,500-point clouds, 500 queries each: 23.5 s, 10.5 s in chunks)
            chunks = []
            for lo in range(0, len(q), _VAL_CHUNK):
                x = {k: torch.from_numpy(v[lo:lo + _VAL_CHUNK]).to(device) for k, v in b.items()
                     if k in ("patch", "sample", "init", "point_init")}
                out = net(x["patch"], x["sample"], x["init"], x.get("point_init"))
                chunks.append(out["normal"].double().cpu().numpy())
            n = np.concatenate(chunks)
            t = b["target"].astype(np.float64)
            ini = b["init"].astype(np.float64)
            ang["net_u"].append(angle_errors(n, t, oriented=False))
            ang["net_o"].append(angle_errors(n, t, oriented=True))
            ang["init_u"].append(angle_errors(ini, t, oriented=False))
            ang["init_o"].append(angle_errors(ini, t, oriented=True))
    net.train()
    out = {f"val_rmse_{k}": rmse(np.concatenate(v)) for k, v in ang.items()}
    if by_cloud:
        out["by_cloud"] = {c.name: {k: v[i] for k, v in ang.items()} for i, c in enumerate(clouds)}
    return out


def train(clouds, out_dir, settings: TrainSettings, *, val_clouds=(), resume: bool = False,
          max_minutes: float | None = None, progress: bool = True, max_steps: int | None = None) -> dict:
    """Train (or resume training) and export ``out_dir/model.safetensors``.

    Parameters
    ----------
    clouds : list of PreparedCloud
        Training clouds (with targets).
    out_dir : path
        Receives ``checkpoint.pt``, ``log.jsonl`` and the exported weights.
    settings : TrainSettings
    val_clouds : list of PreparedCloud
        Held-apart clouds for validation.
    resume : bool
        Continue from ``out_dir/checkpoint.pt``; its settings must equal ``settings``.
    max_minutes : float, optional
        Stop (with a checkpoint) after this much wall time.
    max_steps : int, optional
        Stop (with a checkpoint) at this step even if ``settings.steps`` is larger
        (the schedule still spans ``settings.steps``).

    Returns
    -------
    dict
        ``step``, ``finished`` (bool), the last validation and ``weights`` path when finished.
    """
    import torch
    from tqdm import tqdm

    from .checkpoint import load_checkpoint, save_checkpoint, save_weights
    from .losses import total_loss
    from .network import CONFIGS, OCMGNet

    if settings.config not in CONFIGS:
        raise ValueError(f"unknown config {settings.config!r}; known: {sorted(CONFIGS)}")
    cfg = CONFIGS[settings.config]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    device = torch.device(settings.device)
    torch.manual_seed(settings.seed)
    net = OCMGNet(cfg).to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, _lr_lambda(settings.steps))
    step, val = 0, {}
    ck_path = out / "checkpoint.pt"
    resuming = resume and ck_path.is_file()
    if settings.init_from and not resuming:
        net.load_state_dict(_fine_tune_start(settings.init_from, cfg))
    if resuming:
        ck = load_checkpoint(ck_path, config=cfg)
        ck["settings"] = recorded_settings(ck["settings"])
        if ck["settings"] != asdict(settings):
            raise ValueError(f"{ck_path} was written with other settings: {ck['settings']} vs {asdict(settings)}")
        net.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        step, val = ck["step"], ck.get("val", {})

    def checkpoint():
        save_checkpoint(ck_path, model=net.state_dict(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                        step=step, config=cfg.to_dict(), settings=asdict(settings), val=val)

    clouds, val_clouds = _dilated(clouds, cfg), _dilated(val_clouds, cfg)
    stop_at = min(settings.steps, max_steps) if max_steps else settings.steps
    t_start = last_ck = time.monotonic()
    log = open(out / "log.jsonl", "a")
    net.train()
    bar = tqdm(total=settings.steps, initial=step, desc=f"train {cfg.name}", disable=not progress)
    while step < stop_at:
        b = _batch(clouds, settings, cfg, step)
        x = {k: torch.from_numpy(b[k]).to(device) for k in ("patch", "sample", "init", "target", "point_target",
                                                            "point_init") if k in b}
        res = net(x["patch"], x["sample"], x["init"], x.get("point_init"))
        loss, terms = total_loss(res, x["target"], x["patch"][:, : net.n_kept()], point_target=x.get("point_target"),
                                 sign_augment=cfg.sign_augment)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        bar.update()
        bar.set_postfix({k: f"{v:.3f}" for k, v in terms.items()})
        record = {"step": step, "loss": float(loss.detach()), **terms, "lr": sched.get_last_lr()[0]}
        if val_clouds and settings.val_every and step % settings.val_every == 0:
            val = _validate(net, val_clouds, settings, device)
            record.update(val)
            bar.write(f"step {step}: " + ", ".join(f"{k} {v:.2f}" for k, v in val.items()))
        if step % 50 == 0 or "val_rmse_net_u" in record:
            log.write(json.dumps(record) + "\n")
            log.flush()
        now = time.monotonic()
        if now - last_ck >= 60 * settings.checkpoint_minutes:
            checkpoint()
            last_ck = now
        if max_minutes is not None and now - t_start >= 60 * max_minutes:
            break
    bar.close()
    finished = step >= settings.steps
    validated_last = bool(settings.val_every) and step % settings.val_every == 0 and "val_rmse_net_u" in val
    if finished and val_clouds and not validated_last:  # the loop may have validated this very step
        val = _validate(net, val_clouds, settings, device)
    checkpoint()
    log.close()
    result = {"step": step, "finished": finished, **val}
    if finished:
        result["weights"] = str(out / "model.safetensors")
        extra = {"settings": asdict(settings), **val}
        if settings.init_from:
            from .checkpoint import sha256_of

            extra["init_from_sha256"] = sha256_of(settings.init_from)
        if settings.init_selector:
            from ..refine import weights_file
            from .checkpoint import sha256_of

            extra["init_selector_sha256"] = sha256_of(weights_file(settings.init_selector))
        save_weights(net.cpu(), out / "model.safetensors", extra=extra)
    return result
