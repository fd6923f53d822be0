"""Input validation, in one place.

Every public function funnels its geometry through these helpers *before*
anything reaches Open3D, whose crashes (segfaults on NaN, qhull aborts on
degenerate input) cannot be caught from Python.
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_points", "as_normals", "check_spans_plane"]


def as_points(points, *, name: str = "points", min_points: int = 1) -> np.ndarray:
    """Return ``points`` as a C-contiguous ``(N, 3) float64`` array or raise.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Coordinates; any real dtype.
    name : str, default "points"
        Name used in error messages.
    min_points : int, default 1
        Smallest accepted ``N``.

    Raises
    ------
    TypeError
        If the input is not numeric.
    ValueError
        On a wrong shape, too few points, or non-finite coordinates.
    """
    try:
        arr = np.asarray(points)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise TypeError(f"{name} could not be converted to an array: {exc}") from exc
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating)
                                   or np.issubdtype(arr.dtype, np.integer)):
        raise TypeError(f"{name} must be a real numeric array; got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3); got shape {arr.shape}")
    n = arr.shape[0]
    if n < min_points:
        raise ValueError(f"{name} has {n} point{'s' if n != 1 else ''}; need at least {min_points}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise ValueError(
            f"{name} has {bad.size} of {n} points with NaN or Inf coordinates "
            f"(first at index {int(bad[0])}); remove them first, e.g. with "
            f"pcd.remove_non_finite_points()")
    return arr


def as_normals(normals, n: int, *, name: str = "normals") -> np.ndarray:
    """Return ``normals`` as ``(n, 3) float64`` unit vectors or raise.

    Zero-length, NaN or Inf normals are rejected with the count and first
    index, because they carry no direction to refine.
    """
    arr = as_points(normals, name=name, min_points=0)
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows; the cloud has {n} points")
    length = np.linalg.norm(arr, axis=1)
    bad = np.flatnonzero(length < 1e-12)
    if bad.size:
        raise ValueError(f"{name} has {bad.size} of {n} zero-length vectors "
                         f"(first at index {int(bad[0])})")
    return arr / length[:, None]


def check_spans_plane(points: np.ndarray, *, name: str = "points") -> None:
    """Raise if ``points`` do not span a plane (all identical or collinear).

    Normals are undefined for such clouds; a clear error beats an
    arbitrary answer.
    """
    centred = points - points.mean(axis=0)
    scale = np.abs(centred).max() if centred.size else 0.0
    if scale == 0.0:
        raise ValueError(f"{name}: all {points.shape[0]} points are identical; normals are undefined")
    sv = np.linalg.svd(centred / scale, compute_uv=False)
    if sv.size < 2 or sv[1] <= 1e-9 * sv[0]:
        raise ValueError(f"{name}: the {points.shape[0]} points are collinear "
                         f"(singular values {sv.tolist()}); normals are undefined")
