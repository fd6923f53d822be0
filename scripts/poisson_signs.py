"""BENCHMARKS.md section 4: the initialiser's signs checked by Poisson iterations started from them (an experiment).

    python scripts/poisson_signs.py --clouds cheburashka:low,abc_00994122:clean --out out/poisson_signs.json

For each ``SHAPE:VARIANT`` of the test split (100K points, protocol seed
``--seed``): the initial normals (:func:`ocmg_o3d.estimate_initial_normals`),
then iPSR's iterations (:func:`ocmg_o3d.eval.ipsr.ipsr_normals`) started from
them instead of from random normals, then the initial directions with the
signs of that result (``sign(n_init . n_ipsr)``). Prints and writes the
oriented RMSE of the three, iPSR's unoriented RMSE, its iterations and
seconds, and the share of signs it changed. Not part of the product: it
measures whether a Poisson surface fixes the regions the MST reverses.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clouds", required=True, help="comma-separated SHAPE:VARIANT of the test split")
    ap.add_argument("--max-iter", type=int, default=30, help="iPSR iterations at most (its default)")
    ap.add_argument("--seed", type=int, default=0, help="protocol seed of the clouds and the initialiser's")
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    a = ap.parse_args(argv)

    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.eval.ipsr import ipsr_normals
    from ocmg_o3d.initializer import estimate_initial_normals

    shapes = {s.name: s for s in protocol.list_shapes("test")}
    rows = []
    for item in a.clouds.split(","):
        name, variant = item.split(":")
        if name not in shapes:
            raise SystemExit(f"{name!r} is not a test shape; known: {', '.join(sorted(shapes))}")
        (s,) = protocol.make_variants(shapes[name], [variant], seed=a.seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # open surfaces: the orientation warning
            init = estimate_initial_normals(s.points, poisson_signs=False, seed=a.seed)
        t0 = time.perf_counter()
        ip, iters = ipsr_normals(s.points, init=init, max_iter=a.max_iter, return_iterations=True)
        seconds = time.perf_counter() - t0
        sign = np.where(np.einsum("ij,ij->i", init, ip) < 0, -1.0, 1.0)
        ip_score = metrics.score(ip, s)
        row = {"shape": name, "variant": variant, "init_o": metrics.score(init, s).rmse_o,
               "ipsr_u": ip_score.rmse_u, "ipsr_o": ip_score.rmse_o,
               "init_dirs_ipsr_signs_o": metrics.score(init * sign[:, None], s).rmse_o,
               "iterations": int(iters), "seconds": seconds, "signs_changed": float((sign < 0).mean())}
        rows.append(row)
        print(f"{name} {variant}: init oriented {row['init_o']:.2f} | iPSR from it {row['ipsr_u']:.2f} / "
              f"{row['ipsr_o']:.2f} ({iters} iterations, {seconds:.0f} s) | init directions, its signs "
              f"{row['init_dirs_ipsr_signs_o']:.2f} | {100 * row['signs_changed']:.1f} % of signs changed",
              flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
