"""Benchmark runner: estimators x shapes x protocol variants -> tables and a PGP plot.

Estimators are named:

- ``o3d-k<K>``: Open3D ``estimate_normals`` (KNN K) + ``orient_normals_consistent_tangent_plane(K)``;
- ``o3d-pca<K>-mst<M>``: the same with separate sizes (the authors' setting is ``o3d-pca112-mst10``);
- ``meshlab-k<K>``: MeshLab's point-cloud normals (pymeshlab ``compute_normal_for_point_clouds``, K
  neighbours: PCA with MeshLab's own consistent orientation), a normal source independent of Open3D;
- ``jet-k<K>``: degree-2 jet fitting on K neighbours + Open3D's MST with K (:mod:`ocmg_o3d.eval.jet`),
  CGAL's default normal pipeline (``jet_estimate_normals`` + ``mst_orient_normals``) written from its
  description;
- ``ipsr``: iPSR (Hou et al. 2022), iterated Poisson reconstruction from random normals
  (:mod:`ocmg_o3d.eval.ipsr`), the strongest viewpoint-free orientation method that runs on a CPU;
- ``init``: ocmg_o3d's data-driven initialiser (:func:`ocmg_o3d.estimate_initial_normals`, its defaults:
  with the sign repair and the Poisson sign check of :mod:`ocmg_o3d.poisson_check`);
  ``init-nocheck``: without the Poisson check (``poisson_signs=False``, the default before 2026-12-18);
  ``init-norepair``: without either (``sign_repair=False, poisson_signs=False``, the initialiser before both);
  ``init-poisson``: with the check named explicitly (``poisson_signs=True``, today the same as ``init``);
- ``ocmg``, ``ocmg-fast``, ``ocmg-balanced``, ``ocmg-accurate``: :func:`ocmg_o3d.refine_normals_array` in
  that mode (default: ``auto``; before 2026-12-24 ``fast``, so older result files' ``ocmg`` rows are
  ``fast``'s), initialised by ``init``, with the shipped model or ``model``;
- ``ocmg@<estimator>``: the same network (default mode) refining another estimator's normals,
  e.g. ``ocmg@o3d-k30`` (timed together: the other estimator plus the refinement).

The Open3D baselines are called as a user would (raw coordinates, float64),
except that the MST runs on a copy jittered by 1e-6 of the bounding-box
diagonal, without which Open3D needs minutes per cloud on planar parts.
"""

from __future__ import annotations

import json
import re
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import metrics, protocol

__all__ = ["Estimator", "get_estimator", "run_benchmark", "render_markdown", "plot_pgp"]


@dataclass(frozen=True)
class Estimator:
    """A named normal estimator ``fn(points (N,3) float64, seed) -> normals (N,3)``."""

    name: str
    fn: Callable[[np.ndarray, int], np.ndarray]
    description: str


def _o3d_mst(points: np.ndarray, normals: np.ndarray, k_mst: int, seed: int) -> np.ndarray:
    """Open3D's ``orient_normals_consistent_tangent_plane(k_mst)`` on a copy jittered by 1e-6 of the diagonal."""
    import open3d as o3d

    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    jit = points + np.random.default_rng(seed).normal(scale=1e-6 * diag, size=points.shape)
    pj = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(jit))
    pj.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    pj.orient_normals_consistent_tangent_plane(k_mst)
    return np.asarray(pj.normals, dtype=np.float64).copy()


def _o3d_pca_mst(points: np.ndarray, k_pca: int, k_mst: int, seed: int) -> np.ndarray:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k_pca))
    return _o3d_mst(points, np.asarray(pc.normals), k_mst, seed)


def _jet_mst(points: np.ndarray, k: int, seed: int) -> np.ndarray:
    from .jet import jet_normals

    return _o3d_mst(points, jet_normals(points, k), k, seed)


