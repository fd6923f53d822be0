"""BENCHMARKS.md section 6: time and peak memory of refine_normals on large clouds (each size in its own process).

    python scripts/bench_large.py --sizes 100000,1000000 --out benchmarks/large_clouds.md

The cloud is the analytic torus with low noise by default (``--shape`` and
``--variant`` pick another built-in analytic shape, e.g. ``gap_analytic`` /
``clean``, where the initialiser's sign passes run; exact normals, so errors
are reported too), sampled at each size. Every run is a fresh subprocess, so
its peak RSS (``ru_maxrss``) is its own: data generation included, which is
part of what a user holds in memory anyway. Open3D PCA+MST (k=30) runs in
its own subprocess at the sizes in ``--o3d-sizes`` as the reference.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
import numpy as np
from ocmg_o3d.eval import metrics, protocol
n, method, tile, shape, variant = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5]
(s,) = protocol.make_variants(shape, (variant,), n_points=n, seed=0)
t0 = time.perf_counter()
if method == "ocmg":
    from ocmg_o3d.refine import refine_normals_array
    normals = refine_normals_array(s.points, max_tile_points=None if tile == "none" else int(tile))[0]
else:
    from ocmg_o3d.eval.bench import get_estimator
    normals = get_estimator(method).fn(s.points, 0)
dt = time.perf_counter() - t0
sub = np.random.default_rng(0).choice(n, size=min(n, 20000), replace=False)
e = metrics.angle_errors(normals[sub], s.normals[sub], oriented=True)
print(json.dumps({"n": n, "method": method, "tile": tile, "seconds": dt,
                  "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2,
                  "rmse_o": metrics.rmse(e), "flipped_pct": float(100 * (e > 90).mean())}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100000,1000000")
    ap.add_argument("--o3d-sizes", default="100000,1000000")
    ap.add_argument("--tile", default="500000", help="max_tile_points for ocmg ('none': never tile)")
    ap.add_argument("--shape", default="torus_analytic", help="a built-in analytic shape (exact normals)")
    ap.add_argument("--variant", default="low", help="a protocol variant: clean, low, med, high, stripe, gradient")
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--out", default="out/large_clouds.md")
    a = ap.parse_args(argv)
    runs = [(int(n), "o3d-k30") for n in a.o3d_sizes.split(",") if n] + [(int(n), "ocmg") for n in a.sizes.split(",")]
    rows = []
    for n, method in runs:
        print(f"{method} at {n} points ...", flush=True)
        r = subprocess.run([sys.executable, "-c", CHILD, str(n), method, a.tile, a.shape, a.variant],
                           capture_output=True, text=True, timeout=a.timeout)
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            rows.append({"n": n, "method": method, "tile": a.tile, "error": f"exit {r.returncode}"})
            continue
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    ref = {r["n"]: r["seconds"] for r in rows if r["method"] == "o3d-k30" and "seconds" in r}
    lines = [f"Analytic shape {a.shape}, variant {a.variant}; one fresh process per row (2 cores). "
             "Peak RSS includes generating the cloud. Oriented RMSE on 20,000 random points against the exact "
             "normals.", "",
             "| method | points | tile | seconds | x Open3D k=30 (same size) | s / 100K | peak RSS (GB) | "
             "oriented RMSE | flipped % |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['method']} | {r['n']:,} | {r['tile']} | failed: {r['error']} | | | | | |")
            continue
        ratio = f"{r['seconds'] / ref[r['n']]:.1f}" if r["n"] in ref else "-"
        lines.append(f"| {r['method']} | {r['n']:,} | {r['tile'] if r['method'] == 'ocmg' else '-'} | "
                     f"{r['seconds']:.1f} | {ratio} | {r['seconds'] * 1e5 / r['n']:.1f} | {r['peak_rss_gb']:.2f} | "
                     f"{r['rmse_o']:.2f} | {r['flipped_pct']:.2f} |")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    Path(a.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
