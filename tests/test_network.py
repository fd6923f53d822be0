"""OCMG-Net modules, losses, patches, checkpoints and training (issue 3)."""
import json
import math

import numpy as np
import pytest
import torch

from ocmg_o3d.net import losses
from ocmg_o3d.eval import protocol
from ocmg_o3d.net.checkpoint import load_checkpoint, load_weights, save_weights
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.net.local_features import AttentionalFeatureFusion, LocalFeatureExtraction
from ocmg_o3d.net.network import CPU, CPU_P2P_RES, PAPER, OCMGNet, config_from_dict, count_parameters
from ocmg_o3d.net.patches import build_batch, pca_frames, prepare_cloud
from ocmg_o3d.net.qstn import QSTN, quaternion_to_matrix
from ocmg_o3d.refine import NoModelError, refine_normals, refine_normals_array

TINY = CPU.__class__(**{**CPU.__dict__, "name": "tiny", "n_patch": 48, "n_sample": 64,
                        "qstn_widths": (16, 32, 64), "qstn_fc": (32, 16)})


def _inputs(cfg, b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(b, cfg.n_patch, 3, generator=g), torch.randn(b, cfg.n_sample, 3, generator=g),
            torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=1))


@pytest.mark.parametrize("cfg", [CPU, PAPER], ids=["cpu", "paper"])
def test_output_shapes(cfg):
    torch.manual_seed(0)
    net = OCMGNet(cfg).eval()
    with torch.inference_mode():
        out = net(*_inputs(cfg, b=2))
    m = net.n_kept()
    shapes = {k: tuple(v.shape) for k, v in out.items()}
    assert shapes == {"normal_u": (2, 3), "sgn_mst": (2,), "logit_pos": (2,), "logit_neg": (2,), "sign": (2,),
                      "normal": (2, 3), "weights": (2, m), "rotation": (2, 3, 3)}
    assert torch.allclose(out["normal"].norm(dim=1), torch.ones(2), atol=1e-5)


def test_paper_parameter_count():
    n = count_parameters(OCMGNet(PAPER))
    assert n == 3_493_409, f"paper configuration has {n} parameters"  # DESIGN.md expects about 4.4 M


@pytest.mark.parametrize("cfg", [CPU, PAPER], ids=["cpu", "paper"])
def test_gradient_reaches_every_parameter(cfg):
    torch.manual_seed(0)
    net = OCMGNet(cfg)
    p, d, n = _inputs(cfg, b=3)
    out = net(p, d, n)
    t = torch.nn.functional.normalize(torch.randn(3, 3), dim=1)
    loss, _ = losses.total_loss(out, t, p[:, : net.n_kept()])
    loss.backward()
    dead = [k for k, v in net.named_parameters() if v.grad is None or not torch.any(v.grad != 0)]
    assert not dead, f"no gradient reaches {dead}"


def test_bias_free_head_is_odd():
    net = OCMGNet(CPU)
    F = torch.randn(5, CPU.pff_width)
    assert net.wnp.linear.bias is None
    assert torch.equal(net.wnp.normal(-F), -net.wnp.normal(F))


def test_hierarchy_sizes_and_globals():
    from ocmg_o3d.net.hierarchy import HierarchicalFusion

    h = HierarchicalFusion(32, 16, PAPER.hier_ratios, (8, 8, 4, 4))
    assert h.sizes(700) == [467, 311, 207, 207]
    assert [layer.odd for layer in h.layers] == [True, False, True, False]
    p, f = torch.randn(2, 3, 700), torch.randn(2, 32, 700)
    p_last, f_last, globals_ = h(p, f)
    assert torch.equal(p_last, p[:, :, :207]), "kept points must be the first (nearest) ones"
    assert f_last.shape == (2, 32, 207) and [g.shape for g in globals_] == [(2, 16)] * 4
    h2 = HierarchicalFusion(32, 16, (0.5, 0.5, 1.0), (4, 4, 4), output_global=True)
    assert len(h2(p, f)[2]) == 4


