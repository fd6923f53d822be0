"""Poisson check of oriented normals' signs (array core; a step of the initialiser, on by default).

Hoppe's MST propagates a sign from neighbour to neighbour, so one wrong step
(a wall thinner than the neighbourhood, two sheets close together) reverses
everything behind it. A screened Poisson surface is a global fit: started
from normals that are right on most of the surface, a few iterations of
iPSR (Hou et al. 2022; :mod:`ocmg_o3d.eval.ipsr`) turn it into a closed
surface whose faces are oriented by the majority. This module runs those
iterations on a seeded subsample, then lets every point of the full cloud
compare its normal with the area-weighted normal of the final surface's
faces that have it among their nearest points: a cosine in ``[-1, 1]``, its
*vote*. Points whose vote is below ``-min_vote`` are reversed.

A few iterations fix a reversed region from its rim inward, not all of it;
the initialiser therefore runs its region-wise sign repair
(:func:`ocmg_o3d.initializer.repair_signs`) after this check, which flips
the rest of such a region. It assumes a closed surface (Poisson closes
every surface it fits), so the initialiser applies it only to clouds whose
components all enclose a volume, and only at low noise (where the subsample
still resolves thin walls).

At medium and high noise the refiner checks its own output instead
(:func:`refined_signs`): the initialiser's check is gated off there, and the
refined directions make a better surface than the initial ones. That check
uses a coarser octree and one iteration, and no sign repair follows it.

Most clouds have nothing to fix: when the first surface, the one the given
normals make, agrees with all but a few sample points (fewer than
:data:`MIN_AGAINST`), the iterations are skipped and the check costs one
Poisson solve (BENCHMARKS.md sections 4g and 5).
"""

from __future__ import annotations

import numpy as np

__all__ = ["poisson_votes", "poisson_signs", "refined_signs", "face_normals_at_points", "poisson_mesh", "surface_step",
           "count_against",
           "converged_step", "unit_frame"]

#: subsample the Poisson iterations run on, their octree depth and number, and the vote below which a
#: sign is reversed (calibrated on the train split: BENCHMARKS.md section 4)
N_SAMPLE = 20_000
DEPTH = 8
MAX_ITER = 4
MIN_VOTE = 0.3
#: the iterations start only when at least this many sample points' normals vote below ``-MIN_VOTE`` against the
#: first surface (on the train split the 6 clouds with 1-4 such points of 20,000 came out the same without the
#: iterations, whose two to four more solves cost 9-13 s there; the two with 6 lost 0.16 and 0.44 deg oriented
#: without them: BENCHMARKS.md section 5)
MIN_AGAINST = 5
#: the refiner's check of its own output on noisy closed clouds (where the initialiser's check is gated off):
#: a coarser surface, one iteration, no sign repair after it (on the train split's 56 med / high clouds: mean
#: oriented RMSE 26.73 -> 25.91, none worse than the refiner alone by more than 0.17 deg; BENCHMARKS.md 4j)
REFINED_DEPTH = 6
REFINED_MAX_ITER = 1


def poisson_mesh(points: np.ndarray, normals: np.ndarray, *, depth: int, point_weight: float = 2.0,
                 n_threads: int = 1):
    """Screened Poisson surface of oriented points (Open3D): ``(vertices (V, 3), triangles (F, 3))``."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pc, depth=int(depth), point_weight=float(point_weight), n_threads=int(n_threads))
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def face_normals_at_points(vertices: np.ndarray, triangles: np.ndarray, tree, n: int, *, k: int = 10):
    """Per point, the sum of the area-weighted normals of the faces that have it among their ``k`` nearest.

    Parameters
    ----------
    vertices : ndarray (V, 3); triangles : ndarray (F, 3) int
        A triangle mesh.
    tree : scipy.spatial.cKDTree
        Over the ``n`` points.
    n : int
    k : int, default 10

    Returns
    -------
    ndarray, shape (n, 3), float64
        Not normalised; zero rows for points no face chose.
    """
    acc = np.zeros((n, 3))
    if len(triangles) == 0:
        return acc
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    cross = np.cross(b - a, c - a)  # |cross| = 2 area; direction: the face normal
    _, nearest = tree.query((a + b + c) / 3.0, k=min(int(k), n), workers=-1)
    nearest = np.asarray(nearest).reshape(len(triangles), -1)
    for j in range(nearest.shape[1]):
        np.add.at(acc, nearest[:, j], cross)
    return acc


#: iPSR's stopping tolerance (degrees; :func:`ocmg_o3d.eval.ipsr.ipsr_normals`' default), see :func:`converged_step`
TOL_DEG = 10.0


def unit_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(q, centre, scale)``: ``q = (points - centre) / scale`` centred on the bounding box, unit diagonal.

    Poisson runs in this frame, so that survey offsets keep their digits.
    """
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    scale = float(np.linalg.norm(np.ptp(points, axis=0)))
    return (points - centre) / scale, centre, scale


