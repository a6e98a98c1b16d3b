"""Pictures made of rendered images and of the 2D space: grids and filmstrips, PNG files,
colors (a viridis-like colormap, the landmarks' palette, template-correspondence colors) and
the map of an exploration space with the one transform from space coordinates to its pixels.

Images are (H, W, 3) uint8 arrays. Shapes: n landmarks, N template points, P 2D points.
"""

from __future__ import annotations

import base64
import colorsys
import html
import io
import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy.spatial import Delaunay

from shapespace.render._image import as_rgb_uint8, to_uint8, vec3
from shapespace.store.atomic import atomic_open

__all__ = ["MapTransform", "colormap", "filmstrip", "html_figure", "image_grid", "landmark_palette", "png_bytes",
           "save_png", "space_map", "template_colors"]


# -- layout and output ----------------------------------------------------------------------------


def image_grid(
    images: Sequence[np.ndarray],
    ncols: int,
    labels: Sequence[str] | None = None,
    pad: int = 4,
    background: Sequence[float] = (1.0, 1.0, 1.0),
) -> np.ndarray:
    """Tile (H, W, 3) uint8 images into a grid; returns (H', W', 3) uint8.

    Cells are the size of the largest image (smaller ones are centered), separated and framed
    by ``pad`` pixels. With ``labels`` (one per image) a caption strip in PIL's default font is
    drawn under each cell.
    """
    imgs = [as_rgb_uint8(im) for im in images]
    if not imgs:
        raise ValueError("image_grid needs at least one image")
    if labels is not None and len(labels) != len(imgs):
        raise ValueError("labels must have one entry per image")
    ncols = max(1, min(int(ncols), len(imgs)))
    nrows = -(-len(imgs) // ncols)
    pad = max(0, int(pad))
    ch = max(im.shape[0] for im in imgs)
    cw = max(im.shape[1] for im in imgs)
    font = ImageFont.load_default() if labels is not None else None
    label_h = 0
    if labels is not None:
        probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
        hs = [probe.textbbox((0, 0), str(t) or " ", font=font)[3] for t in labels]
        label_h = max(hs) + 4
    H = nrows * (ch + label_h) + (nrows + 1) * pad
    W = ncols * cw + (ncols + 1) * pad
    out = np.empty((H, W, 3), dtype=np.uint8)
    out[:] = to_uint8(np.asarray(vec3(background, "background")))
    for i, im in enumerate(imgs):
        r, c = divmod(i, ncols)
        top = pad + r * (ch + label_h + pad) + (ch - im.shape[0]) // 2
        left = pad + c * (cw + pad) + (cw - im.shape[1]) // 2
        out[top : top + im.shape[0], left : left + im.shape[1]] = im
    if labels is not None:
        pil = Image.fromarray(out)
        draw = ImageDraw.Draw(pil)
        for i, text in enumerate(labels):
            r, c = divmod(i, ncols)
            text = str(text)
            x0, _, x1, _ = draw.textbbox((0, 0), text, font=font)
            tx = pad + c * (cw + pad) + max(0, (cw - (x1 - x0)) // 2)
            ty = pad + r * (ch + label_h + pad) + ch + 1
            draw.text((tx, ty), text, fill=(40, 40, 40), font=font)
        out = np.asarray(pil, dtype=np.uint8).copy()
    return out


def filmstrip(images: Sequence[np.ndarray], labels: Sequence[str] | None = None, pad: int = 4) -> np.ndarray:
    """One row of images (optionally captioned): ``image_grid(images, len(images), labels)``."""
    return image_grid(images, ncols=len(images), labels=labels, pad=pad)


def png_bytes(image: np.ndarray) -> bytes:
    """An (H, W, 3) image (uint8, or floats in [0, 1]) encoded as PNG."""
    buf = io.BytesIO()
    Image.fromarray(as_rgb_uint8(image)).save(buf, format="PNG")
    return buf.getvalue()


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W, 3) image (uint8, or floats in [0, 1]) as PNG, atomically."""
    blob = png_bytes(image)
    with atomic_open(path, "wb") as f:
        f.write(blob)


def html_figure(title: str, rows: Sequence[tuple[str, object]], png: bytes | None) -> str:
    """A small HTML card for notebooks: ``title``, a two-column table of (label, value) ``rows``
    and the PNG ``png`` inline (base64; left out when None). Everything given is escaped."""
    cells = "".join(f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(str(k))}</th>"
                    f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>" for k, v in rows)
    img = "" if png is None else f"<img src='data:image/png;base64,{base64.b64encode(png).decode('ascii')}'/>"
    return f"<div><b>{html.escape(title)}</b><table>{cells}</table>{img}</div>"


# -- colors ---------------------------------------------------------------------------------------

# five stops of viridis, linearly interpolated (enough for heat maps)
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float) / 255

# The landmark palette: hues a golden angle apart, light and soft so names and edges stay legible
# on them. The explorer receives these colors from its server (/api/space "colors"), so its map
# and the pictures agree.
PALETTE_HUE_STEP_DEG = 222.5
PALETTE_SATURATION = 0.55
PALETTE_LIGHTNESS = 0.82


def colormap(values: np.ndarray, vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """Scalars (...) -> viridis-like RGB (..., 3) in [0, 1] over [vmin, vmax]."""
    v = np.asarray(values, dtype=np.float64)
    lo = np.nanmin(v) if vmin is None else vmin
    hi = np.nanmax(v) if vmax is None else vmax
    u = np.clip((v - lo) / max(hi - lo, 1e-12), 0, 1) * (len(_VIRIDIS) - 1)
    i = np.minimum(u.astype(int), len(_VIRIDIS) - 2)
    w = (u - i)[..., None]
    return _VIRIDIS[i] * (1 - w) + _VIRIDIS[i + 1] * w


def landmark_palette(n: int) -> np.ndarray:
    """(n, 3) distinct light colors in [0, 1] for the landmarks' Voronoi cells (landmark i gets
    row i, in the pictures and in the explorer)."""
    return np.array([colorsys.hls_to_rgb(((i * PALETTE_HUE_STEP_DEG) % 360.0) / 360.0, PALETTE_LIGHTNESS,
                                         PALETTE_SATURATION) for i in range(n)]).reshape(n, 3)


def template_colors(template_points: np.ndarray) -> np.ndarray:
    """Color each template point by its position: (N, 3) points -> (N, 3) RGB in [0, 1].

    Coordinates are normalized per axis to [-1, 1] over the template's bounding box and mapped
    smoothly (x -> red, y -> green, z -> blue, kept within [0.2, 0.95] so no point is black or
    white and shading stays visible). Points that correspond across shapes of one generator
    share a template index, hence a color.
    """
    p = np.asarray(template_points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3))
    lo, hi = p.min(axis=0), p.max(axis=0)
    q = (p - (lo + hi) / 2.0) / np.maximum((hi - lo) / 2.0, 1e-12)
    # Smoothstep-like sine easing spreads mid values apart; rescale into [0.2, 0.95].
    e = 0.5 + 0.5 * np.sin(np.clip(q, -1.0, 1.0) * (math.pi / 2.0))
    c = 0.2 + 0.75 * e
    # Lift the dark corner of the color cube (continuously) so no region reads as black.
    c += np.clip(0.5 - c.mean(axis=1, keepdims=True), 0.0, None)
    return np.clip(c, 0.0, 0.95)


# -- the 2D exploration map -----------------------------------------------------------------------


@dataclass(frozen=True)
class MapTransform:
    """Space coordinates (x right, y up) <-> pixel coordinates (x right, y down) of a square map
    picture ``size`` pixels wide: the landmarks' bounding box centered, its longer side spanning
    ``size - 2 * margin`` pixels. Pixel (i, j) covers [i, i+1) x [j, j+1). The map
    (:func:`space_map`) and everything placed on it (the evaluation's teaser thumbnails) use
    this one transform, so they line up.

    center (2,) space point at the picture's center; scale: pixels per space unit.
    """

    center: tuple[float, float]
    scale: float
    size: int

    @classmethod
    def fit(cls, positions: np.ndarray, size: int, margin: int = 28) -> "MapTransform":
        """The transform framing landmark ``positions`` (n, 2) in a ``size`` x ``size`` picture."""
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        scale = (size - 2 * margin) / max(float((hi - lo).max()), 1e-12)
        c = (lo + hi) / 2
        return cls((float(c[0]), float(c[1])), float(scale), int(size))

    def to_pixels(self, points: np.ndarray) -> np.ndarray:
        """(P, 2) space points -> (P, 2) float pixel coordinates."""
        q = (np.asarray(points, dtype=np.float64).reshape(-1, 2) - np.asarray(self.center)) * self.scale
        return np.column_stack([self.size / 2 + q[:, 0], self.size / 2 - q[:, 1]])

    def to_space(self, pixels: np.ndarray) -> np.ndarray:
        """(P, 2) pixel coordinates -> (P, 2) space points (the inverse of ``to_pixels``)."""
        p = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([(p[:, 0] - self.size / 2) / self.scale + self.center[0],
                                (self.size / 2 - p[:, 1]) / self.scale + self.center[1]])

    def pixel_centers(self) -> np.ndarray:
        """(size * size, 2) space points of the pixel centers, row by row."""
        ys, xs = np.mgrid[0 : self.size, 0 : self.size]
        return self.to_space(np.column_stack([xs.ravel() + 0.5, ys.ravel() + 0.5]))


def space_map(space, size: int = 512, path: np.ndarray | None = None, heat: np.ndarray | None = None,
              vmin: float | None = None, vmax: float | None = None, labels: bool = True, margin: int = 28,
              title: str | None = None) -> np.ndarray:
    """A picture (size, size, 3) uint8 of an exploration space: Voronoi cells of the landmarks
    (or a per-element ``heat`` (F,) through ``colormap``), Delaunay edges, landmarks with names,
    and an optional 2D ``path`` (P, 2), blue at its start and red at its end.

    space: a ``Space``, or anything with positions (n, 2), edges (E, 2), names (n,) and, for
    ``heat``, ``fem.locate``. Drawn with ``MapTransform.fit(space.positions, size, margin)``.
    """
    pos = np.asarray(space.positions, dtype=np.float64)
    tf = MapTransform.fit(pos, size, margin)
    world = tf.pixel_centers()
    inside = Delaunay(pos).find_simplex(world) >= 0
    img = np.ones((size * size, 3))
    if heat is not None:
        el, _ = space.fem.locate(world[inside], clamp=True)
        img[inside] = colormap(np.asarray(heat)[el], vmin, vmax)
    else:
        near = ((world[inside][:, None, :] - pos[None]) ** 2).sum(-1).argmin(axis=1)
        img[inside] = landmark_palette(len(pos))[near]
    pil = Image.fromarray((img.reshape(size, size, 3) * 255).round().astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    P = tf.to_pixels(pos)
    for i, j in np.asarray(space.edges):
        draw.line([tuple(P[i]), tuple(P[j])], fill=(90, 90, 90), width=1)
    if path is not None and len(path) > 1:
        Q = tf.to_pixels(path)
        draw.line([tuple(q) for q in Q], fill=(30, 30, 30), width=3)
    for k, (x, y) in enumerate(P):
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], fill=(20, 20, 20))
        if labels:
            name = str(space.names[k])
            w = draw.textlength(name)
            tx = x + 6 if x + 6 + w < size - 2 else x - 6 - w  # keep names inside the picture
            draw.text((tx, y - 6), name, fill=(0, 0, 0))
    if path is not None and len(path):
        Q = tf.to_pixels(path)
        for q, col in ((Q[0], (40, 90, 230)), (Q[-1], (225, 40, 40))):
            draw.ellipse([q[0] - 6, q[1] - 6, q[0] + 6, q[1] + 6], fill=col, outline=(0, 0, 0))
    if title:
        draw.text((8, 6), title, fill=(0, 0, 0))
    return np.asarray(pil)