def test_sign_heads_see_negated_features():
    from ocmg_o3d.net.heads import SignRefinement

    torch.manual_seed(0)
    sr = SignRefinement(8, 4, 4, (16, 8)).eval()
    sr.neg.load_state_dict(sr.pos.state_dict())  # same weights: phi-(F-) must equal phi+(-F+)
    F, FP, FD = torch.randn(5, 8), torch.randn(5, 4), torch.randn(5, 4)
    s = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0])
    lp, ln = sr(F, s, FP, FD)
    lp_flipped, _ = sr(F, -s, FP, FD)
    assert torch.allclose(ln, lp_flipped), "F- is not -F+"


def test_global_sample_is_distance_weighted():
    s, c = _cloud(n=8000)
    b = build_batch(c, np.arange(0, 8000, 80), 32, 256, rng=np.random.default_rng(0))
    d_sample = np.linalg.norm(b["sample"][:, 1:], axis=2).mean()
    rng = np.random.default_rng(1)
    uni = (c.points[rng.integers(8000, size=(100, 255))] - c.points[np.arange(0, 8000, 80)][:, None]) / c.diag
    d_uniform = np.linalg.norm(uni, axis=2).mean()
    assert d_sample < 0.9 * d_uniform, f"sample mean distance {d_sample:.3f} vs uniform {d_uniform:.3f}"
    assert len(np.unique(b["sample"][0].round(9), axis=0)) == 256, "draw is not without replacement"


def test_qstn_rotation_is_proper():
    q = torch.randn(7, 4)
    R = quaternion_to_matrix(q)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(7, 3, 3), atol=1e-5)
    assert torch.allclose(torch.det(R), torch.ones(7), atol=1e-5)
    assert torch.allclose(quaternion_to_matrix(torch.tensor([[2.0, 0, 0, 0]])), torch.eye(3))
    assert QSTN((8, 16, 32), (16, 8))(torch.randn(2, 3, 50)).shape == (2, 3, 3)


def test_local_feature_extraction_and_fusion_shapes():
    lfe = LocalFeatureExtraction(3, width=24, growth=12, n_blocks=4, k=16)
    y = lfe(torch.randn(2, 3, 100), torch.randn(2, 3, 100))
    assert lfe.out_channels == 60 and y.shape == (2, 60, 100)
    aff = AttentionalFeatureFusion(60)
    y1, y2 = torch.randn(2, 60, 100), torch.randn(2, 60, 100)
    z = aff(y1, y2)
    lo, hi = torch.minimum(y1, y2), torch.maximum(y1, y2)
    assert torch.all(z >= lo - 1e-6) and torch.all(z <= hi + 1e-6), "fusion is not a convex mix"


def test_losses_on_hand_computed_cases():
    z = torch.tensor([[0.0, 0, 1]])
    n45 = torch.tensor([[0.0, math.sqrt(0.5), math.sqrt(0.5)]])
    assert losses.sine_loss(n45, z).item() == pytest.approx(math.sqrt(0.5), abs=1e-6)
    assert losses.sine_loss(-z, z).item() == pytest.approx(0.0, abs=1e-7)  # sign-agnostic
    R = quaternion_to_matrix(torch.tensor([[math.cos(math.pi / 8), math.sin(math.pi / 8), 0, 0]]))  # 45 deg about x
    assert losses.qstn_z_loss(torch.eye(3)[None], z).item() == pytest.approx(0.0, abs=1e-7)
    assert losses.qstn_z_loss(R, z).item() == pytest.approx(math.sqrt(0.5), abs=1e-6)
    pts = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0.1], [0.0, 1, 0.3]]])
    # d2 = 0, 0.01, 0.09 -> delta = max(0.0025, 0.3 * 0.1 / 3 = 0.01) = 0.01
    w = losses.weight_targets(pts, z)
    assert torch.allclose(w, torch.tensor([[1.0, math.exp(-0.01 / 1e-4), math.exp(-0.09 / 1e-4)]]))
    assert losses.weight_loss(torch.tensor([[1.0, 0.0, 0.0]]), pts, z).item() == pytest.approx(0.0, abs=1e-12)
    lab = losses.sign_labels(torch.tensor([[0.0, 0, 1], [0, 0, 1]]), torch.tensor([1.0, -1.0]), z.expand(2, 3))
    assert lab.tolist() == [1.0, 0.0]
    lp, ln = torch.tensor([0.0]), torch.tensor([0.0])
    assert losses.sign_loss(lp, ln, torch.tensor([1.0])).item() == pytest.approx(2 * math.log(2), abs=1e-6)
    assert losses.contrastive_loss(lp, ln).item() == pytest.approx(1.0)
    assert losses.contrastive_loss(torch.tensor([50.0]), torch.tensor([-50.0])).item() == pytest.approx(math.exp(-1))
    assert losses.WEIGHTS == (0.1, 0.5, 1.0, 0.1, 0.1)


