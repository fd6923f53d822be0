import numpy as np
import pytest

from ocmg_o3d.eval import metrics
from ocmg_o3d.eval.protocol import Sample


def rotate_about_x(v, deg):
    t = np.radians(deg)
    r = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    return v @ r.T


def test_angle_errors_known_angle():
    g = np.tile([0.0, 0.0, 1.0], (10, 1))
    for deg in (0.0, 10.0, 45.0, 120.0):
        n = rotate_about_x(g, deg)
        o = metrics.angle_errors(n, g, oriented=True)
        u = metrics.angle_errors(n, g, oriented=False)
        assert np.allclose(o, deg, atol=1e-6), f"oriented angle off by {np.abs(o - deg).max()}"
        assert np.allclose(u, min(deg, 180 - deg), atol=1e-6), f"unoriented off by {np.abs(u - min(deg, 180 - deg)).max()}"


def test_rmse_mixed_angles():
    g = np.tile([1.0, 0.0, 0.0], (4, 1))
    n = np.array([[1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 1, 0]], float)  # 0, 45, 90, 45 degrees
    expect = np.sqrt((0 + 45 ** 2 + 90 ** 2 + 45 ** 2) / 4)
    got = metrics.rmse(metrics.angle_errors(n, g, oriented=True))
    assert abs(got - expect) < 1e-9, f"rmse {got} vs {expect}"


def _sample(points, normals):
    return Sample("s", "clean", points, normals, points, normals, np.arange(len(points)))


def test_globally_flipped_shape_scores_zero_and_is_reported():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(500, 3))
    g = p / np.linalg.norm(p, axis=1, keepdims=True)
    sc = metrics.score(-g, _sample(p, g))
    assert sc.flipped
    assert sc.rmse_o < 1e-6 and sc.rmse_u < 1e-6, f"flipped shape scored {sc}"


def test_partly_flipped_shape_oriented_error():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(1000, 3))
    g = p / np.linalg.norm(p, axis=1, keepdims=True)
    n = g.copy()
    n[:100] *= -1  # 10 % reversed
    sc = metrics.score(n, _sample(p, g))
    expect = np.sqrt(0.1 * 180.0 ** 2)
    assert not sc.flipped
    assert sc.rmse_u < 1e-6
    assert abs(sc.rmse_o - expect) < 1e-6, f"oriented rmse {sc.rmse_o:.3f}, expected {expect:.3f}"


def test_cnd_uses_nearest_clean_normal():
    clean = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    clean_n = np.array([[0.0, 0, 1], [0.0, 1, 0]])
    noisy = np.array([[9.0, 0, 0], [1.0, 0, 0]])  # swapped positions
    annotated = clean_n  # point i keeps clean point i's normal
    pred = np.array([[0.0, 1, 0], [0.0, 0, 1]])
    s = Sample("s", "high", noisy, annotated, clean, clean_n, np.arange(2))
    sc = metrics.score(pred, s)
    assert sc.cnd_o < 1e-9, f"CND should be 0, got {sc.cnd_o}"
    assert abs(sc.rmse_u - 90.0) < 1e-9, f"RMSE should be 90, got {sc.rmse_u}"


def test_pgp_and_auc():
    a = np.array([1.0, 4.0, 9.0, 20.0, 90.0])
    assert np.allclose(metrics.pgp(a, (5, 10, 30)), [0.4, 0.6, 0.8])
    x, y = metrics.pgp_curve(a, max_angle=90)
    assert y[0] == 0 and y[-1] == pytest.approx(0.8) and np.all(np.diff(y) >= 0)
    assert metrics.pgp_auc(np.zeros(5)) == 1.0
    # area under the step curve equals the closed form within the 1-degree grid
    assert abs(np.trapezoid(y, x) / 90 - metrics.pgp_auc(a)) < 0.02


def test_average_scores_counts_flips():
    s1 = metrics.ShapeScore(1, 2, 3, 4, 0.9, 0.8, True)
    s2 = metrics.ShapeScore(3, 4, 5, 6, 0.7, 0.6, False)
    avg = metrics.average_scores([s1, s2])
    assert avg["rmse_u"] == 2 and avg["cnd_o"] == 5 and avg["flipped"] == 1 and avg["n"] == 2


def test_zero_normals_rejected():
    with pytest.raises(ValueError, match="zero-length"):
        metrics.angle_errors(np.zeros((2, 3)), np.ones((2, 3)), oriented=True)


