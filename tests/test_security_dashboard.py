"""The dashboard behind the token proxy (web/auth_proxy.py): the policy, then end to end on loopback.

The end-to-end tests bind on 127.0.0.1 but take the same code path as a bind beyond loopback:
``api.security.require_token`` makes ``dashboard.start`` put viser on a private loopback port and the
proxy on the requested one (``security.dashboard_needs_proxy``). A real HTTP client and a real websocket
client (the viser protocol) go through it; one real browser (Chromium) loads the page with ``?token=``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import viser
import zstandard
from browser.cdp import Chromium, chromium_path
from web_fixtures import FakeQueue, Source, settings, wait_until
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from groundstation.security import InsecureBindError, SecuritySettings, check_dashboard_bind, dashboard_needs_proxy
from web import dashboard
from web.auth_proxy import COOKIE_NAME, AuthProxy, SessionStore, Verdict, decide

TOKEN = "dashboard-token-0123456789abcdef"
PROTOCOL = f"viser-v{viser.__version__}"


# ------------------------------------------------------------------------------------------ policy
def test_when_the_dashboard_needs_the_proxy_and_a_token() -> None:
    plain, strict, with_token = (SecuritySettings(), SecuritySettings(require_token=True),
                                 SecuritySettings(token=TOKEN))
    assert not dashboard_needs_proxy("127.0.0.1", plain) and check_dashboard_bind("127.0.0.1", plain) is None
    assert check_dashboard_bind("127.0.0.1", with_token) is None  # loopback: no token needed (Host/Origin checked)
    assert dashboard_needs_proxy("0.0.0.0", plain) and dashboard_needs_proxy("127.0.0.1", strict)
    assert check_dashboard_bind("0.0.0.0", with_token) == TOKEN
    assert check_dashboard_bind("192.168.1.10", with_token) == TOKEN
    assert check_dashboard_bind("127.0.0.1", SecuritySettings(token=TOKEN, require_token=True)) == TOKEN
    with pytest.raises(InsecureBindError, match="'0.0.0.0'.*no token is configured.*token_file"):
        check_dashboard_bind("0.0.0.0", plain)
    with pytest.raises(InsecureBindError, match="require_token"):
        check_dashboard_bind("127.0.0.1", strict)


def test_decide_each_credential() -> None:
    page = {"host": "gs:8080"}
    ws = {"host": "gs:8080", "upgrade": "websocket", "connection": "Upgrade"}
    sessions = SessionStore()
    sid = sessions.new()
    ok = sessions.valid
    assert decide("/", page, TOKEN, session_ok=ok).verdict is Verdict.UNAUTHORISED
    assert "?token=" in decide("/", page, TOKEN).message
    assert decide("/", {**page, "authorization": f"Bearer {TOKEN}"}, TOKEN).verdict is Verdict.FORWARD
    assert decide("/", {**page, "authorization": "Bearer nope"}, TOKEN).verdict is Verdict.FORBIDDEN
    d = decide(f"/?darkMode&token={TOKEN}", page, TOKEN)  # the token leaves the URL, other parameters stay
    assert d.verdict is Verdict.SET_COOKIE and d.location == "/?darkMode="
    assert decide(f"/?token={TOKEN}", page, TOKEN).location == "/"
    assert decide("/?token=wrong", page, TOKEN).verdict is Verdict.FORBIDDEN
    good = f"theme=dark; {COOKIE_NAME}={sid}"
    assert decide("/assets/x.js", {**page, "cookie": good}, TOKEN, session_ok=ok).verdict is Verdict.FORWARD
    assert decide("/", {**page, "cookie": f"{COOKIE_NAME}={SessionStore().new()}"}, TOKEN,  # another proxy's
                  session_ok=ok).verdict is Verdict.FORBIDDEN
    assert decide("/", {**page, "cookie": f"{COOKIE_NAME}={TOKEN}"}, TOKEN, session_ok=ok).verdict is Verdict.FORBIDDEN
    assert decide("/", {**ws, "cookie": good, "origin": "http://gs:8080"}, TOKEN, session_ok=ok
                  ).verdict is Verdict.FORWARD
    assert decide(f"/?token={TOKEN}", ws, TOKEN).verdict is Verdict.FORWARD  # no redirect for a websocket
    evil = decide("/", {**ws, "cookie": good, "origin": "http://evil.example"}, TOKEN, session_ok=ok)
    assert evil.verdict is Verdict.FORBIDDEN and "cross-origin" in evil.message
    assert decide("/", ws, TOKEN).verdict is Verdict.UNAUTHORISED


def test_session_ids_are_random_and_expire() -> None:
    """The cookie was HMAC(token, fixed label): the same value for ever, on every station with that token."""
    now = [0.0]
    store = SessionStore(max_age_s=60.0, max_sessions=3, clock=lambda: now[0])
    a, b = store.new(), store.new()
    assert a != b and len(a) >= 40 and TOKEN not in a
    assert store.valid(a) and store.valid(b) and not store.valid("forged")
    now[0] = 59.9
    assert store.valid(a)
    now[0] = 60.0
    assert not store.valid(a) and not store.valid(b)  # expired
    c = store.new()
    for _ in range(3):
        store.new()
    assert not store.valid(c) and len(store) == 3  # bounded: the oldest is forgotten


def test_loopback_without_a_token_still_checks_host_and_origin() -> None:
    """Plain loopback (no token): the proxy forwards, except a foreign Host (DNS rebinding) or a foreign Origin
    on a websocket (before: viser was served directly, with neither checked)."""
    ws = {"host": "127.0.0.1:8080", "upgrade": "websocket"}
    assert decide("/", {"host": "127.0.0.1:8080"}, None, check_host=True).verdict is Verdict.FORWARD
    assert decide("/", {"host": "localhost:8080"}, None, check_host=True).verdict is Verdict.FORWARD
    assert decide("/", {**ws, "origin": "http://127.0.0.1:8080"}, None, check_host=True).verdict is Verdict.FORWARD
    rebound = decide("/", {"host": "evil.example:8080"}, None, check_host=True)
    assert rebound.verdict is Verdict.FORBIDDEN and "DNS rebinding" in rebound.message
    assert decide("/", {"host": "lab-gs:8080"}, None, check_host=True,
                  allowed_hosts=("lab-gs",)).verdict is Verdict.FORWARD
    hijack = decide("/", {**ws, "origin": "http://evil.example"}, None, check_host=True)
    assert hijack.verdict is Verdict.FORBIDDEN and "cross-origin" in hijack.message


# ------------------------------------------------------------------------------------------ end to end
@pytest.fixture()
def dash(tmp_path: Path) -> Iterator[dashboard.Dashboard]:
    s = settings(str(tmp_path), api={"dashboard_port": 0, "security": {"token": TOKEN, "require_token": True}})
    d = dashboard.start(Source(), FakeQueue(), s)
    try:
        yield d
    finally:
        d.stop()


def test_http_through_the_proxy(dash: dashboard.Dashboard) -> None:
    assert dash.proxy is not None and dash.port == dash.proxy.port and dash.port != dash.server.get_port()
    assert dash.server.get_host() == "127.0.0.1"  # viser itself only on loopback
    base = dash.url
    with httpx.Client(timeout=10.0, follow_redirects=False) as c:
        r = c.get(base + "/")
        assert r.status_code == 401 and "needs the API token" in r.text and r.headers["www-authenticate"] == "Bearer"
        assert "<html" not in r.text.lower()  # nothing of the dashboard leaks
        r = c.get(base + "/?token=wrong-token-0123456789")
        assert r.status_code == 403 and "wrong token" in r.text
        r = c.get(base + f"/?token={TOKEN}")
        assert r.status_code == 303 and r.headers["location"] == "/"
        cookie = r.headers["set-cookie"]
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and TOKEN not in cookie
        value = cookie.split(";")[0]
        r = c.get(base + "/", headers={"cookie": value})
        assert r.status_code == 200 and "<title>Viser</title>" in r.text  # viser's page, through the proxy
        r = c.get(base + "/", headers={"authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200 and "<title>Viser</title>" in r.text
        r = c.get(base + "/no-such-asset.js", headers={"cookie": value})
        assert r.status_code == 404  # viser's own answer, passed through
    st = dash.proxy.stats()
    assert st.refused == 2 and st.redirected == 1 and st.forwarded == 3 and st.bytes_down > 1000


def test_websocket_through_the_proxy(dash: dashboard.Dashboard) -> None:
    url = dash.url.replace("http://", "ws://")
    with httpx.Client(timeout=10.0, follow_redirects=False) as c:  # a session, as a browser gets one
        set_cookie = c.get(dash.url + f"/?token={TOKEN}").headers["set-cookie"]
    assert "Max-Age=43200" in set_cookie
    cookie = set_cookie.split(";")[0]
    for headers, origin, status in (({}, None, 401), ({"cookie": f"{COOKIE_NAME}=forged"}, None, 403),
                                    ({"cookie": cookie}, "http://evil.example", 403)):
        with pytest.raises(InvalidStatus) as err:
            connect(url, subprotocols=[PROTOCOL], additional_headers=headers, origin=origin,  # type: ignore[arg-type]
                    open_timeout=10.0)
        assert err.value.response.status_code == status
    with connect(url, subprotocols=[PROTOCOL], additional_headers={"cookie": cookie},  # type: ignore[list-item]
                 origin=dash.url, open_timeout=10.0, max_size=None) as ws:  # type: ignore[arg-type]
        assert ws.subprotocol == PROTOCOL
        assert b"Vehicle" in _received(ws, b"Vehicle")  # the dashboard's GUI state (msgpack), via the proxy
    with connect(f"{url}/?token={TOKEN}", subprotocols=[PROTOCOL], open_timeout=10.0,  # type: ignore[list-item]
                 max_size=None) as ws:
        assert b"Vehicle" in _received(ws, b"Vehicle")
    # viser's own port (127.0.0.1, ephemeral) refuses a websocket that did not come through the proxy
    direct = f"ws://127.0.0.1:{dash.server.get_port()}"
    with connect(direct, subprotocols=[PROTOCOL], open_timeout=10.0, max_size=None) as ws:  # type: ignore[list-item]
        with pytest.raises(ConnectionClosed) as closed:
            _received(ws, b"Vehicle", timeout_s=5.0)  # closed before it was sent anything of the GUI
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    # (viser counts a client only after its first camera message: the browser test checks that direction)


def _received(ws, needle: bytes, timeout_s: float = 10.0) -> bytes:  # type: ignore[no-untyped-def]
    """viser's decoded messages (msgpack, zstd after a 16-byte size header) until ``needle`` is among them."""
    got = b""
    end = time.monotonic() + timeout_s
    while needle not in got and time.monotonic() < end:
        try:
            msg = ws.recv(timeout=max(0.01, end - time.monotonic()))
        except TimeoutError:
            break
        assert isinstance(msg, bytes)
        size, n = int.from_bytes(msg[:8], "little"), int.from_bytes(msg[8:16], "little")
        got += zstandard.ZstdDecompressor().decompress(msg[16:16 + n], max_output_size=size)
    return got


