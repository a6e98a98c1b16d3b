"""The explorer's listening socket: generic, it knows nothing of spaces.

Standard library only (``ThreadingHTTPServer``: one thread per connection, so a slow request
never blocks another client). :class:`ExplorerServer` listens, bounds connections and the time
a request may take to arrive, and says which ``Host`` names it; a
``shapespace.explorer.handler.GuardedHandler`` subclass (the API, ``shapespace.explorer.api``)
answers, every error a JSON {"error": "..."} with a 4xx status, never a crash.

Trust (docs/explorer.md, Security): a request whose ``Host`` is not an address the server
listens on is refused (DNS rebinding), so is a request from a foreign ``Origin`` (a web page
elsewhere), and /api/ without the token; every resource a request can claim (body, time,
connections, sessions and their memory, the work of a walk or a deformation) is bounded by
the server's ``limits`` (``shapespace.explorer.app.Limits``).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import secrets
import socket
import threading
import time
from http.server import ThreadingHTTPServer

from shapespace.explorer.handler import GuardedHandler

log = logging.getLogger(__name__)

_WILDCARD = {"", "0.0.0.0", "::"}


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


# -- the server -------------------------------------------------------------------------------


class _Watch:
    __slots__ = ("sock", "deadline", "expired")

    def __init__(self, sock, deadline: float):
        self.sock, self.deadline, self.expired = sock, deadline, False


class ExplorerServer(ThreadingHTTPServer):
    """The explorer's server: ``token`` (the API's per-launch secret), ``url`` (the page's
    address with it), ``warning`` (None on loopback), ``app`` (the state its handlers share,
    whatever it is: the server needs only its ``limits``); ``handler`` answers each request
    (a :class:`GuardedHandler`).

    At most ``max_connections`` connections are served at once (one thread each; the next one
    gets an immediate 503); a connection that has not sent its whole request within
    ``request_deadline`` seconds is cut off (slow senders), one silent for ``read_timeout``
    seconds too (the socket's timeout)."""

    daemon_threads = True
    block_on_close = False  # closing does not wait for connections still open
    request_queue_size = 128  # the listen backlog: a burst waits in the kernel, not in SYN retries
    allow_reuse_address = True

    def __init__(self, app, host: str, port: int, token: str | None = None, *,
                 handler: type[GuardedHandler]):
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
        super().__init__((h, port), handler)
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


__all__ = ["ExplorerServer", "is_loopback"]
