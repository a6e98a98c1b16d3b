import numpy as np
import pytest
from scipy.spatial import Delaunay

from shapespace.errors import InputError
from shapespace.mapping.fem import (
    FEMConfig,
    dirichlet_energy,
    element_area,
    element_count,
    harmonic_extension,
    min_facet_free_nodes,
    triangulate,
)
from shapespace.mapping.mesher import mesh_convex_polygon, min_angles
from shapespace.mapping.phi import PhiConfig, coarse_config


@pytest.fixture(scope="module")
def landmarks():
    rng = np.random.default_rng(3)
    pos = np.concatenate([[[0, 0], [1, 0], [1, 1], [0, 1]], rng.uniform(0.2, 0.8, (4, 2))])
    return pos, Delaunay(pos).simplices


@pytest.fixture(scope="module")
def fem(landmarks):
    return triangulate(*landmarks, FEMConfig(elements=600))


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _angles(fem):
    return _tri_angles(fem.nodes[fem.elements])


def _tri_angles(p):
    out = []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u, v = p[:, b] - p[:, a], p[:, c] - p[:, a]
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.stack(out, 1)


def test_facets_are_unions_of_elements(fem, landmarks):
    pos, tri = landmarks
    p = pos[tri]
    facet_area = 0.5 * np.abs(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
    got = np.bincount(fem.facet, weights=fem.area, minlength=len(tri))
    np.testing.assert_allclose(got, facet_area, rtol=1e-9)
    assert np.isclose(fem.area.sum(), 1.0)  # the unit square
    # every element's centroid lies in the facet it is labelled with
    cen = fem.nodes[fem.elements].mean(axis=1)
    assert (Delaunay(pos).find_simplex(cen) == fem.facet).mean() > 0.999


def test_size_quality_and_node_roles(fem, landmarks):
    pos, tri = landmarks
    assert 500 <= len(fem.elements) <= 1200
    # quality elements except next to small input angles (where no mesher without boundary nodes can do better)
    small = _angles(fem).min(axis=1)
    assert (small < 29.9).mean() < 0.03 and small.min() > 0.5 * _tri_angles(pos[tri]).min()
    np.testing.assert_array_equal(fem.nodes[:len(pos)], pos)
    np.testing.assert_array_equal(fem.landmark[:len(pos)], np.arange(len(pos)))
    on = fem.edge >= 0
    assert on.sum() > 3 * len(fem.edges)  # edges are subdivided
    a, b = pos[fem.edges[fem.edge[on], 0]], pos[fem.edges[fem.edge[on], 1]]
    np.testing.assert_allclose(a + fem.edge_t[on, None] * (b - a), fem.nodes[on], atol=1e-12)
    assert ((fem.edge_t[on] > 0) & (fem.edge_t[on] < 1)).all()
    # counter-clockwise elements, more elements with a larger target
    assert (_cross(fem.nodes[fem.elements[:, 1]] - fem.nodes[fem.elements[:, 0]],
                   fem.nodes[fem.elements[:, 2]] - fem.nodes[fem.elements[:, 0]]) > 0).all()
    assert len(triangulate(pos, tri, FEMConfig(elements=2400)).elements) > 3 * len(fem.elements)


def test_energy_of_linear_functions_is_exact(fem):
    a = np.array([[2.0, -1.0], [0.5, 3.0]])  # two linear functions u = x @ a
    u = fem.nodes @ a
    assert np.isclose(dirichlet_energy(fem, u), (a ** 2).sum() * fem.area.sum())
    K = fem.stiffness()
    np.testing.assert_allclose(np.asarray(K.sum(axis=1)).ravel(), 0, atol=1e-9)
    assert np.isclose((u * (K @ u)).sum(), dirichlet_energy(fem, u))


def test_harmonic_extension_reproduces_linear_and_minimises(fem):
    u = fem.nodes @ np.array([1.0, -2.0]) + 0.5
    known = fem.boundary
    garbage = np.where(known, u, 123.0)
    h = harmonic_extension(fem, garbage)
    np.testing.assert_allclose(h, u, atol=1e-9)  # P1 reproduces linear functions
    # with non-linear boundary data it has the least energy among extensions
    v = np.sin(3 * fem.nodes[:, 0]) * np.cos(2 * fem.nodes[:, 1])
    hv = harmonic_extension(fem, v)
    np.testing.assert_array_equal(hv[known], v[known])
    rng = np.random.default_rng(0)
    for _ in range(3):
        w = hv + np.where(known, 0, 0.01 * rng.standard_normal(len(hv)))
        assert dirichlet_energy(fem, w) > dirichlet_energy(fem, hv)


def test_locate_and_interpolate(fem):
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, (500, 2))
    el, bc = fem.locate(x)
    assert (bc > -1e-9).all()
    np.testing.assert_allclose((bc[:, :, None] * fem.nodes[fem.elements[el]]).sum(1), x, atol=1e-12)
    f = fem.nodes @ np.array([[1.0, 2.0, -1.0], [0.0, 1.0, 4.0]])
    np.testing.assert_allclose(fem.interpolate(f, x), x @ np.array([[1.0, 2.0, -1.0], [0.0, 1.0, 4.0]]), atol=1e-12)
    with pytest.raises(InputError, match="outside the exploration space"):
        fem.locate(np.array([[1.5, 0.5]]))
    _, bc = fem.locate(np.array([[1.5, 0.5]]), clamp=True)
    assert (bc >= 0).all() and np.isclose(bc.sum(), 1)


