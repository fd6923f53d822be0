"""Tiled clouds on Dask (issue 17): same normals as the single-process tiled path, signs consistent across
tile borders, a killed worker, resuming, bad tiles, splitting one large file out of core.

Clouds are generated here (a torus and a height field with exact normals), cut into tile files.
"""
import json
import os
import signal
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

pytest.importorskip("dask.distributed", reason="the dask extra is not installed (pip install 'ocmg-o3d[dask]')")

import ocmg_o3d as oc  # noqa: E402
from ocmg_o3d.eval import shapes  # noqa: E402

pytestmark = pytest.mark.slow


def _cloud(points, **attrs):
    import open3d as o3d

    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float64)))
    for k, v in attrs.items():
        t.point[k] = o3d.core.Tensor(np.ascontiguousarray(v))
    return t


def _torus(n, seed=0):
    return shapes.analytic_shape("torus_analytic").sample(n, np.random.default_rng(seed))


def _height_field(n, seed=0, offset=(50.0, -20.0, 7.0)):
    """An open, wavy surface far from the origin: ``z = 0.15 sin(2x) cos(1.5y)`` on [0, 4] x [0, 4]."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 4, size=(n, 2))
    z = 0.15 * np.sin(2 * xy[:, 0]) * np.cos(1.5 * xy[:, 1])
    gx = 0.3 * np.cos(2 * xy[:, 0]) * np.cos(1.5 * xy[:, 1])
    gy = -0.225 * np.sin(2 * xy[:, 0]) * np.sin(1.5 * xy[:, 1])
    normals = np.stack([-gx, -gy, np.ones(n)], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.column_stack([xy, z]) + np.asarray(offset), normals


def _write_grid(folder, points, cells=(2, 2), ext=".ply"):
    """Cut ``points`` into ``cells`` tiles by x and y quantiles; returns ``[(file, rows)]``."""
    folder.mkdir(parents=True, exist_ok=True)
    qx = np.quantile(points[:, 0], np.linspace(0, 1, cells[0] + 1)[1:-1])
    qy = np.quantile(points[:, 1], np.linspace(0, 1, cells[1] + 1)[1:-1])
    cell = np.searchsorted(qx, points[:, 0]) * cells[1] + np.searchsorted(qy, points[:, 1])
    out = []
    for c in range(cells[0] * cells[1]):
        rows = np.flatnonzero(cell == c)
        f = folder / f"t{c:02d}{ext}"
        oc.write_cloud(f, _cloud(points[rows]))
        out.append((f, rows))
    return out


def _gather(out_dir, tiles, n):
    normals = np.full((n, 3), np.nan)
    for f, rows in tiles:
        normals[rows] = oc.read_cloud(out_dir / f.name).point.normals.numpy()
    return normals


def _deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1)))


@pytest.fixture(scope="module")
def scheduler():
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def test_two_workers_match_single_process_tiled_path(tmp_path, scheduler):
    """Refine a torus cut into 4 tile files on 2 workers; compare with refine_normals_array's own tiling."""
    pts, truth = _torus(24_000)
    tiles = _write_grid(tmp_path / "in", pts)
    rep = oc.refine_tiles(tmp_path / "in", tmp_path / "out", scheduler=scheduler, progress=False)
    assert not rep.failed, rep.failed
    # the 4 quadrants form a ring of 4 pairs; diagonal ones meet only across the hole
    assert rep.edges == 4, f"4 quadrant tiles of a torus should form 4 stitched pairs; got {rep.edges}"
    dask_n = _gather(tmp_path / "out", tiles, len(pts))
    single = oc.refine_normals_array(pts, max_tile_points=6_000)[0]
    agree = 100 * (np.einsum("ij,ij->i", dask_n, single) > 0).mean()
    assert agree >= 99.9, f"sign agreement with the single-process tiled path {agree:.3f} % < 99.9 %"
    outward = 100 * (np.einsum("ij,ij->i", dask_n, truth) > 0).mean()
    assert outward >= 99.9, f"only {outward:.3f} % of the torus outward"
    # the two tilings differ (quadrant files vs median splits), so directions differ near their borders
    diff = np.median(np.minimum(_deg(dask_n, single), 180 - _deg(dask_n, single)))
    assert diff < 1.0, f"median angle to the single-process result {diff:.3f} deg >= 1 deg"


