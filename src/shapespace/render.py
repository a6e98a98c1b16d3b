"""Headless PNG rendering of meshes and point clouds: a small vectorised software renderer.

No OpenGL or display is needed (docs, evaluation reports, filmstrips and explorer thumbnails
are made on headless machines), so rasterisation is done in numpy:

- meshes are rasterised with a real per-pixel z-buffer (not painter's algorithm): triangles
  are processed in chunks, every pixel of each triangle's bounding box becomes a candidate
  fragment, barycentric coverage and depth are evaluated for all fragments at once, and the
  nearest fragment per pixel wins via ``np.minimum.at``;
- shading is two-sided Lambertian (key light + headlight + ambient, a touch of specular) on
  crease-aware smooth normals, with silhouette / crease darkening found in screen space;
- images are rendered at ``supersample`` x the output resolution and box-filtered down, which
  anti-aliases edges and outlines.

Conventions (the working frame of :mod:`shapespace.meshes`): y is up, objects face -z, shapes
are normalized into the unit box ``[-0.5, 0.5]^3``. ``size`` arguments are ``(width, height)``
in pixels (as in PIL); returned images are ``(height, width, 3)`` uint8 arrays.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from shapespace.store.atomic import atomic_open

__all__ = [
    "Camera",
    "default_camera",
    "fit_camera",
    "render_mesh",
    "render_points",
    "template_colors",
    "image_grid",
    "filmstrip",
    "save_png",
]

# Candidate fragments per rasterisation chunk: bounds peak memory (~60 B per fragment) while
# keeping numpy calls large enough to amortise their overhead.
_CHUNK_FRAGMENTS = 1 << 20

# Camera-space light directions (x right, y up, z towards the viewer). The key light comes from
# the upper left in front so that the three visible faces of a box get three distinct shades.
# A weak fill from the right keeps the faces turned away from the key from going murky.
_KEY_DIR = np.array([-0.35, 0.65, 0.68])
_KEY_DIR = _KEY_DIR / np.linalg.norm(_KEY_DIR)
_FILL_DIR = np.array([0.6, 0.2, 0.75])
_FILL_DIR = _FILL_DIR / np.linalg.norm(_FILL_DIR)
_HEAD_DIR = np.array([0.0, 0.0, 1.0])


def _vec3(x, name: str) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _size_wh(size: Sequence[int]) -> tuple[int, int]:
    w, h = (int(s) for s in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"size must be positive (width, height), got {size!r}")
    return w, h


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A look-at camera.

    eye, target, up: 3-vectors (world frame). fov_deg: vertical field of view (perspective).
    orthographic: project orthographically; the view is then ``ortho_height`` world units tall
    (default: the height the perspective frustum has at the target, so switching projection
    keeps the framing). near: fragments closer than this are dropped (triangles with a vertex
    behind it are culled, which is fine for cameras outside the object).
    """

    eye: tuple[float, float, float] = (-1.4, 1.0, -2.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_deg: float = 30.0
    orthographic: bool = False
    ortho_height: float | None = None
    near: float = 1e-3

    def __post_init__(self) -> None:
        object.__setattr__(self, "eye", _vec3(self.eye, "eye"))
        object.__setattr__(self, "target", _vec3(self.target, "target"))
        object.__setattr__(self, "up", _vec3(self.up, "up"))
        if not 0.0 < float(self.fov_deg) < 179.0:
            raise ValueError(f"fov_deg must be in (0, 179), got {self.fov_deg}")
        if self.distance <= 0:
            raise ValueError("eye and target must differ")
        f = np.subtract(self.target, self.eye)
        if np.linalg.norm(np.cross(f, self.up)) < 1e-9 * np.linalg.norm(f) * np.linalg.norm(self.up):
            raise ValueError("up must not be parallel to the viewing direction")

    @classmethod
    def orbit(
        cls,
        azimuth_deg: float,
        elevation_deg: float,
        distance: float,
        target: Sequence[float] = (0.0, 0.0, 0.0),
        fov_deg: float = 30.0,
        **kwargs,
    ) -> "Camera":
        """A camera on a sphere around ``target`` (y up).

        azimuth 0 looks at the object's front (the camera sits on the -z side); negative
        azimuth moves the camera towards -x, i.e. towards the object's left side (objects face
        -z, so their right is +x). elevation > 0 is above the target.
        """
        az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
        if not abs(elevation_deg) < 90.0:
            raise ValueError("elevation_deg must be in (-90, 90)")
        d = np.array([math.sin(az) * math.cos(el), math.sin(el), -math.cos(az) * math.cos(el)])
        eye = np.asarray(target, dtype=np.float64) + float(distance) * d
        return cls(eye=tuple(eye), target=tuple(target), fov_deg=fov_deg, **kwargs)

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(np.subtract(self.eye, self.target)))

    def with_distance(self, distance: float) -> "Camera":
        """Same viewing direction and target, eye moved to ``distance`` from the target."""
        f = np.subtract(self.eye, self.target)
        eye = np.asarray(self.target) + f / np.linalg.norm(f) * float(distance)
        return replace(self, eye=tuple(eye))

    def basis(self) -> np.ndarray:
        """(3, 3) rows: right, up, back (unit, right-handed; the camera looks along -back)."""
        back = np.subtract(self.eye, self.target)
        back = back / np.linalg.norm(back)
        right = np.cross(self.up, back)
        right /= np.linalg.norm(right)
        up = np.cross(back, right)
        return np.stack([right, up, back])

    def _tan_half(self) -> float:
        return math.tan(math.radians(self.fov_deg) / 2.0)

    def _ortho_h(self) -> float:
        if self.ortho_height is not None:
            return float(self.ortho_height)
        return 2.0 * self.distance * self._tan_half()

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) camera coordinates (x right, y up, z = depth > 0 ahead)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(self.eye)
        c = p @ self.basis().T
        c[:, 2] *= -1.0
        return c

    def project(self, points: np.ndarray, size: Sequence[int] = (512, 512)) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) world points into a ``size=(width, height)`` image.

        Returns ``(xy, depth)``: xy (N, 2) float pixel coordinates (x to the right, y down,
        pixel (i, j) covers [i, i+1) x [j, j+1)), depth (N,) distance along the view axis.
        """
        w, h = _size_wh(size)
        c = self.to_camera(points)
        if self.orthographic:
            s = h / self._ortho_h()
            x, y = c[:, 0] * s, c[:, 1] * s
        else:
            f = (h / 2.0) / self._tan_half()
            z = np.where(np.abs(c[:, 2]) < 1e-12, 1e-12, c[:, 2])
            x, y = f * c[:, 0] / z, f * c[:, 1] / z
        return np.stack([w / 2.0 + x, h / 2.0 - y], axis=1), c[:, 2]

    def pixel_scale(self, depth: np.ndarray | float, height: int) -> np.ndarray | float:
        """World units per pixel at ``depth`` for an image ``height`` pixels tall."""
        if self.orthographic:
            return self._ortho_h() / height + 0.0 * np.asarray(depth)
        return np.asarray(depth) * 2.0 * self._tan_half() / height


# Per-category (azimuth, elevation) in degrees and the typical extents (x, y, z) the frame is
# fitted to; see Camera.orbit for the angle convention. Furniture is seen from the front-left
# and above like a catalogue shot; airplanes (nose at -z) from higher up so the wings read as
# a shape rather than a line. Framing a category's typical envelope rather than the whole unit
# box makes shapes fill the frame; it is fixed per category so shapes compare at one scale.
_CATEGORY_VIEWS: dict[str, tuple[float, float, tuple[float, float, float]]] = {
    "chair": (-40.0, 22.0, (0.75, 1.0, 0.8)),
    "table": (-40.0, 25.0, (1.0, 0.7, 0.8)),
    "sofa": (-35.0, 20.0, (1.0, 0.6, 0.6)),
    "bench": (-40.0, 22.0, (1.0, 0.6, 0.5)),
    "cabinet": (-35.0, 20.0, (0.8, 1.0, 0.6)),
    "bed": (-40.0, 28.0, (0.8, 0.5, 1.0)),
    "lamp": (-30.0, 15.0, (0.6, 1.0, 0.6)),
    "airplane": (-35.0, 38.0, (1.0, 0.35, 1.0)),
    "car": (-40.0, 18.0, (0.5, 0.4, 1.0)),
    "boat": (-40.0, 22.0, (0.45, 0.5, 1.0)),
    "guitar": (-25.0, 10.0, (0.4, 1.0, 0.15)),
    "mug": (-30.0, 25.0, (1.0, 1.0, 1.0)),
}
_CATEGORY_ALIASES = {
    "chairs": "chair", "03001627": "chair",
    "tables": "table", "04379243": "table",
    "sofas": "sofa", "couch": "sofa", "04256520": "sofa",
    "lamps": "lamp", "03636649": "lamp",
    "airplanes": "airplane", "plane": "airplane", "planes": "airplane",
    "aeroplane": "airplane", "02691156": "airplane",
    "cars": "car", "02958343": "car",
    "benches": "bench", "cabinets": "cabinet", "beds": "bed", "boats": "boat",
    "guitars": "guitar", "mugs": "mug",
}
_DEFAULT_VIEW = (-40.0, 22.0, (1.0, 1.0, 1.0))


def _box_corners(extent: Sequence[float]) -> np.ndarray:
    e = np.asarray(extent, dtype=np.float64) / 2.0
    return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * e


def default_camera(category: str | None = None, *, size: Sequence[int] = (512, 512), fov_deg: float = 30.0) -> Camera:
    """The standard 3/4 view for a category, for shapes normalized into ``[-0.5, 0.5]^3``.

    Looks at the origin; the distance is fixed per category (its typical envelope inside the
    unit box fills ~95% of the frame), so every shape of a category is seen at the same scale,
    which is what filmstrips and grids need. Unknown or ``None`` categories get the chair-like
    front-left, slightly-above view framing the whole unit box. Use :func:`fit_camera` to frame
    one particular shape tightly instead.
    """
    key = (category or "").strip().lower()
    key = _CATEGORY_ALIASES.get(key, key)
    az, el, extent = _CATEGORY_VIEWS.get(key, _DEFAULT_VIEW)
    cam = Camera.orbit(az, el, 3.0, fov_deg=fov_deg)
    return fit_camera(_box_corners(extent), cam, size=size, fill=0.95, recenter=False)


def fit_camera(
    points: np.ndarray,
    camera: Camera | None = None,
    *,
    size: Sequence[int] = (512, 512),
    fill: float = 0.9,
    recenter: bool = True,
) -> Camera:
    """Move ``camera`` along its viewing direction so ``points`` (N, 3) fill the frame.

    The projected bounding box of the points spans ``fill`` of the image's limiting dimension
    (solved exactly per point for perspective: a point at lateral offset x and relative depth
    z needs distance >= |x| / (fill * tan_half_fov) - z). With ``recenter`` the target is also
    shifted sideways so the projection is centered. Orthographic cameras get ``ortho_height``.
    """
    cam = camera if camera is not None else default_camera(None, size=size)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return cam
    if not 0.0 < fill <= 1.0:
        raise ValueError("fill must be in (0, 1]")
    w, h = _size_wh(size)
    basis = cam.basis()  # right, up, back
    target = np.asarray(cam.target, dtype=np.float64)
    if recenter:
        # Start from the bounding-box center: projections are then nearly centered already.
        lo, hi = p.min(axis=0), p.max(axis=0)
        c = (lo + hi) / 2.0
        target = target + (c - target) @ basis[:2].T @ basis[:2]
    if cam.orthographic:
        rel = (p - target) @ basis.T
        if recenter:  # exact in one step: orthographic projection is affine
            target = target + (rel[:, 0].max() + rel[:, 0].min()) / 2.0 * basis[0]
            target = target + (rel[:, 1].max() + rel[:, 1].min()) / 2.0 * basis[1]
            rel = (p - target) @ basis.T
        half_h = max(float(np.abs(rel[:, 0]).max()) * h / w, float(np.abs(rel[:, 1]).max()), 1e-9)
        eye = target + basis[2] * cam.distance
        return replace(cam, eye=tuple(eye), target=tuple(target), ortho_height=2.0 * half_h / fill)
    th_y = math.tan(math.radians(cam.fov_deg) / 2.0)
    th_x = th_y * w / h
    dist = cam.distance
    for _ in range(6 if recenter else 1):
        rel = (p - target) @ basis.T  # x right, y up, z towards the camera
        zr = rel[:, 2]
        need = np.maximum(np.abs(rel[:, 0]) / (fill * th_x), np.abs(rel[:, 1]) / (fill * th_y)) + zr
        dist = max(float(need.max()), float(zr.max()) + 10.0 * cam.near)
        if not recenter:
            break
        depth = dist - zr
        nx, ny = rel[:, 0] / depth, rel[:, 1] / depth  # tangent-space projection
        cx, cy = (nx.max() + nx.min()) / 2.0, (ny.max() + ny.min()) / 2.0
        if abs(cx) < 1e-4 * th_x and abs(cy) < 1e-4 * th_y:
            break
        target = target + dist * (cx * basis[0] + cy * basis[1])
    eye = target + basis[2] * dist
    return replace(cam, eye=tuple(eye), target=tuple(target))


# --------------------------------------------------------------------------------------------
# Mesh rasterisation
# --------------------------------------------------------------------------------------------


def _weld(vertices: np.ndarray) -> np.ndarray:
    """(V,) ids that are equal for vertices at the same position (to 1e-6 of the extent)."""
    v = vertices.astype(np.float64)
    if len(v) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = v.min(axis=0)
    ext = max(float(np.ptp(v, axis=0).max()), 1e-300)
    # 20 bits per axis pack into one int64 key: a 1-D unique is much faster than rows.
    q = np.clip(np.round((v - lo) * ((1 << 20) - 1) / ext), 0, (1 << 20) - 1).astype(np.int64)
    key = (q[:, 0] << 40) | (q[:, 1] << 20) | q[:, 2]
    _, weld = np.unique(key, return_inverse=True)
    return weld.reshape(-1)


def _crease_normals(
    vertices: np.ndarray, faces: np.ndarray, face_normals: np.ndarray, needed: np.ndarray, crease_deg: float = 35.0
) -> np.ndarray:
    """Per-corner normals (K, 3, 3) of the faces ``needed`` (K,), smooth across flat edges.

    face_normals: (F, 3) unnormalized (length = twice the area, used as weights). A corner
    averages the normals of all faces sharing its vertex that lie within ``crease_deg`` of its
    own face, so edges sharper than that stay sharp. Vertices are welded by position first
    (real meshes are often split per face or per part), and neighbouring normals are
    sign-aligned before averaging, so inconsistent winding does not cancel them out. Corners
    at vertices of very high valence keep the flat face normal (pairs are quadratic there).
    Each corner normal is oriented like its own face's normal.
    """
    nf = len(faces)
    area2 = np.linalg.norm(face_normals, axis=1)
    fn = (face_normals / np.maximum(area2, 1e-30)[:, None]).astype(np.float32)
    corner_v = _weld(vertices)[faces].reshape(-1)  # (3F,)
    order = np.argsort(corner_v, kind="stable")
    sv = corner_v[order]
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    counts = np.diff(np.r_[starts, len(sv)])
    group = np.empty(3 * nf, dtype=np.int64)
    group[order] = np.repeat(np.arange(len(starts)), counts)
    ca = (needed[:, None] * 3 + np.arange(3)).reshape(-1)  # the corners asked for (3K,)
    out = np.repeat(fn[needed], 3, axis=0)  # (3K, 3) flat default
    k = counts[group[ca]]
    rows = np.flatnonzero(k <= 64)
    if len(rows):
        # All pairs (a, b) with a an asked-for corner and b any corner at the same vertex.
        kr = k[rows]
        row = np.repeat(rows, kr)
        local = np.arange(int(kr.sum())) - np.repeat(np.cumsum(kr) - kr, kr)
        b = order[starts[group[ca[row]]] + local]
        fa, fb = ca[row] // 3, b // 3
        na, nb = fn[fa], fn[fb]
        d = na[:, 0] * nb[:, 0] + na[:, 1] * nb[:, 1] + na[:, 2] * nb[:, 2]
        use = np.abs(d) >= math.cos(math.radians(crease_deg))  # includes b == a itself
        row, fb = row[use], fb[use]
        sgn = np.where(d[use] < 0, -1.0, 1.0)
        acc = np.empty((len(ca), 3))
        for j in range(3):  # area weighted, sign aligned to corner a's face
            acc[:, j] = np.bincount(row, weights=face_normals[fb, j] * sgn, minlength=len(ca))
        ln = np.linalg.norm(acc, axis=1)
        good = ln > 1e-30
        out[good] = acc[good] / ln[good][:, None]
    return out.reshape(len(needed), 3, 3)


def _rasterize(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, width: int, height: int, perspective: bool, near: float):
    """Z-buffer rasterisation of triangles.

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


