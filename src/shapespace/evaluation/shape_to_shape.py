"""Experiment 4 of the report (the paper's table 1): deforming one landmark into another.

Landmark pairs (all ordered pairs when there are at most ``EvalConfig.pairs``, else that many
random ones), three methods: our deformation through the space, the same flow along the straight
latent path (Z-linear), and the generator's own clouds meshed by marching cubes (scikit-image).
Scores: EMD between the deformed source at t = 1 and the target mesh; Frechet distance (FD) and
kernel inception distance (KID, unbiased) between classifier features of the deformed shapes at
t in {0.5, 1} pooled and of the landmark collection (KID on features divided by the collection's
rms feature, so its cubic kernel sees unit-scale features).

Shapes: n landmarks, P surface samples, T+1 frames, V mesh vertices, N generator points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.ndimage import gaussian_filter
from skimage.measure import marching_cubes
from tqdm.auto import tqdm

from shapespace.deform import Deformation, advect, path_clouds
from shapespace.evaluation.classifier import (
    PointNetClassifier,
    features,
    frechet_distance,
    kernel_inception_distance,
)
from shapespace.evaluation.config import EvalConfig
from shapespace.generators.base import Generator, decode
from shapespace.geometry import emd, sample_surface
from shapespace.landmarks.geodesics import linear_path
from shapespace.space import Space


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


def landmark_pairs(n: int, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """All ordered pairs of n landmarks when there are at most k of them, else k random ones."""
    if n * (n - 1) <= k:
        return [(i, j) for i in range(n) for j in range(n) if i != j]
    pairs: list[tuple[int, int]] = []
    while len(pairs) < k:
        i, j = rng.choice(n, 2, replace=False)
        if (int(i), int(j)) not in pairs:
            pairs.append((int(i), int(j)))
    return pairs


SHAPE_TO_SHAPE_METHODS = ("ours", "z_linear", "generator_meshed")


def shape_to_shape(space: Space, generator: Generator, classifier: PointNetClassifier, cfg: EvalConfig,
                   rng: np.random.Generator, progress: bool = True) -> tuple[dict, list[PairExample]]:
    """Experiment 4: per method (ours, z_linear, generator_meshed) the EMD to the target at
    t = 1, and FD and KID between the features of its shapes at t = 0.5 and 1 (pooled) and of
    the landmark collection; and the first three pairs as ``PairExample``s."""
    pairs = landmark_pairs(len(space.names), cfg.pairs, rng)
    samp = lambda v, f, s: sample_surface(v, f, cfg.samples, seed=s)  # noqa: E731
    target = {j: samp(space.meshes[j].vertices, space.meshes[j].faces, 1) for _, j in pairs}
    collection = np.stack([samp(m.vertices, m.faces, 2) for m in space.meshes])
    emds = {m: [] for m in SHAPE_TO_SHAPE_METHODS}
    clouds_at = {m: {0.5: [], 1.0: []} for m in SHAPE_TO_SHAPE_METHODS}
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
        recon = None
        for t in (0.5, 1.0):
            v, f = mesh_cloud(gen[t], cfg.grid)
            clouds_at["generator_meshed"][t].append(samp(v, f, 3))
            if t == 1.0:
                recon = (v, f)
        for m in SHAPE_TO_SHAPE_METHODS:
            emds[m].append(float(emd(clouds_at[m][1.0][-1], target[j])))
        if len(examples) < 3:
            examples.append(PairExample(i, j, d, fl, recon))
    fc = features(classifier, collection)
    # KID's kernel (x.y / D + 1)^3 expects features of unit scale: one scale for every method,
    # the collection's rms feature
    kscale = float(np.sqrt((fc ** 2).mean()))
    res: dict = {"pairs": [list(p) for p in pairs], "all_pairs": len(pairs) == len(space.names) * (len(space.names) - 1),
                 "shapes_scored": 2 * len(pairs), "collection": len(collection), "feature_dim": int(fc.shape[1]),
                 "kid_feature_scale": kscale}
    for m in SHAPE_TO_SHAPE_METHODS:
        f_all = features(classifier, np.stack(clouds_at[m][0.5] + clouds_at[m][1.0]))
        k = kernel_inception_distance(f_all / kscale, fc / kscale)
        res[m] = {"emd_mean": float(np.mean(emds[m])), "emd_max": float(np.max(emds[m])),
                  "fd": frechet_distance(f_all, fc), "kid": k["kid"], "kid_std": k["std"],
                  "fd_by_t": {str(t): frechet_distance(features(classifier, np.stack(clouds_at[m][t])), fc)
                              for t in (0.5, 1.0)}}
    return res, examples


__all__ = ["SHAPE_TO_SHAPE_METHODS", "PairExample", "landmark_pairs", "mesh_cloud", "shape_to_shape"]