def test_open_surface_signs_consistent_across_every_border(tmp_path, scheduler):
    """9 tiles of an open height field, no sensor: each tile's own global sign is a guess; after stitching
    every tile (and every border) agrees; with airborne=True all face up."""
    pts, truth = _height_field(45_000)
    tiles = _write_grid(tmp_path / "in", pts, cells=(3, 3))
    with pytest.warns(oc.OrientationWarning, match="global sign is a guess"):
        rep = oc.refine_tiles(tmp_path / "in", tmp_path / "out", scheduler=scheduler, method="init",
                              progress=False)
    assert rep.edges >= 12, f"a 3 x 3 grid has 12 edge-sharing pairs; stitched {rep.edges}"
    n = _gather(tmp_path / "out", tiles, len(pts))
    up = np.einsum("ij,ij->i", n, truth) > 0
    for f, rows in tiles:
        share = up[rows].mean()
        assert share > 0.999 or share < 0.001, f"{f.name}: {100 * share:.2f} % up: not one consistent sign"
    assert up.mean() > 0.999 or up.mean() < 0.001, f"tiles disagree: {100 * up.mean():.2f} % up overall"
    rep = oc.refine_tiles(tmp_path / "in", tmp_path / "up", scheduler=scheduler, method="init",
                          airborne=True, progress=False)
    n = _gather(tmp_path / "up", tiles, len(pts))
    up = 100 * (np.einsum("ij,ij->i", n, truth) > 0).mean()
    assert up == 100.0, f"airborne: {up:.3f} % facing up, not all"


def test_stitching_flips_a_tile_given_the_wrong_way():
    """The sign solve on its own: a chain of 4 tiles whose overlaps say 'tile 2 is reversed'."""
    from ocmg_o3d.distributed import _solve_signs

    votes = {(0, 1): 50.0, (1, 0): 45.0, (1, 2): -40.0, (2, 1): -42.0, (2, 3): 30.0, (3, 2): 33.0}
    # an open sheet (vector area = area) whose tiles 2 and 3 came out reversed
    stats = [{"area": 1.0, "vector_area": [0, 0, z], "volume": 0.0, "sensor": False} for z in (1, 1, -1, -1)]
    signs, guessed = _solve_signs(4, np.array([10, 20, 10, 10]), votes, stats, {})
    assert signs.tolist() == [1, 1, -1, -1], f"{signs}: the side of the larger tiles (30 of 50 points) wins"
    assert guessed == 4
    # a closed surface: the stitched group is turned outward (its volume positive)
    closed = [{"area": 1.0, "vector_area": [0, 0, 0], "volume": v, "sensor": False} for v in (-1, -2, 1, 1)]
    signs, guessed = _solve_signs(4, np.array([10, 20, 10, 10]), votes, closed, {})
    assert signs.tolist() == [-1, -1, 1, 1] and guessed == 0, signs
    signs, _ = _solve_signs(4, np.array([10, 20, 10, 10]), votes, stats, {3: 1})  # a finished tile anchors
    assert signs.tolist() == [-1, -1, 1, 1], signs


