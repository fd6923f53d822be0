"""BENCHMARKS.md section 4p: how well any sign rule can orient the noisy thin slab of the test split

    python scripts/sheet_sign_bound.py --variants low,med,high --out benchmarks/sheet_sign_bound.json

The test split's ``pcpnet_sheet_analytic`` is a slab 0.02 thick (its mid-plane
is z = 0) and 2 long, so at med and high noise (sigma 0.0137 / 0.0275 per
coordinate) its two faces overlap. Which face a noisy point was sampled from
is then uncertain whatever the method: given the true mid-plane, the best
guess is the side the point lies on, right for Phi(0.01 / sigma) of the face
points. This script scores the initialiser's and the default refinement's
directions (the benchmark's own clouds, seed 0, 100K points, the protocol's
5,000 evaluation points) with their own signs and with those best-guess signs
(the truth's sign at the rim, so the bound is optimistic), and prints one JSON
row per variant.
"""
from __future__ import annotations

import argparse
import json
import warnings

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default="low,med,high")
    ap.add_argument("--shape", default="pcpnet_sheet_analytic",
                    help="a test mesh whose mid-plane is z = 0 and whose faces are normal to z")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file of the rows")
    a = ap.parse_args(argv)

    from ocmg_o3d.eval.metrics import angle_errors, rmse
    from ocmg_o3d.eval.protocol import list_shapes, make_variants
    from ocmg_o3d.initializer import estimate_initial_normals
    from ocmg_o3d.refine import refine_normals_array

    warnings.simplefilter("ignore")  # the slab is open at its rim to the component test: a sign warning
    rows = {}
    for s in make_variants(list_shapes("test", names=[a.shape])[0], a.variants.split(","), seed=a.seed):
        p, g, idx = s.points, s.normals, s.eval_idx
        face = np.abs(g[:, 2]) > 0.5
        best = np.where(face[:, None], np.sign(p[:, 2:3]) * np.array([0.0, 0.0, 1.0]), g)
        row = {"face_points": float(face.mean()),
               "best_guess_right_on_faces": float(np.mean(np.sign(p[face, 2]) == np.sign(g[face, 2])))}
        for name, n in (("init", estimate_initial_normals(p, seed=a.seed)),
                        ("ocmg", refine_normals_array(p, seed=a.seed, return_confidence=False))):
            b = n * np.sign(np.sum(n * best, axis=1))[:, None]
            row[name] = {"unoriented": rmse(angle_errors(n[idx], g[idx], oriented=False)),
                         "oriented": rmse(angle_errors(n[idx], g[idx], oriented=True)),
                         "oriented_best_guess_signs": rmse(angle_errors(b[idx], g[idx], oriented=True)),
                         "wrong_signs": float(np.mean(np.sum(n[idx] * g[idx], axis=1) < 0))}
        rows[s.variant] = row
        print(s.variant, json.dumps(row), flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
