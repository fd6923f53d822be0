"""BENCHMARKS.md section 7: compare two models' ``ocmg-vp`` rows of the scan benchmark (fine-tuning on scans).

    python scripts/compare_scan_models.py --new out/scansFT/scan_results.json \
        --old benchmarks/scans/scan_results.json --check out/scansOLDcheck/scan_results.json \
        --out benchmarks/scans/finetune.md

``--new`` holds the new model's ``ocmg-vp`` rows (and ``init-vp`` / ``o3d-k60`` of the same run);
``--old`` the earlier model's; ``--check`` rows re-run now with the earlier model, which must match
``--old`` (so that the stored rows stand for today's code). Per kind: mean unoriented / oriented RMSE over
the scans, the ratios the issue's bars use, and per-scan counts.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _rows(path, estimator, kind):
    return {r["shape"]: r for r in json.loads(Path(path).read_text())
            if r["estimator"] == estimator and r["kind"] == kind}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--new", required=True)
    ap.add_argument("--old", required=True)
    ap.add_argument("--check", default="")
    ap.add_argument("--kinds", default="view,merged")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    lines = []
    if a.check:
        worst = 0.0
        n = 0
        for kind in a.kinds.split(","):
            old, chk = _rows(a.old, "ocmg-vp", kind), _rows(a.check, "ocmg-vp", kind)
            for shape, r in chk.items():
                worst = max(worst, abs(r["rmse_u"] - old[shape]["rmse_u"]), abs(r["rmse_o"] - old[shape]["rmse_o"]))
                n += 1
        lines += [f"Check: {n} scans re-run with the earlier model today differ from its stored rows by at most "
                  f"{worst:.2e} deg (RMSE).", ""]
    lines += ["| kind (scans) | init-vp | o3d-k60 | ocmg-vp earlier model | ocmg-vp new model | new / init | "
              "earlier / init | new / o3d-k60 | oriented: init-vp / earlier / new | new better than earlier | "
              "new worse than init by > 1 deg | s / scan new (earlier) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in a.kinds.split(","):
        new, old = _rows(a.new, "ocmg-vp", kind), _rows(a.old, "ocmg-vp", kind)
        init, o3d = _rows(a.new, "init-vp", kind), _rows(a.new, "o3d-k60", kind)
        shapes = sorted(new)
        m = {name: float(np.mean([rows[s]["rmse_u"] for s in shapes]))
             for name, rows in (("init", init), ("o3d", o3d), ("old", old), ("new", new))}
        mo = {name: float(np.mean([rows[s]["rmse_o"] for s in shapes]))
              for name, rows in (("init", init), ("old", old), ("new", new))}
        better = sum(new[s]["rmse_u"] < old[s]["rmse_u"] for s in shapes)
        worse = sum(new[s]["rmse_u"] > init[s]["rmse_u"] + 1.0 for s in shapes)
        sec = (np.mean([new[s]["seconds"] for s in shapes]), np.mean([old[s]["seconds"] for s in shapes]))
        lines.append(f"| {kind} ({len(shapes)}) | {m['init']:.2f} | {m['o3d']:.2f} | {m['old']:.2f} | {m['new']:.2f} | "
                     f"{m['new'] / m['init']:.3f} | {m['old'] / m['init']:.3f} | {m['new'] / m['o3d']:.3f} | "
                     f"{mo['init']:.2f} / {mo['old']:.2f} / {mo['new']:.2f} | {better} / {len(shapes)} | {worse} | "
                     f"{sec[0]:.1f} ({sec[1]:.1f}) |")
    lines += ["", "Unoriented / oriented RMSE in degrees against the hit faces' normals, mean over the scans of "
              "each scan's RMSE."]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
