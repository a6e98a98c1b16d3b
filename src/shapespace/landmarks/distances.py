"""Distances between generated landmark shapes in dense correspondence (paper 4.4, A.2).

Because G's i-th output point corresponds across shapes, the distance between two shapes is
the mean distance between corresponding points: no matching is needed. The 2D embedding is
built from these distances.

Shapes: n landmarks, S the latent shape, N generator points.
"""

from __future__ import annotations

import numpy as np
import torch

from shapespace.generators.base import Generator, decode
from shapespace.geometry import pairwise_correspondence_distance


def shape_distances(generator: Generator, latents: torch.Tensor) -> np.ndarray:
    """(n, *S) latents -> (n, n) dense-correspondence distances between the G(z_i)
    (mean over template points of the distance between corresponding points)."""
    with torch.no_grad():
        pts = decode(generator, latents).cpu().double()
    return pairwise_correspondence_distance(pts, reduction="mean").numpy()


__all__ = ["shape_distances"]
