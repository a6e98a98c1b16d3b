"""Procedural chairs: a seat on a leg assembly, a back rising from the seat's rear, optional arms.

Built in metres, y up, the seat's front edge towards -z and the back at +z; the caller
normalizes into the working frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shapespace.shapes.primitives import Part

from . import primitives as P

SEAT_SHAPES = ("rectangular", "rounded", "round", "trapezoid")
LEG_STYLES = ("straight4", "splayed4", "sled", "cantilever", "pedestal_star", "pedestal_disk")
BACK_STYLES = ("solid", "solid_raised", "vertical_slats", "horizontal_slats", "spindle_frame")
ARM_STYLES = ("none", "post_rest", "tube")


@dataclass
class ChairParams:
    """Everything that determines one chair (lengths in metres, angles in degrees)."""

    seat_shape: str
    leg_style: str
    leg_profile: str  # square | round | tapered (four-legged styles)
    back_style: str
    arm_style: str
    stretchers: str  # none | h | box (four-legged styles)
    casters: bool  # pedestal_star: wheels (True) or glides
    cushion: bool  # bevelled, thicker seat
    seat_height: float
    seat_width: float
    seat_depth: float
    seat_thickness: float
    seat_corner_radius: float
    seat_rear_width_ratio: float  # trapezoid: rear width / front width
    leg_thickness: float
    leg_inset: float
    leg_splay: float  # horizontal foot offset of splayed legs
    stretcher_height: float
    base_radius: float  # pedestal styles
    column_radius: float
    back_height: float
    back_width_ratio: float
    back_tilt_deg: float
    back_curve: float  # sagitta of the back's horizontal curve
    back_thickness: float
    post_width: float
    n_slats: int
    slat_size: float  # width of vertical slats / height of horizontal slats
    top_rail_height: float
    bottom_rail: bool
    arm_height: float
    arm_width: float


def _pick(rng: np.random.Generator, options, p=None) -> str:
    return str(options[int(rng.choice(len(options), p=p))])


def sample_params(rng: np.random.Generator) -> ChairParams:
    """Draw a chair's style choices and proportions from ``rng``."""
    seat_shape = _pick(rng, SEAT_SHAPES, [0.3, 0.3, 0.15, 0.25])
    leg_style = _pick(rng, LEG_STYLES, [0.3, 0.18, 0.12, 0.1, 0.2, 0.1])
    back_style = _pick(rng, BACK_STYLES, [0.25, 0.15, 0.22, 0.2, 0.18])
    arm_style = _pick(rng, ARM_STYLES, [0.55, 0.3, 0.15])
    four_legs = leg_style in ("straight4", "splayed4")
    leg_profile = _pick(rng, ("square", "round", "tapered")) if four_legs else "round"
    stretchers = _pick(rng, ("none", "h", "box"), [0.5, 0.25, 0.25]) if four_legs else "none"
    cushion = bool(rng.random() < (0.6 if leg_style.startswith("pedestal") else 0.3))
    width = float(rng.uniform(0.40, 0.58))
    depth = width * float(rng.uniform(0.95, 1.05)) if seat_shape == "round" else float(rng.uniform(0.38, 0.55))
    back_height = float(rng.uniform(0.30, 0.58))
    back_tilt = float(rng.uniform(0.0, 18.0))
    return ChairParams(
        seat_shape=seat_shape,
        leg_style=leg_style,
        leg_profile=leg_profile,
        back_style=back_style,
        arm_style=arm_style,
        stretchers=stretchers,
        casters=bool(rng.random() < 0.7) and leg_style == "pedestal_star",
        cushion=cushion,
        seat_height=float(rng.uniform(0.42, 0.52) if leg_style == "pedestal_star" else rng.uniform(0.40, 0.50)),
        seat_width=width,
        seat_depth=depth,
        seat_thickness=float(rng.uniform(0.06, 0.10) if cushion else rng.uniform(0.025, 0.06)),
        seat_corner_radius=float(rng.uniform(0.04, 0.12)),
        seat_rear_width_ratio=float(rng.uniform(0.72, 0.9)),
        leg_thickness=float(rng.uniform(0.025, 0.05)),
        leg_inset=float(rng.uniform(0.0, 0.04)),
        leg_splay=float(rng.uniform(0.03, 0.08)),
        stretcher_height=float(rng.uniform(0.10, 0.24)),
        base_radius=float(rng.uniform(0.26, 0.34) if leg_style == "pedestal_star" else rng.uniform(0.18, 0.26)),
        column_radius=float(rng.uniform(0.022, 0.035) if leg_style == "pedestal_star" else rng.uniform(0.03, 0.05)),
        back_height=back_height,
        back_width_ratio=float(rng.uniform(0.55, 0.72) if seat_shape == "round" else rng.uniform(0.78, 0.95)),
        back_tilt_deg=back_tilt,
        back_curve=float(rng.uniform(0.0, 0.06) if rng.random() < 0.6 else 0.0),
        back_thickness=float(rng.uniform(0.02, 0.04)),
        post_width=float(rng.uniform(0.025, 0.045)),
        n_slats=int(rng.integers(3, 8) if back_style != "horizontal_slats" else rng.integers(2, 6)),
        slat_size=float(rng.uniform(0.03, 0.07)),
        top_rail_height=float(rng.uniform(0.05, 0.11)),
        bottom_rail=bool(rng.random() < 0.5),
        arm_height=float(rng.uniform(0.17, 0.26)),
        arm_width=float(rng.uniform(0.035, 0.065)),
    )


