"""The benchmark protocol (PCPNet-style), see ``shared/data/PROTOCOL.md`` part A.

A *shape* (a mesh file or a built-in analytic surface) becomes six *variants*:
``clean``, white noise ``low`` / ``med`` / ``high`` (per-coordinate
sigma = s / (4.2 sqrt 3) x longest bounding-box side, s = 0.01 / 0.05 / 0.1,
displacing the same clean points), and the variable-density ``stripe`` and
``gradient`` sets with the PCPNet generator's weights. Each comes with its
clean counterpart (for CND) and a fixed 5000-point evaluation subset.
Everything is deterministic given ``seed``.
"""

from __future__ import annotations

import csv
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .shapes import ANALYTIC_SHAPES, HARD_SHAPES, AnalyticShape, analytic_shape

__all__ = [
    "VARIANTS", "NOISE_LEVELS", "EVAL_SEED", "Sample", "MeshShape",
    "noise_sigma", "density_weight", "sample_mesh", "load_mesh", "make_variants",
    "eval_subset", "list_shapes", "default_mesh_dir",
]

#: Variant names in the paper's table order.
VARIANTS = ("clean", "low", "med", "high", "stripe", "gradient")
#: The PCPNet generator's white-noise levels ``s``.
NOISE_LEVELS = {"clean": 0.0, "low": 0.01, "med": 0.05, "high": 0.1}
#: PCPNet's seed for the evaluation subset (``train_test_split.m``).
EVAL_SEED = 590239578
N_EVAL = 5000
_N_STRIPES = 30


def noise_sigma(s: float, points: np.ndarray) -> float:
    """Per-coordinate noise std of the PCPNet generator.

    ``sigma = s / (4.2 * sqrt(3)) * L_max`` with ``L_max`` the longest side
    of the bounding box of ``points`` (``(N, 3)``).
    """
    extent = points.max(axis=0) - points.min(axis=0)
    return float(s / (4.2 * np.sqrt(3.0)) * extent.max())


def _stripe_densities() -> np.ndarray:
    d = 2.0 ** np.linspace(np.log2(0.1), np.log2(10.0), _N_STRIPES)
    # generator order [d1, d30, d3, d28, ...]: odd layers rise, even layers fall
    j = np.arange(1, _N_STRIPES + 1)
    idx = np.where(j % 2 == 1, j, 32 - j) - 1
    return d[idx]


def density_weight(kind: str, f: np.ndarray) -> np.ndarray:
    """Sampling weight of the PCPNet variable-density sets.

    Parameters
    ----------
    kind : {"gradient", "stripe"}
        ``gradient`` is the generator's ``minmax``: ``exp(f * log2(0.01))``
        (1 down to about 1/770); ``stripe`` is ``minmax_layers``: 30 slabs
        along ``f`` with log-spaced densities 0.1..10, alternately ordered.
    f : ndarray, shape (M,)
        L1-normalised coordinate ``sum(c - bbmin) / sum(bbmax - bbmin)``.
    """
    f = np.asarray(f, dtype=np.float64)
    if kind == "gradient":
        return np.exp((1.0 - f) * np.log2(1.0) + f * np.log2(0.01))
    if kind == "stripe":
        layer = np.minimum(_N_STRIPES, np.floor(_N_STRIPES * f).astype(np.int64) + 1)
        layer = np.maximum(layer, 1)
        return _stripe_densities()[layer - 1]
    raise ValueError(f"unknown density kind {kind!r}; expected 'gradient' or 'stripe'")


