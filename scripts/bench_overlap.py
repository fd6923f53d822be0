"""BENCHMARKS.md section 5: the initialiser with its fine PCA beside the MST, against the same steps in sequence.

One process, the two settings alternated per round on the same protocol clouds
(the bench's ``init`` row; ``ocmg_o3d.initializer._OVERLAP_MIN_POINTS`` set
out of reach for the sequential one), with Open3D PCA+MST k=96 timed in the same round as the
reference; medians over the rounds, and the largest angle between the two
settings' normals.

    python scripts/bench_overlap.py --names fertility,cad_part --variants med --rounds 4 --out out/overlap
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="fertility,cad_part")
    ap.add_argument("--variants", default="med")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/overlap")
    a = ap.parse_args(argv)

    import ocmg_o3d.initializer as init_mod
    from ocmg_o3d.eval import bench, metrics, protocol

    threshold = init_mod._OVERLAP_MIN_POINTS
    o3d, init = bench.get_estimator("o3d-k96").fn, bench.get_estimator("init").fn
    rows = []
    for shape in protocol.list_shapes(a.shapes, names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            secs = {"o3d-k96": [], "sequential": [], "beside": []}
            out = {}
            for _ in range(a.rounds):
                t = time.perf_counter()
                o3d(s.points, a.seed)
                secs["o3d-k96"].append(time.perf_counter() - t)
                for name, limit in (("sequential", 10 ** 12), ("beside", threshold)):
                    init_mod._OVERLAP_MIN_POINTS = limit
                    try:
                        t = time.perf_counter()
                        out[name] = init(s.points, a.seed)
                        secs[name].append(time.perf_counter() - t)
                    finally:
                        init_mod._OVERLAP_MIN_POINTS = threshold
            med = {k: float(np.median(v)) for k, v in secs.items()}
            diff = float(metrics.angle_errors(out["beside"], out["sequential"], oriented=True).max())
            rows.append({"shape": s.shape, "variant": s.variant, "seconds": secs, "median": med, "max_deg": diff})
            print(json.dumps(rows[-1]), flush=True)
    lines = [f"{a.rounds} rounds, {a.points} points, seed {a.seed}; medians in seconds.", "",
             "| cloud | o3d-k96 | init, in sequence | init, fine PCA beside the MST | saved | saved / o3d-k96 "
             "| max deg between the two |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        m = r["median"]
        lines.append(f"| {r['shape']} {r['variant']} | {m['o3d-k96']:.2f} | {m['sequential']:.2f} | {m['beside']:.2f} "
                     f"| {m['sequential'] - m['beside']:.2f} | {(m['sequential'] - m['beside']) / m['o3d-k96']:.3f} "
                     f"| {r['max_deg']:.1e} |")
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(json.dumps(rows, indent=1))
    (out_dir / "overlap.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
