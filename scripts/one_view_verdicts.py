"""BENCHMARKS.md section 4y: which open clouds without a sensor the initialiser takes as one view.

For each mesh of ``--shapes``, the virtual single view and merged scan of ``ocmg-o3d bench-scans`` (no viewpoint,
the mesh's frame, at most ``--max-points`` points), and for each shape of ``--protocol`` its six protocol clouds,
runs the initialiser and prints, for the clouds whose global sign is a guess (open, no sensor), whether they pass
as one view and the two numbers that decide it (the one-sided share and the occluded share seen from the place
found). The refiner makes the scan selector's normals final on the clouds that pass.

Example (the rows of section 4y; about 4 min on 2 cores)::

    python scripts/one_view_verdicts.py --shapes test --protocol test --out out/one_view.json
"""
from __future__ import annotations

import argparse
import json
import warnings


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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test", help="meshes whose virtual scans are judged ('' for none)")
    ap.add_argument("--protocol", default="test", help="shapes whose protocol clouds are judged ('' for none)")
    ap.add_argument("--max-points", type=int, default=50_000)
    ap.add_argument("--n-points", type=int, default=100_000, help="points per protocol cloud")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for the rows")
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
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1)
        print("wrote", a.out)


if __name__ == "__main__":
    main()
