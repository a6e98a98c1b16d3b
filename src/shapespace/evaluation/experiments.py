"""The paper's experiments (section 7) on a built space: the numbers of the report.

1. Local smoothness of Phi (table 2): random straight 2D paths, each as long as half the
   bounding-box diagonal of the Delaunay facet it starts in; the discrete Dirichlet energy
   (``landmarks.geodesics`` module docstring) of the path through Phi (the cached node clouds,
   as inference sees them) versus the straight latent path between the same end latents
   (Z-linear) and an optimized latent geodesic between them (Z-opt).
2. Energy over the space (figure 7): the Dirichlet energy of Phi and of the barycentric-latent
   baseline, from their per-element densities.
3. Boundary remapping (table 3): at random Delaunay edges, the Chamfer distance between the two
   deforming meshes where the shown mesh switches: at the switch point t* (with remapping)
   and at t = 0.5 (without).
4. Shape to shape (table 1): for random landmark pairs, EMD between the deformed source at
   t = 1 and the target mesh, and Frechet distances (t = 0.5, 1) between classifier features of
   the deformed shapes and of the landmark collection; for our deformation through the space,
   the deformation along the straight latent path, and the generator's own clouds meshed by
   marching cubes (scikit-image) over a splatted density.
5. Free-form walks (figure 10): random walks from landmarks (pictured as filmstrips).

Seeds are fixed (``EvalConfig.seed``); every number is recomputed. The stored results of the
space are read through its ``Space`` accessors only.

Shapes: n landmarks, P surface samples, T+1 frames, V mesh vertices, N generator points,
S the latent shape.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.ndimage import gaussian_filter
from scipy.spatial import Delaunay
from skimage.measure import marching_cubes
from tqdm.auto import tqdm

from shapespace.deform import Deformation, WalkSegment, advect, path_clouds, switch_point
from shapespace.errors import InputError
from shapespace.evaluation.classifier import PointNetClassifier, features, frechet_distance
from shapespace.generators.base import Generator, decode
from shapespace.geometry import emd, sample_surface
from shapespace.landmarks.geodesics import GeodesicConfig, linear_path, optimize_geodesics, path_energy
from shapespace.space import Space, resample_path

__all__ = ["EvalConfig", "PairExample", "Walk", "energy_totals", "local_smoothness", "mesh_cloud", "random_paths",
           "random_walks", "remapping", "shape_to_shape"]


@dataclass
class EvalConfig:
    seed: int = 0
    paths: int = 24  # experiment 1
    path_nodes: int = 16  # segments per path
    path_scale: float = 0.5  # path length / the facet's bounding-box diagonal
    geodesic: GeodesicConfig = field(default_factory=lambda: GeodesicConfig(iterations=120, subdivide_every=60,
                                                                            init_nodes=8, max_nodes=16))
    switch_edges: int = 10  # experiment 3
    pairs: int = 8  # experiment 4
    samples: int = 1024  # surface samples for EMD and features
    steps: int = 180  # flow steps of deformations and walks
    grid: int = 64  # marching-cubes resolution of the meshed-generator baseline
    walks: int = 3  # experiment 5


def _segment_energy(clouds: torch.Tensor) -> float:
    """Discrete Dirichlet energy of clouds (K+1, N, 3) along a path: K sum_k mean_i |d|^2."""
    d = (clouds[1:] - clouds[:-1]).double().square().sum(-1).mean(-1)
    return float((len(clouds) - 1) * d.sum())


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


# -- 1. local smoothness ------------------------------------------------------------------------


def _barycentric_energies(space: Space, generator: Generator, paths: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The baseline along the same 2D paths (n, 2, 2) at parameters t (K+1, 1): G at the
    barycentric blend of the Delaunay facet's landmark latents. -> (n,) energies."""
    tri = Delaunay(space.positions)
    bary = []
    for a, b in paths:
        x = a * (1 - t) + b * t
        s_ = tri.find_simplex(x)
        T = tri.transform[s_]
        lam = np.einsum("pij,pj->pi", T[:, :2], x - T[:, 2])
        w = torch.from_numpy(np.column_stack([lam, 1 - lam.sum(1)])).float()
        zb = torch.einsum("pk,pk...->p...", w, space.latents[tri.simplices[s_]].float())
        with torch.no_grad():
            bary.append(_segment_energy(decode(generator, zb)))
    return np.array(bary)


