"""The explorer's HTTP server: the page, its static files, and a small JSON/binary API.

Standard library only (``ThreadingHTTPServer``: one thread per connection, so a slow request
never blocks another client; per-session locks serialise one client's own requests). Vertex
positions travel as binary: a response with vertices is

    uint32 n (little endian) | n bytes of UTF-8 JSON (the state) | padding to 4 | float32 (V, 3)

API (every error is a JSON {"error": "..."} with a 4xx status, never a crash; every /api/
request carries the launch's token, as the header ``X-Shapespace-Token`` or the query
parameter ``token``):

  GET  /api/space                 landmarks, their colors, positions, edges, hull, FEM + log-energy heat
  GET  /api/faces/K               uint32 (F, 3) faces of landmark K's mesh
  GET  /api/thumb/K.png           a small rendering of landmark K
  GET  /api/cloud?x=&y=           binary: the generated cloud (N, 3) at a point
  GET  /api/health?session=       {"ok", "sessions", "session"}; keeps the session alive
  POST /api/session               {"landmark"?} -> a new session, binary state + vertices
  POST /api/close   {"session"}                      -> the session is dropped
  POST /api/reset   {"session", "landmark"}          -> binary
  POST /api/move    {"session", "x", "y"}            -> binary (the mesh follows)
  POST /api/deform  {"session", "source", "target"}  -> JSON (frames precomputed)
  GET  /api/frame?session=&i=     binary: frame i of the session's deformation
  GET  /api/export/mesh?session=&format=obj|glb      the current mesh (its file's frame)
  POST /api/export/walk {"points", "steps"}          a zip of OBJ frames of the walk

Trust (docs/explorer.md, Security): a request whose ``Host`` is not an address the server
listens on is refused (DNS rebinding), so is a request from a foreign ``Origin`` (a web page
elsewhere), and /api/ without the token; every resource a request can claim (body, time,
connections, sessions and their memory, the work of a walk or a deformation) is bounded by
:class:`Limits`.
"""

from __future__ import annotations

import hmac
import io
import ipaddress
import json
import logging
import math
import re
import secrets
import shutil
import socket
import struct
import tempfile
import threading
import time
import zipfile
from collections import OrderedDict
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, quote

import numpy as np
import torch
from PIL import Image
from scipy.spatial import ConvexHull

from shapespace.errors import InputError, ShapespaceError
from shapespace.explorer.session import Session, SessionConfig
from shapespace.meshes import mesh_bytes
from shapespace.render import landmark_palette, render_mesh
from shapespace.space import Space, resample_path
from shapespace.space.export import frame_files, walk_frames, walk_record

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
TOKEN_HEADER = "X-Shapespace-Token"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}
#: sent with every response: no sniffing, no framing by another page, no token in a Referer
_ALWAYS = (("X-Content-Type-Options", "nosniff"), ("X-Frame-Options", "DENY"),
           ("Content-Security-Policy", "frame-ancestors 'none'"), ("Referrer-Policy", "no-referrer"))
_WILDCARD = {"", "0.0.0.0", "::"}
_HEADER_NAME = re.compile(r"^[A-Za-z0-9-]+$")
_HEADER_VALUE = re.compile(r"^[\x20-\x7e]*$")  # printable ASCII: no CR, LF, NUL or non-ASCII
_DIGITS = re.compile(r"^-?[0-9]{1,9}$")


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


class ApiError(Exception):
    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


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


def content_disposition(name: str) -> str:
    """An attachment header for a download named ``name`` (any text, e.g. a landmark name): a
    plain ASCII ``filename`` with every other character replaced, and the exact name as RFC 5987
    ``filename*`` (percent-encoded UTF-8), so nothing from the name can break the header."""
    plain = re.sub(r"[^A-Za-z0-9._-]", "_", name).strip("._") or "download"
    exact = quote(name.encode("utf-8", "replace"), safe="")  # lone surrogates too
    return f"attachment; filename=\"{plain}\"; filename*=UTF-8''{exact}"


