"""The explorer's shared state: the space, its sessions, their bounds (:class:`Limits`).

:class:`Explorer` is what the web layer (``explorer.web``) serves from: the space and its
precomputed answers (the description, :class:`SpaceDescription`; faces, thumbnails, the static
files), the session registry (``explorer.registry``), the slots of the heavy work (deformations,
exports) and the checks of a request's arguments: the one check of each, where the request or
socket message is read (the session trusts what it is given), an exported walk's size included.
No HTTP here: refusals are :class:`~shapespace.explorer.registry.Refused` or the library's
InputError (``guard.refusal`` gives both their status).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import threading
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial import ConvexHull

from shapespace.errors import InputError
from shapespace.explorer.registry import Refused, SessionRegistry
from shapespace.explorer.session import SessionConfig
from shapespace.options import MAX_STEPS, MAX_THREADS, MAX_WALK_POINTS, check_option, declared
from shapespace.render import landmark_palette, render_mesh
from shapespace.space import Space, resample_path
from shapespace.space.export import blend_frames
from shapespace.store.schema import check_fields, check_setting, option

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}


#: The limits' own bounds, loose (each limit is the server's choice; these refuse nonsense):
#: bytes up to a TiB, more than a machine holds; a count up to 2**31 - 1; a wait up to a day
#: (longer is a hang).
_BYTES, _COUNT, _DAY = 1 << 40, 2**31 - 1, 86_400.0


def _seconds(default: float, help: str, zero: bool = False):
    """A time limit in seconds (0 allowed only with ``zero``), at most a day."""
    return option(default, lo=0, hi=_DAY, above=not zero, help=help)


@dataclass(frozen=True)
class Limits:
    """Every bound the server enforces, each declared with its own bounds (``store.schema.option``);
    each refusal is a 4xx (or 503: busy) JSON error, or an error message on the session's socket."""

    max_body: int = option(1 << 20, lo=1, hi=_BYTES,
                           help="bytes of a request body (refused from Content-Length, before reading)")
    max_query_fields: int = option(32, lo=1, hi=_COUNT, help="parameters of a query string")
    max_connections: int = option(4096, lo=1, hi=_COUNT,
                                  help="connections open at once (idle ones cost a few kB each); more get 503")
    read_timeout: float = _seconds(10.0, "seconds a new connection may stay silent before its request")
    request_deadline: float = _seconds(30.0, "seconds to send a request's headers, and again its body")
    write_timeout: float = _seconds(60.0, "seconds to hand over each part of a response")
    linger: float = _seconds(1.0, "seconds spent discarding a refused request's unread body", zero=True)
    max_message: int = option(1 << 16, lo=1, hi=_BYTES, help="bytes of a message a page sends on its socket")
    max_queued: int = option(64, lo=1, hi=_COUNT, help="ops waiting on one session's socket; more are refused")
    max_sessions: int = option(64, lo=1, hi=_COUNT, help="sessions at once")
    max_sessions_per_client: int = option(32, lo=1, hi=_COUNT, help="sessions of one client address")
    session_grace: float = _seconds(10.0, "seconds a session outlives its socket (a reload attaches again)",
                                    zero=True)
    # a tab left open is idle; pings do not count
    session_idle: float = _seconds(120.0, "seconds without a message from its page after which an attached "
                                          "session may be closed when a new one needs its place", zero=True)
    session_memory: int = option(1 << 30, lo=1, hi=_BYTES,
                                 help="bytes all sessions may hold (vertices, deformation frames)")
    deform_memory: int = option(128 << 20, lo=1, hi=_BYTES,
                                help="bytes of frames one deformation keeps (fewer frames on a big mesh)")
    # the event loop never computes; the machine's cores, since each move's torch work already
    # uses them (more threads only thrash)
    max_workers: int = option(factory=lambda: os.cpu_count() or 2, lo=1, hi=MAX_THREADS,
                              help="threads computing sessions' moves at once")
    max_heavy: int = option(3, lo=1, hi=MAX_THREADS, help="deformations and exports computed at once; more get 503")
    heavy_time_limit: float = _seconds(120.0, "seconds a deformation or an export may take; then it is stopped")
    max_walk_points: int = option(MAX_WALK_POINTS, lo=2, hi=MAX_WALK_POINTS, help="points of an exported walk")
    max_walk_steps: int = option(2000, lo=1, hi=MAX_STEPS, help="steps of an exported walk")
    max_walk_vertices: int = option(8_000_000, lo=1, hi=_COUNT, help="frames x vertices an exported walk writes")
    max_walk_flow_steps: int = option(20_000, lo=1, hi=_COUNT,
                                      help="flow steps an exported walk integrates (frames and lead-ins)")
    max_walk_work: int = option(40_000_000, lo=1, hi=_COUNT, help="flow steps x vertices an exported walk integrates")
    max_video_frames: int = option(361, lo=2, hi=MAX_STEPS + 1,
                                   help="frames of an exported video (steps + 1), each rendered on the CPU")
    max_upload: int = option(8 << 20, lo=1, hi=_BYTES,
                             help="bytes of a mesh file dropped on the map to locate (base64 in a JSON body)")
    max_upload_vertices: int = option(200_000, lo=1, hi=_COUNT, help="vertices of a mesh file to locate, once loaded")

    def __post_init__(self):
        check_fields(self)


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


