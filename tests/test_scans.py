"""Scans (issue 15): sensor-aware orientation, open surfaces without a viewpoint, scan files.

Core tests use virtual depth-camera scans of Open3D's own primitive meshes (exact face normals as
truth); the real Kinect frames of ../shared/data/scans are used where present.
"""
import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

import ocmg_o3d as oc
from ocmg_o3d.eval import scans


def _mesh(kind="torus"):
    import open3d as o3d

    m = (o3d.geometry.TriangleMesh.create_torus(torus_radius=1.0, tube_radius=0.35, radial_resolution=60,
                                                tubular_resolution=30) if kind == "torus"
         else o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=40))
    return np.asarray(m.vertices), np.asarray(m.triangles)


@pytest.fixture(scope="module")
def views():
    v, f = _mesh()
    pos = scans.view_positions(4, np.random.default_rng(3))
    single = scans.virtual_scan(v, f, pos[0], seed=1)
    return {"single": single, "frame": scans.to_sensor_frame(single),
            "merged": scans.merged_scan(v, f, pos[1:], seed=2)}


def _init(points, **kw):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        n, info = oc.estimate_initial_normals(points, return_info=True, **kw)
    return n, info, [x for x in w if issubclass(x.category, oc.OrientationWarning)]


def test_virtual_scan_truth_faces_the_camera(views):
    s = views["single"]
    assert len(s.points) > 30_000, len(s.points)
    assert scans.facing(s.normals, s.points, s.sensors) == 100.0
    # Kinect noise at ~1 m: axial sigma 1.3 mm; the hits lie within a few sigma of the surface
    clean = scans.virtual_scan(*_mesh(), s.sensors[0], seed=1, noise=False)
    assert len(clean.points) == len(s.points)
    assert 0.5e-3 < np.median(np.linalg.norm(s.points - clean.points, axis=1)) < 5e-3


def test_viewpoint_makes_every_normal_face_its_sensor(views):
    s = views["single"]
    n, info, _ = _init(s.points, viewpoint=s.sensors[0])
    assert info.orientation == "viewpoint"
    assert scans.facing(n, s.points, s.sensors) == 100.0
    e = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, s.normals), -1, 1)))
    assert np.sqrt((e ** 2).mean()) < 15, f"oriented RMSE {np.sqrt((e ** 2).mean()):.1f} deg"


def test_per_point_sensors_of_a_merged_scan(views):
    m = views["merged"]
    n, info, _ = _init(m.points, viewpoint=m.sensors)
    assert scans.facing(n, m.points, m.sensors) >= 99.0, scans.facing(n, m.points, m.sensors)


def test_frame_in_its_sensor_frame_faces_the_origin_without_a_viewpoint(views):
    s = views["frame"]
    n, info, warned = _init(s.points)
    assert info.orientation == "origin" and not warned, (info, [str(w.message) for w in warned])
    assert scans.facing(n, s.points, s.sensors) >= 97.0, scans.facing(n, s.points, s.sensors)


def test_open_view_far_from_its_sensor_warns_that_the_sign_is_a_guess(views):
    s = views["single"]  # the object around the origin, the camera 1 m away
    n, info, warned = _init(s.points)
    assert info.orientation == "guess" and len(warned) == 1, info
    assert "global sign is a guess" in str(warned[0].message)
    assert info.open_points == len(s.points)


def test_closed_shape_still_outward_without_warning():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n, info, warned = _init(v + [3.0, -2.0, 1.0])
    assert info.orientation == "outward" and not warned
    assert (np.einsum("ij,ij->i", n, v) > 0).mean() > 0.99


def test_origin_rule_leaves_closed_components_outward(views, monkeypatch):
    # the train split's bunny (closed, stored above its own origin) passed the origin check and had 74 % of
    # its normals turned inward; a closed component keeps pointing outward even when the check passes
    from ocmg_o3d import initializer

    monkeypatch.setattr(initializer, "origin_is_sensor", lambda *a, **kw: (True, {}))
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n, info, warned = _init(v + [0.0, 0.0, 1.5])  # a closed sphere the origin sees from outside
    assert info.orientation == "outward" and not warned, info
    assert (np.einsum("ij,ij->i", n, v) > 0).mean() > 0.99, (np.einsum("ij,ij->i", n, v) > 0).mean()
    f = views["frame"]  # with an open frame beside it: the frame faces the origin, the sphere points out
    p = np.concatenate([f.points, v * 0.05 + f.points.mean(axis=0) + [0.5, 0.0, 0.0]])
    n, info, warned = _init(p)
    assert info.orientation == "origin" and info.open_points == len(f.points), info
    assert scans.facing(n[:len(f.points)], f.points, f.sensors) >= 97.0
    assert (np.einsum("ij,ij->i", n[len(f.points):], v) > 0).mean() > 0.99


def test_a_closed_component_with_consistent_signs_stays_outward_with_some_points_behind(monkeypatch):
    # the second one-layer test (a few points behind others and every sign region one-sided from the origin)
    # must not open a closed object whose signs agree: seen from outside, much of it faces away. Its occluded
    # share is set to 0.15 (closed shapes at the gradient density measured 0.009-0.5, BENCHMARKS.md section 7);
    # the origin passes as the sensor, and the one-sidedness is measured for real
    from ocmg_o3d import initializer

    real = initializer.origin_is_sensor
    monkeypatch.setattr(initializer, "origin_is_sensor", lambda *a, **kw: (True, real(*a, **kw)[1]))
    monkeypatch.setattr(initializer, "_occluded_share", lambda *a, **kw: 0.15)
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    p = v + [0.0, 0.0, 4.0]  # a unit sphere 4 radii from the origin: 37.5 % of its area faces it
    n, info, warned = _init(p)
    assert info.orientation == "outward", info
    got = (np.einsum("ij,ij->i", n, v) > 0).mean()
    assert got > 0.99, f"{100 * got:.2f} % of the sphere points outward, not > 99 %"
    one = real(p, n, np.ones(len(p)), np.zeros(len(p), dtype=np.int64))[1]["one_sided"]
    assert one < initializer._LAYERED_ONE_SIDED - 0.2, f"the sphere is {one:.3f} one-sided from the origin"


def test_up_direction_for_airborne_terrain():
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 100, size=(20000, 2))
    z = 5 * np.sin(xy[:, 0] / 15) * np.cos(xy[:, 1] / 20) + rng.normal(0, 0.05, len(xy))
    p = np.c_[xy, z] + [4.5e5, 5.2e6, 300.0]
    for vp in ("up", oc.Direction((0, 0, 2.0))):
        n, info, _ = _init(p, viewpoint=vp)
        assert info.orientation == "viewpoint" and (n[:, 2] > 0).all(), (n[:, 2] <= 0).sum()


