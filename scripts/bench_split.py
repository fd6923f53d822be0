"""BENCHMARKS.md section 8: peak RSS and seconds of ``ocmg_o3d.split_cloud`` on one file, in a fresh process.

    python scripts/bench_split.py out/dask_bench/torus_10000000.ply --work out/split_bench --tile-points 250000

Prints the tile count, seconds, and ``ru_maxrss`` before (imports) and after the split.
"""
from __future__ import annotations

import argparse
import resource
import shutil
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cloud", help="one cloud file (binary PLY, LAS/LAZ, ...)")
    ap.add_argument("--work", required=True, help="folder for the tiles (emptied first)")
    ap.add_argument("--tile-points", type=int, default=250_000)
    a = ap.parse_args(argv)
    import importlib

    from ocmg_o3d.distributed import split_cloud

    importlib.import_module("ocmg_o3d.cloud_io")  # imported by the client anyway

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    shutil.rmtree(a.work, ignore_errors=True)
    t0 = time.perf_counter()
    tiles = split_cloud(a.cloud, Path(a.work), tile_points=a.tile_points, progress=False)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    print(f"{a.cloud}: {len(tiles)} tiles in {dt:.1f} s; peak RSS {before:.3f} GB after imports, "
          f"{after:.3f} GB after the split")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
