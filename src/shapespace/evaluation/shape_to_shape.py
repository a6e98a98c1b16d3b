"""Experiment 4 of the report (the paper's table 1): deforming one landmark into another.

Pairs: the landmarks are split at random into two folds (``distribution.folds``) and ordered
pairs are drawn within each fold (all of them when a fold has at most half of
``EvalConfig.pairs``, else that many random ones), so that each pair can be scored against the
other fold's landmarks, a reference set without its source and target.

Rows, each a set of shapes at t = 0.5 and t = 1 of the pair's deformation:
- ``source``: the undeformed source at both times (t = 0): what a method that does not move
  the mesh scores; the upper bound of the distance, the floor of the coverage.
- ``ours``: our deformation through the space (the straight 2D path between the landmarks).
- ``z_linear``: the same flow along the straight latent path.
- ``generator_meshed``: the generator's clouds meshed by marching cubes (scikit-image), at the
  path's midpoint latent and at the target's projection.
- ``shapeflow``: the ShapeFlow baseline (``evaluation.shapeflow``), trained on the landmarks.
- ``generator_target``: the generator's own clouds there, unmeshed (t = 1: the target's
  projection): how close the generator itself comes, the bound our deformation inherits.

Scores: EMD between the shape at t = 1 and the target mesh (surface samples; a cloud row is a
random subset of its points); coverage, 1 - EMD / EMD(source, target) per pair (the share of
the source-to-target distance a method covers: 0 for ``source``); KID with a 95% bootstrap
interval, and FD on a reduced feature space where the sets are large enough
(``distribution.kid_table``), from the features of the shipped PointNet classifier (trained on
the procedural families only).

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
from shapespace.errors import InputError
from shapespace.evaluation.classifier import PointNetClassifier, features
from shapespace.evaluation.config import EvalConfig
from shapespace.evaluation.distribution import FoldSet, folds, kid_table
from shapespace.evaluation.shapeflow import ShapeFlow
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
    (vertices (V', 3), faces (F', 3)) and ShapeFlow's deformed source at t = 1 (V, 3) (None
    without ShapeFlow)."""

    i: int
    j: int
    ours: Deformation
    linear_frames: torch.Tensor
    meshed: tuple[np.ndarray, np.ndarray]
    shapeflow: np.ndarray | None = None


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


