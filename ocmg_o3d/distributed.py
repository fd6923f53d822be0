"""Tiled clouds on Dask: out of core, with signs stitched across workers.

A folder of tiles (one file a tile, any format of :mod:`ocmg_o3d.cloud_io`),
or one large file split into tiles first (:func:`split_cloud`), is oriented
by ``dask.distributed`` workers in four rounds of tasks; the client only
holds a few numbers per tile and per tile pair:

1. **scan** (one task a tile): read the tile, check it, hash the file, its
   box, point count and halo width (:func:`ocmg_o3d.tiling.patch_margin`).
   Failures (empty, NaN, too few points, unreadable) are reported per tile
   and leave the other tiles running. The client builds the tile graph:
   ``i`` and ``j`` are neighbours when ``j``'s box comes within ``i``'s
   halo width of ``i``'s box.
2. **normals**: each tile reads its own points plus the *halo*, the points of
   its neighbours within its halo width, computes normals on both
   (:func:`ocmg_o3d.refine_normals_array` or the initialiser), and writes
   the core's normals and the halo's to a work file (atomically).
3. **votes**: each tile is cut into its connected parts (the components the
   initialiser oriented one by one, so each may carry its own global sign);
   for each part and each neighbouring part, the sum of ``n_i . n_j`` over
   the points both computed (tile ``i``'s halo normals against ``j``'s own),
   plus each part's divergence volume and vector area.
4. The client picks one sign per tile part on this small graph (maximum
   spanning forest on ``|vote|``, signs propagated from the largest part of
   each group, then the group flipped outward when it encloses a volume,
   else to the side most of its points chose), and **write** tasks write
   each tile with its parts' signs, atomically.

Tiles that carry a sensor (PCD ``VIEWPOINT``, per-point sensor fields) or
are airborne (``viewpoint="up"``) face it point by point and need no
stitching. A re-run skips every tile whose output records the same key (the
hash of its input file and its neighbours', and the settings); a worker that
dies is replaced by Dask and its tasks re-run with the same result.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .cloud_io import FORMATS

__all__ = ["TileResult", "TilesReport", "refine_tiles", "split_cloud", "find_tiles", "METHODS"]

#: What the workers compute on each tile plus halo.
METHODS = ("refine", "init")

_WORK = ".ocmg_work"
_SIDECAR = ".ocmg.json"
_MIN_POINTS = 4
_VERSION = 3  # of the work and sidecar files; part of every key (3: the closed-surface hint)
#: a stitched group of tiles encloses a volume when its vector area is at most this share of its area
_CLOSED_MAX = 0.25


@dataclass
class TileResult:
    """One tile's outcome. ``status``: ``"written"``, ``"skipped"`` (output up to date) or ``"failed"``
    (``error`` says why). ``reused``: its normals came from the work file of an interrupted run.
    ``components``: connected parts of the tile, each stitched with its own sign; ``sign``: +1 / -1 when
    all got that sign, 0 when they differ.
    ``peak_rss_gb``: peak RSS of the worker process that computed it, when it finished."""

    name: str
    status: str
    points: int = 0
    sign: int = 1
    components: int = 1
    seconds: float = 0.0
    peak_rss_gb: float = 0.0
    halo_points: int = 0
    reused: bool = False
    error: str = ""


@dataclass
class TilesReport:
    """What :func:`refine_tiles` did: per-tile results, the stitching graph (``edges``: pairs of tile parts
    that share points; ``flipped_parts``: parts whose sign was reversed), wall time and memory."""

    tiles: list[TileResult]
    edges: int = 0
    flipped_parts: int = 0
    seconds: float = 0.0
    client_peak_rss_gb: float = 0.0
    worker_peak_rss_gb: dict = field(default_factory=dict)

    @property
    def failed(self) -> list[TileResult]:
        return [t for t in self.tiles if t.status == "failed"]

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "failed": [t.name for t in self.failed]}, indent=1)


# ----------------------------------------------------------------------------------------------- inputs

def find_tiles(inputs) -> list[Path]:
    """Tile files of a folder, a glob pattern or a list, sorted; only the extensions in ``FORMATS``."""
    if isinstance(inputs, (list, tuple)):
        files = [Path(p) for p in inputs]
    else:
        p = Path(inputs)
        if p.is_dir():
            files = [q for q in p.iterdir() if q.is_file()]
        elif any(c in str(inputs) for c in "*?["):
            import glob

            files = [Path(q) for q in glob.glob(str(inputs))]
        elif p.is_file():
            files = [p]
        else:
            raise FileNotFoundError(f"no such folder, file or pattern: {inputs}")
    files = sorted(f for f in files if f.suffix.lower() in FORMATS and not f.name.startswith("."))
    if not files:
        raise ValueError(f"{inputs}: no tile files (extensions {', '.join(FORMATS)})")
    names = [f.name for f in files]
    if len(set(names)) != len(names):
        raise ValueError(f"{inputs}: two tiles share a file name; outputs are named after inputs")
    return files


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _peak_rss_gb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def _atomic_npz(path: Path, **arrays) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    tmp.write_text(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------------------- worker tasks

def _read_positions(path: Path, invalid: str):
    """``(tensor cloud, positions (N,3) float64, invalid rows (N,) bool)`` of a tile."""
    from .cloud_io import invalid_rows, read_cloud

    pcd = read_cloud(path, invalid="keep")
    bad = invalid_rows(pcd)
    if bad.any() and invalid == "error":
        raise ValueError(f"{int(bad.sum())} of {len(bad)} points are invalid (NaN or Inf; invalid='keep' "
                         "writes them with NaN normals)")
    return pcd, pcd.point.positions.numpy().astype(np.float64), bad


def _scan_task(path: str, invalid: str, k: int, seed: int, sample: int = 0) -> dict:
    from ._validation import as_points, check_spans_plane
    from .tiling import patch_margin

    src = Path(path)
    try:
        _, pts, bad = _read_positions(src, invalid)
        good = pts[~bad]
        as_points(good, name=f"tile {src.name}", min_points=_MIN_POINTS)
        check_spans_plane(good, name=f"tile {src.name}")
        take = np.sort(np.random.default_rng([seed, 4]).choice(len(good), size=min(sample, len(good)),
                                                                 replace=False))
        return {"name": src.name, "ok": True, "n": len(pts), "n_valid": len(good), "sha256": _sha256(src),
                "lo": good.min(axis=0).tolist(), "hi": good.max(axis=0).tolist(),
                "margin": patch_margin(good, k, seed=seed), "peak_rss_gb": _peak_rss_gb(),
                "sample": good[take]}
    except Exception as exc:  # reported per tile; the other tiles go on
        return {"name": src.name, "ok": False, "error": f"{type(exc).__name__}: {exc}"}


def _tile_sensor(path: Path, pcd, valid: np.ndarray, opts: dict):
    """The viewpoint of a tile's valid points: the user's, the file's sensor fields or VIEWPOINT, or ``"up"``
    when airborne; ``None`` when there is none."""
    if opts["viewpoint"] is not None:
        return opts["viewpoint"]
    if opts["sensor_fields"]:
        cols = [pcd.point[k].numpy().astype(np.float64).reshape(len(valid), -1) for k in opts["sensor_fields"]]
        return np.concatenate(cols, axis=1)[valid]
    from .cloud_io import SENSOR_ATTRIBUTE
    from .viewpoint import read_viewpoint

    if SENSOR_ATTRIBUTE in pcd.point:  # E57 scan poses
        return pcd.point[SENSOR_ATTRIBUTE].numpy().astype(np.float64).reshape(len(valid), 3)[valid]
    vp = read_viewpoint(path) if path.suffix.lower() == ".pcd" else None
    if vp is not None:
        return vp
    return "up" if opts["airborne"] is True or (opts["airborne"] is None and _says_airborne(path)) else None


def _says_airborne(path: Path) -> bool:
    """LAS/LAZ headers whose system identifier or generating software names airborne laser scanning."""
    if path.suffix.lower() not in (".las", ".laz"):
        return False
    from .cloud_io import _laspy

    with _laspy().open(str(path)) as f:
        text = f"{f.header.system_identifier} {f.header.generating_software}".lower()
    return "airborne" in text or " als" in f" {text}"


def _malloc_defaults() -> None:
    """Undo Dask's ``MALLOC_TRIM_THRESHOLD_=65536`` for this worker process (glibc only).

    Dask's nanny sets it so that workers hand freed memory back; it also
    fixes glibc's mmap threshold at 128 KiB, so every large torch or numpy
    buffer is a fresh ``mmap`` plus page faults: measured, one 50K-point tile
    refined on one thread took 31-33 s with it and 16.4 s without (or with
    these two ``mallopt`` calls). Peak memory is unchanged; idle workers keep
    up to 256 MiB of freed memory.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    libc.mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD
    libc.mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD


