"""Procedural tables: a top on legs, a pedestal, trestles or side panels, with optional aprons,
lower shelves, stretchers and a drawer cabinet (desks).

Built in metres, y up, the long side along x, the user's side towards -z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shapespace.shapes.primitives import Part

from . import primitives as P

KINDS = ("coffee", "side", "dining", "desk", "bar")
TOP_SHAPES = ("rectangular", "rounded", "round", "oval")
BASE_STYLES = ("legs4", "splayed4", "pedestal", "trestle", "panel")

# Per kind: (height range, length range, depth/length range, top shapes' odds, bases' odds).
_KIND_SPECS = {
    "coffee": ((0.35, 0.48), (0.8, 1.4), (0.45, 0.75), (0.35, 0.25, 0.2, 0.2), (0.3, 0.2, 0.15, 0.15, 0.2)),
    "side": ((0.45, 0.65), (0.4, 0.65), (0.75, 1.0), (0.35, 0.2, 0.35, 0.1), (0.4, 0.25, 0.35, 0.0, 0.0)),
    "dining": ((0.72, 0.78), (1.2, 2.2), (0.45, 0.7), (0.35, 0.25, 0.2, 0.2), (0.35, 0.1, 0.25, 0.3, 0.0)),
    "desk": ((0.72, 0.77), (1.0, 1.7), (0.4, 0.6), (0.6, 0.4, 0.0, 0.0), (0.4, 0.0, 0.0, 0.25, 0.35)),
    "bar": ((0.95, 1.1), (0.55, 0.85), (0.8, 1.0), (0.2, 0.2, 0.6, 0.0), (0.4, 0.0, 0.6, 0.0, 0.0)),
}


# Leg thickness range per kind: slender side and bar tables, sturdy dining tables.
_LEG_THICKNESS = {"coffee": (0.035, 0.07), "side": (0.028, 0.05), "dining": (0.05, 0.09), "desk": (0.04, 0.07), "bar": (0.03, 0.055)}


@dataclass
class TableParams:
    """Everything that determines one table (metres)."""

    kind: str
    top_shape: str
    base_style: str
    leg_profile: str  # square | round | tapered (leg styles)
    pedestal_base: str  # disk | cross | star (pedestal)
    column_style: str  # cylinder | turned | square (pedestal)
    trestle_style: str  # post | x (trestle)
    apron: bool
    shelf: bool
    stretchers: bool
    modesty_panel: bool  # panel style: a board across the back
    drawer_unit: bool  # desks: a drawer cabinet replaces one end's support
    n_drawers: int
    n_pedestals: int
    height: float
    length: float
    depth: float
    top_thickness: float
    corner_radius: float
    edge_bevel: float
    leg_thickness: float
    leg_inset: float
    leg_splay: float
    apron_height: float
    shelf_height: float
    stretcher_height: float
    column_radius: float
    base_radius: float
    panel_thickness: float


def _pick(rng: np.random.Generator, options, p=None) -> str:
    p = None if p is None else np.asarray(p, float) / np.sum(p)
    return str(options[int(rng.choice(len(options), p=p))])


def sample_params(rng: np.random.Generator) -> TableParams:
    """Draw a table's kind, style choices and proportions from ``rng``."""
    kind = _pick(rng, KINDS, [0.25, 0.15, 0.3, 0.15, 0.15])
    (h0, h1), (l0, l1), (d0, d1), shape_odds, base_odds = _KIND_SPECS[kind]
    top_shape = _pick(rng, TOP_SHAPES, shape_odds)
    base_style = _pick(rng, BASE_STYLES, base_odds)
    if top_shape in ("round", "oval") and base_style in ("trestle", "panel"):
        base_style = "pedestal"  # boards need a straight edge to sit under
    length = float(rng.uniform(l0, l1))
    if top_shape == "round":
        length = min(length, 1.3)
        depth = length
    else:
        depth = length * float(rng.uniform(d0, d1))
        depth = min(max(depth, 0.4), 1.1)
    legs = base_style in ("legs4", "splayed4")
    straight_top = top_shape in ("rectangular", "rounded")
    shelf = bool(rng.random() < (0.45 if kind in ("coffee", "side", "desk") else 0.1)) and base_style in ("legs4", "splayed4", "panel")
    stretchers = bool(rng.random() < 0.35) and legs and not shelf
    ped_len = length if top_shape != "round" else 0.0
    return TableParams(
        kind=kind,
        top_shape=top_shape,
        base_style=base_style,
        leg_profile=_pick(rng, ("square", "round", "tapered")) if legs else "square",
        pedestal_base=_pick(rng, ("disk", "cross", "star")) if base_style == "pedestal" else "none",
        column_style=_pick(rng, ("cylinder", "turned", "square")) if base_style == "pedestal" else "none",
        trestle_style=_pick(rng, ("post", "x")) if base_style == "trestle" else "none",
        apron=bool(rng.random() < 0.55) and legs and straight_top,
        shelf=shelf,
        stretchers=stretchers,
        modesty_panel=bool(rng.random() < 0.6) and base_style == "panel",
        drawer_unit=bool(rng.random() < 0.5) and kind == "desk" and base_style in ("legs4", "panel"),
        n_drawers=int(rng.integers(2, 5)),
        n_pedestals=2 if base_style == "pedestal" and (ped_len > 1.3 or length > 1.6 * depth) else 1,
        height=float(rng.uniform(h0, h1)),
        length=length,
        depth=depth,
        top_thickness=float(rng.uniform(0.02, 0.06)),
        corner_radius=float(rng.uniform(0.03, 0.15)),
        edge_bevel=float(rng.uniform(0.003, 0.012)),
        leg_thickness=float(rng.uniform(*_LEG_THICKNESS[kind])),
        leg_inset=float(rng.uniform(0.02, 0.12)),
        leg_splay=float(rng.uniform(0.03, 0.09)),
        apron_height=float(rng.uniform(0.05, 0.12)),
        shelf_height=float(rng.uniform(0.08, 0.3)),
        stretcher_height=float(rng.uniform(0.1, 0.25)),
        column_radius=float(rng.uniform(0.05, 0.09) * min(length, depth, 1.0)),
        base_radius=float(rng.uniform(0.32, 0.45)),
        panel_thickness=float(rng.uniform(0.02, 0.045)),
    )


