"""Inference: refine initial oriented normals with OCMG-Net."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._validation import (as_normals, as_points, as_view_rays, check_seed, check_spans_plane, is_integral, is_real,
                          sensor_positions)
from .viewpoint import face

__all__ = ["refine_normals", "refine_normals_array", "select_queries", "resolve_device", "MODES", "DEVICES",
           "SHIPPED_MODELS", "NoModelError"]


class NoModelError(RuntimeError):
    """Raised when no trained model is available and none was given."""


#: File name of the shipped weights inside the package's ``weights`` folder.
SHIPPED_WEIGHTS = "ocmg_cpu.safetensors"

#: Shipped models by name (``model="scans"``): file names in the package's ``weights`` folder.
#: ``default`` is the model used when ``model`` is not given; ``scans`` is it fine-tuned with
#: virtual depth-camera scans mixed into the training data (``ocmg_o3d/weights/README_scans.md``).
SHIPPED_MODELS = {"default": SHIPPED_WEIGHTS, "scans": "ocmg_scans.safetensors"}


def shipped_weights_path(name: str = "default") -> Path:
    """Path of shipped weights by name (:data:`SHIPPED_MODELS`; may be missing in a source checkout)."""
    if name not in SHIPPED_MODELS:
        raise ValueError(f"no shipped model named {name!r}; shipped: {', '.join(SHIPPED_MODELS)}")
    return Path(__file__).resolve().parent / "weights" / SHIPPED_MODELS[name]


def weights_file(model: str | Path) -> Path:
    """The weights file of a shipped model name (:data:`SHIPPED_MODELS`) or of a path."""
    return shipped_weights_path(str(model)) if str(model) in SHIPPED_MODELS else Path(model)


def _resolve_model(model):
    from .net.checkpoint import load_weights
    from .net.network import OCMGNet

    if model is None or (isinstance(model, str) and model in SHIPPED_MODELS):
        path = shipped_weights_path(model or "default")
        if not path.is_file():
            raise NoModelError(
                f"no shipped weights at {path}; pass model=<OCMGNet> or model=<path to .safetensors>, "
                "or use ocmg_o3d.initial_normals for the PCA+MST initialisation alone.")
        return load_weights(path)
    if isinstance(model, (str, Path)):
        if not Path(model).is_file():
            raise FileNotFoundError(f"model {str(model)!r}: weights file not found, and not a shipped model "
                                    f"({', '.join(sorted(SHIPPED_MODELS))})")
        return load_weights(model)
    if isinstance(model, OCMGNet):
        return model
    raise TypeError(f"model must be an OCMGNet or a path to a weights file; got {type(model).__name__}")


#: Inference modes of a patch-to-patch model: the neighbourhood size (in kept points, ``M``) that
#: query selection keeps free around each query; ``None``: every point is a query; ``"auto"`` (the default):
#: on a cloud (or tile) whose noise statistic is at most :data:`AUTO_MAX_NOISE`, ``balanced``'s spacing with
#: :data:`AUTO_HIER_K` neighbours in the hierarchy, ``fast`` as it is above it.
MODES = {"auto": "auto", "fast": 1.0, "balanced": 0.5, "accurate": None}

#: ``mode="auto"`` runs ``balanced``'s query patches, with :data:`AUTO_HIER_K`, up to this noise statistic
#: (:func:`ocmg_o3d.initializer.noise_statistic`). On the test split every clean, stripe and gradient cloud is at
#: 0.029 or less and every low-noise one at 0.091 or more: the extra predictions per point pay on the first
#: (unoriented 8 % lower than ``fast`` over the 69 clouds) and with 12 neighbours they cost 1.96x Open3D
#: PCA+MST k=96 on the sums of 6 such clouds (1.7-2.7x per cloud, ``fast`` 1.2-2.2x); on low-noise clouds the same
#: with 10 neighbours was 1.2 % worse than ``fast`` (BENCHMARKS.md section 5).
AUTO_MAX_NOISE = 0.06
#: the neighbour counts of the hierarchy's layers that ``mode="auto"`` runs on quiet clouds (the model's own
#: tensors: its edge MLPs are shared over the neighbours and max-pooled, so the count is free to change); one
#: forward batch 0.76-0.82x the time of the shipped model's 16, 16, 8 (min, median); on the test split's 69 quiet
#: clouds unoriented better than with 10, 10, 8 on 54 (BENCHMARKS.md section 5)
AUTO_HIER_K = (12, 12, 8)

#: Query patches per forward pass. Small batches keep the per-edge features in cache: on this
#: project's 2-core machine 32 ran a 50K cloud 2.1x faster than 256 (BENCHMARKS.md section 5).
DEFAULT_BATCH = 32

#: Arithmetic of the network at inference: ``float32``, or ``bfloat16`` (torch CPU autocast; fast on
#: CPUs with AMX / AVX512-BF16, slow elsewhere; about 0.05 degrees mean change of the normals).
PRECISIONS = ("float32", "bfloat16")


def _inference_net(net):
    """A private eval-mode copy of ``net``: BatchNorm folded into the layers before it, 1x1 convs as matmuls,
    edge MLPs' first layers factored per point."""
    import copy

    from .net._nn import convs_to_matmul, factor_edge_layers, fuse_batchnorm

    return factor_edge_layers(convs_to_matmul(fuse_batchnorm(copy.deepcopy(net).eval())))


