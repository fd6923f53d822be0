"""Per-point scale selection: a learned choice among plane fits of several neighbourhood sizes.

The initialiser fits one plane per point with one neighbourhood size ``k``
per cloud (from its noise statistic). At medium and high noise that one
``k`` is a compromise: flat regions want many neighbours (the noise
averages out), curved and thin ones few (a large plane bends over the
feature). Picking the best ``k`` per cloud with the truth gains only 1-2 %
on the train split (BENCHMARKS.md section 4d); picking it per point is
where the room is.

:func:`multiscale_fits` fits, at every point, the planes of its 16, 24 and
32 nearest points and of eight wider, smoothly weighted neighbourhoods
(moments summed over the neighbour graph, exact, no sampling), and describes
each fit by scale-invariant numbers. :class:`ScaleSelector` (a small MLP
over those numbers) weighs the fits and the initial normal; its normal is
the normalised weighted sum, each fit turned to the initial normal's side,
so it never changes a sign. :func:`fit_selector` trains one,
:func:`select_scales` applies one to a cloud. A model whose config has
``scale_hidden > 0`` carries one and applies it before building its patches.
"""

from __future__ import annotations

import math
import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

__all__ = ["BALL_KS", "AGG_K", "AGG_STEPS", "MIN_POINTS", "MIN_SCAN_POINTS", "THREADS_MAX_POINTS",
           "FEATURES_PER_SCALE", "CONTEXT_FEATURES", "n_scales", "n_features", "feature_columns", "multiscale_fits",
           "ScaleSelector", "ensemble", "select_scales", "fit_selector"]

#: The fits: planes of the ``k`` nearest points for each of :data:`BALL_KS`, then of smoothly weighted,
#: wider neighbourhoods: the moments of each point's ``AGG_K`` nearest points summed over its own ``AGG_K``
#: nearest, ``1`` to ``AGG_STEPS`` times (each sum widens the support by about one ``AGG_K`` radius, with
#: weights falling from the centre). 11 fits by default, from 16 points to about 6 ``AGG_K``-radii across;
#: a model's config ``scale_steps`` may ask for more wide ones, and its ``scale_small`` for planes of fewer than
#: 16 points after them (``small``).
BALL_KS = (16, 24, 32)
AGG_K = 32
AGG_STEPS = 8
#: Numbers describing each fit (see :func:`multiscale_fits`).
FEATURES_PER_SCALE = 6
#: Numbers per fit describing how its normals agree across a point's neighbours (``context > 0``).
CONTEXT_FEATURES = 2
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
#: Clouds with fewer points keep their initial normals: the widest fits reach a few thousand points, a
#: large part of such a cloud, unlike the 100K-point clouds the selector is trained on (a 60-point sphere:
#: 85 % of its normals within 26 deg of the truth with the selector, more than 90 % without).
MIN_POINTS = 20_000
#: A cloud whose every point has a known sensor takes a model's final scan selector (config
#: ``scan_selector_final``) from this many points: on 12 virtual views of the held-apart train meshes cut to
#: 5,000 points it was better than the initial normals on all 12 (0.870x their RMSE), at 2,000 worse on 3.
MIN_SCAN_POINTS = 5_000
#: Rows per step when the fits are described (bounds the temporaries).
_ROWS = 65536
#: Above this many points :func:`multiscale_fits` runs on one thread whatever ``workers``: on section 6's
#: 1M-point cloud (500K-point tiles) the threads' memory raised the peak from 1.988 to 2.005 GB (the bar is 2 GB)
#: and saved no time there (BENCHMARKS.md section 5).
THREADS_MAX_POINTS = 150_000


def n_scales(steps: int = AGG_STEPS, small=()) -> int:
    """Number of fits of :func:`multiscale_fits` with ``steps`` wide fits and the ``small`` ones."""
    return len(BALL_KS) + int(steps) + len(tuple(small))


