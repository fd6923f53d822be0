"""BENCHMARKS.md section 5: the default's seconds from one or more source trees, each against Open3D.

    git archive HEAD~1 | tar -x -C /tmp/before      # (and the tree to test in /tmp/after)
    python scripts/compare_trees_speed.py --trees before=/tmp/before,after=/tmp/after \\
        --clouds fertility:clean,cad_part:clean --repeats 2 --out benchmarks/some_dir/trees.md

For each repeat and each ``SHAPE:VARIANT`` of ``--clouds`` (100K points,
protocol seed ``--seed``), each tree of ``--trees`` (``NAME=PATH``, a copy of
the package's source, e.g. from ``git archive``) runs in a fresh process
(``PYTHONPATH=PATH``, per cloud the trees one after the other, in the order
given): torch, the package and
Open3D imported first and Open3D run once untimed (a fresh process's first run
of it was 15 % slower than the next two, measured), then Open3D PCA+MST k=96 and
:func:`ocmg_o3d.refine.refine_normals_array` with its defaults, each timed,
on the same cloud. So every ratio is to an Open3D run in the same process,
a minute apart at most, and the trees take turns cloud by cloud. Writes a
Markdown table (per cloud: each tree's seconds and ratio per repeat, its
ratio on the sums, its unoriented and oriented RMSE against the exact
normals, and the largest difference of its normals from the first tree's)
and the rows as JSON next to it.

With ``--runs FILE:TREE,...`` it runs nothing: it pools the rows of earlier
runs' JSON files (each file's rows of that tree) and writes, per cloud, every
run's ratio, their median and the ratio on the pooled sums.

    python scripts/compare_trees_speed.py --runs "benchmarks/knn_mst/same_tree_twice.json:run 1 (same code),\
benchmarks/knn_mst/same_tree_twice.json:run 2 (same code),benchmarks/knn_mst/trees.json:after" \
        --out benchmarks/knn_mst/pooled.md
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

_RUNNER = r"""
import json, sys, time
import numpy as np
import torch
import ocmg_o3d
from ocmg_o3d.eval import bench, metrics, protocol
from ocmg_o3d.refine import refine_normals_array
spec, shape_name, variant, points, seed, save = sys.argv[1:4] + [int(sys.argv[4]), int(sys.argv[5]), sys.argv[6]]
shape = protocol.list_shapes(spec, names=[shape_name])[0]
(s,) = protocol.make_variants(shape, (variant,), n_points=points, seed=seed)
o3d = bench.get_estimator("o3d-k96").fn
o3d(s.points, seed)  # untimed: a fresh process's first run is some 15 % slower
t0 = time.perf_counter()
o3d(s.points, seed)
t_o3d = time.perf_counter() - t0
t0 = time.perf_counter()
n = refine_normals_array(s.points, seed=seed, return_confidence=False)
t_ocmg = time.perf_counter() - t0
sc = metrics.score(n, s).as_dict()
np.save(save, n)
print(json.dumps({"package": ocmg_o3d.__file__, "o3d": t_o3d, "ocmg": t_ocmg, "rmse_u": sc["rmse_u"],
                  "rmse_o": sc["rmse_o"]}))
