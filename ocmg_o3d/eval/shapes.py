"""Analytic shapes sampled exactly, with exact outward normals.

These give every user a benchmark and the test-suite a ground truth without
any third-party mesh. The rounded cubes follow PCPNet's ``sample_analytic.m``:
the surface at distance ``r`` from an axis-aligned box with side lengths
``L`` (a sphere for ``L = 0``, a capsule for ``L = [2, 0, 0]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["AnalyticShape", "ANALYTIC_SHAPES", "analytic_shape", "sample_rounded_box", "sample_torus"]


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    # a zero draw has probability 0 but would give NaN: redraw as +z
    v[norm[:, 0] == 0] = (0.0, 0.0, 1.0)
    norm[norm == 0] = 1.0
    return v / norm


def sample_rounded_box(n: int, r: float, lengths, rng: np.random.Generator):
    """Sample ``n`` points uniformly by area on a rounded box.

    Parameters
    ----------
    n : int
        Number of points.
    r : float
        Rounding radius (> 0).
    lengths : array_like, shape (3,)
        Side lengths ``L`` of the inner box (>= 0).
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    points, normals : ndarray, shape (n, 3), float64
        Surface points and exact outward unit normals.
    """
    L = np.asarray(lengths, dtype=np.float64)
    half = L / 2.0
    # areas: full sphere (8 octants), 3 axis groups of 4 quarter cylinders, 3 face pairs
    areas = [4 * np.pi * r * r]
    areas += [2 * np.pi * r * L[a] for a in range(3)]
    areas += [2 * L[(a + 1) % 3] * L[(a + 2) % 3] for a in range(3)]
    areas = np.asarray(areas)
    part = rng.choice(7, size=n, p=areas / areas.sum())
    pts = np.empty((n, 3))
    nrm = np.empty((n, 3))
    sel = part == 0
    u = _unit_vectors(rng, int(sel.sum()))
    nrm[sel] = u
    pts[sel] = np.sign(u) * half + r * u
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        sel = part == 1 + a
        m = int(sel.sum())
        theta = rng.uniform(0, 2 * np.pi, m)
        t = rng.uniform(-half[a], half[a], m)
        nn = np.zeros((m, 3))
        nn[:, b], nn[:, c] = np.cos(theta), np.sin(theta)
        pp = np.zeros((m, 3))
        pp[:, a] = t
        pp[:, b] = np.sign(nn[:, b]) * half[b]
        pp[:, c] = np.sign(nn[:, c]) * half[c]
        pts[sel] = pp + r * nn
        nrm[sel] = nn
        sel = part == 4 + a
        m = int(sel.sum())
        s = rng.choice([-1.0, 1.0], m)
        pp = np.zeros((m, 3))
        pp[:, a] = s * (half[a] + r)
        pp[:, b] = rng.uniform(-half[b], half[b], m)
        pp[:, c] = rng.uniform(-half[c], half[c], m)
        nn = np.zeros((m, 3))
        nn[:, a] = s
        pts[sel] = pp
        nrm[sel] = nn
    return pts, nrm


def sample_torus(n: int, R: float, r: float, rng: np.random.Generator):
    """Sample ``n`` points uniformly by area on a torus (axis z).

    Returns ``points, normals`` as ``(n, 3) float64`` arrays; normals point
    outward (away from the tube's core circle).
    """
    out_t = np.empty(0)
    out_p = np.empty(0)
    while out_t.size < n:  # rejection on the area element (R + r cos t)
        m = 2 * (n - out_t.size) + 16
        t = rng.uniform(0, 2 * np.pi, m)
        keep = rng.uniform(0, R + r, m) < R + r * np.cos(t)
        out_t = np.concatenate([out_t, t[keep]])
        out_p = np.concatenate([out_p, rng.uniform(0, 2 * np.pi, int(keep.sum()))])
    t, p = out_t[:n], out_p[:n]
    nrm = np.stack([np.cos(t) * np.cos(p), np.cos(t) * np.sin(p), np.sin(t)], axis=1)
    core = np.stack([R * np.cos(p), R * np.sin(p), np.zeros(n)], axis=1)
    return core + r * nrm, nrm


@dataclass(frozen=True)
class AnalyticShape:
    """A named analytic surface.

    Attributes
    ----------
    name : str
        Shape name used in benchmark tables.
    sampler : callable
        ``sampler(n, rng) -> (points, normals)``.
    bbox : tuple of ndarray
        ``(bbmin, bbmax)`` of the exact surface (used by the density variants).
    """

    name: str
    sampler: Callable[[int, np.random.Generator], tuple]
    bbox: tuple

    def sample(self, n: int, rng: np.random.Generator):
        """Draw ``n`` points with exact normals, ``(n, 3) float64`` each."""
        return self.sampler(n, rng)


def _rounded(name: str, r: float, L) -> AnalyticShape:
    L = np.asarray(L, dtype=np.float64)
    ext = L / 2 + r
    return AnalyticShape(name, lambda n, rng: sample_rounded_box(n, r, L, rng), (-ext, ext))


def _torus(name: str, R: float, r: float) -> AnalyticShape:
    ext = np.array([R + r, R + r, r])
    return AnalyticShape(name, lambda n, rng: sample_torus(n, R, r, rng), (-ext, ext))


def _build() -> dict:
    shapes = [
        _rounded("sphere_analytic", 1.0, [0, 0, 0]),
        _rounded("cylinder_analytic", 1.0, [2, 0, 0]),
        _rounded("sheet_analytic", 0.01, [1.98, 0.5, 0]),
        _rounded("cube_analytic_sharp", 0.025, [0.95, 0.95, 0.95]),
        _rounded("cube_analytic_smooth", 0.1, [0.8, 0.8, 0.8]),
        _torus("torus_analytic", 1.0, 0.35),
    ]
    return {s.name: s for s in shapes}


#: Names of the built-in analytic shapes (PCPNet's five plus a torus).
ANALYTIC_SHAPES = tuple(_build())


def analytic_shape(name: str) -> AnalyticShape:
    """Return the built-in analytic shape called ``name``.

    Raises
    ------
    KeyError
        With the list of known names.
    """
    shapes = _build()
    if name not in shapes:
        raise KeyError(f"unknown analytic shape {name!r}; known: {', '.join(shapes)}")
    return shapes[name]
