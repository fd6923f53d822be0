"""Analytic shapes sampled exactly, with exact outward normals.

These give every user a benchmark and the test-suite a ground truth without
any third-party mesh. The rounded cubes follow PCPNet's ``sample_analytic.m``:
the surface at distance ``r`` from an axis-aligned box with side lengths
``L`` (a sphere for ``L = 0``, a capsule for ``L = [2, 0, 0]``).

:data:`HARD_SHAPES` are harder than the benchmark's splits and were never used
to train or choose anything: walls close to each other (a hollow sphere whose
wall is 1.5 % of its diameter thick; two boxes across a gap of the same width,
0.03), a plate of genus 9 with sharp edges, and five spheres side by side whose
radii fall from 0.5 to 0.03.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

__all__ = ["AnalyticShape", "ANALYTIC_SHAPES", "HARD_SHAPES", "analytic_shape", "sample_rounded_box", "sample_torus",
           "sample_holed_plate"]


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


def _sample_sphere(n: int, rng: np.random.Generator, *, centre, radius: float, sign: float = 1.0):
    u = _unit_vectors(rng, n)
    return np.asarray(centre, dtype=np.float64) + radius * u, sign * u


def _sample_shifted_box(n: int, rng: np.random.Generator, *, r: float, lengths, shift):
    p, q = sample_rounded_box(n, r, lengths, rng)
    return p + np.asarray(shift, dtype=np.float64), q


def _sample_union(n: int, parts, rng: np.random.Generator):
    """Sample ``n`` points uniformly by area on disjoint parts ``[(area, sampler(m, rng)), ...]``.

    The parts are drawn per point (so the points come in random order) and
    each part's sampler fills its share.
    """
    areas = np.array([a for a, _ in parts], dtype=np.float64)
    part = rng.choice(len(parts), size=n, p=areas / areas.sum())
    pts = np.empty((n, 3))
    nrm = np.empty((n, 3))
    for i, (_, draw) in enumerate(parts):
        sel = part == i
        if sel.any():
            pts[sel], nrm[sel] = draw(int(sel.sum()), rng)
    return pts, nrm


def _rounded_box_area(r: float, L) -> float:
    L = np.asarray(L, dtype=np.float64)
    return float(4 * np.pi * r * r + 2 * np.pi * r * L.sum() + 2 * (L[0] * L[1] + L[1] * L[2] + L[2] * L[0]))


def sample_holed_plate(n: int, half: float, thickness: float, centres, radius: float, rng: np.random.Generator):
    """Sample ``n`` points uniformly by area on a square plate with round through holes.

    The plate is ``[-half, half]^2 x [-thickness / 2, thickness / 2]`` with
    vertical cylindrical holes of ``radius`` at ``centres`` ``(H, 2)`` (they
    must not overlap each other or the rim): genus ``H``, sharp 90 deg edges.

    Returns
    -------
    points, normals : ndarray, shape (n, 3), float64
        Surface points and exact outward unit normals (into the hole on a
        hole's wall).
    """
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    t = thickness / 2

    def faces(m, rng):  # top and bottom, outside the holes (rejection)
        out = np.empty((0, 2))
        while len(out) < m:
            xy = rng.uniform(-half, half, size=(2 * (m - len(out)) + 16, 2))
            d2 = ((xy[:, None, :] - c[None]) ** 2).sum(-1)
            out = np.concatenate([out, xy[(d2 > radius * radius).all(axis=1)]])
        s = rng.choice([-1.0, 1.0], m)
        nn = np.zeros((m, 3))
        nn[:, 2] = s
        return np.c_[out[:m], s * t], nn

    def rim(m, rng):  # the four outer sides
        side = rng.integers(0, 4, m)
        axis, sgn = side % 2, np.where(side < 2, 1.0, -1.0)
        p = np.c_[rng.uniform(-half, half, (m, 2)), rng.uniform(-t, t, m)]
        p[np.arange(m), axis] = sgn * half
        nn = np.zeros((m, 3))
        nn[np.arange(m), axis] = sgn
        return p, nn

    def walls(m, rng):  # the holes' walls; the material's outward normal points to the hole's axis
        h = rng.integers(0, len(c), m)
        a = rng.uniform(0, 2 * np.pi, m)
        u = np.c_[np.cos(a), np.sin(a), np.zeros(m)]
        p = np.c_[c[h] + radius * u[:, :2], rng.uniform(-t, t, m)]
        return p, -u

    a_faces = 2 * (4 * half * half - len(c) * np.pi * radius * radius)
    parts = [(a_faces, faces), (4 * 2 * half * thickness, rim), (len(c) * 2 * np.pi * radius * thickness, walls)]
    return _sample_union(n, parts, rng)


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


# Module-level samplers bound with ``partial`` (not lambdas), so that shapes pickle into
# ``bench --jobs N``'s worker processes.
def _rounded_sampler(n, rng, *, r, lengths):
    return sample_rounded_box(n, r, lengths, rng)


def _torus_sampler(n, rng, *, R, r):
    return sample_torus(n, R, r, rng)


def _union_sampler(n, rng, *, parts):
    return _sample_union(n, parts, rng)


def _holed_sampler(n, rng, *, half, thickness, centres, radius):
    return sample_holed_plate(n, half, thickness, centres, radius, rng)


def _rounded(name: str, r: float, L) -> AnalyticShape:
    L = np.asarray(L, dtype=np.float64)
    ext = L / 2 + r
    return AnalyticShape(name, partial(_rounded_sampler, r=r, lengths=L), (-ext, ext))


def _torus(name: str, R: float, r: float) -> AnalyticShape:
    ext = np.array([R + r, R + r, r])
    return AnalyticShape(name, partial(_torus_sampler, R=R, r=r), (-ext, ext))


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


def _shell(name: str, r_out: float, r_in: float) -> AnalyticShape:
    parts = [(4 * np.pi * r_out ** 2, partial(_sample_sphere, centre=(0, 0, 0), radius=r_out)),
             (4 * np.pi * r_in ** 2, partial(_sample_sphere, centre=(0, 0, 0), radius=r_in, sign=-1.0))]
    ext = np.full(3, r_out)
    return AnalyticShape(name, partial(_union_sampler, parts=parts), (-ext, ext))


def _gap(name: str, r: float, L, gap: float) -> AnalyticShape:
    L = np.asarray(L, dtype=np.float64)
    dz = L[2] / 2 + r + gap / 2  # each box's centre; the faces across the gap are ``gap`` apart
    a = _rounded_box_area(r, L)
    parts = [(a, partial(_sample_shifted_box, r=r, lengths=L, shift=(0.0, 0.0, z))) for z in (dz, -dz)]
    ext = np.array([L[0] / 2 + r, L[1] / 2 + r, dz + L[2] / 2 + r])
    return AnalyticShape(name, partial(_union_sampler, parts=parts), (-ext, ext))


def _holed(name: str, half: float, thickness: float, grid, radius: float) -> AnalyticShape:
    centres = np.array([(x, y) for x in grid for y in grid], dtype=np.float64)
    ext = np.array([half, half, thickness / 2])
    return AnalyticShape(name, partial(_holed_sampler, half=half, thickness=thickness, centres=centres,
                                       radius=radius), (-ext, ext))


def _spheres(name: str, radii, gap: float) -> AnalyticShape:
    radii = np.asarray(radii, dtype=np.float64)
    x = np.concatenate([[0.0], np.cumsum(radii[:-1] + radii[1:] + gap)])
    parts = [(4 * np.pi * r * r, partial(_sample_sphere, centre=(c, 0, 0), radius=r)) for c, r in zip(x, radii)]
    lo, hi = np.array([-radii[0], -radii[0], -radii[0]]), np.array([x[-1] + radii[-1], radii[0], radii[0]])
    return AnalyticShape(name, partial(_union_sampler, parts=parts), (lo, hi))


def _build_hard() -> dict:
    shapes = [
        _shell("shell_analytic", 1.0, 0.97),
        _gap("gap_analytic", 0.02, [1.6, 1.6, 0.36], 0.03),
        _holed("holed_plate_analytic", 1.0, 0.2, (-0.6, 0.0, 0.6), 0.22),
        _spheres("small_spheres_analytic", (0.5, 0.25, 0.12, 0.06, 0.03), 0.1),
    ]
    return {s.name: s for s in shapes}


#: Names of the built-in analytic shapes (PCPNet's five plus a torus).
ANALYTIC_SHAPES = tuple(_build())

#: Names of the harder analytic shapes (shape set ``"hard"``): never used for training or for any choice.
HARD_SHAPES = tuple(_build_hard())


def analytic_shape(name: str) -> AnalyticShape:
    """Return the built-in analytic shape called ``name``.

    Raises
    ------
    KeyError
        With the list of known names.
    """
    shapes = {**_build(), **_build_hard()}
    if name not in shapes:
        raise KeyError(f"unknown analytic shape {name!r}; known: {', '.join(shapes)}")
    return shapes[name]