def select_queries(points: np.ndarray, k: int, *, seed: int = 0, tree=None,
                   drop_redundant: bool = False, dilation: int = 1) -> np.ndarray:
    """Query points whose ``k``-nearest-neighbour sets cover the cloud.

    Rounds of a randomised maximal independent set: an uncovered point is
    chosen when its random priority is the highest among the uncovered points
    of its ``k`` nearest neighbours; its ``k`` neighbours become covered.
    Every point ends up either a query or among the ``k`` nearest points of
    one; neighbouring queries are about one ``k``-neighbourhood radius apart.

    Parameters
    ----------
    points : ndarray (N, 3) float64
    k : int
        Neighbourhood size (``>= 1``).
    seed : int, default 0
    tree : scipy.spatial.cKDTree, optional
        A tree over ``points`` (built when missing).
    drop_redundant : bool, default False
        Then visit the queries in a seeded random order and drop each one
        whose ``k`` nearest points (itself included) are all in the sets of
        other kept queries: the cover stays complete with fewer sets (on
        100K-point noisy clouds 12-17 % fewer, on clean ones about 5 %).
    dilation : int, default 1
        Cover with the sets of every ``dilation``-th of the ``dilation * k``
        nearest points instead (the points a dilated patch predicts; see
        :func:`ocmg_o3d.net.patches.patch_dilation`).

    Returns
    -------
    ndarray (Q,) int64, sorted.
    """
    from scipy.spatial import cKDTree

    n = len(points)
    k = int(min(max(k, 1), n))
    d = int(max(1, min(dilation, n // k)))
    tree = cKDTree(points) if tree is None else tree
    nb = np.asarray(tree.query(points, k=k * d, workers=-1)[1]).reshape(n, k * d)[:, ::d]
    prio = np.random.default_rng(seed).permutation(n).astype(np.int64)
    covered = np.zeros(n, bool)
    chosen = np.zeros(n, bool)
    while not covered.all():
        live = np.where(covered, -1, prio)
        cand = np.flatnonzero(~covered)
        best = live[nb[cand]].max(axis=1)
        pick = cand[live[cand] >= best]
        chosen[pick] = True
        covered[pick] = True
        covered[nb[pick].ravel()] = True
    queries = np.flatnonzero(chosen)
    return _drop_redundant(queries, nb, seed) if drop_redundant else queries


def _drop_redundant(queries: np.ndarray, nb: np.ndarray, seed: int) -> np.ndarray:
    """``queries`` less those whose neighbour sets ``nb[q]`` are covered by the others' (see :func:`select_queries`)."""
    count = np.bincount(nb[queries].ravel(), minlength=len(nb))
    keep = np.ones(len(queries), bool)
    for i in np.random.default_rng([seed, 2]).permutation(len(queries)):
        members = nb[queries[i]]
        if count[members].min() > 1:
            keep[i] = False
            count[members] -= 1
    return queries[keep]


#: Default of ``flip_margin`` (see :func:`refine_normals_array`).
FLIP_MARGIN = 1.0


def refine_normals_array(points, *, viewpoint=None, init=None, model=None, mode: str = "auto",
                         batch_size: int = DEFAULT_BATCH,
                         seed: int = 0, flip_margin: float = FLIP_MARGIN, max_tile_points: int | None = 500_000,
                         precision: str = "float32", device: str = "cpu", return_confidence: bool = True,
                         poisson_signs: bool = True, progress: bool = False):
    """Refine oriented normals of an ``(N, 3)`` array.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    viewpoint : None, "up", Direction, array_like (3,) or (N, 3), optional
        Where the sensor was (:mod:`ocmg_o3d.viewpoint`). With one, every
        output normal faces its sensor: the model refines the direction
        (with the default model, its scan selector alone: see ``model``),
        and a sign that would turn a normal away from the sensor that saw
        the point is not taken; the confidence then says how far from
        grazing the normal is (1 beyond 10 degrees). Without one, see
        :func:`ocmg_o3d.estimate_initial_normals`; points whose global sign
        is a guess get a confidence of at most 0.5.
    init : array_like, shape (N, 3), optional
        Initial oriented normals from any method; default: the data-driven
        PCA + MST initialiser. NaN, Inf or zero rows raise ``ValueError``.
    model : OCMGNet, str or path, optional
        Default: the shipped CPU model. A name in :data:`SHIPPED_MODELS`
        (``"scans"``: fine-tuned with virtual depth scans) or a weights file.
        Not modified (inference runs on an eval-mode copy with BatchNorm
        folded into the preceding layers). A model with a scale selector
        (config ``scale_hidden > 0``; the default model has one) first
        replaces each initial normal by its learned blend with plane fits
        of 16 points to a wide smooth neighbourhood, on the same side
        (:mod:`ocmg_o3d.net.scales`), then refines that; on clouds (or
        tiles) of fewer than ``ocmg_o3d.net.scales.MIN_POINTS`` (20,000)
        points it keeps the initial normals as they are (with a sensor at
        every point, of fewer than ``MIN_SCAN_POINTS``, 5,000). A cloud of fewer
        than :data:`MIN_PATCHES` patches' worth of points (384 for the default
        model) keeps the initial directions (the network still votes the signs
        and gives the confidence). The default model
        also has a second selector, trained with virtual depth scans in the
        mix (config ``scan_scale_members``); it decides instead at the points
        whose sensor is known (``viewpoint`` given, or a cloud stored in its
        sensor's frame), and its normals are final there (config
        ``scan_selector_final``; the network, trained on closed clouds, made
        held-apart scans worse): a cloud whose every point has a sensor
        does not run the network at all. Open surfaces without a sensor
        that one sensor could have seen, wherever it was (one layer from
        some place, every point facing it: a depth frame whose sensor is
        not known, not a thin slab's two sheets nor views from several
        sides), are treated as sensed here too; their global sign stays a
        guess. Two kinds of scan keep the initial normals as they are, with
        no selector and no network: a spinning LiDAR's sweep whose scanlines
        one doubling of ``k`` does not span (a VLP-16's), and a terrestrial
        scanner's station, one or several merged with their sensors, whose
        initial normals come from the cloud thinned where its circles crowd
        (:func:`ocmg_o3d.initializer.thinned_pca`; BENCHMARKS.md section 7).
    mode : {"auto", "fast", "balanced", "accurate"}, default "auto"
        For a patch-to-patch model, how many query patches to run:
        ``fast`` spaces queries one kept-neighbourhood apart and drops those
        whose kept points are all kept by other patches (about ``2 N / M``
        patches), ``balanced`` half that spacing, ``accurate`` uses every
        point as a query; ``auto`` is ``balanced``'s spacing with
        :data:`AUTO_HIER_K` (fewer) neighbours in the hierarchy on a cloud
        (or tile) whose noise statistic is at most :data:`AUTO_MAX_NOISE`
        (clean clouds, uneven density included) and ``fast`` on noisier
        ones. Each point's normal is the rank-weighted mean of the
        predictions of all patches it is kept in, its sign the weighted vote of those patches' sign
        decisions (relative to its initial normal). A one-normal-per-query
        model always runs every point. On clean clouds, uneven density
        included, the extra patches are worth their time (the test split's 69
        such clouds: unoriented error 8 % lower with ``auto`` than ``fast``);
        on two med-noise clouds ``balanced`` moved it by under 0.1 % either
        way, on the low-noise ones it was worse (BENCHMARKS.md section 5).
    batch_size : int, default :data:`DEFAULT_BATCH` (32)
        Query patches per forward pass; the result does not depend on it
        beyond float rounding (< 1e-5 degrees measured).
    seed : int, default 0
        A non-negative integer (or NumPy integer); seeds query selection, the
        global subsample draws and the initialiser.
    flip_margin : float, default :data:`FLIP_MARGIN`
        A point's initial sign is reversed only when the confidence-weighted
        vote of its patches, ``sum(w c s) / sum(w)`` with ``s = -1`` for
        "flip", is below ``-flip_margin`` (in [0, 1]; 1 never flips).
    max_tile_points : int or None, default 500_000
        Larger clouds are processed in overlapping tiles of at most this many
        points (plus a margin of two patch radii), initialised and refined
        tile by tile, with signs made consistent across tile borders (see
        :mod:`ocmg_o3d.tiling`); this bounds memory. ``None``: never tile.
        Which points lie on closed surfaces is decided on the whole cloud
        first (a sample of up to 200,000 points,
        :func:`ocmg_o3d.initializer.closed_points`), so a tile cut from a
        closed surface is turned outward and gets the signs across thin
        walls as the whole cloud would. Tiling changes the result only near
        borders and through the global subsample ``D``, which is then drawn
        from the tile.
    precision : {"float32", "bfloat16"}, default "float32"
        Arithmetic of the network; ``bfloat16`` uses torch's autocast
        (see :data:`PRECISIONS`).
    device : {"cpu", "cuda", "cuda:N", "auto"}, default "cpu"
        Where the network runs; ``auto``: the first CUDA GPU when torch sees
        one, else the CPU. Everything else (neighbourhoods, initialiser)
        stays on the CPU. A GPU gives the same normals within float
        rounding (tested where CUDA is present); ``ValueError`` naming it
        when the device is not there.
    return_confidence : bool, default True
        Return the orientation confidence too. ``False`` returns the normals
        alone, and, while ``flip_margin`` is 1 (the default: signs are never
        taken from the network), skips the network's sign heads and their
        global subsample, whose only output the confidence is: the same
        normals, the refinement 17-27 % faster on two 100K clouds
        (BENCHMARKS.md section 5).
    poisson_signs : bool, default True
        With the built-in initialiser (``init=None``), check its signs
        against a Poisson surface first (closed, low-noise clouds only; see
        :func:`ocmg_o3d.estimate_initial_normals`); on closed clouds too
        noisy for that check (and without a sensor), check the refined
        normals' signs instead, against a coarser surface
        (:func:`ocmg_o3d.poisson_check.refined_signs`; a reversed point's
        confidence is then at most its vote's magnitude). Ignored with
        ``init``.
    progress : bool, default False
        Show a tqdm bar.

    Returns
    -------
    normals : ndarray, shape (N, 3), float64
        Refined unit normals, same order as ``points``.
    confidence : ndarray, shape (N,), float64
        Only with ``return_confidence`` (the default).
        Orientation confidence in [0, 1]: the absolute confidence-weighted
        vote, ``|sum(w c s)| / sum(w)`` over the patches containing the point,
        with ``c = |sigmoid(phi+) - sigmoid(phi-)|`` (how decisively the sign
        heads chose) and ``s`` their sign decision: 1 when all patches agree
        decisively, near 0 when they disagree or hesitate. Where a sensor
        decided the sign: how far from grazing the normal is seen from it (0
        at grazing, 1 from 10 deg away). Where the global sign is a guess (open
        surfaces, no sensor): at most 0.5; on one view of a sensor (the place
        that sees it one layer standing in for the sensor, up to the global
        sign) 0.5 times how far from grazing the normal is seen from there, and
        then the network does not run for it.
    """
    _check_options(mode=mode, batch_size=batch_size, flip_margin=flip_margin, max_tile_points=max_tile_points,
                   precision=precision, seed=seed)
    device = resolve_device(device)
    pts = as_points(points, min_points=3)
    normals, conf = _refine_array(pts, *_validated(pts, init, viewpoint), model=model, mode=mode,
                                  batch_size=int(batch_size), seed=int(seed), flip_margin=float(flip_margin),
                                  max_tile_points=max_tile_points, precision=precision, progress=progress,
                                  device=device, confidence=bool(return_confidence),
                                  poisson_signs=bool(poisson_signs))
    return (normals, conf) if return_confidence else normals


def _validated(pts: np.ndarray, init, viewpoint) -> tuple:
    """The public functions' checks after ``as_points``: ``(init (N, 3) unit or None, rays or None, sensors)``;
    ``sensors`` as :func:`ocmg_o3d.initializer.station_voxel` takes them (``None``: the origin), ``False`` for a
    far sensor."""
    check_spans_plane(pts)
    if isinstance(init, str):  # refine_normals takes "cloud"; the array core has no cloud to take it from
        raise ValueError(f"init must be an (N, 3) array or None here; got the string {init!r} "
                         "(init='cloud' is refine_normals' option for an Open3D cloud's own normals)")
    rays = as_view_rays(viewpoint, pts)
    return (None if init is None else as_normals(init, len(pts), name="init")), rays, sensor_positions(viewpoint)


#: What ``device=`` accepts besides ``"cuda:N"``.
DEVICES = ("cpu", "cuda", "auto")


def check_device_name(device) -> None:
    """``ValueError`` unless ``device`` is one of :data:`DEVICES` or ``"cuda:N"`` (its presence is not checked)."""
    if not isinstance(device, str) or not (device in DEVICES or re.fullmatch(r"cuda:\d+", device)):
        raise ValueError(f"device must be one of {DEVICES} or 'cuda:N'; got {device!r}")


def resolve_device(device) -> str:
    """``device=`` as a torch device string: ``"cpu"``, ``"cuda"`` / ``"cuda:N"`` (checked to exist), or
    ``"auto"`` resolved to ``"cuda"`` when torch sees a GPU, else ``"cpu"``."""
    check_device_name(device)
    if device == "cpu":
        return device
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but torch {torch.__version__} sees no CUDA GPU; use device='cpu' "
                         "or 'auto'")
    index = int(device.split(":")[1]) if ":" in device else 0
    if index >= torch.cuda.device_count():
        raise ValueError(f"device={device!r} but torch sees {torch.cuda.device_count()} CUDA GPU(s)")
    return device


def _check_options(*, mode, batch_size, flip_margin, max_tile_points, precision, seed) -> None:
    check_seed(seed)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}; got {mode!r}")
    if not is_integral(batch_size) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer; got {batch_size!r}")
    if not is_real(flip_margin) or not 0.0 <= flip_margin <= 1.0:
        raise ValueError(f"flip_margin must be in [0, 1]; got {flip_margin!r}")
    if max_tile_points is not None and (not is_integral(max_tile_points) or max_tile_points < 1000):
        raise ValueError(f"max_tile_points must be None or an integer >= 1000; got {max_tile_points!r}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}; got {precision!r}")


def _refine_array(pts: np.ndarray, init: np.ndarray | None, rays: np.ndarray | None, sensors=None, *, model,
                  mode: str, batch_size: int, seed: int, flip_margin: float, max_tile_points: int | None,
                  precision: str, progress: bool, device: str = "cpu", origin_rule: bool = True,
                  confidence: bool = True, poisson_signs: bool = False, closed_hint: np.ndarray | None = None,
                  thin_voxel: float | None = None):
    """:func:`refine_normals_array` on validated input: ``pts`` finite ``(N, 3) float64`` spanning a plane,
    ``init`` None or unit ``(N, 3) float64``, ``rays`` None or unit directions toward each point's sensor,
    options checked. Returns ``(normals, confidence)``; the confidence is ``None`` when not asked for (and
    then, unless ``flip_margin < 1``, the sign heads, whose only other use is flipping, do not run).
    ``closed_hint``: see :func:`ocmg_o3d.initializer._initial_normals` (one piece only; tiles get their own).
    ``sensors``: see :func:`_validated`; whether the cloud is a scanner's station is decided on the whole cloud
    (tiles, merged stations, the caller's normals) or by the initialiser; ``thin_voxel``, where given, is that
    verdict (:func:`ocmg_o3d.initializer._initial_normals`: a Dask tile's, from its own points)."""
    from .initializer import station_voxel

    net = _inference_net(_resolve_model(model)).to(device)
    tiled = max_tile_points is not None and len(pts) > max_tile_points
    if thin_voxel is None and sensors is False:  # a far sensor: no station
        thin_voxel = 0.0
    elif thin_voxel is None and (tiled or init is not None or np.ndim(sensors) == 2):  # (else the initialiser's)
        thin_voxel = station_voxel(pts, sensors, seed=seed) or 0.0
    if not tiled:
        return _refine_cloud(pts, init, net, mode, batch_size, seed, flip_margin, progress, precision=precision,
                             rays=rays, origin_rule=origin_rule, confidence=confidence, poisson_signs=poisson_signs,
                             closed_hint=closed_hint, thin_voxel=thin_voxel)
    from .tiling import patch_margin, process_in_tiles

    margin = patch_margin(pts, net.config.n_patch, seed=seed)
    closed = None
    if init is None and rays is None:  # which tiles are pieces of a closed surface: the whole cloud tells
        from .initializer import closed_points

        closed = closed_points(pts, seed=seed)

    def one_tile(p, idx):
        nt, ct = _refine_cloud(p, None if init is None else init[idx], net, mode, batch_size, seed, flip_margin,
                               False, precision=precision, rays=None if rays is None else rays[idx],
                               confidence=confidence, poisson_signs=poisson_signs,
                               closed_hint=None if closed is None else closed[idx], thin_voxel=thin_voxel)
        return nt, np.zeros(len(p)) if ct is None else ct

    normals, conf, _ = process_in_tiles(pts, one_tile, max_points=int(max_tile_points), margin=margin,
                                        progress=progress)
    if not confidence:
        conf = None
    if rays is not None:  # the border stitching flips whole tiles: a given sensor has the last word
        normals, conf = _apply_sensor(normals, conf, rays, None)
    return normals, conf


def _refine_cloud(pts, init, net, mode, batch_size, seed, flip_margin, progress, *, parts: bool = False,
                  precision: str = "float32", rays: np.ndarray | None = None, origin_rule: bool = True,
                  confidence: bool = True, poisson_signs: bool = False, closed_hint: np.ndarray | None = None,
                  thin_voxel: float | None = None):
    """:func:`refine_normals_array` on one validated cloud (or tile); ``init`` None or unit normals;
    ``closed_hint``, ``thin_voxel``: see :func:`ocmg_o3d.initializer._initial_normals` (with the caller's
    normals, :func:`_refine_array` gives the verdict).

    Isolated points (:func:`ocmg_o3d.initializer.isolated_points`) are left
    out: the others get the normals they would get without them; each
    isolated point its nearest other point's normal, with confidence 0.

    The sign heads run only when their output is used: with ``parts``, a
    ``flip_margin`` below 1 or ``confidence``; the normals are the same
    either way. Without ``confidence`` the confidence returned is ``None``.

    With ``parts``: ``(normals aligned with init (N,3), confidence-weighted vote (N,), confidence (N,))``
    instead, for calibrating ``flip_margin``.
    """
    import torch
    from tqdm import tqdm

    from .initializer import _initial_normals, fill_isolated, isolated_points, toward_view
    from .net.patches import build_batch, patch_dilation, prepared_cloud, with_dilation

    iso = isolated_points(pts)
    if iso.any():
        keep = ~iso
        res = _refine_cloud(pts[keep], None if init is None else init[keep], net, mode, batch_size, seed,
                            flip_margin, progress, parts=parts, precision=precision,
                            rays=None if rays is None else rays[keep], origin_rule=origin_rule,
                            confidence=confidence, poisson_signs=poisson_signs,
                            closed_hint=None if closed_hint is None else closed_hint[keep], thin_voxel=thin_voxel)
        res = fill_isolated(pts, keep, *res)
        if rays is not None and not parts:
            res[0][iso] = face(res[0][iso], rays[iso])
        if res[-1] is not None:
            res[-1][iso] = 0.0
        return res
    guess = across = view = oriented = None
    sparse_lines = False  # most neighbourhoods along a spinning LiDAR's scanlines (initializer.widen_k)
    thinned = False  # a scanner's station: its normals from the cloud thinned (initializer.thinned_pca)
    one_view = False  # open points without a sensor that one sensor could have seen (a depth frame, sensor unknown)
    check = False  # the Poisson check of the refined signs (noisy closed clouds, built-in initialiser)
    if init is None:
        from .initializer import refined_check_due

        oriented = _initial_normals(pts, seed=seed, rays=rays, drop_isolated=False, origin_rule=origin_rule,
                                    poisson_signs=poisson_signs, closed_hint=closed_hint, thin_voxel=thin_voxel)
        init, rays, guess, across = oriented.normals, oriented.rays, oriented.guess, oriented.across
        one_view = oriented.view is not None and oriented.view[0]
        if one_view and not parts:  # the place found stands in for the view's sensor, up to the global sign
            view = (oriented.view[1]["place"], oriented.view[1]["side"])
        sparse_lines = oriented.info.sparse_scanlines
        thinned = oriented.info.thinned
        if across is not None:
            # the selector and the network see the sides of thin walls agreeing, as the MST left them and as in
            # training (on the clean narrow gap of BENCHMARKS.md section 4r, unoriented 6.41 with the walls'
            # signs, 5.34 without); the walls' signs are given back below
            init = init * across[:, None]
        check = poisson_signs and refined_check_due(oriented.info)  # never with a sensor: not "outward"
        # nor where the walls' pass reversed a side: its coarse surface does not resolve a thin wall (the clean
        # hollow sphere of BENCHMARKS.md section 4r: 0.1 % of the points reversed, oriented 2.03 -> 4.83)
        check = check and oriented.across is None
    elif not parts:  # the caller's initial normals: the same test on its points
        from .initializer import choose_k, noise_statistic, widen_k

        uq = np.unique(pts, axis=0)
        sparse_lines = widen_k(uq, choose_k(noise_statistic(uq, seed=seed), len(uq)), seed=seed)[2]
        thinned = not sparse_lines and bool(thin_voxel)  # (_refine_array decides it for the caller's normals)
    if (sparse_lines or thinned) and not parts:  # (parts, which return votes, are not gated; no caller asks for them)
        # scanlines that one doubling of k does not span (a VLP-16's sweep, one or merged): the selector's fits of
        # 16-32 points and the network's patches lie along rings, unlike anything they were trained on, and turn
        # the initial normals (simulated sweeps of a room, five meshes: unoriented RMSE 11.44 -> 32.21; homer's
        # three merged sweeps 9.54 -> 26.08; on an OS1-64's denser rings they gain, 7.44 -> 6.83 on 23; BENCHMARKS.md
        # section 7); they are kept, with no confidence but the sensor's. So are a scanner's station's
        # (thinned): the selector's fits crowd along the circles near its zenith as the initialiser's PCA did
        # before it thinned them (six simulated stations, BENCHMARKS.md section 7: unoriented RMSE 3.91 -> 16.40 on
        # the first)
        return _apply_sensor(oriented.normals.copy() if oriented is not None else init.copy(),
                             np.zeros(len(pts)) if confidence else None, rays, guess, points=pts, view=view)
    cfg = net.config
    cloud = prepared_cloud(pts, init)
    final = None  # points whose scan selector's normal is final (config scan_selector_final)
    if getattr(net, "scale_selector", None) is not None:  # per-point scale choice first (same signs)
        from .net.scales import MIN_POINTS, MIN_SCAN_POINTS, select_scales

        # points a sensor saw (a viewpoint, or the origin rule) take the selector trained with scans, if any
        sensed = None if rays is None else rays.any(axis=1)
        if one_view and not parts:  # (one_view implies guessed points)
            # ... and open points that one sensor could have seen, wherever it was (a depth frame whose sensor is
            # not known; not a thin slab's two sheets): the scan selector is better on them than the first
            # selector and the network (BENCHMARKS.md section 4y)
            sensed = guess.copy() if sensed is None else sensed | guess
        scan_final = cfg.scan_selector_final and sensed is not None
        if len(pts) >= (MIN_SCAN_POINTS if scan_final and sensed.all() else MIN_POINTS):
            cloud.init = init = select_scales(cloud.points, init, net.scale_selector, seed=seed, tree=cloud.tree,
                                              scan_selector=getattr(net, "scan_scale_selector", None), sensed=sensed)
            if view is not None:
                # the selector's directions are truer than the initialiser's: its signs checked against the place
                # again (BENCHMARKS.md section 4za)
                init[guess] = toward_view(init[guess], pts[guess], *view)[0]
            if scan_final and not parts:
                # nothing left for the network: every sign from a sensor, or a guess whose confidence is not asked
                # for or comes from the view's place
                if sensed.all() and (not confidence or view is not None or
                                     (rays is not None and rays.any(axis=1).all())):
                    return _apply_sensor(init.copy(), np.zeros(len(pts)) if confidence else None, rays, guess,
                                         points=pts, view=view)
                final = sensed
    if cfg.patch_span:
        cloud = with_dilation(cloud, patch_dilation(cloud.points, cfg.n_patch, cfg.patch_span, seed=seed))
    n = len(pts)
    m = net.n_kept() if cfg.patch_to_patch else 1
    signs = parts or confidence or flip_margin < 1.0  # else the sign heads' outputs would be unused
    frac = MODES[mode]
    if frac == "auto":
        quiet = _quiet(pts, None if oriented is None else oriented.info, seed)
        frac = MODES["balanced" if quiet else "fast"]
        if quiet:
            net = _with_hier_k(net, AUTO_HIER_K)
            cfg = net.config
    if cfg.patch_to_patch and frac is not None:
        k = max(1, int(round(m * frac)))
        # a minimal cover only where the covering sets are the kept sets (k = M): then every point keeps a prediction
        queries = select_queries(cloud.points, k, seed=seed, tree=cloud.tree, drop_redundant=k == m,
                                 dilation=cloud.dilation)
    else:
        queries = np.arange(n)
    rng = np.random.default_rng([seed, 1])
    ranks = np.arange(m)
    w_rank = np.exp(-0.5 * (ranks / max(m / 2.0, 1.0)) ** 2)
    acc = np.zeros((n, 3))
    wsum = np.zeros(n)
    vote = np.zeros(n)
    conf_acc = np.zeros(n)
    net.eval()
    dev = next(net.parameters()).device

    def forward(b):
        # runs in a worker thread: inference mode and autocast are thread-local, so they are entered here
        autocast = torch.autocast(dev.type, dtype=torch.bfloat16, enabled=precision == "bfloat16")
        with torch.inference_mode(), autocast:
            out = net(*(None if x is None else torch.from_numpy(x).to(dev)
                        for x in (b["patch"], b.get("sample"), b["init"], b.get("point_init"))))
            c_q = (torch.sigmoid(out["logit_pos"]) - torch.sigmoid(out["logit_neg"])).abs() if signs else None
            # double(): bf16 -> f64
            return (out["normal"].double().cpu().numpy(), None if c_q is None else c_q.double().cpu().numpy(),
                    out["point_normals"].double().cpu().numpy() if cfg.patch_to_patch else None)

    pending = []  # (index, weights...) of batches not yet added: one bincount per flush, not per batch

    def flush():
        if not pending:
            return
        flat = np.concatenate([x[0] for x in pending])
        for a in range(3):
            acc[:, a] += np.bincount(flat, weights=np.concatenate([x[1][:, a] for x in pending]), minlength=n)
        for target, j in ((wsum, 2), (vote, 3), (conf_acc, 4)):
            target += np.bincount(flat, weights=np.concatenate([x[j] for x in pending]), minlength=n)
        pending.clear()

    def accumulate(q, b, n_q, c_q, pn_kept):
        frame = b["frame"]
        n_q = np.einsum("bij,bj->bi", frame, n_q)
        # sign decision of each patch relative to the initial normal of its query
        flip_q = np.where((n_q * init[q]).sum(axis=1) < 0, -1.0, 1.0)
        if cfg.patch_to_patch:
            idx = np.concatenate([q[:, None], b["index"][:, :m]], axis=1)
            pn = np.concatenate([n_q[:, None, :], np.einsum("bij,bkj->bki", frame, pn_kept)], axis=1)
            w = np.broadcast_to(np.concatenate([[1.0], w_rank]), idx.shape)
        else:
            idx, pn, w = q[:, None], n_q[:, None, :], np.ones((len(q), 1))
        # align every prediction with its point's initial normal, then accumulate
        side = np.where((pn * init[idx]).sum(axis=2) < 0, -1.0, 1.0)
        if c_q is None:  # no sign heads: nothing to vote
            c_q = np.zeros(len(q))
        pending.append((idx.ravel(), (pn * (w * side)[:, :, None]).reshape(-1, 3), w.ravel(),
                        (w * (flip_q * c_q)[:, None]).ravel(), (w * c_q[:, None]).ravel()))
        if len(pending) >= 64:
            flush()

    def run(queries):
        """Batches are built in order in this thread (one rng stream) and their forward passes run in
        ``torch.get_num_threads()`` worker threads of one intra-op thread each (8 % faster than one
        2-thread pass at a time on this project's machine; identical numbers); results are added in order."""
        from concurrent.futures import ThreadPoolExecutor

        workers = 1 if dev.type == "cuda" else max(1, torch.get_num_threads())  # a GPU: one stream of batches
        starts = range(0, len(queries), int(batch_size))
        bar = tqdm(total=len(starts), desc="refine", disable=not progress, unit="batch")
        torch.set_num_threads(1)
        try:
            with ThreadPoolExecutor(workers) as ex:
                inflight = []
                for i, s in enumerate(starts):
                    q = queries[s: s + int(batch_size)]
                    b = build_batch(cloud, q, cfg.n_patch, cfg.n_sample if signs else 0, rng=rng,
                                    n_point_init=net.n_point_init())
                    inflight.append((q, b, ex.submit(forward, b)))
                    last = i == len(starts) - 1
                    while inflight and (len(inflight) > 2 * workers or last):
                        q0, b0, f0 = inflight.pop(0)
                        accumulate(q0, b0, *f0.result())
                        bar.update()
        finally:
            torch.set_num_threads(workers)
            bar.close()
        flush()

    run(queries)
    missing = np.flatnonzero(wsum == 0)
    if missing.size:  # ties among equidistant neighbours (duplicates, grids) can leave points uncovered
        run(missing)
    norm = np.linalg.norm(acc, axis=1)
    if not np.all(wsum > 0) or not np.all(norm > 0):  # cannot happen: every point is covered
        raise RuntimeError("internal error: a point received no prediction")
    vote = vote / wsum
    if parts:
        return acc / norm[:, None], vote, conf_acc / wsum
    sign = np.where(vote < -flip_margin, -1.0, 1.0)
    if across is not None:  # where the walls' pass reversed a side, its sign is final (the network saw the other)
        sign[across < 0] = 1.0
    normals = acc / norm[:, None] * sign[:, None]
    if n < MIN_PATCHES * cfg.n_patch:  # too few points for the patches the network was trained on
        normals = init * sign[:, None]
    if final is not None:  # the sensor gives these points' signs below
        normals[final] = init[final]
    conf = np.clip(np.abs(vote), 0.0, 1.0) if confidence else None
    if across is not None:
        normals *= across[:, None]
    if check:
        from .poisson_check import refined_signs

        signs, votes = refined_signs(pts, normals, seed=seed)
        normals *= signs[:, None]
        if conf is not None:  # a sign the surface reversed is as sure as the less sure of the two
            rev = signs < 0
            conf[rev] = np.minimum(conf[rev], np.abs(votes[rev]))
    return _apply_sensor(normals, conf, rays, guess, points=pts, view=view)


def _with_hier_k(net, ks):
    """``net`` (an inference copy) with the hierarchy's neighbour counts ``ks``, each at most the model's own (a
    copy sharing its tensors; ``net`` itself when the counts are its own or the layers are not as many)."""
    from dataclasses import replace

    own = tuple(net.config.hier_k)
    ks = tuple(min(int(a), int(b)) for a, b in zip(ks, own))
    if len(ks) != len(own) or ks == own:
        return net
    import copy

    out = copy.copy(net)  # the modules below are replaced, not changed: the caller's net stays as it is
    out._modules = dict(net._modules)
    hier = copy.copy(net.hier)
    hier._modules = dict(net.hier._modules)
    layers = []
    for layer, k in zip(net.hier.layers, ks):
        layer = copy.copy(layer)
        layer.k = k
        layers.append(layer)
    hier._modules["layers"] = type(net.hier.layers)(layers)
    out._modules["hier"] = hier
    out.config = replace(net.config, hier_k=ks)
    return out


def _quiet(pts: np.ndarray, info, seed: int) -> bool:
    """Whether ``mode="auto"`` runs ``balanced``'s patches on ``pts``: its noise statistic, the initialiser's
    (``info``, an :class:`ocmg_o3d.initializer.InitInfo`, when it ran here) or computed on the distinct points,
    is at most :data:`AUTO_MAX_NOISE`."""
    from .initializer import noise_statistic

    stat = float("nan") if info is None else float(info.noise_statistic)
    if not np.isfinite(stat):
        stat = noise_statistic(np.unique(pts, axis=0), seed=seed)
    return bool(stat <= AUTO_MAX_NOISE)


#: a cloud (or tile) of fewer than this many patches' worth of points (``MIN_PATCHES * n_patch``, 384 for the
#: default model) keeps the initial directions; the network still gives the signs' vote and the confidence. On
#: unit spheres of 60 to 200 points (two seeds each) the network made the initialiser's normals worse (200 points,
#: seed 0: 4.35 and 4.54 deg unoriented RMSE against 3.81 with the 2026-12-12 and 2026-12-20 networks; 60 points:
#: 40.94 against 12.40 with the second), at 400 it was even with them, at 1,000 better.
MIN_PATCHES = 3
#: with a sensor, the confidence of a normal within this many degrees of grazing (perpendicular to the
#: ray toward its sensor) falls linearly to 0 there; farther from grazing it is 1
GRAZING_DEG = 10.0
#: the confidence of a point whose global sign is a guess (open surface, no sensor) is at most this
GUESS_CONFIDENCE = 0.5


def _apply_sensor(normals: np.ndarray, conf: np.ndarray | None, rays: np.ndarray | None,
                  guess: np.ndarray | None, *, points: np.ndarray | None = None, view: tuple | None = None):
    """Sensor rules on refined normals: faced points (non-zero ``rays``) face their sensor, their confidence
    from how far from grazing they are; points whose global sign is a guess get confidence <= 0.5, and with
    ``view`` (``(place, side)`` of one view, :func:`ocmg_o3d.initializer.toward_view`; ``points`` then the
    cloud's) 0.5 times how far from grazing they are as seen from the place. ``conf`` None (not computed)
    stays None."""
    if rays is not None:  # rows of zeros (no sensor decided that point) leave it as it is
        normals = face(normals, rays)
    if conf is None:
        return normals, None
    if rays is not None:
        faced = np.linalg.norm(rays, axis=1) > 0
        cos = np.abs(np.einsum("ij,ij->i", normals, rays))
        conf = np.where(faced, np.clip(cos / np.sin(np.radians(GRAZING_DEG)), 0.0, 1.0), conf)
    if guess is not None and guess.any():
        if view is not None:
            from .initializer import view_confidence

            conf = conf.copy()
            conf[guess] = GUESS_CONFIDENCE * view_confidence(normals[guess], points[guess], *view, GRAZING_DEG)
        conf = np.where(guess, np.minimum(conf, GUESS_CONFIDENCE), conf)
    return normals, conf


def refine_normals(pcd, *, viewpoint=None, init=None, model=None, mode: str = "auto", batch_size: int = DEFAULT_BATCH,
                   seed: int = 0,
                   max_tile_points: int | None = 500_000, precision: str = "float32", device: str = "cpu",
                   return_confidence: bool = False, poisson_signs: bool = True, progress: bool = False):
    """Refined oriented normals for an Open3D cloud (OCMG-Net).

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud, open3d.t.geometry.PointCloud or ndarray (N, 3)
        Not modified.
    viewpoint : None, "up", Direction, array_like (3,) or (N, 3), optional
        Where the sensor was; see :func:`refine_normals_array`.
    init : ndarray (N, 3) or "cloud", optional
        Initial normals: an array, ``"cloud"`` to use the normals stored on
        ``pcd``, or ``None`` for the built-in PCA + MST initialiser.
    model : OCMGNet, str or path, optional
        Default: the shipped CPU model (``ocmg_o3d/weights``); ``"scans"`` or
        another name in :data:`SHIPPED_MODELS`, or a weights file.
    mode, batch_size, seed, max_tile_points, precision, device, poisson_signs, progress
        See :func:`refine_normals_array`.
    return_confidence : bool, default False
        Also return the per-point orientation confidence ``(N,) float64``
        (see :func:`refine_normals_array`; without it the network's sign
        heads do not run, which changes no normal).

    Returns
    -------
    cloud : same type as ``pcd``
        New cloud, same points in the same order, refined normals.
    confidence : ndarray (N,)
        Only with ``return_confidence=True``.
    """
    from ._o3d import cloud_normals, cloud_points, with_normals

    _check_options(mode=mode, batch_size=batch_size, flip_margin=FLIP_MARGIN, max_tile_points=max_tile_points,
                   precision=precision, seed=seed)
    device = resolve_device(device)
    pts = cloud_points(pcd, min_points=3)
    if isinstance(init, str):
        if init != "cloud":
            raise ValueError(f"init must be an array, 'cloud' or None; got {init!r}")
        init = cloud_normals(pcd)
        if init is None:
            raise ValueError("init='cloud' but pcd has no normals")
    normals, conf = _refine_array(pts, *_validated(pts, init, viewpoint), model=model, mode=mode,
                                  batch_size=int(batch_size), seed=seed, flip_margin=FLIP_MARGIN,
                                  max_tile_points=max_tile_points, precision=precision, progress=progress,
                                  device=device, confidence=bool(return_confidence),
                                  poisson_signs=bool(poisson_signs))
    out = with_normals(pcd, normals)
    return (out, conf) if return_confidence else out
