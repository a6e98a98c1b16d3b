"""The explorer's HTTP server: the page, its static files, and a small JSON/binary API.

``make_server`` puts the parts together: the shared state (``app``: :class:`Explorer`, its
:class:`Limits`), the trust layer (``transport``: :class:`ExplorerServer`, the socket and its bounds;
``handler``: ``GuardedHandler``, which checks every request before a route sees it) and the routes (``api``: the API's table and
wire format). The names scripts and tests use are importable from here.
"""

from __future__ import annotations

from shapespace.errors import InputError
from shapespace.explorer.api import ApiHandler, vertices_payload
from shapespace.explorer.app import STATIC, Explorer, Limits, hex_colors, static_files
from shapespace.explorer.handler import TOKEN_HEADER, ApiError, check_header, content_disposition, parse_json_body
from shapespace.explorer.session import SessionConfig
from shapespace.explorer.transport import ExplorerServer, is_loopback
from shapespace.space import Space


def make_server(space: Space, host: str = "127.0.0.1", port: int = 8080, config: SessionConfig | None = None,
                limits: Limits | None = None, token: str | None = None) -> ExplorerServer:
    """A server for ``space`` (not yet serving: call ``serve_forever``); port 0 picks a free one.
    ``srv.url`` is the page's address with the launch's random token (``srv.token``), which
    every API request must carry."""
    app = Explorer(space, config, limits)
    if "/vendor/three.module.js" not in app.files:
        raise InputError(STATIC / "vendor", "the explorer's front-end modules are not installed "
                                            "(run `make venv`, which runs `npm ci` in web/)")
    return ExplorerServer(app, host, port, token, handler=ApiHandler)


__all__ = ["TOKEN_HEADER", "ApiError", "Explorer", "ExplorerServer", "Limits", "check_header",
           "content_disposition", "hex_colors", "is_loopback", "make_server", "parse_json_body", "static_files",
           "vertices_payload"]
