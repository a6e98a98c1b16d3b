"""The explorer's shared state: the space, its sessions, their bounds (:class:`Limits`).

:class:`Explorer` is what the web layer (``explorer.web``) serves from: the space and its
precomputed answers (the description, faces, thumbnails, the static files), the session registry
(``explorer.registry``), the slots of the heavy work (deformations, exports) and the checks of an
exported walk's size. No HTTP here: refusals are :class:`~shapespace.explorer.registry.Refused`.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial import ConvexHull

from shapespace.errors import InputError
from shapespace.explorer.registry import Refused, SessionRegistry
from shapespace.explorer.session import SessionConfig
from shapespace.options import MAX_WALK_POINTS, check_option
from shapespace.render import landmark_palette, render_mesh
from shapespace.space import Space, resample_path
from shapespace.space.export import blend_frames

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}


@dataclass(frozen=True)
class Limits:
    """Every bound the server enforces; each refusal is a 4xx (or 503: busy) JSON error, or an
    error message on the session's socket."""

    max_body: int = 1 << 20  # bytes of a request body (refused from Content-Length, before reading)
    max_query_fields: int = 32  # parameters of a query string
    max_connections: int = 4096  # connections open at once (idle ones cost a few kB each); more get 503
    read_timeout: float = 10.0  # seconds a new connection may stay silent before its request
    request_deadline: float = 30.0  # seconds to send a request's headers, and again its body
    write_timeout: float = 60.0  # seconds to hand over each part of a response
    linger: float = 1.0  # seconds spent discarding a refused request's unread body
    max_message: int = 1 << 16  # bytes of a message a page sends on its socket
    max_sessions: int = 64  # sessions at once
    max_sessions_per_client: int = 32  # of one client address
    session_grace: float = 10.0  # seconds a session outlives its socket (a reload attaches again)
    # seconds without a message from its page after which an attached session may be closed
    # when a new one needs its place (a tab left open is idle; pings do not count)
    session_idle: float = 120.0
    session_memory: int = 1 << 30  # bytes all sessions may hold (vertices, deformation frames)
    deform_memory: int = 128 << 20  # bytes of frames one deformation keeps (fewer frames on a big mesh)
    # threads computing sessions' moves at once (the event loop never computes): the machine's
    # cores, since each move's torch work already uses them (more threads only thrash)
    max_workers: int = field(default_factory=lambda: os.cpu_count() or 2)
    max_heavy: int = 3  # deformations and exports computed at once; more get 503
    heavy_time_limit: float = 120.0  # seconds a deformation or an export may take; then it is stopped
    max_walk_points: int = MAX_WALK_POINTS  # points of an exported walk
    max_walk_steps: int = 2000  # its steps
    max_walk_vertices: int = 8_000_000  # frames x vertices an exported walk writes
    max_walk_flow_steps: int = 20_000  # flow steps it integrates (frames and lead-ins)
    max_walk_work: int = 40_000_000  # flow steps x vertices it integrates
    max_video_frames: int = 361  # frames of an exported video (steps + 1), each rendered on the CPU
    max_upload: int = 8 << 20  # bytes of a mesh file dropped on the map to locate (base64 in a JSON body)
    max_upload_vertices: int = 200_000  # its vertices, once loaded


def static_files() -> dict[str, Path]:
    """URL path -> file, for the page and its vendored front-end modules: the only files served
    (a fixed table, so no request path can reach anything else)."""
    files = {}
    for p in sorted(STATIC.rglob("*")):
        if p.is_file() and p.suffix in TYPES:
            files["/" + p.relative_to(STATIC).as_posix()] = p
    files["/"] = STATIC / "index.html"
    return files


def hex_colors(rgb: np.ndarray) -> list[str]:
    """(n, 3) colors in [0, 1] -> ["#rrggbb", ...]."""
    c = np.clip(np.round(np.asarray(rgb, dtype=np.float64) * 255), 0, 255).astype(int)
    return ["#%02x%02x%02x" % tuple(row) for row in c]