def test_ipsr_peer_orients_a_torus():
    """iPSR from random normals (a benchmark row): consistent, outward, within a few degrees."""
    from ocmg_o3d.eval.ipsr import ipsr_normals
    from ocmg_o3d.eval import shapes

    p, n = shapes.analytic_shape("torus_analytic").sample(5000, np.random.default_rng(0))
    m, it = ipsr_normals(p, depth=6, return_iterations=True)
    d = np.einsum("ij,ij->i", m, n)
    assert (d > 0).mean() > 0.99, f"only {100 * (d > 0).mean():.2f} % outward after {it} iterations"
    err = np.degrees(np.arccos(np.clip(d, -1, 1))).mean()
    assert err < 5.0, f"mean error {err:.2f} deg >= 5 deg"
    again = ipsr_normals(p, depth=6)
    assert np.array_equal(m, again), "same seed, different normals (the Poisson solve runs on one thread)"


def _paraboloid(n_side=80, a=0.8, b=-0.5):
    """Grid samples of z = a x^2 + b y^2 on [-1, 1]^2 with their exact unit normals."""
    x, y = np.meshgrid(np.linspace(-1, 1, n_side), np.linspace(-1, 1, n_side))
    p = np.stack([x.ravel(), y.ravel(), (a * x ** 2 + b * y ** 2).ravel()], axis=1)
    n = np.stack([-2 * a * p[:, 0], -2 * b * p[:, 1], np.ones(len(p))], axis=1)
    return p, n / np.linalg.norm(n, axis=1, keepdims=True)


def test_jet_peer_converges_on_a_quadric_where_pca_is_biased():
    """Fitted jets approach a paraboloid's exact normals as the degree grows; a plane fit (degree 1) is biased.

    The height over the (tilted) PCA plane is not a polynomial, so degree 2 is not exact off the apex.
    """
    from ocmg_o3d.eval.jet import jet_normals

    p, n = _paraboloid()
    inner = (np.abs(p[:, :2]) < 0.8).all(axis=1)  # away from the border, where neighbourhoods are one-sided
    rmse = {d: float(np.sqrt(np.mean(metrics.angle_errors(jet_normals(p, 60, degree=d), n,
                                                          oriented=False)[inner] ** 2))) for d in (1, 2, 4)}
    assert rmse[1] > 0.2, f"plane fit RMSE {rmse[1]:.3f} deg: the quadric does not test the jet"
    assert rmse[2] < rmse[1] / 3, f"degree-2 jet RMSE {rmse[2]:.4f} deg, not a third of the plane's {rmse[1]:.4f}"
    assert rmse[4] < 1e-3, f"degree-4 jet RMSE {rmse[4]:.2e} deg (tolerance 1e-3)"
    at = np.array([5, 3000, 17])
    assert np.array_equal(jet_normals(p, 60, at=at), jet_normals(p, 60)[at]), "at= must fit the same jets"


def test_jet_estimator_orients_a_torus_and_rejects_bad_k():
    """``jet-k<K>`` (jet + MST, a benchmark row): consistent signs, small errors; k too small is named."""
    from ocmg_o3d.eval import shapes
    from ocmg_o3d.eval.bench import get_estimator
    from ocmg_o3d.eval.jet import jet_normals

    p, n = shapes.analytic_shape("torus_analytic").sample(5000, np.random.default_rng(0))
    m = get_estimator("jet-k18").fn(p, 0)
    err = metrics.angle_errors(m, n, oriented=True)
    if np.median(err) > 90:  # a global flip is allowed by the protocol
        err = 180.0 - err
    assert np.percentile(err, 99) < 5.0, f"99th percentile error {np.percentile(err, 99):.2f} deg (tolerance 5)"
    with pytest.raises(ValueError, match="k is 5; a degree-2 jet needs 6"):
        jet_normals(p, 5)


def test_auroc_against_its_definition():
    """``auroc``: 1 when every positive scores above every negative, 0 when below, 0.5 for ties; on random
    scores it equals the share of (positive, negative) pairs ordered right, ties half (counted directly)."""
    pos = np.array([True, True, False, False])
    assert metrics.auroc([3, 4, 1, 2], pos) == 1.0
    assert metrics.auroc([1, 2, 3, 4], pos) == 0.0
    assert metrics.auroc([1, 1, 1, 1], pos) == 0.5
    assert np.isnan(metrics.auroc([1, 2], [True, True])), "one class empty must give NaN"
    rng = np.random.default_rng(0)
    s, lab = rng.integers(0, 5, 300).astype(float), rng.random(300) < 0.3
    d = s[lab][:, None] - s[~lab][None, :]
    pairs = float(((d > 0) + 0.5 * (d == 0)).mean())
    assert abs(metrics.auroc(s, lab) - pairs) < 1e-12, (metrics.auroc(s, lab), pairs)
