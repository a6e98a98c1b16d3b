"""Training data for the generators: surface-sample pools of a procedural family or a mesh
folder, and the sampling prior fitted to a trained encoder's means on such a pool."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from shapespace.geometry import sample_surface
from shapespace.meshes import load_meshes
from shapespace.shapes import CATEGORIES, generate


def build_point_pool(source: str | Path, n_shapes: int, pool_points: int, data_seed: int,
                     up: str = "y", forward: str = "-z") -> tuple[np.ndarray, list[str]]:
    """(S, pool_points, 3) float32 surface samples and shape names, from a procedural category
    name (``chair``, ``table``, ``airplane``) or a mesh file/folder."""
    meshes: list[tuple[str, np.ndarray, np.ndarray]] = []
    if str(source) in CATEGORIES:
        # seeds offset from 0 so held-out evaluation shapes (seeds from 10^6) never overlap
        for k in tqdm(range(n_shapes), desc=f"generating {source} shapes", leave=False):
            s = generate(str(source), data_seed * 100_003 + k)
            meshes.append((s.name, s.vertices, s.faces))
    else:
        for m in load_meshes(source, up=up, forward=forward):
            meshes.append((m.name, m.vertices, m.faces))
    pool = np.stack([sample_surface(v, f, pool_points, seed=data_seed * 7919 + i).astype(np.float32)
                     for i, (_, v, f) in enumerate(tqdm(meshes, desc="sampling surfaces", leave=False))])
    return pool, [n for n, _, _ in meshes]


def fit_latent_prior(G, encoder, pool: torch.Tensor, points: int = 2048, batch: int = 64,
                     ridge: float = 1e-4) -> None:
    """Fit N(mean, cov) to the encoder means of the (S, P, 3) training pool and make it the
    generator's sampling prior (``set_latent_prior``); ``ridge`` keeps cov positive definite."""
    encoder.eval()
    with torch.no_grad():
        mu = torch.cat([encoder(pool[i:i + batch, :points].to(G.device))[0].double()
                        for i in range(0, pool.shape[0], batch)])
    loc = mu.mean(0)
    cov = torch.cov(mu.T) + ridge * torch.eye(mu.shape[1], dtype=mu.dtype, device=mu.device)
    G.set_latent_prior(loc.float(), torch.linalg.cholesky(cov).float())
