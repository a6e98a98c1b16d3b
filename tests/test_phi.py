import numpy as np
import pytest
import torch
from scipy.spatial import Delaunay

from shapespace.generators import load_generator
from shapespace.generators.base import decode
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics
from shapespace.mapping.dirichlet import NodalEnergy, cloud_energy
from shapespace.mapping.fem import FEMConfig, harmonic_extension, triangulate
from shapespace.mapping.phi import PhiConfig, barycentric_latents, boundary_values, fit_phi


@pytest.fixture(scope="module")
def setup():
    """Four landmarks of the shipped chair generator (prior samples) on a square with a center
    point, a small FEM, geodesic polylines on every Delaunay edge."""
    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    pos = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.45, 0.55]], float)
    tri = Delaunay(pos).simplices
    fem = triangulate(pos, tri, FEMConfig(elements=160))
    z = G.sample_latent(5, seed=11)
    e = fem.edges
    geo = optimize_geodesics(G, z[e[:, 0]], z[e[:, 1]], GeodesicConfig(iterations=30, init_nodes=6, max_nodes=6),
                             progress=False)
    return G, pos, tri, fem, z, geo.nodes


def energy(G, fem, z):
    with torch.no_grad():
        return float((cloud_energy(fem, decode(G, z.float()).numpy()) * fem.area).sum())


def test_boundary_values_follow_landmarks_and_polylines(setup):
    G, pos, tri, fem, z, nodes = setup
    b = boundary_values(fem, z, nodes)
    lm = fem.landmark >= 0
    torch.testing.assert_close(b[lm].float(), z[fem.landmark[lm]])
    # with straight polylines the edge values are the lerp of the end latents: the baseline's
    lin = linear_path(z[fem.edges[:, 0]], z[fem.edges[:, 1]], 5)
    bl = boundary_values(fem, z, lin)
    bary = barycentric_latents(fem, pos, tri, z)
    on = fem.boundary
    torch.testing.assert_close(bl[on], bary[on], rtol=0, atol=1e-6)
    # a node on an edge halfway is the polyline's midpoint
    e0 = np.flatnonzero(fem.edge >= 0)[0]
    e, t = fem.edge[e0], fem.edge_t[e0]
    k = (nodes.shape[1] - 1) * t
    i = int(np.floor(k))
    want = nodes[e, i] * (1 - (k - i)) + nodes[e, i + 1] * (k - i)
    torch.testing.assert_close(b[e0].float(), want.float(), rtol=0, atol=1e-5)


def test_nodal_phi_lowers_the_energy_and_keeps_the_boundary(setup):
    G, pos, tri, fem, z, nodes = setup
    bnd = boundary_values(fem, z, nodes)
    harm = torch.from_numpy(harmonic_extension(fem, bnd.numpy()))
    cfg = PhiConfig(coarse_elements=0, iterations=6)
    r = fit_phi(G, fem, pos, tri, z, nodes, cfg, progress=False)
    on = torch.from_numpy(fem.boundary)
    torch.testing.assert_close(r.latents[on], bnd[on])
    assert energy(G, fem, r.latents) < energy(G, fem, harm)
    # geodesic edges and an optimised interior beat interpolating the latents barycentrically
    assert energy(G, fem, r.latents) < energy(G, fem, barycentric_latents(fem, pos, tri, z))


def test_coarse_to_fine(setup):
    G, pos, tri, fem, z, nodes = setup
    fine = triangulate(pos, tri, FEMConfig(elements=300))
    r = fit_phi(G, fine, pos, tri, z, nodes, PhiConfig(coarse_elements=160, coarse_iterations=4, iterations=1),
                FEMConfig(), progress=False)
    assert {h[2] for h in r.history} == {"coarse", "fine"}
    assert [c["level"] for c in r.convergence] == ["coarse", "fine"]
    assert r.latents.shape == (fine.n_nodes, 128) and torch.isfinite(r.latents).all()
    harm = torch.from_numpy(harmonic_extension(fine, boundary_values(fine, z, nodes).numpy()))
    assert energy(G, fine, r.latents) < energy(G, fine, harm)


def test_mlp(setup):
    G, pos, tri, fem, z, nodes = setup
    # the paper's MLP: its energy estimate falls from a random start, the boundary stays pinned
    m = fit_phi(G, fem, pos, tri, z, nodes, PhiConfig(method="mlp", mlp_iterations=30, mlp_lr=2e-3,
                                                      batch_elements=32), progress=False)
    est = [h[1] for h in m.history]
    assert np.mean(est[-2:]) < 0.5 * est[0]
    on = torch.from_numpy(fem.boundary)
    torch.testing.assert_close(m.latents[on], boundary_values(fem, z, nodes)[on])
    with pytest.raises(ValueError, match="Phi method"):
        PhiConfig(method="spline")


