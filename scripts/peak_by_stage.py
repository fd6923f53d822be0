"""BENCHMARKS.md section 6: which stage of ``refine_normals_array`` raises the peak resident memory.

    python scripts/peak_by_stage.py --points 1000000 --out benchmarks/peak_by_stage.json

Wraps the initialiser's, the scale selector's, the patches' and the tiling's main functions and records, for
each call that raised the process's high-water mark (``ru_maxrss``, the peak resident size) by more
than 5 MB, the mark before and after. Nested calls each record their own rise, so the innermost function
named is the one that allocated. One fresh process; the cloud is generated first (its memory included).
"""

from __future__ import annotations

import argparse
import functools
import json
import resource
import sys
import time
from pathlib import Path


def _hwm_gb() -> float:
    """The process's peak resident size so far, GB (``ru_maxrss``, in KB on Linux, as the other scripts read it)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="torus_analytic", help="a built-in analytic shape (exact normals)")
    ap.add_argument("--variant", default="low", help="a protocol variant: clean, low, med, high, stripe, gradient")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--tile", default="500000", help="max_tile_points ('none': never tile)")
    ap.add_argument("--min-rise-gb", type=float, default=0.005)
    ap.add_argument("--out", type=Path, default=None, help="also write the records as JSON")
    a = ap.parse_args(argv)

    import ocmg_o3d.initializer as init_mod
    import ocmg_o3d.net.patches as patches
    import ocmg_o3d.net.scales as scales
    import ocmg_o3d.refine as refine
    import ocmg_o3d.tiling as tiling
    from ocmg_o3d.eval import protocol

    records = []

    def wrap(mod, name):
        f = getattr(mod, name)

        @functools.wraps(f)
        def g(*args, **kwargs):
            h0, t0 = _hwm_gb(), time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                h1 = _hwm_gb()
                if h1 > h0 + a.min_rise_gb:
                    records.append({"function": f"{mod.__name__}.{name}", "hwm_before_gb": round(h0, 3),
                                    "hwm_after_gb": round(h1, 3), "seconds": round(time.perf_counter() - t0, 2)})
        setattr(mod, name, g)

    for mod, names in [(init_mod, ["closed_points", "_initial_normals", "_pca_o3d", "_pca_o3d_released",
                                   "_orient_o3d", "repair_signs", "_sign_regions", "_wall_neighbors", "_isolated"]),
                       (scales, ["select_scales", "multiscale_fits"]),
                       (patches, ["prepare_cloud", "prepared_cloud", "build_batch"]),
                       (tiling, ["make_tiles", "patch_margin"]), (refine, ["_refine_cloud"])]:
        for name in names:
            wrap(mod, name)

    start = _hwm_gb()
    (s,) = protocol.make_variants(a.shape, (a.variant,), n_points=a.points, seed=0)
    generated = _hwm_gb()
    refine.refine_normals_array(s.points, max_tile_points=None if a.tile == "none" else int(a.tile))
    result = {"shape": a.shape, "variant": a.variant, "points": a.points, "tile": a.tile,
              "hwm_after_imports_gb": round(start, 3), "hwm_after_generation_gb": round(generated, 3),
              "hwm_end_gb": round(_hwm_gb(), 3), "rises": records}
    for r in records:
        print(f"{r['function']:40s} {r['hwm_before_gb']:.3f} -> {r['hwm_after_gb']:.3f} GB  ({r['seconds']} s)")
    print(f"peak {result['hwm_end_gb']:.3f} GB (after imports {start:.3f}, after generating the cloud {generated:.3f})")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
