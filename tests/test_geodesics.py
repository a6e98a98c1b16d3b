"""Latent geodesics: exact energies on known maps, never worse than the line, real detours found."""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import nn

from shapespace.generators import StyleSphereConfig, StyleSphereGenerator, metric
from shapespace.landmarks import geodesics
from shapespace.landmarks.geodesics import (
    GeodesicConfig,
    linear_path,
    optimize_geodesics,
    path_energy,
    resample_polyline,
)


class LinearG(nn.Module):
    """z (B, 2) -> (B, 4, 3) points linear in z: straight lines are geodesics."""

    n_points = 4
    device = torch.device("cpu")

    def __init__(self):
        super().__init__()
        self.A = torch.randn(2, 12, generator=torch.Generator().manual_seed(0), dtype=torch.float64)

    def forward(self, z):
        return (z @ self.A).view(-1, 4, 3)


class BumpG(nn.Module):
    """z (B, 2) -> (B, 1, 3): the plane lifted by a tall bump at the origin. Between (-1, 0) and
    (1, 0) the straight line climbs over the bump; going around it costs much less energy."""

    n_points = 1
    device = torch.device("cpu")

    def forward(self, z):
        h = 3.0 * torch.exp(-(z.square().sum(-1)) / 0.1)
        return torch.stack([z[:, 0], z[:, 1], h], dim=-1)[:, None, :]


def test_linear_path_and_resampling_are_exact():
    a, b = torch.zeros(2, 3), torch.ones(2, 3)
    p = linear_path(a, b, 5)
    assert p.shape == (2, 5, 3)
    torch.testing.assert_close(p[:, 2], torch.full((2, 3), 0.5))
    torch.testing.assert_close(resample_polyline(p, 9), linear_path(a, b, 9))


