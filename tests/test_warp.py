"""The warped generator G o f of the evaluation's control (``generators.warp``)."""

import numpy as np
import torch

from shapespace.generators import load_generator
from shapespace.generators.base import check_generator, template_subset
from shapespace.generators.warp import LatentWarp, WarpedGenerator, prior_subspace, warp_generator
from shapespace.landmarks.geodesics import linear_path, path_energy
from shapespace.space.storage.inputs import generator_hash


def test_warp_is_smooth_invertible_and_nonlinear():
    mu, E, sigma = torch.zeros(6), torch.eye(6)[:, :4], torch.ones(4)
    f = LatentWarp(mu, E, sigma, couplings=3, alpha=1.0, beta=3.0, seed=1).double()
    z = torch.randn(50, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(f.inverse(f(z)), z, rtol=0, atol=1e-10)
    torch.testing.assert_close(f(f.inverse(z)), z, rtol=0, atol=1e-10)
    assert torch.equal(f(z)[:, 4:], z[:, 4:])  # outside the warped subspace f is the identity
    # nonlinear: images of straight segments (length 0.5, about a std) leave their chords
    t = torch.linspace(0, 1, 21, dtype=torch.float64)[:, None]
    devs = []
    for i in range(0, 40, 2):
        b = z[i] + 0.5 * (z[i + 1] - z[i]) / (z[i + 1] - z[i]).norm()
        img = f(z[i] * (1 - t) + b * t)
        chord = img[0] * (1 - t) + img[-1] * t
        devs.append(float((img - chord).norm(dim=1).max() / (img[-1] - img[0]).norm()))
    assert max(devs) > 0.1 and np.median(devs) > 0.02, devs
    # smooth with an invertible Jacobian everywhere it is evaluated
    J = torch.func.vmap(torch.func.jacrev(f))(z[:10])
    assert torch.linalg.svdvals(J).min() > 1e-3


def test_warped_generator_has_the_same_shapes_and_curved_straight_paths():
    G = load_generator("chair")
    for p in G.parameters():
        p.requires_grad_(False)
    mu, E, sigma = prior_subspace(G)
    assert E.shape[1] >= 2 and torch.allclose(E.T @ E, torch.eye(E.shape[1], dtype=E.dtype), atol=1e-8)
    Gw = warp_generator(G, couplings=3, alpha=1.0, beta=3.0)
    check_generator(Gw)
    assert isinstance(Gw, WarpedGenerator) and Gw.latent_shape == G.latent_shape and Gw.n_points == G.n_points
    z = G.sample_latent(4, seed=5)
    w = Gw.from_base(z)
    with torch.no_grad():
        torch.testing.assert_close(Gw(w), G(z), rtol=0, atol=1e-5)  # G o f (f^-1 z) = G(z)
        idx = template_subset(Gw, 64, torch.Generator().manual_seed(0))
        assert idx is not None
        torch.testing.assert_close(Gw(w, template_idx=idx), G(z)[:, idx], rtol=0, atol=1e-5)
        # straight latent paths between the same shapes cost more under the warp
        e_g = path_energy(G, linear_path(z[:2], z[2:], 9))
        e_w = path_energy(Gw, linear_path(w[:2], w[2:], 9))
    assert (e_w > e_g).all()
    assert Gw.sample_latent(3, seed=0).shape == (3,) + tuple(G.latent_shape)
    # the warp is part of the weights: a space built with G o f is not taken for one built with G
    assert generator_hash(Gw) != generator_hash(G)
    assert any(k.startswith("warp.") for k in Gw.state_dict())