# -- seat profile queries --------------------------------------------------------------------


def seat_profile(p: ChairParams) -> np.ndarray:
    """(N, 2) seat outline in the xz-plane (x across, z front (-) to back (+))."""
    w, d = p.seat_width, p.seat_depth
    if p.seat_shape == "rectangular":
        return P.rounded_rectangle(w, d, 0.01, 3)
    if p.seat_shape == "rounded":
        return P.rounded_rectangle(w, d, min(p.seat_corner_radius, 0.45 * min(w, d)), 8)
    if p.seat_shape == "round":
        return P.ellipse(w, d, 48)
    rear = 0.5 * w * p.seat_rear_width_ratio
    trap = np.array([[-w / 2, -d / 2], [w / 2, -d / 2], [rear, d / 2], [-rear, d / 2]])
    return P.round_corners(trap, 0.03, 4)


def _span(profile: np.ndarray, axis: int, value: float) -> tuple[float, float]:
    """Where the line {profile[:, axis] == value} crosses the outline: (min, max) of the other coordinate."""
    a, b = profile[:, axis], profile[:, 1 - axis]
    a2, b2 = np.roll(a, -1), np.roll(b, -1)
    hit = (a - value) * (a2 - value) <= 0
    hit &= a != a2
    t = (value - a[hit]) / (a2[hit] - a[hit])
    cross = b[hit] + t * (b2[hit] - b[hit])
    if len(cross) == 0:
        return 0.0, 0.0
    return float(cross.min()), float(cross.max())


def _half_width_at(profile: np.ndarray, z: float) -> float:
    lo, hi = _span(profile, 1, z)
    return min(-lo, hi)


def _rear_z_at(profile: np.ndarray, x: float) -> float:
    return _span(profile, 0, x)[1]


# -- the back --------------------------------------------------------------------------------


class _BackFrame:
    """Coordinates on the back's mid-surface: height fraction s (0 at the seat top, 1 at the
    top), lateral x and an offset along the back's normal (towards +z)."""

    def __init__(self, p: ChairParams, profile: np.ndarray, half_width: float):
        self.h = p.seat_height
        self.height = p.back_height
        t = np.radians(p.back_tilt_deg)
        self.up = np.array([0.0, np.cos(t), np.sin(t)])
        self.normal = np.array([0.0, -np.sin(t), np.cos(t)])
        self.hw = half_width
        inset = max(p.post_width, p.back_thickness) / 2 + 0.006
        self.z0 = _rear_z_at(profile, 0.0) - inset
        # Curve at least enough that the back's ends stay on the seat (round / tapered seats).
        x_max = 0.98 * float(profile[:, 0].max())
        z_end = _rear_z_at(profile, min(half_width + p.post_width / 2, x_max)) - inset
        self.curve = max(p.back_curve, self.z0 - z_end)

    def point(self, s: float, x: float, offset: float = 0.0) -> np.ndarray:
        """(3,) point on (or ``offset`` behind) the back surface."""
        base = np.array([x, self.h, self.z0 - self.curve * (x / self.hw) ** 2])
        return base + s * self.height * self.up + offset * self.normal

    def slab(self, s0: float, s1: float, x0: float, x1: float, thickness: float, nx: int | None = None) -> Part:
        """A board following the back's curve: height fractions s0..s1, lateral x0..x1."""
        if nx is None:
            nx = 2 if self.curve < 1e-4 else max(2, int(np.ceil(14 * (x1 - x0) / (2 * self.hw))) + 1)
        # Cross-section in (metres along the back, offset along its normal), edges eased.
        hm = (s1 - s0) * self.height
        prof = P.rounded_rectangle(hm, thickness, 0.45 * min(hm, thickness), 3)
        s_mid = 0.5 * (s0 + s1)
        rings = [[self.point(s_mid + a / self.height, x, b) for a, b in prof] for x in np.linspace(x0, x1, nx)]
        return P.loft(np.asarray(rings))


