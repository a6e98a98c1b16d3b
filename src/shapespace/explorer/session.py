"""The state of one explorer client: where it is in the space and the mesh it shows.

A free-form move from x to x' advects the current vertices along the clouds of the straight
2D segment between them (``Space.segment_clouds``, steps of at most ``step`` of the space's
diameter), so the mesh follows the pointer incrementally, at the cost of the few flow steps
the move spans. When x' lies in another landmark's Voronoi cell, that landmark's mesh takes
over, brought from its landmark to x' by a short lead-in along such a segment (at most
``lead_steps`` flow steps: a switch must stay interactive).

``set_blend`` sets the width of a band around every Voronoi boundary (in units of the
space's diameter; 0: off) in which the neighbouring cell's mesh is shown too, as a *ghost*
whose opacity rises to 1/2 at the boundary (``ghost_opacity``). The ghost follows the pointer
like the shown mesh, so when the pointer crosses the boundary the two simply trade places:
the switch is a cross-fade, not a pop.

Shape-to-shape deformations are precomputed (``frames`` frames) and played back by index.

``set_detail`` switches the session's flow between the plain RBF flow and the
detail-preserving one (``FlowConfig.preserve_detail``: an as-rigid-as-possible solve on the
shown mesh after each move, relative to its landmark's undeformed mesh); the shown mesh is
recomputed at once, from its landmark to the current point, so the change is visible.

Shapes: V vertices of the shown mesh, N generator points.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace

import numpy as np
import torch

from shapespace.deform import FlowConfig, advect
from shapespace.deform.paths import WALK_STEPS
from shapespace.errors import InputError
from shapespace.geometry import farthest_point_sampling
from shapespace.options import MAX_STEPS
from shapespace.space import Space
from shapespace.store.schema import check_fields, declared_in, option

#: the widest cross-fade band, of the diameter on each side of a boundary: wider, two meshes
#: are shown over most of the map
MAX_BLEND = 0.25


def _flow_option(name: str, default: int, help: str):
    """A field handed on to the session's ``FlowConfig``: bounded as FlowConfig declares ``name``."""
    d = declared_in(FlowConfig, name).decl
    return option(default, lo=d.lo, hi=d.hi, help=help)


@dataclass
class SessionConfig:
    """How a session moves its mesh; every field declared with its bounds (``store.schema.option``)."""

    step: float = option(1.0 / WALK_STEPS, lo=0, hi=1, above=True,
                         help="longest flow step of a move, of the space's diameter (a default walk's step)")
    lead_steps: int = option(24, lo=1, hi=MAX_STEPS, help="flow steps of the lead-in after a landmark switch")
    max_steps: int = option(30, lo=1, hi=MAX_STEPS,
                            help="flow steps of one move at most (a jump takes longer Euler steps)")
    # fewer than the library's default make a step cheaper for an error below the grouped flow's
    # own (benchmarks/bench_deform.py prints both)
    centers: int = _flow_option("centers", 128, "spline centers of the interactive flow")
    # 1 (the Laplacian-coordinate variant): nearly the distortion of the library's 4 at a fraction
    # of the cost (benchmarks/bench_detail.py's sweep; bench_explorer.py times the drag with it)
    detail_iterations: int = _flow_option("detail_iterations", 1,
                                          "local/global iterations of the keep-detail solve while exploring")
    frames: int = option(60, lo=1, hi=MAX_STEPS,
                         help="steps of a precomputed shape-to-shape deformation (one frame more)")
    blend: float = option(0.0, lo=0, hi=MAX_BLEND,
                          help="half-width of the cross-fade band at Voronoi boundaries, of the diameter (0: off)")

    def __post_init__(self):
        check_fields(self)


def ghost_opacity(distance: float, width: float) -> float:
    """Opacity of the neighbouring cell's mesh at ``distance`` from the boundary, in a band of
    half-width ``width`` (same units): 1/2 on the boundary, falling linearly to 0 at the band's
    edge (the shown mesh has 1 minus that: the two match on the boundary)."""
    if width <= 0 or distance >= width:
        return 0.0
    return 0.5 * (1.0 - max(distance, 0.0) / width)