@dataclass(frozen=True)
class SpaceDescription:
    """What the page draws, and the server's defaults it uses rather than its own (``to_dict``:
    the JSON of ``GET /api/space``, keyed by these fields' names, the FEM mesh as ``fem``)."""

    names: list[str]
    colors: list[str]  # "#rrggbb" a landmark
    positions: np.ndarray  # (K, 2)
    edges: np.ndarray  # (E, 2) Delaunay edges
    triangles: np.ndarray  # (T, 3)
    hull: np.ndarray  # landmark indices, counter-clockwise
    fem_nodes: np.ndarray  # (V, 2)
    fem_elements: np.ndarray  # (F, 3)
    heat: dict[str, np.ndarray]  # "phi": the log energy density (F,); none without a stored one
    energy: dict  # the cache stage's summary
    generator: str
    n_points: int  # of a generated cloud
    n_vertices: list[int]  # of each landmark's mesh
    frames: int  # steps of a shape-to-shape deformation (``SessionConfig.frames``)
    steps: int  # of an exported walk (``RunOptions.steps``)
    blend: float  # a session's blend band at start (``SessionConfig.blend``)

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["fem"] = {"nodes": d.pop("fem_nodes").round(6).tolist(), "elements": d.pop("fem_elements").tolist()}
        d["heat"] = {k: v.round(4).tolist() for k, v in self.heat.items()}
        for k in ("positions", "edges", "triangles", "hull"):
            d[k] = d[k].tolist()
        return d


class Explorer:
    """Everything the web layer shares: the space, sessions, caches, limits."""

    def __init__(self, space: Space, config: SessionConfig | None = None, limits: Limits | None = None):
        self.space = space
        self.config = config or SessionConfig()
        self.limits = limits or Limits()
        self.registry = SessionRegistry(space, self.config, self.limits)
        self.heavy = threading.BoundedSemaphore(self.limits.max_heavy)
        self.jobs: set = set()  # the heavy jobs running now (runtime.Job)
        self.thumbs: dict[int, bytes] = {}
        self.thumb_lock = threading.Lock()
        self.faces = [np.ascontiguousarray(m.faces, dtype=np.uint32).tobytes() for m in space.meshes]
        self.files = static_files()
        self.space_json = json.dumps(self._describe().to_dict()).encode()

    @property
    def sessions(self):
        """Session id -> its registry entry (read-only use)."""
        return self.registry.sessions

    def _describe(self) -> SpaceDescription:
        s, fem = self.space, self.space.fem
        heat = {}
        try:
            density = s.energy_density()["phi"]
        except (InputError, KeyError, OSError) as e:  # not loaded from a directory, or an old cache
            log.info("no energy heat map: %s", e)
        else:
            heat = {"phi": np.log(np.maximum(density, 1e-30))}
        summ = s.manifest.summary.cache.to_dict() if s.manifest.summary.cache else {}
        return SpaceDescription(
            names=s.names, colors=hex_colors(landmark_palette(len(s.names))), positions=s.positions,
            edges=s.edges, triangles=s.triangles, hull=ConvexHull(s.positions).vertices, fem_nodes=fem.nodes,
            fem_elements=fem.elements, heat=heat, energy=summ, generator=s.manifest.generator.id,
            n_points=int(s.clouds.shape[1]), n_vertices=[m.n_vertices for m in s.meshes],
            frames=self.config.frames, steps=declared("steps").default, blend=self.config.blend)

    # -- requests' arguments: each checked here, once --------------------------------------------

    def landmark(self, v) -> int:
        """A landmark's index from its name or index (``Space.landmark``: else InputError)."""
        if isinstance(v, bool) or not isinstance(v, (int, str)):
            raise Refused("bad", "landmark must be a name or an index")
        try:
            return self.space.landmark(v)
        except ValueError:  # e.g. a digit string beyond int's limit
            raise Refused("bad", "no such landmark") from None

    def reach(self, x: np.ndarray, where: str = "point") -> np.ndarray:
        """A 2D point (2,) within a span of the space's FEM box (clamped inside later), or
        InputError: the library's one rule for points (``FEMesh.check_reach``)."""
        return self.space.fem.check_reach(x, where)[0]

    def point(self, d: dict) -> np.ndarray:
        """The (2,) point ``[d["x"], d["y"]]``, checked."""
        return self.reach(np.array([finite_number(d, "x"), finite_number(d, "y")]))

    def target(self, t) -> int | np.ndarray:
        """A deformation's target: a landmark, or an [x, y] point inside the space."""
        if isinstance(t, list):
            if len(t) != 2:
                raise Refused("bad", "target must be a landmark or [x, y]")
            x = np.array([finite_number({"x": t[0]}, "x"), finite_number({"y": t[1]}, "y")])
            self.space.fem.locate(x[None])  # outside the space: InputError
            return x
        return self.landmark(t)

    def blend(self, v, where: str) -> float:
        """A blend band's half-width (of the diameter), as ``SessionConfig`` declares it."""
        return check_setting(SessionConfig, "blend", v, where)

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
        # the CLI's declaration of steps, then the explorer's tighter bound
        steps = check_option("steps", d.get("steps", declared("steps").default), "steps")
        if steps > L.max_walk_steps:
            raise Refused("bad", f"steps: at most {L.max_walk_steps} in the explorer, not {steps}")
        width = self.blend(d.get("blend", self.config.blend), "blend")
        self.space.fem.locate(arr)  # inside, or a clear InputError
        fade = blend_frames(self.space, arr, steps, width)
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
        b_in, b_out = blend // 2, blend - blend // 2
        written += b_in * int(nv[near[starts[1:]]].sum()) + b_out * int(nv[near[starts[1:] - 1]].sum())
        return {"vertices": written, "flow_steps": int(len(x) + lead.sum() + blend * (len(starts) - 1)),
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


__all__ = ["STATIC", "TYPES", "Explorer", "Limits", "SpaceDescription", "finite_number", "hex_colors",
           "static_files"]
