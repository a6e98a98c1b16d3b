"""2D embedding of landmarks: neighbourhoods kept, triangles improved, never folded."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull, Delaunay

import shapespace.landmarks.embedding as embedding_module
from shapespace.landmarks.embedding import (
    EmbeddingConfig,
    classical_mds,
    delaunay,
    embed_landmarks,
    knn_graph,
    place_landmarks,
    regularize,
    signed_areas,
    snap_threshold,
    snap_to_hull,
    triangle_edges,
    triangle_quality,
)


def _swiss_landmarks(n=30, seed=0):
    """Landmarks on a curved 2D sheet in 6D: the embedding should recover the sheet."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(0, 1, (n, 2))
    x = np.stack([np.cos(2 * uv[:, 0]), np.sin(2 * uv[:, 0]), uv[:, 1],
                  0.3 * uv[:, 0] * uv[:, 1], 0.1 * np.sin(3 * uv[:, 1]), 0.2 * uv[:, 0]], axis=1)
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    return uv, d


def test_knn_graph_and_mds_recover_a_plane():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(12, 2))
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1))
    knn = knn_graph(d, 3)
    assert knn.shape == (12, 3) and not (knn == np.arange(12)[:, None]).any()
    assert (d[np.arange(12)[:, None], knn] <= np.sort(d + np.diag([np.inf] * 12), axis=1)[:, 2:3] + 1e-12).all()
    x = classical_mds(d)  # exact up to a rigid motion
    np.testing.assert_allclose(np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1)), d, atol=1e-9)
    with pytest.raises(ValueError):
        knn_graph(d, 12)


def test_embedding_keeps_neighbourhoods_and_improves_triangles():
    _, d = _swiss_landmarks()
    emb = embed_landmarks(d, EmbeddingConfig(seed=0))
    x, tri = emb.positions, emb.triangles
    assert x.shape == (30, 2) and tri.shape[1] == 3
    assert (signed_areas(x, tri) > 0).all()  # counter-clockwise, nothing folded
    q = emb.quality
    assert q["knn_preserved"] > 0.6
    before = q["before_regularization"]
    assert q["regularization"]["loss_end"] < q["regularization"]["loss_start"]
    assert q["mean_min_angle_deg"] > before["mean_min_angle_deg"]
    assert q["area_cv"] < before["area_cv"]
    # every point is a vertex of the triangulation, edges are unique and undirected
    assert set(np.unique(tri)) == set(range(30))
    e = emb.edges
    assert (e[:, 0] < e[:, 1]).all() and len(np.unique(e, axis=0)) == len(e)
    assert len(emb.voronoi.point_region) == 30


def test_embedding_is_deterministic_and_seeded():
    _, d = _swiss_landmarks(20)
    a = embed_landmarks(d, EmbeddingConfig(seed=3))
    b = embed_landmarks(d, EmbeddingConfig(seed=3))
    np.testing.assert_array_equal(a.positions, b.positions)


def test_regularization_pins_the_hull_and_never_folds(monkeypatch):
    rng = np.random.default_rng(4)
    x = rng.uniform(size=(25, 2))
    hull = ConvexHull(x).vertices
    # one triangulation throughout (no re-triangulation), so "never folds" is checked against it;
    # a far too large learning rate forces overshoots: each must be caught and shrunk
    monkeypatch.setattr(embedding_module, "RETRIANGULATE_EVERY", 10**9)
    y, info = regularize(x, EmbeddingConfig(stage2_lr=0.3, stage2_iterations=200))
    np.testing.assert_array_equal(y[hull], x[hull])
    assert (signed_areas(y, delaunay(x)) > 0).all()
    assert info["backtracks"] > 0
    assert info["loss_end"] <= info["loss_start"]


def test_snap_to_hull_moves_only_near_points():
    x = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.01], [0.5, 0.5]], float)
    y, snapped = snap_to_hull(x, 0.05)
    assert snapped.tolist() == [4]
    np.testing.assert_allclose(y[4], [0.5, 0.0])
    np.testing.assert_array_equal(y[[0, 1, 2, 3, 5]], x[[0, 1, 2, 3, 5]])


def test_triangle_helpers():
    x = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float)
    tri = delaunay(x)
    assert (signed_areas(x, tri) > 0).all()
    assert triangle_edges(tri).shape == (5, 2)
    q = triangle_quality(x, tri)
    assert q["min_angle_deg"] == pytest.approx(45.0) and q["area_cv"] == pytest.approx(0.0, abs=1e-12)


def test_too_few_landmarks_is_an_error():
    with pytest.raises(ValueError, match="at least 4"):
        embed_landmarks(np.zeros((3, 3)))


