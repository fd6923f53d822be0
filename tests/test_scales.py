"""The per-point scale selector (ocmg_o3d.net.scales): fits, features, training, the model that carries it."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocmg_o3d.initializer import estimate_initial_normals, noise_statistic
from ocmg_o3d.net.checkpoint import load_weights, save_weights
from ocmg_o3d.net.network import CPU_P2P_RES, OCMGNet, config_from_dict
from ocmg_o3d.net.scales import (_PAIRS, CONTEXT_FEATURES, MIN_POINTS, _smallest_eigen, ensemble, feature_columns,
                                 fit_selector, multiscale_fits, n_features, n_scales, select_scales)
from ocmg_o3d.refine import refine_normals_array

TINY = replace(CPU_P2P_RES, name="tiny-scales", n_patch=48, n_sample=64, qstn_widths=(16, 32, 64),
               qstn_fc=(32, 16), scale_hidden=16)


def _noisy_sphere(n, sigma, seed=0):
    g = np.random.default_rng(seed).normal(size=(n, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return g + np.random.default_rng(seed + 1).normal(scale=sigma, size=g.shape), g


def _rmse_u(n, g):
    return float(np.sqrt(np.mean(np.degrees(np.arccos(np.abs((n * g).sum(-1)).clip(0, 1))) ** 2)))


def _saved_and_applied(net, path, seed):
    """Save ``net``, load it strictly, compare every tensor, and apply the loaded selector to a noisy sphere
    (unit normals on the initial ones' side); returns the loaded model."""
    save_weights(net, path)
    back = load_weights(path)
    for k, v in net.state_dict().items():
        assert torch.equal(v, back.state_dict()[k]), k
    q, _ = _noisy_sphere(MIN_POINTS, 0.02, seed=seed)
    init = estimate_initial_normals(q, seed=0)
    sel = select_scales(q, init, back.scale_selector)
    assert np.allclose(np.linalg.norm(sel, axis=1), 1.0) and np.all((sel * init).sum(1) > 0)
    return back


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


def test_threads_split_the_work_not_the_numbers():
    # five blocks of rows (chunk = 16,384): the threads share the sums and the descriptions
    p, g = _noisy_sphere(70_000, 0.02, seed=21)
    at = np.array([0, 23_333, 23_334, 35_000, 69_999])
    for context in (0, 16):
        n1, f1 = multiscale_fits(p, g, noise=0.1, workers=1, context=context)
        n2, f2 = multiscale_fits(p, g, noise=0.1, workers=2, context=context)
        assert np.array_equal(n1, n2) and np.array_equal(f1, f2), f"two threads changed the fits (context {context})"
        n3, f3 = multiscale_fits(p, g, noise=0.1, workers=3, context=context, at=at)
        assert np.array_equal(n3, n1[at]) and np.array_equal(f3, f1[at]), f"three threads, a subset (context {context})"


@pytest.mark.parametrize("n", [4, 10, 40])
def test_fits_of_tiny_clouds_are_finite(n):
    p, g = _noisy_sphere(n, 0.01, seed=n)
    nrm, f = multiscale_fits(p, g, noise=0.05)
    assert np.all(np.isfinite(nrm)) and np.all(np.isfinite(f)) and nrm.shape == (n, n_scales(), 3)


@pytest.mark.parametrize("loss", ["cosine", "angle"])
def test_fitted_selector_beats_its_reference_on_an_unseen_cloud_and_is_reproducible(loss):
    data = []
    for seed, sigma in ((0, 0.01), (2, 0.03), (4, 0.05)):
        p, g = _noisy_sphere(8000, sigma, seed=seed)
        init = estimate_initial_normals(p, k=16, seed=seed)  # a deliberately small scale: room to choose
        q = np.random.default_rng(seed).choice(len(p), 1500, replace=False)
        n, f = multiscale_fits(p, init, noise=noise_statistic(p), at=q)
        data.append((n, f, init[q], g[q]))
    train = [np.concatenate([d[i] for d in data[:2]]) for i in range(4)]
    sel = fit_selector(*train, hidden=32, steps=300, seed=0, loss=loss, progress=False)
    again = fit_selector(*train, hidden=32, steps=300, seed=0, loss=loss, progress=False)
    for k, v in sel.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), f"same seed, different {k}"
    n, f, ref, g = data[2]  # a noise level it did not see
    with torch.no_grad():
        out = sel(*(torch.from_numpy(np.asarray(x, np.float32)) for x in (n, f, ref))).double().numpy()
    assert np.all((out * ref).sum(1) > 0), "the selector changed a sign"
    e_ref, e_out = _rmse_u(ref, g), _rmse_u(out, g)
    assert e_out < 0.7 * e_ref, f"selector {e_out:.2f} deg vs its 16-point reference {e_ref:.2f} (expected < 0.7x)"
    with pytest.raises(ValueError, match="loss must be 'cosine' or 'angle'; got 'l1'"):
        fit_selector(*train, steps=1, loss="l1", progress=False)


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


