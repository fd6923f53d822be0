"""BENCHMARKS.md section 2: OCMG-Net speed on this machine, per configuration, against Open3D PCA+MST in the same run.

Forward time per query point and projected seconds per 100K points for each configuration, training
throughput, patch-building cost, and Open3D PCA+MST (k=30) on 100K points timed in the same run as the
reference.

    python scripts/bench_network.py --out out/network_speed.md
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from ocmg_o3d.eval import protocol
from ocmg_o3d.eval.bench import get_estimator
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.net.losses import total_loss
from ocmg_o3d.net.network import CPU, PAPER, OCMGNet, count_parameters
from ocmg_o3d.net.patches import build_batch, prepare_cloud


def timed(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="-")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--train-steps", type=int, default=10)
    a = ap.parse_args(argv)
    s = next(protocol.make_variants("cube_analytic_smooth", ("med",), n_points=100_000))
    o3d30 = get_estimator("o3d-k30")
    t_o3d = timed(lambda: o3d30.fn(s.points, 0), 1)
    init = estimate_initial_normals(s.points)
    cloud = prepare_cloud(s.points, init, clean_points=s.clean_points, clean_normals=s.clean_normals)
    rng = np.random.default_rng(0)
    lines = [f"torch {torch.__version__}, {torch.get_num_threads()} threads; Open3D PCA+MST k=30 on 100K points "
             f"(cube_analytic_smooth, med noise) in the same run: {t_o3d:.1f} s", "",
             "| config | params | batch | forward s/query | patch build s/query | projected s/100K (forward+patches) "
             "| x Open3D k=30 |", "|---|---|---|---|---|---|---|"]
    for cfg, batches in ((PAPER, (1, 16)), (CPU, (1, 64, 256))):
        torch.manual_seed(0)
        net = OCMGNet(cfg).eval()
        for b in batches:
            q = rng.integers(len(s.points), size=b)
            t_patch = timed(lambda: build_batch(cloud, q, cfg.n_patch, cfg.n_sample, rng=rng), a.repeats) / b
            x = build_batch(cloud, q, cfg.n_patch, cfg.n_sample, rng=rng)
            xs = [torch.from_numpy(x[k]) for k in ("patch", "sample", "init")]
            with torch.inference_mode():
                net(*xs)
                t_fwd = timed(lambda: net(*xs), a.repeats) / b
            proj = (t_fwd + t_patch) * 1e5
            lines.append(f"| {cfg.name} | {count_parameters(net):,} | {b} | {t_fwd:.4f} | {t_patch:.5f} | "
                         f"{proj:,.0f} | {proj / t_o3d:,.0f} |")
            print(lines[-1], flush=True)
    lines += ["", "| config | batch | train patches/s (forward+backward+AdamW, patch building included) |",
              "|---|---|---|"]
    for cfg, steps in ((CPU, a.train_steps), (PAPER, 2)):
        torch.manual_seed(0)
        net = OCMGNet(cfg).train()
        opt = torch.optim.AdamW(net.parameters(), lr=5e-4)

        def step():
            x = build_batch(cloud, rng.integers(len(s.points), size=64), cfg.n_patch, cfg.n_sample, rng=rng,
                            augment=True, with_target=True)
            t = {k: torch.from_numpy(x[k]) for k in ("patch", "sample", "init", "target")}
            out = net(t["patch"], t["sample"], t["init"])
            loss, _ = total_loss(out, t["target"], t["patch"][:, : net.n_kept()])
            opt.zero_grad()
            loss.backward()
            opt.step()

        step()
        dt = timed(step, steps)
        lines.append(f"| {cfg.name} | 64 | {64 / dt:.1f} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if a.out == "-":
        print(text)
    else:
        open(a.out, "w").write(text)


if __name__ == "__main__":
    main()
