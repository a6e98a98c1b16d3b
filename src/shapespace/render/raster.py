"""The software rasterizer: z-buffered triangle meshes (``render_mesh``) and point splats
(``render_points``), vectorized in numpy so no OpenGL or display is needed (docs, evaluation
reports, filmstrips and explorer thumbnails are made on headless machines).

- meshes are rasterized with a real per-pixel z-buffer (not painter's algorithm): triangles
  are processed in chunks, every pixel of each triangle's bounding box becomes a candidate
  fragment, barycentric coverage and depth are evaluated for all fragments at once, and the
  nearest fragment per pixel wins via ``np.minimum.at``;
- shading and outlines are :mod:`shapespace.render.shading`'s;
- images are rendered at ``supersample`` x the output resolution and box-filtered down, which
  anti-aliases edges and outlines.

Returned images are ``(height, width, 3)`` uint8 arrays; ``size`` is ``(width, height)``.
Shapes: V vertices, F faces, N points, M covered pixels.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from shapespace.render._image import downsample, size_wh, to_uint8, vec3
from shapespace.render.camera import Camera, default_camera, fit_camera
from shapespace.render.shading import KEY_DIR, crease_normals, edge_mask, lambert

__all__ = ["render_mesh", "render_points"]

# Candidate fragments per rasterization chunk: bounds peak memory (~60 B per fragment) while
# keeping numpy calls large enough to amortize their overhead.
_CHUNK_FRAGMENTS = 1 << 20

_POINT_COLOR = (0.45, 0.55, 0.75)


def _rasterize(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, width: int, height: int, perspective: bool, near: float):
    """Z-buffer rasterization of triangles.

    xy (V, 2) pixel coordinates, depth (V,) view depth, faces (F, 3). Returns
    ``(face_id (H*W,) int64 with -1 for background, bary (M, 3) float32 screen-space
    barycentrics of the M covered pixels, covered (M,) flat pixel indices)``.
    """
    npix = width * height
    face_id = np.full(npix, -1, dtype=np.int64)
    zbuf = np.full(npix, np.inf, dtype=np.float32)
    if len(faces) == 0:
        return face_id, np.zeros((0, 3), np.float32), np.zeros(0, dtype=np.int64)
    fidx = np.arange(len(faces))
    dz = depth[faces]
    keep = np.all(dz > near, axis=1) & np.all(np.isfinite(xy[faces]).reshape(len(faces), -1), axis=1)
    tx, ty = xy[faces, 0], xy[faces, 1]  # (F, 3)
    tx, ty = np.where(np.isfinite(tx), tx, -1.0), np.where(np.isfinite(ty), ty, -1.0)
    # Pixel (i, j) is covered when its center (i + 0.5, j + 0.5) lies in the triangle.
    x0 = np.clip(np.ceil(tx.min(axis=1) - 0.5), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(tx.max(axis=1) - 0.5), -1, width - 1).astype(np.int64)
    y0 = np.clip(np.ceil(ty.min(axis=1) - 0.5), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(ty.max(axis=1) - 0.5), -1, height - 1).astype(np.int64)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    area2 = (tx[:, 1] - tx[:, 0]) * (ty[:, 2] - ty[:, 0]) - (tx[:, 2] - tx[:, 0]) * (ty[:, 1] - ty[:, 0])
    keep &= (bw > 0) & (bh > 0) & (np.abs(area2) > 1e-12)
    fidx, x0, y0, bw, bh, tx, ty, area2, dz = (a[keep] for a in (fidx, x0, y0, bw, bh, tx, ty, area2, dz))
    if len(fidx) == 0:
        return face_id, np.zeros((0, 3), np.float32), np.zeros(0, dtype=np.int64)
    # Barycentric b_k(P) = A_k * (P.x - X0) + B_k * (P.y - Y0) + C_k, with (X0, Y0) the center of
    # the triangle's first bbox pixel: local offsets keep float32 accurate on large images.
    ox, oy = x0 + 0.5, y0 + 0.5
    inv = 1.0 / area2
    coef = np.empty((12, len(fidx)), dtype=np.float64)
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        # Edge function of edge (i, j) evaluated at P, normalized by twice the signed area.
        coef[k] = (ty[:, i] - ty[:, j]) * inv  # A_k
        coef[3 + k] = (tx[:, j] - tx[:, i]) * inv  # B_k
        coef[6 + k] = ((tx[:, i] - ox) * (ty[:, j] - oy) - (tx[:, j] - ox) * (ty[:, i] - oy)) * inv
    # Depth key, smaller = nearer, affine in screen space: -1/z for perspective, z for ortho.
    coef[9:12] = (-1.0 / dz).T if perspective else dz.T
    coef32 = coef.astype(np.float32)
    # Split very large triangles into bands of rows so no piece exceeds the chunk budget (a
    # full-screen triangle would otherwise need one huge fragment array); band b of a triangle
    # starts `off` rows lower, which shifts its constant terms by B_k * off.
    rows = np.maximum(1, _CHUNK_FRAGMENTS // bw)
    nb = -(-bh // rows)
    if nb.max() > 1:
        r = np.repeat(np.arange(len(fidx)), nb)
        off = (np.arange(len(r)) - np.repeat(np.cumsum(nb) - nb, nb)) * rows[r]
        p_x0, p_y0, p_bw = x0[r], y0[r] + off, bw[r]
        p_bh = np.minimum(rows[r], bh[r] - off)
        p_coef = coef[:, r]
        p_coef[6:9] += p_coef[3:6] * off
        p_coef = p_coef.astype(np.float32)
    else:
        r = np.arange(len(fidx))
        p_x0, p_y0, p_bw, p_bh, p_coef = x0, y0, bw, bh, coef32
    counts = p_bw * p_bh
    # Chunk boundaries by cumulative fragment count.
    cum = np.cumsum(counts)
    bounds = [0]
    while bounds[-1] < len(counts):
        s = bounds[-1]
        base = cum[s - 1] if s > 0 else 0
        e = int(np.searchsorted(cum, base + _CHUNK_FRAGMENTS, side="right"))
        bounds.append(max(e, s + 1))
    eps = np.float32(-1e-5)
    for s, e in zip(bounds[:-1], bounds[1:]):
        c = counts[s:e]
        n = int(c.sum())
        rep = np.repeat(p_coef[:, s:e], c, axis=1)  # (12, n): per-fragment triangle data
        start = np.repeat(np.cumsum(c) - c, c)
        local = np.arange(n, dtype=np.int64) - start
        wrep = np.repeat(p_bw[s:e], c)
        dy = local // wrep
        dx = local - dy * wrep
        fx, fy = dx.astype(np.float32), dy.astype(np.float32)
        b0 = rep[0] * fx + rep[3] * fy + rep[6]
        b1 = rep[1] * fx + rep[4] * fy + rep[7]
        b2 = rep[2] * fx + rep[5] * fy + rep[8]
        inside = (b0 >= eps) & (b1 >= eps) & (b2 >= eps)
        if not inside.any():
            continue
        key = (rep[9] * b0 + rep[10] * b1 + rep[11] * b2)[inside]
        piece = np.repeat(np.arange(s, e), c)[inside]
        pix = (p_y0[piece] + dy[inside]) * width + (p_x0[piece] + dx[inside])
        # Real depth test: the running minimum only decreases, so a fragment that equals it
        # after this chunk's update is the nearest seen so far at its pixel.
        np.minimum.at(zbuf, pix, key)
        win = key <= zbuf[pix]
        face_id[pix[win]] = fidx[r[piece[win]]]
    covered = np.flatnonzero(face_id >= 0)
    # Barycentrics of the winners, recomputed per covered pixel (cheap: at most H*W of them).
    pos = np.searchsorted(fidx, face_id[covered])  # fidx is sorted
    py, px = np.divmod(covered, width)
    px = (px - x0[pos]).astype(np.float32)
    py = (py - y0[pos]).astype(np.float32)
    cc = coef32[:9, pos]
    bary = np.empty((len(covered), 3), dtype=np.float32)
    for k in range(3):
        bary[:, k] = cc[k] * px + cc[3 + k] * py + cc[6 + k]
    np.maximum(bary, 0.0, out=bary)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), np.float32(1e-12))
    return face_id, bary, covered



def render_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    camera: Camera | None = None,
    size: Sequence[int] = (512, 512),
    color: Sequence[float] = (0.75, 0.78, 0.85),
    background: Sequence[float] = (1.0, 1.0, 1.0),
    supersample: int = 2,
    vertex_colors: np.ndarray | None = None,
    face_colors: np.ndarray | None = None,
    category: str | None = None,
    smooth: bool = True,
    edges: float = 1.0,
    crease_deg: float = 35.0,
) -> np.ndarray:
    """Render a triangle mesh to an (H, W, 3) uint8 image.

    vertices (V, 3), faces (F, 3) int. camera: defaults to the category's standard view
    (:func:`default_camera`) fitted to the mesh (:func:`fit_camera`); pass an explicit camera
    to keep framing fixed across several meshes. size: (width, height). color / background:
    RGB floats in [0, 1]; ``vertex_colors`` (V, 3) or ``face_colors`` (F, 3) override ``color``.
    supersample: render at this multiple of the resolution and box-filter down (anti-aliasing).
    smooth: interpolate crease-aware vertex normals (edges sharper than ``crease_deg`` stay
    sharp) instead of flat face normals. edges: strength of silhouette / crease darkening
    (0 disables). Lighting is two-sided, so inconsistent winding renders correctly.
    """
    w, h = size_wh(size)
    ss = max(1, int(supersample))
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    bg = np.asarray(vec3(background, "background"))
    base = np.asarray(vec3(color, "color"))
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("faces index out of range")
    bad = ~np.all(np.isfinite(v), axis=1)
    if bad.any():  # drop faces touching non-finite vertices; zero those so nothing warns
        f = f[~bad[f].any(axis=1)]
        v = np.where(bad[:, None], 0.0, v)
    if camera is None:
        used = np.zeros(len(v), dtype=bool)
        used[f] = True
        camera = fit_camera(v[used] if len(f) else v, default_camera(category, size=size), size=(w, h))
    W, H = w * ss, h * ss
    xy, depth = camera.project(v, (W, H))
    face_id, bary, covered = _rasterize(xy, depth, f, W, H, not camera.orthographic, camera.near)
    if len(covered) == 0:
        img = np.broadcast_to(bg, (h, w, 3))
        return to_uint8(img)

    # Per-pixel work is float32: it dominates the run time and needs no more precision.
    fid = face_id[covered]
    fc_idx = f[fid]  # (M, 3) vertex ids of each covered pixel's triangle
    dz = depth.astype(np.float32)[fc_idx]
    if not camera.orthographic:
        # Perspective-correct interpolation weights (screen-space bary divided by depth).
        bp = bary / dz
        inv_z = bp.sum(axis=1, keepdims=True)
        bp /= inv_z
        zlin = 1.0 / inv_z[:, 0]
    else:
        bp = bary
        zlin = (bary * dz).sum(axis=1)

    basis = camera.basis()
    tri = v[f]
    fn_raw = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn = fn_raw / np.maximum(np.linalg.norm(fn_raw, axis=1, keepdims=True), 1e-30)
    # Two-sided lighting: orient each face towards the camera by its geometric normal, so the
    # interpolated normals of one face flip together.
    if camera.orthographic:
        facing = fn @ basis[2]
    else:
        facing = np.einsum("ij,ij->i", fn, np.asarray(camera.eye) - tri.mean(axis=1))
    sgn = np.where(facing < 0, -1.0, 1.0)
    # Normals go to camera space (x right, y up, z towards the viewer) per face, before the
    # per-pixel gather.
    if smooth:
        # Only faces that won some pixel need corner normals.
        seen = np.zeros(len(f), dtype=bool)
        seen[fid] = True
        vis = np.flatnonzero(seen)
        cn = crease_normals(v, f, fn_raw, vis, crease_deg) * sgn[vis, None, None]
        cn = (cn @ basis.T).astype(np.float32)  # (K, 3, 3)
        g = cn[np.searchsorted(vis, fid)]  # (M, 3, 3)
        n = bp[:, 0:1] * g[:, 0] + bp[:, 1:2] * g[:, 1] + bp[:, 2:3] * g[:, 2]
        n /= np.maximum(np.sqrt((n * n).sum(axis=1, keepdims=True)), np.float32(1e-30))
    else:
        n = ((fn * sgn[:, None]) @ basis.T).astype(np.float32)[fid]
    nc = n
    nc[:, 2] = np.maximum(nc[:, 2], 0.0)  # interpolated normals can tip away near silhouettes

    diffuse, spec = lambert(nc)

    if vertex_colors is not None:
        vc = np.asarray(vertex_colors, dtype=np.float32).reshape(-1, 3)
        if len(vc) != len(v):
            raise ValueError("vertex_colors must be (V, 3)")
        gv = vc[fc_idx]  # (M, 3 corners, 3 channels)
        albedo = bp[:, 0:1] * gv[:, 0] + bp[:, 1:2] * gv[:, 1] + bp[:, 2:3] * gv[:, 2]
    elif face_colors is not None:
        fcol = np.asarray(face_colors, dtype=np.float32).reshape(-1, 3)
        if len(fcol) != len(f):
            raise ValueError("face_colors must be (F, 3)")
        albedo = fcol[fid]
    else:
        albedo = base.astype(np.float32)[None, :]
    shade = albedo * diffuse[:, None] + spec[:, None]

    if edges > 0:
        fg = np.zeros(H * W, dtype=bool)
        fg[covered] = True
        dbuf = np.zeros(H * W, dtype=np.float32)
        dbuf[covered] = zlin
        nbuf = np.zeros((H * W, 3), dtype=np.float32)
        nbuf[covered] = nc
        # A depth jump counts as an edge when it is large against both the object size and
        # the pixel footprint, so steep (grazing) surfaces are not outlined.
        radius = 0.5 * float(np.ptp(v[f.reshape(-1)], axis=0).max())
        tol = np.maximum(0.04 * radius, 6.0 * camera.pixel_scale(dbuf, H)).astype(np.float32)
        sil, crease = edge_mask(dbuf.reshape(H, W), nbuf.reshape(H, W, 3), fg.reshape(H, W),
                                 tol.reshape(H, W), math.cos(math.radians(crease_deg + 15.0)))
        dark = 1.0 - float(edges) * (0.55 * sil.reshape(-1)[covered] + 0.28 * crease.reshape(-1)[covered])
        shade *= np.clip(dark, 0.0, 1.0).astype(np.float32)[:, None]
    img = np.empty((H * W, 3), dtype=np.float32)
    img[:] = bg
    img[covered] = np.clip(shade, 0.0, 1.0)
    return to_uint8(downsample(img.reshape(H, W, 3), ss))


def render_points(
    points: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    camera: Camera | None = None,
    size: Sequence[int] = (512, 512),
    radius_px: float = 2.5,
    background: Sequence[float] = (1.0, 1.0, 1.0),
    supersample: int = 2,
    category: str | None = None,
) -> np.ndarray:
    """Render points as z-buffered, softly shaded disc splats; returns (H, W, 3) uint8.

    points (N, 3); colors (N, 3) floats in [0, 1] or None (one uniform color). radius_px:
    splat radius in output pixels (constant on screen). Splats are shaded like small spheres
    facing the camera (depth-correct where they overlap) and darkened slightly with distance,
    which keeps the cloud's depth readable. camera defaults as in :func:`render_mesh`.
    """
    w, h = size_wh(size)
    ss = max(1, int(supersample))
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    bg = np.asarray(vec3(background, "background"))
    if colors is None:
        col = np.broadcast_to(np.asarray(_POINT_COLOR), p.shape)
    else:
        col = np.clip(np.asarray(colors, dtype=np.float64).reshape(-1, 3), 0.0, 1.0)
        if len(col) != len(p):
            raise ValueError("colors must be (N, 3) like points")
    W, H = w * ss, h * ss
    img = np.empty((H * W, 3))
    img[:] = bg
    finite = np.all(np.isfinite(p), axis=1)
    if camera is None and finite.any():
        camera = fit_camera(p[finite], default_camera(category, size=size), size=(w, h), fill=0.88)
    elif camera is None:
        camera = default_camera(category, size=size)
    xy, depth = camera.project(p, (W, H))
    r = max(float(radius_px) * ss, 0.5)
    ok = finite & (depth > camera.near) & (xy[:, 0] > -r) & (xy[:, 0] < W + r) & (xy[:, 1] > -r) & (xy[:, 1] < H + r)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return to_uint8(downsample(img.reshape(H, W, 3), ss))
    R = int(math.ceil(r))
    oy, ox = np.mgrid[-R : R + 1, -R : R + 1]
    ox, oy = ox.reshape(-1), oy.reshape(-1)
    k = len(ox)
    zbuf = np.full(H * W, np.inf)
    win_id = np.full(H * W, -1, dtype=np.int64)
    win_u = np.zeros((H * W, 2), dtype=np.float32)
    rw = camera.pixel_scale(depth, H) * r  # splat radius in world units, for sphere depth
    step = max(1, _CHUNK_FRAGMENTS // k)
    for s in range(0, len(idx), step):
        ids = idx[s : s + step]
        cx, cy = xy[ids, 0], xy[ids, 1]
        px = np.floor(cx)[:, None].astype(np.int64) + ox[None, :]
        py = np.floor(cy)[:, None].astype(np.int64) + oy[None, :]
        ux = (px + 0.5 - cx[:, None]) / r
        uy = (py + 0.5 - cy[:, None]) / r
        d2 = ux * ux + uy * uy
        m = (d2 <= 1.0) & (px >= 0) & (px < W) & (py >= 0) & (py < H)
        bump = np.sqrt(np.clip(1.0 - d2, 0.0, 1.0))
        z = depth[ids][:, None] - bump * np.asarray(rw)[ids][:, None]
        pix = (py * W + px)[m]
        zf = z[m]
        pid = np.broadcast_to(ids[:, None], m.shape)[m]
        np.minimum.at(zbuf, pix, zf)
        win = zf <= zbuf[pix]
        wp = pix[win]
        win_id[wp] = pid[win]
        win_u[wp, 0] = ux[m][win]
        win_u[wp, 1] = uy[m][win]
    cov = np.flatnonzero(win_id >= 0)
    pid = win_id[cov]
    u = win_u[cov].astype(np.float64)
    nz = np.sqrt(np.clip(1.0 - (u * u).sum(axis=1), 0.0, 1.0))
    nc = np.stack([u[:, 0], -u[:, 1], nz], axis=1)  # image y points down
    light = 0.66 + 0.2 * np.clip(nc @ KEY_DIR, 0, None) + 0.2 * nz
    dsel = depth[idx]
    dmin, dmax = float(dsel.min()), float(dsel.max())
    t = (depth[pid] - dmin) / max(dmax - dmin, 1e-12)
    fade = 1.0 - 0.25 * t  # farther points slightly darker
    img[cov] = np.clip(col[pid] * (light * fade)[:, None], 0.0, 1.0)
    return to_uint8(downsample(img.reshape(H, W, 3), ss))
