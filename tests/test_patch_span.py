"""Patches whose footprint follows the noise: ``OCMGConfig.patch_span`` (issue 16, deliverable 1)."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from ocmg_o3d.net import training
from ocmg_o3d.net.checkpoint import save_weights
from ocmg_o3d.net.network import ADDED_KEYS, CPU_P2P_RES, CPU_P2P_RES_SPAN, OCMGNet, config_from_dict
from ocmg_o3d.net.patches import build_batch, patch_dilation, prepared_cloud, with_dilation
from ocmg_o3d.refine import refine_normals_array, select_queries

TINY_SPAN = replace(CPU_P2P_RES_SPAN, name="tiny-span", n_patch=48, n_sample=64, qstn_widths=(16, 32, 64),
                    qstn_fc=(32, 16))


def _sphere(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _noisy_sphere(n, sigma, seed=0):
    g = _sphere(n, seed)
    return g + np.random.default_rng(seed + 1).normal(scale=sigma, size=g.shape), g


def _rmse_u(n, g):
    return float(np.sqrt(np.mean(np.degrees(np.arccos(np.abs((n * g).sum(1)).clip(0, 1))) ** 2)))


def test_config_round_trip_and_older_files_mean_no_span():
    assert config_from_dict(CPU_P2P_RES_SPAN.to_dict()) == CPU_P2P_RES_SPAN
    old = CPU_P2P_RES.to_dict()
    del old["patch_span"]  # a file written before the key
    assert ADDED_KEYS["patch_span"] == 0.0 and config_from_dict(old) == CPU_P2P_RES


def test_dilation_follows_the_noise_statistic():
    clean = _sphere(20_000)
    noisy, _ = _noisy_sphere(20_000, 0.03)
    assert patch_dilation(clean, 128, 1.5) == 1, "a clean cloud needs no dilation"
    d = patch_dilation(noisy, 128, 1.5)
    assert d >= 2, f"noisy sphere (sigma 3 % of the radius, ~2x the spacing): dilation {d}, expected >= 2"
    assert patch_dilation(noisy, 128, 0.0) == 1, "span 0 is the plain patch"
    assert patch_dilation(noisy[:200], 128, 1.5) == 1, "a cloud under 2 patches is never dilated"
    assert patch_dilation(noisy, 128, 1.5, seed=0) == patch_dilation(noisy, 128, 1.5, seed=0)
    assert patch_dilation(noisy, 128, 3.0) >= d, "a larger span never dilates less"
    with pytest.raises(ValueError, match="dilation must be >= 1; got 0"):
        with_dilation(prepared_cloud(noisy, _sphere(20_000)), 0)


def test_dilated_patch_is_every_dth_nearest_point():
    pts, g = _noisy_sphere(5000, 0.02)
    plain = prepared_cloud(pts, g)
    cloud = with_dilation(plain, 3)
    q = np.arange(0, 5000, 500)
    b = build_batch(cloud, q, 48, 0, rng=np.random.default_rng(0), n_point_init=16)
    dist, nb = cKDTree(cloud.points).query(cloud.points[q], k=144)
    assert np.array_equal(b["index"], nb[:, ::3]), "patch points are not every 3rd of the 144 nearest"
    assert np.allclose(b["radius"], dist[:, 141]), "patch radius is not the distance of its farthest point"
    assert b["patch"].shape == (10, 48, 3) and b["point_init"].shape == (10, 16, 3)
    # shared arrays and tree, not copies; the plain cloud is unchanged
    assert cloud.points is plain.points and cloud.tree is plain.tree and plain.dilation == 1


def test_dilated_cover_reaches_every_point():
    pts, _ = _noisy_sphere(20_000, 0.03, seed=4)
    k, d = 32, 3
    q = select_queries(pts, k, seed=1, dilation=d, drop_redundant=True)
    nb = cKDTree(pts).query(pts[q], k=k * d)[1][:, ::d]
    count = np.bincount(nb.ravel(), minlength=len(pts))
    assert (count > 0).all(), f"{(count == 0).sum()} points in no query's dilated set"
    assert np.array_equal(q, select_queries(pts, k, seed=1, dilation=d, drop_redundant=True))


def test_refine_with_a_span_model_is_complete_and_keeps_the_input_untrained():
    torch.manual_seed(0)
    net = OCMGNet(TINY_SPAN).eval()
    pts, g = _noisy_sphere(6000, 0.03, seed=2)
    assert patch_dilation(pts, TINY_SPAN.n_patch, TINY_SPAN.patch_span) >= 2
    init = refine_normals_array(pts, model=OCMGNet(replace(TINY_SPAN, patch_span=0.0)).eval(),
                                return_confidence=False)
    out = refine_normals_array(pts, model=net, return_confidence=False)
    assert out.shape == pts.shape and np.allclose(np.linalg.norm(out, axis=1), 1.0)
    again = refine_normals_array(pts, model=net, return_confidence=False)
    assert np.array_equal(out, again), "same seed, different normals"
    # an untrained residual network stays at its input, dilated or not
    gap = abs(_rmse_u(out, g) - _rmse_u(init, g))
    assert gap < 1.0, f"untrained span model is {gap:.2f} deg from the plain one (expected < 1)"


def test_fine_tune_may_change_only_name_span_and_neighbour_counts(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "plain.safetensors"
    save_weights(OCMGNet(CPU_P2P_RES), path)
    plain = OCMGNet(CPU_P2P_RES)
    plain.load_state_dict(training._fine_tune_start(path, CPU_P2P_RES_SPAN), strict=True)  # the run's tensors
    # the shipped file's hierarchy neighbour counts differ from the config it was trained as: tensors the same
    start = training._fine_tune_start(path, replace(CPU_P2P_RES, hier_k=(10, 10, 8)))
    assert all(torch.equal(v, plain.state_dict()[k]) for k, v in start.items())
    with pytest.raises(ValueError, match="in more than its name, patch_span, hier_k and scale selectors"):
        training._fine_tune_start(path, replace(CPU_P2P_RES_SPAN, n_sample=64))


def test_fine_tune_from_a_model_with_selectors_takes_its_network_only(tmp_path):
    """The shipped model carries two scale selectors; a fine-tune of its network starts from the network's
    tensors, equal to the file's, and leaves the selectors' out."""
    torch.manual_seed(0)
    full = OCMGNet(replace(CPU_P2P_RES, scale_hidden=16, scale_members=2, scan_scale_members=1))
    path = tmp_path / "with_selectors.safetensors"
    save_weights(full, path)
    state = training._fine_tune_start(path, CPU_P2P_RES)
    assert not [k for k in state if "scale_selector" in k], "selector tensors were passed to the network"
    net = OCMGNet(CPU_P2P_RES)
    net.load_state_dict(state, strict=True)
    ref = full.state_dict()
    worst = max(float((v - ref[k]).abs().max()) for k, v in net.state_dict().items())
    assert worst == 0.0, f"the network's tensors differ from the file's by {worst:.2e}"


def test_selectors_are_attached_unchanged_to_a_fine_tuned_network(tmp_path):
    """``attach_selectors``: the run's network tensors and the source's selector tensors, bit for bit, in a
    file that loads strictly; a source without selectors or with another network is named."""
    from ocmg_o3d.net.checkpoint import load_weights
    from ocmg_o3d.net.ship import attach_selectors

    torch.manual_seed(0)
    src = tmp_path / "src.safetensors"
    full = OCMGNet(replace(CPU_P2P_RES, scale_hidden=16, scale_members=2, scan_scale_members=1))
    save_weights(full, src, extra={"scale_selector": {"command": "x"}, "settings": {"seed": 0}})
    run = tmp_path / "run.safetensors"
    tuned = OCMGNet(CPU_P2P_RES)
    save_weights(tuned, run, extra={"settings": {"seed": 1}})
    out = tmp_path / "out.safetensors"
    attach_selectors(run, src, out)
    got = load_weights(out)
    assert got.config == full.config
    ref_net, ref_sel = tuned.state_dict(), full.state_dict()
    for k, v in got.state_dict().items():
        want = ref_sel[k] if "scale_selector" in k else ref_net[k]
        assert torch.equal(v, want), f"tensor {k} was not copied unchanged"
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["settings"] == {"seed": 1} and meta["scale_selector"] == {"command": "x"}
    assert meta["selectors_from"] == "src.safetensors"
    from ocmg_o3d.net.ship import ship_run

    folder = tmp_path / "runfolder"
    save_weights(tuned, folder / "model.safetensors", extra={"settings": {"seed": 1}})
    (folder / "log.jsonl").write_text('{"step": 1, "val_rmse_net_u": 1.0, "val_rmse_net_o": 2.0, '
                                      '"val_rmse_init_u": 3.0, "val_rmse_init_o": 4.0}\n')
    (folder / "COMMAND").write_text("ocmg-o3d train --init-selector default\n")
    shipped = load_weights(ship_run(folder, tmp_path / "dest", selectors_from=str(src)))
    assert shipped.config == full.config and shipped.scan_scale_selector is not None
    assert "--selectors-from" in (tmp_path / "dest" / "README.md").read_text()
    k10 = tmp_path / "k10.safetensors"  # a run with fewer hierarchy neighbours keeps them (same tensors)
    save_weights(OCMGNet(replace(CPU_P2P_RES, name="k10", hier_k=(10, 10, 8))), k10)
    attach_selectors(k10, src, tmp_path / "k10s.safetensors")
    got10 = load_weights(tmp_path / "k10s.safetensors")
    assert got10.config == replace(full.config, name="k10", hier_k=(10, 10, 8)), got10.config
    with pytest.raises(ValueError, match="has no scale selector"):
        attach_selectors(run, run, tmp_path / "x.safetensors")
    other = tmp_path / "other.safetensors"
    save_weights(OCMGNet(replace(CPU_P2P_RES, n_sample=64)), other)
    with pytest.raises(ValueError, match="differ in more than"):
        attach_selectors(other, src, tmp_path / "y.safetensors")


def test_reconfigure_keeps_every_tensor_and_refuses_a_config_that_changes_them(tmp_path):
    """``reconfigure``: the same tensors, bit for bit, under the changed config, the source's hash recorded;
    an unknown field, no change or a change that needs other tensors is named."""
    from ocmg_o3d.net.checkpoint import load_weights, sha256_of
    from ocmg_o3d.net.ship import reconfigure

    torch.manual_seed(0)
    src = tmp_path / "src.safetensors"
    full = OCMGNet(replace(CPU_P2P_RES, scale_hidden=16, scale_members=2, scan_scale_members=1))
    save_weights(full, src, extra={"settings": {"seed": 1}})
    out = tmp_path / "out.safetensors"
    reconfigure(src, out, scan_selector_final=True)
    got = load_weights(out)
    assert got.config == replace(full.config, scan_selector_final=True)
    ref = full.state_dict()
    for k, v in got.state_dict().items():
        assert torch.equal(v, ref[k]), f"tensor {k} changed"
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["settings"] == {"seed": 1}
    assert meta["reconfigured"] == {"from_sha256": sha256_of(src), "changes": {"scan_selector_final": True}}
    with pytest.raises(ValueError, match=r"\['n_points'\] are not config fields"):
        reconfigure(src, out, n_points=3)
    with pytest.raises(ValueError, match="need config fields to change"):
        reconfigure(src, out)
    with pytest.raises(ValueError, match="changes the tensors of src.safetensors"):
        reconfigure(src, out, scale_members=3)
