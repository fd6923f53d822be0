"""Where the sensor was: the ``viewpoint`` argument of the initialiser and the refiner.

``viewpoint`` is one of

- a point ``(3,)``: the sensor's position (a depth frame, a static scan);
- ``(N, 3)``: the position of the sensor that saw each point (merged multi-view scans);
- :class:`Direction`: a sensor far away in that direction; ``"up"`` is ``Direction((0, 0, 1))``
  (airborne LiDAR).

With a viewpoint every output normal faces its sensor: ``n . (s - p) > 0`` for a point ``p`` seen
from ``s``, or ``n . d > 0`` for a direction ``d``, which holds for every surface point a sensor
saw. Without one, closed surfaces are oriented outward, and open surfaces (scans, scenes) facing
the origin when the origin passes the checks of :func:`origin_is_sensor`; otherwise their global
sign is a guess, said by an :class:`OrientationWarning` and by the refiner's confidence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Direction", "OrientationWarning", "face", "origin_is_sensor", "read_viewpoint"]


@dataclass(frozen=True)
class Direction:
    """A sensor far away in ``vector``'s direction (unnormalised is fine): ``Direction((0, 0, 1))`` is above."""

    vector: tuple

    def __post_init__(self):
        try:
            v = np.asarray(self.vector, dtype=np.float64)
        except (TypeError, ValueError):
            v = None
        if v is None or v.shape != (3,) or not np.isfinite(v).all() or not np.any(v):
            hint = " (viewpoint='up' is the string form of Direction((0, 0, 1)))"
            hint = hint if isinstance(self.vector, str) else ""
            raise ValueError(f"Direction needs a finite, non-zero 3-vector; got {self.vector!r}{hint}")
        object.__setattr__(self, "vector", tuple(float(x) for x in v))


