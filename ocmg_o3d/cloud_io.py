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
``.e57``  read only, through pye57 (``pip install ocmg-o3d[e57]``): every scan,
          in the file's global frame (poses applied), intensity and colours;
          each point's scanner position (its scan's pose) as attribute
          ``sensor_position`` (:data:`SENSOR_ATTRIBUTE`), and ``scan_index``
========  =====================================================================

Open3D itself answers a missing file or an unknown extension with an
empty cloud and a warning; here both raise.

Scans: organized depth frames mark missing pixels with NaN points.
:func:`read_cloud` keeps them by default (``invalid="keep"``, same rows in
the same order), drops them (``"drop"``) or raises (``"error"``);
:func:`pcd_layout` gives a PCD's ``WIDTH``, ``HEIGHT`` and ``VIEWPOINT``,
which :func:`write_cloud` writes back (``layout=``), so an organized frame
comes out with the same width x height (PCL's convention for organized
clouds), NaN normals at its invalid pixels.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = ["read_cloud", "write_cloud", "write_las_like", "pcd_layout", "pcd_header", "invalid_rows", "FORMATS", "INVALID",
           "DEFAULT_PCD_VIEWPOINT", "SENSOR_ATTRIBUTE"]

#: What :func:`read_cloud` does with NaN / Inf points (organized depth frames' missing pixels).
INVALID = ("keep", "drop", "error")

#: Extensions :func:`read_cloud` and :func:`write_cloud` accept.
FORMATS = (".ply", ".pcd", ".npz", ".xyz", ".xyzn", ".las", ".laz", ".e57")

#: Per-point attribute holding the position of the scanner that saw each point (E57 scan poses).
SENSOR_ATTRIBUTE = "sensor_position"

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


