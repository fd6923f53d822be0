"""The scan benchmark: virtual depth-camera scans of meshes (exact truth) and real scans (facing).

Kinds of virtual scan, per mesh (:mod:`ocmg_o3d.eval.scans`):

- ``view``: one frame, stored in the mesh's frame (the camera away from the origin);
- ``frame``: the same frame moved into its camera's frame (camera at the origin, as depth frames
  and scanner exports are stored);
- ``merged``: ``--merged`` frames from other seeded positions, concatenated, each point keeping its
  sensor;
- ``vlp16``, ``os64``: one sweep of a spinning LiDAR (:func:`ocmg_o3d.eval.scans.lidar_scan`) 1.2 m above
  the floor of a 16 x 12 x 3 m room in which the mesh stands (0.75 m bounding-sphere radius, 2.5-4 m away),
  stored in the sensor's frame (sensor at the origin), as such scanners write their sweeps; not subsampled;
- ``vlp16-merged``, ``os64-merged``: three such sweeps from places 2.5 m either side of the room's centre
  (across the line to the mesh) and 2 m behind it, concatenated in the room's frame, each point with its sensor
  (a mapping run's registered sweeps);
- ``tls``: one station of a terrestrial laser scanner (:data:`ocmg_o3d.eval.scans.TERRESTRIAL`: 0.5 degree
  steps, no scanlines) at the same place in the same room, stored in its own frame;
- ``tls-merged``: three stations at the places of the merged sweeps, in the room's frame, each point with its
  station (a registered multi-station scan).
  Their rows also give the unoriented RMSE on the mesh's points alone (the room's walls are most of a sweep).

Estimators (``-vp``: given the sensor position, per point for merged scans):

- ``o3d-mst``: Open3D PCA k=30 + ``orient_normals_consistent_tangent_plane(10)``;
- ``o3d-cam``: Open3D PCA k=30 + ``orient_normals_towards_camera_location`` (the sensor; for merged
  scans each point is flipped toward its own sensor, which that function cannot do);
- ``o3d-k<K>`` (unoriented reference: Open3D PCA at that k, MST-oriented);
- ``init``, ``init-vp``, ``ocmg``, ``ocmg-vp``: this package without / with the viewpoint;
- any other name of :mod:`ocmg_o3d.eval.bench`, without the viewpoint: the peers ``meshlab-k<K>``,
  ``jet-k<K>``, ``ipsr``.

Per scan and estimator: unoriented and oriented RMSE against the hit faces' normals, facing %
(``n . (s - p) > 0``), % of points in wrongly oriented regions larger than 1 % of the cloud, seconds.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from . import scans

__all__ = ["ESTIMATORS", "run_scan_benchmark", "run_real_scans", "scan_table"]

ESTIMATORS = ("o3d-mst", "o3d-cam", "init", "init-vp", "ocmg", "ocmg-vp")
KINDS = ("view", "frame", "merged")
#: kinds of scan that are sweeps of a spinning LiDAR or a terrestrial scanner's station (not in the default ``--kinds``)
LIDAR_KINDS = ("vlp16", "os64", "vlp16-merged", "os64-merged", "tls", "tls-merged")


def _o3d_pca(points: np.ndarray, k: int):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    return pc


def _estimate(name: str, points: np.ndarray, sensors: np.ndarray, seed: int, model) -> np.ndarray:
    """Normals of one estimator; ``sensors`` (N, 3) is used only by the ``-vp`` and ``o3d-cam`` rows."""
    from ..initializer import estimate_initial_normals
    from ..refine import refine_normals_array
    from ..viewpoint import face
    from .bench import _o3d_pca_mst

    single = bool(np.allclose(sensors, sensors[0]))
    vp = sensors[0] if single else sensors
    if name == "o3d-mst" or name.startswith("o3d-k"):
        return _o3d_pca_mst(points, 30 if name == "o3d-mst" else int(name[5:]), 10, seed)
    if name == "o3d-cam":
        pc = _o3d_pca(points, 30)
        if single:
            pc.orient_normals_towards_camera_location(vp)
            return np.asarray(pc.normals, dtype=np.float64).copy()
        return face(np.asarray(pc.normals, dtype=np.float64), sensors - points)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # OrientationWarning: the benchmark measures the guess instead
        if name == "init":
            return estimate_initial_normals(points, seed=seed)
        if name == "init-vp":
            return estimate_initial_normals(points, viewpoint=vp, seed=seed)
        if name == "ocmg":
            return refine_normals_array(points, model=model, seed=seed, return_confidence=False)
        if name == "ocmg-vp":
            return refine_normals_array(points, viewpoint=vp, model=model, seed=seed, return_confidence=False)
    from .bench import get_estimator  # any other name: a viewpoint-free estimator of the closed-shape benchmark

    try:
        est = get_estimator(name, model=model)
    except ValueError:
        raise ValueError(f"unknown scan estimator {name!r}; use {', '.join(ESTIMATORS)}, o3d-k<K>, meshlab-k<K>, "
                         "jet-k<K>, ipsr or another name of ocmg-o3d bench") from None
    return est.fn(points, seed)


def _angles(n: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, truth), -1.0, 1.0)))


def _score(name, kind, shape, n, scan, seconds):
    e = _angles(n, scan.normals)
    eu = np.minimum(e, 180.0 - e)
    row = {"estimator": name, "kind": kind, "shape": shape, "n_points": len(n), "seconds": seconds,
           "rmse_u": float(np.sqrt((eu ** 2).mean())), "rmse_o": float(np.sqrt((e ** 2).mean())),
           "facing": scans.facing(n, scan.points, scan.sensors),
           "wrong_regions": scans.wrong_region_fraction(scan.points, n, scan.sensors)}
    if scan.on_object is not None and scan.on_object.any():
        row["rmse_u_object"] = float(np.sqrt((eu[scan.on_object] ** 2).mean()))
    return row


def make_scans(shape, *, merged: int = 3, seed: int = 0, max_points: int | None = None,
               kinds: Sequence[str] = KINDS) -> dict:
    """The virtual scans of one mesh of ``kinds`` (see the module docstring), seeded by shape name.

    ``max_points`` subsamples the depth-camera kinds; LiDAR sweeps are kept whole (their ring structure is the
    point)."""
    from .protocol import shape_seed

    v, f = shape.arrays()
    rng = np.random.default_rng(shape_seed(shape.name, seed))
    pos = scans.view_positions(1 + merged, rng)
    base = shape_seed(shape.name, seed) % (2 ** 31)
    out = {}
    if {"view", "frame"} & set(kinds):
        view = scans.virtual_scan(v, f, pos[0], seed=base, name=shape.name)
        out.update(view=view, frame=scans.to_sensor_frame(view))
    if merged and "merged" in kinds:
        out["merged"] = scans.merged_scan(v, f, pos[1:], seed=base + 1, name=shape.name)
    if max_points:
        for k, s in out.items():
            if len(s.points) > max_points:
                idx = np.sort(np.random.default_rng(base).choice(len(s.points), max_points, replace=False))
                out[k] = scans.Scan(s.name, s.points[idx], s.normals[idx], s.sensors[idx])
    lidars = [k for k in LIDAR_KINDS if k in kinds]
    if lidars:
        sv, sf = scans.room_scene([(v, f)], seed=base + 2)
        for k in lidars:
            lidar = k.split("-")[0]
            if not k.endswith("-merged"):
                out[k] = scans.to_sensor_frame(scans.lidar_scan(sv, sf, lidar=lidar, seed=base + 3, name=shape.name))
                continue
            # three sweeps from places away from the mesh, in the room's frame, each point with its sensor
            to = sv[8:, :2].mean(axis=0)  # the mesh (room_scene puts the room's 8 corners first)
            to /= np.linalg.norm(to) or 1.0
            side = np.array([-to[1], to[0]])
            places = [(*(2.5 * side), scans.SENSOR_HEIGHT), (*(-2.5 * side), scans.SENSOR_HEIGHT),
                      (*(-2.0 * to), scans.SENSOR_HEIGHT)]
            sweeps = [scans.lidar_scan(sv, sf, pos, lidar=lidar, seed=base + 4 + i, name=shape.name)
                      for i, pos in enumerate(places)]
            out[k] = scans.Scan(shape.name, *(np.concatenate([getattr(s, a) for s in sweeps])
                                              for a in ("points", "normals", "sensors", "on_object")))
    return out


def run_scan_benchmark(shapes: Sequence, estimators: Sequence[str] = ESTIMATORS, *, kinds: Sequence[str] = KINDS,
                       merged: int = 3, seed: int = 0, model=None, max_points: int | None = None,
                       progress: bool = True, on_row=None) -> list[dict]:
    """Score ``estimators`` on the virtual scans of ``shapes``; one row per (estimator, kind, shape)."""
    from tqdm import tqdm

    rows = []
    for shape in tqdm(shapes, desc="scan shapes", disable=not progress):
        sc = make_scans(shape, merged=merged if "merged" in kinds else 0, seed=seed, max_points=max_points,
                        kinds=kinds)
        for kind in kinds:
            scan = sc[kind]
            for name in estimators:
                t0 = time.perf_counter()
                n = _estimate(name, scan.points, scan.sensors, seed, model)
                row = _score(name, kind, shape.name, n, scan, time.perf_counter() - t0)
                rows.append(row)
                if on_row is not None:
                    on_row(row)
    return rows


def run_real_scans(files: Sequence, estimators: Sequence[str] = ESTIMATORS, *, n_points: int = 100_000,
                   seed: int = 0, model=None, progress: bool = True) -> list[dict]:
    """Facing %, wrong regions and seconds on real scans whose file records the sensor (PCD VIEWPOINT).

    NaN points are removed first and ``n_points`` are drawn (seeded), as a user of an organized frame
    would with ``--invalid drop``.
    """
    from tqdm import tqdm

    from ..cloud_io import read_cloud
    from ..viewpoint import read_viewpoint

    rows = []
    for f in tqdm(list(files), desc="real scans", disable=not progress):
        vp = read_viewpoint(f, default_is_sensor=True)  # the files of ../shared/data/scans: origin, MANIFEST.tsv
        if vp is None:
            warnings.warn(f"{f}: records no sensor position; skipped", stacklevel=2)
            continue
        p = read_cloud(f, invalid="drop").point.positions.numpy().astype(np.float64)
        if len(p) > n_points:
            p = p[np.sort(np.random.default_rng(seed).choice(len(p), n_points, replace=False))]
        sensors = np.broadcast_to(vp, p.shape)
        for name in estimators:
            t0 = time.perf_counter()
            n = _estimate(name, p, sensors, seed, model)
            dt = time.perf_counter() - t0
            rows.append({"estimator": name, "kind": "real", "shape": Path(f).name, "n_points": len(p),
                         "seconds": dt, "facing": scans.facing(n, p, sensors),
                         "wrong_regions": scans.wrong_region_fraction(p, n, sensors)})
    return rows


def scan_table(rows: list[dict]) -> str:
    """Markdown: per kind, per estimator, the means over shapes (and, without a viewpoint, how often
    the global sign came out right: facing > 50 %)."""
    out = []
    for kind in [k for k in (*KINDS, *LIDAR_KINDS, "real") if any(r["kind"] == k for r in rows)]:
        rk = [r for r in rows if r["kind"] == kind]
        names = list(dict.fromkeys(r["estimator"] for r in rk))
        virtual = kind != "real"
        objects = any("rmse_u_object" in r for r in rk)
        out.append(f"\n**{kind}** ({len(set(r['shape'] for r in rk))} scans, "
                   f"{np.mean([r['n_points'] for r in rk]) / 1000:.0f}K points on average)\n")
        head = "| estimator | " + ("unoriented RMSE | oriented RMSE | " if virtual else "") + \
               ("unoriented RMSE, the mesh's points (scans that hit it) | " if objects else "") + \
               "facing % (mean) | facing % (worst) | global sign right | wrong regions % | s / scan |"
        out.append(head)
        out.append("|" + "---|" * (head.count("|") - 1))
        for name in names:
            r = [x for x in rk if x["estimator"] == name]
            right = sum(x["facing"] > 50 for x in r)
            cells = [name]
            if virtual:
                cells += [f"{np.mean([x['rmse_u'] for x in r]):.2f}", f"{np.mean([x['rmse_o'] for x in r]):.2f}"]
            if objects:
                hit = [x["rmse_u_object"] for x in r if "rmse_u_object" in x]
                cells.append(f"{np.mean(hit):.2f} ({len(hit)})" if hit else "-")
            cells += [f"{np.mean([x['facing'] for x in r]):.2f}", f"{min(x['facing'] for x in r):.2f}",
                      f"{right} / {len(r)}", f"{np.mean([x['wrong_regions'] for x in r]):.2f}",
                      f"{np.mean([x['seconds'] for x in r]):.1f}"]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def write_results(rows: list[dict], out: Path) -> tuple[Path, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scan_results.json").write_text(json.dumps(rows, indent=1))
    (out / "scan_bench.md").write_text(scan_table(rows))
    return out / "scan_results.json", out / "scan_bench.md"
