"""BENCHMARKS.md section 7 (spinning LiDAR): simulated sweeps refined whole and in tiles (``max_tile_points``).

A LiDAR map larger than ``refine_normals``' ``max_tile_points`` (default 500,000) is refined tile by tile, each
tile deciding its scanlines, its ``k`` and, without a viewpoint, whether the origin is its sensor; the tiles' signs
are then stitched. This runs the sweeps of ``ocmg-o3d bench-scans`` (``--kinds``, the first ``--limit`` meshes of
``--shapes``) through the default ``refine_normals_array`` twice, whole and with ``max_tile_points`` = a
``--parts``-th of the sweep (at least 1000), each without and with its sensors, and scores them as
``bench-scans`` does. Writes one JSON row per run (``--out`` + ``.json``) and a table of the means (``.md``).

    python scripts/lidar_tiles.py --limit 4 --parts 4 --out benchmarks/scans_lidar/tiles
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

KINDS = "vlp16,os64,vlp16-merged,os64-merged"


def _table(rows: list[dict], kinds: list[str]) -> str:
    def mean(rs, key):
        return sum(r[key] for r in rs) / len(rs)

    lines = ["| kind | estimator | whole: unoriented / oriented RMSE / facing % / s | in tiles: the same | sweeps |",
             "|---|---|---|---|---|"]
    for kind in kinds:
        for est in ("ocmg", "ocmg-vp"):
            cells = [[r for r in rows if r["kind"] == kind and r["estimator"] == est
                      and (r["tile"] is not None) == tiled] for tiled in (False, True)]
            if not cells[0]:
                continue
            txt = [f"{mean(rs, 'rmse_u'):.2f} / {mean(rs, 'rmse_o'):.2f} / {mean(rs, 'facing'):.2f} / "
                   f"{mean(rs, 'seconds'):.1f}" for rs in cells]
            lines.append(f"| {kind} | {est} | {txt[0]} | {txt[1]} | {len(cells[0])} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--limit", type=int, default=4, help="the first LIMIT meshes of the split")
    ap.add_argument("--kinds", default=KINDS)
    ap.add_argument("--parts", type=int, default=4, help="max_tile_points = the sweep's points / PARTS")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="output path without extension (.json and .md are written)")
    a = ap.parse_args(argv)

    import numpy as np

    from ocmg_o3d.eval import protocol, scan_bench
    from ocmg_o3d.refine import refine_normals_array

    kinds = a.kinds.split(",")
    bad = sorted(set(kinds) - set(scan_bench.LIDAR_KINDS))
    if bad:
        ap.error(f"--kinds: {bad} are not LiDAR kinds ({', '.join(scan_bench.LIDAR_KINDS)})")
    if a.parts < 2:
        ap.error("--parts must be at least 2")
    rows = []
    for shape in protocol.list_shapes(a.shapes)[:a.limit]:
        for kind, scan in scan_bench.make_scans(shape, kinds=kinds, seed=a.seed).items():
            single = bool(np.allclose(scan.sensors, scan.sensors[0]))
            for vp in (None, scan.sensors[0] if single else scan.sensors):
                for tile in (None, max(1000, len(scan.points) // a.parts)):
                    t = time.perf_counter()
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")  # OrientationWarning: the rows measure the guess
                        n = refine_normals_array(scan.points, viewpoint=vp, max_tile_points=tile, seed=a.seed,
                                                 return_confidence=False, progress=False)
                    row = scan_bench._score("ocmg" if vp is None else "ocmg-vp", kind, shape.name, n, scan,
                                            time.perf_counter() - t)
                    row["tile"] = tile
                    rows.append(row)
                    print(f"{shape.name} {kind} {row['estimator']} tile={tile}: {row['rmse_u']:.2f} / "
                          f"{row['rmse_o']:.2f} deg, {row['facing']:.2f} % facing, {row['seconds']:.1f} s",
                          flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1))
    out.with_suffix(".md").write_text(_table(rows, kinds))
    print(_table(rows, kinds))


if __name__ == "__main__":
    main()
