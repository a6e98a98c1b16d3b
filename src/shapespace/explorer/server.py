"""The explorer's server: its routes (``web``) behind its checks (``guard``), served by uvicorn.

``make_server`` binds the socket at once (so port 0 is known and a request sent before serving
starts waits in the listen backlog) and returns an :class:`ExplorerServer`: ``serve_forever()``
runs the event loop (in any thread), ``shutdown()`` stops it from another, ``url`` is the page's
address with the launch's random token (``token``), which every API request must carry.
"""

from __future__ import annotations

import asyncio
import logging
import resource
import secrets
import socket
import threading

import uvicorn
from starlette.middleware import Middleware

from shapespace.errors import InputError
from shapespace.explorer.app import STATIC, Explorer, Limits
from shapespace.explorer.guard import Guard, HostCheck, bracket, guarded_protocol, is_loopback
from shapespace.explorer.session import SessionConfig
from shapespace.explorer.web import make_app
from shapespace.options import declared
from shapespace.space import Space

log = logging.getLogger(__name__)


def _raise_fd_limit(need: int) -> None:
    """Open files for ``need`` connections: the soft limit raised towards the hard one."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = need if hard == resource.RLIM_INFINITY else min(need, hard)
    if soft != resource.RLIM_INFINITY and soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
        except (ValueError, OSError):
            log.info("could not raise the open-file limit to %d", want)


class ExplorerServer:
    """A bound, not yet serving explorer: ``app`` (the :class:`Explorer`), ``limits``, ``token``,
    ``port``, ``url``, ``warning`` (None on loopback), ``host_ok`` (the Host check)."""

    def __init__(self, app: Explorer, host: str, port: int, token: str | None = None):
        self.app = app
        self.limits = L = app.limits
        self.token = token or secrets.token_urlsafe(32)
        self.bind_host = host
        h = host.strip("[]")
        family = socket.AF_INET6 if ":" in h else socket.AF_INET
        _raise_fd_limit(L.max_connections + 256)
        sock = socket.socket(family, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6 and h == "::":
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            sock.bind((h, port))
            sock.listen(1024)  # a burst waits in the kernel, not in SYN retries
        except OSError:
            sock.close()
            raise
        self.socket = sock
        self.server_address = sock.getsockname()
        self.port = int(self.server_address[1])
        self.host_ok = HostCheck(h, self.port)
        web = make_app(app, [Middleware(Guard, host_ok=self.host_ok, token=self.token, limits=L,
                                        body_limit=self._body_limit)])
        self.web = web
        # uvicorn's own loggers: a malformed request is the client's business, not a warning here
        logging.getLogger("uvicorn.error").setLevel(logging.ERROR)
        self._config = uvicorn.Config(
            web, http=guarded_protocol(L), ws="websockets-sansio", ws_max_size=L.max_message,
            ws_per_message_deflate=False,  # vertices are float32: deflate costs milliseconds a move for little
            ws_ping_interval=20.0, ws_ping_timeout=20.0, lifespan="off", log_config=None, access_log=False,
            server_header=False, limit_concurrency=L.max_connections, timeout_keep_alive=5,
            timeout_graceful_shutdown=2, h11_max_incomplete_event_size=16 << 10)
        self._server = uvicorn.Server(self._config)
        # heavy work answers at once when the server stops (Ctrl-C), before uvicorn's graceful
        # shutdown would cancel its request (which uvicorn logs as a traceback)
        web.state.runner.stopping = lambda: self._server.should_exit
        self._stopped = threading.Event()
        self._serving = threading.Event()

    def _body_limit(self, path: str) -> int:
        # a dropped mesh file arrives as base64 in JSON: a third larger, plus its name
        return self.limits.max_upload * 4 // 3 + 4096 if path == "/api/locate" else self.limits.max_body

    @property
    def loopback(self) -> bool:
        return is_loopback(self.bind_host) or is_loopback(str(self.server_address[0]))

    @property
    def url(self) -> str:
        shown = "127.0.0.1" if self.host_ok.any_ip else bracket(self.bind_host.strip("[]"))
        return f"http://{shown}:{self.port}/?token={self.token}"

    @property
    def warning(self) -> str | None:
        if self.loopback:
            return None
        return (f"listening on {self.bind_host or '0.0.0.0'}, reachable from other machines: the explorer has "
                "no authentication beyond the token in its address, which plain HTTP sends unencrypted; "
                "bind 127.0.0.1 (the default) unless the network is trusted")

    def serve_forever(self) -> None:
        """Serve until :meth:`shutdown` (or Ctrl-C, in the main thread)."""
        self._serving.set()
        try:
            asyncio.run(self._server.serve(sockets=[self.socket]))
        finally:
            self.web.state.runner.close()
            self._stopped.set()

    def shutdown(self, timeout: float = 10.0) -> None:
        """Stop serving (from another thread) and wait until the loop has ended."""
        self._server.should_exit = True
        if self._serving.is_set():
            self._stopped.wait(timeout)

    def server_close(self) -> None:
        self.socket.close()


def make_server(space: Space, host: str = "127.0.0.1", port: int | None = None, config: SessionConfig | None = None,
                limits: Limits | None = None, token: str | None = None) -> ExplorerServer:
    """A server for ``space`` (not yet serving: call ``serve_forever``); port 0 picks a free one,
    None is the command line's default (``RunOptions.port``)."""
    port = declared("port").default if port is None else port
    app = Explorer(space, config, limits)
    if "/vendor/three.module.js" not in app.files:
        raise InputError(STATIC / "vendor", "the explorer's front-end modules are missing from this install "
                                            "(reinstall shapespace; in a checkout, `make vendor`)")
    return ExplorerServer(app, host, port, token)


__all__ = ["ExplorerServer", "make_server"]
