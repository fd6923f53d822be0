"""Signs across thin walls and narrow gaps (ocmg_o3d.walls), against analytic shapes with exact normals."""

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from ocmg_o3d import initializer
from ocmg_o3d.eval.shapes import _gap, _shell
from ocmg_o3d.initializer import estimate_initial_normals
from ocmg_o3d.viewpoint import OrientationWarning
from ocmg_o3d.walls import _synchronise, wall_signs


def _wrong(normals, truth):
    return float((np.einsum("ij,ij->i", normals, truth) < 0).mean())


def _neighbours(p):
    tree = cKDTree(p)
    return tree.query(p, k=11)[1], tree.query(p, k=33)[1]


def test_the_initialiser_orients_both_sides_of_a_thin_hollow_sphere():
    # wall 0.05 (about 1.5 point spacings of 0.034 at 20K points): the MST joins its sides and reverses one
    p, truth = _shell("shell", 1.0, 0.95).sample(20_000, np.random.default_rng(0))
    before = initializer._initial_normals(p, seed=0, poisson_signs=True, wall_signs=False).normals
    assert _wrong(before, truth) > 0.4, f"the case no longer needs the walls' pass ({_wrong(before, truth):.3f})"
    normals, info = estimate_initial_normals(p, return_info=True)
    assert _wrong(normals, truth) <= 0.001, f"{_wrong(normals, truth):.4f} of the points reversed (bound 0.001)"
    assert info.repaired_points > 0.4 * len(p), info


def test_wall_signs_oppose_two_boxes_across_a_narrow_gap():
    # exact normals with the lower box reversed (what the MST does): the signs make the boxes face apart again
    p, truth = _gap("gap", 0.05, [1.6, 1.6, 0.36], 0.06).sample(20_000, np.random.default_rng(1))
    lower = p[:, 2] < 0
    given = np.where(lower[:, None], -truth, truth)
    nbrs, wide = _neighbours(p)
    s = wall_signs(p, given, np.ones(len(p), dtype=bool), neighbors=nbrs, wall_neighbors=wide)
    out = given * s[:, None]
    wrong = min(_wrong(out, truth), _wrong(out, -truth))  # the global sign is the caller's (turn outward)
    assert wrong <= 0.001, f"{wrong:.4f} of the points on the wrong side (bound 0.001)"
    again = wall_signs(p, given, np.ones(len(p), dtype=bool), neighbors=nbrs, wall_neighbors=wide)
    np.testing.assert_array_equal(s, again)


def test_wall_signs_in_small_blocks_are_the_same(monkeypatch):
    # the votes and the pairs' lengths are computed in blocks of rows (memory on large tiles): blocks of a few
    # hundred pairs must give the signs of one block, and the blocked 32-neighbour query the full query's rows
    from ocmg_o3d import walls

    p, truth = _gap("gap", 0.05, [1.6, 1.6, 0.36], 0.06).sample(20_000, np.random.default_rng(1))
    given = np.where((p[:, 2] < 0)[:, None], -truth, truth)
    nbrs, wide = _neighbours(p)
    every = np.ones(len(p), dtype=bool)
    one = wall_signs(p, given, every, neighbors=nbrs, wall_neighbors=wide)
    assert (one < 0).any(), "the case no longer needs the walls' pass"
    monkeypatch.setattr(walls, "_REPAIR_CHUNK", 500)
    monkeypatch.setattr(initializer, "_REPAIR_CHUNK", 500)
    np.testing.assert_array_equal(wall_signs(p, given, every, neighbors=nbrs), one)
    blocked = initializer._wall_neighbors(cKDTree(p), p, every)
    np.testing.assert_array_equal(blocked, wide)


