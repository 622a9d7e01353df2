"""Who may talk to the ground station: bind policy, bearer token, CORS (docs/reliability.md §Security).

* **Loopback by default.** ``check_bind(host, token)`` refuses, with a message saying what to do, a REST
  bind beyond loopback (0.0.0.0, a LAN address, a hostname that is not localhost) unless a token is set.
  The dashboard (viser) cannot check a token itself: when it must be protected (beyond loopback, or
  ``require_token``), ``dashboard_needs_proxy`` says so and ``web.auth_proxy`` serves it behind a token-checking
  reverse proxy (viser itself stays on 127.0.0.1); ``check_dashboard_bind`` refuses that without a token.
* **Token.** ``SecuritySettings.token`` (or ``token_file``: the token on its first line; keep it mode 0600).
  With a token set, every state-changing request (POST/PUT/PATCH/DELETE) needs ``Authorization: Bearer
  <token>``; beyond loopback *every* request does, websockets included (``?token=`` is accepted there, as
  browsers cannot set headers on a websocket). ``require_token`` makes state changes need it even on
  loopback, and refuses them all when no token is configured. Refusals are 401 with ``WWW-Authenticate``.
  Tokens are compared in constant time (``hmac.compare_digest``).
* **CORS** is closed: no ``Access-Control-Allow-Origin`` is ever sent unless ``cors_origins`` lists origins.
* **Request guard** (``RequestGuard``, outermost, always installed; docs/reliability.md §Threat model):

  - *Host allow-list* on a loopback bind (DNS rebinding: a foreign page whose name now resolves to 127.0.0.1
    sends ``Host: evil.example``): only ``localhost``, ``*.localhost``, loopback addresses and
    ``allowed_hosts``; 403 otherwise (HTTP and websockets).
  - *Cross-site state changes*: a POST/PUT/PATCH/DELETE whose ``Origin`` is not this server (nor a listed
    ``cors_origins``), or whose ``Sec-Fetch-Site`` is ``cross-site``/``same-site``, gets 403; a websocket
    whose ``Origin`` is foreign is closed before it is accepted (403 on the handshake).
  - *JSON only*: a state change without ``Content-Type: application/json`` gets 415 (a browser cannot send
    that cross-site without a CORS preflight, which is refused: the "simple" text/plain POST is not). One
    exception: no Content-Type and no body from the server's own page (the OpenAPI page's "Try it out").
  - *Body size*: over ``MAX_BODY_BYTES`` (1 MiB) gets 413, by ``Content-Length`` before anything is read,
    and for a chunked body as soon as the bytes read pass the limit (the rest is never read).
  - *Non-finite numbers* (``NaN``, ``Infinity``, ``-Infinity``, ``1e999``, an integer beyond the float range)
    anywhere in a JSON body get 422 naming the field, before any handler sees them.
  - *Refusals are audited*: every 400/401/403/405/413/415/422 answer that no command record covers goes to
    ``audit.jsonl`` with the client, origin, user agent and reason (``audit.refusal_record``; rate-limited).

Pure policy plus two ASGI middlewares; no global state. ``api.create_app(..., security=...)`` installs them.
"""

from __future__ import annotations

import functools
import hmac
import ipaddress
import json
import logging
import math
import sys
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from pydantic import BaseModel, ConfigDict, Field, SecretStr

log = logging.getLogger(__name__)

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
MIN_TOKEN_CHARS = 16
MAX_BODY_BYTES = 1 << 20  # a request body over this gets 413 (the largest real one, a planner text, is < 30 kB)
REFUSAL_STATUSES = frozenset({400, 401, 403, 405, 413, 415, 422})  # audited when no command record covers them
SCOPE_COMMAND_AUDITED = "gs.command_audited"  # set in the ASGI scope once a command record covers the request

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


class SecurityError(RuntimeError):
    """A configuration the security policy refuses (the message says why and what to do)."""