def check_header(name: str, value: str) -> None:
    """Raise ValueError unless ``name: value`` is a safe header line (a token name; a value of
    printable ASCII, so no CR/LF injection and nothing the latin-1 encoder chokes on)."""
    if not _HEADER_NAME.match(name) or not isinstance(value, str) or not _HEADER_VALUE.match(value):
        raise ValueError(f"unsafe response header {name!r}: {value!r}")


def vertices_payload(state: dict, vertices: torch.Tensor | np.ndarray) -> bytes:
    head = json.dumps(state).encode()
    pad = (-(4 + len(head))) % 4
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1, 3))
    return struct.pack("<I", len(head)) + head + b" " * pad + v.tobytes()


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or name the server binds) is only reachable from this machine."""
    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _split_host(value: str) -> tuple[str, int | None] | None:
    """'host:port' / '[v6]:port' / 'host' -> (host, port or None); None if malformed."""
    v = value.strip().lower()
    m = re.fullmatch(r"(\[[0-9a-f:.]+\]|[a-z0-9._-]+)(?::([0-9]{1,5}))?", v)
    if not m:
        return None
    return m.group(1), int(m.group(2)) if m.group(2) else None


def _ip_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host.strip("[]"))
        return True
    except ValueError:
        return False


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

    def walk_cost(self, points: np.ndarray, steps: int) -> dict:
        """What exporting ``Space.walk(points, steps)`` costs, from its 2D path alone: frames x
        vertices written, and flow steps (and steps x vertices) integrated: the frames, plus the
        lead-in of each landmark switch, from the landmark to the walk in steps of the walk's
        mean step (a short, wiggly walk far from a landmark has long lead-ins)."""
        s = self.space
        x = resample_path(points, steps)
        near = s.nearest_landmark(x)
        nv = np.array([m.n_vertices for m in s.meshes], dtype=np.int64)
        step = max(float(np.linalg.norm(np.diff(x, axis=0), axis=1).mean()), 1e-6)
        starts = np.flatnonzero(np.r_[True, near[1:] != near[:-1]])
        lead = np.maximum(1, np.ceil(np.linalg.norm(x[starts] - s.positions[near[starts]], axis=1) / step))
        written = int(nv[near].sum())
        return {"vertices": written, "flow_steps": int(len(x) + lead.sum()),
                "work": written + int((lead * nv[near[starts]]).sum())}


class _Release:
    def __init__(self, sem):
        self.sem = sem

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.sem.release()


def _number(d: dict, key: str) -> float:
    v = d.get(key)
    try:
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    except OverflowError:  # an integer beyond float
        ok = False
    if not ok:
        raise ApiError(400, f"{key!r} must be a finite number")
    return float(v)


def _landmark(space: Space, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise ApiError(400, "landmark must be a name or an index")
    try:
        return space.landmark(v)
    except InputError as e:
        raise ApiError(400, str(e)[:300]) from None
    except ValueError:  # e.g. a digit string beyond int's limit
        raise ApiError(400, "no such landmark") from None


def _reach(space: Space, x: np.ndarray) -> np.ndarray:
    """A 2D point within a span of the space's box (clamped inside later), or 400."""
    lo, hi = space.bounds
    span = float((hi - lo).max())
    if np.any(x < lo - span) or np.any(x > hi + span):
        raise ApiError(400, "point far outside the space")
    return x


def _int(v) -> int:
    if not isinstance(v, str) or not _DIGITS.match(v):
        raise ApiError(400, f"expected an integer, got {str(v)[:40]!r}")
    return int(v)


def _floats(q: dict) -> dict:
    out = {}
    for k in ("x", "y"):
        try:
            out[k] = float(q[k][:64])
        except (KeyError, ValueError):
            raise ApiError(400, f"query parameter {k!r} must be a number") from None
    return out


def _split_path(path: str) -> tuple[str, str]:
    """A request target -> (path, query), taken literally (no scheme or authority parsing)."""
    p, _, q = path.split("#", 1)[0].partition("?")
    return p, q


def _no_constants(name: str):
    raise ValueError(f"{name} is not a number")


