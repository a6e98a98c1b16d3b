"""Sphere templates: the fixed point set whose i-th point becomes the i-th output point."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from shapespace.errors import InputError


def fibonacci_sphere(n: int) -> torch.Tensor:
    """(n, 3) near-uniform, deterministic points on the unit sphere (golden-angle spiral)."""
    i = np.arange(n, dtype=np.float64) + 0.5
    y = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - y * y, 0.0, None))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    pts = np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)
    return torch.from_numpy(pts).float()


def load_template_xyz(path: str | Path) -> torch.Tensor:
    """(N, 3) template from an ``.xyz`` text file (SP-GAN's ``template/balls/N.xyz``).

    Normalized as SP-GAN does: centered on its mean, scaled to unit max radius.
    """
    try:
        pts = np.loadtxt(path, dtype=np.float64, ndmin=2)[:, :3]
    except (OSError, ValueError, IndexError) as e:
        raise InputError(path, f"not a readable .xyz point file ({e.__class__.__name__})") from None
    if pts.shape[0] < 4 or not np.isfinite(pts).all():
        raise InputError(path, "template needs at least 4 finite points")
    pts = pts - pts.mean(axis=0)
    pts /= np.linalg.norm(pts, axis=1).max()
    return torch.from_numpy(pts).float()