def test_wall_signs_leave_consistent_noisy_and_open_surfaces_alone():
    rng = np.random.default_rng(2)
    u = rng.normal(size=(20_000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    p = u * (1.0 + rng.normal(scale=0.01, size=(len(u), 1)))  # a noisy sphere: no second sheet
    nbrs, wide = _neighbours(p)
    s = wall_signs(p, u, np.ones(len(p), dtype=bool), neighbors=nbrs, wall_neighbors=wide)
    assert (s == 1).all(), f"{int((s < 0).sum())} signs changed on a single noisy sheet"
    # a thin wall's points, but marked open (a depth frame: a board in front of a wall faces the same way)
    q, truth = _shell("shell", 1.0, 0.95).sample(20_000, np.random.default_rng(0))
    nbrs, wide = _neighbours(q)
    assert (wall_signs(q, np.abs(truth), np.zeros(len(q), dtype=bool), neighbors=nbrs) == 1).all()


@pytest.mark.parametrize("weights,expect", [
    # a chain whose links all want opposite signs: satisfied exactly by alternating signs
    ({(0, 1): -1.0, (1, 2): -1.0, (2, 3): -1.0}, [1, -1, 1, -1]),
    # a frustrated triangle (every link wants opposite signs): a third is left unsatisfied, so nothing changes
    ({(0, 1): -1.0, (1, 2): -1.0, (0, 2): -1.0}, [1, 1, 1]),
])
def test_synchronise_keeps_only_unfrustrated_solutions(weights, expect):
    n = len(expect)
    j = np.zeros((n, n))
    for (a, b), w in weights.items():
        j[a, b] = j[b, a] = w
    s = _synchronise(csr_matrix(j), np.ones(n))
    assert np.array_equal(s, expect) or np.array_equal(-s, expect), f"signs {s}, expected {expect} up to sign"


def test_refined_normals_keep_the_walls_signs_on_a_thin_hollow_sphere():
    # the network sees the sides agreeing (as trained) and the walls' signs are given back after
    from ocmg_o3d.refine import refine_normals_array

    p, truth = _shell("shell", 1.0, 0.95).sample(20_000, np.random.default_rng(0))
    out = refine_normals_array(p, seed=0, return_confidence=False)
    assert _wrong(out, truth) <= 0.002, f"{_wrong(out, truth):.4f} of the refined normals reversed (bound 0.002)"
    err = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", out, truth)), 0.0, 1.0)))
    rmse = float(np.sqrt(np.mean(err ** 2)))
    assert rmse <= 2.5, f"unoriented RMSE {rmse:.2f} deg > 2.5 (measured 1.79; the initialiser 1.60)"


def _gap_piece(z_cut):
    # a piece of two boxes across a narrow gap, as a tile cuts them: a quarter of the upper box and the strip
    # of the lower box within z_cut of the gap (its face across the gap and the tops of its sides); open by itself
    p, truth = _gap("gap", 0.05, [1.6, 1.6, 0.36], 0.06).sample(20_000, np.random.default_rng(1))
    piece = (p[:, 0] > 0) & (p[:, 1] > 0) & (p[:, 2] > z_cut)
    return p[piece], truth[piece]


@pytest.mark.parametrize("z_cut", [-0.2, -0.15])
def test_a_piece_of_a_closed_surface_gets_the_walls_signs_with_the_hint(z_cut):
    # two cuts: the cells of the walls' patches fall differently on the gap (with -0.15 a region grown over the
    # whole piece and cut by the cells after kept both sheets in one patch: 0.29 of the points stayed reversed)
    # Alone (no hint), the piece with the cut at -0.15 is open and its lower box reversed. With the cut at -0.2 the
    # repaired signs enclose a volume (the sheets across the gap cancel: BENCHMARKS.md section 4zd's second test)
    # and it is right by itself, 0.0052 reversed; a tile (the hint given) is not tested again, so the hint decides
    p, truth = _gap_piece(z_cut)
    lower = p[:, 2] < 0
    if z_cut == -0.15:
        with pytest.warns(OrientationWarning, match="global sign is a guess"):
            alone = initializer._initial_normals(p, seed=0)
        wrong = np.einsum("ij,ij->i", alone.normals, truth) < 0
        assert wrong[lower].mean() > 0.9, f"the case no longer needs the hint ({wrong[lower].mean():.3f} reversed)"
        assert alone.info.orientation == "guess" and not alone.closed.any(), alone.info
    else:
        alone = initializer._initial_normals(p, seed=0)
        assert alone.closed.all() and alone.info.orientation == "outward", alone.info
        assert _wrong(alone.normals, truth) <= 0.01, f"{_wrong(alone.normals, truth):.4f} reversed alone"
        with pytest.warns(OrientationWarning, match="global sign is a guess"):  # a tile the whole cloud calls open
            tile = initializer._initial_normals(p, seed=0, closed_hint=np.zeros(len(p), dtype=bool))
        assert tile.info.orientation == "guess" and not tile.closed.any(), tile.info
    hinted = initializer._initial_normals(p, seed=0, closed_hint=np.ones(len(p), dtype=bool))
    assert hinted.closed.all() and hinted.info.orientation == "outward", hinted.info
    share = _wrong(hinted.normals, truth)
    assert share <= 0.01, f"{share:.4f} of the points reversed with the hint (bound 0.01; measured 0.005 / 0.007)"


def test_closed_points_marks_the_closed_components_of_the_whole_cloud():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(6000, 3))
    sphere = v / np.linalg.norm(v, axis=1, keepdims=True)
    plane = np.column_stack([rng.uniform(3, 6, (6000, 2)), np.zeros(6000)])  # open, far from the sphere
    pts = np.concatenate([sphere, plane])
    for max_points in (20_000, 3000):  # the whole cloud, and a sample of a quarter of it
        closed = initializer.closed_points(pts, seed=0, max_points=max_points)
        assert closed.shape == (len(pts),) and closed.dtype == bool
        assert closed[:6000].all() and not closed[6000:].any(), (
            f"max_points={max_points}: {closed[:6000].mean():.3f} of the sphere and {closed[6000:].mean():.3f} of "
            "the plane marked closed (expected 1 and 0)")
    np.testing.assert_array_equal(initializer.closed_points(pts, seed=1, max_points=3000),
                                  initializer.closed_points(pts, seed=1, max_points=3000))


def test_tiles_of_a_closed_cloud_are_given_the_whole_clouds_closed_surfaces(monkeypatch):
    # refine_normals_array's tiles each hear which of their points lie on a closed surface of the whole cloud
    from ocmg_o3d import refine

    seen = []
    real = initializer._initial_normals

    def spy(pts, **kw):
        seen.append((len(pts), kw.get("closed_hint")))
        return real(pts, **kw)

    monkeypatch.setattr(initializer, "_initial_normals", spy)
    rng = np.random.default_rng(4)
    v = rng.normal(size=(4000, 3))
    pts = v / np.linalg.norm(v, axis=1, keepdims=True)
    out = refine.refine_normals_array(pts, max_tile_points=1500, return_confidence=False)
    tiles = [h for _, h in seen if h is not None]
    assert len(tiles) >= 3, f"{len(tiles)} tiles were given a hint; expected one per tile (at least 3)"
    assert all(h.all() for h in tiles), [float(h.mean()) for h in tiles]
    assert _wrong(out, pts) == 0.0, f"{_wrong(out, pts):.4f} of the tiled sphere's normals point inward"