def test_killed_worker_same_result(tmp_path):
    """Kill one of 2 workers while it computes normals: Dask retries the task, the result is identical."""
    from dask.distributed import Client, LocalCluster

    pts, _ = _torus(24_000, seed=1)
    _write_grid(tmp_path / "in", pts)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        ref = oc.refine_tiles(tmp_path / "in", tmp_path / "ref", scheduler=cluster.scheduler_address,
                              progress=False)
        pids = client.run(os.getpid)
        killed = []

        def killer():
            deadline = time.time() + 300
            while time.time() < deadline and not killed:
                for addr, keys in client.processing().items():
                    if any(str(k).startswith("normals-") for k in keys) and addr in pids:
                        time.sleep(1.0)  # well inside the task (several seconds on one thread)
                        os.kill(pids[addr], signal.SIGKILL)
                        killed.append(addr)
                        return
                time.sleep(0.05)

        th = threading.Thread(target=killer, daemon=True)
        th.start()
        rep = oc.refine_tiles(tmp_path / "in", tmp_path / "kill", scheduler=cluster.scheduler_address,
                              progress=False)
        th.join(timeout=10)
    assert killed, "no worker was killed (no normals task seen running)"
    assert not rep.failed and [t.sign for t in rep.tiles] == [t.sign for t in ref.tiles]
    for f in sorted((tmp_path / "ref").glob("t*.ply")):
        a = oc.read_cloud(f).point.normals.numpy()
        b = oc.read_cloud(tmp_path / "kill" / f.name).point.normals.numpy()
        worst = _deg(a, b).max()
        assert worst < 1e-4, f"{f.name}: after the killed worker normals differ by up to {worst:.2e} deg"


def test_resume_skips_finished_tiles_and_reuses_work(tmp_path, scheduler):
    pts, _ = _height_field(30_000, seed=3)
    _write_grid(tmp_path / "in", pts, cells=(3, 2))
    out = tmp_path / "out"
    kw = dict(scheduler=scheduler, method="init", airborne=True, progress=False)
    first = oc.refine_tiles(tmp_path / "in", out, keep_work=True, **kw)
    assert all(t.status == "written" for t in first.tiles)
    before = {f.name: (f.stat().st_mtime_ns, oc.read_cloud(f).point.normals.numpy()) for f in out.glob("t*.ply")}
    again = oc.refine_tiles(tmp_path / "in", out, keep_work=True, **kw)
    assert [t.status for t in again.tiles] == ["skipped"] * 6, [t.status for t in again.tiles]
    assert all(out.joinpath(n).stat().st_mtime_ns == m for n, (m, _) in before.items()), "a finished tile was rewritten"
    # a crash after two tiles' outputs were lost: those are redone from their work files, the rest skipped
    for name in ("t01.ply", "t04.ply"):
        (out / name).unlink()
        (out / (name + ".ocmg.json")).unlink()
    third = oc.refine_tiles(tmp_path / "in", out, **kw)
    status = {t.name: (t.status, t.reused) for t in third.tiles}
    assert status["t01.ply"] == ("written", True) and status["t04.ply"] == ("written", True), status
    assert sum(s == "skipped" for s, _ in status.values()) == 4, status
    for name, (_, n) in before.items():
        assert np.array_equal(oc.read_cloud(out / name).point.normals.numpy(), n), f"{name} changed on resume"
    assert not (out / ".ocmg_work").exists(), "the work folder should go after a complete run"
    # a changed input tile is redone, and so are its neighbours (their halo changed)
    oc.write_cloud(tmp_path / "in" / "t00.ply", _cloud(_height_field(5_000, seed=9)[0][:5_000] * [0.3, 0.3, 1]
                                                       + [35.0, -14.0, 0.0]))
    fourth = oc.refine_tiles(tmp_path / "in", out, **kw)
    assert {t.name: t.status for t in fourth.tiles}["t00.ply"] == "written"