class InsecureBindError(SecurityError):
    """A bind beyond loopback without the authentication it needs."""


class SecuritySettings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    token: SecretStr | None = Field(None, description="bearer token for REST (>= 16 characters); or token_file")
    token_file: Path | None = Field(None, description="file whose first line is the token (keep it mode 0600)")
    require_token: bool = Field(False, description="state changes need the token even on loopback")
    cors_origins: tuple[str, ...] = Field((), description="origins allowed cross-origin requests (none: CORS closed)")
    allowed_hosts: tuple[str, ...] = Field(
        (), description="extra names accepted in the Host header on a loopback bind (localhost and loopback "
                        "addresses always are); beyond loopback, if given, the only ones accepted")


def resolve_token(cfg: SecuritySettings, beyond_loopback: bool = False) -> str | None:
    """The configured token (``token`` wins over ``token_file``), or None. Raises ``SecurityError`` if unusable.

    A token file others can read (any group/other bit) is refused when the server is reachable beyond loopback
    (``beyond_loopback``): anyone with a shell on the machine could read it and fly; on loopback, a warning."""
    tok: str | None = None
    if cfg.token is not None:
        tok = cfg.token.get_secret_value().strip()
    elif cfg.token_file is not None:
        try:
            lines = cfg.token_file.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise SecurityError(f"cannot read the token file {cfg.token_file}: {exc.strerror or exc}") from exc
        tok = lines[0].strip() if lines else ""
        try:
            mode = cfg.token_file.stat().st_mode & 0o777
        except OSError:
            mode = 0
        if mode & 0o077:
            if beyond_loopback:
                raise SecurityError(f"the token file {cfg.token_file} has mode {mode:o}: others on this machine can "
                                    f"read it. Refusing to serve beyond loopback with it: chmod 600 {cfg.token_file}")
            log.warning("token file %s is readable by others (mode %o): chmod 600 it", cfg.token_file, mode)
    if tok is not None and len(tok) < MIN_TOKEN_CHARS:
        raise SecurityError(f"the API token must have at least {MIN_TOKEN_CHARS} characters (got {len(tok)}); "
                            "generate one with: python -c 'import secrets; print(secrets.token_urlsafe(32))'")
    return tok


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'; False for wildcards (0.0.0.0, ::, ''), LAN addresses, names."""
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False  # a hostname: it may resolve anywhere


def check_bind(host: str, token: str | None, what: str = "REST API") -> None:
    """Refuse a bind beyond loopback without a token (``InsecureBindError`` with the remedy)."""
    if is_loopback(host) or token:
        return
    raise InsecureBindError(
        f"refusing to serve the {what} on {host!r}: beyond loopback anyone on the network could fly the vehicle. "
        "Set a token (api.security.token_file = \"...\" in the config, or GS_API__SECURITY__TOKEN) and send it as "
        "'Authorization: Bearer <token>', or bind 127.0.0.1.")


def dashboard_needs_proxy(host: str, cfg: SecuritySettings) -> bool:
    """The dashboard must sit behind the token proxy (``web.auth_proxy``): bound beyond loopback, or every
    state change needs the token (``require_token``: the dashboard's buttons are state changes)."""
    return not is_loopback(host) or cfg.require_token


def check_dashboard_bind(host: str, cfg: SecuritySettings | None = None) -> str | None:
    """The token the dashboard proxy must require (None: no proxy needed, plain loopback).

    Raises ``InsecureBindError`` when the dashboard needs the proxy but no token is configured (the message
    says what to set), ``SecurityError`` for an unusable token."""
    cfg = cfg if cfg is not None else SecuritySettings()
    if not dashboard_needs_proxy(host, cfg):
        return None
    token = resolve_token(cfg, beyond_loopback=not is_loopback(host))
    if token:
        return token
    if is_loopback(host):
        where, other = ("with api.security.require_token set: its buttons change state",
                        "or unset require_token")
    else:
        where, other = (f"on {host!r}: beyond loopback anyone on the network could fly the vehicle",
                        "or bind 127.0.0.1 and use 'ssh -L 8080:127.0.0.1:8080'")
    raise InsecureBindError(
        f"refusing to serve the dashboard {where}, and no token is configured. Set one (api.security.token_file "
        "= \"...\" in the config, or GS_API__SECURITY__TOKEN): the dashboard then asks for it (open "
        f"http://<host>:<port>/?token=<token> once), {other}.")


