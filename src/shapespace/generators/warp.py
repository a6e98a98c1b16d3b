"""A reparametrised generator G o f: the same shapes on a curved latent space (a control).

f is a smooth, invertible, nonlinear map of the latent space. It acts in the d-dimensional
subspace where G's shapes vary (the top principal directions of G's fitted latent prior,
``SphereTemplateGenerator.set_latent_prior``; all C directions for a generator without one), in
whitened coordinates u = diag(sigma)^-1 E^T (z - mu), as k additive coupling layers, each after a
fixed random rotation R_j:

    u <- R_j u;   u = (u1, u2);   u2 <- u2 + alpha tanh(beta M_j u1 + c_j),

and z' = z + E diag(sigma) (u' - u). An additive coupling is invertible whatever its inner
function (u2 = u2' - alpha tanh(beta M_j u1' + c_j), u1 = u1'), so the inverse is exact and
closed-form (``LatentWarp.inverse``), and f is smooth with a smooth inverse. ``alpha`` is the
bend in units of one standard deviation of the shapes' latents: a straight line of G o f's
latent space is a curved one of G's. G o f has exactly G's shapes (``G o f (f^-1(z)) = G(z)``);
geodesics and Phi are defined by the shapes, so the exploration-space method should be nearly
invariant to f, while straight latent paths get worse: the control of
``shapespace eval --control warp``.

``WarpedGenerator`` satisfies the generator contract (``generators.base.Generator``); f acts on
the last latent axis (global (B, C) or per-point (B, N, C) latents). Its weights are buffers, so
they are part of ``state_dict`` and of a space's generator hash.

Shapes: B latents, C latent width, d warped directions (h = d // 2), k couplings.
"""

from __future__ import annotations

import torch
from torch import nn

from shapespace.generators.base import Generator

__all__ = ["LatentWarp", "WarpedGenerator", "prior_subspace", "warp_generator"]


