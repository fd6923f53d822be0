"""BENCHMARKS.md section 4t: the walls' pass's second run, after the initialiser's Poisson check (a diagnostic).

    python scripts/walls_second_pass.py --shapes train --variants clean,low,stripe,gradient --out out/second.json

One initialiser run per cloud (100K points, seed 0). Per cloud with a second run, the share of points right (up to
the global sign) after it: with the pass's signs as it gives them (``now``: the code before commit af02fee), without
the second run (``A``), and with it but never reversing again a point the check reversed (``B``: the code since
af02fee). ``final``: the initialiser's output, before any global flip.
"""
import argparse
import json
import warnings

import numpy as np

import ocmg_o3d.poisson_check as PC
import ocmg_o3d.walls as W
from ocmg_o3d import initializer as I
from ocmg_o3d.eval import protocol


def run(shape, var: str, n_points: int = 100_000, seed: int = 0) -> dict:
    """One cloud: the initialiser with the walls' pass and the Poisson check watched (see the module's notes)."""
    (s,) = protocol.make_variants(shape, (var,), n_points=n_points, seed=seed)
    lo, hi = s.points.min(0), s.points.max(0)
    # the initialiser works on the distinct points of the normalised cloud, in np.unique's order
    uq, inv = np.unique((s.points - (lo + hi) / 2) / np.linalg.norm(hi - lo), axis=0, return_inverse=True)
    truth = np.zeros((len(uq), 3))
    truth[inv.ravel()] = s.normals
    seen = {"calls": []}
    real_walls, real_check = W.wall_signs, PC.poisson_signs

    def walls(points, normals, mask, **kw):
        signs = real_walls(points, normals, mask, **kw)
        seen["calls"].append((normals.copy(), signs.copy(), "check" in seen))
        return signs

    def check(*a, **kw):
        signs = real_check(*a, **kw)
        seen["check"] = signs.copy()
        return signs

    W.wall_signs, PC.poisson_signs = walls, check
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = I._initial_normals(s.points, seed=seed, poisson_signs=True)
    finally:
        W.wall_signs, PC.poisson_signs = real_walls, real_check
    row = {"shape": shape.name, "variant": var,
           "final": float((np.einsum("ij,ij->i", out.normals, s.normals) > 0).mean())}
    second = [c for c in seen["calls"] if c[2]]
    if not second:
        return {**row, "second": False}
    normals, signs, _ = second[-1]

    def right(n):  # up to the global sign: the turn outward after the pass may flip whole components
        r = float((np.einsum("ij,ij->i", n, truth) > 0).mean())
        return max(r, 1.0 - r)

    kept = signs.copy()
    kept[(seen["check"] < 0) & (signs < 0)] = 1.0
    return {**row, "second": True, "now": right(normals * signs[:, None]), "A": right(normals),
            "B": right(normals * kept[:, None]), "reversed_by_second": int(min((signs < 0).sum(), (signs > 0).sum()))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train", help="train | test | hard | analytic | FOLDER")
    ap.add_argument("--variants", default="clean,low,stripe,gradient")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--part", default="0/1", help="I/N: every N-th shape from the I-th (to run in N processes)")
    ap.add_argument("--out", default="out/second_pass.json")
    a = ap.parse_args(argv)
    part, parts = (int(x) for x in a.part.split("/"))
    rows = []
    for sh in protocol.list_shapes(a.shapes)[part::parts]:
        for v in a.variants.split(","):
            r = run(sh, v, a.points, a.seed)
            rows.append(r)
            print(json.dumps(r), flush=True)
            with open(a.out, "w") as f:
                json.dump(rows, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