def _meshlab(points: np.ndarray, k: int) -> np.ndarray:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.ascontiguousarray(points, dtype=np.float64)))
    ms.compute_normal_for_point_clouds(k=k, smoothiter=0)
    n = np.asarray(ms.current_mesh().vertex_normal_matrix(), dtype=np.float64)
    if n.shape != points.shape:  # pymeshlab keeps vertex order; refuse anything else rather than misalign
        raise RuntimeError(f"pymeshlab returned {n.shape} normals for {points.shape} points")
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _ocmg(points, seed, *, mode, source, model):
    from ..refine import refine_normals_array

    init = None if source is None else source.fn(points, seed)
    return refine_normals_array(points, init=init, model=model, mode=mode, seed=seed, return_confidence=False)


_OCMG = re.compile(r"ocmg(?:-(auto|fast|balanced|accurate))?(?:@(.+))?")


def _ocmg_source(name: str) -> str | None:
    """The estimator an ``ocmg`` estimator starts from (``init`` by default); None for others."""
    m = _OCMG.fullmatch(name)
    return None if m is None else (m.group(2) or "init")


def _ocmg_mode(name: str) -> str:
    return _OCMG.fullmatch(name).group(1) or "auto"


def get_estimator(name: str, *, model=None) -> Estimator:
    """Resolve an estimator name (see the module docstring); ``model`` is used by the ``ocmg`` ones."""
    m = _OCMG.fullmatch(name)
    if m:
        mode = m.group(1) or "auto"
        source = get_estimator(m.group(2)) if m.group(2) else None
        if source is not None and source.name.startswith("ocmg"):
            raise ValueError(f"estimator {name!r}: the source of ocmg@ must not be ocmg itself")
        what = source.description if source is not None else "the data-driven initialiser"
        return Estimator(name, lambda p, s: _ocmg(p, s, mode=mode, source=source, model=model),
                         f"ocmg_o3d network ({mode} mode) refining {what}")
    m = re.fullmatch(r"o3d-k(\d+)", name)
    if m:
        k = int(m.group(1))
        return Estimator(name, lambda p, s: _o3d_pca_mst(p, k, k, s), f"Open3D PCA k={k} + MST k={k}")
    m = re.fullmatch(r"o3d-pca(\d+)-mst(\d+)", name)
    if m:
        k, km = int(m.group(1)), int(m.group(2))
        return Estimator(name, lambda p, s: _o3d_pca_mst(p, k, km, s), f"Open3D PCA k={k} + MST k={km}")
    m = re.fullmatch(r"meshlab-k(\d+)", name)
    if m:
        k = int(m.group(1))
        return Estimator(name, lambda p, s: _meshlab(p, k), f"MeshLab PCA k={k} + its own orientation")
    m = re.fullmatch(r"jet-k(\d+)", name)
    if m:
        k = int(m.group(1))
        return Estimator(name, lambda p, s: _jet_mst(p, k, s), f"degree-2 jet fitting k={k} + MST k={k} "
                         "(CGAL's default pipeline, written from its description)")
    if name == "ipsr":
        from .ipsr import ipsr_normals

        return Estimator(name, lambda p, s: ipsr_normals(p, seed=s), "iPSR (iterated screened Poisson, random start)")
    if name in ("init", "init-nocheck", "init-norepair", "init-poisson"):
        from ..initializer import estimate_initial_normals

        repair, check = name != "init-norepair", name in ("init", "init-poisson")
        return Estimator(name, lambda p, s: estimate_initial_normals(p, sign_repair=repair, poisson_signs=check,
                                                                     seed=s),
                         "ocmg_o3d data-driven PCA + MST initialiser" + ("" if repair else ", without sign repair")
                         + (", with the Poisson sign check" if check else ", without the Poisson sign check"))
    raise ValueError(f"unknown estimator {name!r}; use o3d-k<K>, o3d-pca<K>-mst<M>, meshlab-k<K>, jet-k<K>, "
                     "ipsr, init, init-nocheck, init-norepair, init-poisson, "
                     "ocmg[-auto|-fast|-balanced|-accurate] or ocmg@<estimator>")


