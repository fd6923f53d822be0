"""BENCHMARKS.md section 7 (spinning LiDAR): one simulated sweep of a room, its normals' errors as pictures.

Builds the scene of ``ocmg-o3d bench-scans --kinds vlp16`` / ``os64`` for one mesh (``--shape``, a name of
``--split``; the room of ``ocmg_o3d.eval.scans.room_scene`` with the mesh on its floor, seeded as the benchmark
seeds it), casts the sweep and draws, for Open3D PCA at k = 12 and at k = 30 (towards the sensor) and for
``ocmg_o3d`` without a viewpoint, the points coloured by their unoriented error (0 blue .. 45 deg and above
red) and by their oriented error (0 blue .. 90 deg and above red: reversed), seen from above and behind the
sensor. Prints each row's unoriented and oriented RMSE and facing %.
With ``--lidar tls`` (a terrestrial scanner's station) the unoriented error is drawn on the ceiling (the points
more than 45 deg above the station's horizon) seen from below the station, where its circles crowd near the
zenith, and the oriented error on the rest of the room, from above.

    python scripts/plot_lidar_sweep.py --shape homer --lidar vlp16 --out gallery/lidar_vlp16_homer.png
    python scripts/plot_lidar_sweep.py --shape homer --lidar tls --out gallery/tls_station_homer.png
"""
from __future__ import annotations

import argparse
import warnings


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="homer", help="a mesh of the split")
    ap.add_argument("--split", default="test")
    ap.add_argument("--lidar", default="vlp16", choices=("vlp16", "os64", "tls"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="PNG file")
    a = ap.parse_args(argv)

    import numpy as np
    import open3d as o3d

    import ocmg_o3d as oc
    from ocmg_o3d.apps.gallery import Renderer, _panel, error_colors
    from ocmg_o3d.eval import protocol, scan_bench, scans

    shape = protocol.list_shapes(a.split, names=[a.shape])[0]
    s = scan_bench.make_scans(shape, seed=a.seed, kinds=(a.lidar,))[a.lidar]
    p = s.points

    def pca(k):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        return np.asarray(pc.normals).copy()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", oc.OrientationWarning)
        rows = {"Open3D PCA k=12, towards the sensor": pca(12), "Open3D PCA k=30, towards the sensor": pca(30),
                "ocmg_o3d, no viewpoint": oc.refine_normals_array(p, seed=a.seed, return_confidence=False)}
    err, oerr, titles, otitles = {}, {}, [], []
    for name, n in rows.items():
        eo = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, s.normals), -1, 1)))
        e = np.minimum(eo, 180.0 - eo)
        err[name], oerr[name] = e, eo
        f = scans.facing(n, p, s.sensors)
        rmse, rmse_o = float(np.sqrt((e ** 2).mean())), float(np.sqrt((eo ** 2).mean()))
        print(f"{name}: unoriented RMSE {rmse:.2f} deg, oriented {rmse_o:.2f}, facing {f:.2f} %")
        titles.append(f"{name}\nunoriented RMSE {rmse:.1f} deg, {f:.1f} % facing")
        otitles.append(f"{name}\noriented RMSE {rmse_o:.1f} deg (red: reversed)")
    # from above and behind the sensor, looking past it at the mesh
    obj = p[s.on_object].mean(axis=0) if s.on_object.any() else np.array([1.0, 0.0, 0.0])
    d = obj[:2] / (np.linalg.norm(obj[:2]) or 1.0)
    eye = np.array([-6.0 * d[0], -6.0 * d[1], 9.0])
    r = Renderer(560, 420)
    top = bottom = np.ones(len(p), dtype=bool)
    top_eye, what = eye, "sweep"
    if a.lidar == "tls":  # the ceiling from below the station; the rest of the room from above
        top = p[:, 2] > np.linalg.norm(p[:, :2], axis=1)  # more than 45 deg above the horizon
        bottom, top_eye = ~top, np.array([0.0, 0.0, -1.0])
        what = "station (first three: its ceiling from below; last three: the room below it from above)"
    images = [r.cloud(p[top], error_colors(e[top], vmax=45.0), eye=top_eye, point_size=2.0) for e in err.values()]
    images += [r.cloud(p[bottom], error_colors(e[bottom], vmax=90.0), eye=eye, point_size=2.0)
               for e in oerr.values()]
    _panel(images, titles + otitles, a.out,
           f"{a.lidar} {what} of a room with {a.shape}\n({len(p)} points, sensor at the origin): unoriented error "
           "(blue 0, red >= 45 deg), then oriented error (red >= 90 deg)")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
