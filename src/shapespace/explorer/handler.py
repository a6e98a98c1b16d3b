"""The explorer's request handler base: plumbing and trust checks, generic (no space, no routes).

:class:`GuardedHandler` answers every request through ``_guard``: it refuses (403) a foreign
``Host`` (DNS rebinding) or ``Origin`` (another site's page) and an /api/ request without the
launch's token, reads a body only after checking its declared size, type and arrival deadline,
builds every response header from checked values (no CR/LF injection, RFC 5987 file names), and
turns every error into a JSON {"error": "..."} with a 4xx status, never a crash. A subclass
(the API, ``shapespace.explorer.api``) supplies the routes ``_get`` and ``_post``; the server it
runs under (``shapespace.explorer.transport.ExplorerServer``) supplies ``limits``, ``token``,
``host_ok`` and the arrival watch.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
import shutil
import socket
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler
from urllib.parse import parse_qs, quote

from shapespace.errors import ShapespaceError

log = logging.getLogger(__name__)

TOKEN_HEADER = "X-Shapespace-Token"
#: sent with every response: no sniffing, no framing by another page, no token in a Referer
_ALWAYS = (("X-Content-Type-Options", "nosniff"), ("X-Frame-Options", "DENY"),
           ("Content-Security-Policy", "frame-ancestors 'none'"), ("Referrer-Policy", "no-referrer"))
_HEADER_NAME = re.compile(r"^[A-Za-z0-9-]+$")
_HEADER_VALUE = re.compile(r"^[\x20-\x7e]*$")  # printable ASCII: no CR, LF, NUL or non-ASCII


class ApiError(Exception):
    """A refusal: answered as {"error": message} with HTTP ``status``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def content_disposition(name: str) -> str:
    """An attachment header for a download named ``name`` (any text, e.g. a landmark name): a
    plain ASCII ``filename`` with every other character replaced, and the exact name as RFC 5987
    ``filename*`` (percent-encoded UTF-8), so nothing from the name can break the header."""
    plain = re.sub(r"[^A-Za-z0-9._-]", "_", name).strip("._") or "download"
    exact = quote(name.encode("utf-8", "replace"), safe="")  # lone surrogates too
    return f"attachment; filename=\"{plain}\"; filename*=UTF-8''{exact}"


def check_header(name: str, value: str) -> None:
    """Raise ValueError unless ``name: value`` is a safe header line (a token name; a value of
    printable ASCII, so no CR/LF injection and nothing the latin-1 encoder chokes on)."""
    if not _HEADER_NAME.match(name) or not isinstance(value, str) or not _HEADER_VALUE.match(value):
        raise ValueError(f"unsafe response header {name!r}: {value!r}")


def _split_path(path: str) -> tuple[str, str]:
    """A request target -> (path, query), taken literally (no scheme or authority parsing)."""
    p, _, q = path.split("#", 1)[0].partition("?")
    return p, q


def _no_constants(name: str):
    raise ValueError(f"{name} is not a number")


def parse_json_body(raw: bytes) -> dict:
    """A request body -> a JSON object, or ApiError(400) (bad UTF-8, bad JSON, NaN/Infinity,
    nesting too deep, not an object)."""
    try:
        d = json.loads(raw.decode("utf-8") if raw else "{}", parse_constant=_no_constants)
    except RecursionError:
        raise ApiError(400, "request body is nested too deeply") from None
    except (ValueError, UnicodeDecodeError):
        raise ApiError(400, "request body is not valid JSON") from None
    if not isinstance(d, dict):
        raise ApiError(400, "request body must be a JSON object")
    return d


# -- requests ---------------------------------------------------------------------------------


