"""iPSR, a benchmark peer: Iterative Poisson Surface Reconstruction for unoriented points.

Written from the description in Hou, Wang, Yang, Wang, Liu and Tong, "Iterative
Poisson Surface Reconstruction (iPSR) for Unoriented Points", SIGGRAPH 2022
(their code is not used). The normals start random (or from any given ones);
each iteration runs screened Poisson reconstruction (Open3D's
``create_from_point_cloud_poisson``) on the points with the current normals,
then gives every point the area-weighted mean of the normals of the surface's
faces that have it among their ``k`` nearest points; points no face chose keep
their normal. It stops when the mean angle change of the 0.1 % most-changed
points falls below ``tol_deg``, or after ``max_iter`` iterations.

From a random start the global sign is arbitrary (measured: a 5K-point torus
came out all inward); the result is flipped to point outward when the sum of
``(p - c) . n`` (the divergence volume with equal areas) is negative.

Differences from the paper, named: Open3D's Poisson solver instead of the
authors' (screening weight ``point_weight``, default 2 as in PoissonRecon), and the
octree depth chosen from the point count (``depth=None``: 8 below 50K points,
then up to 10) rather than fixed at 10.
"""

from __future__ import annotations

import numpy as np

from ..poisson_check import TOL_DEG

__all__ = ["ipsr_normals"]


def _depth(n: int) -> int:
    return 8 if n < 50_000 else 9 if n < 400_000 else 10


def ipsr_normals(points, *, init=None, k: int = 10, max_iter: int = 30, tol_deg: float = TOL_DEG,
                 depth: int | None = None, point_weight: float = 2.0, n_threads: int = 1, seed: int = 0,
                 return_iterations: bool = False):
    """Oriented normals of an unoriented cloud by iterated Poisson reconstruction.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Finite, N >= 10.
    init : array_like (N, 3), optional
        Starting normals; default random unit vectors (seeded), as in the paper.
    k : int, default 10
        Nearest points each surface face hands its normal to.
    max_iter : int, default 30
    tol_deg : float, default 10.0
        Stop when the mean angle change of the 0.1 % most-changed points is below this.
    depth : int, optional
        Poisson octree depth; default from the point count (see module doc).
    point_weight : float, default 2.0
        Screening weight of the Poisson solve (Open3D's and PoissonRecon's default).
    n_threads : int, default 1
        Threads of the Poisson solve. Open3D's solver is not bitwise
        deterministic on several threads, and iterating amplifies it
        (measured: two runs with the same seed differed by up to 1.1 deg);
        one thread makes the same seed give the same normals.
    seed : int, default 0
        Seeds the random start.
    return_iterations : bool, default False
        Also return how many iterations ran.

    Returns
    -------
    normals : ndarray (N, 3) float64
    iterations : int
        Only with ``return_iterations``.
    """
    from scipy.spatial import cKDTree

    from .._validation import as_normals, as_points, check_spans_plane
    from ..poisson_check import converged_step, surface_step, unit_frame

    pts = as_points(points, min_points=10)
    check_spans_plane(pts)
    n = len(pts)
    if init is None:
        normals = np.random.default_rng(seed).normal(size=(n, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    else:
        normals = as_normals(init, n, name="init").copy()
    q = unit_frame(pts)[0]
    tree = cKDTree(q)
    depth = _depth(n) if depth is None else int(depth)
    it = 0
    for it in range(1, int(max_iter) + 1):
        new = surface_step(q, normals, tree, depth=depth, k=k, point_weight=point_weight, n_threads=n_threads)[2]
        if new is None:
            break
        converged = converged_step(normals, new, tol_deg)
        normals = new
        if converged:
            break
    if init is None and np.einsum("ij,ij->", q - q.mean(axis=0), normals) < 0:
        normals = -normals  # a random start leaves the global sign arbitrary: outward (signed volume > 0)
    return (normals, it) if return_iterations else normals
