"""BENCHMARKS.md section 4: iPSR on the whole test split, run in parts that resume across sessions.

    python scripts/ipsr_split.py --minutes 110          # parts until the budget is spent; run again to go on
    python scripts/ipsr_split.py --report benchmarks/ipsr_split   # runs nothing: merges the parts, writes the tables

iPSR takes 2-9 minutes per 100K-point cloud on this project's 2-core machine, so the 138 clouds of the test
split (about 6 hours with two processes: 40 took 110 minutes) do not fit one session. Each *part* is one
``ocmg-o3d bench`` run of ``--per-part`` clouds of one variant (``--estimators``, default ``ipsr,init,ocmg``, in
the same run, ``--jobs`` processes) writing its own ``results.json`` and ``bench.md`` under ``--out``
(default ``benchmarks/ipsr_split/parts``: committed, so that the next session, on any machine, goes on where this
one stopped); the next part is always of the variant with the fewest clouds done, so that what is done at any
time covers the six variants about equally. A cloud is done when every estimator has a row for it in a part's
or a ``--done`` file (rows of the same code only: the seconds and the ocmg rows are compared within a run). No
part starts once ``--minutes`` have passed; a part that a session stops halfway is run again next time.

``--report DIR`` merges the parts and the ``--done`` files into ``DIR/bench.md`` and ``DIR/results.json``
(``ocmg-o3d bench --from-results``) and writes ``DIR/summary.md``: per variant, the clouds done and the mean
unoriented / oriented RMSE and seconds of each estimator over them, and the clouds where iPSR is better
oriented than ocmg.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = ("clean", "low", "med", "high", "stripe", "gradient")


def _rows(paths) -> list[dict]:
    rows = []
    for p in paths:
        rows += json.loads(Path(p).read_text())
    return rows


def _done(rows, estimators) -> set:
    have = {}
    for r in rows:
        have.setdefault((r["shape"], r["variant"]), set()).add(r["estimator"])
    return {key for key, est in have.items() if set(estimators) <= est}


def _part_files(out: Path) -> list[Path]:
    return sorted(out.glob("*/results.json"))


def _run(a) -> int:
    from ocmg_o3d.eval import protocol

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [s.name for s in protocol.list_shapes(a.shapes)]
    estimators = a.estimators.split(",")
    start = time.monotonic()
    env = dict(os.environ)
    if a.tree:
        env["PYTHONPATH"] = str(Path(a.tree).resolve())
    while time.monotonic() - start < 60.0 * a.minutes:
        done = _done(_rows([*_part_files(out), *a.done]), estimators)
        todo = {v: [n for n in names if (n, v) not in done] for v in VARIANTS}
        # the variant with the fewest clouds done goes next (ties: the protocol's order)
        left = [v for v in VARIANTS if todo[v]]
        if not left:
            print("every cloud is done")
            return 0
        v = min(left, key=lambda v: (len(names) - len(todo[v]), VARIANTS.index(v)))
        part = todo[v][: a.per_part]
        folder = out / f"{v}_{'_'.join(part)}"
        cmd = [sys.executable, "-m", "ocmg_o3d", "bench", "--shapes", a.shapes, "--names", ",".join(part),
               "--variants", v, "--estimators", a.estimators, "--jobs", str(a.jobs), "--baseline", a.baseline,
               "--points", str(a.points), "--seed", str(a.seed), "--out", str(folder.resolve())]
        print(f"[{(time.monotonic() - start) / 60:.1f} min] {v}: {', '.join(part)}", flush=True)
        # from a folder of its own, so that the working directory does not shadow PYTHONPATH
        subprocess.run(cmd, check=True, env=env, cwd=out)
        for png in folder.glob("*.png"):  # the report plots the merged rows; a part keeps its rows and table
            png.unlink()
    print(f"budget of {a.minutes} min spent")
    return 0


def _report(a) -> int:
    out = Path(a.report)
    out.mkdir(parents=True, exist_ok=True)
    files = [*_part_files(Path(a.out)), *a.done]
    estimators = a.estimators.split(",")
    rows = [r for r in _rows(files) if r["estimator"] in estimators]
    done = _done(rows, estimators)
    rows = [r for r in rows if (r["shape"], r["variant"]) in done]
    merged = out / "merged_rows.json"
    merged.write_text(json.dumps(rows, indent=1))
    subprocess.run([sys.executable, "-m", "ocmg_o3d", "bench", "--from-results", str(merged.resolve()),
                    "--estimators", a.estimators, "--baseline", a.baseline, "--out", str(out.resolve())],
                   check=True, cwd=out)
    merged.unlink()
    by = {(r["estimator"], r["shape"], r["variant"]): r for r in rows}
    lines = [f"{len(done)} clouds with every estimator of {', '.join(estimators)} "
             f"(from {len(files)} results files); means over those clouds.", "",
             "| variant | clouds | " + " | ".join(f"{e} unoriented / oriented / s" for e in estimators) + " |",
             "|---|---|" + "---|" * len(estimators)]
    for v in (*VARIANTS, "all"):
        keys = sorted(k for k in done if v == "all" or k[1] == v)
        if not keys:
            continue
        cells = []
        for e in estimators:
            sel = [by[(e, *k)] for k in keys]
            means = (sum(r[m] for r in sel) / len(sel) for m in ("rmse_u", "rmse_o", "seconds"))
            cells.append(" / ".join(f"{x:.2f}" for x in means))
        lines.append(f"| {v} | {len(keys)} | " + " | ".join(cells) + " |")
    if "ipsr" in estimators and "ocmg" in estimators:
        better = sorted(k for k in done if by[("ipsr", *k)]["rmse_o"] < by[("ocmg", *k)]["rmse_o"])
        lines += ["", f"iPSR better oriented than ocmg on {len(better)} of {len(done)}:"]
        lines += [f"- {s} {v}: {by[('ipsr', s, v)]['rmse_o']:.2f} against {by[('ocmg', s, v)]['rmse_o']:.2f}"
                  for s, v in better]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benchmarks/ipsr_split/parts", help="folder of the parts (one sub-folder each)")
    ap.add_argument("--done", type=lambda s: [p for p in s.split(",") if p], default=[],
                    help="comma-separated results.json files whose clouds count as done")
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--estimators", default="ipsr,init,ocmg")
    ap.add_argument("--baseline", default="init")
    ap.add_argument("--per-part", type=int, default=2, help="clouds per part (one variant)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minutes", type=float, default=60.0, help="no part starts after this many minutes")
    ap.add_argument("--tree", help="run the parts from this copy of the source (PYTHONPATH); default: as installed")
    ap.add_argument("--report", help="merge into this folder and write the tables; runs nothing")
    a = ap.parse_args(argv)
    return _report(a) if a.report else _run(a)


if __name__ == "__main__":
    raise SystemExit(main())