def _diag_coordinate(x: np.ndarray, bbmin: np.ndarray, bbmax: np.ndarray) -> np.ndarray:
    return (x - bbmin).sum(axis=1) / (bbmax - bbmin).sum()


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                *, density: str | None = None, return_faces: bool = False):
    """Sample ``n`` points on a triangle mesh, as the PCPNet generator does.

    Faces are drawn in proportion to area (times the density weight of
    their centroid when ``density`` is given), points uniformly inside
    with barycentric ``(1 - sqrt(u), sqrt(u)(1 - v), sqrt(u) v)``.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3), float64
    faces : ndarray, shape (F, 3), int
    n : int
    rng : numpy.random.Generator
    density : {None, "gradient", "stripe"}, default None
    return_faces : bool, default False
        Also return the index of each point's face.

    Returns
    -------
    points, normals : ndarray, shape (n, 3), float64
        Points and the unit normal of the sampled face (its winding's sign).
    faces : ndarray, shape (n,), int64
        Only with ``return_faces``.
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)
    weight = area2.copy()
    if density is not None:
        bbmin, bbmax = vertices.min(axis=0), vertices.max(axis=0)
        weight *= density_weight(density, _diag_coordinate((a + b + c) / 3.0, bbmin, bbmax))
    weight[area2 <= 0] = 0.0
    if weight.sum() <= 0:
        raise ValueError("mesh has no triangle of positive area")
    cdf = np.cumsum(weight)
    face = np.searchsorted(cdf, rng.uniform(0, cdf[-1], n), side="right")
    face = np.minimum(face, len(faces) - 1)
    u = np.sqrt(rng.uniform(size=n))[:, None]
    v = rng.uniform(size=n)[:, None]
    pts = (1 - u) * a[face] + u * (1 - v) * b[face] + u * v * c[face]
    nrm = cross[face] / area2[face, None]
    return (pts, nrm, face) if return_faces else (pts, nrm)


def _sample_analytic_density(shape: AnalyticShape, n: int, rng: np.random.Generator, kind: str):
    bbmin, bbmax = (np.asarray(x, dtype=np.float64) for x in shape.bbox)
    wmax = 10.0 if kind == "stripe" else 1.0
    pts, nrm, have = [], [], 0
    while have < n:
        p, q = shape.sample(4 * (n - have) + 64, rng)
        keep = rng.uniform(0, wmax, len(p)) < density_weight(kind, _diag_coordinate(p, bbmin, bbmax))
        pts.append(p[keep])
        nrm.append(q[keep])
        have += int(keep.sum())
    return np.concatenate(pts)[:n], np.concatenate(nrm)[:n]


@dataclass(frozen=True)
class MeshShape:
    """A mesh file used as a benchmark shape (read lazily)."""

    name: str
    path: Path
    split: str = ""

    def arrays(self):
        """Return ``(vertices (V,3) float64, faces (F,3) int64)``."""
        return load_mesh(self.path)


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh with Open3D into float64 / int64 arrays.

    Raises
    ------
    FileNotFoundError, ValueError
        For a missing file or one with no triangles (Open3D itself only warns).
    """
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    mesh = o3d.io.read_triangle_mesh(str(path))
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int64)
    if len(f) == 0 or len(v) < 3:
        raise ValueError(f"{path} holds no triangles (read {len(v)} vertices, {len(f)} faces)")
    if not np.isfinite(v).all():
        raise ValueError(f"{path} has non-finite vertex coordinates")
    return v, f


@dataclass(frozen=True)
class Sample:
    """One benchmark cloud.

    Attributes
    ----------
    shape, variant : str
    points : ndarray, shape (N, 3), float64
    normals : ndarray, shape (N, 3), float64
        Annotated oriented normals (clean-surface normal of each point).
    clean_points, clean_normals : ndarray, shape (M, 3), float64
        Noise-free counterpart, used by CND.
    eval_idx : ndarray, shape (K,), int64
        Fixed evaluation subset (zero-based).
    noise_std : float
        Per-coordinate noise std applied (0 for clean and density variants).
    """

    shape: str
    variant: str
    points: np.ndarray = field(repr=False)
    normals: np.ndarray = field(repr=False)
    clean_points: np.ndarray = field(repr=False)
    clean_normals: np.ndarray = field(repr=False)
    eval_idx: np.ndarray = field(repr=False)
    noise_std: float = 0.0


def shape_seed(name: str, seed: int) -> int:
    """Stable per-shape seed (CRC32 of the name mixed with ``seed``)."""
    return (zlib.crc32(name.encode()) + 1_000_003 * int(seed)) % (2 ** 32)


def eval_subset(n: int, size: int = N_EVAL) -> np.ndarray:
    """PCPNet-style fixed evaluation subset: ``size`` distinct indices of ``range(n)``."""
    rng = np.random.default_rng(EVAL_SEED)
    return np.sort(rng.choice(n, size=min(n, size), replace=False)).astype(np.int64)


