"""Poisson surface reconstruction from oriented normals (Open3D or pymeshlab).

Both backends segfault on some inputs (NaN, a single point, duplicates), so
everything is validated first, exact duplicates are merged, and the cloud is
recentred and scaled to unit size in float64 before either backend sees it
(the mesh is mapped back afterwards).
"""

from __future__ import annotations

import numpy as np

from .._validation import as_normals, check_spans_plane, is_integral, is_real

__all__ = ["reconstruct", "MIN_POINTS"]

#: Fewest distinct points accepted (Poisson needs a surface, not a handful of samples).
MIN_POINTS = 16
_BACKENDS = ("open3d", "pymeshlab")


def _poisson_open3d(p, n, depth):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.normals = o3d.utility.Vector3dVector(n)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth)
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles), np.asarray(dens)


def _poisson_pymeshlab(p, n, depth):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=p, v_normals_matrix=n))
    ms.generate_surface_reconstruction_screened_poisson(depth=depth, preclean=True)
    m = ms.current_mesh()
    return m.vertex_matrix(), m.face_matrix(), m.vertex_scalar_array()


def reconstruct(pcd, *, depth: int = 8, backend: str = "open3d", trim: float = 0.0, normals=None):
    """Poisson surface from a cloud with oriented normals.

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud, open3d.t.geometry.PointCloud or ndarray (N, 3)
    depth : int, default 8
        Octree depth (1..12).
    backend : {"open3d", "pymeshlab"}, default "open3d"
        Open3D's ``create_from_point_cloud_poisson`` or pymeshlab's screened
        Poisson (``generate_surface_reconstruction_screened_poisson``).
    trim : float, default 0.0
        Remove the vertices whose Poisson density (sample support) is in the
        lowest ``trim`` fraction, with their faces; 0 keeps the closed surface.
    normals : ndarray (N, 3), optional
        Oriented normals; default: the cloud's own.

    Returns
    -------
    open3d.geometry.TriangleMesh
        In the cloud's coordinates (float64).

    Raises
    ------
    ValueError
        Non-finite points, fewer than :data:`MIN_POINTS` distinct points,
        collinear points, missing / NaN / zero normals, bad options.
    """
    import open3d as o3d

    from .._o3d import cloud_normals, cloud_points

    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}; got {backend!r}")
    if not is_integral(depth) or not 1 <= depth <= 12:
        raise ValueError(f"depth must be an integer in 1..12; got {depth!r}")
    if not is_real(trim) or not 0.0 <= trim < 1.0:
        raise ValueError(f"trim must be in [0, 1); got {trim!r}")
    pts = cloud_points(pcd, min_points=1)
    if normals is None:
        normals = cloud_normals(pcd)
        if normals is None:
            raise ValueError("pcd has no normals; estimate them first (ocmg_o3d.initial_normals) or pass normals=")
    nrm = as_normals(normals, len(pts))
    uq, first = np.unique(pts, axis=0, return_index=True)
    if len(uq) < MIN_POINTS:
        raise ValueError(f"pcd has {len(uq)} distinct points; Poisson reconstruction needs at least {MIN_POINTS}")
    check_spans_plane(uq, name="pcd")
    nrm = nrm[first]
    lo, hi = uq.min(axis=0), uq.max(axis=0)
    centre, scale = (lo + hi) / 2.0, float(np.linalg.norm(hi - lo))
    q = (uq - centre) / scale
    fn = _poisson_open3d if backend == "open3d" else _poisson_pymeshlab
    v, f, dens = fn(q, nrm, int(depth))
    if len(f) == 0:
        raise RuntimeError(f"{backend} Poisson returned an empty mesh")
    if trim > 0:
        keep = dens >= np.quantile(dens, trim)
        f = f[keep[f].all(axis=1)]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v * scale + centre),
                                     o3d.utility.Vector3iVector(np.asarray(f, dtype=np.int32)))
    if trim > 0:
        mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh
