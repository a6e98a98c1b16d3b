"""Procedural airplanes: a lofted fuselage, a swept/tapered wing with dihedral, a tail group
(conventional, T, V or twin fins) and 0, 2 or 4 engines.

Built with fuselage length 1, y up, the nose towards -z and the wings spanning x.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shapespace.shapes.primitives import Part

from . import primitives as P

WING_POSITIONS = ("low", "mid", "high")
TAIL_STYLES = ("conventional", "t_tail", "v_tail", "twin")
ENGINE_LAYOUTS = ("none", "wing2", "wing4", "rear2", "prop")

_Z = np.array([0.0, 0.0, 1.0])
_Y = np.array([0.0, 1.0, 0.0])
_X = np.array([1.0, 0.0, 0.0])


@dataclass
class AirplaneParams:
    """Everything that determines one airplane (fuselage length 1; angles in degrees)."""

    wing_position: str
    tail_style: str
    engine_layout: str
    wing_kink: bool  # airliner-style unswept inboard trailing edge
    winglets: bool
    canopy: bool
    n_blades: int  # prop layout
    fuselage_radius: float
    fuselage_aspect: float  # cross-section height / width
    nose_fraction: float
    tail_fraction: float
    tail_radius_ratio: float
    tail_upsweep: float
    wing_span: float
    wing_root_chord: float
    wing_taper: float
    wing_sweep_deg: float
    wing_dihedral_deg: float
    wing_x: float  # root leading edge, as a fraction of the length from the nose
    wing_thickness: float
    htail_span: float
    htail_chord: float
    htail_sweep_deg: float
    htail_dihedral_deg: float
    vtail_height: float
    vtail_chord: float
    vtail_sweep_deg: float
    vtail_angle_deg: float  # V-tail: angle of each surface above horizontal
    engine_radius: float
    engine_length: float
    engine_stations: list = field(default_factory=list)  # spanwise fractions of the half-span


def _pick(rng: np.random.Generator, options, p=None) -> str:
    return str(options[int(rng.choice(len(options), p=p))])


def sample_params(rng: np.random.Generator) -> AirplaneParams:
    """Draw an airplane's configuration and proportions from ``rng``."""
    engines = _pick(rng, ENGINE_LAYOUTS, [0.2, 0.3, 0.2, 0.15, 0.15])
    tail = _pick(rng, TAIL_STYLES, [0.45, 0.25, 0.15, 0.15])
    if engines == "rear2":
        tail = "t_tail"  # tail-mounted engines leave no room for a low stabiliser
    position = _pick(rng, WING_POSITIONS, [0.45, 0.2, 0.35])
    if engines == "prop" and rng.random() < 0.6:
        position = "high"
    dihedral = {"low": rng.uniform(3.0, 7.0), "mid": rng.uniform(0.0, 5.0), "high": rng.uniform(-4.0, 2.0)}[position]
    sweep = float(rng.uniform(0.0, 8.0) if engines == "prop" else rng.uniform(5.0, 38.0))
    if engines == "wing4":
        stations = [float(rng.uniform(0.24, 0.32)), float(rng.uniform(0.5, 0.62))]
    elif engines == "wing2":
        stations = [float(rng.uniform(0.28, 0.4))]
    else:
        stations = []
    return AirplaneParams(
        wing_position=position,
        tail_style=tail,
        engine_layout=engines,
        wing_kink=bool(rng.random() < 0.5) and sweep > 15.0,
        winglets=bool(rng.random() < 0.4) and sweep > 15.0,
        canopy=bool(rng.random() < 0.7) and engines == "none",
        n_blades=int(rng.integers(2, 5)),
        fuselage_radius=float(rng.uniform(0.04, 0.075)),
        fuselage_aspect=float(rng.uniform(1.0, 1.2)),
        nose_fraction=float(rng.uniform(0.06, 0.1) if engines == "prop" else rng.uniform(0.1, 0.2)),
        tail_fraction=float(rng.uniform(0.22, 0.36)),
        tail_radius_ratio=float(rng.uniform(0.1, 0.25)),
        tail_upsweep=float(rng.uniform(0.6, 1.0)),
        wing_span=float(rng.uniform(0.8, 1.3)),
        wing_root_chord=float(rng.uniform(0.12, 0.22)),
        wing_taper=float(rng.uniform(0.2, 0.6)),
        wing_sweep_deg=sweep,
        wing_dihedral_deg=float(dihedral),
        wing_x=float(rng.uniform(0.3, 0.45)),
        wing_thickness=float(rng.uniform(0.09, 0.14)),
        htail_span=float(rng.uniform(0.25, 0.42)),
        htail_chord=float(rng.uniform(0.08, 0.13)),
        htail_sweep_deg=float(rng.uniform(10.0, 35.0)),
        htail_dihedral_deg=float(rng.uniform(0.0, 7.0)),
        vtail_height=float(rng.uniform(0.1, 0.18)),
        vtail_chord=float(rng.uniform(0.11, 0.18)),
        vtail_sweep_deg=float(rng.uniform(25.0, 50.0)),
        vtail_angle_deg=float(rng.uniform(30.0, 45.0)),
        engine_radius=float(rng.uniform(0.025, 0.045)),
        engine_length=float(rng.uniform(0.12, 0.2)),
        engine_stations=stations,
    )


