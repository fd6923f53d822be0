"""BENCHMARKS.md section 4y: two ``ocmg-o3d bench-scans`` result files side by side, scan by scan, as a picture.

Reads the rows (``estimator``, ``kind``, ``shape``, ``rmse_u``) of one estimator from a reference file and a new
file and draws, per kind of scan, the unoriented RMSE of each scan in both, sorted by the change; prints how many
scans got better or worse by more than ``--tol`` degrees. Every scan of the new file must be in the reference.

Example (section 4y's picture)::

    python scripts/plot_scan_rows.py --reference benchmarks/scans/smallfits_ocmg_novp_results.json \
        --new benchmarks/one_view/novp_scan_results.json --labels "shipped,one-view rule" \
        --out benchmarks/one_view/novp_per_scan.png
"""
from __future__ import annotations

import argparse
import json


def _rows(path: str, estimator: str) -> dict:
    with open(path) as f:
        return {(r["kind"], r["shape"]): r["rmse_u"] for r in json.load(f) if r["estimator"] == estimator}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", required=True)
    ap.add_argument("--new", required=True)
    ap.add_argument("--estimator", default="ocmg")
    ap.add_argument("--labels", default="reference,new", help="two names, comma separated")
    ap.add_argument("--tol", type=float, default=0.05, help="degrees: a smaller change counts as none")
    ap.add_argument("--out", required=True, help="PNG file")
    a = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ref, new = _rows(a.reference, a.estimator), _rows(a.new, a.estimator)
    missing = sorted(set(new) - set(ref))
    if missing:
        raise SystemExit(f"{len(missing)} scans of --new are not in --reference, e.g. {missing[0]}")
    names = a.labels.split(",")
    if len(names) != 2:
        raise SystemExit(f"--labels needs two names, got {a.labels!r}")
    kinds = sorted({k for k, _ in new})
    fig, axes = plt.subplots(len(kinds), 1, figsize=(12, 3.6 * len(kinds)), squeeze=False)
    for ax, kind in zip(axes[:, 0], kinds):
        keys = sorted((k for k in new if k[0] == kind), key=lambda k: new[k] - ref[k])
        d = np.array([new[k] - ref[k] for k in keys])
        x = np.arange(len(keys))
        ax.bar(x - 0.2, [ref[k] for k in keys], 0.4, label=f"{names[0]} ({np.mean([ref[k] for k in keys]):.2f})")
        ax.bar(x + 0.2, [new[k] for k in keys], 0.4, label=f"{names[1]} ({np.mean([new[k] for k in keys]):.2f})")
        ax.set_xticks(x, [k[1] for k in keys], rotation=60, ha="right", fontsize=7)
        ax.set_ylabel("unoriented RMSE (deg)")
        better, worse = int((d < -a.tol).sum()), int((d > a.tol).sum())
        ax.set_title(f"{kind} ({len(keys)} scans): {better} better, {worse} worse by more than {a.tol} deg")
        ax.legend(fontsize=8)
        print(f"{kind}: {len(keys)} scans, mean {np.mean([ref[k] for k in keys]):.3f} -> "
              f"{np.mean([new[k] for k in keys]):.3f}, {better} better, {worse} worse (tol {a.tol})")
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
