"""BENCHMARKS.md section 4j: score Poisson checks of the refined normals' signs on noisy closed clouds.

    python scripts/refined_check_rules.py --shapes train --variants med,high --work runs/refined \\
        --out out/refined_check_train.json

For each cloud (100K points, protocol seed ``--seed``): the initial normals
(:func:`ocmg_o3d.estimate_initial_normals`, its defaults) and the network's
refinement of them without any check of its own (``refine_normals_array(...,
init=...)``), cached in ``--work``; then, for each setting
``SAMPLE/DEPTH/ITERATIONS`` of ``--settings``, the refined normals with the
signs of :func:`ocmg_o3d.poisson_check.poisson_signs` at that setting (in the
points' unit frame), optionally followed by the initialiser's sign repair
(``--repair``). Prints a table of the mean oriented RMSE per variant, how
many clouds end up worse than the initialiser by more than 1 deg and than
the plain refinement by more than 0.3 deg, and the seconds per check; writes
the rows. Not part of the product: it chose the setting of
:func:`ocmg_o3d.poisson_check.refined_signs`.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np


def _table(rows, keys, variants) -> str:
    lines = ["| setting | " + " | ".join(variants) + " | all | worse than init by > 1 deg (largest) | "
             "better than init by > 1 deg | worse than the refinement by > 0.3 deg (largest) | s / check |",
             "|---" * (len(variants) + 6) + "|"]
    for k in keys:
        per = [np.mean([r[k] for r in rows if r["variant"] == v]) for v in variants]
        d_init = np.array([r[k] - r["init"] for r in rows])
        d_ref = np.array([r[k] - r["refined"] for r in rows])
        sec = np.mean([r[k + " s"] for r in rows]) if k + " s" in rows[0] else float("nan")
        lines.append(f"| {k} | " + " | ".join(f"{x:.2f}" for x in per) + f" | {np.mean([r[k] for r in rows]):.2f} | "
                     f"{(d_init > 1).sum()} ({d_init.max():+.2f}) | {(d_init < -1).sum()} | "
                     f"{(d_ref > 0.3).sum()} ({d_ref.max():+.2f}) | {sec:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train", help="train | test | analytic | FOLDER[:split]")
    ap.add_argument("--names", default=None, help="comma-separated subset of shape names")
    ap.add_argument("--variants", default="med,high")
    ap.add_argument("--settings", default="20000/8/4,20000/8/1,20000/7/1,20000/6/1,10000/6/1",
                    help="comma-separated SAMPLE/DEPTH/ITERATIONS of the checks to score")
    ap.add_argument("--repair", action="store_true", help="also score each setting followed by the sign repair")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default="runs/refined", help="folder caching each cloud's initial and refined normals")
    ap.add_argument("--out", required=True, help="JSON file for the rows (a .md table is written beside it)")
    a = ap.parse_args(argv)

    from scipy.spatial import cKDTree

    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.initializer import estimate_initial_normals, repair_signs
    from ocmg_o3d.poisson_check import poisson_signs, unit_frame
    from ocmg_o3d.refine import refine_normals_array

    settings = [tuple(int(x) for x in s.split("/")) for s in a.settings.split(",")]
    variants = a.variants.split(",")
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    names = a.names.split(",") if a.names else None
    rows = []
    for shape in protocol.list_shapes(a.shapes, names=names):
        for s in protocol.make_variants(shape, variants, seed=a.seed):
            cache = work / f"{Path(a.shapes).name}_{s.shape}_{s.variant}.npz"
            if cache.is_file():
                d = np.load(cache)
                init, refined = d["init"].astype(np.float64), d["ocmg"].astype(np.float64)
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # open surfaces: the orientation warning
                    init = estimate_initial_normals(s.points, seed=a.seed)
                    refined = refine_normals_array(s.points, init=init, seed=a.seed, return_confidence=False)
                np.savez(cache, init=init.astype(np.float32), ocmg=refined.astype(np.float32))
            init /= np.linalg.norm(init, axis=1, keepdims=True)
            refined /= np.linalg.norm(refined, axis=1, keepdims=True)
            q = unit_frame(s.points)[0]
            tree = cKDTree(q)
            nb = tree.query(q, k=11)[1] if a.repair else None
            row = {"shape": s.shape, "variant": s.variant, "init": metrics.score(init, s).rmse_o,
                   "refined": metrics.score(refined, s).rmse_o}
            for n_sample, depth, iters in settings:
                key = f"{n_sample}/{depth}/{iters}"
                t0 = time.perf_counter()
                # min_against=1: any point against the first surface solves again, as when section 4j ran this
                signed = refined * poisson_signs(q, refined, n_sample=n_sample, depth=depth, max_iter=iters,
                                                 seed=a.seed, tree=tree, min_against=1)[:, None]
                row[key + " s"] = time.perf_counter() - t0
                row[key] = metrics.score(signed, s).rmse_o
                if a.repair:
                    row[key + " + repair"] = metrics.score(signed * repair_signs(q, signed, neighbors=nb)[:, None],
                                                           s).rmse_o
            rows.append(row)
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    keys = [k for k in rows[0] if k not in ("shape", "variant", "init") and not k.endswith(" s")]
    table = _table(rows, keys, variants)
    print(table)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))
    out.with_suffix(".md").write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
