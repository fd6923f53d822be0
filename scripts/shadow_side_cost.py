"""BENCHMARKS.md section 4zc: the shadow rule's verdicts and seconds on every sensorless one-view cloud at hand.

For each mesh of ``--shapes`` (default: the train and test splits), the virtual single view of ``ocmg-o3d
bench-scans`` (no viewpoint, the mesh's frame, at most ``--max-points`` points, seed 0), and with ``--real DIR`` the
real frames of DIR (NaN points dropped, 100K drawn, moved by ``--shift`` metres so that the origin no longer passes
as their sensor), runs the initialiser once and writes, per cloud: whether it passed as one view, the two sides'
hole scores and the shadow rule's verdict (:func:`ocmg_o3d.initializer._shadow_side`), whether the global sign came
out right (virtual views: most points agree with the truth), the seconds of the initialiser and of the rule in it,
and a digest of the initial normals. Run it with ``PYTHONPATH`` at two copies of the package and give both files
to ``--compare``: it prints which clouds' normals differ, the verdicts, the band of margins that keeps every verdict,
and the seconds.

Example (section 4zc's rows; about 3 min on 2 cores per package)::

    PYTHONPATH=/tmp/before python scripts/shadow_side_cost.py --real ../shared/data/scans --out out/shadow_before.json
    python scripts/shadow_side_cost.py --real ../shared/data/scans --out out/shadow_after.json
    python scripts/shadow_side_cost.py --compare out/shadow_before.json,out/shadow_after.json
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import time
import warnings
from pathlib import Path

import numpy as np


def _clouds(a):
    from ocmg_o3d.cloud_io import read_cloud
    from ocmg_o3d.eval.protocol import list_shapes
    from ocmg_o3d.eval.scan_bench import make_scans

    for split in [s for s in a.shapes.split(",") if s]:
        for shape in list_shapes(split):
            s = make_scans(shape, merged=3, seed=a.seed, max_points=a.max_points)["view"]  # the bench's view
            yield f"{split}/{shape.name}", s.points, s.normals
    if a.real:
        shift = np.array([float(x) for x in a.shift.split(",")])
        for f in sorted(Path(a.real).glob("*.pcd")):
            p = read_cloud(f, invalid="drop").point.positions.numpy().astype(np.float64)
            if len(p) > 100_000:
                p = p[np.sort(np.random.default_rng(a.seed).choice(len(p), 100_000, replace=False))]
            yield f"real/{f.name}", p + shift, None


def _run(a) -> list[dict]:
    from ocmg_o3d import initializer

    spent = []
    rule = initializer._shadow_side

    def timed(*args, **kw):
        t0 = time.perf_counter()
        try:
            return rule(*args, **kw)
        finally:
            spent.append(time.perf_counter() - t0)

    initializer._shadow_side = timed
    rows = []
    try:
        for name, p, truth in _clouds(a):
            spent.clear()
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the guess's OrientationWarning
                o = initializer._initial_normals(p, seed=a.seed)
            row = {"name": name, "points": len(p), "one_view": o.view is not None and bool(o.view[0]),
                   "seconds": time.perf_counter() - t0, "seconds_rule": sum(spent),
                   "digest": hashlib.sha1(np.ascontiguousarray(o.normals).tobytes()).hexdigest()[:16]}
            if row["one_view"]:
                v = o.view[1]
                row.update(holes=v["holes"], holes_other=v["holes_other"], flip=v["flip"])
            if truth is not None:
                row["global_right"] = bool(np.mean(np.einsum("ij,ij->i", o.normals, truth) > 0) > 0.5)
            rows.append(row)
            print(row, flush=True)
    finally:
        initializer._shadow_side = rule
    return rows


def _band(rows: list[dict]) -> tuple[float, float]:
    """The ratios holes / holes_other that the margin must lie between: the largest among the views kept and
    the smallest among those turned (the margin is a factor: turned when holes > margin x holes_other)."""
    r = [(x["holes"] / x["holes_other"], x["flip"]) for x in rows if x["one_view"]
         and math.isfinite(x["holes_other"]) and x["holes_other"] > 0]
    return max([q for q, f in r if not f], default=0.0), min([q for q, f in r if f], default=math.inf)


def _compare(files: list[str]) -> None:
    a, b = (json.loads(Path(f).read_text()) for f in files)
    if [r["name"] for r in a] != [r["name"] for r in b]:
        raise SystemExit("the two files are not of the same clouds")
    differ = [x["name"] for x, y in zip(a, b) if x["digest"] != y["digest"]]
    verdicts = [x["name"] for x, y in zip(a, b) if x.get("flip") != y.get("flip")]
    ones = [i for i, x in enumerate(a) if x["one_view"]]
    change = [abs(y[k] / x[k] - 1.0) for i in ones for x, y in [(a[i], b[i])] for k in ("holes", "holes_other")
              if math.isfinite(x[k]) and x[k] > 0 and math.isfinite(y[k])]
    print(f"{len(a)} clouds, {len(ones)} one view; initial normals differ on {len(differ)} {differ}; "
          f"verdicts differ on {len(verdicts)} {verdicts}")
    if change:
        print(f"hole scores' relative change: median {np.median(change):.4f}, max {max(change):.4f}")
    for f, rows in zip(files, (a, b)):
        lo, hi = _band(rows)
        split = {}
        for r in rows:
            if "global_right" in r:
                k = r["name"].split("/")[0]
                split.setdefault(k, []).append(r["global_right"])
        print(f"{f}: margins between {lo:.4f} and {hi:.4f} keep its verdicts; global sign right "
              + ", ".join(f"{k} {sum(v)} / {len(v)}" for k, v in split.items())
              + f"; seconds of the rule {sum(r['seconds_rule'] for r in rows):.1f}, of the initialiser on the "
              f"one-view clouds {sum(r['seconds'] for r in rows if r['one_view']):.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train,test", help="comma-separated splits")
    ap.add_argument("--real", default=None, help="folder of real frames (PCD), moved by --shift")
    ap.add_argument("--shift", default="100,-50,20", help="metres, x,y,z")
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    ap.add_argument("--compare", default=None, help="two JSON files of this script, comma-separated")
    a = ap.parse_args(argv)
    if a.compare:
        files = a.compare.split(",")
        if len(files) != 2:
            raise SystemExit(f"--compare takes two files, got {len(files)}")
        _compare(files)
        return 0
    rows = _run(a)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