class GuardedHandler(BaseHTTPRequestHandler):
    """A request's plumbing and trust: every request is checked (:meth:`_check_request`)
    and answered, a refusal or a failure as a JSON error (:meth:`_guard`). The routes are a
    subclass's ``_get`` and ``_post`` (called for GET/HEAD and POST); the server and its
    limits are ``self.server`` and ``self.server.limits``."""

    server_version = "shapespace-explorer"
    sys_version = ""
    # one request per connection: a stopped server is gone for every tab at once (no
    # kept-alive connection lingers in a handler thread); on loopback the cost is negligible
    protocol_version = "HTTP/1.0"
    default_request_version = "HTTP/1.0"  # a version-less request line still gets headers back

    def log_message(self, fmt, *args):  # requests go to logging, not stderr
        log.debug("%s " + fmt, self.address_string(), *args)

    def setup(self):
        self.timeout = self.server.limits.read_timeout  # the socket's: no silent connection pins a thread
        super().setup()
        self._responded = False
        self._unread: int | None = None  # body bytes not read (None: unknown)
        self._watch = self.server.watch(self.connection)  # the deadline of the request's arrival

    def finish(self):
        try:
            if self._responded and self._unread != 0:
                self._linger()
            super().finish()
        except OSError:
            pass
        finally:
            self.server.unwatch(self._watch)

    def _linger(self):
        """After a refusal, discard (a bounded amount of) the unread body: closing with
        unread data resets the connection, and the client would lose the answer."""
        self.wfile.flush()
        self.connection.shutdown(socket.SHUT_WR)
        cap = 64 << 20  # bytes; the time bound is the one that matters
        left = cap if self._unread is None else min(self._unread, cap)
        end = time.monotonic() + self.server.limits.linger
        while left > 0 and (t := end - time.monotonic()) > 0:
            self.connection.settimeout(t)
            try:
                chunk = self.connection.recv(min(left, 1 << 16))
            except OSError:
                return
            if not chunk:
                return
            left -= len(chunk)

    # -- plumbing ---------------------------------------------------------------------
    def _headers(self, status: int, ctype: str, length: int, extra: dict | None):
        headers = {"Content-Type": ctype, "Content-Length": str(length), "Cache-Control": "no-store",
                   **dict(_ALWAYS), **(extra or {})}
        for k, v in headers.items():
            check_header(k, v)  # before anything is written: a bad value is a clean 500
        self._headers_buffer = []
        self.connection.settimeout(self.server.limits.write_timeout)
        self.send_response(status)
        for k, v in headers.items():
            self.send_header(k, v)
        self.end_headers()
        self._responded = True

    def _send(self, status: int, body: bytes, ctype: str, extra: dict | None = None):
        self._headers(status, ctype, len(body), extra)
        if self.command != "HEAD":
            self.wfile.write(body)

    def _send_file(self, f, size: int, ctype: str, extra: dict | None = None):
        self._headers(200, ctype, size, extra)
        f.seek(0)
        shutil.copyfileobj(f, self.wfile, 1 << 16)

    def _json(self, obj, status: int = 200):
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _binary(self, body: bytes):
        self._send(200, body, "application/octet-stream")

    def send_error(self, code, message=None, explain=None):
        """The standard library's own refusals (bad request line, headers too long,
        unknown method...) as JSON errors like every other."""
        code = {501: 405, 505: 400}.get(int(code), int(code))
        try:
            phrase = HTTPStatus(code).phrase
        except ValueError:
            phrase = "error"
        self.close_connection = True
        if self._responded:
            return
        try:
            self._json({"error": str(message or phrase)[:300]}, code)
        except OSError:
            pass

    def _guard(self, fn):
        try:
            self._check_request()
            fn()
        except ApiError as e:
            self._error(e.status, str(e))
        except ShapespaceError as e:
            self._error(400, str(e))
        except TimeoutError:
            self._error(408, "the request took too long to arrive")
        except OSError:  # the client went away
            self.close_connection = True
        except Exception as e:  # a bug must not take the server down
            log.exception("request failed")
            self._error(500, f"internal error ({type(e).__name__})")

    def _error(self, status: int, message: str):
        self.close_connection = True
        if self._responded:  # half a response is out: nothing sensible to add
            return
        try:
            self._json({"error": message}, status)
        except OSError:
            pass

    # -- trust ------------------------------------------------------------------------
    def _check_request(self):
        """Refuse (403) a foreign Host (DNS rebinding) or Origin (another site's page),
        then learn the body's length (without reading it)."""
        self._unread = self._declared_length()
        if self._watch.expired:
            raise ApiError(408, "the request took too long to arrive")
        hosts = self.headers.get_all("Host") or []
        if len(hosts) != 1 or not self.server.host_ok(hosts[0]):
            raise ApiError(403, "this server answers only requests addressed to the addresses it "
                                "listens on (Host header refused)")
        origin = self.headers.get("Origin")
        state_changing = self.command not in ("GET", "HEAD")
        api = _split_path(self.path)[0].startswith("/api/")
        if origin is not None and (state_changing or api):
            if origin.strip().lower() != "http://" + hosts[0].strip().lower():
                raise ApiError(403, "cross-origin request refused")
        site = (self.headers.get("Sec-Fetch-Site") or "").strip().lower()
        if site in ("cross-site", "same-site") and (state_changing or api):
            raise ApiError(403, "cross-site request refused")
        if self.command != "POST":
            self.server.unwatch(self._watch)  # no body is read: the request has arrived

    def _check_token(self, q: dict):
        given = self.headers.get(TOKEN_HEADER) or q.get("token") or ""
        if not hmac.compare_digest(given.encode("utf-8", "replace"), self.server.token.encode()):
            raise ApiError(403, "missing or wrong token: open the page at the address "
                                "`shapespace explore` printed (it ends in ?token=...)")

    def _declared_length(self) -> int | None:
        if self.headers.get("Transfer-Encoding") is not None:
            return None
        values = self.headers.get_all("Content-Length") or []
        if not values:
            return 0
        if len(set(v.strip() for v in values)) != 1 or not re.fullmatch(r"[0-9]{1,15}", values[0].strip()):
            return None
        return int(values[0].strip())

    def _body(self, limit: int | None = None) -> dict:
        """The JSON object of a POST body: its declared size is checked (against ``limit``,
        default ``max_body``) before a byte is read; chunked or undeclared bodies are refused."""
        if self.headers.get("Transfer-Encoding") is not None:
            raise ApiError(411, "chunked request bodies are not accepted: send Content-Length")
        values = self.headers.get_all("Content-Length") or []
        if not values:
            raise ApiError(411, "a request body needs a Content-Length")
        if self._unread is None:
            raise ApiError(400, "bad Content-Length")
        n = self._unread
        limit = self.server.limits.max_body if limit is None else limit
        if n > limit:
            raise ApiError(413, f"request body over {limit} bytes")
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise ApiError(415, "request bodies must be application/json")
        raw = self.rfile.read(n) if n else b""
        self._unread = n - len(raw)
        if self._watch.expired:
            raise ApiError(408, "the request took too long to arrive")
        if self._unread:
            raise ApiError(400, "incomplete request body")
        self.server.unwatch(self._watch)  # arrived: the work may take its time
        return parse_json_body(raw)

    def _query(self, query: str) -> dict:
        L = self.server.limits
        try:
            q = parse_qs(query, keep_blank_values=True, max_num_fields=L.max_query_fields)
        except ValueError:
            raise ApiError(400, f"more than {L.max_query_fields} query parameters") from None
        return {k: v[-1] for k, v in q.items()}

    def _client(self) -> str:
        return str(self.client_address[0]) if self.client_address else ""

    # -- dispatch -----------------------------------------------------------------------
    def do_GET(self):
        self._guard(self._get)

    def do_HEAD(self):
        self._guard(self._get)

    def do_POST(self):
        self._guard(self._post)

    def _other(self):
        raise ApiError(405, f"method {self.command} not allowed")

    def do_PUT(self):
        self._guard(self._other)

    do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = do_PUT

    def _get(self):  # the routes are a subclass's
        raise ApiError(404, "no such resource")

    _post = _get


__all__ = ["TOKEN_HEADER", "ApiError", "GuardedHandler", "check_header", "content_disposition", "parse_json_body"]
