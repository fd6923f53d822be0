"""Virtual depth-camera scans of meshes, with exact truth (the scan benchmark).

A pinhole camera (640 x 480, f = 525 px, as a Kinect) is placed at a seeded
position about 1 m from the mesh, which is scaled so that it fills most of
the image. Rays are cast with Open3D's ``RaycastingScene``; each hit keeps
the hit face's normal (the meshes are wound outward) as the truth. Noise is
structured-light noise as measured for the Kinect (Nguyen et al. 2012):
axial ``sigma_z = 0.0012 + 0.0019 (z - 0.4)^2`` metres along the ray, ``z``
the depth, and lateral ``0.8`` px (``0.8 z / f`` metres) across it. Rays
more than 80 degrees off the surface normal return nothing (as a real
sensor). A merged multi-view scan concatenates several views, each point
keeping its sensor's position.

A *spinning LiDAR* sweep (:func:`lidar_scan`) casts rings of rays from a
multi-beam scanner (:data:`LIDARS`: a Velodyne VLP-16's 16 beams 2 degrees
apart, an Ouster OS1-64's 64 beams 0.7 degrees apart) over a scene
(:func:`room_scene`: a room with meshes standing on its floor), with range
noise along the rays. Its points lie far closer along a ring than across
rings (45 times on the floor 5 m out for the VLP-16).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Scan", "virtual_scan", "merged_scan", "view_positions", "to_sensor_frame", "facing",
           "wrong_region_fraction", "lidar_scan", "room_scene", "LIDARS", "TERRESTRIAL", "OBJECT_RADIUS", "DISTANCE"]

#: bounding-sphere radius the mesh is scaled to, and camera distance from its centre (metres): the
#: object then fills most of the 640 x 480 image at f = 525 px (half the image height is 0.46 m at 1 m)
OBJECT_RADIUS = 0.35
DISTANCE = 1.0
WIDTH, HEIGHT, FOCAL = 640, 480, 525.0
MAX_INCIDENCE_DEG = 80.0
LATERAL_PX = 0.8


@dataclass(frozen=True)
class Scan:
    """One virtual scan.

    Attributes
    ----------
    name : str
    points : ndarray (N, 3) float64
        Noisy hits, in the mesh's (scaled) frame: the object around the origin, cameras away from it.
    normals : ndarray (N, 3) float64
        Truth: the outward normal of the face each ray hit.
    sensors : ndarray (N, 3) float64
        The position of the camera that saw each point.
    on_object : ndarray (N,) bool or None
        For scenes (:func:`lidar_scan`): the points on the meshes placed in the room (not its walls).
    """

    name: str
    points: np.ndarray = field(repr=False)
    normals: np.ndarray = field(repr=False)
    sensors: np.ndarray = field(repr=False)
    on_object: np.ndarray | None = field(default=None, repr=False)


def _normalised(vertices: np.ndarray) -> np.ndarray:
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    c = (lo + hi) / 2.0
    r = float(np.linalg.norm(vertices - c, axis=1).max()) or 1.0
    return (vertices - c) * (OBJECT_RADIUS / r)


def view_positions(n_views: int, rng: np.random.Generator) -> np.ndarray:
    """``n_views`` camera positions at :data:`DISTANCE` from the origin, seeded, spread over the sphere."""
    v = rng.normal(size=(n_views, 3))
    return DISTANCE * v / np.linalg.norm(v, axis=1, keepdims=True)


def _camera(position: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """World-to-camera 4x4 (Open3D's convention: x right, y down, z forward) looking at the origin."""
    z = -position / np.linalg.norm(position)
    up = rng.normal(size=3)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z])  # rows: camera axes in world coordinates
    ext = np.eye(4)
    ext[:3, :3] = rot
    ext[:3, 3] = -rot @ position
    return ext