def make_variants(shape, variants: Sequence[str] = VARIANTS, *, n_points: int = 100_000,
                  seed: int = 0) -> Iterator[Sample]:
    """Yield the protocol variants of one shape.

    Parameters
    ----------
    shape : MeshShape, AnalyticShape or str
        A mesh, a built-in analytic shape, or the name of one.
    variants : sequence of str, default all of :data:`VARIANTS`
    n_points : int, default 100000
    seed : int, default 0
        Base seed; the per-shape seed also depends on the shape name.

    Yields
    ------
    Sample
    """
    if isinstance(shape, str):
        shape = analytic_shape(shape)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variants {unknown}; known: {', '.join(VARIANTS)}")
    base = shape_seed(shape.name, seed)
    if isinstance(shape, AnalyticShape):
        draw = lambda rng, density=None: (shape.sample(n_points, rng) if density is None  # noqa: E731
                                          else _sample_analytic_density(shape, n_points, rng, density))
    else:
        v, f = shape.arrays()
        draw = lambda rng, density=None: sample_mesh(v, f, n_points, rng, density=density)  # noqa: E731
    clean = None
    idx = eval_subset(n_points)
    for variant in variants:
        k = VARIANTS.index(variant)
        if variant in NOISE_LEVELS:
            if clean is None:
                clean = draw(np.random.default_rng(base))
            cp, cn = clean
            sigma = noise_sigma(NOISE_LEVELS[variant], cp)
            rng = np.random.default_rng([base, k])
            pts = cp + rng.normal(0.0, sigma, cp.shape) if sigma > 0 else cp.copy()
            yield Sample(shape.name, variant, pts, cn, cp, cn, idx, sigma)
        else:
            pts, nrm = draw(np.random.default_rng([base, k]), density=variant)
            yield Sample(shape.name, variant, pts, nrm, pts, nrm, idx, 0.0)


def default_mesh_dir() -> Path | None:
    """Locate the shared mesh folder, or return ``None``.

    Looks at ``$OCMG_O3D_MESHES``, then ``../shared/data/meshes`` from the
    current directory and from the project checkout.
    """
    env = os.environ.get("OCMG_O3D_MESHES")
    candidates = [Path(env)] if env else []
    candidates += [Path.cwd() / ".." / "shared" / "data" / "meshes",
                   Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "meshes"]
    for c in candidates:
        if c.is_dir():
            return c.resolve()
    return None


_MESH_EXT = (".ply", ".obj", ".off", ".stl")


def list_shapes(spec: str = "test", *, names: Sequence[str] | None = None) -> list:
    """Resolve a shape-set specification to a list of shapes.

    Parameters
    ----------
    spec : str, default "test"
        ``"train"`` / ``"test"``: that split of the default mesh folder
        (``MANIFEST.tsv``); ``"analytic"``: the built-in analytic shapes;
        ``"hard"``: the harder analytic shapes (:data:`~ocmg_o3d.eval.shapes.HARD_SHAPES`);
        otherwise a folder of meshes (its ``MANIFEST.tsv`` is used when
        present, and ``folder:split`` selects a split).
    names : sequence of str, optional
        Keep only these shape names.

    Returns
    -------
    list of MeshShape or AnalyticShape
    """
    if spec in ("analytic", "hard"):
        shapes = [analytic_shape(n) for n in (ANALYTIC_SHAPES if spec == "analytic" else HARD_SHAPES)]
    else:
        split = None
        if spec in ("train", "test"):
            folder, split = default_mesh_dir(), spec
            if folder is None:
                raise FileNotFoundError(
                    f"shape set {spec!r} needs the shared mesh folder (../shared/data/meshes or "
                    f"$OCMG_O3D_MESHES), which is not present here; use 'analytic' or a folder")
        else:
            folder_s, _, split_s = spec.partition(":") if not Path(spec).is_dir() else (spec, "", "")
            folder, split = Path(folder_s), split_s or None
            if not folder.is_dir():
                raise FileNotFoundError(f"shape folder not found: {folder}")
        shapes = _shapes_in_folder(folder, split)
    if names:
        wanted = set(names)
        shapes = [s for s in shapes if s.name in wanted]
        missing = wanted - {s.name for s in shapes}
        if missing:
            raise KeyError(f"shapes not found in {spec!r}: {sorted(missing)}")
    return shapes


def _shapes_in_folder(folder: Path, split: str | None) -> list[MeshShape]:
    manifest = folder / "MANIFEST.tsv"
    if manifest.is_file():
        with open(manifest, newline="") as fh:
            rows = list(csv.DictReader(fh, delimiter="\t"))
        out = [MeshShape(r["name"], folder / r["file"], r.get("split", ""))
               for r in rows if split is None or r.get("split") == split]
    else:
        out = [MeshShape(p.stem, p) for p in sorted(folder.rglob("*")) if p.suffix.lower() in _MESH_EXT]
    if not out:
        raise FileNotFoundError(f"no meshes found in {folder}" + (f" for split {split!r}" if split else ""))
    return sorted(out, key=lambda s: s.name)