def _rays_of(vp, pts: np.ndarray) -> np.ndarray | None:
    from ._validation import as_view_rays

    return None if vp is None else as_view_rays(vp, pts)


def _normals_task(i: int, tiles: list[dict], nbrs: list[int], opts: dict) -> dict:
    """Normals of tile ``i`` + halo, written to its work file; returns what the client needs (or the error)."""
    try:
        return _normals(i, tiles, nbrs, opts)
    except Exception as exc:  # reported per tile; the other tiles go on
        return {"i": i, "error": f"{type(exc).__name__}: {exc}"}


def _normals(i: int, tiles: list[dict], nbrs: list[int], opts: dict) -> dict:
    import warnings

    import torch

    from .viewpoint import OrientationWarning

    torch.set_num_threads(opts["threads"])
    _malloc_defaults()
    t0 = time.perf_counter()
    me = tiles[i]
    work = Path(opts["work"]) / f"{me['key']}.npz"
    if work.is_file():
        with np.load(work) as z:
            n_comp = len(z["size"])
        return {"i": i, "seconds": 0.0, "peak_rss_gb": _peak_rss_gb(), "cached": True, "halo_points": 0,
                "components": n_comp}
    src = Path(me["path"])
    pcd, pts, bad = _read_positions(src, opts["invalid"])
    valid = ~bad
    core = pts[valid]
    sensor = _tile_sensor(src, pcd, valid, opts)
    rays_core = _rays_of(sensor, core)
    # a tile that is a scanner's station (one file per station) is thinned as one, halo included: the halo's
    # points of other stations would make the tile plus halo fail the test
    thin_voxel = None
    if sensor is not None:
        from ._validation import sensor_positions
        from .initializer import station_voxel

        where = sensor_positions(sensor)
        thin_voxel = 0.0 if where is False else station_voxel(core, where, seed=opts["seed"]) or 0.0
    lo = np.asarray(me["lo"]) - me["margin"]
    hi = np.asarray(me["hi"]) + me["margin"]
    parts, rays, halo_idx = [core], [rays_core], []
    for j in nbrs:
        other = tiles[j]
        opcd, opts_pts, obad = _read_positions(Path(other["path"]), opts["invalid"])
        inside = np.flatnonzero(np.all((opts_pts >= lo) & (opts_pts <= hi), axis=1) & ~obad)
        halo_idx.append(inside)
        parts.append(opts_pts[inside])
        if rays_core is not None:
            osensor = _tile_sensor(Path(other["path"]), opcd, ~obad, opts)
            orays = _rays_of(osensor, opts_pts[~obad])
            if orays is None:
                raise ValueError(f"tile {src.name} has a sensor, its neighbour {other['name']} none; give "
                                 "viewpoint= for all tiles")
            rays.append(orays[np.searchsorted(np.flatnonzero(~obad), inside)])
        del opcd, opts_pts, obad
    ext = np.concatenate(parts)
    ext_rays = None if rays_core is None else np.concatenate(rays)
    hint = None
    if ext_rays is None and opts.get("hint") is not None:  # which points lie on closed surfaces of the whole cloud
        from scipy.spatial import cKDTree

        h_pts, h_closed = opts["hint"]
        if len(h_pts):
            hint = h_closed[cKDTree(h_pts).query(ext, workers=-1)[1]]
    with warnings.catch_warnings():  # a tile's global sign is the client's to decide (stitching)
        warnings.simplefilter("ignore", OrientationWarning)
        normals, conf = _tile_normals(ext, ext_rays, opts, hint, thin_voxel)
    n_core = len(core)
    label, stats = _components(ext, normals, n_core, np.asarray(opts["center"]))
    if conf is None:
        conf = np.full(len(normals), np.nan)
    arrays = {"normals": normals[:n_core], "confidence": conf[:n_core], "sensor": np.array(rays_core is not None),
              "component": label[:n_core], **stats}
    for k, (j, idx) in enumerate(zip(nbrs, halo_idx)):
        start = n_core + sum(len(h) for h in halo_idx[:k])
        arrays[f"halo_{k}_tile"] = np.array(tiles[j]["name"])
        arrays[f"halo_{k}_index"] = idx
        arrays[f"halo_{k}_normals"] = normals[start:start + len(idx)]
        arrays[f"halo_{k}_component"] = label[start:start + len(idx)]
    arrays["n_halo"] = np.array(len(nbrs))
    _atomic_npz(work, **arrays)
    return {"i": i, "seconds": time.perf_counter() - t0, "peak_rss_gb": _peak_rss_gb(), "cached": False,
            "halo_points": len(ext) - n_core, "components": int(len(stats["size"]))}


