"""Patch-to-patch head and fast inference (issue 4)."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from ocmg_o3d.net import losses
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.net.network import CPU_P2P, CPU_P2P_RES, OCMGNet
from ocmg_o3d.net.patches import build_batch, prepare_cloud
from ocmg_o3d.refine import MODES, refine_normals_array, select_queries

TINY_P2P = replace(CPU_P2P_RES, name="tiny-p2p", n_patch=48, n_sample=64, qstn_widths=(16, 32, 64), qstn_fc=(32, 16))


def _sphere(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("cfg", [CPU_P2P, CPU_P2P_RES], ids=["p2p", "p2p-res"])
def test_point_head_shapes_targets_and_gradient(cfg):
    torch.manual_seed(0)
    pts = _sphere(3000)
    c = prepare_cloud(pts, pts, target=pts)
    net = OCMGNet(cfg)
    m = net.n_kept()
    b = build_batch(c, np.arange(0, 3000, 300), cfg.n_patch, cfg.n_sample, rng=np.random.default_rng(0),
                    with_target=True, n_point_targets=m, augment=True, n_point_init=net.n_point_init())
    assert b["point_target"].shape == (10, m, 3) and b["index"].shape == (10, cfg.n_patch)
    # the point targets are the kept points' own targets, rotated into the frame like the query's
    assert np.allclose(b["point_target"][:, 0], b["target"], atol=1e-6)
    x = {k: torch.from_numpy(b[k]) for k in ("patch", "sample", "init", "target", "point_target", "point_init")
         if k in b}
    assert ("point_init" in x) == cfg.init_residual
    out = net(x["patch"], x["sample"], x["init"], x.get("point_init"))
    assert out["point_normals"].shape == (10, m, 3)
    assert torch.allclose(out["point_normals"].norm(dim=2), torch.ones(10, m), atol=1e-5)
    loss, terms = losses.total_loss(out, x["target"], x["patch"][:, :m], point_target=x["point_target"])
    assert set(terms) == {"L1", "L2", "L3", "L4", "L5", "L6"}
    loss.backward()
    dead = [k for k, v in net.named_parameters() if v.grad is None or not torch.any(v.grad != 0)]
    assert not dead, f"no gradient reaches {dead}"
    with pytest.raises(ValueError, match="point_target"):
        losses.total_loss(out, x["target"], x["patch"][:, :m])


def test_untrained_residual_network_returns_the_initial_normals():
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    pts = _sphere(3000)
    init = pts + 0.2 * rng.normal(size=pts.shape)  # deliberately poor initial normals
    c = prepare_cloud(pts, init)
    net = OCMGNet(CPU_P2P_RES).eval()
    b = build_batch(c, np.arange(0, 3000, 100), CPU_P2P_RES.n_patch, CPU_P2P_RES.n_sample, rng=rng,
                    n_point_init=net.n_point_init())
    with torch.inference_mode():
        out = net(*(torch.from_numpy(b[k]) for k in ("patch", "sample", "init", "point_init")))
    dev = np.degrees(np.arccos(np.clip(np.abs((out["normal_u"].numpy() * b["init"]).sum(1)
                                              / np.linalg.norm(b["init"], axis=1)), 0, 1)))
    assert dev.max() < 5.0, f"untrained residual head deviates from the initial normal by up to {dev.max():.1f} deg"
    with pytest.raises(ValueError, match="point_init"):
        net(*(torch.from_numpy(b[k]) for k in ("patch", "sample", "init")))


def test_point_sine_loss_is_sign_free():
    t = torch.nn.functional.normalize(torch.randn(4, 5, 3), dim=2)
    assert losses.point_sine_loss(-t, t) < 1e-6
    n = torch.zeros_like(t)
    n[..., 0] = 1.0
    t2 = torch.zeros_like(t)
    t2[..., 1] = 1.0
    assert abs(float(losses.point_sine_loss(n, t2)) - 1.0) < 1e-6


@pytest.mark.parametrize("k", [1, 8, 32])
def test_select_queries_covers_every_point(k):
    from scipy.spatial import cKDTree

    pts = _sphere(20_000, seed=1)
    q = select_queries(pts, k, seed=3)
    nb = cKDTree(pts).query(pts[q], k=k)[1].reshape(len(q), k)
    covered = np.zeros(len(pts), bool)
    covered[nb.ravel()] = True
    covered[q] = True
    assert covered.all(), f"{(~covered).sum()} points are in no query's {k}-neighbourhood"
    assert np.array_equal(q, select_queries(pts, k, seed=3)), "same seed, different queries"
    if k > 1:  # spaced: far fewer queries than points, at most ~4 N / k
        assert len(q) < 4 * len(pts) / k, f"{len(q)} queries for {len(pts)} points at k={k}"
    else:
        assert len(q) == len(pts)
    # the minimal cover: still complete, strictly fewer sets, and no set left that the others cover
    qm = select_queries(pts, k, seed=3, drop_redundant=True)
    nbm = cKDTree(pts).query(pts[qm], k=k)[1].reshape(len(qm), k)
    count = np.bincount(nbm.ravel(), minlength=len(pts))
    assert (count > 0).all(), f"{(count == 0).sum()} points uncovered after dropping redundant queries"
    assert set(qm) <= set(q) and np.array_equal(qm, np.sort(qm))
    redundant = int((count[nbm].min(axis=1) > 1).sum())
    assert redundant == 0, f"{redundant} of {len(qm)} kept queries are covered by the others"
    if k > 1:
        assert len(qm) < len(q), f"nothing dropped: {len(qm)} of {len(q)} queries at k={k}"
    assert np.array_equal(qm, select_queries(pts, k, seed=3, drop_redundant=True)), "same seed, different cover"


@pytest.mark.parametrize("mode", sorted(MODES))
def test_patch_to_patch_refine_is_complete_and_deterministic(mode):
    torch.manual_seed(0)
    net = OCMGNet(TINY_P2P).eval()
    pts = _sphere(4000, seed=2) * 2.0 + 1e3
    init = estimate_initial_normals(pts)
    n1, c1 = refine_normals_array(pts, init=init, model=net, mode=mode, seed=5)
    n2, c2 = refine_normals_array(pts, init=init, model=net, mode=mode, seed=5)
    assert n1.shape == (4000, 3) and np.isfinite(n1).all() and np.allclose(np.linalg.norm(n1, axis=1), 1)
    assert ((c1 >= 0) & (c1 <= 1)).all()
    assert np.array_equal(n1, n2) and np.array_equal(c1, c2), "same seed, different output"


@pytest.mark.parametrize("sigma, like", [(0.0, "balanced"), (0.05, "fast")])
@pytest.mark.parametrize("given_init", [True, False], ids=["init-given", "init-built"])
def test_auto_mode_is_balanced_with_fewer_neighbours_on_quiet_clouds_and_fast_on_noisy_ones(sigma, like, given_init):
    from ocmg_o3d.initializer import noise_statistic
    from ocmg_o3d.refine import AUTO_HIER_K, AUTO_MAX_NOISE

    torch.manual_seed(0)
    net = OCMGNet(TINY_P2P).eval()
    fewer = OCMGNet(replace(TINY_P2P, hier_k=AUTO_HIER_K)).eval()  # the same tensors, fewer neighbours
    fewer.load_state_dict(net.state_dict(), strict=True)
    pts = _sphere(4000, seed=2)
    pts = pts + np.random.default_rng(1).normal(0.0, sigma, pts.shape)
    stat = noise_statistic(pts)
    assert (stat <= AUTO_MAX_NOISE) == (like == "balanced"), f"noise statistic {stat:.3f}: not the case meant"
    init = estimate_initial_normals(pts) if given_init else None
    run = lambda m, model=net: refine_normals_array(pts, init=init, model=model, mode=m, seed=5)[0]  # noqa: E731
    auto = run("auto")
    expected = run("balanced", fewer) if like == "balanced" else run("fast")
    assert np.array_equal(auto, expected), f"auto differs from {like} (noise statistic {stat:.3f})"
    others = [run("fast"), run("balanced")] if like == "balanced" else [run("balanced")]
    for other in others:  # the test can tell the modes apart
        assert np.abs(auto - other).max() > 0, "auto gave another mode's normals too: the test cannot tell them apart"
    assert net.hier.layers[0].k == TINY_P2P.hier_k[0] and net.config == TINY_P2P, "auto changed the caller's model"


def test_fewer_hierarchy_neighbours_share_the_tensors_and_leave_the_model_alone():
    from ocmg_o3d.refine import _inference_net, _with_hier_k

    torch.manual_seed(0)
    net = _inference_net(OCMGNet(TINY_P2P))
    few = _with_hier_k(net, (10, 10, 8))
    assert few.config.hier_k == (10, 10, 8) and [la.k for la in few.hier.layers] == [10, 10, 8]
    assert [la.k for la in net.hier.layers] == list(TINY_P2P.hier_k) and net.config == TINY_P2P
    assert all(a is b for a, b in zip(net.parameters(), few.parameters())), "the copy does not share the tensors"
    assert _with_hier_k(net, TINY_P2P.hier_k) is net and _with_hier_k(net, (10, 10)) is net
    assert _with_hier_k(net, (32, 32, 32)) is net, "counts above the model's own are capped at them"


def test_patch_to_patch_output_rotates_with_input():
    torch.manual_seed(0)
    net = OCMGNet(TINY_P2P).eval()
    pts = _sphere(3000, seed=4) * np.array([1.0, 0.7, 0.5])
    init = estimate_initial_normals(pts)
    Q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    a, _ = refine_normals_array(pts, init=init, model=net, seed=1)
    b, _ = refine_normals_array(pts @ Q.T + 5.0, init=init @ Q.T, model=net, seed=1)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a @ Q.T, b), -1, 1)))
    assert np.percentile(err, 99.5) < 1e-3, f"rotated output differs by up to {err.max():.2e} deg"


def test_bad_mode_and_batch_size():
    net = OCMGNet(TINY_P2P).eval()
    pts = _sphere(200)
    with pytest.raises(ValueError, match="mode must be one of"):
        refine_normals_array(pts, init=pts, model=net, mode="turbo")
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):
        refine_normals_array(pts, init=pts, model=net, batch_size=0)


def test_tiles_partition_the_cloud_and_extend_by_the_margin():
    from ocmg_o3d.tiling import make_tiles

    pts = np.random.default_rng(0).uniform(size=(20_000, 3))
    tiles = make_tiles(pts, 3000, 0.05)
    cores = np.concatenate([t.core for t in tiles])
    assert np.array_equal(np.sort(cores), np.arange(len(pts))), "cores are not a partition"
    assert max(len(t.core) for t in tiles) <= 3000
    for t in tiles:
        assert np.isin(t.core, t.ext).all()
        lo, hi = pts[t.core].min(axis=0), pts[t.core].max(axis=0)
        inside = np.all((pts >= lo - 0.05) & (pts <= hi + 0.05), axis=1)
        assert np.array_equal(np.flatnonzero(inside), t.ext)


def test_tile_signs_are_made_consistent():
    from ocmg_o3d.tiling import process_in_tiles

    pts = _sphere(30_000, seed=5)
    rng = np.random.default_rng(1)

    def fn(p, idx):  # exact normals with an arbitrary sign per tile
        return p * rng.choice([-1.0, 1.0]), np.ones(len(p))

    n, extra, report = process_in_tiles(pts, fn, max_points=4000, margin=0.1)
    dots = np.einsum("ij,ij->i", n, pts)
    assert len(report) >= 8 and any(f for _, f in report), "the test needs several tiles and a flip"
    assert np.all(np.abs(dots) > 0.999) and len(set(np.sign(dots))) == 1, "signs differ across tiles"
    assert np.array_equal(extra, np.ones(len(pts)))



def test_refine_normals_validates_its_input_once(monkeypatch):
    """One pass of the validators per call at the public boundary; the layers below trust it (issue 14)."""
    import importlib
    import sys

    import open3d as o3d

    import ocmg_o3d
    from ocmg_o3d import _validation

    for mod in ("ocmg_o3d._o3d", "ocmg_o3d.initializer", "ocmg_o3d.refine", "ocmg_o3d.tiling",
                "ocmg_o3d.net.patches"):
        importlib.import_module(mod)
    calls = {"as_points": 0, "as_normals": 0, "check_spans_plane": 0}
    originals = {name: getattr(_validation, name) for name in calls}

    def counting(name):
        def f(*args, **kwargs):
            calls[name] += 1
            return originals[name](*args, **kwargs)
        return f

    for modname, mod in list(sys.modules.items()):
        if modname == "ocmg_o3d" or modname.startswith("ocmg_o3d."):
            for name, orig in originals.items():
                if getattr(mod, name, None) is orig:
                    monkeypatch.setattr(mod, name, counting(name))
    pts = _sphere(3000)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    ocmg_o3d.refine_normals(pcd)
    assert calls == {"as_points": 1, "as_normals": 0, "check_spans_plane": 1}, calls
    for name in calls:
        calls[name] = 0
    ocmg_o3d.refine_normals(pcd, init=pts)
    # as_normals validates init through as_points: once for the points, once for init
    assert calls == {"as_points": 2, "as_normals": 1, "check_spans_plane": 1}, calls


def test_device_option():
    """device='cpu' and 'auto' (no GPU here) give the default's normals; unknown or absent devices raise."""
    pts = _sphere(3000, seed=11)
    ref, conf = refine_normals_array(pts)
    for dev in ("cpu", "auto") if not torch.cuda.is_available() else ("cpu",):
        n, c = refine_normals_array(pts, device=dev)
        assert np.array_equal(n, ref) and np.array_equal(c, conf), f"device={dev!r} changed the result"
    for bad in ("tpu", "cuda:x", 0, None):
        with pytest.raises(ValueError, match="device must be one of"):
            refine_normals_array(pts, device=bad)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="sees no CUDA GPU"):
            refine_normals_array(pts, device="cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")
