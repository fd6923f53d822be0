"""Input validation, in one place.

Every public function funnels its geometry through these helpers *before*
anything reaches Open3D, whose crashes (segfaults on NaN, qhull aborts on
degenerate input) cannot be caught from Python.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["as_points", "as_normals", "check_spans_plane", "check_seed", "is_integral", "is_real"]


def is_real(val) -> bool:
    """Whether ``val`` is a finite real number (a Python or NumPy int of any size, or a finite float; not
    ``bool``, ``None`` or str)."""
    if isinstance(val, (bool, np.bool_)):
        return False
    if isinstance(val, (int, np.integer)):
        return True
    return isinstance(val, (float, np.floating)) and math.isfinite(val)


def is_integral(val) -> bool:
    """Whether ``val`` is a whole number: an int, a NumPy integer or an integral float (``1e6``); not ``bool``."""
    return is_real(val) and (isinstance(val, (int, np.integer)) or float(val).is_integer())


def check_seed(seed, *, name: str = "seed") -> int:
    """``seed`` as a Python int: a non-negative integer (``int`` or a NumPy integer, not ``bool``).

    Raises
    ------
    TypeError
        If ``seed`` is not an integer ("seed must be a non-negative integer; got 1.5 (float)").
    ValueError
        If it is negative.
    """
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{name} must be a non-negative integer; got {seed!r} ({type(seed).__name__})")
    if seed < 0:
        raise ValueError(f"{name} must be a non-negative integer; got {int(seed)}")
    return int(seed)


#: coordinates larger than this are refused: squared distances and second moments overflow float64 near 1e154
MAX_COORDINATE = 1e100
#: a cloud whose bounding box's longest side is shorter than this (and not 0) is refused: squared distances
#: underflow to 0 near 1e-154
MIN_EXTENT = 1e-100


def _unit_rows(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(v / |v|, |v|)`` per row without overflow or underflow in the squares: rows whose largest component
    is outside 1e-150 .. 1e150 are scaled by it first (the others are divided by their norm as they are, bit
    for bit as before); zero rows give zero rows and length 0."""
    m = np.abs(v).max(axis=1)
    plain = (m > 1e-150) & (m < 1e150)
    w = np.where(plain[:, None], v, v / np.where(m > 0, m, 1.0)[:, None])
    r = np.linalg.norm(w, axis=1)
    unit = np.divide(w, r[:, None], out=np.zeros_like(w), where=r[:, None] > 0)
    return unit, np.where(plain, r, r * m)


def as_points(points, *, name: str = "points", min_points: int = 1, geometry: bool = True) -> np.ndarray:
    """Return ``points`` as a C-contiguous ``(N, 3) float64`` array or raise.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Coordinates; any real dtype.
    name : str, default "points"
        Name used in error messages.
    min_points : int, default 1
        Smallest accepted ``N``.
    geometry : bool, default True
        Rows are positions, held to :data:`MAX_COORDINATE` and
        :data:`MIN_EXTENT`; ``False`` for vectors such as normals, whose
        length does not matter.

    Raises
    ------
    TypeError
        If the input is not numeric.
    ValueError
        On a wrong shape, too few points, non-finite coordinates, masked
        entries of a ``numpy.ma`` array, or float32
        (or narrower) coordinates whose rounding at their magnitude exceeds
        5 % of the typical point spacing (survey offsets stored as float32:
        the geometry is already lost, and no normal can be trusted); on
        coordinates beyond :data:`MAX_COORDINATE`, or a bounding box whose
        longest side is below :data:`MIN_EXTENT` but not 0 (the squares of
        distances would overflow or underflow; a uniform scaling of the cloud
        changes no normal).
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
    if np.ma.isMaskedArray(points):  # np.asarray drops the mask and keeps whatever the masked entries hold
        masked = np.flatnonzero(np.ma.getmaskarray(points).any(axis=1))
        if masked.size:
            raise ValueError(f"{name} is a masked array with {masked.size} of {n} rows masked (first at index "
                             f"{int(masked[0])}); drop those rows (or fill them) first")
    narrow = np.issubdtype(arr.dtype, np.floating) and np.finfo(arr.dtype).bits < 64
    src_dtype = arr.dtype
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        if not geometry:
            raise ValueError(f"{name} has {bad.size} of {n} rows with NaN or Inf components "
                             f"(first at index {int(bad[0])})")
        raise ValueError(
            f"{name} has {bad.size} of {n} points with NaN or Inf coordinates "
            f"(first at index {int(bad[0])}); remove them first, e.g. with "
            f"pcd.remove_non_finite_points()")
    big = float(np.abs(arr).max()) if n and geometry else 0.0
    if big > MAX_COORDINATE:
        raise ValueError(f"{name} has coordinates up to {big:.4g}; at most {MAX_COORDINATE:.0e} is supported "
                         "(squared distances overflow): scale the cloud down (a uniform scaling changes no normal)")
    if geometry and n >= 2:
        extent = float(np.ptp(arr, axis=0).max())
        if 0.0 < extent < MIN_EXTENT:
            raise ValueError(f"{name} spans only {extent:.4g} (the longest side of its bounding box); at least "
                             f"{MIN_EXTENT:.0e} is supported (squared distances underflow): scale the cloud up "
                             "(a uniform scaling changes no normal)")
    if narrow and n >= 2:
        _check_precision(arr, src_dtype, name)
    return arr


def _check_precision(arr: np.ndarray, dtype, name: str) -> None:
    """Raise when ``dtype`` rounding at the coordinates' magnitude is coarse against the point spacing."""
    extent = float(np.ptp(arr, axis=0).max())
    if extent == 0.0:
        return
    spacing = extent / np.sqrt(arr.shape[0])  # typical spacing of a surface sample
    ulp = float(np.spacing(dtype.type(np.abs(arr).max())))
    if ulp > 0.05 * spacing:
        raise ValueError(
            f"{name} is {dtype} with coordinates up to {np.abs(arr).max():.4g}: they are rounded to "
            f"steps of {ulp:.3g}, {ulp / spacing:.2g}x the typical point spacing (~{spacing:.3g}); the shape is "
            f"already distorted. Load the coordinates as float64, or subtract an offset before "
            f"converting to {dtype}")


