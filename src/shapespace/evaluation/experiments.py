"""The paper's experiments (section 7) on a built space: the numbers of the report.

Every 2D method is scored the same way: a path of the 2D space is sampled at ``path_nodes`` + 1
evenly spaced points, the clouds there are the P1 interpolation of the method's clouds at the
FEM nodes (``Space.clouds_at``'s rule, the one inference uses), and its energy is the discrete
Dirichlet energy K sum_k mean_i |c_{k+1,i} - c_{k,i}|^2 (``landmarks.geodesics``). Latent paths
(Z-linear, Z-opt) are scored on the same number of nodes.

1. Local smoothness (table 2): random straight 2D paths, each as long as half the
   bounding-box diagonal of the Delaunay facet it starts in, through Phi (ours), the harmonic
   extension of the same boundary latents and the barycentric-latent baseline; the straight
   latent path between Phi's end latents (Z-linear) and an optimised latent geodesic between
   them (Z-opt). Each row also gets its ratio to the chord between its *own* end latents (the
   straight latent path from method(a) to method(b)), and a diagnosis of ours: the length and
   speed factors of that ratio, the clouds decoded at the path points instead of interpolated,
   a 4x finer path, and the same paths in the space built without remapping.
2. Energy over the space (figure 7): the Dirichlet energy of G(Phi), of G(harmonic extension)
   and of G(barycentric latents), from their node clouds.
3. Boundary remapping (table 3): the same landmarks built with and without remapping (the
   second space is a sibling directory, ``evaluation.siblings``), the same random 2D walks in
   both, and at every frame where the shown mesh switches the Chamfer distance between the
   outgoing mesh (carried one more step) and the incoming one, both deformed to that frame.
4. Shape to shape (table 1): in ``shape_to_shape``.
5. Free-form walks (figure 10): random walks from landmarks (pictured as filmstrips).
6. The flow's smoothing lambda: the paper's values are in SP-GAN's frame (shapes in the unit
   sphere), ours apply in the working frame (the bounding box's longest side 1): scaling
   coordinates by s turns a smoothing TPS with lambda into one with lambda / s^2, so lambda in
   SP-GAN's frame is lambda_ours / r^2 (r: the landmarks' bounding-sphere radius in the working
   frame, median). A sweep over lambda gives the switch jump along walks, the EMD at t = 1 and
   how much of the source-target Chamfer distance the deformation removes.

Seeds are fixed (``EvalConfig.seed``); every number is recomputed. The stored results of the
space are read through its ``Space`` accessors.

Shapes: n landmarks, P surface samples, T+1 frames, V mesh vertices, N generator points,
S the latent shape, K+1 path nodes, Vf FEM nodes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from scipy.spatial import Delaunay
from tqdm.auto import tqdm

from shapespace.deform import WalkSegment, advect
from shapespace.errors import InputError
from shapespace.evaluation.config import EvalConfig
from shapespace.evaluation.shape_to_shape import landmark_pairs
from shapespace.generators.base import Generator, decode
from shapespace.geometry import chamfer_distance, emd, sample_surface
from shapespace.landmarks.geodesics import linear_path, optimize_geodesics
from shapespace.mapping.dirichlet import cloud_energy
from shapespace.mapping.fem import harmonic_extension
from shapespace.mapping.phi import boundary_values
from shapespace.space import Space, resample_path

__all__ = ["NodalMaps", "Walk", "energy_totals", "lambda_sweep", "local_smoothness", "nodal_maps", "random_paths",
           "random_polylines", "random_walks", "remapping", "switch_jumps"]


def _segment_energy(clouds: torch.Tensor) -> float:
    """Discrete Dirichlet energy of clouds (K+1, N, 3) along a path: K sum_k mean_i |d|^2."""
    d = (clouds[1:] - clouds[:-1]).double().square().sum(-1).mean(-1)
    return float((len(clouds) - 1) * d.sum())


def _segment_length(clouds: torch.Tensor) -> float:
    """Length sum_k (mean_i |d|^2)^(1/2) of a path of clouds (K+1, N, 3); energy >= length^2,
    with equality at constant speed."""
    d = (clouds[1:] - clouds[:-1]).double().square().sum(-1).mean(-1)
    return float(d.sqrt().sum())


def random_paths(space: Space, n: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 2, 2) straight paths inside the space, each starting in a facet chosen by area, as
    long as ``scale`` times that facet's bounding-box diagonal (shortened to stay inside)."""
    pos, tri = space.positions, space.triangles
    p = pos[tri]
    area = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    out = []
    while len(out) < n:
        f = rng.choice(len(tri), p=area / area.sum())
        w = rng.dirichlet(np.ones(3))
        a = w @ p[f]
        L = scale * np.linalg.norm(p[f].max(0) - p[f].min(0))
        th = rng.uniform(0, 2 * np.pi)
        for _ in range(8):
            b = a + L * np.array([np.cos(th), np.sin(th)])
            try:
                space.fem.locate(b[None])
                out.append(np.stack([a, b]))
                break
            except InputError:
                L *= 0.6
    return np.stack(out)