def parse_json_body(raw: bytes) -> dict:
    """A request body -> a JSON object, or ApiError(400) (bad UTF-8, bad JSON, NaN/Infinity,
    nesting too deep, not an object)."""
    try:
        d = json.loads(raw.decode("utf-8") if raw else "{}", parse_constant=_no_constants)
    except RecursionError:
        raise ApiError(400, "request body is nested too deeply") from None
    except (ValueError, UnicodeDecodeError):
        raise ApiError(400, "request body is not valid JSON") from None
    if not isinstance(d, dict):
        raise ApiError(400, "request body must be a JSON object")
    return d


# -- requests ---------------------------------------------------------------------------------


def make_handler(app: Explorer, srv: ExplorerServer):
    L = app.limits

    class Handler(BaseHTTPRequestHandler):
        server_version = "shapespace-explorer"
        sys_version = ""
        # one request per connection: a stopped server is gone for every tab at once (no
        # kept-alive connection lingers in a handler thread); on loopback the cost is negligible
        protocol_version = "HTTP/1.0"
        default_request_version = "HTTP/1.0"  # a version-less request line still gets headers back
        timeout = L.read_timeout  # the socket's: no silent connection pins a thread

        def log_message(self, fmt, *args):  # requests go to logging, not stderr
            log.debug("%s " + fmt, self.address_string(), *args)

        def setup(self):
            super().setup()
            self._responded = False
            self._unread: int | None = None  # body bytes not read (None: unknown)
            self._watch = srv.watch(self.connection)  # the deadline of the request's arrival

        def finish(self):
            try:
                if self._responded and self._unread != 0:
                    self._linger()
                super().finish()
            except OSError:
                pass
            finally:
                srv.unwatch(self._watch)

        def _linger(self):
            """After a refusal, discard (a bounded amount of) the unread body: closing with
            unread data resets the connection, and the client would lose the answer."""
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_WR)
            cap = 64 << 20  # bytes; the time bound is the one that matters
            left = cap if self._unread is None else min(self._unread, cap)
            end = time.monotonic() + L.linger
            while left > 0 and (t := end - time.monotonic()) > 0:
                self.connection.settimeout(t)
                try:
                    chunk = self.connection.recv(min(left, 1 << 16))
                except OSError:
                    return
                if not chunk:
                    return
                left -= len(chunk)

        # -- plumbing ---------------------------------------------------------------------
        def _headers(self, status: int, ctype: str, length: int, extra: dict | None):
            headers = {"Content-Type": ctype, "Content-Length": str(length), "Cache-Control": "no-store",
                       **dict(_ALWAYS), **(extra or {})}
            for k, v in headers.items():
                check_header(k, v)  # before anything is written: a bad value is a clean 500
            self._headers_buffer = []
            self.connection.settimeout(L.write_timeout)
            self.send_response(status)
            for k, v in headers.items():
                self.send_header(k, v)
            self.end_headers()
            self._responded = True

        def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None):
            self._headers(status, ctype, len(body), extra)
            if self.command != "HEAD":
                self.wfile.write(body)

        def _send_file(self, f, size: int, ctype: str, extra: dict | None = None):
            self._headers(200, ctype, size, extra)
            f.seek(0)
            shutil.copyfileobj(f, self.wfile, 1 << 16)

        def _json(self, obj, status: int = 200):
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _binary(self, body: bytes):
            self._send(200, body, "application/octet-stream")

        def send_error(self, code, message=None, explain=None):
            """The standard library's own refusals (bad request line, headers too long,
            unknown method...) as JSON errors like every other."""
            code = {501: 405, 505: 400}.get(int(code), int(code))
            try:
                phrase = HTTPStatus(code).phrase
            except ValueError:
                phrase = "error"
            self.close_connection = True
            if self._responded:
                return
            try:
                self._json({"error": str(message or phrase)[:300]}, code)
            except OSError:
                pass

        def _guard(self, fn):
            try:
                self._check_request()
                fn()
            except ApiError as e:
                self._error(e.status, str(e))
            except ShapespaceError as e:
                self._error(400, str(e))
            except TimeoutError:
                self._error(408, "the request took too long to arrive")
            except OSError:  # the client went away
                self.close_connection = True
            except Exception as e:  # a bug must not take the server down
                log.exception("request failed")
                self._error(500, f"internal error ({type(e).__name__})")

        def _error(self, status: int, message: str):
            self.close_connection = True
            if self._responded:  # half a response is out: nothing sensible to add
                return
            try:
                self._json({"error": message}, status)
            except OSError:
                pass

        # -- trust ------------------------------------------------------------------------
        def _check_request(self):
            """Refuse (403) a foreign Host (DNS rebinding) or Origin (another site's page),
            then learn the body's length (without reading it)."""
            self._unread = self._declared_length()
            if self._watch.expired:
                raise ApiError(408, "the request took too long to arrive")
            hosts = self.headers.get_all("Host") or []
            if len(hosts) != 1 or not srv.host_ok(hosts[0]):
                raise ApiError(403, "this server answers only requests addressed to the addresses it "
                                    "listens on (Host header refused)")
            origin = self.headers.get("Origin")
            state_changing = self.command not in ("GET", "HEAD")
            api = _split_path(self.path)[0].startswith("/api/")
            if origin is not None and (state_changing or api):
                if origin.strip().lower() != "http://" + hosts[0].strip().lower():
                    raise ApiError(403, "cross-origin request refused")
            site = (self.headers.get("Sec-Fetch-Site") or "").strip().lower()
            if site in ("cross-site", "same-site") and (state_changing or api):
                raise ApiError(403, "cross-site request refused")
            if self.command != "POST":
                srv.unwatch(self._watch)  # no body is read: the request has arrived

        def _check_token(self, q: dict):
            given = self.headers.get(TOKEN_HEADER) or q.get("token") or ""
            if not hmac.compare_digest(given.encode("utf-8", "replace"), srv.token.encode()):
                raise ApiError(403, "missing or wrong token: open the page at the address "
                                    "`shapespace explore` printed (it ends in ?token=...)")

        def _declared_length(self) -> int | None:
            if self.headers.get("Transfer-Encoding") is not None:
                return None
            values = self.headers.get_all("Content-Length") or []
            if not values:
                return 0
            if len(set(v.strip() for v in values)) != 1 or not re.fullmatch(r"[0-9]{1,15}", values[0].strip()):
                return None
            return int(values[0].strip())

        def _body(self) -> dict:
            """The JSON object of a POST body: its declared size is checked before a byte is
            read; chunked or undeclared bodies are refused."""
            if self.headers.get("Transfer-Encoding") is not None:
                raise ApiError(411, "chunked request bodies are not accepted: send Content-Length")
            values = self.headers.get_all("Content-Length") or []
            if not values:
                raise ApiError(411, "a request body needs a Content-Length")
            if self._unread is None:
                raise ApiError(400, "bad Content-Length")
            n = self._unread
            if n > L.max_body:
                raise ApiError(413, f"request body over {L.max_body} bytes")
            ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
            if ctype != "application/json":
                raise ApiError(415, "request bodies must be application/json")
            raw = self.rfile.read(n) if n else b""
            self._unread = n - len(raw)
            if self._watch.expired:
                raise ApiError(408, "the request took too long to arrive")
            if self._unread:
                raise ApiError(400, "incomplete request body")
            srv.unwatch(self._watch)  # arrived: the work may take its time
            return parse_json_body(raw)

        def _query(self, query: str) -> dict:
            try:
                q = parse_qs(query, keep_blank_values=True, max_num_fields=L.max_query_fields)
            except ValueError:
                raise ApiError(400, f"more than {L.max_query_fields} query parameters") from None
            return {k: v[-1] for k, v in q.items()}

        def _client(self) -> str:
            return str(self.client_address[0]) if self.client_address else ""

        # -- routes -----------------------------------------------------------------------
        def do_GET(self):
            self._guard(self._get)

        def do_HEAD(self):
            self._guard(self._get)

        def do_POST(self):
            self._guard(self._post)

        def _other(self):
            raise ApiError(405, f"method {self.command} not allowed")

        def do_PUT(self):
            self._guard(self._other)

        do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = do_PUT

        def _get(self):
            p, query = _split_path(self.path)
            if p in app.files:
                f = app.files[p]
                return self._send(200, f.read_bytes(), _TYPES.get(f.suffix, "application/octet-stream"))
            if not p.startswith("/api/"):
                raise ApiError(404, "no such resource")
            q = self._query(query)
            self._check_token(q)
            if p == "/api/space":
                return self._send(200, app._space_json, "application/json")
            if p.startswith("/api/faces/"):
                k = _landmark(app.space, _int(p.rsplit("/", 1)[1]))
                return self._binary(app.faces[k])
            if p.startswith("/api/thumb/") and p.endswith(".png"):
                k = _landmark(app.space, _int(p[len("/api/thumb/"):-4]))
                return self._send(200, app.thumbnail(k), "image/png", {"Cache-Control": "private, max-age=3600"})
            if p == "/api/cloud":
                x = _reach(app.space, np.array([_number(_floats(q), "x"), _number(_floats(q), "y")]))
                c = app.space.clouds_at(x[None], clamp=True)[0]
                return self._binary(vertices_payload({"n": int(len(c))}, c))
            if p == "/api/frame":
                s = app.session(q.get("session"))
                i = _int(q.get("i", ""))
                with s.lock:
                    f = s.frame(i)
                return self._binary(vertices_payload({"i": i}, f))
            if p == "/api/export/mesh":
                return self._export_mesh(q)
            if p == "/api/health":
                known = False
                if q.get("session"):
                    try:
                        app.entry(q["session"])
                        known = True
                    except ApiError:
                        pass
                return self._json({"ok": True, "sessions": len(app.sessions), "session": known})
            raise ApiError(404, "no such resource")

        def _post(self):
            p, query = _split_path(self.path)
            if not p.startswith("/api/"):
                raise ApiError(404, "no such resource")
            self._check_token(self._query(query))
            d = self._body()
            if p == "/api/session":
                k = _landmark(app.space, d.get("landmark", 0))
                sid, s = app.new_session(self._client())
                with s.lock:
                    st = s.reset(k)
                    return self._binary(vertices_payload({**st, "session": sid}, s.vertices))
            if p == "/api/close":
                return self._json({"closed": app.close_session(d.get("session"))})
            if p == "/api/reset":
                s = app.session(d.get("session"))
                with s.lock:
                    st = s.reset(_landmark(app.space, d.get("landmark")))
                    return self._binary(vertices_payload(st, s.vertices))
            if p == "/api/move":
                s = app.session(d.get("session"))
                x = _reach(app.space, np.array([_number(d, "x"), _number(d, "y")]))
                t0 = time.perf_counter()
                with s.lock:
                    st = s.move(x)
                    st["server_ms"] = round(1000 * (time.perf_counter() - t0), 2)
                    return self._binary(vertices_payload(st, s.vertices))
            if p == "/api/deform":
                sid = d.get("session")
                app.session(sid)
                src = _landmark(app.space, d.get("source"))
                tgt = d.get("target")
                if isinstance(tgt, list):
                    if len(tgt) != 2:
                        raise ApiError(400, "target must be a landmark or [x, y]")
                    tgt = np.array([_number({"x": tgt[0]}, "x"), _number({"y": tgt[1]}, "y")])
                else:
                    tgt = _landmark(app.space, tgt)
                with app.heavy_slot():
                    return self._json(app.deform(sid, src, tgt))
            if p == "/api/export/walk":
                return self._export_walk(d)
            raise ApiError(404, "no such resource")

        def _export_mesh(self, q: dict):
            s = app.session(q.get("session"))
            fmt = q.get("format", "obj")
            if fmt not in ("obj", "glb"):
                raise ApiError(400, "format must be obj or glb")
            with app.heavy_slot():
                with s.lock:
                    m = app.space.meshes[s.landmark]
                    v = m.normalization.invert(s.vertices.numpy())
                    name = f"{app.space.names[s.landmark]}_at_{s.point[0]:.3f}_{s.point[1]:.3f}.{fmt}"
                blob = mesh_bytes(v, m.faces, fmt, source="export")
            self._send(200, blob, "model/obj" if fmt == "obj" else "model/gltf-binary",
                       {"Content-Disposition": content_disposition(name)})

        def _export_walk(self, d: dict):
            pts = d.get("points")
            if not isinstance(pts, list) or not 2 <= len(pts) <= L.max_walk_points:
                raise ApiError(400, f"points must be a list of 2 to {L.max_walk_points} [x, y] pairs")
            try:
                arr = np.array([[float(a), float(b)] for a, b in pts])
            except (TypeError, ValueError, OverflowError):
                raise ApiError(400, "points must be [x, y] number pairs") from None
            if not np.isfinite(arr).all():
                raise ApiError(400, "points must be finite")
            steps = d.get("steps", 180)
            if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= L.max_walk_steps:
                raise ApiError(400, f"steps must be an integer in 1..{L.max_walk_steps}")
            app.space.fem.locate(arr)  # inside, or a clear error
            c = app.walk_cost(arr, steps)
            if (c["vertices"] > L.max_walk_vertices or c["flow_steps"] > L.max_walk_flow_steps
                    or c["work"] > L.max_walk_work):
                raise ApiError(413, f"walk too large to export here ({c['vertices']} frame vertices, "
                                    f"{c['flow_steps']} flow steps, {c['work']} steps x vertices; at most "
                                    f"{L.max_walk_vertices}, {L.max_walk_flow_steps} and {L.max_walk_work}): "
                                    "use fewer steps, or `shapespace deform SPACE --path walk.json`")
            with app.heavy_slot(), tempfile.SpooledTemporaryFile(16 << 20) as buf:
                segs = app.space.walk(arr, steps)
                with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                    for name, blob in frame_files(walk_frames(app.space, segs, every=1), "obj"):
                        z.writestr(name, blob)
                    z.writestr("walk.json", json.dumps(walk_record(arr, steps)))
                del segs
                size = buf.tell()
                self._send_file(buf, size, "application/zip", {"Content-Disposition": content_disposition("walk.zip")})

    return Handler


