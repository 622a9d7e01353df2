"""An authenticating reverse proxy in front of the dashboard (docs/reliability.md §Security, §Threat model).

viser cannot check a token, an Origin or a Host, so the dashboard is always served through this proxy: viser
listens on 127.0.0.1 on a free port and this proxy listens on the requested host/port. Each connection's first
HTTP request head is parsed (h11) and checked; an accepted connection is then forwarded byte for byte both ways
(HTTP assets and the websocket upgrade alike: the upgrade is an HTTP request, the frames after it are just
bytes). The forwarded head carries ``X-GS-Proxy: <secret>`` (``upstream_secret``): the dashboard closes any
viser websocket without it, so a page that finds viser's own port on 127.0.0.1 gets nothing either.

Checked on every connection, token or not:

* **Host** (``check_host``, a loopback listener): ``localhost``, ``*.localhost``, a loopback address or a name in
  ``allowed_hosts``; else 403 (DNS rebinding: a foreign page whose name now resolves to 127.0.0.1);
* **Origin** of a websocket upgrade: it must be the ``Host`` it was sent to; else 403 (cross-site websocket
  hijacking: another site's page in the operator's browser must not drive the vehicle).

With a token (bound beyond loopback, or ``api.security.require_token``), also one of, the token compared in
constant time:

* ``Authorization: Bearer <token>`` on any request (scripts, tests);
* ``?token=<token>`` on a page load: answered with ``303 See Other`` to the same URL without the token and
  an ``HttpOnly; SameSite=Strict`` session cookie, so the token leaves the address bar and the history;
* that cookie, which the browser then sends with every asset and with the websocket upgrade. Its value is a
  random session id (``secrets``) that this proxy issued and that expires after ``session_max_age_s`` (12 h by
  default; ``Max-Age`` tells the browser too); a restart forgets every session;
* ``?token=<token>`` on the websocket upgrade itself (clients that cannot set headers or cookies).

Without valid credentials: 401 with a plain-text message saying what to send (403 for a wrong token or an expired
session). Every wait has a timeout (the request head: ``head_timeout_s``; connecting to viser:
``connect_timeout_s``), heads are limited to 16 KiB, and at most ``max_connections`` are open at once (503
beyond).

A connection is authorised once, by its first request: everything after it on that TCP connection comes
from the same peer (viser closes plain HTTP connections after one response anyway).

The proxy runs on its own thread and event loop, never the control loop's. ``AuthProxy.start()`` binds
(``OSError`` if it cannot) and ``stop()`` closes every connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum
from urllib.parse import parse_qsl, urlencode, urlsplit

import h11

log = logging.getLogger(__name__)

COOKIE_NAME = "gs_dashboard_session"
PROXY_HEADER = "x-gs-proxy"  # added to every forwarded head: the upstream's proof that it came through here
SESSION_MAX_AGE_S = 12 * 3600.0
MAX_SESSIONS = 256  # the oldest is forgotten beyond
MAX_HEAD_BYTES = 16 * 1024
_CHUNK = 64 * 1024


class Verdict(Enum):
    FORWARD = "forward"  # authorised: pass the connection through
    SET_COOKIE = "set_cookie"  # a good ?token= on a page load: 303 to the URL without it, with the cookie
    UNAUTHORISED = "unauthorised"  # 401: no credentials
    FORBIDDEN = "forbidden"  # 403: a wrong token, or a cross-origin websocket


@dataclass(frozen=True, slots=True)
class Decision:
    verdict: Verdict
    message: str = ""  # for a refusal: what to do (sent as the body)
    location: str = ""  # SET_COOKIE: where to redirect


@dataclass(frozen=True, slots=True)
class ProxyStats:
    accepted: int  # connections accepted
    forwarded: int  # connections passed through to the upstream
    refused: int  # 401/403/400/503 answers
    redirected: int  # ?token= page loads answered with the cookie
    open: int  # connections open now
    bytes_up: int  # client -> upstream
    bytes_down: int  # upstream -> client


class SessionStore:
    """Random session ids issued on a good ``?token=``, each valid for ``max_age_s`` (thread-safe, bounded).

    Only a hash of each id is kept; a look-up hashes the given value (no timing leak of the stored ids)."""

    def __init__(self, max_age_s: float = SESSION_MAX_AGE_S, max_sessions: int = MAX_SESSIONS,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (max_age_s > 0 and max_sessions > 0):
            raise ValueError("max_age_s and max_sessions must be > 0")
        self.max_age_s, self.max_sessions, self._clock = max_age_s, max_sessions, clock
        self._expiry: OrderedDict[bytes, float] = OrderedDict()  # sha256(id) -> expiry (clock), oldest first
        self._lock = threading.Lock()

    @staticmethod
    def _key(value: str) -> bytes:
        return hashlib.sha256(value.encode("utf-8", "replace")).digest()

    def new(self) -> str:
        sid = secrets.token_urlsafe(32)
        with self._lock:
            self._expiry[self._key(sid)] = self._clock() + self.max_age_s
            while len(self._expiry) > self.max_sessions:
                self._expiry.popitem(last=False)
        return sid

    def valid(self, value: str) -> bool:
        now = self._clock()
        with self._lock:
            key = self._key(value)
            expiry = self._expiry.get(key)
            if expiry is None:
                return False
            if now >= expiry:
                del self._expiry[key]
                return False
            return True

    def __len__(self) -> int:
        return len(self._expiry)


def _same(given: str, expected: str) -> bool:
    return hmac.compare_digest(given.encode(), expected.encode())


def _cookies(header: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in header.split(";"):
        name, sep, value = part.strip().partition("=")
        if sep and name:
            out.setdefault(name, value.strip().strip('"'))
    return out


def _host_name(host: str) -> str:
    h = host.strip().lower()
    if h.startswith("["):
        return h[1:h.find("]")] if "]" in h else h[1:]
    return h.partition(":")[0] if h.count(":") == 1 else h


def loopback_host_ok(host: str, allowed: Iterable[str] = ()) -> bool:
    """A loopback listener's Host allow-list: localhost, ``*.localhost``, a loopback address, or ``allowed``."""
    import ipaddress

    name = _host_name(host)
    if not name:
        return False
    if name in {a.strip().lower() for a in allowed} or name == "localhost" or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def _origin_matches(origin: str, host: str) -> bool:
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False

    def key(netloc: str) -> str:
        netloc = netloc.strip().lower()
        default = {"http": "80", "https": "443"}[parts.scheme]
        return netloc[: -len(default) - 1] if netloc.endswith(f":{default}") else netloc

    return key(parts.netloc) == key(host)


