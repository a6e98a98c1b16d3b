"""The explorer's trust checks, as ASGI middleware in front of its routes (``explorer.web``).

What the stack (uvicorn's h11 server, Starlette) does not check is here, and nothing else:

- :class:`Guard` refuses (403) a request whose ``Host`` is not an address the server listens on
  (DNS rebinding; on a wildcard bind any IP literal or this machine's name: Starlette's
  ``TrustedHostMiddleware`` has no notion of either), a foreign ``Origin`` or a cross-site
  ``Sec-Fetch-Site`` (another site's page; WebSocket handshakes too) and an /api/ request without
  the launch's token; it reads a POST body only after checking its declared size and type, and
  only within a deadline; it adds the security headers to every response and checks every
  header line (no CR/LF injection); its refusals are JSON {"error": "..."}.
- :class:`GuardedH11` is uvicorn's HTTP/1.1 protocol with a deadline on a request's arrival (a
  silent or trickling connection is closed: asyncio holds it for a few kB, not a thread) and its
  own refusals of malformed requests as JSON errors too.

And what every error answers (``refusal``: its HTTP status and one-line message), the one
mapping the routes (``explorer.web``), the session socket (``explorer.channel``) and the
checks here share.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import re
import socket
import time
from urllib.parse import parse_qs, quote

import h11
from starlette.exceptions import HTTPException
from uvicorn.protocols.http.h11_impl import H11Protocol

from shapespace.errors import ShapespaceError
from shapespace.explorer.registry import Refused

TOKEN_HEADER = "X-Shapespace-Token"
#: sent with every response: no sniffing, no framing by another page, no token in a Referer
_ALWAYS = (("X-Content-Type-Options", "nosniff"), ("X-Frame-Options", "DENY"),
           ("Content-Security-Policy", "frame-ancestors 'none'"), ("Referrer-Policy", "no-referrer"))
_HEADER_NAME = re.compile(r"^[A-Za-z0-9-]+$")
_HEADER_VALUE = re.compile(r"^[\x20-\x7e]*$")  # printable ASCII: no CR, LF, NUL or non-ASCII
_WILDCARD = {"", "0.0.0.0", "::"}


class ApiError(Exception):
    """A refusal of the web layer: answered as {"error": message} with HTTP ``status``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


#: Refused.kind -> HTTP status
STATUS = {"bad": 400, "forbidden": 403, "unknown": 404, "too_large": 413, "unsupported": 415, "busy": 503}
#: the errors answered as refusals (4xx, or 503: busy); anything else is a bug (500)
REFUSALS = (Refused, ApiError, HTTPException, ShapespaceError)


def refusal(e: BaseException) -> tuple[int, str]:
    """(HTTP status, one-line message) of an error: a Refused by its kind, an ApiError or an
    HTTPException by its status, a ShapespaceError (the user's input) 400; anything else 500,
    its message naming only its type (a bug: the caller logs it)."""
    if isinstance(e, Refused):
        status = STATUS.get(e.kind, 400)
    elif isinstance(e, ApiError):
        status = e.status
    elif isinstance(e, HTTPException):
        return e.status_code, str(e.detail)[:300]
    elif isinstance(e, ShapespaceError):
        status = 400
    else:
        return 500, f"internal error ({type(e).__name__})"
    return status, str(e)[:300]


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


def _no_constants(name: str):
    raise ValueError(f"{name} is not a number")


def parse_json_body(raw: bytes) -> dict:
    """A request body (or a socket message) -> a JSON object, or ApiError(400) (bad UTF-8, bad
    JSON, NaN/Infinity, nesting too deep, not an object)."""
    try:
        d = json.loads(raw.decode("utf-8") if raw else "{}", parse_constant=_no_constants)
    except RecursionError:
        raise ApiError(400, "request body is nested too deeply") from None
    except (ValueError, UnicodeDecodeError):
        raise ApiError(400, "request body is not valid JSON") from None
    if not isinstance(d, dict):
        raise ApiError(400, "request body must be a JSON object")
    return d


def error_body(message: str) -> bytes:
    return json.dumps({"error": message}).encode()


