"""The Poisson sign check (ocmg_o3d.poisson_check) and its gate in the initialiser."""
import warnings

import numpy as np
import pytest

from ocmg_o3d import OrientationWarning, poisson_check
from ocmg_o3d.eval import protocol
from ocmg_o3d.initializer import estimate_initial_normals, repair_signs

from conftest import sphere_points

# small sample and shallow octree: the shapes below are smooth and the gap is 0.2 of a 2-unit box
FAST = dict(n_sample=6000, depth=7, max_iter=4)


def _shell(rng, n=12_000, inner=0.8):
    """A hollow ball: outer sphere r = 1 (normals out), inner sphere r = ``inner`` (normals toward the centre)."""
    po, no = sphere_points(n, rng)
    pi, ni = sphere_points(int(n * inner ** 2), rng, radius=inner)
    return np.concatenate([po, pi]), np.concatenate([no, -ni]), np.r_[np.zeros(len(po), bool), np.ones(len(pi), bool)]


def test_reversed_cap_is_fixed_from_its_rim_and_the_repair_finishes_it():
    # a region reversed as the MST reverses them, inside correctly oriented surface: a few Poisson
    # iterations turn its rim back (never a correct point), the sign repair that follows in the
    # initialiser flips the rest of the region
    p, truth = sphere_points(15_000, np.random.default_rng(0))
    cap = p[:, 2] > 0.6
    given = np.where(cap[:, None], -truth, truth)
    signs = poisson_check.poisson_signs(p, given, **FAST)
    rim, kept = (signs[cap] == -1).mean(), (signs[~cap] == 1).mean()
    assert kept == 1.0, f"{100 * (1 - kept):.3f} % of the correct points reversed (need 0)"
    assert rim > 0.2, f"only {100 * rim:.1f} % of the reversed cap turned back (need > 20 %)"
    fixed = given * signs[:, None]
    fixed *= repair_signs(p, fixed)[:, None]
    wrong = (np.einsum("ij,ij->i", fixed, truth) < 0).mean()
    assert wrong == 0.0, f"{100 * wrong:.3f} % still reversed after the repair"


def test_a_thin_walled_train_shape_gets_better(shared_data):
    # dragon, clean, 100K points, protocol seed 0: oriented RMSE 26.34 without the check, 19.15 with it
    from ocmg_o3d.eval import metrics

    (shape,) = protocol.list_shapes(str(shared_data / "meshes") + ":train", names=["dragon"])
    (s,) = protocol.make_variants(shape, ["clean"], seed=0)
    plain = estimate_initial_normals(s.points, poisson_signs=False)
    checked, info = estimate_initial_normals(s.points, poisson_signs=True, return_info=True)
    before, after = metrics.score(plain, s).rmse_o, metrics.score(checked, s).rmse_o
    assert info.poisson_points > 0 and after < before - 3.0, \
        f"oriented RMSE {before:.2f} -> {after:.2f} (need at least 3 deg better), {info.poisson_points} changed"


def test_consistent_normals_are_kept_and_votes_agree():
    p, truth, _ = _shell(np.random.default_rng(1))
    votes = poisson_check.poisson_votes(p, truth, **FAST)
    assert votes.shape == (len(p),) and np.isfinite(votes).all()
    assert (votes > 0.9).mean() > 0.99, f"only {100 * (votes > 0.9).mean():.2f} % of votes above 0.9 (need > 99 %)"
    assert (poisson_check.poisson_signs(p, truth, **FAST) == 1).all()


@pytest.mark.parametrize("reversed_cap", [False, True])
def test_iterations_run_only_when_the_first_surface_disagrees(monkeypatch, reversed_cap):
    # normals that agree with the surface they make stop after that one solve; a reversed cap iterates
    solves = []
    real = poisson_check.poisson_mesh
    monkeypatch.setattr(poisson_check, "poisson_mesh", lambda *a, **kw: solves.append(1) or real(*a, **kw))
    p, truth = sphere_points(8000, np.random.default_rng(5))
    given = np.where(((p[:, 2] > 0.6) & reversed_cap)[:, None], -truth, truth)
    poisson_check.poisson_votes(p, given, **FAST)
    expect = "more than 1" if reversed_cap else "1"
    assert (len(solves) > 1) if reversed_cap else (len(solves) == 1), \
        f"{len(solves)} Poisson solves (need {expect}) with {'a reversed cap' if reversed_cap else 'true normals'}"


@pytest.mark.parametrize("min_against,iterates", [(1, True), (poisson_check.MIN_AGAINST, False)])
def test_a_few_points_against_the_first_surface_are_reversed_without_iterating(monkeypatch, min_against, iterates):
    # three isolated reversed points of a sphere, every point in the sample: below MIN_AGAINST the votes are
    # taken against the first surface (one solve), and that surface already turns those points back
    solves = []
    real = poisson_check.poisson_mesh
    monkeypatch.setattr(poisson_check, "poisson_mesh", lambda *a, **kw: solves.append(1) or real(*a, **kw))
    p, truth = sphere_points(4000, np.random.default_rng(7))
    bad = np.array([10, 1500, 3000])
    given = truth.copy()
    given[bad] *= -1.0
    signs = poisson_check.poisson_signs(p, given, n_sample=len(p), depth=7, min_against=min_against)
    assert (len(solves) > 1) == iterates and len(solves) >= 1, \
        f"{len(solves)} Poisson solves (need {'more than 1' if iterates else '1'}) with min_against={min_against}"
    good = np.setdiff1d(np.arange(len(p)), bad)
    assert (signs[bad] == -1).all(), f"reversed points' signs {signs[bad]} (need all -1)"
    assert (signs[good] == 1).all(), f"{int((signs[good] == -1).sum())} correct points reversed (need 0)"