def decide(target: str, headers: dict[str, str], token: str | None, what: str = "dashboard",
           session_ok: Callable[[str], bool] | None = None, check_host: bool = False,
           allowed_hosts: Iterable[str] = ()) -> Decision:
    """The policy for one request head. ``headers``: lower-case names; repeated ones joined by ", " (cookies by
    "; "). ``token`` None: no credentials needed (plain loopback), Host and Origin still checked. ``session_ok``:
    is this cookie value a live session (``SessionStore.valid``)."""
    host = headers.get("host", "")
    if check_host and not loopback_host_ok(host, allowed_hosts):
        return Decision(Verdict.FORBIDDEN, f"Host {host[:100]!r} is not allowed for the {what} (DNS rebinding?): open "
                                           "it as http://127.0.0.1:<port> or http://localhost:<port>, or list the "
                                           "name in api.security.allowed_hosts")
    parts = urlsplit(target)
    query = parse_qsl(parts.query, keep_blank_values=True)
    given = [v for k, v in query if k == "token"]
    is_ws = "websocket" in headers.get("upgrade", "").lower()
    if is_ws:
        origin = headers.get("origin")
        if origin is not None and not _origin_matches(origin, host):
            return Decision(Verdict.FORBIDDEN, f"cross-origin websocket refused: Origin {origin[:100]!r} is not this "
                                               f"{what} ({host[:100]!r})")
    if token is None:
        return Decision(Verdict.FORWARD)
    auth = headers.get("authorization", "")
    scheme, _, value = auth.partition(" ")
    if scheme.lower() == "bearer":
        if _same(value.strip(), token):
            return Decision(Verdict.FORWARD)
        return Decision(Verdict.FORBIDDEN, f"wrong token for the {what} (Authorization: Bearer ...)")
    if given:
        if not _same(given[0], token):
            return Decision(Verdict.FORBIDDEN, f"wrong token for the {what} (?token=...)")
        if is_ws:
            return Decision(Verdict.FORWARD)
        rest = urlencode([(k, v) for k, v in query if k != "token"])
        return Decision(Verdict.SET_COOKIE, location=(parts.path or "/") + (f"?{rest}" if rest else ""))
    cookie = _cookies(headers.get("cookie", "")).get(COOKIE_NAME)
    if cookie is not None:
        if session_ok is not None and session_ok(cookie):
            return Decision(Verdict.FORWARD)
        return Decision(Verdict.FORBIDDEN, f"the {what} session has expired or is not valid (or the station "
                                           "restarted): open the page again with ?token=<token>")
    return Decision(Verdict.UNAUTHORISED, f"the {what} needs the API token: open this address once with "
                                          "?token=<token> appended (a session cookie then keeps it), or send "
                                          "'Authorization: Bearer <token>'")