def virtual_scan(vertices: np.ndarray, faces: np.ndarray, position, *, seed: int = 0, noise: bool = True,
                 name: str = "") -> Scan:
    """One depth frame of a mesh from ``position`` (metres, the mesh scaled to :data:`OBJECT_RADIUS`).

    Parameters
    ----------
    vertices : ndarray (V, 3), faces : ndarray (F, 3)
        An outward-wound triangle mesh (any scale; it is centred and scaled first).
    position : array_like (3,)
        Camera position in the scaled mesh's frame; it looks at the origin.
    seed : int, default 0
        Seeds the camera's roll and the noise.
    noise : bool, default True
        Kinect structured-light noise (module docstring); ``False``: exact hits.

    Returns
    -------
    Scan
    """
    import open3d as o3d

    rng = np.random.default_rng(seed)
    pos = np.asarray(position, dtype=np.float64)
    v = _normalised(np.asarray(vertices, dtype=np.float64))
    f = np.asarray(faces, dtype=np.int64)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    intr = o3d.core.Tensor([[FOCAL, 0, WIDTH / 2.0], [0, FOCAL, HEIGHT / 2.0], [0, 0, 1]], o3d.core.float64)
    ext = _camera(pos, rng)
    rays = scene.create_rays_pinhole(intr, o3d.core.Tensor(ext), WIDTH, HEIGHT)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy().reshape(-1).astype(np.float64)
    r = rays.numpy().reshape(-1, 6).astype(np.float64)
    ok = np.isfinite(t)
    origin, direction, t = r[ok, :3], r[ok, 3:], t[ok]
    # face normals in double, from the mesh (Open3D's are float32)
    fid = hit["primitive_ids"].numpy().reshape(-1)[ok].astype(np.int64)
    tri = v[f[fid]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), np.finfo(float).tiny)
    unit = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    cos = -np.einsum("ij,ij->i", unit, nrm)
    keep = np.abs(cos) >= np.cos(np.radians(MAX_INCIDENCE_DEG))
    origin, direction, unit, t, nrm = origin[keep], direction[keep], unit[keep], t[keep], nrm[keep]
    pts = origin + direction * t[:, None]
    if noise:
        rot = ext[:3, :3]
        depth = (pts - pos) @ rot[2]
        sigma_z = 0.0012 + 0.0019 * (depth - 0.4) ** 2
        sigma_l = LATERAL_PX * depth / FOCAL
        pts = (pts + unit * (rng.normal(size=len(pts)) * sigma_z)[:, None]
               + rot[0][None, :] * (rng.normal(size=len(pts)) * sigma_l)[:, None]
               + rot[1][None, :] * (rng.normal(size=len(pts)) * sigma_l)[:, None])
    return Scan(name, pts, nrm, np.broadcast_to(pos, pts.shape).copy())


def merged_scan(vertices: np.ndarray, faces: np.ndarray, positions, *, seed: int = 0, noise: bool = True,
                name: str = "") -> Scan:
    """Several views of a mesh concatenated; each point keeps its camera's position."""
    parts = [virtual_scan(vertices, faces, p, seed=seed * 1000 + i, noise=noise, name=name)
             for i, p in enumerate(np.asarray(positions, dtype=np.float64))]
    return Scan(name, np.concatenate([s.points for s in parts]), np.concatenate([s.normals for s in parts]),
                np.concatenate([s.sensors for s in parts]))


#: spinning LiDARs: beams, lowest and highest beam elevation (degrees), azimuth step (degrees), range noise
#: sigma (metres; both makers give an accuracy of +-3 cm, taken as 2 sigma)
LIDARS = {"vlp16": (16, -15.0, 15.0, 0.2, 0.015), "os64": (64, -22.5, 22.5, 0.35, 0.015)}
#: a terrestrial laser scanner's station, the same fields: 0.5 degree steps in elevation (-60 to +89.5) and
#: azimuth (coarser than a real scanner's, to keep a station near 200K points), range noise sigma 3 mm
TERRESTRIAL = {"tls": (300, -60.0, 89.5, 0.5, 0.003)}
#: the room of :func:`room_scene`: half its length and width, its height (metres), and the sensor's height
ROOM = (8.0, 6.0, 3.0)
SENSOR_HEIGHT = 1.2


