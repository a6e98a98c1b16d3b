"""Argument checks and pixel conversions shared by the renderer's modules.

Images are (H, W, 3) arrays: floats in [0, 1] while rendering, uint8 once finished.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def vec3(x, name: str) -> tuple[float, float, float]:
    """3 finite numbers (a point, direction or RGB color) -> a tuple; ValueError otherwise."""
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def size_wh(size: Sequence[int]) -> tuple[int, int]:
    """An image size ``(width, height)`` in pixels (as in PIL), both positive."""
    w, h = (int(s) for s in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"size must be positive (width, height), got {size!r}")
    return w, h


def downsample(img: np.ndarray, ss: int) -> np.ndarray:
    """(H*ss, W*ss, C) -> (H, W, C) by box filtering (the supersampling anti-alias)."""
    if ss == 1:
        return img
    h, w = img.shape[0] // ss, img.shape[1] // ss
    return img.reshape(h, ss, w, ss, -1).mean(axis=(1, 3))


def to_uint8(img: np.ndarray) -> np.ndarray:
    """Floats in [0, 1] (any shape) -> uint8, rounded and clipped."""
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def as_rgb_uint8(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 3) or (H, W, 4) uint8, integer or [0, 1] float image -> (H, W, 3) uint8."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3) image, got shape {a.shape}")
    a = a[:, :, :3]
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating):
            a = to_uint8(a)
        else:
            a = np.clip(a, 0, 255).astype(np.uint8)
    return a
