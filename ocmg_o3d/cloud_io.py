"""Point-cloud files in and out, without silent loss.

Clouds are read as :class:`open3d.t.geometry.PointCloud` with float64
positions and every attribute the file carries (colours, intensity,
classification, ...), so writing the result back keeps what ocmg_o3d did
not touch. Formats, chosen by extension:

========  =====================================================================
``.ply``  Open3D tensor I/O; written **binary** (ASCII PLY keeps 6 digits:
          metres of error at survey offsets), float64, all attributes
``.pcd``  Open3D tensor I/O (binary, float64), all attributes
``.npz``  Open3D tensor I/O: one array per attribute (``positions``, ...)
``.xyz``  text ``x y z`` (float64 read; written with 17 significant digits)
``.xyzn`` text ``x y z nx ny nz``
``.las``  through laspy (``pip install ocmg-o3d[las]``); LAS scale/offset
``.laz``  kept; colours, intensity, classification and normals (extra
          dimensions ``normal_x/y/z``) carried over
========  =====================================================================

Open3D itself answers a missing file or an unknown extension with an
empty cloud and a warning; here both raise.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = ["read_cloud", "write_cloud", "FORMATS"]

#: Extensions :func:`read_cloud` and :func:`write_cloud` accept.
FORMATS = (".ply", ".pcd", ".npz", ".xyz", ".xyzn", ".las", ".laz")

_LAS_ATTRS = ("intensity", "classification", "return_number", "number_of_returns", "gps_time",
              "user_data", "point_source_id")


def _suffix(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise ValueError(f"{path}: unsupported extension {path.suffix!r}; use one of {', '.join(FORMATS)}")
    return ext


def _tensor_cloud(positions: np.ndarray, attrs: dict):
    import open3d as o3d

    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(positions, dtype=np.float64)))
    for k, v in attrs.items():
        v = np.ascontiguousarray(v)
        t.point[k] = o3d.core.Tensor(v.reshape(len(positions), -1))
    return t


def _laspy():
    try:
        import laspy
    except ImportError as exc:
        raise ImportError("LAS/LAZ files need laspy: pip install 'ocmg-o3d[las]' (and lazrs for .laz)") from exc
    return laspy


def read_cloud(path):
    """Read a point-cloud file (see the module table) as a tensor cloud.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    open3d.t.geometry.PointCloud
        Float64 ``positions`` and every attribute of the file.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        Unknown extension, or no points could be read (empty or broken file).
    """
    import open3d as o3d

    src = Path(path)
    ext = _suffix(src)
    if not src.is_file():
        raise FileNotFoundError(f"input file not found: {src}")
    if ext in (".xyz", ".xyzn"):
        cols = 3 if ext == ".xyz" else 6
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # numpy warns on an empty file; reported below
                a = np.loadtxt(src, dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"{src}: not a {ext} file ({exc})") from exc
        if a.size == 0:
            raise ValueError(f"{src}: no points read (empty file)")
        if a.shape[1] < cols:
            raise ValueError(f"{src}: {ext} needs {cols} numbers per line; found {a.shape[1]}")
        return _tensor_cloud(a[:, :3], {"normals": a[:, 3:6]} if cols == 6 else {})
    if ext in (".las", ".laz"):
        laspy = _laspy()
        las = laspy.read(str(src))
        if len(las.points) == 0:
            raise ValueError(f"{src}: no points read (empty file)")
        pos = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
        names = set(las.point_format.dimension_names)
        attrs = {}
        if {"red", "green", "blue"} <= names:
            attrs["colors"] = np.stack([las.red, las.green, las.blue], axis=1).astype(np.float64) / 65535.0
        if {"normal_x", "normal_y", "normal_z"} <= names:
            attrs["normals"] = np.stack([las.normal_x, las.normal_y, las.normal_z], axis=1).astype(np.float64)
        for k in _LAS_ATTRS:
            if k in names:
                v = np.asarray(las[k])
                attrs[k] = v.astype(np.float64 if v.dtype.kind == "f" else np.int32)
        return _tensor_cloud(pos, attrs)
    pcd = o3d.t.io.read_point_cloud(str(src))
    if "positions" not in pcd.point or len(pcd.point.positions) == 0:
        raise ValueError(f"{src}: no points read (empty or broken file)")
    return pcd


def _as_tensor(pcd):
    import open3d as o3d

    if isinstance(pcd, o3d.t.geometry.PointCloud):
        return pcd
    if isinstance(pcd, o3d.geometry.PointCloud):
        return _tensor_cloud(np.asarray(pcd.points), {
            **({"normals": np.asarray(pcd.normals)} if pcd.has_normals() else {}),
            **({"colors": np.asarray(pcd.colors)} if pcd.has_colors() else {})})
    raise TypeError(f"pcd must be an Open3D point cloud; got {type(pcd).__name__}")


def write_cloud(path, pcd) -> Path:
    """Write a legacy or tensor cloud; the format follows the extension (binary PLY for ``.ply``).

    Attributes a text format cannot hold (colours in ``.xyz``) are dropped
    with a warning that names them.

    Raises
    ------
    ValueError
        Unknown extension.
    OSError
        Open3D could not write the file.
    """
    import open3d as o3d

    dst = Path(path)
    ext = _suffix(dst)
    t = _as_tensor(pcd)
    pos = t.point.positions.numpy().astype(np.float64)
    keys = [k for k in t.point if k != "positions"]
    if ext in (".xyz", ".xyzn"):
        keep = {"normals"} if ext == ".xyzn" else set()
        dropped = sorted(set(keys) - keep)
        if dropped:
            warnings.warn(f"{dst.name}: {ext} cannot store {', '.join(dropped)}; they are not written", stacklevel=2)
        if ext == ".xyzn":
            if "normals" not in t.point:
                raise ValueError(f"{dst}: .xyzn needs normals; the cloud has none")
            pos = np.concatenate([pos, t.point.normals.numpy().astype(np.float64)], axis=1)
        dst.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(dst, pos, fmt="%.17g")
        return dst
    if ext in (".las", ".laz"):
        laspy = _laspy()
        header = laspy.LasHeader(point_format=3 if "colors" in t.point else 1, version="1.2")
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        header.offsets = np.floor(lo)
        header.scales = np.maximum((hi - np.floor(lo)) / 2.0e9, 1e-6)  # int32 range, <= 1 um steps
        if "normals" in t.point:
            header.add_extra_dims([laspy.ExtraBytesParams(name=f"normal_{a}", type=np.float64) for a in "xyz"])
        las = laspy.LasData(header)
        las.x, las.y, las.z = pos[:, 0], pos[:, 1], pos[:, 2]
        if "colors" in t.point:
            c = t.point.colors.numpy()
            c = c.astype(np.float64) / (255.0 if c.dtype == np.uint8 else 1.0)
            las.red, las.green, las.blue = (np.clip(c, 0, 1) * 65535).round().astype(np.uint16).T
        if "normals" in t.point:
            n = t.point.normals.numpy().astype(np.float64)
            las.normal_x, las.normal_y, las.normal_z = n.T
        names = set(las.point_format.dimension_names)
        dropped = []
        for k in keys:
            if k in ("colors", "normals"):
                continue
            if k in names:
                las[k] = t.point[k].numpy().ravel().astype(las[k].dtype)
            else:
                dropped.append(k)
        if dropped:
            warnings.warn(f"{dst.name}: LAS point format has no {', '.join(dropped)}; not written", stacklevel=2)
        dst.parent.mkdir(parents=True, exist_ok=True)
        las.write(str(dst))
        return dst
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.t.io.write_point_cloud(str(dst), t, write_ascii=False):
        raise OSError(f"could not write {dst}")
    return dst
