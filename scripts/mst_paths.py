"""BENCHMARKS.md section 5: the initialiser's MST with scipy on low-noise clouds against Open3D's, cloud by cloud.

    python scripts/mst_paths.py --shapes test --variants clean,low,stripe,gradient --out benchmarks/mst_paths

For each cloud, the initialiser as ``refine_normals`` runs it (``poisson_signs``,
seed 0) twice in the same process, in alternating order: with the shipped gate
(scipy's MST, :func:`ocmg_o3d.initializer._orient_mst`, where the noise
statistic passes ``_SCIPY_MST_MAX_NOISE``) and with the gate closed (Open3D's
``orient_normals_consistent_tangent_plane`` everywhere, the initialiser before
the change). A cloud above the gate runs the same code both ways (listed
as ``open3d both``: a check). Where the two initial outputs differ (normals, guessed or
across-wall points), the default refinement is run from each (``--refine``) and
scored too. Writes ``results.json`` and ``results.md``.
"""
from __future__ import annotations

import argparse
import json
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ocmg_o3d import initializer
from ocmg_o3d.eval import protocol
from ocmg_o3d.eval.metrics import angle_errors, rmse


def _scores(normals, sample) -> tuple[float, float]:
    return (rmse(angle_errors(normals, sample.normals, oriented=False)[sample.eval_idx]),
            rmse(angle_errors(normals, sample.normals, oriented=True)[sample.eval_idx]))


@contextmanager
def _gate(value: float):
    """The initialiser's scipy-MST gate set to ``value`` (``-1``: closed, Open3D's MST everywhere) inside."""
    keep = initializer._SCIPY_MST_MAX_NOISE
    initializer._SCIPY_MST_MAX_NOISE = value
    try:
        yield
    finally:
        initializer._SCIPY_MST_MAX_NOISE = keep


def _timed(fn, points, gate: float):
    with _gate(gate):
        t0 = time.perf_counter()
        out = fn(points)
        return out, time.perf_counter() - t0


def _init(points):
    return initializer._initial_normals(points, seed=0, poisson_signs=True, drop_isolated=False)


def _refine(points):
    from ocmg_o3d.refine import refine_normals_array

    return refine_normals_array(points, seed=0, return_confidence=False)


def _same(a, b) -> bool:
    return all((x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
               for x, y in ((a.normals, b.normals), (a.guess, b.guess), (a.across, b.across)))


def _table(rows: list) -> list[str]:
    lines = ["| cloud | noise stat | MST | same output | same sign % | init s open3d | init s scipy "
             "| init unor / or open3d | scipy | ocmg unor / or open3d | scipy |", "|---|" * 1 + "---|" * 10]
    for r in rows:
        oc = r.get("ocmg")
        lines.append(
            f"| {r['shape']} {r['variant']} | {r['stat']:.3f} | {r['path']} | {'yes' if r['identical'] else 'no'} "
            f"| {r['same_sign_pct']:.3f} | {r['init_s']['open3d']:.2f} | {r['init_s']['scipy']:.2f} "
            f"| {r['init']['open3d'][0]:.3f} / {r['init']['open3d'][1]:.3f} "
            f"| {r['init']['scipy'][0]:.3f} / {r['init']['scipy'][1]:.3f} "
            + (f"| {oc['open3d'][0]:.3f} / {oc['open3d'][1]:.3f} | {oc['scipy'][0]:.3f} / {oc['scipy'][1]:.3f} |"
               if oc else "| same | same |"))
    sc = [r for r in rows if r["path"] == "scipy"]
    if sc:
        t_o = sum(r["init_s"]["open3d"] for r in sc)
        t_s = sum(r["init_s"]["scipy"] for r in sc)
        lines += ["", f"Clouds through scipy's MST: {len(sc)} of {len(rows)}; identical output on "
                      f"{sum(r['identical'] for r in sc)}; initialiser seconds on them {t_o:.1f} (Open3D's MST) "
                      f"-> {t_s:.1f} (scipy's), x{t_s / t_o:.3f}."]
    ch = [r for r in rows if "ocmg" in r]
    if ch:
        d = np.array([[r[key]["scipy"][i] - r[key]["open3d"][i] for key in ("init", "ocmg") for i in (0, 1)]
                      for r in ch])
        lines += ["", f"On the {len(ch)} clouds whose initial output differs, scipy's minus Open3D's (deg): "
                      f"initialiser unoriented sum {d[:, 0].sum():+.3f}, oriented sum {d[:, 1].sum():+.3f} "
                      f"(max {d[:, 1].max():+.3f}); ocmg unoriented sum {d[:, 2].sum():+.3f} "
                      f"(max {d[:, 2].max():+.3f}, min {d[:, 2].min():+.3f}), "
                      f"oriented sum {d[:, 3].sum():+.3f} (max {d[:, 3].max():+.3f}, "
                      f"min {d[:, 3].min():+.3f})."]
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="split name, folder or comma-separated names")
    ap.add_argument("--names", default=None, help="comma-separated shape names within --shapes")
    ap.add_argument("--variants", default="clean,low,stripe,gradient")
    ap.add_argument("--n-points", type=int, default=100_000)
    ap.add_argument("--refine", action="store_true", help="refine from both where the initial outputs differ")
    ap.add_argument("--from-json", default=None,
                    help="comma-separated results.json files of earlier runs (e.g. two halves of the shapes run "
                         "side by side): write their merged rows to --out instead of running")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.from_json:
        rows = [r for f in a.from_json.split(",") for r in json.loads(Path(f).read_text())]
        (out / "results.json").write_text(json.dumps(rows, indent=1))
        (out / "results.md").write_text("\n".join(_table(rows)) + "\n")
        return
    names = a.names.split(",") if a.names else None
    gate = initializer._SCIPY_MST_MAX_NOISE
    rows = []
    for i, shape in enumerate(protocol.list_shapes(a.shapes, names=names)):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.n_points):
            row = {"shape": s.shape, "variant": s.variant}
            runs = {}
            for tag, g in ((("scipy", gate), ("open3d", -1.0)) if i % 2 == 0 else (("open3d", -1.0), ("scipy", gate))):
                runs[tag] = _timed(_init, s.points, g)
            new, old = runs["scipy"][0], runs["open3d"][0]
            row["stat"] = float(new.info.noise_statistic)
            row["path"] = "scipy" if row["stat"] <= gate else "open3d both"
            row["init_s"] = {k: v[1] for k, v in runs.items()}
            row["identical"] = _same(new, old)
            dots = np.einsum("ij,ij->i", new.normals, old.normals)
            row["same_sign_pct"] = float(100.0 * (dots > 0).mean())
            row["init"] = {k: _scores(v[0].normals, s) for k, v in runs.items()}
            if a.refine and not row["identical"]:
                ref = {tag: _timed(_refine, s.points, g) for tag, g in (("scipy", gate), ("open3d", -1.0))}
                row["ocmg"] = {k: _scores(v[0], s) for k, v in ref.items()}
                row["ocmg_s"] = {k: v[1] for k, v in ref.items()}
            rows.append(row)
            print(json.dumps(row), flush=True)
            (out / "results.json").write_text(json.dumps(rows, indent=1))
    (out / "results.md").write_text("\n".join(_table(rows)) + "\n")
    print((out / "results.md").read_text())


if __name__ == "__main__":
    main()
