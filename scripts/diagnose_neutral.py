"""BENCHMARKS.md section 4d: why the shipped model is neutral at med/high noise (train split only).

    python scripts/diagnose_neutral.py --names bunny,casting,armadillo --variants med,high

Two measurements per cloud (100K points, seed 0):

- *patch footprint*: initialiser and refinement on the cloud and on random
  subsets of a half and a quarter of it (a 128-point patch then covers 2x and
  4x the surface at the same noise), unoriented RMSE on 5,000 fixed points
  kept in every subset;
- *size of the correction*: on 256 random queries, the norm of the normal
  head's learned part ``|W F|`` against its residual gain ``g`` (the head
  predicts ``normalize(W F + g n_init)``), and how far the query normal moves
  from the initial normal.
"""
from __future__ import annotations

import argparse
import warnings

import numpy as np


def _rmse_u(n: np.ndarray, g: np.ndarray) -> float:
    c = np.abs(np.einsum("ij,ij->i", n, g)).clip(0, 1)
    return float(np.sqrt(np.mean(np.degrees(np.arccos(c)) ** 2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", default="bunny,casting,armadillo", help="train shapes")
    ap.add_argument("--variants", default="med,high")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    import torch

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import estimate_initial_normals
    from ocmg_o3d.net.patches import build_batch, prepared_cloud
    from ocmg_o3d.refine import _resolve_model, refine_normals_array

    warnings.simplefilter("ignore")  # open shapes warn that their global sign is a guess; unoriented here
    net = _resolve_model(None).eval()
    gain = float(net.residual_gain)
    captured = {}
    net.wnp.linear.register_forward_hook(lambda m, i, o: captured.__setitem__("wf", o))
    print(f"shipped model, residual gain g = {gain:.2f}\n")
    print("| cloud | points | init RMSE | ocmg RMSE | ocmg / init | median |W F| | median / 90th pct move from init (deg) |")
    print("|---|---|---|---|---|---|---|")
    for shape in protocol.list_shapes("train", names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            rng = np.random.default_rng(a.seed)
            ev = rng.choice(len(s.points), 5000, replace=False)
            rest = np.setdiff1d(np.arange(len(s.points)), ev)
            for frac in (1.0, 0.5, 0.25):
                if frac < 1:
                    extra = rng.choice(rest, int(frac * len(s.points)) - len(ev), replace=False)
                    idx = np.sort(np.concatenate([ev, extra]))
                else:
                    idx = np.arange(len(s.points))
                p = s.points[idx]
                init = estimate_initial_normals(p, seed=a.seed)
                ref = refine_normals_array(p, init=init, seed=a.seed, return_confidence=False)
                pos = np.searchsorted(idx, ev)
                ri, ro = _rmse_u(init[pos], s.normals[ev]), _rmse_u(ref[pos], s.normals[ev])
                cells = ["-", "-"]
                if frac == 1.0:
                    q = np.random.default_rng([a.seed, 1]).choice(len(p), 256, replace=False)
                    b = build_batch(prepared_cloud(p, init), q, net.config.n_patch, net.config.n_sample,
                                    rng=np.random.default_rng(a.seed), n_point_init=net.n_point_init())
                    with torch.no_grad():
                        out = net(*(torch.from_numpy(b[k]) for k in ("patch", "sample", "init", "point_init")))
                    move = np.degrees(np.arccos(np.abs(np.einsum("ij,ij->i", out["normal"].double().numpy(),
                                                                 b["init"].astype(np.float64))).clip(0, 1)))
                    cells = [f"{float(captured['wf'].norm(dim=1).median()):.2f}",
                             f"{np.median(move):.2f} / {np.percentile(move, 90):.2f}"]
                print(f"| {s.shape} {s.variant} | {len(idx)} | {ri:.2f} | {ro:.2f} | {ro / ri:.3f} | "
                      f"{cells[0]} | {cells[1]} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
