"""Jet fitting, a benchmark peer: CGAL's default normal pipeline without CGAL.

CGAL's ``jet_estimate_normals`` + ``mst_orient_normals`` (Cazals and Pouget,
"Estimating differential quantities using polynomial fitting of osculating
jets", SGP 2003) fits, at every point, a height function of degree 2 (a
*jet*) to its ``k`` nearest neighbours in their PCA frame by least squares
and takes the normal of the fitted surface at the point; signs then come from
a minimum spanning tree. Here the fit is written from that description (CGAL
is not a dependency) and the orientation is Open3D's
``orient_normals_consistent_tangent_plane``, as for the ``o3d-k<K>`` rows.

Differences from CGAL, named: the fit's frame is the PCA frame of the
neighbours centred on their mean, the height function is expanded about
the query point, and its coordinates are scaled by their RMS radius (CGAL
scales by the largest one); the monomials are weighted equally (CGAL too).
"""

from __future__ import annotations

import numpy as np

__all__ = ["jet_normals"]


def _monomials(u: np.ndarray, v: np.ndarray, degree: int) -> np.ndarray:
    cols = [u ** (d - j) * v ** j for d in range(degree + 1) for j in range(d + 1)]
    return np.stack(cols, axis=-1)


def jet_normals(points, k: int = 18, *, degree: int = 2, at=None, chunk: int = 20_000) -> np.ndarray:
    """Unoriented normals of osculating jets fitted to ``k`` neighbours.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Finite coordinates, at least ``k`` points.
    k : int, default 18
        Neighbours per fit, the point itself included (CGAL's examples use 18).
    degree : {1, 2, 3, 4}, default 2
        Degree of the fitted height function; 1 is a plane (PCA-like).
    at : array_like of int, optional
        Indices of the points to fit at (default: every point); the fits
        use neighbours from the whole cloud.
    chunk : int, default 20000
        Points fitted per vectorised batch (memory ``chunk * k * monomials``).

    Returns
    -------
    ndarray, shape (N, 3) or (len(at), 3), float64
        Unit normals, sign arbitrary.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points has shape {p.shape}; need (N, 3)")
    if degree not in (1, 2, 3, 4):
        raise ValueError(f"degree is {degree}; need 1, 2, 3 or 4")
    n_mono = (degree + 1) * (degree + 2) // 2
    if k < n_mono or k > len(p):
        raise ValueError(f"k is {k}; a degree-{degree} jet needs {n_mono} <= k <= {len(p)} points")
    if not np.isfinite(p).all():
        raise ValueError("points has NaN or Inf coordinates")
    idx = np.arange(len(p)) if at is None else np.asarray(at, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= len(p)):
        raise ValueError(f"at has indices outside [0, {len(p)})")
    tree = cKDTree(p)
    out = np.empty((len(idx), 3))
    for s in range(0, len(idx), chunk):
        rows = np.arange(s, min(s + chunk, len(idx)))
        q = idx[rows]
        _, nb = tree.query(p[q], k=k, workers=-1)
        nbp = p[nb]                                              # (B, k, 3)
        x = nbp - nbp.mean(axis=1, keepdims=True)
        _, vec = np.linalg.eigh(np.einsum("bki,bkj->bij", x, x))  # columns: ascending eigenvalues
        local = np.einsum("bki,bij->bkj", nbp - p[q][:, None, :], vec)
        h, v, u = local[..., 0], local[..., 1], local[..., 2]    # height along the PCA normal
        scale = np.sqrt((u ** 2 + v ** 2).mean(axis=1)).clip(min=1e-300)[:, None]
        a = _monomials(u / scale, v / scale, degree)              # (B, k, n_mono)
        ata = np.einsum("bki,bkj->bij", a, a) + 1e-12 * np.eye(n_mono)
        coef = np.linalg.solve(ata, np.einsum("bki,bk->bi", a, h)[..., None])[..., 0]
        # gradient at the query (u = v = 0): dh/du = c_u / scale, dh/dv = c_v / scale; c_u is monomial 1, c_v 2
        grad_u, grad_v = coef[:, 1] / scale[:, 0], coef[:, 2] / scale[:, 0]
        n_local = np.stack([np.ones(len(q)), -grad_v, -grad_u], axis=1)
        n = np.einsum("bij,bj->bi", vec, n_local)
        out[rows] = n / np.linalg.norm(n, axis=1, keepdims=True)
    return out