def _cloud(n=4000, variant="med", name="torus_analytic"):
    s = next(protocol.make_variants(name, (variant,), n_points=n))
    init = estimate_initial_normals(s.points)
    return s, prepare_cloud(s.points, init, clean_points=s.clean_points, clean_normals=s.clean_normals)


def test_patches_frame_and_targets():
    s, c = _cloud()
    b = build_batch(c, np.arange(100), 64, 96, rng=np.random.default_rng(0), with_target=True)
    assert b["patch"].shape == (100, 64, 3) and b["sample"].shape == (100, 96, 3)
    assert np.all(b["init"][:, 2] >= 0), "initial normal not turned to z >= 0"
    assert np.allclose(b["patch"][:, 0], 0) and np.allclose(b["sample"][:, 0], 0), "query is not first"
    assert np.abs(b["patch"]).max() <= 1 + 1e-5
    fr = b["frame"]
    assert np.allclose(np.einsum("bji,bjk->bik", fr, fr), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(fr), 1)
    # the frame's z is the PCA normal: the target (true normal) is close to +-z on a smooth torus
    assert np.median(np.abs(b["target"][:, 2])) > 0.99
    # the target maps back to the cloud's CND target exactly
    back = np.einsum("bij,bj->bi", fr, b["target"].astype(np.float64))
    assert np.allclose(back, c.target[:100], atol=1e-6)


def test_pca_frames_are_rotation_equivariant():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(5, 40, 3)) * [3, 2, 0.1]
    init = np.tile([0, 0, 1.0], (5, 1))
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    f1, f2 = pca_frames(p, init), pca_frames(p @ Q.T, init @ Q.T)
    assert np.allclose(np.einsum("ij,bjk->bik", Q, f1), f2, atol=1e-9)


def test_reflection_augmentation_rate():
    _, c = _cloud()
    b = build_batch(c, np.arange(4000), 16, 16, rng=np.random.default_rng(0), augment=True, with_target=True)
    assert 0.02 < b["reflected"].mean() < 0.04
    assert np.all(b["init"][:, 2] >= 0)  # the initial normal is not reflected
    assert (b["target"][b["reflected"], 2] < 0).mean() > 0.9


def test_small_clouds_work():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(30, 3)) * [1, 1, 0.01]
    c = prepare_cloud(p, np.tile([0, 0, 1.0], (30, 1)))
    b = build_batch(c, np.arange(30), 64, 100, rng=rng)
    assert b["patch"].shape == (30, 64, 3) and b["sample"].shape == (30, 100, 3)
    net = OCMGNet(TINY).eval()
    n, conf = refine_normals_array(p, init=np.tile([0, 0, 1.0], (30, 1)), model=net)
    assert n.shape == (30, 3) and np.isfinite(n).all() and ((conf >= 0) & (conf <= 1)).all()


def test_output_rotates_with_input():
    torch.manual_seed(0)
    net = OCMGNet(TINY).eval()
    s, _ = _cloud(n=1500)
    init = estimate_initial_normals(s.points)
    Q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    a, _ = refine_normals_array(s.points, init=init, model=net, seed=1)
    b, _ = refine_normals_array(s.points @ Q.T + 5.0, init=init @ Q.T, model=net, seed=1)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a @ Q.T, b), -1, 1)))
    assert np.percentile(err, 99.5) < 1e-3, f"rotated output differs by up to {err.max():.2e} deg"


def test_refine_without_shipped_weights_names_the_path(tmp_path, monkeypatch):
    from ocmg_o3d import refine

    missing = tmp_path / "weights" / "none.safetensors"
    monkeypatch.setattr(refine, "shipped_weights_path", lambda name="default": missing)
    p = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(NoModelError, match="no shipped weights at .*none.safetensors"):
        refine_normals(p)