def _run_shape(shape, estimators: Sequence[str], variants: Sequence[str], n_points: int, seed: int,
               model=None, threads: int | None = None):
    if threads:
        import torch

        torch.set_num_threads(threads)
    rows, angles = [], {}
    ests = [get_estimator(e, model=model) for e in estimators]
    for sample in protocol.make_variants(shape, variants, n_points=n_points, seed=seed):
        done = {}  # estimator -> (normals, seconds) of this cloud
        for est in ests:
            # only an explicit start (ocmg@X) is reused: plain ocmg starts from the built-in initialiser inside
            # refine_normals_array, which then also checks the refined signs (given normals skip that check)
            src = _ocmg_source(est.name) if "@" in est.name else None
            if src in done:
                # ocmg refining an estimator already run on this cloud: reuse its (deterministic) output
                # and charge its time, so the row is timed end to end without computing it twice
                from ..refine import refine_normals_array

                t0 = time.perf_counter()
                normals = refine_normals_array(sample.points, init=done[src][0], model=model,
                                               mode=_ocmg_mode(est.name), seed=seed, return_confidence=False)
                dt = time.perf_counter() - t0 + done[src][1]
            else:
                t0 = time.perf_counter()
                normals = est.fn(sample.points, seed)
                dt = time.perf_counter() - t0
            done[est.name] = (normals, dt)
            sc, ang = metrics.score(normals, sample, return_angles=True)
            rows.append({"estimator": est.name, "shape": sample.shape, "variant": sample.variant,
                         "seconds": dt, "n_points": len(sample.points), **sc.as_dict()})
            angles[(est.name, sample.shape, sample.variant)] = {
                k: v.astype(np.float32) for k, v in ang.items()}
    return rows, angles


def run_benchmark(shapes: Sequence, estimators: Sequence[str], *, variants: Sequence[str] = protocol.VARIANTS,
                  n_points: int = 100_000, seed: int = 0, jobs: int = 1, progress: bool = True, model=None):
    """Run ``estimators`` over ``shapes`` x ``variants``.

    With ``jobs > 1`` shapes run in that many processes, each with one torch
    thread (timings are then per core). ``model``: weights path for the
    ``ocmg`` estimators (default: the shipped model).

    Returns
    -------
    rows : list of dict
        One per (estimator, shape, variant): the :class:`~ocmg_o3d.eval.metrics.ShapeScore`
        fields plus ``seconds`` and ``n_points``.
    angles : dict
        ``(estimator, shape, variant) -> {"rmse_u", "rmse_o", "cnd_u", "cnd_o": float32 angles}``.
    """
    from tqdm import tqdm

    for e in estimators:
        get_estimator(e, model=model)  # fail fast on a bad name
    rows, angles = [], {}
    bar = tqdm(total=len(shapes), desc="bench shapes", disable=not progress)
    if jobs <= 1:
        for s in shapes:
            r, a = _run_shape(s, estimators, variants, n_points, seed, model)
            rows += r
            angles.update(a)
            bar.update()
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(_run_shape, s, list(estimators), list(variants), n_points, seed,
                              None if model is None else str(model), 1) for s in shapes]
            for f in futs:
                r, a = f.result()
                rows += r
                angles.update(a)
                bar.update()
    bar.close()
    return rows, angles


def _table(rows, estimators, variants, metric_pair, title):
    head = ["Method"] + [f"{m} {v}" for m in ("RMSE", "CND") for v in list(variants) + ["Avg"]]
    out = [f"**{title}**", "", "| " + " | ".join(head) + " | sec/100K | flipped |",
           "|" + "---|" * (len(head) + 2)]
    for est in estimators:
        er = [r for r in rows if r["estimator"] == est]
        cells = []
        for key in metric_pair:
            per_v = [np.mean([r[key] for r in er if r["variant"] == v]) for v in variants]
            cells += [f"{x:.2f}" for x in per_v] + [f"**{np.mean(per_v):.2f}**"]
        sec = np.mean([r["seconds"] * 1e5 / r["n_points"] for r in er])
        flips = sum(bool(r["flipped"]) for r in er)
        out.append(f"| {est} | " + " | ".join(cells) + f" | {sec:.1f} | {flips}/{len(er)} |")
    return "\n".join(out)


