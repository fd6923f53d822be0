"""Compare normal sources by normal-guided denoising (Lu et al. 2020 update, 15 neighbours, 15 iterations).

For each shape and noisy variant: normals from each source, ``denoise_points``,
then the Chamfer distance between the denoised and the clean cloud (mean of
the two mean nearest-neighbour distances, x1e-3 of the bounding-box
diagonal). The row ``noisy`` is the input itself. Writes a markdown table.

    python recon/compare_denoising.py --shapes test --variants low,med,high --sources o3d-k30,init,truth \
        --out recon/DENOISING.md
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ocmg_o3d.eval import protocol
from ocmg_o3d.eval.bench import get_estimator
from ocmg_o3d.apps.denoising import denoise_points


def chamfer(a, b, diag):
    return 0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()) / diag * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="")
    ap.add_argument("--variants", default="low,med,high")
    ap.add_argument("--sources", default="o3d-k30,init,truth")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--k", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
    variants, sources = a.variants.split(","), a.sources.split(",")
    rows = []
    for shp in tqdm(shapes, desc="shapes"):
        for s in protocol.make_variants(shp, variants, n_points=a.points, seed=a.seed):
            diag = float(np.linalg.norm(np.ptp(s.clean_points, axis=0)))
            rows.append((s.shape, s.variant, "noisy", chamfer(s.points, s.clean_points, diag)))
            for src in sources:
                n = s.normals if src == "truth" else get_estimator(src).fn(s.points, a.seed)
                d = denoise_points(s.points, n, iterations=a.iterations, k=a.k)
                rows.append((s.shape, s.variant, src, chamfer(d, s.clean_points, diag)))
    cols = ["noisy"] + sources
    lines = [f"Chamfer distance to the clean cloud after denoising (x1e-3 of the bbox diagonal; lower is better), "
             f"{len(shapes)} shapes ({a.shapes}), {a.points} points, {a.iterations} iterations, k={a.k}. "
             f"`noisy`: the input, not denoised; `truth`: the exact normals (upper bound).", "",
             "| normals | " + " | ".join(variants) + " | Avg |", "|---|" + "---|" * (len(variants) + 1)]
    for src in cols:
        per = [np.mean([r[3] for r in rows if r[1] == v and r[2] == src]) for v in variants]
        lines.append(f"| {src} | " + " | ".join(f"{x:.3f}" for x in per) + f" | {np.mean(per):.3f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out != "-":
        open(a.out, "w").write(text)


if __name__ == "__main__":
    main()