# -- who may address the server -------------------------------------------------------------


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or name the server binds) is only reachable from this machine."""
    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def bracket(host: str) -> str:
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


class HostCheck:
    """The ``Host`` values a server bound to ``bind`` (an address; '' / 0.0.0.0 / :: for every
    interface) on ``port`` answers: loopback names, the bound address; on a wildcard bind, any IP
    literal or this machine's name; always with the port. A name an attacker's DNS points here
    is refused."""

    def __init__(self, bind: str, port: int):
        h = bind.strip("[]").lower()
        self.port = port
        self.names = {"127.0.0.1", "localhost", "[::1]"}
        self.any_ip = h in _WILDCARD
        if self.any_ip:
            name = socket.gethostname().lower()
            self.names |= {n for n in (name, socket.getfqdn().lower(), f"{name}.local" if "." not in name else "")
                           if n}
        else:
            self.names.add(bracket(h))

    def __call__(self, value: str) -> bool:
        hp = _split_host(value)
        if hp is None:
            return False
        host, port = hp
        if (port if port is not None else 80) != self.port:
            return False
        return host in self.names or (self.any_ip and _ip_literal(host))


# -- the middleware -------------------------------------------------------------------------


class Guard:
    """ASGI middleware: every HTTP request and WebSocket handshake is checked before a route
    sees it (module docstring). ``body_limit(path)``: the bytes a POST body to ``path`` may have."""

    def __init__(self, app, host_ok: HostCheck, token: str, limits, body_limit=None):
        self.app, self.host_ok, self.token, self.limits = app, host_ok, token, limits
        self.body_limit = body_limit or (lambda path: limits.max_body)

    async def __call__(self, scope, receive, send):
        if scope["type"] == "websocket":
            try:
                self._check(scope, state_changing=True)
            except ApiError:
                await send({"type": "websocket.close", "code": 1008})  # before accepting: a 403
                return
            return await self.app(scope, receive, send)
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        send = self._safe(send)
        declared = None
        try:
            method = scope["method"]
            self._check(scope, state_changing=method not in ("GET", "HEAD"))
            if method not in ("GET", "HEAD", "POST"):
                raise ApiError(405, f"method {method} not allowed")
            if method == "POST":
                declared = self._declared(scope)
                self._acceptable(scope, declared)
                receive = await self._read_body(scope, receive, declared)
        except ApiError as e:
            if e.status != 408:  # a stalled sender has nothing more to discard
                await self._linger(receive, declared)
            return await self._error(send, *refusal(e))
        try:
            await self.app(scope, receive, send)
        except _WriteTimeout:
            pass  # the client stopped reading: the connection goes

    def _check(self, scope, state_changing: bool) -> None:
        headers = scope["headers"]
        hosts = [v.decode("latin-1") for k, v in headers if k == b"host"]
        if len(hosts) != 1 or not self.host_ok(hosts[0]):
            raise ApiError(403, "this server answers only requests addressed to the addresses it "
                                "listens on (Host header refused)")
        api = scope["path"].startswith("/api/")
        origin = next((v.decode("latin-1") for k, v in headers if k == b"origin"), None)
        if origin is not None and (state_changing or api):
            if origin.strip().lower() != "http://" + hosts[0].strip().lower():
                raise ApiError(403, "cross-origin request refused")
        site = next((v.decode("latin-1") for k, v in headers if k == b"sec-fetch-site"), "").strip().lower()
        if site in ("cross-site", "same-site") and (state_changing or api):
            raise ApiError(403, "cross-site request refused")
        try:
            q = parse_qs(scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True,
                         max_num_fields=self.limits.max_query_fields)
        except ValueError:
            raise ApiError(400, f"more than {self.limits.max_query_fields} query parameters") from None
        if api:
            given = next((v for k, v in headers if k == TOKEN_HEADER.lower().encode()), b"")
            if not given and q.get("token"):
                given = q["token"][-1].encode("utf-8", "replace")
            if not hmac.compare_digest(given, self.token.encode()):
                raise ApiError(403, "missing or wrong token: open the page at the address "
                                    "`shapespace explore` printed (it ends in ?token=...)")

    def _declared(self, scope) -> int:
        """A POST body's declared length (no byte read)."""
        headers = scope["headers"]
        if any(k == b"transfer-encoding" for k, _ in headers):
            raise ApiError(411, "chunked request bodies are not accepted: send Content-Length")
        values = [v.strip() for k, v in headers if k == b"content-length"]
        if not values:
            raise ApiError(411, "a request body needs a Content-Length")
        if len(set(values)) != 1 or not re.fullmatch(rb"[0-9]{1,15}", values[0]):
            raise ApiError(400, "bad Content-Length")
        return int(values[0])

    def _acceptable(self, scope, n: int) -> None:
        """A declared body of ``n`` bytes within the route's limit, and JSON."""
        limit = self.body_limit(scope["path"])
        if n > limit:
            raise ApiError(413, f"request body over {limit} bytes")
        ctype = next((v for k, v in scope["headers"] if k == b"content-type"), b"").split(b";")[0].strip().lower()
        if ctype != b"application/json":
            raise ApiError(415, "request bodies must be application/json")

    async def _read_body(self, scope, receive, n: int):
        """Read the whole body (``n`` bytes) within ``request_deadline``; then the route gets it
        from a replay (and the client's later disconnect from the server's own ``receive``)."""
        chunks, got = [], 0
        end = time.monotonic() + self.limits.request_deadline
        while True:
            try:
                async with asyncio.timeout(max(0.0, end - time.monotonic())):
                    m = await receive()
            except TimeoutError:
                raise ApiError(408, "the request took too long to arrive") from None
            if m["type"] == "http.disconnect":
                raise ApiError(400, "incomplete request body")
            chunks.append(m.get("body", b""))
            got += len(chunks[-1])
            if got > n:
                raise ApiError(400, "body longer than its Content-Length")
            if not m.get("more_body", False):
                break
        if got != n:
            raise ApiError(400, "incomplete request body")
        body, sent = b"".join(chunks), False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return replay

    async def _linger(self, receive, declared: int | None) -> None:
        """Before a refusal, discard (a bounded amount of) the unread body for at most ``linger``
        seconds: closing with unread data resets the connection, and the client would lose the answer."""
        if not declared:
            return
        try:
            async with asyncio.timeout(self.limits.linger):
                left = min(declared, 64 << 20)
                while left > 0:
                    m = await receive()
                    if m["type"] != "http.request" or not m.get("more_body", False):
                        return
                    left -= len(m.get("body", b""))
        except TimeoutError:
            pass

    @staticmethod
    async def _error(send, status: int, message: str) -> None:
        body = error_body(message)
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})

    def _safe(self, send):
        """``send`` with the security headers added, every header line checked (an unsafe one
        turns the response into a 500 before anything is written) and a write timeout."""
        timeout = self.limits.write_timeout
        dropped = False

        async def wrapped(message):
            nonlocal dropped
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                names = {k.lower() for k, _ in headers}
                if b"cache-control" not in names:
                    headers.append((b"cache-control", b"no-store"))
                headers += [(k.lower().encode(), v.encode()) for k, v in _ALWAYS]
                try:
                    for k, v in headers:
                        check_header(k.decode("latin-1"), v.decode("latin-1"))
                except ValueError:
                    body = error_body("internal error (unsafe response header)")
                    dropped = True
                    message = {"type": "http.response.start", "status": 500,
                               "headers": [(b"content-type", b"application/json"),
                                           (b"content-length", str(len(body)).encode())]}
                    await send(message)
                    await send({"type": "http.response.body", "body": body})
                    return
                message = {**message, "headers": headers}
            elif dropped:
                return
            try:
                async with asyncio.timeout(timeout):
                    await send(message)
            except TimeoutError:
                raise _WriteTimeout from None

        return wrapped


