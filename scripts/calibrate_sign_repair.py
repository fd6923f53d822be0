"""BENCHMARKS.md section 1 (how the settings were chosen): measure the initialiser's sign repair on *train* shapes.

    python scripts/calibrate_sign_repair.py \\
        --names abc_00016513,armadillo,bamboo_pen,block,bunny,casting,cup,dragon,fandisk,kitten \\
        --out benchmarks/sign_repair_train.tsv

For every protocol variant of every shape (100K points, seed 0) runs
:func:`ocmg_o3d.estimate_initial_normals` with ``sign_repair=False`` and
``True`` and writes, per cloud, the noise statistic, whether the default
applies the repair (noise statistic at most the initialiser's threshold,
0.28), the oriented / unoriented RMSE of both and the points the repair
flipped. With
``--ungated`` the repair is forced on every cloud (the measurement the
threshold was chosen from).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", default="abc_00016513,armadillo,bamboo_pen,block,bunny,casting,cup,dragon,fandisk,kitten")
    ap.add_argument("--variants", default="clean,low,med,high,stripe,gradient")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ungated", action="store_true", help="apply the repair whatever the noise statistic")
    ap.add_argument("--out", default="out/sign_repair_train.tsv")
    a = ap.parse_args(argv)

    from tqdm import tqdm

    from ocmg_o3d import initializer
    from ocmg_o3d.eval import metrics, protocol

    threshold = initializer._REPAIR_MAX_NOISE
    if a.ungated:
        initializer._REPAIR_MAX_NOISE = float("inf")  # this process only: the measurement behind the threshold
    shapes = protocol.list_shapes("train", names=a.names.split(","))
    variants = a.variants.split(",")
    lines = ["shape\tvariant\tnoise_stat\tapplied\trmse_o_off\trmse_o_on\trmse_u_off\trmse_u_on\trepaired_points"
             "\tseconds_off\tseconds_on"]
    off_all, on_all = [], []
    with tqdm(total=len(shapes) * len(variants), desc="sign repair") as bar:
        for shape in shapes:
            for s in protocol.make_variants(shape, variants, n_points=a.points, seed=a.seed):
                res = {}
                for repair in (False, True):
                    t0 = time.perf_counter()
                    n, info = initializer.estimate_initial_normals(s.points, sign_repair=repair, poisson_signs=False, seed=a.seed,
                                                                   return_info=True)
                    res[repair] = (metrics.score(n, s), info, time.perf_counter() - t0)
                (off, _, t_off), (on, info, t_on) = res[False], res[True]
                applied = info.noise_statistic <= threshold  # by default (with --ungated it ran anyway)
                lines.append(f"{s.shape}\t{s.variant}\t{info.noise_statistic:.4f}\t{int(applied)}\t{off.rmse_o:.2f}"
                             f"\t{on.rmse_o:.2f}\t{off.rmse_u:.2f}\t{on.rmse_u:.2f}\t{info.repaired_points}"
                             f"\t{t_off:.2f}\t{t_on:.2f}")
                off_all.append(off.rmse_o)
                on_all.append(on.rmse_o)
                bar.update()
    off_all, on_all = np.array(off_all), np.array(on_all)
    summary = (f"# {len(off_all)} clouds: mean oriented RMSE {off_all.mean():.2f} (off) -> {on_all.mean():.2f} (on); "
               f"better by > 1 deg: {(on_all < off_all - 1).sum()}, worse by > 1 deg: {(on_all > off_all + 1).sum()}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines + [summary]) + "\n")
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