def test_same_seed_same_votes():
    p, truth, _ = _shell(np.random.default_rng(2), n=6000)
    given = np.where((p[:, 2] > 0.7)[:, None], -truth, truth)
    a = poisson_check.poisson_votes(p, given, seed=3, **FAST)
    b = poisson_check.poisson_votes(p, given, seed=3, **FAST)
    assert np.array_equal(a, b), f"largest difference {np.abs(a - b).max()}"


def _count_calls(monkeypatch):
    calls = []
    real = poisson_check.poisson_signs
    monkeypatch.setattr(poisson_check, "poisson_signs", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    return calls


@pytest.mark.parametrize("case,expect_call", [("sphere clean", True), ("sphere high noise", False),
                                               ("hemisphere", False)])
def test_initialiser_runs_the_check_on_closed_low_noise_clouds_only(monkeypatch, case, expect_call):
    calls = _count_calls(monkeypatch)
    if case == "hemisphere":  # open: Poisson would close it
        p, _ = sphere_points(10_000, np.random.default_rng(0))
        p = p[p[:, 2] > 0]
    else:
        variant = "clean" if "clean" in case else "high"
        p = next(protocol.make_variants("sphere_analytic", (variant,), n_points=10_000, seed=0)).points
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OrientationWarning)  # the hemisphere's guessed global sign
        normals, info = estimate_initial_normals(p, poisson_signs=True, return_info=True)
        plain = estimate_initial_normals(p, poisson_signs=False)
    assert bool(calls) == expect_call, f"{case}: noise statistic {info.noise_statistic:.3f}, orientation " \
                                       f"{info.orientation}; check {'not ' * expect_call}run"
    # run or not, a consistent sphere or hemisphere has nothing to change
    assert info.poisson_points == 0 and np.array_equal(normals, plain), \
        f"{case}: {info.poisson_points} signs changed, largest difference {np.abs(normals - plain).max()}"


def test_refine_runs_the_check_by_default_and_passes_the_option(monkeypatch):
    from ocmg_o3d import refine_normals_array

    calls = _count_calls(monkeypatch)
    p, truth = sphere_points(3000, np.random.default_rng(4))
    n = refine_normals_array(p, return_confidence=False)
    assert calls, "refine_normals_array() did not run the check (on by default)"
    assert (np.einsum("ij,ij->i", n, truth) > 0).mean() > 0.99
    calls.clear()
    refine_normals_array(p, poisson_signs=False, return_confidence=False)
    assert not calls, "refine_normals_array(poisson_signs=False) ran the check"
    refine_normals_array(p, init=truth, poisson_signs=True, return_confidence=False)
    assert not calls, "with init given there is no initialiser to check"


def test_refined_check_turns_back_a_reversed_cap_on_a_noisy_sphere():
    # the refiner's check of its own output (coarse surface, one iteration): on high-noise points with a
    # reversed cap, it turns points of the cap back and keeps every correct one
    s = next(protocol.make_variants("sphere_analytic", ("high",), n_points=20_000, seed=0))
    truth = s.normals
    cap = s.points[:, 2] > 0.6 * np.abs(s.points[:, 2]).max()
    given = np.where(cap[:, None], -truth, truth)
    signs, votes = poisson_check.refined_signs(s.points, given, seed=0)
    assert signs.shape == votes.shape == (len(given),) and np.isfinite(votes).all()
    back, kept = (signs[cap] == -1).mean(), (signs[~cap] == 1).mean()
    assert kept == 1.0, f"{100 * (1 - kept):.3f} % of the correct points reversed (need 0)"
    assert back > 0.2, f"only {100 * back:.1f} % of the reversed cap turned back (need > 20 %)"
    again, _ = poisson_check.refined_signs(s.points, given, seed=0)
    assert np.array_equal(signs, again), "same seed, different signs"


@pytest.mark.parametrize("case,expect_call", [("high", True), ("clean", False), ("high, init given", False),
                                               ("high, poisson_signs=False", False), ("high, viewpoint", False)])
def test_refine_checks_its_own_signs_on_noisy_closed_clouds_only(monkeypatch, case, expect_call):
    from ocmg_o3d import refine_normals_array

    calls = []
    real = poisson_check.refined_signs
    monkeypatch.setattr(poisson_check, "refined_signs", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    s = next(protocol.make_variants("sphere_analytic", (case.split(",")[0],), n_points=6000, seed=0))
    kw = {}
    if "init" in case:
        kw["init"] = s.normals
    if "poisson_signs" in case:
        kw["poisson_signs"] = False
    if "viewpoint" in case:
        kw["viewpoint"] = np.array([0.0, 0.0, 10.0])
    n, conf = refine_normals_array(s.points, **kw)
    assert bool(calls) == expect_call, f"{case}: the refined-sign check {'did not run' if expect_call else 'ran'}"
    assert np.isfinite(n).all() and ((conf >= 0) & (conf <= 1)).all()
    if "viewpoint" not in case:  # a sphere's normals all point out (what a sensor sees of it faces the sensor)
        out = (np.einsum("ij,ij->i", n, s.normals) > 0).mean()
        assert out > 0.99, f"{case}: only {100 * out:.2f} % of the normals point outward (need > 99 %)"
