"""Thin Open3D layer: clouds in, arrays to the core, clouds of the caller's type out."""

from __future__ import annotations

import numpy as np

from ._validation import as_points

__all__ = ["cloud_points", "cloud_normals", "with_normals", "read_cloud"]


def _is_tensor_cloud(pcd) -> bool:
    import open3d as o3d

    return isinstance(pcd, o3d.t.geometry.PointCloud)


def cloud_points(pcd, *, name: str = "pcd", min_points: int = 1) -> np.ndarray:
    """Positions of a legacy or tensor cloud (or an array) as ``(N, 3) float64``.

    Raises
    ------
    TypeError
        For anything that is not a point cloud or an ``(N, 3)`` array.
    ValueError
        Via :func:`ocmg_o3d._validation.as_points` (shape, count, non-finite).
    """
    import open3d as o3d

    if isinstance(pcd, o3d.geometry.PointCloud):
        return as_points(np.asarray(pcd.points), name=name, min_points=min_points)
    if _is_tensor_cloud(pcd):
        if "positions" not in pcd.point:
            raise ValueError(f"{name} (tensor PointCloud) has no 'positions' attribute")
        return as_points(pcd.point.positions.cpu().numpy(), name=name, min_points=min_points)
    if isinstance(pcd, np.ndarray):
        return as_points(pcd, name=name, min_points=min_points)
    raise TypeError(f"{name} must be an open3d.geometry.PointCloud, an open3d.t.geometry.PointCloud "
                    f"or an (N, 3) array; got {type(pcd).__name__}")


def cloud_normals(pcd, name: str = "pcd") -> np.ndarray | None:
    """Normals stored on the cloud as ``(N, 3) float64``, or ``None`` if it has none.

    Raises ``ValueError`` naming both counts where the cloud holds normals for another number of points.
    """
    import open3d as o3d

    if isinstance(pcd, o3d.geometry.PointCloud):
        if len(pcd.normals) and len(pcd.normals) != len(pcd.points):  # has_normals() is False then
            raise ValueError(f"{name} has {len(pcd.normals)} normals for {len(pcd.points)} points")
        return np.asarray(pcd.normals, dtype=np.float64).copy() if pcd.has_normals() else None
    if _is_tensor_cloud(pcd):
        if "normals" not in pcd.point:
            return None
        n = pcd.point.normals.cpu().numpy().astype(np.float64)
        if "positions" in pcd.point and len(n) != len(pcd.point.positions):
            raise ValueError(f"{name} (tensor PointCloud) has {len(n)} normals for {len(pcd.point.positions)} points")
        return n
    return None


def with_normals(pcd, normals: np.ndarray):
    """A new cloud of the caller's type: same points (and other attributes), new normals.

    Legacy clouds keep their points and colours bit for bit; tensor clouds
    keep every attribute and get float64 normals. An ndarray input gets the
    normals array back.
    """
    import open3d as o3d

    normals = np.ascontiguousarray(normals, dtype=np.float64)
    if isinstance(pcd, o3d.geometry.PointCloud):
        out = o3d.geometry.PointCloud(pcd)
        out.normals = o3d.utility.Vector3dVector(normals)
        return out
    if _is_tensor_cloud(pcd):
        out = pcd.clone()
        out.point.normals = o3d.core.Tensor(normals)
        return out
    return normals


def read_cloud(path):
    """Alias of :func:`ocmg_o3d.cloud_io.read_cloud` (kept for the recon scripts)."""
    from .cloud_io import read_cloud as _read

    return _read(path)
