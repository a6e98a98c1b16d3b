"""2D embedding of landmarks: neighbourhoods kept, triangles improved, never folded."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from shapespace.landmarks.embedding import (
    EmbeddingConfig,
    classical_mds,
    delaunay,
    embed_landmarks,
    knn_graph,
    place_landmarks,
    regularize,
    signed_areas,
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


def test_regularization_pins_the_hull_and_never_folds():
    rng = np.random.default_rng(4)
    x = rng.uniform(size=(25, 2))
    hull = ConvexHull(x).vertices
    # a far too large learning rate forces overshoots: each must be caught and undone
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
