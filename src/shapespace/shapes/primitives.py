"""Closed primitive meshes used as the parts of procedural shapes.

Every builder returns a ``Part``: a tuple ``(V, F)`` with ``V`` (n, 3) float64 and ``F``
(m, 3) int64 indexing ``V``. Each part is a closed, connected surface whose faces wind
counter-clockwise seen from outside (positive signed volume). Parts are concatenated into a
shape with :func:`concat`, never boolean-unioned, the way artist-made models are built.

2D profiles are (N, 2) arrays of a closed, convex (or at least star-shaped about its mean)
polygon, without a repeated last point.
"""

from __future__ import annotations

import numpy as np

Part = tuple[np.ndarray, np.ndarray]

_UP = np.array([0.0, 1.0, 0.0])


# -- helpers ---------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3) unit vectors (zero vectors stay zero)."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def perpendicular_frame(axis: np.ndarray, hint: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (3,), (3,) completing unit ``axis`` (3,) to a right-handed frame.

    ``hint`` (3,) is the preferred direction of the first vector (projected off the axis).
    """
    a = _unit(axis)
    h = None if hint is None else np.asarray(hint, dtype=np.float64)
    if h is None or np.linalg.norm(np.cross(a, h)) < 1e-6:
        # Any direction not parallel to the axis.
        h = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(h - np.dot(h, a) * a)
    v = np.cross(a, u)
    return u, v


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume of a closed mesh (V, 3), (F, 3); positive when faces wind outward."""
    t = vertices[faces]
    return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> Part:
    """Flip all faces of a consistently wound closed part (V, 3), (F, 3) if they face inward."""
    f = np.asarray(faces, dtype=np.int64)
    if signed_volume(vertices, f) < 0:
        f = f[:, ::-1].copy()
    return np.asarray(vertices, dtype=np.float64), f


def concat(parts: list[Part]) -> Part:
    """Concatenate parts [(Vi (ni, 3), Fi (mi, 3))] into one (V, 3), (F, 3) mesh."""
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    return np.concatenate(vs).astype(np.float64), np.concatenate(fs).astype(np.int64)