def as_normals(normals, n: int, *, name: str = "normals") -> np.ndarray:
    """Return ``normals`` as ``(n, 3) float64`` unit vectors or raise.

    Zero-length, NaN or Inf normals are rejected with the count and first
    index, because they carry no direction to refine.
    """
    arr = as_points(normals, name=name, min_points=0, geometry=False)
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows; the cloud has {n} points")
    unit, length = _unit_rows(arr)
    bad = np.flatnonzero(length < 1e-12)
    if bad.size:
        raise ValueError(f"{name} has {bad.size} of {n} zero-length vectors "
                         f"(first at index {int(bad[0])})")
    return unit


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


def sensor_positions(viewpoint):
    """Where a viewpoint :func:`as_view_rays` accepted puts the sensors: ``None`` (none given), ``False`` (far away:
    ``"up"`` or a :class:`ocmg_o3d.Direction`), or the position ``(3,)`` or positions ``(N, 3)``, float64."""
    from .viewpoint import Direction

    if viewpoint is None:
        return None
    if isinstance(viewpoint, (str, Direction)):
        return False
    return np.asarray(viewpoint, dtype=np.float64)


def as_view_rays(viewpoint, points: np.ndarray, *, name: str = "viewpoint") -> np.ndarray | None:
    """Per-point directions from each point toward the sensor that saw it, ``(N, 3) float64``, or ``None``.

    Parameters
    ----------
    viewpoint : None, "up", Direction, array_like (3,) or (N, 3)
        ``None``: no sensor known. ``"up"``: a sensor far above (``Direction((0, 0, 1))``). A
        :class:`ocmg_o3d.Direction`: a sensor far away in that direction. A point ``(3,)``: one
        sensor position for all points. ``(N, 3)``: the position of the sensor that saw each point
        (merged multi-view scans).
    points : ndarray (N, 3) float64
        Validated points.

    Raises
    ------
    TypeError, ValueError
        Naming what was received: an unknown string, a wrong shape, non-finite values, a zero
        direction, or points that coincide with their sensor (invalid pixels stored as the origin).
    """
    from .viewpoint import Direction

    if viewpoint is None:
        return None
    n = len(points)
    if isinstance(viewpoint, str):
        if viewpoint != "up":
            raise ValueError(f"{name} must be 'up', a Direction, a point (3,) or one per point (N, 3); "
                             f"got the string {viewpoint!r}")
        viewpoint = Direction((0.0, 0.0, 1.0))
    if isinstance(viewpoint, Direction):
        d = _unit_rows(np.asarray(viewpoint.vector, dtype=np.float64)[None])[0][0]
        return np.broadcast_to(d, (n, 3)).copy()
    try:
        v = np.asarray(viewpoint, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be 'up', a Direction, a point (3,) or one per point (N, 3); "
                        f"got {type(viewpoint).__name__}") from exc
    if v.shape == (3,):
        if not np.isfinite(v).all():
            raise ValueError(f"{name} {v.tolist()} is not finite")
        rays = v[None, :] - points
    elif v.shape == (n, 3):
        bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
        if bad.size:
            raise ValueError(f"{name} has {bad.size} of {n} rows with NaN or Inf (first at index {int(bad[0])})")
        rays = v - points
    else:
        raise ValueError(f"{name} must be a point (3,) or one per point ({n}, 3); got shape {v.shape}")
    unit, length = _unit_rows(rays)
    scale = float(np.abs(points).max()) or 1.0
    bad = np.flatnonzero(length <= 1e-12 * scale)
    if bad.size:
        raise ValueError(f"{bad.size} of {n} points coincide with their {name} (first at index {int(bad[0])}); "
                         "a sensor does not see its own position: invalid pixels stored as the sensor "
                         "position? remove them first")
    return unit