def _back(p: ChairParams, bf: _BackFrame) -> list[Part]:
    """Back parts: panel / slats / spindles and the posts that carry them."""
    hw, pw, t = bf.hw, p.post_width, p.back_thickness
    s_seat = -0.8 * p.seat_thickness / p.back_height  # reach down into the seat
    rail = min(p.top_rail_height / p.back_height, 0.3)
    parts: list[Part] = []

    def posts(round_: bool = False) -> list[Part]:
        out = []
        for sx in (-1.0, 1.0):
            if round_:
                out.append(P.cylinder(bf.point(s_seat, sx * hw), bf.point(1.0, sx * hw), pw / 2, 12))
            else:
                out.append(bf.slab(s_seat, 1.0, sx * hw - pw / 2, sx * hw + pw / 2, pw, 2))
        return out

    if p.back_style == "solid":
        parts.append(bf.slab(s_seat, 1.0, -hw - pw / 2, hw + pw / 2, t))
    elif p.back_style == "solid_raised":
        parts += posts()
        parts.append(bf.slab(0.3, 1.0, -hw, hw, t))
    elif p.back_style == "vertical_slats":
        parts += posts()
        parts.append(bf.slab(1.0 - rail, 1.0, -hw, hw, 0.8 * pw))
        s_low = s_seat
        if p.bottom_rail:
            parts.append(bf.slab(0.08, 0.08 + rail * 0.7, -hw, hw, 0.8 * pw))
            s_low = 0.1
        xs = np.linspace(-hw, hw, p.n_slats + 2)[1:-1]
        sw = min(p.slat_size, 0.7 * (xs[1] - xs[0]) if len(xs) > 1 else p.slat_size)
        for x in xs:
            parts.append(bf.slab(s_low, 1.0 - 0.5 * rail, x - sw / 2, x + sw / 2, 0.5 * pw, 3))
    elif p.back_style == "horizontal_slats":
        parts += posts()
        sh = min(p.slat_size / p.back_height, 0.7 / p.n_slats)
        tops = np.linspace(1.0, 0.35 + sh, p.n_slats)
        for top in tops:
            parts.append(bf.slab(top - sh, top, -hw, hw, 0.6 * pw))
    else:  # spindle_frame (Windsor-like)
        parts += posts(round_=True)
        parts.append(bf.slab(1.0 - rail, 1.0, -hw, hw, 0.9 * pw))
        s_low = s_seat
        if p.bottom_rail:
            parts.append(bf.slab(0.06, 0.06 + rail * 0.6, -hw, hw, 0.8 * pw))
            s_low = 0.09
        for x in np.linspace(-hw, hw, p.n_slats + 2)[1:-1]:
            parts.append(P.cylinder(bf.point(s_low, x), bf.point(1.0 - rail / 2, x), 0.008, 8))
    return parts


# -- legs ------------------------------------------------------------------------------------