def test_overfits_a_handful_of_patches():
    torch.manual_seed(0)
    _, c = _cloud()
    b = build_batch(c, np.arange(0, 4000, 250), CPU.n_patch, CPU.n_sample, rng=np.random.default_rng(0),
                    with_target=True)
    x = {k: torch.from_numpy(b[k]) for k in ("patch", "sample", "init", "target")}
    net = OCMGNet(CPU)
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    hist = []
    for _ in range(60):  # measured loss: 0.48 at step 10, 0.08 at 60, 0.05 at 120
        out = net(x["patch"], x["sample"], x["init"])
        loss, terms = losses.total_loss(out, x["target"], x["patch"][:, : net.n_kept()])
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(loss.item())
    assert hist[-1] < hist[0] / 3, f"loss fell only from {hist[0]:.3f} to {hist[-1]:.3f}"


def test_weights_round_trip_and_strict_loading(tmp_path):
    torch.manual_seed(0)
    net = OCMGNet(TINY).eval()
    path = tmp_path / "m.safetensors"
    digest = save_weights(net, path)
    assert (tmp_path / "m.sha256").read_text().startswith(digest)
    back = load_weights(path)
    assert back.config == TINY
    x = _inputs(TINY)
    with torch.inference_mode():
        assert torch.equal(net(*x)["normal"], back(*x)["normal"])
    with pytest.raises(ValueError, match="differs from the requested"):
        load_weights(path, config=CPU)
    raw = bytearray(path.read_bytes())
    raw[-5] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="sha256"):
        load_weights(path)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="not a readable safetensors"):
        load_weights(junk, check_hash=False)
    with pytest.raises(FileNotFoundError):
        load_weights(tmp_path / "missing.safetensors")
    with pytest.raises(ValueError, match="config mismatch"):
        config_from_dict({"name": "x"})


def test_resume_after_kill_matches_uninterrupted(tmp_path):
    from ocmg_o3d.net import training

    clouds = [_cloud(n=1500, variant=v)[1] for v in ("clean", "med")]
    st = training.TrainSettings(config="cpu", steps=6, batch_size=8, clouds_per_batch=2, checkpoint_minutes=0.0,
                                val_every=0)
    full = training.train(clouds, tmp_path / "full", st, progress=False)
    part = training.train(clouds, tmp_path / "part", st, progress=False, max_steps=3)
    assert not part["finished"] and part["step"] == 3
    rest = training.train(clouds, tmp_path / "part", st, progress=False, resume=True)
    assert rest["finished"] and rest["step"] == 6
    a = load_weights(full["weights"]).state_dict()
    b = load_weights(rest["weights"]).state_dict()
    worst = max(float((a[k].double() - b[k].double()).abs().max()) for k in a)
    assert worst <= 1e-6, f"resumed run differs from the uninterrupted one by {worst:.2e}"
    ck = load_checkpoint(tmp_path / "part" / "checkpoint.pt", config=CPU)
    assert ck["step"] == 6
    with pytest.raises(ValueError, match="not the requested"):
        load_checkpoint(tmp_path / "part" / "checkpoint.pt", config=PAPER)


