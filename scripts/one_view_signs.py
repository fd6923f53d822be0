"""BENCHMARKS.md section 4za: local sign errors of scans without a sensor, and their confidence.

For each mesh of ``--shapes`` / ``--names``, the virtual single view and merged scan of ``ocmg-o3d bench-scans``
(``--kinds``; no viewpoint, the mesh's frame, at most ``--max-points`` points, seed 0) is refined with
:func:`ocmg_o3d.refine_normals_array`, the confidence returned, then again without it. Without a sensor the global
sign of an open scan is a guess, so a point is counted *wrong* here when its sign is against the truth's on the
scan's majority side (the truth faces the camera): a local sign error, which a user sees as a patch turned the other
way. Per scan it prints whether the initialiser took the scan as one view, how many signs it turned toward the place
found (``turned``; ``-`` where the package has no such rule), the wrong points, whether the global sign is right, the
area under the ROC curve of ``1 - confidence`` for the wrong points (NaN when none), the seconds with and without
the confidence, then the totals. Run it with ``PYTHONPATH`` at another copy of the package to compare two.

Example (section 4za's rows; ~10 min on 2 cores per package)::

    python scripts/one_view_signs.py --shapes test --kinds view,merged --out out/one_view_signs.json
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="", help="comma-separated subset of shape names")
    ap.add_argument("--kinds", default="view", help="comma-separated: view, merged")
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    a = ap.parse_args(argv)

    import ocmg_o3d as oc
    from ocmg_o3d.eval.metrics import auroc
    from ocmg_o3d.eval.protocol import list_shapes
    from ocmg_o3d.eval.scan_bench import make_scans
    from ocmg_o3d.initializer import _initial_normals

    kinds = a.kinds.split(",")
    rows = []
    print("scan | points | one view | turned | wrong (local) | global sign right | AUROC | s with / without conf")
    for shape in list_shapes(a.shapes, names=a.names.split(",") if a.names else None):
        scans = make_scans(shape, merged=3, seed=a.seed, max_points=a.max_points)  # the bench's views (its seeds)
        for kind in kinds:
            s = scans[kind]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the guess's OrientationWarning
                o = _initial_normals(s.points, seed=a.seed)
                t0 = time.perf_counter()
                n, conf = oc.refine_normals_array(s.points, seed=a.seed)
                t1 = time.perf_counter()
                plain = oc.refine_normals_array(s.points, seed=a.seed, return_confidence=False)
                t2 = time.perf_counter()
            if not np.array_equal(n, plain):
                raise RuntimeError(f"{shape.name} {kind}: the confidence changed the normals")
            right = np.einsum("ij,ij->i", n, s.normals) > 0
            majority = right.mean() >= 0.5
            wrong = ~right if majority else right
            one = o.view is not None and bool(o.view[0])
            turned = o.view[1].get("turned") if one else None
            row = {"shape": shape.name, "kind": kind, "points": len(s.points), "orientation": o.info.orientation,
                   "one_view": one, "turned": turned, "wrong": int(wrong.sum()), "global_right": bool(majority),
                   "auroc": auroc(1.0 - conf, wrong), "conf_wrong": float(conf[wrong].mean()) if wrong.any()
                   else float("nan"), "conf_right": float(conf[~wrong].mean()),
                   "seconds_conf": t1 - t0, "seconds_plain": t2 - t1}
            rows.append(row)
            print(f"{shape.name} {kind} | {row['points']} | {'yes' if one else 'no'} | "
                  f"{'-' if turned is None else turned} | {row['wrong']} | {'yes' if majority else 'no'} | "
                  f"{row['auroc']:.3f} | {row['seconds_conf']:.1f} / {row['seconds_plain']:.1f}", flush=True)
    for kind in kinds:
        sel = [r for r in rows if r["kind"] == kind]
        ones = [r for r in sel if r["one_view"]]
        print(f"{kind}: {len(sel)} scans, {len(ones)} one view; wrong points {sum(r['wrong'] for r in sel)} "
              f"({sum(r['wrong'] for r in ones)} in one-view scans), global sign right "
              f"{sum(r['global_right'] for r in sel)} / {len(sel)}; seconds with / without the confidence "
              f"{sum(r['seconds_conf'] for r in sel):.1f} / {sum(r['seconds_plain'] for r in sel):.1f}")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
