"""Command line: ``ocmg-o3d {demo,init,refine,refine-tiles,reconstruct,denoise,bench,bench-scans,train,ship-model,gallery}``.

Exit codes: 0 success, 1 failure while running, 2 bad arguments or input.
Errors go to stderr as one line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _demo(a) -> int:
    import open3d as o3d
    from tqdm import tqdm

    from .eval import metrics, protocol
    from .initializer import initial_normals
    from .refine import refine_normals

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    samples = list(protocol.make_variants(a.shape, ("clean", a.noise), n_points=a.points, seed=a.seed))
    print(f"shape {a.shape}, {a.points} points, noise '{a.noise}' "
          f"(sigma = {samples[-1].noise_std:.5f})", flush=True)
    for s in tqdm(samples, desc="clouds"):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(s.points))
        t0 = time.perf_counter()
        init = initial_normals(pcd, seed=a.seed)
        t1 = time.perf_counter()
        # the default path, as a user calls it: its own initialiser, then the network and its sign checks
        res = refine_normals(pcd, mode=a.mode, seed=a.seed)
        t2 = time.perf_counter()
        for label, cloud, dt in (("initialiser", init, t1 - t0), ("ocmg_o3d", res, t2 - t1)):
            n = np.asarray(cloud.normals)
            sc = metrics.score(n, s, subset=False)
            wrong = 100 * (metrics.angle_errors(n, s.normals, oriented=True) > 90).mean()
            tqdm.write(f"  {s.variant:6s} {label:11s} {dt:6.2f} s  RMSE unoriented {sc.rmse_u:6.2f} deg, "
                       f"oriented {sc.rmse_o:6.2f} deg, CND oriented {sc.cnd_o:6.2f} deg, "
                       f"wrongly oriented {wrong:.2f} %")
        ply = out / f"{s.shape}_{s.variant}_ocmg.ply"
        o3d.io.write_point_cloud(str(ply), res, write_ascii=False)
        tqdm.write(f"         wrote {ply} (seconds of ocmg_o3d include the initialiser)")
    return 0


def _scan_input(a):
    """Read ``a.input`` for ``init`` / ``refine``: ``(full cloud, valid-row mask, cloud of the valid rows,
    viewpoint, PCD layout or None)``. Invalid (NaN) rows follow ``--invalid``; the viewpoint comes from
    ``--viewpoint``, else ``--sensor-fields``, else the file (PCD VIEWPOINT)."""
    import open3d as o3d

    from .cloud_io import SENSOR_ATTRIBUTE, invalid_rows, pcd_layout, read_cloud

    full = read_cloud(a.input, invalid="error" if a.invalid == "error" else "keep")
    bad = invalid_rows(full)
    if a.invalid == "drop" and bad.any():
        print(f"dropped {int(bad.sum())} of {len(bad)} points: invalid (NaN)")
        full = full.select_by_mask(o3d.core.Tensor(~bad))
        bad = np.zeros(len(full.point.positions), dtype=bool)
    valid = full.select_by_mask(o3d.core.Tensor(~bad)) if bad.any() else full
    if bad.any():
        print(f"{int(bad.sum())} of {len(bad)} points are invalid (NaN): kept in place with NaN normals")
    vp, source = _viewpoint_option(a)
    if a.viewpoint is None and a.sensor_fields:
        names = a.sensor_fields.split(",")
        missing = [k for k in names if k not in valid.point]
        if missing:
            others = sorted(k for k in valid.point if k != "positions")
            raise ValueError(f"--sensor-fields: {a.input} has no attribute {', '.join(missing)}; it has "
                             f"{', '.join(others) if others else 'none besides the positions'}")
        cols = [valid.point[k].numpy().astype(np.float64).reshape(len(valid.point.positions), -1) for k in names]
        vp = np.concatenate(cols, axis=1)
        if vp.shape[1] != 3:
            raise ValueError(f"--sensor-fields {a.sensor_fields} give {vp.shape[1]} columns; need 3 "
                             "(three scalar fields, or one field of three)")
        source = f"--sensor-fields {a.sensor_fields}"
    elif a.viewpoint is None and SENSOR_ATTRIBUTE in valid.point:  # E57 scan poses
        vp = valid.point[SENSOR_ATTRIBUTE].numpy().astype(np.float64)
        source = f"the file's scan poses ({len(np.unique(vp, axis=0))} scanner positions)"
    print(f"viewpoint: {source}" + ("" if vp is not None else
                                    " (closed surfaces outward; a cloud in its camera's frame faces the origin "
                                    "if that passes as the sensor, else open surfaces' global sign is a guess)"))
    layout = pcd_layout(a.input) if Path(a.output).suffix.lower() == ".pcd" else None
    return full, bad, valid, vp, layout


def _write_scan(a, full, bad, res, layout, extra: dict | None = None) -> None:
    """Write ``res`` (normals of the valid rows) back in ``full``'s rows, NaN normals at invalid ones."""
    import open3d as o3d

    from .cloud_io import write_cloud

    out = full.clone()
    n = np.full((len(bad), 3), np.nan)
    n[~bad] = res.point.normals.numpy()
    out.point.normals = o3d.core.Tensor(n)
    for key, val in (extra or {}).items():
        col = np.full((len(bad),) + val.shape[1:], np.nan, dtype=val.dtype)
        col[~bad] = val
        out.point[key] = o3d.core.Tensor(col)
    write_cloud(a.output, out, layout=layout)


