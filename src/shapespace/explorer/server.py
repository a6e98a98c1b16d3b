"""The explorer's HTTP server: the page, its static files, and a small JSON/binary API.

Standard library only (``ThreadingHTTPServer``: one thread per request, so a slow request never
blocks another client; per-session locks serialise one client's own requests). Vertex
positions travel as binary: a response with vertices is

    uint32 n (little endian) | n bytes of UTF-8 JSON (the state) | padding to 4 | float32 (V, 3)

API (every error is a JSON {"error": "..."} with a 4xx status, never a crash):

  GET  /api/space                 landmarks, their colors, positions, edges, hull, FEM + log-energy heat
  GET  /api/faces/K               uint32 (F, 3) faces of landmark K's mesh
  GET  /api/thumb/K.png           a small rendering of landmark K
  GET  /api/cloud?x=&y=           binary: the generated cloud (N, 3) at a point
  POST /api/session               {"landmark"?} -> a new session, binary state + vertices
  POST /api/reset   {"session", "landmark"}          -> binary
  POST /api/move    {"session", "x", "y"}            -> binary (the mesh follows)
  POST /api/deform  {"session", "source", "target"}  -> JSON (frames precomputed)
  GET  /api/frame?session=&i=     binary: frame i of the session's deformation
  GET  /api/export/mesh?session=&format=obj|glb      the current mesh (its file's frame)
  POST /api/export/walk {"points", "steps"}          a zip of OBJ frames of the walk
"""

from __future__ import annotations

import io
import json
import logging
import math
import re
import struct
import threading
import time
import uuid
import zipfile
from collections import OrderedDict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, quote, urlparse

import numpy as np
import torch
from PIL import Image
from scipy.spatial import ConvexHull

from shapespace.errors import InputError, ShapespaceError
from shapespace.explorer.session import Session, SessionConfig
from shapespace.meshes import mesh_bytes
from shapespace.render import landmark_palette, render_mesh
from shapespace.space import Space
from shapespace.space.export import frame_files, walk_frames, walk_record

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
MAX_BODY = 1 << 20  # bytes of a request body
MAX_SESSIONS = 64
MAX_WALK_POINTS = 10_000
MAX_WALK_STEPS = 2000
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".json": "application/json"}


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
    return f"attachment; filename=\"{plain}\"; filename*=UTF-8''{quote(name, safe='')}"


def vertices_payload(state: dict, vertices: torch.Tensor | np.ndarray) -> bytes:
    head = json.dumps(state).encode()
    pad = (-(4 + len(head))) % 4
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1, 3))
    return struct.pack("<I", len(head)) + head + b" " * pad + v.tobytes()


class Explorer:
    """Everything the request handlers share: the space, sessions, caches."""

    def __init__(self, space: Space, config: SessionConfig | None = None):
        self.space = space
        self.config = config or SessionConfig()
        self.sessions: OrderedDict[str, Session] = OrderedDict()
        self.lock = threading.Lock()
        self.thumbs: dict[int, bytes] = {}
        self.thumb_lock = threading.Lock()
        self.files = static_files()
        self._space_json = json.dumps(self._describe()).encode()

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

    # -- sessions ------------------------------------------------------------------------------

    def new_session(self) -> tuple[str, Session]:
        sid = uuid.uuid4().hex
        sess = Session(self.space, self.config)
        with self.lock:
            self.sessions[sid] = sess
            while len(self.sessions) > MAX_SESSIONS:  # the least recently used goes
                self.sessions.popitem(last=False)
        return sid, sess

    def session(self, sid) -> Session:
        if not isinstance(sid, str):
            raise ApiError(400, "missing session id")
        with self.lock:
            s = self.sessions.get(sid)
            if s is None:
                raise ApiError(404, "unknown or expired session; reload the page")
            self.sessions.move_to_end(sid)
            return s

    def thumbnail(self, k: int) -> bytes:
        with self.thumb_lock:
            if k not in self.thumbs:
                m = self.space.meshes[k]
                img = render_mesh(m.vertices, m.faces, size=(128, 128), supersample=1)
                buf = io.BytesIO()
                Image.fromarray(img).save(buf, format="PNG")
                self.thumbs[k] = buf.getvalue()
            return self.thumbs[k]