class _Fuselage:
    """Radius and center-line of the fuselage along t in [0, 1] (nose to tail, z = t - 0.5)."""

    def __init__(self, p: AirplaneParams):
        self.p = p

    def f(self, t: np.ndarray) -> np.ndarray:
        """Radius factor (...,) in (0, 1]."""
        p = self.p
        t = np.asarray(t, float)
        nose = np.sqrt(np.clip(1.0 - (1.0 - t / p.nose_fraction) ** 2, 0.0, 1.0))
        u = np.clip((t - (1.0 - p.tail_fraction)) / p.tail_fraction, 0.0, 1.0)
        tail = 1.0 - (1.0 - p.tail_radius_ratio) * (3 * u**2 - 2 * u**3)
        return np.where(t < p.nose_fraction, nose, tail)

    def center_y(self, t: np.ndarray) -> np.ndarray:
        """Center-line height (...,): a slightly drooped nose, an upswept tail."""
        p = self.p
        t = np.asarray(t, float)
        u = np.clip((t - (1.0 - p.tail_fraction)) / p.tail_fraction, 0.0, 1.0)
        up = p.tail_upsweep * p.fuselage_aspect * (1.0 - p.tail_radius_ratio) * p.fuselage_radius
        droop = -0.25 * p.fuselage_radius * np.clip(1.0 - t / p.nose_fraction, 0.0, 1.0) ** 2
        return droop + up * (3 * u**2 - 2 * u**3)

    def at_z(self, z: float) -> tuple[float, float, float]:
        """(center y, half-width, half-height) of the cross-section at z."""
        t = z + 0.5
        r = self.p.fuselage_radius * float(self.f(t))
        return float(self.center_y(t)), r, r * self.p.fuselage_aspect

    def mesh(self, segments: int = 24) -> Part:
        p = self.p
        tn, tt = p.nose_fraction, p.tail_fraction
        t = np.concatenate(
            [
                tn * (1.0 - np.cos(np.linspace(0.08, np.pi / 2, 10)))[:-1],  # dense near the tip
                np.linspace(tn, 1.0 - tt, 6)[:-1],
                np.linspace(1.0 - tt, 1.0, 10),
            ]
        )
        a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
        r = p.fuselage_radius * self.f(t)
        yc = self.center_y(t)
        rings = np.stack(
            [np.stack([ri * np.cos(a), yc_i + ri * p.fuselage_aspect * np.sin(a), np.full(segments, ti - 0.5)], 1) for ti, ri, yc_i in zip(t, r, yc)]
        )
        return P.loft(rings, start_apex=np.array([0.0, float(self.center_y(0.0)), -0.5]))


class _Wing:
    """Main-wing planform: leading edge, chord and height at each spanwise x."""

    def __init__(self, p: AirplaneParams, fus: _Fuselage):
        self.p = p
        self.half = p.wing_span / 2
        self.z_root = -0.5 + p.wing_x
        yc, _, hh = fus.at_z(self.z_root + 0.5 * p.wing_root_chord)
        self.y_root = yc + {"low": -0.65, "mid": 0.0, "high": 0.72}[p.wing_position] * hh
        self.tan_sweep = np.tan(np.radians(p.wing_sweep_deg))
        self.tan_dih = np.tan(np.radians(p.wing_dihedral_deg))
        self.x_kink = 0.32 * self.half if p.wing_kink else 0.0
        # With a kink the inboard trailing edge is straight across (z const), so the
        # root chord grows by the sweep over the inboard span.
        self.c_kink = p.wing_root_chord
        self.c_root = p.wing_root_chord + self.x_kink * self.tan_sweep
        self.c_tip = p.wing_taper * p.wing_root_chord

    def le(self, x: float) -> np.ndarray:
        """(3,) leading-edge point at spanwise x."""
        ax = abs(x)
        return np.array([x, self.y_root + ax * self.tan_dih, self.z_root + ax * self.tan_sweep])

    def chord(self, x: float) -> float:
        ax = abs(x)
        if self.x_kink > 0 and ax <= self.x_kink:
            return self.c_root + (self.c_kink - self.c_root) * ax / self.x_kink
        u = (ax - self.x_kink) / (self.half - self.x_kink)
        return self.c_kink + (self.c_tip - self.c_kink) * u

    def mesh(self) -> Part:
        xs = [-self.half, 0.0, self.half]
        if self.x_kink > 0:
            xs = [-self.half, -self.x_kink, 0.0, self.x_kink, self.half]
        return P.lifting_surface([(self.le(x), self.chord(x)) for x in xs], _Z, _Y, self.p.wing_thickness, 12)


