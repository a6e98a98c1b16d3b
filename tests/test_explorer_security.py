"""The explorer trusts no page: Host, Origin and token checks, every resource bound, safe
response headers, and property-based fuzzing of the server's message parsing (Hypothesis).

Runs on the stored 5-landmark box space of tests/data (8 vertices a mesh): seconds, no build.
"""

from __future__ import annotations

import base64
import http.client
import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import replace
from urllib.parse import quote

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shapespace.explorer.app import Limits
from shapespace.explorer.guard import TOKEN_HEADER, ApiError, check_header, content_disposition, parse_json_body
from shapespace.explorer.server import make_server
from shapespace.space import Space
from shapespace.testing.gltf import chain_glb
from shapespace.testing.session_socket import Sock

#: the ``space`` fixture (conftest.py): this module's copy of the stored box space
SPACE = "boxes"


@contextmanager
def serving(space, host="127.0.0.1", **limits):
    srv = make_server(space, host, 0, limits=Limits(**limits))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield srv
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.fixture(scope="module")
def srv(space):
    with serving(space) as s:
        yield s


def request(srv, method, path, body=None, headers=None, token=True, source=None, timeout=20):
    """(status, headers, body) of one request over http.client (``headers`` may set Host)."""
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=timeout,
                                      source_address=(source, 0) if source else None)
    h = {"Content-Type": "application/json"}
    if token:
        h[TOKEN_HEADER] = srv.token
    h.update(headers or {})
    if isinstance(body, (dict, list)):
        body = json.dumps(body).encode()
    try:
        conn.request(method, path, body=body, headers=h)
        r = conn.getresponse()
        return r.status, r.headers, r.read()
    finally:
        conn.close()


def raw(srv, data: bytes, timeout=20, source=None) -> tuple[int, bytes, bytes]:
    """(status, head, body) of raw request bytes: the whole answer, read to its end."""
    with socket.create_connection(("127.0.0.1", srv.port), timeout=timeout,
                                  source_address=(source, 0) if source else None) as s:
        s.sendall(data)
        out = b""
        while chunk := s.recv(1 << 16):
            out += chunk
    head, _, body = out.partition(b"\r\n\r\n")
    return int(head.split()[1]), head, body


def host(srv) -> str:
    return f"127.0.0.1:{srv.port}"


def is_error(status, body, code=None) -> bool:
    """A JSON {"error": ...} with a 4xx status (``code`` if given)."""
    ok = 400 <= status < 500 if code is None else status == code
    return ok and isinstance(json.loads(body).get("error"), str)


def new_session(srv, source=None, landmark=0) -> Sock:
    """A session, open as long as its socket (``.sid``, ``.close()``)."""
    return Sock(srv, landmark=landmark, source=source)


def known(srv, s) -> bool:
    return (s.sid if isinstance(s, Sock) else s) in srv.app.sessions


def walk_body(space, **extra) -> dict:
    return {"points": space.positions[:2].tolist(), "steps": 2, **extra}


# -- who may talk to it --------------------------------------------------------------------------


def test_foreign_host_is_refused(srv):
    """DNS rebinding: a page of evil.example whose name now points at 127.0.0.1 sends its own
    name as Host; only the addresses the server listens on are answered."""
    port = srv.port
    for h in (f"127.0.0.1:{port}", f"localhost:{port}", f"LocalHost:{port}", f"[::1]:{port}"):
        assert request(srv, "GET", "/api/space", headers={"Host": h})[0] == 200, h
    for h in (f"evil.example:{port}", f"127.0.0.1.nip.io:{port}", f"localhost.evil.example:{port}",
              f"127.0.0.1:{port + 1}", "127.0.0.1", f"10.0.0.1:{port}", f"127.0.0.1:{port}@evil.example",
              f"[::2]:{port}", "", "localhost:80"):
        for path in ("/api/space", "/"):
            status, _, body = request(srv, "GET", path, headers={"Host": h})
            assert is_error(status, body, 403), (h, path, status)
    # no Host at all, or two of them
    assert is_error(*raw(srv, b"GET / HTTP/1.0\r\n\r\n")[::2], 403)
    two = f"GET /api/space HTTP/1.0\r\nHost: {host(srv)}\r\nHost: evil.example\r\n{TOKEN_HEADER}: {srv.token}\r\n\r\n"
    assert is_error(*raw(srv, two.encode())[::2])  # h11 refuses it (400) before the Host check could (403)