def _header_dict(raw: list[tuple[bytes, bytes]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in raw:
        name, value = k.decode("latin-1").lower(), v.decode("latin-1")
        out[name] = f"{out[name]}{'; ' if name == 'cookie' else ', '}{value}" if name in out else value
    return out


def _response(status: int, reason: bytes, body: str, extra: list[tuple[str, str]] | None = None) -> bytes:
    """A complete HTTP/1.1 response (closing the connection), framed by h11."""
    conn = h11.Connection(h11.SERVER)
    conn.receive_data(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # h11 frames a response only after a request
    conn.next_event()
    data = body.encode()
    headers = [("content-type", "text/plain; charset=utf-8"), ("content-length", str(len(data))),
               ("cache-control", "no-store"), ("connection", "close"), *(extra or [])]
    out = conn.send(h11.Response(status_code=status, reason=reason, headers=headers)) or b""
    out += conn.send(h11.Data(data=data)) or b""
    out += conn.send(h11.EndOfMessage()) or b""
    return out


class AuthProxy:
    """Token-checking TCP proxy ``listen_host:listen_port`` -> ``upstream_host:upstream_port`` (see module doc)."""

    def __init__(self, listen_host: str, listen_port: int, upstream_host: str, upstream_port: int,
                 token: str | None, *, what: str = "dashboard", head_timeout_s: float = 10.0,
                 connect_timeout_s: float = 5.0, max_connections: int = 128, check_host: bool = False,
                 allowed_hosts: Iterable[str] = (), session_max_age_s: float = SESSION_MAX_AGE_S,
                 upstream_secret: str | None = None) -> None:
        if token is not None and not token:
            raise ValueError("AuthProxy: the token must not be empty (None: no token)")
        if not (head_timeout_s > 0 and connect_timeout_s > 0 and max_connections > 0):
            raise ValueError("timeouts and max_connections must be > 0")
        self.listen_host, self.upstream_host, self.upstream_port = listen_host, upstream_host, upstream_port
        self._listen_port = listen_port
        self._token = token
        self.what = what
        self.check_host, self.allowed_hosts = check_host, tuple(allowed_hosts)
        self.sessions = SessionStore(session_max_age_s)
        self._upstream_secret = upstream_secret
        self.head_timeout_s, self.connect_timeout_s, self.max_connections = (head_timeout_s, connect_timeout_s,
                                                                              max_connections)
        self._port = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._n = {"accepted": 0, "forwarded": 0, "refused": 0, "redirected": 0, "up": 0, "down": 0}

    # ------------------------------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port bound (useful with ``listen_port`` 0)."""
        return self._port

    def start(self, timeout_s: float = 5.0) -> None:
        """Bind and serve on a thread of its own; raises the bind's ``OSError`` (port taken, bad address)."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=f"gs-{self.what}-auth-proxy", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError(f"the {self.what} proxy did not start within {timeout_s} s")
        if self._error is not None:
            self._thread.join(timeout=1.0)
            raise self._error

    def stop(self) -> None:
        """Close the listener and every connection (idempotent; never raises)."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(timeout=3.0)

    def stats(self) -> ProxyStats:
        n = self._n
        return ProxyStats(n["accepted"], n["forwarded"], n["refused"], n["redirected"], len(self._tasks),
                          n["up"], n["down"])

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to start(); the thread ends either way
            if not self._ready.is_set():
                self._error = exc
            else:
                log.exception("%s proxy stopped", self.what)
        finally:
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        server = await asyncio.start_server(self._accept, self.listen_host, self._listen_port, limit=4 * _CHUNK)
        self._port = server.sockets[0].getsockname()[1]
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            server.close()
            for task in list(self._tasks):
                task.cancel()
            if self._tasks:
                await asyncio.wait(list(self._tasks), timeout=2.0)
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 1.0)

    # ------------------------------------------------------------------------------------------ connections
    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self._n["accepted"] += 1
        try:
            if len(self._tasks) > self.max_connections:
                await self._answer(writer, 503, b"Service Unavailable", f"too many {self.what} connections")
                return
            await self._serve(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.CancelledError):
            pass
        except Exception:
            log.exception("%s proxy: connection failed", self.what)
        finally:
            self._tasks.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def _answer(self, writer: asyncio.StreamWriter, status: int, reason: bytes, body: str,
                      extra: list[tuple[str, str]] | None = None) -> None:
        self._n["refused" if status >= 400 else "redirected"] += 1
        writer.write(_response(status, reason, body + "\n", extra))
        with contextlib.suppress(ConnectionError):
            await asyncio.wait_for(writer.drain(), self.head_timeout_s)

    async def _read_head(self, reader: asyncio.StreamReader) -> tuple[h11.Request | None, bytes, str]:
        """(request, raw bytes read, error): the first request head within the timeout and size limit."""
        conn = h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_HEAD_BYTES)
        raw = b""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.head_timeout_s
        while True:
            try:
                event = conn.next_event()
            except h11.RemoteProtocolError as exc:
                return None, raw, f"bad request: {exc}"
            if isinstance(event, h11.Request):
                return event, raw, ""
            if event is not h11.NEED_DATA:
                return None, raw, ""  # the peer closed before a request
            left = deadline - loop.time()
            if left <= 0:
                return None, raw, "timeout"
            if len(raw) > MAX_HEAD_BYTES:
                return None, raw, f"bad request: request head larger than {MAX_HEAD_BYTES} bytes"
            try:
                chunk = await asyncio.wait_for(reader.read(MAX_HEAD_BYTES + 1 - len(raw)), left)
            except TimeoutError:
                return None, raw, "timeout"
            raw += chunk
            conn.receive_data(chunk)  # b"" = EOF

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        request, raw, error = await self._read_head(reader)
        if request is None:
            if error and error != "timeout":
                await self._answer(writer, 400, b"Bad Request", error)
            elif error:
                self._n["refused"] += 1
            return
        decision = decide(request.target.decode("latin-1"), _header_dict(list(request.headers)), self._token,
                          self.what, self.sessions.valid, self.check_host, self.allowed_hosts)
        if decision.verdict is Verdict.UNAUTHORISED:
            await self._answer(writer, 401, b"Unauthorized", decision.message, [("www-authenticate", "Bearer")])
            return
        if decision.verdict is Verdict.FORBIDDEN:
            await self._answer(writer, 403, b"Forbidden", decision.message)
            return
        if decision.verdict is Verdict.SET_COOKIE:
            max_age = int(self.sessions.max_age_s)
            cookie = f"{COOKIE_NAME}={self.sessions.new()}; Path=/; Max-Age={max_age}; HttpOnly; SameSite=Strict"
            await self._answer(writer, 303, b"See Other", "authorised: continue to the dashboard",
                               [("location", decision.location), ("set-cookie", cookie)])
            return
        try:
            up_reader, up_writer = await asyncio.wait_for(
                asyncio.open_connection(self.upstream_host, self.upstream_port), self.connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            await self._answer(writer, 502, b"Bad Gateway", f"the {self.what} is not reachable: {exc}")
            return
        self._n["forwarded"] += 1
        try:
            raw = self._mark(raw)
            up_writer.write(raw)
            self._n["up"] += len(raw)
            up = asyncio.create_task(self._pipe(reader, up_writer, "up"))
            down = asyncio.create_task(self._pipe(up_reader, writer, "down"))
            try:
                await asyncio.wait({up, down}, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for t in (up, down):
                    t.cancel()
                await asyncio.gather(up, down, return_exceptions=True)
        finally:
            up_writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(up_writer.wait_closed(), 1.0)

    def _mark(self, raw: bytes) -> bytes:
        """The forwarded head with ``X-GS-Proxy: <secret>`` after the request line (a client's own one removed)."""
        if self._upstream_secret is None:
            return raw
        head, sep, rest = raw.partition(b"\r\n\r\n")
        if not sep:  # bare-LF heads (h11 accepts them) stay unmarked: the upstream refuses such a websocket
            return raw
        lines = head.split(b"\r\n")
        kept = [ln for ln in lines[1:] if not ln.lower().startswith(PROXY_HEADER.encode() + b":")]
        marked = [lines[0], f"{PROXY_HEADER}: {self._upstream_secret}".encode("latin-1"), *kept]
        return b"\r\n".join(marked) + sep + rest

    async def _pipe(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter, key: str) -> None:
        with contextlib.suppress(ConnectionError):
            while True:
                data = await src.read(_CHUNK)
                if not data:
                    return
                dst.write(data)
                self._n[key] += len(data)
                await dst.drain()


__all__ = ["COOKIE_NAME", "PROXY_HEADER", "AuthProxy", "Decision", "ProxyStats", "SessionStore", "Verdict", "decide",
           "loopback_host_ok"]
