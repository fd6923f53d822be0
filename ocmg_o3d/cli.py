"""Command line: ``ocmg-o3d {demo,init,bench}``.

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

    from .initializer import initial_normals

    src = Path(a.input)
    if not src.is_file():
        raise FileNotFoundError(f"input file not found: {src}")
    pcd = o3d.io.read_point_cloud(str(src))
    if len(pcd.points) == 0:
        raise ValueError(f"{src}: no points read (unsupported or empty file)")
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
