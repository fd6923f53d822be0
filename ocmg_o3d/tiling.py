"""Large clouds in bounded memory: overlapping tiles with consistent signs.

The cloud is cut by recursive median splits along the longest box side
into tiles of at most ``max_points`` points (the *cores*, a partition of
the cloud). Each tile is processed with a margin: every point within
``margin`` of its box, so that patches near a cut see both sides. Cores
receive their tile's normals. Tiles are visited breadth first over their
overlaps, starting from the largest; a tile whose normals on the overlap
disagree (weighted majority of the sign of ``n_tile . n_assigned``) with
the normals already assigned there is flipped as a whole, so the sign is
consistent across tile borders.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["Tile", "make_tiles", "patch_margin", "process_in_tiles"]


@dataclass(frozen=True)
class Tile:
    """``core``: indices whose normals this tile decides; ``ext``: core plus margin (what it processes)."""

    core: np.ndarray
    ext: np.ndarray


def patch_margin(points: np.ndarray, k: int = 128, *, sample: int = 2000, seed: int = 0) -> float:
    """Twice the 90th percentile of the distance to the ``k``-th neighbour (on a random sample)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    tree = cKDTree(points)
    d, _ = tree.query(points[idx], k=min(k, len(points)), workers=-1)
    return 2.0 * float(np.percentile(np.asarray(d).reshape(len(idx), -1)[:, -1], 90))


def make_tiles(points: np.ndarray, max_points: int, margin: float) -> list[Tile]:
    """Partition ``points (N,3)`` into cores of ``<= max_points`` with ``margin``-wide extensions."""
    if max_points < 1:
        raise ValueError(f"max_points must be >= 1; got {max_points}")
    boxes = []
    stack = [np.arange(len(points))]
    while stack:
        idx = stack.pop()
        if len(idx) <= max_points:
            boxes.append(idx)
            continue
        p = points[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        half = len(idx) // 2
        stack += [idx[order[:half]], idx[order[half:]]]
    tiles = []
    for core in boxes:
        lo = points[core].min(axis=0) - margin
        hi = points[core].max(axis=0) + margin
        inside = np.all((points >= lo) & (points <= hi), axis=1)
        tiles.append(Tile(np.sort(core), np.flatnonzero(inside)))
    return tiles


def process_in_tiles(points: np.ndarray, fn: Callable[[np.ndarray, np.ndarray], tuple], *, max_points: int,
                     margin: float, progress: bool = False):
    """Run ``fn(ext_points, ext_index) -> (normals (M,3), extra (M,))`` per tile and merge.

    Returns ``normals (N,3)``, ``extra (N,)`` and the list of tiles with
    whether each was flipped (``[(Tile, bool), ...]``).
    """
    from tqdm import tqdm

    n = len(points)
    tiles = make_tiles(points, max_points, margin)
    normals = np.zeros((n, 3))
    extra = np.zeros(n)
    assigned = np.zeros(n, bool)
    # breadth-first over overlaps, largest tile first
    owner = np.empty(n, np.int64)
    for i, t in enumerate(tiles):
        owner[t.core] = i
    neighbours = [set(np.unique(owner[t.ext]).tolist()) - {i} for i, t in enumerate(tiles)]
    order, seen = [], set()
    for start in sorted(range(len(tiles)), key=lambda i: -len(tiles[i].core)):
        if start in seen:
            continue
        queue = [start]
        seen.add(start)
        while queue:
            i = queue.pop(0)
            order.append(i)
            for j in sorted(neighbours[i]):
                if j not in seen:
                    seen.add(j)
                    queue.append(j)
    report = []
    for i in tqdm(order, desc="tiles", disable=not progress):
        t = tiles[i]
        nt, et = fn(points[t.ext], t.ext)
        nt = np.asarray(nt, dtype=np.float64)
        done = assigned[t.ext]
        flipped = False
        if done.any():
            vote = np.einsum("ij,ij->i", nt[done], normals[t.ext[done]]).sum()
            if vote < 0:
                nt = -nt
                flipped = True
        pos = np.searchsorted(t.ext, t.core)
        normals[t.core] = nt[pos]
        extra[t.core] = np.asarray(et)[pos]
        assigned[t.core] = True
        report.append((t, flipped))
    return normals, extra, report