def test_mlp_warm_start_begins_near_the_harmonic_extension(setup):
    G, pos, tri, fem, z, nodes = setup
    harm = torch.from_numpy(harmonic_extension(fem, boundary_values(fem, z, nodes).numpy()))
    warm = fit_phi(G, fem, pos, tri, z, nodes, PhiConfig(method="mlp", mlp_iterations=0, mlp_init="harmonic",
                                                          mlp_init_steps=800), progress=False)
    cold = fit_phi(G, fem, pos, tri, z, nodes, PhiConfig(method="mlp", mlp_iterations=0), progress=False)
    e_h, e_w, e_c = energy(G, fem, harm), energy(G, fem, warm.latents), energy(G, fem, cold.latents)
    assert e_w < 1.3 * e_h < e_c


def test_phi_stops_on_relative_decrease_and_a_doubled_budget_gains_little(setup):
    """L-BFGS on the exact energy stops by its relative-decrease test (recorded per level), and
    running twice as many iterations without the test lowers the energy by less than 0.5%."""
    G, pos, tri, fem, z, nodes = setup
    small = triangulate(pos, tri, FEMConfig(elements=40))
    r = fit_phi(G, small, pos, tri, z, nodes, PhiConfig(coarse_elements=0, iterations=200), progress=False)
    (rec,) = r.convergence
    assert rec["stopped"] == "converged" and rec["relative_decrease"] < rec["tol"]
    assert rec["iterations"] < rec["max_iterations"] and rec["energy_end"] < rec["energy_start"]
    assert len(r.history) == rec["iterations"] + 1
    longer = fit_phi(G, small, pos, tri, z, nodes, PhiConfig(coarse_elements=0, iterations=2 * rec["iterations"],
                                                              tol=0.0), progress=False)
    assert longer.convergence[0]["iterations"] == 2 * rec["iterations"]
    e, e2 = energy(G, small, r.latents), energy(G, small, longer.latents)
    assert e2 <= e * (1 + 1e-9) and (e - e2) / e < 0.005


def test_phi_with_a_fixed_template_subset_is_deterministic(setup):
    G, pos, tri, fem, z, nodes = setup
    small = triangulate(pos, tri, FEMConfig(elements=40))
    cfg = PhiConfig(coarse_elements=0, iterations=3, template_points=256)
    a = fit_phi(G, small, pos, tri, z, nodes, cfg, progress=False)
    b = fit_phi(G, small, pos, tri, z, nodes, cfg, progress=False)
    assert torch.equal(a.latents, b.latents) and a.convergence[0]["template_points"] == 256


def test_nodal_energy_is_the_same_whatever_the_graph_memory_bound(setup):
    """A facet's free nodes beyond the kept-graph bound are decoded twice; the energies and
    gradients do not depend on where the bound falls, and match the energy of the clouds."""
    G, pos, tri, fem, z, nodes = setup
    z0 = torch.from_numpy(harmonic_extension(fem, boundary_values(fem, z, nodes).numpy()))
    en = NodalEnergy(G, fem, z0, None, chunk=3, fused_rows=10_000)
    x = en.x0 + 0.05 * torch.randn(en.x0.shape, generator=torch.Generator().manual_seed(0), dtype=en.x0.dtype)
    act = torch.arange(en.n_groups)
    f_all, g_all = en(x, act, True)
    assert max(len(r) for r in en.facet_rows) > 3  # the bounds below split a facet
    for rows in (0, 1, 3):
        f, g = NodalEnergy(G, fem, z0, None, chunk=3, fused_rows=rows)(x, act, True)
        torch.testing.assert_close(f, f_all, rtol=1e-6, atol=0)
        torch.testing.assert_close(g, g_all, rtol=1e-4, atol=1e-7)
    # the facets' energies move as the Dirichlet energy of the decoded clouds does (elements
    # without a free node are constant and left out)
    zz = z0.clone()
    zz[torch.from_numpy(en.free_nodes)] = x
    f0, _ = en(en.x0, act, False)
    assert float(f_all.sum() - f0.sum()) == pytest.approx(energy(G, fem, zz) - energy(G, fem, z0), rel=1e-3)
    assert (g_all.abs().sum(-1) > 0).all()
