"""Latent geodesics between landmarks (paper section 4.1, supplement A.4).

A path from z_a to z_b is a polyline z_0 = z_a, ..., z_K = z_b in latent space. Its discrete
Dirichlet energy in the generator's output space is

    E = K * sum_k mean_i ||G(z_{k+1})_i - G(z_k)_i||^2

(the K factor makes E the Riemann sum of the continuous energy, so paths with different node
counts compare; the mean over the N points makes it independent of N). The straight line is
the initial path; interior nodes are optimised with Adam and the polyline is resampled to
twice the nodes on a schedule (8 -> 16 -> 32 -> 64 in the paper). All paths are optimised in
one batch. A returned geodesic is never worse than the straight line it started from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.generators.base import Generator, decode, template_subset


@dataclass
class GeodesicConfig:
    # CPU defaults: 8 -> 16 nodes in 200 steps (the paper: 8 -> 64 in 500); measured on the
    # real chairs, see docs/landmarks.md
    init_nodes: int = 8
    max_nodes: int = 16  # paper: 64
    subdivide_every: int = 100  # paper: 100
    iterations: int = 200  # total; the last level runs until the end
    lr: float = 0.01
    # template points decoded per iteration (a fresh random subset each time; 0: all). The
    # energy is a mean over points, so a subset estimates it at a fraction of the cost; the
    # returned energies always use every point.
    template_points: int = 256
    seed: int = 0

    @classmethod
    def paper(cls) -> "GeodesicConfig":
        return cls(init_nodes=8, max_nodes=64, subdivide_every=100, iterations=500, template_points=0)


@dataclass
class GeodesicResult:
    nodes: torch.Tensor  # (E, K+1, *latent_shape)
    energy: np.ndarray  # (E,) energy of the returned path
    linear_energy: np.ndarray  # (E,) energy of the straight line at the same resolution

    @property
    def ratio(self) -> np.ndarray:
        return self.energy / np.maximum(self.linear_energy, 1e-30)


def linear_path(z_a: torch.Tensor, z_b: torch.Tensor, n_nodes: int) -> torch.Tensor:
    """(E, *S), (E, *S) -> (E, n_nodes, *S) evenly spaced nodes on the straight line."""
    t = torch.linspace(0, 1, n_nodes, dtype=z_a.dtype, device=z_a.device)
    t = t.view(1, n_nodes, *([1] * (z_a.dim() - 1)))
    return z_a[:, None] * (1 - t) + z_b[:, None] * t


def polyline_at(nodes: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """(E, K, *S) polylines (nodes at parameters 0, 1/(K-1), ..., 1) -> (E, n, *S) points at the
    (n,) parameters u in [0, 1], piecewise-linear."""
    K = nodes.shape[1]
    t = u.to(nodes.device, torch.float64) * (K - 1)
    i0 = t.floor().long().clamp(0, K - 2)
    w = (t - i0.double()).to(nodes.dtype).view(1, len(u), *([1] * (nodes.dim() - 2)))
    return nodes[:, i0] * (1 - w) + nodes[:, i0 + 1] * w


def resample_polyline(nodes: torch.Tensor, n_nodes: int) -> torch.Tensor:
    """(E, K, *S) polylines -> (E, n_nodes, *S), piecewise-linear at uniform parameter."""
    return polyline_at(nodes, torch.linspace(0, 1, n_nodes, dtype=torch.float64))


def path_energy(generator: Generator, nodes: torch.Tensor, chunk: int = 256,
                template_idx: torch.Tensor | None = None) -> torch.Tensor:
    """(E, K+1, *S) polylines -> (E,) discrete Dirichlet energy (see module docstring).

    template_idx: optional (k,) template subset to decode (an estimate of the energy)."""
    E, K1 = nodes.shape[:2]
    kw = {} if template_idx is None else {"template_idx": template_idx}
    pts = decode(generator, nodes.reshape(E * K1, *nodes.shape[2:]), chunk, **kw)
    pts = pts.view(E, K1, -1, 3)
    seg = (pts[:, 1:] - pts[:, :-1]).square().sum(-1).mean(-1)  # (E, K)
    return (K1 - 1) * seg.sum(dim=1)


def optimize_geodesics(generator: Generator, z_a: torch.Tensor, z_b: torch.Tensor, config: GeodesicConfig | None = None,
                       progress: bool = True) -> GeodesicResult:
    """Geodesic polylines between (E, *S) start and end latents, optimised on the generator's
    device (latents elsewhere are moved there; the nodes are returned there)."""
    cfg = config or GeodesicConfig()
    dev = getattr(generator, "device", None)
    if dev is not None:
        z_a, z_b = z_a.to(dev), z_b.to(dev)
    n = cfg.init_nodes
    nodes = linear_path(z_a, z_b, n)
    inner = nodes[:, 1:-1].clone().requires_grad_(True)
    opt = torch.optim.Adam([inner], lr=cfg.lr)
    ends = (nodes[:, :1], nodes[:, -1:])
    bar = tqdm(range(cfg.iterations), desc=f"geodesics ({z_a.shape[0]} paths)", disable=not progress, leave=False)
    rng = torch.Generator().manual_seed(cfg.seed)
    for it in bar:
        if it > 0 and it % cfg.subdivide_every == 0 and n < cfg.max_nodes:
            n = min(2 * n, cfg.max_nodes)
            full = torch.cat([ends[0], inner.detach(), ends[1]], dim=1)
            inner = resample_polyline(full, n)[:, 1:-1].clone().requires_grad_(True)
            opt = torch.optim.Adam([inner], lr=cfg.lr)
        idx = template_subset(generator, cfg.template_points, rng)
        e = path_energy(generator, torch.cat([ends[0], inner, ends[1]], dim=1), template_idx=idx)
        opt.zero_grad(set_to_none=True)
        e.sum().backward()
        opt.step()
    with torch.no_grad():
        geo = torch.cat([ends[0], inner.detach(), ends[1]], dim=1)
        lin = linear_path(z_a, z_b, geo.shape[1])
        e_geo, e_lin = path_energy(generator, geo), path_energy(generator, lin)
        worse = e_geo > e_lin  # never return a path worse than the line it started from
        geo[worse] = lin[worse]
        e_geo = torch.where(worse, e_lin, e_geo)
    return GeodesicResult(geo, e_geo.cpu().numpy(), e_lin.cpu().numpy())
