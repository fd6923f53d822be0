"""BENCHMARKS.md section 5: each inference speed change measured alone, against an older commit, in alternation.

    python scripts/bench_speed.py --names fertility,cad_part --variant med --base-commit 5e9a6eb \\
        --rounds 2 --out benchmarks/speed_levers

Every measurement is one fresh process that times Open3D PCA+MST (k=96) and
then the refinement of one cloud from the same initial normals (computed
once per cloud, outside the timing, and charged to every row), so each row
has its own same-process baseline. Processes alternate over the rows round
by round, so all rows see the same machine. Rows:

- ``base``: the package at ``--base-commit`` (``refine_normals_array``, which
  then always ran the sign heads);
- ``layout``: this tree with the sign heads and without dropping redundant
  queries: the edge layout ``(B, C, k, N)`` and the shared neighbour searches
  alone;
- ``+cover``: and the minimal query cover (``drop_redundant``);
- ``+no-sign``: and no sign heads (``return_confidence=False``): the default
  ``refine_normals``;
- ``no-sign``: no sign heads, full cover (``layout`` + no sign heads, without the cover).

Writes ``results.json`` (every process) and ``results.md`` (medians; angle
between each row's normals and ``base``'s; oriented RMSE on the protocol's
evaluation points).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROWS = ("base", "layout", "+cover", "+no-sign", "no-sign")


def _worker(a) -> int:
    """One measurement in this process: ``--worker TREE ROW`` prints a JSON line."""
    tree, row = a.worker
    sys.path.insert(0, tree)
    import ocmg_o3d

    if not ocmg_o3d.__file__.startswith(str(Path(tree).resolve())):
        raise SystemExit(f"imported {ocmg_o3d.__file__}, not the tree {tree}")
    from contextlib import nullcontext
    from unittest import mock

    from ocmg_o3d.eval import bench, protocol
    from ocmg_o3d.refine import refine_normals_array

    shape = protocol.list_shapes(a.shapes, names=[a.cloud])[0]
    s = next(protocol.make_variants(shape, (a.variant,), n_points=a.points, seed=a.seed))
    init = np.load(a.init)
    o3d_fn = bench.get_estimator("o3d-k96").fn
    o3d_fn(s.points[:2000], a.seed)  # imports and first-call costs out of the timing
    t0 = time.perf_counter()
    o3d_fn(s.points, a.seed)
    t_o3d = time.perf_counter() - t0
    kw = {} if row == "base" else {"return_confidence": row in ("layout", "+cover")}
    patch = None
    if row in ("layout", "no-sign"):
        import ocmg_o3d.refine as R

        orig = R.select_queries
        patch = mock.patch.object(R, "select_queries", lambda *p, **k: orig(*p, **{**k, "drop_redundant": False}))
    refine_normals_array(s.points[:3000], init=init[:3000], seed=a.seed)  # warm-up (model load, threads)
    with patch if patch is not None else nullcontext():
        t0 = time.perf_counter()
        out = refine_normals_array(s.points, init=init, seed=a.seed, **kw)
        t_ref = time.perf_counter() - t0
    normals = out[0] if isinstance(out, tuple) else out
    np.save(a.save, normals)
    print(json.dumps({"row": row, "o3d_s": t_o3d, "refine_s": t_ref}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="fertility,cad_part")
    ap.add_argument("--variant", default="med")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base-commit", default="5e9a6eb", help="the commit the 'base' row runs")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--rows", default=",".join(ROWS))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/speed_levers"))
    ap.add_argument("--worker", nargs=2, metavar=("TREE", "ROW"), help=argparse.SUPPRESS)
    ap.add_argument("--cloud", help=argparse.SUPPRESS)
    ap.add_argument("--init", help=argparse.SUPPRESS)
    ap.add_argument("--save", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        return _worker(a)
    rows = a.rows.split(",")
    unknown = sorted(set(rows) - set(ROWS))
    if unknown:
        ap.error(f"unknown rows {unknown}; known: {', '.join(ROWS)}")
    here = Path(__file__).resolve().parents[1]
    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.initializer import estimate_initial_normals

    a.out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "base"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(here), "archive", a.base_commit], check=True, capture_output=True)
        subprocess.run(["tar", "xf", "-", "-C", str(base)], input=archive.stdout, check=True)
        meshes = protocol.default_mesh_dir()  # the older tree looks for them beside itself: say where they are
        env = {**os.environ, **({"OCMG_O3D_MESHES": str(meshes)} if meshes is not None else {})}
        samples = {}
        for name in a.names.split(","):
            shape = protocol.list_shapes(a.shapes, names=[name])[0]
            s = next(protocol.make_variants(shape, (a.variant,), n_points=a.points, seed=a.seed))
            t0 = time.perf_counter()
            init = estimate_initial_normals(s.points, seed=a.seed)
            samples[name] = (s, time.perf_counter() - t0)
            np.save(Path(tmp) / f"{name}_init.npy", init)
        for r in range(a.rounds):
            for name in samples:
                for row in rows:
                    save = Path(tmp) / f"{name}_{row}.npy"
                    cmd = [sys.executable, __file__, "--worker", str(base if row == "base" else here), row,
                           "--shapes", a.shapes, "--cloud", name, "--variant", a.variant, "--points", str(a.points),
                           "--seed", str(a.seed), "--init", str(Path(tmp) / f"{name}_init.npy"), "--save", str(save)]
                    res = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp, env=env)
                    if res.returncode:
                        raise SystemExit(f"{row} on {name} failed:\n{res.stderr[-3000:]}")
                    rec = json.loads(res.stdout.strip().splitlines()[-1])
                    s, t_init = samples[name]
                    normals = np.load(save)
                    rec.update(cloud=f"{name} {a.variant}", round=r, init_s=t_init,
                               rmse_o=metrics.score(normals, s).rmse_o)
                    if row != "base" and (Path(tmp) / f"{name}_base.npy").exists():
                        ref = np.load(Path(tmp) / f"{name}_base.npy")
                        cos = np.abs(np.einsum("ij,ij->i", normals, ref)).clip(0, 1)
                        ang = np.degrees(np.arccos(cos))
                        rec.update(max_deg_vs_base=float(ang.max()), mean_deg_vs_base=float(ang.mean()))
                    results.append(rec)
                    print(json.dumps(rec), flush=True)
    (a.out / "results.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(a).items()},
                                                    "results": results}, indent=1))
    lines = [f"Clouds: {a.names} x {a.variant} ({a.points} points, seed {a.seed}); {a.rounds} rounds; "
             f"base = commit {a.base_commit}. Seconds: medians over rounds; end to end = initialiser "
             f"(measured once per cloud) + refinement; ratio = end to end / Open3D PCA+MST k=96 of the same "
             "process, median over rounds.", "",
             "| cloud | row | o3d-k96 s | init s | refine s | end to end s | x o3d-k96 | oriented RMSE | "
             "mean / max deg vs base |", "|---|---|---|---|---|---|---|---|---|"]
    for cloud in dict.fromkeys(r["cloud"] for r in results):
        for row in rows:
            rs = [r for r in results if r["cloud"] == cloud and r["row"] == row]
            o3d_s = statistics.median(r["o3d_s"] for r in rs)
            ref_s = statistics.median(r["refine_s"] for r in rs)
            ratio = statistics.median((r["init_s"] + r["refine_s"]) / r["o3d_s"] for r in rs)
            vs = "-" if row == "base" else f"{rs[-1]['mean_deg_vs_base']:.3f} / {rs[-1]['max_deg_vs_base']:.2f}"
            lines.append(f"| {cloud} | {row} | {o3d_s:.2f} | {rs[0]['init_s']:.2f} | {ref_s:.2f} | "
                         f"{rs[0]['init_s'] + ref_s:.2f} | {ratio:.2f} | {rs[-1]['rmse_o']:.2f} | {vs} |")
    (a.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
