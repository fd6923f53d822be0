"""BENCHMARKS.md section 9: does the returned confidence find the wrongly signed points (a test split sample).

For each protocol cloud of ``--shapes`` / ``--names`` / ``--variants`` (100K points, seed 0), refines with
:func:`ocmg_o3d.refine_normals_array` (the default model and options, the confidence returned) and, on the
protocol's 5,000 evaluation points, calls a point *wrong* when its oriented normal is more than 90 deg from the
annotated one (no global flip: the confidence is about the sign a user gets). It prints per cloud the share of
wrong points, their mean confidence against the right points', the area under the ROC curve of ``1 - confidence``
as a detector of wrong points (0.5: no better than chance; 1: every wrong point below every right one), and the
wrong share among the points under each confidence threshold of ``--thresholds``; then the same over all clouds
pooled. With ``--vote-check`` it refines each cloud again with ``flip_margin=0`` (the network's vote decides every
sign): the points whose sign differs are those whose vote is against the sign returned, which the confidence (the
vote's magnitude) does not tell apart; it prints how many there are, how many of them are wrong, and the AUROC of a
confidence set to 0 at them ("applied": the confidence in the sign returned).

Example (every other test shape, the six variants in turn, as section 4's iPSR sample)::

    python scripts/confidence_calibration.py --shapes test --every 2 --out out/confidence.json
    python scripts/confidence_calibration.py --names abc_00994122,cad_part,cheburashka,genus3 --variants med,high \
        --vote-check --out out/confidence_hard.json
"""
from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from ocmg_o3d.eval.metrics import auroc


def _row(conf: np.ndarray, wrong: np.ndarray, thresholds) -> dict:
    return {"points": int(len(conf)), "wrong_share": float(wrong.mean()),
            "conf_wrong": float(conf[wrong].mean()) if wrong.any() else float("nan"),
            "conf_right": float(conf[~wrong].mean()) if (~wrong).any() else float("nan"),
            "auroc": auroc(1.0 - conf, wrong),
            "below": {str(t): [int((conf < t).sum()), float(wrong[conf < t].mean()) if (conf < t).any()
                               else float("nan")] for t in thresholds}}


def _line(label: str, row: dict) -> str:
    """One table line of :func:`_row`'s numbers."""
    below = " | ".join(f"{100 * share:.1f} ({count})" for count, share in row["below"].values())
    return (f"{label} | {100 * row['wrong_share']:.2f} | {row['conf_wrong']:.2f} / {row['conf_right']:.2f} | "
            f"{row['auroc']:.3f} | {below}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--names", default="", help="comma-separated subset of shape names")
    ap.add_argument("--variants", default="", help="comma-separated; default: the six, in turn with --every")
    ap.add_argument("--every", type=int, default=1,
                    help="every k-th shape by name; without --variants each takes the next variant in turn")
    ap.add_argument("--thresholds", default="0.1,0.3,0.5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--vote-check", action="store_true", help="also refine with flip_margin=0 (see above)")
    ap.add_argument("--out", default=None, help="JSON file for the rows")
    a = ap.parse_args(argv)

    import ocmg_o3d as oc
    from ocmg_o3d.eval.protocol import VARIANTS, eval_subset, list_shapes, make_variants

    thresholds = [float(t) for t in a.thresholds.split(",")]
    shapes = list_shapes(a.shapes, names=a.names.split(",") if a.names else None)[:: max(1, a.every)]
    rows, pooled, applied = [], ([], []), []
    print("cloud | wrong % | conf wrong / right | AUROC | " + " | ".join(f"wrong % under {t}" for t in thresholds))
    for i, shape in enumerate(shapes):
        variants = a.variants.split(",") if a.variants else (
            [VARIANTS[i % len(VARIANTS)]] if a.every > 1 else list(VARIANTS))
        for s in make_variants(shape, variants, n_points=100_000, seed=a.seed):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the guess's OrientationWarning: the confidence says it
                n, c = oc.refine_normals_array(s.points, seed=a.seed)
            q = eval_subset(len(s.points))
            wrong = np.einsum("ij,ij->i", n[q], s.normals[q]) < 0
            row = {"shape": s.shape, "variant": s.variant, **_row(c[q], wrong, thresholds)}
            if a.vote_check:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    n0 = oc.refine_normals_array(s.points, seed=a.seed, flip_margin=0.0, return_confidence=False)
                against = np.einsum("ij,ij->i", n[q], n0[q]) < 0
                applied.append(np.where(against, 0.0, c[q]))
                row.update(vote_against=int(against.sum()), vote_against_wrong=int((against & wrong).sum()),
                           conf_vote_against=float(c[q][against].mean()) if against.any() else float("nan"),
                           auroc_applied=auroc(1.0 - applied[-1], wrong))
                print(f"  vote against the sign returned: {row['vote_against']} points, {row['vote_against_wrong']} "
                      f"of them wrong, their confidence {row['conf_vote_against']:.2f}; AUROC applied "
                      f"{row['auroc_applied']:.3f}", flush=True)
            rows.append(row)
            pooled[0].append(c[q])
            pooled[1].append(wrong)
            print(_line(f"{s.shape} {s.variant}", row), flush=True)
    if rows:
        allr = _row(np.concatenate(pooled[0]), np.concatenate(pooled[1]), thresholds)
        print(_line(f"pooled ({len(rows)} clouds)", allr))
        if applied:
            allr["auroc_applied"] = auroc(1.0 - np.concatenate(applied), np.concatenate(pooled[1]))
            print(f"pooled AUROC applied {allr['auroc_applied']:.3f}")
        if a.out:
            with open(a.out, "w") as f:
                json.dump({"clouds": rows, "pooled": allr}, f, indent=1)
            print("wrote", a.out)


if __name__ == "__main__":
    main()
