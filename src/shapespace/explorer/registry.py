"""The explorer's sessions: one per browser tab, owned by its socket, bounded in number and memory.

A session lives while a socket is attached to it, and for ``Limits.session_grace`` seconds after
the last one left (a reload attaches again, with the session id the page kept); then it goes.
Room for a new session or for a deformation's frames is made by dropping sessions nobody is
attached to (oldest first), then by closing attached sessions idle for ``Limits.session_idle``
seconds (no message from their page: a socket that only answers pings is idle), those of the
address holding the most sessions first, the longest idle first. A session in use is never
evicted, and each address holds at most ``max_sessions_per_client``: sockets left open from
other addresses cannot keep a user's page out for longer than the idle lifetime. Past the
bounds a new session is refused.

This is the one table of sessions: an entry holds its session and the socket attached to it
(``bind``; the socket is told when its session is closed for room, and an export's progress
goes to it: ``channel``).

No HTTP here: a refusal is a :class:`Refused` whose ``kind`` ``guard.refusal`` turns into a status.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

from shapespace.explorer.session import Session, SessionConfig
from shapespace.space import Space

log = logging.getLogger(__name__)


class Refused(Exception):
    """A request the explorer will not serve. ``kind``: ``"bad"`` (malformed or out of bounds),
    ``"unknown"`` (no such session), ``"busy"`` (try again later), ``"too_large"`` (beyond a
    size bound), ``"unsupported"`` (a kind of file it does not read), ``"forbidden"``."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


@dataclass
class _Entry:
    session: Session
    client: str
    sockets: int = 0  # sockets attached now
    left: float = 0.0  # time.monotonic() when the last socket left (when sockets == 0)
    frames_bytes: int = 0  # of its precomputed deformation
    active: float = field(default_factory=time.monotonic)  # its page's last message (or its attach)
    # the socket attached now (explorer.channel.Channel): its evict(reason) closes it, saying why
    channel: Any = None