def prior_subspace(generator: Generator, max_dim: int = 16, rel: float = 0.01
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(mu (C,), E (C, d), sigma (d,)): the principal directions of G's fitted latent prior with
    a variance above ``rel`` times the largest (at most ``max_dim``, at least 2); without a
    fitted prior, every direction with G's ``latent_std`` (or 1)."""
    C = int(generator.latent_shape[-1])
    L = getattr(generator, "latent_scale_tril", None)
    if L is None:
        std = float(getattr(generator, "latent_std", 1.0))
        return torch.zeros(C), torch.eye(C), torch.full((C,), std)
    ev, vec = torch.linalg.eigh((L @ L.T).double().cpu())
    ev, vec = ev.flip(0), vec.flip(1)
    d = int(min(max_dim, max(2, (ev > rel * ev[0]).sum())))
    return generator.latent_loc.double().cpu(), vec[:, :d], ev[:d].clamp_min(1e-12).sqrt()


class LatentWarp(nn.Module):
    """f on (..., C) latents (see the module docstring): center mu (C,), orthonormal basis E
    (C, d), scales sigma (d,); k couplings of bend ``alpha`` and steepness ``beta``, drawn from
    ``seed``."""

    def __init__(self, center: torch.Tensor, basis: torch.Tensor, scale: torch.Tensor, couplings: int = 3,
                 alpha: float = 1.0, beta: float = 1.5, seed: int = 0):
        super().__init__()
        d = basis.shape[1]
        if d < 2:
            raise ValueError("the warp needs at least 2 directions")
        h = d // 2
        g = torch.Generator().manual_seed(int(seed))
        R = torch.stack([torch.linalg.qr(torch.randn(d, d, generator=g, dtype=torch.float64))[0]
                         for _ in range(couplings)])
        M = torch.randn(couplings, d - h, h, generator=g, dtype=torch.float64) / h ** 0.5
        c = torch.randn(couplings, d - h, generator=g, dtype=torch.float64)
        for name, t in (("center", center), ("basis", basis), ("scale", scale), ("R", R), ("M", M), ("c", c)):
            self.register_buffer(name, torch.as_tensor(t, dtype=torch.float64).contiguous())
        self.register_buffer("alpha", torch.tensor(float(alpha), dtype=torch.float64))
        self.register_buffer("beta", torch.tensor(float(beta), dtype=torch.float64))
        self.h = h

    def _coords(self, z: torch.Tensor) -> torch.Tensor:
        return ((z - self.center.to(z.dtype)) @ self.basis.to(z.dtype)) / self.scale.to(z.dtype)

    def _lift(self, z: torch.Tensor, u0: torch.Tensor, u1: torch.Tensor) -> torch.Tensor:
        return z + ((u1 - u0) * self.scale.to(z.dtype)) @ self.basis.T.to(z.dtype)

    def _inner(self, j: int, u1: torch.Tensor) -> torch.Tensor:
        dt = u1.dtype
        return self.alpha.to(dt) * torch.tanh(self.beta.to(dt) * (u1 @ self.M[j].T.to(dt)) + self.c[j].to(dt))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        u0 = self._coords(z)
        u = u0
        for j in range(len(self.R)):
            u = u @ self.R[j].T.to(z.dtype)
            u = torch.cat([u[..., :self.h], u[..., self.h:] + self._inner(j, u[..., :self.h])], dim=-1)
        return self._lift(z, u0, u)

    @torch.no_grad()
    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        """f^-1(y), exact (the couplings undone in reverse order), computed in float64."""
        y64 = y.double()
        u1 = self._coords(y64)
        u = u1
        for j in reversed(range(len(self.R))):
            u = torch.cat([u[..., :self.h], u[..., self.h:] - self._inner(j, u[..., :self.h])], dim=-1)
            u = u @ self.R[j]
        return self._lift(y64, u1, u).to(y.dtype)


class WarpedGenerator(nn.Module):
    """G o f: ``forward(z) = G(f(z))``; ``sample_latent`` draws f^-1 of G's prior samples (the
    same shapes). Decodes template subsets exactly as G does (``decodes_subsets``)."""

    kind = "warped"
    decodes_subsets = True

    def __init__(self, generator: Generator, warp: LatentWarp):
        super().__init__()
        self.base = generator
        self.warp = warp

    @property
    def n_points(self) -> int:
        return int(self.base.n_points)

    @property
    def latent_shape(self) -> tuple[int, ...]:
        return tuple(self.base.latent_shape)

    @property
    def device(self) -> torch.device:
        return self.base.device

    @property
    def template(self) -> torch.Tensor:  # for pictures colored by template index
        return self.base.template

    def forward(self, z: torch.Tensor, template_idx: torch.Tensor | None = None) -> torch.Tensor:
        y = self.warp(z)
        return self.base(y) if template_idx is None else self.base(y, template_idx=template_idx)

    def sample_latent(self, n: int, seed: int | None = None) -> torch.Tensor:
        return self.warp.inverse(self.base.sample_latent(n, seed))

    def from_base(self, z: torch.Tensor) -> torch.Tensor:
        """Latents of G -> the latents of G o f with the same shapes: f^-1(z)."""
        return self.warp.inverse(z)

    def to_base(self, z: torch.Tensor) -> torch.Tensor:
        """Latents of G o f -> G's: f(z)."""
        with torch.no_grad():
            return self.warp(z)


def warp_generator(generator: Generator, couplings: int = 3, alpha: float = 1.0, beta: float = 1.5,
                   seed: int = 0) -> WarpedGenerator:
    """G o f with a ``LatentWarp`` in G's prior subspace (``prior_subspace``), on G's device."""
    mu, E, sigma = prior_subspace(generator)
    w = LatentWarp(mu, E, sigma, couplings, alpha, beta, seed).to(generator.device)
    return WarpedGenerator(generator, w).eval()
