"""The explorer's shared state: the space, its sessions, their bounds (:class:`Limits`).

:class:`Explorer` is what the request handlers share: the space and its precomputed answers
(the description, faces, thumbnails, the static files), the sessions (bounded in number and
memory; a stranger cannot push out a user's session; per-session locks serialise one client's
own requests) and the slots of the heavy work (deformations, exports).
"""

from __future__ import annotations

import io
import json
import logging
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial import ConvexHull

from shapespace.errors import InputError
from shapespace.explorer.handler import ApiError
from shapespace.explorer.session import Session, SessionConfig
from shapespace.render import landmark_palette, render_mesh
from shapespace.space import Space, resample_path

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}


@dataclass(frozen=True)
class Limits:
    """Every bound the server enforces; each refusal is a 4xx (or 503: busy) JSON error."""

    max_body: int = 1 << 20  # bytes of a request body (refused from Content-Length, before reading)
    max_query_fields: int = 32  # parameters of a query string
    max_connections: int = 64  # connections served at once (one thread each); more get 503
    read_timeout: float = 10.0  # seconds a connection may stay silent while sending its request
    request_deadline: float = 30.0  # seconds to send a whole request, headers and body
    write_timeout: float = 60.0  # seconds to hand over a whole response
    linger: float = 1.0  # seconds spent discarding a refused request's unread body
    max_sessions: int = 64  # sessions at once
    max_sessions_per_client: int = 32  # of one client address: its own oldest one goes first
    session_idle: float = 600.0  # seconds unused after which a session may be evicted for another
    session_memory: int = 1 << 30  # bytes all sessions may hold (vertices, trail, deformation frames)
    deform_memory: int = 128 << 20  # bytes of frames one deformation keeps (fewer frames on a big mesh)
    max_heavy: int = 3  # deformations and exports computed at once; more get 503
    max_walk_points: int = 10_000  # points of an exported walk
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
        if p.is_file() and p.suffix in _TYPES:
            files["/" + p.relative_to(STATIC).as_posix()] = p
    files["/"] = STATIC / "index.html"
    return files


def hex_colors(rgb: np.ndarray) -> list[str]:
    """(n, 3) colors in [0, 1] -> ["#rrggbb", ...]."""
    c = np.clip(np.round(np.asarray(rgb, dtype=np.float64) * 255), 0, 255).astype(int)
    return ["#%02x%02x%02x" % tuple(row) for row in c]


# -- the shared state -------------------------------------------------------------------------


@dataclass
class _Entry:
    session: Session
    client: str
    used: float  # time.monotonic() of the last request
    frames_bytes: int = 0  # of its precomputed deformation