def _downsample(img: np.ndarray, ss: int) -> np.ndarray:
    if ss == 1:
        return img
    h, w = img.shape[0] // ss, img.shape[1] // ss
    return img.reshape(h, ss, w, ss, -1).mean(axis=(1, 3))


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def _edge_mask(depth: np.ndarray, normal: np.ndarray, fg: np.ndarray, depth_tol: np.ndarray, crease_cos: float):
    """Screen-space outlines from (H, W) depth / foreground buffers and (H, W, 3) normals.

    Returns (silhouette, crease) bool masks: silhouette where a foreground pixel has a
    background neighbour or one much farther away (the nearer side of a depth jump gets the
    line, so lines sit on the object), crease where neighbouring normals differ a lot.
    """
    h, w = fg.shape
    sil = np.zeros((h, w), dtype=bool)
    crease = np.zeros((h, w), dtype=bool)
    d = np.where(fg, depth, np.float32(1e30))  # finite: background pairs must not give nan
    # Each neighbour offset is handled as a pair of overlapping slices (no padded copies).
    for oy, ox in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ys_a, ys_b = slice(0, h - oy), slice(oy, h)
        if ox >= 0:
            xs_a, xs_b = slice(0, w - ox), slice(ox, w)
        else:
            xs_a, xs_b = slice(-ox, w), slice(0, w + ox)
        a, b = (ys_a, xs_a), (ys_b, xs_b)
        da, db = d[a], d[b]
        fa, fb = fg[a], fg[b]
        diff = db - da  # > 0: b is farther (or background)
        sil[a] |= fa & (diff > depth_tol[a])
        sil[b] |= fb & (-diff > depth_tol[b])
        if ox >= 0 and oy + ox == 1:  # creases from the 4-neighbourhood only
            na, nb = normal[a], normal[b]
            dots = na[..., 0] * nb[..., 0] + na[..., 1] * nb[..., 1] + na[..., 2] * nb[..., 2]
            c = fa & fb & (dots < crease_cos) & (np.abs(diff) <= np.minimum(depth_tol[a], depth_tol[b]))
            crease[a] |= c
            crease[b] |= c
    # Foreground pixels on the image border have background beyond them.
    sil[0, :] |= fg[0, :]
    sil[-1, :] |= fg[-1, :]
    sil[:, 0] |= fg[:, 0]
    sil[:, -1] |= fg[:, -1]
    return sil, crease & ~sil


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
    w, h = _size_wh(size)
    ss = max(1, int(supersample))
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    bg = np.asarray(_vec3(background, "background"))
    base = np.asarray(_vec3(color, "color"))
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
        return _to_uint8(img)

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
        cn = _crease_normals(v, f, fn_raw, vis, crease_deg) * sgn[vis, None, None]
        cn = (cn @ basis.T).astype(np.float32)  # (K, 3, 3)
        g = cn[np.searchsorted(vis, fid)]  # (M, 3, 3)
        n = bp[:, 0:1] * g[:, 0] + bp[:, 1:2] * g[:, 1] + bp[:, 2:3] * g[:, 2]
        n /= np.maximum(np.sqrt((n * n).sum(axis=1, keepdims=True)), np.float32(1e-30))
    else:
        n = ((fn * sgn[:, None]) @ basis.T).astype(np.float32)[fid]
    nc = n
    nc[:, 2] = np.maximum(nc[:, 2], 0.0)  # interpolated normals can tip away near silhouettes

    def lit(d: np.ndarray) -> np.ndarray:
        return np.maximum(nc @ d.astype(np.float32), np.float32(0.0))

    half = _KEY_DIR + _HEAD_DIR
    diffuse = 0.32 + 0.58 * lit(_KEY_DIR) + 0.28 * lit(_HEAD_DIR) + 0.15 * lit(_FILL_DIR)
    spec = 0.10 * lit(half / np.linalg.norm(half)) ** 24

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
        sil, crease = _edge_mask(dbuf.reshape(H, W), nbuf.reshape(H, W, 3), fg.reshape(H, W),
                                 tol.reshape(H, W), math.cos(math.radians(crease_deg + 15.0)))
        dark = 1.0 - float(edges) * (0.55 * sil.reshape(-1)[covered] + 0.28 * crease.reshape(-1)[covered])
        shade *= np.clip(dark, 0.0, 1.0).astype(np.float32)[:, None]
    img = np.empty((H * W, 3), dtype=np.float32)
    img[:] = bg
    img[covered] = np.clip(shade, 0.0, 1.0)
    return _to_uint8(_downsample(img.reshape(H, W, 3), ss))


