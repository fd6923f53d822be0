import pickle

import numpy as np
import pytest

from ocmg_o3d.eval import protocol, shapes


def grid_plane_mesh(n=60):
    """A unit square in z=0 made of 2 n^2 triangles, wound so normals are +z."""
    xs = np.linspace(0, 1, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def test_same_seed_same_cloud_other_seed_other_cloud():
    a = list(protocol.make_variants("torus_analytic", ("clean", "med", "stripe"), n_points=2000, seed=3))
    b = list(protocol.make_variants("torus_analytic", ("clean", "med", "stripe"), n_points=2000, seed=3))
    c = list(protocol.make_variants("torus_analytic", ("clean",), n_points=2000, seed=4))
    for x, y in zip(a, b):
        assert np.array_equal(x.points, y.points) and np.array_equal(x.eval_idx, y.eval_idx)
    assert not np.allclose(a[0].points, c[0].points)


@pytest.mark.parametrize("variant,s", [("low", 0.01), ("med", 0.05), ("high", 0.1)])
def test_noise_std_matches_generator_formula(variant, s):
    clean, noisy = protocol.make_variants("cylinder_analytic", ("clean", variant), n_points=50_000)
    lmax = np.ptp(clean.points, axis=0).max()  # capsule: 4
    sigma = s / (4.2 * np.sqrt(3)) * lmax
    d = noisy.points - clean.points  # same index = same clean point
    assert noisy.noise_std == pytest.approx(sigma)
    measured = d.std(axis=0)
    assert np.allclose(measured, sigma, rtol=0.02), f"measured per-axis std {measured}, formula {sigma:.6f}"
    assert abs(d.mean()) < 4 * sigma / np.sqrt(d.size)
    assert np.array_equal(noisy.normals, clean.normals) and np.array_equal(noisy.clean_points, clean.points)


def _density_ratio(points_dense, points_uniform, bbmin, bbmax, bins):  # analytic shapes: by point
    f = lambda p: (p - bbmin).sum(1) / (bbmax - bbmin).sum()  # noqa: E731
    hd, _ = np.histogram(f(points_dense), bins)
    hu, _ = np.histogram(f(points_uniform), bins)
    return hd / len(points_dense), hu / len(points_uniform)


@pytest.mark.parametrize("kind", ["gradient", "stripe"])
def test_mesh_density_follows_weights(kind):
    v, f = grid_plane_mesh(120)
    rng = np.random.default_rng(0)
    _, _, fu = protocol.sample_mesh(v, f, 400_000, rng, return_faces=True)
    _, nrm, fd = protocol.sample_mesh(v, f, 400_000, rng, density=kind, return_faces=True)
    assert np.allclose(nrm, [0, 0, 1])
    # the weight is constant per face: bin by the face centroid's diagonal coordinate
    fc = v[f].mean(axis=1)
    fcoord = (fc - v.min(0)).sum(1) / (v.max(0) - v.min(0)).sum()
    bins = np.linspace(0, 1, 31) if kind == "stripe" else np.linspace(0, 1, 11)
    hu = np.histogram(fcoord[fu], bins)[0] / len(fu)
    hd = np.histogram(fcoord[fd], bins)[0] / len(fd)
    w = protocol.density_weight(kind, (bins[:-1] + bins[1:]) / 2)
    expect = hu * w / (hu * w).sum()
    ok = expect * len(fd) > 400  # bins with enough expected samples for a 15 % check
    assert ok.sum() >= (8 if kind == "gradient" else 25)
    ratio = hd[ok] / expect[ok]
    assert np.allclose(ratio, 1.0, rtol=0.15), f"sampled/expected density per bin {np.round(ratio, 3)}"


def test_stripe_weights_alternate_as_generator():
    d = 2.0 ** np.linspace(np.log2(0.1), np.log2(10), 30)
    f = (np.arange(30) + 0.5) / 30
    w = protocol.density_weight("stripe", f)
    assert w[0] == pytest.approx(d[0]) and w[1] == pytest.approx(d[29])
    assert w[2] == pytest.approx(d[2]) and w[3] == pytest.approx(d[27])
    g = protocol.density_weight("gradient", np.array([0.0, 1.0]))
    assert g[0] == 1.0 and g[1] == pytest.approx(1 / 770.0, rel=0.01)


def test_analytic_density_variant_follows_weights():
    shp = shapes.analytic_shape("sphere_analytic")
    uni = shp.sample(200_000, np.random.default_rng(0))[0]
    den = protocol._sample_analytic_density(shp, 200_000, np.random.default_rng(1), "gradient")[0]
    bins = np.linspace(0.2, 0.8, 7)
    hd, hu = _density_ratio(den, uni, *shp.bbox, bins)
    w = protocol.density_weight("gradient", (bins[:-1] + bins[1:]) / 2)
    r = (hd / hu) / (w / w[0]) / (hd[0] / hu[0])
    assert np.allclose(r, 1, rtol=0.1), f"analytic gradient density off: {np.round(r, 3)}"


def test_eval_subset_fixed():
    a, b = protocol.eval_subset(100_000), protocol.eval_subset(100_000)
    assert np.array_equal(a, b) and len(np.unique(a)) == 5000 and a.min() >= 0 and a.max() < 100_000
    assert len(protocol.eval_subset(300)) == 300


@pytest.mark.parametrize("name", shapes.ANALYTIC_SHAPES)
def test_analytic_normals_are_exact(name):
    shp = shapes.analytic_shape(name)
    p, n = shp.sample(20_000, np.random.default_rng(0))
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    # a tiny step along the normal leaves the surface outward: stays inside the bbox + step
    lo, hi = shp.bbox
    assert (p >= lo - 1e-9).all() and (p <= hi + 1e-9).all()
    if name == "sphere_analytic":
        assert np.allclose(p, n, atol=1e-12)
    if name == "torus_analytic":
        core = np.stack([p[:, 0], p[:, 1]], 1)
        core = core / np.linalg.norm(core, axis=1, keepdims=True)
        core = np.concatenate([core, np.zeros((len(p), 1))], 1)
        assert np.allclose(np.linalg.norm(p - core, axis=1), 0.35)
    # divergence theorem: outward normals give the positive enclosed volume
    area = {"sphere_analytic": 4 * np.pi}.get(name)
    if area:
        vol = area * np.mean(np.einsum("ij,ij->i", p, n)) / 3
        assert vol == pytest.approx(4 / 3 * np.pi, rel=1e-6)


def test_rounded_cube_area_split_is_uniform():
    # uniform by area: fraction of points on flat faces equals their area share
    r, L = 0.1, np.array([0.8, 0.8, 0.8])
    p, n = shapes.sample_rounded_box(200_000, r, L, np.random.default_rng(0))
    on_face = (np.abs(n) == 1).any(axis=1)
    total = 4 * np.pi * r * r + 2 * np.pi * r * L.sum() + 2 * 3 * 0.64
    assert on_face.mean() == pytest.approx(6 * 0.64 / total, abs=0.005)


def test_annotated_normals_point_outward_on_generated_mesh():
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=2.0, resolution=30)
    v, f = np.asarray(m.vertices), np.asarray(m.triangles)
    p, n = protocol.sample_mesh(v, f, 20_000, np.random.default_rng(0))
    assert (np.einsum("ij,ij->i", p, n) > 0).all(), "face normals of a closed outward mesh point inward"


