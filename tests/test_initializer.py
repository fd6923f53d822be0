import subprocess
import sys
import textwrap

import numpy as np
import pytest

import ocmg_o3d
from ocmg_o3d.eval import metrics, protocol
from ocmg_o3d.initializer import choose_k, estimate_initial_normals, noise_statistic, repair_signs

from conftest import sphere_points


def _score(name, variant, n=20_000):
    s = next(protocol.make_variants(name, (variant,), n_points=n, seed=0))
    normals, info = estimate_initial_normals(s.points, return_info=True)
    sc = metrics.score(normals, s, subset=False)
    wrong = (metrics.angle_errors(normals, s.normals, oriented=True) > 90).mean()
    return sc, wrong, info


# (shape, variant, max unoriented RMSE deg, max fraction wrongly oriented)
CASES = [
    ("sphere_analytic", "clean", 1.0, 0.0),
    ("sphere_analytic", "med", 6.0, 0.001),
    ("sphere_analytic", "high", 10.0, 0.01),
    ("torus_analytic", "clean", 2.0, 0.0),
    ("torus_analytic", "med", 10.0, 0.01),
    # the train-fitted k rule favours small k (sharp CAD features): 4.9 deg measured here,
    # where k=48 would give 1.2 deg on this smooth capsule
    ("cylinder_analytic", "low", 6.0, 0.001),
    ("cube_analytic_smooth", "clean", 6.0, 0.005),
]


@pytest.mark.parametrize("name,variant,max_rmse,max_wrong", CASES)
def test_accuracy_and_orientation_on_analytic_shapes(name, variant, max_rmse, max_wrong):
    sc, wrong, info = _score(name, variant)
    assert sc.rmse_u <= max_rmse, f"{name}/{variant}: unoriented RMSE {sc.rmse_u:.2f} > {max_rmse} (k={info.k})"
    assert wrong <= max_wrong, f"{name}/{variant}: {100 * wrong:.2f} % wrongly oriented > {100 * max_wrong} %"
    assert not sc.flipped, f"{name}/{variant}: normals point inward as a whole"


def test_sign_repair_orients_both_sides_of_a_thin_sheet():
    # a 2 x 0.52 x 0.02 slab (PCPNet's sheet): the guide's neighbourhood (112 points) spans both faces,
    # which then take the same sign; measured 50.0 % wrongly oriented without the repair, 0.0 % with it
    s = next(protocol.make_variants("sheet_analytic", ("clean",), n_points=50_000, seed=0))
    wrong = {}
    for repair in (False, True):
        normals, info = estimate_initial_normals(s.points, sign_repair=repair, return_info=True)
        wrong[repair] = (metrics.angle_errors(normals, s.normals, oriented=True) > 90).mean()
    assert wrong[False] > 0.3, f"the unrepaired initialiser no longer fails here ({100 * wrong[False]:.1f} % wrong)"
    assert wrong[True] < 0.01, f"{100 * wrong[True]:.2f} % wrongly oriented after the repair (limit 1 %)"
    assert info.repaired_points > 0.3 * len(s.points), info


def test_a_slab_the_repair_closes_is_oriented_as_closed(monkeypatch):
    # the slab at stripe density, 100K points: after the MST its vector area is 0.40 of its area (reversed regions),
    # more than a closed surface's 0.25, so it used to be an open surface with a guessed sign (0.12 % of the
    # protocol's evaluation points wrong); the repaired signs enclose it (0.003), and closed it gets the walls' pass
    # and the Poisson check: measured 0.045 % of all points wrong
    from ocmg_o3d import initializer

    s = next(protocol.make_variants("sheet_analytic", ("stripe",), n_points=100_000, seed=0))
    ratios = []
    real = initializer._encloses
    monkeypatch.setattr(initializer, "_encloses", lambda g, a: ratios.append(
        float(np.linalg.norm((g * a[:, None]).sum(axis=0)) / a.sum())) or real(g, a))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", ocmg_o3d.OrientationWarning)  # closed: no guessed sign to warn about
        normals, info = estimate_initial_normals(s.points, return_info=True)
    assert len(ratios) == 2 and ratios[0] > initializer._CLOSED_MAX >= ratios[1], \
        f"vector area / area after the MST and after the repair: {ratios} (closed at most {initializer._CLOSED_MAX})"
    assert info.orientation == "outward" and info.open_points == 0, info
    wrong = (metrics.angle_errors(normals, s.normals, oriented=True) > 90).mean()
    assert wrong < 0.001, f"{100 * wrong:.3f} % wrongly oriented (limit 0.1 %)"