def _leg_tops(p: ChairParams, profile: np.ndarray) -> np.ndarray:
    """(4, 2) xz positions of four legs under the seat: front-left, front-right, rear-right, rear-left."""
    inset = p.leg_inset + p.leg_thickness / 2 + 0.005
    if p.seat_shape == "round":
        a = np.radians([225.0, 315.0, 45.0, 135.0])
        k = 1.0 - 2 * inset / min(p.seat_width, p.seat_depth)
        return np.stack([0.5 * p.seat_width * k * np.cos(a), 0.5 * p.seat_depth * k * np.sin(a)], 1) * 0.97
    lz = p.seat_depth / 2 - inset
    xf = _half_width_at(profile, -lz) - inset
    xr = _half_width_at(profile, lz) - inset
    return np.array([[-xf, -lz], [xf, -lz], [xr, lz], [-xr, lz]])


def _four_legs(p: ChairParams, profile: np.ndarray) -> list[Part]:
    top_y = p.seat_height - 0.5 * p.seat_thickness
    tops = _leg_tops(p, profile)
    feet = tops.copy()
    if p.leg_style == "splayed4":
        feet = tops + p.leg_splay * np.sign(tops)
    lt = p.leg_thickness
    parts: list[Part] = []
    for (tx, tz), (fx, fz) in zip(tops, feet):
        a, b = np.array([fx, 0.0, fz]), np.array([tx, top_y, tz])
        parts.append(P.leg(a, b, p.leg_profile, lt, square=0.8, flare=1.25, round_edge=0.2,
                           taper=(0.3, 0.55), segments=20))
    if p.stretchers != "none":

        def at(i: int) -> np.ndarray:  # point on leg i's axis at stretcher height
            f = p.stretcher_height / top_y
            return np.array([feet[i, 0] + f * (tops[i, 0] - feet[i, 0]), p.stretcher_height, feet[i, 1] + f * (tops[i, 1] - feet[i, 1])])

        r = 0.3 * lt
        pairs = [(0, 3), (1, 2)] if p.stretchers == "h" else [(0, 1), (1, 2), (2, 3), (3, 0)]
        for i, j in pairs:
            parts.append(P.cylinder(at(i), at(j), r, 12))
        if p.stretchers == "h":
            parts.append(P.cylinder((at(0) + at(3)) / 2, (at(1) + at(2)) / 2, r, 12))
    return parts


def _runners(p: ChairParams, profile: np.ndarray) -> list[Part]:
    """Sled runners or cantilever frames: one bent tube per side."""
    r = max(0.6 * p.leg_thickness, 0.011) / 2 + 0.004
    lz = p.seat_depth / 2 - 0.04
    y_top = p.seat_height - p.seat_thickness - 0.5 * r
    parts = []
    for sx in (-1.0, 1.0):
        x = sx * (min(_half_width_at(profile, -lz), _half_width_at(profile, lz)) - 0.04)
        if p.leg_style == "sled":
            pts = [(x, y_top + r, -lz), (x, r, -lz - 0.03), (x, r, lz + 0.03), (x, y_top + r, lz)]
            bend = 0.06
        else:
            pts = [(x, y_top, 0.9 * lz), (x, y_top, -lz), (x, r, -lz - 0.05), (x, r, 0.9 * lz)]
            bend = 0.08
        path = P.fillet_polyline(np.array(pts), bend, 8)
        parts.append(P.tube(path, r, 12))
    return parts