def bearer_ok(header_value: str | None, token: str) -> bool:
    """``Authorization`` header value carries ``token`` (constant-time compare)."""
    if not header_value:
        return False
    scheme, _, value = header_value.partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(value.strip().encode(), token.encode())


class AuthMiddleware:
    """ASGI middleware applying the token policy to HTTP requests and websockets.

    ``protect_reads``: every request needs the token (the server is bound beyond loopback).
    """

    def __init__(self, app: ASGIApp, token: str | None, require_token: bool = False,
                 protect_reads: bool = False) -> None:
        self.app = app
        self.token = token
        self.require_token = require_token
        self.protect_reads = protect_reads
        self.refused = 0

    def _needs_token(self, scope: Scope) -> bool:
        if scope["type"] == "websocket":
            return self.protect_reads
        method = str(scope.get("method", "GET")).upper()
        if method in STATE_CHANGING:
            return self.token is not None or self.require_token
        return self.protect_reads

    def _authorised(self, scope: Scope) -> bool:
        if self.token is None:
            return False
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        if bearer_ok(headers.get("authorization"), self.token):
            return True
        if scope["type"] == "websocket":
            q = parse_qs(scope.get("query_string", b"").decode("latin-1"))
            given = (q.get("token") or [""])[0]
            return bool(given) and hmac.compare_digest(given.encode(), self.token.encode())
        return False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not self._needs_token(scope) or self._authorised(scope):
            await self.app(scope, receive, send)
            return
        self.refused += 1
        why = ("no API token is configured and api.security.require_token is set: state changes are refused"
               if self.token is None else "missing or wrong token: send 'Authorization: Bearer <token>'")
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": "unauthorised"})
            return
        body = json.dumps({"detail": why}).encode()
        await send({"type": "http.response.start", "status": 401,
                    "headers": [(b"content-type", b"application/json"), (b"www-authenticate", b"Bearer"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


# ------------------------------------------------------------------------------------------ request guard
_FLOAT_MAX = sys.float_info.max
_DEFAULT_PORTS = {"http": "80", "https": "443", "ws": "80", "wss": "443"}
OnRefusal = Callable[[Scope, int, str], None]  # (scope, HTTP status, reason): the audit hook


def _headers(scope: Scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", []):
        name = k.decode("latin-1").lower()
        out[name] = f"{out[name]}, {v.decode('latin-1')}" if name in out else v.decode("latin-1")
    return out


def host_name(host_header: str) -> str:
    """The name in a ``Host`` header, lower case, without the port (``[::1]:8000`` -> ``::1``)."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    if h.count(":") == 1:
        return h.partition(":")[0]
    return h  # a bare IPv6 address, or a name without a port


def host_allowed(host_header: str, allowed: Iterable[str] = ()) -> bool:
    """A loopback server's Host allow-list (DNS rebinding): localhost, ``*.localhost`` (RFC 6761: never leaves
    the machine), a loopback address, or a name in ``allowed``."""
    name = host_name(host_header)
    if not name:
        return False
    if name in {a.strip().lower() for a in allowed}:
        return True
    return name == "localhost" or name.endswith(".localhost") or is_loopback(name)


@functools.lru_cache(maxsize=256)
def _host_allowed_cached(host_header: str, allowed: tuple[str, ...]) -> bool:
    return host_allowed(host_header, allowed)


def _origin_key(scheme: str, netloc: str) -> str:
    netloc = netloc.strip().lower()
    host, sep, port = netloc.rpartition(":")
    if sep and "]" not in port and port == _DEFAULT_PORTS.get(scheme, ""):
        netloc = host
    return netloc


def same_origin(origin: str, host_header: str) -> bool:
    """``Origin`` names this server (its host and port, as the ``Host`` header gives them)."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null" (sandboxed frames, file://), or garbage
    return _origin_key(parts.scheme, parts.netloc) == _origin_key(parts.scheme, host_header)


def cross_site_reason(headers: dict[str, str], allowed_origins: Iterable[str] = ()) -> str:
    """Why a request is cross-site ("" when it is not): a foreign ``Origin`` or a ``Sec-Fetch-Site`` other than
    same-origin/none. A listed origin (``cors_origins``) is not foreign. Scripts send neither header."""
    origin = headers.get("origin")
    listed = origin is not None and origin.strip().rstrip("/") in {o.rstrip("/") for o in allowed_origins}
    if listed:
        return ""
    if origin is not None and not same_origin(origin, headers.get("host", "")):
        return f"cross-site request refused: Origin {origin[:100]!r} is not this server"
    site = headers.get("sec-fetch-site", "").strip().lower()
    if site and site not in ("same-origin", "none"):
        return f"cross-site request refused (Sec-Fetch-Site: {site[:20]})"
    return ""


def is_json_media(content_type: str | None) -> bool:
    """``application/json`` or ``application/<x>+json`` (parameters such as charset ignored)."""
    if not content_type:
        return False
    media = content_type.partition(";")[0].strip().lower()
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


def non_finite_paths(value: Any, limit: int = 10) -> list[tuple[tuple[str | int, ...], str]]:
    """Where a parsed JSON document holds a number that is not a finite float (NaN, +-Infinity, 1e999 -> inf, an
    integer beyond the float range): [(path, what)], at most ``limit``. Iterative (no recursion limit)."""
    out: list[tuple[tuple[str | int, ...], str]] = []
    stack: list[tuple[tuple[str | int, ...], Any]] = [((), value)]
    while stack and len(out) < limit:
        path, v = stack.pop()
        if isinstance(v, float):
            if not math.isfinite(v):
                out.append((path, repr(v).replace("inf", "Infinity").replace("nan", "NaN")))
        elif isinstance(v, int) and not isinstance(v, bool):
            if abs(v) > _FLOAT_MAX:
                out.append((path, "an integer beyond the float range"))
        elif isinstance(v, dict):
            stack.extend(((*path, str(k)), x) for k, x in reversed(list(v.items())))
        elif isinstance(v, list):
            stack.extend(((*path, i), x) for i, x in reversed(list(enumerate(v))))
    return out


def _parse_json_lenient(body: bytes) -> Any:
    """Python's parser as FastAPI uses it (it accepts NaN/Infinity); raises ValueError/RecursionError."""
    return json.loads(body, parse_constant=float)


def _own_page_without_body(headers: dict[str, str]) -> bool:
    """A bodyless state change with no Content-Type at all from a page the browser says is this server's own
    (``Origin`` is this server, or ``Sec-Fetch-Site: same-origin``): the OpenAPI page's "Try it out" of a route
    without a body sends no Content-Type. A script (no Origin) must send ``application/json``; a cross-site page
    was refused before this (its Origin); a text/plain or form body never passes."""
    if "content-type" in headers or headers.get("content-length", "0").strip() not in ("", "0") \
            or "transfer-encoding" in headers:
        return False
    origin = headers.get("origin")
    if origin is not None:
        return same_origin(origin, headers.get("host", ""))
    return headers.get("sec-fetch-site", "").strip().lower() == "same-origin"


async def _json_reply(send: Send, status: int, payload: Any, extra: list[tuple[bytes, bytes]] | None = None) -> None:
    body = json.dumps(payload, allow_nan=False).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               *(extra or [])]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class RequestGuard:
    """ASGI middleware (outermost): Host allow-list, cross-site state changes, JSON content type, body size,
    non-finite numbers; audits refusals (its own and those of everything inside it). See the module doc."""

    def __init__(self, app: ASGIApp, check_host: bool = True, allowed_hosts: tuple[str, ...] = (),
                 cors_origins: tuple[str, ...] = (), max_body_bytes: int = MAX_BODY_BYTES,
                 on_refusal: OnRefusal | None = None) -> None:
        self.app = app
        self.check_host = check_host
        self.allowed_hosts = allowed_hosts
        self.cors_origins = cors_origins
        self.max_body_bytes = max_body_bytes
        self.on_refusal = on_refusal
        self.refused: dict[int, int] = {}  # HTTP status -> how many the guard itself answered

    def _host_reason(self, headers: dict[str, str]) -> str:
        host = headers.get("host", "")
        if self.check_host and not _host_allowed_cached(host, self.allowed_hosts):
            return (f"Host {host[:100]!r} is not allowed (DNS rebinding?): use http://127.0.0.1:<port> or "
                    "http://localhost:<port>, or list the name in api.security.allowed_hosts")
        if not self.check_host and self.allowed_hosts and not host_allowed(host, self.allowed_hosts):
            return f"Host {host[:100]!r} is not in api.security.allowed_hosts"
        return ""

    def _audit(self, scope: Scope, status: int, reason: str) -> None:
        if self.on_refusal is not None:
            try:
                self.on_refusal(scope, status, reason)
            except Exception:  # the audit must never break a reply
                log.exception("refusal audit failed")

    async def _refuse(self, scope: Scope, send: Send, status: int, reason: str,
                      detail: Any = None, close: bool = False) -> None:
        self.refused[status] = self.refused.get(status, 0) + 1
        scope[SCOPE_COMMAND_AUDITED] = True  # recorded here, not again by the response observer
        self._audit(scope, status, reason)
        await _json_reply(send, status, {"detail": reason if detail is None else detail},
                          [(b"connection", b"close")] if close else None)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        reason = self._host_reason(headers)
        if reason:
            await self._refuse(scope, send, 403, reason)
            return
        method = str(scope.get("method", "GET")).upper()
        changing = method in STATE_CHANGING
        if changing:
            reason = cross_site_reason(headers, self.cors_origins)
            if reason:
                await self._refuse(scope, send, 403, reason)
                return
            if not is_json_media(headers.get("content-type")) and not _own_page_without_body(headers):
                got = headers.get("content-type")
                await self._refuse(scope, send, 415, "state changes need 'Content-Type: application/json' (got "
                                   f"{got[:60]!r})" if got else "state changes need 'Content-Type: "
                                   "application/json' (none given), even without a body")
                return
        length_text = headers.get("content-length")
        length = 0
        if length_text is not None:
            if not length_text.strip().isdigit():
                await self._refuse(scope, send, 400, f"bad Content-Length {length_text[:40]!r}", close=True)
                return
            length = int(length_text)
            if length > self.max_body_bytes:
                await self._refuse(scope, send, 413, f"request body of {length} bytes is over the limit of "
                                   f"{self.max_body_bytes} bytes", close=True)
                return
        if length == 0 and "transfer-encoding" not in headers:
            await self.app(scope, receive, self._observer(scope, send))
            return
        messages: list[Message] = []
        total = 0
        while True:  # bounded read: a chunked body stops being read once it passes the limit
            msg = await receive()
            messages.append(msg)
            if msg["type"] != "http.request":
                break
            total += len(msg.get("body", b""))
            if total > self.max_body_bytes:
                await self._refuse(scope, send, 413, f"request body over the limit of {self.max_body_bytes} bytes "
                                   "(chunked)", close=True)
                return
            if not msg.get("more_body", False):
                break
        if changing and total:
            body = b"".join(m.get("body", b"") for m in messages if m["type"] == "http.request")
            try:
                bad = non_finite_paths(_parse_json_lenient(body))
            except (ValueError, RecursionError):
                bad = []  # not JSON (or too deep): FastAPI answers it (422 json_invalid / 400)
            if bad:
                detail = [{"type": "finite_number", "loc": ["body", *path], "input": what,
                           "msg": f"Input should be a finite number (got {what})"} for path, what in bad]
                where = ", ".join("/".join(str(x) for x in p) or "body" for p, _ in bad)
                await self._refuse(scope, send, 422, f"non-finite number in the body at {where}", detail)
                return
        replay = iter(messages)

        async def replayed() -> Message:
            nxt = next(replay, None)
            return nxt if nxt is not None else await receive()

        await self.app(scope, replayed, self._observer(scope, send))

    def _observer(self, scope: Scope, send: Send) -> Send:
        """``send`` wrapped to audit a refusal answered further in (401, FastAPI's 422, ...)."""
        if self.on_refusal is None:
            return send
        state: dict[str, Any] = {"status": 0, "body": b""}

        async def observe(message: Message) -> None:
            if message["type"] == "http.response.start":
                state["status"] = int(message.get("status", 0))
            elif message["type"] == "http.response.body" and state["status"] in REFUSAL_STATUSES:
                if len(state["body"]) < 512:
                    state["body"] += bytes(message.get("body", b""))[:512]
                if not message.get("more_body", False) and not scope.get(SCOPE_COMMAND_AUDITED):
                    self._audit(scope, state["status"], state["body"][:512].decode("utf-8", "replace"))
            await send(message)

        return observe

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = _headers(scope)
        reason = self._host_reason(headers)
        origin = headers.get("origin")
        if not reason and origin is not None and origin.strip().rstrip("/") not in {
                o.rstrip("/") for o in self.cors_origins} and not same_origin(origin, headers.get("host", "")):
            reason = f"cross-origin websocket refused: Origin {origin[:100]!r} is not this server"
        if reason:
            self.refused[403] = self.refused.get(403, 0) + 1
            self._audit(scope, 403, reason)
            await send({"type": "websocket.close", "code": 1008, "reason": "forbidden"})
            return
        if self.on_refusal is None:
            await self.app(scope, receive, send)
            return
        accepted = {"yes": False}

        async def observe(message: Message) -> None:
            if message["type"] == "websocket.accept":
                accepted["yes"] = True
            elif message["type"] == "websocket.close" and not accepted["yes"]:
                self._audit(scope, 403, f"websocket refused: {message.get('reason') or 'closed before accept'}")
            await send(message)

        await self.app(scope, receive, observe)


def install(app: Any, cfg: SecuritySettings, host: str = "127.0.0.1", on_refusal: OnRefusal | None = None,
            max_body_bytes: int = MAX_BODY_BYTES) -> str | None:
    """Apply the policy to a FastAPI ``app`` served on ``host``: bind check, token middleware, CORS, and the
    request guard outermost (``on_refusal``: the audit hook for every refused request).

    Returns the token in use (None: none). Raises ``InsecureBindError`` / ``SecurityError``.
    """
    loopback = is_loopback(host)
    token = resolve_token(cfg, beyond_loopback=not loopback)
    check_bind(host, token)
    if cfg.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=list(cfg.cors_origins), allow_credentials=False,
                           allow_methods=["GET", "POST", "PUT"], allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(AuthMiddleware, token=token, require_token=cfg.require_token, protect_reads=not loopback)
    app.add_middleware(RequestGuard, check_host=loopback, allowed_hosts=cfg.allowed_hosts,
                       cors_origins=cfg.cors_origins, max_body_bytes=max_body_bytes, on_refusal=on_refusal)
    return token