def read_cloud(path, *, invalid: str = "keep"):
    """Read a point-cloud file (see the module table) as a tensor cloud.

    Parameters
    ----------
    path : str or Path
    invalid : {"keep", "drop", "error"}, default "keep"
        Points with NaN or Inf coordinates (the missing pixels of organized
        depth frames): kept in place, dropped, or a ``ValueError`` naming
        how many. The normal estimators themselves raise on them.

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
    if invalid not in INVALID:
        raise ValueError(f"invalid must be one of {INVALID}; got {invalid!r}")
    src = Path(path)
    ext = _suffix(src)
    if not src.is_file():
        raise FileNotFoundError(f"input file not found: {src}")
    pcd = _read(src, ext)
    bad = invalid_rows(pcd)
    if not bad.any() or invalid == "keep":
        return pcd
    if invalid == "error":
        raise ValueError(f"{src}: {int(bad.sum())} of {len(bad)} points are invalid (NaN or Inf, first at index "
                         f"{int(np.flatnonzero(bad)[0])}), as organized depth frames mark missing pixels; "
                         "drop them (--invalid drop) or keep them with NaN normals (--invalid keep)")
    import open3d as o3d

    return pcd.select_by_mask(o3d.core.Tensor(~bad))


def invalid_rows(pcd) -> np.ndarray:
    """``(N,) bool``: rows of a tensor cloud whose position is NaN or Inf."""
    return ~np.isfinite(pcd.point.positions.numpy()).all(axis=1)


#: the VIEWPOINT line PCL and Open3D write when they know no sensor (position 0, identity rotation)
DEFAULT_PCD_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def pcd_layout(path) -> dict | None:
    """``{"width", "height", "viewpoint"}`` of a PCD file, or ``None`` for other formats.

    ``viewpoint``: the 7 numbers ``tx ty tz qw qx qy qz`` of its ``VIEWPOINT`` line, or ``None`` when it
    has none. Pass the dict to :func:`write_cloud` to write the same layout back.

    Raises
    ------
    ValueError
        A malformed ``WIDTH``, ``HEIGHT`` or ``VIEWPOINT`` line.
    """
    p = Path(path)
    if p.suffix.lower() != ".pcd" or not p.is_file():
        return None
    h = pcd_header(p)
    try:
        width, height = int(h.get("WIDTH", "0")), int(h.get("HEIGHT", "1"))
    except ValueError as exc:
        raise ValueError(f"{p}: malformed PCD header ({exc})") from exc
    vp = h.get("VIEWPOINT")
    if vp is not None:
        try:
            vals = tuple(float(x) for x in vp.split())
        except ValueError:
            vals = ()
        if len(vals) != 7 or not np.isfinite(vals).all():
            raise ValueError(f"{p}: malformed PCD VIEWPOINT line {vp!r} (need tx ty tz qw qx qy qz)")
        vp = vals
    return {"width": width, "height": height, "viewpoint": vp}


def pcd_header(path) -> dict:
    """The text header of a PCD file as ``{KEY: rest of the line}`` (up to and including ``DATA``)."""
    out = {}
    with open(path, "rb") as f:
        for _ in range(64):
            line = f.readline()
            if not line:
                break
            text = line.decode("ascii", errors="replace").strip()
            if not text or text.startswith("#"):
                continue
            key, _, rest = text.partition(" ")
            out[key.upper()] = rest.strip()
            if key.upper() == "DATA":
                break
    return out


def _read(src: Path, ext: str):
    import open3d as o3d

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
    if ext == ".e57":
        return _read_e57(src)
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
        extra = [k for k in las.point_format.extra_dimension_names if not k.startswith("normal_")]
        for k in list(_LAS_ATTRS) + extra:
            if k in names:
                v = np.asarray(las[k])
                if v.ndim == 1:
                    attrs[k] = v.astype(np.float64 if v.dtype.kind == "f" else
                                        np.int64 if v.dtype.itemsize >= 4 and k in extra else np.int32)
        return _tensor_cloud(pos, attrs)
    if ext == ".pcd":
        own = _read_pcd(src)
        if own is not None:
            return own
    if ext == ".npz":
        return _read_npz(src)
    expected = _check_ply(src) if ext == ".ply" else None
    pcd = o3d.t.io.read_point_cloud(str(src))
    if "positions" not in pcd.point or len(pcd.point.positions) == 0:
        raise ValueError(f"{src}: no points read (empty or broken file)")
    if expected is not None and len(pcd.point.positions) != expected:  # pragma: no cover - caught by the check
        raise ValueError(f"{src}: Open3D read {len(pcd.point.positions)} of the header's {expected} vertices")
    return _regrouped(pcd)


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _check_ply(src: Path) -> int | None:
    """The vertex count of a PLY file whose vertex data is all there, or raise naming what is wrong.

    Open3D's PLY reader only warns on a truncated or unreadable file and returns what it got (zeros and a
    partial cloud), so the header is read here first: for binary files the data must hold every vertex row
    (when the vertex element comes first and has no list property), for ASCII files the first ``count`` data
    lines must hold one number per vertex property, and float properties must fit in float32. ``None`` when
    the layout is one this check does not follow (Open3D's own checks then apply)."""
    with open(src, "rb") as f:
        head = f.read(1 << 16)
    if not head.strip():
        raise ValueError(f"{src}: no points read (empty file)")
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise ValueError(f"{src}: not a PLY file (no 'ply' magic or no end_header in its first 64 KiB)")
    start = head.index(b"\n", end) + 1 if b"\n" in head[end:] else len(head)
    fmt, elements = None, []
    for line in head[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "format" and len(w) > 1:
            fmt = w[1]
        elif w[0] == "element" and len(w) == 3:
            elements.append([w[1], int(w[2]) if w[2].isdigit() else -1, []])
        elif w[0] == "property" and elements:
            elements[-1][2].append(w[1:])
    if not elements or elements[0][0] != "vertex" or elements[0][1] < 0:
        return None
    _, count, props = elements[0]
    names = [q[-1] for q in props]
    if not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{src}: the PLY vertex element has no x, y and z properties (it has {', '.join(names)})")
    if any(q[0] == "list" or q[0] not in _PLY_SIZES for q in props):
        return None
    if fmt in ("binary_little_endian", "binary_big_endian"):
        row = sum(_PLY_SIZES[q[0]] for q in props)
        have = src.stat().st_size - start
        if have < count * row:
            raise ValueError(f"{src}: PLY data holds {max(have, 0) // row} of its {count} vertices (truncated file)")
        return count
    if fmt != "ascii":
        return None
    try:
        with open(src, "rb") as f, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns on no data; reported below as truncated
            f.seek(start)
            table = np.loadtxt(f, dtype=np.float64, max_rows=count, usecols=range(len(props)), ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{src}: malformed ASCII PLY vertex data ({exc})") from exc
    if len(table) < count:
        raise ValueError(f"{src}: PLY data holds {len(table)} of its {count} vertices (truncated file)")
    for j, q in enumerate(props):
        if q[0] in ("float", "float32") and np.isfinite(table[:, j]).all() \
                and np.abs(table[:, j]).max() > np.finfo(np.float32).max:
            raise ValueError(f"{src}: float property {q[-1]} holds {np.abs(table[:, j]).max():.4g}, beyond float32; "
                             "declare it double")
    return count


def _read_npz(src: Path):
    """An ``.npz`` of Open3D's tensor layout (``positions`` and one array per attribute), checked here: Open3D's
    own reader raises a C++ error naming nothing the user wrote."""
    try:
        with np.load(src, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:
        raise ValueError(f"{src}: not a readable .npz file ({type(exc).__name__}: {exc})") from exc
    if "positions" not in arrays:
        raise ValueError(f"{src}: .npz needs a 'positions' array (N, 3); it has {sorted(arrays) or 'none'}")
    pos = arrays.pop("positions")
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.dtype.kind not in "fiu":
        raise ValueError(f"{src}: 'positions' must be a numeric (N, 3) array; got {pos.dtype} {pos.shape}")
    if len(pos) == 0:
        raise ValueError(f"{src}: no points read (empty 'positions')")
    for k, v in arrays.items():
        if v.dtype.kind not in "fiub" or v.ndim not in (1, 2) or len(v) != len(pos):
            raise ValueError(f"{src}: attribute {k!r} must be numeric with one row per point ({len(pos)}); got "
                             f"{v.dtype} {v.shape}")
    return _tensor_cloud(pos, arrays)


def _regrouped(pcd):
    """Multi-column attributes back together: Open3D writes an ``(N, 3)`` attribute ``key`` to PLY as
    ``key_0``, ``key_1``, ``key_2`` and reads those back as three."""
    import open3d as o3d

    keys = set(pcd.point)
    for k in sorted(keys):
        base, _, idx = k.rpartition("_")
        if not base or idx != "0" or base in keys:
            continue
        group = []
        while f"{base}_{len(group)}" in keys:
            group.append(f"{base}_{len(group)}")
        if len(group) < 2:
            continue
        cols = [pcd.point[c].numpy().reshape(-1, 1) for c in group]
        for c in group:
            del pcd.point[c]
            keys.discard(c)
        pcd.point[base] = o3d.core.Tensor(np.ascontiguousarray(np.concatenate(cols, axis=1)))
    return pcd


def write_las_like(src, dst, columns: dict) -> Path:
    """Copy the LAS/LAZ file ``src`` to ``dst`` with every point record, header, VLR (the CRS) and
    dimension it has, plus ``columns`` (``{name: (N,) or (N, 3) array}``; ``(N, 3)`` becomes
    ``name_x/y/z``, ``normals`` becomes ``normal_x/y/z``) as float64 extra dimensions (replaced when
    present). What :func:`write_cloud` cannot do: it writes a fresh header and the point fields it reads.
    """
    laspy = _laspy()
    las = laspy.read(str(src))
    have = set(las.point_format.dimension_names)
    for name, v in columns.items():
        v = np.asarray(v, dtype=np.float64)
        stem = "normal" if name == "normals" else name
        cols = {stem: v} if v.ndim == 1 else {f"{stem}_{a}": v[:, i] for i, a in enumerate("xyz")}
        new = [laspy.ExtraBytesParams(name=k, type=np.float64) for k in cols if k not in have]
        if new:
            las.add_extra_dims(new)
        for k, col in cols.items():
            las[k] = col
    out = Path(dst)
    out.parent.mkdir(parents=True, exist_ok=True)
    las.write(str(out))
    return out


def _read_e57(src: Path):
    """All scans of an E57 file in its global frame, with each point's scanner position."""
    try:
        import pye57
    except ImportError as exc:
        raise ImportError("E57 files need pye57: pip install 'ocmg-o3d[e57]'") from exc
    try:
        e57 = pye57.E57(str(src))
    except Exception as exc:  # libE57's own exception types
        raise ValueError(f"{src}: not a readable E57 file ({type(exc).__name__}: {exc})") from exc
    pos, sensor, scan, inten, cols = [], [], [], [], []
    for i in range(e57.scan_count):
        header = e57.get_header(i)
        fields = set(header.point_fields)
        if not {"cartesianX", "cartesianY", "cartesianZ"} <= fields:
            raise ValueError(f"{src}: scan {i} has no cartesian coordinates (fields {sorted(fields)}); "
                             "spherical-only E57 scans are not read")
        d = e57.read_scan(i, intensity="intensity" in fields, colors={"colorRed", "colorGreen", "colorBlue"}
                          <= fields, ignore_missing_fields=True, transform=True)
        p = np.stack([d["cartesianX"], d["cartesianY"], d["cartesianZ"]], axis=1).astype(np.float64)
        if "cartesianInvalidState" in d:
            p[np.asarray(d["cartesianInvalidState"]) != 0] = np.nan
        pos.append(p)
        t = np.asarray(header.translation, dtype=np.float64) if header.has_pose() else np.zeros(3)
        sensor.append(np.broadcast_to(t, p.shape))
        scan.append(np.full(len(p), i, dtype=np.int32))
        inten.append(np.asarray(d["intensity"], dtype=np.float32) if "intensity" in d else None)
        cols.append(np.stack([d["colorRed"], d["colorGreen"], d["colorBlue"]], axis=1).astype(np.float32) / 255.0
                    if "colorRed" in d else None)
    if not pos or sum(len(p) for p in pos) == 0:
        raise ValueError(f"{src}: no points read (no scans or empty scans)")
    attrs = {SENSOR_ATTRIBUTE: np.concatenate(sensor), "scan_index": np.concatenate(scan)}
    if all(x is not None for x in inten):
        attrs["intensity"] = np.concatenate(inten)
    if all(x is not None for x in cols):
        attrs["colors"] = np.concatenate(cols)
    return _tensor_cloud(np.concatenate(pos), attrs)


def _read_pcd(src: Path):
    """A binary or ASCII PCD read with numpy (``None`` for ``binary_compressed``: Open3D reads those).

    Open3D's reader misreads fields of mixed sizes (8-byte ``x y z`` with 4-byte normals: measured, the
    normals come back as garbage), which is what :func:`write_cloud` writes to keep coordinates exact.
    """
    h = pcd_header(src)
    data = h.get("DATA", "").lower()
    if data not in ("binary", "ascii"):
        return None
    try:
        names = h["FIELDS"].split()
        sizes = [int(x) for x in h["SIZE"].split()]
        types = h["TYPE"].split()
        counts = [int(x) for x in h.get("COUNT", " ".join("1" * len(names))).split()]
        n = int(h["POINTS"]) if "POINTS" in h else int(h["WIDTH"]) * int(h.get("HEIGHT", "1"))
        kinds = {"F": "f", "I": "i", "U": "u"}
        dtype = np.dtype([(nm, "<" + kinds[t] + str(z), (c,) if c > 1 else ())
                          for nm, z, t, c in zip(names, sizes, types, counts)])
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{src}: malformed PCD header ({exc})") from exc
    if len({len(names), len(sizes), len(types), len(counts)}) != 1 or not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{src}: malformed PCD header (FIELDS / SIZE / TYPE / COUNT disagree or no x y z)")
    raw = src.read_bytes()
    start = _pcd_data_offset(raw)
    if data == "binary":
        if len(raw) - start < n * dtype.itemsize:
            raise ValueError(f"{src}: PCD data holds {(len(raw) - start) // max(dtype.itemsize, 1)} of its "
                             f"{n} points (truncated file)")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=start)
    else:
        try:
            table = np.loadtxt(raw[start:].decode("ascii").splitlines(), dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"{src}: malformed ASCII PCD data ({exc})") from exc
        if table.shape != (n, sum(counts)):
            raise ValueError(f"{src}: ASCII PCD data is {table.shape[0]} x {table.shape[1]}; header says "
                             f"{n} x {sum(counts)}")
        rec = np.empty(n, dtype=dtype)
        col = 0
        for nm, c in zip(names, counts):
            rec[nm] = table[:, col:col + c].reshape(rec[nm].shape)
            col += c
    if n == 0:
        raise ValueError(f"{src}: no points read (empty file)")
    attrs, taken = {}, {"x", "y", "z", "_"}
    if {"normal_x", "normal_y", "normal_z"} <= set(names):
        attrs["normals"] = np.stack([rec[c] for c in ("normal_x", "normal_y", "normal_z")], axis=1)
        taken |= {"normal_x", "normal_y", "normal_z"}
    for rgb in ("rgb", "rgba"):
        if rgb in names and rec[rgb].ndim == 1:
            packed = rec[rgb].copy().view(np.uint32)
            attrs["colors"] = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255],
                                       axis=1).astype(np.float32) / 255.0
            taken.add(rgb)
    for nm in names:
        if nm not in taken:
            attrs[nm] = np.asarray(rec[nm])
    pos = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    return _regrouped(_tensor_cloud(pos, attrs))  # multi-column attributes were written as key_0, key_1, ...


def _pcd_data_offset(raw: bytes) -> int:
    """Byte offset just after the ``DATA ...`` header line."""
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise ValueError("PCD header has no DATA line")
        if raw[pos:end].strip().upper().startswith(b"DATA"):
            return end + 1
        pos = end + 1


def _as_tensor(pcd):
    import open3d as o3d

    if isinstance(pcd, o3d.t.geometry.PointCloud):
        return pcd
    if isinstance(pcd, o3d.geometry.PointCloud):
        return _tensor_cloud(np.asarray(pcd.points), {
            **({"normals": np.asarray(pcd.normals)} if pcd.has_normals() else {}),
            **({"colors": np.asarray(pcd.colors)} if pcd.has_colors() else {})})
    raise TypeError(f"pcd must be an Open3D point cloud; got {type(pcd).__name__}")


def write_cloud(path, pcd, *, layout: dict | None = None) -> Path:
    """Write a legacy or tensor cloud; the format follows the extension (binary PLY for ``.ply``).

    Attributes a text format cannot hold (colours in ``.xyz``) are dropped
    with a warning that names them.

    Parameters
    ----------
    layout : dict, optional
        From :func:`pcd_layout`: a ``.pcd`` is then written with that
        ``WIDTH`` x ``HEIGHT`` (when it matches the point count) and
        ``VIEWPOINT``, binary, all attributes.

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
    if ext == ".e57":
        raise ValueError(f"{dst}: E57 is read, not written, here; write .ply, .pcd, .las or .npz")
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
    if ext == ".pcd" and layout is not None:
        _write_pcd(dst, t, layout)
        return dst
    if not o3d.t.io.write_point_cloud(str(dst), t, write_ascii=False):
        raise OSError(f"could not write {dst}")
    return dst


_PCD_TYPES = {"f": "F", "i": "I", "u": "U"}
_PCD_NAMES = {"positions": ("x", "y", "z"), "normals": ("normal_x", "normal_y", "normal_z")}


def _write_pcd(dst: Path, t, layout: dict) -> None:
    """Binary PCD with every attribute as fields, ``WIDTH`` x ``HEIGHT`` and ``VIEWPOINT`` from ``layout``."""
    n = len(t.point.positions)
    cols, names, sizes, types = [], [], [], []
    for key in ["positions"] + sorted(k for k in t.point if k != "positions"):
        a = t.point[key].numpy()
        a = a.reshape(n, -1)
        if key == "colors" and a.shape[1] == 3:  # PCL's packed rgb (8 bits a channel, as Open3D writes)
            if a.dtype != np.uint8:
                a = (np.clip(np.nan_to_num(a.astype(np.float64)), 0.0, 1.0) * 255.0).round().astype(np.uint8)
            packed = (a[:, 0].astype(np.uint32) << 16) | (a[:, 1].astype(np.uint32) << 8) | a[:, 2]
            # the packed bits stored as F 4, PCL's and Open3D's convention (Open3D misreads a U field)
            cols.append(packed.view(np.float32)[:, None]); names.append("rgb"); sizes.append(4); types.append("F")
            continue
        if key == "normals":  # Open3D's PCD reader misreads fields of mixed sizes (measured)
            a = a.astype(t.point.positions.numpy().dtype)
        if a.dtype.kind not in _PCD_TYPES or a.dtype == np.bool_:
            a = a.astype(np.float32)
        fields = _PCD_NAMES.get(key) or ((key,) if a.shape[1] == 1 else tuple(f"{key}_{i}" for i in range(a.shape[1])))
        for i, name in enumerate(fields):
            cols.append(a[:, i:i + 1]); names.append(name); sizes.append(a.dtype.itemsize)
            types.append(_PCD_TYPES[a.dtype.kind])
    width, height = int(layout.get("width", n)), int(layout.get("height", 1))
    if width * height != n:
        width, height = n, 1
    vp = " ".join(repr(float(x)) for x in (layout.get("viewpoint") or DEFAULT_PCD_VIEWPOINT))
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
              f"FIELDS {' '.join(names)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
              f"COUNT {' '.join('1' for _ in names)}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT {vp}\n"
              f"POINTS {n}\nDATA binary\n")
    rec = np.empty(n, dtype=[(nm, c.dtype.newbyteorder("<")) for nm, c in zip(names, cols)])
    for nm, c in zip(names, cols):
        rec[nm] = c[:, 0]
    tmp = dst.with_name(dst.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    tmp.replace(dst)
