"""BENCHMARKS.md section 1 (how the settings were chosen): calibrate the data-driven PCA neighbourhood size on the *train* split.

For every train shape and protocol variant this prints the noise statistic
the initialiser measures (``ocmg_o3d.initializer.noise_statistic``) and the
unoriented PCA RMSE for a grid of k; the fit of k against the statistic is
what ``initializer.choose_k`` uses. Usage::

    python scripts/calibrate_k.py --out calib.tsv [--shapes train] [--points 100000]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ocmg_o3d.eval import protocol
from ocmg_o3d.initializer import noise_statistic
from ocmg_o3d.eval.metrics import angle_errors, rmse

K_GRID = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384)


def pca_errors(points, idx, truth, ks):
    q = points[idx]
    _, nb = cKDTree(points).query(q, k=max(ks))
    x = points[nb] - q[:, None, :]
    s1 = np.cumsum(x, axis=1)
    s2 = np.cumsum(x[:, :, :, None] * x[:, :, None, :], axis=1)
    out = {}
    for k in ks:
        mean = s1[:, k - 1] / k
        cov = s2[:, k - 1] / k - mean[:, :, None] * mean[:, None, :]
        _, vec = np.linalg.eigh(cov)
        out[k] = rmse(angle_errors(vec[:, :, 0], truth, oriented=False))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    fh = sys.stdout if a.out == "-" else open(a.out, "w")
    print("shape\tvariant\tstat\tstat96\t" + "\t".join(f"k{k}" for k in K_GRID), file=fh, flush=True)
    for shape in tqdm(protocol.list_shapes(a.shapes), desc="shapes"):
        for s in protocol.make_variants(shape, n_points=a.points, seed=a.seed):
            p = (s.points - s.points.mean(0)) / np.linalg.norm(np.ptp(s.points, axis=0))
            stat = noise_statistic(p, seed=a.seed)
            stat96 = noise_statistic(p, seed=a.seed, k=96)
            err = pca_errors(p, s.eval_idx, s.normals[s.eval_idx], K_GRID)
            print(f"{s.shape}\t{s.variant}\t{stat:.5f}\t{stat96:.5f}\t" + "\t".join(f"{err[k]:.3f}" for k in K_GRID),
                  file=fh, flush=True)


if __name__ == "__main__":
    main()