@pytest.mark.shared
def test_shared_closed_meshes_annotated_outward(shared_data):
    rows = protocol.list_shapes(str(shared_data / "meshes"))
    assert len(rows) >= 40
    for shp in protocol.list_shapes(str(shared_data / "meshes") + ":test"):
        v, f = shp.arrays()
        p, n = protocol.sample_mesh(v, f, 20_000, np.random.default_rng(0))
        # divergence theorem with equal-area samples: sign of the volume
        vol = np.mean(np.einsum("ij,ij->i", p - p.mean(0), n))
        assert vol > 0, f"{shp.name}: annotated normals point inward (mean p.n = {vol:.4g})"


def test_list_shapes_analytic_and_errors(tmp_path):
    assert [s.name for s in protocol.list_shapes("analytic")] == list(shapes.ANALYTIC_SHAPES)
    with pytest.raises(FileNotFoundError):
        protocol.list_shapes(str(tmp_path / "nope"))
    with pytest.raises(FileNotFoundError, match="no meshes"):
        protocol.list_shapes(str(tmp_path))
    with pytest.raises(ValueError, match="unknown variants"):
        next(protocol.make_variants("sphere_analytic", ("loud",)))


def _inside_hard(name: str, x: np.ndarray) -> np.ndarray:
    """Exact inside test of each hard shape's solid (for the orientation check below)."""
    if name == "shell_analytic":
        r = np.linalg.norm(x, axis=1)
        return (r < 1.0) & (r > 0.97)
    if name == "gap_analytic":  # two boxes 1.6 x 1.6 x 0.36 rounded by 0.02, centres at z = +-0.215
        out = np.zeros(len(x), bool)
        for z in (0.215, -0.215):
            d = np.clip(np.abs(x - (0, 0, z)) - (0.8, 0.8, 0.18), 0, None)
            out |= np.linalg.norm(d, axis=1) < 0.02
        return out
    if name == "holed_plate_analytic":
        c = np.array([(a, b) for a in (-0.6, 0, 0.6) for b in (-0.6, 0, 0.6)])
        d2 = ((x[:, None, :2] - c[None]) ** 2).sum(-1)
        return (np.abs(x[:, :2]) < 1).all(1) & (np.abs(x[:, 2]) < 0.1) & (d2 > 0.22 ** 2).all(1)
    if name == "small_spheres_analytic":
        r = np.array([0.5, 0.25, 0.12, 0.06, 0.03])
        c = np.concatenate([[0.0], np.cumsum(r[:-1] + r[1:] + 0.1)])
        d = np.linalg.norm(x[:, None, :] - np.c_[c, np.zeros((5, 2))][None], axis=2)
        return (d < r).any(1)
    raise KeyError(name)


