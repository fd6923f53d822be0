"""The per-point scale selector (ocmg_o3d.net.scales): fits, features, training, the model that carries it."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocmg_o3d.initializer import estimate_initial_normals, noise_statistic
from ocmg_o3d.net.checkpoint import load_weights, save_weights
from ocmg_o3d.net.network import CPU_P2P_RES, OCMGNet, config_from_dict
from ocmg_o3d.net.scales import (_PAIRS, MIN_POINTS, _smallest_eigen, fit_selector, multiscale_fits, n_features,
                                 n_scales, select_scales)
from ocmg_o3d.refine import refine_normals_array

TINY = replace(CPU_P2P_RES, name="tiny-scales", n_patch=48, n_sample=64, qstn_widths=(16, 32, 64),
               qstn_fc=(32, 16), scale_hidden=16)


def _noisy_sphere(n, sigma, seed=0):
    g = np.random.default_rng(seed).normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return g + np.random.default_rng(seed + 1).normal(scale=sigma, size=g.shape), g


def _rmse_u(n, g):
    return float(np.sqrt(np.mean(np.degrees(np.arccos(np.abs((n * g).sum(-1)).clip(0, 1))) ** 2)))


def test_closed_form_eigen_matches_numpy():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5000, 40, 3))
    x[:2500, :, 2] *= 1e-4   # nearly flat
    x[:1000, :, 1] *= 1e-3   # nearly a line
    a = np.einsum("bki,bkj->bij", x, x) / 40
    ev, vec = _smallest_eigen(np.stack([a[:, i, j] for i, j in _PAIRS], -1))
    w, v = np.linalg.eigh(a)
    rel = (np.abs(ev - w).max(axis=1) / w[:, 2]).max()
    assert rel < 1e-8, f"eigenvalues off by {rel:.1e} of the largest"
    ang = np.degrees(np.arccos(np.abs((vec * v[:, :, 0]).sum(1)).clip(0, 1))).max()
    assert ang < 1e-3, f"least eigenvector off by up to {ang:.2e} deg"


def test_fits_of_a_noisy_sphere_improve_with_scale_and_face_the_reference():
    p, g = _noisy_sphere(20000, 0.01)
    ref = -g  # any side: every fit must be turned to it
    n, f = multiscale_fits(p, ref, noise=noise_statistic(p))
    assert n.shape == (20000, n_scales(), 3) and f.shape == (20000, n_features(n_scales())) and f.dtype == np.float32
    assert np.all(np.isfinite(f)) and np.allclose(np.linalg.norm(n, axis=2), 1.0)
    assert np.all((n * ref[:, None, :]).sum(-1) > 0), "a fit was not turned to the reference's side"
    err = [_rmse_u(n[:, j], g) for j in range(n.shape[1])]
    assert err[-1] < 0.5 * err[0], f"widest fit {err[-1]:.2f} deg is not well below the 16-point one {err[0]:.2f}"
    # truth on a sphere: the widest fit is within a few degrees
    assert err[-1] < 3.0, f"widest fit misses the sphere's normals by {err[-1]:.2f} deg RMSE (expected < 3)"


def test_fits_rotate_with_the_points_and_subsets_match():
    p, g = _noisy_sphere(6000, 0.02, seed=3)
    r = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    n, f = multiscale_fits(p, g, noise=0.1)
    n2, f2 = multiscale_fits(p @ r.T, g @ r.T, noise=0.1)
    ang = np.degrees(np.arccos(np.clip((n @ r.T * n2).sum(-1), -1, 1)))
    assert np.percentile(ang, 99.9) < 1e-4, f"rotated fits differ by up to {ang.max():.2e} deg"
    assert np.percentile(np.abs(f - f2), 99.9) < 1e-3, f"features change under rotation by {np.abs(f - f2).max():.2e}"
    at = np.array([5, 17, 4000, 5999])
    n3, f3 = multiscale_fits(p, g, noise=0.1, at=at)
    assert np.array_equal(n3, n[at]) and np.array_equal(f3, f[at])


@pytest.mark.parametrize("n", [4, 10, 40])
def test_fits_of_tiny_clouds_are_finite(n):
    p, g = _noisy_sphere(n, 0.01, seed=n)
    nrm, f = multiscale_fits(p, g, noise=0.05)
    assert np.all(np.isfinite(nrm)) and np.all(np.isfinite(f)) and nrm.shape == (n, n_scales(), 3)


def test_fitted_selector_beats_its_reference_on_an_unseen_cloud_and_is_reproducible():
    data = []
    for seed, sigma in ((0, 0.01), (2, 0.03), (4, 0.05)):
        p, g = _noisy_sphere(8000, sigma, seed=seed)
        init = estimate_initial_normals(p, k=16, seed=seed)  # a deliberately small scale: room to choose
        q = np.random.default_rng(seed).choice(len(p), 1500, replace=False)
        n, f = multiscale_fits(p, init, noise=noise_statistic(p), at=q)
        data.append((n, f, init[q], g[q]))
    train = [np.concatenate([d[i] for d in data[:2]]) for i in range(4)]
    sel = fit_selector(*train, hidden=32, steps=300, seed=0, progress=False)
    again = fit_selector(*train, hidden=32, steps=300, seed=0, progress=False)
    for k, v in sel.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), f"same seed, different {k}"
    n, f, ref, g = data[2]  # a noise level it did not see
    with torch.no_grad():
        out = sel(*(torch.from_numpy(np.asarray(x, np.float32)) for x in (n, f, ref))).double().numpy()
    assert np.all((out * ref).sum(1) > 0), "the selector changed a sign"
    e_ref, e_out = _rmse_u(ref, g), _rmse_u(out, g)
    assert e_out < 0.7 * e_ref, f"selector {e_out:.2f} deg vs its 16-point reference {e_ref:.2f} (expected < 0.7x)"


def test_model_with_a_selector_round_trips_and_refines(tmp_path):
    assert config_from_dict(TINY.to_dict()) == TINY
    torch.manual_seed(0)
    net = OCMGNet(TINY).eval()
    assert net.scale_selector is not None and OCMGNet(CPU_P2P_RES).scale_selector is None
    path = tmp_path / "m.safetensors"
    save_weights(net, path)
    back = load_weights(path)
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k
    p, g = _noisy_sphere(MIN_POINTS, 0.02, seed=5)
    init = estimate_initial_normals(p, seed=0)
    sel = select_scales(p, init, net.scale_selector)
    assert np.allclose(np.linalg.norm(sel, axis=1), 1.0) and np.all((sel * init).sum(1) > 0)
    plain_net = OCMGNet(replace(TINY, scale_hidden=0)).eval()
    plain_net.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("scale_selector.")})
    out = refine_normals_array(p, init=init, model=net, return_confidence=False)
    plain = refine_normals_array(p, init=init, model=plain_net, return_confidence=False)
    assert out.shape == p.shape and np.all(np.isfinite(out))
    assert not np.allclose(out, plain), "the selector did not change the normals the network starts from"
    assert np.array_equal(out, refine_normals_array(p, init=init, model=net, return_confidence=False))
    # below MIN_POINTS the same model refines the initial normals as they are
    q = p[: MIN_POINTS - 1]
    small = refine_normals_array(q, init=init[: len(q)], model=net, return_confidence=False)
    assert np.array_equal(small, refine_normals_array(q, init=init[: len(q)], model=plain_net,
                                                      return_confidence=False))


def test_coincident_points_take_the_reference_normal():
    p, g = _noisy_sphere(200, 0.01, seed=7)
    p = np.concatenate([p, np.repeat(p[:1], 40, axis=0)])  # 41 copies of one point: no plane at 16-32
    g = np.concatenate([g, np.repeat(g[:1], 40, axis=0)])
    n, f = multiscale_fits(p, g, noise=0.05)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(f))
    assert np.allclose(n[0, 0], g[0]), f"a fit without a plane gave {n[0, 0]}, not the reference {g[0]}"


def test_more_wide_fits_extend_the_default_ones_and_a_model_carries_their_number(tmp_path):
    p, g = _noisy_sphere(6000, 0.02, seed=8)
    n8, f8 = multiscale_fits(p, g, noise=0.1)
    n14, f14 = multiscale_fits(p, g, noise=0.1, steps=14)
    assert n14.shape == (6000, n_scales(14), 3) and f14.shape == (6000, n_features(n_scales(14)))
    s8 = n_scales()
    # the first fits and their own numbers do not depend on how many follow
    assert np.array_equal(n14[:, :s8], n8)
    assert np.array_equal(f14[:, : 6 * s8], f8[:, : 6 * s8]) and f14[0, -1] == f8[0, -1]
    with pytest.raises(ValueError, match="steps must be at least 1; got 0"):
        multiscale_fits(p, g, noise=0.1, steps=0)
    cfg = replace(TINY, scale_steps=14)
    assert config_from_dict(cfg.to_dict()) == cfg
    old = {k: v for k, v in TINY.to_dict().items() if k != "scale_steps"}  # a file written before the key
    assert config_from_dict(old).scale_steps == 8
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    assert net.scale_selector.n_scales == n_scales(14)
    save_weights(net, tmp_path / "m14.safetensors")
    back = load_weights(tmp_path / "m14.safetensors")
    assert back.config.scale_steps == 14
    q, gq = _noisy_sphere(MIN_POINTS, 0.02, seed=9)
    init = estimate_initial_normals(q, seed=0)
    sel = select_scales(q, init, back.scale_selector)
    assert np.allclose(np.linalg.norm(sel, axis=1), 1.0) and np.all((sel * init).sum(1) > 0)