def test_context_features_append_to_the_plain_ones_and_tell_a_ragged_scale_from_a_smooth_one(tmp_path):
    p, g = _noisy_sphere(6000, 0.03, seed=11)
    n0, f0 = multiscale_fits(p, g, noise=0.1)
    n1, f1 = multiscale_fits(p, g, noise=0.1, context=16)
    s = n_scales()
    assert f1.shape == (6000, n_features(s, 16)) and n_features(s, 16) == n_features(s) + CONTEXT_FEATURES * s
    assert np.array_equal(n1, n0) and np.array_equal(f1[:, : f0.shape[1]], f0), "context changed the plain features"
    assert np.all(np.isfinite(f1))
    at = np.array([0, 9, 3000, 5999])
    n2, f2 = multiscale_fits(p, g, noise=0.1, context=16, at=at)
    assert np.array_equal(n2, n1[at]) and np.array_equal(f2, f1[at]), "a subset's context differs from the whole's"
    ctx = f1[:, f0.shape[1]:].reshape(6000, s, CONTEXT_FEATURES)
    # log(1 - |mean neighbour normal|): the 16-point fit is noisier (more ragged) than the widest one at this noise
    gap = float(np.median(ctx[:, 0, 0] - ctx[:, -1, 0]))
    assert gap > 1.0, f"ragged 16-point field only {gap:.2f} above the widest fit's (log units; expected > 1)"
    r = np.linalg.qr(np.random.default_rng(12).normal(size=(3, 3)))[0]
    _, f3 = multiscale_fits(p @ r.T, g @ r.T, noise=0.1, context=16)
    dev = np.percentile(np.abs(f3 - f1), 99)
    assert dev < 1e-2, f"context features change under rotation by {dev:.2e} (99th percentile)"
    for bad in (-1, 33):
        with pytest.raises(ValueError, match=f"context must be between 0 and 32; got {bad}"):
            multiscale_fits(p, g, noise=0.1, context=bad)
    cfg = replace(TINY, scale_context=16)
    old = {k: v for k, v in TINY.to_dict().items() if k != "scale_context"}  # a file written before the key
    assert config_from_dict(old).scale_context == 0 and config_from_dict(cfg.to_dict()) == cfg
    torch.manual_seed(0)
    back = _saved_and_applied(OCMGNet(cfg).eval(), tmp_path / "ctx.safetensors", seed=13)
    assert back.scale_selector.context == 16 and back.config.scale_context == 16
    with pytest.raises(ValueError, match="features have 77 columns; 11 fits with context 16 need 99"):
        fit_selector(n0[:50], f0[:50], g[:50], g[:50], steps=1, context=16, progress=False)