def test_bad_tiles_reported_the_rest_written(tmp_path, scheduler):
    pts, truth = _height_field(20_000, seed=4)
    tiles = _write_grid(tmp_path / "in", pts)
    (tmp_path / "in" / "corrupt.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\ngarbage" + bytes(100))
    oc.write_cloud(tmp_path / "in" / "one.ply", _cloud(pts[:1] + [100.0, 0, 0]))
    nan = pts[:50] + [0, 100.0, 0]
    nan[7] = np.nan
    oc.write_cloud(tmp_path / "in" / "nan.ply", _cloud(nan))
    (tmp_path / "in" / "empty.xyz").write_text("")
    rep = oc.refine_tiles(tmp_path / "in", tmp_path / "out", scheduler=scheduler, method="init", airborne=True,
                          progress=False)
    failed = {t.name: t.error for t in rep.failed}
    assert set(failed) == {"corrupt.ply", "one.ply", "nan.ply", "empty.xyz"}, failed
    assert "1 point" in failed["one.ply"] and "invalid" in failed["nan.ply"], failed
    n = _gather(tmp_path / "out", tiles, len(pts))
    assert (np.einsum("ij,ij->i", n, truth) > 0).all(), "good tiles not all written and facing up"
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert sorted(report["failed"]) == sorted(failed)
    # the command line says which, and exits 1
    r = subprocess.run([sys.executable, "-m", "ocmg_o3d", "refine-tiles", str(tmp_path / "in"),
                        str(tmp_path / "cli"), "--scheduler", scheduler, "--method", "init", "--airborne", "yes"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "failed: corrupt.ply" in r.stderr and "4 failed" in r.stdout, (r.stdout, r.stderr)
    # keep: the NaN tile is written with a NaN normal at its invalid row
    oc.refine_tiles(tmp_path / "in", tmp_path / "keep", scheduler=scheduler, method="init", airborne=True,
                    invalid="keep", progress=False)
    kept = oc.read_cloud(tmp_path / "keep" / "nan.ply").point.normals.numpy()
    assert np.isnan(kept[7]).all() and np.isfinite(np.delete(kept, 7, axis=0)).all()


def test_tiles_with_their_own_sensor_face_it(tmp_path, scheduler):
    """PCD tiles carrying VIEWPOINT: every normal faces its tile's sensor."""
    pts, _ = _height_field(24_000, seed=5)
    tiles = _write_grid(tmp_path / "raw", pts)
    (tmp_path / "in").mkdir()
    sensors = []
    for k, (f, rows) in enumerate(tiles):
        s = pts[rows].mean(axis=0) + [0.5 * k, -0.3, 3.0]
        sensors.append(s)
        oc.write_cloud(tmp_path / "in" / f"s{k}.pcd", _cloud(pts[rows]),
                       layout={"width": len(rows), "height": 1, "viewpoint": [*s, 1, 0, 0, 0]})
    with warnings.catch_warnings():
        warnings.simplefilter("error", oc.OrientationWarning)  # no guess: the sensors decide
        rep = oc.refine_tiles(tmp_path / "in", tmp_path / "out", scheduler=scheduler, method="init",
                              progress=False)
    assert not rep.failed
    for k, (f, rows) in enumerate(tiles):
        t = oc.read_cloud(tmp_path / "out" / f"s{k}.pcd")
        p, n = t.point.positions.numpy(), t.point.normals.numpy()
        facing = 100 * (np.einsum("ij,ij->i", n, sensors[k] - p) > 0).mean()
        assert facing == 100.0, f"tile s{k}: {facing:.3f} % facing its sensor"
        assert oc.read_viewpoint(tmp_path / "out" / f"s{k}.pcd") is not None, "VIEWPOINT not written back"


def test_split_one_file_out_of_core(tmp_path):
    pts, _ = _torus(30_000, seed=6)
    colors = np.random.default_rng(0).uniform(size=(len(pts), 3))
    src = tmp_path / "big.ply"
    oc.write_cloud(src, _cloud(pts, colors=colors))
    files = oc.split_cloud(src, tmp_path / "split", tile_points=8_000, chunk=7_000, progress=False)
    seen = np.zeros(len(pts), int)
    for f in files:
        t = oc.read_cloud(f)
        idx = t.point["source_index"].numpy().reshape(-1).astype(np.int64)
        seen[idx] += 1
        assert len(idx) <= 8_000 * 1.25, f"{f.name}: {len(idx)} points for tile_points 8000"
        assert np.array_equal(t.point.positions.numpy(), pts[idx]), f"{f.name}: positions do not match rows"
        assert np.allclose(t.point.colors.numpy(), colors[idx], atol=1 / 255), f"{f.name}: colours lost"
    assert (seen == 1).all(), f"{(seen != 1).sum()} points missing or duplicated in the split"
    again = oc.split_cloud(src, tmp_path / "split2", tile_points=8_000, chunk=13_000, progress=False)
    assert [oc.read_cloud(f).point.positions.numpy().tobytes() for f in files] == \
        [oc.read_cloud(f).point.positions.numpy().tobytes() for f in again], "split depends on the chunk size"
    # splits chosen on a sample (as for clouds above sample_points) still give tiles of about tile_points
    sampled = oc.split_cloud(src, tmp_path / "split3", tile_points=8_000, chunk=7_000, sample_points=3_000,
                             progress=False)
    sizes = [len(oc.read_cloud(f).point.positions) for f in sampled]
    assert sum(sizes) == len(pts) and max(sizes) <= 8_000 * 1.25 and len(sizes) >= 4, sizes
    # a PLY cut short (a copy that did not finish) is named, not split into fewer points
    cut = tmp_path / "cut.ply"
    cut.write_bytes(src.read_bytes()[:-1000])
    with pytest.raises(ValueError, match="declares 30000 vertices but the file ends"):
        oc.split_cloud(cut, tmp_path / "split4", tile_points=8_000, chunk=7_000, progress=False)


def test_options_checked_before_any_cluster(tmp_path):
    (tmp_path / "in").mkdir()
    oc.write_cloud(tmp_path / "in" / "a.ply", _cloud(_torus(100)[0]))
    for kw, msg in ((dict(method="pca"), "method must be one of"), (dict(n_workers=0), "n_workers must be"),
                    (dict(viewpoint=[1, 2]), "viewpoint must be"), (dict(viewpoint="down"), "'up'"),
                    (dict(invalid="drop"), "invalid must be"), (dict(mode="quick"), "mode must be")):
        with pytest.raises(ValueError, match=msg):
            oc.refine_tiles(tmp_path / "in", tmp_path / "out", **kw)
    assert not (tmp_path / "out").exists(), "a rejected call should not create its output folder"
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no tile files"):
        oc.refine_tiles(tmp_path / "empty", tmp_path / "o2")
    with pytest.raises(FileNotFoundError, match="no such folder"):
        oc.refine_tiles(tmp_path / "nothing", tmp_path / "o2")


def test_airborne_las_tiles_face_up_by_default(tmp_path, scheduler):
    """LAS tiles whose header names airborne scanning are oriented up without being told; other LAS not."""
    laspy = pytest.importorskip("laspy", reason="the las extra is not installed")
    pts, truth = _height_field(16_000, seed=7, offset=(512_000.0, 5_400_000.0, 300.0))
    tiles = _write_grid(tmp_path / "raw", pts)
    for ident, folder in (("Riegl VQ-1560 airborne", "als"), ("", "plain")):
        (tmp_path / folder).mkdir()
        for f, rows in tiles:
            dst = tmp_path / folder / f.with_suffix(".las").name
            oc.write_cloud(dst, _cloud(pts[rows]))
            las = laspy.read(str(dst))
            las.header.system_identifier = ident
            las.write(str(dst))
    rep = oc.refine_tiles(tmp_path / "als", tmp_path / "out", scheduler=scheduler, method="init", progress=False)
    assert not rep.failed
    for f, rows in tiles:
        t = oc.read_cloud(tmp_path / "out" / f.with_suffix(".las").name)
        n = t.point.normals.numpy()
        up = 100 * (np.einsum("ij,ij->i", n, truth[rows]) > 0).mean()
        assert up == 100.0, f"{f.name}: {up:.3f} % up on an airborne tile"
    with pytest.warns(oc.OrientationWarning, match="global sign is a guess"):
        oc.refine_tiles(tmp_path / "plain", tmp_path / "out2", scheduler=scheduler, method="init", progress=False)


def test_split_las_streams_and_keeps_the_header(tmp_path, scheduler):
    """A LAS file is split with laspy's chunk iterator into LAS tiles that keep its point format, scales and
    system identifier (so airborne detection still works), then oriented; outputs keep every dimension."""
    laspy = pytest.importorskip("laspy", reason="the las extra is not installed")
    pts, truth = _height_field(24_000, seed=8, offset=(512_000.0, 5_400_000.0, 300.0))
    src = tmp_path / "survey.las"
    oc.write_cloud(src, _cloud(pts, intensity=np.arange(len(pts), dtype=np.int32)[:, None] % 4000))
    las = laspy.read(str(src))
    las.header.system_identifier = "airborne test"
    las.write(str(src))
    files = oc.split_cloud(src, tmp_path / "split", tile_points=7_000, chunk=5_000, progress=False)
    assert all(f.suffix == ".las" for f in files) and len(files) >= 4, files
    seen = np.zeros(len(pts), int)
    for f in files:
        tile = laspy.read(str(f))
        assert tile.header.system_identifier == "airborne test", f"{f.name}: header not kept"
        idx = np.asarray(tile.source_index)
        seen[idx] += 1
        got = np.stack([tile.x, tile.y, tile.z], axis=1)
        err = np.abs(got - pts[idx]).max()
        assert err <= 1e-3, f"{f.name}: positions off by {err:.3g} (LAS scale)"
        assert np.array_equal(np.asarray(tile.intensity), idx % 4000), f"{f.name}: intensity not carried"
    assert (seen == 1).all(), f"{(seen != 1).sum()} points missing or duplicated"
    rep = oc.refine_tiles(src, tmp_path / "out", scheduler=scheduler, method="init", tile_points=7_000,
                          progress=False)
    assert not rep.failed
    for t in rep.tiles:
        out = laspy.read(str(tmp_path / "out" / t.name))
        n = np.stack([out.normal_x, out.normal_y, out.normal_z], axis=1)
        idx = np.asarray(out.source_index)
        up = 100 * (np.einsum("ij,ij->i", n, truth[idx]) > 0).mean()
        assert up == 100.0, f"{t.name}: {up:.3f} % up (airborne from the header)"
        assert np.array_equal(np.asarray(out.intensity), idx % 4000)


def test_tiles_around_the_origin_are_not_taken_as_seen_from_it(tmp_path, scheduler):
    """Pieces of a torus centred on the origin pass the 'seen from the origin' check one by one, and facing
    the origin turned 12 % of such tiles inward (53 % of a 2M-point torus was wrong). Tiles never take the
    origin as their sensor; stitched, the closed torus comes out outward."""
    import warnings

    pts, truth = _torus(200_000, seed=2)
    src = tmp_path / "torus.ply"
    oc.write_cloud(src, _cloud(pts))
    files = oc.split_cloud(src, tmp_path / "split", tile_points=25_000, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", oc.OrientationWarning)
        alone = [oc.estimate_initial_normals(oc.read_cloud(f).point.positions.numpy(), return_info=True)[1]
                 for f in files[:2]]
    assert any(info.orientation == "origin" for info in alone), "no tile passes the origin check: tests nothing"
    rep = oc.refine_tiles(src, tmp_path / "out", scheduler=scheduler, method="init", tile_points=25_000,
                          progress=False)
    assert not rep.failed and len(rep.tiles) == len(files), rep
    normals = np.full((len(pts), 3), np.nan)
    for t in rep.tiles:
        c = oc.read_cloud(tmp_path / "out" / t.name)
        normals[c.point["source_index"].numpy().reshape(-1).astype(np.int64)] = c.point.normals.numpy()
    outward = 100 * (np.einsum("ij,ij->i", normals, truth) > 0).mean()
    assert outward >= 99.9, f"only {outward:.3f} % of the torus outward"


def test_tiles_cut_through_a_narrow_gap_keep_both_boxes_outward(tmp_path, scheduler):
    """The clean narrow gap (two boxes 0.03 apart, about 2.4 point spacings at 100K points) cut in 8 tile
    files, through the gap and across: each tile holds a quarter of one box and, in its halo, the other's
    face across the gap; the piece looks open by itself and its MST reverses that face. The whole cloud's
    closed surfaces (a sample drawn in the scan round) make the tiles closed, so the walls' pass runs."""
    pts, truth = shapes.analytic_shape("gap_analytic").sample(100_000, np.random.default_rng(0))
    folder = tmp_path / "in"
    folder.mkdir()
    cell = (pts[:, 0] >= 0) * 4 + (pts[:, 1] >= 0) * 2 + (pts[:, 2] >= 0)
    tiles = []
    for c in range(8):
        rows = np.flatnonzero(cell == c)
        f = folder / f"t{c}.ply"
        oc.write_cloud(f, _cloud(pts[rows]))
        tiles.append((f, rows))
    rep = oc.refine_tiles(folder, tmp_path / "out", scheduler=scheduler, method="init", progress=False)
    assert not rep.failed, rep.failed
    normals = _gather(tmp_path / "out", tiles, len(pts))
    wrong = 100 * (np.einsum("ij,ij->i", normals, truth) < 0).mean()
    assert wrong <= 0.5, f"{wrong:.2f} % of the points reversed (bound 0.5 %)"


def test_station_files_are_thinned_each_as_one_station(tmp_path, scheduler):
    """Two terrestrial stations of one room, one file each with its sensor columns: each tile is a station, so
    its normals come from it thinned (its circles crowd near the zenith), though its halo holds the other's
    points (measured before the tile's own verdict: 56.5 deg near the zenith)."""
    from unittest import mock

    import open3d as o3d

    from ocmg_o3d.eval import scans

    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=40)
    sv, sf = scans.room_scene([(np.asarray(m.vertices), np.asarray(m.triangles))], seed=5)
    places = [(0.0, 0.0, scans.SENSOR_HEIGHT), (-3.0, 1.5, scans.SENSOR_HEIGHT)]
    with mock.patch.dict(scans.TERRESTRIAL, {"coarse": (150, -60.0, 89.0, 1.0, 0.003)}):
        two = [scans.lidar_scan(sv, sf, at, lidar="coarse", seed=7 + i) for i, at in enumerate(places)]
    (tmp_path / "in").mkdir()
    for i, s in enumerate(two):
        sensor = {f"s{c}": s.sensors[:, j:j + 1].astype(np.float32) for j, c in enumerate("xyz")}
        oc.write_cloud(tmp_path / "in" / f"station{i}.ply", _cloud(s.points, **sensor))
    rep = oc.refine_tiles(tmp_path / "in", tmp_path / "out", scheduler=scheduler, method="init",
                          sensor_fields=("sx", "sy", "sz"), progress=False)
    assert not rep.failed, rep.failed
    for i, s in enumerate(two):
        n = oc.read_cloud(tmp_path / "out" / f"station{i}.ply").point.normals.numpy().astype(np.float64)
        rel = s.points - s.sensors
        up = np.degrees(np.arcsin(rel[:, 2] / np.linalg.norm(rel, axis=1))) > 80.0
        e = np.minimum(_deg(n, s.normals), 180.0 - _deg(n, s.normals))
        zenith = float(np.sqrt(np.mean(e[up] ** 2)))
        assert zenith <= 3.0, f"station {i}: {zenith:.2f} deg near its zenith; bar 3 (measured 1.35 / 2.18)"
        assert scans.facing(n, s.points, s.sensors) == 100.0