def test_sign_repair_runs_on_low_noise_only(monkeypatch):
    from ocmg_o3d import initializer

    calls = []
    real = initializer.repair_signs
    monkeypatch.setattr(initializer, "repair_signs", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    for variant, expect_call in (("clean", True), ("high", False)):
        calls.clear()
        s = next(protocol.make_variants("sphere_analytic", (variant,), n_points=10_000, seed=0))
        _, info = estimate_initial_normals(s.points, return_info=True)
        assert bool(calls) == expect_call, \
            f"{variant}: noise statistic {info.noise_statistic:.3f}, repair {'not ' * expect_call}run"


def test_repair_signs_flips_back_a_flipped_cap_and_keeps_consistent_normals():
    p, truth = sphere_points(20_000, np.random.default_rng(0))
    assert (repair_signs(p, truth) == 1).all(), "consistent outward normals were changed"
    cap = p[:, 2] > 0.6
    signs = repair_signs(p, np.where(cap[:, None], -truth, truth))
    assert (signs[cap] == -1).all() and (signs[~cap] == 1).all(), \
        f"cap: {(signs[cap] == -1).mean():.4f} flipped back, rest: {(signs[~cap] == 1).mean():.4f} kept"


def test_k_grows_with_noise():
    ks = [_score("sphere_analytic", v, n=10_000)[2].k for v in ("clean", "med", "high")]
    assert ks[0] < ks[1] < ks[2], f"k should grow with noise, got {ks}"
    assert choose_k(0.0, 1000) == 12 and choose_k(1.0, 10**6) == 384 and choose_k(0.5, 50) == 12 and choose_k(0.5, 1000) == 200  # at most a fifth of a small cloud


def test_noise_statistic_is_scale_invariant():
    p, _ = sphere_points(5000, np.random.default_rng(0))
    p = p + np.random.default_rng(1).normal(scale=0.01, size=p.shape)
    a, b = noise_statistic(p), noise_statistic(p * 1000.0 + 7.0)
    assert abs(a - b) < 1e-9 * max(a, 1), f"{a} vs {b}"


def test_two_separate_spheres_both_outward():
    rng = np.random.default_rng(0)
    p1, n1 = sphere_points(8000, rng)
    p2, n2 = sphere_points(8000, rng, radius=0.5)
    p = np.concatenate([p1, p2 + [4.0, 0, 0]])
    truth = np.concatenate([n1, n2])
    normals, info = estimate_initial_normals(p, return_info=True)
    cos = np.einsum("ij,ij->i", normals, truth)
    assert info.n_components == 2
    assert (cos[:8000] > 0).mean() > 0.999 and (cos[8000:] > 0).mean() > 0.999, \
        f"outward fractions {(cos[:8000] > 0).mean():.4f}, {(cos[8000:] > 0).mean():.4f}"


def test_scipy_mst_makes_random_signs_consistent_per_piece():
    # two spheres (two trees), each normal's sign drawn at random: every sphere comes out one consistent sign,
    # its highest point's normal up, and only signs change
    from ocmg_o3d.initializer import _orient_mst

    rng = np.random.default_rng(1)
    p1, n1 = sphere_points(6000, rng)
    p2, n2 = sphere_points(4000, rng, radius=0.5)
    p, truth = np.concatenate([p1, p2 + [5.0, 0, 0]]), np.concatenate([n1, n2])
    given = truth * rng.choice([-1.0, 1.0], size=(len(p), 1))
    out = _orient_mst(p, given, 10)
    assert np.array_equal(np.abs(out), np.abs(given)), "more than signs changed"
    for part, top in ((slice(0, 6000), int(np.argmax(p1[:, 2]))), (slice(6000, None), 6000 + int(np.argmax(p2[:, 2])))):
        cos = np.einsum("ij,ij->i", out[part], truth[part])
        agree = max((cos > 0).mean(), (cos < 0).mean())
        assert agree == 1.0, f"sphere {part}: {100 * (1 - agree):.3f} % of the signs disagree with the rest"
        assert out[top, 2] > 0, f"the highest point's normal points down ({out[top]})"


def test_scipy_mst_over_directed_edges_equals_the_deduplicated_tree():
    # _orient_mst passes each directed k-NN edge (a mutual pair twice, same weight); its signs must be those of
    # the tree over each undirected edge once, on a noisy sphere whose PCA-like normals have random signs
    from scipy.spatial import cKDTree

    from ocmg_o3d.initializer import _mst_signs, _orient_mst

    rng = np.random.default_rng(4)
    p, truth = sphere_points(8000, rng)
    p = p + rng.normal(scale=0.01, size=p.shape)
    given = truth * rng.choice([-1.0, 1.0], size=(len(p), 1)) + rng.normal(scale=0.1, size=p.shape)
    given /= np.linalg.norm(given, axis=1, keepdims=True)
    out = _orient_mst(p, given, 10)
    nb = cKDTree(p).query(p, k=11)[1]
    n, rows, cols = len(p), np.repeat(np.arange(len(p)), 10), nb[:, 1:].ravel()
    key = np.unique(np.minimum(rows, cols) * n + np.maximum(rows, cols))
    want = _mst_signs(p, given, key // n, key % n)
    differ = np.count_nonzero(np.einsum("ij,ij->i", out, want) < 0)
    assert differ == 0, f"{differ} of {n} signs differ from the deduplicated tree's"
    assert len(key) < len(rows), "the sphere's k-NN graph has no mutual pairs: the test tests nothing"


def test_scipy_mst_gives_open3d_signs_on_low_noise_clouds(monkeypatch):
    # the gate sends low-noise clouds to scipy's MST: there the initialiser's output must be Open3D's MST's
    # (the torus, low noise; 20K points; noise statistic under the gate)
    import ocmg_o3d.initializer as init_mod

    s = next(protocol.make_variants("torus_analytic", ("low",), n_points=20_000, seed=0))
    calls = []
    real = init_mod._orient_mst
    monkeypatch.setattr(init_mod, "_orient_mst", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    new, info = estimate_initial_normals(s.points, return_info=True)
    assert calls and info.noise_statistic <= init_mod._SCIPY_MST_MAX_NOISE, \
        f"scipy's MST did not run (noise statistic {info.noise_statistic:.3f})"
    monkeypatch.setattr(init_mod, "_SCIPY_MST_MAX_NOISE", -1.0)
    old = estimate_initial_normals(s.points)
    assert len(calls) == 1, "the closed gate still ran scipy's MST"
    same = (np.einsum("ij,ij->i", new, old) > 0).mean()
    assert same == 1.0, f"{100 * (1 - same):.3f} % of the signs differ from Open3D's MST"


def test_noisy_clouds_keep_open3d_mst(monkeypatch):
    import ocmg_o3d.initializer as init_mod

    s = next(protocol.make_variants("sphere_analytic", ("high",), n_points=20_000, seed=0))
    monkeypatch.setattr(init_mod, "_orient_mst", lambda *a, **kw: pytest.fail("scipy's MST ran on a noisy cloud"))
    _, info = estimate_initial_normals(s.points, return_info=True)
    assert info.noise_statistic > init_mod._SCIPY_MST_MAX_NOISE, f"statistic {info.noise_statistic:.3f}"


def test_fine_pca_beside_the_mst_gives_the_sequential_normals(monkeypatch):
    # a 1e-3 sphere (estimated again in its own frame) 1e4 away from a 25K-point 1e3 one: the threaded fine
    # PCA (Open3D's tensor API, above _OVERLAP_MIN_POINTS) must give what the sequential one gives
    import ocmg_o3d.initializer as init_mod

    rng = np.random.default_rng(0)
    p1, n1 = sphere_points(25_000, rng, radius=1e3)
    p2, n2 = sphere_points(3000, rng, radius=1e-3)
    p = np.concatenate([p1, p2 + [1e4, 0, 0]])
    calls = []
    real = init_mod._pca_o3d_released
    monkeypatch.setattr(init_mod, "_pca_o3d_released", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    threaded = estimate_initial_normals(p, k=30)
    assert calls, "the fine PCA did not run beside the MST on 28K points"
    monkeypatch.setattr(init_mod, "_OVERLAP_MIN_POINTS", 10 ** 9)
    sequential = estimate_initial_normals(p, k=30)
    assert len(calls) == 1
    ang = metrics.angle_errors(threaded, sequential, oriented=True)
    assert ang.max() < 1e-4, f"threaded fine PCA differs by up to {ang.max():.2e} deg"
    cos = np.einsum("ij,ij->i", threaded, np.concatenate([n1, n2]))
    assert (cos[25_000:] > 0.99).mean() > 0.99, f"small sphere: {(cos[25_000:] > 0.99).mean():.3f} within 8 deg"


def test_the_fine_pca_runs_beside_the_mst_only_up_to_its_size_cap(monkeypatch):
    # above _OVERLAP_MAX_POINTS the threaded PCA's neighbour lists would add to the MST's peak memory (the 1M
    # torus in 500K tiles: 4.61 GB threaded against 1.99 GB); the cap is lowered here to keep the cloud small
    import ocmg_o3d.initializer as init_mod

    p, _ = sphere_points(25_000, np.random.default_rng(2))
    calls = []
    real = init_mod._pca_o3d_released
    monkeypatch.setattr(init_mod, "_pca_o3d_released", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    monkeypatch.setattr(init_mod, "_OVERLAP_MAX_POINTS", 24_999)
    above = estimate_initial_normals(p, k=30)
    assert not calls, "the fine PCA ran in a thread on a cloud above the size cap"
    monkeypatch.setattr(init_mod, "_OVERLAP_MAX_POINTS", 25_000)
    at = estimate_initial_normals(p, k=30)
    assert calls == [1], f"the fine PCA ran in a thread {len(calls)} times at the cap, expected once"
    ang = metrics.angle_errors(above, at, oriented=True)
    assert ang.max() < 1e-4, f"sequential and threaded normals differ by up to {ang.max():.2e} deg"


def test_callers_in_threads_get_the_normals_of_sequential_calls():
    # the threaded fine PCA releases the GIL: calls from a caller's own threads (a service, Dask workers with
    # several threads) then overlap inside Open3D, and must still give what one call at a time gives
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    clouds = [sphere_points(21_000, rng, radius=r)[0] for r in (1.0, 2.0)]
    seq = [estimate_initial_normals(c, k=30) for c in clouds]
    with ThreadPoolExecutor(2) as ex:
        par = list(ex.map(lambda c: estimate_initial_normals(c, k=30), clouds))
    diff = max(float(np.abs(a - b).max()) for a, b in zip(seq, par))
    assert diff == 0.0, f"normals from threads differ from sequential calls by up to {diff:.2e}"


def test_an_error_in_the_threaded_pca_comes_out_instead_of_a_hang(monkeypatch):
    import open3d as o3d

    def broken(*a, **kw):
        raise MemoryError("no room for the tensor")

    p, _ = sphere_points(25_000, np.random.default_rng(1))
    monkeypatch.setattr(o3d.core, "Tensor", broken)
    with pytest.raises(MemoryError, match="no room for the tensor"):
        estimate_initial_normals(p, k=30)


def test_recentring_survey_offset_gives_same_normals():
    p, n = sphere_points(10_000, np.random.default_rng(0))
    base = estimate_initial_normals(p)
    moved = estimate_initial_normals(p + np.array([5e6, -5e6, 5e6]))
    ang = metrics.angle_errors(moved, base, oriented=True)
    assert ang.max() < 0.05, f"offset by 5e6 changed normals by up to {ang.max():.4f} deg"


def test_big_flat_part_finishes_fast():
    # an exact planar grid (qhull's slow degenerate case) plus a dome; bound, not a benchmark
    code = textwrap.dedent("""
        import numpy as np, time
        from ocmg_o3d import estimate_initial_normals
        g = np.linspace(-1, 1, 200)
        X, Y = np.meshgrid(g, g)
        plane = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
        rng = np.random.default_rng(0)
        v = rng.normal(size=(20000, 3)); v[:, 2] = np.abs(v[:, 2]); v /= np.linalg.norm(v, axis=1, keepdims=True)
        p = np.concatenate([plane, 0.8 * v])
        t = time.time(); n = estimate_initial_normals(p)
        assert np.isfinite(n).all()
        print(round(time.time() - t, 2))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]


def test_exactly_coplanar_cloud_gets_one_consistent_normal():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.uniform(-1, 1, (3000, 2)), np.zeros((3000, 1))], 1)
    n = estimate_initial_normals(p)
    assert np.allclose(np.abs(n[:, 2]), 1, atol=1e-9)
    assert abs(n[:, 2].sum()) == pytest.approx(3000), "coplanar normals not consistently signed"


def test_duplicates_share_normals_and_keep_order():
    p, truth = sphere_points(4000, np.random.default_rng(0))
    order = np.random.default_rng(1).permutation(12000)
    pp = np.concatenate([p, p, p])[order]
    n = estimate_initial_normals(pp)
    t = np.concatenate([truth, truth, truth])[order]
    assert n.shape == pp.shape
    assert (np.einsum("ij,ij->i", n, t) > 0.99).mean() > 0.999


def test_deterministic_for_seed():
    s = next(protocol.make_variants("torus_analytic", ("med",), n_points=10_000))
    a = estimate_initial_normals(s.points, seed=5)
    b = estimate_initial_normals(s.points, seed=5)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("bad,match", [
    (np.zeros((0, 3)), "0 points"),
    (np.zeros((2, 3)), "2 points; need at least 3"),
    (np.ones((50, 3)), "identical"),
    (np.outer(np.arange(50.0), [1, 2, 3]), "collinear"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0]]), "NaN or Inf"),
    (np.zeros((5, 2)), r"shape \(N, 3\)"),
])
def test_bad_input_raises_clear_error(bad, match):
    with pytest.raises(ValueError, match=match):
        estimate_initial_normals(bad)


def test_bad_k_rejected():
    p, _ = sphere_points(100, np.random.default_rng(0))
    with pytest.raises(ValueError, match="k must be an integer >= 3"):
        estimate_initial_normals(p, k=0)


def test_open3d_layer_returns_callers_type_and_same_points():
    import open3d as o3d

    p, truth = sphere_points(3000, np.random.default_rng(0))
    p = p + 1e3
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pcd.colors = o3d.utility.Vector3dVector(np.full_like(p, 0.5))
    out = ocmg_o3d.initial_normals(pcd)
    assert isinstance(out, o3d.geometry.PointCloud) and out is not pcd
    assert not pcd.has_normals(), "input cloud was modified"
    assert np.array_equal(np.asarray(out.points), p) and np.array_equal(np.asarray(out.colors), np.asarray(pcd.colors))
    assert (np.einsum("ij,ij->i", np.asarray(out.normals), truth) > 0.99).mean() > 0.999

    t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p))
    tout = ocmg_o3d.initial_normals(t)
    assert isinstance(tout, o3d.t.geometry.PointCloud)
    assert np.array_equal(tout.point.positions.numpy(), p)
    assert tout.point.normals.numpy().dtype == np.float64
    assert np.allclose(tout.point.normals.numpy(), np.asarray(out.normals))

    with pytest.raises(TypeError, match="PointCloud"):
        ocmg_o3d.initial_normals("cloud.ply")