# --------------------------------------------------------------------------------------------
# Point clouds
# --------------------------------------------------------------------------------------------

_POINT_COLOR = (0.45, 0.55, 0.75)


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
    w, h = _size_wh(size)
    ss = max(1, int(supersample))
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    bg = np.asarray(_vec3(background, "background"))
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
        return _to_uint8(_downsample(img.reshape(H, W, 3), ss))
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
    light = 0.66 + 0.2 * np.clip(nc @ _KEY_DIR, 0, None) + 0.2 * nz
    dsel = depth[idx]
    dmin, dmax = float(dsel.min()), float(dsel.max())
    t = (depth[pid] - dmin) / max(dmax - dmin, 1e-12)
    fade = 1.0 - 0.25 * t  # farther points slightly darker
    img[cov] = np.clip(col[pid] * (light * fade)[:, None], 0.0, 1.0)
    return _to_uint8(_downsample(img.reshape(H, W, 3), ss))


def template_colors(template_points: np.ndarray) -> np.ndarray:
    """Color each template point by its position: (N, 3) points -> (N, 3) RGB in [0, 1].

    Coordinates are normalized per axis to [-1, 1] over the template's bounding box and mapped
    smoothly (x -> red, y -> green, z -> blue, kept within [0.2, 0.95] so no point is black or
    white and shading stays visible). Points that correspond across shapes of one generator share a template index,
    hence a color.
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


# --------------------------------------------------------------------------------------------
# Layout and output
# --------------------------------------------------------------------------------------------


def _as_rgb_uint8(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"expected an (H, W, 3) image, got shape {a.shape}")
    a = a[:, :, :3]
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating):
            a = _to_uint8(a)
        else:
            a = np.clip(a, 0, 255).astype(np.uint8)
    return a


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
    from PIL import Image, ImageDraw, ImageFont

    imgs = [_as_rgb_uint8(im) for im in images]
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
    out[:] = _to_uint8(np.asarray(_vec3(background, "background")))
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


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W, 3) image (uint8, or floats in [0, 1]) as PNG, atomically."""
    from PIL import Image

    pil = Image.fromarray(_as_rgb_uint8(image))
    with atomic_open(path, "wb") as f:
        pil.save(f, format="PNG")