def test_cross_origin_requests_are_refused(srv, space):
    """Another site's page may send requests (no CORS needed for a 'simple' POST) or open a
    WebSocket (browsers apply no same-origin rule to them): refused, and nothing changes."""
    port = srv.port
    before = len(srv.app.sessions)
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{port + 1}", f"https://127.0.0.1:{port}",
                   f"http://localhost:{port}", f"http://127.0.0.1:{port}.evil.example"):
        status, _, body = request(srv, "POST", "/api/export/walk", walk_body(space), headers={"Origin": origin})
        assert is_error(status, body, 403), origin
        status, _, body = request(srv, "GET", "/api/space", headers={"Origin": origin})
        assert is_error(status, body, 403), origin
        with pytest.raises(Exception, match="403"):
            Sock(srv, origin=origin)
    for site in ("cross-site", "same-site"):
        status, _, body = request(srv, "POST", "/api/export/walk", walk_body(space), headers={"Sec-Fetch-Site": site})
        assert is_error(status, body, 403), site
    for method in ("PUT", "DELETE", "PATCH", "OPTIONS"):
        status, _, body = request(srv, method, "/api/export/walk", b"{}", headers={"Origin": "http://evil.example"})
        assert is_error(status, body, 403), method
        assert is_error(*request(srv, method, "/api/export/walk", b"{}")[::2], 405), method
    assert len(srv.app.sessions) == before
    # the page's own origin is fine
    status, _, _ = request(srv, "POST", "/api/export/walk", walk_body(space),
                           headers={"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"})
    assert status == 200
    with Sock(srv) as ws:
        assert len(srv.app.sessions) == before + 1 and ws.sid in srv.app.sessions


def test_every_api_route_needs_the_token(srv, space):
    ws = new_session(srv)
    sid = ws.sid
    p = space.positions
    gets = ["/api/space", "/api/faces/0", "/api/thumb/0.png", "/api/cloud?x=0&y=0", "/api/health",
            f"/api/export/mesh?session={sid}&format=obj", "/api/nope"]
    posts = [("/api/export/walk", {"points": p[:2].tolist(), "steps": 4}),
             ("/api/export/video", {"points": p[:2].tolist(), "steps": 2}), ("/api/nope", {})]
    wrong = [{}, {TOKEN_HEADER: ""}, {TOKEN_HEADER: srv.token + "x"}, {TOKEN_HEADER: srv.token[:-1]},
             {TOKEN_HEADER: srv.token.upper()}, {"Cookie": f"token={srv.token}"}]
    sessions = len(srv.app.sessions)
    for path in gets:
        for h in wrong:
            status, _, body = request(srv, "GET", path, headers=h, token=False)
            assert is_error(status, body, 403), (path, h)
        sep = "&" if "?" in path else "?"
        status, _, body = request(srv, "GET", f"{path}{sep}token=nope", token=False)
        assert is_error(status, body, 403), path
        status, _, _ = request(srv, "GET", f"{path}{sep}token={quote(srv.token)}", token=False)
        assert status == (404 if path == "/api/nope" else 200), path
    for path, body in posts:
        for h in wrong:
            status, _, out = request(srv, "POST", path, body, headers=h, token=False)
            assert is_error(status, out, 403), (path, h)
    for token in ("", "nope", srv.token + "x"):  # the session's socket too
        with pytest.raises(Exception, match="403"):
            Sock(srv, token=token)
    assert len(srv.app.sessions) == sessions and known(srv, sid)  # nothing happened
    for path, body in posts:
        assert request(srv, "POST", path, body)[0] == (404 if path == "/api/nope" else 200), path
    ws.close()
    # the page and its modules need no token (they hold no data); the token is per launch
    for path in ("/", "/main.js", "/api.js", "/vendor/three.module.js"):
        assert request(srv, "GET", path, token=False)[0] == 200, path
    assert srv.url == f"http://127.0.0.1:{srv.port}/?token={srv.token}" and len(srv.token) >= 40
    with serving(space) as other:
        assert other.token != srv.token