def _tile_normals(ext: np.ndarray, rays: np.ndarray | None, opts: dict, hint: np.ndarray | None = None,
                  thin_voxel: float | None = None) -> tuple:
    """``(normals (M,3), confidence (M,) or None)`` of a tile plus halo, by ``opts["method"]``; ``hint``: its
    points on closed surfaces of the whole cloud (:func:`ocmg_o3d.initializer.closed_points`); ``thin_voxel``:
    the tile's verdict as a station (:func:`ocmg_o3d.initializer._initial_normals`) (the refiner's
    confidence only with ``save_confidence``: the sign heads run for nothing else). The origin is never
    taken as a tile's sensor (a tile's file frame says nothing about where its sensor was; measured: torus
    tiles around the origin passed the check and 12 % of their points turned inward)."""
    if opts["method"] == "refine":
        from .refine import FLIP_MARGIN, _refine_array, resolve_device

        return _refine_array(ext, None, rays, model=opts["model"], mode=opts["mode"], batch_size=opts["batch_size"],
                             seed=opts["seed"], flip_margin=FLIP_MARGIN, max_tile_points=None,
                             precision="float32", progress=False, device=resolve_device(opts["device"]),
                             origin_rule=False, confidence=opts["save_confidence"], closed_hint=hint,
                             thin_voxel=thin_voxel)
    from .initializer import _initial_normals

    res = _initial_normals(ext, seed=opts["seed"], rays=rays, origin_rule=False, closed_hint=hint,
                           thin_voxel=thin_voxel)
    return res.normals, np.where(res.guess, 0.5, 1.0)


