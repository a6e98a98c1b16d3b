"""The explorer under a flood: its memory after 10,000 requests, and a user's drags beside idle
sockets and a slowloris.

Starts `shapespace explore SPACE --port 0` as its own process (the real server, token and
all), then floods it from a pool of client threads with a mix of
- sessions (a socket opened, a move or a deformation, maybe a mesh export, closed), from eight
  client addresses (127.0.0.1 .. 127.0.0.8),
- API calls with the token (the space, clouds, walk exports, thumbnails),
- bad requests: no or a wrong token, a foreign Host, a foreign Origin, broken and deeply nested
  JSON, an oversized Content-Length, a chunked body, random bytes, unknown routes, silent and
  half-sent connections.
Prints the server's resident memory (VmRSS from /proc) and thread count before the flood, after
its first tenth and at its end, its peak (VmHWM), the sessions it holds, and the answers by
status. Bounded means: after the warm-up tenth, memory stays flat. Then a legitimate client
drags over its session socket for ``--seconds``: alone, while ``--idle`` silent sockets are held
open (each one the server cuts opened again), and while a ``--slowloris`` of connections sends a
header byte every 2 s; it prints each run's errors and p95 against the quiet one's.

    python benchmarks/bench_explorer_flood.py [--space tests/data/space_v1.space] [--requests 10000]
        [--idle 1000] [--slowloris 100] [--seconds 60] [--src OTHER_CHECKOUT/src]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from websockets.exceptions import ConnectionClosed

from shapespace.testing.session_socket import Sock

ROOT = Path(__file__).resolve().parents[1]
TOKEN_HEADER = "X-Shapespace-Token"


def proc_status(pid: int) -> dict[str, int]:
    """VmRSS, VmHWM (kB) and Threads of a process, from /proc."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        k, _, v = line.partition(":")
        if k in ("VmRSS", "VmHWM", "Threads"):
            out[k] = int(v.split()[0])
    return out