def test_place_landmarks_keeps_the_old_and_places_the_new_among_their_neighbours():
    uv, d = _swiss_landmarks(34, seed=1)
    old = embed_landmarks(d[:30, :30], EmbeddingConfig(seed=0))
    emb = place_landmarks(d, old.positions, EmbeddingConfig(seed=0))
    x = emb.positions
    np.testing.assert_array_equal(x[:30], old.positions)  # bit for bit
    assert (signed_areas(x, emb.triangles) > 0).all() and set(np.unique(emb.triangles)) == set(range(34))
    # each new point's 2D neighbours among the old are mostly its shape-space neighbours
    k = 5
    shape_nn = np.argsort(d[30:, :30], axis=1)[:, :k]
    plane_nn = np.argsort(((x[30:, None] - x[None, :30]) ** 2).sum(-1), axis=1)[:, :k]
    assert np.mean([len(set(a) & set(b)) / k for a, b in zip(shape_nn, plane_nn)]) >= 0.4
    # the old facets no new point falls in the circumcircle of are still there
    def circum_holds(t, p):
        a, b, c = x[t]
        m = np.array([[*(a - p), ((a - p) ** 2).sum()], [*(b - p), ((b - p) ** 2).sum()],
                      [*(c - p), ((c - p) ** 2).sum()]])
        return np.linalg.det(m) > 0  # counter-clockwise t: p inside its circumcircle
    new_set = {frozenset(t) for t in emb.triangles.tolist()}
    untouched = [t for t in old.triangles if not any(circum_holds(t, x[j]) for j in range(30, 34))]
    assert untouched and all(frozenset(t.tolist()) in new_set for t in untouched)
    assert emb.quality["placed"] == [30, 31, 32, 33]


# -- 100 landmarks (issue 37): points on hull edges, the snapping gap, a crowded spot ---------


def assert_conforming(x, tri):
    """``tri`` triangulates the convex hull of the points x: counter-clockwise, none flat, every
    point a vertex, no point inside an edge, each edge in one triangle (on the hull) or two, the
    areas summing to the hull's."""
    x, tri = np.asarray(x, float), np.asarray(tri)
    area = signed_areas(x, tri)
    span = float(np.ptp(x, axis=0).max())
    assert (area > 1e-12 * span * span).all(), f"flat or clockwise triangles: {tri[area <= 1e-12 * span * span]}"
    assert set(np.unique(tri)) == set(range(len(x)))
    np.testing.assert_allclose(area.sum(), ConvexHull(x).volume, rtol=1e-9)
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    edges, uses = np.unique(e, axis=0, return_counts=True)
    assert (uses <= 2).all()
    a, b = x[edges[:, 0]], x[edges[:, 1]]  # (E, 2): no other point strictly inside an edge
    ab = b - a
    rel = x[None] - a[:, None]  # (E, n, 2)
    length = np.linalg.norm(ab, axis=1)[:, None]
    t = (rel * ab[:, None]).sum(-1) / length**2
    off = np.abs(rel[..., 0] * ab[:, None, 1] - rel[..., 1] * ab[:, None, 0]) / length
    inside = (off <= 1e-9 * span) & (t > 1e-9) & (t < 1 - 1e-9)
    assert not inside.any(), f"points inside edges: {[(tuple(edges[i]), j) for i, j in np.argwhere(inside)]}"


#: points of a 100-landmark embedding (seed 2 of 100 procedural chairs under the tiny random
#: generator): two landmarks snapped onto the hull edge from the 4th point to the 2nd, and one
#: far point; qhull nests two flat triangles along that edge
TWO_ON_A_HULL_EDGE = [[-0.49318800529941187, -0.07620147008351365], [-0.4698686756457766, -0.1869676502555691],
                      [-0.4857570152707439, -0.11149847015160388], [-0.5014605110834202, -0.036907293117196316],
                      [-0.06002460623614814, -0.17116706083173147]]
#: three points on the edge from the 1st point to the 2nd, one far; qhull makes three flat triangles
THREE_ON_A_HULL_EDGE = [[0.801480220222287, 0.1991615806570416], [0.990876755717729, 0.24432246656950307],
                        [0.8869065080445981, 0.21953115514886928], [0.9315031285147989, 0.23016505024028475],
                        [0.9422988158808582, 0.23273924096774365], [0.20411385548621297, 0.6770569406438318]]


def _flat_count(x, tri):
    return int((np.abs(signed_areas(x, tri)) <= 1e-12 * np.ptp(x, axis=0).max() ** 2).sum())