class Session:
    """One client's walk through ``space``. Thread-safe: one request at a time per session.
    Its arguments are checked where a request is read (``explorer.app.Explorer``): landmarks
    are indices, points are finite and within the space's reach, a blend width is in bounds."""

    def __init__(self, space: Space, config: SessionConfig | None = None, flow: FlowConfig | None = None):
        self.space = space
        self.cfg = config or SessionConfig()
        self.flow = flow or replace(space.flow, centers=self.cfg.centers, detail_iterations=self.cfg.detail_iterations)
        self.lock = threading.Lock()
        self.diameter = space.diameter
        self.deformation: dict | None = None
        self.blend = float(self.cfg.blend)
        self.ghost: dict | None = None  # {"landmark", "vertices" (V', 3), "opacity"}
        # the clouds correspond point to point everywhere in the space: one set of spline
        # centers serves every move (saves a farthest-point sampling per request)
        self.center_idx = None
        if 0 < self.flow.centers < space.clouds.shape[1]:
            self.center_idx = farthest_point_sampling(space.clouds[0].float(), self.flow.centers, start=0)
        self.reset(0)

    # -- free-form -----------------------------------------------------------------------------

    def reset(self, k: int) -> dict:
        self.landmark = k
        self.point = self.space.positions[k].copy()
        self.vertices = torch.as_tensor(self.space.meshes[k].vertices, dtype=torch.float32).clone()
        self.ghost = None
        self._update_ghost(self.point, None)
        return self.state()

    def boundary(self, x: np.ndarray) -> tuple[int, int, float]:
        """(the landmark whose cell holds x, the neighbour whose cell boundary is nearest, the
        distance to that boundary) for a 2D point x (2,)."""
        p = self.space.positions
        k = int(self.space.nearest_landmark(x[None])[0])
        d2 = ((p - x) ** 2).sum(1)
        sep = np.linalg.norm(p - p[k], axis=1)
        sep[k] = np.inf
        delta = (d2 - d2[k]) / (2 * np.maximum(sep, 1e-12))  # distance to each bisector with k
        delta[k] = np.inf
        l = int(np.argmin(delta))
        return k, l, float(delta[l])

    def move(self, x) -> dict:
        """Move to the 2D point ``x`` (clamped into the space); returns ``state()``."""
        x = np.asarray(x, dtype=np.float64).reshape(2)
        el, bc = self.space.fem.locate(x[None], clamp=True)
        x = (bc[0][:, None] * self.space.fem.nodes[self.space.fem.elements[el[0]]]).sum(0)  # inside
        k, l, dist = self.boundary(x)
        seg = None if np.allclose(x, self.point) else self.space.segment_clouds(
            self.point, x, self.cfg.step * self.diameter, self.cfg.max_steps)
        was = self._shown()
        self.vertices = self._carry(k, x, was, seg)
        self.landmark = k
        self._update_ghost(x, seg, was, (l, dist))
        self.point = x
        return self.state()

    def _carry(self, k: int, x: np.ndarray, was: dict, seg: torch.Tensor | None) -> torch.Tensor:
        """Landmark k's mesh at x: carried along ``seg`` (the move's clouds) from where it was
        shown (``was``: landmark -> vertices at the previous point), else led in from k."""
        if k not in was:
            return self._from_landmark(k, x).float()
        if seg is None:
            return was[k]
        m = self.space.meshes[k]
        return advect(was[k], seg, self.flow, return_frames=False, center_idx=self.center_idx,
                      faces=m.faces, rest=m.vertices).float()

    def _update_ghost(self, x: np.ndarray, seg: torch.Tensor | None, was: dict | None = None,
                      near: tuple[int, float] | None = None) -> None:
        """The ghost at x: the neighbouring cell's mesh while x is in the blend band, else none.
        ``near``: (neighbour, distance to its boundary) when the caller has ``boundary(x)``."""
        l, dist = near if near is not None else self.boundary(x)[1:]
        a = ghost_opacity(dist, self.blend * self.diameter)
        if a <= 0:
            self.ghost = None
            return
        self.ghost = {"landmark": l, "vertices": self._carry(l, x, was or {}, seg), "opacity": a}

    def set_blend(self, width: float) -> dict:
        """Cross-fade in a band of half-width ``width`` (of the diameter; 0 turns it off) at the
        Voronoi boundaries from now on; the current point's ghost, if any, is made at once."""
        self.blend = float(width)
        self._update_ghost(self.point, None, self._shown())
        return self.state()

    def _shown(self) -> dict:
        """landmark -> vertices of the meshes shown now (the shown one, the ghost)."""
        was = {self.landmark: self.vertices}
        if self.ghost is not None:
            was[self.ghost["landmark"]] = self.ghost["vertices"]
        return was

    def shown_vertices(self) -> torch.Tensor:
        """(V + V', 3): the shown mesh's vertices, then the ghost's (``state()["ghost"]``)."""
        if self.ghost is None:
            return self.vertices
        return torch.cat([self.vertices, self.ghost["vertices"]])

    def _from_landmark(self, k: int, x: np.ndarray) -> torch.Tensor:
        """Landmark k's mesh (V, 3) brought to x by a lead-in of at most ``lead_steps`` steps."""
        m = self.space.meshes[k]
        lead = self.space.segment_clouds(self.space.positions[k], x, self.cfg.step * self.diameter,
                                         self.cfg.lead_steps)
        return advect(m.vertices, lead, self.flow, return_frames=False, center_idx=self.center_idx,
                      faces=m.faces, rest=m.vertices)

    def set_detail(self, on: bool) -> dict:
        """Use the detail-preserving flow (``on``) or the plain one from now on, and show the
        current point's mesh under it (recomputed from the landmark); returns ``state()``."""
        self.flow = replace(self.flow, preserve_detail=bool(on))
        if not np.allclose(self.point, self.space.positions[self.landmark]):
            self.vertices = self._from_landmark(self.landmark, self.point).float()
        self.ghost = None
        self._update_ghost(self.point, None, {self.landmark: self.vertices})
        return self.state()

    def state(self) -> dict:
        g = self.ghost
        ghost = None if g is None else {"landmark": int(g["landmark"]), "name": self.space.names[g["landmark"]],
                                        "opacity": round(float(g["opacity"]), 4), "n_vertices": int(len(g["vertices"]))}
        return {"landmark": int(self.landmark), "name": self.space.names[self.landmark],
                "point": [float(self.point[0]), float(self.point[1])], "n_vertices": int(len(self.vertices)),
                "preserve_detail": bool(self.flow.preserve_detail), "blend": self.blend, "ghost": ghost}

    # -- shape to shape ------------------------------------------------------------------------

    def deform(self, source: int, target: int | np.ndarray, frames: int | None = None) -> dict:
        """Precompute the source landmark's deformation towards ``target`` (a landmark, or a
        point (2,) inside the space), in ``frames`` steps (default: the configured count; the
        server passes fewer when the frames of a large mesh would not fit its memory bound)."""
        s = source
        steps = self.cfg.frames if frames is None else max(1, min(int(frames), self.cfg.frames))
        self.deformation = None  # the previous frames are not kept while the next ones are made
        d = self.space.deform(s, target, steps=steps, flow=self.flow)
        t = d.points[-1]
        self.deformation = {"source": s, "target": t, "frames": d.frames.float().contiguous()}
        return {"source": s, "name": self.space.names[s], "target": [float(t[0]), float(t[1])],
                "frames": int(len(d.frames)), "n_vertices": int(d.frames.shape[1])}

    def deformation_bytes(self) -> int:
        """Bytes of the precomputed frames (0 when none)."""
        if self.deformation is None:
            return 0
        f = self.deformation["frames"]
        return f.element_size() * f.nelement()

    def nbytes(self) -> int:
        """Bytes this session holds, about: vertices, its ghost's, frames and spline centers."""
        n = self.vertices.element_size() * self.vertices.nelement() + self.deformation_bytes()
        if self.ghost is not None:
            n += self.ghost["vertices"].element_size() * self.ghost["vertices"].nelement()
        if self.center_idx is not None:
            n += self.center_idx.element_size() * self.center_idx.nelement()
        return n

    def frame(self, i: int) -> torch.Tensor:
        if self.deformation is None:
            raise InputError("frame", "no deformation computed yet")
        f = self.deformation["frames"]
        if not 0 <= i < len(f):
            raise InputError("frame", f"index {i} out of range 0..{len(f) - 1}")
        return f[i]
