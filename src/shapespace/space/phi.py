"""The energy-minimising map Phi from the 2D exploration space to latent space (paper 4.2, A.6).

Phi is discretised on the FEM nodes (``fem``). Boundary nodes are pinned: a landmark node takes
its landmark's latent, a node on Delaunay edge (i, j) at parameter t takes the edge's (remapped)
geodesic polyline at t. Free nodes minimise the Dirichlet energy of the point clouds G(Phi(x)),

    E = sum_f area(f) mean_i ||J_f,i||_F^2,

J_f,i the (3, 2) Jacobian on element f of the P1 interpolant of the i-th generated point (the
mean over the N template points keeps E comparable across generators and with the geodesics'
energy). Two solvers:

- ``"mlp"``, the paper's: free nodes are MLP_theta(gamma(x)), four layers on a sinusoidal
  positional encoding (L = 5), Adam at 3e-4 on minibatches of 256 elements;
- ``"nodal"`` (default): the free nodal latents themselves are the variables (inference only
  ever reads nodal values), started at the harmonic extension of the boundary latents (one
  sparse solve), optimised with Adam on all elements at once on a random template subset per
  step (E is a mean over points: the estimate is unbiased), first on a coarse FEM whose
  solution is interpolated onto the fine one.

The baseline of the paper's figure 7 (``barycentric_latents``) interpolates the three landmark
latents of each Delaunay facet barycentrically.

Shapes: V nodes, F elements, S latent shape, N template points, k template subset.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from shapespace.generators.base import Generator, decode, template_subset
from shapespace.landmarks.geodesics import polyline_at
from shapespace.space.fem import FEMConfig, FEMesh, element_energy, harmonic_extension, triangulate

log = logging.getLogger(__name__)

PHI_METHODS = ("nodal", "mlp")


@dataclass
class PhiConfig:
    method: str = "nodal"  # nodal | mlp
    template_points: int = 128  # template subset per step (0: all)
    seed: int = 0
    # nodal: a coarse level first (0 elements: fine level only), then the final FEM
    coarse_elements: int = 600
    coarse_iterations: int = 150
    iterations: int = 40
    lr: float = 0.01
    # mlp: the paper's settings; its 12-24 h of GPU training are not a CPU default
    mlp_iterations: int = 600
    mlp_lr: float = 3e-4
    mlp_width: int = 256
    mlp_layers: int = 4
    frequencies: int = 5  # L of the positional encoding
    batch_elements: int = 256
    # "random": the paper's cold start; "harmonic": first regress the MLP onto the harmonic
    # extension of the boundary latents (no generator involved, seconds), then minimise E
    mlp_init: str = "random"
    mlp_init_steps: int = 500

    def __post_init__(self):
        if self.method not in PHI_METHODS:
            raise ValueError(f"Phi method must be one of {PHI_METHODS}, not {self.method!r}")
        if self.mlp_init not in ("random", "harmonic"):
            raise ValueError(f"mlp_init must be 'random' or 'harmonic', not {self.mlp_init!r}")


@dataclass
class PhiResult:
    """latents (V, *S) nodal values of Phi; history list of (seconds, estimated energy, level)."""

    latents: torch.Tensor
    history: list = field(default_factory=list)
    seconds: float = 0.0


def boundary_values(fem: FEMesh, landmark_latents: torch.Tensor, edge_nodes: torch.Tensor) -> torch.Tensor:
    """(V, *S) latents on the boundary nodes of ``fem`` (zeros elsewhere) from landmark latents
    (n, *S) and edge polylines (E, K+1, *S) ordered like ``fem.edges``."""
    z = torch.zeros((fem.n_nodes,) + tuple(landmark_latents.shape[1:]), dtype=torch.float64)
    lm = np.flatnonzero(fem.landmark >= 0)
    z[lm] = landmark_latents[fem.landmark[lm]].double()
    nodes = torch.as_tensor(edge_nodes).double()
    for e in np.unique(fem.edge[fem.edge >= 0]):
        m = np.flatnonzero(fem.edge == e)
        z[m] = polyline_at(nodes[e:e + 1], torch.from_numpy(fem.edge_t[m]))[0]
    return z


def barycentric_latents(fem: FEMesh, positions: np.ndarray, triangles: np.ndarray,
                        landmark_latents: torch.Tensor) -> torch.Tensor:
    """The baseline: (V, *S) landmark latents interpolated barycentrically in each facet."""
    lat = torch.as_tensor(landmark_latents).double()
    z = torch.zeros((fem.n_nodes,) + tuple(lat.shape[1:]), dtype=torch.float64)
    for f, tri in enumerate(np.asarray(triangles)):
        m = np.unique(fem.elements[fem.facet == f])
        P = positions[tri]
        lam = np.linalg.solve(np.column_stack([P[1] - P[0], P[2] - P[0]]), (fem.nodes[m] - P[0]).T).T
        w = torch.from_numpy(np.column_stack([1 - lam.sum(1), lam]))
        z[m] = torch.einsum("pk,k...->p...", w, lat[tri])
    return z


def cloud_energy(fem: FEMesh, clouds) -> np.ndarray:
    """Per-element energy density mean_i ||J_f,i||_F^2 (F,) of nodal clouds (V, N, 3); the
    energy is ``(density * fem.area).sum()``."""
    c = np.asarray(clouds, dtype=np.float64)
    return element_energy(fem, c.reshape(len(c), -1)) / c.shape[1]


def _decode_nodes(generator: Generator, z: torch.Tensor, kw: dict) -> torch.Tensor:
    if z.shape[0] == 0:
        k = len(kw["template_idx"]) if kw else generator.n_points
        return torch.zeros((0, k, 3), device=generator.device)
    return decode(generator, z, 256, **kw)


class _Energy:
    """The Dirichlet energy of G over (a subset of) the FEM elements, as torch ops."""

    def __init__(self, fem: FEMesh, elements: np.ndarray | None = None):
        el = np.arange(len(fem.elements)) if elements is None else np.asarray(elements)
        self.el = torch.from_numpy(fem.elements[el])
        self.area = torch.from_numpy(fem.area[el]).float()
        self.grad = torch.from_numpy(fem.grad[el]).float()

    def __call__(self, Y: torch.Tensor) -> torch.Tensor:  # Y (V, k, 3) nodal clouds
        J = torch.einsum("fakc,fad->fkcd", Y[self.el.to(Y.device)], self.grad.to(Y.device))
        return (J.square().sum((-1, -2)).mean(-1) * self.area.to(Y.device)).sum()


def _submesh(fem: FEMesh, el: np.ndarray) -> tuple[FEMesh, np.ndarray]:
    """The FEM restricted to elements ``el``, its nodes renumbered; and those nodes' (U,) indices
    in ``fem``."""
    used = np.unique(fem.elements[el])
    loc = -np.ones(fem.n_nodes, dtype=np.int64)
    loc[used] = np.arange(len(used))
    sub = FEMesh(fem.nodes[used], loc[fem.elements[el]], fem.facet[el], fem.landmark[used], fem.edge[used],
                 fem.edge_t[used], fem.edges, fem.area[el], fem.grad[el])
    return sub, used


def _active(fem: FEMesh) -> tuple[np.ndarray, np.ndarray]:
    """Elements touching a free node (the others' energy is fixed) and the nodes they use."""
    free = ~fem.boundary
    el = np.flatnonzero(free[fem.elements].any(axis=1))
    return el, np.unique(fem.elements[el])


def _optimize_nodal(generator: Generator, fem: FEMesh, z0: torch.Tensor, iterations: int, cfg: PhiConfig,
                    rng: torch.Generator, level: str, t_start: float, history: list, progress: bool) -> torch.Tensor:
    dev = generator.device
    free = ~fem.boundary
    if iterations <= 0 or not free.any():
        return z0
    sub, used = _submesh(fem, _active(fem)[0])
    energy = _Energy(sub)
    f_idx = torch.from_numpy(np.flatnonzero(free[used])).to(dev)
    b_idx = torch.from_numpy(np.flatnonzero(~free[used])).to(dev)
    zu = z0[torch.from_numpy(used)].float().to(dev)
    zf = zu[f_idx].clone().requires_grad_(True)
    zb = zu[b_idx]
    opt = torch.optim.Adam([zf], lr=cfg.lr)
    bar = tqdm(range(iterations), desc=f"Phi ({level}, {len(f_idx)} free nodes)", disable=not progress, leave=False)
    for it in bar:
        idx = template_subset(generator, cfg.template_points, rng)
        kw = {} if idx is None else {"template_idx": idx}
        with torch.no_grad():
            Yb = _decode_nodes(generator, zb, kw)
        Yf = _decode_nodes(generator, zf, kw)
        Y = torch.empty((len(used),) + tuple(Yf.shape[1:]), device=dev, dtype=Yf.dtype)
        Y = Y.index_copy(0, b_idx, Yb).index_copy(0, f_idx, Yf)
        E = energy(Y)
        opt.zero_grad(set_to_none=True)
        E.backward()
        opt.step()
        if it % 10 == 0 or it == iterations - 1:
            history.append((time.time() - t_start, E.item(), level))
            bar.set_postfix(energy=f"{E.item():.4g}")
    z = z0.clone()
    z[torch.from_numpy(used[free[used]])] = zf.detach().cpu().to(z.dtype)
    return z


class PhiMLP(nn.Module):
    """MLP_theta(gamma(x)): 2D points (P, 2) -> latents (P, *S); the paper's four layers on a
    sinusoidal positional encoding with frequencies 2^0 pi .. 2^L pi."""

    def __init__(self, latent_shape: tuple[int, ...], width: int = 256, layers: int = 4, frequencies: int = 5):
        super().__init__()
        self.latent_shape = tuple(latent_shape)
        self.register_buffer("freq", (2.0 ** torch.arange(frequencies + 1)) * math.pi)
        dims = [2 * 2 * (frequencies + 1)] + [width] * (layers - 1) + [int(np.prod(latent_shape))]
        mods: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            mods += [nn.Linear(a, b), nn.ReLU()]
        self.net = nn.Sequential(*mods[:-1])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = x[..., None] * self.freq  # (P, 2, L+1)
        enc = torch.cat([a.sin(), a.cos()], dim=-1).flatten(1)
        return self.net(enc).view(len(x), *self.latent_shape)


def _fit_mlp(generator: Generator, fem: FEMesh, boundary: torch.Tensor, cfg: PhiConfig, rng: torch.Generator,
             t_start: float, history: list, progress: bool) -> torch.Tensor:
    dev = generator.device
    free = ~fem.boundary
    torch.manual_seed(cfg.seed)
    mlp = PhiMLP(tuple(boundary.shape[1:]), cfg.mlp_width, cfg.mlp_layers, cfg.frequencies).to(dev)
    opt = torch.optim.Adam(mlp.parameters(), lr=cfg.mlp_lr)
    el_all, _ = _active(fem)
    x_all = torch.from_numpy(fem.nodes).float().to(dev)
    bnd = boundary.float().to(dev)
    if cfg.mlp_init == "harmonic":
        fi = torch.from_numpy(np.flatnonzero(free)).to(dev)
        want = torch.from_numpy(harmonic_extension(fem, boundary.numpy())).float().to(dev)[fi]
        pre = torch.optim.Adam(mlp.parameters(), lr=1e-3)
        for _ in range(cfg.mlp_init_steps):
            loss = (mlp(x_all[fi]) - want).square().mean()
            pre.zero_grad(set_to_none=True)
            loss.backward()
            pre.step()
    scale = len(el_all) / min(cfg.batch_elements, len(el_all))
    bar = tqdm(range(cfg.mlp_iterations), desc=f"Phi (mlp, {int(free.sum())} free nodes)", disable=not progress,
               leave=False)
    for it in bar:
        pick = torch.randperm(len(el_all), generator=rng)[: cfg.batch_elements].numpy()
        sub, used = _submesh(fem, el_all[pick])
        fl, bl = np.flatnonzero(free[used]), np.flatnonzero(~free[used])  # local indices
        uf, ub = used[fl], used[bl]
        idx = template_subset(generator, cfg.template_points, rng)
        kw = {} if idx is None else {"template_idx": idx}
        Yf = _decode_nodes(generator, mlp(x_all[torch.from_numpy(uf).to(dev)]), kw)
        with torch.no_grad():
            Yb = _decode_nodes(generator, bnd[torch.from_numpy(ub).to(dev)], kw)
        Y = torch.empty((len(used),) + tuple(Yf.shape[1:]), device=dev, dtype=Yf.dtype)
        Y = Y.index_copy(0, torch.from_numpy(bl).to(dev), Yb).index_copy(0, torch.from_numpy(fl).to(dev), Yf)
        E = _Energy(sub)(Y) * scale  # unbiased estimate of the active elements' energy
        opt.zero_grad(set_to_none=True)
        E.backward()
        opt.step()
        if it % 10 == 0 or it == cfg.mlp_iterations - 1:
            history.append((time.time() - t_start, E.item(), "mlp"))
            bar.set_postfix(energy=f"{E.item():.4g}")
    z = boundary.clone()
    with torch.no_grad():
        fi = np.flatnonzero(free)
        z[torch.from_numpy(fi)] = mlp(x_all[torch.from_numpy(fi).to(dev)]).cpu().to(z.dtype)
    return z


def fit_phi(generator: Generator, fem: FEMesh, positions: np.ndarray, triangles: np.ndarray, landmark_latents: torch.Tensor,
            edge_nodes: torch.Tensor, config: PhiConfig | None = None, fem_config: FEMConfig | None = None,
            progress: bool = True) -> PhiResult:
    """Nodal latents (V, *S) of Phi on ``fem`` with the hard boundary values of the landmark
    latents (n, *S) and the (remapped) edge polylines (E, K+1, *S), ordered like ``fem.edges``.

    positions / triangles: the landmark embedding ``fem`` was made from (for the coarse level,
    built with ``fem_config`` at ``coarse_elements``)."""
    cfg = config or PhiConfig()
    for p in generator.parameters():
        p.requires_grad_(False)
    rng = torch.Generator().manual_seed(cfg.seed)
    t0 = time.time()
    history: list = []
    lat = torch.as_tensor(landmark_latents)
    bnd = boundary_values(fem, lat, edge_nodes)
    if cfg.method == "mlp":
        z = _fit_mlp(generator, fem, bnd, cfg, rng, t0, history, progress)
        return PhiResult(z, history, time.time() - t0)
    z = torch.from_numpy(harmonic_extension(fem, bnd.numpy()))
    if 0 < cfg.coarse_elements < len(fem.elements) and cfg.coarse_iterations > 0:
        coarse = triangulate(positions, triangles, replace(fem_config or FEMConfig(), elements=cfg.coarse_elements))
        cb = boundary_values(coarse, lat, edge_nodes)
        zc = torch.from_numpy(harmonic_extension(coarse, cb.numpy()))
        zc = _optimize_nodal(generator, coarse, zc, cfg.coarse_iterations, cfg, rng, "coarse", t0, history, progress)
        free = ~fem.boundary
        z[free] = coarse.interpolate(zc, fem.nodes[free], clamp=True)
    z = _optimize_nodal(generator, fem, z, cfg.iterations, cfg, rng, "fine", t0, history, progress)
    return PhiResult(z, history, time.time() - t0)


__all__ = ["PHI_METHODS", "PhiConfig", "PhiMLP", "PhiResult", "barycentric_latents", "boundary_values",
           "cloud_energy", "fit_phi"]
