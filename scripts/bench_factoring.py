"""BENCHMARKS.md section 5: refinement time with and without the per-point factoring of the edge MLPs, in one process.

    python scripts/bench_factoring.py --names fertility --variant med --repeats 3

Times :func:`ocmg_o3d.refine.refine_normals_array` (initial normals computed
once, outside the timing) alternately with the shipped inference copy and
with one whose edge layers are left unfactored
(:func:`ocmg_o3d.net._nn.factor_edge_layers` skipped), and reports the median
seconds of each and the largest angle between their normals.
"""
from __future__ import annotations

import argparse
import time
from contextlib import nullcontext
from unittest import mock

import numpy as np

from ocmg_o3d.eval import protocol
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.refine import refine_normals_array


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="split or folder (see ocmg_o3d.eval.protocol.list_shapes)")
    ap.add_argument("--names", default="fertility", help="comma-separated shape names")
    ap.add_argument("--variant", default="med")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print("| cloud | unfactored s (median) | factored s (median) | speed-up | max angle between them (deg) |")
    print("|---|---|---|---|---|")
    for shape in protocol.list_shapes(a.shapes, names=a.names.split(",")):
        s = next(protocol.make_variants(shape, (a.variant,), n_points=a.points, seed=a.seed))
        init = estimate_initial_normals(s.points, seed=a.seed)
        times, normals = {"unfactored": [], "factored": []}, {}
        for _ in range(a.repeats):
            for name in times:  # alternated, so both see the same machine state
                skip = name == "unfactored"
                with mock.patch("ocmg_o3d.net._nn.factor_edge_layers", lambda m: m) if skip else nullcontext():
                    t0 = time.perf_counter()
                    normals[name] = refine_normals_array(s.points, init=init, seed=a.seed)[0]
                    times[name].append(time.perf_counter() - t0)
        cos = np.clip(np.einsum("ij,ij->i", normals["factored"], normals["unfactored"]), -1.0, 1.0)
        u, f = (float(np.median(times[k])) for k in ("unfactored", "factored"))
        print(f"| {s.shape} {s.variant} | {u:.2f} | {f:.2f} | {u / f:.2f}x | {np.degrees(np.arccos(cos)).max():.1e} |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