def local_smoothness(space: Space, generator: Generator, cfg: EvalConfig, rng: np.random.Generator,
                     progress: bool = True) -> dict:
    """Experiment 1: per method (ours, z_opt, z_linear, barycentric) mean and max path energy
    and the mean ratio to Z-linear; how often ours is below Z-linear and Z-opt."""
    paths = random_paths(space, cfg.paths, cfg.path_scale, rng)
    K = cfg.path_nodes
    t = np.linspace(0, 1, K + 1)[:, None]
    ours, ends = [], []
    for a, b in paths:
        x = a * (1 - t) + b * t
        ours.append(_segment_energy(space.clouds_at(x)))
        ends.append(space.latents_at(np.stack([a, b])))
    bary = _barycentric_energies(space, generator, paths, t)
    z = torch.stack(ends).float()  # (n, 2, *S)
    with torch.no_grad():
        lin = path_energy(generator, linear_path(z[:, 0], z[:, 1], K + 1)).cpu().numpy()
    geo = optimize_geodesics(generator, z[:, 0], z[:, 1], cfg.geodesic, progress=progress)
    ours = np.array(ours)
    res = {}
    for name, e in (("ours", ours), ("z_opt", geo.energy), ("z_linear", lin), ("barycentric", bary)):
        res[name] = {"mean": float(np.mean(e)), "max": float(np.max(e)),
                     "mean_ratio_to_linear": float(np.mean(e / np.maximum(lin, 1e-30)))}
    res["paths"] = int(len(paths))
    res["ours_below_linear"] = float(np.mean(ours < lin))
    res["ours_below_opt"] = float(np.mean(ours < geo.energy))
    return res


# -- 2. energy over the space -------------------------------------------------------------------


def energy_totals(space: Space) -> dict:
    """Experiment 2: total Dirichlet energy of Phi and of the barycentric baseline, and their ratio."""
    dens = space.energy_density()
    e_phi = float((dens["phi"] * space.fem.area).sum())
    e_base = float((dens["baseline"] * space.fem.area).sum())
    return {"phi": e_phi, "baseline": e_base, "ratio": e_phi / e_base}


# -- 3. boundary remapping ----------------------------------------------------------------------


def remapping(space: Space, generator: Generator, cfg: EvalConfig, rng: np.random.Generator,
              progress: bool = True) -> dict:
    """Experiment 3: Chamfer distance at the switch, with (t*) and without (t = 0.5) remapping,
    on random edges, along the edges' geodesics before remapping."""
    geo = torch.from_numpy(space.geodesics()["nodes"])
    sc = space.config.switch
    edges = rng.choice(len(space.edges), size=min(cfg.switch_edges, len(space.edges)), replace=False)
    with_r, without = [], []
    for e in tqdm(edges, desc="switch points", disable=not progress, leave=False):
        i, j = space.edges[e]
        sp = switch_point(space.meshes[i], space.meshes[j], geo[e], generator, sc, space.flow)
        with_r.append(sp.d_star)
        without.append(sp.d_half)
    w, wo = np.array(with_r), np.array(without)
    return {"edges": int(len(edges)), "with_remapping": {"mean": float(w.mean()), "max": float(w.max())},
            "without_remapping": {"mean": float(wo.mean()), "max": float(wo.max())},
            "edges_improved": float(np.mean(w < wo - 1e-12))}


# -- 4. shape to shape --------------------------------------------------------------------------


