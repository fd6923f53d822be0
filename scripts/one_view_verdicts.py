"""BENCHMARKS.md section 4y (and 4z): which open clouds without a sensor the initialiser takes as one view.

For each mesh of ``--shapes``, the virtual single view and merged scan of ``ocmg-o3d bench-scans`` (no viewpoint,
the mesh's frame, at most ``--max-points`` points), and for each shape of ``--protocol`` its six protocol clouds,
runs the initialiser and prints, for the clouds whose global sign is a guess (open, no sensor), whether they pass
as one view and the two numbers that decide it (the one-sided share and the occluded share seen from the place
found). The refiner makes the scan selector's normals final on the clouds that pass.

With ``--open-sheet`` it also refines one open sheet that is not a scan (the top face of the test split's thin slab,
``pcpnet_sheet_analytic``, its six protocol clouds, ~47K points each) with the rule and without it (the test made to
answer no), and prints the unoriented RMSE of both: the cost of the rule where it is wrong.

With ``--real DIR`` it also takes the real frames of DIR (PCD files that record their sensor), drops NaN points,
draws 100K (seeded), moves them by ``--shift`` metres so that the origin no longer passes as their sensor (a frame
registered into another frame), and refines each three ways: with the moved sensor given, without it (the rule),
and without it with the rule made to answer no; it prints the angles between them and the facing % of each.

Example (the rows of section 4y; about 30 min on 2 cores, most of it the 138 protocol clouds)::

    python scripts/one_view_verdicts.py --shapes test --protocol test --open-sheet --out out/one_view.json
    python scripts/one_view_verdicts.py --shapes '' --protocol '' --real ../shared/data/scans --out out/real.json
"""
from __future__ import annotations

import argparse
import contextlib
import json
import warnings


@contextlib.contextmanager
def _rule_off():
    """The one-view test made to answer no (its numbers still computed): the shipped path before section 4y."""
    from ocmg_o3d import initializer

    rule = initializer._one_view
    initializer._one_view = lambda *args, **kw: (False, rule(*args, **kw)[1])
    try:
        yield
    finally:
        initializer._one_view = rule


def _verdict(points, seed: int) -> dict:
    from ocmg_o3d.initializer import _initial_normals

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the guess's OrientationWarning: counted here, not shown
        o = _initial_normals(points, seed=seed)
    row = {"orientation": o.info.orientation, "guess_points": int(o.guess.sum()), "n_points": len(points)}
    if o.view is not None:
        row.update(one_view=bool(o.view[0]), one_sided=float(o.view[1]["one_sided"]),
                   occluded=float(o.view[1]["occluded"]))
    return row


def _open_sheet(seed: int, model=None) -> list[dict]:
    import ocmg_o3d as oc
    from ocmg_o3d.eval.metrics import angle_errors, rmse
    from ocmg_o3d.eval.protocol import list_shapes, make_variants

    out = []
    print("open sheet (the slab's top face) | points | one view | unoriented RMSE with the rule | without")
    for var in make_variants(list_shapes("test", names=["pcpnet_sheet_analytic"])[0]):
        top = var.normals[:, 2] > 0.9  # the slab's top face: one open sheet, sampled like the protocol's clouds
        p, n = var.points[top], var.normals[top]
        row = {"variant": var.variant, "n_points": int(top.sum()), **_verdict(p, seed)}
        for key, rule in (("with_rule", contextlib.nullcontext()), ("without_rule", _rule_off())):
            with warnings.catch_warnings(), rule:
                warnings.simplefilter("ignore")
                got = oc.refine_normals_array(p, seed=seed, model=model)[0]
            row[key] = rmse(angle_errors(got, n, oriented=False))
        print(f"{var.variant} | {row['n_points']} | {row.get('one_view')} | {row['with_rule']:.2f} | "
              f"{row['without_rule']:.2f}", flush=True)
        out.append(row)
    return out


