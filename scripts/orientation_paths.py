"""BENCHMARKS.md section 7: which orientation rule the initialiser takes on each protocol cloud (no viewpoint).

    python scripts/orientation_paths.py --shapes test --out benchmarks/scans/orientation_paths_test.json

For every shape x variant (100K points, seed 0): ``InitInfo.orientation`` ("outward": every component
closed; "guess": open components, outward test as before this rule existed; "origin": the origin passed
as the sensor), the open points, isolated points and components. On clouds where no component is faced
to the origin the initialiser takes the same path as before the scan issue, so section 4's results hold.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="train | test | analytic | FOLDER[:split]")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/orientation_paths.json")
    a = ap.parse_args(argv)

    from collections import Counter

    from tqdm import tqdm

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import estimate_initial_normals

    rows = []
    shapes = protocol.list_shapes(a.shapes)
    for sh in tqdm(shapes, desc="shapes"):
        for s in protocol.make_variants(sh, protocol.VARIANTS, n_points=a.points, seed=a.seed):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the OrientationWarning of open shapes: recorded below
                t0 = time.perf_counter()
                _, info = estimate_initial_normals(s.points, return_info=True, seed=a.seed)
            rows.append({"shape": s.shape, "variant": s.variant, "orientation": info.orientation,
                         "open_points": info.open_points, "n_isolated": info.n_isolated,
                         "n_components": info.n_components, "seconds": time.perf_counter() - t0})
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rows, indent=1))
    print(dict(Counter(r["orientation"] for r in rows)), "isolated points:", sum(r["n_isolated"] for r in rows))
    for r in rows:
        if r["orientation"] != "outward":
            print(r["shape"], r["variant"], r["orientation"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
