"""BENCHMARKS.md section 7 (spinning LiDAR): the scanline test of ``initializer.widen_k`` on every kind of cloud.

For each cloud, at the ``k`` that ``choose_k`` gives it: the share of its neighbourhoods that lie along a line
(``neighbourhood_spread`` below 0.2; more than 0.015 is a cloud with scanlines), their median spread and
``widen_k``'s verdict (sparse scanlines, whose normals the refiner keeps: more than twice ``k`` needed).
Clouds: the split's six variants of every mesh (``--split``, 100K points), the virtual depth-camera scans of
``ocmg-o3d bench-scans`` (view, frame, merged; at most 50K points as there), the simulated LiDAR sweeps (vlp16,
os64, one or three merged), a terrestrial scanner's station (tls) and the real frames of ``--real`` (NaN pixels
dropped, 100K points drawn). Also, per cloud, ``initializer.origin_sampling`` (spacing that grows with the range
from the origin, which drops the field-of-view check as scanlines do). Writes one JSON row per cloud and prints,
per group, the range of each statistic.

    python scripts/scanline_gate.py --real ../shared/data/scans --out benchmarks/scans_lidar/gate.json
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="test")
    ap.add_argument("--real", default="", help="folder of real frames (.pcd)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="JSON file")
    a = ap.parse_args(argv)

    import numpy as np
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    from ocmg_o3d.cloud_io import read_cloud
    from ocmg_o3d.eval import protocol, scan_bench
    from ocmg_o3d.initializer import choose_k, neighbourhood_spread, noise_statistic, origin_sampling, widen_k

    rows = []

    def add(group, name, points):
        uq = np.unique(points, axis=0)
        tree = cKDTree(uq)
        k = choose_k(noise_statistic(uq, seed=a.seed), len(uq))
        sp = neighbourhood_spread(uq, k, seed=a.seed, tree=tree)
        wk, lines, sparse = widen_k(uq, k, seed=a.seed, tree=tree)
        sampled, st = origin_sampling(uq, tree.query(uq, k=2, workers=-1)[0][:, 1])
        rows.append({"group": group, "cloud": name, "n_points": len(uq), "k": k, "line_share": float((sp < 0.2).mean()),
                     "median_spread": float(np.median(sp)), "widened_k": wk, "scanlines": lines, "sparse": sparse,
                     "range_spread": st["range_spread"], "spacing_ratio": st["ratio"], "origin_sampled": sampled})

    shapes = protocol.list_shapes(a.split)
    for shape in tqdm(shapes, desc="split and virtual scans"):
        for s in protocol.make_variants(shape, seed=a.seed):
            add(f"{a.split} split", f"{shape.name} {s.variant}", s.points)
        sc = scan_bench.make_scans(shape, seed=a.seed, max_points=50_000,
                                   kinds=scan_bench.KINDS + scan_bench.LIDAR_KINDS)
        for kind, s in sc.items():
            add(kind if kind in scan_bench.LIDAR_KINDS else "virtual depth-camera scans", f"{shape.name} {kind}",
                s.points)
    for f in sorted(Path(a.real).glob("*.pcd")) if a.real else []:
        p = read_cloud(f, invalid="drop").point.positions.numpy().astype(np.float64)
        if len(p) > 100_000:
            p = p[np.sort(np.random.default_rng(a.seed).choice(len(p), 100_000, replace=False))]
        add("real frames", f.name, p)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))
    for g in dict.fromkeys(r["group"] for r in rows):
        rg = [r for r in rows if r["group"] == g]
        print(f"{g}: {len(rg)} clouds, line-like share {min(r['line_share'] for r in rg):.4f}-"
              f"{max(r['line_share'] for r in rg):.4f}, median spread {min(r['median_spread'] for r in rg):.3f}-"
              f"{max(r['median_spread'] for r in rg):.3f}, scanlines {sum(r['scanlines'] for r in rg)}, "
              f"sparse {sum(r['sparse'] for r in rg)}, k {min(r['widened_k'] for r in rg)}-"
              f"{max(r['widened_k'] for r in rg)}; range spread {min(r['range_spread'] for r in rg):.3f}-"
              f"{max(r['range_spread'] for r in rg):.3f}, spacing ratio {min(r['spacing_ratio'] for r in rg):.3f}-"
              f"{max(r['spacing_ratio'] for r in rg):.3f}, sampled from the origin "
              f"{sum(r['origin_sampled'] for r in rg)}")
    print("wrote", a.out)


if __name__ == "__main__":
    main()