def _real(folder: str, shift: list, seed: int, n_points: int = 100_000, model=None) -> list[dict]:
    import time
    from pathlib import Path

    import numpy as np

    import ocmg_o3d as oc
    from ocmg_o3d.cloud_io import read_cloud
    from ocmg_o3d.eval.metrics import angle_errors
    from ocmg_o3d.eval.scans import facing
    from ocmg_o3d.viewpoint import read_viewpoint

    out = []
    print("real frame, moved | one view | rule vs sensor: median / 99.9 % / max deg, points > 0.01 deg | "
          "no rule vs sensor: median / RMS deg | facing % sensor / rule / no rule | seconds sensor / rule / no rule")
    for f in sorted(Path(folder).glob("*.pcd")):
        vp = read_viewpoint(f, default_is_sensor=True)
        p = read_cloud(f, invalid="drop").point.positions.numpy().astype(np.float64)
        if len(p) > n_points:
            p = p[np.sort(np.random.default_rng(seed).choice(len(p), n_points, replace=False))]
        p = p + np.asarray(shift)
        sensor = np.asarray(vp, dtype=np.float64) + np.asarray(shift)
        row = {"file": f.name, "n_points": len(p), **_verdict(p, seed)}
        got = {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for name, kw in (("sensor", {"viewpoint": sensor}), ("rule", {}), ("no_rule", {})):
                t0 = time.perf_counter()
                with _rule_off() if name == "no_rule" else contextlib.nullcontext():
                    got[name] = oc.refine_normals_array(p, seed=seed, return_confidence=False, model=model, **kw)
                row[f"seconds_{name}"] = time.perf_counter() - t0
        d, e = (angle_errors(got[k], got["sensor"], oriented=False) for k in ("rule", "no_rule"))
        sens = np.broadcast_to(sensor, p.shape)
        row.update(rule_median=float(np.median(d)), rule_p999=float(np.percentile(d, 99.9)), rule_max=float(d.max()),
                   rule_over_001=int((d > 0.01).sum()), no_rule_median=float(np.median(e)),
                   no_rule_rms=float(np.sqrt((e ** 2).mean())),
                   **{f"facing_{k}": facing(v, p, sens) for k, v in got.items()})
        print(f"{f.name} | {row.get('one_view')} | {row['rule_median']:.2g} / {row['rule_p999']:.2f} / "
              f"{row['rule_max']:.1f}, {row['rule_over_001']} | {row['no_rule_median']:.2f} / {row['no_rule_rms']:.2f} | "
              f"{row['facing_sensor']:.2f} / {row['facing_rule']:.2f} / {row['facing_no_rule']:.2f} | "
              f"{row['seconds_sensor']:.1f} / {row['seconds_rule']:.1f} / {row['seconds_no_rule']:.1f}", flush=True)
        out.append(row)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="meshes whose virtual scans are judged ('' for none)")
    ap.add_argument("--protocol", default="test", help="shapes whose protocol clouds are judged ('' for none)")
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--n-points", type=int, default=100_000, help="points per protocol cloud")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    ap.add_argument("--open-sheet", action="store_true", help="also refine the slab's top face with and without")
    ap.add_argument("--real", default=None, help="folder of real frames (PCD with VIEWPOINT), moved by --shift")
    ap.add_argument("--shift", default="100,-50,20", help="metres, x,y,z")
    ap.add_argument("--model", default=None, help="weights file for the refinements (default: the shipped one)")
    a = ap.parse_args(argv)

    from tqdm import tqdm

    from ocmg_o3d.eval.protocol import list_shapes, make_variants
    from ocmg_o3d.eval.scan_bench import make_scans

    rows = []
    for shape in tqdm(list_shapes(a.shapes) if a.shapes else [], desc="scans"):
        sc = make_scans(shape, merged=3, seed=a.seed, max_points=a.max_points)
        for kind in ("view", "merged"):
            rows.append({"shape": shape.name, "cloud": kind, **_verdict(sc[kind].points, a.seed)})
    for shape in tqdm(list_shapes(a.protocol) if a.protocol else [], desc="protocol shapes"):
        for var in make_variants(shape, n_points=a.n_points):
            rows.append({"shape": shape.name, "cloud": var.variant, **_verdict(var.points, a.seed)})
    print("shape | cloud | orientation | guess points | one view | one-sided | occluded")
    for r in rows:
        if r["guess_points"]:
            print(f"{r['shape']} | {r['cloud']} | {r['orientation']} | {r['guess_points']} | {r.get('one_view')} | "
                  f"{r.get('one_sided', float('nan')):.3f} | {r.get('occluded', float('nan')):.3f}")
    for cloud in sorted({r["cloud"] for r in rows}):
        sel = [r for r in rows if r["cloud"] == cloud]
        print(f"{cloud}: {len(sel)} clouds, {sum(bool(r['guess_points']) for r in sel)} with guessed signs, "
              f"{sum(bool(r.get('one_view')) for r in sel)} taken as one view")
    sheet = _open_sheet(a.seed, a.model) if a.open_sheet else []
    real = _real(a.real, [float(x) for x in a.shift.split(",")], a.seed, model=a.model) if a.real else []
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"verdicts": rows, "open_sheet": sheet, "real": real}, f, indent=1)
        print("wrote", a.out)


if __name__ == "__main__":
    main()