def test_slow_or_garbage_clients_are_dropped(tmp_path: Path) -> None:
    import socket

    with socket.socket() as up:  # an upstream that is never used
        up.bind(("127.0.0.1", 0))
        proxy = AuthProxy("127.0.0.1", 0, "127.0.0.1", up.getsockname()[1], TOKEN, head_timeout_s=0.3)
        proxy.start()
        try:
            with socket.create_connection(("127.0.0.1", proxy.port), timeout=5.0) as s:
                s.sendall(b"\x16\x03\x01 not http at all\r\n\r\n")
                assert s.recv(4096).startswith(b"HTTP/1.1 400")
            with socket.create_connection(("127.0.0.1", proxy.port), timeout=5.0) as s:
                s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n")  # never finishes its head
                assert s.recv(4096) == b""  # closed after head_timeout_s
            with socket.create_connection(("127.0.0.1", proxy.port), timeout=5.0) as s:
                s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 20000 + b"\r\n\r\n")
                assert s.recv(4096).startswith(b"HTTP/1.1 400")
            with socket.create_connection(("127.0.0.1", proxy.port), timeout=5.0) as s:  # upstream not listening
                s.sendall(f"GET / HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n\r\n".encode())
                assert s.recv(4096).startswith(b"HTTP/1.1 502")
        finally:
            proxy.stop()
    assert proxy.stats().open == 0


def test_a_real_browser_opens_the_dashboard_with_the_token(dash: dashboard.Dashboard) -> None:
    """Chromium: without the token the 401 message; with ``?token=`` once the dashboard itself (assets, then
    the websocket: viser sees one client), with the token gone from the address bar."""
    if chromium_path() is None:
        pytest.fail("chromium is not installed (apt-get install -y chromium)")
    browser = Chromium.launch(dash.url + "/")
    try:
        page = browser.first_page()
        assert page.wait_text("needs the API token", 20.0), page.text()[:300]
        page.call("Page.navigate", url=f"{dash.url}/?token={TOKEN}")
        assert wait_until(lambda: dash.stats().clients == 1, 60.0), "the page's websocket never reached viser"
        assert page.wait_text("Vehicle", 60.0), page.text()[:300]  # the dashboard's tabs rendered
        assert TOKEN not in str(page.eval("window.location.href"))
        assert page.eval("document.cookie") == ""  # HttpOnly: scripts cannot read the session
    finally:
        browser.close()
