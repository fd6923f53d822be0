"""BENCHMARKS.md section 4k: how the default path orients each cloud of a protocol split (no sensor given).

For every cloud (100K points, seed 0, all six variants), the initialiser as
``refine_normals`` runs it (isolated points left out, Poisson checks on) and
records its orientation rule (``outward``, ``origin``, ``guess``), the points
a sensor decides (``sensed``: those that take the scan-trained selector) and
the points on open components.

    python scripts/split_orientations.py --shapes test --part 0 --parts 2 --out out/orient0.json
"""
from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--part", type=int, default=0, help="this process takes every --parts-th shape from --part")
    ap.add_argument("--parts", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import _initial_normals, isolated_points

    warnings.simplefilter("ignore")  # open clouds warn that their sign is a guess: recorded below instead
    rows = []
    for i, shape in enumerate(protocol.list_shapes(a.shapes)):
        if i % a.parts != a.part:
            continue
        for s in protocol.make_variants(shape, protocol.VARIANTS, n_points=a.points, seed=a.seed):
            keep = ~isolated_points(s.points)
            o = _initial_normals(s.points[keep], seed=a.seed, drop_isolated=False, poisson_signs=True)
            sensed = 0 if o.rays is None else int(o.rays.any(axis=1).sum())
            rows.append({"shape": s.shape, "variant": s.variant, "orientation": o.info.orientation,
                         "sensed": sensed, "open_points": o.info.open_points})
            print(json.dumps(rows[-1]), flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(rows, indent=0))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
