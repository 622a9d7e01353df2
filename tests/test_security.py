"""Security policy: bind refusal, bearer token on state changes, CORS closed, audit log of every command.

Nothing binds beyond loopback here: the refusal logic is tested as a function and through ``run_server``
(which refuses before opening a socket); token checks go through the real app on TestClient.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client
from starlette.websockets import WebSocketDisconnect

from groundstation.api import create_app, run_server
from groundstation.app import build_runtime
from groundstation.audit import FILE_NAME, AuditLog, command_record
from groundstation.commands_api import Arm, CommandOutcome, OutcomeStatus
from groundstation.security import (
    InsecureBindError,
    SecurityError,
    SecuritySettings,
    bearer_ok,
    check_bind,
    check_dashboard_bind,
    is_loopback,
    resolve_token,
)
from groundstation.settings import load_settings

TOKEN = "s3cret-token-0123456789abcdef"


def test_loopback_classification() -> None:
    for h in ("127.0.0.1", "127.3.2.1", "::1", "[::1]", "localhost", "LOCALHOST"):
        assert is_loopback(h), h
    for h in ("0.0.0.0", "::", "", "192.168.1.10", "10.0.0.2", "gs.lab.local", "fe80::1"):
        assert not is_loopback(h), h


def test_bind_beyond_loopback_needs_a_token() -> None:
    check_bind("127.0.0.1", None)
    check_bind("0.0.0.0", TOKEN)
    with pytest.raises(InsecureBindError, match="token"):
        check_bind("0.0.0.0", None)
    with pytest.raises(InsecureBindError, match="192.168.1.10"):
        check_bind("192.168.1.10", "")
    assert check_dashboard_bind("127.0.0.1") is None  # the dashboard: tests/test_security_dashboard.py
    with pytest.raises(InsecureBindError, match="no token"):
        check_dashboard_bind("0.0.0.0")


def test_run_server_refuses_before_binding(tmp_path: Path) -> None:
    """run_server with host 0.0.0.0 and no token returns 2 with the reason, without building a runtime."""
    settings = load_settings(None, {"data_dir": str(tmp_path), "api": {"host": "0.0.0.0", "port": 0}})
    said: list[str] = []

    def never() -> object:
        raise AssertionError("the runtime must not be built")

    assert run_server(settings, never, dashboard=False, banner=said.append) == 2  # type: ignore[arg-type]
    assert said and "refused" in said[0] and "token" in said[0]
    settings = load_settings(None, {"data_dir": str(tmp_path),
                                    "api": {"port": 0, "dashboard_host": "0.0.0.0", "dashboard_port": 0}})
    said.clear()
    assert run_server(settings, never, dashboard=True, banner=said.append) == 2  # type: ignore[arg-type]
    assert "dashboard" in said[0] and "no token" in said[0]


def test_token_rules(tmp_path: Path) -> None:
    assert resolve_token(SecuritySettings()) is None
    assert resolve_token(SecuritySettings(token=TOKEN)) == TOKEN
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(0o600)
    assert resolve_token(SecuritySettings(token_file=f)) == TOKEN
    with pytest.raises(SecurityError, match="at least 16"):
        resolve_token(SecuritySettings(token="short"))
    with pytest.raises(SecurityError, match="cannot read"):
        resolve_token(SecuritySettings(token_file=tmp_path / "missing"))
    assert bearer_ok(f"Bearer {TOKEN}", TOKEN) and bearer_ok(f"bearer {TOKEN}", TOKEN)
    for bad in (None, "", TOKEN, f"Basic {TOKEN}", f"Bearer {TOKEN}x", "Bearer "):
        assert not bearer_ok(bad, TOKEN), bad


def _app(tmp_path: Path, security: SecuritySettings | None, host: str = "127.0.0.1") -> TestClient:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0}})
    app = create_app(lambda: build_runtime(settings, link=FakeLink(), mocap=FakeMocap()), security=security,
                     host=host)
    return api_client(app)


@pytest.fixture()
def client(tmp_path: Path) -> Iterator[TestClient]:
    with _app(tmp_path, SecuritySettings(token=TOKEN)) as c:
        yield c


def test_state_changes_need_the_token_reads_do_not_on_loopback(client: TestClient) -> None:
    assert client.get("/state").status_code == 200 and client.get("/health").status_code == 200
    for path in ("/arm", "/disarm", "/land", "/recorder/start"):
        r = client.post(path, json={})
        assert r.status_code == 401, (path, r.text)
        assert r.headers["www-authenticate"] == "Bearer" and "Bearer" in r.json()["detail"]
    assert client.put("/manipulator", json={}, headers={"Authorization": "Bearer nope-nope-nope-nope"}
                      ).status_code == 401
    r = client.post("/disarm", json={}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 409 and "not armed" in r.text  # authorised: it reached the loop, which refused


def test_require_token_without_one_refuses_every_state_change(tmp_path: Path) -> None:
    with _app(tmp_path, SecuritySettings(require_token=True)) as c:
        r = c.post("/disarm", json={})
        assert r.status_code == 401 and "require_token" in r.json()["detail"]
        assert c.get("/state").status_code == 200


def test_beyond_loopback_every_request_and_websocket_needs_the_token(tmp_path: Path) -> None:
    """The policy for a server bound on 0.0.0.0 (only the middleware is exercised: nothing is bound)."""
    with _app(tmp_path, SecuritySettings(token=TOKEN), host="0.0.0.0") as c:
        assert c.get("/state").status_code == 401
        assert c.get("/state", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        with pytest.raises(WebSocketDisconnect), c.websocket_connect("/telemetry") as ws:
            ws.receive_text()
        with c.websocket_connect(f"/telemetry?rate_hz=20&token={TOKEN}") as ws:
            assert "supervisor" in json.loads(ws.receive_text())


def test_cors_closed_by_default_open_only_to_listed_origins(tmp_path: Path, client: TestClient) -> None:
    pre = {"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"}
    r = client.options("/arm", headers=pre)
    assert "access-control-allow-origin" not in r.headers
    r = client.get("/state", headers={"Origin": "http://evil.example"})
    assert "access-control-allow-origin" not in r.headers
    with _app(tmp_path / "b", SecuritySettings(cors_origins=("http://lab.example",))) as c:
        r = c.options("/arm", headers={"Origin": "http://lab.example", "Access-Control-Request-Method": "POST"})
        assert r.headers.get("access-control-allow-origin") == "http://lab.example"
        r = c.options("/arm", headers=pre)
        assert "access-control-allow-origin" not in r.headers


def test_every_command_is_audited_with_time_source_and_result(tmp_path: Path) -> None:
    with _app(tmp_path, None) as c:
        t0 = time.time()
        assert c.post("/arm", json={}).status_code in (200, 409)
        assert c.post("/takeoff", json={"altitude_m": 1.0}).status_code == 409  # not armed/ready
        assert c.put("/manipulator", json={"arm_angle_rad": 1.0}).status_code == 200
        assert c.put("/manipulator", json={"arm_angle_rad": 9.0}).status_code == 422  # never reaches the loop
        c.app.state.audit.flush()  # type: ignore[attr-defined]
    lines = [json.loads(x) for x in (tmp_path / FILE_NAME).read_text().splitlines()]
    assert [x["command"] for x in lines] == ["Arm", "Takeoff", "SetManipulator", None]  # None: a refused request
    assert lines[3]["http_status"] == 422 and "arm_angle_rad" in lines[3]["detail"]
    takeoff = lines[1]
    assert takeoff["status"] == "refused" and takeoff["detail"] and takeoff["source"].startswith("rest ")
    assert takeoff["source"].endswith("POST /takeoff") and takeoff["args"]["altitude_m"] == 1.0
    assert all(t0 - 1 <= x["t_unix_s"] <= time.time() + 1 and x.get("latency_ms", 0) >= 0 for x in lines)
    assert lines[2]["status"] == "ok" and lines[2]["args"]["arm_angle_rad"] == 1.0


def test_audit_log_survives_a_disk_error(tmp_path: Path) -> None:
    """A directory where the file should be: the log stops with ``error`` set, ``record`` never raises."""
    (tmp_path / "audit.jsonl").mkdir()
    log = AuditLog(tmp_path / "audit.jsonl")
    rec = command_record(0.0, "test", Arm(), CommandOutcome(OutcomeStatus.OK, "armed"), 0.1)
    deadline = time.monotonic() + 5.0
    while log.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert log.error is not None
    log.record(rec)
    assert log.dropped >= 1
    log.close()


def test_put_controller_is_strict_but_settings_sources_stay_lax(client: TestClient,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """REST: 0/1 are not booleans, "0.4" is not a number (422 naming the field); env/TOML still parse "false"."""
    auth = {"Authorization": f"Bearer {TOKEN}"}
    g = client.get("/controller").json()
    for field, bad in (("integral_enabled", 0), ("heading_enabled", 1), ("kb", "0.4"), ("kn", True),
                       ("k_i", ["1.5", 1.5, 2.0]), ("variant", 1)):
        r = client.put("/controller", json={**g, field: bad}, headers=auth)
        assert r.status_code == 422, (field, r.text)
        assert [e["loc"][-1] for e in r.json()["detail"]] == [field], r.text
        assert field in r.json()["detail"][0]["msg"]
    r = client.put("/controller", json={**g, "integral_enabled": False, "kb": 0.4, "k_i": [1, 1, 2]}, headers=auth)
    assert r.status_code == 200, r.text
    s = client.get("/controller").json()
    assert s["integral_enabled"] is False and s["kb"] == 0.4 and s["k_i"] == [1.0, 1.0, 2.0]
    monkeypatch.setenv("GS_GAINS__INTEGRAL_ENABLED", "false")
    monkeypatch.setenv("GS_GAINS__KB", "0.45")
    lax = load_settings()
    assert lax.gains.integral_enabled is False and lax.gains.kb == 0.45