def fold_pairs(n: int, k: int, rng: np.random.Generator) -> tuple[list[np.ndarray], list[list[tuple[int, int]]]]:
    """The two folds of n landmarks and, within each, its ordered pairs (``landmark_pairs`` of
    the fold with k / 2 pairs), as landmark indices."""
    fs = folds(n, rng)
    return fs, [[(int(f[a]), int(f[b])) for a, b in landmark_pairs(len(f), max(1, k // 2), rng)] for f in fs]


SHAPE_TO_SHAPE_METHODS = ("source", "ours", "z_linear", "generator_meshed", "shapeflow", "generator_target")


def shape_to_shape(space: Space, generator: Generator, classifier: PointNetClassifier, cfg: EvalConfig,
                   rng: np.random.Generator, progress: bool = True,
                   shapeflow: ShapeFlow | None = None) -> tuple[dict, list[PairExample]]:
    """Experiment 4 (see the module docstring): per row of ``SHAPE_TO_SHAPE_METHODS`` (the
    ShapeFlow row only given ``shapeflow``) the EMD to the target at t = 1, the coverage and
    the KID / FD against the other fold's landmarks; and the first three pairs as
    ``PairExample``s."""
    n = len(space.names)
    if n < 4:
        raise InputError(space.path, f"shape to shape needs at least 4 landmarks (two folds of two), not {n}")
    fs, fpairs = fold_pairs(n, cfg.pairs, rng)
    methods = [m for m in SHAPE_TO_SHAPE_METHODS if m != "shapeflow" or shapeflow is not None]
    samp = lambda v, f, s: sample_surface(v, f, cfg.samples, seed=s)  # noqa: E731
    landmark_samples = [samp(m.vertices, m.faces, 2) for m in space.meshes]
    target = {j: samp(space.meshes[j].vertices, space.meshes[j].faces, 1) for p in fpairs for _, j in p}
    half = cfg.steps // 2
    # per method and fold: the scored clouds (t = 0.5, then t = 1 of each pair), per method the EMDs
    clouds = {m: [[] for _ in fs] for m in methods}
    emds = {m: [] for m in methods}
    examples = []
    flat = [(f, i, j) for f, p in enumerate(fpairs) for i, j in p]
    # the generator rows: as many of its points as the surface samples (EMD matches equal sets),
    # one subset for every pair (repeats for a generator of fewer points)
    r7 = np.random.default_rng(cfg.seed + 7)
    n_gen = generator.n_points
    pick = r7.permutation(n_gen)[: cfg.samples] if n_gen >= cfg.samples else r7.choice(n_gen, cfg.samples)
    for f, i, j in tqdm(flat, desc="shape to shape", disable=not progress, leave=False):
        mi = space.meshes[i]
        d = space.deform(i, j, steps=cfg.steps)
        lin = path_clouds(generator, linear_path(space.latents[i:i + 1], space.latents[j:j + 1], 2)[0], cfg.steps)
        fl = advect(mi.vertices, lin, space.flow)
        zm = space.latents_at(0.5 * (space.positions[i] + space.positions[j]))[0]
        with torch.no_grad():
            gen = {0.5: decode(generator, zm[None])[0].numpy(), 1.0: decode(generator, space.latents[j:j + 1])[0].numpy()}
        src = samp(mi.vertices, mi.faces, 3)
        at = {"source": (src, src),
              "ours": tuple(samp(d.frames[k].numpy(), mi.faces, 3) for k in (half, cfg.steps)),
              "z_linear": tuple(samp(fl[k].numpy(), mi.faces, 3) for k in (half, cfg.steps))}
        meshed = [mesh_cloud(gen[t], cfg.grid) for t in (0.5, 1.0)]
        at["generator_meshed"] = tuple(samp(v, fc, 3) for v, fc in meshed)
        at["generator_target"] = (gen[0.5][pick], gen[1.0][pick])
        sf_end = None
        if shapeflow is not None:
            sf = shapeflow.frames(mi.vertices, i, j, [0.5, 1.0])
            at["shapeflow"] = tuple(samp(sf[k], mi.faces, 3) for k in (0, 1))
            sf_end = sf[1]
        for m in methods:
            clouds[m][f] += list(at[m])
            emds[m].append(float(emd(at[m][1], target[j])))
        if len(examples) < 3:
            examples.append(PairExample(i, j, d, fl, meshed[1], sf_end))
    refs = [features(classifier, np.stack([landmark_samples[k] for k in fs[1 - f]])) for f in range(len(fs))]
    pair_of_row = [np.repeat(np.arange(len(p)), 2) for p in fpairs]
    sets = {m: [FoldSet(features(classifier, np.stack(clouds[m][f])), pair_of_row[f], refs[f]) for f in range(len(fs))]
            for m in methods}
    dist = kid_table(sets, baseline="ours", resamples=cfg.resamples, fd_dim=cfg.fd_dim, seed=cfg.seed)
    base = np.array(emds["source"])
    res: dict = {"pairs": [list(p) for fp in fpairs for p in fp], "folds": [f.tolist() for f in fs],
                 "shapes_scored": int(sum(len(c) for c in clouds["ours"])),
                 "reference": [len(r) for r in refs], "feature_dim": int(refs[0].shape[1]),
                 "distribution": dist.pop("_settings"), "methods": methods}
    for m in methods:
        e = np.array(emds[m])
        res[m] = {"emd_mean": float(e.mean()), "emd_max": float(e.max()),
                  "coverage": float(np.mean(1.0 - e / np.maximum(base, 1e-30))), **dist[m]}
    return res, examples


__all__ = ["SHAPE_TO_SHAPE_METHODS", "PairExample", "fold_pairs", "landmark_pairs", "mesh_cloud", "shape_to_shape"]