def _surface(root_le, tip_le, c_root: float, c_tip: float, thickness_dir, thickness: float = 0.1) -> Part:
    """A two-section tail surface or fin from root (3,) to tip (3,) leading edges."""
    return P.lifting_surface([(np.asarray(root_le, float), c_root), (np.asarray(tip_le, float), c_tip)], _Z, thickness_dir, thickness, 10)


def _tail(p: AirplaneParams, fus: _Fuselage) -> list[Part]:
    parts: list[Part] = []
    cv = p.vtail_chord
    z_v = 0.5 - cv - 0.01  # fin root leading edge: trailing edge at the tail's end
    yc, _, hh = fus.at_z(z_v + 0.5 * cv)
    tan_v = np.tan(np.radians(p.vtail_sweep_deg))
    ch = p.htail_chord
    tan_h = np.tan(np.radians(p.htail_sweep_deg))
    hs = p.htail_span / 2

    def htail(root_le: np.ndarray, dihedral_deg: float) -> Part:
        tip = lambda s: root_le + np.array([s * hs, hs * np.tan(np.radians(dihedral_deg)), hs * tan_h])  # noqa: E731
        return P.lifting_surface([(tip(-1.0), 0.45 * ch), (root_le, ch), (tip(1.0), 0.45 * ch)], _Z, _Y, 0.1, 10)

    if p.tail_style == "v_tail":
        ang = np.radians(p.vtail_angle_deg)
        length = 1.2 * max(p.vtail_height / np.sin(ang), 0.7 * hs / np.cos(ang))
        for sx in (-1.0, 1.0):
            out = np.array([sx * np.cos(ang), np.sin(ang), 0.0])
            root = np.array([0.0, yc + 0.3 * hh, z_v])
            tip = root + length * out + np.array([0.0, 0.0, length * tan_v * 0.8])
            thick_dir = np.array([-sx * np.sin(ang), np.cos(ang), 0.0])
            parts.append(_surface(root, tip, cv, 0.45 * cv, thick_dir))
        return parts
    if p.tail_style == "twin":
        z_h = 0.5 - ch - 0.02
        yh, _, _ = fus.at_z(z_h + 0.5 * ch)
        root = np.array([0.0, yh, z_h])
        parts.append(htail(root, 0.0))
        for sx in (-1.0, 1.0):
            # End-plate fins, their leading edge crossing the stabiliser tip's leading edge.
            sweep = 0.5 * tan_v
            base = root + np.array([sx * hs * 0.98, -0.3 * p.vtail_height, 0.98 * hs * tan_h - 0.3 * p.vtail_height * sweep])
            top = base + np.array([0.0, p.vtail_height, p.vtail_height * sweep])
            parts.append(_surface(base, top, 0.9 * ch, 0.6 * ch, _X))
        return parts
    # A single fin rising from inside the tail cone.
    root = np.array([0.0, yc, z_v])
    tip = root + np.array([0.0, hh + p.vtail_height, (hh + p.vtail_height) * tan_v])
    c_tip = 0.45 * cv if p.tail_style == "conventional" else 0.7 * cv
    parts.append(_surface(root, tip, cv, c_tip, _X))
    if p.tail_style == "t_tail":
        hroot = tip + np.array([0.0, -0.01, 0.1 * c_tip])
        parts.append(htail(hroot, -2.0))
    else:
        z_h = 0.5 - ch - 0.015
        yh, _, _ = fus.at_z(z_h + 0.5 * ch)
        parts.append(htail(np.array([0.0, yh, z_h]), p.htail_dihedral_deg))
    return parts


def _nacelle(front: np.ndarray, length: float, radius: float, segments: int = 20) -> Part:
    """Turbofan nacelle along +z from ``front`` (3,): lip, fat body, tapered nozzle."""
    t = np.array([0.0, 0.04, 0.15, 0.45, 0.75, 1.0])
    r = radius * np.array([0.82, 0.95, 1.0, 1.0, 0.85, 0.6])
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    rings = np.stack([np.stack([front[0] + ri * np.cos(a), front[1] + ri * np.sin(a), np.full(segments, front[2] + ti * length)], 1) for ti, ri in zip(t, r)])
    return P.loft(rings)


