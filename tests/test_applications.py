"""Poisson reconstruction and normal-guided denoising (issue 5, library part)."""
import numpy as np
import pytest

from ocmg_o3d import denoise, reconstruct
from ocmg_o3d.apps.denoising import denoise_points

from conftest import sphere_points


@pytest.fixture(scope="module")
def sphere():
    return sphere_points(20_000, np.random.default_rng(0))


def _radial_error(mesh):
    r = np.linalg.norm(np.asarray(mesh.vertices), axis=1)
    return np.abs(r - 1.0).mean()


@pytest.mark.parametrize("backend", ["open3d", "pymeshlab"])
def test_poisson_sphere_closed_and_near_radius(sphere, backend):
    p, n = sphere
    m = reconstruct(p, normals=n, backend=backend, depth=7)
    assert m.is_edge_manifold(allow_boundary_edges=False), "Poisson surface is not closed"
    err = _radial_error(m)
    assert err < 1e-3, f"{backend}: mean |r - 1| = {err:.2e} (radius 1)"


@pytest.mark.parametrize("backend", ["open3d", "pymeshlab"])
def test_flipped_normals_give_a_worse_surface(sphere, backend):
    p, n = sphere
    good = _radial_error(reconstruct(p, normals=n, backend=backend, depth=7))
    bad_n = n.copy()
    bad_n[p[:, 2] > 0.5] *= -1  # a cap of 25 % of the area, as an MST error would flip it
    bad = _radial_error(reconstruct(p, normals=bad_n, backend=backend, depth=7))
    assert bad > 3 * good, f"{backend}: flipped cap error {bad:.2e} not clearly worse than {good:.2e}"


def test_trim_opens_low_density_regions(sphere):
    p, n = sphere
    half = p[:, 2] > 0  # a hemisphere: Poisson closes it, trimming removes the unsupported part
    full = reconstruct(p[half], normals=n[half], depth=6)
    trimmed = reconstruct(p[half], normals=n[half], depth=6, trim=0.1)
    assert len(trimmed.triangles) < 0.95 * len(full.triangles)
    assert np.asarray(trimmed.vertices)[:, 2].min() > np.asarray(full.vertices)[:, 2].min()


@pytest.mark.parametrize("points,normals,match", [
    (np.zeros((1, 3)), np.array([[0, 0, 1.0]]), "distinct points"),
    (np.ones((500, 3)), np.tile([0, 0, 1.0], (500, 1)), "distinct points"),
    (np.array([[np.nan, 0, 0]] * 50), np.tile([0, 0, 1.0], (50, 1)), "NaN or Inf"),
    (np.outer(np.arange(50.0), [1, 1, 1]), np.tile([0, 0, 1.0], (50, 1)), "collinear"),
])
def test_reconstruct_refuses_bad_input(points, normals, match):
    with pytest.raises(ValueError, match=match):
        reconstruct(points, normals=normals)


def test_reconstruct_refuses_bad_normals_and_options(sphere):
    p, n = sphere
    bad = n.copy()
    bad[3] = 0
    with pytest.raises(ValueError, match="zero-length"):
        reconstruct(p, normals=bad)
    with pytest.raises(ValueError, match="no normals"):
        reconstruct(p)
    with pytest.raises(ValueError, match="backend"):
        reconstruct(p, normals=n, backend="vtk")
    with pytest.raises(ValueError, match="depth"):
        reconstruct(p, normals=n, depth=30)


def test_reconstruct_handles_duplicates_and_offsets(sphere):
    p, n = sphere
    pp, nn = np.concatenate([p, p[:5000]]), np.concatenate([n, n[:5000]])
    m = reconstruct(pp + 5e6, normals=nn, depth=6)
    err = np.abs(np.linalg.norm(np.asarray(m.vertices) - 5e6, axis=1) - 1).mean()
    assert err < 2e-3, f"survey-offset sphere radius off by {err:.2e}"


def test_denoising_reduces_distance_to_surface():
    rng = np.random.default_rng(1)
    p, n = sphere_points(20_000, rng)
    noisy = p + rng.normal(scale=0.01, size=p.shape)
    before = np.abs(np.linalg.norm(noisy, axis=1) - 1).mean()
    after = np.abs(np.linalg.norm(denoise_points(noisy, n), axis=1) - 1).mean()
    assert after < before / 5, f"mean distance {before:.4f} -> {after:.4f}: less than 5x reduction (true normals)"
    out = denoise(noisy)  # normals from the initialiser
    after_init = np.abs(np.linalg.norm(out, axis=1) - 1).mean()
    assert after_init < before / 3, f"{before:.4f} -> {after_init:.4f}: less than 3x (initial normals)"
    assert out.shape == noisy.shape


def test_denoising_leaves_clean_sphere_nearly_unchanged():
    p, n = sphere_points(20_000, np.random.default_rng(2))
    moved = denoise_points(p, n)
    shift = np.linalg.norm(moved - p, axis=1)
    assert shift.max() < 1e-3 and np.abs(np.linalg.norm(moved, axis=1) - 1).mean() < 1e-5, \
        f"clean sphere moved by up to {shift.max():.2e}"


