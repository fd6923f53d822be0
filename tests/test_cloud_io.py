"""Point-cloud files: every format round-trips float64 survey coordinates and keeps what it can hold."""
import importlib.util

import numpy as np
import pytest

from ocmg_o3d.cloud_io import FORMATS, read_cloud, write_cloud


def _cloud(n=500):
    import open3d as o3d

    rng = np.random.default_rng(0)
    p = rng.normal(size=(n, 3)) * [10.0, 10.0, 2.0] + [5e6, 4e6, 300.0]  # UTM-like, centimetre detail
    n_ = rng.normal(size=(n, 3))
    n_ /= np.linalg.norm(n_, axis=1, keepdims=True)
    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p))
    t.point.normals = o3d.core.Tensor(n_)
    t.point.colors = o3d.core.Tensor(rng.uniform(size=(n, 3)))
    t.point.intensity = o3d.core.Tensor(rng.uniform(0, 1000, size=(n, 1)).astype(np.float32))
    return t, p, n_


@pytest.mark.parametrize("ext", [".ply", ".pcd", ".npz", ".xyz", ".xyzn", ".las", ".laz"])
def test_round_trip(tmp_path, ext):
    if ext in (".las", ".laz") and importlib.util.find_spec("laspy") is None:
        pytest.skip("laspy not installed (optional extra 'las')")
    t, p, n = _cloud()
    path = tmp_path / f"c{ext}"
    try:
        with pytest.warns(UserWarning) if ext in (".xyz", ".xyzn") else _nullcontext():
            write_cloud(path, t)
    except Exception as exc:  # laz needs a compression backend (lazrs / laszip)
        if ext == ".laz" and "laz" in str(exc).lower():
            pytest.skip(f"no LAZ backend: {exc}")
        raise
    back = read_cloud(path)
    q = back.point.positions.numpy()
    assert q.dtype == np.float64 and q.shape == p.shape
    tol = 1e-6 if ext in (".las", ".laz") else 0.0  # LAS stores scaled integers (<= 1 um steps here)
    err = np.abs(q - p).max()
    assert err <= tol, f"{ext}: positions moved by {err:.3g} (allowed {tol})"
    if ext != ".xyz":
        m = back.point.normals.numpy()
        assert np.abs(m - n).max() < 1e-12, f"{ext}: normals changed by {np.abs(m - n).max():.3g}"
    if ext in (".ply", ".pcd", ".npz", ".las", ".laz"):
        raw = back.point.colors.numpy()
        c = raw.astype(np.float64) / (255.0 if raw.dtype == np.uint8 else 1.0)
        ctol = 1.0 / 255 if ext == ".pcd" else 1e-4  # PCD stores 8-bit colour
        assert np.abs(c - t.point.colors.numpy()).max() < ctol, f"{ext}: colours changed"
    if ext in (".ply", ".pcd", ".npz"):
        assert np.array_equal(back.point.intensity.numpy(), t.point.intensity.numpy())


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_ply_is_binary_and_legacy_clouds_are_accepted(tmp_path):
    import open3d as o3d

    _, p, n = _cloud(100)
    legacy = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    legacy.normals = o3d.utility.Vector3dVector(n)
    write_cloud(tmp_path / "c.ply", legacy)
    head = (tmp_path / "c.ply").read_bytes()[:300]
    assert b"format binary_little_endian" in head and b"property double x" in head
    assert np.array_equal(read_cloud(tmp_path / "c.ply").point.positions.numpy(), p)


def test_errors_name_the_problem(tmp_path):
    t, _, _ = _cloud(10)
    with pytest.raises(ValueError, match=r"unsupported extension '\.foo'"):
        write_cloud(tmp_path / "c.foo", t)
    with pytest.raises(ValueError, match="unsupported extension"):
        read_cloud(tmp_path / "c.obj")
    with pytest.raises(FileNotFoundError, match="not found"):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "bad.xyz").write_text("1 2\n3 4\n")
    with pytest.raises(ValueError, match="needs 3 numbers per line"):
        read_cloud(tmp_path / "bad.xyz")
    (tmp_path / "text.xyz").write_text("a b c\n")
    with pytest.raises(ValueError, match="not a .xyz file"):
        read_cloud(tmp_path / "text.xyz")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(ValueError, match="no points read"):
        read_cloud(tmp_path / "empty.ply")
    assert set(FORMATS) == {".ply", ".pcd", ".npz", ".xyz", ".xyzn", ".las", ".laz", ".e57"}