def test_cuda_matches_cpu():
    """On a GPU the normals match the CPU's within 0.05 deg (float32 reductions in another order) and the
    signs on 99.9 % of points."""
    pts = _sphere(20_000, seed=12)
    cpu = refine_normals_array(pts, device="cpu")[0]
    gpu = refine_normals_array(pts, device="cuda")[0]
    dots = np.einsum("ij,ij->i", cpu, gpu)
    assert (dots > 0).mean() >= 0.999, f"signs agree on {100 * (dots > 0).mean():.3f} %"
    worst = np.degrees(np.arccos(np.clip(np.abs(dots), 0, 1))).max()
    assert worst < 0.05, f"GPU normals differ from the CPU's by up to {worst:.4f} deg"


def test_normals_do_not_depend_on_the_sign_heads():
    """Without the confidence the sign heads are skipped: the same normals bit for bit (one cloud, tiled,
    with isolated points, with a viewpoint), and the network's normal outputs equal without its subsample."""
    rng = np.random.default_rng(5)
    pts = np.concatenate([_sphere(3000, seed=12), [[9.0, 9.0, 9.0]]])  # one isolated point
    for kw in ({}, {"max_tile_points": 1200}, {"viewpoint": np.zeros(3)}):
        ref, conf = refine_normals_array(pts, **kw)
        alone = refine_normals_array(pts, return_confidence=False, **kw)
        assert isinstance(alone, np.ndarray) and alone.shape == ref.shape
        worst = float(np.abs(alone - ref).max())
        assert worst == 0.0, f"{kw}: normals changed by {worst:.2e} without the sign heads"
        assert conf.shape == (len(pts),) and np.isfinite(conf).all()
    torch.manual_seed(0)
    net = OCMGNet(TINY_P2P).eval()
    patch, sample = torch.randn(4, TINY_P2P.n_patch, 3), torch.randn(4, TINY_P2P.n_sample, 3)
    n0 = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(4, 3))).float(), dim=1)
    pinit = torch.nn.functional.normalize(torch.randn(4, net.n_kept(), 3), dim=2)
    with torch.no_grad():
        full, bare = net(patch, sample, n0, pinit), net(patch, None, n0, pinit)
    assert "logit_pos" in full and "logit_pos" not in bare
    for key in ("normal_u", "point_normals", "weights"):
        assert torch.equal(full[key], bare[key]), f"{key} depends on the subsample branch"
    agree = (bare["normal"] * n0).sum(dim=1)
    assert (agree >= 0).all(), f"without sign heads 'normal' must agree with n_init; dots {agree.tolist()}"