def _components(ext: np.ndarray, normals: np.ndarray, n_core: int, center: np.ndarray) -> tuple:
    """Connected parts of a tile's core, each a sign of its own in the stitching.

    The initialiser orients each connected component of the tile plus halo on
    its own (an open one with a guessed global sign), so a tile cut through
    a scene or a ring holds parts whose signs are independent. Components
    are those of the 8-nearest-neighbour graph of tile plus halo (the
    initialiser's graph), numbered ``0..C-1`` over the ones with core
    points; halo points of other components get ``-1``.

    Returns ``(label (M,) int32, stats)`` with per component ``size`` (core
    points), ``volume`` (``sum (p - c) . n a``: 3x the divergence volume),
    ``vector_area`` (``sum n a``, (C, 3)) and ``area`` (``sum a``), over the
    core; ``a = pi d8^2 / 8`` with ``d8`` the 8th-neighbour distance.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m = len(ext)
    k = min(9, m)
    d, nb = cKDTree(ext).query(ext, k=k)
    d, nb = np.asarray(d).reshape(m, -1), np.asarray(nb).reshape(m, -1)
    rows = np.repeat(np.arange(m), k - 1)
    graph = coo_matrix((np.ones(len(rows)), (rows, nb[:, 1:].ravel())), shape=(m, m))
    _, raw = connected_components(graph, directed=False)
    keep = np.unique(raw[:n_core])
    renum = np.full(raw.max() + 1, -1, dtype=np.int32)
    renum[keep] = np.arange(len(keep), dtype=np.int32)
    label = renum[raw]
    core_label = label[:n_core]
    area = np.pi * d[:n_core, -1] ** 2 / max(k - 1, 1)
    n = normals[:n_core]
    c = len(keep)
    flux = np.einsum("ij,ij->i", ext[:n_core] - center, n) * area
    return label, {"size": np.bincount(core_label, minlength=c),
                   "volume": np.bincount(core_label, weights=flux, minlength=c),
                   "vector_area": np.stack([np.bincount(core_label, weights=n[:, a] * area, minlength=c)
                                            for a in range(3)], axis=1),
                   "area": np.bincount(core_label, weights=area, minlength=c)}


def _reference_normals(tile: dict, opts: dict) -> tuple | None:
    """``(normals, component labels)`` of a tile's valid rows before their signs: the work file's, else (a
    finished tile whose work file is gone) the written output's as one component (its sign then fixed at
    +1); ``None`` for a tile that failed."""
    work = Path(opts["work"]) / f"{tile['key']}.npz"
    if work.is_file():
        with np.load(work) as z:
            return z["normals"], z["component"]
    if tile["name"] not in opts["finished"]:
        return None
    from .cloud_io import read_cloud

    out = read_cloud(Path(opts["out"]) / tile["name"], invalid="keep").point.normals.numpy()
    out = out[np.isfinite(out).all(axis=1)]
    return out, np.zeros(len(out), dtype=np.int32)


def _votes_task(i: int, tiles: list[dict], opts: dict) -> dict:
    """Sign votes of tile ``i``'s components against its neighbours' over its halo, ``[(c_i, j, c_j, sum n_i .
    n_j), ...]``, and its components' sizes and surface statistics."""
    by_name = {t["name"]: k for k, t in enumerate(tiles)}
    with np.load(Path(opts["work"]) / f"{tiles[i]['key']}.npz") as z:
        stats = {key: z[key].tolist() for key in ("size", "volume", "vector_area", "area")}
        stats["sensor"] = bool(z["sensor"])
        votes = []
        for k in range(int(z["n_halo"])):
            j = by_name[str(z[f"halo_{k}_tile"])]
            idx, mine = z[f"halo_{k}_index"], z[f"halo_{k}_component"]
            ref = _reference_normals(tiles[j], opts) if len(idx) else None
            if ref is None:
                continue
            rank = _valid_rank(tiles[j], idx)  # halo rows are rows of the neighbour's file
            theirs = ref[1][rank]
            dots = np.einsum("ij,ij->i", z[f"halo_{k}_normals"], ref[0][rank])
            ok = mine >= 0
            width = int(theirs.max(initial=0)) + 1
            pair = mine[ok].astype(np.int64) * width + theirs[ok]
            keys, inv = np.unique(pair, return_inverse=True)
            sums = np.bincount(inv, weights=dots[ok], minlength=len(keys))
            votes += [(int(q // width), j, int(q % width), float(v)) for q, v in zip(keys, sums)]
    return {"i": i, "votes": votes, **stats}


def _valid_rank(tile: dict, idx: np.ndarray) -> np.ndarray:
    """Rows ``idx`` of a tile file as positions among its valid rows."""
    if tile["n_valid"] == tile["n"]:
        return idx
    _, pts, bad = _read_positions(Path(tile["path"]), "keep")
    return np.searchsorted(np.flatnonzero(~bad), idx)


def _write_task(i: int, tiles: list[dict], signs: list[int], opts: dict) -> dict:
    import open3d as o3d

    from .cloud_io import pcd_layout, write_cloud, write_las_like

    t0 = time.perf_counter()
    me = tiles[i]
    src = Path(me["path"])
    pcd, pts, bad = _read_positions(src, opts["invalid"])
    with np.load(Path(opts["work"]) / f"{me['key']}.npz") as z:
        normals = np.full((len(pts), 3), np.nan)
        normals[~bad] = np.asarray(signs, dtype=np.float64)[z["component"]][:, None] * z["normals"]
        conf = np.full(len(pts), np.nan)
        conf[~bad] = z["confidence"]
    dst = Path(opts["out"]) / src.name
    tmp = dst.with_name(f".{dst.stem}.{os.getpid()}.partial{dst.suffix}")
    if src.suffix.lower() in (".las", ".laz"):  # every dimension, the header and its CRS kept
        write_las_like(src, tmp, {"normals": normals, **({"ocmg_confidence": conf} if opts["save_confidence"]
                                                          else {})})
    else:
        pcd.point.normals = o3d.core.Tensor(normals)
        if opts["save_confidence"]:
            pcd.point["ocmg_confidence"] = o3d.core.Tensor(conf.astype(np.float32)[:, None])
        write_cloud(tmp, pcd, layout=pcd_layout(src) if src.suffix.lower() == ".pcd" else None)
    os.replace(tmp, dst)
    _atomic_text(dst.with_name(dst.name + _SIDECAR), json.dumps({"key": me["key"], "signs": list(signs),
                                                                  "input_sha256": me["sha256"]}))
    return {"i": i, "seconds": time.perf_counter() - t0, "peak_rss_gb": _peak_rss_gb()}


# --------------------------------------------------------------------------------------------- client

def _neighbours(tiles: list[dict]) -> list[list[int]]:
    lo = np.array([t["lo"] for t in tiles])
    hi = np.array([t["hi"] for t in tiles])
    m = np.array([t["margin"] for t in tiles])[:, None]
    # j is i's neighbour when j's box meets i's box grown by i's halo width
    meet = np.all((lo[None, :, :] <= hi[:, None, :] + m[:, :, None]) &
                  (hi[None, :, :] >= lo[:, None, :] - m[:, :, None]), axis=2)
    np.fill_diagonal(meet, False)
    return [np.flatnonzero(row).tolist() for row in meet]


def _solve_signs(n_tiles: int, sizes: np.ndarray, votes: dict, stats: list[dict], fixed: dict) -> np.ndarray:
    """One sign per tile: agreement on the overlaps first, then each group's global sign (see module doc).
    ``fixed``: tiles whose sign is given. Returns ``(signs (n_tiles,), tiles whose global sign is a guess)``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree

    w = {}
    for (i, j), v in votes.items():
        a, b = min(i, j), max(i, j)
        w[(a, b)] = w.get((a, b), 0.0) + v
    sign = np.ones(n_tiles, dtype=np.int64)
    if w:
        pairs = np.array(list(w.keys()))
        vals = np.array(list(w.values()))
        big = np.abs(vals).max() + 1.0
        g = coo_matrix((big - np.abs(vals) + 1e-9, (pairs[:, 0], pairs[:, 1])), shape=(n_tiles, n_tiles)).tocsr()
        tree = minimum_spanning_tree(g)
        tree = (tree + tree.T).tocsr()
        agree = {(a, b): v >= 0 for (a, b), v in w.items()}
    else:
        tree = coo_matrix((n_tiles, n_tiles)).tocsr()
        agree = {}
    n_comp, label = connected_components(tree, directed=False)
    guessed = 0
    for c in range(n_comp):
        members = np.flatnonzero(label == c)
        anchors = [i for i in members if i in fixed]
        root = anchors[0] if anchors else int(members[np.argmax(sizes[members])])
        order, pred = breadth_first_order(tree, root, directed=False)
        sign[root] = fixed.get(root, 1)
        for i in order[1:]:
            p = pred[i]
            sign[i] = fixed[i] if i in fixed else sign[p] * (1 if agree[(min(i, p), max(i, p))] else -1)
        if anchors:
            continue
        area = sum(stats[i]["area"] for i in members)
        vec = np.sum([sign[i] * np.asarray(stats[i]["vector_area"]) for i in members], axis=0)
        if area > 0 and np.linalg.norm(vec) <= _CLOSED_MAX * area:  # encloses a volume: outward
            flip = sum(sign[i] * stats[i]["volume"] for i in members) < 0
        else:  # open: the side most points' own tiles chose
            flip = sizes[members][sign[members] < 0].sum() > sizes[members][sign[members] > 0].sum()
            guessed += len(members)
        if flip:
            sign[members] *= -1
    return sign, guessed


def _settings_key(opts: dict) -> dict:
    vp = opts["viewpoint"]
    return {"version": _VERSION, "method": opts["method"], "mode": opts["mode"], "seed": opts["seed"],
            "model": opts["model_id"], "invalid": opts["invalid"], "airborne": opts["airborne"],
            "sensor_fields": opts["sensor_fields"], "batch_size": opts["batch_size"],
            "confidence": opts["save_confidence"],
            "viewpoint": vp if vp is None or isinstance(vp, str) else np.asarray(vp, dtype=float).tolist()}


def _model_id(model) -> str:
    from .refine import SHIPPED_MODELS, shipped_weights_path

    if model is None:
        return "shipped:" + _sha256(shipped_weights_path())
    if isinstance(model, str) and model in SHIPPED_MODELS:
        return f"shipped-{model}:" + _sha256(shipped_weights_path(model))
    return "file:" + _sha256(Path(model))


def refine_tiles(inputs, out_dir, *, scheduler: str | None = None, n_workers: int = 2,
                 threads_per_worker: int = 1, method: str = "refine", viewpoint=None, airborne: bool | None = None,
                 sensor_fields: tuple[str, ...] | None = None, invalid: str = "error", model=None,
                 mode: str = "auto", batch_size: int = 32, seed: int = 0, device: str = "cpu",
                 tile_points: int = 250_000,
                 save_confidence: bool = False, keep_work: bool = False, progress: bool = True) -> TilesReport:
    """Orient a tiled cloud on a Dask cluster, tile by tile, out of core.

    Parameters
    ----------
    inputs : str, Path or list of paths
        A folder of tile files, a glob pattern, a list of files, or one file.
        One file with more than ``tile_points`` points is first split into
        tiles under ``out_dir`` (:func:`split_cloud`); its tiles' outputs
        then carry a ``source_index`` attribute, the row in the input.
    out_dir : str or Path
        Receives one output per input tile, same name and format, with
        normals (NaN at invalid rows), written atomically, and beside each a
        ``<name>.ocmg.json`` with its key and sign; ``report.json`` at the end.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler
        (``tcp://host:8786``); workers there need ocmg_o3d and the input and
        output folders (a shared file system). Default: a ``LocalCluster``
        of ``n_workers`` processes.
    n_workers, threads_per_worker : int, default 2, 1
        Size of the ``LocalCluster``; ``threads_per_worker`` is also each
        task's torch thread count.
    method : {"refine", "init"}, default "refine"
        OCMG-Net refinement, or only the PCA + MST initialiser.
    viewpoint : None, "up" or array_like (3,), optional
        A sensor for every tile. Default: each tile's own (``sensor_fields``,
        a PCD ``VIEWPOINT``), else ``"up"`` when airborne, else none.
    airborne : bool, optional
        ``True``: orient tiles without a sensor upward (``viewpoint="up"``);
        ``None`` (default): when a LAS/LAZ header's system identifier or
        generating software names airborne scanning (LAS has no standard
        flag); ``False``: never.
    sensor_fields : tuple of str, optional
        Per-point sensor position attributes (three scalar fields or one of
        three).
    invalid : {"error", "keep"}, default "error"
        Tiles with NaN / Inf points fail (reported), or keep them with NaN
        normals.
    model : path, optional
        Weights file (``.safetensors`` with its config); default the shipped model.
    mode, batch_size, seed
        As in :func:`ocmg_o3d.refine_normals_array`.
    device : {"cpu", "cuda", "cuda:N", "auto"}, default "cpu"
        Where each worker runs the network (resolved on the worker: ``auto``
        uses a GPU where that worker has one).
    tile_points : int, default 250_000
        Split size when ``inputs`` is one large file.
    save_confidence : bool, default False
        Also write the ``ocmg_confidence`` attribute.
    keep_work : bool, default False
        Keep the work folder (per-tile normals before their sign) after a
        complete run; it is always kept after a failed one, for resuming.
    progress : bool, default True
        A tqdm bar per round.

    Returns
    -------
    TilesReport
        Also written to ``out_dir/report.json``. Tiles that failed are in
        ``report.failed`` with their error; the others are written.

    Notes
    -----
    Peak memory of a task is that of computing normals on one tile plus
    its halo (:func:`ocmg_o3d.refine_normals_array` without tiling), plus one
    neighbour tile read at a time; the client holds per-tile metadata only.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ImportError("refine_tiles needs dask.distributed: pip install 'ocmg-o3d[dask]'") from exc

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    if invalid not in ("error", "keep"):
        raise ValueError(f"invalid must be 'error' or 'keep'; got {invalid!r}")
    from ._validation import check_seed

    seed = check_seed(seed)
    _check_counts(("n_workers", n_workers, 1), ("threads_per_worker", threads_per_worker, 1),
                  ("tile_points", tile_points, 1000))
    if viewpoint is not None and not isinstance(viewpoint, str):
        viewpoint = np.asarray(viewpoint, dtype=np.float64)
        if viewpoint.shape != (3,) or not np.isfinite(viewpoint).all():
            raise ValueError(f"viewpoint must be None, 'up' or a finite point (3,); got shape {viewpoint.shape}")
        viewpoint = viewpoint.tolist()
    elif isinstance(viewpoint, str) and viewpoint != "up":
        raise ValueError(f"viewpoint string must be 'up'; got {viewpoint!r}")
    if method == "refine":
        from .refine import _inference_net, _resolve_model

        _check_refine_options(mode, batch_size, seed)
        from .refine import check_device_name

        check_device_name(device)
        if model is not None and not isinstance(model, (str, os.PathLike)):
            raise TypeError("model must be None or a path to weights for refine_tiles (workers load it "
                            f"themselves); got {type(model).__name__}")
        k = _inference_net(_resolve_model(None if model is None else str(model))).config.n_patch
    else:
        k = 128
    files = find_tiles(inputs)
    t_start = time.perf_counter()
    out = Path(out_dir)
    work = out / _WORK
    work.mkdir(parents=True, exist_ok=True)
    if len(files) == 1:
        files = split_cloud(files[0], work / "split", tile_points=int(tile_points), progress=progress)
    opts = {"method": method, "mode": mode, "batch_size": int(batch_size), "seed": int(seed),
            "model": None if model is None else str(model), "model_id": _model_id(model) if method == "refine" else "",
            "invalid": invalid, "viewpoint": viewpoint, "airborne": airborne,
            "sensor_fields": list(sensor_fields) if sensor_fields else None, "threads": int(threads_per_worker),
            "work": str(work), "out": str(out), "save_confidence": bool(save_confidence), "device": device}
    settings = json.dumps(_settings_key(opts), sort_keys=True)

    if scheduler is None:
        cluster = LocalCluster(n_workers=int(n_workers), threads_per_worker=int(threads_per_worker),
                               processes=True, dashboard_address=":0")
        client = Client(cluster)
    else:
        cluster, client = None, Client(scheduler)
    try:
        report = _run(client, files, opts, settings, k, progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    report.seconds = time.perf_counter() - t_start
    report.client_peak_rss_gb = _peak_rss_gb()
    _atomic_text(out / "report.json", report.to_json())
    if not report.failed and not keep_work:  # the split tiles stay: a re-run's keys hash them
        split = work / "split"
        for p in work.iterdir():
            if p != split:
                p.unlink()
        if not split.exists():
            work.rmdir()
    return report


def _check_counts(*options) -> None:
    """Raise a ``ValueError`` naming the first ``(name, value, least)`` whose value is not an integer >= least."""
    from ._validation import is_integral

    for name, val, least in options:
        if not is_integral(val) or val < least:
            raise ValueError(f"{name} must be an integer >= {least}; got {val!r}")


def _check_refine_options(mode, batch_size, seed) -> None:
    from .refine import FLIP_MARGIN, _check_options

    _check_options(mode=mode, batch_size=batch_size, flip_margin=FLIP_MARGIN, max_tile_points=None,
                   precision="float32", seed=seed)


def _gather(client, futures: dict, desc: str, progress: bool) -> dict:
    """``{tile: result}`` of ``{future: tile}``; a task that raised (a worker that died on it more than
    Dask's ``allowed-failures`` times: a crash in native code) gives ``{"i": tile, "error": ...}``."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    done = {}
    for fut in tqdm(as_completed(list(futures)), total=len(futures), desc=desc, disable=not progress):
        i = futures[fut]
        try:
            done[i] = fut.result()
        except Exception as exc:  # noqa: BLE001 - per tile
            done[i] = {"i": i, "error": f"{type(exc).__name__}: {exc}"}
    return done


def _run(client, files: list[Path], opts: dict, settings: str, k: int, progress: bool) -> TilesReport:
    from .initializer import _HINT_POINTS

    share = -(-_HINT_POINTS // max(len(files), 1))  # each tile's share of the closed-surface sample
    scans = _gather(client, {client.submit(_scan_task, str(f), opts["invalid"], k, opts["seed"], share,
                                           pure=False): f.name for f in files}, "scan tiles", progress)
    failed = {name: s.get("error", "") for name, s in scans.items() if not s.get("ok")}
    tiles = [dict(scans[f.name], path=str(f)) for f in files if f.name not in failed]
    samples = [t.pop("sample") for t in tiles]
    if tiles:
        opts = {**opts, "hint": _closed_hint(client, samples, opts)}
        results, edges, signs = _orient(client, tiles, opts, settings, progress)
    else:
        results, edges, signs = {}, 0, np.ones(0, int)
    for name, err in failed.items():
        results[name] = TileResult(name, "failed", error=err)
    return TilesReport([results[f.name] for f in files], edges=edges, flipped_parts=int((signs < 0).sum()),
                       worker_peak_rss_gb=client.run(_peak_rss_gb))


def _closed_hint(client, samples: list[np.ndarray], opts: dict):
    """``(points (S,3), closed (S,) bool)``: a sample of the whole cloud (each tile's share, drawn in its scan
    task) and which of its points lie on closed surfaces (:func:`ocmg_o3d.initializer.closed_points`, run in a
    worker); ``None`` where a sensor decides every sign (a viewpoint, airborne) or the sample failed (warned)."""
    if opts["viewpoint"] is not None or opts["airborne"] is True:
        return None
    pts = np.concatenate(samples) if samples else np.zeros((0, 3))
    if len(pts) < _MIN_POINTS:
        return None
    try:
        closed = client.submit(_closed_task, pts, opts["seed"], pure=False).result()
    except Exception as exc:  # noqa: BLE001 - the tiles then judge their own surfaces, as before the hint
        import warnings

        warnings.warn(f"the closed-surface sample failed ({type(exc).__name__}: {exc}); each tile judges its own "
                      "surfaces", RuntimeWarning, stacklevel=2)
        return None
    return pts, closed


def _closed_task(pts: np.ndarray, seed: int) -> np.ndarray:
    from .initializer import closed_points

    return closed_points(pts, seed=seed, origin_rule=False, max_points=len(pts))


def _hint_digest(hint, lo: np.ndarray, hi: np.ndarray) -> str:
    """A digest of the hint's points in the box ``[lo, hi]`` (part of a tile's key: a tile is redone when what
    the whole cloud says about its surfaces changed)."""
    if hint is None:
        return ""
    pts, closed = hint
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    return hashlib.sha256(pts[inside].tobytes() + closed[inside].tobytes()).hexdigest()


def _orient(client, tiles: list[dict], opts: dict, settings: str, progress: bool) -> tuple:
    """Rounds 2-4 on the tiles that passed the scan: ``({name: TileResult}, stitched pairs, signs)``."""
    nbrs = _neighbours(tiles)
    for i, t in enumerate(tiles):
        box = _hint_digest(opts.get("hint"), np.asarray(t["lo"]) - t["margin"], np.asarray(t["hi"]) + t["margin"])
        h = hashlib.sha256((settings + t["sha256"] + "".join(tiles[j]["sha256"] for j in nbrs[i]) + box).encode())
        t["key"] = h.hexdigest()[:32]
    lo = np.min([t["lo"] for t in tiles], axis=0)
    hi = np.max([t["hi"] for t in tiles], axis=0)
    out, work = Path(opts["out"]), Path(opts["work"])
    fixed = {}  # tile -> its components' signs, from an earlier run's output with the same key
    for i, t in enumerate(tiles):
        side = out / (t["name"] + _SIDECAR)
        if side.is_file() and (out / t["name"]).is_file():
            rec = json.loads(side.read_text())
            if rec.get("key") == t["key"]:
                fixed[i] = list(rec["signs"]) if (work / f"{t['key']}.npz").is_file() else [1]
    opts = {**opts, "center": ((lo + hi) / 2).tolist(), "finished": [tiles[i]["name"] for i in fixed]}
    results = {t["name"]: TileResult(t["name"], "skipped", points=t["n"], sign=_tile_sign(fixed[i]))
               for i, t in enumerate(tiles) if i in fixed}
    todo = [i for i in range(len(tiles)) if i not in fixed]
    if not todo:
        return results, 0, np.ones(0, int)
    tiles_f, opts_f = client.scatter([tiles, opts], broadcast=True)
    normals = _gather(client, {client.submit(_normals_task, i, tiles_f, nbrs[i], opts_f, pure=False,
                                             key=f"normals-{i}-{tiles[i]['key']}"): i for i in todo},
                      "normals", progress)
    for i, r in normals.items():
        if "error" in r:
            results[tiles[i]["name"]] = TileResult(tiles[i]["name"], "failed", points=tiles[i]["n"],
                                                   error=r["error"])
    todo = [i for i in todo if "error" not in normals[i]]
    votes_res = _gather(client, {client.submit(_votes_task, i, tiles_f, opts_f, pure=False): i for i in todo},
                        "votes", progress)
    # one sign variable per (tile, component)
    n_comp = {i: len(fixed[i]) for i in fixed}
    n_comp.update({i: int(normals[i]["components"]) for i in todo})
    offset, n_var = {}, 0
    for i in sorted(n_comp):
        offset[i], n_var = n_var, n_var + n_comp[i]
    anchored = {offset[i] + c: sg for i, sgs in fixed.items() for c, sg in enumerate(sgs)}
    stats = [{"sensor": True, "area": 0.0, "vector_area": [0.0, 0.0, 0.0], "volume": 0.0}] * n_var
    sizes = np.zeros(n_var)
    votes = {}
    for i, r in votes_res.items():
        if "error" in r:
            raise RuntimeError(f"tile {tiles[i]['name']}: the vote task failed: {r['error']}")
        for c in range(n_comp[i]):
            v = offset[i] + c
            stats[v] = {"sensor": r["sensor"], "area": r["area"][c], "vector_area": r["vector_area"][c],
                        "volume": r["volume"][c]}
            sizes[v] = r["size"][c]
            if r["sensor"]:  # points that face their sensors keep their signs
                anchored[v] = 1
        for c_i, j, c_j, dot in r["votes"]:
            if j in offset and c_j < n_comp[j]:
                key = (offset[i] + c_i, offset[j] + c_j)
                votes[key] = votes.get(key, 0.0) + dot
    signs, guessed = _solve_signs(n_var, sizes, votes, stats, anchored)
    if guessed:
        import warnings

        from .viewpoint import OrientationWarning

        warnings.warn(f"{guessed} of {n_var} tile parts form open surfaces without a sensor: their signs are "
                      "consistent across tiles, but the global sign is a guess (give viewpoint= or airborne=True)",
                      OrientationWarning, stacklevel=4)
    tile_signs = {i: [int(x) for x in signs[offset[i]:offset[i] + n_comp[i]]] for i in n_comp}
    writes = _gather(client, {client.submit(_write_task, i, tiles_f, tile_signs[i], opts_f, pure=False): i
                              for i in todo}, "write tiles", progress)
    for i in todo:
        t, r, w = tiles[i], normals[i], writes[i]
        results[t["name"]] = (TileResult(t["name"], "failed", points=t["n"], error=w["error"]) if "error" in w
                              else TileResult(t["name"], "written", points=t["n"], sign=_tile_sign(tile_signs[i]),
                                              seconds=r["seconds"] + w["seconds"],
                                              peak_rss_gb=max(r["peak_rss_gb"], w["peak_rss_gb"]),
                                              halo_points=r["halo_points"], reused=r["cached"],
                                              components=n_comp[i]))
    return results, len({(min(a, b), max(a, b)) for a, b in votes}), signs


def _tile_sign(signs: list[int]) -> int:
    """+1 or -1 when every component of a tile got that sign, 0 when they differ."""
    return signs[0] if len(set(signs)) == 1 else 0


# -------------------------------------------------------------------------------------------- splitting

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _ply_vertices(path: Path):
    """``(offset, dtype, count)`` of a binary PLY's vertex records, or ``None`` for any other file."""
    if path.suffix.lower() != ".ply":
        return None
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            return None
        fmt, props, count, in_vertex, first = None, [], None, False, True
        while True:
            line = f.readline()
            if not line:
                return None
            words = line.decode("ascii", "replace").split()
            if not words:
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                if not first:
                    in_vertex = False
                else:
                    in_vertex, first = words[1] == "vertex", False
                    count = int(words[2]) if in_vertex else None
            elif words[0] == "property" and in_vertex:
                if words[1] == "list" or words[1] not in _PLY_TYPES:
                    return None
                props.append((words[2], _PLY_TYPES[words[1]]))
            elif words[0] == "end_header":
                offset = f.tell()
                break
    if fmt not in ("binary_little_endian", "binary_big_endian") or count is None or not props:
        return None
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + t) for n, t in props])
    if not {"x", "y", "z"} <= set(dtype.names):
        return None
    return offset, dtype, count


