"""BENCHMARKS.md section 8: tiled clouds on Dask LocalClusters against the single-process tiled path.

    python scripts/bench_dask.py --runs 2000000:2,2000000:1,2000000:single --work out/dask_bench \
        --out benchmarks/dask/results.json

Each run is ``POINTS:WORKERS`` (a ``LocalCluster`` of that many one-thread
workers running :func:`ocmg_o3d.refine_tiles` on one binary PLY, which it
splits into tiles out of core) or ``POINTS:single`` (the single-process
:func:`ocmg_o3d.refine_normals_array` with its default in-memory tiling, on
the same points). Every run is a fresh subprocess. The cloud is the analytic
torus with the protocol's low noise (exact normals), written once per size
under ``--work``. Results are appended to ``--out`` as they finish (a run
already there is skipped, so an interrupted benchmark resumes), and the
markdown table is rewritten next to it.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

MAKE = r"""
import sys
import numpy as np
import open3d as o3d
from ocmg_o3d.cloud_io import write_cloud
from ocmg_o3d.eval import protocol
n, ply, truth = int(sys.argv[1]), sys.argv[2], sys.argv[3]
(s,) = protocol.make_variants("torus_analytic", ("low",), n_points=n, seed=0)
write_cloud(ply, o3d.t.geometry.PointCloud(o3d.core.Tensor(s.points)))
np.save(truth, s.normals.astype(np.float32))
"""

DASK = r"""
import json, sys, time
from ocmg_o3d.distributed import refine_tiles
if __name__ == "__main__":
    ply, out, workers, tile = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    rep = refine_tiles(ply, out, n_workers=workers, tile_points=tile, progress=False)
    print(json.dumps({"seconds": rep.seconds, "client_peak_rss_gb": rep.client_peak_rss_gb,
                      "worker_peak_rss_gb": max(rep.worker_peak_rss_gb.values()), "tiles": len(rep.tiles),
                      "edges": rep.edges, "flipped_parts": rep.flipped_parts,
                      "components": sum(t.components for t in rep.tiles), "failed": len(rep.failed)}))
"""

SINGLE = r"""
import json, resource, sys, time
import numpy as np
from ocmg_o3d.cloud_io import read_cloud
from ocmg_o3d.refine import refine_normals_array
ply, out = sys.argv[1], sys.argv[2]
pts = read_cloud(ply).point.positions.numpy()
t0 = time.perf_counter()
normals = refine_normals_array(pts)[0]
dt = time.perf_counter() - t0
np.save(out, normals.astype(np.float32))
print(json.dumps({"seconds": dt, "client_peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2}))
"""


def _dask_normals(out_dir: Path, n: int):
    import numpy as np

    from ocmg_o3d.cloud_io import read_cloud

    normals = np.full((n, 3), np.nan, dtype=np.float32)
    for f in sorted(out_dir.glob("tile_*.ply")):
        t = read_cloud(f)
        normals[t.point["source_index"].numpy().reshape(-1).astype(np.int64)] = t.point.normals.numpy()
    return normals


def _score(normals, truth, single):
    import numpy as np

    from ocmg_o3d.eval import metrics

    sub = np.random.default_rng(0).choice(len(truth), size=min(len(truth), 20000), replace=False)
    e = metrics.angle_errors(normals[sub].astype(np.float64), truth[sub].astype(np.float64), oriented=True)
    res = {"rmse_o": metrics.rmse(e), "flipped_pct": float(100 * (e > 90).mean()),
           "missing": int((~np.isfinite(normals).all(axis=1)).sum())}
    if single is not None:
        dots = np.einsum("ij,ij->i", normals, single)
        res["sign_agreement_pct"] = float(100 * (dots > 0).mean())
        res["median_angle_to_single_deg"] = float(np.degrees(np.median(np.arccos(np.clip(np.abs(dots), 0, 1)))))
    return res


def _table(rows: list[dict]) -> str:
    head = ("| points | run | seconds | speed-up vs 1 worker | tiles | client peak RSS (GB) | worker peak RSS (GB) "
            "| oriented RMSE | flipped % | sign agreement with single % | median angle to single (deg) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    one = {r["points"]: r["seconds"] for r in rows if r["run"] == "1"}
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['points']:,} | {r['run']} | failed: {r['error']} |")
            continue
        label = "single process" if r["run"] == "single" else f"dask, {r['run']} worker(s)"
        sp = f"{one[r['points']] / r['seconds']:.2f}" if r["run"] not in ("single",) and r["points"] in one else "-"
        lines.append(
            f"| {r['points']:,} | {label} | {r['seconds']:.1f} | {sp} | {r.get('tiles', '-')} | "
            f"{r['client_peak_rss_gb']:.2f} | {r.get('worker_peak_rss_gb', float('nan')):.2f} | {r['rmse_o']:.2f} | "
            f"{r['flipped_pct']:.2f} | {r.get('sign_agreement_pct', float('nan')):.3f} | "
            f"{r.get('median_angle_to_single_deg', float('nan')):.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="2000000:2,2000000:1,2000000:single")
    ap.add_argument("--tile-points", type=int, default=250_000)
    ap.add_argument("--work", default="out/dask_bench", help="folder for the generated clouds and outputs")
    ap.add_argument("--out", default="out/dask_bench/results.json")
    ap.add_argument("--timeout", type=float, default=7200)
    a = ap.parse_args(argv)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = json.loads(out.read_text()) if out.is_file() else []
    for spec in a.runs.split(","):
        pts, run = spec.split(":")
        n = int(pts)
        if any(r["points"] == n and r["run"] == run for r in rows):
            print(f"{spec}: already measured", flush=True)
            continue
        ply, truth = work / f"torus_{n}.ply", work / f"torus_{n}_truth.npy"
        if not ply.is_file():
            print(f"generating {n} points ...", flush=True)
            subprocess.run([sys.executable, "-c", MAKE, str(n), str(ply), str(truth)], check=True)
        print(f"{spec} ...", flush=True)
        t0 = time.perf_counter()
        if run == "single":
            res_file = work / f"single_{n}.npy"
            cmd = [sys.executable, "-c", SINGLE, str(ply), str(res_file)]
        else:
            res_dir = work / f"dask_{n}_{run}"
            cmd = [sys.executable, "-c", DASK, str(ply), str(res_dir), run, str(a.tile_points)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout)
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            rows.append({"points": n, "run": run, "error": f"exit {r.returncode}"})
        else:
            row = {"points": n, "run": run, **json.loads(r.stdout.strip().splitlines()[-1]),
                   "process_seconds": time.perf_counter() - t0}
            normals = np.load(res_file) if run == "single" else _dask_normals(res_dir, n)
            single_file = work / f"single_{n}.npy"
            single = np.load(single_file) if run != "single" and single_file.is_file() else None
            row.update(_score(normals, np.load(truth), single))
            rows.append(row)
            # dask rows measured before their single-process run get the agreement when it exists
            if run == "single":
                for other in rows:
                    if other["points"] == n and other["run"] != "single" and "error" not in other:
                        other.update(_score(_dask_normals(work / f"dask_{n}_{other['run']}", n), np.load(truth),
                                            normals))
        print(rows[-1], flush=True)
        out.write_text(json.dumps(rows, indent=1))
        out.with_suffix(".md").write_text(_table(rows))
    print(_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