def test_a_cloud_of_few_patches_keeps_the_initial_directions():
    """Under ``MIN_PATCHES * n_patch`` points the initial directions stay (the network only votes the signs);
    above it the network changes them."""
    from ocmg_o3d.refine import MIN_PATCHES, _resolve_model

    limit = MIN_PATCHES * _resolve_model(None).config.n_patch
    for n, kept in ((limit - 1, True), (limit + 200, False)):
        p = _sphere(n, seed=3)
        init = estimate_initial_normals(p, seed=0)
        out = refine_normals_array(p, init=init, return_confidence=False)
        gap = float(np.abs(np.abs(np.einsum("ij,ij->i", out, init)) - 1.0).max())
        if kept:
            assert gap < 1e-12, f"{n} points: directions moved by up to {gap:.1e} (cos) from the initial ones"
        else:
            assert gap > 1e-4, f"{n} points: the network left every direction as it was"


def test_bfloat16_precision_runs_and_stays_near_float32():
    # precision="bfloat16" (CPU autocast: the distances stay float32, so numpy's neighbour search runs); the
    # docstring promises about 0.05 deg mean change: checked at twice that (0.032 deg measured on this sphere)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(8000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    a = refine_normals_array(p, return_confidence=False)
    b = refine_normals_array(p, return_confidence=False, precision="bfloat16")
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))
    assert np.isfinite(b).all() and ang.mean() < 0.1, f"bfloat16 moved the normals by {ang.mean():.3f} deg on average"
    outward = (np.einsum("ij,ij->i", b, p) > 0).mean()
    assert outward == 1.0, f"{100 * (1 - outward):.2f} % of the bfloat16 normals point inward on the unit sphere"