class Explorer:
    """Everything the request handlers share: the space, sessions, caches, limits."""

    def __init__(self, space: Space, config: SessionConfig | None = None, limits: Limits | None = None):
        self.space = space
        self.config = config or SessionConfig()
        self.limits = limits or Limits()
        self.sessions: OrderedDict[str, _Entry] = OrderedDict()  # least recently used first
        self.lock = threading.Lock()
        self._pending = 0  # sessions being made: their slots and bytes are reserved
        self._reserved = 0  # bytes reserved for sessions being made and deformations running
        self.heavy = threading.BoundedSemaphore(max(1, self.limits.max_heavy))
        self.thumbs: dict[int, bytes] = {}
        self.thumb_lock = threading.Lock()
        self.faces = [np.ascontiguousarray(m.faces, dtype=np.uint32).tobytes() for m in space.meshes]
        self.files = static_files()
        self._space_json = json.dumps(self._describe()).encode()
        # a session holds at most: the largest mesh's vertices, its trail (a list of [x, y]
        # pairs, ~120 bytes each in Python) and its spline centers; plus its frames (accounted apart)
        self.session_bytes = (4 * 3 * max(m.n_vertices for m in space.meshes)
                              + 120 * self.config.max_trail + 8 * max(0, self.config.centers))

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
        summ = s.manifest.get("summary", {}).get("cache", {})
        return {"names": s.names, "colors": hex_colors(landmark_palette(len(s.names))),
                "positions": s.positions.tolist(), "edges": s.edges.tolist(),
                "triangles": s.triangles.tolist(), "hull": hull.tolist(),
                "fem": {"nodes": fem.nodes.round(6).tolist(), "elements": fem.elements.tolist()},
                "heat": heat, "energy": summ, "generator": s.manifest["generator"]["id"],
                "n_points": int(s.clouds.shape[1]),
                "n_vertices": [m.n_vertices for m in s.meshes], "frames": self.config.frames}

    # -- sessions: bounded in number and memory; a stranger cannot push out a user's session ------

    def memory(self) -> int:
        """Bytes the sessions hold or have reserved (the bound: ``limits.session_memory``)."""
        with self.lock:
            return self._used()

    def _used(self) -> int:
        return (len(self.sessions) + self._pending) * self.session_bytes + self._reserved + sum(
            e.frames_bytes for e in self.sessions.values())

    def _make_room(self, client: str, slots: int, nbytes: int, keep: str | None = None) -> None:
        """Evict sessions (holding ``self.lock``) until ``slots`` more sessions and ``nbytes``
        more bytes fit: first any session idle for ``session_idle`` seconds, then the client's own
        least recently used ones; never another client's active session (then 503)."""
        L = self.limits
        if nbytes > L.session_memory:
            raise ApiError(503, "the explorer's session memory is too small for this request")
        now = time.monotonic()

        def full() -> bool:
            n = len(self.sessions) + self._pending
            return n + slots > L.max_sessions or self._used() + nbytes > L.session_memory

        def evict(pred) -> bool:
            for sid, e in self.sessions.items():  # least recently used first
                if sid != keep and pred(e):
                    del self.sessions[sid]
                    log.info("session %s.. evicted", sid[:6])
                    return True
            return False

        if slots:
            mine = sum(e.client == client for e in self.sessions.values())
            while mine >= L.max_sessions_per_client and evict(lambda e: e.client == client):
                mine -= 1
        while full() and evict(lambda e: now - e.used >= L.session_idle):
            pass
        while full() and evict(lambda e: e.client == client):
            pass
        if full():
            raise ApiError(503, "the explorer is busy: too many sessions or too much session memory "
                                "in use by others; retry later")

    def new_session(self, client: str = "") -> tuple[str, Session]:
        with self.lock:
            self._make_room(client, 1, self.session_bytes)
            self._pending += 1
        try:
            sess = Session(self.space, self.config)
        finally:
            with self.lock:
                self._pending -= 1
        sid = secrets.token_hex(16)
        with self.lock:
            self.sessions[sid] = _Entry(sess, client, time.monotonic())
        return sid, sess

    def entry(self, sid) -> _Entry:
        if not isinstance(sid, str):
            raise ApiError(400, "missing session id")
        with self.lock:
            e = self.sessions.get(sid)
            if e is None:
                raise ApiError(404, "unknown or expired session; reload the page")
            self.sessions.move_to_end(sid)
            e.used = time.monotonic()
            return e

    def session(self, sid) -> Session:
        return self.entry(sid).session

    def close_session(self, sid) -> bool:
        if not isinstance(sid, str):
            raise ApiError(400, "missing session id")
        with self.lock:
            return self.sessions.pop(sid, None) is not None

    def deform(self, sid: str, source: int, target) -> dict:
        """The session's deformation, with as many frames as ``deform_memory`` and the free
        session memory allow (at most the configured count)."""
        e = self.entry(sid)
        L = self.limits
        per_frame = 4 * 3 * self.space.meshes[source].n_vertices
        frames = min(self.config.frames, L.deform_memory // per_frame - 1)
        if frames < 1:
            raise ApiError(413, f"landmark {source}'s mesh is too large to precompute a deformation "
                                f"(deform_memory {L.deform_memory} bytes)")
        need = (frames + 1) * per_frame
        with e.session.lock:  # lock order: a session's, then the table's
            with self.lock:
                if sid not in self.sessions:
                    raise ApiError(404, "unknown or expired session; reload the page")
                e.session.deformation = None  # the old frames go first
                e.frames_bytes = 0
                self._make_room(e.client, 0, need, keep=sid)
                self._reserved += need
            try:
                return e.session.deform(source, target, frames=frames)
            finally:
                with self.lock:
                    self._reserved -= need
                    e.frames_bytes = e.session.deformation_bytes()

    def heavy_slot(self):
        """A context for a deformation or an export: 503 when ``max_heavy`` already run."""
        if not self.heavy.acquire(blocking=False):
            raise ApiError(503, "the explorer is busy computing other deformations or exports; retry")
        return _Release(self.heavy)

    def thumbnail(self, k: int) -> bytes:
        with self.thumb_lock:
            if k not in self.thumbs:
                m = self.space.meshes[k]
                img = render_mesh(m.vertices, m.faces, size=(128, 128), supersample=1)
                buf = io.BytesIO()
                Image.fromarray(img).save(buf, format="PNG")
                self.thumbs[k] = buf.getvalue()
            return self.thumbs[k]

    def walk_cost(self, points: np.ndarray, steps: int, blend: int = 0) -> dict:
        """What exporting ``Space.walk(points, steps, blend=blend)`` costs, from its 2D path alone:
        frames x vertices written, and flow steps (and steps x vertices) integrated: the frames,
        plus the lead-in of each landmark switch, from the landmark to the walk in steps of the
        walk's mean step (a short, wiggly walk far from a landmark has long lead-ins), plus the
        fading frames of a ``blend``-frame window at each switch. (The zip's walk.glb holds the
        written frames once more, at about 0.6x the bytes of their OBJ text.)"""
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


class _Release:
    def __init__(self, sem):
        self.sem = sem

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.sem.release()
