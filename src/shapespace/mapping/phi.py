"""The energy-minimising map Phi from the 2D exploration space to latent space (paper 4.2, A.6).

Phi is discretised on the FEM nodes (``fem``). Boundary nodes are pinned: a landmark node takes
its landmark's latent, a node on Delaunay edge (i, j) at parameter t takes the edge's (remapped)
geodesic polyline at t. Free nodes minimise the Dirichlet energy of the point clouds G(Phi(x)),

    E = sum_f area(f) mean_i ||J_f,i||_F^2,

J_f,i the (3, 2) Jacobian on element f of the P1 interpolant of the i-th generated point (the
mean over the N template points keeps E comparable across generators and with the geodesics'
energy). Two solvers:

- ``"nodal"`` (default): the free nodal latents themselves are the variables (inference only
  ever reads nodal values), started at the harmonic extension of the boundary latents (one
  sparse solve), first on a coarse FEM whose solution is interpolated onto the fine one. On
  each level, L-BFGS on the exact energy (every template point, every element; deterministic),
  preconditioned by the free nodes' stiffness matrix, until the energy falls by less than
  ``tol`` (relative) over ``patience`` iterations or the level's budget is spent; where and why
  each level stopped is in ``PhiResult.convergence`` (the manifest's phi summary);
- ``"mlp"``, the paper's: free nodes are MLP_theta(gamma(x)), four layers on a sinusoidal
  positional encoding (L = 5), Adam at 3e-4 on minibatches of 256 elements and a random
  template subset per step (decoded exactly, so the minibatch energy is an unbiased estimate).

The baseline of the paper's figure 7 (``barycentric_latents``) interpolates the three landmark
latents of each Delaunay facet barycentrically.

The energy itself (values, gradients, element subsets) is in ``dirichlet``.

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

from shapespace.generators.base import Generator, template_subset
from shapespace.generators.metric import latent_metric, metric_inverse
from shapespace.landmarks.geodesics import polyline_at
from shapespace.mapping.dirichlet import ElementEnergy, NodalEnergy, active_elements, decode_nodes, submesh
from shapespace.mapping.fem import MAX_ELEMENTS, FEMConfig, FEMesh, element_count, harmonic_extension, triangulate
from shapespace.optim import LBFGSConfig, minimize_groups
from shapespace.store.executors import Executor
from shapespace.store.schema import MAX_ITERATIONS, MAX_POINTS, MAX_SEED, check_fields, option

log = logging.getLogger(__name__)

PHI_METHODS = ("nodal", "mlp")


@dataclass
class PhiConfig:
    method: str = option("nodal", choices=PHI_METHODS, flag="--phi", help="how Phi is optimized")
    # nodal: one fixed random subset for the whole run (a deterministic estimate); mlp: a fresh
    # subset per step. Subsets are decoded exactly (G(z, idx) == G(z)[:, idx]); for a pointwise
    # generator 512 of 2048 cost about a quarter of a full decode, for a final (all-point)
    # energy barely higher (docs/space.md has a run). The cache stage's energies are exact.
    template_points: int = option(512, lo=0, hi=MAX_POINTS,
                                  help="template points the energy is a mean over (0: all, the exact energy)")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the template subsets (and the MLP's start)")
    # nodal: a coarse level first, then the final FEM; each level runs L-BFGS until the
    # relative-decrease test stops it or its iteration budget is spent
    coarse_elements: int = option(600, lo=0, hi=MAX_ELEMENTS,
                                  help="nodal: elements of the coarse level solved first (0: fine level only)")
    coarse_iterations: int = option(200, lo=0, hi=MAX_ITERATIONS, help="nodal: iteration budget of the coarse level")
    iterations: int = option(100, lo=0, hi=MAX_ITERATIONS, help="nodal: iteration budget of the final level")
    step: float = option(1.0, lo=0, hi=1e3, above=True, help="nodal: L-BFGS step tried first (after the first iteration)")
    tol: float = option(5e-4, lo=0, hi=1,
                        help="nodal: stop when E fell by less than this (relative) over the last patience iterations")
    patience: int = option(3, lo=1, hi=1000, help="nodal: iterations the decrease test looks back")
    history: int = option(10, lo=1, hi=1000, help="nodal: L-BFGS curvature pairs")
    first_step: float = option(0.05, lo=0, hi=10, above=True,
                               help="nodal: rms size (latent units) of the first step, before L-BFGS has a scale")
    # precondition each facet by the mean latent metric of its three landmarks, damped by this
    # share of its mean eigenvalue (0: the stiffness matrix alone)
    metric_damping: float = option(1e-2, lo=0, hi=1e6, help="nodal: damping of the latent-metric preconditioner")
    # mlp: the paper's settings; its 12-24 h of GPU training are not a CPU default
    mlp_iterations: int = option(600, lo=0, hi=MAX_ITERATIONS, help="mlp: training steps")
    mlp_lr: float = option(3e-4, lo=0, hi=10, above=True, help="mlp: Adam step")
    mlp_width: int = option(256, lo=1, hi=4096, help="mlp: hidden width")
    mlp_layers: int = option(4, lo=1, hi=64, help="mlp: layers")
    frequencies: int = option(5, lo=0, hi=32, help="mlp: L of the positional encoding")
    batch_elements: int = option(256, lo=1, hi=MAX_ELEMENTS, help="mlp: elements per minibatch")
    mlp_template_points: int = option(128, lo=0, hi=MAX_POINTS, help="mlp: template subset per step (0: all)")
    # "random": the paper's cold start; "harmonic": first regress the MLP onto the harmonic
    # extension of the boundary latents (no generator involved, seconds), then minimise E
    mlp_init: str = option("random", choices=("random", "harmonic"), help="mlp: start")
    mlp_init_steps: int = option(500, lo=0, hi=MAX_ITERATIONS, help="mlp: regression steps of the harmonic start")

    def __post_init__(self):
        check_fields(self)


@dataclass
class PhiResult:
    """latents (V, *S) nodal values of Phi; history list of (seconds, energy, level) (nodal: the
    energy of the active elements after every iteration; mlp: the minibatch estimate every 10
    steps); convergence: one record per level (iterations, evaluations, energies, where and
    why it stopped), as the manifest's phi summary stores it."""

    latents: torch.Tensor
    history: list = field(default_factory=list)
    seconds: float = 0.0
    convergence: list = field(default_factory=list)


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


