"""The explorer: its API (validation, sessions, concurrency) and the page in a real browser."""

import base64
import io
import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from shapespace.deform.detail import edge_strain
from shapespace.errors import InputError
from shapespace.explorer.app import Limits, hex_colors
from shapespace.explorer.guard import TOKEN_HEADER, content_disposition
from shapespace.explorer.server import make_server
from shapespace.explorer.session import Session, SessionConfig
from shapespace.meshes import mesh_bytes
from shapespace.meshes.animation import read_glb_json
from shapespace.render import landmark_palette
from shapespace.render.video import read_video_info
from shapespace.testing.browser import drag_map, launch, map_to_page, metrics, open_explorer, state
from shapespace.testing.browser_tests import chromium_page
from shapespace.testing.browser_tests import sync_playwright_or_skip as _browser
from shapespace.testing.session_socket import Sock

#: the ``space`` fixture (conftest.py): this module's copy of the tiny space of five real chairs
#: (procedural chairs where the real ones are not here)
SPACE = "chairs"


#: base URL -> the token of the server there (the API refuses requests without it)
TOKENS: dict[str, str] = {}


@pytest.fixture(scope="module")
def server(space):
    srv = make_server(space, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{srv.server_address[1]}"
    TOKENS[base] = srv.token
    yield base, srv
    srv.shutdown()
    srv.server_close()


def call(base, path, body=None, raw=None, headers=False):
    """(status, body), or (status, body, response headers) with ``headers``; with the token."""
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    req = urllib.request.Request(base + path, data=data,
                                 headers={"Content-Type": "application/json", TOKEN_HEADER: TOKENS[base]})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            out = r.status, r.read(), r.headers
    except urllib.error.HTTPError as e:
        out = e.code, e.read(), e.headers
    return out if headers else out[:2]


def test_session_follows_moves_and_switches_landmark(space):
    s = Session(space)
    v0 = s.vertices.clone()
    mid = space.positions[space.triangles[0]].mean(axis=0)
    st = s.move((space.positions[0] * 0.8 + mid * 0.2))
    assert st["landmark"] == 0 and (s.vertices - v0).abs().max() > 1e-4
    far = int(np.argmax(((space.positions - space.positions[0]) ** 2).sum(1)))
    st = s.move(space.positions[far])
    assert st["landmark"] == far and len(s.vertices) == space.meshes[far].n_vertices
    # at its own landmark a landmark's mesh is itself (the lead-in has zero length)
    np.testing.assert_allclose(s.vertices.numpy(), space.meshes[far].vertices, atol=1e-5)
    lo, hi = space.bounds
    st = s.move(hi + 0.5 * (hi - lo))  # outside the space, within reach: clamped into it
    assert np.isfinite(st["point"]).all() and space.fem.locate(np.array([st["point"]]))[0][0] >= 0
    with pytest.raises(InputError, match="far outside"):
        s.move([50.0, 50.0])


def test_keep_detail_toggle_recomputes_the_mesh_with_less_strain(space):
    """The explorer's detail toggle: the shown mesh at the same point is recomputed with the
    detail-preserving flow (less edge strain against the undeformed landmark mesh), and
    switched off it is the plain flow's again."""
    s = Session(space)
    mid = space.positions[space.triangles[0]].mean(axis=0)
    x1 = space.positions[0] * 0.6 + mid * 0.4
    k = s.move(x1)["landmark"]
    m = space.meshes[k]
    assert s.state()["preserve_detail"] is False
    s.set_detail(False)  # the plain flow, from the landmark by one lead-in
    plain = s.vertices.clone()
    st = s.set_detail(True)
    assert st["preserve_detail"] is True and st["landmark"] == k
    kept = s.vertices.clone()
    assert (kept - plain).abs().max() > 1e-4
    strain = lambda v: edge_strain(m.vertices, m.faces, v.numpy()).mean()  # noqa: E731
    assert strain(kept) < 0.7 * strain(plain)
    s.set_detail(False)  # off again: the plain flow's mesh at the same point
    np.testing.assert_allclose(s.vertices.numpy(), plain.numpy(), atol=1e-6)
    s.set_detail(True)
    s.move(x1 * 0.97 + space.positions[k] * 0.03)  # moves keep the setting (same cell: convex)
    assert s.state()["preserve_detail"] is True and strain(s.vertices) < 0.7 * strain(plain)


def _across(space):
    """(the neighbour l of landmark 0's nearest cell boundary, a point of 0's cell just short of
    that boundary on the segment to l)."""
    a = space.positions[0]
    _, l, d = Session(space).boundary(a)
    u = space.positions[l] - a
    x = a + u / np.linalg.norm(u) * 0.98 * d
    assert space.nearest_landmark(x[None])[0] == 0
    return l, x


def test_blend_band_cross_fades_the_switch(space):
    """With a blend band the neighbouring cell's mesh is shown as a ghost near the boundary,
    up to opacity 1/2 on it; crossing, the two trade places, so the shown mesh does not jump."""
    s = Session(space)
    assert s.state()["ghost"] is None and s.state()["blend"] == 0
    a = space.positions[0]
    _, l, _ = s.boundary(a)
    b = space.positions[l]
    path = [a + (b - a) * t for t in np.linspace(0, 1, 81)[1:]]
    ghost, shown = [], []
    s.set_blend(0.05)
    for x in path:
        st = s.move(x)
        g = st["ghost"]
        ghost.append(None if g is None else (g["landmark"], g["opacity"]))
        shown.append((st["landmark"], s.vertices.clone(), None if s.ghost is None else s.ghost["vertices"].clone()))
        if g is not None:
            assert len(s.shown_vertices()) == st["n_vertices"] + g["n_vertices"]
            assert 0 < g["opacity"] <= 0.5
    assert ghost[0] is None and ghost[-1] is None  # far from the boundary at both ends
    cross = next(i for i, (k, _, _) in enumerate(shown) if k == l)
    assert ghost[cross - 1][0] == l and ghost[cross][0] == 0  # the two meshes trade places
    assert ghost[cross - 1][1] > 0.35 and ghost[cross][1] > 0.35  # both near 1/2 at the boundary
    # the incoming mesh was already shown (as the ghost) and only moved on by one step
    before_ghost, after = shown[cross - 1][2], shown[cross][1]
    step = (shown[cross - 1][1] - shown[cross - 2][1]).norm(dim=1).mean()
    assert (after - before_ghost).norm(dim=1).mean() < 3 * step + 1e-6
    s.set_blend(0.0)
    assert s.state()["ghost"] is None and len(s.shown_vertices()) == len(s.vertices)
    with pytest.raises(ValueError, match="blend"):  # declared bounds (a request's width: checked at the socket)
        SessionConfig(blend=0.9)


def test_api_validates_everything(server, space):
    base, srv = server
    ws = Sock(srv)
    meta, v = ws.first
    assert meta["type"] == "state" and meta["session"] in srv.app.sessions
    assert v.shape == (space.meshes[0].n_vertices, 3)
    np.testing.assert_allclose(v, space.meshes[0].vertices, atol=1e-5)
    # every bad op is an error message on the socket, which stays open
    for name, args in [("move", {}), ("move", {"x": "a", "y": 0}), ("move", {"x": 1e9, "y": 0}),
                       ("move", {"x": True, "y": 0}), ("detail", {}), ("detail", {"on": "yes"}), ("detail", {"on": 1}),
                       ("blend", {}), ("blend", {"width": "wide"}), ("blend", {"width": -0.1}), ("blend", {"width": 0.9}),
                       ("blend", {"width": True}), ("reset", {"landmark": "nope"}), ("nope", {}),
                       ("deform", {"source": 0, "target": [0, 1, 2]})]:
        out = ws.op(name, **args)
        assert isinstance(out, dict) and out["type"] == "error" and out["error"], (name, args, out)
    ws.ws.send("{bad json")
    assert ws.recv()["type"] == "error"
    ws.ws.send(b"binary")
    assert ws.recv()["type"] == "error"
    meta, _ = ws.op("detail", on=False)
    assert meta["preserve_detail"] is False
    _, near = _across(space)
    assert ws.op("blend", width=0.1)[0]["blend"] == 0.1
    meta, v = ws.op("move", x=float(near[0]), y=float(near[1]))
    assert meta["ghost"] is not None and 0.4 < meta["ghost"]["opacity"] <= 0.5 and meta["landmark"] == 0
    assert len(v) == meta["n_vertices"] + meta["ghost"]["n_vertices"]  # the shown mesh, then the ghost
    assert ws.op("blend", width=0)[0]["blend"] == 0
    assert ws.op("reset", landmark=0)[0]["landmark"] == 0
    sid = ws.sid
    assert call(base, "/api/export/walk", {"points": [[0, 0]], "steps": 10})[0] == 400
    assert call(base, "/api/export/walk", {"points": [[0, 0], [9, 9]], "steps": 10})[0] == 400  # outside
    # only the page's own files are served
    for path in ("/../pyproject.toml", "/%2e%2e/%2e%2e/etc/passwd", "/static/../server.py", "/server.py",
                 "/vendor/../../session.py"):
        assert call(base, path)[0] == 404, path
    status, body = call(base, "/")
    assert status == 200 and b"shapespace explorer" in body
    assert call(base, "/vendor/three.module.js")[0] == 200
    # the page's own ES modules, served as JavaScript (a browser refuses a module otherwise)
    for path in ("/main.js", "/api.js", "/map.js", "/view3d.js", "/metrics.js"):
        status, _, h = call(base, path, headers=True)
        assert status == 200 and h["Content-Type"].startswith("text/javascript"), path
    assert b'type="module" src="/main.js"' in call(base, "/")[1]
    desc = json.loads(call(base, "/api/space")[1])
    assert desc["names"] == space.names and len(desc["fem"]["elements"]) == len(space.fem.elements)
    # one palette with the report's maps; the heat map is the stored energy density
    assert desc["colors"] == hex_colors(landmark_palette(len(space.names)))
    assert all(len(c) == 7 and c[0] == "#" for c in desc["colors"])
    np.testing.assert_allclose(desc["heat"]["phi"], np.log(np.maximum(space.energy_density()["phi"], 1e-30)),
                               atol=1e-3)
    # a deformation's frames come over the socket, then exports
    meta, frames = ws.op("deform", source=0, target=1)
    assert meta["frames"] == len(frames) == srv.app.config.frames + 1
    f0, fl = frames[0], frames[-1]
    np.testing.assert_allclose(f0, space.meshes[0].vertices, atol=1e-5)
    assert np.abs(fl - f0).max() > 1e-3
    status, obj, h = call(base, f"/api/export/mesh?session={sid}&format=obj", headers=True)
    m0 = space.meshes[0]  # the landmark's own OBJ (its faces as written) where it came from one
    own = m0.asset.files[m0.asset.main] if m0.asset is not None and m0.asset.suffix == ".obj" else None
    assert status == 200 and obj.count(b"\nf ") + obj.startswith(b"f ") == (
        own.count(b"\nf ") + own.startswith(b"f ") if own is not None else m0.n_faces)
    assert h["Content-Disposition"].startswith("attachment; filename=")
    status, glb = call(base, f"/api/export/mesh?session={sid}&format=glb")
    assert status == 200 and glb[:4] == b"glTF"
    assert call(base, f"/api/export/mesh?session={sid}&format=stl")[0] == 400
    status, z = call(base, "/api/export/walk", {"points": [space.positions[0].tolist(), space.positions[1].tolist()],
                                                 "steps": 6})
    assert status == 200 and z[:2] == b"PK"
    with zipfile.ZipFile(io.BytesIO(z)) as zf:
        names = zf.namelist()
        walk = json.loads(zf.read("walk.json"))
        last = zf.read("frame_0006.obj")
    assert [n for n in names if n.endswith(".obj")] == [f"frame_{t:04d}.obj" for t in range(7)]
    assert walk["format"] == "shapespace-walk" and walk["steps"] == 6
    np.testing.assert_allclose(walk["points"], space.positions[:2])
    # the walk ends in cell 1, its frames copies of that landmark's own file (its faces, as written)
    m1 = space.meshes[1]
    own = m1.asset.files[m1.asset.main] if m1.asset is not None else None
    want = own.count(b"\nf ") + own.startswith(b"f ") if own is not None else m1.n_faces
    assert last.count(b"\nf ") + last.startswith(b"f ") == want
    assert sum(ln.startswith(b"v ") for ln in last.splitlines()) == (m1.asset.n_vertices if own else m1.n_vertices)
    assert zf_glb(z)[:4] == b"glTF"  # and the walk as an animation
    assert call(base, "/api/export/walk", {"points": [[0, 0], [0, 0]], "steps": 6, "blend": 3})[0] == 400
    ws.close()


def test_export_video_renders_every_frame_of_the_walk(server, space, tmp_path):
    base, srv = server
    ends = [space.positions[0].tolist(), space.positions[1].tolist()]
    status, blob, h = call(base, "/api/export/video", {"points": ends, "steps": 8, "blend": 0.05}, headers=True)
    assert status == 200 and h["Content-Type"] == "video/mp4" and blob[4:8] == b"ftyp"
    assert "walk.mp4" in h["Content-Disposition"]
    (tmp_path / "walk.mp4").write_bytes(blob)
    assert read_video_info(tmp_path / "walk.mp4") == (9, 320, 320, 30.0)
    # the walk export's checks and cost limits, and a bound on the frames rendered
    assert call(base, "/api/export/video", {"points": [[0, 0]], "steps": 10})[0] == 400
    assert call(base, "/api/export/video", {"points": [[0, 0], [9, 9]], "steps": 10})[0] == 400  # outside
    status, body = call(base, "/api/export/video", {"points": ends, "steps": srv.limits.max_video_frames})
    assert status == 413 and "video too long" in json.loads(body)["error"]
    mid = space.positions[space.triangles[0]].mean(0).tolist()  # standing still far from a landmark
    status, body = call(base, "/api/export/video", {"points": [mid, mid], "steps": 10})
    assert status == 413 and "flow steps" in json.loads(body)["error"]


def zf_glb(z: bytes) -> bytes:
    with zipfile.ZipFile(io.BytesIO(z)) as zf:
        return zf.read("walk.glb")


def test_download_names_are_safe_headers():
    """A landmark's name goes into Content-Disposition as plain ASCII plus RFC 5987 UTF-8."""
    h = content_disposition('chaise "longue"\r\nX-Evil: 1 ü.obj')
    assert "\r" not in h and "\n" not in h and h.isascii()
    plain = h.split('filename="', 1)[1].split('"', 1)[0]
    assert plain == "chaise__longue___X-Evil__1__.obj"
    assert h.endswith("filename*=UTF-8''chaise%20%22longue%22%0D%0AX-Evil%3A%201%20%C3%BC.obj")
    assert content_disposition("walk.zip") == "attachment; filename=\"walk.zip\"; filename*=UTF-8''walk.zip"


def test_load_many_clients(server, space):
    """N clients x M moves over their sockets: no errors, latency stays bounded."""
    base, srv = server
    lo, hi = space.bounds
    rng = np.random.default_rng(0)

    def client(c):
        times = []
        with Sock(srv, landmark=c % len(space.names)) as ws:
            for _ in range(15):
                p = lo + rng.uniform(0.1, 0.9, 2) * (hi - lo)
                t = time.perf_counter()
                out = ws.op("move", x=float(p[0]), y=float(p[1]))
                times.append(time.perf_counter() - t)
                assert isinstance(out, tuple) and out[0]["type"] == "state", out
        return times

    with ThreadPoolExecutor(6) as ex:
        times = np.concatenate(list(ex.map(client, range(6))))
    assert len(times) == 90
    # no request starves: the slowest is within a generous factor of the median
    assert np.max(times) < 20 * np.median(times) + 1.0


def test_moves_queued_behind_one_collapse_and_a_move_stops_a_deformation(server, space):
    """Moves sent faster than they are computed: the ones overtaken are never computed (only
    the latest waiting one is), and a move sent while a deformation's frames are on their way
    stops them: the page gets no frames it would not show."""
    _, srv = server
    p = space.positions
    with Sock(srv) as ws:
        pts = [p[0] * (1 - t) + p[1] * t for t in np.linspace(0, 1, 40)]
        seqs = [ws.send("move", x=float(q[0]), y=float(q[1])) for q in pts]
        seen, skipped = [], []
        while not seen or seen[-1] != seqs[-1]:
            m = ws.recv()
            if isinstance(m, dict):  # an overtaken move: answered, not computed
                assert m["type"] == "cancelled" and m["op"] == "move", m
                skipped.append(m["seq"])
                continue
            seen.append(m[0]["seq"])
        assert seen == sorted(seen) and skipped and sorted(seen + skipped) == seqs  # every move answered once
        assert m[0]["point"] == pytest.approx(pts[-1].tolist(), abs=1e-6)  # ... and the latest is shown
        d = ws.send("deform", source=0, target=1)
        mv = ws.send("move", x=float(p[2, 0]), y=float(p[2, 1]))
        got = {"frame": 0}
        while True:
            m = ws.recv()
            if isinstance(m, tuple) and m[0]["seq"] == mv:
                break
            if isinstance(m, tuple) and m[0]["type"] == "frame":
                got["frame"] += 1
            elif isinstance(m, dict) and m["seq"] == d and m["type"] == "cancelled":
                got["cancelled"] = m
        assert "cancelled" in got and got["frame"] < srv.app.config.frames + 1, got


def test_a_reload_resumes_its_session_and_new_sessions_never_evict_a_live_one(space):
    srv = make_server(space, "127.0.0.1", 0, limits=Limits(max_sessions=3, max_sessions_per_client=3))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        a = Sock(srv)
        p = space.positions
        a.op("move", x=float(p[1, 0]), y=float(p[1, 1]))
        sid = a.sid
        a.close()  # the tab reloads: its session waits session_grace seconds
        time.sleep(0.3)
        a = Sock(srv, session=sid)
        assert a.sid == sid and a.first[0]["resumed"] and a.first[0]["landmark"] == 1
        others = [Sock(srv), Sock(srv)]
        with pytest.raises(ConnectionRefusedError, match="busy|sessions"):
            Sock(srv)  # full: refused, nobody's live session goes
        assert all(s.sid in srv.app.sessions for s in [a, *others])
        others[0].close()  # a closed tab's session makes room for the next one
        time.sleep(0.3)
        b = Sock(srv)
        assert others[0].sid not in srv.app.sessions and b.sid in srv.app.sessions and a.sid in srv.app.sessions
        for s in (a, others[1], b):
            s.close()
    finally:
        srv.shutdown()


def _zigzag(space, n=400):
    """A long walk inside the space: to and fro between the landmarks, pulled to their centroid."""
    p = space.positions
    return np.array([p[i % len(p)] * 0.7 + p.mean(0) * 0.3 for i in range(n)])


def test_an_export_stops_when_its_client_leaves_and_at_its_time_limit(space):
    """A walk export under the cost limits runs off the event loop: when its client goes away
    its work stops within a second (the next flow step or frame), and one that runs past the
    time limit is stopped and answered 503; meanwhile the server answers others."""
    srv = make_server(space, "127.0.0.1", 0, limits=Limits(heavy_time_limit=1.0))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        pts, L = _zigzag(space), srv.app.limits
        steps = next(n for n in range(2000, 10, -50) if (lambda c: c["vertices"] <= L.max_walk_vertices and c[
            "flow_steps"] <= L.max_walk_flow_steps and c["work"] <= L.max_walk_work)(srv.app.walk_cost(pts, n)))
        body = json.dumps({"points": pts.tolist(), "steps": steps}).encode()
        base = f"http://127.0.0.1:{srv.port}"
        TOKENS[base] = srv.token
        t = time.perf_counter()
        status, out = call(base, "/api/export/walk", raw=body)
        assert status == 503 and "limit" in json.loads(out)["error"] and time.perf_counter() - t < 4
        assert not srv.app.jobs
        srv.app.limits = replace(srv.app.limits, heavy_time_limit=600.0)
        head = (f"POST /api/export/walk HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n{TOKEN_HEADER}: {srv.token}\r\n"
                f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n").encode()
        c = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        c.sendall(head + body)
        end = time.perf_counter() + 20
        while not (srv.app.jobs and next(iter(srv.app.jobs)).progress > 0) and time.perf_counter() < end:
            time.sleep(0.02)
        assert srv.app.jobs, "the export did not start"
        assert call(base, "/api/health")[0] == 200  # the loop is free while it computes
        c.close()
        t = time.perf_counter()
        while srv.app.jobs and time.perf_counter() - t < 5:
            time.sleep(0.02)
        assert not srv.app.jobs and time.perf_counter() - t < 1.0
    finally:
        srv.shutdown()


@pytest.fixture()
def page(server, tmp_path):
    with chromium_page(1240, 760) as (pg, errors):
        open_explorer(pg, server[1])
        yield pg
        assert not errors, errors


def _screen(pg, p):
    pg.evaluate("window.scrollTo(0, 0)")  # clicking a control below may have scrolled the map away
    return map_to_page(pg, p)


def test_page_draws_and_shape_to_shape(page, space, tmp_path):
    pg = page
    # the map is drawn: Voronoi colors inside, and not blank
    pixels = pg.evaluate("(() => { const c = document.getElementById('map').getContext('2d');"
                         " const d = c.getImageData(0, 0, 560, 560).data; let n = 0;"
                         " for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && (d[i] < 250 || d[i + 1] < 250)) n++;"
                         " return n; })()")
    assert pixels > 0.2 * 560 * 560
    # ... in the landmark colors of /api/space (the report's palette)
    rgb = [[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in hex_colors(landmark_palette(len(space.names)))]
    in_palette = pg.evaluate("(rgb) => { const c = document.getElementById('map').getContext('2d');"
                             " const d = c.getImageData(0, 0, 560, 560).data, want = new Set(rgb.map(String)); let n = 0;"
                             " for (let i = 0; i < d.length; i += 4) if (want.has([d[i], d[i + 1], d[i + 2]].join(','))) n++;"
                             " return n; }", rgb)
    assert in_palette > 0.2 * 560 * 560
    assert pg.locator("#label").inner_text() == space.names[0]
    # the measurements are their own object, apart from the app state
    assert "vertexSum" not in state(pg) and "source" not in metrics(pg)
    # a landmark's thumbnail on hover, and a mesh download: requests the browser makes itself
    # (an <img>, a navigation) carry the token too
    pg.mouse.move(*_screen(pg, space.positions[3]))
    pg.wait_for_function("(() => { const t = document.getElementById('thumb');"
                         " return t.src.includes('/api/thumb/3.png') && t.complete && t.naturalWidth > 0; })()",
                         timeout=20000)
    with pg.expect_download(timeout=20000) as dl:
        pg.click("#expObj")
    assert dl.value.suggested_filename.endswith(".obj") and dl.value.failure() is None
    # keep detail: away from the landmark the mesh is recomputed with the detail-preserving flow
    mid = space.positions[space.triangles[0]].mean(axis=0)
    drag_map(pg, space.positions[0], mid, 7, _screen, upto=0.6)
    pg.wait_for_function("!shapespace.state().inflight", timeout=30000)
    plain = metrics(pg, "vertexSum")
    pg.click("#detail")
    pg.wait_for_function("shapespace.state().detail === true && !document.getElementById('detail').disabled",
                         timeout=30000)
    assert metrics(pg, "vertexSum") != plain and not metrics(pg, "errors")
    assert pg.locator("#label").inner_text() == space.names[state(pg, "landmark")]
    before = metrics(pg, "vertexSum")
    # click landmark 1 (source, blue), then landmark 2 (target, red): the deformation plays
    pg.mouse.click(*_screen(pg, space.positions[1]))
    pg.wait_for_function("shapespace.state().source === 1 && shapespace.metrics.shownLandmark === 1", timeout=20000)
    at_source = metrics(pg, "vertexSum")
    assert at_source != before
    pg.mouse.click(*_screen(pg, space.positions[2]))
    pg.wait_for_function("shapespace.state().frames > 0 && shapespace.metrics.playFps !== null", timeout=60000)
    assert metrics(pg, "vertexSum") != at_source  # the mesh moved
    assert state(pg, "target") == pytest.approx(space.positions[2].tolist())
    # the generator's points overlay the 3D view (red)
    pg.click("#cloud")
    pg.wait_for_function("shapespace.metrics.cloudPoints > 0", timeout=20000)
    assert metrics(pg, "cloudPoints") == space.clouds.shape[1]
    view = np.asarray(Image.open(io.BytesIO(pg.locator("#view").screenshot())).convert("RGB")).astype(int)
    assert ((view[..., 0] > 150) & (view[..., 1] < 120) & (view[..., 2] < 120)).sum() > 50
    pg.screenshot(path=str(tmp_path / "shape_to_shape.png"))


def test_drag_across_a_voronoi_boundary_switches_mesh(page, space, tmp_path):
    pg = page
    a = space.positions[0]
    far = int(np.argmax(((space.positions - a) ** 2).sum(1)))
    b = space.positions[far]
    drag_map(pg, a, b, 24, _screen)
    pg.wait_for_function(f"shapespace.state().landmark === {far} && !shapespace.state().inflight"
                         f" && shapespace.metrics.shownLandmark === {far}", timeout=30000)
    assert pg.locator("#label").inner_text() == space.names[far]
    assert len(state(pg, "trail")) > 2
    assert len(metrics(pg, "latencies")) > 0
    walk = json.loads(pg.locator("#walkJson").input_value())
    assert walk["format"] == "shapespace-walk" and len(walk["points"]) > 2
    pg.screenshot(path=str(tmp_path / "walk.png"))
    # the export menu's video entry posts the walk drawn, and downloads walk.mp4 (rendered here
    # with fewer steps than the page asks for, to keep the test short)
    sent = []

    def fewer_steps(route):
        sent.append(route.request.post_data_json)
        route.continue_(post_data=json.dumps({**sent[-1], "steps": 6}))

    pg.route("**/api/export/video*", fewer_steps)
    with pg.expect_download(timeout=60000) as dl:
        pg.click("#expVideo")
    assert dl.value.suggested_filename == "walk.mp4" and dl.value.failure() is None
    assert sent[0]["points"] == state(pg, "trail") and sent[0]["steps"] == walk["steps"]
    dl.value.save_as(tmp_path / "walk.mp4")

    assert read_video_info(tmp_path / "walk.mp4")[0] == 7


def test_page_says_when_the_server_is_gone(space, tmp_path):
    sync_playwright = _browser()
    srv = make_server(space, "127.0.0.1", 0)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    with sync_playwright() as p:
        b = launch(p)
        pg = b.new_page()
        # without the token in its address the page says what to open (its API is refused)
        pg.goto(f"http://127.0.0.1:{srv.port}/")
        pg.wait_for_selector("#banner:not(.hidden)", timeout=10000)
        assert "?token=" in pg.locator("#banner").inner_text() and not srv.app.sessions
        pg.goto(f"http://127.0.0.1:{srv.port}/?token=wrong")
        pg.wait_for_function("shapespace.metrics.errors.some((e) => e.includes('token'))", timeout=10000)
        assert not srv.app.sessions
        pg.close()
        pg = b.new_page()
        open_explorer(pg, srv)
        srv.shutdown()
        srv.server_close()
        pg.wait_for_selector("#banner:not(.hidden)", timeout=10000)
        assert "not reachable" in pg.locator("#banner").inner_text()
        assert any("not reachable" in e for e in metrics(pg, "errors"))
        b.close()


def test_explore_command_serves_on_loopback(space):
    """`shapespace explore SPACE --port 0` prints its URL on 127.0.0.1 with the launch's token
    (like Jupyter), serves the page, and answers the API only with that token."""
    proc = subprocess.Popen([sys.executable, "-m", "shapespace", "explore", str(space.path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/)\?token=([A-Za-z0-9_-]{40,})", line)
        assert m, line + proc.stderr.read()
        with urllib.request.urlopen(m.group(1) + "api/health?token=" + m.group(2), timeout=30) as r:
            assert json.loads(r.read())["ok"] is True
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(m.group(1) + "api/health", timeout=30)
        assert e.value.code == 403
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert "warning" not in err  # loopback: nothing to warn about
    bad = subprocess.run([sys.executable, "-m", "shapespace", "explore", str(space.path / "nope")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no manifest" in bad.stderr


def test_two_tabs_walk_independently(server, space):
    sync_playwright = _browser()
    with sync_playwright() as p:
        b = launch(p)
        tabs = [b.new_page(viewport={"width": 1240, "height": 760}) for _ in range(2)]
        for pg in tabs:
            open_explorer(pg, server[1])
        for k, pg in zip((1, 2), tabs):  # each tab picks its own source landmark
            pg.mouse.click(*map_to_page(pg, space.positions[k]))
        for k, pg in zip((1, 2), tabs):
            pg.wait_for_function(f"shapespace.metrics.shownLandmark === {k}", timeout=20000)
        sessions = [state(pg, "session") for pg in tabs]
        assert sessions[0] != sessions[1]
        assert [state(pg, "landmark") for pg in tabs] == [1, 2]
        b.close()


def test_switch_blend_in_the_page_and_the_walk_animation_plays_in_three(page, server, space):
    """The page's switch blend draws the neighbouring cell's mesh as a ghost near a boundary, and
    an exported walk.glb (with the blend) loads in three.js's own GLTFLoader as an animation."""
    pg = page
    l, near = _across(space)
    pg.select_option("#blend", "0.05")
    pg.wait_for_function("shapespace.state().blend === 0.05 && !document.getElementById('blend').disabled",
                         timeout=30000)
    a = space.positions[0]
    drag_map(pg, a, near, 11, _screen)
    pg.wait_for_function("!shapespace.state().inflight && shapespace.state().ghost !== null", timeout=30000)
    g = state(pg, "ghost")
    assert g["landmark"] == l and 0 < g["opacity"] <= 0.5
    assert metrics(pg, "ghostLandmark") == l and metrics(pg, "ghostOpacity") == pytest.approx(g["opacity"])
    assert space.names[l] in pg.locator("#label").inner_text()
    view = np.asarray(Image.open(io.BytesIO(pg.locator("#view").screenshot())).convert("RGB")).astype(int)
    assert (view.sum(-1) < 700).sum() > 500  # the meshes are drawn
    # the walk across the boundary as an animated GLB, the blend as two meshes with opacities
    base, _ = server
    status, z = call(base, "/api/export/walk", {"points": [a.tolist(), space.positions[l].tolist()],
                                                 "steps": 30, "blend": 0.05})
    assert status == 200
    glb = zf_glb(z)
    got = pg.evaluate("async (b64) => { const s = atob(b64), u = new Uint8Array(s.length);"
                      " for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);"
                      " return await shapespace.checkGltf(u.buffer); }", base64.b64encode(glb).decode())
    doc = read_glb_json(glb)
    runs = {m["primitives"][0]["attributes"]["POSITION"] for m in doc["meshes"]}
    assert got["meshes"] == len(doc["nodes"]) > len(runs) >= 2  # a node per run, more for the fades
    targets = sum(len(m["primitives"][0].get("targets", [])) for m in doc["meshes"])
    assert got["morphTargets"] == targets > 0
    n_weights = sum("targets" in m["primitives"][0] for m in doc["meshes"])
    assert len(got["clips"]) == 1 and got["clips"][0]["tracks"] == len(doc["nodes"]) + n_weights
    assert got["clips"][0]["duration"] == pytest.approx(31 / 30, abs=1e-3)  # 31 frames at 30 per second
    assert got["transparent"] > 0 and min(got["opacities"]) < 0.5 and max(got["opacities"]) == 1
    # it plays: at every sampled time some mesh is shown, its shape a blend of at most one frame's worth
    assert all(p["shown"] >= 1 and 0 <= p["influence"] <= 1 + 1e-6 for p in got["played"])
    assert max(p["influence"] for p in got["played"]) > 0.5


def _landmark_file(space, k: int, tmp_path) -> tuple[str, bytes]:
    """Landmark k's mesh as a file a user would drop: its own file's bytes (OBJ written from
    its file-frame vertices where it has no file)."""
    m = space.meshes[k]
    if m.source and os.path.isfile(m.source):
        return os.path.basename(m.source), open(m.source, "rb").read()
    return f"{m.name}.obj", mesh_bytes(m.original_vertices(), m.faces, "obj")


def test_locate_a_dropped_mesh_file(server, space, tmp_path):
    base, srv = server
    name, blob = _landmark_file(space, 2, tmp_path)
    status, body = call(base, "/api/locate", {"name": name, "data": base64.b64encode(blob).decode()})
    assert status == 200, body
    r = json.loads(body)
    assert r["location"]["landmark"] == 2 and r["location"]["inside"]
    assert len(r["mesh"]["vertices"]) == 3 * space.meshes[2].n_vertices  # oriented as the space's own
    np.testing.assert_allclose(np.reshape(r["mesh"]["vertices"], (-1, 3)), space.meshes[2].vertices, atol=1e-4)
    good = base64.b64encode(blob).decode()
    for body, code, says in [({"name": "a.obj"}, 400, "base64"),
                             ({"name": "../a.obj", "data": good}, 400, "name"),
                             ({"name": "a.exe", "data": good}, 415, "not a mesh file"),
                             ({"name": "a.obj", "data": "@@@"}, 400, "not valid base64"),
                             ({"name": "a.obj", "data": base64.b64encode(b"v 0 0 0\nf 1 1 1\n").decode()}, 400,
                              "a.obj:"),
                             ({"name": "b.obj", "data": ""}, 413, "1 to")]:
        status, out = call(base, "/api/locate", body)
        assert status == code and says in json.loads(out)["error"], (body.get("name"), status, out)
    # the body's size is refused from its declared length, before it is read
    big = {"name": "a.obj", "data": "A" * (srv.limits.max_upload * 4 // 3 + 8192)}
    assert call(base, "/api/locate", big)[0] == 413
    assert call(base, "/api/move", {"session": "x", "x": 0, "y": 0, "pad": "A" * (2 << 20)})[0] == 413


def test_page_locates_a_mesh_file_and_shows_it_beside(page, space, tmp_path):
    pg = page
    name, blob = _landmark_file(space, 3, tmp_path)
    f = tmp_path / name
    f.write_bytes(blob)
    pg.set_input_files("#locateFile", str(f))
    pg.wait_for_function("shapespace.metrics.compareVertices > 0", timeout=60000)
    loc = state(pg, "located")
    assert loc["landmark"] == 3 and loc["inside"] and state(pg, "landmark") == 3
    assert metrics(pg, "compareVertices") == space.meshes[3].n_vertices and not metrics(pg, "errors")
    assert name in pg.locator("#status").inner_text()
    pixels = pg.evaluate("(p) => { const c = document.getElementById('map').getContext('2d');"
                         " const d = c.getImageData(p[0] - 12, p[1] - 12, 25, 25).data; let n = 0;"
                         " for (let i = 0; i < d.length; i += 4) if (d[i] > 220 && d[i + 1] > 130 && d[i + 1] < 180"
                         " && d[i + 2] < 60) n++; return n; }",
                         pg.evaluate("(p) => { const r = document.getElementById('map').getBoundingClientRect();"
                                     " const [x, y] = shapespace.mapToClient(p);"
                                     " const c = document.getElementById('map');"
                                     " return [Math.round((x - r.left) * c.width / r.width),"
                                     " Math.round((y - r.top) * c.height / r.height)]; }", loc["point"]))
    assert pixels > 30  # the orange ring round the point where it sits
    pg.screenshot(path=str(tmp_path / "locate.png"))
    pg.locator("#view").screenshot(path=str(tmp_path / "locate_view.png"))


#: the boxes (viewport CSS pixels) of the two canvases, the sizes of their pixels, the page's
#: scroll extent, once both canvases' pixels follow their displayed size
LAYOUT = """() => {
  const m = document.getElementById('map'), v = document.querySelector('#view canvas');
  const box = (e) => { const {left, top, right, bottom, width, height} = e.getBoundingClientRect();
                       return {left, top, right, bottom, width, height}; };
  return {map: box(m), view: box(v), mapPixels: [m.width, m.height], viewPixels: [v.width, v.height],
          scroll: [document.documentElement.scrollWidth, window.scrollX, window.scrollY]};
}"""
SETTLED = """() => {
  const m = document.getElementById('map'), v = document.querySelector('#view canvas');
  return m.width === m.clientWidth && m.height === m.clientHeight
      && v.width === v.parentElement.clientWidth && v.height === v.parentElement.clientHeight;
}"""


def test_layout_map_and_mesh_side_by_side_on_laptop_screens(page, space, tmp_path):
    """Issue 38: from 1024 px wide both canvases are side by side (the 3D view right of the
    map), at least 360 px each way, and wholly inside the window without scrolling; narrow or
    portrait windows stack them. After every resize the canvases' pixels follow their size and
    the map's pointer mapping still hits: hovering a landmark shows its thumbnail, and a drag of
    the point ends where the pointer let go."""
    pg = page
    mid = space.positions[space.triangles[0]].mean(axis=0)
    sizes = [(1024, 640), (1280, 720), (1366, 768), (1920, 1080), (600, 900)]
    for i, (w, h) in enumerate(sizes):
        pg.set_viewport_size({"width": w, "height": h})
        pg.wait_for_function(f"window.innerWidth === {w} && ({SETTLED})()", timeout=10000)
        lay = pg.evaluate(LAYOUT)
        m, v = lay["map"], lay["view"]
        assert lay["scroll"] == [w, 0, 0], (w, h, lay)  # no sideways scroll, nothing scrolled
        for name, b in (("map", m), ("view", v)):
            assert b["width"] >= 360 and b["height"] >= 360, (w, h, name, b)
        # the pixels are the displayed size (no stretched drawing)
        assert lay["mapPixels"] == [round(m["width"]), round(m["height"])], (w, h, lay)
        assert lay["viewPixels"] == [round(v["width"]), round(v["height"])], (w, h, lay)
        if w >= 1024 and w > h:
            for name, b in (("map", m), ("view", v)):
                assert b["left"] >= 0 and b["top"] >= 0 and b["right"] <= w and b["bottom"] <= h, (w, h, name, b)
            assert v["left"] >= m["right"] and abs(v["top"] - m["top"]) < 1, (w, h, lay)  # side by side
        else:  # stacked: the 3D view under the map, each the window's width at most
            assert v["top"] >= m["bottom"] and max(m["right"], v["right"]) <= w, (w, h, lay)
            assert m["left"] >= 0 and m["top"] >= 0 and m["bottom"] <= h, (w, h, lay)
        # the map's pointer mapping at this size: hover a landmark, its thumbnail shows
        k = 1 + i % (len(space.names) - 1)
        pg.mouse.move(*map_to_page(pg, space.positions[k]))
        pg.wait_for_function(f"document.getElementById('thumb').src.includes('/api/thumb/{k}.png')"
                             " && !document.getElementById('thumb').classList.contains('hidden')", timeout=10000)
        pg.screenshot(path=str(tmp_path / f"layout_{w}x{h}.png"))
        # the 3D view is drawn at this size (not blank)
        shot = np.asarray(Image.open(io.BytesIO(pg.locator("#view canvas").screenshot())).convert("RGB")).astype(int)
        assert abs(shot.shape[0] - v["height"]) <= 1 and abs(shot.shape[1] - v["width"]) <= 1
        assert (shot.sum(-1) < 600).sum() > 500
        pg.evaluate("window.scrollTo(0, 0)")  # the element's screenshot may have scrolled to it
    # a drag of the point after all the resizes ends where the pointer let go
    pg.set_viewport_size({"width": 1366, "height": 768})
    pg.wait_for_function(f"window.innerWidth === 1366 && ({SETTLED})()", timeout=10000)
    a, q = np.asarray(state(pg, "point")), space.positions[0] * 0.5 + mid * 0.5
    drag_map(pg, a, q, 5)
    pg.wait_for_function("!shapespace.state().inflight", timeout=30000)
    end = np.asarray(map_to_page(pg, state(pg, "point")))
    assert np.abs(end - np.asarray(map_to_page(pg, q))).max() < 1.5, (end, map_to_page(pg, q))
