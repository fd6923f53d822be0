"""Patch sampling: the network's inputs for a batch of query points.

For each query ``q`` of a :class:`PreparedCloud`:

- ``P``: its ``N_P`` nearest points (one KD-tree query for the whole
  batch), centred at ``q``, sorted by distance, scaled to radius 1; with a
  cloud's ``dilation`` ``d > 1``, every ``d``-th of its ``d * N_P`` nearest
  (see :func:`patch_dilation`);
- ``D``: ``N_D`` points of the whole cloud (the query first) drawn without
  replacement with probability falling with distance, ``w = 1 / (d + 0.05 L)``
  (``L``: the cloud's diameter about its centroid), from a pool of random points shared by the
  batch (so the draw is ``O(B * pool)``, not ``O(N)`` per query); centred at
  ``q`` and scaled by ``1 / L``;
- the PCA frame of ``P`` (z = least-variance axis, turned so the initial
  normal has ``z >= 0``; x = main axis with positive third moment; y = z x x),
  which ``P``, ``D``, the initial normal and the target are rotated into;
- for training: the CND-modified target (normal of the nearest clean point)
  and the authors' reflection augmentation (z -> -z of patch, sample and
  target, not of the initial normal, for ~3 % of the samples).

Clouds smaller than ``N_P`` or ``N_D`` are handled by repeating points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .._validation import as_normals, as_points

__all__ = ["PreparedCloud", "prepare_cloud", "prepared_cloud", "pca_frames", "build_batch", "patch_dilation",
           "with_dilation", "REFLECT_PROB"]

#: Fraction of training samples reflected to simulate MST sign errors.
REFLECT_PROB = 0.03


@dataclass
class PreparedCloud:
    """A cloud ready for patch extraction (arrays float64).

    Attributes
    ----------
    points : ndarray (N, 3)
    init : ndarray (N, 3)
        Initial oriented unit normals.
    target : ndarray (N, 3) or None
        Training target per point (normal of the nearest clean point).
    tree : scipy.spatial.cKDTree
    diag : float
        Twice the largest distance from the centroid (a rotation-invariant
        diameter; the scale of ``D``).
    dilation : int
        Patches are every ``dilation``-th of the ``dilation * N_P`` nearest
        points (1: the nearest ``N_P``). Set by :func:`with_dilation`.
    """

    points: np.ndarray = field(repr=False)
    init: np.ndarray = field(repr=False)
    target: np.ndarray | None = field(default=None, repr=False)
    tree: cKDTree | None = field(default=None, repr=False)
    diag: float = 1.0
    name: str = ""
    dilation: int = 1


def prepare_cloud(points, init, *, target=None, clean_points=None, clean_normals=None, name: str = "") -> PreparedCloud:
    """Validate, recentre and index a cloud.

    ``target`` may be given directly, or computed as the CND-modified target
    from ``clean_points`` / ``clean_normals`` (the normal of each point's
    nearest clean point).
    """
    pts = as_points(points, min_points=1)
    n = as_normals(init, len(pts), name="init normals")
    if target is None and clean_points is not None:
        _, j = cKDTree(np.asarray(clean_points, dtype=np.float64)).query(pts)
        target = np.asarray(clean_normals, dtype=np.float64)[j]
    if target is not None:
        target = as_normals(target, len(pts), name="target normals")
    return prepared_cloud(pts, n, target=target, name=name)


def prepared_cloud(points: np.ndarray, init: np.ndarray, *, target: np.ndarray | None = None,
                   name: str = "") -> PreparedCloud:
    """:func:`prepare_cloud` without validation: ``points`` finite ``(N, 3) float64``, ``init`` (and
    ``target``) unit ``(N, 3) float64``, as the public functions hand them on."""
    # rotation-invariant centre and scale, so rotating the input rotates the output exactly
    centred = points - points.mean(axis=0)
    diag = 2.0 * float(np.sqrt((centred * centred).sum(axis=1).max())) or 1.0
    return PreparedCloud(centred, init, target, cKDTree(centred), diag, name)


def patch_dilation(points: np.ndarray, n_patch: int, span: float, *, seed: int = 0) -> int:
    """The dilation that makes an ``n_patch``-point patch span ``span`` times the initialiser's neighbourhood.

    ``d = max(1, round(span * k / n_patch))`` with ``k`` the initialiser's
    neighbourhood size for this cloud (its rule
    :func:`ocmg_o3d.initializer.choose_k` on the noise statistic of the
    distinct points; no oracle), capped so that ``d * n_patch`` does not exceed
    the cloud. ``span <= 0`` gives 1.

    Parameters
    ----------
    points : ndarray (N, 3) float64
    n_patch : int
    span : float
    seed : int, default 0
        Seed of the noise statistic's random queries.

    Returns
    -------
    int (>= 1)
    """
    if span <= 0 or len(points) < 2 * n_patch:
        return 1
    from ..initializer import choose_k, noise_statistic

    uq = np.unique(points, axis=0)
    k = choose_k(noise_statistic(uq, seed=seed), len(uq))
    return int(max(1, min(round(span * k / n_patch), len(points) // n_patch)))


def with_dilation(cloud: PreparedCloud, dilation: int) -> PreparedCloud:
    """``cloud`` (same arrays and tree, not copied) with patches every ``dilation``-th nearest point."""
    from dataclasses import replace

    if int(dilation) < 1:
        raise ValueError(f"dilation must be >= 1; got {dilation}")
    return replace(cloud, dilation=int(dilation))


def pca_frames(patch: np.ndarray, init: np.ndarray) -> np.ndarray:
    """Right-handed PCA frames ``(B, 3, 3)`` (columns x, y, z) of centred patches ``(B, K, 3)``.

    The frame is a function of the geometry only (rotating the input rotates
    the frame): z is the least-variance axis signed so ``init . z >= 0``;
    x the main axis signed so the third moment along it is >= 0.
    """
    c = patch - patch.mean(axis=1, keepdims=True)
    cov = np.einsum("bki,bkj->bij", c, c) / patch.shape[1]
    _, vec = np.linalg.eigh(cov)
    z = vec[:, :, 0]
    x = vec[:, :, 2]
    z = z * np.where(np.einsum("bi,bi->b", z, init) < 0, -1.0, 1.0)[:, None]
    skew = np.einsum("bk->b", np.einsum("bki,bi->bk", c, x) ** 3)
    x = x * np.where(skew < 0, -1.0, 1.0)[:, None]
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def _draw_sample(cloud: PreparedCloud, q: np.ndarray, n_sample: int, rng: np.random.Generator) -> np.ndarray:
    n = len(cloud.points)
    pool = rng.choice(n, size=min(n, 4 * n_sample), replace=False)
    d = np.linalg.norm(cloud.points[pool][None, :, :] - cloud.points[q][:, None, :], axis=2)
    logw = -np.log(d + 0.05 * cloud.diag)
    m = n_sample - 1
    if m <= len(pool):
        keys = logw + rng.gumbel(size=logw.shape)
        pick = np.argpartition(-keys, m - 1, axis=1)[:, :m] if m > 0 else np.zeros((len(q), 0), int)
    else:  # fewer points than N_D: draw with replacement
        p = np.exp(logw - logw.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        pick = np.stack([rng.choice(len(pool), size=m, p=row) for row in p])
    return np.concatenate([q[:, None], pool[pick]], axis=1)


def build_batch(cloud: PreparedCloud, query: np.ndarray, n_patch: int, n_sample: int, *,
                rng: np.random.Generator, augment: bool = False, with_target: bool = False,
                n_point_targets: int = 0, n_point_init: int = 0) -> dict:
    """Network inputs for the queries ``query`` (int array ``(B,)``).

    Returns
    -------
    dict of ndarray
        ``patch (B, N_P, 3) float32``, ``sample (B, N_D, 3) float32`` (not
        there when ``n_sample`` is 0: nothing is drawn from ``rng`` then),
        ``init (B, 3) float32`` (all in the PCA frame), ``frame (B, 3, 3)
        float64`` (columns: frame axes in cloud coordinates; a frame vector
        ``v`` maps back as ``frame @ v``), ``radius (B,)``, and with
        ``with_target``: ``target (B, 3) float32`` and ``reflected (B,) bool``,
        and with ``n_point_targets = M > 0`` also ``point_target (B, M, 3)
        float32``, the targets of the first ``M`` patch points. With
        ``n_point_init = M > 0``: ``point_init (B, M, 3) float32``, their
        initial normals (not reflected, like ``init``). Always
        ``index (B, N_P) int64``: the cloud index of each patch point.
    """
    q = np.asarray(query, dtype=np.int64)
    n = len(cloud.points)
    d = max(1, min(cloud.dilation, n // n_patch))
    k = min(n_patch * d, n)
    dist, nb = cloud.tree.query(cloud.points[q], k=k, workers=-1)
    nb = np.asarray(nb).reshape(len(q), k)[:, ::d]
    dist = np.asarray(dist).reshape(len(q), k)[:, ::d]
    k = nb.shape[1]
    if k < n_patch:  # small cloud: repeat the neighbour list
        reps = np.arange(n_patch) % k
        nb, dist = nb[:, reps], dist[:, reps]
    patch = cloud.points[nb] - cloud.points[q][:, None, :]
    radius = np.maximum(dist[:, -1], 1e-12 * cloud.diag)
    patch /= radius[:, None, None]
    frame = pca_frames(patch, cloud.init[q])
    out = {
        "patch": np.einsum("bki,bij->bkj", patch, frame),
        "init": np.einsum("bi,bij->bj", cloud.init[q], frame),
        "frame": frame,
        "radius": radius,
        "index": nb,
    }
    if n_sample > 0:
        sample_idx = _draw_sample(cloud, q, n_sample, rng)
        sample = (cloud.points[sample_idx] - cloud.points[q][:, None, :]) / cloud.diag
        out["sample"] = np.einsum("bki,bij->bkj", sample, frame)
    if n_point_init:
        out["point_init"] = np.einsum("bki,bij->bkj", cloud.init[nb[:, :n_point_init]], frame)
    if with_target:
        if cloud.target is None:
            raise ValueError(f"cloud {cloud.name!r} has no target normals")
        t = np.einsum("bi,bij->bj", cloud.target[q], frame)
        refl = (rng.uniform(size=len(q)) < REFLECT_PROB) if augment else np.zeros(len(q), bool)
        sgn = np.where(refl, -1.0, 1.0)
        out["patch"][:, :, 2] *= sgn[:, None]
        out["sample"][:, :, 2] *= sgn[:, None]
        t[:, 2] *= sgn
        out["target"] = t
        out["reflected"] = refl
        if n_point_targets:
            pt = np.einsum("bki,bij->bkj", cloud.target[nb[:, :n_point_targets]], frame)
            pt[:, :, 2] *= sgn[:, None]
            out["point_target"] = pt
    for key in ("patch", "sample", "init", "target", "point_target", "point_init"):
        if key in out:
            out[key] = out[key].astype(np.float32)
    return out