def test_refine_with_viewpoint_faces_and_keeps_order(views):
    s = views["single"]
    idx = np.sort(np.random.default_rng(0).choice(len(s.points), 8000, replace=False))
    p, sensor = s.points[idx], s.sensors[0]
    n, conf = oc.refine_normals_array(p, viewpoint=sensor)
    assert n.shape == p.shape and np.isfinite(n).all()
    assert scans.facing(n, p, s.sensors[idx]) >= 99.5
    cos = np.abs(np.einsum("ij,ij->i", n, (sensor - p) / np.linalg.norm(sensor - p, axis=1, keepdims=True)))
    # confidence with a sensor: 1 beyond 10 degrees from grazing, falling to 0 at grazing
    assert np.allclose(conf, np.clip(cos / np.sin(np.radians(10)), 0, 1))
    with pytest.warns(oc.OrientationWarning):
        _, conf_guess = oc.refine_normals_array(p)
    assert conf_guess.max() <= 0.5, conf_guess.max()


@pytest.mark.parametrize("viewpoint,exc,fragment", [
    ("down", ValueError, "got the string 'down'"),
    (np.zeros(2), ValueError, "got shape (2,)"),
    ([np.nan, 0, 0], ValueError, "is not finite"),
    (object(), TypeError, "got object"),
])
def test_bad_viewpoints_are_named(viewpoint, exc, fragment):
    p = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(exc) as e:
        oc.initial_normals(p, viewpoint=viewpoint)
    assert fragment in str(e.value), str(e.value)


def test_point_at_its_sensor_is_rejected():
    p = np.random.default_rng(0).normal(size=(100, 3))
    p[7] = [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="1 of 100 points coincide with their viewpoint"):
        oc.refine_normals(p, viewpoint=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"viewpoint has 1 of 100 rows with NaN"):
        s = np.ones((100, 3)) * 10
        s[3] = np.nan
        oc.initial_normals(p, viewpoint=s)


def _organized_frame(tmp_path, viewpoint_line="0 0 0 0 1 0 0"):
    """A 64 x 48 depth frame of a sphere in front of a wall (camera at the origin), NaN pixels, PCD."""
    import open3d as o3d

    from ocmg_o3d.cloud_io import write_cloud

    w, h, f = 64, 48, 52.5
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    d = np.stack([u / f, v / f, np.ones_like(u)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c, r = np.array([0, 0, 1.0]), 0.3  # sphere; wall at z = 1.6
    b = d @ c
    disc = b ** 2 - (c @ c - r * r)
    t_s = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t_w = 1.6 / d[:, 2]
    pts = d * np.minimum(t_s, t_w)[:, None]
    pts[np.random.default_rng(0).random(len(pts)) < 0.1] = np.nan  # missing pixels
    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32)))
    path = tmp_path / "frame.pcd"
    write_cloud(path, t, layout={"width": w, "height": h, "viewpoint": tuple(map(float, viewpoint_line.split()))})
    return path, pts


def test_read_viewpoint(tmp_path):
    path, _ = _organized_frame(tmp_path, "0.5 0 -1 0 1 0 0")
    assert np.allclose(oc.read_viewpoint(path), [0.5, 0, -1])
    (tmp_path / "default").mkdir()
    path2, _ = _organized_frame(tmp_path / "default", "0 0 0 1 0 0 0")
    assert oc.read_viewpoint(path2) is None  # the default line written when no sensor is known
    assert np.allclose(oc.read_viewpoint(path2, default_is_sensor=True), 0)


