"""BENCHMARKS.md section 7 (spinning LiDAR): depth frames of thin cables, which the scanline test can take for sweeps.

A wall (1.0 x 0.8 m) with ``--cables`` thin cylinders (``--radii`` in metres, before the scene is scaled to the
virtual camera's object size) lying in front of it, one virtual Kinect frame (``eval.scans.virtual_scan``: 640 x
480, f = 525 px, structured-light noise) stored in the camera's frame. Per frame: the share of line-like
neighbourhoods at ``choose_k``'s ``k`` (over 0.015 is "scanlines"), ``widen_k``'s verdict, and the default
``refine_normals_array`` without a viewpoint as shipped and with the scanline test off (the share threshold
patched to 2), beside Open3D PCA k=30 turned toward the camera. Writes one JSON row per frame and prints a table.

    python scripts/cable_frames.py --out benchmarks/scans_lidar/cables.json
"""
from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from unittest import mock


def _scene(n_cables: int, radius: float, seed: int):
    import numpy as np
    import open3d as o3d

    rng = np.random.default_rng(seed)
    wall = o3d.geometry.TriangleMesh.create_box(1.0, 0.8, 0.02)
    wall.translate((-0.5, -0.4, -0.32))
    parts = [wall]
    for _ in range(n_cables):
        c = o3d.geometry.TriangleMesh.create_cylinder(radius, 0.9, resolution=16, split=8)
        a = rng.uniform(0.0, np.pi)  # the axis nearly in the wall's plane, any direction
        axis = np.array([np.cos(a), np.sin(a), rng.uniform(-0.2, 0.2)])
        axis /= np.linalg.norm(axis)
        c.rotate(o3d.geometry.get_rotation_matrix_from_axis_angle(
            np.cross([0.0, 0.0, 1.0], axis) / np.linalg.norm(np.cross([0.0, 0.0, 1.0], axis))
            * np.arccos(np.clip(axis[2], -1.0, 1.0))), center=(0.0, 0.0, 0.0))
        c.translate((rng.uniform(-0.3, 0.3), rng.uniform(-0.25, 0.25), rng.uniform(-0.25, 0.15)))
        parts.append(c)
    verts, faces, off = [], [], 0
    for m in parts:
        verts.append(np.asarray(m.vertices))
        faces.append(np.asarray(m.triangles) + off)
        off += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cables", default="10,30,60", help="numbers of cables, comma-separated")
    ap.add_argument("--radii", default="0.004,0.008,0.016", help="cable radii (m, before scaling), comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="JSON file")
    a = ap.parse_args(argv)

    import numpy as np
    import open3d as o3d

    from ocmg_o3d import initializer
    from ocmg_o3d.eval import scan_bench, scans
    from ocmg_o3d.refine import refine_normals_array

    def scores(n, s):
        e = scan_bench._angles(n, s.normals)
        eu = np.minimum(e, 180.0 - e)
        return {"rmse_u": float(np.sqrt((eu ** 2).mean())), "rmse_o": float(np.sqrt((e ** 2).mean())),
                "facing": scans.facing(n, s.points, s.sensors)}

    rows = []
    for n_cables in (int(x) for x in a.cables.split(",")):
        for radius in (float(x) for x in a.radii.split(",")):
            v, f = _scene(n_cables, radius, seed=a.seed + n_cables)
            s = scans.to_sensor_frame(scans.virtual_scan(v, f, (0.05, -0.04, 1.0), seed=a.seed + 1))
            p = s.points
            k0 = initializer.choose_k(initializer.noise_statistic(p), len(p))
            share = float((initializer.neighbourhood_spread(p, k0, seed=a.seed) < initializer._LINE_SPREAD).mean())
            row = {"cables": n_cables, "radius_m": radius, "points": len(p), "k": k0, "line_share": share,
                   "widen_k": list(initializer.widen_k(p, k0, seed=a.seed))}
            for label, threshold in (("shipped", initializer._SCANLINE_SHARE), ("no_scanline_test", 2.0)):
                with mock.patch.object(initializer, "_SCANLINE_SHARE", threshold), warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # OrientationWarning: the rows measure the guess
                    n = refine_normals_array(p, seed=a.seed, return_confidence=False, progress=False)
                row[label] = scores(n, s)
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
            pc.orient_normals_towards_camera_location(np.zeros(3))
            row["o3d_k30_cam"] = scores(np.asarray(pc.normals, dtype=np.float64), s)
            rows.append(row)
            print(json.dumps(row), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))
    print("| cables | radius (m) | points | k | line-like share | scanlines, k after | shipped: unoriented / oriented "
          "/ facing % | scanline test off: the same | Open3D k=30 to the camera: the same |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        cells = [f"{r[x]['rmse_u']:.2f} / {r[x]['rmse_o']:.2f} / {r[x]['facing']:.2f}"
                 for x in ("shipped", "no_scanline_test", "o3d_k30_cam")]
        print(f"| {r['cables']} | {r['radius_m']} | {r['points']} | {r['k']} | {r['line_share']:.4f} | "
              f"{'yes' if r['widen_k'][1] else 'no'}, {r['widen_k'][0]} | {' | '.join(cells)} |")


if __name__ == "__main__":
    main()