def _init(a) -> int:
    from .initializer import initial_normals

    full, bad, valid, vp, layout = _scan_input(a)
    res = initial_normals(valid, viewpoint=vp, k=a.k, poisson_signs=a.poisson_signs, seed=a.seed)
    _write_scan(a, full, bad, res, layout)
    print(f"wrote {a.output} ({len(bad)} points)")
    return 0


def _refine(a) -> int:
    from .refine import refine_normals

    full, bad, valid, vp, layout = _scan_input(a)
    init = "cloud" if a.init == "cloud" else None
    t0 = time.perf_counter()
    res = refine_normals(valid, viewpoint=vp, init=init, model=a.model, mode=a.mode, seed=a.seed,
                         precision=a.precision, device=a.device, return_confidence=a.save_confidence,
                         poisson_signs=a.poisson_signs, progress=True)
    dt = time.perf_counter() - t0
    extra, said = None, ""
    if a.save_confidence:  # the sign heads run only for it (about a fifth of the network's time)
        res, conf = res
        extra = {"ocmg_confidence": conf.astype(np.float32)[:, None]}
        said = f"; orientation confidence: median {np.median(conf):.2f}, {100 * (conf < 0.5).mean():.1f} % below 0.5"
    _write_scan(a, full, bad, res, layout, extra)
    print(f"wrote {a.output} ({len(bad)} points, {dt:.1f} s){said}")
    return 0


def _normals_for(a, pcd):
    """The cloud with the normals asked for by ``--normals`` (ocmg, initial or given)."""
    from ._o3d import cloud_normals
    from .initializer import initial_normals
    from .refine import refine_normals

    vp, _ = _viewpoint_option(a)
    if a.normals == "given":
        if cloud_normals(pcd) is None:
            raise ValueError(f"{a.input} has no normals; use --normals ocmg or initial")
        return pcd
    if a.normals == "initial":
        return initial_normals(pcd, viewpoint=vp, seed=a.seed)
    return refine_normals(pcd, viewpoint=vp, model=a.model, seed=a.seed, progress=True)


def _viewpoint_option(a):
    """``(viewpoint, where it came from)``: ``--viewpoint`` (x,y,z, up or none), else the input file's PCD
    VIEWPOINT, else ``(None, "none")``. ``--sensor-fields`` is read by :func:`_scan_input`."""
    from .viewpoint import read_viewpoint

    v = getattr(a, "viewpoint", None)
    if v is None:
        vp = None if getattr(a, "sensor_fields", "") else read_viewpoint(a.input)
        return vp, "none" if vp is None else f"the file's VIEWPOINT {vp.tolist()}"
    vp = _parse_viewpoint(v)
    return vp, "none" if vp is None else ("--viewpoint up" if isinstance(vp, str) else "--viewpoint")


