"""BENCHMARKS.md section 5: the scale selector's fits with their sums and descriptions on one thread or on all cores.

    python scripts/bench_fits_threads.py --names fertility,cad_part --variant med --points 100000 --repeats 3

Times :func:`ocmg_o3d.net.scales.multiscale_fits` (as the default model
calls it: 8 wide fits, context 16, every point) alternately with its
neighbourhood sums and fit descriptions on one thread (as before they were
split between threads; the KD-tree query is threaded in both) and on all the
cores this process may use, and reports the median seconds of each and
whether the outputs are identical. The initial normals are computed once,
outside the timing.
"""
from __future__ import annotations

import argparse
import time
from contextlib import nullcontext
from unittest import mock

import numpy as np
from scipy.spatial import cKDTree

from ocmg_o3d.eval import protocol
from ocmg_o3d.initializer import estimate_initial_normals, noise_statistic
from ocmg_o3d.net.scales import multiscale_fits


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="split or folder (see ocmg_o3d.eval.protocol.list_shapes)")
    ap.add_argument("--names", default="fertility,cad_part", help="comma-separated shape names")
    ap.add_argument("--variant", default="med")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    print("| cloud | points | one thread s (median) | all cores s (median) | speed-up | identical |")
    print("|---|---|---|---|---|---|")
    for shape in protocol.list_shapes(a.shapes, names=a.names.split(",")):
        s = next(protocol.make_variants(shape, (a.variant,), n_points=a.points, seed=a.seed))
        init = estimate_initial_normals(s.points, seed=a.seed)
        noise = noise_statistic(np.unique(s.points, axis=0), seed=a.seed)
        tree = cKDTree(s.points)
        times, out = {"one thread": [], "all cores": []}, {}
        for _ in range(a.repeats):
            for name in times:  # alternated, so both see the same machine state
                one = name == "one thread"
                with mock.patch("ocmg_o3d.net.scales._threads", lambda w: 1) if one else nullcontext():
                    t0 = time.perf_counter()
                    out[name] = multiscale_fits(s.points, init, noise=noise, tree=tree, context=16)
                    times[name].append(time.perf_counter() - t0)
        same = all(np.array_equal(x, y) for x, y in zip(out["one thread"], out["all cores"]))
        o, m = (float(np.median(times[k])) for k in times)
        print(f"| {s.shape} {s.variant} | {a.points:,} | {o:.2f} | {m:.2f} | {o / m:.2f}x | {same} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
