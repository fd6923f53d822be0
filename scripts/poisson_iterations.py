"""BENCHMARKS.md section 5: cheaper iterations of the initialiser's Poisson sign check (an experiment).

    python scripts/poisson_iterations.py --shapes train --variants clean,low,stripe,gradient \\
        --configs d8i4,d7i4,d6i4,d8i2 --jobs 2 --out out/poisson_iterations.json

For each cloud (protocol clouds of ``--shapes``, 100K points, seed ``--seed``)
the initialiser with its defaults (:func:`ocmg_o3d.estimate_initial_normals`)
runs once per config ``dDiI[tT]``: the Poisson check's iterations after its
first solve at octree depth ``D`` (``iter_depth``), at most ``I`` of them
(``max_iter``; ``d8i0``: the votes against the first surface), and with ``tT``
at least ``T`` sample points against the first surface to iterate
(``min_against``; default :data:`ocmg_o3d.poisson_check.MIN_AGAINST`). The
first surface (the early stop's) and the last (the votes') stay at
:data:`ocmg_o3d.poisson_check.DEPTH`. Where no sample point is against the
first surface every config computes the same (only the iterations differ), so
only the first config runs there and the others' rows copy it (``"copied":
true``). Writes one row per cloud and config: oriented and unoriented RMSE,
the points the check reversed, the Poisson solves, the sample points the first
surface contradicts (``against_first``: votes below ``-MIN_VOTE``, what starts
the iterations), the check's and the initialiser's seconds (per core when
``--jobs`` > 1).
"""
from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path


def _config(text: str) -> tuple[int, int, int | None]:
    m = re.fullmatch(r"d(\d+)i(\d+)(?:t(\d+))?", text)
    if m is None:
        raise argparse.ArgumentTypeError(f"config {text!r}: expected dDiI or dDiItT, e.g. d7i4 or d8i4t1")
    return int(m.group(1)), int(m.group(2)), None if m.group(3) is None else int(m.group(3))


def _run_shape(shape, variants, configs, n_points, seed):
    from ocmg_o3d import poisson_check
    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.initializer import estimate_initial_normals

    solve, signs, step = poisson_check.poisson_mesh, poisson_check.poisson_signs, poisson_check.surface_step
    counts = {"solves": 0, "check_s": 0.0, "against_first": None}

    def counted_solve(*args, **kw):
        counts["solves"] += 1
        return solve(*args, **kw)

    def first_step(q, given, *args, **kw):
        out = step(q, given, *args, **kw)
        if counts["against_first"] is None and out[2] is not None:
            # sample points whose normal the first surface contradicts firmly: what starts the iterations
            counts["against_first"] = poisson_check.count_against(out[2], given)
        return out

    rows = []
    for sample in protocol.make_variants(shape, variants, n_points=n_points, seed=seed):
        first = None
        for name in configs:
            if first is not None and not first["against_first"]:
                rows.append({**first, "config": name, "copied": True})
                continue
            depth, max_iter, least = _config(name)
            more = {} if least is None else {"min_against": least}

            def checked(*args, _d=depth, _i=max_iter, _m=more, **kw):
                t0 = time.perf_counter()
                try:
                    return signs(*args, iter_depth=_d, max_iter=_i, **_m, **kw)
                finally:
                    counts["check_s"] += time.perf_counter() - t0

            counts.update(solves=0, check_s=0.0, against_first=None)
            poisson_check.poisson_mesh, poisson_check.poisson_signs = counted_solve, checked
            poisson_check.surface_step = first_step
            try:
                t0 = time.perf_counter()
                normals, info = estimate_initial_normals(sample.points, seed=seed, return_info=True)
                dt = time.perf_counter() - t0
            finally:
                poisson_check.poisson_mesh, poisson_check.poisson_signs = solve, signs
                poisson_check.surface_step = step
            sc = metrics.score(normals, sample).as_dict()
            row = {"shape": sample.shape, "variant": sample.variant, "config": name, "copied": False,
                   "rmse_o": sc["rmse_o"], "rmse_u": sc["rmse_u"], "reversed": int(info.poisson_points),
                   "solves": counts["solves"],
                   "against_first": counts["against_first"], "check_s": counts["check_s"], "seconds": dt}
            rows.append(row)
            if first is None:
                first = row
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="train")
    ap.add_argument("--names", default="", help="comma-separated shape names (default: all of --shapes)")
    ap.add_argument("--variants", default="clean,low,stripe,gradient")
    ap.add_argument("--configs", default="d8i4,d7i4,d6i4,d8i2",
                    help="comma-separated dDiI[tT]: iterations at depth D, at most I of them, from T sample points "
                         "against the first surface (default MIN_AGAINST); the first config is the reference")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="out/poisson_iterations.json")
    a = ap.parse_args(argv)

    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    import numpy as np
    from tqdm import tqdm

    from ocmg_o3d.eval import protocol

    configs = a.configs.split(",")
    for c in configs:
        _config(c)
    shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
    variants = a.variants.split(",")
    rows = []
    with ProcessPoolExecutor(max(1, a.jobs), mp_context=mp.get_context("spawn")) as ex:
        futs = [ex.submit(_run_shape, s, variants, configs, a.points, a.seed) for s in shapes]
        for f in tqdm(futs, desc="shapes"):
            rows += f.result()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=0))
    ref = {(r["shape"], r["variant"]): r for r in rows if r["config"] == configs[0]}
    iterating = sorted(k for k, r in ref.items() if r["solves"] > 1)
    print(f"{len(ref)} clouds; the check iterates on {len(iterating)} of them with {configs[0]}")
    print("| config | oriented, all | oriented, iterating | worse by > 0.1 / better by > 0.1 | solves | check s |")
    print("|---|---|---|---|---|---|")
    for c in configs:
        cr = {(r["shape"], r["variant"]): r for r in rows if r["config"] == c}
        d = np.array([cr[k]["rmse_o"] - ref[k]["rmse_o"] for k in iterating])
        it_mean = f"{np.mean([cr[k]['rmse_o'] for k in iterating]):.3f}" if iterating else "-"
        print(f"| {c} | {np.mean([r['rmse_o'] for r in cr.values()]):.3f} | "
              f"{it_mean} | {int((d > 0.1).sum())} / {int((d < -0.1).sum())} | "
              f"{sum(cr[k]['solves'] for k in iterating)} | {sum(cr[k]['check_s'] for k in iterating):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
