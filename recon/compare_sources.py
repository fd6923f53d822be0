"""Compare normal sources by the Poisson surfaces they give, against the true mesh.

For each shape and variant of the protocol: normals from each source,
Poisson (depth 8, Open3D, untrimmed), then, between 100K points sampled on
the reconstruction and on the true mesh: Chamfer distance (mean of the two
mean nearest-neighbour distances, in units of 1e-3 of the bounding-box
diagonal), normal consistency (mean |n . n'| of nearest pairs, both ways)
and F-score at tau = 0.5 % of the diagonal. Writes a markdown table.

    python recon/compare_sources.py --shapes test --variants clean,med --sources o3d-k30,init,truth \
        --out recon/RESULTS.md
"""
from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ocmg_o3d.eval import protocol
from ocmg_o3d import reconstruct
from ocmg_o3d.eval.bench import get_estimator

TAU = 0.005


def surface_scores(mesh, v_true, f_true, rng, n=100_000):
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    pa, na = protocol.sample_mesh(v, f, n, rng)
    pb, nb = protocol.sample_mesh(v_true, f_true, n, rng)
    diag = float(np.linalg.norm(np.ptp(v_true, axis=0)))
    dab, iab = cKDTree(pb).query(pa)
    dba, iba = cKDTree(pa).query(pb)
    chamfer = 0.5 * (dab.mean() + dba.mean()) / diag
    nc = 0.5 * (np.abs(np.einsum("ij,ij->i", na, nb[iab])).mean() + np.abs(np.einsum("ij,ij->i", nb, na[iba])).mean())
    prec, rec = (dab < TAU * diag).mean(), (dba < TAU * diag).mean()
    f1 = 2 * prec * rec / max(prec + rec, 1e-12)
    return chamfer * 1e3, nc, f1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="")
    ap.add_argument("--variants", default="clean,med")
    ap.add_argument("--sources", default="o3d-k30,init,truth")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--depth", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="-")
    a = ap.parse_args(argv)
    shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
    shapes = [s for s in shapes if hasattr(s, "arrays")]  # needs a true mesh
    variants, sources = a.variants.split(","), a.sources.split(",")
    rows = []
    for shp in tqdm(shapes, desc="shapes"):
        v_true, f_true = shp.arrays()
        for s in protocol.make_variants(shp, variants, n_points=a.points, seed=a.seed):
            for src in sources:
                n = s.normals if src == "truth" else get_estimator(src).fn(s.points, a.seed)
                mesh = reconstruct(s.points, normals=n, depth=a.depth)
                cd, nc, f1 = surface_scores(mesh, v_true, f_true, np.random.default_rng(a.seed))
                rows.append((s.shape, s.variant, src, cd, nc, f1))
    lines = [f"Poisson (Open3D, depth {a.depth}) from each normal source vs the true mesh; {len(shapes)} shapes "
             f"({a.shapes}), {a.points} points. CD: Chamfer x1e-3 of the bbox diagonal (lower is better); NC: "
             f"normal consistency; F: F-score at tau = {TAU * 100:.1f} % of the diagonal.", "",
             "| source | " + " | ".join(f"CD {v} | NC {v} | F {v}" for v in variants) + " |",
             "|---|" + "---|" * (3 * len(variants))]
    for src in sources:
        cells = []
        for v in variants:
            r = [x for x in rows if x[1] == v and x[2] == src]
            cells += [f"{np.mean([x[3] for x in r]):.2f}", f"{np.mean([x[4] for x in r]):.3f}",
                      f"{np.mean([x[5] for x in r]):.3f}"]
        lines.append(f"| {src} | " + " | ".join(cells) + " |")
    lines += ["", "Per shape (CD):", "", "| shape | variant | " + " | ".join(sources) + " |",
              "|---|---|" + "---|" * len(sources)]
    for shp in shapes:
        for v in variants:
            r = {x[2]: x for x in rows if x[0] == shp.name and x[1] == v}
            lines.append(f"| {shp.name} | {v} | " + " | ".join(f"{r[s][3]:.2f}" for s in sources) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out != "-":
        open(a.out, "w").write(text)


if __name__ == "__main__":
    main()