@pytest.mark.parametrize("name", shapes.HARD_SHAPES)
def test_hard_shapes_on_the_surface_with_outward_normals(name):
    shp = shapes.analytic_shape(name)
    p, n = shp.sample(50_000, np.random.default_rng(0))
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    lo, hi = shp.bbox
    assert (p >= lo - 1e-9).all() and (p <= hi + 1e-9).all()
    # a step of 1e-5 along the normal leaves the solid, a step against it enters: on the surface, facing out
    eps = 1e-5
    out_ok, in_ok = ~_inside_hard(name, p + eps * n), _inside_hard(name, p - eps * n)
    assert out_ok.all() and in_ok.all(), (f"{name}: {int((~out_ok).sum())} points whose normal enters the solid, "
                                          f"{int((~in_ok).sum())} off the surface or inward")
    assert len(np.unique(p, axis=0)) == len(p)
    # seeded: the same seed gives the same points
    q, _ = shp.sample(50_000, np.random.default_rng(0))
    assert np.array_equal(p, q)


@pytest.mark.parametrize("name, volume", [
    ("holed_plate_analytic", (4 - 9 * np.pi * 0.22 ** 2) * 0.2),
    ("small_spheres_analytic", 4 / 3 * np.pi * np.sum(np.array([0.5, 0.25, 0.12, 0.06, 0.03]) ** 3)),
    ("gap_analytic", 2 * (1.6 * 1.6 * 0.36 + 2 * 0.02 * (1.6 * 1.6 + 2 * 1.6 * 0.36)
                          + np.pi * 0.02 ** 2 * (2 * 1.6 + 0.36) + 4 / 3 * np.pi * 0.02 ** 3)),
])
def test_hard_shapes_uniform_by_area(name, volume):
    # divergence theorem: volume = area * mean(p . n) / 3 holds only if the points are uniform by area
    shp = shapes.analytic_shape(name)
    p, n = shp.sample(400_000, np.random.default_rng(1))
    area = {"holed_plate_analytic": 2 * (4 - 9 * np.pi * 0.22 ** 2) + 1.6 + 9 * 2 * np.pi * 0.22 * 0.2,
            "small_spheres_analytic": 4 * np.pi * np.sum(np.array([0.5, 0.25, 0.12, 0.06, 0.03]) ** 2),
            "gap_analytic": 2 * (4 * np.pi * 0.02 ** 2 + 2 * np.pi * 0.02 * (1.6 + 1.6 + 0.36)
                                 + 2 * (1.6 * 1.6 + 2 * 1.6 * 0.36))}[name]
    est = area * np.mean(np.einsum("ij,ij->i", p, n)) / 3
    assert est == pytest.approx(volume, rel=0.01), f"{name}: volume from the samples {est:.4f} vs {volume:.4f}"


def test_hard_shell_area_split():
    p, _ = shapes.analytic_shape("shell_analytic").sample(200_000, np.random.default_rng(2))
    outer = np.linalg.norm(p, axis=1) > 0.985
    assert outer.mean() == pytest.approx(1 / (1 + 0.97 ** 2), abs=0.005), f"outer share {outer.mean():.4f}"


def test_hard_shape_set_is_listed_apart_from_the_analytic_one():
    hard = [s.name for s in protocol.list_shapes("hard")]
    assert hard == list(shapes.HARD_SHAPES) and len(hard) == 4, hard
    assert not set(hard) & {s.name for s in protocol.list_shapes("analytic")}


@pytest.mark.parametrize("name", shapes.ANALYTIC_SHAPES + shapes.HARD_SHAPES)
def test_analytic_shapes_pickle_for_the_benchmarks_worker_processes(name):
    # ``bench --jobs N`` sends each shape to a spawned process: a sampler that is a lambda fails there
    shp = shapes.analytic_shape(name)
    copy = pickle.loads(pickle.dumps(shp))
    p, n = shp.sample(2000, np.random.default_rng(5))
    q, m = copy.sample(2000, np.random.default_rng(5))
    assert np.array_equal(p, q) and np.array_equal(n, m), f"{name}: the unpickled shape samples other points"