def _number(d: dict, key: str) -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ApiError(400, f"{key!r} must be a finite number")
    return float(v)


def _landmark(space: Space, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, str)):
        raise ApiError(400, "landmark must be a name or an index")
    try:
        return space.landmark(v)
    except InputError as e:
        raise ApiError(400, str(e)) from None


def make_handler(app: Explorer):
    class Handler(BaseHTTPRequestHandler):
        server_version = "shapespace-explorer"
        # one request per connection: a stopped server is gone for every tab at once (no
        # kept-alive connection lingers in a handler thread); on loopback the cost is negligible
        protocol_version = "HTTP/1.0"

        def log_message(self, fmt, *args):  # requests go to logging, not stderr
            log.debug("%s " + fmt, self.address_string(), *args)

        # -- plumbing ---------------------------------------------------------------------
        def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None):
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (extra or {}).items():
                self.send_header(k, v)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, obj, status: int = 200):
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _binary(self, body: bytes):
            self._send(200, body, "application/octet-stream")

        def _body(self) -> dict:
            try:
                n = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                raise ApiError(400, "bad Content-Length") from None
            if n < 0 or n > MAX_BODY:
                raise ApiError(413, f"request body over {MAX_BODY} bytes")
            raw = self.rfile.read(n) if n else b""
            try:
                d = json.loads(raw or b"{}")
            except (ValueError, UnicodeDecodeError):
                raise ApiError(400, "request body is not valid JSON") from None
            if not isinstance(d, dict):
                raise ApiError(400, "request body must be a JSON object")
            return d

        def _guard(self, fn):
            try:
                fn()
            except ApiError as e:
                self._json({"error": str(e)}, e.status)
            except ShapespaceError as e:
                self._json({"error": str(e)}, 400)
            except (BrokenPipeError, ConnectionResetError):
                pass
            except Exception as e:  # a bug must not take the server down
                log.exception("request failed")
                self._json({"error": f"internal error ({type(e).__name__})"}, 500)

        # -- routes -----------------------------------------------------------------------
        def do_GET(self):
            self._guard(self._get)

        def do_HEAD(self):
            self._guard(self._get)

        def do_POST(self):
            self._guard(self._post)

        def _get(self):
            url = urlparse(self.path)
            q = {k: v[-1] for k, v in parse_qs(url.query).items()}
            p = url.path
            if p in app.files:
                f = app.files[p]
                return self._send(200, f.read_bytes(), _TYPES.get(f.suffix, "application/octet-stream"))
            if p == "/api/space":
                return self._send(200, app._space_json, "application/json")
            if p.startswith("/api/faces/"):
                k = _landmark(app.space, _int(p.rsplit("/", 1)[1]))
                return self._binary(np.ascontiguousarray(app.space.meshes[k].faces, dtype=np.uint32).tobytes())
            if p.startswith("/api/thumb/") and p.endswith(".png"):
                k = _landmark(app.space, _int(p[len("/api/thumb/"):-4]))
                return self._send(200, app.thumbnail(k), "image/png", {"Cache-Control": "max-age=3600"})
            if p == "/api/cloud":
                x = np.array([_number(_floats(q), "x"), _number(_floats(q), "y")])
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
                return self._json({"ok": True, "sessions": len(app.sessions)})
            raise ApiError(404, f"no such resource: {p}")

        def _post(self):
            p = urlparse(self.path).path
            d = self._body()
            if p == "/api/session":
                sid, s = app.new_session()
                with s.lock:
                    st = s.reset(_landmark(app.space, d.get("landmark", 0)))
                    return self._binary(vertices_payload({**st, "session": sid}, s.vertices))
            if p == "/api/reset":
                s = app.session(d.get("session"))
                with s.lock:
                    st = s.reset(_landmark(app.space, d.get("landmark")))
                    return self._binary(vertices_payload(st, s.vertices))
            if p == "/api/move":
                s = app.session(d.get("session"))
                x = np.array([_number(d, "x"), _number(d, "y")])
                lo, hi = app.space.bounds
                span = float((hi - lo).max())
                if np.any(x < lo - span) or np.any(x > hi + span):
                    raise ApiError(400, "point far outside the space")
                t0 = time.perf_counter()
                with s.lock:
                    st = s.move(x)
                    st["server_ms"] = round(1000 * (time.perf_counter() - t0), 2)
                    return self._binary(vertices_payload(st, s.vertices))
            if p == "/api/deform":
                s = app.session(d.get("session"))
                src = _landmark(app.space, d.get("source"))
                tgt = d.get("target")
                if isinstance(tgt, list):
                    if len(tgt) != 2:
                        raise ApiError(400, "target must be a landmark or [x, y]")
                    tgt = np.array([_number({"x": tgt[0]}, "x"), _number({"y": tgt[1]}, "y")])
                else:
                    tgt = _landmark(app.space, tgt)
                with s.lock:
                    return self._json(s.deform(src, tgt))
            if p == "/api/export/walk":
                return self._export_walk(d)
            raise ApiError(404, f"no such resource: {p}")

        def _export_mesh(self, q: dict):
            s = app.session(q.get("session"))
            fmt = q.get("format", "obj")
            if fmt not in ("obj", "glb"):
                raise ApiError(400, "format must be obj or glb")
            with s.lock:
                m = app.space.meshes[s.landmark]
                v = m.normalization.invert(s.vertices.numpy())
                name = f"{app.space.names[s.landmark]}_at_{s.point[0]:.3f}_{s.point[1]:.3f}.{fmt}"
            blob = mesh_bytes(v, m.faces, fmt, source=name)
            self._send(200, blob, "model/obj" if fmt == "obj" else "model/gltf-binary",
                       {"Content-Disposition": content_disposition(name)})

        def _export_walk(self, d: dict):
            pts = d.get("points")
            if not isinstance(pts, list) or not 2 <= len(pts) <= MAX_WALK_POINTS:
                raise ApiError(400, f"points must be a list of 2 to {MAX_WALK_POINTS} [x, y] pairs")
            try:
                arr = np.array([[float(a), float(b)] for a, b in pts])
            except (TypeError, ValueError):
                raise ApiError(400, "points must be [x, y] number pairs") from None
            if not np.isfinite(arr).all():
                raise ApiError(400, "points must be finite")
            steps = d.get("steps", 180)
            if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_WALK_STEPS:
                raise ApiError(400, f"steps must be an integer in 1..{MAX_WALK_STEPS}")
            app.space.fem.locate(arr)  # inside, or a clear error
            segs = app.space.walk(arr, steps)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for name, blob in frame_files(walk_frames(app.space, segs, every=1), "obj"):
                    z.writestr(name, blob)
                z.writestr("walk.json", json.dumps(walk_record(arr, steps)))
            self._send(200, buf.getvalue(), "application/zip", {"Content-Disposition": content_disposition("walk.zip")})

    return Handler


def _int(v) -> int:
    try:
        return int(v)
    except (TypeError, ValueError):
        raise ApiError(400, f"expected an integer, got {v!r}") from None


def _floats(q: dict) -> dict:
    out = {}
    for k in ("x", "y"):
        try:
            out[k] = float(q[k])
        except (KeyError, ValueError):
            raise ApiError(400, f"query parameter {k!r} must be a number") from None
    return out


def make_server(space: Space, host: str = "127.0.0.1", port: int = 8080,
                config: SessionConfig | None = None) -> ThreadingHTTPServer:
    """A server for ``space`` (not yet serving: call ``serve_forever``); port 0 picks a free one."""
    app = Explorer(space, config)
    if "/vendor/three.module.js" not in app.files:
        raise InputError(STATIC / "vendor", "the explorer's front-end modules are not installed "
                                            "(run `make venv`, which runs `npm ci` in web/)")
    srv = ThreadingHTTPServer((host, port), make_handler(app))
    srv.daemon_threads = True
    srv.app = app  # type: ignore[attr-defined]
    return srv


__all__ = ["Explorer", "content_disposition", "hex_colors", "make_server", "static_files", "vertices_payload"]
