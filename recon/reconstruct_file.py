"""Reconstruct a surface from a point-cloud file with Poisson.

    python recon/reconstruct_file.py IN.ply OUT.ply --normals initial|given|ocmg [--model W.safetensors]
        [--backend open3d|pymeshlab] [--depth 8] [--trim 0.0]

``ocmg`` (default): refined by the shipped OCMG-Net model (or --model);
``initial``: ocmg_o3d's data-driven PCA+MST normals; ``given``: the file's own
normals. The same as ``ocmg-o3d reconstruct``; exit code 2 with a message on
bad input.
"""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input")
    ap.add_argument("output")
    ap.add_argument("--normals", choices=["ocmg", "initial", "given"], default="ocmg")
    ap.add_argument("--model", default=None)
    ap.add_argument("--backend", choices=["open3d", "pymeshlab"], default="open3d")
    ap.add_argument("--depth", type=int, default=8)
    ap.add_argument("--trim", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    from ocmg_o3d.cli import main as cli

    args = ["reconstruct", a.input, a.output, "--normals", a.normals, "--backend", a.backend,
            "--depth", str(a.depth), "--trim", str(a.trim), "--seed", str(a.seed)]
    return cli(args + (["--model", a.model] if a.model else []))


if __name__ == "__main__":
    sys.exit(main())