def test_non_loopback_binding_warns(space):
    with serving(space, host="0.0.0.0") as s:
        assert "no authentication beyond the token" in s.warning
        assert s.url.startswith(f"http://127.0.0.1:{s.port}/?token=")
        # reachable by the machine's addresses; still no foreign name
        assert s.host_ok(f"192.168.1.20:{s.port}") and s.host_ok(f"[fe80::1]:{s.port}")
        assert not s.host_ok(f"evil.example:{s.port}") and not s.host_ok(f"192.168.1.20:{s.port + 1}")
        assert request(s, "GET", "/api/space")[0] == 200
    with serving(space) as s:
        assert s.warning is None


def test_explore_command_prints_the_token_and_warns_off_loopback(space):
    proc = subprocess.Popen([sys.executable, "-m", "shapespace", "explore", str(space.path), "--host", "0.0.0.0",
                             "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/\?token=([A-Za-z0-9_-]{40,})", line)
        assert m, line + proc.stderr.read()
        warning = proc.stderr.readline()
        assert warning.startswith("shapespace: warning: ") and "no authentication beyond the token" in warning
        conn = http.client.HTTPConnection("127.0.0.1", int(m.group(1)), timeout=30)
        conn.request("GET", "/api/health", headers={TOKEN_HEADER: m.group(2)})
        assert conn.getresponse().status == 200
        conn.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


_STUCK = """
import sys, time
import shapespace.explorer.web as web
web.load_mesh = lambda *a, **k: time.sleep(60)  # a load no Job can stop (a C library's loop)
from shapespace.__main__ import main
sys.exit(main())
"""


def test_ctrl_c_stops_the_server_while_work_that_cannot_be_cancelled_runs(space):
    """Heavy slots busy with calls that cannot be stopped: Ctrl-C answers them (503), prints one
    line and ends the process within a second or two (no traceback, no wait for the threads)."""
    proc = subprocess.Popen([sys.executable, "-c", _STUCK, "explore", str(space.path), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        m = re.search(r"http://127\.0\.0\.1:(\d+)/\?token=([A-Za-z0-9_-]{40,})", proc.stdout.readline())
        assert m
        fake = type("S", (), {"port": int(m.group(1)), "token": m.group(2)})
        answers: list[int] = []
        body = {"name": "x.obj", "data": "diAwIDAgMAo="}
        threads = [threading.Thread(target=lambda: answers.append(request(fake, "POST", "/api/locate", body)[0]))
                   for _ in range(2)]
        for t in threads:
            t.start()
        time.sleep(1.5)  # both loads are running in their slots
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=30)
        took = time.monotonic() - t0
        for t in threads:
            t.join(timeout=10)
        err = proc.stderr.read()
        assert rc == 130 and err == "shapespace: interrupted\n", err
        assert took < 3.0, took
        assert answers == [503, 503]
    finally:
        proc.kill()
        proc.wait()


def test_a_mesh_file_slow_by_construction_is_refused_at_once(srv):
    """A 160 KB GLB whose 5000 nodes form a chain (the scene reader takes minutes over it) is
    refused before it is read, a 400 in well under a second; a heavy slot is never held."""
    blob = chain_glb(5000)
    t0 = time.monotonic()
    status, _, body = request(srv, "POST", "/api/locate", {"name": "chain.glb", "data": base64.b64encode(blob).decode()})
    assert is_error(status, body, 400) and "nest" in json.loads(body)["error"], body
    assert time.monotonic() - t0 < 2.0


# -- bounded resources ---------------------------------------------------------------------------


def test_request_bodies_are_bounded_before_reading(space):
    with serving(space, max_body=1000) as s:
        h = f"Host: {host(s)}\r\n{TOKEN_HEADER}: {s.token}\r\nContent-Type: application/json\r\n"
        t = time.perf_counter()
        status, _, body = raw(s, f"POST /api/export/walk HTTP/1.0\r\n{h}Content-Length: 1000000000\r\n\r\n".encode())
        assert is_error(status, body, 413) and time.perf_counter() - t < 5  # answered without the body
        # a body that is really sent still gets its answer (the server discards it, no reset)
        status, _, body = request(s, "POST", "/api/export/walk", b"{" + b" " * 5000 + b"}")
        assert is_error(status, body, 413)
        chunked = f"POST /api/export/walk HTTP/1.1\r\n{h}Transfer-Encoding: chunked\r\n\r\n2\r\n{{}}\r\n0\r\n\r\n"
        assert is_error(*raw(s, chunked.encode())[::2], 411)
        assert is_error(*raw(s, f"POST /api/export/walk HTTP/1.0\r\n{h}\r\n".encode())[::2], 411)
        for cl in (b"abc", b"-1", b"+2", b"\xd9\xa5", b"2\r\nContent-Length: 3", b"1e3"):
            data = f"POST /api/export/walk HTTP/1.0\r\n{h}".encode() + b"Content-Length: " + cl + b"\r\n\r\n{}"
            assert is_error(*raw(s, data)[::2], 400), cl
        status, _, body = request(s, "POST", "/api/export/walk", b"{}", headers={"Content-Type": "text/plain"})
        assert is_error(status, body, 415)
        good = json.dumps(walk_body(space, pad="x" * 800)).encode()
        assert len(good) < 1000 and request(s, "POST", "/api/export/walk", good)[0] == 200


def test_deeply_nested_json_is_a_400(srv):
    for body in (b"[" * 100_000 + b"]" * 100_000, b'{"a":' * 50_000 + b"1" + b"}" * 50_000,
                 b'{"points": ' + b"[" * 5000 + b"]" * 5000 + b', "steps": 3}'):
        for path in ("/api/export/walk", "/api/export/video", "/api/locate"):
            status, _, out = request(srv, "POST", path, body)
            assert is_error(status, out, 400), (path, out)
    with new_session(srv) as ws:  # the socket's messages go through the same parser
        for body in (b'{"x": NaN, "y": 0}', b'{"x": Infinity, "y": 0}', b'{"x": 1e999, "y": 0}',
                     b'{"x": ' + b"9" * 400 + b', "y": 0}', b'{"x": ' + b"9" * 5000 + b', "y": 0}',
                     b"[" * 20_000 + b"]" * 20_000):
            ws.ws.send(body.replace(b"{", b'{"op": "move", "seq": 7, ', 1).decode())
            out = ws.recv()
            assert isinstance(out, dict) and out["type"] == "error", body[:30]
        assert ws.op("move", x=0.0, y=0.0)[0]["type"] == "state"  # and the socket is still open
    with pytest.raises(ApiError) as e:
        parse_json_body(b"[" * 10_000)
    assert e.value.status == 400


def test_idle_and_slow_connections_are_cut_and_cost_nobody_else(space):
    """Silent connections (any local process can open them) neither deny service nor pin a
    thread: while hundreds are held, requests and a session's moves are answered at once; the
    server cuts each silent one after ``read_timeout``, a trickling sender at ``request_deadline``,
    a body that stops half way gets a 408; past ``max_connections`` a connection gets 503."""
    with serving(space, read_timeout=1.0, request_deadline=2.0, max_connections=300) as s:
        ws = new_session(s)
        for _ in range(3):  # the worker threads of moves exist
            ws.op("move", x=0.0, y=0.0)
        threads = threading.active_count()
        idle = [socket.create_connection(("127.0.0.1", s.port), timeout=5) for _ in range(250)]
        time.sleep(0.2)
        t = time.perf_counter()
        for _ in range(5):
            assert request(s, "GET", "/api/space")[0] == 200
            assert ws.op("move", x=0.0, y=0.0)[0]["type"] == "state"
        assert time.perf_counter() - t < 3
        assert threading.active_count() <= threads + 1  # no thread per connection
        t = time.perf_counter()
        for c in idle:  # the silent connections are closed by the server
            assert c.recv(4096) == b""
            c.close()
        assert time.perf_counter() - t < 3
        # past max_connections: 503 (nobody else's connections are dropped for it)
        more = [socket.create_connection(("127.0.0.1", s.port), timeout=5) for _ in range(300)]
        status, _, body = request(s, "GET", "/api/space")
        assert status == 503  # uvicorn's own refusal (plain text)
        for c in more:
            c.close()
        ws.close()
        time.sleep(0.3)
        assert request(s, "GET", "/api/space")[0] == 200
        # a body that stops half way: 408, not a thread pinned
        h = f"Host: {host(s)}\r\n{TOKEN_HEADER}: {s.token}\r\nContent-Type: application/json\r\n"
        with socket.create_connection(("127.0.0.1", s.port), timeout=5) as c:
            c.sendall(f"POST /api/export/walk HTTP/1.0\r\n{h}Content-Length: 100\r\n\r\n{{\"poi".encode())
            t = time.perf_counter()
            out = c.recv(4096)
            assert out.startswith(b"HTTP/1.1 408") and time.perf_counter() - t < 3, out
        # a sender that trickles headers, each byte within the read timeout, is cut at the deadline
        with socket.create_connection(("127.0.0.1", s.port), timeout=5) as c:
            t = time.perf_counter()
            c.sendall(b"GET /api/space HTTP/1.0\r\n")
            while time.perf_counter() - t < 6 and not select.select([c], [], [], 0.2)[0]:
                c.sendall(b"X-a: b\r\n")
            assert 1.5 < time.perf_counter() - t < 4.5
        assert request(s, "GET", "/api/space")[0] == 200


def test_strangers_cannot_evict_a_users_sessions(space):
    """At most max_sessions, max_sessions_per_client of them one client's; a live session (its
    socket open) is never evicted: past the bounds a new one is refused. A closed tab's session
    waits ``session_grace`` seconds for a reload, and makes room for others meanwhile."""
    with serving(space, max_sessions=4, max_sessions_per_client=2) as s:
        a = [new_session(s), new_session(s)]  # the user (127.0.0.1)
        b = [new_session(s, "127.0.0.2"), new_session(s, "127.0.0.2")]  # a stranger fills the rest
        with pytest.raises(ConnectionRefusedError, match="open sessions"):
            new_session(s, "127.0.0.2")  # ... and goes on: refused, its own stay
        with pytest.raises(ConnectionRefusedError, match="busy"):
            new_session(s, "127.0.0.3")
        assert all(known(s, x) for x in a + b) and len(s.app.sessions) == 4
        b[0].close()  # a closed tab: its session goes for the next one that needs the room
        time.sleep(0.3)
        c = new_session(s, "127.0.0.3")
        assert known(s, c) and not known(s, b[0]) and all(known(s, x) for x in a) and len(s.app.sessions) == 4
        # past its grace a detached session is gone anyway
        s.app.limits = s.app.registry.limits = replace(s.app.limits, session_grace=0.0)
        c.close()
        time.sleep(0.3)
        assert request(s, "GET", "/api/health")[0] == 200
        s.app.registry.get(a[0].sid)  # (the registry expires on use)
        assert not known(s, c) and len(s.app.sessions) == 3
        for x in a + b[1:]:
            x.close()


def test_idle_sockets_from_other_addresses_cannot_keep_the_page_out(space):
    """Sockets opened from other addresses and left idle (they answer pings, send nothing) hold
    every session slot: within ``session_idle`` a new page is refused, after it the longest idle
    session is closed for the page (told why), and a session in use is kept."""
    with serving(space, max_sessions=3, max_sessions_per_client=3, session_idle=1.0) as s:
        idle = [new_session(s, f"127.0.0.{i}") for i in (2, 3, 4)]
        with pytest.raises(ConnectionRefusedError, match="busy"):
            new_session(s)  # none idle for long yet: a live session is never evicted
        time.sleep(1.3)
        p = space.positions
        assert idle[2].op("move", x=float(p[1, 0]), y=float(p[1, 1]))[0]["type"] == "state"  # in use again
        page = new_session(s)  # the user's page gets in: the longest idle session made room
        assert known(s, page) and not known(s, idle[0]) and known(s, idle[1]) and known(s, idle[2])
        told = idle[0].recv()
        assert told["type"] == "error" and "idle" in told["error"]
        second = new_session(s)  # the other idle one goes too, the one in use stays
        assert not known(s, idle[1]) and known(s, idle[2]) and known(s, second)
        with pytest.raises(ConnectionRefusedError, match="busy"):
            new_session(s)
        for x in (page, second, *idle):
            x.close()


def test_session_memory_is_bounded(space):
    with serving(space) as s:
        one = s.app.registry.session_bytes  # a session's most: vertices, a ghost, centers
        v = max(m.n_vertices for m in space.meshes)
        s.app.limits = s.app.registry.limits = replace(s.app.limits, session_memory=3 * one + 20 * v * 12,
                                                       deform_memory=11 * v * 12)
        a = [new_session(s) for _ in range(3)]
        # a deformation keeps as many frames as deform_memory allows (fewer than configured)
        meta, frames = a[0].op("deform", source=0, target=1)
        assert meta["frames"] == len(frames) == 11 < s.app.config.frames + 1
        assert s.app.registry.memory() <= s.app.limits.session_memory
        assert s.app.sessions[a[0].sid].session.nbytes() <= one + 11 * v * 12
        # full of live sessions: a new one is refused
        with pytest.raises(ConnectionRefusedError, match="busy"):
            new_session(s, "127.0.0.2")
        a[0].close()  # ... until a tab closes: its session (and its frames) makes room
        time.sleep(0.3)
        a.append(new_session(s))
        assert not known(s, a[0]) and all(known(s, x) for x in a[1:])
        assert s.app.registry.memory() <= s.app.limits.session_memory
        # frames that do not fit beside the other live sessions: refused, nobody evicted
        s.app.limits = s.app.registry.limits = replace(s.app.limits, session_memory=3 * one + 5 * v * 12)
        out = a[3].op("deform", source=0, target=1)
        assert isinstance(out, dict) and out["type"] == "error" and "busy" in out["error"]
        assert all(known(s, x) for x in a[1:])
        s.app.limits = s.app.registry.limits = replace(s.app.limits, deform_memory=v * 12)  # not even two frames
        out = a[3].op("deform", source=0, target=1)
        assert out["type"] == "error" and "too large" in out["error"]
        for x in a[1:]:
            x.close()


def test_walk_exports_and_heavy_work_are_bounded(srv, space):
    p = space.positions
    ok = request(srv, "POST", "/api/export/walk", {"points": p[:2].tolist(), "steps": 20})
    assert ok[0] == 200 and ok[2][:2] == b"PK"
    for body in ({"points": p[:2].tolist(), "steps": 2001}, {"points": [p[0].tolist()] * 10_001, "steps": 3}):
        assert is_error(*request(srv, "POST", "/api/export/walk", body)[::2], 400)
    # a walk standing still far from its landmark has lead-ins of ~diameter/1e-6 flow steps
    mid = p[space.triangles[0]].mean(0).tolist()
    t = time.perf_counter()
    status, _, body = request(srv, "POST", "/api/export/walk", {"points": [mid, mid], "steps": 10})
    assert is_error(status, body, 413) and "flow steps" in json.loads(body)["error"]
    assert time.perf_counter() - t < 5
    # frames x vertices written
    c = srv.app.walk_cost(np.array(p[:2]), 200)
    assert c["vertices"] >= 201 * min(m.n_vertices for m in space.meshes)
    with serving(space, max_walk_vertices=c["vertices"] - 1) as s:
        status, _, body = request(s, "POST", "/api/export/walk", {"points": p[:2].tolist(), "steps": 200})
        assert is_error(status, body, 413)
        assert request(s, "POST", "/api/export/walk", {"points": p[:2].tolist(), "steps": 100})[0] == 200
    # deformations and exports at once: beyond max_heavy, 503 (on the socket: an error)
    ws = new_session(srv)
    held = [srv.app.heavy.acquire(blocking=False) for _ in range(srv.app.limits.max_heavy)]
    try:
        assert all(held)
        out = ws.op("deform", source=0, target=1)
        assert out["type"] == "error" and "busy" in out["error"]
        for method, path, body in (("POST", "/api/export/walk", {"points": p[:2].tolist(), "steps": 4}),
                                   ("GET", f"/api/export/mesh?session={ws.sid}", None)):
            assert is_error(*request(srv, method, path, body)[::2], 503), path
    finally:
        for _ in held:
            srv.app.heavy.release()
    assert ws.op("deform", source=0, target=1)[0]["type"] == "deform"
    ws.close()


# -- safe response headers -----------------------------------------------------------------------


def test_landmark_names_cannot_break_headers(space, tmp_path):
    sp = Space.load(space.path)
    sp.names = ["evil\r\nSet-Cookie: owned=1\r\n\r\n<html>", "chaise ü “longue”", "\x00\x7f\u2028", "é" * 300,
                "\ud800x"][:len(sp.names)] + sp.names[5:]
    with serving(sp) as s:
        for k in range(len(sp.names)):
            ws = new_session(s, landmark=k)
            sid = ws.sid
            for fmt in ("obj", "glb"):
                data = (f"GET /api/export/mesh?session={sid}&format={fmt} HTTP/1.0\r\nHost: {host(s)}\r\n"
                        f"{TOKEN_HEADER}: {s.token}\r\n\r\n").encode()
                status, head, body = raw(s, data)
                assert status == 200, (k, head)
                lines = head.split(b"\r\n")
                assert all(re.fullmatch(rb"[\x20-\x7e]*", ln) for ln in lines), lines
                names = [ln.split(b":", 1)[0].lower() for ln in lines[1:]]
                assert b"set-cookie" not in names and names.count(b"content-disposition") == 1
                length = int(next(ln for ln in lines if ln.lower().startswith(b"content-length")).split(b":")[1])
                assert length == len(body) > 0  # the whole answer, nothing after it
            ws.close()
        assert json.loads(request(s, "GET", "/api/space")[2])["names"][:2] == sp.names[:2]
    for name in ("a\r\nb", "ü", "\ud800", ""):
        h = content_disposition(name)
        check_header("Content-Disposition", h)
    for bad in ("a\r\nSet-Cookie: x", "ü", "a\nb", "\x00"):
        with pytest.raises(ValueError):
            check_header("X-Test", bad)
    with pytest.raises(ValueError):
        check_header("X-Bad\r\nName", "v")


# -- fuzzing the message parser ------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz(space):
    """A server with small walk bounds (so that a valid random walk stays quick) and a session."""
    with serving(space, max_walk_steps=40, max_body=1 << 16) as s:
        ws = new_session(s)
        yield s, ws.sid, ws
        ws.close()


def _answered(status, headers, body):
    """The only allowed outcomes: a valid answer, or a 4xx JSON error; safe headers either way."""
    assert status < 500, (status, body[:300])
    for k, v in headers.items():
        check_header(k, v)
    if status >= 400:
        assert isinstance(json.loads(body)["error"], str)
    assert int(headers["Content-Length"]) == len(body)


POSTS = ["/api/export/walk", "/api/export/video", "/api/locate", "/api/nope"]
GETS = ["/api/space", "/api/faces/", "/api/thumb/", "/api/cloud", "/api/export/mesh", "/api/health", "/api/", "/"]
OPS = ["move", "reset", "detail", "blend", "cloud", "deform", "cancel", "nope"]
#: examples per fuzz test (SHAPESPACE_FUZZ_EXAMPLES=600 for a longer hunt: about 20 s)
FUZZ = settings(max_examples=int(os.environ.get("SHAPESPACE_FUZZ_EXAMPLES", "60")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
                           | st.text(max_size=20), lambda kids: st.lists(kids, max_size=4)
                           | st.dictionaries(st.text(max_size=8), kids, max_size=4), max_leaves=20)
numbers = st.integers(-3, 3) | st.floats(-2, 2) | st.integers() | st.floats() | st.text(max_size=5)


@FUZZ
@given(path=st.sampled_from(POSTS), body=st.binary(max_size=600))
def test_fuzz_random_bytes_as_bodies(fuzz, path, body):
    srv, _, _ = fuzz
    _answered(*request(srv, "POST", path, body))


@FUZZ
@given(path=st.sampled_from(POSTS), data=st.data())
def test_fuzz_random_json(fuzz, path, data):
    srv, sid, _ = fuzz
    keys = {"session": st.sampled_from([sid, "nope", ""]) | json_values, "landmark": numbers | json_values,
            "x": numbers, "y": numbers, "source": numbers | json_values,
            "target": st.lists(numbers, max_size=3) | numbers,
            "points": st.lists(st.lists(numbers, min_size=0, max_size=3), max_size=6) | json_values,
            "steps": st.integers(-3, 60) | json_values}
    body = data.draw(st.fixed_dictionaries({}, optional=keys) | json_values)
    _answered(*request(srv, "POST", path, json.dumps(body).encode()))


@FUZZ
@given(path=st.sampled_from(GETS), tail=st.text(max_size=12), query=st.text(max_size=80),
       pairs=st.lists(st.tuples(st.sampled_from(["x", "y", "i", "session", "format", "token"]) | st.text(max_size=5),
                                numbers.map(str) | st.text(max_size=10)), max_size=6))
def test_fuzz_random_query_strings(fuzz, path, tail, query, pairs):
    srv, sid, _ = fuzz
    pairs = [(k, sid if k == "session" and v == "0" else v) for k, v in pairs]
    qs = "&".join(f"{quote(k)}={quote(v)}" for k, v in pairs) + "&" + quote(query, safe="=&?/%+")
    target = path + quote(tail, safe="%/.") + ("?" + qs if qs else "")
    _answered(*request(srv, "GET", target))


@FUZZ
@given(target=st.binary(min_size=1, max_size=200).filter(lambda b: b"\r" not in b and b"\n" not in b),
       method=st.sampled_from([b"GET", b"POST", b"HEAD", b"PUT", b"BREW", b"get"]))
def test_fuzz_raw_request_lines(fuzz, target, method):
    srv, _, _ = fuzz
    data = (method + b" " + target + f" HTTP/1.0\r\nHost: {host(srv)}\r\n{TOKEN_HEADER}: {srv.token}\r\n"
            "Content-Length: 2\r\nContent-Type: application/json\r\n\r\n{}".encode())
    status, head, body = raw(srv, data)
    assert status < 500, (status, head, body[:200])
    if method != b"HEAD" and body:
        assert isinstance(json.loads(body).get("error", ""), str) or status == 200


@FUZZ
@given(op=st.sampled_from(OPS) | st.text(max_size=6), data=st.data())
def test_fuzz_socket_ops(fuzz, op, data):
    """Any op with any arguments: an answer (a state, a cloud, a deformation, a cancellation or
    an error message), never a closed socket."""
    _, _, ws = fuzz
    args = data.draw(st.fixed_dictionaries({}, optional={
        "x": numbers, "y": numbers, "landmark": numbers | json_values, "on": st.booleans() | json_values,
        "width": numbers, "source": numbers | json_values, "target": st.lists(numbers, max_size=3) | numbers}))
    seq = ws.send(op, **args)
    try:  # a cancel has no answer, unless NaN/Infinity make it unreadable: an error without a seq
        json.dumps(args, allow_nan=False)
        unreadable = False
    except ValueError:
        unreadable = True
    out = ws.answer(seq) if op != "cancel" or unreadable else None
    if isinstance(out, dict):
        assert out["type"] in ("error", "cancelled") and isinstance(out.get("error", out.get("reason")), str)
    elif out is not None:
        assert out[0]["type"] in ("state", "cloud", "deform")
    assert ws.op("move", x=0.0, y=0.0)[0]["type"] == "state"
