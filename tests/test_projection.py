"""Latent projection with the shipped chair generator."""

from __future__ import annotations

import numpy as np
import torch

from shapespace.generators import load_generator
from shapespace.landmarks.projection import ProjectionConfig, chamfer_fit, project
from shapespace.shapes import generate


def test_projection_fits_unseen_shapes_and_keeps_the_best_restart():
    G = load_generator("chair")
    shapes = [generate("chair", 3_000_000 + k) for k in range(3)]
    cfg = ProjectionConfig(iterations=60, start_points=1024, max_points=2048, double_every=30, restarts=2)
    res = project(G, [(s.vertices, s.faces) for s in shapes], cfg, progress=False)
    assert res.latents.shape == (3, 128) and res.restart_chamfer.shape == (3, 2)
    np.testing.assert_allclose(res.chamfer, res.restart_chamfer.min(axis=1))
    assert (res.fit < 0.03).all(), res.fit
    # without the encoder's start, random restarts alone still get somewhere sensible
    cold = project(G, [(s.vertices, s.faces) for s in shapes], ProjectionConfig(
        iterations=60, start_points=1024, max_points=2048, double_every=30, restarts=2, use_encoder=False),
        progress=False)
    assert (cold.fit < 0.06).all() and (cold.fit >= res.fit - 0.01).all()


def test_chamfer_fit_is_scale_free():
    x = torch.rand(1, 500, 3)
    y = x + 0.01
    f1, f2 = chamfer_fit(x, y), chamfer_fit(10 * x, 10 * y)
    torch.testing.assert_close(f1, f2)