def finite_number(d: dict, key: str) -> float:
    """``d[key]`` as a float, or Refused: a JSON number (not a bool), finite."""
    v = d.get(key)
    try:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    except OverflowError:  # an integer beyond float
        ok = False
    if not ok:
        raise Refused("bad", f"{key!r} must be a finite number")
    return float(v)


class Explorer:
    """Everything the web layer shares: the space, sessions, caches, limits."""

    def __init__(self, space: Space, config: SessionConfig | None = None, limits: Limits | None = None):
        self.space = space
        self.config = config or SessionConfig()
        self.limits = limits or Limits()
        self.registry = SessionRegistry(space, self.config, self.limits)
        self.heavy = threading.BoundedSemaphore(max(1, self.limits.max_heavy))
        self.jobs: set = set()  # the heavy jobs running now (runtime.Job)
        self.thumbs: dict[int, bytes] = {}
        self.thumb_lock = threading.Lock()
        self.faces = [np.ascontiguousarray(m.faces, dtype=np.uint32).tobytes() for m in space.meshes]
        self.files = static_files()
        self.space_json = json.dumps(self._describe()).encode()

    @property
    def sessions(self):
        """Session id -> its registry entry (read-only use)."""
        return self.registry.sessions

    def _describe(self) -> dict:
        s, fem = self.space, self.space.fem
        hull = ConvexHull(s.positions).vertices  # counter-clockwise
        heat = {}
        try:
            density = s.energy_density()["phi"]
        except (InputError, KeyError, OSError) as e:  # not loaded from a directory, or an old cache
            log.info("no energy heat map: %s", e)
        else:
            heat = {"phi": np.log(np.maximum(density, 1e-30)).round(4).tolist()}
        summ = s.manifest.summary_of("cache")
        return {"names": s.names, "colors": hex_colors(landmark_palette(len(s.names))),
                "positions": s.positions.tolist(), "edges": s.edges.tolist(),
                "triangles": s.triangles.tolist(), "hull": hull.tolist(),
                "fem": {"nodes": fem.nodes.round(6).tolist(), "elements": fem.elements.tolist()},
                "heat": heat, "energy": summ, "generator": s.manifest.generator.id,
                "n_points": int(s.clouds.shape[1]),
                "n_vertices": [m.n_vertices for m in s.meshes], "frames": self.config.frames}

    # -- requests' arguments ----------------------------------------------------------------

    def landmark(self, v) -> int:
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise Refused("bad", "landmark must be a name or an index")
        try:
            return self.space.landmark(v)
        except InputError as e:
            raise Refused("bad", str(e)[:300]) from None
        except ValueError:  # e.g. a digit string beyond int's limit
            raise Refused("bad", "no such landmark") from None

    def reach(self, x: np.ndarray, where: str = "point") -> np.ndarray:
        """A 2D point (2,) within a span of the space's FEM box (clamped inside later), or
        Refused: the library's one rule for points (``FEMesh.check_reach``)."""
        try:
            return self.space.fem.check_reach(x, where)[0]
        except InputError as e:
            raise Refused("bad", str(e)) from None

    def point(self, d: dict) -> np.ndarray:
        """The (2,) point ``[d["x"], d["y"]]``, checked."""
        return self.reach(np.array([finite_number(d, "x"), finite_number(d, "y")]))

    def target(self, t) -> int | np.ndarray:
        """A deformation's target: a landmark, or an [x, y] point."""
        if isinstance(t, list):
            if len(t) != 2:
                raise Refused("bad", "target must be a landmark or [x, y]")
            return self.reach(np.array([finite_number({"x": t[0]}, "x"), finite_number({"y": t[1]}, "y")]))
        return self.landmark(t)

    def walk_args(self, d: dict) -> tuple[np.ndarray, int, int]:
        """An exported walk's (points (P, 2), steps, blend frames), checked, within the cost limits."""
        L = self.limits
        pts = d.get("points")
        if not isinstance(pts, list) or not 2 <= len(pts) <= L.max_walk_points:
            raise Refused("bad", f"points must be a list of 2 to {L.max_walk_points} [x, y] pairs")
        try:
            arr = np.array([[float(a), float(b)] for a, b in pts])
        except (TypeError, ValueError, OverflowError):
            raise Refused("bad", "points must be [x, y] number pairs") from None
        if not np.isfinite(arr).all():
            raise Refused("bad", "points must be finite")
        try:  # the CLI's declaration of steps, then the explorer's tighter bound
            steps = check_option("steps", d.get("steps", 180), "steps")
        except InputError as e:
            raise Refused("bad", str(e)) from None
        if steps > L.max_walk_steps:
            raise Refused("bad", f"steps: at most {L.max_walk_steps} in the explorer, not {steps}")
        blend = d.get("blend", 0)
        if isinstance(blend, bool) or not isinstance(blend, (int, float)) or not 0 <= blend <= SessionConfig.max_blend:
            raise Refused("bad", f"blend must be a number in 0..{SessionConfig.max_blend} (of the space's diameter)")
        try:
            self.space.fem.locate(arr)  # inside, or a clear error
        except InputError as e:
            raise Refused("bad", str(e)[:300]) from None
        fade = blend_frames(self.space, arr, steps, float(blend))
        c = self.walk_cost(arr, steps, fade)
        if (c["vertices"] > L.max_walk_vertices or c["flow_steps"] > L.max_walk_flow_steps
                or c["work"] > L.max_walk_work):
            raise Refused("too_large", f"walk too large to export here ({c['vertices']} frame vertices, "
                                       f"{c['flow_steps']} flow steps, {c['work']} steps x vertices; at most "
                                       f"{L.max_walk_vertices}, {L.max_walk_flow_steps} and {L.max_walk_work}): "
                                       "use fewer steps, or `shapespace deform SPACE --path walk.json`")
        return arr, steps, fade

    def walk_cost(self, points: np.ndarray, steps: int, blend: int = 0) -> dict:
        """What exporting ``Space.walk(points, steps, blend=blend)`` costs, from its 2D path alone:
        frames x vertices written, and flow steps (and steps x vertices) integrated: the frames,
        plus the lead-in of each landmark switch, from the landmark to the walk in steps of the
        walk's mean step (a short, wiggly walk far from a landmark has long lead-ins), plus the
        fading frames of a ``blend``-frame window at each switch. (The zip's walk.glb holds the
        written frames once more, in fewer bytes than their OBJ text.)"""
        s = self.space
        x = resample_path(points, steps)
        near = s.nearest_landmark(x)
        nv = np.array([m.n_vertices for m in s.meshes], dtype=np.int64)
        step = max(float(np.linalg.norm(np.diff(x, axis=0), axis=1).mean()), 1e-6)
        starts = np.flatnonzero(np.r_[True, near[1:] != near[:-1]])
        lead = np.maximum(1, np.ceil(np.linalg.norm(x[starts] - s.positions[near[starts]], axis=1) / step))
        written = int(nv[near].sum())
        # a window holds at most blend // 2 frames of the incoming mesh and the rest of the outgoing one
        b_in, b_out = max(int(blend), 0) // 2, max(int(blend), 0) - max(int(blend), 0) // 2
        written += b_in * int(nv[near[starts[1:]]].sum()) + b_out * int(nv[near[starts[1:] - 1]].sum())
        return {"vertices": written, "flow_steps": int(len(x) + lead.sum() + max(int(blend), 0) * (len(starts) - 1)),
                "work": written + int((lead * nv[near[starts]]).sum())}

    # -- cached answers -----------------------------------------------------------------------

    def thumbnail(self, k: int) -> bytes:
        with self.thumb_lock:
            if k not in self.thumbs:
                m = self.space.meshes[k]
                img = render_mesh(m.vertices, m.faces, size=(128, 128), supersample=1)
                buf = io.BytesIO()
                Image.fromarray(img).save(buf, format="PNG")
                self.thumbs[k] = buf.getvalue()
            return self.thumbs[k]


__all__ = ["STATIC", "TYPES", "Explorer", "Limits", "finite_number", "hex_colors", "static_files"]
