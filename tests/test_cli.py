import json
import subprocess
import sys

import numpy as np


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ocmg_o3d", *args], capture_output=True, text=True, timeout=600,
                          cwd=cwd)


def test_bench_writes_table_plot_and_results(tmp_path):
    r = run("bench", "--shapes", "analytic", "--names", "sphere_analytic,torus_analytic", "--variants", "clean,med",
            "--points", "3000", "--estimators", "o3d-k30,init", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    md = (tmp_path / "bench.md").read_text()
    assert "| o3d-k30 |" in md and "| init |" in md and "RMSE clean" in md and "sec/100K" in md
    rows = json.loads((tmp_path / "results.json").read_text())
    assert len(rows) == 2 * 2 * 2 and {r["estimator"] for r in rows} == {"o3d-k30", "init"}
    assert all(0 <= r["rmse_u"] <= 90 and 0 <= r["rmse_o"] <= 180 for r in rows)
    png = (tmp_path / "pgp.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_bench_from_results_merges_split_runs(tmp_path):
    """A benchmark split over two runs re-renders as one table equal to the parts' rows."""
    common = ["--shapes", "analytic", "--variants", "clean", "--points", "2000", "--estimators", "o3d-k30,init"]
    for name in ("sphere_analytic", "torus_analytic"):
        r = run("bench", *common, "--names", name, "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr[-3000:]
    parts = [str(tmp_path / n / "results.json") for n in ("sphere_analytic", "torus_analytic")]
    r = run("bench", *common, "--from-results", ",".join(parts), "--out", str(tmp_path / "merged"))
    assert r.returncode == 0, r.stderr[-3000:]
    merged = json.loads((tmp_path / "merged" / "results.json").read_text())
    want = [row for p in parts for row in json.loads(open(p).read())]
    key = lambda row: (row["estimator"], row["shape"], row["variant"])  # noqa: E731
    assert sorted(merged, key=key) == sorted(want, key=key)
    md = (tmp_path / "merged" / "bench.md").read_text()
    assert "sphere_analytic" in md and "torus_analytic" in md and not (tmp_path / "merged" / "pgp.png").exists()
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "merged" / "per_shape.png").convert("L"), dtype=float)
    assert img.std() > 5, f"per-shape chart looks blank (pixel std {img.std():.2f})"


def test_demo_runs_and_writes_ply(tmp_path):
    import open3d as o3d

    r = run("demo", "--points", "4000", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "RMSE unoriented" in r.stdout and "ocmg_o3d" in r.stdout and "initialiser" in r.stdout
    plys = sorted(tmp_path.glob("*.ply"))
    assert len(plys) == 2
    pc = o3d.io.read_point_cloud(str(plys[1]))
    assert len(pc.points) == 4000 and pc.has_normals()
    assert np.isfinite(np.asarray(pc.normals)).all()


def test_init_command_and_errors(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    p = rng.normal(size=(2000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    src = tmp_path / "ball.ply"
    o3d.io.write_point_cloud(str(src), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)))
    r = run("init", str(src), str(tmp_path / "out.ply"))
    assert r.returncode == 0, r.stderr
    out = o3d.io.read_point_cloud(str(tmp_path / "out.ply"))
    assert np.array_equal(np.asarray(out.points), p)
    assert (np.einsum("ij,ij->i", np.asarray(out.normals), p) > 0.99).mean() > 0.99
    r = run("init", str(src), str(tmp_path / "unchecked.ply"), "--no-poisson-signs")  # the check is on by default
    assert r.returncode == 0, r.stderr
    out = o3d.io.read_point_cloud(str(tmp_path / "unchecked.ply"))
    assert np.array_equal(np.asarray(out.points), p)
    assert (np.einsum("ij,ij->i", np.asarray(out.normals), p) > 0.99).mean() > 0.99
    r = run("init", str(tmp_path / "missing.ply"), str(tmp_path / "x.ply"))
    assert r.returncode == 2 and "not found" in r.stderr
    r = run("bench", "--estimators", "magic", "--shapes", "analytic")
    assert r.returncode == 2 and "unknown estimator" in r.stderr
    r = run("init", str(src), str(tmp_path / "y.ply"), "--sensor-fields", "sx,sy,sz")
    assert r.returncode == 2 and "has no attribute sx, sy, sz; it has none besides the positions" in r.stderr, r.stderr
    r = run("init", str(src), str(tmp_path / "z.ply"), "--seed", "-1")
    assert r.returncode == 2 and "seed must be a non-negative integer; got -1" in r.stderr, r.stderr


def test_refine_command_keeps_points_and_orients_a_ball(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(1)
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    src = tmp_path / "ball.ply"
    o3d.io.write_point_cloud(str(src), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)))
    r = run("refine", str(src), str(tmp_path / "out.ply"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "orientation confidence" not in r.stdout  # computed (by the sign heads) only when asked for
    out = o3d.io.read_point_cloud(str(tmp_path / "out.ply"))
    assert np.array_equal(np.asarray(out.points), p)
    dots = np.einsum("ij,ij->i", np.asarray(out.normals), p)
    assert (dots > 0.99).mean() > 0.99, f"only {100 * (dots > 0.99).mean():.1f} % of the ball's normals are outward"
    r = run("refine", str(src), str(tmp_path / "conf.ply"), "--save-confidence")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "orientation confidence: median" in r.stdout, r.stdout
    tc = o3d.t.io.read_point_cloud(str(tmp_path / "conf.ply"))
    conf = tc.point["ocmg_confidence"].numpy().ravel()
    assert conf.shape == (len(p),) and np.isfinite(conf).all() and (conf >= 0).all() and (conf <= 1).all()
    same = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "conf.ply")).normals)
    assert np.array_equal(same, np.asarray(out.normals)), "asking for the confidence changed the normals"
    r = run("refine", str(src), str(tmp_path / "x.ply"), "--init", "cloud")
    assert r.returncode == 2 and "no normals" in r.stderr
    r = run("refine", str(src), str(tmp_path / "x.ply"), "--model", str(tmp_path / "none.safetensors"))
    assert r.returncode == 2 and "not found" in r.stderr


def test_bench_ocmg_rows_reuse_their_start(tmp_path):
    r = run("bench", "--shapes", "analytic", "--names", "sphere_analytic", "--variants", "med",
            "--points", "4000", "--estimators", "init,ocmg,o3d-k30,ocmg@o3d-k30", "--baseline", "o3d-k30",
            "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    rows = {x["estimator"]: x for x in json.loads((tmp_path / "results.json").read_text())}
    # each ocmg row is timed end to end: at least the time of the estimator it started from
    assert rows["ocmg"]["seconds"] > rows["init"]["seconds"]
    assert rows["ocmg@o3d-k30"]["seconds"] > rows["o3d-k30"]["seconds"]
    md = (tmp_path / "bench.md").read_text()
    assert "Ratios to the baseline" in md and "`ocmg@o3d-k30` vs its start `o3d-k30`" in md


def test_bench_plain_ocmg_runs_the_default_path_beside_init(monkeypatch):
    # plain ocmg is refine_normals_array's default (its own initialiser, then the refined-sign check on a noisy
    # closed cloud), not init's row refined: refining given normals skips that check
    from ocmg_o3d import poisson_check
    from ocmg_o3d.eval import bench

    calls = []
    real = poisson_check.refined_signs
    monkeypatch.setattr(poisson_check, "refined_signs", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    rows, _ = bench._run_shape("sphere_analytic", ["init", "ocmg"], ["high"], 6000, 0)
    assert [r["estimator"] for r in rows] == ["init", "ocmg"]
    assert calls, "the ocmg row beside init did not run the refined-sign check (it refined init's rows instead)"


def test_meshlab_estimator_orients_a_sphere():
    """The MeshLab normal source (for the refine-other-methods table) gives consistent normals on a sphere."""
    from ocmg_o3d.eval.bench import get_estimator
    from ocmg_o3d.eval.metrics import angle_errors

    rng = np.random.default_rng(0)
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    n = get_estimator("meshlab-k10").fn(p, 0)
    assert n.shape == p.shape and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    err = angle_errors(n, p, oriented=True)
    if np.median(err) > 90:  # a global flip is allowed by the protocol
        err = 180.0 - err
    assert np.percentile(err, 99) < 10.0, f"99th percentile error {np.percentile(err, 99):.1f} deg (tolerance 10)"


def test_train_offers_every_named_config():
    """``ocmg-o3d train --config`` lists every configuration of ``CONFIGS`` (a new one was once missing)."""
    from ocmg_o3d.cli import _parser
    from ocmg_o3d.net.network import CONFIGS

    import argparse

    sub = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    train = sub.choices["train"]
    config = next(a for a in train._actions if a.dest == "config")
    assert set(config.choices) == set(CONFIGS), f"--config choices {sorted(config.choices)} vs {sorted(CONFIGS)}"
