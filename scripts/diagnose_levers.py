"""BENCHMARKS.md section 4d: levers for med/high noise tried without training (train split only).

    python scripts/diagnose_levers.py --names bunny,casting,armadillo,dragon --variants med,high

Per cloud (100K points, seed 0), unoriented RMSE (degrees) against the protocol's targets of:

- *the residual gain*: the shipped model's fast-mode refinement with its
  learned gain ``g`` multiplied by each of ``--gain-scales`` (the normal heads
  predict ``normalize(W F + g n_init)``; a smaller ``g`` lets the learned part
  ``W F`` move the normal further from the initial one). Scored on every point;
- *a dilated patch*: the query normal of the shipped model when its
  ``n_patch`` points are every ``d``-th of the ``d * n_patch`` nearest (the
  patch covers ``d`` times the surface at the same point count, as the
  initialiser's PCA does at these noise levels), for each ``d`` of
  ``--dilations``. Scored on 2,000 random queries (seed 1);
- *jet fitting* (:mod:`ocmg_o3d.eval.jet`, degree 2) at ``k`` times each of
  ``--jet-factors``, on the same 2,000 queries: does a curved fit over the
  initialiser's neighbourhood beat its plane fit? ``k`` (column ``init k``) is
  the initialiser's rule ``choose_k(noise_statistic(points))`` applied to all
  points; the initialiser applies it to the distinct points, which gives a
  slightly different k where points repeat (casting med: 231 here, 229 there).

The initialiser's RMSE is given on both point sets.

With ``--pca-ks``, a second table bounds what choosing the scale could gain:
on the same queries, Open3D-style PCA (plane of the ``k`` nearest) at each
``k`` of the list, the best single ``k`` per cloud and the best ``k`` per
point, both picked with the truth (oracles; the per-point minimum over
several noisy estimates is biased low, so it overstates the headroom).
``--skip-levers`` prints only that table.
"""
from __future__ import annotations

import argparse
import warnings

import numpy as np


def _rmse_u(n: np.ndarray, g: np.ndarray) -> float:
    c = np.abs(np.einsum("ij,ij->i", n, g)).clip(0, 1)
    return float(np.sqrt(np.mean(np.degrees(np.arccos(c)) ** 2)))


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", default="bunny,casting,armadillo,dragon", help="train shapes")
    ap.add_argument("--variants", default="med,high")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--gain-scales", default="1,0.6,0.3,0.1")
    ap.add_argument("--dilations", default="1,2,3,4")
    ap.add_argument("--jet-factors", default="1,1.5,2")
    ap.add_argument("--queries", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pca-ks", default="", help="e.g. 16,24,32,48,64,96,128,192,256,384,512 (second table)")
    ap.add_argument("--skip-levers", action="store_true", help="only the --pca-ks table")
    a = ap.parse_args(argv)
    if not a.skip_levers:
        _levers(a)
    if a.pca_ks:
        _scale_headroom(a, [int(k) for k in _floats(a.pca_ks)])
    return 0


def _scale_headroom(a, ks: list[int]) -> None:
    from scipy.spatial import cKDTree

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.metrics import angle_errors
    from ocmg_o3d.initializer import estimate_initial_normals

    warnings.simplefilter("ignore")
    print("\n| cloud | init (queries) | best single k (oracle) | best k per point (oracle) |\n|---|---|---|---|")
    for shape in protocol.list_shapes("train", names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            p, truth = s.points, s.normals
            init = estimate_initial_normals(p, seed=a.seed)
            q = np.random.default_rng([a.seed, 1]).choice(len(p), a.queries, replace=False)
            nb = cKDTree(p).query(p[q], k=min(max(ks), len(p)))[1]
            err = []
            for k in ks:
                x = p[nb[:, :k]]
                x = x - x.mean(axis=1, keepdims=True)
                n = np.linalg.eigh(np.einsum("bki,bkj->bij", x, x))[1][:, :, 0]
                err.append(angle_errors(n, truth[q], oriented=False))
            err = np.array(err)
            per_k = np.sqrt((err ** 2).mean(axis=1))
            b = int(np.argmin(per_k))
            print(f"| {s.shape} {s.variant} | {_rmse_u(init[q], truth[q]):.2f} | {per_k[b]:.2f} (k={ks[b]}) | "
                  f"{float(np.sqrt((err.min(axis=0) ** 2).mean())):.2f} |", flush=True)


def _levers(a) -> None:
    import torch

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.jet import jet_normals
    from ocmg_o3d.initializer import choose_k, estimate_initial_normals, noise_statistic
    from ocmg_o3d.net.patches import build_batch, prepared_cloud, with_dilation
    from ocmg_o3d.refine import _resolve_model, refine_normals_array

    warnings.simplefilter("ignore")  # open shapes warn that their global sign is a guess; unoriented here
    net = _resolve_model(None).eval()  # a private copy: its gain is changed below, the shipped file is not
    g0 = float(net.residual_gain.detach())
    scales, dils, jets = _floats(a.gain_scales), [int(d) for d in _floats(a.dilations)], _floats(a.jet_factors)
    print(f"shipped model, residual gain g = {g0:.2f}\n")
    print("| cloud | init k | init (all) | " + " | ".join(f"gain x{s:g}" for s in scales) + " | init (queries) | "
          + " | ".join(f"dilated d={d}" for d in dils) + " | " + " | ".join(f"jet {f:g}k" for f in jets) + " |")
    print("|---|---|---|" + "---|" * (len(scales) + 1 + len(dils) + len(jets)))
    for shape in protocol.list_shapes("train", names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            p, truth = s.points, s.normals
            k = choose_k(noise_statistic(p, seed=a.seed), len(p))
            init = estimate_initial_normals(p, seed=a.seed)
            cells = [f"{s.shape} {s.variant}", str(k), f"{_rmse_u(init, truth):.2f}"]
            for sc in scales:
                with torch.no_grad():
                    net.residual_gain.fill_(g0 * sc)
                ref = refine_normals_array(p, init=init, model=net, seed=a.seed, return_confidence=False)
                cells.append(f"{_rmse_u(ref, truth):.2f}")
            with torch.no_grad():
                net.residual_gain.fill_(g0)
            q = np.random.default_rng([a.seed, 1]).choice(len(p), a.queries, replace=False)
            cells.append(f"{_rmse_u(init[q], truth[q]):.2f}")
            cloud = prepared_cloud(p, init)
            for d in dils:
                b = build_batch(with_dilation(cloud, d), q, net.config.n_patch, 0, rng=np.random.default_rng(a.seed),
                                n_point_init=net.n_point_init())
                with torch.inference_mode():
                    out = net(torch.from_numpy(b["patch"]), None, torch.from_numpy(b["init"]),
                              torch.from_numpy(b["point_init"]) if "point_init" in b else None)
                n = np.einsum("bij,bj->bi", b["frame"], out["normal"].double().numpy())
                cells.append(f"{_rmse_u(n, truth[q]):.2f}")
            for f in jets:
                kj = min(int(round(f * k)), len(p))
                cells.append(f"{_rmse_u(jet_normals(p, kj, at=q), truth[q]):.2f}")
            print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