"""


def _pooled(runs: str, out: str) -> int:
    import numpy as np

    rows, names = [], []
    for spec in runs.split(","):
        path, tree = spec.rsplit(":", 1)
        got = [r for r in json.loads(Path(path).read_text()) if r["tree"] == tree]
        if not got:
            raise SystemExit(f"{path}: no rows of tree {tree!r}")
        rows += [{**r, "run": len(names)} for r in got]
        names.append(f"{Path(path).name}: {tree}")
    clouds = list(dict.fromkeys((r["shape"], r["variant"]) for r in rows))
    lines = ["Pooled runs: " + "; ".join(f"({i + 1}) {n}" for i, n in enumerate(names)) + ".", "",
             "| cloud | x Open3D per run | median | **x Open3D on the pooled sums** |", "|---|---|---|---|"]
    for c in clouds:
        rs = [r for r in rows if (r["shape"], r["variant"]) == c]
        ratios = [r["ocmg"] / r["o3d"] for r in rs]
        lines.append(f"| {c[0]} {c[1]} | {', '.join(f'{x:.2f}' for x in ratios)} | {np.median(ratios):.2f} | "
                     f"**{sum(r['ocmg'] for r in rs) / sum(r['o3d'] for r in rs):.3f}** |")
    lines.append(f"| all | | | **{sum(r['ocmg'] for r in rows) / sum(r['o3d'] for r in rows):.3f}** |")
    _write(lines, out)
    return 0


def _write(lines: list, out: str) -> None:
    """Write the table's ``lines`` to ``out`` (its folder made) and print them."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", default="", help="comma-separated NAME=PATH (one or more)")
    ap.add_argument("--runs", default="", help="comma-separated FILE:TREE of earlier runs to pool instead")
    ap.add_argument("--shapes", default="test", help="the shape set the clouds' shapes are in")
    ap.add_argument("--clouds", default="fertility:clean,cad_part:clean", help="comma-separated SHAPE:VARIANT")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/compare_trees_speed.md")
    a = ap.parse_args(argv)

    import numpy as np

    if a.runs:
        return _pooled(a.runs, a.out)
    if not a.trees:
        ap.error("give --trees (or --runs)")
    trees = dict(t.split("=", 1) for t in a.trees.split(","))
    for name, path in trees.items():
        if not (Path(path) / "ocmg_o3d" / "__init__.py").is_file():
            ap.error(f"tree {name!r}: no ocmg_o3d package under {path}")
    clouds = [tuple(c.split(":")) for c in a.clouds.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(a.repeats):
            for shape, variant in clouds:
                first = None
                for name, path in trees.items():
                    save = str(Path(tmp) / f"{name}.npy")
                    env = {**os.environ, "PYTHONPATH": str(Path(path).resolve())}
                    # run from the temporary folder: ``python -c`` puts the working directory first on the path
                    out = subprocess.run([sys.executable, "-c", _RUNNER, a.shapes, shape, variant, str(a.points),
                                          str(a.seed), save], env=env, cwd=tmp, capture_output=True, text=True,
                                         check=True)
                    r = json.loads(out.stdout.strip().splitlines()[-1])
                    if not Path(r["package"]).resolve().is_relative_to(Path(path).resolve()):
                        raise RuntimeError(f"tree {name!r} imported ocmg_o3d from {r['package']}, not from {path}")
                    n = np.load(save)
                    first = n if first is None else first
                    r.update(tree=name, shape=shape, variant=variant, repeat=rep,
                             max_diff_from_first=float(np.abs(n - first).max()))
                    rows.append(r)
                    print(f"repeat {rep} {shape} {variant} {name}: Open3D {r['o3d']:.1f} s, ocmg {r['ocmg']:.1f} s "
                          f"({r['ocmg'] / r['o3d']:.2f}x), unoriented {r['rmse_u']:.4f}, oriented {r['rmse_o']:.4f}",
                          flush=True)
    lines = [f"{a.points} points, seed {a.seed}; each run a fresh process (Open3D PCA+MST k=96, then the default "
             f"`refine_normals_array`); trees alternating per cloud, {a.repeats} repeats.", "",
             "| cloud | tree | Open3D s | ocmg s | x Open3D per repeat | **x Open3D on the sums** | unoriented | "
             "oriented | max normal difference from the first tree |", "|---|---|---|---|---|---|---|---|---|"]
    for shape, variant in clouds:
        for name in trees:
            rs = [r for r in rows if (r["shape"], r["variant"], r["tree"]) == (shape, variant, name)]
            o, m = [r["o3d"] for r in rs], [r["ocmg"] for r in rs]
            lines.append(f"| {shape} {variant} | {name} | {', '.join(f'{x:.1f}' for x in o)} | "
                         f"{', '.join(f'{x:.1f}' for x in m)} | {', '.join(f'{y / x:.2f}' for x, y in zip(o, m))} | "
                         f"**{sum(m) / sum(o):.3f}** | {rs[-1]['rmse_u']:.4f} | {rs[-1]['rmse_o']:.4f} | "
                         f"{max(r['max_diff_from_first'] for r in rs):.1e} |")
    lines += ["", "| tree | x Open3D on the sums, all clouds | clouds over 2x on their sums |", "|---|---|---|"]
    for name in trees:
        sums = {c: [0.0, 0.0] for c in clouds}  # per cloud: Open3D's seconds, the default's
        for r in rows:
            if r["tree"] == name:
                sums[r["shape"], r["variant"]][0] += r["o3d"]
                sums[r["shape"], r["variant"]][1] += r["ocmg"]
        over = sum(1 for o, m in sums.values() if m > 2 * o)
        total_o, total_m = (sum(v[i] for v in sums.values()) for i in (0, 1))
        lines.append(f"| {name} | {total_m / total_o:.3f} | {over} of {len(clouds)} |")
    _write(lines, a.out)
    Path(a.out).with_suffix(".json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