def transform(part: Part, rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> Part:
    """Apply ``x -> R x + t`` (R (3, 3), t (3,)) to a part; winding is re-checked (R may mirror)."""
    v, f = part
    if rotation is not None:
        v = v @ np.asarray(rotation, dtype=np.float64).T
    return orient_outward(v + np.asarray(translation, dtype=np.float64), f)


def mirror_x(part: Part) -> Part:
    """The part mirrored through the plane x = 0 (winding fixed up)."""
    return transform(part, np.diag([-1.0, 1.0, 1.0]))


# -- 2D profiles -----------------------------------------------------------------------------


def rectangle(width: float, depth: float) -> np.ndarray:
    """(4, 2) axis-aligned rectangle centered at the origin."""
    w, d = width / 2.0, depth / 2.0
    return np.array([[-w, -d], [w, -d], [w, d], [-w, d]])


def ellipse(width: float, depth: float, n: int = 48) -> np.ndarray:
    """(n, 2) ellipse with the given full axes, centered at the origin."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([0.5 * width * np.cos(a), 0.5 * depth * np.sin(a)], axis=1)


def round_corners(polygon: np.ndarray, radius: float, n_corner: int = 6) -> np.ndarray:
    """(N, 2) convex polygon -> (N * n_corner, 2) with each corner replaced by a circular arc.

    The radius is clamped so arcs never overlap along an edge.
    """
    p = np.asarray(polygon, dtype=np.float64)
    n = len(p)
    out = []
    for i in range(n):
        b, a, c = p[i], p[i - 1], p[(i + 1) % n]
        ua, uc = _unit2(a - b), _unit2(c - b)
        theta = np.arccos(np.clip(np.dot(ua, uc), -1.0, 1.0))
        # Distance from the corner to the tangent points, at most 45% of either edge.
        dist = min(radius / np.tan(theta / 2.0), 0.45 * np.linalg.norm(a - b), 0.45 * np.linalg.norm(c - b))
        r = dist * np.tan(theta / 2.0)
        bis = _unit2(ua + uc)
        center = b + bis * (r / np.sin(theta / 2.0))
        p1, p2 = b + ua * dist, b + uc * dist
        a1 = np.arctan2(*(p1 - center)[::-1])
        a2 = np.arctan2(*(p2 - center)[::-1])
        da = (a2 - a1 + np.pi) % (2.0 * np.pi) - np.pi  # shortest way round
        for t in np.linspace(0.0, 1.0, n_corner):
            ang = a1 + t * da
            out.append(center + r * np.array([np.cos(ang), np.sin(ang)]))
    return np.asarray(out)


def rounded_rectangle(width: float, depth: float, radius: float, n_corner: int = 6) -> np.ndarray:
    """(4 * n_corner, 2) rectangle with rounded corners, centered at the origin."""
    return round_corners(rectangle(width, depth), radius, n_corner)


def airfoil(thickness: float, n_half: int = 10) -> np.ndarray:
    """(2 * n_half, 2) symmetric NACA 00xx section, chord 1: columns (u along chord, v thickness).

    Leading edge at u = 0, closed trailing edge at u = 1; ``thickness`` is max thickness / chord.
    """
    beta = np.linspace(0.0, np.pi, n_half + 1)
    u = 0.5 * (1.0 - np.cos(beta))  # cosine spacing: dense at both edges
    yt = 5.0 * thickness * (0.2969 * np.sqrt(u) - 0.1260 * u - 0.3516 * u**2 + 0.2843 * u**3 - 0.1036 * u**4)
    yt[-1] = 0.0
    upper = np.stack([u[::-1], yt[::-1]], axis=1)  # TE -> LE
    lower = np.stack([u[1:-1], -yt[1:-1]], axis=1)  # LE -> TE, shared ends dropped
    return np.concatenate([upper, lower])


def _unit2(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


# -- solids ----------------------------------------------------------------------------------

# Faces of a hexahedron whose corners are a bottom quad 0-3 and the top quad 4-7 above it.
_HEX_FACES = np.array(
    [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7]]
    + [[i, (i + 1) % 4, 4 + (i + 1) % 4] for i in range(4)]
    + [[i, 4 + (i + 1) % 4, 4 + i] for i in range(4)],
    dtype=np.int64,
)


def hexahedron(corners: np.ndarray) -> Part:
    """Closed 8-vertex, 12-face solid from corners (8, 3): bottom quad 0-3, top quad 4-7."""
    return orient_outward(np.asarray(corners, dtype=np.float64), _HEX_FACES)


def box(center, size) -> Part:
    """Axis-aligned box: center (3,), full size (3,)."""
    c, h = np.asarray(center, float), 0.5 * np.asarray(size, float)
    sx, sz = np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1])
    bottom = np.stack([c[0] + sx * h[0], np.full(4, c[1] - h[1]), c[2] + sz * h[2]], axis=1)
    top = bottom + np.array([0.0, 2.0 * h[1], 0.0])
    return hexahedron(np.concatenate([bottom, top]))


def box_between(lo, hi) -> Part:
    """Axis-aligned box from its min corner (3,) to its max corner (3,)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return box((lo + hi) / 2.0, hi - lo)


def beam(p0, p1, width: float, height: float, up=None, end_scale: float = 1.0, radius: float = 0.0, n_corner: int = 4) -> Part:
    """Rectangular bar from p0 (3,) to p1 (3,); cross-section width x height (height along ``up``).

    ``end_scale`` shrinks the cross-section at p1 (tapered bars, e.g. office-chair base arms);
    ``radius`` > 0 rounds the four long edges (clamped to 45% of the smaller side).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = _unit(p1 - p0)
    hv, wv = perpendicular_frame(axis, _UP if up is None else up)  # hv ~ up, wv sideways
    if radius > 0:
        prof = rounded_rectangle(width, height, min(radius, 0.45 * min(width, height)), n_corner)
    else:
        prof = rectangle(width, height)
    ring = prof[:, :1] * wv + prof[:, 1:] * hv
    rings = np.stack([p0 + ring, p1 + end_scale * ring])
    if radius > 0:
        return loft(rings)
    return hexahedron(rings.reshape(8, 3))


def rounded_box(lo, hi, radius: float = 0.008, n_corner: int = 6) -> Part:
    """Box from min corner lo (3,) to max corner hi (3,) with its edges along the longest side
    rounded (a board, a rail); radius is clamped to 45% of the smaller cross-section side."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    k = int(np.argmax(size))
    c = (lo + hi) / 2
    p0, p1 = c.copy(), c.copy()
    p0[k], p1[k] = lo[k], hi[k]
    # (up hint, width axis, height axis) per long axis, matching beam()'s frame.
    up, w_ax, h_ax = {0: ((0, 1, 0), 2, 1), 1: ((0, 0, 1), 0, 2), 2: ((0, 1, 0), 0, 1)}[k]
    return beam(p0, p1, size[w_ax], size[h_ax], up=up, radius=radius, n_corner=n_corner)


def loft(rings: np.ndarray, start_apex=None, end_apex=None) -> Part:
    """Closed surface through S cross-section rings (S, N, 3), ring points in matching order.

    Ends are closed by a fan to ``start_apex`` / ``end_apex`` (3,) when given, else to the
    ring's mean (a flat cap); 4-point rings without an apex get a two-triangle cap instead.
    """
    r = np.asarray(rings, dtype=np.float64)
    s, n = r.shape[:2]
    verts = [r.reshape(-1, 3)]
    faces = []
    j = np.arange(n)
    jn = (j + 1) % n
    for i in range(s - 1):
        a, b = i * n + j, i * n + jn
        c, d = (i + 1) * n + jn, (i + 1) * n + j
        faces.append(np.stack([a, b, c], 1))
        faces.append(np.stack([a, c, d], 1))
    count = s * n
    for ring_index, apex, flip in ((0, start_apex, True), (s - 1, end_apex, False)):
        base = ring_index * n
        if apex is None and n == 4:
            cap = np.array([[0, 1, 2], [0, 2, 3]]) + base
        else:
            center = r[ring_index].mean(axis=0) if apex is None else np.asarray(apex, float)
            verts.append(center[None])
            cap = np.stack([np.full(n, count), base + j, base + jn], 1)
            count += 1
        # The start cap must traverse the ring against the side faces' direction.
        faces.append(cap[:, ::-1] if flip else cap)
    return orient_outward(np.concatenate(verts), np.concatenate(faces))


def frustum(p0, p1, r0: float, r1: float, segments: int = 16) -> Part:
    """Capped cone frustum along p0 (3,) -> p1 (3,) with end radii r0, r1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    u, v = perpendicular_frame(p1 - p0)
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    circle = np.cos(a)[:, None] * u + np.sin(a)[:, None] * v  # (segments, 3)
    return loft(np.stack([p0 + r0 * circle, p1 + r1 * circle]))


def cylinder(p0, p1, radius: float, segments: int = 16) -> Part:
    """Capped cylinder from p0 (3,) to p1 (3,)."""
    return frustum(p0, p1, radius, radius, segments)


def revolve(ys: np.ndarray, radii: np.ndarray, center=(0.0, 0.0, 0.0), segments: int = 24) -> Part:
    """Solid of revolution about the vertical line through ``center`` (3,).

    ys (S,) heights relative to center (increasing), radii (S,) > 0: profile of a turned column,
    a tulip base, a nacelle (use :func:`loft` for other axes).
    """
    c = np.asarray(center, float)
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rings = np.stack(
        [np.stack([c[0] + r * np.cos(a), np.full(segments, c[1] + y), c[2] + r * np.sin(a)], 1) for y, r in zip(ys, radii)]
    )
    return loft(rings)


def ellipsoid(center, radii, segments: int = 16, stacks: int = 8) -> Part:
    """UV ellipsoid: center (3,), semi-axes (3,); poles along y are single vertices."""
    c, r = np.asarray(center, float), np.asarray(radii, float)
    phi = np.linspace(0.0, np.pi, stacks + 1)[1:-1]
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rings = np.stack(
        [np.stack([np.sin(p) * np.cos(a), np.full(segments, np.cos(p)), np.sin(p) * np.sin(a)], 1) for p in phi]
    )
    return loft(c + r * rings, start_apex=c + r * np.array([0, 1.0, 0]), end_apex=c - r * np.array([0, 1.0, 0]))


def prism(profile: np.ndarray, y0: float, y1: float, bevel: float = 0.0) -> Part:
    """Vertical extrusion of an (N, 2) profile in the xz-plane from height y0 to y1.

    ``bevel`` > 0 softens the top and bottom edges (a cushion, a table top's eased edge): the
    outermost rings are shrunk by about ``bevel`` towards the profile's center.
    """
    p = np.asarray(profile, dtype=np.float64)
    c = p.mean(axis=0)

    def ring(y: float, shrink: float) -> np.ndarray:
        q = c + (p - c) * shrink
        return np.stack([q[:, 0], np.full(len(q), y), q[:, 1]], axis=1)

    if bevel <= 0:
        return loft(np.stack([ring(y0, 1.0), ring(y1, 1.0)]))
    half = 0.5 * float(np.min(p.max(axis=0) - p.min(axis=0)))
    b = min(bevel, 0.4 * (y1 - y0), 0.5 * half)
    s = 1.0 - b / half
    return loft(np.stack([ring(y0, s), ring(y0 + b, 1.0), ring(y1 - b, 1.0), ring(y1, s)]))


def sweep(path: np.ndarray, profile: np.ndarray, normal=None, scales: np.ndarray | None = None) -> Part:
    """Sweep an (N, 2) profile along a polyline path (P, 3) with parallel-transported frames.

    ``normal`` (3,) orients the profile's first axis at the start; ``scales`` (P,) scales the
    profile along the path. Ends are capped flat.
    """
    p = np.asarray(path, dtype=np.float64)
    prof = np.asarray(profile, dtype=np.float64)
    tang = np.empty_like(p)
    tang[1:-1] = p[2:] - p[:-2]
    tang[0], tang[-1] = p[1] - p[0], p[-1] - p[-2]
    tang = _unit(tang)
    nrm, _ = perpendicular_frame(tang[0], normal)
    rings = []
    for i, t in enumerate(tang):
        nrm = _unit(nrm - np.dot(nrm, t) * t)  # transport the normal to the new tangent
        bin_ = np.cross(t, nrm)
        s = 1.0 if scales is None else float(scales[i])
        rings.append(p[i] + s * (prof[:, :1] * nrm + prof[:, 1:] * bin_))
    return loft(np.stack(rings))


def tube(path: np.ndarray, radius: float, segments: int = 12, normal=None) -> Part:
    """Round tube of the given radius along a polyline (P, 3)."""
    return sweep(path, ellipse(2.0 * radius, 2.0 * radius, segments), normal)


def fillet_polyline(points: np.ndarray, radius: float, n_arc: int = 6) -> np.ndarray:
    """(P, 3) polyline -> (P', 3) with every interior corner rounded by a quadratic arc.

    Keeps the end points; the cut-back at a corner is at most 45% of the adjacent segments.
    """
    p = np.asarray(points, dtype=np.float64)
    out = [p[0]]
    for i in range(1, len(p) - 1):
        a, b, c = p[i - 1], p[i], p[i + 1]
        la, lc = np.linalg.norm(a - b), np.linalg.norm(c - b)
        ua, uc = (a - b) / la, (c - b) / lc
        theta = np.arccos(np.clip(np.dot(ua, uc), -1.0, 1.0))
        if theta > np.pi - 1e-3:  # straight through: nothing to round
            out.append(b)
            continue
        dist = min(radius / np.tan(theta / 2.0), 0.45 * la, 0.45 * lc)
        q0, q2 = b + ua * dist, b + uc * dist
        for t in np.linspace(0.0, 1.0, n_arc):
            out.append((1 - t) ** 2 * q0 + 2 * (1 - t) * t * b + t**2 * q2)
    out.append(p[-1])
    return np.asarray(out)


def lifting_surface(sections: list[tuple[np.ndarray, float]], chord_dir, thickness_dir, thickness: float, n_half: int = 10) -> Part:
    """Wing-like loft through airfoil sections.

    sections: [(leading_edge (3,), chord)] in span order; chord_dir (3,) points from leading to
    trailing edge; thickness_dir (3,) is the section's thickness axis. Tips are capped flat.
    """
    foil = airfoil(thickness, n_half)
    cd = _unit(np.asarray(chord_dir, float))
    td = _unit(np.asarray(thickness_dir, float))
    rings = [np.asarray(le, float) + chord * (foil[:, :1] * cd + foil[:, 1:] * td) for le, chord in sections]
    return loft(np.stack(rings))


def leg(foot, top, profile: str, thickness: float, *, square: float, flare: float, round_edge: float,
        taper: tuple[float, float], segments: int) -> Part:
    """A furniture leg from foot to top: ``profile`` "square" (a beam ``square * thickness``
    wide, ``flare`` times wider at the top, edges rounded by ``round_edge * thickness``),
    "round" (a cylinder) or tapered (a frustum of radii ``taper * thickness``, foot to top)."""
    if profile == "square":
        w = square * thickness
        return beam(foot, top, w, w, up=(0.0, 0.0, 1.0), end_scale=flare, radius=round_edge * thickness)
    if profile == "round":
        return cylinder(foot, top, thickness / 2, segments)
    return frustum(foot, top, taper[0] * thickness, taper[1] * thickness, segments)