def render_markdown(rows, estimators, variants=protocol.VARIANTS) -> str:
    """The paper's table layout, unoriented and oriented, as markdown."""
    shapes = sorted({r["shape"] for r in rows})
    parts = [
        _table(rows, estimators, variants, ("rmse_u", "cnd_u"), "Unoriented normals (degrees, 0-90)"),
        "",
        _table(rows, estimators, variants, ("rmse_o", "cnd_o"), "Oriented normals (degrees, 0-180)"),
        "",
        f"Shapes ({len(shapes)}): {', '.join(shapes)}. Each cell: mean over shapes of the per-shape "
        "RMSE on the fixed 5000-point subset. `flipped`: clouds whose normals were mostly reversed and "
        "were flipped as a whole before oriented scoring.",
    ]
    est_names = {e: get_estimator(e).description for e in estimators}
    parts += ["", "Estimators: " + "; ".join(f"`{k}` = {v}" for k, v in est_names.items()) + "."]
    return "\n".join(parts)


def _avg(rows, est, key, variants):
    return float(np.mean([np.mean([r[key] for r in rows if r["estimator"] == est and r["variant"] == v])
                          for v in variants]))


def ratios_markdown(rows, estimators, baseline: str, variants=protocol.VARIANTS) -> str:
    """Each estimator's 6-variant averages and seconds as ratios to ``baseline`` (same run)."""
    out = [f"| Method | unoriented RMSE / {baseline} | oriented RMSE / {baseline} | seconds / {baseline} |",
           "|---|---|---|---|"]
    sec = {e: np.mean([r["seconds"] * 1e5 / r["n_points"] for r in rows if r["estimator"] == e]) for e in estimators}
    for e in estimators:
        out.append(f"| {e} | {_avg(rows, e, 'rmse_u', variants) / _avg(rows, baseline, 'rmse_u', variants):.3f} | "
                   f"{_avg(rows, e, 'rmse_o', variants) / _avg(rows, baseline, 'rmse_o', variants):.3f} | "
                   f"{sec[e] / sec[baseline]:.2f} |")
    return "\n".join(out)


def regressions(rows, estimator: str, reference: str, *, key: str = "rmse_o", tol: float = 1.0):
    """``(shape, variant, estimator value, reference value)`` where ``estimator`` is worse by more than ``tol``."""
    ref = {(r["shape"], r["variant"]): r[key] for r in rows if r["estimator"] == reference}
    bad = [(r["shape"], r["variant"], r[key], ref[(r["shape"], r["variant"])]) for r in rows
           if r["estimator"] == estimator and (r["shape"], r["variant"]) in ref
           and r[key] > ref[(r["shape"], r["variant"])] + tol]
    return sorted(bad, key=lambda t: t[3] - t[2])


def regressions_markdown(rows, pairs, *, tol: float = 1.0) -> str:
    """Lists, for each ``(estimator, reference)`` pair, the clouds made worse by more than ``tol`` degrees."""
    out = []
    for est, ref in pairs:
        bad = regressions(rows, est, ref, tol=tol)
        n = sum(1 for r in rows if r["estimator"] == est)
        out.append(f"- `{est}` vs its start `{ref}`: {len(bad)} of {n} clouds worse by > {tol:g} deg oriented RMSE"
                   + (": " + ", ".join(f"{s}/{v} {a:.2f} vs {b:.2f}" for s, v, a, b in bad) if bad else ""))
    return "\n".join(out)