def _engines(p: AirplaneParams, fus: _Fuselage, wing: _Wing) -> list[Part]:
    parts: list[Part] = []
    re, le = p.engine_radius, p.engine_length
    if p.engine_layout in ("wing2", "wing4"):
        for frac in p.engine_stations:
            for sx in (-1.0, 1.0):
                x = sx * frac * wing.half
                lead = wing.le(x)
                c = wing.chord(x)
                y_wing = lead[1] - 0.5 * p.wing_thickness * c  # underside of the wing
                center_y = y_wing - 0.25 * re - re
                front = np.array([x, center_y, lead[2] - 0.55 * le])
                parts.append(_nacelle(front, le, re))
                # Pylon from the nacelle's top into the wing.
                parts.append(P.box_between((x - 0.2 * re, center_y + 0.7 * re, lead[2] - 0.25 * le), (x + 0.2 * re, lead[1], lead[2] + 0.5 * c)))
    elif p.engine_layout == "rear2":
        z_front = 0.5 - p.vtail_chord - 0.02 - 0.9 * le
        yc, hw, hh = fus.at_z(z_front + 0.5 * le)
        for sx in (-1.0, 1.0):
            x = sx * (hw + 1.3 * re)
            front = np.array([x, yc + 0.25 * hh, z_front])
            parts.append(_nacelle(front, le, re))
            parts.append(P.box_between((min(0.0, x), yc + 0.25 * hh - 0.15 * re, z_front + 0.3 * le), (max(0.0, x), yc + 0.25 * hh + 0.15 * re, z_front + 0.75 * le)))
    elif p.engine_layout == "prop":
        yc = float(fus.center_y(0.0))
        r = 0.55 * p.fuselage_radius
        hub = np.array([0.0, yc, -0.5 - 0.25 * r])
        parts.append(_spinner(hub, r))
        blade_len = 2.2 * p.fuselage_radius
        for k in range(p.n_blades):
            a = 2 * np.pi * k / p.n_blades + np.pi / 2
            d = np.array([np.cos(a), np.sin(a), 0.0])
            parts.append(P.beam(hub + 0.5 * r * d, hub + blade_len * d, 0.045 * blade_len * 2, 0.012, up=(0.0, 0.0, 1.0), end_scale=0.6))
    return parts


def _spinner(base: np.ndarray, radius: float) -> Part:
    """Propeller spinner: a cone with a rounded point, base (3,) facing +z, pointing -z."""
    t = np.linspace(0.0, 1.0, 7)
    r = radius * np.sqrt(1.0 - t**2) + 1e-3
    a = np.linspace(0.0, 2.0 * np.pi, 16, endpoint=False)
    rings = np.stack([np.stack([base[0] + ri * np.cos(a), base[1] + ri * np.sin(a), np.full(16, base[2] + 0.6 * radius - ti * 2.0 * radius)], 1) for ti, ri in zip(t, r)])
    return P.loft(rings, end_apex=base + np.array([0.0, 0.0, 0.6 * radius - 2.1 * radius]))


#: semantic part labels (indices into this tuple), for correspondence metrics
PART_LABELS = ("fuselage", "wing", "tail", "engine")


def build(p: AirplaneParams) -> list[Part]:
    """The airplane's parts (fuselage length 1, nose at z = -0.5)."""
    return build_labeled(p)[0]


def build_labeled(p: AirplaneParams) -> tuple[list[Part], list[int]]:
    """``build`` plus the PART_LABELS index of each part (winglets: wing, canopy: fuselage)."""
    fus = _Fuselage(p)
    wing = _Wing(p, fus)
    parts = [fus.mesh(), wing.mesh()]
    if p.winglets:
        for sx in (-1.0, 1.0):
            tip = wing.le(sx * wing.half)
            c = wing.chord(wing.half)
            h = 0.6 * p.wing_root_chord
            top = tip + np.array([sx * 0.15 * h, h, 0.6 * c])
            parts.append(_surface(tip + np.array([0.0, 0.0, 0.05 * c]), top, 0.9 * c, 0.35 * c, np.array([1.0, -0.15 * sx, 0.0]), 0.08))
    labels = [0] + [1] * (len(parts) - 1)
    parts += _tail(p, fus)
    labels += [2] * (len(parts) - len(labels))
    parts += _engines(p, fus, wing)
    labels += [3] * (len(parts) - len(labels))
    if p.canopy:
        z = -0.5 + 1.3 * p.nose_fraction + 0.05
        yc, _, hh = fus.at_z(z)
        parts.append(P.ellipsoid((0.0, yc + 0.8 * hh, z), (0.55 * p.fuselage_radius, 0.5 * hh, 0.09), 16, 8))
        labels.append(0)
    return parts, labels
