"""Ablation switches of the training (issue 4): no MST signs, no feature-space augmentation, no CND target."""
import json

import numpy as np
import pytest
import torch

from ocmg_o3d.net import losses, training
from ocmg_o3d.net.checkpoint import load_weights, save_checkpoint, save_weights
from ocmg_o3d.net.network import ADDED_KEYS, CPU, CPU_P2P_RES, CPU_P2P_RES_NOAUG, OCMGNet, config_from_dict


def _inputs(cfg, b=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(b, cfg.n_patch, 3, generator=g), torch.randn(b, cfg.n_sample, 3, generator=g),
            torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=1))


def test_configs_older_than_sign_augment_load_as_two_heads():
    d = CPU_P2P_RES.to_dict()
    del d["sign_augment"]
    assert config_from_dict(d) == CPU_P2P_RES, "a config without sign_augment must mean the paper's two heads"
    assert ADDED_KEYS == {"sign_augment": True, "patch_span": 0.0, "scale_hidden": 0, "scale_steps": 8,
                          "scale_context": 0, "scale_members": 1, "scan_scale_members": 0,
                          "scan_selector_final": False, "scale_small": (), "scan_scale_small": ()}
    d2 = dict(d)
    del d2["n_patch"]  # any other missing key stays an error
    with pytest.raises(ValueError, match="missing keys \\['n_patch'\\]"):
        config_from_dict(d2)
    with pytest.raises(ValueError, match="unknown keys \\['junk'\\]"):
        config_from_dict({**d, "junk": 1})


def test_shipped_weights_still_load_strictly():
    from ocmg_o3d.refine import shipped_weights_path

    net = load_weights(shipped_weights_path())
    assert net.config.sign_augment is True and net.sign.neg is not None


def test_one_sign_head_without_augmentation():
    cfg = CPU.__class__(**{**CPU.__dict__, "name": "tiny-noaug", "n_patch": 48, "n_sample": 64,
                           "qstn_widths": (16, 32, 64), "qstn_fc": (32, 16), "sign_augment": False})
    torch.manual_seed(0)
    net = OCMGNet(cfg)
    assert net.sign.neg is None
    with_aug = OCMGNet(CPU.__class__(**{**cfg.__dict__, "sign_augment": True}))
    n_head = sum(p.numel() for p in with_aug.sign.neg.parameters())
    assert sum(p.numel() for p in with_aug.parameters()) - sum(p.numel() for p in net.parameters()) == n_head
    out = net(*_inputs(cfg))
    assert torch.equal(out["logit_neg"], -out["logit_pos"])
    target = torch.nn.functional.normalize(torch.randn(4, 3, generator=torch.Generator().manual_seed(1)), dim=1)
    loss, terms = losses.total_loss(out, target, _inputs(cfg)[0][:, : net.n_kept()], sign_augment=False)
    assert terms["L5"] == 0.0, f"no contrastive term without the pair of heads; got {terms['L5']}"
    labels = losses.sign_labels(out["normal_u"].detach(), out["sgn_mst"], target)
    want = float(torch.nn.functional.binary_cross_entropy_with_logits(out["logit_pos"].detach(), labels))
    assert abs(terms["L4"] - want) < 1e-6, f"L4 {terms['L4']} is not BCE(phi, label) {want}"
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.sign.pos.parameters()), \
        "the single sign head gets no gradient"
    assert CPU_P2P_RES_NOAUG.sign_augment is False and CPU_P2P_RES_NOAUG.name == "cpu-p2p-res-noaug"


