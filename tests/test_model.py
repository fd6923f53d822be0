"""The shipped CPU model (issue 4): it loads strictly, and it is better than what it starts from."""
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from ocmg_o3d.eval import metrics, protocol
from ocmg_o3d.net.checkpoint import load_weights, sha256_of
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.net.network import CPU_P2P_RES
from ocmg_o3d.refine import SHIPPED_MODELS, refine_normals_array, shipped_weights_path


def test_shipped_weights_load_strictly_and_hash_matches():
    path = shipped_weights_path()
    assert path.is_file(), f"no shipped weights at {path}"
    assert path.stat().st_size < 25e6, f"weights are {path.stat().st_size / 1e6:.1f} MB"
    recorded = path.with_suffix(".sha256").read_text().split()[0]
    assert sha256_of(path) == recorded
    # the network, its per-point scale selector (three members, with the neighbours' agreement features) and
    # the second one for points whose sensor is known (three members trained with virtual scans in the mix),
    # whose normals are final there (the network does not refine them: BENCHMARKS.md section 7); the first
    # selector also weighs planes of 5, 8 and 12 points (section 4v), the scan selector not
    shipped = replace(CPU_P2P_RES, scale_hidden=128, scale_context=16, scale_members=3, scan_scale_members=3,
                      scan_selector_final=True, scale_small=(5, 8, 12))
    net = load_weights(path, config=shipped)  # strict: hash, config, every tensor
    assert net.config == shipped and net.scale_selector is not None and not net.training
    assert net.scan_scale_selector is not None and net.scan_scale_selector.members == 3
    assert net.scale_selector.small == (5, 8, 12) and net.scan_scale_selector.small == ()


@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_every_named_model_ships_and_is_selected_by_name(name):
    """Each shipped model loads strictly with its hash and card; ``model=NAME`` is that file's model."""
    path = shipped_weights_path(name)
    assert path.is_file(), f"model {name!r}: no weights at {path}"
    assert sha256_of(path) == path.with_suffix(".sha256").read_text().split()[0], f"{name}: hash mismatch"
    card = path.parent / ("README.md" if name == "default" else f"README_{name}.md")
    assert card.is_file(), f"model {name!r} ships without its card {card.name}"
    net = load_weights(path)  # strict; each file's own config (the default one has a scale selector)
    (s,) = protocol.make_variants("torus_analytic", ("med",), n_points=3000, seed=2)
    by_name = refine_normals_array(s.points, model=name)[0]
    by_file = refine_normals_array(s.points, model=net)[0]
    assert np.array_equal(by_name, by_file), f"model={name!r} is not {path.name}"
    with pytest.raises(ValueError, match="no shipped model named 'nope'"):
        shipped_weights_path("nope")


def _refine_vs_init(shape: str, variant: str, n_points: int):
    # a generated shape with exact normals, never seen in training (training used the mesh train split)
    (s,) = protocol.make_variants(shape, (variant,), n_points=n_points, seed=11)
    init = estimate_initial_normals(s.points, seed=0)
    ref, conf = refine_normals_array(s.points, init=init)
    assert conf.shape == (len(s.points),) and np.isfinite(conf).all()
    score = {}
    for name, n in (("init", init), ("ref", ref)):
        for oriented in (False, True):
            score[name, oriented] = metrics.rmse(metrics.angle_errors(n, s.normals, oriented=oriented))
    return score


def test_default_refine_beats_the_initialiser():
    """Sharp cube, low noise, 30K points: measured unoriented RMSE 4.50 (init) -> 3.20 (0.71x; the selector alone
    3.34; 3.28 with the network before, 3.25 with the single-member scale selector, 3.50 before any).

    An identity model gives 1.0x and fails; the tolerance (0.9x) leaves room for float and platform noise only.
    """
    sc = _refine_vs_init("cube_analytic_sharp", "low", 30_000)
    for oriented in (False, True):
        r_init, r_ref = sc["init", oriented], sc["ref", oriented]
        kind = "oriented" if oriented else "unoriented"
        assert r_ref < 0.9 * r_init, f"{kind} RMSE {r_ref:.2f} vs initialiser {r_init:.2f} (needs < 0.9x)"


@pytest.mark.xfail(strict=True, reason="known shortfall (issue 4): on the smooth cube with med noise the shipped "
                   "model does not beat the initialiser (measured unoriented RMSE 3.45 vs 3.41 at 50K points with the "
                   "network fine-tuned on the selector's output, its selector alone 3.45; 3.53 with the network "
                   "before it, 3.65 with the single-member selector, 3.47 before any); strict, so a model that passes turns this into a failure to "
                   "be updated")
def test_default_refine_beats_the_initialiser_at_med_noise_on_smooth_shapes():
    sc = _refine_vs_init("cube_analytic_smooth", "med", 50_000)
    assert sc["ref", False] < 0.9 * sc["init", False], (
        f"unoriented RMSE {sc['ref', False]:.2f} vs initialiser {sc['init', False]:.2f} (needs < 0.9x)")


def test_same_seed_same_bytes_and_threads_within_tolerance(tmp_path):
    code = textwrap.dedent("""
        import sys, numpy as np, torch
        torch.set_num_threads(int(sys.argv[1]))
        from ocmg_o3d.eval import protocol
        from ocmg_o3d.refine import refine_normals_array
        (s,) = protocol.make_variants("torus_analytic", ("high",), n_points=20000, seed=3)
        n, c = refine_normals_array(s.points, seed=7)
        np.save(sys.argv[2], n)
    """)
    outs = []
    for i, threads in enumerate((1, 1, 2)):
        f = tmp_path / f"n{i}.npy"
        r = subprocess.run([sys.executable, "-c", code, str(threads), str(f)], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(np.load(f))
    assert outs[0].tobytes() == outs[1].tobytes(), "same seed and threads gave different bytes"
    dots = np.einsum("ij,ij->i", outs[0], outs[2])
    ang = np.degrees(np.arccos(np.clip(dots, -1, 1)))
    # float summation order differs between thread counts; the stated tolerance is 0.01 deg for 99.9 % of points
    assert np.percentile(ang, 99.9) < 0.01, f"1 vs 2 threads: 99.9th percentile {np.percentile(ang, 99.9):.3g} deg"
    assert (dots < 0).mean() < 1e-3, f"1 vs 2 threads: {100 * (dots < 0).mean():.2f} % of signs differ"


def test_tiled_refine_agrees_with_untiled():
    (s,) = protocol.make_variants("torus_analytic", ("low",), n_points=12_000, seed=5)
    init = estimate_initial_normals(s.points, seed=0)
    a, _ = refine_normals_array(s.points, init=init, max_tile_points=None)
    b, _ = refine_normals_array(s.points, init=init, max_tile_points=3000)
    dots = np.einsum("ij,ij->i", a, b)
    assert (dots > 0).mean() > 0.99, f"tiled signs disagree on {100 * (dots <= 0).mean():.2f} % of points"
    # tiles change the query set and the global draw, so normals differ by a few degrees (measured median
    # 1.7 deg here); what must not change is the accuracy
    for oriented in (False, True):
        ea = metrics.rmse(metrics.angle_errors(a, s.normals, oriented=oriented))
        eb = metrics.rmse(metrics.angle_errors(b, s.normals, oriented=oriented))
        assert eb < ea + 0.5, f"tiling made RMSE (oriented={oriented}) {eb:.2f} vs {ea:.2f}"