class SessionRegistry:
    """The sessions of one space. ``session_bytes``: what a session holds at most, apart from
    its deformation's frames (accounted for as they are made)."""

    def __init__(self, space: Space, config: SessionConfig, limits):
        self.space, self.config, self.limits = space, config, limits
        self.sessions: OrderedDict[str, _Entry] = OrderedDict()  # least recently attached first
        self.lock = threading.Lock()
        self._pending = 0  # sessions being made: their slots and bytes are reserved
        self._reserved = 0  # bytes reserved for sessions being made and deformations running
        # at most: the largest mesh's vertices, a ghost of that size, and the spline centers
        self.session_bytes = 2 * 4 * 3 * max(m.n_vertices for m in space.meshes) + 8 * max(0, config.centers)

    def __len__(self) -> int:
        return len(self.sessions)

    def memory(self) -> int:
        """Bytes the sessions hold or have reserved (the bound: ``limits.session_memory``)."""
        with self.lock:
            return self._used()

    def _used(self) -> int:
        return ((len(self.sessions) + self._pending) * self.session_bytes + self._reserved
                + sum(e.frames_bytes for e in self.sessions.values()))

    def _expire(self, now: float) -> None:
        for sid in [s for s, e in self.sessions.items() if e.sockets == 0 and now - e.left > self.limits.session_grace]:
            del self.sessions[sid]
            log.info("session %s.. closed", sid[:6])

    def _make_room(self, client: str, slots: int, nbytes: int, keep: str | None = None) -> None:
        """Drop detached sessions (holding ``self.lock``; the client's own first, then anyone's,
        oldest first), then close idle ones (``_close_idle``), until ``slots`` more sessions and
        ``nbytes`` more bytes fit; else refuse."""
        L = self.limits
        if nbytes > L.session_memory:
            raise Refused("busy", "the explorer's session memory is too small for this request")
        self._expire(time.monotonic())

        def drop(pred) -> bool:
            for sid, e in self.sessions.items():
                if sid != keep and e.sockets == 0 and pred(e):
                    del self.sessions[sid]
                    log.info("detached session %s.. dropped for room", sid[:6])
                    return True
            return False

        if slots:
            mine = sum(e.client == client for e in self.sessions.values())
            while mine >= L.max_sessions_per_client and (drop(lambda e: e.client == client)
                                                          or self._close_idle(lambda e: e.client == client, keep)):
                mine -= 1
            if mine >= L.max_sessions_per_client:
                raise Refused("busy", f"this client has {mine} open sessions already (at most "
                                      f"{L.max_sessions_per_client}); close a tab")

        def full() -> bool:
            n = len(self.sessions) + self._pending
            return n + slots > L.max_sessions or self._used() + nbytes > L.session_memory

        while full() and (drop(lambda e: e.client == client) or drop(lambda e: True)
                          or self._close_idle(lambda e: True, keep)):
            pass
        if full():
            raise Refused("busy", "the explorer is busy: too many sessions or too much session memory "
                                  "in use; retry later")

    def _close_idle(self, pred, keep: str | None) -> bool:
        """Close one attached session idle past ``limits.session_idle`` for which ``pred`` holds:
        of the address holding the most sessions, the longest idle (holding ``self.lock``)."""
        now = time.monotonic()
        idle = [(sid, e) for sid, e in self.sessions.items()
                if sid != keep and e.sockets > 0 and now - e.active > self.limits.session_idle and pred(e)]
        if not idle:
            return False
        held: dict[str, int] = {}
        for e in self.sessions.values():
            held[e.client] = held.get(e.client, 0) + 1
        sid, e = min(idle, key=lambda se: (-held[se[1].client], se[1].active))
        del self.sessions[sid]
        log.info("idle session %s.. (%s) closed for room", sid[:6], e.client)
        if e.channel is not None:
            e.channel.evict(f"this session was idle for {now - e.active:.0f} s and its place was needed; "
                            "reload the page")
        return True

    def touch(self, sid: str) -> None:
        """The page of ``sid`` sent a message: the session is in use (not idle)."""
        with self.lock:
            e = self.sessions.get(sid)
            if e is not None:
                e.active = time.monotonic()

    def bind(self, sid: str, channel) -> None:
        """``channel`` is the socket attached to ``sid`` now (after :meth:`attach`)."""
        with self.lock:
            e = self.sessions.get(sid)
            if e is not None:
                e.channel = channel

    def channel(self, sid: str):
        """The socket attached to session ``sid`` now, or None."""
        with self.lock:
            e = self.sessions.get(sid)
            return None if e is None else e.channel

    def attach(self, client: str = "", landmark: int = 0, resume: str | None = None) -> tuple[str, Session, bool]:
        """(id, session, resumed): the detached session ``resume`` if it is still kept (a reload),
        else a new one at ``landmark``. The caller calls :meth:`detach` when its socket goes."""
        with self.lock:
            self._expire(time.monotonic())
            e = self.sessions.get(resume) if isinstance(resume, str) else None
            if e is not None and e.sockets == 0 and e.client == client:
                e.sockets = 1
                e.active = time.monotonic()
                self.sessions.move_to_end(resume)
                return resume, e.session, True
            self._make_room(client, 1, self.session_bytes)
            self._pending += 1
        try:
            sess = Session(self.space, self.config)
            sess.reset(landmark)
        finally:
            with self.lock:
                self._pending -= 1
        sid = secrets.token_hex(16)
        with self.lock:
            self.sessions[sid] = _Entry(sess, client, sockets=1)
        return sid, sess, False

    def detach(self, sid: str, channel=None) -> None:
        """The socket ``channel`` of ``sid`` went (the session now waits out its grace)."""
        with self.lock:
            e = self.sessions.get(sid)
            if e is not None and e.sockets > 0:
                e.sockets -= 1
                e.left = time.monotonic()
                if e.channel is channel:
                    e.channel = None

    def get(self, sid) -> Session:
        """The session ``sid`` (attached, or detached within its grace), or Refused("unknown")."""
        if not isinstance(sid, str):
            raise Refused("bad", "missing session id")
        with self.lock:
            self._expire(time.monotonic())
            e = self.sessions.get(sid)
        if e is None:
            raise Refused("unknown", "unknown or expired session; reload the page")
        return e.session

    def deform(self, sid: str, source: int, target) -> dict:
        """The session's deformation, with as many frames as ``deform_memory`` and the free
        session memory allow (at most the configured count)."""
        L = self.limits
        per_frame = 4 * 3 * self.space.meshes[source].n_vertices
        frames = min(self.config.frames, L.deform_memory // per_frame - 1)
        if frames < 1:
            raise Refused("too_large", f"landmark {source}'s mesh is too large to precompute a deformation "
                                       f"(deform_memory {L.deform_memory} bytes)")
        need = (frames + 1) * per_frame
        with self.lock:
            e = self.sessions.get(sid)
            if e is None:
                raise Refused("unknown", "unknown or expired session; reload the page")
        with e.session.lock:  # lock order: a session's, then the table's
            with self.lock:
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


__all__ = ["Refused", "SessionRegistry"]