def test_an_ensemble_averages_its_members_weights_and_a_model_carries_it(tmp_path):
    p, g = _noisy_sphere(8000, 0.03, seed=21)
    init = estimate_initial_normals(p, k=16, seed=0)
    q = np.random.default_rng(21).choice(len(p), 1500, replace=False)
    n, f = multiscale_fits(p, init, noise=noise_statistic(p), at=q)
    data = (n, f, init[q], g[q])
    a, b = (fit_selector(*data, hidden=16, steps=50, seed=s, progress=False) for s in (0, 1))
    both = ensemble([a, b])
    assert both.members == 2 and both.hidden == 16
    x = torch.from_numpy(f)
    with torch.no_grad():
        mean = 0.5 * (a.weights(x) + b.weights(x))
        got = both.weights(x)
        one = ensemble([a])
        assert one.members == 1 and torch.equal(one.weights(x), a.weights(x)), "a one-member ensemble differs"
    gap = float((got - mean).abs().max())
    assert gap < 1e-6, f"ensemble weights differ from the members' mean by {gap:.1e}"
    assert not torch.allclose(a.weights(x), b.weights(x)), "two seeds gave the same member: nothing to average"
    other = fit_selector(*data, hidden=8, steps=5, seed=0, progress=False)
    with pytest.raises(ValueError, match="must share the fits, the context, the size"):
        ensemble([a, other])
    with pytest.raises(ValueError, match="one or more single-member selectors"):
        ensemble([both])
    cfg = replace(TINY, scale_members=2)
    old = {k: v for k, v in TINY.to_dict().items() if k != "scale_members"}  # a file written before the key
    assert config_from_dict(old).scale_members == 1 and config_from_dict(cfg.to_dict()) == cfg
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    assert net.scale_selector.members == 2
    back = _saved_and_applied(net, tmp_path / "ens.safetensors", seed=22)  # strict: every member's tensors
    assert back.scale_selector.members == 2


def test_small_fits_follow_the_others_and_a_selector_of_fewer_fits_reads_its_own_out_of_them(tmp_path):
    """``small``: planes of fewer than 16 points after the wide fits. On a clean cube with its edges a plane of
    5 points is exact where a 16-point one bends over the edge; the fits before them and their numbers are
    unchanged (read back with ``feature_columns``), so a scan selector without them shares the fits."""
    rng = np.random.default_rng(31)
    p = rng.uniform(-1, 1, size=(20000, 3))
    axis = np.abs(p).argmax(1)
    p[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis])  # onto the cube's faces
    g = np.zeros_like(p)
    g[np.arange(len(p)), axis] = np.sign(p[np.arange(len(p)), axis])
    to_edge = 1.0 - np.sort(np.abs(p), axis=1)[:, 1]
    edge = (to_edge > 0.1) & (to_edge < 0.2)  # 3-6 spacings from an edge: a 16-point plane still reaches over it
    n0, f0 = multiscale_fits(p, g, noise=0.01, context=16)
    n1, f1 = multiscale_fits(p, g, noise=0.01, context=16, small=(5, 8, 12))
    s0, s1 = n_scales(), n_scales(small=(5, 8, 12))
    assert n1.shape == (len(p), s1, 3) and f1.shape == (len(p), n_features(s1, 16)) and s1 == s0 + 3
    assert np.array_equal(n1[:, :s0], n0), "the small fits changed the fits before them"
    cols = feature_columns(s1, s0, 16)
    assert np.array_equal(f1[:, cols], f0), "the first fits' features are not where feature_columns says"
    e16 = _rmse_u(n1[edge, 0], g[edge])
    e5 = _rmse_u(n1[edge, s0], g[edge])
    assert e5 < 0.25 * e16, \
        f"near the edges the 5-point plane's {e5:.2f} deg is not under a quarter of the 16's {e16:.2f}"
    with pytest.raises(ValueError, match=r"small fits need between 3 and 32 points each; got \[2\]"):
        multiscale_fits(p, g, noise=0.01, small=(2,))
    with pytest.raises(ValueError, match="n_first must be between 1 and n_fits"):
        feature_columns(11, 12)
    # a model: the first selector with the small fits, the scan selector without; both apply, the scan one's
    # normals equal those of the same selector given the 11 fits directly
    cfg = replace(TINY, scale_small=(5, 8, 12), scan_scale_members=1, scale_context=16)
    old = {k: v for k, v in TINY.to_dict().items() if k not in ("scale_small", "scan_scale_small")}
    assert config_from_dict(old).scale_small == () and config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"scan_scale_small \[8\] must be the first of scale_small"):
        OCMGNet(replace(cfg, scan_scale_small=(8,)))
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    assert net.scale_selector.n_scales == s1 and net.scale_selector.steps == 8
    assert net.scan_scale_selector.n_scales == s0 and net.scan_scale_selector.small == ()
    back = _saved_and_applied(net, tmp_path / "small.safetensors", seed=32)
    assert back.scale_selector.small == (5, 8, 12)
    q, _ = _noisy_sphere(MIN_POINTS, 0.02, seed=33)
    init = estimate_initial_normals(q, seed=0)
    sensed = np.ones(len(q), bool)
    both = select_scales(q, init, back.scale_selector, scan_selector=back.scan_scale_selector, sensed=sensed)
    alone = select_scales(q, init, back.scan_scale_selector)  # computes the 11 fits itself
    gap = float(np.abs(both - alone).max())
    assert gap < 1e-6, f"the scan selector's normals read out of the 14 fits are {gap:.1e} off its own"
    with pytest.raises(ValueError, match="must be the first of the selector's"):
        select_scales(q, init, back.scan_scale_selector, scan_selector=back.scale_selector, sensed=sensed)


