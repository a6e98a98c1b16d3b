"""Latent geodesics between landmarks (paper section 4.1, supplement A.4).

A path from z_a to z_b is a polyline z_0 = z_a, ..., z_K = z_b in latent space. Its discrete
Dirichlet energy in the generator's output space is

    E = K * sum_k mean_i ||G(z_{k+1})_i - G(z_k)_i||^2

(the K factor makes E the Riemann sum of the continuous energy, so paths with different node
counts compare; the mean over the N points makes it independent of N). The straight line is
the initial path, and the polyline is refined coarse to fine: its nodes double (8 -> 16 -> 32
-> 64 in the paper) after each level. Two optimisers of the interior nodes:

- ``"lbfgs"`` (default): on each level, batched L-BFGS (``shapespace.optim``) on the *exact*
  energy (every template point), one problem per edge with its own step size and stopping test
  (relative decrease below ``tol`` over ``patience`` iterations, or ``iterations`` per level),
  preconditioned by the inverse of the polyline's second-difference matrix (the energy's
  Hessian is that matrix times the generator's latent metric). The end clouds are decoded once;
  an edge that has stopped is not decoded again; gradients are pulled back ``chunk`` latents at
  a time, so memory does not grow with the number of edges;
- ``"adam"`` (the paper's): Adam on a fresh random template subset per step, the polyline
  resampled every ``subdivide_every`` steps, ``iterations`` steps in all.

All paths are optimised in one batch. A returned geodesic is never worse than the straight
line it started from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.generators.base import Generator, decode, template_subset
from shapespace.generators.metric import latent_metric, metric_inverse
from shapespace.optim import LBFGSConfig, minimize_groups
from shapespace.store.schema import MAX_ITERATIONS, MAX_POINTS, MAX_SEED, check_fields, option

GEODESIC_METHODS = ("lbfgs", "adam")


@dataclass
class GeodesicConfig:
    # CPU defaults: 8 -> 16 nodes (the paper: 8 -> 64 by Adam in 500 steps); measured on the
    # real chairs, see docs/landmarks.md
    method: str = option("lbfgs", choices=GEODESIC_METHODS, help="geodesic optimizer (adam: the paper's)")
    # a polyline's nodes are optimised together, each a latent: 1024 is 16 times the paper's 64
    init_nodes: int = option(8, lo=2, hi=1024, help="polyline nodes of every edge's geodesic at first")
    max_nodes: int = option(16, lo=2, hi=1024, help="polyline nodes at the end")
    # lbfgs: the iteration budget of each level (every edge stops by itself before, see tol);
    # adam: the steps in all, the polyline doubling every `subdivide_every` steps
    iterations: int = option(40, lo=0, hi=MAX_ITERATIONS, help="geodesic iterations (lbfgs: per level)")
    tol: float = option(2e-3, lo=0, hi=1, help="lbfgs: an edge stops when its energy fell by less than this (relative)")
    patience: int = option(3, lo=1, hi=1000, help="lbfgs: ... over this many iterations")
    chunk: int = option(32, lo=1, hi=4096, help="lbfgs: latents decoded with a graph at once (bounds the memory)")
    # lbfgs: precondition by the generator's latent metric at the edge's ends, damped by this
    # share of its mean eigenvalue (0: the second-difference matrix alone)
    metric_damping: float = option(1e-2, lo=0, hi=1e6, help="lbfgs: damping of the latent-metric preconditioner")
    subdivide_every: int = option(100, lo=1, hi=MAX_ITERATIONS, help="adam: steps between polyline doublings")
    lr: float = option(0.01, lo=0, hi=10, above=True, help="adam: step")
    # adam: a fresh random subset each time (0: all). Subsets are exact (G(z, idx) ==
    # G(z)[:, idx]); the returned energies always use every point.
    template_points: int = option(256, lo=0, hi=MAX_POINTS, help="adam: template points decoded per step (0: all)")
    # lbfgs: one fixed random subset of the template (a deterministic objective, as L-BFGS
    # needs; 0: all). A pointwise generator decodes 512 of 2048 at about a quarter of the cost;
    # the returned energies use every point.
    fixed_points: int = option(512, lo=0, hi=MAX_POINTS, help="lbfgs: template points the energy is optimised over")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the template subsets")

    def __post_init__(self):
        check_fields(self)
        if self.init_nodes > self.max_nodes:
            raise ValueError(f"Geodesic init_nodes ({self.init_nodes}) must be at most max_nodes ({self.max_nodes})")

    @classmethod
    def paper(cls) -> "GeodesicConfig":
        return cls(method="adam", init_nodes=8, max_nodes=64, subdivide_every=100, iterations=500, template_points=0)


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


def path_energy(generator: Generator, nodes: torch.Tensor, chunk: int = 32,
                template_idx: torch.Tensor | None = None) -> torch.Tensor:
    """(E, K+1, *S) polylines -> (E,) discrete Dirichlet energy (see module docstring). Decoded
    ``chunk`` latents at a time: 256 at once (16 edges of 16 nodes) is 268 MB per (B, N, W) activation.

    template_idx: optional (k,) template subset to decode (an estimate of the energy)."""
    E, K1 = nodes.shape[:2]
    kw = {} if template_idx is None else {"template_idx": template_idx}
    pts = decode(generator, nodes.reshape(E * K1, *nodes.shape[2:]), chunk, **kw)
    pts = pts.view(E, K1, -1, 3)
    seg = (pts[:, 1:] - pts[:, :-1]).square().sum(-1).mean(-1)  # (E, K)
    return (K1 - 1) * seg.sum(dim=1)


class _InnerEnergy:
    """The energies of E polylines with fixed ends as a function of their interior nodes, for
    ``minimize_groups``: rows are the (n - 2) interior nodes of each edge, edge-major."""

    def __init__(self, generator: Generator, y_a: torch.Tensor, y_b: torch.Tensor, n: int, latent_shape, chunk: int,
                 M_inv: torch.Tensor | None = None, idx: torch.Tensor | None = None):
        self.G, self.y_a, self.y_b, self.n, self.shape = generator, y_a, y_b, n, tuple(latent_shape)
        self.kw = {} if idx is None else {"template_idx": idx}  # y_a, y_b: the same subset's points
        self.M_inv = M_inv  # (E, D, D) per-edge inverse latent metric, or None
        self.per_chunk = max(1, chunk // max(n - 2, 1))  # edges per decoded chunk
        m = n - 2
        T = 2 * torch.eye(m, dtype=torch.float64) - torch.diag(torch.ones(m - 1, dtype=torch.float64), 1) \
            - torch.diag(torch.ones(m - 1, dtype=torch.float64), -1)
        self.T_inv = torch.linalg.inv(T)  # the second-difference matrix of a polyline with fixed ends

    def precond(self, v: torch.Tensor) -> torch.Tensor:
        m = self.n - 2
        w = torch.einsum("ij,ejd->eid", self.T_inv, v.view(-1, m, v.shape[1]))
        if self.M_inv is not None:
            w = w @ self.M_inv
        return w.reshape(v.shape)

    def __call__(self, x: torch.Tensor, active: torch.Tensor, need_grad: bool):
        m, E = self.n - 2, self.y_a.shape[0]
        xv = x.view(E, m, -1)
        f = torch.zeros(E, dtype=torch.float64)
        g = torch.zeros_like(x).view(E, m, -1) if need_grad else None
        dev = self.y_a.device
        for s in range(0, len(active), self.per_chunk):
            ed = active[s:s + self.per_chunk]
            z = xv[ed].to(dev, self.y_a.dtype).reshape(len(ed) * m, *self.shape)
            with torch.set_grad_enabled(need_grad):
                if need_grad:
                    z.requires_grad_(True)
                pts = self.G(z, **self.kw).view(len(ed), m, -1, 3)
                pts = torch.cat([self.y_a[ed.to(dev)][:, None], pts, self.y_b[ed.to(dev)][:, None]], dim=1)
                e = (self.n - 1) * (pts[:, 1:] - pts[:, :-1]).square().sum(-1).mean(-1).sum(1)
                if need_grad:
                    (gz,) = torch.autograd.grad(e.sum(), z)
                    g[ed] = gz.reshape(len(ed), m, -1).double().cpu()
            f[ed] = e.detach().double().cpu()
        return f, (g.view(x.shape) if need_grad else None)


def _lbfgs_geodesics(generator: Generator, z_a: torch.Tensor, z_b: torch.Tensor, cfg: GeodesicConfig,
                     progress: bool, metrics: tuple[torch.Tensor, torch.Tensor] | None) -> torch.Tensor:
    """(E, n, *S) polylines by batched L-BFGS, level by level, on the energy over one fixed
    template subset (``cfg.fixed_points``; all points when 0 or the generator decodes no
    subsets). A pointwise generator's subset decodes keep subset-sized graphs, so as many more
    latents are decoded at once within the same memory."""
    E, shape = z_a.shape[0], tuple(z_a.shape[1:])
    idx = template_subset(generator, cfg.fixed_points, torch.Generator().manual_seed(cfg.seed))
    kw = {} if idx is None else {"template_idx": idx}
    chunk = cfg.chunk
    if idx is not None and getattr(generator, "decodes_pointwise", False):
        chunk = cfg.chunk * max(1, generator.n_points // len(idx))
    with torch.no_grad():
        y_a, y_b = decode(generator, z_a, chunk, **kw), decode(generator, z_b, chunk, **kw)
    n = max(cfg.init_nodes, 3)
    nodes = linear_path(z_a, z_b, n)
    M_inv = None
    if cfg.metric_damping > 0:  # the latent metric at both ends, averaged: Hessian ~ T (x) M
        if metrics is None:
            M = latent_metric(generator, torch.cat([z_a, z_b]))
            metrics = (M[:E], M[E:])
        M_inv = metric_inverse((metrics[0] + metrics[1]) / 2, cfg.metric_damping)
    lcfg = LBFGSConfig(iterations=cfg.iterations, tol=cfg.tol, patience=cfg.patience, fused=True)
    while True:
        en = _InnerEnergy(generator, y_a, y_b, n, shape, chunk, M_inv, idx)
        x0 = nodes[:, 1:-1].detach().double().cpu().reshape(E * (n - 2), -1)
        group = torch.arange(E).repeat_interleave(n - 2)
        r = minimize_groups(en, en.precond, x0, group, E, lcfg,
                            desc=f"geodesics ({E} paths, {n} nodes)" if progress else None)
        inner = r.x.view(E, n - 2, *shape).to(z_a.device, z_a.dtype)
        nodes = torch.cat([z_a[:, None], inner, z_b[:, None]], dim=1)
        if n >= cfg.max_nodes:
            return nodes
        n = min(2 * n, cfg.max_nodes)
        nodes = resample_polyline(nodes, n)


def optimize_geodesics(generator: Generator, z_a: torch.Tensor, z_b: torch.Tensor, config: GeodesicConfig | None = None,
                       progress: bool = True, metrics: tuple[torch.Tensor, torch.Tensor] | None = None
                       ) -> GeodesicResult:
    """Geodesic polylines between (E, *S) start and end latents, optimised on the generator's
    device (latents elsewhere are moved there; the nodes are returned there).

    metrics: optional ``latent_metric`` at z_a and at z_b ((E, C, C) each), where the caller has
    them already (the build computes each landmark's once); else computed here (lbfgs)."""
    cfg = config or GeodesicConfig()
    dev = getattr(generator, "device", None)
    if dev is not None:
        z_a, z_b = z_a.to(dev), z_b.to(dev)
    # per-point latents have N x C variables per node: L-BFGS's history would not fit; Adam
    if cfg.method == "lbfgs" and z_a.dim() == 2:
        geo = _lbfgs_geodesics(generator, z_a, z_b, cfg, progress, metrics)
        return _never_worse(generator, z_a, z_b, geo)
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
    return _never_worse(generator, z_a, z_b, torch.cat([ends[0], inner.detach(), ends[1]], dim=1))


def _never_worse(generator: Generator, z_a: torch.Tensor, z_b: torch.Tensor, geo: torch.Tensor) -> GeodesicResult:
    """The result, each path replaced by the straight line where that line is cheaper (exact
    energies on every template point)."""
    with torch.no_grad():
        geo = geo.clone()
        lin = linear_path(z_a, z_b, geo.shape[1])
        e_geo, e_lin = path_energy(generator, geo, 64), path_energy(generator, lin, 64)
        worse = e_geo > e_lin  # never return a path worse than the line it started from
        geo[worse] = lin[worse]
        e_geo = torch.where(worse, e_lin, e_geo)
    return GeodesicResult(geo, e_geo.cpu().numpy(), e_lin.cpu().numpy())