def _parse_viewpoint(v: str | None):
    """``--viewpoint``: ``None`` (absent or 'none'), ``"up"`` or a point ``(3,) float64``."""
    if v is None or v.lower() == "none":
        return None
    if v.lower() == "up":
        return "up"
    try:
        vp = np.array([float(x) for x in v.split(",")], dtype=np.float64)
    except ValueError:
        vp = np.zeros(0)
    if vp.shape != (3,):
        raise ValueError(f"--viewpoint must be x,y,z, 'up' or 'none'; got {v!r}")
    return vp


def _refine_tiles(a) -> int:
    import warnings

    from .distributed import refine_tiles
    from .viewpoint import OrientationWarning

    if a.scheduler and a.local is not None:
        raise ValueError("give --scheduler or --local, not both")
    vp = _parse_viewpoint(a.viewpoint)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", OrientationWarning)
        rep = refine_tiles(a.input, a.output, scheduler=a.scheduler or None,
                           n_workers=2 if a.local is None else a.local, threads_per_worker=a.threads_per_worker,
                           method=a.method, viewpoint=vp,
                           airborne={"auto": None, "yes": True, "no": False}[a.airborne],
                           sensor_fields=tuple(a.sensor_fields.split(",")) if a.sensor_fields else None,
                           invalid=a.invalid, model=a.model, mode=a.mode, seed=a.seed, device=a.device,
                           tile_points=a.tile_points,
                           save_confidence=a.save_confidence, keep_work=a.keep_work, progress=True)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    counts = {s: sum(t.status == s for t in rep.tiles) for s in ("written", "skipped", "failed")}
    print(f"{len(rep.tiles)} tiles: {counts['written']} written, {counts['skipped']} up to date, "
          f"{counts['failed']} failed; {rep.edges} pairs of tile parts stitched, {rep.flipped_parts} parts flipped; "
          f"{rep.seconds:.1f} s; peak RSS client {rep.client_peak_rss_gb:.2f} GB, workers "
          f"{max(rep.worker_peak_rss_gb.values(), default=0):.2f} GB; report: {Path(a.output) / 'report.json'}")
    for t in rep.failed:
        print(f"failed: {t.name}: {t.error}", file=sys.stderr)
    return 1 if rep.failed else 0


def _reconstruct(a) -> int:
    import open3d as o3d

    from .cloud_io import read_cloud
    from .apps.reconstruction import reconstruct

    pcd = _normals_for(a, read_cloud(a.input, invalid="drop"))
    mesh = reconstruct(pcd, depth=a.depth, backend=a.backend, trim=a.trim)
    Path(a.output).parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_triangle_mesh(str(a.output), mesh):
        raise OSError(f"could not write {a.output}")
    print(f"wrote {a.output}: {len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles")
    return 0


def _denoise(a) -> int:
    from .cloud_io import read_cloud, write_cloud
    from .apps.denoising import denoise

    pcd = _normals_for(a, read_cloud(a.input, invalid="drop"))
    res = denoise(pcd, iterations=a.iterations, k=a.k, seed=a.seed)
    if a.renormal:
        res = _normals_for(argparse.Namespace(**{**vars(a), "normals": a.renormal}), res)
    write_cloud(a.output, res)
    print(f"wrote {a.output} ({len(res.point.positions)} points, {a.iterations} iterations, k={a.k})")
    return 0