def feature_columns(n_fits: int, n_first: int, context: int = 0) -> np.ndarray:
    """Columns of the features of ``n_fits`` fits that are the features of their first ``n_first`` alone.

    The fits of :func:`multiscale_fits` are a sequence whose first ones and their numbers do not depend on
    what follows (more wide fits, the ``small`` ones), so a selector trained on fewer fits reads its features
    out of a larger set: ``features[:, feature_columns(S, s, context)]`` equals the ``s``-fit features
    (tested).

    Parameters
    ----------
    n_fits : int
        Fits of the larger set (its features have ``n_features(n_fits, context)`` columns).
    n_first : int
        How many of its first fits are wanted, 1 to ``n_fits``.
    context : int, default 0
        The features' ``context`` (:func:`multiscale_fits`); the same for both sets.

    Returns
    -------
    ndarray of int64, shape (n_features(n_first, context),)
    """
    if not 1 <= int(n_first) <= int(n_fits):
        raise ValueError(f"n_first must be between 1 and n_fits ({n_fits}); got {n_first}")
    s, f = int(n_first), int(n_fits)
    cols = [np.arange(FEATURES_PER_SCALE * s), FEATURES_PER_SCALE * f + np.arange(s - 1),
            [FEATURES_PER_SCALE * f + f - 1]]
    if context:
        g = FEATURES_PER_SCALE * f + f
        cols.append(g + np.arange(CONTEXT_FEATURES * s))
    return np.concatenate([np.asarray(c, dtype=np.int64) for c in cols])


def n_features(n_fits: int, context: int = 0) -> int:
    """Length of a query's feature vector for ``n_fits`` fits: per fit, then adjacent agreements, then 1 global,
    then (``context > 0``) :data:`CONTEXT_FEATURES` per fit."""
    return FEATURES_PER_SCALE * n_fits + (n_fits - 1) + 1 + (CONTEXT_FEATURES * n_fits if context else 0)