def test_broken_ply_and_npz_files_are_refused_by_name(tmp_path):
    # Open3D's PLY reader only warns on these and returns a partial cloud of zeros, which was then refined and
    # written out; its NPZ reader raised a C++ error that named no key
    t, p, _ = _cloud(2000)
    write_cloud(tmp_path / "c.ply", t)
    whole = (tmp_path / "c.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(whole[: len(whole) // 3])
    with pytest.raises(ValueError, match=r"cut.ply: PLY data holds \d+ of its 2000 vertices \(truncated file\)"):
        read_cloud(tmp_path / "cut.ply")
    head = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    (tmp_path / "short.ply").write_text(head + "1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match="PLY data holds 2 of its 4 vertices"):
        read_cloud(tmp_path / "short.ply")
    (tmp_path / "word.ply").write_text(head + "1 2 3\n4 5 x\n0 1 1\n1 1 1\n")
    with pytest.raises(ValueError, match="malformed ASCII PLY vertex data"):
        read_cloud(tmp_path / "word.ply")
    (tmp_path / "big.ply").write_text(head + "1e200 2 3\n4 5 6\n0 1 1\n1 1 1\n")
    with pytest.raises(ValueError, match="float property x holds 1e\\+200, beyond float32; declare it double"):
        read_cloud(tmp_path / "big.ply")
    (tmp_path / "ok.ply").write_text(head + "1 2 3\n4 5 6\n0 1 1\n1 1 1\n")
    assert np.array_equal(read_cloud(tmp_path / "ok.ply").point.positions.numpy(),
                          [[1, 2, 3], [4, 5, 6], [0, 1, 1], [1, 1, 1]])
    (tmp_path / "nox.ply").write_text(head.replace("property float z\n", "") + "1 2\n")
    with pytest.raises(ValueError, match="no x, y and z properties"):
        read_cloud(tmp_path / "nox.ply")
    np.savez(tmp_path / "points.npz", points=p)
    with pytest.raises(ValueError, match=r"\.npz needs a 'positions' array \(N, 3\); it has \['points'\]"):
        read_cloud(tmp_path / "points.npz")
    np.savez(tmp_path / "attr.npz", positions=p, sensor_x=np.zeros(5))
    with pytest.raises(ValueError, match="attribute 'sensor_x' must be numeric with one row per point"):
        read_cloud(tmp_path / "attr.npz")
    np.savez(tmp_path / "flat.npz", positions=p[:, :2])
    with pytest.raises(ValueError, match="'positions' must be a numeric \\(N, 3\\) array"):
        read_cloud(tmp_path / "flat.npz")


def test_pcd_with_layout_reads_back_exactly(tmp_path):
    """write_cloud's own PCD (8-byte x y z, 4-byte normals, VIEWPOINT) reads back: Open3D's reader returned
    garbage normals for these mixed field sizes, and the VIEWPOINT was rounded to 6 digits."""
    import open3d as o3d

    from ocmg_o3d.cloud_io import read_cloud, write_cloud
    from ocmg_o3d.viewpoint import read_viewpoint

    rng = np.random.default_rng(0)
    p = rng.normal(size=(200, 3)) + [512_345.678, 5_432_101.234, 87.5]
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p))
    t.point.normals = o3d.core.Tensor(n)
    t.point["intensity"] = o3d.core.Tensor(rng.uniform(size=(200, 1)).astype(np.float32))
    vp = [512_340.123456789, 5_432_100.987654321, 120.25, 1, 0, 0, 0]
    write_cloud(tmp_path / "a.pcd", t, layout={"width": 20, "height": 10, "viewpoint": vp})
    r = read_cloud(tmp_path / "a.pcd")
    assert np.array_equal(r.point.positions.numpy(), p), "positions not exact"
    err = np.abs(r.point.normals.numpy() - n).max()
    assert err < 1e-6, f"normals off by {err:.3g} (float32 storage allows 1e-7)"
    assert np.allclose(r.point["intensity"].numpy(), t.point["intensity"].numpy())
    assert np.allclose(read_viewpoint(tmp_path / "a.pcd"), vp[:3], rtol=0, atol=1e-8), read_viewpoint(tmp_path / "a.pcd")
    # Open3D's own reader gets the same (it misreads mixed field sizes, so the writer does not mix them)
    o = o3d.t.io.read_point_cloud(str(tmp_path / "a.pcd"))
    err = np.abs(o.point.normals.numpy() - n).max()
    assert err < 1e-6, f"Open3D reads the normals off by {err:.3g}"