def _pedestal(p: ChairParams) -> list[Part]:
    under = p.seat_height - p.seat_thickness
    parts: list[Part] = []
    if p.leg_style == "pedestal_disk":
        # Tulip base: a flat disc flaring smoothly into the column.
        ys = np.concatenate([[0.0, 0.015], 0.015 + np.geomspace(0.005, under - 0.005, 12)])
        radii = p.column_radius + (p.base_radius - p.column_radius) * np.exp(-(ys - 0.015) / 0.05)
        radii[:2] = p.base_radius
        parts.append(P.revolve(ys, radii, segments=32))
        return parts
    wheel_r = 0.025
    y_end = 2 * wheel_r + 0.02 if p.casters else 0.03
    hub_lo, hub_hi = y_end - 0.01, y_end + 0.05
    parts.append(P.cylinder((0, hub_lo, 0), (0, hub_hi, 0), 0.045, 16))
    mid = hub_hi + 0.55 * (under - 0.03 - hub_hi)
    parts.append(P.cylinder((0, hub_hi - 0.01, 0), (0, mid, 0), p.column_radius, 16))
    parts.append(P.cylinder((0, mid - 0.03, 0), (0, under - 0.02, 0), 0.55 * p.column_radius, 12))
    parts.append(P.rounded_box((-0.1, under - 0.035, -0.12), (0.1, under + 0.003, 0.1), 0.01))  # tilt mechanism
    for k in range(5):
        a = -np.pi / 2 + 2 * np.pi * k / 5  # first arm points forward (-z)
        d = np.array([np.cos(a), 0.0, np.sin(a)])
        end = d * p.base_radius + np.array([0.0, y_end, 0.0])
        parts.append(P.beam(np.array([0.0, 0.5 * (hub_lo + hub_hi), 0.0]), end, 0.045, 0.035, end_scale=0.7, radius=0.01))
        if p.casters:
            parts.append(P.cylinder(end, end - np.array([0.0, y_end - wheel_r, 0.0]), 0.008, 8))
            side = np.array([-d[2], 0.0, d[0]])
            c = end * np.array([1.0, 0.0, 1.0]) + np.array([0.0, wheel_r, 0.0])
            parts.append(P.cylinder(c - 0.012 * side, c + 0.012 * side, wheel_r, 14))
        else:
            foot = end * np.array([1.0, 0.0, 1.0])
            parts.append(P.frustum(foot, end + np.array([0.0, 0.005, 0.0]), 0.02, 0.014, 12))
    return parts


# -- arms ------------------------------------------------------------------------------------


def _arms(p: ChairParams, profile: np.ndarray, bf: _BackFrame) -> list[Part]:
    h, t = p.seat_height, p.seat_thickness
    ah = min(p.arm_height, 0.8 * p.back_height * bf.up[1])
    s_arm = ah / (p.back_height * bf.up[1])
    xa = bf.hw
    # The front post stands where the seat is still wide enough to carry it.
    zs = np.linspace(-p.seat_depth / 2, 0.0, 60)
    ok = [z for z in zs if _half_width_at(profile, z) >= xa + p.arm_width / 2]
    zf = (ok[0] if ok else 0.0) + p.arm_width / 2 + 0.02
    parts: list[Part] = []
    for sx in (-1.0, 1.0):
        x = sx * xa
        zb = bf.point(s_arm, x)[2] + 0.005
        if p.arm_style == "post_rest":
            parts.append(P.rounded_box((x - 0.4 * p.arm_width, h - 0.5 * t, zf - 0.015), (x + 0.4 * p.arm_width, h + ah, zf + 0.015), 0.008))
            parts.append(P.rounded_box((x - p.arm_width / 2, h + ah, zf - 0.05), (x + p.arm_width / 2, h + ah + 0.025, zb), 0.01))
        else:
            pts = np.array([(x, h - 0.5 * t, zf), (x, h + ah, zf - 0.02), (x, h + ah, zb)])
            parts.append(P.tube(P.fillet_polyline(pts, 0.06, 8), 0.014, 12))
    return parts


#: semantic part labels (indices into this tuple), for correspondence metrics
PART_LABELS = ("seat", "base", "back", "arms")


def build(p: ChairParams) -> list[Part]:
    """The chair's parts, in metres (y up, front towards -z)."""
    return build_labeled(p)[0]


def build_labeled(p: ChairParams) -> tuple[list[Part], list[int]]:
    """``build`` plus the PART_LABELS index of each part."""
    profile = seat_profile(p)
    parts = [P.prism(profile, p.seat_height - p.seat_thickness, p.seat_height, bevel=0.02 if p.cushion else 0.0)]
    labels = [0]
    if p.leg_style in ("straight4", "splayed4"):
        parts += _four_legs(p, profile)
    elif p.leg_style in ("sled", "cantilever"):
        parts += _runners(p, profile)
    else:
        parts += _pedestal(p)
    labels += [1] * (len(parts) - len(labels))
    if p.seat_shape == "trapezoid":
        rear_half = 0.5 * p.seat_width * p.seat_rear_width_ratio
    else:
        rear_half = 0.5 * p.seat_width
    hw = p.back_width_ratio * rear_half - p.post_width / 2
    bf = _BackFrame(p, profile, hw)
    parts += _back(p, bf)
    labels += [2] * (len(parts) - len(labels))
    if p.arm_style != "none":
        parts += _arms(p, profile, bf)
    labels += [3] * (len(parts) - len(labels))
    return parts, labels
