"""BENCHMARKS.md section 1 (how the settings were chosen): compare orientation settings of the initialiser on train shapes.

For each cloud: oriented RMSE with (guide k, MST k) in OPTIONS, where guide
k = 0 means "orient the fine normals themselves". This is how the default
(guide PCA k=112, MST k=10) was chosen. Usage::

    python scripts/calibrate_orientation.py --names bamboo_pen,cup,casting,bunny,abc_00016513
"""
from __future__ import annotations

import argparse

import numpy as np

from ocmg_o3d.eval import metrics, protocol
from ocmg_o3d.initializer import estimate_initial_normals

OPTIONS = ((0, 20), (112, 10), (112, 20), (64, 10), (64, 20), (200, 10))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train")
    ap.add_argument("--names", default="")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    total, count = np.zeros(len(OPTIONS)), 0
    print("shape\tvariant\tk\t" + "\t".join(f"g{g}-m{m}" for g, m in OPTIONS))
    for shp in protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None):
        for s in protocol.make_variants(shp, seed=a.seed):
            _, info = estimate_initial_normals(s.points, poisson_signs=False, return_info=True, seed=a.seed)
            errs = []
            for g, m in OPTIONS:
                n = estimate_initial_normals(s.points, k_mst=m, k_orient=g or info.k, poisson_signs=False, seed=a.seed)
                errs.append(metrics.score(n, s).rmse_o)
            total += errs
            count += 1
            print(f"{s.shape}\t{s.variant}\t{info.k}\t" + "\t".join(f"{e:.2f}" for e in errs), flush=True)
    print("mean\t\t\t" + "\t".join(f"{e:.2f}" for e in total / max(count, 1)))


if __name__ == "__main__":
    main()