def face(normals: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """``normals (N, 3)`` with each row flipped where it points away from ``toward (N, 3)`` (``n . t < 0``)."""
    return normals * np.where(np.einsum("ij,ij->i", normals, toward) < 0, -1.0, 1.0)[:, None]


class OrientationWarning(UserWarning):
    """The global sign of some normals is a guess (open surfaces, no viewpoint, origin not the sensor)."""


#: the origin is taken as the sensor when at least this (area-weighted) fraction of the points lies on
#: its component's majority side as seen from the origin (a sensor sees each surface from one side;
#: per component, so a component's global sign does not matter) ...
ONE_SIDED = 0.75
#: ... and the points lie within this angle (95th percentile, degrees) of their mean direction seen
#: from the origin (a camera's field of view; a panoramic scan all around its scanner does not pass:
#: an object stored around its own centre looks the same from there) ...
CAMERA_HALF_ANGLE = 55.0
#: ... and the origin is no farther from their centroid than this many times their diagonal
#: (survey coordinates put the origin far away) ...
MAX_DISTANCE = 10.0
#: ... and at least this share of the points is seen more than MIN_INCIDENCE_DEG away from grazing
#: (a plane through the origin is seen edge-on: no side)
MIN_INCIDENCE_DEG = 10.0
MIN_NOT_GRAZING = 0.75


def origin_is_sensor(points: np.ndarray, normals: np.ndarray, area: np.ndarray, label: np.ndarray,
                     origin: np.ndarray | None = None, *, panoramic: bool = False) -> tuple[bool, dict]:
    """Whether ``origin`` (default 0) passes as the sensor of a cloud stored in its frame.

    A cloud stored in its sensor's frame (depth frames, scanner exports) is seen from the origin. That
    is taken as true only when four checks pass: (0) the origin sees the surfaces, not their edges: at
    least :data:`MIN_NOT_GRAZING` of the area more than :data:`MIN_INCIDENCE_DEG` from grazing;
    (1) one-sided: within each connected component (``label``; the initialiser passes the regions of each
    component whose signs agree, so that ragged MST signs do not count as two sides), the consistently oriented
    ``normals`` of those points mostly face the origin or mostly face away (a sensor sees a surface from one
    side), at least :data:`ONE_SIDED` of the area; (2) a field of
    view: the points lie in a cone of at most :data:`CAMERA_HALF_ANGLE` around their mean direction;
    (3) near: the origin is within :data:`MAX_DISTANCE` diagonals of the centroid. A closed object seen
    from outside mostly fails (1) (its far side faces away; the initialiser never applies the rule to a
    closed component, whatever this says), a merged scan of an object stored around its own
    centre fails (2), a survey tile fails (3). Not told apart: one view of a convex object stored around
    its own centre passes (from there its visible cap is one-sided and narrow) and is then turned
    inward; give such views their viewpoint (BENCHMARKS.md section 7 counts how often this happens).

    ``panoramic=True`` drops check (2): a spinning LiDAR or a terrestrial scanner's station sees all around it
    (the initialiser passes it for clouds with scanlines, :func:`ocmg_o3d.initializer.widen_k`, and for clouds
    whose spacing grows with the range from the origin, :func:`ocmg_o3d.initializer.origin_sampling`).

    Returns
    -------
    ok : bool
    stats : dict
        ``not_grazing``, ``one_sided``, ``half_angle_95`` (degrees), ``mean_direction`` (length),
        ``distance`` (in diagonals): the numbers the checks used.
    """
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    rel = points - o
    dist = np.linalg.norm(rel, axis=1)
    diag = float(np.linalg.norm(np.ptp(points, axis=0))) or 1.0
    w = area / area.sum()
    u = rel / np.maximum(dist, np.finfo(float).tiny)[:, None]
    cos = -np.einsum("ij,ij->i", normals, u)
    # a sensor sees surfaces, not their edges: the share of points seen at grazing incidence (within
    # MIN_INCIDENCE_DEG of it, where the side is undecided) must be small
    seen = np.abs(cos) >= np.sin(np.radians(MIN_INCIDENCE_DEG))
    not_grazing = float(w[seen].sum())
    facing = (cos > 0).astype(np.float64)
    n_lab = int(label.max()) + 1
    ws = w * seen
    wsum = np.bincount(label, weights=ws, minlength=n_lab)
    fsum = np.bincount(label, weights=ws * facing, minlength=n_lab)
    one_sided = float(np.maximum(fsum, wsum - fsum).sum() / max(not_grazing, np.finfo(float).tiny))
    m = (u * w[:, None]).sum(axis=0)
    m_len = float(np.linalg.norm(m))
    half = float(np.percentile(np.degrees(np.arccos(np.clip(u @ (m / (m_len or 1.0)), -1, 1))), 95))
    distance = float(np.linalg.norm((points * w[:, None]).sum(axis=0) - o)) / diag
    ok = (one_sided >= ONE_SIDED and (panoramic or half <= CAMERA_HALF_ANGLE) and distance <= MAX_DISTANCE
          and not_grazing >= MIN_NOT_GRAZING)
    return ok, {"one_sided": one_sided, "half_angle_95": half, "mean_direction": m_len, "distance": distance,
                "not_grazing": not_grazing}


def read_viewpoint(path, *, default_is_sensor: bool = False) -> np.ndarray | None:
    """The sensor position a file records, ``(3,) float64``, or ``None``.

    Reads the ``VIEWPOINT tx ty tz qw qx qy qz`` line of a PCD header (Open3D's reader drops it;
    :func:`ocmg_o3d.cloud_io.pcd_layout`); the position is ``(tx, ty, tz)`` (the rotation does not move
    the sensor). The default line ``0 0 0 1 0 0 0`` is what PCL and Open3D write when they know no
    sensor (Open3D writes it into every PCD), so it is not taken as one unless ``default_is_sensor``:
    such a cloud is oriented by the rules for clouds without a viewpoint (which take the origin as the
    sensor when it passes as one). Other formats, or no VIEWPOINT line: ``None``.

    Raises
    ------
    FileNotFoundError
        ``path`` is not a file.
    ValueError
        A malformed VIEWPOINT line.
    """
    from pathlib import Path

    from .cloud_io import DEFAULT_PCD_VIEWPOINT, pcd_layout

    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such file" + (" (a folder)" if Path(path).is_dir() else ""))
    layout = pcd_layout(path)
    if layout is None or layout["viewpoint"] is None:
        return None
    vals = np.asarray(layout["viewpoint"], dtype=np.float64)
    if not default_is_sensor and np.allclose(vals, DEFAULT_PCD_VIEWPOINT):
        return None
    return vals[:3]
