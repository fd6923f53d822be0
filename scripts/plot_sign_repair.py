"""BENCHMARKS.md section 1 (sign repair pictures): render the initialiser's oriented error without and with its sign repair.

    python scripts/plot_sign_repair.py --shapes train --name bunny --variant gradient \\
        --out gallery/sign_repair_bunny_gradient.png

Three panels of the same cloud: the true normals (RGB), the oriented angle
error of :func:`ocmg_o3d.estimate_initial_normals` with ``sign_repair=False``
and with the default ``sign_repair=True`` (blue 0 deg ... red >= 90 deg, so
wrongly oriented regions are red). ``--shapes analytic`` uses the project's
own analytic shapes (no shared data needed). ``--poisson`` adds a fourth
panel: the repair and the Poisson sign check (``poisson_signs=True``,
BENCHMARKS.md section 4f).

    python scripts/plot_sign_repair.py --shapes test --name cheburashka --variant low --poisson \
        --out gallery/poisson_check_cheburashka_low.png
"""
from __future__ import annotations

import argparse


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="analytic", help="train | test | analytic | FOLDER[:split]")
    ap.add_argument("--name", default="sheet_analytic")
    ap.add_argument("--variant", default="clean")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--view", default="1.0,-1.2,0.8", help="camera direction x,y,z")
    ap.add_argument("--point-size", type=float, default=2.0)
    ap.add_argument("--poisson", action="store_true", help="also the Poisson sign check (a fourth panel)")
    ap.add_argument("--out", default="out/sign_repair.png")
    a = ap.parse_args(argv)

    from ocmg_o3d.eval import metrics, protocol
    from ocmg_o3d.apps.gallery import Renderer, _panel, error_colors, normal_colors
    from ocmg_o3d.initializer import estimate_initial_normals

    shape = protocol.list_shapes(a.shapes, names=[a.name])[0]
    s = next(protocol.make_variants(shape, (a.variant,), n_points=a.points, seed=a.seed))
    titles, errors = ["true normals"], []
    runs = [(False, False), (True, False)] + [(True, True)] * a.poisson
    for repair, check in runs:
        n = estimate_initial_normals(s.points, sign_repair=repair, poisson_signs=check, seed=a.seed)
        ang = metrics.angle_errors(n, s.normals, oriented=True)
        sc = metrics.score(n, s)
        errors.append(ang)
        what = "+ poisson_signs" if check else f"sign_repair={repair}"
        titles.append(f"{what}\noriented RMSE {sc.rmse_o:.1f} deg, {100 * (ang > 90).mean():.1f} % reversed")
    view = tuple(float(v) for v in a.view.split(","))
    r = Renderer()
    images = [r.cloud(s.points, normal_colors(s.normals), view=view, point_size=a.point_size)]
    images += [r.cloud(s.points, error_colors(ang, vmax=90.0), view=view, point_size=a.point_size) for ang in errors]
    _panel(images, titles, a.out, f"initialiser signs, {s.shape} / {s.variant}, {len(s.points)} points")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