def test_energy_of_a_line_under_a_linear_map_is_its_squared_length():
    G = LinearG()
    a = torch.tensor([[0.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    chord = (G(b) - G(a)).square().sum(-1).mean()
    for k in (3, 9, 17):  # the K factor makes the energy independent of the node count
        torch.testing.assert_close(path_energy(G, linear_path(a, b, k))[0], chord)
    # and no path beats the line: optimisation returns it (never worse)
    r = optimize_geodesics(G, a, b, GeodesicConfig(iterations=50, max_nodes=8), progress=False)
    assert r.ratio[0] <= 1.0 + 1e-9 and r.ratio[0] > 0.999


def test_geodesic_goes_around_a_bump():
    G = BumpG()
    a = torch.tensor([[-1.0, 0.0], [-1.0, 0.05]])
    b = torch.tensor([[1.0, 0.0], [1.0, -0.05]])
    r = optimize_geodesics(G, a, b, GeodesicConfig(iterations=300, max_nodes=16, lr=0.02), progress=False)
    assert (r.ratio < 0.6).all(), r.ratio
    mid = r.nodes[:, r.nodes.shape[1] // 2]
    assert (mid.norm(dim=-1) > 0.3).all()  # the middle of the path left the bump
    torch.testing.assert_close(r.nodes[:, 0], a)
    torch.testing.assert_close(r.nodes[:, -1], b)
    assert math.isclose(float(r.energy[0]), float(path_energy(G, r.nodes[:1])[0]), rel_tol=1e-5)


def test_template_subsets_estimate_the_energy_of_a_sphere_generator():
    torch.manual_seed(0)
    G = StyleSphereGenerator(StyleSphereConfig(n_points=1024, width=32, style_dim=16, global_dim=32))
    z = linear_path(torch.randn(2, 128), torch.randn(2, 128), 6)
    full = path_energy(G, z)
    idx = torch.randperm(1024)[:512]
    sub = path_energy(G, z, template_idx=idx)
    assert ((sub - full).abs() < 0.25 * full).all()
    # optimising on subsets still returns exact (all-point) energies, never above the line
    r = optimize_geodesics(G, z[:, 0], z[:, -1], GeodesicConfig(iterations=20, max_nodes=8, template_points=256),
                           progress=False)
    torch.testing.assert_close(torch.tensor(r.energy), path_energy(G, r.nodes).detach(), rtol=1e-5, atol=0)
    assert (r.energy <= r.linear_energy + 1e-12).all()
    # L-BFGS on one fixed 256-point subset (the default for a pointwise generator) against all
    # points: both below the line, the subset's path nearly as good on all points
    cfg = GeodesicConfig(iterations=20, max_nodes=8)
    sub = optimize_geodesics(G, z[:, 0], z[:, -1], replace(cfg, fixed_points=256), progress=False)
    full = optimize_geodesics(G, z[:, 0], z[:, -1], replace(cfg, fixed_points=0), progress=False)
    assert (sub.energy < sub.linear_energy).all() and (full.energy < full.linear_energy).all()
    gain_sub, gain_full = sub.linear_energy - sub.energy, full.linear_energy - full.energy
    assert (gain_sub > 0.8 * gain_full).all(), (gain_sub, gain_full)


def test_lbfgs_geodesics_match_the_papers_adam_with_far_fewer_decodes():
    """The default (batched L-BFGS, exact energy) goes around the bump as well as the paper's
    Adam does in 300 steps, decoding far fewer nodes, every edge stopping by itself."""
    G = BumpG()
    a = torch.tensor([[-1.0, 0.05], [-1.0, -0.1]])
    b = torch.tensor([[1.0, -0.05], [1.0, 0.1]])
    runs = []
    real = geodesics.minimize_groups

    def spy(*args, **kw):
        r = real(*args, **kw)
        runs.append(r)
        return r

    geodesics.minimize_groups = spy
    try:
        lb = optimize_geodesics(G, a, b, GeodesicConfig(max_nodes=16), progress=False)
    finally:
        geodesics.minimize_groups = real
    adam = optimize_geodesics(G, a, b, GeodesicConfig(method="adam", iterations=300, max_nodes=16, lr=0.02),
                              progress=False)
    assert (lb.energy <= adam.energy * 1.02).all(), (lb.energy, adam.energy)
    assert (lb.ratio < 0.6).all()
    decoded = sum(r.rows_evaluated for r in runs)
    assert decoded < 0.5 * 2 * (8 * 100 + 16 * 200)  # Adam decoded every node of both paths each step
    assert all(s != "budget" for r in runs for s in r.stopped)  # every edge stopped before its budget


class ScaledG(nn.Module):
    """z (B, 2) -> (B, 4, 3): a linear map scaled by a weight a training step could change."""

    n_points = 4
    device = torch.device("cpu")

    def __init__(self):
        super().__init__()
        self.A = nn.Parameter(torch.randn(2, 12, generator=torch.Generator().manual_seed(0), dtype=torch.float64))

    def forward(self, z):
        return (z @ self.A).view(-1, 4, 3)


def test_latent_metric_is_the_pull_back_and_is_kept_until_the_weights_change():
    G = ScaledG()
    z = torch.tensor([[0.2, -0.1], [0.5, 0.3], [0.2, -0.1]], dtype=torch.float64)
    want = (G.A.detach() @ G.A.detach().T / 4).expand(3, 2, 2)  # J = A^T, N = 4 points
    calls = {"n": 0}
    real = G.forward

    def counted(x):
        calls["n"] += 1
        return real(x)

    G.forward = counted
    M = metric.latent_metric(G, z)
    torch.testing.assert_close(M, want, rtol=1e-6, atol=1e-9)
    first = calls["n"]
    assert first == 2 * 2  # the repeated latent once: y0 and one chunk of C = 2 steps, per latent
    torch.testing.assert_close(metric.latent_metric(G, z[[1, 0]]), M[[1, 0]])
    assert calls["n"] == first  # met before with these weights: not decoded again
    with torch.no_grad():
        G.A.mul_(2.0)  # an in-place update, as an optimiser step makes
    torch.testing.assert_close(metric.latent_metric(G, z), 4 * want, rtol=1e-6, atol=1e-9)
    assert calls["n"] == 2 * first