def surface_step(points: np.ndarray, normals: np.ndarray, tree, *, depth: int, k: int = 10,
                 point_weight: float = 2.0, n_threads: int = 1):
    """One iPSR iteration: the Poisson surface of the oriented points, and the normals it gives them.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3), float64
        Points (best in a unit frame, :func:`unit_frame`) and their current unit normals.
    tree : scipy.spatial.cKDTree
        Over ``points``.
    depth, k, point_weight, n_threads
        As in :func:`ocmg_o3d.eval.ipsr.ipsr_normals`.

    Returns
    -------
    vertices : ndarray (V, 3); triangles : ndarray (F, 3)
        The surface.
    new : ndarray (N, 3) float64 or None
        Each point's area-weighted mean normal of the faces that have it among their ``k`` nearest, its
        current normal where no face chose it; None when the surface is empty.
    """
    v, f = poisson_mesh(points, normals, depth=depth, point_weight=point_weight, n_threads=n_threads)
    if len(f) == 0:
        return v, f, None
    acc = face_normals_at_points(v, f, tree, len(points), k=k)
    norm = np.linalg.norm(acc, axis=1)
    new = normals.copy()
    got = norm > 0
    new[got] = acc[got] / norm[got, None]
    return v, f, new


def converged_step(old: np.ndarray, new: np.ndarray, tol_deg: float) -> bool:
    """iPSR's stop: the mean angle change of the 0.1 % most-changed normals is below ``tol_deg``."""
    change = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", new, old), -1.0, 1.0)))
    top = max(1, int(round(0.001 * len(old))))
    return bool(np.sort(change)[-top:].mean() < tol_deg)


def count_against(fitted: np.ndarray, given: np.ndarray, min_vote: float = MIN_VOTE) -> int:
    """How many rows of ``given`` a surface's normals ``fitted`` contradict firmly (cosine below ``-min_vote``).

    Both ``(M, 3)`` float64 unit normals at the same points; with the first surface's normals this is what starts
    :func:`poisson_votes`' iterations (at least ``min_against`` of them).
    """
    return int(np.count_nonzero(np.einsum("ij,ij->i", fitted, given) < -float(min_vote)))