def test_a_scan_selector_takes_only_the_points_a_sensor_saw(tmp_path):
    cfg = replace(TINY, scan_scale_members=1)
    old = {k: v for k, v in TINY.to_dict().items() if k != "scan_scale_members"}  # a file written before the key
    assert config_from_dict(old).scan_scale_members == 0 and config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="scan_scale_members needs scale_hidden"):
        OCMGNet(replace(cfg, scale_hidden=0))
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    assert OCMGNet(TINY).scan_scale_selector is None and net.scan_scale_selector is not None
    with torch.no_grad():  # two selectors that surely differ
        for w in net.scan_scale_selector.parameters():
            w.add_(0.5 * torch.randn_like(w))
    back = _saved_and_applied(net, tmp_path / "scan.safetensors", seed=23)  # strict: both selectors' tensors
    assert back.scan_scale_selector.members == 1
    p, _ = _noisy_sphere(MIN_POINTS, 0.02, seed=24)
    init = estimate_initial_normals(p, seed=0)
    sensed = np.zeros(len(p), bool)
    sensed[: len(p) // 3] = True
    plain = select_scales(p, init, net.scale_selector)
    both = select_scales(p, init, net.scale_selector, scan_selector=net.scan_scale_selector, sensed=sensed)
    scan = select_scales(p, init, net.scan_scale_selector)
    assert np.array_equal(both[~sensed], plain[~sensed]), "points without a sensor changed"
    gap = float(np.abs(both[sensed] - scan[sensed]).max())
    assert gap < 1e-6, f"sensed points are {gap:.1e} off the scan selector's normals"
    assert not np.allclose(plain[sensed], scan[sensed]), "the two selectors agree: the test shows nothing"
    assert np.array_equal(select_scales(p, init, net.scale_selector, scan_selector=net.scan_scale_selector), plain)
    # refine: a viewpoint (every point sensed) takes the scan selector, no viewpoint the first one
    plain_net = OCMGNet(TINY).eval()
    plain_net.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("scan_scale_selector.")})
    kw = dict(init=init, return_confidence=False)
    assert np.array_equal(refine_normals_array(p, model=net, **kw), refine_normals_array(p, model=plain_net, **kw))
    sensors = 3.0 * p  # one sensor outside each point, on its own ray
    with_vp = refine_normals_array(p, viewpoint=sensors, model=net, **kw)
    assert not np.allclose(with_vp, refine_normals_array(p, viewpoint=sensors, model=plain_net, **kw)), \
        "a viewpoint did not bring in the scan selector"
    assert np.all(np.einsum("ij,ij->i", with_vp, sensors - p) > 0), "a normal turned away from its sensor"


