"""The explorer's routes (one table, :data:`ROUTES`) and its session socket, on Starlette.

HTTP (every /api/ request carries the launch's token, as the header ``X-Shapespace-Token`` or
the query parameter ``token``; every error is a JSON {"error": "..."} with a 4xx status, the
status ``guard.refusal`` gives it, as the session socket's error messages do):

  GET  /                          the page; its ES modules and vendored files (a fixed table)
  GET  /api/space                 landmarks, their colors, positions, edges, hull, FEM + log-energy heat,
                                  and the defaults the page uses (a walk's steps, the blend, frames)
  GET  /api/faces/K               uint32 (F, 3) faces of landmark K's mesh
  GET  /api/thumb/K.png           a small rendering of landmark K
  GET  /api/cloud?x=&y=           binary: the generated cloud (N, 3) at a point
  GET  /api/health                {"ok", "sessions"} (the page does not poll it: its socket tells)
  GET  /api/export/mesh?session=&format=obj|glb      the session's mesh (its file's format when it has one)
  POST /api/export/walk  {"points", "steps", "blend"?, "session"?}  a zip: frames, walk.json, walk.glb
  POST /api/export/video {"points", "steps", "blend"?, "session"?}  video/mp4 of the walk, every frame rendered
  POST /api/locate  {"name", "data"}  JSON: where the mesh file (base64 ``data``) sits, and the mesh to show
  WS   /api/ws?token=&landmark=&session=   the session's socket (below)

An export runs off the event loop with ``Limits.heavy_time_limit``; it stops (within one flow
step or rendered frame) when its client disconnects, when the session's socket sends
``{"op": "cancel"}``, or at the limit (503); with a ``session`` its progress goes to that socket.

The session socket (``WS /api/ws``): ``explorer.channel``.
"""

from __future__ import annotations

import base64
import binascii
import json
import logging
import tempfile
import zipfile
from collections import Counter
from pathlib import Path

import numpy as np
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import Response
from starlette.routing import Route, WebSocketRoute

from shapespace.errors import InputError
from shapespace.explorer.app import TYPES, Explorer
from shapespace.explorer.channel import Runner, session_socket, vertices_payload
from shapespace.explorer.guard import REFUSALS, content_disposition, error_body, parse_json_body, refusal
from shapespace.explorer.registry import Refused
from shapespace.meshes import load_mesh, mesh_bytes
from shapespace.meshes.asset import asset_files
from shapespace.meshes.mesh import axes_of
from shapespace.options import declared
from shapespace.render.video import video_bytes
from shapespace.runtime import Cancelled
from shapespace.space.export import (
    ASSET_FORMAT,
    frame_files,
    walk_animation,
    walk_frames,
    walk_record,
    walk_video_frames,
)

log = logging.getLogger(__name__)

#: mesh files a user may drop on the map (one file each: an OBJ's .mtl or a glTF's buffers cannot come along)
LOCATE_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb")


def _json(obj, status: int = 200) -> Response:
    return Response(json.dumps(obj).encode(), status, media_type="application/json")


def _int(v) -> int:
    if not isinstance(v, str) or not v.isascii() or not v.isdigit() or len(v) > 9:
        raise Refused("bad", f"expected an integer, got {str(v)[:40]!r}")
    return int(v)


def _ex(request) -> Explorer:
    return request.app.state.explorer


# -- HTTP routes ----------------------------------------------------------------------------


async def space_json(request: Request) -> Response:
    return Response(_ex(request).space_json, media_type="application/json")


async def faces(request: Request) -> Response:
    ex = _ex(request)
    return Response(ex.faces[ex.landmark(_int(request.path_params["k"]))], media_type="application/octet-stream")


async def thumb(request: Request) -> Response:
    ex, name = _ex(request), request.path_params["name"]
    if not name.endswith(".png"):
        raise Refused("unknown", "no such resource")
    k = ex.landmark(_int(name[:-4]))
    png = await request.app.state.runner.light_call(ex.thumbnail, k)
    return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})


