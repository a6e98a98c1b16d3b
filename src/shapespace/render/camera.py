"""Cameras: a look-at ``Camera`` (perspective or orthographic), the per-category standard
views (``default_camera``) and framing a set of points (``fit_camera``).

Conventions (the working frame of :mod:`shapespace.meshes`): y is up, objects face -z, shapes
are normalized into the unit box ``[-0.5, 0.5]^3``. ``size`` arguments are ``(width, height)``
in pixels. Shapes: N points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from shapespace.render._image import size_wh, vec3

__all__ = ["Camera", "default_camera", "fit_camera"]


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
        object.__setattr__(self, "eye", vec3(self.eye, "eye"))
        object.__setattr__(self, "target", vec3(self.target, "target"))
        object.__setattr__(self, "up", vec3(self.up, "up"))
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
        w, h = size_wh(size)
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
# fitted to, for the categories of :mod:`shapespace.shapes`; see Camera.orbit for the angle
# convention. Furniture is seen from the front-left and above like a catalogue shot; airplanes
# (nose at -z) from higher up so the wings read as a shape rather than a line. Framing a
# category's typical envelope rather than the whole unit box makes shapes fill the frame; it is
# fixed per category so shapes compare at one scale.
_CATEGORY_VIEWS: dict[str, tuple[float, float, tuple[float, float, float]]] = {
    "chair": (-40.0, 22.0, (0.75, 1.0, 0.8)),
    "table": (-40.0, 25.0, (1.0, 0.7, 0.8)),
    "airplane": (-35.0, 38.0, (1.0, 0.35, 1.0)),
}
# Plurals and ShapeNet synset ids, as folder names of collections often are.
_CATEGORY_ALIASES = {
    "chairs": "chair", "03001627": "chair",
    "tables": "table", "04379243": "table",
    "airplanes": "airplane", "plane": "airplane", "planes": "airplane",
    "aeroplane": "airplane", "02691156": "airplane",
}
_DEFAULT_VIEW = (-40.0, 22.0, (1.0, 1.0, 1.0))


def _box_corners(extent: Sequence[float]) -> np.ndarray:
    """(8, 3) corners of the origin-centered box with side lengths ``extent`` (3,)."""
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
    w, h = size_wh(size)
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