def mesh_cloud(points: np.ndarray, grid: int = 64, sigma: float = 1.2) -> tuple[np.ndarray, np.ndarray]:
    """A surface through a point cloud (N, 3): marching cubes of its Gaussian-splatted density
    at the level that keeps the density's mode shape (scikit-image). Returns (V, 3), (F, 3)."""
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0), p.max(0)
    pad = 0.08 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    h = (hi - lo).max() / (grid - 1)
    dims = np.ceil((hi - lo) / h).astype(int) + 1
    vol = np.zeros(dims)
    idx = np.clip(((p - lo) / h).round().astype(int), 0, dims - 1)
    np.add.at(vol, tuple(idx.T), 1.0)
    vol = gaussian_filter(vol, sigma)
    level = 0.3 * np.percentile(vol[tuple(idx.T)], 50)
    v, f, _, _ = marching_cubes(vol, level=level)
    return v * h + lo, f.astype(np.int64)


@dataclass
class PairExample:
    """One landmark pair of experiment 4, for its filmstrip: source i, target j, our deformation,
    the frames (T+1, V, 3) along the straight latent path, the meshed generator cloud at t = 1
    (vertices (V', 3), faces (F', 3))."""

    i: int
    j: int
    ours: Deformation
    linear_frames: torch.Tensor
    meshed: tuple[np.ndarray, np.ndarray]


def _random_pairs(n: int, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    pairs = []
    while len(pairs) < min(k, n * (n - 1)):
        i, j = rng.choice(n, 2, replace=False)
        if (i, j) not in pairs:
            pairs.append((int(i), int(j)))
    return pairs


def shape_to_shape(space: Space, generator: Generator, classifier: PointNetClassifier, cfg: EvalConfig,
                   rng: np.random.Generator, progress: bool = True) -> tuple[dict, list[PairExample]]:
    """Experiment 4: EMD to the target and Frechet distances to the collection per method
    (ours, z_linear, generator_meshed); and the first three pairs as ``PairExample``s."""
    pairs = _random_pairs(len(space.names), cfg.pairs, rng)
    samp = lambda v, f, s: sample_surface(v, f, cfg.samples, seed=s)  # noqa: E731
    target = {j: samp(space.meshes[j].vertices, space.meshes[j].faces, 1) for _, j in pairs}
    collection = np.stack([samp(m.vertices, m.faces, 2) for m in space.meshes])
    methods = ("ours", "z_linear", "generator_meshed")
    emds = {m: [] for m in methods}
    clouds_at = {m: {0.5: [], 1.0: []} for m in methods}
    examples = []
    half = cfg.steps // 2
    for i, j in tqdm(pairs, desc="shape to shape", disable=not progress, leave=False):
        mi = space.meshes[i]
        d = space.deform(i, j, steps=cfg.steps)
        lin = path_clouds(generator, linear_path(space.latents[i:i + 1], space.latents[j:j + 1], 2)[0], cfg.steps)
        fl = advect(mi.vertices, lin, space.flow)
        zm = space.latents_at(0.5 * (space.positions[i] + space.positions[j]))[0]
        with torch.no_grad():
            gen = {0.5: decode(generator, zm[None])[0].numpy(), 1.0: decode(generator, space.latents[j:j + 1])[0].numpy()}
        for m, frames in (("ours", d.frames), ("z_linear", fl)):
            for t, k in ((0.5, half), (1.0, cfg.steps)):
                clouds_at[m][t].append(samp(frames[k].numpy(), mi.faces, 3))
        for t in (0.5, 1.0):
            v, f = mesh_cloud(gen[t], cfg.grid)
            clouds_at["generator_meshed"][t].append(samp(v, f, 3))
            if t == 1.0:
                recon = (v, f)
        for m in methods:
            emds[m].append(float(emd(clouds_at[m][1.0][-1], target[j])))
        if len(examples) < 3:
            examples.append(PairExample(i, j, d, fl, recon))
    fc = features(classifier, collection)
    res = {"pairs": [list(p) for p in pairs], "emd": {}, "frechet": {}}
    for m in methods:
        res["emd"][m] = {"mean": float(np.mean(emds[m])), "max": float(np.max(emds[m]))}
        res["frechet"][m] = {str(t): frechet_distance(features(classifier, np.stack(clouds_at[m][t])), fc)
                             for t in (0.5, 1.0)}
    return res, examples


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