def test_a_facet_meshes_the_same_whatever_else_changes(landmarks):
    """A facet's mesh depends on its corners and the element area only: a landmark added far
    from it, or the landmarks renumbered, leave its nodes and elements bit for bit."""
    pos, tri = landmarks
    area = 1.0 / 600
    a = triangulate(pos, tri, FEMConfig(elements=600), area=area)
    more = np.vstack([pos, [[1.6, 0.5]]])  # outside the square, beside its right side
    b = triangulate(more, Delaunay(more).simplices, FEMConfig(elements=600), area=area)
    perm = np.random.default_rng(0).permutation(len(pos))  # landmark i becomes inv[i]
    inv = np.argsort(perm)
    c = triangulate(pos[perm], inv[tri], FEMConfig(elements=600), area=area)

    def facets(fem, p, t):
        return {frozenset(map(tuple, p[row])): sorted(map(tuple, fem.nodes[fem.elements[fem.facet == f]]
                                                          .reshape(-1, 6).tolist()))
                for f, row in enumerate(t)}

    fa = facets(a, pos, tri)
    fb = facets(b, more, Delaunay(more).simplices)
    fc = facets(c, pos[perm], inv[tri])
    kept = [k for k in fa if k in fb]
    assert 0 < len(kept) < len(fa)  # the new landmark changed some facets, not all
    for k in kept:
        assert fa[k] == fb[k]
    assert fa == fc


def _ring(corners, counts):
    """A counter-clockwise ring of nodes: corners (3, 2), counts[k] segments on side k."""
    out = []
    for k in range(3):
        a, b = corners[k], corners[(k + 1) % 3]
        t = np.arange(counts[k]) / counts[k]
        out.append(a + t[:, None] * (b - a))
    return np.concatenate(out)