async def cloud(request: Request) -> Response:
    ex, q = _ex(request), request.query_params
    try:
        x = ex.reach(np.array([float(q["x"][:64]), float(q["y"][:64])]))
    except (KeyError, ValueError):
        raise Refused("bad", "query parameters 'x' and 'y' must be numbers") from None
    c = await request.app.state.runner.light_call(lambda: ex.space.clouds_at(x[None], clamp=True)[0])
    return Response(vertices_payload({"n": int(len(c))}, c), media_type="application/octet-stream")


async def health(request: Request) -> Response:
    return _json({"ok": True, "sessions": len(_ex(request).registry)})


async def export_mesh(request: Request) -> Response:
    ex, q = _ex(request), request.query_params
    s = ex.registry.get(q.get("session"))
    fmt = q.get("format", "obj")
    if fmt not in ("obj", "glb"):
        raise Refused("bad", "format must be obj or glb")

    def make():
        with s.lock:
            m = ex.space.meshes[s.landmark]
            v = m.normalization.invert(s.vertices.numpy())
            name = f"{ex.space.names[s.landmark]}_at_{s.point[0]:.3f}_{s.point[1]:.3f}.{fmt}"
        if m.asset is not None and m.asset.suffix == "." + fmt:
            # the landmark's own file with the positions moved (its materials and textures are
            # referred to by name, as in the original)
            return name, asset_files(m.asset, v, m.faces, main=name)[name]
        return name, mesh_bytes(v, m.faces, fmt, source="export")

    name, blob = await request.app.state.runner.heavy_call(make)
    return Response(blob, media_type="model/obj" if fmt == "obj" else "model/gltf-binary",
                    headers={"Content-Disposition": content_disposition(name)})


async def _body(request: Request) -> dict:
    return parse_json_body(await request.body())


async def _heavy_export(request: Request, d: dict, total: int, fn):
    """Run an export: stopped when the client disconnects or its session's socket cancels, its
    progress sent to that socket (when the body names a live ``session``)."""
    sid = d.get("session")
    chan = _ex(request).registry.channel(sid) if isinstance(sid, str) else None

    async def progress(done, n):
        await chan.send_json({"type": "progress", "op": "export", "done": done, "total": n})

    try:
        return await request.app.state.runner.heavy_call(
            fn, stop=request.is_disconnected, progress=progress if chan else None, total=total,
            jobs=chan.jobs if chan else None)
    except Cancelled:
        return None  # the client went away (or cancelled): nobody reads an answer


async def export_walk(request: Request) -> Response:
    ex, d = _ex(request), await _body(request)
    arr, steps, fade = ex.walk_args(d)

    def make():
        with tempfile.SpooledTemporaryFile(16 << 20) as buf:
            segs = ex.space.walk(arr, steps, blend=fade)
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for name, blob in frame_files(walk_frames(ex.space, segs, every=1), ASSET_FORMAT):
                    z.writestr(name, blob)
                z.writestr("walk.json", json.dumps(walk_record(arr, steps)))
                z.writestr("walk.glb", walk_animation(ex.space, segs, every=1))
            buf.seek(0)
            return buf.read()

    blob = await _heavy_export(request, d, 2 * (steps + 1), make)
    if blob is None:  # 499: nginx's "client closed request" (nobody is there to read it)
        return Response(status_code=499)
    return Response(blob, media_type="application/zip", headers={"Content-Disposition": content_disposition("walk.zip")})


async def export_video(request: Request) -> Response:
    ex, d = _ex(request), await _body(request)
    L = ex.limits
    arr, steps, fade = ex.walk_args(d)
    if steps + 1 > L.max_video_frames:
        raise Refused("too_large", f"video too long to render here ({steps + 1} frames, at most "
                                   f"{L.max_video_frames}): use fewer steps, or "
                                   "`shapespace deform SPACE --path walk.json --video walk.mp4`")

    def make():
        segs = ex.space.walk(arr, steps, blend=fade)
        return video_bytes(walk_video_frames(ex.space, segs), fps=declared("fps").default, fmt="mp4")

    blob = await _heavy_export(request, d, 2 * (steps + 1), make)
    if blob is None:
        return Response(status_code=499)
    return Response(blob, media_type="video/mp4", headers={"Content-Disposition": content_disposition("walk.mp4")})


