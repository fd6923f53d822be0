"""BENCHMARKS.md section 4m: models scored end to end on virtual scans of held-apart train meshes, with the sensor.

    python scripts/validate_scans.py --models runs/eval/prev_default.safetensors,shipped --out out/vs.json
    python scripts/validate_scans.py --models shipped --cut 5000,2000 --merged 0 --out out/vs_cut.json

For every held-apart mesh, ``--views`` single depth-camera frames and
``--merged`` merged scans of three frames (:mod:`ocmg_o3d.eval.scans`: the scan
benchmark's camera and Kinect noise, positions from a stream of their own, not
the benchmark's and not the training scans'), at most ``--max-points`` points,
or cut to each size of ``--cut``. The initialiser runs once per scan with each
point's sensor (:func:`ocmg_o3d.estimate_initial_normals`); every model then runs
as ``refine_normals`` does with that viewpoint. The ``selector`` row is the first
model's scan selector alone on the same normals, each turned to face its sensor, at
every size (``refine_normals`` applies it from :data:`ocmg_o3d.net.scales.MIN_SCAN_POINTS`
or ``MIN_POINTS``).
Cells: RMSE (degrees) over every point of the scan against the hit faces' normals,
unoriented and oriented, averaged over the scans of each kind and size.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

#: The positions' stream (``numpy.random.default_rng([mesh seed, STREAM])``).
STREAM = 0x7A11D


def _errors(n, g) -> tuple[float, float]:
    from ocmg_o3d.eval.metrics import angle_errors, rmse

    return rmse(angle_errors(n, g, oriented=False)), rmse(angle_errors(n, g, oriented=True))


def _scans(a):
    """Yield ``(shape, kind, size, points, sensors, truth)`` per scan and size of ``--cut`` (``size`` 0: not
    cut, at most ``--max-points``)."""
    import numpy as np

    from ocmg_o3d.eval import protocol, scans

    for shape in protocol.list_shapes("train", names=a.names.split(",")):
        v, f = shape.arrays()
        base = protocol.shape_seed(shape.name, a.seed) % (2 ** 31)
        pos = scans.view_positions(a.views + 3 * a.merged, np.random.default_rng([base, STREAM]))
        jobs = [(f"view{i}", pos[i:i + 1]) for i in range(a.views)]
        jobs += [(f"merged{i}", pos[a.views + 3 * i: a.views + 3 * i + 3]) for i in range(a.merged)]
        for j, (kind, where) in enumerate(jobs):
            s = scans.merged_scan(v, f, where, seed=(base + 7919 * (j + 1)) % (2 ** 31), name=shape.name)
            for size in [int(x) for x in a.cut.split(",")] if a.cut else [0]:
                n = size or a.max_points
                if size and len(s.points) < size:
                    continue
                idx = np.arange(len(s.points))
                if len(idx) > n:
                    idx = np.sort(np.random.default_rng([base, j]).choice(len(idx), n, replace=False))
                yield shape.name, kind, size, s.points[idx], s.sensors[idx], s.normals[idx]


def _run(a) -> list[dict]:
    import numpy as np
    import torch
    from tqdm import tqdm

    from ocmg_o3d.initializer import estimate_initial_normals
    from ocmg_o3d.net.patches import prepared_cloud
    from ocmg_o3d.net.scales import select_scales
    from ocmg_o3d.refine import _resolve_model, refine_normals_array
    from ocmg_o3d.viewpoint import face

    torch.set_num_threads(a.threads)
    names = a.models.split(",")
    models = [_resolve_model(None if m == "shipped" else m) for m in names]
    first = models[0]
    if first.scan_scale_selector is None:
        raise SystemExit(f"{names[0]} has no scan selector for the selector row")
    rows = []
    for shape, kind, size, pts, sens, g in tqdm(list(_scans(a)), desc="scans", disable=a.no_progress):
        t0 = time.time()
        init = estimate_initial_normals(pts, viewpoint=sens, seed=a.seed)
        row = {"shape": shape, "kind": kind, "size": size, "points": len(pts), "init": _errors(init, g)}
        c = prepared_cloud(pts, init)
        sel = select_scales(c.points, init, first.scale_selector, seed=a.seed, tree=c.tree,
                            scan_selector=first.scan_scale_selector, sensed=np.ones(len(pts), bool))
        row["selector"] = _errors(face(sel, sens - pts), g)
        for name, m in zip(names, models):
            row[name] = _errors(refine_normals_array(pts, viewpoint=sens, init=init, model=m, seed=a.seed,
                                                     return_confidence=False), g)
        row["seconds"] = round(time.time() - t0, 1)
        rows.append(row)
    return rows


def _table(rows: list[dict]) -> str:
    import numpy as np

    cols = [k for k in rows[0] if k not in ("shape", "kind", "size", "points", "seconds")]
    ref = next(c for c in cols if c not in ("init", "selector"))  # the first model
    out = []
    for kind, size in sorted({(r["kind"].rstrip("0123456789"), r["size"]) for r in rows}):
        sel = [r for r in rows if r["kind"].rstrip("0123456789") == kind and r["size"] == size]
        label = f"{kind}, cut to {size} points" if size else kind
        out += [f"\n**{label}** ({len(sel)} scans)\n", "| | unoriented | / init | oriented | / init | "
                f"unoriented better / worse than {ref} by > 0.05 |", "|---|---|---|---|---|---|"]
        init = np.mean([r["init"] for r in sel], axis=0)
        for c in cols:
            m = np.mean([r[c] for r in sel], axis=0)
            d = np.array([r[c][0] - r[ref][0] for r in sel])
            cmp = f"{(d < -0.05).sum()} / {(d > 0.05).sum()}" if c != ref else "-"
            out.append(f"| {c} | {m[0]:.3f} | {m[0] / init[0]:.4f} | {m[1]:.3f} | {m[1] / init[1]:.4f} | {cmp} |")
    shapes = sorted({r["shape"] for r in rows})
    out.append(f"\nMeshes: {', '.join(shapes)}")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="shipped", help="comma-separated: shipped, a shipped name or a weights file")
    ap.add_argument("--names", default="benchy3d,casting,feline,skull",
                    help="held-apart train meshes (ocmg-o3d train's default)")
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--merged", type=int, default=2)
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--cut", default=None, help="comma-separated sizes: score each scan cut to each (instead)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="JSON of the per-scan rows")
    ap.add_argument("--from-json", default=None, help="print the table of an earlier run's rows")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.from_json:
        rows = json.loads(Path(a.from_json).read_text())
    else:
        warnings.simplefilter("ignore")
        rows = _run(a)
        if a.out:
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")
    print(_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
