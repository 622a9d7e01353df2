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


# ------------------------------------------------------------------------------------------ issue 16
def test_a_token_file_others_can_read_is_refused_beyond_loopback(tmp_path: Path) -> None:
    """Before: a warning only, and the server went on with a token anyone on the machine could read."""
    f = tmp_path / "token"
    f.write_text(TOKEN + "\n")
    f.chmod(0o644)
    cfg = SecuritySettings(token_file=f)
    assert resolve_token(cfg) == TOKEN  # loopback: a warning (the station is only reachable from here anyway)
    with pytest.raises(SecurityError, match="mode 644.*chmod 600"):
        resolve_token(cfg, beyond_loopback=True)
    with pytest.raises(SecurityError, match="chmod 600"):
        check_dashboard_bind("0.0.0.0", cfg)
    settings = load_settings(None, {"data_dir": str(tmp_path), "api": {"host": "0.0.0.0", "port": 0,
                                                                       "security": {"token_file": str(f)}}})
    said: list[str] = []
    assert run_server(settings, lambda: None, dashboard=False, banner=said.append) == 2  # type: ignore[arg-type]
    assert "chmod 600" in said[0]
    f.chmod(0o600)
    assert resolve_token(cfg, beyond_loopback=True) == TOKEN


def test_refusals_are_audited_with_origin_and_user_agent(tmp_path: Path) -> None:
    """401 (no token), 403 (cross-site), 413, 415, 422: one line each, with who sent it (before: nothing)."""
    with _app(tmp_path, SecuritySettings(token=TOKEN)) as c:
        ua = {"user-agent": "attack-suite/1.0"}
        assert c.post("/arm", json={}, headers=ua).status_code == 401
        assert c.post("/arm", json={}, headers={**ua, "origin": "http://evil.example"}).status_code == 403
        assert c.post("/arm", content=b"x" * (1 << 21), headers=ua).status_code == 413
        assert c.post("/arm", content=b"", headers={**ua, "content-type": "text/plain"}).status_code == 415
        auth = {**ua, "authorization": f"Bearer {TOKEN}"}
        assert c.post("/takeoff", json={"altitude_m": 99.0}, headers=auth).status_code == 422
        assert c.get("/state", headers={**ua, "host": "evil.example"}).status_code == 403
        c.app.state.audit.flush()  # type: ignore[attr-defined]
    lines = [json.loads(x) for x in (tmp_path / FILE_NAME).read_text().splitlines()]
    assert [x["http_status"] for x in lines] == [401, 403, 413, 415, 422, 403]
    assert all(x["command"] is None and x["user_agent"] == "attack-suite/1.0" for x in lines)
    assert lines[1]["origin"] == "http://evil.example" and "cross-site" in lines[1]["detail"]
    assert "token" in lines[0]["detail"] and "altitude_m" in lines[4]["detail"]
    assert lines[5]["host"] == "evil.example" and lines[5]["source"].endswith("GET /state")


def test_a_refusal_flood_is_rate_limited_in_the_audit(tmp_path: Path) -> None:
    from groundstation.audit import REFUSAL_BURST, refusal_record

    log = AuditLog(tmp_path / FILE_NAME)
    n = int(REFUSAL_BURST) + 400
    kept = sum(log.record_refusal(refusal_record(0.0, "rest x", 401, "no", None, None, None)) for _ in range(n))
    assert kept < REFUSAL_BURST + 20 and log.refusals_suppressed == n - kept  # a burst, then ~20/s
    time.sleep(0.1)
    assert log.record_refusal(refusal_record(0.0, "rest x", 401, "no", None, None, None))
    log.flush()
    log.close()
    last = json.loads((tmp_path / FILE_NAME).read_text().splitlines()[-1])
    assert last["suppressed"] == n - kept  # the next line written says how many were left out


def test_audit_arguments_are_truncated_and_the_file_is_private(tmp_path: Path) -> None:
    """Before: a 1 MB planner text or task parameter went whole into each line (audit.jsonl reached 57 MB),
    the file was 0644 and ``GET /recorder/audit.jsonl`` served it."""
    (tmp_path / FILE_NAME).write_text("")
    (tmp_path / FILE_NAME).chmod(0o644)  # an older log: closed to others on the next start
    with _app(tmp_path, None) as c:
        big = {"text": "0: hold\n" * 100_000, "points": list(range(5000)), "nested": [[[[[[[[1]]]]]]]]}
        r = c.post("/tasks/pick_and_place/start", json=big)
        assert r.status_code in (409, 422), r.text
        r = c.post("/trajectory", json={"kind": "planner", "text": "1: goto 0 0 1\n" * 1400})
        assert r.status_code in (409, 422), r.text
        assert c.get("/recorder/audit.jsonl").status_code == 404
        assert c.get("/recorder").status_code == 200
        c.app.state.audit.flush()  # type: ignore[attr-defined]
    path = tmp_path / FILE_NAME
    assert path.stat().st_mode & 0o777 == 0o600
    lines = path.read_text().splitlines()
    assert len(lines) == 2 and all(len(x) < 4000 for x in lines), [len(x) for x in lines]
    task = json.loads(lines[0])
    assert task["command"] == "StartTask" and "chars)" in json.dumps(task["args"])


def test_validation_error_bodies_are_json_safe() -> None:
    """What FastAPI's default handler JSON-encoded (input NaN -> ValueError -> 500) now goes out as text."""
    from groundstation.api import validation_error_body

    errors = [{"type": "greater_than", "loc": ("body", "kb"), "msg": "Input should be greater than 0",
               "input": float("nan"), "ctx": {"gt": 0.0, "error": ValueError("boom")}},
              {"type": "x", "loc": ("body",), "msg": "m", "input": {"a": [float("inf")] * 50, "s": "y" * 10_000}}]
    text = json.dumps(validation_error_body(errors), allow_nan=False)  # raises if anything is non-finite
    assert '"NaN"' in text and '"Infinity"' in text and "boom" in text and len(text) < 2000


def test_the_openapi_schema_is_valid_and_every_ref_resolves(tmp_path: Path) -> None:
    """Before: /state's 200 schema pointed at #/$defs/... which is not in the document."""
    from openapi_spec_validator import validate

    with _app(tmp_path, None) as c:
        schema = c.get("/openapi.json").json()
    validate(schema)
    refs: list[str] = []

    def walk(x: object) -> None:
        if isinstance(x, dict):
            if isinstance(x.get("$ref"), str):
                refs.append(x["$ref"])
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(schema)
    for ref in refs:
        node: object = schema
        for part in ref.lstrip("#/").split("/"):
            assert isinstance(node, dict) and part in node, ref
            node = node[part]
    state = schema["paths"]["/state"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert state == {"$ref": "#/components/schemas/Snapshot"} and len(refs) > 20
