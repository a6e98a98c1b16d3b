"""The explorer's routes: the page, its static files, and a small JSON/binary API.

:class:`ApiHandler` answers on the server of ``shapespace.explorer.transport`` (which checks
every request first), with the state of ``shapespace.explorer.app``. Vertex positions travel
as binary: a response with vertices is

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
  POST /api/detail  {"session", "on": bool}          -> binary (detail-preserving flow on/off)
  POST /api/blend   {"session", "width"}             -> binary (cross-fade band at switches, 0: off)
  POST /api/deform  {"session", "source", "target"}  -> JSON (frames precomputed)
  GET  /api/frame?session=&i=     binary: frame i of the session's deformation
  GET  /api/export/mesh?session=&format=obj|glb      the current mesh (its file's frame; its own file if that format)
  POST /api/export/walk {"points", "steps", "blend"?} a zip: frames (each landmark file's format), walk.json, walk.glb
  POST /api/export/video {"points", "steps", "blend"?} video/mp4: every frame of the walk rendered (walk.mp4)
  POST /api/locate  {"name", "data"}                 -> JSON: where the mesh file (base64 ``data``,
                                                        named ``name``) sits in the space, and the
                                                        mesh (working frame) to show beside

A binary state's vertices are the shown mesh's (``n_vertices`` rows), then, when the state has
a ``ghost`` (the neighbouring cell's mesh in the blend band), the ghost's.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
import struct
import tempfile
import time
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from shapespace.errors import InputError
from shapespace.explorer.app import _TYPES
from shapespace.explorer.handler import ApiError, GuardedHandler, _split_path, content_disposition
from shapespace.explorer.session import SessionConfig
from shapespace.meshes import load_mesh, mesh_bytes
from shapespace.meshes.asset import asset_files
from shapespace.meshes.mesh import axes_of
from shapespace.render.video import video_bytes
from shapespace.space import Space
from shapespace.space.export import (
    ASSET_FORMAT,
    blend_frames,
    frame_files,
    walk_animation,
    walk_frames,
    walk_record,
    walk_video_frames,
)

_DIGITS = re.compile(r"^-?[0-9]{1,9}$")
#: mesh files a user may drop on the map (one file each: an OBJ's .mtl or a glTF's buffers cannot come along)
LOCATE_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb")


def vertices_payload(state: dict, vertices: torch.Tensor | np.ndarray) -> bytes:
    head = json.dumps(state).encode()
    pad = (-(4 + len(head))) % 4
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1, 3))
    return struct.pack("<I", len(head)) + head + b" " * pad + v.tobytes()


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


class ApiHandler(GuardedHandler):
    """The API's routes (the module's table), on the trust of :class:`GuardedHandler`; the
    shared :class:`~shapespace.explorer.app.Explorer` is ``self.server.app``."""

    def _get(self):
        app = self.server.app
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
        app = self.server.app
        p, query = _split_path(self.path)
        if not p.startswith("/api/"):
            raise ApiError(404, "no such resource")
        self._check_token(self._query(query))
        L = self.server.limits
        # a dropped mesh file arrives as base64 in JSON: a third larger, plus its name
        d = self._body(L.max_upload * 4 // 3 + 4096 if p == "/api/locate" else None)
        if p == "/api/session":
            k = _landmark(app.space, d.get("landmark", 0))
            sid, s = app.new_session(self._client())
            with s.lock:
                st = s.reset(k)
                return self._binary(vertices_payload({**st, "session": sid}, s.shown_vertices()))
        if p == "/api/close":
            return self._json({"closed": app.close_session(d.get("session"))})
        if p == "/api/reset":
            s = app.session(d.get("session"))
            with s.lock:
                st = s.reset(_landmark(app.space, d.get("landmark")))
                return self._binary(vertices_payload(st, s.shown_vertices()))
        if p == "/api/detail":
            s = app.session(d.get("session"))
            on = d.get("on")
            if not isinstance(on, bool):
                raise ApiError(400, "'on' must be true or false")
            with app.heavy_slot(), s.lock:  # the first solve on a mesh factorises it
                st = s.set_detail(on)
                return self._binary(vertices_payload(st, s.shown_vertices()))
        if p == "/api/blend":
            s = app.session(d.get("session"))
            width = _number(d, "width")
            with s.lock:
                st = s.set_blend(width)  # out of range: InputError, a 400
                return self._binary(vertices_payload(st, s.shown_vertices()))
        if p == "/api/move":
            s = app.session(d.get("session"))
            x = _reach(app.space, np.array([_number(d, "x"), _number(d, "y")]))
            t0 = time.perf_counter()
            with s.lock:
                st = s.move(x)
                st["server_ms"] = round(1000 * (time.perf_counter() - t0), 2)
                return self._binary(vertices_payload(st, s.shown_vertices()))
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
        if p == "/api/export/video":
            return self._export_video(d)
        if p == "/api/locate":
            return self._locate(d)
        raise ApiError(404, "no such resource")

    def _locate(self, d: dict):
        app, L = self.server.app, self.server.limits
        name, data = d.get("name"), d.get("data")
        if not isinstance(name, str) or not 0 < len(name) <= 200 or any(ch in name for ch in "/\\\r\n\0"):
            raise ApiError(400, "name must be a mesh file's name (no path)")
        suffix = ("." + name.rsplit(".", 1)[-1].lower()) if "." in name else ""
        if suffix not in LOCATE_SUFFIXES:
            raise ApiError(415, f"{name}: not a mesh file the explorer reads ({', '.join(LOCATE_SUFFIXES)})")
        if not isinstance(data, str):
            raise ApiError(400, "data must be the file's bytes in base64")
        try:
            blob = base64.b64decode(data, validate=True)
        except (binascii.Error, ValueError):
            raise ApiError(400, f"{name}: data is not valid base64") from None
        if not blob or len(blob) > L.max_upload:
            raise ApiError(413, f"{name}: a mesh file to locate must have 1 to {L.max_upload} bytes")
        with app.heavy_slot(), tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / ("upload" + suffix)
            f.write_bytes(blob)
            # oriented as most of the space's landmarks were when it was built
            axes = Counter(axes_of(m.normalization.rotation) for m in app.space.meshes).most_common(1)[0][0]
            up, forward = axes or ("y", "-z")
            try:
                mesh = load_mesh(f, up=up, forward=forward)
            except InputError as e:
                raise ApiError(400, f"{name}: {e.problem}") from None
            if mesh.n_vertices > L.max_upload_vertices:
                raise ApiError(413, f"{name}: {mesh.n_vertices} vertices, at most {L.max_upload_vertices} here "
                                    "(use `shapespace locate`)")
            loc = app.space.locate(mesh)
        return self._json({"location": loc.to_dict(), "name": name,
                           "mesh": {"vertices": np.round(mesh.vertices, 5).ravel().tolist(),
                                    "faces": mesh.faces.astype(np.int64).ravel().tolist()}})

    def _export_mesh(self, q: dict):
        app = self.server.app
        s = app.session(q.get("session"))
        fmt = q.get("format", "obj")
        if fmt not in ("obj", "glb"):
            raise ApiError(400, "format must be obj or glb")
        with app.heavy_slot():
            with s.lock:
                m = app.space.meshes[s.landmark]
                v = m.normalization.invert(s.vertices.numpy())
                name = f"{app.space.names[s.landmark]}_at_{s.point[0]:.3f}_{s.point[1]:.3f}.{fmt}"
            if m.asset is not None and m.asset.suffix == "." + fmt:
                # the landmark's own file with the positions moved (its materials and textures
                # are referred to by name, as in the original)
                blob = asset_files(m.asset, v, m.faces, main=name)[name]
            else:
                blob = mesh_bytes(v, m.faces, fmt, source="export")
        self._send(200, blob, "model/obj" if fmt == "obj" else "model/gltf-binary",
                   {"Content-Disposition": content_disposition(name)})

    def _walk_args(self, d: dict) -> tuple[np.ndarray, int, int]:
        """An exported walk's (points (P, 2), steps, blend frames), checked, within the cost limits."""
        app, L = self.server.app, self.server.limits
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
        blend = d.get("blend", 0)
        if isinstance(blend, bool) or not isinstance(blend, (int, float)) or not 0 <= blend <= SessionConfig.max_blend:
            raise ApiError(400, f"blend must be a number in 0..{SessionConfig.max_blend} (of the space's diameter)")
        app.space.fem.locate(arr)  # inside, or a clear error
        fade = blend_frames(app.space, arr, steps, float(blend))
        c = app.walk_cost(arr, steps, fade)
        if (c["vertices"] > L.max_walk_vertices or c["flow_steps"] > L.max_walk_flow_steps
                or c["work"] > L.max_walk_work):
            raise ApiError(413, f"walk too large to export here ({c['vertices']} frame vertices, "
                                f"{c['flow_steps']} flow steps, {c['work']} steps x vertices; at most "
                                f"{L.max_walk_vertices}, {L.max_walk_flow_steps} and {L.max_walk_work}): "
                                "use fewer steps, or `shapespace deform SPACE --path walk.json`")
        return arr, steps, fade

    def _export_video(self, d: dict):
        app, L = self.server.app, self.server.limits
        arr, steps, fade = self._walk_args(d)
        if steps + 1 > L.max_video_frames:
            raise ApiError(413, f"video too long to render here ({steps + 1} frames, at most {L.max_video_frames}): "
                                "use fewer steps, or `shapespace deform SPACE --path walk.json --video walk.mp4`")
        with app.heavy_slot():
            segs = app.space.walk(arr, steps, blend=fade)
            blob = video_bytes(walk_video_frames(app.space, segs), fps=30, fmt="mp4")
            del segs
        self._send(200, blob, "video/mp4", {"Content-Disposition": content_disposition("walk.mp4")})

    def _export_walk(self, d: dict):
        app = self.server.app
        arr, steps, fade = self._walk_args(d)
        with app.heavy_slot(), tempfile.SpooledTemporaryFile(16 << 20) as buf:
            segs = app.space.walk(arr, steps, blend=fade)
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for name, blob in frame_files(walk_frames(app.space, segs, every=1), ASSET_FORMAT):
                    z.writestr(name, blob)
                z.writestr("walk.json", json.dumps(walk_record(arr, steps)))
                z.writestr("walk.glb", walk_animation(app.space, segs, every=1))
            del segs
            size = buf.tell()
            self._send_file(buf, size, "application/zip", {"Content-Disposition": content_disposition("walk.zip")})