# -- the 2D exploration map -----------------------------------------------------------------

# five stops of viridis, linearly interpolated (enough for heat maps)
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float) / 255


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
    """(n, 3) distinct light colors in [0, 1] (golden-angle hues) for Voronoi cells."""
    import colorsys

    return np.array([colorsys.hls_to_rgb((i * 0.618034) % 1.0, 0.82, 0.55) for i in range(n)])


def space_map(space, size: int = 512, path: np.ndarray | None = None, heat: np.ndarray | None = None,
              vmin: float | None = None, vmax: float | None = None, labels: bool = True, margin: int = 28,
              title: str | None = None) -> np.ndarray:
    """A picture (size, size, 3) uint8 of an exploration space: Voronoi cells of the landmarks
    (or a per-element ``heat`` (F,) through ``colormap``), Delaunay edges, landmarks with names,
    and an optional 2D ``path`` (P, 2), blue at its start and red at its end."""
    from PIL import Image, ImageDraw
    from scipy.spatial import Delaunay

    pos = np.asarray(space.positions, dtype=np.float64)
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    scale = (size - 2 * margin) / max(float((hi - lo).max()), 1e-12)
    center = (lo + hi) / 2

    def px(p):  # space -> pixel (y up)
        q = (np.asarray(p, float) - center) * scale
        return np.column_stack([size / 2 + q[:, 0], size / 2 - q[:, 1]])

    ys, xs = np.mgrid[0:size, 0:size]
    world = np.column_stack([(xs.ravel() + 0.5 - size / 2) / scale + center[0],
                             (size / 2 - ys.ravel() - 0.5) / scale + center[1]])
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
    P = px(pos)
    for i, j in np.asarray(space.edges):
        draw.line([tuple(P[i]), tuple(P[j])], fill=(90, 90, 90), width=1)
    if path is not None and len(path) > 1:
        Q = px(path)
        draw.line([tuple(q) for q in Q], fill=(30, 30, 30), width=3)
    for k, (x, y) in enumerate(P):
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], fill=(20, 20, 20))
        if labels:
            name = str(space.names[k])
            w = draw.textlength(name)
            tx = x + 6 if x + 6 + w < size - 2 else x - 6 - w  # keep names inside the picture
            draw.text((tx, y - 6), name, fill=(0, 0, 0))
    if path is not None and len(path):
        Q = px(path)
        for q, col in ((Q[0], (40, 90, 230)), (Q[-1], (225, 40, 40))):
            draw.ellipse([q[0] - 6, q[1] - 6, q[0] + 6, q[1] + 6], fill=col, outline=(0, 0, 0))
    if title:
        draw.text((8, 6), title, fill=(0, 0, 0))
    return np.asarray(pil)
