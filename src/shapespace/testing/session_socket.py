"""A session's socket from Python (the explorer tests and benchmarks): what the page's api.js does, with the
``websockets`` client. ``Sock(srv)`` opens a session (``.sid``, ``.first``: its first state);
``op(name, **args)`` sends one op and returns its answer: (meta, vertices) for a binary state or
cloud, the JSON dict for an error or a cancellation, or for a deformation (meta, [frames])."""

from __future__ import annotations

import json
import socket
import struct
from urllib.parse import urlencode

import numpy as np
from websockets.sync.client import connect


def payload(blob: bytes) -> tuple[dict, np.ndarray]:
    n = struct.unpack("<I", blob[:4])[0]
    meta = json.loads(blob[4:4 + n])
    off = 4 + n + (-(4 + n)) % 4
    return meta, np.frombuffer(blob[off:], dtype=np.float32).reshape(-1, 3)


class Sock:
    def __init__(self, srv, landmark=0, session: str | None = None, source: str | None = None,
                 token: str | None = None, origin: str | None = "", timeout: float = 60):
        q = {"token": srv.token if token is None else token, "landmark": str(landmark)}
        if session:
            q["session"] = session
        sock = socket.create_connection(("127.0.0.1", srv.port), timeout=timeout,
                                        source_address=(source, 0) if source else None)
        origin = f"http://127.0.0.1:{srv.port}" if origin == "" else origin
        self.ws = connect(f"ws://127.0.0.1:{srv.port}/api/ws?{urlencode(q)}", sock=sock, origin=origin,
                          open_timeout=timeout, max_size=1 << 28).__enter__()  # closed by close()
        self.timeout = timeout
        self.seq = 0
        first = self.recv()
        if isinstance(first, dict):
            self.close()
            raise ConnectionRefusedError(first.get("error"))
        self.first = first
        self.sid = first[0]["session"]

    def recv(self):
        m = self.ws.recv(timeout=self.timeout)
        return json.loads(m) if isinstance(m, str) else payload(m)

    def send(self, name: str, **args) -> int:
        self.seq += 1
        self.ws.send(json.dumps({"op": name, "seq": self.seq, **args}))
        return self.seq

    def answer(self, seq: int):
        """The answer to op ``seq`` (progress messages skipped; a deformation's frames gathered)."""
        frames, meta = [], None
        while True:
            m = self.recv()
            if isinstance(m, dict):
                if m.get("type") == "error" and m.get("seq") is None:
                    return m  # the server could not read the message (bad JSON, NaN): no seq to repeat
                if m.get("type") == "progress" or m.get("seq") != seq:
                    continue
                if m["type"] == "deform":
                    meta = m
                    continue
                return m
            if m[0].get("seq") != seq:
                continue
            if m[0]["type"] == "frame":
                frames.append(m[1])
                if len(frames) == meta["frames"]:
                    return meta, frames
                continue
            return m

    def op(self, name: str, **args):
        return self.answer(self.send(name, **args))

    def close(self) -> None:
        self.ws.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