def _optimize_nodal(generator: Generator, fem: FEMesh, z0: torch.Tensor, iterations: int, cfg: PhiConfig,
                    rng: torch.Generator, level: str, t_start: float, history: list, progress: bool,
                    log_: list, metrics: torch.Tensor | None = None, facet_landmarks: np.ndarray | None = None,
                    executor: Executor | None = None) -> torch.Tensor:
    """Minimise E over the free nodal latents of ``fem`` from z0 (V, *S), one problem per
    Delaunay facet (``dirichlet.NodalEnergy``): batched L-BFGS (``optim.minimize_groups``, history
    ``cfg.history``, backtracking Armijo line search) preconditioned by the free nodes' stiffness
    matrix and, with ``metrics`` ((n, C, C) latent metrics of the landmarks), by the inverse of
    the mean of the facet's three landmark metrics (damped by ``cfg.metric_damping`` ``facet_landmarks`` (n_facets, 3)): the
    energy's Hessian is close to K_ff times the generator's latent metric. Each facet stops by
    itself once its energy fell by less than ``cfg.tol`` (relative) over the last
    ``cfg.patience`` iterations, or after ``iterations``; a stopped facet is not decoded again.
    Appends the level's record (totals, and per facet: iterations, energies, why it stopped) to
    ``log_``. executor: where the facets' decodes run (``NodalEnergy``; the same values)."""
    free = ~fem.boundary
    rec = {"level": level, "free_nodes": int(free.sum()), "iterations": 0, "stopped": "no free nodes"}
    if iterations <= 0 or not free.any():
        rec["stopped"] = "no free nodes" if not free.any() else "no iterations"
        log_.append(rec)
        return z0
    t0 = time.time()
    n_pts = cfg.template_points
    idx = None
    if 0 < n_pts < generator.n_points:
        idx = template_subset(generator, n_pts, rng)
    en = NodalEnergy(generator, fem, z0, idx, executor=executor)
    shape = tuple(en.x0.shape[1:])
    x0 = en.x0.reshape(len(en.x0), -1)
    group = torch.from_numpy(en.group)
    minv = None
    if metrics is not None and facet_landmarks is not None and len(shape) == 1:
        minv = metric_inverse(metrics[torch.from_numpy(facet_landmarks[en.facets])].mean(1), cfg.metric_damping)

    members = [torch.from_numpy(r) for r in en.facet_rows]  # each facet's rows of x

    def precond(v: torch.Tensor) -> torch.Tensor:
        w = en.apply_precond(v)
        if minv is None:
            return w
        out = torch.empty_like(w)
        for gi, r in enumerate(members):
            out[r] = w[r] @ minv[gi]
        return out

    def evaluate(x, active, need_grad):
        f, g = en(x.view(len(x), *shape), active, need_grad)
        return f, (None if g is None else g.reshape(len(x), -1))

    # fused: a trial point's gradient comes with its energy (one decode per facet), so an
    # accepted step -- nearly every one -- costs one pass instead of two
    lcfg = LBFGSConfig(iterations=iterations, history=cfg.history, tol=cfg.tol, patience=cfg.patience,
                       step=cfg.step, first_step=cfg.first_step, fused=True)
    r = minimize_groups(evaluate, precond, x0, group, en.n_groups, lcfg,
                        desc=f"Phi ({level}, {len(x0)} free nodes, {en.n_groups} facets)" if progress else None)
    history.extend((t0 - t_start + t, e, level) for t, e in r.history)
    stopped = [r.stopped[gi] for gi in range(en.n_groups)]
    e0, e1 = float(r.energy_start.sum()), float(r.energy.sum())
    last = r.last_decrease.tolist()
    finite = [v for v in last if np.isfinite(v)]
    counts = {k: stopped.count(k) for k in sorted(set(stopped))}
    rec.update({"iterations": int(r.iterations.max()), "iterations_total": int(r.iterations.sum()),
                "evaluations": en.evaluations, "gradients": en.gradients, "nodes_decoded": r.rows_evaluated,
                "energy_start": e0, "energy_end": e1,
                # the largest of the facets' relative decreases over their last `patience` iterations
                "relative_decrease": max(finite) if finite else None,
                "tol": cfg.tol, "patience": cfg.patience, "max_iterations": iterations,
                "stopped": stopped[0] if len(counts) == 1 else ", ".join(f"{v} facets {k}" for k, v in counts.items()),
                "facets": [{"facet": int(fct), "free_nodes": int((en.group == gi).sum()),
                            "iterations": int(r.iterations[gi]), "energy_start": float(r.energy_start[gi]),
                            "energy_end": float(r.energy[gi]), "stopped": stopped[gi],
                            "relative_decrease": last[gi] if np.isfinite(last[gi]) else None}
                           for gi, fct in enumerate(en.facets)],
                "template_points": int(en.k), "seconds": round(time.time() - t0, 2)})
    log_.append(rec)
    log.info("Phi %s: %s; at most %d iterations per facet, energy %.6g -> %.6g", level, rec["stopped"],
             rec["iterations"], e0, e1)
    z = z0.clone()
    z[torch.from_numpy(en.free_nodes)] = r.x.view(len(x0), *shape).to(z.dtype)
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
    el_all, _ = active_elements(fem)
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
        sub, used = submesh(fem, el_all[pick])
        fl, bl = np.flatnonzero(free[used]), np.flatnonzero(~free[used])  # local indices
        uf, ub = used[fl], used[bl]
        idx = template_subset(generator, cfg.mlp_template_points, rng)
        kw = {} if idx is None else {"template_idx": idx}
        Yf = decode_nodes(generator, mlp(x_all[torch.from_numpy(uf).to(dev)]), kw)
        with torch.no_grad():
            Yb = decode_nodes(generator, bnd[torch.from_numpy(ub).to(dev)], kw)
        Y = torch.empty((len(used),) + tuple(Yf.shape[1:]), device=dev, dtype=Yf.dtype)
        Y = Y.index_copy(0, torch.from_numpy(bl).to(dev), Yb).index_copy(0, torch.from_numpy(fl).to(dev), Yf)
        E = ElementEnergy(sub)(Y) * scale  # unbiased estimate of the active elements' energy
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


