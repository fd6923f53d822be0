"""Inference: refine initial oriented normals with OCMG-Net."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._validation import as_normals, as_points, check_spans_plane

__all__ = ["refine_normals", "refine_normals_array", "NoModelError"]


class NoModelError(RuntimeError):
    """Raised when no trained model is available and none was given."""


def _resolve_model(model):
    from .checkpoint import load_weights
    from .network import OCMGNet

    if model is None:
        raise NoModelError(
            "refine_normals needs a trained model: pass model=<OCMGNet> or model=<path to .safetensors>. "
            "No trained weights ship with this version yet; use ocmg_o3d.initial_normals for the "
            "PCA+MST initialisation alone.")
    if isinstance(model, (str, Path)):
        return load_weights(model)
    if isinstance(model, OCMGNet):
        return model
    raise TypeError(f"model must be an OCMGNet or a path to a weights file; got {type(model).__name__}")


def refine_normals_array(points, *, init=None, model=None, batch_size: int = 256, seed: int = 0,
                         progress: bool = False):
    """Refine oriented normals of an ``(N, 3)`` array.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    init : array_like, shape (N, 3), optional
        Initial oriented normals from any method; default: the data-driven
        PCA + MST initialiser. NaN, Inf or zero rows raise ``ValueError``.
    model : OCMGNet or path
        Required (see :class:`NoModelError`).
    batch_size : int, default 256
        Query points per forward pass.
    seed : int, default 0
        Seeds the global subsample draws and the initialiser.
    progress : bool, default False
        Show a tqdm bar.

    Returns
    -------
    normals : ndarray, shape (N, 3), float64
        Refined unit normals, same order as ``points``.
    confidence : ndarray, shape (N,), float64
        Orientation confidence ``|sigmoid(phi+) - sigmoid(phi-)|`` in [0, 1]:
        how decisively the sign heads chose between keeping and flipping
        the initial sign.
    """
    import torch
    from tqdm import tqdm

    from .initializer import estimate_initial_normals
    from .patches import build_batch, prepare_cloud

    net = _resolve_model(model)
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer; got {batch_size!r}")
    pts = as_points(points, min_points=3)
    check_spans_plane(pts)
    if init is None:
        init = estimate_initial_normals(pts, seed=seed)
    init = as_normals(init, len(pts), name="init")
    cloud = prepare_cloud(pts, init)
    cfg = net.config
    rng = np.random.default_rng(seed)
    normals = np.empty_like(pts)
    conf = np.empty(len(pts))
    net.eval()
    starts = range(0, len(pts), int(batch_size))
    with torch.inference_mode():
        for s in tqdm(starts, desc="refine", disable=not progress, unit="batch"):
            q = np.arange(s, min(s + int(batch_size), len(pts)))
            b = build_batch(cloud, q, cfg.n_patch, cfg.n_sample, rng=rng)
            out = net(torch.from_numpy(b["patch"]), torch.from_numpy(b["sample"]), torch.from_numpy(b["init"]))
            n_frame = out["normal"].double().numpy()
            normals[q] = np.einsum("bij,bj->bi", b["frame"], n_frame)
            conf[q] = (torch.sigmoid(out["logit_pos"]) - torch.sigmoid(out["logit_neg"])).abs().double().numpy()
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, conf


def refine_normals(pcd, *, init=None, model=None, batch_size: int = 256, seed: int = 0,
                   return_confidence: bool = False, progress: bool = False):
    """Refined oriented normals for an Open3D cloud (OCMG-Net).

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud, open3d.t.geometry.PointCloud or ndarray (N, 3)
        Not modified.
    init : ndarray (N, 3) or "cloud", optional
        Initial normals: an array, ``"cloud"`` to use the normals stored on
        ``pcd``, or ``None`` for the built-in PCA + MST initialiser.
    model : OCMGNet or path
        Required until trained weights ship.
    batch_size, seed, progress
        See :func:`refine_normals_array`.
    return_confidence : bool, default False
        Also return the per-point orientation confidence ``(N,) float64``.

    Returns
    -------
    cloud : same type as ``pcd``
        New cloud, same points in the same order, refined normals.
    confidence : ndarray (N,)
        Only with ``return_confidence=True``.
    """
    from ._o3d import cloud_normals, cloud_points, with_normals

    pts = cloud_points(pcd, min_points=3)
    if isinstance(init, str):
        if init != "cloud":
            raise ValueError(f"init must be an array, 'cloud' or None; got {init!r}")
        init = cloud_normals(pcd)
        if init is None:
            raise ValueError("init='cloud' but pcd has no normals")
    normals, conf = refine_normals_array(pts, init=init, model=model, batch_size=batch_size, seed=seed,
                                         progress=progress)
    out = with_normals(pcd, normals)
    return (out, conf) if return_confidence else out