@pytest.fixture(scope="module")
def analytic_clouds(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    common = dict(variants=("med",), n_points=1500, seed=3, names=["sphere_analytic"], cache_dir=cache,
                  progress=False)
    return {k: training.load_training_clouds("analytic", init_signs=s, targets=t, **common)[0]
            for k, s, t in (("base", "mst", "cnd"), ("random", "random", "cnd"), ("annotated", "mst", "annotated"),
                            ("random2", "random", "cnd"))}


def test_random_init_signs_keep_directions_and_are_seeded(analytic_clouds):
    a, r, r2 = analytic_clouds["base"], analytic_clouds["random"], analytic_clouds["random2"]
    dots = np.einsum("ij,ij->i", a.init, r.init)
    assert np.allclose(np.abs(dots), 1.0, atol=1e-12), "random signs changed the directions"
    flipped = float(np.mean(dots < 0))
    assert 0.45 < flipped < 0.55, f"{flipped:.3f} of the signs flipped; expected about half"
    assert np.array_equal(r.init, r2.init), "the same seed gave other random signs"
    assert np.array_equal(a.target, r.target)


def test_annotated_targets_are_each_points_own_normal(analytic_clouds):
    from ocmg_o3d.eval import protocol

    s = next(protocol.make_variants("sphere_analytic", ("med",), n_points=1500, seed=3))
    an, cnd = analytic_clouds["annotated"], analytic_clouds["base"]
    assert np.allclose(an.target, s.normals), "annotated targets are not the samples' normals"
    # the CND target is the normal of the nearest clean point, which for a displaced point is another point's
    from scipy.spatial import cKDTree

    _, j = cKDTree(s.clean_points).query(s.points)
    assert np.allclose(cnd.target, s.clean_normals[j])
    moved = float(np.mean(j != np.arange(len(j))))
    assert moved > 0.05, f"only {moved:.2f} of the med-noise points have another nearest clean point"
    assert not np.allclose(an.target, cnd.target)
    with pytest.raises(ValueError, match="targets must be one of"):
        training.load_training_clouds("analytic", variants=("med",), n_points=100, seed=0, targets="x")
    with pytest.raises(ValueError, match="init_signs must be one of"):
        training.load_training_clouds("analytic", variants=("med",), n_points=100, seed=0, init_signs="x")


def test_checkpoint_older_than_the_switches_resumes(tmp_path, analytic_clouds):
    st = training.TrainSettings(config="cpu", steps=3, batch_size=4, clouds_per_batch=1, checkpoint_minutes=0.0,
                                val_every=0)
    clouds = [analytic_clouds["base"]]
    part = training.train(clouds, tmp_path, st, progress=False, max_steps=2)
    assert part["step"] == 2
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    for k in ("init_signs", "targets", "init_selector"):
        del ck["settings"][k]
    save_checkpoint(tmp_path / "checkpoint.pt", **ck)
    rest = training.train(clouds, tmp_path, st, progress=False, resume=True)
    assert rest["finished"] and rest["step"] == 3
    other = training.TrainSettings(**{**st.__dict__, "targets": "annotated"})
    with pytest.raises(ValueError, match="other settings"):
        training.train(clouds, tmp_path, other, progress=False, resume=True)
    assert json.loads((tmp_path / "model.json").read_text())["settings"]["targets"] == "cnd"


def test_init_selector_feeds_the_network_what_inference_feeds_it(tmp_path):
    """``init_selector``: each training cloud's initial normals go through that model's scale selector,
    exactly as :func:`ocmg_o3d.refine_normals` does before the network (same signs), cached; clouds below the
    selector's ``MIN_POINTS`` keep them, as at inference; a model without a selector is named."""
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.net.scales import MIN_POINTS, select_scales
    from ocmg_o3d.refine import _resolve_model

    common = dict(variants=("med",), seed=3, names=["sphere_analytic"], progress=False)
    plain = training.load_training_clouds("analytic", n_points=MIN_POINTS, cache_dir=tmp_path, **common)[0]
    sel = training.load_training_clouds("analytic", n_points=MIN_POINTS, cache_dir=tmp_path,
                                        init_selector="default", **common)[0]
    s = next(protocol.make_variants("sphere_analytic", ("med",), n_points=MIN_POINTS, seed=3))
    from ocmg_o3d.net.patches import prepared_cloud

    c = prepared_cloud(s.points, plain.init)  # what refine_normals hands the selector
    want = select_scales(c.points, c.init, _resolve_model(None).scale_selector, seed=3, tree=c.tree)
    assert np.array_equal(sel.init, want), "the training cloud's normals are not the selector's output"
    moved = float(np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", sel.init, plain.init), -1, 1))).mean())
    assert moved > 0.1, f"the selector moved the normals by {moved:.3f} deg on average; expected a change"
    assert np.all(np.einsum("ij,ij->i", sel.init, plain.init) > 0), "the selector changed a sign"
    assert len(list(tmp_path.glob("sphere_analytic_med_*.npy"))) == 2  # initial normals and the selector's
    again = training.load_training_clouds("analytic", n_points=MIN_POINTS, cache_dir=tmp_path,
                                          init_selector="default", **common)[0]
    assert np.array_equal(again.init, sel.init), "the cached selector output differs"
    small = [training.load_training_clouds("analytic", n_points=1500, init_selector=m, **common)[0]
             for m in ("", "default")]
    assert np.array_equal(small[0].init, small[1].init), f"a cloud under {MIN_POINTS} points was changed"
    bare = tmp_path / "bare.safetensors"
    save_weights(OCMGNet(CPU), bare)
    with pytest.raises(ValueError, match="has no scale selector"):
        training.load_training_clouds("analytic", n_points=1500, init_selector=str(bare), **common)


def _ablations_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "ablations.py"
    spec = importlib.util.spec_from_file_location("ablations_script", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_full_row_reuses_weights_only_when_trained_alike(tmp_path):
    """``reused_run``: a file recorded as trained with the full row's settings is reused; any other setting,
    a fine-tune (the shipped network since 2026-12-20) or a missing record is refused."""
    from dataclasses import replace

    from ocmg_o3d.refine import shipped_weights_path

    abl = _ablations_script()
    shipped = shipped_weights_path()
    st = training.TrainSettings(config="cpu-p2p-res", steps=3600, batch_size=64, lr=1e-3, seed=0,
                                checkpoint_minutes=1.0, val_every=0)
    with pytest.raises(ValueError, match="other settings"):  # fine-tuned from another file: not the full row
        abl.reused_run(shipped, replace(st, steps=1800, lr=3e-4, seed=1))
    alike = tmp_path / "alike.safetensors"
    alike.write_bytes(shipped.read_bytes())
    record = {"settings": {"batch_size": 64, "checkpoint_minutes": 5.0, "clouds_per_batch": 4, "config": "cpu-p2p-res",
                           "device": "cpu", "lr": 0.001, "seed": 0, "steps": 3600, "val_every": 900,
                           "val_queries": 500, "weight_decay": 0.0001}, "val_rmse_net_u": 16.66}
    alike.with_suffix(".json").write_text(json.dumps(record))  # the 2026-12-12 network's record
    res = abl.reused_run(alike, st)  # val_every / checkpoint_minutes do not change the trajectory
    assert res["finished"] and res["weights"] == str(alike) and res["val_rmse_net_u"] == 16.66
    for change in ({"steps": 500}, {"seed": 1}, {"targets": "annotated"}, {"init_signs": "random"},
                   {"config": "cpu-p2p-res-noaug"}, {"init_from": str(shipped)}):
        with pytest.raises(ValueError, match="other settings"):
            abl.reused_run(alike, replace(st, **change))
    lone = tmp_path / "w.safetensors"
    lone.write_bytes(shipped.read_bytes())
    with pytest.raises(ValueError, match="needs"):
        abl.reused_run(lone, st)  # no .json record beside it
