"""Bad input never crashes (issue 6): every case runs in its own subprocess.

A case either ends in the stated correct result (the snippet prints ``OK``
after its own checks) or in the stated Python exception with a message
naming the problem. A segfault, an abort or a hang (timeout) fails the
case without taking the test run down. The table in README.md lists the
same cases.
"""
import subprocess
import sys
import textwrap

import pytest

PRELUDE = """
import numpy as np
import ocmg_o3d as oc
rng = np.random.default_rng(0)
def ball(n, c=(0, 0, 0), r=1.0):
    v = rng.normal(size=(n, 3)); v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(c, float) + r * v, v
def outward(n, v):
    return float((np.einsum('ij,ij->i', n, v) > 0.9).mean())
"""

# (id, snippet, expected): expected is "OK" or (exception name, message fragment)
CASES = [
    ("empty", "oc.refine_normals(np.zeros((0, 3)))", ("ValueError", "has 0 points; need at least 3")),
    ("one_point", "oc.refine_normals(np.zeros((1, 3)))", ("ValueError", "has 1 point; need at least 3")),
    ("two_points", "oc.initial_normals(np.eye(3)[:2])", ("ValueError", "has 2 points; need at least 3")),
    ("three_points", """
p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
n = oc.refine_normals_array(p)[0]
assert n.shape == (3, 3) and np.degrees(np.arccos(np.abs(n[:, 2]))).max() < 1.0, n  # within 1 deg of the plane normal
assert len(set(np.sign(n[:, 2]))) == 1, n
print('OK')""", "OK"),
    ("fewer_than_patch", """
p, v = ball(60)
n = oc.refine_normals_array(p)[0]
assert n.shape == (60, 3) and np.isfinite(n).all()
assert outward(n, v) > 0.9, outward(n, v)
print('OK')""", "OK"),
    ("nan_some", "p, _ = ball(1000); p[7, 1] = np.nan; oc.refine_normals(p)",
     ("ValueError", "1 of 1000 points with NaN or Inf coordinates (first at index 7)")),
    ("nan_all", "oc.initial_normals(np.full((50, 3), np.nan))", ("ValueError", "50 of 50 points with NaN or Inf")),
    ("inf", "p, _ = ball(500); p[3, 0] = np.inf; oc.reconstruct(p)", ("ValueError", "NaN or Inf")),
    ("identical", "oc.refine_normals(np.ones((1000, 3)))", ("ValueError", "all 1000 points are identical")),
    ("duplicates", """
p, v = ball(2000)
idx = rng.permutation(np.repeat(np.arange(2000), 5))
n = oc.refine_normals_array(p[idx])[0]
assert n.shape == (10000, 3) and np.isfinite(n).all()
assert outward(n, v[idx]) > 0.99, outward(n, v[idx])
print('OK')""", "OK"),
    ("collinear", "t = np.linspace(0, 1, 500)[:, None]; oc.refine_normals(t * [1.0, 2.0, 3.0])",
     ("ValueError", "collinear")),
    ("coplanar", """
g = np.stack(np.meshgrid(np.arange(80.0), np.arange(80.0)), -1).reshape(-1, 2)
p = np.c_[g, np.zeros(len(g))]
n = oc.refine_normals_array(p)[0]
assert np.degrees(np.arccos(np.abs(n[:, 2]))).max() < 2.0, np.abs(n[:, 2]).min()  # measured max 1.24 deg
assert len(set(np.sign(n[:, 2]))) == 1, 'mixed signs on a plane'
print('OK')""", "OK"),
    ("large_flat_part", """
g = rng.uniform(-3, 3, size=(40000, 2)); plane = np.c_[g, np.zeros(len(g))]
d, dv = ball(8000); d = d[d[:, 2] > 0.05]
p = np.r_[plane, d]
n = oc.refine_normals_array(p)[0]
assert np.isfinite(n).all() and len(n) == len(p)
assert (np.abs(n[:40000, 2]) > 0.95).mean() > 0.98
print('OK')""", "OK"),
    ("survey_offset_float64", """
p, v = ball(5000)
a = oc.refine_normals_array(p)[0]
b = oc.refine_normals_array(p + [5e6, 4e6, 300.0])[0]
err = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', a, b), -1, 1)))
assert np.percentile(err, 99) < 0.05, err.max()
assert outward(b, v) > 0.99
print('OK')""", "OK"),
    ("survey_offset_float32", "p, _ = ball(5000); oc.refine_normals((p + 5e6).astype(np.float32))",
     ("ValueError", "rounded to steps of 0.5")),
    ("two_objects", """
a, va = ball(3000); b, vb = ball(3000, c=(5, 0, 0), r=0.5)
n = oc.refine_normals_array(np.r_[a, b])[0]
assert outward(n[:3000], va) > 0.99 and outward(n[3000:], vb) > 0.99, (outward(n[:3000], va), outward(n[3000:], vb))
print('OK')""", "OK"),
    ("outlier_far", """
p, v = ball(20000)
far = np.r_[p, [[1e9, 0, 0]]]
n, conf = oc.refine_normals_array(far)
alone = oc.refine_normals_array(p)[0]
assert n.shape == (20001, 3) and np.isfinite(n).all() and abs(np.linalg.norm(n[-1]) - 1) < 1e-9
assert outward(n[:-1], v) > 0.99, outward(n[:-1], v)  # measured before the fix: 48.9 % outward
diff = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', n[:-1], alone), -1, 1)))
assert diff.max() < 1e-4, diff.max()  # every other point as without the outlier (float rounding: 1.7e-6 measured)
assert conf[-1] == 0.0
print('OK')""", "OK"),
    ("tiny_and_huge_spheres", """
a, va = ball(5000, r=1e-3); b, vb = ball(5000, c=(1e4, 0, 0), r=1e3)
n = oc.refine_normals_array(np.r_[a, b])[0]  # leaked "QH6239 Qhull precision error" before the fix
err = np.degrees(np.arccos(np.clip(np.einsum('ij,ij->i', n, np.r_[va, vb]), -1, 1)))
assert err[:5000].mean() < 3 and err[5000:].mean() < 3, (err[:5000].mean(), err[5000:].mean())
assert outward(n[:5000], va) > 0.99 and outward(n[5000:], vb) > 0.99, (outward(n[:5000], va), outward(n[5000:], vb))
print('OK')""", "OK"),
    ("coordinates_huge", "p, _ = ball(3000, r=1e200); oc.refine_normals(p)",
     ("ValueError", "pcd has coordinates up to 9.999e+199; at most 1e+100 is supported")),  # before: IndexError
    ("reconstruct_huge", "p, v = ball(3000, r=1e200); oc.reconstruct(p, normals=v)",
     ("ValueError", "at most 1e+100 is supported")),  # before: a segfault in Open3D
    ("extent_tiny", "p, _ = ball(3000, r=1e-200); oc.initial_normals(p)",
     ("ValueError", "(the longest side of its bounding box); at least 1e-100 is supported")),
    ("scales_at_the_limits", """
for r in (1e99, 1e-99):  # a uniform scaling changes no normal, up to the limits
    p, v = ball(3000, r=r)
    n = oc.refine_normals_array(p)[0]
    assert outward(n, v) > 0.99, (r, outward(n, v))
print('OK')""", "OK"),
    ("viewpoint_far_and_direction_tiny", """
p, v = ball(3000)
for vp in ((1e200, 0, 0), oc.Direction((1e-200, 0, 0)), oc.Direction((1e300, 0, 0))):
    n = oc.refine_normals_array(p, viewpoint=vp)[0]  # before: zero rays, the sensor silently ignored
    assert (n[:, 0] >= 0).all(), (vp, float((n[:, 0] < 0).mean()))
print('OK')""", "OK"),
    ("init_long_vectors", """
p, v = ball(3000)
a = oc.refine_normals_array(p, init=v * 1e200)[0]  # before: |v| overflowed to inf, init became zeros
b = oc.refine_normals_array(p, init=v)[0]
assert np.array_equal(a, b), np.abs(a - b).max()
print('OK')""", "OK"),
    ("init_string_on_the_array_core", "p, _ = ball(800); oc.refine_normals_array(p, init='pca')",
     ("ValueError", "init must be an (N, 3) array or None here; got the string 'pca'")),
    ("model_unknown", "p, _ = ball(800); oc.refine_normals(p, model='bogus')",
     ("FileNotFoundError", "model 'bogus': weights file not found, and not a shipped model (default, ")),
    ("init_nan", "p, v = ball(800); v[5] = np.nan; oc.refine_normals(p, init=v)",
     ("ValueError", "init has 1 of 800 rows with NaN or Inf components (first at index 5)")),  # was: "points with
    # NaN or Inf coordinates; remove them with pcd.remove_non_finite_points()", which is about positions
    ("init_nan_on_the_cloud", """
import open3d as o3d
p, v = ball(800); v[4] = np.inf
t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p)); t.point.normals = o3d.core.Tensor(v)
oc.refine_normals(t, init='cloud')""", ("ValueError", "init has 1 of 800 rows with NaN or Inf components (first at index 4)")),
    ("init_zero", "p, v = ball(800); v[9] = 0; oc.refine_normals(p, init=v)",
     ("ValueError", "init has 1 of 800 zero-length vectors (first at index 9)")),
    ("init_rows", "p, v = ball(800); oc.refine_normals(p, init=v[:10])", ("ValueError", "init has 10 rows")),
    ("init_missing", """
import open3d as o3d
p, _ = ball(800)
oc.refine_normals(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)), init='cloud')""",
     ("ValueError", "pcd has no normals")),
    ("normals_other_count", """
import open3d as o3d
p, v = ball(500)
for f in (lambda c: oc.refine_normals(c, init='cloud'), oc.reconstruct, oc.denoise):
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)); c.normals = o3d.utility.Vector3dVector(v[:10])
    try:
        f(c)
    except ValueError as e:
        assert 'pcd has 10 normals for 500 points' in str(e), e
    else:
        raise AssertionError(f'{f} took a cloud with 10 normals for 500 points')
t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p)); t.point.normals = o3d.core.Tensor(v[:10])
oc.refine_normals(t, init='cloud')""", ("ValueError", "(tensor PointCloud) has 10 normals for 500 points")),
    ("weights_corrupted", """
import shutil, tempfile, pathlib
from ocmg_o3d.refine import shipped_weights_path
d = pathlib.Path(tempfile.mkdtemp()); src = shipped_weights_path()
for ext in ('.safetensors', '.json', '.sha256'):
    shutil.copy(src.with_suffix(ext), d / ('m' + ext))
b = bytearray((d / 'm.safetensors').read_bytes()); b[-5] ^= 0xFF; (d / 'm.safetensors').write_bytes(bytes(b))
p, _ = ball(500)
oc.refine_normals(p, model=d / 'm.safetensors')""", ("ValueError", "does not match")),
    ("weights_mismatched", """
import tempfile, pathlib
from ocmg_o3d.net.checkpoint import load_weights, save_weights
from ocmg_o3d.net.network import CPU, OCMGNet
d = pathlib.Path(tempfile.mkdtemp())
save_weights(OCMGNet(CPU), d / 'm.safetensors')
from ocmg_o3d.net.network import CPU_P2P
load_weights(d / 'm.safetensors', config=CPU_P2P)""", ("ValueError", "differs from the requested")),
    ("weights_junk", """
import tempfile, pathlib, hashlib
d = pathlib.Path(tempfile.mkdtemp()); f = d / 'm.safetensors'; f.write_bytes(b'not a model')
(d / 'm.sha256').write_text(hashlib.sha256(b'not a model').hexdigest() + '  m.safetensors')
p, _ = ball(500)
oc.refine_normals(p, model=f)""", ("ValueError", "not a readable safetensors file")),
    ("masked_rows", """
p, _ = ball(800); m = np.ma.masked_array(p); m[[3, 9], 1] = np.ma.masked
oc.refine_normals(m)""",  # was: the masked entries' stored values used as coordinates
     ("ValueError", "pcd is a masked array with 2 of 800 rows masked (first at index 3)")),
    ("masked_nothing", """
p, v = ball(3000)
a = oc.refine_normals_array(np.ma.masked_array(p))[0]
assert np.array_equal(a, oc.refine_normals_array(p)[0]), 'an unmasked masked array gave other normals'
print('OK')""", "OK"),
    ("wrong_type", "oc.refine_normals([['a', 'b', 'c']] * 10)", ("TypeError", "or an (N, 3) array; got list")),
    ("wrong_dtype", "oc.refine_normals(np.array([['a', 'b', 'c']] * 10))", ("TypeError", "must be a real numeric array")),
    ("tensor_cloud", """
import open3d as o3d
p, v = ball(3000)
t = o3d.t.geometry.PointCloud(o3d.core.Tensor(p.astype(np.float32)))
out = oc.refine_normals(t)
assert isinstance(out, o3d.t.geometry.PointCloud)
n = out.point.normals.numpy()
assert n.dtype == np.float64 and n.shape == (3000, 3) and outward(n, v) > 0.99
assert np.array_equal(out.point.positions.numpy(), t.point.positions.numpy())
print('OK')""", "OK"),
    ("reconstruct_one_point", "oc.reconstruct(np.zeros((1, 3)), normals=np.array([[0, 0, 1.0]]))",
     ("ValueError", "has 1 distinct points; Poisson reconstruction needs at least 16")),
    ("seed_float", "p, _ = ball(500); oc.refine_normals(p, seed=1.5)",
     ("TypeError", "seed must be a non-negative integer; got 1.5 (float)")),
    ("seed_negative", "p, _ = ball(500); oc.initial_normals(p, seed=-1)",
     ("ValueError", "seed must be a non-negative integer; got -1")),
    ("seed_none", "p, _ = ball(500); oc.denoise(p, seed=None)",
     ("TypeError", "seed must be a non-negative integer; got None (NoneType)")),
    ("seed_numpy_int", """
p, v = ball(3000)
a = oc.refine_normals_array(p, seed=np.int64(3))[0]
b = oc.refine_normals_array(p, seed=3)[0]
assert np.array_equal(a, b), 'a NumPy integer seed gave other normals than the same int'
print('OK')""", "OK"),
    ("denoise_collinear", "t = np.linspace(0, 1, 300)[:, None]; oc.denoise(t * [1.0, 0, 0])", ("ValueError", "collinear")),
    ("read_viewpoint_missing", "oc.read_viewpoint('/nonexistent/frame.pcd')",  # was None, as for a file without one
     ("FileNotFoundError", "/nonexistent/frame.pcd: no such file")),
    ("split_tile_points_zero", """
import tempfile, pathlib, open3d as o3d
d = pathlib.Path(tempfile.mkdtemp()); p, _ = ball(3000)
oc.write_cloud(d / 'c.ply', o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)))
oc.split_cloud(d / 'c.ply', d / 'split', tile_points=0)""",  # was: 3000 one-point tiles written
     ("ValueError", "tile_points must be an integer >= 1000; got 0")),
    ("split_missing_file", """
import tempfile, pathlib
d = pathlib.Path(tempfile.mkdtemp())
try:
    oc.split_cloud(d / 'none.ply', d / 'split')
finally:
    assert not (d / 'split').exists(), 'the output folder was made for a missing input'""",
     ("FileNotFoundError", "none.ply: no such file")),
    ("direction_string", "oc.Direction('up')",
     ("ValueError", "viewpoint='up' is the string form of Direction((0, 0, 1))")),
]


