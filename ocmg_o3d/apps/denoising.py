"""Normal-guided point cloud denoising (Lu et al. 2020, the update used by the paper).

Each iteration moves every point by

    p_i <- p_i + 1 / (3 |S_i|) * sum_{j in S_i} (n_j n_j^T + n_i n_i^T) (p_j - p_i)

over its ``k`` nearest neighbours ``S_i`` (recomputed each iteration): only
the normal components of the offsets count, so points slide onto the
surface the normals describe and sharp edges are kept. The authors' code
uses 15 neighbours and 15 iterations.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .._validation import as_normals, as_points, check_seed, is_integral

__all__ = ["denoise_points", "denoise"]


def denoise_points(points, normals, *, iterations: int = 15, k: int = 15) -> np.ndarray:
    """Array core of :func:`denoise`: ``(N, 3)`` points and unit normals -> ``(N, 3) float64`` points."""
    pts = as_points(points, min_points=2)
    nrm = as_normals(normals, len(pts))
    if not is_integral(iterations) or iterations < 0:
        raise ValueError(f"iterations must be a non-negative integer; got {iterations!r}")
    if not is_integral(k) or k < 1:
        raise ValueError(f"k must be a positive integer; got {k!r}")
    k = int(min(k, len(pts) - 1))
    # work recentred so survey offsets keep their precision
    centre = pts.mean(axis=0)
    p = pts - centre
    for _ in range(int(iterations)):
        _, nb = cKDTree(p).query(p, k=k + 1)
        nb = nb[:, 1:]
        d = p[nb] - p[:, None, :]                                    # (N, k, 3)
        nj = nrm[nb]
        step = (np.einsum("nkc,nkc->nk", nj, d)[:, :, None] * nj
                + np.einsum("nc,nkc->nk", nrm, d)[:, :, None] * nrm[:, None, :])
        p = p + step.sum(axis=1) / (3.0 * k)
    return p + centre


def denoise(pcd, *, normals=None, iterations: int = 15, k: int = 15, renormal: bool = False, seed: int = 0):
    """Denoise a cloud along its normals.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud, open3d.t.geometry.PointCloud or ndarray (N, 3)
    normals : ndarray (N, 3), optional
        Guiding normals (orientation does not matter to the update); default:
        the cloud's own normals, else the data-driven initial normals.
    iterations : int, default 15
    k : int, default 15
    renormal : bool, default False
        Recompute normals on the denoised points with the initialiser (the
        pipeline normals -> denoise -> normals).
    seed : int, default 0
        A non-negative integer; seeds the initial normals when they are estimated.

    Returns
    -------
    Same type as ``pcd``
        A new cloud with the same number and order of points, moved; it
        carries the guiding normals, or the recomputed ones with ``renormal``.
        For an array input, the ``(N, 3)`` moved points.
    """
    from .._o3d import cloud_normals, cloud_points, with_normals
    from ..initializer import estimate_initial_normals

    seed = check_seed(seed)
    pts = cloud_points(pcd, min_points=3)
    if normals is None:
        normals = cloud_normals(pcd)
        if normals is None:
            normals = estimate_initial_normals(pts, seed=seed)
    moved = denoise_points(pts, normals, iterations=iterations, k=k)
    if isinstance(pcd, np.ndarray):
        return moved
    out_normals = estimate_initial_normals(moved, seed=seed) if renormal else as_normals(normals, len(pts))
    return with_normals(_moved_copy(pcd, moved), out_normals)


def _moved_copy(pcd, moved: np.ndarray):
    import open3d as o3d

    if isinstance(pcd, o3d.geometry.PointCloud):
        out = o3d.geometry.PointCloud(pcd)
        out.points = o3d.utility.Vector3dVector(moved)
        return out
    out = pcd.clone()
    dtype = out.point.positions.dtype
    out.point.positions = o3d.core.Tensor(moved).to(dtype)
    return out