def _run(*args):
    return subprocess.run([sys.executable, "-m", "ocmg_o3d", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_cli_organized_frame_keep_drop_error(tmp_path):
    import open3d as o3d

    from ocmg_o3d.cloud_io import pcd_layout

    src, pts = _organized_frame(tmp_path)
    bad = ~np.isfinite(pts).all(axis=1)
    out = tmp_path / "out.pcd"
    r = _run("init", src, out)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "the file's VIEWPOINT" in r.stdout and f"{int(bad.sum())} of {len(pts)} points are invalid" in r.stdout
    lay = pcd_layout(out)
    assert (lay["width"], lay["height"]) == (64, 48) and lay["viewpoint"] == (0, 0, 0, 0, 1, 0, 0)
    t = o3d.t.io.read_point_cloud(str(out))
    n, p = t.point.normals.numpy().astype(np.float64), t.point.positions.numpy().astype(np.float64)
    assert len(p) == len(pts) and np.array_equal(np.isnan(p).any(axis=1), bad)
    assert np.isnan(n[bad]).all() and np.isfinite(n[~bad]).all()
    assert (np.einsum("ij,ij->i", n[~bad], -p[~bad]) > 0).all()
    r = _run("init", src, tmp_path / "dropped.ply", "--invalid", "drop")
    assert r.returncode == 0 and f"dropped {int(bad.sum())} of {len(pts)}" in r.stdout, r.stderr[-2000:]
    assert len(o3d.t.io.read_point_cloud(str(tmp_path / "dropped.ply")).point.positions) == int((~bad).sum())
    r = _run("refine", src, tmp_path / "x.pcd", "--invalid", "error")
    assert r.returncode == 2 and f"{int(bad.sum())} of {len(pts)} points are invalid" in r.stderr, r.stderr


def test_cli_sensor_fields_and_viewpoint_option(tmp_path, views):
    import open3d as o3d

    m = views["merged"]
    idx = np.sort(np.random.default_rng(0).choice(len(m.points), 20000, replace=False))
    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(m.points[idx]))
    for i, a in enumerate("xyz"):
        t.point["s" + a] = o3d.core.Tensor(m.sensors[idx, i:i + 1])
    src = tmp_path / "merged.ply"
    o3d.t.io.write_point_cloud(str(src), t)
    r = _run("init", src, tmp_path / "out.ply", "--sensor-fields", "sx,sy,sz")
    assert r.returncode == 0, r.stderr[-2000:]
    n = o3d.t.io.read_point_cloud(str(tmp_path / "out.ply")).point.normals.numpy()
    assert scans.facing(n, m.points[idx], m.sensors[idx]) >= 99.0
    r = _run("init", src, tmp_path / "out2.ply", "--sensor-fields", "sx,nope,sz")
    assert r.returncode == 2 and "has no attribute nope" in r.stderr, r.stderr
    r = _run("init", src, tmp_path / "out3.ply", "--viewpoint", "1,2")
    assert r.returncode == 2 and "--viewpoint must be x,y,z" in r.stderr, r.stderr


@pytest.mark.shared
@pytest.mark.parametrize("name", ["frame_20121214T142255.814212.pcd", "five_people.pcd",
                                  "frame_20121214T142256.068683.pcd", "frame_20121214T142256.332395.pcd"])
def test_real_frames_face_their_sensor(shared_data, name):
    from ocmg_o3d.cloud_io import read_cloud

    path = shared_data / "scans" / name
    p = read_cloud(path, invalid="drop").point.positions.numpy().astype(np.float64)
    p = p[np.sort(np.random.default_rng(0).choice(len(p), 30000, replace=False))]
    sensor = np.zeros(3)  # MANIFEST.tsv: every frame's sensor is at the origin
    vp = oc.read_viewpoint(path)
    n, info, warned = _init(p, viewpoint=vp)
    assert scans.facing(n, p, np.broadcast_to(sensor, p.shape)) >= 99.5, (info, scans.facing(n, p, sensor))
    n, info, warned = _init(p)  # no viewpoint: the origin must pass as the sensor
    assert info.orientation == "origin" and not warned, info
    assert scans.facing(n, p, np.broadcast_to(sensor, p.shape)) >= 97.0


@pytest.mark.shared
@pytest.mark.parametrize("size,draw,bar", [(100_000, 0, 99.5), (200_000, 1, 99.9), (None, None, 99.9)])
def test_five_people_at_the_gallery_size_faces_the_origin_without_a_viewpoint(shared_data, size, draw, bar):
    # at 100K points a 5 % region between the people came out "closed" (ragged MST signs, small vector area)
    # and stayed outward, facing away from the camera: 94.95 % facing from 2026-12-18 to 2026-12-20. Then
    # the walls' pass on that region (stop 42), and at 200K the MST's ragged signs alone, took the one-sided
    # share per component below 0.75: the whole scene a guess, 55 % facing. At 200K one component of 3,105
    # points (1.6 %) stays "closed" and outward, more than 10 % of it behind other points: 99.03 % facing,
    # as on 2026-12-20 (commit 2ce8e38); at every point (size None) two such components, 0.133 / 0.102 behind:
    # 99.22 % facing. Since 2026-12-24 a component whose sign regions each face the origin or away, under 0.2
    # behind, is one layer too: 100.000 % at 200K and at every point
    from ocmg_o3d.cloud_io import read_cloud

    p = read_cloud(shared_data / "scans" / "five_people.pcd", invalid="drop").point.positions.numpy()
    if size is not None:
        p = p[np.sort(np.random.default_rng(draw).choice(len(p), size, replace=False))]
    p = p.astype(np.float64)
    n, info, warned = _init(p)
    got = scans.facing(n, p, np.zeros_like(p))
    assert info.orientation == "origin" and got >= bar, (info, got)


def _sheet_seen_from_origin(n=6000, seed=0):
    """A wavy open sheet 2 in front of the origin (z ~ 2), area weights, normals facing the origin."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.8, 0.8, size=(n, 2))
    z = 2.0 + 0.1 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])
    p = np.column_stack([xy, z])
    dz = np.column_stack([0.3 * np.cos(3 * xy[:, 0]) * np.cos(2 * xy[:, 1]),
                          -0.2 * np.sin(3 * xy[:, 0]) * np.sin(2 * xy[:, 1])])
    nrm = np.column_stack([dz, -np.ones(n)])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return p, nrm, np.ones(n)


def test_ragged_signs_of_one_view_still_pass_the_one_sided_check():
    # an MST that left a third of one sheet's signs reversed: per component the sheet looks seen from both
    # sides (one-sided share ~0.6), per sign-consistent region it is one-sided (1.0)
    from ocmg_o3d import initializer
    from ocmg_o3d.viewpoint import ONE_SIDED, origin_is_sensor

    p, nrm, area = _sheet_seen_from_origin()
    nrm = nrm * np.where(p[:, 0] > 0.25, -1.0, 1.0)[:, None]
    label = np.zeros(len(p), dtype=np.int64)
    nbrs = cKDTree(p).query(p, k=11)[1]
    regions = initializer._sign_regions(p, nrm, label, nbrs)
    ok_comp, comp = origin_is_sensor(p, nrm, area, label)
    ok_reg, reg = origin_is_sensor(p, nrm, area, regions)
    assert not ok_comp and comp["one_sided"] < ONE_SIDED, comp
    assert len(np.unique(regions)) == 2, f"{len(np.unique(regions))} regions; want the two sign-consistent halves"
    assert ok_reg and reg["one_sided"] > 0.999, reg


def test_a_consistent_closed_box_is_one_sign_region_and_two_sided():
    # regions part only at sign flips: a box's faces, consistently oriented, stay one region, so a closed box
    # seen from outside (its far faces face away) does not pass as seen from one side
    from ocmg_o3d import initializer
    from ocmg_o3d.viewpoint import ONE_SIDED, origin_is_sensor

    from ocmg_o3d.eval import protocol

    s = next(protocol.make_variants("cube_analytic_sharp", ["clean"], n_points=20_000))
    p = s.points + np.array([0.0, 0.0, 3.0])
    nrm = oc.estimate_initial_normals(p)
    label = np.zeros(len(p), dtype=np.int64)
    regions = initializer._sign_regions(p, nrm, label, cKDTree(p).query(p, k=11)[1])
    assert len(np.unique(regions)) == 1, f"{len(np.unique(regions))} regions on a consistently oriented box"
    ok, st = origin_is_sensor(p, nrm, np.ones(len(p)), regions)
    assert not ok and st["one_sided"] < ONE_SIDED, st


def test_a_single_layer_seen_from_the_origin_is_open_whatever_its_vector_area(views, monkeypatch):
    from ocmg_o3d import initializer

    f = views["frame"]
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    share = initializer._occluded_share
    hidden = [share(v + off, np.zeros(3), 0.03) for off in ([0, 0, 1.5], [0, 0, 5.0], [3.0, 0, 20.0])]
    assert min(hidden) > 0.3, f"a closed sphere seen from outside: hidden shares {hidden}"
    nn = float(np.median(cKDTree(f.points).query(f.points, k=2)[0][:, 1]))
    assert share(f.points, np.zeros(3), nn) < 0.02, share(f.points, np.zeros(3), nn)
    # every component called closed (as ragged MST signs can make one): the frame still faces the origin
    monkeypatch.setattr(initializer, "_encloses", lambda *a, **kw: True)
    n, info, warned = _init(f.points)
    assert info.orientation == "origin" and info.open_points == len(f.points), info
    assert scans.facing(n, f.points, f.sensors) >= 97.0, scans.facing(n, f.points, f.sensors)


def test_facing_colors_mark_points_facing_away():
    from ocmg_o3d.apps.gallery import facing_colors

    p = np.array([[0, 0, 1.0], [0, 0, 2.0]])
    c = facing_colors(np.array([[0, 0, -1.0], [0, 0, 1.0]]), p, np.zeros(3))
    assert c[0, 0] < 0.8 and c[1, 0] > 0.8 and c[1, 1] < 0.1, c  # grey facing, red away


def test_scan_gallery_renders_headless(tmp_path):
    from PIL import Image

    src, _ = _organized_frame(tmp_path)
    r = _run("gallery", "--scan", src, "--out", tmp_path / "g", "--points", "3000")
    assert r.returncode == 0, r.stderr[-3000:]
    for kind in ("normals", "facing", "poisson"):
        im = np.asarray(Image.open(tmp_path / "g" / f"frame_{kind}.png").convert("RGB"))
        assert im.reshape(-1, 3).std(axis=0).max() > 10, f"{kind} picture is blank"


def _room_e57(path, rng):
    """Two scans of a spherical room (radius 3) from inside, with poses; returns the scanner positions."""
    pye57 = pytest.importorskip("pye57", reason="the e57 extra is not installed (pip install 'ocmg-o3d[e57]')")
    poses = [(np.array([0.5, 0.0, 0.2]), np.array([1.0, 0.0, 0.0, 0.0])),
             (np.array([-0.6, 0.4, -0.1]), np.array([np.cos(0.4), 0.0, 0.0, np.sin(0.4)]))]  # 46 deg about z
    e57 = pye57.E57(str(path), mode="w")
    for t, q in poses:
        p = rng.normal(size=(6000, 3))
        p = 3.0 * p / np.linalg.norm(p, axis=1, keepdims=True)
        w, x, y, z = q
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        local = (p - t) @ rot  # world = rot @ local + t
        e57.write_scan_raw({"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2],
                            "intensity": rng.uniform(size=len(p))}, translation=t, rotation=q)
    e57.close()
    return [t for t, _ in poses]


def test_e57_scan_poses_are_the_sensors(tmp_path):
    """A room scanned from inside twice (E57 with poses): read in the global frame, each point with its
    scanner; the CLI orients every normal toward its own scanner (a closed room would otherwise face out)."""
    rng = np.random.default_rng(0)
    src = tmp_path / "room.e57"
    sensors = _room_e57(src, rng)
    pcd = oc.read_cloud(src)
    pts = pcd.point.positions.numpy()
    err = np.abs(np.linalg.norm(pts, axis=1) - 3.0).max()
    assert err < 1e-6, f"poses not applied: points off the room's sphere by {err:.3g} (not applied: ~0.5)"
    sp = pcd.point["sensor_position"].numpy()
    scan = pcd.point["scan_index"].numpy().reshape(-1)
    for i, s in enumerate(sensors):
        assert np.allclose(sp[scan == i], s), f"scan {i}: sensor position not its pose translation"
    out = tmp_path / "room.ply"
    r = subprocess.run([sys.executable, "-m", "ocmg_o3d", "init", str(src), str(out)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "scan poses (2 scanner positions)" in r.stdout, r.stdout
    res = oc.read_cloud(out)
    n, p = res.point.normals.numpy(), res.point.positions.numpy()
    facing = 100 * (np.einsum("ij,ij->i", n, res.point["sensor_position"].numpy() - p) > 0).mean()
    assert facing == 100.0, f"{facing:.3f} % of the room's normals face their scanner"
    with pytest.raises(ValueError, match="E57 is read, not written"):
        oc.write_cloud(tmp_path / "x.e57", res)


def test_scan_training_clouds_are_seeded_and_faced(tmp_path):
    """``load_scan_clouds``: virtual scans of a mesh folder, initial normals facing their sensors, targets
    from the noise-free hits (a sphere: each target within 3 deg of the radial direction), same seed same data."""
    import open3d as o3d

    from ocmg_o3d.net import training

    o3d.io.write_triangle_mesh(str(tmp_path / "ball.ply"), o3d.geometry.TriangleMesh.create_sphere(1.0, 40))
    kw = dict(views=2, merged=1, max_points=4000, seed=3, progress=False)
    clouds = training.load_scan_clouds(str(tmp_path), **kw)
    assert [c.name for c in clouds] == ["ball/scan-view0", "ball/scan-view1", "ball/scan-merged0"]
    for c in clouds:
        assert len(c.points) == 4000, f"{c.name}: {len(c.points)} points, asked for at most 4000 of more hits"
        # prepare_cloud recentres the points: fit the sphere's centre (|p|^2 = 2 p.c + d, least squares)
        a = np.c_[2 * c.points, np.ones(len(c.points))]
        centre = np.linalg.lstsq(a, (c.points ** 2).sum(axis=1), rcond=None)[0][:3]
        radial = (c.points - centre) / np.linalg.norm(c.points - centre, axis=1, keepdims=True)
        off = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", c.target, radial), -1, 1)))
        assert np.percentile(off, 95) <= 3.0, f"{c.name}: targets {np.percentile(off, 95):.2f} deg off radial (95th)"
        agree = float((np.einsum("ij,ij->i", c.init, c.target) > 0).mean())
        assert agree >= 0.99, f"{c.name}: only {100 * agree:.2f} % of initial normals agree with the outward target"
    again = training.load_scan_clouds(str(tmp_path), **kw)
    for a, b in zip(clouds, again):
        assert np.array_equal(a.points, b.points) and np.array_equal(a.init, b.init), f"{a.name} not reproducible"
    other = training.load_scan_clouds(str(tmp_path), **{**kw, "seed": 4})
    assert not np.array_equal(other[0].points, clouds[0].points), "seed did not change the scan"
    with pytest.raises(ValueError, match="views"):
        training.load_scan_clouds(str(tmp_path), views=0, merged=0)


def test_one_view_tells_a_depth_frame_from_two_sheets_and_from_several_views(views):
    """An open cloud without a sensor is taken as one view when some place sees it one layer, every point
    from the side its normal faces (``_one_view``): a frame far from its camera is, views of a torus from
    three sides are not, nor are the two sheets of a slab, however their signs lie (sheets closer than
    ``_LAYER_DEPTH`` of the diagonal read as one noisy layer, as the test split's thin slab does at med noise)."""
    from ocmg_o3d.initializer import _initial_normals, _one_view

    single = _initial_normals(views["single"].points, seed=0)
    assert single.info.orientation == "guess" and single.view is not None
    ok, stats = single.view
    assert ok, f"one view of a torus not taken as one: {stats}"
    merged = _initial_normals(views["merged"].points, seed=0)
    assert merged.info.orientation == "guess" and not merged.view[0], f"three views taken as one: {merged.view[1]}"
    # a slab 0.1 thick (0.07 of its diagonal): two 1 x 1 sheets facing apart, one sign region each
    rng = np.random.default_rng(0)
    n = 4000
    p = np.c_[rng.uniform(0, 1, (2 * n, 2)), np.repeat([0.0, 0.1], n)]
    nrm = np.zeros((2 * n, 3))
    nrm[:n, 2], nrm[n:, 2] = -1.0, 1.0
    nn = float(np.median(cKDTree(p).query(p, k=2)[0][:, 1]))
    for regions in (np.repeat([0, 1], n), np.zeros(2 * n, dtype=np.int64)):
        ok, stats = _one_view(p, nrm, np.ones(2 * n), regions, nn)
        assert not ok and stats["occluded"] >= 0.1, f"a slab's two sheets taken as one view: {stats}"
    ok, stats = _one_view(p[n:], nrm[n:], np.ones(n), np.zeros(n, dtype=np.int64), nn)
    assert ok and stats["occluded"] < 0.1, f"one sheet not taken as one view: {stats}"


def test_a_view_without_its_sensor_gets_the_normals_it_would_get_with_it(views):
    """One view, its sensor unknown: the scan selector's normals are final, as with the sensor given; only
    the global sign (a guess) and the confidence (at most 0.5) differ (BENCHMARKS.md section 4y)."""
    s = views["single"]
    idx = np.sort(np.random.default_rng(0).choice(len(s.points), 8000, replace=False))
    p = s.points[idx]
    with_sensor, _ = oc.refine_normals_array(p, viewpoint=s.sensors[0])
    with pytest.warns(oc.OrientationWarning):
        without, conf = oc.refine_normals_array(p)
    gap = float(np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", with_sensor, without)), 0, 1))).max())
    assert gap < 1e-5, f"unoriented normals {gap:.2e} deg apart with and without the sensor"
    assert conf.max() <= 0.5 and np.isfinite(conf).all(), conf.max()


def test_one_view_signs_turned_toward_its_place_keep_the_global_sign():
    """``toward_view``: in one view, a normal turned more than 20 deg past grazing away from the place that sees
    it reverses; one within that band of grazing keeps its sign; the view's global sign (its side) is kept."""
    from ocmg_o3d.initializer import _VIEW_TURN_DEG, toward_view, view_confidence, view_side

    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(-1, 1, (400, 2)), np.zeros(400)]
    place = np.array([0.0, 0.0, 5.0])
    d = (place - p) / np.linalg.norm(place - p, axis=1, keepdims=True)
    n = d.copy()  # facing the place ...
    far = np.arange(0, 400, 10)  # ... but for these, reversed (a local sign error) ...
    n[far] *= -1
    # ... and these, 10 deg past grazing against it: inside the band, kept
    near = np.arange(5, 400, 50)
    t = np.cross(d[near], [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n[near] = np.cos(np.radians(100)) * d[near] + np.sin(np.radians(100)) * t
    area = np.ones(400)
    for flip in (1.0, -1.0):  # the same view with its global sign the other way
        side = view_side(flip * n, p, area, place)
        assert side == flip, f"side {side} for a view {'facing' if flip > 0 else 'turned away from'} its place"
        out, turned = toward_view(flip * n, p, place, side)
        assert turned == len(far), f"{turned} signs turned; {len(far)} were reversed past {_VIEW_TURN_DEG} deg"
        cos = flip * np.einsum("ij,ij->i", out, d)
        rest = np.setdiff1d(np.arange(400), near)
        assert (cos[rest] > 0).all(), f"{int((cos[rest] <= 0).sum())} normals still against the view's side"
        assert np.array_equal(out[near], flip * n[near]), "normals near grazing were turned"
        conf = view_confidence(out, p, place, side, 10.0)
        assert conf[near].max() == 0.0 and conf[rest].min() > 0.9, (conf[near].max(), conf[rest].min())


def test_one_view_without_a_sensor_needs_no_network_for_its_confidence(views, monkeypatch):
    """One view, sensor unknown, confidence asked for: it comes from the place that sees the view (at most
    0.5, lowest at grazing), so the network does not run; the normals are those returned without it."""
    from ocmg_o3d.net import patches

    s = views["single"]
    idx = np.sort(np.random.default_rng(0).choice(len(s.points), 8000, replace=False))
    p = s.points[idx]
    with pytest.warns(oc.OrientationWarning):
        plain = oc.refine_normals_array(p, return_confidence=False)

    def no_batches(*args, **kw):
        raise AssertionError("the network ran on one view for its confidence")

    monkeypatch.setattr(patches, "build_batch", no_batches)
    with pytest.warns(oc.OrientationWarning):
        normals, conf = oc.refine_normals_array(p)
    assert np.array_equal(normals, plain), "the confidence changed the normals"
    assert np.isfinite(conf).all() and conf.min() >= 0.0 and conf.max() <= 0.5, (conf.min(), conf.max())
    # the truth faces the camera: grazing normals are the least sure
    cos = np.abs(np.einsum("ij,ij->i", s.normals[idx], s.sensors[idx] - p)) / np.linalg.norm(s.sensors[idx] - p, axis=1)
    grazing = cos < np.sin(np.radians(15))  # (rays more than 80 deg off the surface were dropped)
    # (measured 0.41 against 0.48: most points are 0.5, the cap of a guessed sign)
    assert conf[grazing].mean() < conf[~grazing].mean() - 0.05, (
        f"grazing points' confidence {conf[grazing].mean():.3f}, the others' {conf[~grazing].mean():.3f}")


def test_the_one_view_rule_acts_on_tiles(views):
    """Tiles of a view without its sensor each pass as one view (a piece of a view is one): their unoriented
    normals are those of the same tiles with the sensor given."""
    s = views["single"]
    idx = np.sort(np.random.default_rng(1).choice(len(s.points), 20000, replace=False))
    p = s.points[idx]
    with_sensor = oc.refine_normals_array(p, viewpoint=s.sensors[0], max_tile_points=10000, return_confidence=False)
    with pytest.warns(oc.OrientationWarning):
        without = oc.refine_normals_array(p, max_tile_points=10000, return_confidence=False)
    gap = float(np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", with_sensor, without)), 0, 1))).max())
    assert gap < 1e-5, f"tiles' unoriented normals {gap:.2e} deg apart with and without the sensor"


def test_a_scene_without_its_sensor_takes_the_side_without_shadows(monkeypatch):
    """A corner of a room with a ball in it, one depth frame registered far from its camera (no viewpoint, the
    origin no sensor): "outward" is the wrong side of a concave scene; the ball's shadow on the walls is a
    hole in the image from behind them and none from the camera's side, so the frame faces its camera."""
    import open3d as o3d

    from ocmg_o3d import initializer

    def box(size, at):
        m = o3d.geometry.TriangleMesh.create_box(*size)
        return m.translate(at)

    room = box((2, 2, 0.05), (-1, -1, -0.05)) + box((2, 0.05, 1.2), (-1, 1, 0)) + box((0.05, 2, 1.2), (-1.05, -1, 0))
    room += o3d.geometry.TriangleMesh.create_sphere(0.3, 30).translate((0.1, 0.3, 0.3))
    camera = np.array([0.5, -0.8, 0.5]) / np.linalg.norm([0.5, -0.8, 0.5])
    s = scans.virtual_scan(np.asarray(room.vertices), np.asarray(room.triangles), camera, seed=0)
    shift = np.array([100.0, -50.0, 20.0])
    idx = np.sort(np.random.default_rng(0).choice(len(s.points), 20000, replace=False))
    p, sensor = s.points[idx] + shift, np.broadcast_to(s.sensors[0] + shift, (len(idx), 3))
    o = initializer._initial_normals(p, seed=0)
    assert o.info.orientation == "guess" and o.view[0], f"the frame was not taken as one view: {o.view}"
    facing = scans.facing(o.normals, p, sensor)
    assert facing >= 99.0, f"{facing:.2f} % of the frame faces its camera (holes {o.view[1]['holes']:.3f}, " \
                           f"the other side's {o.view[1]['holes_other']:.3f})"
    monkeypatch.setattr(initializer, "_SIDE_MARGIN", np.inf)  # the rule off: the outward guess
    off = scans.facing(initializer._initial_normals(p, seed=0).normals, p, sensor)
    assert off <= 1.0, f"without the shadows' side {off:.2f} % faces the camera: the scene no longer tests the rule"


def test_image_holes_measure_a_square_hole_in_a_sheet():
    """A jittered grid sheet of 90,000 points with a square hole of 4 % of its area, seen from far above: the
    hole's share of the image is 4 % less the cells its rim points reach into; the whole sheet has none (the
    image spacing is taken from a subsample of the points, as for clouds of this size)."""
    from ocmg_o3d.initializer import _image_holes

    g = (np.arange(300) + 0.5) / 150.0 - 1.0
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    rng = np.random.default_rng(0)
    p = np.stack([x, y, np.zeros_like(x)], axis=1) + rng.normal(0.0, 0.001, (len(x), 3))
    place = np.array([0.0, 0.0, 20.0])
    assert _image_holes(p, place) == 0.0, "holes in a sheet without any"
    cut = p[(np.abs(p[:, 0]) > 0.2) | (np.abs(p[:, 1]) > 0.2)]
    share = _image_holes(cut, place)
    # (measured 0.0363: the hole's 133 x 133 spacings in cells of 3, less a rim of partly filled cells)
    assert 0.03 < share < 0.041, f"a square hole of 4 % of the sheet measured {share:.4f} of its image"


# --- spinning LiDAR (scanlines) -------------------------------------------------------------------------------

def _unoriented_rmse(n, truth):
    e = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", n, truth)), 0, 1)))
    return float(np.sqrt((e ** 2).mean()))


@pytest.fixture(scope="module")
def sweeps():
    """One sweep of each simulated LiDAR over a room with a sphere on its floor, in the sensor's frame."""
    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    return {k: scans.to_sensor_frame(scans.lidar_scan(sv, sf, lidar=k, seed=6)) for k in scans.LIDARS}


def test_lidar_sweep_truth_faces_its_sensor_and_marks_the_object(sweeps):
    for kind, s in sweeps.items():
        assert scans.facing(s.normals, s.points, s.sensors) == 100.0, kind
        assert np.allclose(s.sensors, 0.0), kind
        # the sphere (radius 0.75 m, 2.5-4 m out) is a small part of a sweep of the whole room
        share = s.on_object.mean()
        assert 0.005 < share < 0.2, f"{kind}: {share:.3f} of the points on the sphere"
        # its points are those within 0.75 m (+ noise) of its centre
        c = s.points[s.on_object].mean(axis=0)
        assert np.linalg.norm(s.points[s.on_object] - c, axis=1).max() < 0.85, kind
    assert len(sweeps["os64"].points) > 2 * len(sweeps["vlp16"].points)
    with pytest.raises(ValueError, match="lidar must be one of"):
        scans.lidar_scan(*scans.room_scene([]), lidar="hdl64")


def test_widen_k_keeps_k_on_clouds_sampled_over_their_surface(views):
    from ocmg_o3d.initializer import widen_k

    rng = np.random.default_rng(0)
    ball = rng.normal(size=(20_000, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    assert widen_k(ball, 12) == (12, False, False)
    # a depth camera's pixels are as close across its rows as along them
    assert widen_k(np.unique(views["frame"].points, axis=0), 12) == (12, False, False)


def test_vlp16_sweep_widens_k_and_faces_the_origin_without_a_viewpoint(sweeps):
    import open3d as o3d

    s = sweeps["vlp16"]
    n, info, _ = _init(s.points)
    assert info.scanlines and info.sparse_scanlines, info
    assert info.k >= 24, info.k
    # planes through 12 points of one ring turn freely about it: Open3D's 12-neighbour PCA is far off
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s.points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
    k12 = _unoriented_rmse(np.asarray(pcd.normals), s.normals)
    ours = _unoriented_rmse(n, s.normals)
    assert k12 > 40 and ours < 15, f"unoriented RMSE {ours:.1f} deg (Open3D k=12: {k12:.1f}); bar 15"
    # oriented: at 24 or 30 neighbours the far floor's are one ring, and facing the sensor reverses many of them
    # (Open3D k=30 towards the sensor ~36 deg); the points still on one ring take a 96-neighbour normal
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    e30 = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", np.asarray(pcd.normals), s.normals), -1, 1)))
    e = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, s.normals), -1, 1)))
    rmse, rmse30 = float(np.sqrt((e ** 2).mean())), float(np.sqrt((e30 ** 2).mean()))
    assert rmse < 15 and rmse < 0.6 * rmse30, f"oriented RMSE {rmse:.1f} deg (Open3D k=30 to the sensor " \
                                               f"{rmse30:.1f}); bars 15 and 0.6x"
    # a spinning LiDAR sees all around it: the origin passes as its sensor, the room is not turned inside out
    f = scans.facing(n, s.points, s.sensors)
    assert f >= 99.5, f"{f:.2f} % of the points face the sensor; bar 99.5"
    # a k of the caller's own is kept, and the scanlines are still found (were not: inside out, 156-164 deg oriented)
    n48, info48, _ = _init(s.points, k=48)
    f48 = scans.facing(n48, s.points, s.sensors)
    assert info48.k == 48 and info48.scanlines and f48 >= 99.5, f"k {info48.k}, {f48:.2f} % facing"


def test_refine_keeps_the_initial_normals_of_a_vlp16_sweep(sweeps):
    s = sweeps["vlp16"]
    n, _, _ = _init(s.points)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", oc.OrientationWarning)
        r, conf = oc.refine_normals_array(s.points)
        given = oc.refine_normals_array(s.points, init=n, return_confidence=False)
    assert np.array_equal(r, n), f"{(r != n).any(axis=1).mean():.3f} of the normals changed"
    assert np.isfinite(conf).all() and ((conf >= 0) & (conf <= 1)).all()
    # a user's own initial normals of such a sweep are kept too (up to facing)
    assert _unoriented_rmse(given, n) < 1e-6


def test_merged_vlp16_sweeps_keep_their_initial_normals_with_their_sensors():
    import open3d as o3d

    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    parts = [scans.lidar_scan(sv, sf, (x, y, 1.2), lidar="vlp16", seed=i) for i, (x, y) in enumerate([(0, 2), (0, -2)])]
    p = np.concatenate([q.points for q in parts])
    truth = np.concatenate([q.normals for q in parts])
    sensors = np.concatenate([q.sensors for q in parts])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", oc.OrientationWarning)
        n, info = oc.estimate_initial_normals(p, viewpoint=sensors, return_info=True)
        r = oc.refine_normals_array(p, viewpoint=sensors, return_confidence=False)
    # two sweeps' rings cross, yet one doubling of k does not span them: the network would turn these normals
    # (three merged sweeps of BENCHMARKS.md section 7: unoriented 9.54 -> 26.08)
    assert info.scanlines and info.sparse_scanlines, info
    assert np.array_equal(r, n), f"{(r != n).any(axis=1).mean():.3f} of the normals changed"
    assert scans.facing(r, p, sensors) == 100.0
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    ours, k30 = _unoriented_rmse(r, truth), _unoriented_rmse(np.asarray(pcd.normals), truth)
    assert ours < 15 and ours < 0.8 * k30, f"unoriented RMSE {ours:.1f} deg (Open3D k=30: {k30:.1f}); bars 15, 0.8x"


def test_merged_os64_sweeps_have_scanlines_that_one_doubling_spans():
    from ocmg_o3d.initializer import choose_k, noise_statistic, widen_k

    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    p = np.unique(np.concatenate([scans.lidar_scan(sv, sf, (x, y, 1.2), lidar="os64", seed=i).points
                                  for i, (x, y) in enumerate([(0, 2.5), (0, -2.5), (-2, 0)])]), axis=0)
    k0 = choose_k(noise_statistic(p), len(p))
    # three sweeps' rings fill each other's gaps: few neighbourhoods are lines (2-6 %), yet choose_k's k is too
    # small for them (BENCHMARKS.md section 7: init-vp 9.26 deg unoriented at it, 6.63 at twice it)
    assert widen_k(p, k0) == (2 * k0, True, False), (k0, widen_k(p, k0))


def test_os64_sweep_widens_k_and_the_network_gains(sweeps):
    s = sweeps["os64"]
    n, info, _ = _init(s.points)
    assert info.scanlines and not info.sparse_scanlines, info
    assert info.k >= 24, info.k
    f = scans.facing(n, s.points, s.sensors)
    assert f >= 99.5, f"{f:.2f} % of the points face the sensor; bar 99.5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", oc.OrientationWarning)
        r = oc.refine_normals_array(s.points, return_confidence=False)
        tiled = oc.refine_normals_array(s.points, return_confidence=False, max_tile_points=len(s.points) // 4)
    before, after = _unoriented_rmse(n, s.normals), _unoriented_rmse(r, s.normals)
    assert after <= before, f"refined unoriented RMSE {after:.2f} deg, initial {before:.2f}"
    assert scans.facing(r, s.points, s.sensors) >= 99.5
    # in four tiles each finds the scanlines and the origin as its sensor (measured: 6.529 against 6.527 deg)
    t = _unoriented_rmse(tiled, s.normals)
    assert scans.facing(tiled, s.points, s.sensors) >= 99.5, f"{scans.facing(tiled, s.points, s.sensors):.2f} %"
    assert abs(t - after) < 0.1, f"in tiles {t:.3f} deg unoriented, whole {after:.3f}"


def test_scan_bench_lidar_kinds(monkeypatch):
    from ocmg_o3d.eval import scan_bench

    class Ball:
        name = "ball"

        def arrays(self):
            return _mesh("sphere")

    rows = scan_bench.run_scan_benchmark([Ball()], ["init"], kinds=("vlp16", "vlp16-merged"), progress=False)
    assert [r["kind"] for r in rows] == ["vlp16", "vlp16-merged"]
    merged = scan_bench.make_scans(Ball(), kinds=("vlp16-merged",))["vlp16-merged"]
    assert len(np.unique(merged.sensors, axis=0)) == 3 and not np.allclose(merged.sensors, 0.0)
    assert scans.facing(merged.normals, merged.points, merged.sensors) == 100.0
    assert rows[0]["facing"] >= 99.5 and 0 < rows[0]["rmse_u_object"] < rows[0]["rmse_u"] + 30
    table = scan_bench.scan_table(rows)
    assert "**vlp16**" in table and "the mesh's points" in table
    # the CLI accepts the LiDAR kinds and names the ones it does not know
    out = _run("bench-scans", "--kinds", "vlp16,hdl64", "--shapes", "test")
    assert out.returncode != 0 and "hdl64" in out.stderr and "vlp16" in out.stderr


def test_a_terrestrial_station_in_its_own_frame_faces_the_origin_without_a_viewpoint():
    """A terrestrial scanner's station (0.5 deg steps, no scanlines) in a room with a sphere, stored in the
    station's frame: its spacing grows with the range, so the origin passes as its sensor without the field-of-view
    check (before: the closed room turned outward, 4.19 % facing)."""
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import origin_sampling
    from scipy.spatial import cKDTree

    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    s = scans.to_sensor_frame(scans.lidar_scan(sv, sf, lidar="tls", seed=6))
    n, info, _ = _init(s.points)
    assert not info.scanlines and info.orientation == "origin", info
    f = scans.facing(n, s.points, s.sensors)
    assert f >= 99.5, f"{f:.2f} % of the station's points face it; bar 99.5 (measured 100.00; 99.68 before the " \
                      "station's normals came from it thinned)"
    # the same room's surfaces (its first 12 faces) sampled evenly, in the station's frame as to_sensor_frame puts
    # it: not sampled from there (spacing ratio measured 1.180, the station's 0.582)
    even = protocol.sample_mesh(sv, sf[:12], 100_000, np.random.default_rng(0))[0] - [0.0, 0.0, scans.SENSOR_HEIGHT]
    for name, p, want in (("station", s.points, True), ("even", even, False)):
        got, st = origin_sampling(p, cKDTree(p).query(p, k=2)[0][:, 1])
        assert got == want, f"{name}: sampled from the origin {got} (range spread {st['range_spread']:.3f}, " \
                            f"spacing ratio {st['ratio']:.3f}; bar 0.75)"


@pytest.fixture(scope="module")
def coarse_station():
    """A terrestrial station of 1 deg steps (about 53K points) in a room with a sphere, in the station's frame."""
    from unittest import mock

    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    with mock.patch.dict(scans.TERRESTRIAL, {"coarse": (150, -60.0, 89.0, 1.0, 0.003)}):
        return scans.to_sensor_frame(scans.lidar_scan(sv, sf, lidar="coarse", seed=6))


def test_a_station_takes_its_normals_from_the_cloud_thinned_where_its_circles_crowd(coarse_station):
    """Near a station's zenith its azimuth circles lie closer than the range noise: 12 neighbours are a curtain of
    noise across one circle, at right angles to the ceiling. Thinned to the median spacing, they span several."""
    import open3d as o3d

    s = coarse_station
    n, info, _ = _init(s.points)
    # its crowded circles read as scanlines (1.9 % of the neighbourhoods along lines); thinned, they are not
    assert info.thinned and not info.scanlines and info.orientation == "origin", info
    zenith = np.degrees(np.arcsin(s.points[:, 2] / np.linalg.norm(s.points, axis=1))) > 80.0
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s.points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(info.k))
    plain = np.asarray(pc.normals)
    got = {"all": _unoriented_rmse(n, s.normals), "zenith": _unoriented_rmse(n[zenith], s.normals[zenith]),
           "plain zenith": _unoriented_rmse(plain[zenith], s.normals[zenith])}
    assert got["plain zenith"] > 60.0, f"{got}: the case no longer tests the crowding (measured 83.85)"
    assert got["all"] <= 6.0 and got["zenith"] <= 3.0, f"{got}; bars 6 and 3 deg (measured 4.45, 1.56)"
    assert scans.facing(n, s.points, s.sensors) == 100.0
    # the refiner keeps them (its selector's fits crowd as the PCA did), with or without the sensor given
    assert np.array_equal(oc.refine_normals_array(s.points, return_confidence=False), n)
    # the station moved away from the origin, the sensor given as a position: thinned the same way
    shift = np.array([10.0, -4.0, 2.0])
    nv, infov, _ = _init(s.points + shift, viewpoint=shift)
    assert infov.thinned and infov.orientation == "viewpoint", infov
    moved = _unoriented_rmse(nv, s.normals)
    assert abs(moved - got["all"]) < 0.05, f"unoriented {moved:.3f} moved, {got['all']:.3f} in place"


def test_only_a_station_that_sees_all_around_is_thinned(coarse_station):
    """A depth camera's frame is also sampled from its sensor (the real Kinect frames pass origin_sampling), but
    its field of view is narrow: no thinning there, nor with a sensor per point or a far one."""
    from ocmg_o3d.initializer import common_sensor, station_voxel

    p = coarse_station.points
    voxel = station_voxel(p)
    nearest = cKDTree(p).query(p, k=2)[0][:, 1]
    assert voxel is not None and abs(voxel - np.median(nearest)) < 1e-6, (voxel, np.median(nearest))
    shift = np.array([10.0, -4.0, 2.0])  # the station elsewhere, its position given
    assert abs(station_voxel(p + shift, shift) - voxel) < 1e-6
    d = p / np.linalg.norm(p, axis=1, keepdims=True)
    frame = p[d @ np.array([1.0, 0.0, 0.0]) > np.cos(np.radians(30.0))]  # a 30 deg half field of view
    assert len(frame) > 2000 and station_voxel(frame) is None, len(frame)
    np.testing.assert_allclose(common_sensor(p, -d), 0.0, atol=1e-9)
    far = np.broadcast_to([0.0, 0.0, 1.0], p.shape)
    own = np.random.default_rng(0).normal(size=p.shape) + [0.0, 0.0, 5.0]  # a sensor per point
    own_rays = (own - p) / np.linalg.norm(own - p, axis=1, keepdims=True)
    assert common_sensor(p, far) is None and common_sensor(p, own_rays) is None
    assert station_voxel(p, own) is None


def test_merged_stations_and_a_station_in_tiles_are_thinned_too(coarse_station):
    """Two stations of one room registered into its frame, each point with its station: each is tested as a
    station of its own points, and the whole cloud is thinned. A station refined in tiles is thinned as a whole."""
    from unittest import mock

    s = coarse_station
    zenith = np.degrees(np.arcsin(s.points[:, 2] / np.linalg.norm(s.points, axis=1))) > 80.0
    tiles = oc.refine_normals_array(s.points, max_tile_points=len(s.points) // 4, return_confidence=False)
    got = _unoriented_rmse(tiles[zenith], s.normals[zenith])
    assert got <= 3.0, f"near the zenith, in 4 tiles: {got:.2f} deg; bar 3 (measured 1.71; 31.76 when each tile " \
                       "decided by itself)"
    sv, sf = scans.room_scene([_mesh("sphere")], seed=5)
    places = [(0.0, 0.0, scans.SENSOR_HEIGHT), (-3.0, 1.5, scans.SENSOR_HEIGHT)]
    with mock.patch.dict(scans.TERRESTRIAL, {"coarse": (150, -60.0, 89.0, 1.0, 0.003)}):
        two = [scans.lidar_scan(sv, sf, at, lidar="coarse", seed=7 + i) for i, at in enumerate(places)]
    p, truth, sensors = (np.concatenate([getattr(x, a) for x in two]) for a in ("points", "normals", "sensors"))
    n, info, _ = _init(p, viewpoint=sensors)
    rel = p - sensors
    up = np.degrees(np.arcsin(rel[:, 2] / np.linalg.norm(rel, axis=1))) > 80.0
    got = {"all": _unoriented_rmse(n, truth), "zenith": _unoriented_rmse(n[up], truth[up])}
    assert info.thinned and info.orientation == "viewpoint", info
    assert got["all"] <= 6.0 and got["zenith"] <= 3.0, f"{got}; bars 6 and 3 deg"
    assert scans.facing(n, p, sensors) == 100.0