def top_profile(p: TableParams) -> np.ndarray:
    """(N, 2) table-top outline in the xz-plane."""
    if p.top_shape == "rectangular":
        return P.rounded_rectangle(p.length, p.depth, 0.006, 6)
    if p.top_shape == "rounded":
        return P.rounded_rectangle(p.length, p.depth, min(p.corner_radius, 0.4 * p.depth), 8)
    return P.ellipse(p.length, p.depth, 64)


def _leg_positions(p: TableParams) -> np.ndarray:
    """(4, 2) xz leg positions: front-left, front-right, rear-right, rear-left."""
    inset = p.leg_inset + p.leg_thickness / 2
    if p.top_shape in ("round", "oval"):
        a = np.radians([225.0, 315.0, 45.0, 135.0])
        k = 0.72
        return np.stack([0.5 * p.length * k * np.cos(a), 0.5 * p.depth * k * np.sin(a)], 1)
    r = p.corner_radius if p.top_shape == "rounded" else 0.0
    inset = max(inset, 0.35 * r + p.leg_thickness / 2)
    lx, lz = p.length / 2 - inset, p.depth / 2 - inset
    return np.array([[-lx, -lz], [lx, -lz], [lx, lz], [-lx, lz]])


def _legs(p: TableParams, under: float, keep=(0, 1, 2, 3)) -> list[Part]:
    tops = _leg_positions(p)
    feet = tops + (p.leg_splay * np.sign(tops) if p.base_style == "splayed4" else 0.0)
    lt = p.leg_thickness
    y_top = under + 0.4 * p.top_thickness
    parts: list[Part] = []
    for i in keep:
        a, b = np.array([feet[i, 0], 0.0, feet[i, 1]]), np.array([tops[i, 0], y_top, tops[i, 1]])
        parts.append(P.leg(a, b, p.leg_profile, lt, square=0.85, flare=1.15, round_edge=0.15,
                           taper=(0.28, 0.5), segments=24))
    if p.apron and len(keep) == 4:
        ah, t = p.apron_height, 0.02
        for i, j in ((0, 1), (1, 2), (2, 3), (3, 0)):
            a = np.array([tops[i, 0], under - ah / 2, tops[i, 1]])
            b = np.array([tops[j, 0], under - ah / 2, tops[j, 1]])
            parts.append(P.beam(a, b, t, ah + 0.004, radius=0.004))
    if p.stretchers and len(keep) == 4:

        def at(i: int) -> np.ndarray:
            f = p.stretcher_height / y_top
            xz = feet[i] + f * (tops[i] - feet[i])
            return np.array([xz[0], p.stretcher_height, xz[1]])

        for i, j in ((0, 3), (1, 2)):
            parts.append(P.cylinder(at(i), at(j), 0.3 * lt, 16))
        parts.append(P.cylinder((at(0) + at(3)) / 2, (at(1) + at(2)) / 2, 0.3 * lt, 16))
    if p.shelf and len(keep) == 4:
        # The shelf spans the legs at its height (the legs pass through it).
        f = p.shelf_height / y_top
        xz = feet + f * (tops - feet)
        hx, hz = np.abs(xz[:, 0]).max() + 0.5 * lt, np.abs(xz[:, 1]).max() + 0.5 * lt
        if p.top_shape in ("round", "oval"):
            prof = P.ellipse(2 * hx * 1.35, 2 * hz * 1.35, 48)
        else:
            prof = P.rounded_rectangle(2 * hx, 2 * hz, 0.01, 4)
        parts.append(P.prism(prof, p.shelf_height - 0.01, p.shelf_height + 0.01))
    return parts