def test_resume_after_kill_9(tmp_path):
    """Kill a training process hard after a checkpoint, resume it, compare with an uninterrupted run.

    All runs use one torch thread: a different thread count changes the float summation order, and 12 steps
    of Adam amplify that to ~0.3 in BatchNorm running means (measured, 1 vs 2 threads), which is not a resume
    bug. CI once failed with 0.16 when the runs were left at torch's default thread count.
    """
    import subprocess
    import sys
    import time

    args = [sys.executable, "-m", "ocmg_o3d", "train", "--data", "analytic", "--val-names", "torus_analytic",
            "--variants", "clean,med", "--points", "1500", "--steps", "12", "--batch-size", "8",
            "--val-every", "0", "--val-queries", "50", "--checkpoint-minutes", "0", "--cache", str(tmp_path / "cache"),
            "--threads", "1"]
    full = subprocess.run(args + ["--out", str(tmp_path / "full")], capture_output=True, text=True, timeout=600)
    assert full.returncode == 0, full.stderr[-2000:]
    proc = subprocess.Popen(args + ["--out", str(tmp_path / "killed")], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ck = tmp_path / "killed" / "checkpoint.pt"
    t0 = time.time()
    while time.time() - t0 < 300:
        if ck.is_file() and load_checkpoint(ck)["step"] >= 3:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    killed_at = load_checkpoint(ck)["step"]
    assert 3 <= killed_at < 12, f"kill landed at step {killed_at}"
    res = subprocess.run(args + ["--out", str(tmp_path / "killed"), "--resume"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    a = load_weights(tmp_path / "full" / "model.safetensors").state_dict()
    b = load_weights(tmp_path / "killed" / "model.safetensors").state_dict()
    worst, key = max((float((a[k].double() - b[k].double()).abs().max()), k) for k in a)
    assert worst <= 1e-6, f"resumed after kill at step {killed_at}: {key} differs by {worst:.2e}"


def test_training_from_pcpnet_folder_and_cli(tmp_path):
    import subprocess
    import sys

    from ocmg_o3d.eval import pcpnet
    from ocmg_o3d.net import training

    s = next(protocol.make_variants("sphere_analytic", ("clean",), n_points=1200))
    pcpnet.write_cloud(tmp_path / "pc", "ball100k", s.points, s.normals)
    pcpnet.write_cloud(tmp_path / "pc", "ball100k_noise_white_1.00e-02", s.points + 0.005, s.normals)
    pcpnet.write_list(tmp_path / "pc" / "train.txt", ["ball100k", "ball100k_noise_white_1.00e-02"])
    clouds = training.load_training_clouds(f"pcpnet:{tmp_path / 'pc'}:train.txt", variants=(), n_points=0, seed=0,
                                           cache_dir=tmp_path / "cache", progress=False)
    assert [c.name for c in clouds] == ["ball100k/clean", "ball100k/low"]
    assert len(list((tmp_path / "cache").glob("*.npy"))) == 2  # initial normals cached
    # the low-noise cloud's target is the clean counterpart's normal of its nearest clean point
    assert (np.einsum("ij,ij->i", clouds[1].target, s.normals) > 0.99).mean() > 0.99
    r = subprocess.run([sys.executable, "-m", "ocmg_o3d", "train", "--data", "analytic", "--val-names",
                        "torus_analytic", "--variants", "clean,med", "--points", "1500", "--steps", "3",
                        "--batch-size", "8", "--val-every", "2", "--val-queries", "50", "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "run" / "model.safetensors").is_file() and (tmp_path / "run" / "model.sha256").is_file()
    log = (tmp_path / "run" / "log.jsonl").read_text()
    assert "val_rmse_net_u" in log
    assert load_weights(tmp_path / "run" / "model.safetensors").config == CPU_P2P_RES  # the CLI default


def test_inference_copy_matches_the_network():
    """BatchNorm folding + 1x1 convs as matmuls change the outputs only by float rounding; the model is untouched."""
    from ocmg_o3d.net._nn import PointwiseMatmul
    from ocmg_o3d.refine import _inference_net

    torch.manual_seed(0)
    net = OCMGNet(CPU)
    with torch.no_grad():  # non-trivial running statistics, as after training
        for m in net.modules():
            if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    net.train()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    fast = _inference_net(net)
    assert net.training, "the caller's model was switched to eval mode"
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items()), "the caller's model was modified"
    assert not any(isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)) for m in fast.modules())
    assert any(isinstance(m, PointwiseMatmul) for m in fast.modules())
    factored = [type(m).__name__ for m in fast.modules() if getattr(m, "_factored", None) is not None]
    assert "EdgeBlock" in factored and "HierarchyLayer" in factored, f"edge layers not factored: {factored}"
    rng = np.random.default_rng(0)
    patch = torch.from_numpy(rng.normal(size=(4, CPU.n_patch, 3)).astype(np.float32)) * 0.1
    sample = torch.from_numpy(rng.normal(size=(4, CPU.n_sample, 3)).astype(np.float32)) * 0.3
    init = torch.nn.functional.normalize(torch.from_numpy(rng.normal(size=(4, 3)).astype(np.float32)), dim=1)
    net.eval()
    with torch.no_grad():
        a, b = net(patch, sample, init), fast(patch, sample, init)
    for key in ("normal", "logit_pos", "logit_neg"):
        worst = float((a[key] - b[key]).abs().max())
        assert worst <= 1e-4, f"{key}: inference copy differs by {worst:.2e} (tolerance 1e-4)"


def test_factored_edge_layers_match_and_refuse_training_mode():
    """Per-point factoring of the edge MLPs' first layer (with BatchNorm not folded) keeps the outputs."""
    from ocmg_o3d.net._nn import factor_edge_layers, knn
    from ocmg_o3d.net.hierarchy import HierarchyLayer
    from ocmg_o3d.net.local_features import EdgeBlock

    torch.manual_seed(1)
    edge, odd, even = EdgeBlock(5, 12), HierarchyLayer(16, 8, 6, odd=True), HierarchyLayer(16, 8, 6, odd=False)
    for m in (edge, odd, even):
        with pytest.raises(ValueError, match="eval mode"):
            factor_edge_layers(m.train())
        m.eval()
    f5, f16, g16, p, G = torch.randn(3, 5, 40), torch.randn(3, 16, 40), torch.randn(3, 16, 40), torch.randn(3, 3, 40), \
        torch.randn(3, 8)
    idx = knn(p, p, 7)

    def outputs():
        return [edge(f5, idx), *odd(p, f16, None, None, 20), *even(p, f16, g16, G, 20)]

    with torch.no_grad():
        ref = outputs()
        for m in (edge, odd, even):
            factor_edge_layers(m)
        new = outputs()
    assert edge._factored is not None and even._factored is not None
    assert odd._factored is None  # odd layers stay per edge (factoring them was slower)
    for i, (a, b) in enumerate(zip(ref, new)):
        worst = float((a - b).abs().max())
        assert worst <= 1e-5, f"output {i} differs by {worst:.2e} after factoring (tolerance 1e-5)"


def test_fine_tune_starts_from_the_given_weights(tmp_path):
    """``init_from``: a fresh run starts from those weights (lr 0 keeps every parameter), a wrong config is named."""
    from ocmg_o3d.net import training

    clouds = [_cloud(n=1500, variant="clean")[1]]
    base = training.train(clouds, tmp_path / "base", training.TrainSettings(
        config="cpu", steps=2, batch_size=8, clouds_per_batch=1, val_every=0, seed=1), progress=False)
    st = training.TrainSettings(config="cpu", steps=2, batch_size=8, clouds_per_batch=1, val_every=0, lr=0.0,
                                seed=2, init_from=base["weights"])
    tuned = training.train(clouds, tmp_path / "tuned", st, progress=False)
    a, b = load_weights(base["weights"]), load_weights(tuned["weights"])
    pb = dict(b.named_parameters())
    worst = max(float((p.detach() - pb[k].detach()).abs().max()) for k, p in a.named_parameters())
    assert worst == 0.0, f"fine-tuned parameters moved by {worst:.2e} at lr 0"
    scratch = training.train(clouds, tmp_path / "scratch", training.TrainSettings(
        config="cpu", steps=2, batch_size=8, clouds_per_batch=1, val_every=0, lr=0.0, seed=2), progress=False)
    ps = dict(load_weights(scratch["weights"]).named_parameters())
    assert max(float((p.detach() - ps[k].detach()).abs().max()) for k, p in a.named_parameters()) > 0, "init_from had no effect"
    meta = json.loads((tmp_path / "tuned" / "model.json").read_text())
    assert meta["init_from_sha256"] == (tmp_path / "base" / "model.sha256").read_text().split()[0]
    with pytest.raises(ValueError, match="config"):
        training.train(clouds, tmp_path / "bad", training.TrainSettings(
            config="paper", steps=1, batch_size=8, clouds_per_batch=1, val_every=0, init_from=base["weights"]),
            progress=False)


@pytest.mark.parametrize("cfg", [TINY, CPU_P2P_RES.__class__(**{**CPU_P2P_RES.__dict__, **{
    k: TINY.__dict__[k] for k in ("name", "qstn_widths", "qstn_fc")}})], ids=["tiny", "tiny-p2p-res"])
def test_validation_in_chunks_equals_one_pass(monkeypatch, cfg):
    """The validation runs the network on chunks of queries (memory, time); the numbers are those of one pass
    (with and without the per-point initial normals of the patch-to-patch configs)."""
    from ocmg_o3d.net import training

    torch.manual_seed(0)
    net = OCMGNet(cfg)
    _, c = _cloud(n=1500)
    settings = training.TrainSettings(val_queries=120)
    chunked = training._validate(net, [c], settings, "cpu")
    assert training._VAL_CHUNK < settings.val_queries
    monkeypatch.setattr(training, "_VAL_CHUNK", 10 ** 6)
    whole = training._validate(net, [c], settings, "cpu")
    assert chunked.keys() == whole.keys()
    for k in whole:
        assert abs(chunked[k] - whole[k]) < 1e-6, f"{k}: {chunked[k]:.8f} in chunks vs {whole[k]:.8f} in one pass"
    assert net.training, "validation left the network in eval mode"


def test_validation_by_cloud_gives_each_clouds_errors_of_the_same_queries():
    """``by_cloud`` maps each cloud's name to its query errors; pooled, they give the totals, and the totals are
    those of a run without it (scripts/validate_models.py's per-variant rows rest on this)."""
    from dataclasses import replace

    from ocmg_o3d.eval.metrics import rmse
    from ocmg_o3d.net import training

    torch.manual_seed(0)
    net = OCMGNet(TINY)
    _, a = _cloud(n=1500, variant="clean")
    _, b = _cloud(n=1500, variant="med")
    clouds = [replace(a, name="torus/clean"), replace(b, name="torus/med")]
    settings = training.TrainSettings(val_queries=60)
    plain = training._validate(net, clouds, settings, "cpu")
    rich = training._validate(net, clouds, settings, "cpu", by_cloud=True)
    assert list(rich["by_cloud"]) == ["torus/clean", "torus/med"]
    for k in ("net_u", "net_o", "init_u", "init_o"):
        assert all(len(v[k]) == 60 for v in rich["by_cloud"].values()), f"{k}: not 60 errors per cloud"
        pooled = rmse(np.concatenate([v[k] for v in rich["by_cloud"].values()]))
        assert abs(pooled - plain[f"val_rmse_{k}"]) < 1e-9, f"{k}: pooled {pooled:.8f} vs {plain[f'val_rmse_{k}']:.8f}"
        assert rich[f"val_rmse_{k}"] == plain[f"val_rmse_{k}"]
    med, clean = (rmse(rich["by_cloud"][n]["init_u"]) for n in ("torus/med", "torus/clean"))
    assert med > clean, f"med cloud's initial normals ({med:.2f} deg) not worse than the clean one's ({clean:.2f})"


def test_knn_at_inference_matches_topk_and_nests():
    # the CPU inference path (numpy partition) against torch's topk, on points without tied distances; the first
    # k2 columns must be the k2 nearest for every k2 (the network slices one search per scale)
    from ocmg_o3d.net._nn import knn

    g = torch.Generator().manual_seed(3)
    p, q = torch.randn(4, 3, 128, generator=g, dtype=torch.float64), torch.randn(4, 3, 40, generator=g,
                                                                                  dtype=torch.float64)
    for queries, points, k in ((p, p, 16), (q, p, 12), (q, q, 40), (q, q, 60)):
        d = torch.cdist(queries.transpose(1, 2), points.transpose(1, 2))
        want = d.topk(min(k, points.shape[-1]), dim=-1, largest=False, sorted=True).indices.transpose(1, 2)
        with torch.inference_mode():
            got = knn(queries, points, k)
        assert got.dtype == torch.int64 and got.shape == want.shape, f"{got.dtype} {tuple(got.shape)}"
        assert torch.equal(got, want), f"k={k}: {(got != want).sum().item()} of {want.numel()} indices differ"
    grad = p.clone().requires_grad_(True)  # training keeps torch's topk: same indices
    assert torch.equal(knn(grad, grad, 16), knn(p, p, 16))
    half = p[:, :, :32].to(torch.bfloat16)  # a dtype numpy lacks: torch's topk, no error
    with torch.inference_mode():
        assert knn(half, half, 8).shape == (4, 8, 32)