def _bench(a) -> int:
    from .eval import bench, protocol

    ests = a.estimators.split(",")
    variants = a.variants.split(",")
    out = Path(a.out)
    if a.from_results:  # re-render saved rows (e.g. a split run in several parts); nothing is run
        rows, angles = bench.load_results(a.from_results.split(",")), None
    else:
        shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
        if a.limit:
            shapes = shapes[: a.limit]
        rows, angles = bench.run_benchmark(shapes, ests, variants=variants, n_points=a.points, seed=a.seed,
                                           jobs=a.jobs, model=a.model)
    out.mkdir(parents=True, exist_ok=True)
    bench.save_results(rows, out / "results.json")
    md = bench.report_markdown(rows, ests, variants, baseline=a.baseline)
    (out / "bench.md").write_text(md + "\n")
    bench.plot_per_shape(rows, ests, out / "per_shape.png")
    written = [out / "bench.md", out / "results.json", out / "per_shape.png"]
    if angles is not None:
        bench.plot_pgp(angles, ests, out / "pgp.png")
        written.append(out / "pgp.png")
    print(md)
    print("\nwrote " + ", ".join(map(str, written)))
    return 0


def _bench_scans(a) -> int:
    from .eval import protocol, scan_bench

    ests = a.estimators.split(",")
    rows = []
    kinds = tuple(a.kinds.split(","))
    unknown = set(kinds) - set(scan_bench.KINDS) - set(scan_bench.LIDAR_KINDS)
    if unknown:
        raise ValueError(f"--kinds: unknown {sorted(unknown)}; use "
                         f"{','.join(scan_bench.KINDS + scan_bench.LIDAR_KINDS)}")
    if a.shapes:
        shapes = protocol.list_shapes(a.shapes, names=a.names.split(",") if a.names else None)
        if a.limit:
            shapes = shapes[:a.limit]
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        partial = out / "scan_results.partial.jsonl"
        with open(partial, "w") as fh:
            def on_row(r):
                fh.write(json.dumps(r) + "\n")
                fh.flush()

            rows += scan_bench.run_scan_benchmark(shapes, ests, kinds=kinds, merged=a.merged, seed=a.seed,
                                                  model=a.model, max_points=a.max_points or None, on_row=on_row)
    if a.real:
        files = sorted(Path(a.real).glob("*.pcd"))
        if not files:
            raise ValueError(f"--real {a.real}: no .pcd files there")
        rows += scan_bench.run_real_scans(files, ests, n_points=a.points, seed=a.seed, model=a.model)
    if not rows:
        raise ValueError("nothing to run: give --shapes and/or --real")
    js, md = scan_bench.write_results(rows, Path(a.out))
    print(md.read_text())
    print(f"wrote {js}, {md}")
    return 0


def _train(a) -> int:
    from dataclasses import asdict

    from .eval import protocol
    from .net import training

    if a.threads is not None:
        if a.threads < 1:
            raise ValueError(f"--threads must be >= 1; got {a.threads}")
        import torch

        torch.set_num_threads(a.threads)
    variants = tuple(a.variants.split(","))
    if a.data.startswith("pcpnet:"):
        names_all = None
        val_names = a.val_names.split(",") if a.val_names else []
    else:
        names_all = [s.name for s in protocol.list_shapes(a.data, names=a.names.split(",") if a.names else None)]
        if a.val_names:
            val_names = a.val_names.split(",")
        else:  # hold apart every 8th shape (by name) for validation
            val_names = training.default_val_names(names_all)
    train_names = [n for n in names_all if n not in set(val_names)] if names_all else None
    common = dict(variants=variants, n_points=a.points, seed=a.seed, cache_dir=a.cache, init_signs=a.init_signs,
                  targets=a.targets, init_selector=a.init_selector)
    clouds = training.load_training_clouds(a.data, names=train_names, **common)
    if a.data.startswith("pcpnet:") and val_names:
        clouds = [c for c in clouds if c.name.split("/")[0] not in set(val_names)]
    val = training.load_training_clouds(a.data, names=val_names, **common) if val_names else []
    if a.scan_views or a.scan_merged:  # virtual scans of the same meshes, split the same way
        if a.data.startswith("pcpnet:"):
            raise ValueError("--scan-views/--scan-merged need meshes; --data pcpnet:... has none")
        scan_opts = dict(views=a.scan_views, merged=a.scan_merged, max_points=a.scan_points, seed=a.seed,
                         cache_dir=a.cache)
        clouds += training.load_scan_clouds(a.data, names=train_names, **scan_opts)
        if val_names:
            val += training.load_scan_clouds(a.data, names=val_names, **scan_opts)
    st = training.TrainSettings(config=a.config, steps=a.steps, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
                                checkpoint_minutes=a.checkpoint_minutes, val_every=a.val_every,
                                val_queries=a.val_queries, device=a.device, init_signs=a.init_signs,
                                targets=a.targets, init_from=a.init_from, init_selector=a.init_selector)
    print(f"training {a.config} on {len(clouds)} clouds, validating on {len(val)} "
          f"({', '.join(val_names) or 'none'}); settings {asdict(st)}", flush=True)
    res = training.train(clouds, a.out, st, val_clouds=val, resume=a.resume, max_minutes=a.max_minutes)
    print(res)
    return 0