def _column(p: TableParams, x: float, y0: float, y1: float) -> Part:
    r = p.column_radius
    if p.column_style == "square":
        return P.beam((x, y0, 0.0), (x, y1, 0.0), 1.6 * r, 1.6 * r, up=(0.0, 0.0, 1.0), radius=0.3 * r)
    if p.column_style == "turned":
        t = np.linspace(0.0, 1.0, 14)
        radii = r * (0.75 + 0.35 * np.sin(np.pi * t) ** 2 - 0.2 * np.sin(3 * np.pi * t) ** 2)
        return P.revolve(y0 + t * (y1 - y0), radii, center=(x, 0.0, 0.0), segments=24)
    return P.cylinder((x, y0, 0.0), (x, y1, 0.0), r, 24)


def _pedestals(p: TableParams, under: float) -> list[Part]:
    parts: list[Part] = []
    double = p.n_pedestals == 2
    xs = [-0.3 * p.length, 0.3 * p.length] if double else [0.0]
    rb = min(p.base_radius, 0.45 * p.depth if double else 0.45 * min(p.length, p.depth))
    rb = max(rb, 0.18)
    for x in xs:
        base_h = 0.04
        if p.pedestal_base == "disk":
            parts.append(P.frustum((x, 0.0, 0.0), (x, base_h, 0.0), rb, 0.8 * rb, 40))
        else:
            if double:
                angles = [np.pi / 2, -np.pi / 2]  # a foot bar across the depth under each column
            elif p.pedestal_base == "cross":
                angles = [np.pi / 4 + k * np.pi / 2 for k in range(4)]
            else:  # star: a tripod of feet
                angles = [-np.pi / 2 + 2 * np.pi * k / 3 for k in range(3)]
            for a in angles:
                d = np.array([np.cos(a), 0.0, np.sin(a)])
                start = np.array([x, 0.09, 0.0])
                end = start + d * rb - np.array([0.0, 0.09 - 0.025, 0.0])
                parts.append(P.beam(start, end, 0.06, 0.05, end_scale=0.7, radius=0.012))
                # A glide under each foot: the only parts touching the floor.
                parts.append(P.frustum(end * np.array([1, 0, 1]), end + np.array([0.0, 0.01, 0.0]), 0.025, 0.02, 12))
            base_h = 0.1
            parts.append(P.cylinder((x, 0.05, 0.0), (x, 0.12, 0.0), 1.3 * p.column_radius, 20))
        parts.append(_column(p, x, base_h - 0.01, under - 0.02))
        # A spider plate spreads the load under the top.
        parts.append(P.frustum((x, under - 0.03, 0.0), (x, under + 0.003, 0.0), 1.6 * p.column_radius, 0.16, 24))
    if double:
        parts.append(P.beam((xs[0], 0.2, 0.0), (xs[1], 0.2, 0.0), 0.05, 0.07, radius=0.01))
    return parts


