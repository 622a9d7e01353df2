"""Attack suite for the REST API and its websocket (issue 16 items 4, 6, 7, 9): what a hostile page or peer
on the network can send, against the real app, each attack bounded in time.

* cross-site requests from a web page in the operator's browser: the "simple" text/plain POST with no body
  (no CORS preflight), a foreign ``Origin``, ``Sec-Fetch-Site: cross-site``; the ``/telemetry`` websocket
  from a foreign origin;
* DNS rebinding: a foreign page whose name now resolves to 127.0.0.1 (``Host: evil.example``);
* oversize bodies: 50 MB announced by Content-Length, and a chunked stream with no length at all, on a real
  uvicorn server over a raw socket (the attacker need not send what it announces);
* the non-finite fuzzer: every JSON field of every request body in the OpenAPI schema (every variant of a
  union) replaced in turn by ``NaN``, ``Infinity``, ``-Infinity`` and ``1e999``: 422 every time, never 500.

The state the attacks aim at (armed, flying) is checked unchanged after each, through ``/state``.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client
from starlette.websockets import WebSocketDisconnect

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.audit import FILE_NAME
from groundstation.security import MAX_BODY_BYTES
from groundstation.settings import load_settings

NON_FINITE = ("NaN", "Infinity", "-Infinity", "1e999")
EVIL = "http://evil.example"
_MARK = "__GS_NON_FINITE__"


def _settings(tmp_path: Path) -> Any:
    return load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 50.0}})


@pytest.fixture()
def client(tmp_path: Path) -> Iterator[TestClient]:
    settings = _settings(tmp_path)
    app = create_app(lambda: build_runtime(settings, link=FakeLink(), mocap=FakeMocap()))
    with api_client(app, raise_server_exceptions=False) as c:
        t_end = time.monotonic() + 10.0
        while c.get("/state").json()["supervisor"]["state"] != "ready" and time.monotonic() < t_end:
            time.sleep(0.02)
        assert c.get("/state").json()["supervisor"]["state"] == "ready"
        yield c


def _state(c: TestClient) -> str:
    return str(c.get("/state").json()["supervisor"]["state"])


def _audit(c: TestClient, tmp_path: Path) -> list[dict[str, Any]]:
    c.app.state.audit.flush()  # type: ignore[attr-defined]
    return [json.loads(x) for x in (tmp_path / FILE_NAME).read_text().splitlines()]


# ------------------------------------------------------------------------------------------ cross-site
def test_a_simple_cross_site_post_neither_arms_nor_takes_off(client: TestClient, tmp_path: Path) -> None:
    """A page's ``fetch(url, {method: "POST", mode: "no-cors"})`` or a text/plain form: no preflight. Before:
    it armed the vehicle (200) and took off."""
    page = {"user-agent": "Mozilla/5.0 (evil page)"}
    for path in ("/arm", "/takeoff", "/land", "/disarm", "/recorder/start"):
        r = client.post(path, content=b"", headers={**page, "content-type": "text/plain"})
        assert r.status_code == 415 and "application/json" in r.json()["detail"], (path, r.text)
        r = client.post(path, content=b"{}", headers={**page, "content-type": "application/x-www-form-urlencoded"})
        assert r.status_code == 415, (path, r.text)
        r = client.post(path, json={}, headers={**page, "origin": EVIL})  # a CORS-approved shape, foreign page
        assert r.status_code == 403 and "cross-site" in r.json()["detail"], (path, r.text)
        r = client.post(path, json={}, headers={**page, "sec-fetch-site": "cross-site"})
        assert r.status_code == 403, (path, r.text)
        r = client.post(path, json={}, headers={**page, "origin": "null"})  # sandboxed iframe, file://
        assert r.status_code == 403, (path, r.text)
    assert _state(client) == "ready"  # nothing reached the loop
    refused = [x for x in _audit(client, tmp_path) if x["command"] is None]
    assert len(refused) == 25 and all(x["user_agent"] == "Mozilla/5.0 (evil page)" for x in refused)
    assert {x["http_status"] for x in refused} == {403, 415}
    assert any(x["origin"] == EVIL for x in refused)
    assert not [x for x in _audit(client, tmp_path) if x["command"] is not None]  # no command was run
    # the station's own page (same origin) and scripts (no Origin) still can
    assert client.post("/arm", json={}, headers={"origin": "http://127.0.0.1",
                                                 "sec-fetch-site": "same-origin"}).status_code == 200
    assert client.post("/disarm").status_code == 200  # a script: JSON content type, no body


def test_the_telemetry_websocket_refuses_a_foreign_origin(client: TestClient) -> None:
    with pytest.raises(WebSocketDisconnect), client.websocket_connect("/telemetry",
                                                                      headers={"origin": EVIL}) as ws:
        ws.receive_text()
    with client.websocket_connect("/telemetry", headers={"origin": "http://127.0.0.1"}) as ws:
        assert "supervisor" in json.loads(ws.receive_text())
    with client.websocket_connect("/telemetry") as ws:  # a script: no Origin
        assert "supervisor" in json.loads(ws.receive_text())


def test_dns_rebinding_gets_nothing(client: TestClient) -> None:
    """evil.example now resolves to 127.0.0.1: the page is same-origin with itself, but its Host is foreign."""
    rebound = {"host": "evil.example:8000", "origin": "http://evil.example:8000"}
    assert client.get("/state", headers=rebound).status_code == 403
    assert client.get("/settings", headers=rebound).status_code == 403
    assert client.post("/arm", json={}, headers=rebound).status_code == 403
    with pytest.raises(WebSocketDisconnect), client.websocket_connect("ws://evil.example:8000/telemetry",
                                                                      headers=rebound) as ws:
        ws.receive_text()
    for ok in ("localhost:8000", "127.0.0.1:8000", "[::1]:8000", "gs.localhost"):
        assert client.get("/health", headers={"host": ok}).status_code == 200, ok
    assert _state(client) == "ready"


# ------------------------------------------------------------------------------------------ oversize bodies
@pytest.fixture()
def server(tmp_path: Path) -> Iterator[int]:
    """A real uvicorn server (the fake link/mocap runtime) on a free loopback port; yields the port."""
    import uvicorn

    settings = _settings(tmp_path)
    app = create_app(lambda: build_runtime(settings, link=FakeLink(), mocap=FakeMocap()))
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="error", lifespan="on"))
    th = threading.Thread(target=lambda: asyncio.run(srv.serve()), name="attack-uvicorn", daemon=True)
    th.start()
    t_end = time.monotonic() + 20.0
    while not srv.started and time.monotonic() < t_end:
        time.sleep(0.05)
    assert srv.started
    try:
        yield int(srv.servers[0].sockets[0].getsockname()[1])
    finally:
        srv.should_exit = True
        th.join(20.0)


def _read_response(s: socket.socket, timeout_s: float = 10.0) -> bytes:
    s.settimeout(timeout_s)
    got = b""
    while b"\r\n\r\n" not in got:
        chunk = s.recv(65536)
        if not chunk:
            break
        got += chunk
    return got


def _get(port: int, path: str = "/health") -> int:
    import httpx

    return httpx.get(f"http://127.0.0.1:{port}{path}", timeout=5.0).status_code


def test_an_oversize_body_is_refused_before_it_is_read(server: int) -> None:
    """50 MB announced: 413 at once, though not a byte of the body was sent (before: the server read and parsed
    all of it, RSS 88 -> 365 MB, and answered nothing within 60 s). A chunked stream without a length: 413 once
    it passes 1 MiB, the rest never read. REST answers others meanwhile."""
    head = (f"POST /takeoff HTTP/1.1\r\nHost: 127.0.0.1:{server}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {50_000_000}\r\n\r\n").encode()
    with socket.create_connection(("127.0.0.1", server), timeout=10.0) as s:
        s.sendall(head + b'{"altitude_m": ')  # and then nothing: the server must not wait for the rest
        resp = _read_response(s)
    assert resp.startswith(b"HTTP/1.1 413"), resp[:200]
    assert _get(server) == 200
    head = (f"POST /arm HTTP/1.1\r\nHost: 127.0.0.1:{server}\r\nContent-Type: application/json\r\n"
            "Transfer-Encoding: chunked\r\n\r\n").encode()
    chunk = b"%x\r\n%s\r\n" % (65536, b" " * 65536)
    with socket.create_connection(("127.0.0.1", server), timeout=10.0) as s:
        s.sendall(head)
        sent = 0
        resp = b""
        s.settimeout(0.0)
        t_end = time.monotonic() + 20.0
        while time.monotonic() < t_end and sent < 50_000_000:  # keep streaming until the server answers
            try:
                s.sendall(chunk)
                sent += 65536
            except (BlockingIOError, BrokenPipeError, ConnectionResetError):
                time.sleep(0.001)
            try:
                resp += s.recv(65536)
            except BlockingIOError:
                pass
            except (ConnectionResetError, OSError):
                break
            if b"\r\n\r\n" in resp:
                break
    assert resp.startswith(b"HTTP/1.1 413"), resp[:200]
    assert sent < 8 * MAX_BODY_BYTES, sent  # refused after about 1 MiB, not after the 50 MB
    assert _get(server) == 200 and _get(server, "/state") == 200


def test_a_body_just_under_the_limit_is_still_parsed(client: TestClient) -> None:
    """The limit refuses only what is over it: a 1 MiB - 1 body (JSON padded with spaces) is an ordinary 409."""
    body = b'{"altitude_m": 1.0}'
    body += b" " * (MAX_BODY_BYTES - len(body))
    assert client.post("/takeoff", content=body).status_code == 409  # not armed: the loop answered
    assert client.post("/takeoff", content=body + b" ").status_code == 413


# ------------------------------------------------------------------------------------------ non-finite fuzzer
def _resolve(schema: dict[str, Any], root: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        node: Any = root
        for part in schema["$ref"].lstrip("#/").split("/"):
            node = node[part]
        schema = node
    return schema


def _samples(schema: dict[str, Any], root: dict[str, Any], depth: int = 0) -> list[Any]:
    """Valid-shaped JSON values for ``schema`` (one per alternative of a union; fields all present)."""
    schema = _resolve(schema, root)
    if depth > 8:
        return [None]
    for key in ("oneOf", "anyOf"):
        if key in schema:
            out: list[Any] = []
            for alt in schema[key]:
                if _resolve(alt, root).get("type") != "null":
                    out.extend(_samples(alt, root, depth + 1))
            return out or [None]
    if "const" in schema:
        return [schema["const"]]
    if "enum" in schema:
        return [schema["enum"][0]]
    t = schema.get("type")
    if t == "object" or "properties" in schema:
        obj: dict[str, Any] = {}
        for name, sub in schema.get("properties", {}).items():
            obj[name] = _samples(sub, root, depth + 1)[0]
        variants = [obj]
        for name, sub in schema.get("properties", {}).items():  # each union alternative of a field once
            for alt in _samples(sub, root, depth + 1)[1:]:
                variants.append({**obj, name: alt})
        return variants
    if t == "array":
        if "prefixItems" in schema:
            return [[_samples(s, root, depth + 1)[0] for s in schema["prefixItems"]]]
        return [[v] for v in _samples(schema.get("items", {}), root, depth + 1)]
    return [{"number": 1.0, "integer": 1, "string": "x", "boolean": False}.get(str(t), {})]


def _leaf_paths(v: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    yield path
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _leaf_paths(x, (*path, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from _leaf_paths(x, (*path, i))


def _replaced(v: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(v, dict):
        return {**v, head: _replaced(v[head], rest, new)}
    return [(_replaced(x, rest, new) if i == head else x) for i, x in enumerate(v)]


def _bodies(schema: dict[str, Any]) -> Iterator[tuple[str, str, str]]:
    """(method, path, body text) with each non-finite literal at each place of each sample body."""
    for route, ops in schema["paths"].items():
        for method, op in ops.items():
            content = op.get("requestBody", {}).get("content", {}).get("application/json")
            if content is None:
                continue
            url = route.replace("{name}", "takeoff_hover_land")
            body_schema = content.get("schema", {})
            samples = _samples(body_schema, schema) if body_schema else [{"x": 1.0}]
            for sample in samples:
                for where in _leaf_paths(sample):
                    text = json.dumps(_replaced(sample, where, _MARK))
                    for lit in NON_FINITE:
                        yield method.upper(), url, text.replace(f'"{_MARK}"', lit)


def test_non_finite_numbers_anywhere_in_any_body_get_422_never_500(client: TestClient, tmp_path: Path) -> None:
    """Before: NaN/Infinity in a field that failed validation was a 500 (the error handler JSON-encoded the
    input), and one in a field without bounds (a target, a task parameter) went through."""
    schema = client.get("/openapi.json").json()
    codes: dict[int, int] = {}
    bad: list[str] = []
    routes: set[str] = set()
    for method, url, body in _bodies(schema):
        r = client.request(method, url, content=body)
        codes[r.status_code] = codes.get(r.status_code, 0) + 1
        routes.add(f"{method} {url}")
        if r.status_code != 422 or r.json()["detail"][0]["type"] != "finite_number":
            bad.append(f"{method} {url} {body[:120]} -> {r.status_code} {r.text[:200]}")
    print(f"non-finite fuzzer: {sum(codes.values())} requests on {len(routes)} routes: {codes}")
    assert not bad, "\n".join(bad[:20])
    assert len(routes) >= 12 and sum(codes.values()) > 300
    assert _state(client) == "ready"


def test_validation_errors_stay_json_whatever_the_input(client: TestClient) -> None:
    """A bad (finite) value gets FastAPI's 422 naming the field; a huge bad input is not echoed whole."""
    r = client.post("/takeoff", json={"altitude_m": 1e308})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "altitude_m"]
    r = client.post("/mode", json={"mode": "A" * 500_000})
    assert r.status_code == 422 and len(r.content) < 2000, len(r.content)
    r = client.post("/takeoff", content=b"[" * 200_000)  # nesting beyond the parser's recursion limit
    assert r.status_code in (400, 422)
    r = client.post("/takeoff", content=b'{"altitude_m": ' + b"9" * 5000 + b"}")  # beyond int-str digits
    assert r.status_code in (400, 422)


def test_the_openapi_page_can_still_post_a_bodyless_command(client: TestClient) -> None:
    """/docs "Try it out" on a route without a body sends no Content-Type, from this server's own origin: it
    passes; the same from a script (no Origin) or another site does not."""
    bare = {"content-type": ""}
    own = client.build_request("POST", "/tasks/pause", headers={"origin": "http://127.0.0.1"})
    del own.headers["content-type"]
    assert client.send(own).status_code == 409  # reached the loop: no task to pause
    own = client.build_request("POST", "/tasks/pause", headers={"sec-fetch-site": "same-origin"})
    del own.headers["content-type"]
    assert client.send(own).status_code == 409
    script = client.build_request("POST", "/tasks/pause")
    del script.headers["content-type"]
    assert client.send(script).status_code == 415
    evil = client.build_request("POST", "/arm", headers={"origin": EVIL})
    del evil.headers["content-type"]
    assert client.send(evil).status_code == 403
    assert client.post("/arm", headers={**bare, "origin": "http://127.0.0.1"}, content=b"x").status_code == 415
    assert _state(client) == "ready"