def _smallest_eigen(s6: np.ndarray):
    """Eigenvalues (ascending, ``(..., 3)``) and the least one's unit eigenvector (``(..., 3)``) of symmetric
    3x3 matrices given as ``(xx, xy, xz, yy, yz, zz)`` (closed form: Smith 1961, then the largest cross
    product of two rows of ``A - l I``). The eigenvector is zero where no least axis exists (``A = c I``)."""
    a00, a01, a02, a11, a12, a22 = np.moveaxis(s6, -1, 0)
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 ** 2 + a02 ** 2 + a12 ** 2
    p = np.sqrt(((a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1) / 6.0)
    ps = np.where(p > 0, p, 1.0)
    b00, b11, b22 = (a00 - q) / ps, (a11 - q) / ps, (a22 - q) / ps
    b01, b02, b12 = a01 / ps, a02 / ps, a12 / ps
    r = np.clip((b00 * (b11 * b22 - b12 ** 2) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
                / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    l2 = q + 2.0 * p * np.cos(phi)
    l0 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    l1 = 3.0 * q - l0 - l2
    r0 = np.stack([a00 - l0, a01, a02], -1)
    r1 = np.stack([a01, a11 - l0, a12], -1)
    r2 = np.stack([a02, a12, a22 - l0], -1)
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], -2)   # (..., 3, 3)
    norms = np.linalg.norm(cands, axis=-1)
    best = np.take_along_axis(cands, norms.argmax(axis=-1)[..., None, None], axis=-2)[..., 0, :]
    nb = np.linalg.norm(best, axis=-1, keepdims=True)
    vec = best / np.where(nb > 0, nb, 1.0)  # zero where the matrix is a multiple of I (no plane)
    return np.stack([l0, l1, l2], -1), vec


def multiscale_fits(points: np.ndarray, reference: np.ndarray, *, noise: float, at: np.ndarray | None = None,
                    tree: cKDTree | None = None, chunk: int = 16384, workers: int = -1,
                    steps: int = AGG_STEPS, context: int = 0, small=()) -> tuple[np.ndarray, np.ndarray]:
    """Plane fits of growing neighbourhoods of each point, with numbers that describe them.

    Fits: the plane of the ``k`` nearest points for each ``k`` of
    :data:`BALL_KS` (one KD-tree query, prefix sums), then ``steps`` wider
    ones, then the planes of the ``k`` nearest points for each ``k`` of
    ``small`` (fewer than the first ball's 16: sharp features and thin walls
    that a 16-point plane bends over, BENCHMARKS.md section 4u). The wider
    ones: the moments (count, sum, sum of outer products) of each point's
    ``AGG_K`` nearest are summed over its ``AGG_K`` nearest, and that sum again,
    so step ``s`` weighs points by the number of ``s``-step neighbour paths to
    them (a bell-shaped weight, about ``s + 1`` neighbour radii wide) - exact
    sums, no sampling. Per fit: the two smallest eigenvalues over their sum,
    the query's offset from the plane over the neighbourhood's size,
    ``|cos|`` to the query's reference normal, the log of the weighted spread
    over the first fit's, and the log of the number of distinct points it
    spans over the first fit's (``log(k / 16)`` for the balls, the step for the
    others); then the agreement of each fit's normal with the next one's; then
    the log of the cloud's noise statistic; then, with ``context > 0``, for
    each fit how its normals agree over the point's ``context`` nearest (the
    length of their mean, and the cosine between the point's own normal and
    that mean, each as ``log(1 - x)``: a scale too small for the noise gives
    a ragged field).
    Rotating the points rotates the normals and leaves the features (up to
    rounding).

    Parameters
    ----------
    points : ndarray, shape (N, 3), float64
        Finite points (the caller validates), at least 4.
    reference : ndarray, shape (N, 3), float64
        Unit normals (the initial ones); every fit's normal is turned to their side.
    noise : float
        The cloud's :func:`ocmg_o3d.initializer.noise_statistic` (a global feature).
    at : ndarray of int, shape (B,), optional
        Only these points (default: all, in order). The wider fits need the
        moments of the neighbours' neighbours: the neighbour graph of the
        whole cloud is built either way.
    tree : scipy.spatial.cKDTree, optional
        A tree of ``points`` to reuse.
    chunk : int, default 16384
        Points per KD-tree query, and rows per block of the neighbourhood
        sums (the threads share the blocks).
    workers : int, default -1
        Threads of the KD-tree queries, the neighbourhood sums and the fits'
        descriptions (-1: the cores this process may use; the last two on
        one thread above :data:`THREADS_MAX_POINTS` points). Each row's sums
        are the same whatever the split: so are the results (tested).
    steps : int, default AGG_STEPS (8)
        Number of wide fits (a model's config ``scale_steps``). The fits and
        per-fit numbers of a smaller ``steps`` are the first ones of a larger.
    context : int, default 0
        Neighbours of the agreement features (a model's config
        ``scale_context``, at most ``AGG_K``); ``0``: none. With ``context``
        the fits are described at every point, whatever ``at``. The other
        features do not depend on it.
    small : sequence of int, default ()
        Sizes of the plane fits after the wide ones (a model's config
        ``scale_small``), each from 3 to ``AGG_K``. The fits before them and
        those fits' own numbers are the same with or without them
        (:func:`feature_columns`).

    Returns
    -------
    normals : ndarray, shape (B, S, 3), float64
        Unit normal of each fit (S = :func:`n_scales` of ``steps`` and ``small``), on the reference's side.
    features : ndarray, shape (B, n_features(S)), float32
    """
    from concurrent.futures import ThreadPoolExecutor

    steps, context = int(steps), int(context)
    if steps < 1:
        raise ValueError(f"steps must be at least 1; got {steps}")
    if not 0 <= context <= AGG_K:
        raise ValueError(f"context must be between 0 and {AGG_K}; got {context}")
    small = tuple(int(k) for k in small)
    if any(not 3 <= k <= AGG_K for k in small):
        raise ValueError(f"small fits need between 3 and {AGG_K} points each; got {list(small)}")
    n = len(points)
    at = np.arange(n) if at is None else np.asarray(at, dtype=np.int64)
    wanted = at
    if context:  # the neighbours' normals are needed: describe every point, keep the wanted rows at the end
        at = np.arange(n)
    tree = cKDTree(points) if tree is None else tree
    # at most one thread per block of rows; one above THREADS_MAX_POINTS (their heaps add to a large tile's peak)
    threads = 1 if n > THREADS_MAX_POINTS else max(1, min(_threads(workers), -(-n // int(chunk))))
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    try:
        return _fits(points, reference, tree, int(chunk), workers, at, wanted, steps, context, noise, pool, threads,
                     small)
    finally:
        if pool is not None:
            pool.shutdown()


def _each(pool, fn, items) -> None:
    """``fn(item)`` for every item: here in order without a ``pool``, else on its threads."""
    if pool is None:
        for item in items:
            fn(item)
    else:
        list(pool.map(fn, items))


def _threads(workers: int) -> int:
    """``workers`` threads, or (``-1``) as many as the cores this process may use."""
    if int(workers) > 0:
        return int(workers)
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class _Adjacency:
    """Sums over each point's ``k`` nearest as a sparse product, in row blocks that ``pool``'s threads compute side
    by side (scipy releases the GIL; each row's sum is the same either way). ``graph`` is a list of blocks of
    rows of the neighbour lists, ``rows`` their ranges: each block's matrix uses its array as is (no copy where
    ``k`` is all its columns), and all share one block's worth of ones as their entries."""

    def __init__(self, graph: list, rows: list, k: int, n: int, pool):
        from scipy.sparse import csr_matrix

        ones = np.ones(max(r1 - r0 for r0, r1 in rows) * k)
        self.rows, self.n, self.pool = rows, n, pool
        self.blocks = [csr_matrix((ones[: (r1 - r0) * k], g[:, :k].ravel(), np.arange(0, (r1 - r0) * k + 1, k)),
                                  shape=(r1 - r0, n)) for g, (r0, r1) in zip(graph, rows)]

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        out = np.empty((self.n, x.shape[1]))

        def one(i):
            r0, r1 = self.rows[i]
            out[r0:r1] = self.blocks[i] @ x

        _each(self.pool, one, range(len(self.blocks)))
        return out


def _fits(points, reference, tree, chunk, workers, at, wanted, steps, context, noise, pool, threads, small):
    """:func:`multiscale_fits` on checked arguments; ``pool`` (or ``None``) has ``threads``. The neighbour graph
    lives here only, so that it is freed as soon as it is no longer needed."""
    n = len(points)
    ks = [min(k, n) for k in BALL_KS]
    ks_small = [min(k, n) for k in small]
    kg = min(AGG_K, n)
    kq = max(kg, ks[-1])
    x = points - points.mean(axis=0)
    rows = [(c0, min(c0 + chunk, n)) for c0 in range(0, n, chunk)]  # the graph's blocks, one per query
    graph = [tree.query(points[r0:r1], k=kq, workers=workers)[1].reshape(-1, kq).astype(np.int32) for r0, r1 in rows]
    if pool is None:  # one thread: one block (many small products on one thread were 20 % slower at 500K points)
        graph, rows = [np.concatenate(graph)], [(0, n)]
    # per point: 1, x, x x^T (about the cloud's mean); sums over neighbourhoods are sparse products
    raw = np.concatenate([np.ones((n, 1)), x, np.stack([x[:, i] * x[:, j] for i, j in _PAIRS], 1)], 1)

    def adjacency(k):
        return _Adjacency(graph, rows, k, n, pool)

    s_n = len(ks) + steps + len(ks_small)
    nrm = np.empty((len(at), s_n, 3))
    feats = np.empty((len(at), n_features(s_n, context)), np.float32)
    per = feats[:, : s_n * FEATURES_PER_SCALE].reshape(len(at), s_n, FEATURES_PER_SCALE)  # a view
    tr = np.empty((len(at), s_n))
    size = np.log(np.asarray([k / ks[0] for k in ks] + [2.0 + s for s in range(steps)]
                             + [k / ks[0] for k in ks_small]))

    def describe(j, moments):  # one fit's moments (B, 10) at the queries -> its normal and numbers
        step = max(1, min(_ROWS // threads, -(-len(at) // threads)))  # the threads' temporaries: _ROWS rows

        def one(c0):
            describe_rows(j, slice(c0, c0 + step), moments[c0: c0 + step])

        _each(pool, one, range(0, len(at), step))

    def describe_rows(j, rows, m):
        ref, xa = reference[at[rows]], x[at[rows]]
        mean = m[:, 1:4] / m[:, :1]
        cov = m[:, 4:] / m[:, :1] - np.stack([mean[:, i] * mean[:, k] for i, k in _PAIRS], -1)
        ev, v = _smallest_eigen(cov)
        ev = np.clip(ev, 0.0, None)
        # no plane (coincident points: a spread at the rounding level of the raw moments): the reference
        second = (m[:, 4] + m[:, 7] + m[:, 9]) / m[:, 0]
        flat = ~(np.abs(v).sum(axis=1) > 0) | (ev.sum(axis=-1) <= 1e-10 * second)
        v[flat] = ref[flat]
        cos = np.einsum("bi,bi->b", v, ref)
        v = v * np.where(cos < 0, -1.0, 1.0)[:, None]
        t = ev.sum(axis=-1) + 1e-300
        nrm[rows, j], tr[rows, j] = v, t
        per[rows, j, 0], per[rows, j, 1] = ev[:, 0] / t, ev[:, 1] / t
        per[rows, j, 2] = np.abs(np.einsum("bi,bi->b", xa - mean, v)) / np.sqrt(t)
        per[rows, j, 3], per[rows, j, 5] = np.abs(cos), size[j]

    for j, k in enumerate(ks):
        describe(j, (adjacency(k) @ raw)[at])
    a = adjacency(kg)
    cur = a @ raw
    for step in range(steps):
        cur = a @ cur
        describe(len(ks) + step, cur[at])
    cur = a = None
    for j, k in enumerate(ks_small):
        describe(len(ks) + steps + j, (adjacency(k) @ raw)[at])
    raw = None  # free before the features are finished
    if not context:
        graph = None
    per[..., 4] = 0.5 * np.log(tr / tr[:, :1])
    g0 = s_n * FEATURES_PER_SCALE + s_n - 1  # the global feature's column; the agreements before it
    feats[:, s_n * FEATURES_PER_SCALE: g0] = np.einsum("bsi,bsi->bs", nrm[:, 1:], nrm[:, :-1])
    feats[:, g0] = math.log(max(float(noise), 1e-6))
    if not context:
        return nrm, feats
    k = min(context, n)
    near = adjacency(k)
    graph = None
    ctx = feats[:, g0 + 1:].reshape(n, s_n, CONTEXT_FEATURES)  # a view
    for j in range(s_n):  # one fit at a time: all at once would hold 3 * s_n columns per point twice
        mean = (near @ nrm[:, j]) / k  # (N, 3): the fit's normals over the neighbours (all on one side)
        length = np.linalg.norm(mean, axis=1)
        cos = np.einsum("bi,bi->b", nrm[:, j], mean) / np.maximum(length, 1e-12)
        ctx[:, j, 0] = np.log(np.maximum(1.0 - length, 1e-7))  # logs: the informative part is near 1
        ctx[:, j, 1] = np.log(np.maximum(1.0 - cos, 1e-7))
    if len(wanted) == n and np.array_equal(wanted, at):
        return nrm, feats
    return nrm[wanted], feats[wanted]


class ScaleSelector(nn.Module):
    """Weights over ``n_scales`` plane fits and the reference normal from the fits' features
    (:func:`multiscale_fits`); returns unit normals.

    Parameters
    ----------
    n_scales : int
    hidden : int, default 128
    context : int, default 0
        Neighbours of the agreement features (:func:`multiscale_fits`' ``context``); ``0``: none.
    members : int, default 1
        MLPs whose weights are averaged (an ensemble; :func:`ensemble`). With
        one, ``mlp`` is that MLP; with more, a list of them.
    small : sequence of int, default ()
        The sizes of the small fits among the ``n_scales`` (:func:`multiscale_fits`'
        ``small``): the fits are ``len(BALL_KS)`` balls, ``steps`` wide ones
        (the rest) and these.

    The features are standardised with the buffers ``feature_mean`` and
    ``feature_std`` (set from the training data, stored with the weights).
    """

    def __init__(self, n_scales: int, hidden: int = 128, context: int = 0, members: int = 1, small=()):
        super().__init__()
        if int(members) < 1:
            raise ValueError(f"members must be at least 1; got {members}")
        self.n_scales, self.hidden, self.context, self.members = int(n_scales), int(hidden), int(context), int(members)
        self.small = tuple(int(k) for k in small)
        if self.steps < 1:
            raise ValueError(f"n_scales {n_scales} with small fits {list(self.small)} leaves no wide fit")
        f = n_features(n_scales, self.context)
        self.register_buffer("feature_mean", torch.zeros(f))
        self.register_buffer("feature_std", torch.ones(f))

        def mlp():
            return nn.Sequential(nn.Linear(f, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, n_scales + 1))
        self.mlp = mlp() if self.members == 1 else nn.ModuleList([mlp() for _ in range(self.members)])

    @property
    def steps(self) -> int:
        """Number of wide fits (:func:`multiscale_fits`' ``steps``)."""
        return self.n_scales - len(BALL_KS) - len(self.small)

    def weights(self, features: torch.Tensor) -> torch.Tensor:
        """``(B, F)`` features -> ``(B, S + 1)`` weights summing to 1 (the last one: the reference normal's;
        with several members, the mean of theirs)."""
        x = (features - self.feature_mean) / self.feature_std
        if self.members == 1:
            return torch.softmax(self.mlp(x), dim=-1)
        return torch.stack([torch.softmax(m(x), dim=-1) for m in self.mlp]).mean(dim=0)

    def forward(self, normals: torch.Tensor, features: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """``(B, S, 3)`` fit normals on the reference's side, ``(B, F)`` features and the ``(B, 3)`` reference
        normals -> ``(B, 3)`` unit normals (the weighted sum of the S fits and the reference, normalised)."""
        cand = torch.cat([normals, reference[:, None, :]], dim=1)
        n = (self.weights(features)[..., None] * cand).sum(dim=1)
        return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def ensemble(selectors) -> ScaleSelector:
    """One :class:`ScaleSelector` averaging the weights of single-member ``selectors`` trained on the same
    features (the same fits, context and standardisation; each may have its own seed).

    Parameters
    ----------
    selectors : sequence of ScaleSelector
        At least one, each with ``members == 1``, of equal sizes and equal ``feature_mean`` / ``feature_std``.
    """
    sels = list(selectors)
    if not sels or any(s.members != 1 for s in sels):
        raise ValueError(f"ensemble needs one or more single-member selectors; got members "
                         f"{[s.members for s in sels]}")
    first = sels[0]
    for s in sels[1:]:
        if (s.n_scales, s.context, s.hidden, s.small) != (first.n_scales, first.context, first.hidden,
                                                          first.small) or not (
                torch.equal(s.feature_mean, first.feature_mean) and torch.equal(s.feature_std, first.feature_std)):
            raise ValueError("ensemble members must share the fits, the context, the size and the feature "
                             "standardisation (train them on the same data)")
    out = ScaleSelector(first.n_scales, first.hidden, first.context, members=len(sels), small=first.small)
    with torch.no_grad():
        out.feature_mean.copy_(first.feature_mean)
        out.feature_std.copy_(first.feature_std)
        for m, s in zip([out.mlp] if len(sels) == 1 else out.mlp, sels):
            m.load_state_dict(s.mlp.state_dict())
    return out.eval()


def select_scales(points: np.ndarray, init: np.ndarray, selector: ScaleSelector, *, seed: int = 0,
                  tree: cKDTree | None = None, chunk: int = 8192, scan_selector: ScaleSelector | None = None,
                  sensed: np.ndarray | None = None) -> np.ndarray:
    """The selector's normals for a whole cloud: ``(N, 3) float64`` unit, each on ``init``'s side.

    Parameters
    ----------
    points : ndarray, shape (N, 3), float64
        Finite points (validated by the caller).
    init : ndarray, shape (N, 3), float64
        Unit oriented initial normals (the reference; their signs are kept).
    selector : ScaleSelector
    seed : int, default 0
        Seeds the sample of the noise statistic.
    tree : scipy.spatial.cKDTree, optional
        A tree of ``points`` to reuse.
    chunk : int, default 8192
        Points per pass of the selector.
    scan_selector : ScaleSelector, optional
        Used instead of ``selector`` at the points of ``sensed`` (the same
        context and wide fits; it may have fewer, then it reads the first of
        ``selector``'s, :func:`feature_columns`; ``selector``'s output elsewhere
        is what it is without it).
    sensed : ndarray, shape (N,), bool, optional
        The points whose sensor is known; ``None``: none.
    """
    from ..initializer import noise_statistic

    use_scan = scan_selector is not None and sensed is not None and sensed.any()
    if use_scan and ((scan_selector.context, scan_selector.steps) != (selector.context, selector.steps) or
                     scan_selector.small != selector.small[: len(scan_selector.small)]):
        raise ValueError(f"the scan selector's fits (context {scan_selector.context}, {scan_selector.steps} wide, "
                         f"small {list(scan_selector.small)}) must be the first of the selector's (context "
                         f"{selector.context}, {selector.steps} wide, small {list(selector.small)})")
    noise = noise_statistic(np.unique(points, axis=0), seed=seed)
    normals, feats = multiscale_fits(points, init, noise=noise, tree=tree, steps=selector.steps,
                                     context=selector.context, small=selector.small)
    out = np.empty_like(init)
    dtype = next(selector.parameters()).dtype
    device = next(selector.parameters()).device

    def apply(sel, rows, cols=None):  # cols: the columns of sel's features when it has fewer fits (scan selector)
        f = feats[rows] if cols is None else feats[rows][:, cols]
        with torch.inference_mode():
            n = sel(torch.from_numpy(normals[rows, : sel.n_scales]).to(device, dtype),
                    torch.from_numpy(f).to(device, dtype), torch.from_numpy(init[rows]).to(device, dtype))
        return n.double().cpu().numpy()

    for c0 in range(0, len(points), int(chunk)):
        sl = slice(c0, c0 + int(chunk))
        if not (use_scan and sensed[sl].all()):  # a chunk the scan selector takes whole is not computed twice
            out[sl] = apply(selector, sl)
    if use_scan:
        rows = np.flatnonzero(sensed)
        cols = (None if scan_selector.n_scales == selector.n_scales else
                feature_columns(selector.n_scales, scan_selector.n_scales, selector.context))
        for c0 in range(0, len(rows), int(chunk)):
            out[rows[c0: c0 + int(chunk)]] = apply(scan_selector, rows[c0: c0 + int(chunk)], cols)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out


def fit_selector(normals: np.ndarray, features: np.ndarray, reference: np.ndarray, target: np.ndarray, *,
                 hidden: int = 128, steps: int = 8000, batch_size: int = 2048, lr: float = 1e-3,
                 weight_decay: float = 1e-4, seed: int = 0, context: int = 0, loss: str = "cosine",
                 progress: bool = True, small=()) -> ScaleSelector:
    """Train a :class:`ScaleSelector` on sampled queries (unoriented loss).

    Parameters
    ----------
    normals : ndarray, shape (Q, S, 3)
        Fit normals of :func:`multiscale_fits`.
    features : ndarray, shape (Q, n_features(S, context)), float32
    reference : ndarray, shape (Q, 3)
        The initial normals the fits were turned to.
    target : ndarray, shape (Q, 3)
        True normals (unit; their sign does not matter).
    hidden, steps, batch_size, lr, weight_decay : int, int, int, float, float
        Size and AdamW schedule (cosine decay over ``steps``).
    seed : int, default 0
        Seeds the initialisation and the batches: the same seed gives the same selector.
    context : int, default 0
        The features' ``context`` (:func:`multiscale_fits`).
    loss : {"cosine", "angle"}, default "cosine"
        ``1 - |n . t|`` (about half the squared angle for small angles, flat for
        large ones) or the squared unoriented angle in radians (what an RMSE of
        angles measures).
    progress : bool, default True
        A tqdm bar.
    small : sequence of int, default ()
        The features' small fits (:func:`multiscale_fits`' ``small``), recorded on the selector.
    """
    from tqdm import tqdm

    if loss not in ("cosine", "angle"):
        raise ValueError(f"loss must be 'cosine' or 'angle'; got {loss!r}")
    if not (len(normals) == len(features) == len(reference) == len(target)) or len(normals) == 0:
        raise ValueError(f"normals, features, reference and target need the same positive length; got "
                         f"{len(normals)}, {len(features)}, {len(reference)}, {len(target)}")
    gen = torch.Generator().manual_seed(int(seed))
    torch.manual_seed(int(seed))
    n, f, r, t = (torch.as_tensor(np.asarray(a), dtype=torch.float32) for a in (normals, features, reference, target))
    if f.shape[1] != n_features(n.shape[1], context):
        raise ValueError(f"features have {f.shape[1]} columns; {n.shape[1]} fits with context {context} need "
                         f"{n_features(n.shape[1], context)}")
    sel = ScaleSelector(n.shape[1], hidden, context, small=small)
    with torch.no_grad():
        sel.feature_mean.copy_(f.mean(0))
        sel.feature_std.copy_(f.std(0).clamp_min(1e-6))
    opt = torch.optim.AdamW(sel.parameters(), lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    sel.train()
    for _ in tqdm(range(int(steps)), desc="scale selector", disable=not progress):
        i = torch.randint(0, len(n), (int(batch_size),), generator=gen)
        cos = (sel(n[i], f[i], r[i]) * t[i]).sum(-1).abs()
        value = ((1.0 - cos) if loss == "cosine" else torch.acos(cos.clamp(max=1.0 - 1e-6)) ** 2).mean()
        opt.zero_grad()
        value.backward()
        opt.step()
        sched.step()
    return sel.eval()
