"""BENCHMARKS.md section 4: would plane fits under 16 neighbours help the scale selector? A per-point oracle.

    python scripts/oracle_small_fits.py --names fandisk,bunny,casting,block --variants clean,low

For each train-split cloud (100K points, seed 0) and 5,000 random points of it, the unoriented RMSE of: the
initialiser; the best single one of the selector's fits (:func:`ocmg_o3d.net.scales.multiscale_fits`); a per-point
oracle that takes, at each point, the fit closest to the truth among those fits; and the same oracle with plane
fits of the 5, 8 and 12 nearest points added. An oracle over more candidates is lower by construction (at noisy
points a small fit can be close to the truth by chance), so the last two columns bound what a selector could gain;
they do not measure a selector.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _plane_fits(points: np.ndarray, at: np.ndarray, ks) -> np.ndarray:
    """Normals of the planes of the ``k`` nearest points of ``points[at]`` for each ``k`` in ``ks``: (B, len(ks), 3)."""
    from scipy.spatial import cKDTree

    _, nb = cKDTree(points).query(points[at], k=max(ks))
    out = []
    for k in ks:
        x = points[nb[:, :k]]
        x = x - x.mean(axis=1, keepdims=True)
        out.append(np.linalg.eigh(np.einsum("nki,nkj->nij", x, x))[1][:, :, 0])
    return np.stack(out, axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", default="fandisk,bunny,casting,block", help="train-split shape names")
    ap.add_argument("--variants", default="clean,low")
    ap.add_argument("--small-ks", default="5,8,12", help="neighbourhood sizes of the added plane fits")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--scored", type=int, default=5000, help="random points scored per cloud")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the rows as JSON")
    a = ap.parse_args(argv)

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.metrics import angle_errors, rmse
    from ocmg_o3d.initializer import estimate_initial_normals, noise_statistic
    from ocmg_o3d.net.scales import multiscale_fits

    ks = tuple(int(k) for k in a.small_ks.split(","))
    rows = []
    for shape in protocol.list_shapes("train", names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            p, truth = s.points, s.normals
            init = estimate_initial_normals(p, seed=a.seed)
            at = np.sort(np.random.default_rng(a.seed).choice(len(p), min(a.scored, len(p)), replace=False))
            fits, _ = multiscale_fits(p, init, noise=noise_statistic(np.unique(p, axis=0), seed=a.seed), at=at)
            small = _plane_fits(p, at, ks)

            def deg(n):  # (B, F, 3) -> (B, F) unoriented angles to the truth
                b, f, _ = n.shape
                return angle_errors(n.reshape(-1, 3), np.repeat(truth[at], f, axis=0), oriented=False).reshape(b, f)

            e_fits, e_small = deg(fits), deg(small)
            row = {"shape": shape.name, "variant": s.variant,
                   "init": rmse(angle_errors(init[at], truth[at], oriented=False)),
                   "best_single_fit": min(rmse(e_fits[:, j]) for j in range(e_fits.shape[1])),
                   "oracle_fits": rmse(e_fits.min(axis=1)),
                   "oracle_fits_and_small": rmse(np.minimum(e_fits.min(axis=1), e_small.min(axis=1)))}
            rows.append(row)
            print(f"{row['shape']:14s} {row['variant']:8s} init {row['init']:6.2f}  best single fit "
                  f"{row['best_single_fit']:6.2f}  oracle {row['oracle_fits']:6.2f}  oracle + k {a.small_ks} "
                  f"{row['oracle_fits_and_small']:6.2f}", flush=True)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