def test_polygon_mesher_keeps_the_ring_and_tiles_the_polygon():
    corners = np.array([[0.1, 0.2], [1.3, 0.35], [0.5, 1.1]])
    ring = _ring(corners, (12, 10, 9))
    area = 0.5 * abs(_cross(corners[1] - corners[0], corners[2] - corners[0]))
    v, el = mesh_convex_polygon(ring, area / 150)
    np.testing.assert_array_equal(v[:len(ring)], ring)  # the boundary first, bit for bit
    p = v[el]
    a = 0.5 * _cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (a > 0).all() and np.isclose(a.sum(), area, rtol=1e-12)  # counter-clockwise, no overlap or gap
    assert 100 <= len(el) <= 250
    # every boundary segment is an element edge, in the ring's direction, and no node is added on it
    edges = {tuple(e) for t in el for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    R = len(ring)
    assert all((k, (k + 1) % R) in edges for k in range(R))
    tri = Delaunay(corners)
    inner = v[R:]
    assert (tri.find_simplex(inner) == 0).all()
    d = np.min([np.abs(_cross(corners[(k + 1) % 3] - corners[k], inner - corners[k]))
                / np.linalg.norm(corners[(k + 1) % 3] - corners[k]) for k in range(3)], axis=0)
    assert d.min() > 0.1 * np.sqrt(area / 150)
    ang = min_angles(p)
    assert ang.min() > 20 and (ang < 29.9).mean() < 0.03  # no corner sharper than 30 degrees here
    # deterministic, and at least min_elements for a small polygon
    v2, el2 = mesh_convex_polygon(ring.copy(), area / 150)
    np.testing.assert_array_equal(v, v2)
    np.testing.assert_array_equal(el, el2)
    _, few = mesh_convex_polygon(_ring(corners, (1, 1, 1)), area / 6, min_elements=6)
    assert len(few) >= 6
    with pytest.raises(ValueError, match="counter-clockwise"):
        mesh_convex_polygon(ring[::-1], area / 150)


# -- the element count at 100 landmarks (issue 37) ---------------------------------------------


def _jittered_grid(m=8, seed=5):
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.linspace(0, 1, m), np.linspace(0, 1, m)), -1).reshape(-1, 2)
    inner = (g.min(1) > 0) & (g.max(1) < 1)
    g[inner] += rng.uniform(-0.03, 0.03, (inner.sum(), 2))
    return g, Delaunay(g).simplices


def _free_nodes_per_facet(fem, n_facets):
    """By brute force: the nodes of each facet's elements that are not on its boundary."""
    return [len(set(np.unique(fem.elements[fem.facet == f])) - set(np.flatnonzero(fem.boundary)))
            for f in range(n_facets)]


def test_the_element_count_grows_with_the_facets():
    cfg = FEMConfig(elements=2400)  # 30 elements per facet by default
    assert cfg.facet_elements == 30
    assert element_count(10, cfg) == 2400 and element_count(180, cfg) == 30 * 180
    assert element_count(180, FEMConfig(elements=2400, facet_elements=0)) == 2400
    pos, tri = _jittered_grid()  # 98 facets over the unit square
    small = FEMConfig(elements=200)
    assert element_area(pos, tri, small) == pytest.approx(1.0 / (30 * len(tri)))
    fem = triangulate(pos, tri, small)
    assert 0.9 * 30 * len(tri) <= len(fem.elements) <= 1.3 * 30 * len(tri)
    alone = triangulate(pos, tri, FEMConfig(elements=200, facet_elements=0))
    assert len(alone.elements) < 0.3 * len(fem.elements)
    # the fewest free nodes of a facet, as the fem stage's summary records it
    for m in (fem, alone):
        assert min_facet_free_nodes(m, len(tri)) == min(_free_nodes_per_facet(m, len(tri)))
    assert min_facet_free_nodes(fem, len(tri)) >= 3 > min_facet_free_nodes(alone, len(tri))
    bare = triangulate(pos, tri, FEMConfig(elements=10, facet_elements=0, min_per_facet=1))
    assert min_facet_free_nodes(bare, len(tri)) == 0 == min(_free_nodes_per_facet(bare, len(tri)))
    # Phi's coarse level keeps the fine level's proportion of elements per facet
    c = coarse_config(FEMConfig(elements=2400, min_angle=25.0), PhiConfig(coarse_elements=800))
    assert c == FEMConfig(elements=800, min_angle=25.0, facet_elements=10)
    assert coarse_config(None, PhiConfig(coarse_elements=600)).facet_elements == 8


def test_a_facet_flat_up_to_rounding_is_refused_not_meshed():
    """Three points on a hull edge up to rounding (area ~1e-18): the FEM stage refuses it at
    once, where the mesher's lattice for it would have asked for tens of GB."""
    a, b = np.array([-0.5014605110834202, -0.036907293117196316]), np.array([-0.4698686756457766, -0.1869676502555691])
    pos = np.array([a, b, a + 0.3 * (b - a), [0.0, 0.0]])
    assert 0 < abs(_cross(pos[1] - pos[0], pos[2] - pos[0])) < 1e-15
    with pytest.raises(InputError, match="zero area"):
        triangulate(pos, np.array([[0, 2, 3], [2, 1, 3], [0, 1, 2]]), FEMConfig(elements=200))