def test_delaunay_leaves_no_flat_triangle_along_a_hull_edge_with_several_points():
    for pts in (TWO_ON_A_HULL_EDGE, THREE_ON_A_HULL_EDGE):
        x = np.array(pts)
        assert _flat_count(x, Delaunay(x).simplices) >= 2  # what qhull gives: the case is exercised
        assert_conforming(x, delaunay(x))
    # many such edges: 1-4 points at a + t (b - a) on a segment that is a hull edge (what
    # snap_to_hull makes), and 1-3 points off it; exactly collinear ones (y = 0) too
    rng = np.random.default_rng(0)
    raw_flat = 0
    for trial in range(1500):
        a, b = rng.uniform(-1, 1, (2, 2))
        if trial % 10 == 0:
            a[1] = b[1] = 0.0
        on = a + np.sort(rng.uniform(0.1, 0.9, rng.integers(1, 5)))[:, None] * (b - a)
        off = rng.uniform(-1, 1, (rng.integers(1, 4), 2))
        x = np.vstack([a, b, on, off])
        try:
            raw = Delaunay(x).simplices
        except Exception:  # qhull refuses a nearly flat input (all points near the line)
            continue
        raw_flat += _flat_count(x, raw) > 0
        assert_conforming(x, delaunay(x))
    assert raw_flat >= 5


def test_snap_threshold_keeps_to_the_spacing():
    g = np.stack(np.meshgrid(np.linspace(0, 1, 10), np.linspace(0, 1, 10)), -1).reshape(-1, 2)  # spacing 1/9
    threshold, gap = snap_threshold(g, 0.05)
    assert threshold == pytest.approx(0.25 / 9) and gap == pytest.approx(0.5 / 9)  # not 0.05 * sqrt(2)
    threshold, _ = snap_threshold(g, 0.01)
    assert threshold == pytest.approx(0.01 * np.sqrt(2))  # a share of the diameter below the bound


def test_snap_to_hull_keeps_a_gap_from_corners_and_snapped_points():
    x = np.array([[0, 0], [1, 0], [1, 1], [0, 1],
                  [0.5, 0.01],  # 4: snapped to (0.5, 0)
                  [0.53, 0.012],  # 5: lands 0.03 from point 4: refused
                  [0.04, 0.01],  # 6: lands 0.04 from the corner (0, 0): refused
                  [0.8, 0.015],  # 7: lands 0.2 from the corner, 0.3 from point 4: snapped
                  [0.5, 0.5],  # 8: far from the hull
                  [1.004, 0.5]], float)  # 9: a hull corner nearly on the line of (1, 0) and (1, 1)
    y, snapped = snap_to_hull(x, 0.05, min_gap=0.1)
    assert snapped.tolist() == [9, 4, 7]  # the flat corner first
    np.testing.assert_allclose(y[[9, 4, 7]], [[1, 0.5], [0.5, 0], [0.8, 0]])
    np.testing.assert_array_equal(y[[0, 1, 2, 3, 5, 6, 8]], x[[0, 1, 2, 3, 5, 6, 8]])
    assert_conforming(y, delaunay(y))
    # without the gap every near point is snapped; a point that may not move stays
    _, every = snap_to_hull(x, 0.05)
    assert sorted(every.tolist()) == [4, 5, 6, 7, 9]
    movable = np.ones(len(x), bool)
    movable[[4, 9]] = False
    y, snapped = snap_to_hull(x, 0.05, movable, min_gap=0.1)
    assert snapped.tolist() == [5, 7] and np.array_equal(y[[4, 9]], x[[4, 9]])


def _grid_with_a_crowded_spot(seed=0):
    """A jittered 6 x 6 grid of the unit square and two points 1e-4 apart, 2e-4 off its bottom
    edge: Adam's first steps (0.005) fold the triangles there."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 1, 6)), -1).reshape(-1, 2)
    inner = (g.min(1) > 0) & (g.max(1) < 1)
    g[inner] += rng.uniform(-0.12, 0.12, (inner.sum(), 2))
    return np.vstack([g, [[0.5, 2e-4], [0.5 + 1e-4, 3e-4]]])


def test_regularization_past_a_crowded_spot_that_folds_still_evens_the_rest():
    """A step that folds a triangle sends back only that triangle's corners: the other points
    keep improving (the whole step undone, with a halved rate, stopped after 3 steps here with
    the triangles worse than at the start)."""
    x = _grid_with_a_crowded_spot()
    start = triangle_quality(x, delaunay(x))
    y, info = regularize(x, EmbeddingConfig(stage2_iterations=200))
    hull = ConvexHull(x).vertices
    np.testing.assert_array_equal(y[hull], x[hull])
    assert info["backtracks"] > 0  # the crowded spot did fold
    assert info["steps"] == 200  # and every step counted
    tri = delaunay(y)
    assert_conforming(y, tri)
    end = triangle_quality(y, tri)
    assert start["mean_min_angle_deg"] < 33 and end["mean_min_angle_deg"] > start["mean_min_angle_deg"] + 4
    assert end["min_angle_deg"] > 10 * start["min_angle_deg"]
    far = np.linalg.norm(x - [0.5, 0], axis=1) > 0.3
    far[hull] = False
    assert np.median(np.linalg.norm(y[far] - x[far], axis=1)) > 0.01  # the points away from it moved