def _ship_model(a) -> int:
    from .net.ship import ship_run

    target = ship_run(a.run, a.dest, name=a.name, selectors_from=a.selectors_from or None)
    card = "README.md" if a.name == "default" else f"README_{a.name}.md"
    print(f"shipped {target}, card {target.parent / card}")
    return 0


def _gallery(a) -> int:
    from .apps.gallery import render_gallery, render_scan_gallery

    if a.scan:
        for p in render_scan_gallery(a.scan, a.out, n_points=a.points, seed=a.seed, model=a.model):
            print(f"wrote {p}")
        return 0
    for p in render_gallery(a.out, shapes=tuple(a.shapes.split(",")), noise=a.noise, n_points=a.points,
                            seed=a.seed, model=a.model):
        print(f"wrote {p}")
    return 0


def _parser() -> argparse.ArgumentParser:
    from .eval.protocol import VARIANTS


    def poisson_option(sp):
        sp.add_argument("--poisson-signs", action=argparse.BooleanOptionalAction, default=True,
                        help="check the initialiser's signs against a Poisson surface (closed, low-noise clouds; "
                             "on 2 cores per 100K points 1.3-3 s, 6.5-11 s where it iterates), and for refine "
                             "the refined signs on closed noisier clouds (about 1 s; default: on)")

    def scan_options(sp):
        sp.add_argument("--viewpoint", default=None,
                        help="sensor position x,y,z, 'up' (airborne: a sensor far above) or 'none'; default: the "
                             "file's (PCD VIEWPOINT, unless it is the default 0 0 0 1 0 0 0)")
        sp.add_argument("--sensor-fields", default="",
                        help="per-point sensor positions stored in the file: three scalar fields (sx,sy,sz) or one "
                             "field of three columns (merged multi-view scans; PLY / NPZ / PCD attributes)")
        sp.add_argument("--invalid", default="keep", choices=["keep", "drop", "error"],
                        help="NaN points (missing pixels of organized frames): keep them in place with NaN normals "
                             "(a .pcd keeps its WIDTH x HEIGHT), drop them, or stop")

    p = argparse.ArgumentParser(prog="ocmg-o3d", description="Oriented normals for Open3D point clouds.")
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="initialiser and refined normals on a built-in noisy shape, scored "
                                    "against the truth")
    d.add_argument("--shape", default="cube_analytic_smooth")
    d.add_argument("--noise", default="med", choices=["low", "med", "high"])
    d.add_argument("--points", type=int, default=100_000)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--mode", default="auto", choices=["auto", "fast", "balanced", "accurate"])
    d.add_argument("--out", default="out/demo")
    d.set_defaults(func=_demo)
    i = sub.add_parser("init", help="write a cloud with data-driven PCA+MST normals")
    i.add_argument("input")
    i.add_argument("output")
    i.add_argument("--k", type=int, default=None, help="PCA neighbours (default: from the data)")
    i.add_argument("--seed", type=int, default=0)
    poisson_option(i)
    scan_options(i)
    i.set_defaults(func=_init)
    r = sub.add_parser("refine", help="write a cloud with OCMG-Net refined oriented normals")
    r.add_argument("input")
    r.add_argument("output")
    r.add_argument("--init", default="initial", choices=["initial", "cloud"],
                   help="start from the built-in initialiser or from the normals stored in the input")
    r.add_argument("--mode", default="auto", choices=["auto", "fast", "balanced", "accurate"])
    r.add_argument("--precision", default="float32", choices=["float32", "bfloat16"],
                   help="network arithmetic (bfloat16: CPU autocast, for CPUs with AMX/AVX512-BF16)")
    r.add_argument("--model", default=None, help="weights file (default: the shipped model)")
    r.add_argument("--device", default="cpu", help="where the network runs: cpu, cuda, cuda:N or auto (a GPU "
                                                    "when torch sees one)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--save-confidence", action="store_true",
                   help="also store the per-point orientation confidence as attribute ocmg_confidence")
    poisson_option(r)
    scan_options(r)
    r.set_defaults(func=_refine)
    rt = sub.add_parser("refine-tiles", help="orient a folder of tiles (or one large file, split) on Dask "
                                             "workers, out of core, signs stitched across tiles")
    rt.add_argument("input", help="folder, glob pattern or one file (split into --tile-points tiles)")
    rt.add_argument("output", help="folder for the oriented tiles (same names and formats) and report.json")
    rt.add_argument("--scheduler", default="", help="address of a running dask scheduler (tcp://host:8786)")
    rt.add_argument("--local", type=int, default=None, metavar="N",
                    help="a LocalCluster of N worker processes (default 2 without --scheduler)")
    rt.add_argument("--threads-per-worker", type=int, default=1)
    rt.add_argument("--method", default="refine", choices=["refine", "init"])
    rt.add_argument("--viewpoint", default=None, help="sensor x,y,z or 'up' for every tile; default: each tile's "
                                                      "own (PCD VIEWPOINT, --sensor-fields), else see --airborne")
    rt.add_argument("--airborne", default="auto", choices=["auto", "yes", "no"],
                    help="orient tiles without a sensor upward: yes, no, or auto (LAS/LAZ headers that name "
                         "airborne scanning)")
    rt.add_argument("--sensor-fields", default="", help="per-point sensor position attributes (sx,sy,sz)")
    rt.add_argument("--invalid", default="error", choices=["error", "keep"],
                    help="tiles with NaN points: report them as failed, or keep the rows with NaN normals")
    rt.add_argument("--mode", default="auto", choices=["auto", "fast", "balanced", "accurate"])
    rt.add_argument("--model", default=None, help="weights file (default: the shipped model)")
    rt.add_argument("--seed", type=int, default=0)
    rt.add_argument("--device", default="cpu", help="where each worker runs the network: cpu, cuda, cuda:N, auto")
    rt.add_argument("--tile-points", type=int, default=250_000, help="split size for one large input file")
    rt.add_argument("--save-confidence", action="store_true")
    rt.add_argument("--keep-work", action="store_true", help="keep per-tile work files after a complete run")
    rt.set_defaults(func=_refine_tiles)
    rc = sub.add_parser("reconstruct", help="Poisson surface of a cloud (normals from ocmg by default)")
    rc.add_argument("input")
    rc.add_argument("output", help="mesh file (.ply, .obj, .off, .stl, ...)")
    rc.add_argument("--normals", default="ocmg", choices=["ocmg", "initial", "given"])
    rc.add_argument("--model", default=None)
    rc.add_argument("--backend", default="open3d", choices=["open3d", "pymeshlab"])
    rc.add_argument("--depth", type=int, default=8)
    rc.add_argument("--trim", type=float, default=0.0, help="drop this fraction of lowest-density vertices")
    rc.add_argument("--seed", type=int, default=0)
    rc.add_argument("--viewpoint", default=None, help="sensor x,y,z, 'up' or 'none' (default: the file's)")
    rc.set_defaults(func=_reconstruct)
    dn = sub.add_parser("denoise", help="normal-guided denoising (Lu et al. 2020)")
    dn.add_argument("input")
    dn.add_argument("output")
    dn.add_argument("--normals", default="ocmg", choices=["ocmg", "initial", "given"])
    dn.add_argument("--model", default=None)
    dn.add_argument("--iterations", type=int, default=15)
    dn.add_argument("--k", type=int, default=15)
    dn.add_argument("--renormal", default=None, choices=["ocmg", "initial"],
                    help="estimate normals again on the denoised points")
    dn.add_argument("--seed", type=int, default=0)
    dn.add_argument("--viewpoint", default=None, help="sensor x,y,z, 'up' or 'none' (default: the file's)")
    dn.set_defaults(func=_denoise)
    b = sub.add_parser("bench", help="benchmark estimators on the protocol")
    b.add_argument("--shapes", default="test", help="train | test | analytic | hard | FOLDER[:split]")
    b.add_argument("--names", default="", help="comma-separated subset of shape names")
    b.add_argument("--limit", type=int, default=0, help="only the first N shapes")
    b.add_argument("--estimators", default="o3d-k30,o3d-pca112-mst10,init")
    b.add_argument("--variants", default=",".join(VARIANTS))
    b.add_argument("--points", type=int, default=100_000)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--jobs", type=int, default=1, help="worker processes (each then uses one torch thread)")
    b.add_argument("--model", default=None, help="weights for the ocmg estimators (default: shipped)")
    b.add_argument("--baseline", default="", help="estimator the others are given as ratios to")
    b.add_argument("--out", default="out/bench")
    b.add_argument("--from-results", default="",
                   help="comma-separated results.json files of earlier runs: merge and re-render their tables "
                        "(no PGP plot) instead of running")
    b.set_defaults(func=_bench)
    bs = sub.add_parser("bench-scans", help="scan benchmark: virtual depth-camera scans of meshes (exact truth) "
                                            "and real scans (facing the sensor)")
    bs.add_argument("--shapes", default="test", help="train | test | FOLDER[:split] of meshes ('' for none)")
    bs.add_argument("--names", default="", help="comma-separated subset of shape names")
    bs.add_argument("--limit", type=int, default=0, help="only the first N shapes")
    bs.add_argument("--kinds", default="view,frame,merged", help="view (camera away from the origin), frame "
                                                                "(stored in the camera's frame), merged; vlp16, "
                                                                "os64 (a spinning LiDAR's sweep of a room), "
                                                                "vlp16-merged, os64-merged (three sweeps), tls "
                                                                "(a terrestrial scanner's station), tls-merged "
                                                                "(three stations)")
    bs.add_argument("--merged", type=int, default=3, help="views in a merged scan")
    bs.add_argument("--estimators", default="o3d-mst,o3d-cam,init,init-vp,ocmg,ocmg-vp")
    bs.add_argument("--real", default="", help="folder of real scans (.pcd with a VIEWPOINT)")
    bs.add_argument("--points", type=int, default=100_000, help="points drawn from each real scan")
    bs.add_argument("--max-points", type=int, default=0, help="subsample virtual scans to at most this many")
    bs.add_argument("--seed", type=int, default=0)
    bs.add_argument("--model", default=None)
    bs.add_argument("--out", default="out/scans")
    bs.set_defaults(func=_bench_scans)
    t = sub.add_parser("train", help="train OCMG-Net (resumable)")
    t.add_argument("--data", default="train", help="train | analytic | FOLDER[:split] | pcpnet:FOLDER:LIST")
    t.add_argument("--config", default="cpu-p2p-res",
                   choices=["cpu-p2p-res", "cpu-p2p-res-noaug", "cpu-p2p-res-span", "cpu-p2p-res-k10", "cpu-p2p",
                            "cpu", "paper"],
                   help="cpu-p2p-res-noaug: ablation without the feature-space augmentation (one sign head); "
                        "cpu-p2p-res-span: patches whose footprint follows the noise (patch_span 1.5); "
                        "cpu-p2p-res-k10: 10 hierarchy neighbours, as mode 'auto' first ran clean clouds")
    t.add_argument("--out", default="runs/cpu")
    t.add_argument("--steps", type=int, default=20_000)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=5e-4)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--variants", default=",".join(VARIANTS))
    t.add_argument("--points", type=int, default=100_000)
    t.add_argument("--names", default="", help="comma-separated subset of the shapes (default: all)")
    t.add_argument("--val-names", default="", help="held-apart shapes (default: every 8th by name)")
    t.add_argument("--val-every", type=int, default=1000)
    t.add_argument("--val-queries", type=int, default=500, help="seeded query points per validation cloud")
    t.add_argument("--checkpoint-minutes", type=float, default=5.0)
    t.add_argument("--max-minutes", type=float, default=None)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    t.add_argument("--cache", default=None, help="folder caching initial normals of the training clouds")
    t.add_argument("--threads", type=int, default=None,
                   help="torch CPU threads (default: torch's choice). A resumed run reproduces an uninterrupted "
                        "one bit for bit only with the same thread count")
    t.add_argument("--init-signs", default="mst", choices=["mst", "random"],
                   help="random: ablation without MST initialisation (PCA directions, seeded random signs)")
    t.add_argument("--targets", default="cnd", choices=["cnd", "annotated"],
                   help="annotated: ablation without the CND-modified loss (each point's own annotated normal)")
    t.add_argument("--scan-views", type=int, default=0,
                   help="also train on this many virtual single-view depth scans per mesh (default 0)")
    t.add_argument("--scan-merged", type=int, default=0,
                   help="and this many merged three-view scans per mesh (default 0)")
    t.add_argument("--scan-points", type=int, default=50_000, help="points per virtual scan at most")
    t.add_argument("--init-from", default="",
                   help="fine-tune: start a fresh run from these weights (.safetensors of the same --config, "
                        "up to its name, patch_span, hier_k and scale selectors, whose tensors are not taken)")
    t.add_argument("--init-selector", default="",
                   help="train on the initial normals after this model's scale selector (a weights file or "
                        "'default'), as inference feeds the network; protocol clouds only")
    t.set_defaults(func=_train)
    sm = sub.add_parser("ship-model", help="copy a finished training run's weights into the package, with a card")
    sm.add_argument("run", help="training output folder (holds model.safetensors, log.jsonl, COMMAND)")
    sm.add_argument("--dest", default=None, help="weights folder (default: the package's ocmg_o3d/weights)")
    sm.add_argument("--name", default="default",
                    help="which shipped model the run becomes, a name in ocmg_o3d.refine.SHIPPED_MODELS "
                         "(default: the default model)")
    sm.add_argument("--selectors-from", default="",
                    help="a weights file or shipped model name whose scale selectors join the run's network "
                         "(for a run trained with --init-selector)")
    sm.set_defaults(func=_ship_model)
    g = sub.add_parser("gallery", help="render result pictures headless (OffscreenRenderer)")
    g.add_argument("--out", default="gallery")
    g.add_argument("--shapes", default="cube_analytic_smooth,torus_analytic")
    g.add_argument("--noise", default="high", choices=["low", "med", "high"])
    g.add_argument("--points", type=int, default=100_000)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--model", default=None, help="weights for the refined normals (default: shipped)")
    g.add_argument("--scan", default="", help="a real scan (.pcd with VIEWPOINT): normals, facing maps and Poisson "
                                              "surfaces of it instead of the analytic shapes")
    g.set_defaults(func=_gallery)
    return p


def main(argv=None) -> int:
    """Entry point of the ``ocmg-o3d`` console script."""
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, KeyError, FileNotFoundError) as exc:
        print(f"ocmg-o3d {args.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - report, don't dump a traceback
        print(f"ocmg-o3d {args.cmd}: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