def per_shape_markdown(rows, estimators, key: str = "rmse_o") -> str:
    """Per-shape table of one metric (averaged over variants)."""
    shapes = sorted({r["shape"] for r in rows})
    out = ["| shape | " + " | ".join(estimators) + " |", "|" + "---|" * (len(estimators) + 1)]
    for s in shapes:
        cells = [np.mean([r[key] for r in rows if r["shape"] == s and r["estimator"] == e]) for e in estimators]
        out.append(f"| {s} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
    return "\n".join(out)


def plot_pgp(angles, estimators, path) -> None:
    """PGP-alpha curves (unoriented and oriented, all clouds pooled) to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, top in ((axes[0], "rmse_u", 90.0), (axes[1], "rmse_o", 180.0)):
        for est in estimators:
            a = np.concatenate([v[key] for (e, _, _), v in angles.items() if e == est])
            x, y = metrics.pgp_curve(a, max_angle=top)
            ax.plot(x, 100 * y, label=f"{est} (AUC {metrics.pgp_auc(a, max_angle=top):.3f})")
        ax.set_xlabel("angle threshold alpha (degrees)")
        ax.set_ylabel("PGP(alpha) %")
        ax.set_title("unoriented" if key == "rmse_u" else "oriented")
        ax.set_xlim(0, top if key == "rmse_u" else 90)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_per_shape(rows, estimators, path, *, key: str = "rmse_o") -> None:
    """Horizontal bars of one metric per shape (mean over variants), one bar per estimator, to ``path`` (PNG).

    Needs only the saved rows, so it is drawn for merged runs too.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = sorted({r["shape"] for r in rows})
    ests = [e for e in estimators if any(r["estimator"] == e for r in rows)]
    height = 0.8 / max(len(ests), 1)
    fig, ax = plt.subplots(figsize=(9, 0.11 * len(shapes) * max(len(ests), 2) + 1.2))
    y = np.arange(len(shapes))
    for i, e in enumerate(ests):
        vals = [np.mean([r[key] for r in rows if r["shape"] == s and r["estimator"] == e] or [np.nan])
                for s in shapes]
        ax.barh(y + i * height, vals, height, label=f"{e} (mean {np.nanmean(vals):.2f})")
    ax.set_yticks(y + height * (len(ests) - 1) / 2)
    ax.set_yticklabels(shapes, fontsize=8)
    ax.margins(y=0.01)
    ax.invert_yaxis()
    what = {"rmse_o": "oriented RMSE", "rmse_u": "unoriented RMSE", "cnd_o": "oriented CND", "cnd_u": "unoriented CND"}
    ax.set_xlabel(f"{what.get(key, key)} (degrees, mean over variants)")
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report_markdown(rows, estimators, variants=protocol.VARIANTS, *, baseline: str = "") -> str:
    """The full benchmark report: tables, ratios to ``baseline``, refinement regressions, per-shape errors."""
    md = render_markdown(rows, estimators, variants)
    if baseline:
        md += "\n\nRatios to the baseline (6-variant averages; seconds per 100K):\n\n"
        md += ratios_markdown(rows, estimators, baseline, variants)
    pairs = [(e, e.split("@", 1)[1] if "@" in e else "init") for e in estimators if e.startswith("ocmg")]
    pairs = [(e, r) for e, r in pairs if r in estimators]
    if pairs:
        md += "\n\nClouds the refinement made worse:\n\n" + regressions_markdown(rows, pairs)
    md += "\n\nPer-shape oriented RMSE (mean over variants):\n\n" + per_shape_markdown(rows, estimators)
    return md


def load_results(paths) -> list:
    """Rows of one or more ``results.json`` files; a later file's row replaces an earlier one's for the
    same (estimator, shape, variant)."""
    merged = {}
    for p in paths:
        for r in json.loads(Path(p).read_text()):
            merged[(r["estimator"], r["shape"], r["variant"])] = r
    return list(merged.values())


def save_results(rows, path) -> None:
    """Write the raw rows as JSON (tables can be re-rendered from it)."""
    Path(path).write_text(json.dumps(rows, indent=0))