def test_a_final_scan_selector_replaces_the_network_where_a_sensor_saw(tmp_path, monkeypatch):
    """``scan_selector_final``: points with a sensor get the scan selector's normal (facing the sensor), the
    others the network's, bit for bit as without the flag; a cloud sensed everywhere never runs the network and
    takes the selector from ``MIN_SCAN_POINTS``; files before the key mean ``False``."""
    from ocmg_o3d.net.patches import prepared_cloud
    from ocmg_o3d.net.scales import MIN_SCAN_POINTS
    from ocmg_o3d.refine import _inference_net, _refine_cloud

    cfg = replace(TINY, scan_scale_members=1, scan_selector_final=True)
    old = {k: v for k, v in cfg.to_dict().items() if k != "scan_selector_final"}
    assert config_from_dict(old).scan_selector_final is False and config_from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="scan_selector_final needs scan_scale_members"):
        OCMGNet(replace(cfg, scan_scale_members=0))
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    with torch.no_grad():
        for w in net.scan_scale_selector.parameters():
            w.add_(0.5 * torch.randn_like(w))
    path = tmp_path / "final.safetensors"
    save_weights(net, path)
    net = load_weights(path)
    assert net.config.scan_selector_final
    not_final = OCMGNet(replace(cfg, scan_selector_final=False)).eval()
    not_final.load_state_dict(net.state_dict(), strict=True)
    p, g = _noisy_sphere(MIN_POINTS, 0.02, seed=31)
    init = estimate_initial_normals(p, seed=0)
    rays = p / np.linalg.norm(p, axis=1, keepdims=True)  # each point's sensor straight out from it
    rays[len(p) // 3:] = 0.0  # a third sensed
    sensed = rays.any(axis=1)
    args = ("fast", 32, 0, 0.5, False)
    got, _ = _refine_cloud(p, init, _inference_net(net), *args, rays=rays)
    ref, _ = _refine_cloud(p, init, _inference_net(not_final), *args, rays=rays)
    assert np.array_equal(got[~sensed], ref[~sensed]), "points without a sensor changed"
    c = prepared_cloud(p, init)
    sel = select_scales(c.points, init, net.scale_selector, tree=c.tree, scan_selector=net.scan_scale_selector,
                        sensed=sensed)
    gap = float(np.abs(got[sensed] - sel[sensed]).max())
    assert gap < 1e-12, f"sensed points are {gap:.1e} off the scan selector's normals"
    assert not np.allclose(got[sensed], ref[sensed]), "the network's normals equal the selector's: shows nothing"
    assert np.all(np.einsum("ij,ij->i", got[sensed], rays[sensed]) > 0), "a normal turned away from its sensor"

    def no_network(*a, **k):
        raise AssertionError("the network ran on a cloud sensed everywhere")

    monkeypatch.setattr(OCMGNet, "forward", no_network)
    for n in (MIN_POINTS, MIN_SCAN_POINTS):
        q, iq = p[:n], init[:n]
        vp = 3.0 * q
        out, conf = refine_normals_array(q, viewpoint=vp, init=iq, model=net)
        c = prepared_cloud(q, iq)
        want = select_scales(c.points, iq, net.scale_selector, tree=c.tree, scan_selector=net.scan_scale_selector,
                             sensed=np.ones(n, bool))
        want *= np.sign(np.einsum("ij,ij->i", want, vp - q))[:, None]
        gap = float(np.abs(out - want).max())
        assert gap < 1e-12, f"{n} points sensed everywhere: {gap:.1e} off the scan selector's normals"
        assert not np.allclose(out, iq), f"{n} points: the selector did not run"
        assert conf.shape == (n,) and np.all((conf >= 0) & (conf <= 1)), "confidence out of [0, 1]"
    q = p[:MIN_SCAN_POINTS - 1]
    with pytest.raises(AssertionError, match="the network ran"):  # below it the network runs, as before
        refine_normals_array(q, viewpoint=3.0 * q, init=init[:len(q)], model=net)
