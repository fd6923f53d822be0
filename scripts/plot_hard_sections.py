"""BENCHMARKS.md section 4q (pictures): cross-sections of hard shapes coloured by the oriented normal error.

    python scripts/plot_hard_sections.py --out benchmarks/hard_shapes/sections.png

(that picture is of the code before the signs across thin walls; the same command since then draws section 4r's
``benchmarks/walls/sections.png``.)

For each shape (``--shapes``, names of :data:`ocmg_o3d.eval.shapes.HARD_SHAPES`
or other analytic shapes) one cloud of the protocol (``--variant``, 100K
points, ``--seed``) gets Open3D PCA+MST (``--o3d-k``), the initialiser and the
refined normals; the points within ``--slab`` of the plane y = 0 are drawn in
x-z, coloured by the oriented angle error (blue 0 deg ... red 180 deg), so a
reversed surface is red. The panel titles give the oriented RMSE over all points.
"""
from __future__ import annotations

import argparse
import warnings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="shell_analytic,gap_analytic")
    ap.add_argument("--variant", default="clean")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--o3d-k", type=int, default=96)
    ap.add_argument("--slab", type=float, default=0.02, help="half-width of the section, in shape units")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ocmg_o3d import estimate_initial_normals, refine_normals_array
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.eval.bench import get_estimator
    from ocmg_o3d.eval.metrics import angle_errors, rmse

    names = [s for s in a.shapes.split(",") if s]
    o3d = get_estimator(f"o3d-k{a.o3d_k}")
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 4.2 * len(names)), squeeze=False)
    for row, name in zip(axes, names):
        (s,) = protocol.make_variants(name, (a.variant,), n_points=a.points, seed=a.seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            init = estimate_initial_normals(s.points, seed=a.seed)
            normals = {f"Open3D PCA+MST k={a.o3d_k}": o3d.fn(s.points, a.seed),
                       "initialiser": init,
                       "ocmg (refined)": refine_normals_array(s.points, init=init, seed=a.seed)[0]}
        cut = np.abs(s.points[:, 1]) < a.slab
        for ax, (label, n) in zip(row, normals.items()):
            err = angle_errors(n, s.normals, oriented=True)
            sc = ax.scatter(s.points[cut, 0], s.points[cut, 2], c=err[cut], cmap="coolwarm", vmin=0, vmax=180,
                            s=1.5, linewidths=0)
            ax.set_aspect("equal")
            ax.set_title(f"{name} {a.variant}: {label}\noriented RMSE {rmse(err):.1f} deg (all points)", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(sc, ax=row.tolist(), shrink=0.8, label="oriented error (deg)")
    fig.savefig(a.out, dpi=110)
    print(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
