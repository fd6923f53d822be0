"""BENCHMARKS.md section 4v: one estimator's benchmark rows against reference rows, cloud by cloud (issue 16).

Reads ``ocmg-o3d bench`` result files (lists of rows with ``estimator``, ``shape``, ``variant``, ``rmse_u``,
``rmse_o``) and prints, for the candidate rows: the unoriented and oriented average per variant, the ratios to
the reference estimators named, the med / high ratios to the initialiser, how many clouds are more than
``--worse-deg`` worse than the initialiser oriented, and how many clouds got better or worse than a previous
candidate. Every cloud of the candidate must have a row in each reference (else it stops, naming the cloud).
Files are read with :func:`ocmg_o3d.eval.bench.load_results` (a later file's row replaces an earlier one's).

Example (the test split, against section 4t's cells)::

    python scripts/compare_runs.py --new out/test_ft/results.json \
        --reference benchmarks/walls/test_split_cells.json --previous benchmarks/small_fits/test_split/results.json
"""
from __future__ import annotations

import argparse
import statistics

from ocmg_o3d.eval.bench import load_results, regressions
from ocmg_o3d.eval.protocol import VARIANTS


def _cells(rows: list[dict], estimator: str) -> dict[tuple[str, str], dict]:
    return {(r["shape"], r["variant"]): r for r in rows if r["estimator"] == estimator}


def _means(cells: dict, keys: list, field: str) -> dict[str, float]:
    by = {v: [cells[k][field] for k in keys if k[1] == v] for v in VARIANTS}
    res = {v: statistics.mean(x) for v, x in by.items() if x}
    res["avg"] = statistics.mean(cells[k][field] for k in keys)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--new", required=True, help="comma-separated result files of the candidate")
    ap.add_argument("--estimator", default="ocmg", help="the candidate's estimator name in --new")
    ap.add_argument("--reference", required=True, help="comma-separated result files holding init and peers")
    ap.add_argument("--init", default="init", help="the initialiser's estimator name in --reference")
    ap.add_argument("--best-k", default="o3d-pca112-mst10", help="Open3D PCA at its best single k (unoriented)")
    ap.add_argument("--mst", default="o3d-k96", help="Open3D PCA+MST for the oriented ratio")
    ap.add_argument("--previous", default="", help="result files of a previous candidate (same estimator name)")
    ap.add_argument("--worse-deg", type=float, default=1.0)
    a = ap.parse_args(argv)

    new_rows = [r for r in load_results(a.new.split(",")) if r["estimator"] == a.estimator]
    new = _cells(new_rows, a.estimator)
    if not new:
        raise SystemExit(f"no rows of estimator {a.estimator!r} in {a.new}")
    ref_rows = load_results(a.reference.split(","))
    keys = sorted(new)
    refs = {name: _cells(ref_rows, name) for name in (a.init, a.best_k, a.mst)}
    for name, cells in refs.items():
        missing = [k for k in keys if k not in cells]
        if missing:
            raise SystemExit(f"{len(missing)} clouds have no {name} row, e.g. {missing[0][0]}/{missing[0][1]}")
    table = {"new": new, **refs}
    if a.previous:
        prev = _cells(load_results(a.previous.split(",")), a.estimator)
        missing = [k for k in keys if k not in prev]
        if missing:
            raise SystemExit(f"{len(missing)} clouds have no previous row, e.g. {missing[0][0]}/{missing[0][1]}")
        table["previous"] = prev
    print(f"{len(keys)} clouds")
    for field in ("rmse_u", "rmse_o"):
        print(f"\n{field}: " + " | ".join(("row",) + VARIANTS + ("avg",)))
        for name, cells in table.items():
            m = _means(cells, keys, field)
            print(f"{name} | " + " | ".join(f"{m[v]:.3f}" for v in VARIANTS + ("avg",) if v in m))
    nu, no = _means(new, keys, "rmse_u"), _means(new, keys, "rmse_o")
    iu = _means(refs[a.init], keys, "rmse_u")
    print(f"\nunoriented avg / {a.best_k}: {nu['avg'] / _means(refs[a.best_k], keys, 'rmse_u')['avg']:.4f}")
    print(f"oriented avg / {a.mst}: {no['avg'] / _means(refs[a.mst], keys, 'rmse_o')['avg']:.4f}")
    for v in ("med", "high"):
        if v in nu:
            print(f"unoriented {v} / {a.init}: {nu[v] / iu[v]:.4f}")
    init_rows = [r for r in ref_rows if r["estimator"] == a.init]
    bad = regressions(new_rows + init_rows, a.estimator, a.init, tol=a.worse_deg)  # the worst first
    print(f"clouds more than {a.worse_deg} deg worse than {a.init} oriented: {len(bad)} of {len(keys)}")
    for shape, variant, mine, theirs in bad:
        print(f"  {shape}/{variant}: +{mine - theirs:.2f}")
    if a.previous:
        for field in ("rmse_u", "rmse_o"):
            d = [new[k][field] - prev[k][field] for k in keys]
            print(f"{field} against previous: better on {sum(x < 0 for x in d)}, worse on {sum(x > 0 for x in d)}, "
                  f"range {min(d):+.2f} to {max(d):+.2f}, mean {statistics.mean(d):+.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
