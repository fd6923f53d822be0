"""BENCHMARKS.md section 4l: models scored end to end, as refine_normals runs them, on held-apart train shapes.

    python scripts/validate_pipeline.py --models shipped,runs/eval/sel.safetensors --names benchy3d,casting \\
        --out out/vp0.json
    python scripts/validate_pipeline.py --models shipped,runs/eval/sel.safetensors --names feline,skull \\
        --out out/vp1.json
    python scripts/validate_pipeline.py --merge out/vp0.json,out/vp1.json

(``--merge`` also joins runs of other models on the same clouds.)

For every cloud (the protocol's variants of each shape, 100K points, seed 0)
the default initialiser runs once (:func:`ocmg_o3d.estimate_initial_normals`,
its Poisson check and sign repair on); every model then refines those normals
(``refine_normals_array(points, init=..., model=...)``, fast mode: its scale
selector, then its network). The ``selector`` row is the first model's scale
selector alone on the same normals, as refine_normals feeds its network. Each
cell is the unoriented RMSE (degrees) on the protocol's 5,000 evaluation
points against the annotated normals, averaged over the shapes. Oriented
errors are not given: with ``init=`` the refined normals' own sign check does
not run, so they would not be the default's.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

VARIANTS = "clean,low,med,high,stripe,gradient"


def _score(normals, sample) -> float:
    from ocmg_o3d.eval.metrics import angle_errors, rmse

    e = sample.eval_idx
    return rmse(angle_errors(normals[e], sample.normals[e], oriented=False))


def _run(a) -> list[dict]:
    import torch
    from tqdm import tqdm

    from ocmg_o3d.eval import protocol
    from ocmg_o3d.initializer import estimate_initial_normals
    from ocmg_o3d.net.patches import prepared_cloud
    from ocmg_o3d.net.scales import select_scales
    from ocmg_o3d.refine import _resolve_model, refine_normals_array

    torch.set_num_threads(a.threads)
    names = a.models.split(",")
    models = [_resolve_model(None if m == "shipped" else m) for m in names]
    rows = []
    shapes = protocol.list_shapes("train", names=a.names.split(","))
    bar = tqdm(total=len(shapes) * len(a.variants.split(",")), desc="clouds", disable=a.no_progress)
    for shape in shapes:
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            t0 = time.time()
            init = estimate_initial_normals(s.points, seed=a.seed)
            row = {"shape": s.shape, "variant": s.variant, "init": _score(init, s)}
            c = prepared_cloud(s.points, init)
            row["selector"] = _score(select_scales(c.points, c.init, models[0].scale_selector, seed=a.seed,
                                                   tree=c.tree), s)
            for name, m in zip(names, models):
                row[name] = _score(refine_normals_array(s.points, init=init, model=m, seed=a.seed, mode="fast",
                                                        return_confidence=False), s)
            row["seconds"] = round(time.time() - t0, 1)
            rows.append(row)
            bar.update()
    bar.close()
    return rows


def _joined(rows: list[dict]) -> list[dict]:
    """Rows of several runs, one per cloud: runs of other models on the same cloud are joined (their
    ``init`` and ``selector`` cells must agree: the same cloud and initialiser)."""
    out: dict = {}
    for r in rows:
        key = (r["shape"], r["variant"])
        if key in out:
            for c in ("init", "selector"):
                if abs(out[key][c] - r[c]) > 1e-9:
                    raise SystemExit(f"{key}: {c} is {out[key][c]} in one file and {r[c]} in another")
            r = {**out[key], **r, "seconds": out[key]["seconds"] + r["seconds"]}
        out[key] = r
    return list(out.values())


def _table(rows: list[dict], variants: list[str]) -> str:
    import numpy as np

    cols = [k for k in rows[0] if k not in ("shape", "variant", "seconds")]
    out = ["| | " + " | ".join(variants) + " | avg | / init (avg) |", "|---" * (len(variants) + 3) + "|"]
    for c in cols:
        per = [float(np.mean([r[c] for r in rows if r["variant"] == v])) for v in variants]
        init = [float(np.mean([r["init"] for r in rows if r["variant"] == v])) for v in variants]
        out.append(f"| {c} | " + " | ".join(f"{x:.3f}" for x in per)
                   + f" | {np.mean(per):.3f} | {np.mean(per) / np.mean(init):.4f} |")
    shapes = sorted({r["shape"] for r in rows})
    out.append(f"\n{len(rows)} clouds: {', '.join(shapes)} x {', '.join(variants)}")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="shipped", help="comma-separated: shipped, a shipped name or a weights file")
    ap.add_argument("--names", default="benchy3d,casting,feline,skull",
                    help="held-apart train shapes (ocmg-o3d train's default)")
    ap.add_argument("--variants", default=VARIANTS)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="JSON of the per-cloud rows")
    ap.add_argument("--merge", default=None, help="comma-separated JSON files of earlier runs: print their table")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.merge:
        rows = _joined([r for f in a.merge.split(",") for r in json.loads(Path(f).read_text())])
    else:
        warnings.simplefilter("ignore")  # open shapes warn that their global sign is a guess; unoriented here
        rows = _run(a)
        if a.out:
            Path(a.out).parent.mkdir(parents=True, exist_ok=True)
            Path(a.out).write_text(json.dumps(rows, indent=1) + "\n")
    print(_table(rows, [v for v in a.variants.split(",") if any(r["variant"] == v for r in rows)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