class _Source:
    """One cloud file read in chunks: ``kind`` ``"ply"`` (binary PLY, read chunk by chunk at its offset),
    ``"las"`` (laspy's chunk iterator) or ``"whole"`` (any other format, read once); ``dtype`` of the raw
    records.

    PLY chunks are read into buffers of their own rather than memory-mapped: pages of a mapping stay
    resident once touched, and the client's peak RSS grew with the file (0.57 GB splitting a 240 MB
    10M-point PLY against 0.39 GB for 2M points, measured with the mapping)."""

    def __init__(self, path: Path):
        self.path = path
        ply = _ply_vertices(path)
        self.las_header = None
        if ply is not None:
            self.kind = "ply"
            self.offset, self.dtype, self.n = ply
        elif path.suffix.lower() in (".las", ".laz"):
            from .cloud_io import _laspy

            with _laspy().open(str(path)) as f:
                self.las_header = f.header
                self.n = int(f.header.point_count)
                self.dtype = f.header.point_format.dtype()
            self.kind = "las"
        else:
            self.kind, self.n, self.dtype = "whole", None, None

    def chunks(self, chunk: int):
        """``(positions (m,3) float64, raw records or the tensor cloud, first row)``."""
        if self.kind == "ply":
            for s in range(0, self.n, chunk):
                rec = self._read(s, min(chunk, self.n - s))
                yield np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64), rec, s
        elif self.kind == "las":
            from .cloud_io import _laspy

            s = 0
            with _laspy().open(str(self.path)) as f:
                for pts in f.chunk_iterator(chunk):
                    pos = np.stack([np.asarray(pts.x), np.asarray(pts.y), np.asarray(pts.z)], axis=1)
                    yield pos.astype(np.float64), pts.array, s
                    s += len(pos)
        else:
            from .cloud_io import read_cloud

            pcd = read_cloud(self.path, invalid="keep")
            self.n = len(pcd.point.positions)
            yield pcd.point.positions.numpy().astype(np.float64), pcd, 0

    def sample(self, chunk: int, size: int = 1_000_000) -> np.ndarray:
        """About ``size`` evenly strided positions (the whole cloud for ``"whole"``)."""
        if self.kind == "whole":
            return next(self.chunks(chunk))[0]
        step = max(1, self.n // size)
        return np.concatenate([pos[(-start) % step::step] for pos, _, start in self.chunks(chunk)])

    def _read(self, start: int, count: int) -> np.ndarray:
        rec = np.fromfile(self.path, dtype=self.dtype, count=count, offset=self.offset + start * self.dtype.itemsize)
        if len(rec) != count:
            raise ValueError(f"{self.path.name}: the header declares {self.n} vertices but the file ends after "
                             f"{start + len(rec)}")
        return rec


def _split_tree(sample: np.ndarray, max_points: int):
    """Recursive median splits of ``sample`` along the longest side until leaves hold ``<= max_points``:
    arrays ``(axis, value, left, right)``, leaves with ``axis = -1`` and ``left`` = leaf number."""
    axis, value, left, right = [], [], [], []
    n_leaves = 0

    def build(idx):
        nonlocal n_leaves
        node = len(axis)
        axis.append(-1)
        value.append(0.0)
        left.append(-1)
        right.append(-1)
        p = sample[idx]
        if len(idx) <= max_points or np.ptp(p, axis=0).max() == 0:
            left[node] = n_leaves
            n_leaves += 1
            return node
        ax = int(np.argmax(np.ptp(p, axis=0)))
        cut = float(np.median(p[:, ax]))
        lo = idx[p[:, ax] < cut]
        hi = idx[p[:, ax] >= cut]
        if not len(lo) or not len(hi):
            left[node] = n_leaves
            n_leaves += 1
            return node
        axis[node], value[node] = ax, cut
        left[node] = build(lo)
        right[node] = build(hi)
        return node

    build(np.arange(len(sample)))
    return np.array(axis), np.array(value), np.array(left), np.array(right), n_leaves


def _leaf_of(points: np.ndarray, tree) -> np.ndarray:
    axis, value, left, right, _ = tree
    node = np.zeros(len(points), dtype=np.int64)
    rows = np.arange(len(points))
    while True:
        inner = axis[node] >= 0
        if not inner.any():
            return left[node]
        ax = np.where(inner, axis[node], 0)
        go_right = points[rows, ax] >= value[node]
        node = np.where(inner, np.where(go_right, right[node], left[node]), node)


def split_cloud(path, out_dir, *, tile_points: int = 250_000, chunk: int = 1_000_000,
                sample_points: int = 1_000_000, progress: bool = True) -> list[Path]:
    """Split one cloud file into tiles of about ``tile_points`` points, without holding it in memory.

    Binary PLY is read in chunks at its offset and LAS/LAZ with laspy's chunk
    iterator, in ``chunk`` rows: one pass draws every ``n / sample_points``-th
    point for the median splits, a second appends each chunk's rows to their
    tiles' part files; other formats are read whole once.
    Tiles are binary PLY files ``tile_00000.ply`` ... with every attribute
    of the input plus ``source_index`` (the row in the input file).
    Deterministic: the same file gives the same tiles. A folder that already
    holds a finished split of the same file (name, size, mtime,
    ``tile_points``) is reused.

    Returns
    -------
    list of Path
        The tile files, in tile order.
    """
    from tqdm import tqdm

    _check_counts(("tile_points", tile_points, 1000), ("chunk", chunk, 1), ("sample_points", sample_points, 1))
    src = Path(path)
    if not src.is_file():
        raise FileNotFoundError(f"{src}: no such file" + (" (a folder: pass one cloud file)" if src.is_dir() else ""))
    dst = Path(out_dir)
    dst.mkdir(parents=True, exist_ok=True)
    st = src.stat()
    stamp = {"file": str(src.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns,
             "tile_points": int(tile_points)}
    manifest = dst / "split.json"
    if manifest.is_file():
        rec = json.loads(manifest.read_text())
        if rec.get("stamp") == stamp and all((dst / n).is_file() for n in rec["tiles"]):
            return [dst / n for n in rec["tiles"]]
    source = _Source(src)
    sample = source.sample(chunk, int(sample_points))
    n = source.n
    finite = np.isfinite(sample).all(axis=1)
    # a leaf of the sample holds tile_points scaled by the sample's share of the cloud
    tree = _split_tree(sample[finite], max(1, int(tile_points * len(sample) / n)))
    n_leaves = tree[4]
    parts = [dst / f".tile_{i:05d}.part" for i in range(n_leaves)]
    for p in parts:
        for q in (p, p.with_suffix(".len"), p.with_suffix(".idx.npy")):
            q.unlink(missing_ok=True)
    pcd_whole = None
    for pos, rec, start in tqdm(source.chunks(chunk), total=-(-(n or 1) // chunk), desc="split",
                                disable=not progress):
        leaf = _leaf_of(np.nan_to_num(pos, nan=0.0, posinf=0.0, neginf=0.0), tree)
        if source.kind == "whole":
            pcd_whole = rec
            rows = np.arange(len(pos), dtype=np.int64)
            for i in range(n_leaves):
                np.save(parts[i].with_suffix(".idx.npy"), rows[leaf == i])
            continue
        for i in np.unique(leaf):
            sel = np.flatnonzero(leaf == i)
            with open(parts[i], "ab") as f:
                f.write(rec[sel].tobytes())
                f.write((sel + start).astype(np.int64).tobytes())  # appended after the records of this chunk
            with open(parts[i].with_suffix(".len"), "ab") as f:
                f.write(np.int64(len(sel)).tobytes())
    ext = src.suffix.lower() if source.kind == "las" else ".ply"
    names = []
    for i in tqdm(range(n_leaves), desc="write tiles", disable=not progress):
        name = f"tile_{i:05d}{ext}"
        if _write_split_tile(dst / name, parts[i], source, pcd_whole):
            names.append(name)
    _atomic_text(manifest, json.dumps({"stamp": stamp, "tiles": names}))
    return [dst / nm for nm in names]


def _index_column(rows: np.ndarray) -> np.ndarray:
    """Input rows as a PLY-writable column: int32 below 2**31 rows, else float64 (exact below 2**53)."""
    return rows.astype(np.int32) if rows.max(initial=0) < 2 ** 31 else rows.astype(np.float64)


def _read_parts(part: Path, dtype) -> tuple:
    """``(records, input rows)`` appended to a tile's part file chunk by chunk."""
    lens = np.fromfile(part.with_suffix(".len"), dtype=np.int64)
    raw = np.fromfile(part, dtype=np.uint8)
    recs, idx, pos = [], [], 0
    for m in lens:
        nb = int(m) * dtype.itemsize
        recs.append(raw[pos:pos + nb].view(dtype))
        idx.append(raw[pos + nb:pos + nb + 8 * int(m)].view(np.int64))
        pos += nb + 8 * int(m)
    return np.concatenate(recs), np.concatenate(idx)


def _write_split_tile(dst: Path, part: Path, source: _Source, pcd_whole) -> bool:
    """Write one split tile from its part files; ``False`` (nothing written) when it got no points."""
    import open3d as o3d

    from .cloud_io import write_cloud

    tmp = dst.with_name(f".{dst.stem}.partial{dst.suffix}")
    if source.kind == "whole":
        idx_file = part.with_suffix(".idx.npy")
        rows = np.load(idx_file)
        idx_file.unlink()
        if not len(rows):
            return False
        t = pcd_whole.select_by_index(o3d.core.Tensor(rows))
        t.point["source_index"] = o3d.core.Tensor(_index_column(rows)[:, None])
        write_cloud(tmp, t)
    elif not part.is_file():
        return False
    else:
        rec, rows = _read_parts(part, source.dtype)
        part.with_suffix(".len").unlink()
        part.unlink()
        if source.kind == "las":
            _write_las_tile(tmp, rec, rows, source.las_header)
        else:
            write_cloud(tmp, _ply_tile(rec, rows))
    os.replace(tmp, dst)
    return True


def _write_las_tile(dst: Path, rec: np.ndarray, rows: np.ndarray, header) -> None:
    """A LAS/LAZ tile: the input's point format, scales, offsets, VLRs (CRS) and system identifier, its raw
    records, plus the extra dimension ``source_index``."""
    import copy

    from .cloud_io import _laspy

    laspy = _laspy()
    hdr = copy.deepcopy(header)
    las = laspy.LasData(hdr, points=laspy.PackedPointRecord(rec.copy(), hdr.point_format))
    las.add_extra_dim(laspy.ExtraBytesParams(name="source_index", type=np.int64))
    las.source_index = rows
    las.update_header()
    las.write(str(dst))


def _ply_tile(rec: np.ndarray, rows: np.ndarray):
    """A tensor cloud of raw PLY vertex records: positions, normals, colours, other fields, ``source_index``."""
    from .cloud_io import _tensor_cloud

    dtype = rec.dtype
    attrs = {}
    names = set(dtype.names)
    taken = {"x", "y", "z"}
    for key, cols in (("normals", ("nx", "ny", "nz")), ("colors", ("red", "green", "blue"))):
        if set(cols) <= names:
            v = np.stack([rec[c] for c in cols], axis=1)
            attrs[key] = v.astype(np.float64) / 255.0 if key == "colors" and v.dtype == np.uint8 else v
            taken |= set(cols)
    for nm in dtype.names:
        if nm not in taken:
            attrs[nm] = np.asarray(rec[nm])
    attrs["source_index"] = _index_column(rows)
    return _tensor_cloud(np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64), attrs)