def coarse_config(fem_config: FEMConfig | None, config: PhiConfig) -> FEMConfig:
    """The FEM settings of Phi's coarse level: ``config.coarse_elements``, and the fine level's
    elements per facet in the same proportion (a space of many landmarks grows both)."""
    fc = fem_config or FEMConfig()
    return replace(fc, elements=config.coarse_elements,
                   facet_elements=round(fc.facet_elements * config.coarse_elements / max(fc.elements, 1)))


@dataclass(frozen=True)
class WholeSpace:
    """The space a few facets belong to when they are solved alone (landmarks added or removed,
    ``space.update``): its facet and element counts and its nominal element area, so that
    their coarse level is meshed, and run or not, as the whole space's would be."""

    facets: int
    elements: int
    element_area: float

    def coarse_area(self, fem_config: FEMConfig | None, config: PhiConfig) -> float:
        """The nominal element area of the whole space's coarse level."""
        fc = fem_config or FEMConfig()
        return self.element_area * element_count(self.facets, fc) / element_count(self.facets, coarse_config(fc, config))


def fit_phi(generator: Generator, fem: FEMesh, positions: np.ndarray, triangles: np.ndarray, landmark_latents: torch.Tensor,
            edge_nodes: torch.Tensor, config: PhiConfig | None = None, fem_config: FEMConfig | None = None,
            progress: bool = True, executor: Executor | None = None, whole: WholeSpace | None = None) -> PhiResult:
    """Nodal latents (V, *S) of Phi on ``fem`` with the hard boundary values of the landmark
    latents (n, *S) and the (remapped) edge polylines (E, K+1, *S), ordered like ``fem.edges``.

    positions / triangles: the landmark embedding ``fem`` was made from (for the coarse level,
    built with ``fem_config`` at ``coarse_elements``: their area over ``coarse_elements`` is its
    nominal element area). whole: when ``fem`` meshes a few facets of a larger space solved
    alone, that space (``WholeSpace``): their coarse level is meshed and run as its would be.

    executor (``store.executors``): a remote one (``RayExecutor``) runs the nodal solver's work
    that splits by facet as its tasks: at every evaluation of each level, each batch of facets
    (their decodes, energies and gradients) is a task, gathered in batch order, so the result is
    the same as without it at the tasks' torch thread count. The MLP is one network over the
    space: it runs here."""
    cfg = config or PhiConfig()
    for p in generator.parameters():
        p.requires_grad_(False)
    rng = torch.Generator().manual_seed(cfg.seed)
    t0 = time.time()
    history: list = []
    conv: list = []
    lat = torch.as_tensor(landmark_latents)
    bnd = boundary_values(fem, lat, edge_nodes)
    if cfg.method == "mlp":
        z = _fit_mlp(generator, fem, bnd, cfg, rng, t0, history, progress)
        conv.append({"level": "mlp", "iterations": cfg.mlp_iterations, "stopped": "budget (fixed step count)"})
        return PhiResult(z, history, time.time() - t0, conv)
    z = torch.from_numpy(harmonic_extension(fem, bnd.numpy()))
    minv = None
    if cfg.metric_damping > 0 and lat.dim() == 2:  # the landmarks' latent metrics, once for both levels
        minv = latent_metric(generator, lat.float().to(generator.device))
    tri = np.asarray(triangles)
    run_coarse = 0 < cfg.coarse_elements < (len(fem.elements) if whole is None else whole.elements)
    if run_coarse and cfg.coarse_iterations > 0:
        coarse = triangulate(positions, triangles, coarse_config(fem_config, cfg),
                             area=None if whole is None else whole.coarse_area(fem_config, cfg))
        cb = boundary_values(coarse, lat, edge_nodes)
        zc = torch.from_numpy(harmonic_extension(coarse, cb.numpy()))
        zc = _optimize_nodal(generator, coarse, zc, cfg.coarse_iterations, cfg, rng, "coarse", t0, history, progress,
                             conv, minv, tri, executor)
        free = ~fem.boundary
        z[free] = coarse.interpolate(zc, fem.nodes[free], clamp=True)
    z = _optimize_nodal(generator, fem, z, cfg.iterations, cfg, rng, "fine", t0, history, progress, conv, minv, tri,
                        executor)
    return PhiResult(z, history, time.time() - t0, conv)


__all__ = ["PHI_METHODS", "PhiConfig", "PhiMLP", "PhiResult", "WholeSpace", "barycentric_latents", "boundary_values",
           "coarse_config", "fit_phi"]