async def locate(request: Request) -> Response:
    ex, d = _ex(request), await _body(request)
    L = ex.limits
    name, data = d.get("name"), d.get("data")
    if not isinstance(name, str) or not 0 < len(name) <= 200 or any(ch in name for ch in "/\\\r\n\0"):
        raise Refused("bad", "name must be a mesh file's name (no path)")
    suffix = ("." + name.rsplit(".", 1)[-1].lower()) if "." in name else ""
    if suffix not in LOCATE_SUFFIXES:
        raise Refused("unsupported", f"{name}: not a mesh file the explorer reads ({', '.join(LOCATE_SUFFIXES)})")
    if not isinstance(data, str):
        raise Refused("bad", "data must be the file's bytes in base64")
    try:
        blob = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise Refused("bad", f"{name}: data is not valid base64") from None
    if not blob or len(blob) > L.max_upload:
        raise Refused("too_large", f"{name}: a mesh file to locate must have 1 to {L.max_upload} bytes")

    def work():
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / ("upload" + suffix)
            f.write_bytes(blob)
            # oriented as most of the space's landmarks were when it was built
            axes = Counter(axes_of(m.normalization.rotation) for m in ex.space.meshes).most_common(1)[0][0]
            up, forward = axes or ("y", "-z")
            try:
                mesh = load_mesh(f, up=up, forward=forward)
            except InputError as e:
                raise Refused("bad", f"{name}: {e.problem}") from None
            if mesh.n_vertices > L.max_upload_vertices:
                raise Refused("too_large", f"{name}: {mesh.n_vertices} vertices, at most {L.max_upload_vertices} "
                                           "here (use `shapespace locate`)")
            return mesh, ex.space.locate(mesh)

    mesh, loc = await request.app.state.runner.heavy_call(work)
    return _json({"location": loc.to_dict(), "name": name,
                  "mesh": {"vertices": np.round(mesh.vertices, 5).ravel().tolist(),
                           "faces": mesh.faces.astype(np.int64).ravel().tolist()}})


async def static(request: Request) -> Response:
    ex = _ex(request)
    f = ex.files.get(request.url.path)
    if f is None or request.method == "POST":
        raise Refused("unknown", "no such resource")
    return Response(f.read_bytes(), media_type=TYPES.get(f.suffix, "application/octet-stream"))


# -- the app ---------------------------------------------------------------------------------


#: the routes, in one table (the module docstring says what each answers)
ROUTES = [
    Route("/api/space", space_json, methods=["GET"]),
    Route("/api/faces/{k}", faces, methods=["GET"]),
    Route("/api/thumb/{name}", thumb, methods=["GET"]),
    Route("/api/cloud", cloud, methods=["GET"]),
    Route("/api/health", health, methods=["GET"]),
    Route("/api/export/mesh", export_mesh, methods=["GET"]),
    Route("/api/export/walk", export_walk, methods=["POST"]),
    Route("/api/export/video", export_video, methods=["POST"]),
    Route("/api/locate", locate, methods=["POST"]),
    WebSocketRoute("/api/ws", session_socket),
    Route("/{path:path}", static, methods=["GET", "POST"]),  # the page's files; anything else: 404
]


async def _answer(request, e: Exception) -> Response:
    status, message = refusal(e)
    if status == 500:  # a bug (503 is busy)
        log.error("request failed", exc_info=e)
    return Response(error_body(message), status, media_type="application/json")


def make_app(ex: Explorer, middleware=()) -> Starlette:
    """The Starlette app of ``ex``: the routes, their error answers, ``middleware`` (the guard)."""
    # the refusals by class (Starlette's ExceptionMiddleware), the rest by Exception (its server-error one)
    app = Starlette(routes=ROUTES, middleware=list(middleware),
                    exception_handlers=dict.fromkeys((*REFUSALS, Exception), _answer))
    app.state.explorer = ex
    app.state.runner = Runner(ex)
    return app


__all__ = ["LOCATE_SUFFIXES", "ROUTES", "make_app"]
