"""Switch points and boundary remapping (paper section 5.2, supplement A.5).

Along a Delaunay edge (i, j) the space shows landmark i's mesh near i and j's near j. The
switch point t* in [0.35, 0.65] is where the change is least visible: deform M_i along the
edge's geodesic towards j and M_j along it back towards i, and take the t where the Chamfer
distance between the two deforming meshes is smallest. The edge's polyline is then
reparametrised (dilated piecewise-linearly) so that t* lands at t = 0.5; with every edge
remapped, the Voronoi boundaries of the landmarks are exactly where the shown mesh switches.

The deforming meshes are represented by area-weighted surface samples of each mesh carried
by the same flow as its vertices (the flow is a field, so this equals sampling the deformed
mesh up to the sampling noise, and costs no remeshing).

Shapes: K+1 polyline nodes, N generator points, P surface samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.deform.flow import FlowConfig, advect, flow_for
from shapespace.generators.base import Generator, decode
from shapespace.geometry import chamfer_distance, sample_surface
from shapespace.landmarks.geodesics import polyline_at, resample_polyline
from shapespace.meshes import Mesh
from shapespace.store.executors import Executor, gather, remote
from shapespace.store.schema import MAX_SEED, check_fields, option


@dataclass
class SwitchConfig:
    # every edge's two meshes are advected over all steps and compared at each: 10 000 steps
    # of 2 x 65 536 samples is already an hour an edge on a CPU
    steps: int = option(120, lo=2, hi=10_000, help="flow steps along the whole edge")
    t_min: float = option(0.35, lo=0, hi=0.5, help="the switch point is searched from this edge parameter")
    t_max: float = option(0.65, lo=0.5, hi=1, help="... up to this one")
    samples: int = option(2048, lo=16, hi=1 << 16, help="surface samples per mesh for the Chamfer distance")
    seed: int = option(0, lo=0, hi=MAX_SEED, help="seed of the surface samples")

    def __post_init__(self):
        check_fields(self)


@dataclass
class SwitchPoint:
    """t_star; chamfer at t_star and at 0.5; the curve (t values, Chamfer) over the range."""

    t_star: float
    d_star: float
    d_half: float
    t: np.ndarray
    d: np.ndarray


def remap_polyline(nodes: torch.Tensor, t_star: float, n_nodes: int | None = None) -> torch.Tensor:
    """(K+1, *S) polyline -> the same curve reparametrised so parameter 0.5 is at t_star:
    s in [0, 0.5] maps to [0, t_star] and [0.5, 1] to [t_star, 1], linearly."""
    s = torch.linspace(0, 1, n_nodes or nodes.shape[0], dtype=torch.float64)
    u = torch.where(s <= 0.5, 2 * s * t_star, t_star + (s - 0.5) * 2 * (1 - t_star))
    return polyline_at(nodes[None], u)[0]


def switch_point(mesh_i: Mesh, mesh_j: Mesh, nodes: torch.Tensor, generator: Generator,
                 config: SwitchConfig | None = None, flow: FlowConfig | None = None,
                 clouds: torch.Tensor | None = None) -> SwitchPoint:
    """The switch point of the edge from mesh_i to mesh_j (``Mesh``, working frame) along the
    latent polyline ``nodes`` (K+1, *latent_shape) from z_i to z_j, both meshes carried by
    ``flow`` (the flow the space shows; run on the generator's device, ``flow_for``)."""
    cfg = config or SwitchConfig()
    flow = flow_for(generator, flow)
    T = cfg.steps if clouds is None else clouds.shape[0] - 1
    pi = sample_surface(mesh_i.vertices, mesh_i.faces, cfg.samples, seed=cfg.seed)
    pj = sample_surface(mesh_j.vertices, mesh_j.faces, cfg.samples, seed=cfg.seed + 1)
    k0, k1 = int(np.ceil(cfg.t_min * T)), int(np.floor(cfg.t_max * T))
    ks = np.arange(k0, k1 + 1)
    # each mesh flows only as far as the range needs (to the end of the flow's step group
    # there, so every frame is the one the whole edge's flow gives): about 2/3 of the edge
    g = max(1, int(flow.group))
    h = T // 2 if T % 2 == 0 else k1
    reach = lambda k: min(T, -(-max(k, 1) // g) * g)  # noqa: E731
    f_end, b_end = reach(max(k1, h)), reach(T - min(k0, h))
    if clouds is None:
        # the flow reads its clouds only at the ends of its step groups (the frames in between
        # are interpolated): only those are decoded (21 of 121 with the defaults)
        need = sorted({*range(0, f_end + 1, g), f_end, *(T - s for s in range(0, b_end + 1, g)), T - b_end})
        need_t = torch.tensor(need)
        z = resample_polyline(nodes[None], T + 1)[0]
        with torch.no_grad():
            y = decode(generator, z[need_t], 32).cpu()
        clouds = torch.zeros((T + 1, *y.shape[1:]), dtype=y.dtype)
        clouds[need_t] = y
    fwd = advect(pi, clouds[:f_end + 1], flow).float()  # M_i towards j: fwd[k] at t = k / T
    bwd = advect(pj, clouds.flip(0)[:b_end + 1], flow).float()  # M_j towards i: bwd[T - k]
    d = chamfer_distance(fwd[ks], bwd[T - ks]).cpu().numpy()
    best = int(np.argmin(d))
    half = chamfer_distance(fwd[T // 2], bwd[T - T // 2]).item() if T % 2 == 0 else float(np.interp(0.5, ks / T, d))
    return SwitchPoint(float(ks[best] / T), float(d[best]), float(half), ks / T, d)


def _edge_switch(meshes: list[Mesh], edges: np.ndarray, geodesic_nodes: torch.Tensor, generator: Generator,
                 cfg: SwitchConfig, flow: FlowConfig, e: int) -> tuple[float, float, float, torch.Tensor]:
    """Edge e's t_star, d_star, d_half and remapped polyline."""
    i, j = edges[e]
    sp = switch_point(meshes[i], meshes[j], geodesic_nodes[e], generator, cfg, flow)
    return sp.t_star, sp.d_star, sp.d_half, remap_polyline(geodesic_nodes[e], sp.t_star).cpu()


def switch_points(meshes: list[Mesh], edges: np.ndarray, geodesic_nodes: torch.Tensor, generator: Generator,
                  config: SwitchConfig | None = None, flow: FlowConfig | None = None,
                  progress: bool = True, executor: Executor | None = None,
                  edges_per_task: int = 2) -> dict[str, np.ndarray]:
    """Switch points of every edge (E, 2) with geodesics (E, K+1, *S); returns arrays
    t_star, d_star, d_half (E,) and the remapped polylines (E, K+1, *S).

    executor (``store.executors``): a remote one (``RayExecutor``) takes the edges,
    ``edges_per_task`` at a time, as its tasks, gathered in edge order; every edge is its own
    computation, so the arrays are the same as here (at the tasks' torch thread count)."""
    cfg = config or SwitchConfig()
    flow = flow_for(generator, flow)
    for p in generator.parameters():
        p.requires_grad_(False)
    ex = remote(executor)
    if ex is None:
        per_edge = [_edge_switch(meshes, edges, geodesic_nodes, generator, cfg, flow, e)
                    for e in tqdm(range(len(edges)), desc=f"switch points ({len(edges)} edges)", disable=not progress)]
    else:
        def task(s: int, e: int) -> dict:
            return {"edges": [_edge_switch(meshes, edges, geodesic_nodes, generator, cfg, flow, k)
                              for k in range(s, e)]}

        step = max(1, int(edges_per_task))
        per_edge = [r for res in gather(ex, task, [(s, min(s + step, len(edges))) for s in range(0, len(edges), step)])
                    for r in res["edges"]]
    t_star, d_star, d_half, nodes = zip(*per_edge)
    return {"t_star": np.array(t_star), "d_star": np.array(d_star), "d_half": np.array(d_half),
            "nodes": torch.stack(nodes).numpy()}


__all__ = ["SwitchConfig", "SwitchPoint", "remap_polyline", "switch_point", "switch_points"]