def poisson_votes(points: np.ndarray, normals: np.ndarray, *, n_sample: int = N_SAMPLE, depth: int = DEPTH,
                  max_iter: int = MAX_ITER, min_vote: float = MIN_VOTE, seed: int = 0, tree=None,
                  iter_depth: int | None = None, min_against: int = MIN_AGAINST) -> np.ndarray:
    """Each point's agreement with a Poisson surface fitted from the normals (see the module docstring).

    The first surface is the one the given normals make. When fewer than ``min_against`` sample points'
    votes against it are below ``-min_vote`` the normals agree with their own surface: no further iteration
    runs, and the votes are taken against that surface (on the train split, all 80 of 112 clouds where no
    sample point's vote was below it were clouds the full iterations changed nothing on, and the 6 with 1-4
    such points came out the same without them: BENCHMARKS.md sections 4g and 5).

    Parameters
    ----------
    points : ndarray, shape (N, 3), float64
        Finite, spanning a volume; best in a unit frame (the octree spans the bounding box).
    normals : ndarray, shape (N, 3), float64
        Unit normals, oriented.
    n_sample : int, default 20000
        Points (drawn without replacement, seeded) the Poisson iterations run on.
    depth : int, default 8
        Octree depth of the Poisson solves.
    max_iter : int, default 4
        iPSR iterations on the sample (it may stop earlier, at its own tolerance).
    min_vote : float, default :data:`MIN_VOTE`
        The early stop above: iterate only if a sample point's vote is below ``-min_vote``.
    seed : int, default 0
        Seeds the sample.
    tree : scipy.spatial.cKDTree, optional
        Over ``points``, if already built.
    iter_depth : int, optional
        Octree depth of the iterations after the first solve; default ``depth``. The first surface (the early
        stop's) and the last (the votes') are solved at ``depth``. (Shallower iterations were measured and not
        taken: BENCHMARKS.md section 5.)
    min_against : int, default :data:`MIN_AGAINST`
        Sample points whose vote against the first surface is below ``-min_vote`` that it takes to iterate;
        1 iterates on any such point.

    Returns
    -------
    ndarray, shape (N,), float64
        Cosine between each normal and the surface's normal there, in [-1, 1]; 0 for points no face chose.
    """
    from scipy.spatial import cKDTree

    from .eval.ipsr import ipsr_normals

    n = len(points)
    sub = np.sort(np.random.default_rng(seed).choice(n, size=min(int(n_sample), n), replace=False))
    p, given = points[sub], normals[sub]
    q, centre, scale = unit_frame(p)  # the frame ipsr_normals works in: the same arithmetic as its first step
    v, f, first = surface_step(q, given, cKDTree(q), depth=int(depth))
    v = v * scale + centre
    against = 0 if first is None else count_against(first, given, min_vote)
    if int(max_iter) > 0 and against >= max(1, int(min_against)):
        # what ipsr_normals(max_iter=max_iter) from the given normals does, its first iteration reused
        fitted = first
        if int(max_iter) > 1 and not converged_step(given, first, TOL_DEG):
            fitted = ipsr_normals(p, init=first, max_iter=int(max_iter) - 1,
                                  depth=int(depth if iter_depth is None else iter_depth))
        v, f = poisson_mesh(p, fitted, depth=depth)
    acc = face_normals_at_points(v, f, cKDTree(points) if tree is None else tree, n)
    length = np.linalg.norm(acc, axis=1)
    return np.where(length > 0, np.einsum("ij,ij->i", acc, normals) / np.maximum(length, np.finfo(float).tiny),
                    0.0)


def poisson_signs(points: np.ndarray, normals: np.ndarray, *, min_vote: float = MIN_VOTE, **kw) -> np.ndarray:
    """Per-point signs (+1 / -1) from :func:`poisson_votes`: -1 where the vote is below ``-min_vote``.

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3), float64
    min_vote : float, default :data:`MIN_VOTE`
        In [0, 1); larger reverses fewer, surer points.
    **kw
        Passed to :func:`poisson_votes` (``n_sample``, ``depth``, ``max_iter``, ``seed``, ``tree``, ``iter_depth``,
        ``min_against``).

    Returns
    -------
    ndarray, shape (N,), float64
    """
    return np.where(poisson_votes(points, normals, min_vote=min_vote, **kw) < -float(min_vote), -1.0, 1.0)


def refined_signs(points: np.ndarray, normals: np.ndarray, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Signs of refined normals on a noisy closed cloud, checked against a coarse Poisson surface.

    :func:`poisson_votes` at :data:`REFINED_DEPTH` with :data:`REFINED_MAX_ITER` iteration on a seeded
    :data:`N_SAMPLE`-point sample, in the points' unit frame (:func:`unit_frame`); no sign repair follows
    (at med / high noise the repair's neighbour pairs no longer tell along-surface from across).

    Parameters
    ----------
    points : ndarray, shape (N, 3), float64
    normals : ndarray, shape (N, 3), float64
        Unit normals, oriented.
    seed : int, default 0
        Seeds the sample.

    Returns
    -------
    signs : ndarray, shape (N,), float64
        +1 / -1: -1 where the vote is below ``-MIN_VOTE``.
    votes : ndarray, shape (N,), float64
        The votes (cosines in [-1, 1], 0 where no face chose the point).
    """
    q = unit_frame(points)[0]
    # (any point against the first surface solves again, as this check was calibrated in section 4j)
    votes = poisson_votes(q, normals, depth=REFINED_DEPTH, max_iter=REFINED_MAX_ITER, seed=seed, min_against=1)
    return np.where(votes < -MIN_VOTE, -1.0, 1.0), votes
