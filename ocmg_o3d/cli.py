"""Command line: ``ocmg-o3d {demo,init,bench,train,gallery}``.

Exit codes: 0 success, 1 failure while running, 2 bad arguments or input.
Errors go to stderr as one line.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _demo(a) -> int:
    import open3d as o3d
    from tqdm import tqdm

    from . import metrics, protocol
    from .initializer import initial_normals

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    samples = list(protocol.make_variants(a.shape, ("clean", a.noise), n_points=a.points, seed=a.seed))
    print(f"shape {a.shape}, {a.points} points, noise '{a.noise}' "
          f"(sigma = {samples[-1].noise_std:.5f})", flush=True)
    for s in tqdm(samples, desc="initial normals"):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s.points))
        t0 = time.perf_counter()
        res = initial_normals(pcd, seed=a.seed)
        dt = time.perf_counter() - t0
        n = np.asarray(res.normals)
        sc = metrics.score(n, s, subset=False)
        tqdm.write(f"  {s.variant:6s} {dt:6.2f} s  RMSE unoriented {sc.rmse_u:6.2f} deg, oriented "
                   f"{sc.rmse_o:6.2f} deg, CND oriented {sc.cnd_o:6.2f} deg, "
                   f"wrongly oriented {100 * (metrics.angle_errors(n, s.normals, oriented=True) > 90).mean():.2f} %")
        ply = out / f"{s.shape}_{s.variant}_initial.ply"
        o3d.io.write_point_cloud(str(ply), res, write_ascii=False)
        tqdm.write(f"         wrote {ply}")
    return 0


def _init(a) -> int:
    import open3d as o3d

    from ._o3d import read_cloud
    from .initializer import initial_normals

    pcd = read_cloud(a.input)
    res = initial_normals(pcd, k=a.k, seed=a.seed)
    if not o3d.io.write_point_cloud(str(a.output), res, write_ascii=False):
        raise OSError(f"could not write {a.output}")
    print(f"wrote {a.output} ({len(res.points)} points)")
    return 0


def _bench(a) -> int:
    from . import bench, protocol

    shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
    if a.limit:
        shapes = shapes[: a.limit]
    ests = a.estimators.split(",")
    variants = a.variants.split(",")
    rows, angles = bench.run_benchmark(shapes, ests, variants=variants, n_points=a.points, seed=a.seed,
                                       jobs=a.jobs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bench.save_results(rows, out / "results.json")
    md = bench.render_markdown(rows, ests, variants)
    md += "\n\nPer-shape oriented RMSE (mean over variants):\n\n" + bench.per_shape_markdown(rows, ests)
    (out / "bench.md").write_text(md + "\n")
    bench.plot_pgp(angles, ests, out / "pgp.png")
    print(md)
    print(f"\nwrote {out / 'bench.md'}, {out / 'pgp.png'}, {out / 'results.json'}")
    return 0


def _train(a) -> int:
    from dataclasses import asdict

    from . import protocol, training

    variants = tuple(a.variants.split(","))
    if a.data.startswith("pcpnet:"):
        names_all = None
        val_names = a.val_names.split(",") if a.val_names else []
    else:
        names_all = [s.name for s in protocol.list_shapes(a.data)]
        if a.val_names:
            val_names = a.val_names.split(",")
        else:  # hold apart every 8th shape (by name) for validation
            val_names = names_all[3::8]
    train_names = [n for n in names_all if n not in set(val_names)] if names_all else None
    common = dict(variants=variants, n_points=a.points, seed=a.seed, cache_dir=a.cache)
    clouds = training.load_training_clouds(a.data, names=train_names, **common)
    if a.data.startswith("pcpnet:") and val_names:
        clouds = [c for c in clouds if c.name.split("/")[0] not in set(val_names)]
    val = training.load_training_clouds(a.data, names=val_names, **common) if val_names else []
    st = training.TrainSettings(config=a.config, steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
                                checkpoint_minutes=a.checkpoint_minutes, val_every=a.val_every, device=a.device)
    print(f"training {a.config} on {len(clouds)} clouds, validating on {len(val)} "
          f"({', '.join(val_names) or 'none'}); settings {asdict(st)}", flush=True)
    res = training.train(clouds, a.out, st, val_clouds=val, resume=a.resume, max_minutes=a.max_minutes)
    print(res)
    return 0


def _gallery(a) -> int:
    from .gallery import render_gallery

    for p in render_gallery(a.out, shapes=tuple(a.shapes.split(",")), noise=a.noise, n_points=a.points,
                            seed=a.seed):
        print(f"wrote {p}")
    return 0


def _parser() -> argparse.ArgumentParser:
    from .protocol import VARIANTS

    p = argparse.ArgumentParser(prog="ocmg-o3d", description="Oriented normals for Open3D point clouds.")
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="initial normals on a built-in noisy shape, scored against the truth")
    d.add_argument("--shape", default="cube_analytic_smooth")
    d.add_argument("--noise", default="med", choices=["low", "med", "high"])
    d.add_argument("--points", type=int, default=100_000)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo")
    d.set_defaults(func=_demo)
    i = sub.add_parser("init", help="write a cloud with data-driven PCA+MST normals")
    i.add_argument("input")
    i.add_argument("output")
    i.add_argument("--k", type=int, default=None, help="PCA neighbours (default: from the data)")
    i.add_argument("--seed", type=int, default=0)
    i.set_defaults(func=_init)
    b = sub.add_parser("bench", help="benchmark estimators on the protocol")
    b.add_argument("--shapes", default="test", help="train | test | analytic | FOLDER[:split]")
    b.add_argument("--names", default="", help="comma-separated subset of shape names")
    b.add_argument("--limit", type=int, default=0, help="only the first N shapes")
    b.add_argument("--estimators", default="o3d-k30,o3d-pca112-mst10,init")
    b.add_argument("--variants", default=",".join(VARIANTS))
    b.add_argument("--points", type=int, default=100_000)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--jobs", type=int, default=1)
    b.add_argument("--out", default="out/bench")
    b.set_defaults(func=_bench)
    t = sub.add_parser("train", help="train OCMG-Net (resumable)")
    t.add_argument("--data", default="train", help="train | analytic | FOLDER[:split] | pcpnet:FOLDER:LIST")
    t.add_argument("--config", default="cpu", choices=["cpu", "paper"])
    t.add_argument("--out", default="runs/cpu")
    t.add_argument("--steps", type=int, default=20_000)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=5e-4)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--variants", default=",".join(VARIANTS))
    t.add_argument("--points", type=int, default=100_000)
    t.add_argument("--val-names", default="", help="held-apart shapes (default: every 8th by name)")
    t.add_argument("--val-every", type=int, default=1000)
    t.add_argument("--checkpoint-minutes", type=float, default=5.0)
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    t.add_argument("--cache", default=None, help="folder caching initial normals of the training clouds")
    t.set_defaults(func=_train)
    g = sub.add_parser("gallery", help="render result pictures headless (OffscreenRenderer)")
    g.add_argument("--out", default="gallery")
    g.add_argument("--shapes", default="cube_analytic_smooth,torus_analytic")
    g.add_argument("--noise", default="high", choices=["low", "med", "high"])
    g.add_argument("--points", type=int, default=30_000)
    g.add_argument("--seed", type=int, default=0)
    g.set_defaults(func=_gallery)
    return p


def main(argv=None) -> int:
    """Entry point of the ``ocmg-o3d`` console script."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, KeyError, FileNotFoundError) as exc:
        print(f"ocmg-o3d {args.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - report, don't dump a traceback
        print(f"ocmg-o3d {args.cmd}: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
