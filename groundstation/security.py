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

Pure policy plus one ASGI middleware; no global state. ``api.create_app(..., security=...)`` installs it.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
from collections.abc import Awaitable, Callable, MutableMapping
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

from pydantic import BaseModel, ConfigDict, Field, SecretStr

log = logging.getLogger(__name__)

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
MIN_TOKEN_CHARS = 16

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


def resolve_token(cfg: SecuritySettings) -> str | None:
    """The configured token (``token`` wins over ``token_file``), or None. Raises ``SecurityError`` if unusable."""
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
            if cfg.token_file.stat().st_mode & 0o077:
                log.warning("token file %s is readable by others: chmod 600 it", cfg.token_file)
        except OSError:
            pass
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
    token = resolve_token(cfg)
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


def install(app: Any, cfg: SecuritySettings, host: str = "127.0.0.1") -> str | None:
    """Apply the policy to a FastAPI ``app`` served on ``host``: bind check, token middleware, CORS.

    Returns the token in use (None: none). Raises ``InsecureBindError`` / ``SecurityError``.
    """
    token = resolve_token(cfg)
    check_bind(host, token)
    if cfg.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=list(cfg.cors_origins), allow_credentials=False,
                           allow_methods=["GET", "POST", "PUT"], allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(AuthMiddleware, token=token, require_token=cfg.require_token,
                       protect_reads=not is_loopback(host))
    return token