def _run(code: str, timeout: float = 240):
    return subprocess.run([sys.executable, "-c", PRELUDE + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("code,expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_case(code, expected):
    try:
        r = _run(code)
    except subprocess.TimeoutExpired:
        pytest.fail("the case hung (no answer within 240 s)")
    assert r.returncode >= 0, f"killed by signal {-r.returncode} (a crash, not a Python exception)\n{r.stderr[-2000:]}"
    if expected == "OK":
        assert r.returncode == 0 and r.stdout.strip().endswith("OK"), f"expected a correct result:\n{r.stderr[-2000:]}"
    else:
        exc, msg = expected
        assert r.returncode == 1, f"expected {exc}, got exit {r.returncode}:\n{r.stdout[-500:]}{r.stderr[-2000:]}"
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith(exc + ":") and msg in last, f"expected {exc} naming {msg!r}; got: {last}"


@pytest.mark.parametrize("name,content,fragment", [
    ("cloud.foo", "1 2 3\n", "unsupported extension '.foo'"),
    ("missing.ply", None, "not found"),
    ("empty.xyz", "", "no points read"),
])
def test_cli_bad_files(tmp_path, name, content, fragment):
    src = tmp_path / name
    if content is not None:
        src.write_text(content)
    for cmd in ("refine", "init"):
        r = subprocess.run([sys.executable, "-m", "ocmg_o3d", cmd, str(src), str(tmp_path / "out.ply")],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, f"{cmd}: exit {r.returncode}, stderr {r.stderr[-500:]}"
        assert fragment in r.stderr and "Traceback" not in r.stderr, r.stderr[-500:]


@pytest.mark.parametrize("fn,kwargs,fragment", [
    ("refine_normals_array", {"batch_size": None}, "batch_size must be a positive integer; got None"),
    ("refine_normals_array", {"batch_size": "a"}, "batch_size must be a positive integer; got 'a'"),
    ("refine_normals_array", {"flip_margin": None}, "flip_margin must be in [0, 1]; got None"),
    ("refine_normals_array", {"max_tile_points": float("nan")}, "max_tile_points must be None or an integer >= 1000"),
    ("refine_normals", {"max_tile_points": "x"}, "max_tile_points must be None or an integer >= 1000; got 'x'"),
    ("initial_normals", {"k": "a"}, "k must be an integer >= 3; got 'a'"),
    ("initial_normals", {"k_mst": True}, "k_mst must be an integer >= 3; got True"),
    ("denoise", {"iterations": "a"}, "iterations must be a non-negative integer; got 'a'"),
    ("reconstruct", {"depth": "8"}, "depth must be an integer in 1..12; got '8'"),
    ("reconstruct", {"trim": None}, "trim must be in [0, 1); got None"),
])
def test_options_of_the_wrong_type_are_named(fn, kwargs, fragment):
    # checked before any work, as a ValueError naming the option (before: int(None) / float('x') errors
    # from deep inside that did not say which option)
    import numpy as np

    import ocmg_o3d as oc

    p = np.random.default_rng(0).normal(size=(500, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    if fn == "reconstruct":
        kwargs = {"normals": p, **kwargs}
    with pytest.raises(ValueError) as err:
        getattr(oc, fn)(p, **kwargs)
    assert fragment in str(err.value), f"expected {fragment!r}; got {err.value}"


def test_integers_of_any_size_are_integers():
    # a Python int past int64 is still an integer (before: a TypeError from NumPy's isfinite in the check);
    # k is capped at the cloud's size, so k = 2**70 is k = N
    import numpy as np

    import ocmg_o3d as oc

    p = np.random.default_rng(0).normal(size=(500, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    huge = oc.initial_normals(p, k=2 ** 70)
    assert np.array_equal(huge, oc.initial_normals(p, k=500)), "k=2**70 did not give the normals of k=N"
    with pytest.raises(ValueError, match="flip_margin must be in"):
        oc.refine_normals_array(p, flip_margin=10 ** 400)
