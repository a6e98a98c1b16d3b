"""The session socket (``WS /api/ws``), and where the work runs (:class:`Runner`).

One socket per tab, and the session lives with it (``explorer.registry``: a reload within
``session_grace`` seconds resumes it with ``session=``). The page sends JSON ops, each with a
``seq`` the answer repeats: ``move {x, y}``, ``reset {landmark}``, ``detail {on}``,
``blend {width}``, ``cloud {x, y}``, ``deform {source, target}``, ``cancel``. The server answers
with binary messages

    uint32 n (little endian) | n bytes of UTF-8 JSON | padding to 4 | float32 (V, 3)

whose JSON has a ``type``: ``state`` (the shown mesh's vertices, then a ghost's when the state
has one), ``frame`` (frame ``i`` of a deformation), ``cloud``; and with JSON text messages:
``deform`` (frames follow), ``progress`` ({op, done, total}), ``cancelled``, ``error`` (the
message of ``guard.refusal``, as an HTTP route's; a refused open closes the socket, 1013 when
busy, else 1008). Moves
queued behind a running one collapse to the latest (the overtaken ones are answered
``cancelled``); a new move, reset or deformation cancels a
deformation still computing and stops the frames of one still being sent.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import time
from collections import deque

import numpy as np
import torch
from starlette.websockets import WebSocket, WebSocketDisconnect

from shapespace.explorer.app import Explorer
from shapespace.explorer.guard import ApiError, parse_json_body, refusal
from shapespace.explorer.registry import Refused
from shapespace.runtime import Cancelled, DaemonPool, Job

log = logging.getLogger(__name__)


def vertices_payload(meta: dict, vertices: torch.Tensor | np.ndarray) -> bytes:
    head = json.dumps(meta).encode()
    pad = (-(4 + len(head))) % 4
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float32).reshape(-1, 3))
    return struct.pack("<I", len(head)) + head + b" " * pad + v.tobytes()


class Runner:
    """Where the work runs: moves in a pool of ``max_workers`` threads, deformations and exports
    in ``max_heavy`` slots of their own (a busy slot: 503), each under a :class:`Job` that stops it."""

    def __init__(self, ex: Explorer):
        self.ex = ex
        # daemon workers: a stopped server's process ends even while a call runs on
        self.light = DaemonPool(ex.limits.max_workers, "explorer")
        self.heavy = DaemonPool(ex.limits.max_heavy, "explorer-heavy")
        self.stopping = lambda: False  # true once the server is shutting down (set by the server)

    async def light_call(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self.light, fn, *args)

    async def heavy_call(self, fn, *, stop=None, progress=None, total: int | None = None, jobs: set | None = None,
                         track=None):
        """``fn()`` in a heavy slot, under a Job: ``stop()`` (async, polled every 0.1 s) true stops
        it, so does the time limit (Refused "busy"); ``progress(done, total)`` hears of it; the job
        is in ``jobs`` while it runs (whoever holds that set may cancel it) and ``track(job)`` is
        told of it. Returns only once the thread has let go (a stopped job ends at its next
        checkpoint)."""
        ex = self.ex
        if not ex.heavy.acquire(blocking=False):
            raise Refused("busy", "the explorer is busy computing other deformations or exports; retry")
        job = Job(ex.limits.heavy_time_limit)
        ex.jobs.add(job)
        if jobs is not None:
            jobs.add(job)
        if track is not None:
            track(job)

        def run():
            with job:
                return fn()

        try:
            fut = asyncio.get_running_loop().run_in_executor(self.heavy, run)
            last = 0.0
            while True:
                done, _ = await asyncio.wait({fut}, timeout=0.1)
                if done:
                    break
                if stop is not None and await stop():
                    job.cancel("client gone")
                if self.stopping():  # answer now: the thread ends at its next checkpoint, or with the process
                    job.cancel("server stopping")
                    raise Refused("busy", "the explorer is stopping")
                if progress is not None and time.monotonic() - last > 0.25:
                    last = time.monotonic()
                    await progress(job.progress, total)
            try:
                return fut.result()
            except Cancelled as e:
                if e.reason == "time limit":
                    raise Refused("busy", f"this took longer than the explorer's limit of "
                                          f"{ex.limits.heavy_time_limit:g} s and was stopped: use the CLI") from None
                raise
        finally:
            ex.jobs.discard(job)
            if jobs is not None:
                jobs.discard(job)
            ex.heavy.release()

    def close(self) -> None:
        for job in list(self.ex.jobs):
            job.cancel("server stopping")
        self.light.shutdown(wait=False, cancel_futures=True)
        self.heavy.shutdown(wait=False, cancel_futures=True)


class Channel:
    """One tab's socket and its session: a reader that queues the page's ops (moves collapse to
    the latest) and a worker that answers them in order, off the event loop."""

    SUPERSEDES = ("move", "reset", "deform")  # ops after which a deformation is not wanted any more

    def __init__(self, ws: WebSocket, ex: Explorer, runner: Runner, sid: str, session):
        self.ws, self.ex, self.runner, self.sid, self.s = ws, ex, runner, sid, session
        self.loop = asyncio.get_running_loop()
        self.queue: deque[dict] = deque()
        self.wake = asyncio.Event()
        self.send_lock = asyncio.Lock()
        self.jobs: set = set()  # jobs of this session running now (its deformation, its exports)
        self.deforming: Job | None = None

    def evict(self, why: str) -> None:
        """Close the socket, saying why: its session was closed for room (from any thread)."""
        self.loop.call_soon_threadsafe(lambda: asyncio.ensure_future(self.evicted(why)))

    async def evicted(self, why: str) -> None:
        """Closed for room while idle: say why, then close (the page shows the message)."""
        try:
            await self.send_json({"type": "error", "op": "closed", "seq": None, "error": why})
            await self.ws.close(code=1001)
        except (WebSocketDisconnect, RuntimeError):
            pass

    async def send_json(self, obj: dict) -> None:
        async with self.send_lock:
            await self.ws.send_text(json.dumps(obj))

    async def send_payload(self, meta: dict, vertices) -> None:
        await self.send_bytes(vertices_payload(meta, vertices))

    async def send_bytes(self, blob: bytes) -> None:
        async with self.send_lock:
            await self.ws.send_bytes(blob)

    async def run(self, resumed: bool) -> None:
        with self.s.lock:
            st, v = self.s.state(), self.s.shown_vertices().clone()
        await self.send_payload({"type": "state", "op": "open", "seq": 0, "session": self.sid, "resumed": resumed,
                                 **st}, v)
        worker = asyncio.create_task(self.work())
        try:
            await self.read()
        finally:
            for job in list(self.jobs):
                job.cancel("client gone")
            worker.cancel()
            try:
                await worker
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - the socket is gone either way
                pass

    async def read(self) -> None:
        while True:
            m = await self.ws.receive()
            if m["type"] == "websocket.disconnect":
                return
            self.ex.registry.touch(self.sid)
            text = m.get("text")
            try:
                if text is None:
                    raise ApiError(400, "messages must be JSON text")
                msg = parse_json_body(text.encode("utf-8", "surrogatepass"))
            except ApiError as e:
                await self.send_json({"type": "error", "op": None, "seq": None, "error": refusal(e)[1]})
                continue
            op = msg.get("op")
            if op == "cancel":
                for job in list(self.jobs):
                    job.cancel("cancelled")
                continue
            if op in self.SUPERSEDES and self.deforming is not None:
                self.deforming.cancel("superseded")
            if op == "move":  # a move still waiting is overtaken: answered as cancelled, never computed
                for q in [q for q in self.queue if q.get("op") == "move"]:
                    self.queue.remove(q)
                    await self.send_json({"type": "cancelled", "op": "move", "seq": q.get("seq"),
                                          "reason": "superseded"})
            if len(self.queue) >= self.ex.limits.max_queued:
                await self.send_json({"type": "error", "op": op, "seq": msg.get("seq"),
                                      "error": "too many requests queued on this session"})
                continue
            self.queue.append(msg)
            self.wake.set()

    async def work(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.queue:
                msg = self.queue.popleft()
                op, seq = msg.get("op"), msg.get("seq")
                if isinstance(seq, bool) or not isinstance(seq, (int, type(None))):
                    seq = None
                try:
                    handler = self.OPS.get(op) if isinstance(op, str) else None
                    if handler is None:
                        raise Refused("bad", f"unknown op {str(op)[:40]!r}")
                    await handler(self, msg, seq)
                except Cancelled as e:
                    await self.send_json({"type": "cancelled", "op": op, "seq": seq, "reason": e.reason})
                except (WebSocketDisconnect, RuntimeError):
                    return
                except Exception as e:  # a refusal, or a bug (which must not end the socket silently)
                    status, message = refusal(e)
                    if status == 500:  # a bug (503 is busy)
                        log.exception("socket op %r failed", op)
                    await self.send_json({"type": "error", "op": op, "seq": seq, "error": message})

    async def _state(self, op: str, seq, fn, timed: bool = False) -> None:
        def run() -> bytes:  # the message made in the worker too: the loop only sends it
            t0 = time.perf_counter()
            with self.s.lock:
                st = fn()
                if timed:
                    st["server_ms"] = round(1000 * (time.perf_counter() - t0), 2)
                return vertices_payload({"type": "state", "op": op, "seq": seq, **st}, self.s.shown_vertices())

        await self.send_bytes(await self.runner.light_call(run))

    async def _move(self, msg, seq):
        x = self.ex.point(msg)
        await self._state("move", seq, lambda: self.s.move(x), timed=True)

    async def _reset(self, msg, seq):
        k = self.ex.landmark(msg.get("landmark"))
        await self._state("reset", seq, lambda: self.s.reset(k))

    async def _detail(self, msg, seq):
        on = msg.get("on")
        if not isinstance(on, bool):
            raise Refused("bad", "'on' must be true or false")
        await self._state("detail", seq, lambda: self.s.set_detail(on))

    async def _blend(self, msg, seq):
        width = self.ex.blend(msg.get("width"), "width")
        await self._state("blend", seq, lambda: self.s.set_blend(width))

    async def _cloud(self, msg, seq):
        x = self.ex.point(msg)
        c = await self.runner.light_call(lambda: self.ex.space.clouds_at(x[None], clamp=True)[0])
        await self.send_payload({"type": "cloud", "seq": seq, "n": int(len(c))}, c)

    async def _deform(self, msg, seq):
        src = self.ex.landmark(msg.get("source"))
        tgt = self.ex.target(msg.get("target"))

        async def progress(done, total):
            await self.send_json({"type": "progress", "op": "deform", "seq": seq, "done": done, "total": total})

        try:
            meta = await self.runner.heavy_call(lambda: self.ex.registry.deform(self.sid, src, tgt),
                                                progress=progress, total=self.ex.config.frames, jobs=self.jobs,
                                                track=lambda job: setattr(self, "deforming", job))
        finally:
            self.deforming = None
        await self.send_json({"type": "deform", "seq": seq, **meta})
        for i in range(meta["frames"]):
            if any(q.get("op") in self.SUPERSEDES for q in self.queue):
                await self.send_json({"type": "cancelled", "op": "frames", "seq": seq, "sent": i})
                return
            with self.s.lock:
                f = self.s.frame(i)
            await self.send_payload({"type": "frame", "seq": seq, "i": i}, f)

    OPS = {"move": _move, "reset": _reset, "detail": _detail, "blend": _blend, "cloud": _cloud, "deform": _deform}


async def session_socket(ws: WebSocket) -> None:
    app = ws.app
    ex: Explorer = app.state.explorer
    q = ws.query_params
    await ws.accept()
    try:
        lm = q.get("landmark", "0")
        k = ex.landmark(int(lm) if lm.isascii() and lm.isdigit() and len(lm) < 10 else lm)
        client = ws.client.host if ws.client else ""
        sid, s, resumed = await app.state.runner.light_call(ex.registry.attach, client, k, q.get("session"))
    except Refused as e:
        status, message = refusal(e)
        await ws.send_text(json.dumps({"type": "error", "op": "open", "seq": 0, "error": message}))
        await ws.close(code=1013 if status == 503 else 1008)  # 1013: try again later
        return
    chan = Channel(ws, ex, app.state.runner, sid, s)
    ex.registry.bind(sid, chan)
    try:
        await chan.run(resumed)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        ex.registry.detach(sid, chan)


__all__ = ["Channel", "Runner", "session_socket", "vertices_payload"]
