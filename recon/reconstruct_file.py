"""Reconstruct a surface from a point-cloud file with Poisson.

    python recon/reconstruct_file.py IN.ply OUT.ply --normals initial|given|ocmg [--model W.safetensors]
        [--backend open3d|pymeshlab] [--depth 8] [--trim 0.0]

``initial``: ocmg_o3d's data-driven PCA+MST normals; ``given``: the file's own
normals; ``ocmg``: refined by OCMG-Net (needs --model until weights ship).
Exit code 2 with a message on bad input.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--normals", choices=["initial", "given", "ocmg"], default="initial")
    ap.add_argument("--model", default=None)
    ap.add_argument("--backend", choices=["open3d", "pymeshlab"], default="open3d")
    ap.add_argument("--depth", type=int, default=8)
    ap.add_argument("--trim", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    import open3d as o3d

    import ocmg_o3d
    from ocmg_o3d._o3d import read_cloud

    try:
        src = Path(a.input)
        pcd = read_cloud(src)
        if a.normals == "initial":
            pcd = ocmg_o3d.initial_normals(pcd, seed=a.seed)
        elif a.normals == "ocmg":
            pcd = ocmg_o3d.refine_normals(pcd, model=a.model, seed=a.seed, progress=True)
        elif not pcd.has_normals():
            raise ValueError(f"{src} has no normals; use --normals initial")
        mesh = ocmg_o3d.reconstruct(pcd, depth=a.depth, backend=a.backend, trim=a.trim)
    except (ValueError, TypeError, FileNotFoundError, ocmg_o3d.NoModelError) as exc:
        print(f"reconstruct_file: error: {exc}", file=sys.stderr)
        return 2
    if not o3d.io.write_triangle_mesh(str(a.output), mesh):
        print(f"reconstruct_file: could not write {a.output}", file=sys.stderr)
        return 1
    print(f"wrote {a.output}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")
    return 0


if __name__ == "__main__":
    sys.exit(main())
