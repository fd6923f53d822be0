"""Signs across thin walls and narrow gaps of closed surfaces.

Where two sheets of a closed surface lie a few point spacings apart (the two
sides of a thin solid wall, or the faces of two solids across a narrow gap),
the orientation's MST joins them: their normals are parallel, so it makes
them agree. On a closed surface they face opposite ways: crossing a sheet
goes from inside to outside or back, so consecutive sheets along a line
have normals of opposite sign along it. :func:`wall_signs` finds the pairs
of points that jump between two sheets (their offset along both normals is
far above the noise) and signs the sheets opposite, as one problem over
small patches (a sign synchronisation), and keeps the result only where it
leaves almost no coupling unsatisfied.

It is for closed components only. In a depth frame an object in front of a
wall faces the same way as the wall (both face the camera), and the rule
would reverse one of them.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, diags
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import ArpackNoConvergence, eigsh
from scipy.spatial import cKDTree

from .initializer import (_REPAIR_CHUNK, _REPAIR_K, _REPAIR_MAX_ACROSS, _REPAIR_MIN_DOT, _WALL_K, _flip_regions,
                          _wall_neighbors)

__all__ = ["wall_signs", "sheet_scale", "sheet_jumps"]

#: a pair jumps between two sheets when its offset along both normals is above _JUMP_FLOOR of its length and
#: _JUMP_NOISE times the larger of its two points' sheet scales (the median offset of their _REPAIR_K neighbours
#: from their tangent planes: a single noisy sheet has such pairs by chance; across a wall the offset is the wall)
_JUMP_FLOOR = 0.2
_JUMP_NOISE = 6.0
#: votes across a wall: jumps among the _WALL_K nearest neighbours (far enough to reach across a wall a few
#: spacings wide) that run straight across, ``|d . n| >`` _WALL_ACROSS for both normals
_WALL_ACROSS = 0.8
#: patches: a region cut by grid cells this many median neighbour distances wide
_WALL_CELL = 3.0
#: ... and the votes across a wall two patches need between them (both directions counted) to be coupled by them
_WALL_MIN_VOTES = 8
#: a component's new signs are kept when at most this share of its coupling is left unsatisfied (measured
#: 0.0002 or less where the sheets separate: the clean hollow sphere, the narrow gap clean / stripe / gradient;
#: 0.10 to 0.12 on the noisy or sparse hollow sphere, where the pass gave a patchwork of both sheets' signs)
_WALL_MAX_FRUSTRATION = 0.01
_WALL_EIG_ITER = 5000


def sheet_scale(points: np.ndarray, normals: np.ndarray, near: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """Per point of ``sel`` (0 elsewhere): the median ``|(p_j - p_i) . n_i|`` over its neighbours
    ``near[i]``: the noise a pair's offset must exceed to jump between sheets."""
    scale = np.zeros(len(points))
    idx = np.flatnonzero(sel)
    step = max(_REPAIR_CHUNK // max(near.shape[1], 1), 1)
    for lo in range(0, len(idx), step):
        i = idx[lo:lo + step]
        off = np.einsum("ikj,ij->ik", points[near[i]] - points[i, None, :], normals[i])
        scale[i] = np.median(np.abs(off), axis=1)
    return scale


def sheet_jumps(points: np.ndarray, normals: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair ``(rows[i], cols[i])``: ``n_i . n_j``, the larger and the smaller ``|d . n| / |d|`` of the two
    normals (``d = p_j - p_i``), and whether the pair jumps between two sheets (see :data:`_JUMP_FLOOR`)."""
    dot = np.empty(len(rows))
    most = np.empty(len(rows))
    least = np.empty(len(rows))
    jump = np.empty(len(rows), dtype=bool)
    for lo in range(0, len(rows), _REPAIR_CHUNK):
        r, c = rows[lo:lo + _REPAIR_CHUNK], cols[lo:lo + _REPAIR_CHUNK]
        nr, nc = normals[r], normals[c]
        d = points[c] - points[r]
        length = np.maximum(np.linalg.norm(d, axis=1), np.finfo(float).tiny)
        a, b = np.abs(np.einsum("ij,ij->i", d, nr)), np.abs(np.einsum("ij,ij->i", d, nc))
        off = np.minimum(a, b)
        part = slice(lo, lo + len(r))
        dot[part] = np.einsum("ij,ij->i", nr, nc)
        most[part] = np.maximum(a, b) / length
        least[part] = off / length
        jump[part] = (off > _JUMP_FLOOR * length) & (off > _JUMP_NOISE * np.maximum(scale[r], scale[c]))
    return dot, most, least, jump


def _pairs(neighbors: np.ndarray, idx: np.ndarray, keep: np.ndarray):
    """Pairs from the rows ``idx`` of ``neighbors`` (first column the point itself) to points in ``keep``."""
    k = neighbors.shape[1] - 1
    rows = np.repeat(idx.astype(np.int64), k)
    cols = neighbors[idx, 1:].astype(np.int64).ravel()
    ok = keep[cols]
    return rows[ok], cols[ok]


def _votes(points: np.ndarray, normals: np.ndarray, wall_neighbors: np.ndarray, idx: np.ndarray,
           keep: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The votes across walls: pairs from the rows ``idx`` of ``wall_neighbors`` to points in ``keep`` that run
    straight across and jump between sheets, with their ``n_i . n_j``; row blocks of about _REPAIR_CHUNK pairs
    (a 500K-point tile has 16M such pairs: their offsets alone would be 0.4 GB at once)."""
    step = max(_REPAIR_CHUNK // max(wall_neighbors.shape[1] - 1, 1), 1)
    out_r, out_c, out_d = [], [], []
    for lo in range(0, len(idx), step):
        rows, cols = _pairs(wall_neighbors, idx[lo:lo + step], keep)
        d = points[cols] - points[rows]
        straight = np.abs(np.einsum("ij,ij->i", d, normals[rows])) > _WALL_ACROSS * np.linalg.norm(d, axis=1)
        rows, cols = rows[straight], cols[straight]
        dot, _, least, jump = sheet_jumps(points, normals, rows, cols, scale)
        vote = jump & (least > _WALL_ACROSS) & (np.abs(dot) > _REPAIR_MIN_DOT)
        out_r.append(rows[vote])
        out_c.append(cols[vote])
        out_d.append(dot[vote])
    if not out_r:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(out_r), np.concatenate(out_c), np.concatenate(out_d)


def wall_signs(points: np.ndarray, normals: np.ndarray, walls: np.ndarray, *, neighbors: np.ndarray,
               wall_neighbors: np.ndarray | None = None) -> np.ndarray:
    """Per-point signs that make two sheets of a closed surface a few spacings apart face opposite ways.

    On the points ``walls`` (components that enclose a volume): a pair
    *jumps* between sheets when its offset along both normals is more than
    0.2 of its length and more than 6 times the larger of its two points'
    sheet scales (the median offset of their neighbours from their tangent
    planes), so not noise. Regions are the components of the neighbour
    pairs that agree (``n_i . n_j > 0.9``), run along the surface
    (``|d . n| < 0.5``) and do not jump; patches are regions cut by a grid
    of three median neighbour distances, so a region that leaked across a
    wall is split. Patches are coupled as in
    :func:`~ocmg_o3d.initializer.repair_signs` along the surface, and by
    ``-|n_i . n_j|^4 sign(n_i . n_j)`` for each jump among the 32 nearest
    neighbours that runs straight across (``|d . n| > 0.8`` for both
    normals, ``|n_i . n_j| > 0.9``). Each connected group of patches with a
    vote across a wall is signed by the leading eigenvector of its
    normalised coupling (greedy flips from one whole sheet reversed stop in
    a patchwork), polished by greedy flips, and kept when that raises its
    coupling and leaves at most 1 % of it unsatisfied (else the sheets did
    not separate, and the signs are left as given).

    Parameters
    ----------
    points : ndarray, shape (N, 3), float64
        Distinct points.
    normals : ndarray, shape (N, 3), float64
        Unit normals, oriented.
    walls : ndarray, shape (N,), bool
        Points on closed components.
    neighbors : ndarray, shape (N, >= 11), int
        Nearest-neighbour indices, each row starting with the point itself;
        the first 10 after it are used.
    wall_neighbors : ndarray, shape (N, >= 33), int, optional
        The 32 nearest neighbours (rows as in ``neighbors``; only the rows
        of ``walls`` are read); computed when not given.

    Returns
    -------
    ndarray, shape (N,), float64
        Signs (+1 / -1) to multiply ``normals`` by; the global sign of each
        changed group is arbitrary (turn components outward after).
    """
    n = len(points)
    walls = np.asarray(walls, dtype=bool)
    out = np.ones(n)
    idx = np.flatnonzero(walls)
    k = int(min(_REPAIR_K, n - 1))
    if len(idx) < 3 or k < 1:
        return out
    neighbors = np.asarray(neighbors)[:, :k + 1]
    kw = int(min(_WALL_K, n - 1))
    if wall_neighbors is None:
        wall_neighbors = _wall_neighbors(cKDTree(points), points, walls)
    wall_neighbors = np.asarray(wall_neighbors)[:, :kw + 1]
    scale = sheet_scale(points, normals, neighbors[:, 1:], walls)
    # the votes across walls first: without any, nothing to do
    v_rows, v_cols, v_dot = _votes(points, normals, wall_neighbors, idx, walls, scale)
    if not len(v_rows):
        return out
    rows, cols = _pairs(neighbors, idx, walls)
    dot, most, _, jump = sheet_jumps(points, normals, rows, cols, scale)
    along = (most < _REPAIR_MAX_ACROSS) & ~jump
    joined = along & (dot > _REPAIR_MIN_DOT)
    length = np.empty(len(rows))
    for lo in range(0, len(rows), _REPAIR_CHUNK):
        part = slice(lo, lo + _REPAIR_CHUNK)
        length[part] = np.linalg.norm(points[cols[part]] - points[rows[part]], axis=1)
    reach = float(np.median(length)) if len(rows) else 0.0
    del length
    cell = np.floor((points - points.min(axis=0)) / max(_WALL_CELL * reach, np.finfo(float).tiny)).astype(np.int64)
    dims = cell.max(axis=0) + 1
    if float(dims.prod()) < 2.0 ** 62:  # one integer key per cell (else numbered rows: slower)
        key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    else:
        key = np.unique(cell, axis=0, return_inverse=True)[1].reshape(-1)
    del cell
    # patches: the regions grown within each cell. A region grown over the whole surface and then cut by the
    # cells kept both sheets in one patch wherever a cell straddles the wall and the region had leaked around
    # it (along the sides of a slit): the votes inside a patch are lost (a piece of the narrow gap cut 0.15
    # below the gap: 4,327 votes, 29 of their weight kept, the lower sheet left reversed)
    joined &= key[rows] == key[cols]
    _, patch = connected_components(
        coo_matrix((np.ones(int(joined.sum())), (rows[joined], cols[joined])), shape=(n, n)), directed=False)
    patch = patch.reshape(-1)
    n_p = int(patch.max()) + 1
    # along the surface: repair_signs' weights; across a wall: opposite signs
    pa, pb = patch[rows], patch[cols]
    between = (pa != pb) & along
    weight = [np.abs(dot[between]) ** 4 * (1.0 - most[between]) ** 2 * np.sign(dot[between])]
    ra, rb = [pa[between]], [pb[between]]
    cross = patch[v_rows] != patch[v_cols]
    # a pair of patches takes the votes between them only when there are enough of them: across a wall a patch
    # has hundreds, a noisy sheet's chance jumps come one or two at a time
    lo, hi = np.minimum(patch[v_rows], patch[v_cols]), np.maximum(patch[v_rows], patch[v_cols])
    _, link, count = np.unique(lo * np.int64(n_p) + hi, return_inverse=True, return_counts=True)
    cross &= count[link.reshape(-1)] >= _WALL_MIN_VOTES
    weight.append(-np.abs(v_dot[cross]) ** 4 * np.sign(v_dot[cross]))
    ra.append(patch[v_rows[cross]])
    rb.append(patch[v_cols[cross]])
    coupling = coo_matrix((np.concatenate(weight), (np.concatenate(ra), np.concatenate(rb))), shape=(n_p, n_p))
    coupling = (coupling + coupling.T).tocsr()
    coupling.eliminate_zeros()
    n_comp, comp = connected_components(coupling, directed=False)
    size = np.bincount(patch, minlength=n_p)
    signs = np.ones(n_p)
    coo = coupling.tocoo()
    voted = np.bincount(comp[coo.row[coo.data < 0]], minlength=n_comp) > 0
    for c in np.flatnonzero(voted):
        sel = np.flatnonzero(comp == c)
        if len(sel) < 2:
            continue
        signs[sel] = _synchronise(coupling[sel][:, sel], size[sel])
    return signs[patch]


def _synchronise(coupling, size: np.ndarray) -> np.ndarray:
    """Signs for one connected group of patches (``coupling`` symmetric, ``size`` points each): the leading
    eigenvector's signs, polished by greedy flips, if they raise the coupling and leave at most
    :data:`_WALL_MAX_FRUSTRATION` of it unsatisfied (their global sign the one that keeps the majority of the
    points); else all +1."""
    deg = np.asarray(abs(coupling).sum(axis=1)).ravel()
    inv = diags(1.0 / np.sqrt(np.maximum(deg, np.finfo(float).tiny)))
    m = inv @ coupling @ inv
    if coupling.shape[0] > 2:
        # a fixed start (the current signs' Perron-like vector): the eigensolver's own start is random
        try:
            vec = eigsh(m, k=1, which="LA", v0=np.sqrt(deg) + 1e-12, maxiter=_WALL_EIG_ITER, tol=1e-6)[1][:, 0]
        except ArpackNoConvergence:
            return np.ones(coupling.shape[0])
    else:
        vec = np.linalg.eigh(m.toarray())[1][:, -1]
    s = np.where(vec >= 0, 1.0, -1.0)
    turn = diags(s)
    s = s * _flip_regions((turn @ coupling @ turn).tocsr(), size)
    total = float(abs(coupling).sum())
    new, old = float(s @ (coupling @ s)), float(coupling.sum())
    if new > old + 1e-9 * total and (total - new) <= 2.0 * _WALL_MAX_FRUSTRATION * total:
        # the group's global sign: the one that changes fewer points (patches outside the group, which no
        # coupling ties to it, keep their relation to its majority)
        return s if float(s @ size) >= 0 else -s
    return np.ones(len(s))