# -- the server -------------------------------------------------------------------------------


class _Watch:
    __slots__ = ("sock", "deadline", "expired")

    def __init__(self, sock, deadline: float):
        self.sock, self.deadline, self.expired = sock, deadline, False


class ExplorerServer(ThreadingHTTPServer):
    """The explorer's server: ``token`` (the API's per-launch secret), ``url`` (the page's
    address with it), ``warning`` (None on loopback), ``app`` (the shared :class:`Explorer`).

    At most ``max_connections`` connections are served at once (one thread each; the next one
    gets an immediate 503); a connection that has not sent its whole request within
    ``request_deadline`` seconds is cut off (slow senders), one silent for ``read_timeout``
    seconds too (the socket's timeout)."""

    daemon_threads = True
    block_on_close = False  # closing does not wait for connections still open
    request_queue_size = 128  # the listen backlog: a burst waits in the kernel, not in SYN retries
    allow_reuse_address = True

    def __init__(self, app: Explorer, host: str, port: int, token: str | None = None):
        self.app = app
        self.limits = app.limits
        self.token = token or secrets.token_urlsafe(32)
        self.bind_host = host
        h = host.strip("[]")
        if ":" in h:
            self.address_family = socket.AF_INET6
        self._slots = threading.BoundedSemaphore(max(1, self.limits.max_connections))
        self._watched: set[_Watch] = set()
        self._watch_lock = threading.Lock()
        self._closed = threading.Event()
        super().__init__((h, port), make_handler(app, self))
        self.port = int(self.server_address[1])
        self._hosts, self._any_ip = self._allowed_hosts(h)
        threading.Thread(target=self._watchdog, name="explorer-watchdog", daemon=True).start()

    # -- who may address it ------------------------------------------------------------------
    def _allowed_hosts(self, h: str) -> tuple[set[str], bool]:
        names = {"127.0.0.1", "localhost", "[::1]"}
        wildcard = h.lower() in _WILDCARD
        if wildcard:
            name = socket.gethostname().lower()
            names |= {n for n in (name, socket.getfqdn().lower(), f"{name}.local" if "." not in name else "") if n}
        else:
            names.add(_bracket(h.lower()))
        return names, wildcard

    def host_ok(self, value: str) -> bool:
        """Whether a request's Host header names this server: one of the addresses it listens
        on (loopback names, the bound address; on a wildcard bind, any IP address or this
        machine's name) with its port. A name an attacker's DNS points here is refused."""
        hp = _split_host(value)
        if hp is None:
            return False
        host, port = hp
        if (port if port is not None else 80) != self.port:
            return False
        return host in self._hosts or (self._any_ip and _ip_literal(host))

    @property
    def loopback(self) -> bool:
        return is_loopback(self.bind_host) or is_loopback(str(self.server_address[0]))

    @property
    def url(self) -> str:
        h = self.bind_host.strip("[]")
        shown = "127.0.0.1" if h.lower() in _WILDCARD else _bracket(h)
        return f"http://{shown}:{self.port}/?token={self.token}"

    @property
    def warning(self) -> str | None:
        if self.loopback:
            return None
        return (f"listening on {self.bind_host or '0.0.0.0'}, reachable from other machines: the explorer has "
                "no authentication beyond the token in its address, which plain HTTP sends unencrypted; "
                "bind 127.0.0.1 (the default) unless the network is trusted")

    # -- bounded connections -----------------------------------------------------------------
    def process_request(self, request, client_address):
        if not self._slots.acquire(blocking=False):
            self._busy(request)
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address):
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._slots.release()

    def _busy(self, request):
        body = json.dumps({"error": f"the explorer is serving {self.limits.max_connections} connections "
                                    "already; retry"}).encode()
        head = (f"HTTP/1.0 503 Service Unavailable\r\nContent-Type: application/json\r\n"
                f"Content-Length: {len(body)}\r\nRetry-After: 1\r\nConnection: close\r\n\r\n").encode()
        try:
            request.settimeout(0.5)
            request.sendall(head + body)
        except OSError:
            pass

    def handle_error(self, request, client_address):  # a client that went away: no traceback
        log.debug("connection from %s failed", client_address, exc_info=True)

    # -- deadlines of the requests' arrival --------------------------------------------------
    def watch(self, sock) -> _Watch:
        w = _Watch(sock, time.monotonic() + self.limits.request_deadline)
        with self._watch_lock:
            self._watched.add(w)
        return w

    def unwatch(self, w: _Watch) -> None:
        with self._watch_lock:
            self._watched.discard(w)

    def _watchdog(self):
        tick = min(0.25, max(0.02, self.limits.request_deadline / 4))
        while not self._closed.wait(tick):
            now = time.monotonic()
            with self._watch_lock:
                late = [w for w in self._watched if now >= w.deadline]
                for w in late:
                    self._watched.discard(w)
            for w in late:  # its reads end at once; it may still answer 408
                w.expired = True
                try:
                    w.sock.shutdown(socket.SHUT_RD)
                except OSError:
                    pass

    def server_close(self):
        self._closed.set()
        super().server_close()


def make_server(space: Space, host: str = "127.0.0.1", port: int = 8080, config: SessionConfig | None = None,
                limits: Limits | None = None, token: str | None = None) -> ExplorerServer:
    """A server for ``space`` (not yet serving: call ``serve_forever``); port 0 picks a free one.
    ``srv.url`` is the page's address with the launch's random token (``srv.token``), which
    every API request must carry."""
    app = Explorer(space, config, limits)
    if "/vendor/three.module.js" not in app.files:
        raise InputError(STATIC / "vendor", "the explorer's front-end modules are not installed "
                                            "(run `make venv`, which runs `npm ci` in web/)")
    return ExplorerServer(app, host, port, token)


__all__ = ["Explorer", "ExplorerServer", "Limits", "check_header", "content_disposition", "hex_colors",
           "is_loopback", "make_server", "parse_json_body", "static_files", "vertices_payload"]