def _trestles(p: TableParams, under: float) -> list[Part]:
    parts: list[Part] = []
    x_end = p.length / 2 - max(0.12, 0.15 * p.length)
    dz = 0.4 * p.depth
    for sx in (-1.0, 1.0):
        x = sx * x_end
        # A cleat under the top carries it across the depth.
        parts.append(P.rounded_box((x - 0.035, under - 0.05, -dz), (x + 0.035, under + 0.003, dz)))
        if p.trestle_style == "post":
            parts.append(P.rounded_box((x - 0.04, 0.0, -dz), (x + 0.04, 0.06, dz)))
            pw = max(0.08, 0.18 * p.depth)
            parts.append(P.rounded_box((x - 0.03, 0.05, -pw / 2), (x + 0.03, under - 0.04, pw / 2)))
        else:
            for sz in (-1.0, 1.0):
                parts.append(P.beam((x, 0.0, sz * dz), (x, under - 0.02, -sz * dz), 0.05, 0.06, up=(1.0, 0.0, 0.0), radius=0.01))
    # The stretcher runs low between posts, or through the crossing point of X legs.
    y_bar = 0.2 if p.trestle_style == "post" else 0.5 * (under - 0.02)
    parts.append(P.rounded_box((-x_end, y_bar - 0.035, -0.025), (x_end, y_bar + 0.035, 0.025)))
    return parts


def _panels(p: TableParams, under: float, ends=(-1.0, 1.0)) -> list[Part]:
    parts: list[Part] = []
    t = p.panel_thickness
    x_end = p.length / 2 - 0.02 - t / 2
    dz = 0.45 * p.depth
    for sx in ends:
        x = sx * x_end
        parts.append(P.rounded_box((x - t / 2, 0.012, -dz), (x + t / 2, under + 0.003, dz)))
        parts += _glides(x, (-dz + 0.03, dz - 0.03))
    if p.modesty_panel:
        z = dz - 0.04
        parts.append(P.rounded_box((-x_end, under - 0.45 * under, z - 0.01), (x_end, under + 0.003, z + 0.01)))
    if p.shelf:
        parts.append(P.rounded_box((-x_end, p.shelf_height - 0.01, -dz + 0.03), (x_end, p.shelf_height + 0.01, dz - 0.03)))
    return parts


def _glides(x: float, zs) -> list[Part]:
    """Levelling glides (small discs) under a panel or cabinet standing at x, one per z in zs."""
    return [P.cylinder((x, 0.0, z), (x, 0.014, z), 0.015, 16) for z in zs]


def _drawer_unit(p: TableParams, under: float) -> list[Part]:
    """A drawer cabinet at the desk's right end: carcass, drawer fronts and knobs."""
    w = min(0.42, 0.35 * p.length)
    x1 = p.length / 2 - 0.03
    x0 = x1 - w
    z0, z1 = -p.depth / 2 + 0.04, p.depth / 2 - 0.04
    parts = [P.rounded_box((x0, 0.012, z0), (x1, under + 0.003, z1))]
    for x in (x0 + 0.03, x1 - 0.03):
        parts += _glides(x, (z0 + 0.03, z1 - 0.03))
    fronts = np.linspace(0.05, under - 0.02, p.n_drawers + 1)
    for lo, hi in zip(fronts[:-1], fronts[1:]):
        parts.append(P.rounded_box((x0 + 0.01, lo + 0.006, z0 - 0.018), (x1 - 0.01, hi - 0.006, z0 + 0.002)))
        c = np.array([(x0 + x1) / 2, (lo + hi) / 2, z0 - 0.016])
        parts.append(P.cylinder(c, c - np.array([0.0, 0.0, 0.025]), 0.009, 10))
    return parts


#: semantic part labels (indices into this tuple), for correspondence metrics
PART_LABELS = ("top", "base")


def build(p: TableParams) -> list[Part]:
    """The table's parts, in metres (y up, long side along x)."""
    return build_labeled(p)[0]


def build_labeled(p: TableParams) -> tuple[list[Part], list[int]]:
    """``build`` plus the PART_LABELS index of each part (the top, everything under it)."""
    under = p.height - p.top_thickness
    parts = [P.prism(top_profile(p), under, p.height, bevel=p.edge_bevel)]
    if p.base_style in ("legs4", "splayed4"):
        keep = (0, 3) if p.drawer_unit else (0, 1, 2, 3)
        parts += _legs(p, under, keep)
        if p.drawer_unit:
            parts += _drawer_unit(p, under)
    elif p.base_style == "pedestal":
        parts += _pedestals(p, under)
    elif p.base_style == "trestle":
        parts += _trestles(p, under)
    else:
        parts += _panels(p, under, (-1.0,) if p.drawer_unit else (-1.0, 1.0))
        if p.drawer_unit:
            parts += _drawer_unit(p, under)
    return parts, [0] + [1] * (len(parts) - 1)