class _WriteTimeout(Exception):
    pass


# -- the connection -------------------------------------------------------------------------


class GuardedH11(H11Protocol):
    """uvicorn's HTTP/1.1 protocol with an arrival deadline: a new (or kept-alive) connection
    must send its request line and headers within ``read_timeout`` seconds of silence and
    ``request_deadline`` seconds in all, else it is closed; malformed requests get a JSON 400.
    ``limits`` is set on a subclass (``guarded_protocol``)."""

    limits = None

    def connection_made(self, transport):
        super().connection_made(transport)
        self._timers: list = []
        self._arm(self.limits.request_deadline)

    def _arm(self, total: float) -> None:
        self._disarm()
        self._timers = [self.loop.call_later(total, self._too_slow),
                        self.loop.call_later(self.limits.read_timeout, self._too_slow)]

    def _disarm(self) -> None:
        for t in getattr(self, "_timers", []):
            t.cancel()
        self._timers = []

    def _too_slow(self) -> None:
        if not self.transport.is_closing():
            self.transport.close()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.transport.get_protocol() is not self or self.conn.their_state is not h11.IDLE:
            self._disarm()  # the request (or a WebSocket upgrade) has arrived
        elif self._timers:  # still arriving: the silence timer starts again
            self._timers[1].cancel()
            self._timers[1] = self.loop.call_later(self.limits.read_timeout, self._too_slow)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
            self._arm(self.limits.request_deadline)

    def connection_lost(self, exc) -> None:
        self._disarm()
        super().connection_lost(exc)

    def send_400_response(self, msg: str) -> None:
        body = error_body("malformed HTTP request")
        event = h11.Response(status_code=400, reason=b"Bad Request",
                             headers=[(b"content-type", b"application/json"), (b"connection", b"close"),
                                      (b"content-length", str(len(body)).encode())])
        try:
            self.transport.write(self.conn.send(event))
            self.transport.write(self.conn.send(h11.Data(data=body)))
            self.transport.write(self.conn.send(h11.EndOfMessage()))
        except h11.LocalProtocolError:
            pass
        self.transport.close()


def guarded_protocol(limits) -> type[GuardedH11]:
    """The protocol class uvicorn is given (it makes one per connection)."""
    return type("GuardedH11", (GuardedH11,), {"limits": limits})


__all__ = ["REFUSALS", "STATUS", "TOKEN_HEADER", "ApiError", "Guard", "GuardedH11", "HostCheck", "check_header",
           "content_disposition", "error_body", "guarded_protocol", "is_loopback", "parse_json_body", "refusal"]