class Flood:
    def __init__(self, port: int, token: str, positions: list, n_landmarks: int, seed: int = 0):
        self.port, self.token, self.positions, self.n = port, token, positions, n_landmarks
        self.rng = random.Random(seed)
        self.lock = threading.Lock()
        self.sessions: list[str] = []
        self.statuses: Counter = Counter()

    # -- one request -------------------------------------------------------------------------
    def http(self, method, path, body=None, headers=None, token=True, source="127.0.0.1"):
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60, source_address=(source, 0))
        h = {"Content-Type": "application/json", **({TOKEN_HEADER: self.token} if token else {}), **(headers or {})}
        try:
            c.request(method, path, body=body, headers=h)
            r = c.getresponse()
            return r.status, r.read()
        finally:
            c.close()

    def raw(self, data: bytes, close_early: bool = False) -> int:
        with socket.create_connection(("127.0.0.1", self.port), timeout=60) as s:
            s.sendall(data)
            if close_early:
                return 0
            out = b""
            while chunk := s.recv(1 << 16):
                out += chunk
        m = re.match(rb"HTTP/1\.[01] (\d{3})", out)
        return int(m.group(1)) if m else -1

    def sock(self, source: str = "127.0.0.1", landmark: int = 0) -> Sock:
        return Sock(SimpleNamespace(port=self.port, token=self.token), landmark=landmark, source=source, timeout=60)

    def one(self, i: int) -> str:
        rng = random.Random(i)
        kind = rng.random()
        host = f"Host: 127.0.0.1:{self.port}\r\n"
        a, b = rng.sample(range(self.n), 2)
        p = [x + rng.uniform(-0.05, 0.05) for x in self.positions[a]]
        if kind < 0.3:  # a session (a tab opened and closed), from one of eight client addresses
            try:
                with self.sock(f"127.0.0.{1 + i % 8}", i % self.n) as ws:
                    out = ws.op("move", x=p[0], y=p[1]) if rng.random() < 0.7 else ws.op("deform", source=a, target=b)
                    if rng.random() < 0.2:
                        status, _ = self.http("GET", f"/api/export/mesh?session={ws.sid}&format={rng.choice(['obj', 'glb'])}")
                        return str(status)
            except ConnectionRefusedError:
                return "socket refused (busy)"
            return "socket " + (out["type"] if isinstance(out, dict) else out[0]["type"])
        if kind < 0.6:  # the API, with the token
            choice = rng.randrange(4)
            if choice == 0:
                status, _ = self.http("GET", "/api/space")
            elif choice == 1:
                status, _ = self.http("GET", f"/api/cloud?x={p[0]}&y={p[1]}")
            elif choice == 2:
                status, _ = self.http("POST", "/api/export/walk", json.dumps({
                    "points": [self.positions[a], self.positions[b]], "steps": 4}).encode())
            else:
                status, _ = self.http("GET", f"/api/thumb/{a}.png")
            return str(status)
        # bad requests
        choice = rng.randrange(11)
        if choice == 0:
            status, _ = self.http("GET", "/api/space", token=False)
        elif choice == 1:
            status, _ = self.http("POST", "/api/export/walk", b"{}", headers={TOKEN_HEADER: "wrong"})
        elif choice == 2:
            status, _ = self.http("GET", "/api/space", headers={"Host": f"evil.example:{self.port}"})
        elif choice == 3:
            status, _ = self.http("POST", "/api/export/walk", b"{}", headers={"Origin": "http://evil.example"})
        elif choice == 4:
            status, _ = self.http("POST", "/api/export/walk", b"{not json")
        elif choice == 5:
            status, _ = self.http("POST", "/api/export/walk", b"[" * 50_000 + b"]" * 50_000)
        elif choice == 6:
            status = self.raw((f"POST /api/export/walk HTTP/1.0\r\n{host}{TOKEN_HEADER}: {self.token}\r\n"
                               "Content-Type: application/json\r\nContent-Length: 999999999\r\n\r\n").encode())
        elif choice == 7:
            status = self.raw((f"POST /api/export/walk HTTP/1.1\r\n{host}{TOKEN_HEADER}: {self.token}\r\n"
                               "Transfer-Encoding: chunked\r\n\r\n2\r\n{}\r\n0\r\n\r\n").encode())
        elif choice == 8:
            status, _ = self.http("POST", "/api/locate", bytes(rng.randrange(256) for _ in range(200)))
        elif choice == 9:
            status, _ = self.http("GET", f"/api/nope/{i}")
        else:  # a connection that sends half a body and goes away
            status = self.raw((f"POST /api/export/walk HTTP/1.0\r\n{host}{TOKEN_HEADER}: {self.token}\r\n"
                               "Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"poi").encode(),
                              close_early=True)
            return "half-sent"
        return str(status)

    def run(self, ids, workers: int):
        def safe(i):
            try:
                return self.one(i)
            except (OSError, http.client.HTTPException, ConnectionClosed) as e:
                return f"dropped ({type(e).__name__})"

        with ThreadPoolExecutor(workers) as ex:
            for out in ex.map(safe, ids):
                self.statuses[out] += 1


def drags(port: int, token: str, positions: list, seconds: float) -> dict:
    """A legitimate client dragging for ``seconds`` over its session socket: latencies, errors."""
    lo, hi = np.min(positions, axis=0), np.max(positions, axis=0)
    rng = np.random.default_rng(0)
    times, errors = [], 0
    with Sock(SimpleNamespace(port=port, token=token), timeout=30) as ws:
        q = np.array(positions[0], dtype=float)
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            q = np.clip(q + rng.normal(0, 0.012, 2) * (hi - lo).max(), lo, hi)
            t = time.perf_counter()
            try:
                out = ws.op("move", x=float(q[0]), y=float(q[1]))
                errors += not (isinstance(out, tuple) and out[0]["type"] == "state")
            except (OSError, ConnectionClosed, TimeoutError):
                errors += 1
            times.append(time.perf_counter() - t)
            time.sleep(0.01)  # a user's pointer, not a flood
    ms = np.array(times) * 1000
    return {"moves": int(len(ms)), "errors": int(errors), "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)), "max_ms": float(ms.max())}


def hold(port: int, n: int, stop: threading.Event, trickle: float | None = None) -> Counter:
    """Keep ``n`` connections open until ``stop``: silent ones (``trickle`` None), or a slowloris
    sending one header byte every ``trickle`` seconds; each one the server closes is opened again."""
    counts: Counter = Counter()
    conns: list[socket.socket | None] = [None] * n
    head = f"GET /api/space HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n".encode()
    last = time.monotonic()
    while not stop.is_set():
        for i, c in enumerate(conns):
            if c is None:
                try:
                    c = socket.create_connection(("127.0.0.1", port), timeout=5)
                    c.setblocking(False)
                    if trickle is not None:
                        c.send(head)
                    conns[i] = c
                    counts["opened"] += 1
                except OSError:
                    counts["open failed"] += 1
        for i, c in enumerate(conns):
            if c is None:
                continue
            try:
                if c.recv(4096) == b"":
                    raise ConnectionResetError
            except BlockingIOError:
                continue
            except OSError:
                pass
            c.close()
            conns[i] = None
            counts["cut by the server"] += 1
        if trickle is not None and time.monotonic() - last >= trickle:
            last = time.monotonic()
            for c in conns:
                if c is not None:
                    try:
                        c.send(b"X")
                    except OSError:
                        pass
        stop.wait(0.2)
    for c in conns:
        if c is not None:
            c.close()
    return counts


def under(port: int, token: str, positions: list, seconds: float, n: int, trickle: float | None) -> dict:
    stop = threading.Event()
    out: dict = {}
    t = threading.Thread(target=lambda: out.update(hold(port, n, stop, trickle)), daemon=True)
    t.start()
    time.sleep(3.0)  # the connections are open
    try:
        res = drags(port, token, positions, seconds)
    finally:
        stop.set()
        t.join(30)
    return {**res, "connections": dict(out)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--space", type=Path, default=ROOT / "tests" / "data" / "space_v1.space")
    ap.add_argument("--requests", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=16)
    ap.add_argument("--idle", type=int, default=1000, help="silent connections opened at the end")
    ap.add_argument("--src", type=Path, default=ROOT / "src",
                    help="the sources the server runs (another checkout's src/ compares versions)")
    ap.add_argument("--seconds", type=float, default=60.0,
                    help="seconds of a legitimate client's drags: quiet, beside 1,000 idle sockets, beside a slowloris")
    ap.add_argument("--slowloris", type=int, default=100, help="connections of the slowloris (a byte every 2 s)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    space = tmp / a.space.name
    shutil.copytree(a.space, space)  # loading may upgrade an old space in place
    env = {**os.environ, "PYTHONPATH": str(a.src)}
    proc = subprocess.Popen([sys.executable, "-m", "shapespace", "explore", str(space), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        line = proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/(?:\?token=(\S+))?", line)
        if not m:
            raise SystemExit(f"the server did not start: {line!r}")
        port, token = int(m.group(1)), m.group(2) or ""
        flood = Flood(port, token, [], 0)
        status, body = flood.http("GET", "/api/space")
        desc = json.loads(body)
        flood.positions, flood.n = desc["positions"], len(desc["names"])
        mb = lambda kb: kb / 1024  # noqa: E731
        before = proc_status(proc.pid)
        t0 = time.perf_counter()
        warm = max(1, a.requests // 10)
        flood.run(range(warm), a.workers)
        after_warm = proc_status(proc.pid)
        flood.run(range(warm, a.requests), a.workers)
        wall = time.perf_counter() - t0
        time.sleep(1.0)  # connections still closing
        after = proc_status(proc.pid)
        health = json.loads(flood.http("GET", "/api/health")[1])
        # then many silent connections at once: a thread each only up to the connection cap
        idle = []
        for _ in range(a.idle):
            try:
                idle.append(socket.create_connection(("127.0.0.1", port), timeout=10))
            except OSError:
                break
        time.sleep(1.0)
        with_idle = proc_status(proc.pid)
        for c in idle:
            c.close()
        time.sleep(2.0)
        pos = flood.positions
        quiet = drags(port, token, pos, a.seconds)
        with_idle_drags = under(port, token, pos, a.seconds, a.idle, None)
        with_slowloris = under(port, token, pos, a.seconds, a.slowloris, 2.0)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    res = {"requests": a.requests, "workers": a.workers, "seconds": wall, "space": str(a.space),
           "landmarks": flood.n, "rss_mb": {"before": mb(before["VmRSS"]), "after_warmup": mb(after_warm["VmRSS"]),
                                            "after": mb(after["VmRSS"]), "peak": mb(after["VmHWM"])},
           "threads": {"before": before["Threads"], "after": after["Threads"], "idle_connections": len(idle),
                       "with_idle": with_idle["Threads"]},
           "sessions": health["sessions"], "answers": dict(sorted(flood.statuses.items()))}
    r = res["rss_mb"]
    print(f"flood of {a.requests} requests ({a.workers} client threads, {wall:.1f} s, "
          f"{a.requests / wall:.0f} requests/s) on {a.space.name} ({flood.n} landmarks)")
    print(f"server RSS: before {r['before']:.1f} MB, after the first {warm} {r['after_warmup']:.1f} MB, "
          f"after all {r['after']:.1f} MB (peak {r['peak']:.1f} MB); threads {res['threads']['before']} -> "
          f"{res['threads']['after']}; sessions held {res['sessions']}")
    print("answers: " + ", ".join(f"{k}: {v}" for k, v in res["answers"].items()))
    print(f"{len(idle)} silent connections held open: server threads {with_idle['Threads']}, "
          f"RSS {mb(with_idle['VmRSS']):.1f} MB")
    res["drags"] = {"quiet": quiet, "idle_sockets": with_idle_drags, "slowloris": with_slowloris}
    for name, d in res["drags"].items():
        extra = "" if name == "quiet" else (f" ({d['p95_ms'] / quiet['p95_ms']:.2f}x quiet; connections: "
                                            + ", ".join(f"{k} {v}" for k, v in d["connections"].items()) + ")")
        print(f"drags {name}: {d['moves']} moves in {a.seconds:g} s, {d['errors']} errors, median {d['median_ms']:.1f} ms, "
              f"p95 {d['p95_ms']:.1f} ms{extra} (target: 0 errors, p95 within 2x quiet)")
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