def room_scene(meshes, *, seed: int = 0, radius: float = 0.75, distance=(2.5, 4.0)):
    """A room (:data:`ROOM`, its floor at z = 0, faces wound inward) with ``meshes`` standing on its floor.

    Each mesh is centred, scaled to a ``radius`` m bounding sphere, turned about the vertical by a seeded
    angle and set on the floor at a seeded distance in ``distance`` (metres) from the room's centre, the
    meshes spread evenly around it.

    Parameters
    ----------
    meshes : sequence of (vertices (V, 3), faces (F, 3))
        Outward-wound triangle meshes.
    seed : int, default 0
    radius : float, default 0.75
    distance : (float, float), default (2.5, 4.0)

    Returns
    -------
    vertices : ndarray (V, 3) float64
    faces : ndarray (F, 3) int64
        The room's 12 triangles first.
    """
    rng = np.random.default_rng(seed)
    x, y, h = ROOM
    verts = [np.array([[-x, -y, 0], [x, -y, 0], [x, y, 0], [-x, y, 0],
                       [-x, -y, h], [x, -y, h], [x, y, h], [-x, y, h]], dtype=np.float64)]
    faces = [np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1],
                       [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]], dtype=np.int64)]
    offset = 8
    start = rng.uniform(0.0, 2.0 * np.pi)
    for i, (v, f) in enumerate(meshes):
        v = _normalised(np.asarray(v, dtype=np.float64)) * (radius / OBJECT_RADIUS)
        a = rng.uniform(0.0, 2.0 * np.pi)
        rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        v = v @ rot.T
        v[:, 2] -= v[:, 2].min()
        ang = start + 2.0 * np.pi * i / max(len(meshes), 1)
        v[:, :2] += rng.uniform(*distance) * np.array([np.cos(ang), np.sin(ang)])
        verts.append(v)
        faces.append(np.asarray(f, dtype=np.int64) + offset)
        offset += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def lidar_scan(vertices: np.ndarray, faces: np.ndarray, position=(0.0, 0.0, SENSOR_HEIGHT), *,
               lidar: str = "vlp16", seed: int = 0, noise: bool = True, room_faces: int = 12,
               name: str = "") -> Scan:
    """One sweep of a spinning multi-beam LiDAR (:data:`LIDARS`) at ``position`` over a scene, in metres as given.

    Every beam's ray is cast at every azimuth step; rays that miss, or meet the surface more than 80 degrees
    off its normal, return nothing. Noise: Gaussian range noise along the ray.

    Parameters
    ----------
    vertices : ndarray (V, 3), faces : ndarray (F, 3)
        The scene (:func:`room_scene`), outward-wound (the room inward).
    position : array_like (3,), default (0, 0, 1.2)
    lidar : str, default "vlp16"
        A key of :data:`LIDARS` or :data:`TERRESTRIAL` (a terrestrial scanner's station).
    seed : int, default 0
        Seeds the noise.
    noise : bool, default True
    room_faces : int, default 12
        The scene's first faces that are not objects (:attr:`Scan.on_object`).
    name : str

    Returns
    -------
    Scan
        ``sensors`` the position for every point.
    """
    import open3d as o3d

    kinds = {**LIDARS, **TERRESTRIAL}
    if lidar not in kinds:
        raise ValueError(f"lidar must be one of {sorted(kinds)}; got {lidar!r}")
    beams, lo, hi, step, sigma = kinds[lidar]
    pos = np.asarray(position, dtype=np.float64)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    el, az = np.meshgrid(np.radians(np.linspace(lo, hi, beams)), np.radians(np.arange(0.0, 360.0, step)),
                         indexing="ij")
    unit = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    rays = np.concatenate([np.broadcast_to(pos, unit.shape), unit], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    fid = hit["primitive_ids"].numpy()[ok].astype(np.int64)
    unit, t = unit[ok], t[ok]
    tri = v[f[fid]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), np.finfo(float).tiny)
    keep = np.abs(np.einsum("ij,ij->i", unit, nrm)) >= np.cos(np.radians(MAX_INCIDENCE_DEG))
    unit, t, nrm, fid = unit[keep], t[keep], nrm[keep], fid[keep]
    if noise:
        t = t + np.random.default_rng(seed).normal(size=len(t)) * sigma
    pts = pos + unit * t[:, None]
    return Scan(name, pts, nrm, np.broadcast_to(pos, pts.shape).copy(), fid >= room_faces)


def to_sensor_frame(scan: Scan) -> Scan:
    """A single-view scan moved into its camera's frame (camera at the origin), as depth frames are stored.

    The translation alone (no rotation: it does not change which way a normal faces the sensor).
    """
    pos = scan.sensors[0]
    if not np.allclose(scan.sensors, pos):
        raise ValueError("to_sensor_frame needs a single-view scan (one sensor)")
    return Scan(scan.name, scan.points - pos, scan.normals, np.zeros_like(scan.sensors), scan.on_object)


def facing(normals: np.ndarray, points: np.ndarray, sensors: np.ndarray) -> float:
    """Percentage of points whose normal faces its sensor, ``n . (s - p) > 0``."""
    return 100.0 * float((np.einsum("ij,ij->i", normals, np.asarray(sensors) - points) > 0).mean())


def wrong_region_fraction(points: np.ndarray, normals: np.ndarray, sensors: np.ndarray, *, k: int = 8,
                          min_fraction: float = 0.01) -> float:
    """Percentage of points in connected regions facing away from the sensor larger than ``min_fraction``
    of the cloud (regions: the ``k``-nearest-neighbour graph restricted to points facing away)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    away = np.einsum("ij,ij->i", normals, np.asarray(sensors) - points) <= 0
    idx = np.flatnonzero(away)
    if idx.size == 0:
        return 0.0
    kk = min(k + 1, len(points))
    _, nb = cKDTree(points).query(points[idx], k=kk)
    nb = np.asarray(nb).reshape(len(idx), kk)
    pos = np.full(len(points), -1)
    pos[idx] = np.arange(len(idx))
    rows = np.repeat(np.arange(len(idx)), kk)
    cols = pos[nb.ravel()]
    ok = cols >= 0
    _, lab = connected_components(coo_matrix((np.ones(int(ok.sum())), (rows[ok], cols[ok])),
                                             shape=(len(idx), len(idx))), directed=False)
    size = np.bincount(lab)
    big = size[lab] > min_fraction * len(points)
    return 100.0 * float(big.sum()) / len(points)