def test_denoise_keeps_cloud_type_order_and_count():
    import open3d as o3d

    rng = np.random.default_rng(3)
    p, _ = sphere_points(3000, rng)
    noisy = p + rng.normal(scale=0.01, size=p.shape)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(noisy))
    out = denoise(pcd, renormal=True)
    assert isinstance(out, o3d.geometry.PointCloud) and len(out.points) == 3000 and out.has_normals()
    assert np.linalg.norm(np.asarray(out.points) - noisy, axis=1).max() < 0.1  # same order: small moves
    assert not pcd.has_normals()
    with pytest.raises(ValueError, match="iterations"):
        denoise_points(noisy, p, iterations=-1)


def test_recon_script(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import open3d as o3d

    script = Path(__file__).resolve().parents[1] / "recon" / "reconstruct_file.py"
    p, _ = sphere_points(5000, np.random.default_rng(4))
    src = tmp_path / "ball.ply"
    o3d.io.write_point_cloud(str(src), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)))

    def run(*args):
        return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300)

    r = run(str(src), str(tmp_path / "mesh.ply"), "--normals", "initial", "--depth", "6")
    assert r.returncode == 0, r.stderr[-2000:]
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    assert abs(np.linalg.norm(np.asarray(mesh.vertices), axis=1).mean() - 1) < 0.01
    r = run(str(src), str(tmp_path / "x.ply"), "--normals", "given")
    assert r.returncode == 2 and "has no normals" in r.stderr
    r = run(str(src), str(tmp_path / "mesh2.ply"), "--depth", "6")  # default: shipped model's normals
    assert r.returncode == 0, r.stderr[-2000:]
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh2.ply"))
    assert abs(np.linalg.norm(np.asarray(mesh.vertices), axis=1).mean() - 1) < 0.01
    r = run(str(src), str(tmp_path / "x.ply"), "--model", str(tmp_path / "none.safetensors"))
    assert r.returncode == 2 and "not found" in r.stderr
    r = run(str(tmp_path / "missing.ply"), str(tmp_path / "x.ply"))
    assert r.returncode == 2 and "not found" in r.stderr


def test_headless_render_in_subprocess(tmp_path):
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import numpy as np
        from ocmg_o3d.apps.gallery import Renderer, normal_colors
        rng = np.random.default_rng(0)
        p = rng.normal(size=(8000, 3)); p /= np.linalg.norm(p, axis=1, keepdims=True)
        r = Renderer(200, 160)
        a = r.cloud(p, normal_colors(p))
        b = r.cloud(p, normal_colors(-p))
        np.save(r"{tmp_path / 'a.npy'}", a); np.save(r"{tmp_path / 'b.npy'}", b)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy")
    assert a.shape == (160, 200, 3) and a.dtype == np.uint8
    assert a.reshape(-1, 3).std(axis=0).max() > 10, "image is blank"
    diff = np.abs(a.astype(int) - b.astype(int)).mean()
    assert diff > 5, f"two opposite normal fields render almost alike (mean abs diff {diff:.2f})"


def test_headless_mesh_render_is_shaded(tmp_path):
    """A Poisson-sized sphere mesh renders headless (the lit shader stalled on llvmpipe, so the shading is
    computed on the CPU): the silhouette is round, and the sphere's centre, facing the camera, is brighter than
    its rim, lit at a grazing angle."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f"""
        import numpy as np, open3d as o3d
        from ocmg_o3d.apps.gallery import Renderer
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=120)
        r = Renderer(200, 200)
        np.save(r"{tmp_path / 'm.npy'}", r.mesh(m, view=(0.0, -1.0, 0.0)))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    im = np.load(tmp_path / "m.npy").astype(float)
    assert im.shape == (200, 200, 3)
    lum = im.mean(axis=2)
    inside = lum < 250  # the background is white
    share = inside.mean()
    # the sphere of radius 1 seen from 2.6 half-diagonals (4.50) with a 45 deg field of view: a disc of radius
    # 1 / sqrt(4.50^2 - 1) / tan(22.5 deg) = 55 px, 0.237 of the image (0.248 with the points' 1.25 px overhang)
    assert 0.22 < share < 0.28, f"the sphere covers {share:.3f} of the image, not about 0.24"
    rows, cols = np.nonzero(inside)
    cy, cx = rows.mean(), cols.mean()
    assert abs(cy - 100) < 5 and abs(cx - 100) < 5, f"the sphere is centred at ({cy:.1f}, {cx:.1f})"
    radius = np.sqrt(share * lum.size / np.pi)
    centre = lum[int(cy) - 3:int(cy) + 4, int(cx) - 3:int(cx) + 4].mean()
    rim = lum[int(cy), int(cx + 0.92 * radius)]
    assert centre > rim + 40, f"the centre ({centre:.0f}) is not brighter than the rim ({rim:.0f})"