def random_polylines(space: Space, n: int, points: int, rng: np.random.Generator) -> list[np.ndarray]:
    """n polylines (points, 2) through uniformly random points of the space (facets by area)."""
    pos, tri = space.positions, space.triangles
    p = pos[tri]
    area = 0.5 * np.abs((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    out = []
    for _ in range(n):
        f = rng.choice(len(tri), size=points, p=area / area.sum())
        w = rng.dirichlet(np.ones(3), size=points)
        out.append(np.einsum("pk,pkd->pd", w, p[f]))
    return out


# -- the methods' maps at the FEM nodes ---------------------------------------------------------


@dataclass
class NodalMaps:
    """Each 2D method as nodal latents (Vf, *S) and the clouds G decodes there (Vf, N, 3):
    ``latents`` and ``clouds`` map "ours" (Phi, the space's cache), "harmonic" (the harmonic
    extension of the same boundary latents) and "barycentric" (the baseline)."""

    latents: dict[str, torch.Tensor]
    clouds: dict[str, torch.Tensor]


def nodal_maps(space: Space, generator: Generator) -> NodalMaps:
    """The three 2D methods at the FEM nodes of ``space`` (decodes 2 Vf clouds)."""
    bnd = boundary_values(space.fem, space.latents, space.edge_nodes)
    harm = torch.from_numpy(harmonic_extension(space.fem, bnd.numpy())).float()
    bary = space.baseline_latents().float()
    with torch.no_grad():
        clouds = {k: decode(generator, z, 64).cpu().float() for k, z in (("harmonic", harm), ("barycentric", bary))}
    return NodalMaps({"ours": space.phi.float(), "harmonic": harm, "barycentric": bary},
                     {"ours": space.clouds.float(), **clouds})


METHODS_2D = ("ours", "harmonic", "barycentric")


# -- 1. local smoothness ------------------------------------------------------------------------


def _stats(e: np.ndarray, lin: np.ndarray, chord: np.ndarray) -> dict:
    return {"mean": float(np.mean(e)), "max": float(np.max(e)),
            "mean_ratio_to_linear": float(np.mean(e / np.maximum(lin, 1e-30))),
            "mean_ratio_to_own_chord": float(np.mean(e / np.maximum(chord, 1e-30)))}


def local_smoothness(space: Space, generator: Generator, cfg: EvalConfig, rng: np.random.Generator,
                     maps: NodalMaps | None = None, unremapped: Space | None = None, progress: bool = True) -> dict:
    """Experiment 1 (see the module docstring): per method mean and max path energy, the mean
    ratios to Z-linear and to its own chord; how often ours is below Z-linear and Z-opt; the
    diagnosis of ours (``unremapped``: the same landmarks' space without remapping)."""
    maps = maps or nodal_maps(space, generator)
    paths = random_paths(space, cfg.paths, cfg.path_scale, rng)
    K = cfg.path_nodes
    t = np.linspace(0, 1, K + 1)[:, None]
    t_fine = np.linspace(0, 1, 4 * K + 1)[:, None]
    e = {m: [] for m in METHODS_2D}
    chord = {m: [] for m in METHODS_2D}
    length = {m: [] for m in METHODS_2D}
    chord_len = {m: [] for m in METHODS_2D}
    diag = {"ours_decoded": [], "ours_fine_path": [], "barycentric_decoded": [], "ours_unremapped": []}
    tri = Delaunay(space.positions)
    ends = []
    for a, b in tqdm(paths, desc="local smoothness", disable=not progress, leave=False):
        x = a * (1 - t) + b * t
        for m in METHODS_2D:
            c = space.fem.interpolate(maps.clouds[m], x)
            e[m].append(_segment_energy(c))
            length[m].append(_segment_length(c))
            z_ab = space.fem.interpolate(maps.latents[m], np.stack([a, b]))
            with torch.no_grad():
                ch = decode(generator, linear_path(z_ab[:1], z_ab[1:], K + 1)[0])
            chord[m].append(_segment_energy(ch))
            chord_len[m].append(_segment_length(ch))
            if m == "ours":
                ends.append(z_ab)
        with torch.no_grad():
            diag["ours_decoded"].append(_segment_energy(decode(generator, space.fem.interpolate(maps.latents["ours"], x))))
            s_ = tri.find_simplex(x)
            T = tri.transform[s_]
            lam = np.einsum("pij,pj->pi", T[:, :2], x - T[:, 2])
            w = torch.from_numpy(np.column_stack([lam, 1 - lam.sum(1)])).float()
            zb = torch.einsum("pk,pk...->p...", w, space.latents[tri.simplices[s_]].float())
            diag["barycentric_decoded"].append(_segment_energy(decode(generator, zb)))
        diag["ours_fine_path"].append(_segment_energy(space.fem.interpolate(maps.clouds["ours"], a * (1 - t_fine) + b * t_fine)))
        if unremapped is not None:
            diag["ours_unremapped"].append(_segment_energy(unremapped.clouds_at(x)))
    z = torch.stack(ends).float()  # (P, 2, *S)
    lin = np.array(chord["ours"])  # Z-linear: the straight latent path between Phi's end latents
    geo = optimize_geodesics(generator, z[:, 0], z[:, 1], cfg.geodesic, progress=progress)
    if geo.nodes.shape[1] != K + 1:
        raise RuntimeError(f"Z-opt has {geo.nodes.shape[1] - 1} segments, not {K}: set geodesic.max_nodes")
    opt = geo.energy
    res: dict = {}
    for m in METHODS_2D:
        res[m] = _stats(np.array(e[m]), lin, np.array(chord[m]))
    res["z_linear"] = _stats(lin, lin, lin)
    res["z_opt"] = _stats(opt, lin, lin)
    ours = np.array(e["ours"])
    res.update({"paths": int(len(paths)), "path_nodes": K + 1, "z_opt_nodes": int(geo.nodes.shape[1]),
                "ours_below_linear": float(np.mean(ours < lin)), "ours_below_opt": float(np.mean(ours < opt))})
    # diagnosis of ratio = energy / chord energy = (length / chord length)^2 * (speed factor ratio),
    # the speed factor being energy / length^2 (1 at constant speed)
    d: dict = {}
    for m in METHODS_2D:
        L, Lc, E, Ec = (np.array(v[m]) for v in (length, chord_len, e, chord))
        d[m] = {"length_ratio_squared": float(np.mean((L / np.maximum(Lc, 1e-30)) ** 2)),
                "speed_factor": float(np.mean(E / np.maximum(L ** 2, 1e-30))),
                "chord_speed_factor": float(np.mean(Ec / np.maximum(Lc ** 2, 1e-30)))}
    for k, v in diag.items():
        if v:
            d[k] = {"mean": float(np.mean(v)), "mean_ratio_to_ours": float(np.mean(np.array(v) / ours))}
    res["diagnosis"] = d
    return res


# -- 2. energy over the space -------------------------------------------------------------------


def energy_totals(space: Space, maps: NodalMaps | None = None) -> dict:
    """Experiment 2: total Dirichlet energy of G(Phi), of the barycentric baseline and (given
    the nodal maps) of the harmonic extension, and their ratios."""
    dens = space.energy_density()
    e_phi = float((dens["phi"] * space.fem.area).sum())
    e_base = float((dens["baseline"] * space.fem.area).sum())
    out = {"phi": e_phi, "barycentric": e_base, "ratio": e_phi / e_base}
    if maps is not None:
        e_h = float((cloud_energy(space.fem, maps.clouds["harmonic"].numpy()) * space.fem.area).sum())
        out.update({"harmonic": e_h, "phi_over_harmonic": e_phi / e_h, "harmonic_over_barycentric": e_h / e_base})
    return out


# -- 3. boundary remapping ----------------------------------------------------------------------


def switch_jumps(space: Space, polylines: list[np.ndarray], steps: int, samples: int, flow=None,
                 progress: bool = False) -> dict:
    """Walks along ``polylines`` through ``space``: at every frame s where the shown mesh
    switches from landmark k to l, the Chamfer distance (squared, both directions summed, as
    the switch points use) between k's mesh carried one more step to frame s and l's mesh as
    the walk shows it at s. -> mean, max, switches, walks and the per-switch distances."""
    flow = flow or space.flow
    d = []
    for w, pts in enumerate(tqdm(polylines, desc="switch jumps", disable=not progress, leave=False)):
        x = resample_path(pts, steps)
        clouds = space.clouds_at(x)
        segs = space.walk(pts, steps, flow=flow)
        for prev, nxt in zip(segs[:-1], segs[1:]):
            s = nxt.start
            v_out = advect(prev.frames[-1], clouds[s - 1:s + 1], flow, return_frames=False).numpy()
            a = sample_surface(v_out, space.meshes[prev.landmark].faces, samples, seed=2 * s + w)
            b = sample_surface(nxt.frames[0].numpy(), space.meshes[nxt.landmark].faces, samples, seed=2 * s + w + 1)
            d.append(float(chamfer_distance(torch.from_numpy(a)[None].float(), torch.from_numpy(b)[None].float())[0]))
    arr = np.array(d) if d else np.zeros(0)
    return {"mean": float(arr.mean()) if len(arr) else float("nan"), "max": float(arr.max()) if len(arr) else float("nan"),
            "switches": int(len(arr)), "walks": int(len(polylines)), "distances": arr.tolist()}


def remapping(with_remap: Space, without_remap: Space, cfg: EvalConfig, rng: np.random.Generator,
              progress: bool = True) -> dict:
    """Experiment 3: ``switch_jumps`` along the same random walks in the two spaces of the same
    landmarks (same 2D layout and FEM), with and without remapping."""
    polys = random_polylines(with_remap, cfg.remap_walks, cfg.walk_points, rng)
    w = switch_jumps(with_remap, polys, cfg.steps, cfg.switch_samples, progress=progress)
    wo = switch_jumps(without_remap, polys, cfg.steps, cfg.switch_samples, progress=progress)
    paired = np.array(w["distances"]) < np.array(wo["distances"]) if w["switches"] == wo["switches"] else None
    return {"with": w, "without": wo,
            "spaces": {"with": str(with_remap.path), "without": str(without_remap.path)},
            "switches_lower_with": float(paired.mean()) if paired is not None and len(paired) else None,
            "t_star": {"mean": float(np.mean(with_remap.switch_points()["t_star"])),
                       "at_range_end": int(np.sum((np.abs(with_remap.switch_points()["t_star"] - 0.5)
                                                   >= 0.5 - with_remap.config.switch.t_min - 1e-9))),
                       "edges": int(len(with_remap.edges))}}


# -- 6. the flow's smoothing lambda -------------------------------------------------------------


def spgan_frame_scale(space: Space) -> float:
    """r^2: the median squared bounding-sphere radius (about the bounding-box center) of the
    landmark meshes in the working frame; lambda in SP-GAN's frame (unit sphere) is
    lambda_working / r^2 (see the module docstring)."""
    r2 = []
    for m in space.meshes:
        v = np.asarray(m.vertices, dtype=np.float64)
        c = 0.5 * (v.min(0) + v.max(0))
        r2.append(float(((v - c) ** 2).sum(1).max()))
    return float(np.median(r2))


def lambda_sweep(space: Space, cfg: EvalConfig, rng: np.random.Generator, progress: bool = True) -> dict:
    """Experiment 6: for each lambda of ``cfg.lambdas`` (SP-GAN's frame) and the space's own,
    the switch jump along random walks (``switch_jumps``), the EMD at t = 1 of random pair
    deformations and the fraction of the source-target Chamfer distance left at t = 1. The
    switch points stay those the space was built with (computed with its own lambda)."""
    r2 = spgan_frame_scale(space)
    polys = random_polylines(space, cfg.sweep_walks, cfg.walk_points, rng)
    pairs = landmark_pairs(len(space.names), cfg.sweep_pairs, rng)[: cfg.sweep_pairs]
    lams = sorted(set([float(lam) * r2 for lam in cfg.lambdas] + [float(space.flow.smoothing)]))
    rows = []
    tgt = {j: sample_surface(space.meshes[j].vertices, space.meshes[j].faces, cfg.samples, seed=1) for _, j in pairs}
    for lam in tqdm(lams, desc="lambda sweep", disable=not progress, leave=False):
        flow = replace(space.flow, smoothing=lam)
        jumps = switch_jumps(space, polys, cfg.steps, cfg.switch_samples, flow)
        em, left = [], []
        for i, j in pairs:
            d = space.deform(i, j, steps=cfg.steps, flow=flow)
            src = sample_surface(d.frames[0].numpy(), d.faces, cfg.samples, seed=3)
            end = sample_surface(d.frames[-1].numpy(), d.faces, cfg.samples, seed=3)
            em.append(float(emd(end, tgt[j])))
            c0 = float(chamfer_distance(torch.from_numpy(src)[None].float(), torch.from_numpy(tgt[j])[None].float())[0])
            c1 = float(chamfer_distance(torch.from_numpy(end)[None].float(), torch.from_numpy(tgt[j])[None].float())[0])
            left.append(c1 / max(c0, 1e-30))
        rows.append({"lambda": lam, "lambda_spgan": lam / r2, "is_space_default": lam == float(space.flow.smoothing),
                     "switch_mean": jumps["mean"], "switch_max": jumps["max"], "switches": jumps["switches"],
                     "emd_mean": float(np.mean(em)), "chamfer_left": float(np.mean(left))})
    return {"r2": r2, "frame": "working (bounding-box longest side 1); lambda_spgan = lambda / r2",
            "pairs": [list(p) for p in pairs], "walks": len(polys), "rows": rows}


# -- 5. free-form walks -------------------------------------------------------------------------


@dataclass
class Walk:
    """A random walk of experiment 5: its 2D polyline points (3, 2), the segments of the shown
    meshes over its frames, and the landmark nearest to its end."""

    points: np.ndarray
    segments: list[WalkSegment]
    nearest_end: int


def random_walks(space: Space, cfg: EvalConfig, rng: np.random.Generator) -> list[Walk]:
    """Experiment 5: ``cfg.walks`` walks of ``cfg.steps`` steps, each from a random landmark
    through the ends of two random paths."""
    walks = []
    for _ in range(cfg.walks):
        k = int(rng.integers(len(space.names)))
        pts = [space.positions[k]] + [p[0, 1] for p in [random_paths(space, 1, 1.0, rng) for _ in range(2)]]
        pts = np.stack(pts)
        segs = space.walk(pts, cfg.steps)
        end = int(space.nearest_landmark(resample_path(pts, cfg.steps)[-1:])[0])
        walks.append(Walk(pts, segs, end))
    return walks
