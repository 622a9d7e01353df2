"""REST API: every endpoint through TestClient with the lifespan (fake link + fake mocap, no sockets).

Invalid requests get 422 naming the field/bound, unsafe-now requests get 409 with the reason, and in
both cases the loop's state (supervisor state, gains, trajectory, manipulator) is unchanged.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.settings import load_settings


class Env:
    def __init__(self, client: TestClient, link: FakeLink, mocap: FakeMocap) -> None:
        self.c, self.link, self.mocap = client, link, mocap

    def state(self) -> dict:
        r = self.c.get("/state")
        assert r.status_code == 200
        return r.json()

    def wait_state(self, want: str, max_s: float = 5.0) -> dict:
        t_end = time.monotonic() + max_s
        s = self.state()
        while s["supervisor"]["state"] != want and time.monotonic() < t_end:
            time.sleep(0.02)
            s = self.state()
        assert s["supervisor"]["state"] == want, s["supervisor"]
        return s

    def wait_ticks(self, n: int = 3) -> None:
        seq0 = self.state()["seq"]
        t_end = time.monotonic() + 5.0
        while self.state()["seq"] < seq0 + n and time.monotonic() < t_end:
            time.sleep(0.01)

    def fly(self) -> None:
        self.wait_state("ready")
        assert self.c.post("/arm").status_code == 200
        r = self.c.post("/takeoff", json={"altitude_m": 1.5})
        assert r.status_code == 200, r.text
        self.wait_state("flying")


def _key_state(s: dict) -> tuple:
    return (s["supervisor"]["state"], json.dumps(s["gains"], sort_keys=True), json.dumps(s["controller"]),
            s["trajectory"]["name"], json.dumps(s["manipulator"]), s["vehicle_body_id"])


@pytest.fixture()
def env(tmp_path: Path) -> Iterator[Env]:
    # mocap timeout 0.5 s: on a loaded shared machine the fake mocap task can be late by > 100 ms, and these
    # tests are about the API (the mocap failsafe itself is tested in test_supervisor / test_closed_loop_sim)
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                    "safety": {"fence_lower_m": [-2, -2, -0.5], "fence_upper_m": [2, 2, 2.5],
                                               "mocap_timeout_s": 0.5},
                                    # the fake mocap does not move: the tracking error grows through a take-off,
                                    # which the gain watchdog would take for the gain change's doing
                                    "gain_change": {"watch_error_m": 5.0}})
    link, mocap = FakeLink(), FakeMocap(rate_hz=100.0)
    app = create_app(lambda: build_runtime(settings, link=link, mocap=mocap))
    with api_client(app) as client:
        yield Env(client, link, mocap)
    assert "stop" in link.calls  # the lifespan stopped the runtime


def test_health_state_settings_docs(env: Env) -> None:
    env.wait_state("ready")
    h = env.c.get("/health").json()
    assert h["status"] == "ok" and h["link_connected"] and h["ticks"] > 0
    s = env.state()
    assert s["vehicle"]["p_m"] == pytest.approx([0.0, 0.0, 0.1]) and s["com"]["p_m"] == pytest.approx([0.0, 0.0, 0.1])
    assert s["link"]["battery_v"] is None  # NaN is served as null, never as invalid JSON
    st = env.c.get("/settings").json()
    assert st["loop"]["rate_hz"] == 100.0 and st["gains"]["kb"] == 0.5 and st["link"]["source_system"] == 255
    schema = env.c.get("/openapi.json").json()
    assert "/trajectory" in schema["paths"] and "/telemetry" not in schema["paths"]  # websockets not in OpenAPI
    assert "m/s" in json.dumps(schema["components"]["schemas"]["TakeoffRequest"])
    assert env.c.get("/docs").status_code == 200


def test_telemetry_websocket_rate(env: Env) -> None:
    with env.c.websocket_connect("/telemetry?rate_hz=20") as ws:
        msgs = [json.loads(ws.receive_text()) for _ in range(5)]
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    assert all("supervisor" in m for m in msgs)


def test_arm_refused_when_not_ready_then_full_flight(env: Env) -> None:
    env.mocap.enabled = False
    env.wait_state("connected")
    before = _key_state(env.state())
    for body in (None, {"force": True}):  # force skips the vehicle's pre-arm checks, never the supervisor's
        r = env.c.post("/arm", json=body)
        assert r.status_code == 409 and "mocap" in r.json()["detail"]
    assert _key_state(env.state()) == before and env.link.armed is False and "arm" not in env.link.calls
    env.mocap.enabled = True
    env.fly()
    assert env.link.armed
    r = env.c.post("/disarm")
    assert r.status_code == 409 and "in the air" in r.json()["detail"]
    assert env.c.post("/takeoff").status_code == 409
    r = env.c.post("/land", json={"speed_m_s": 0.3})
    assert r.status_code == 200
    # the fake vehicle never left the ground: touchdown is detected, then the supervisor disarms it
    env.wait_state("ready")
    assert env.link.armed is False and "disarm" in env.link.calls
    assert env.c.post("/land").status_code == 409


def test_vehicle_denial_is_409(env: Env) -> None:
    env.wait_state("ready")
    env.link.deny_arm = True
    r = env.c.post("/arm")
    assert r.status_code == 409 and "PreArm" in r.json()["detail"]  # the vehicle said no: not possible now
    assert env.state()["supervisor"]["state"] == "ready"


def test_takeoff_validation(env: Env) -> None:
    env.wait_state("ready")
    assert env.c.post("/arm").status_code == 200
    before = _key_state(env.state())
    assert before[0] == "armed"  # the reply's state is published at once
    for body, needle in (({"altitude_m": 50.0}, "altitude_m"), ({"altitude_m": 1.0, "speed_m_s": 0}, "speed_m_s"),
                         ({"altitude_m": "high"}, "altitude_m")):
        r = env.c.post("/takeoff", json=body)
        assert r.status_code == 422 and needle in json.dumps(r.json())
    assert _key_state(env.state()) == before
    r = env.c.post("/takeoff", json={"altitude_m": 2.4, "speed_m_s": 0.5})
    assert r.status_code == 200 and r.json()["supervisor_state"] == "flying"
    s = env.state()
    assert s["trajectory"]["name"] == "takeoff"


def test_takeoff_above_fence_is_422(env: Env) -> None:
    env.wait_state("ready")
    env.c.post("/arm")
    before = _key_state(env.state())
    r = env.c.post("/takeoff", json={"altitude_m": 3.0})
    assert r.status_code == 422 and "geofence on z" in json.dumps(r.json())
    assert _key_state(env.state()) == before


def test_mode(env: Env) -> None:
    env.wait_state("ready")
    assert env.c.post("/mode", json={"mode": "STABILIZE"}).status_code == 200 and env.link.mode == "STABILIZE"
    assert env.c.post("/mode", json={"mode": ""}).status_code == 422
    r = env.c.post("/mode", json={"mode": "NOPE"})  # not an ArduCopter mode: invalid (422), never sent
    assert r.status_code == 422 and "unknown ArduCopter mode" in r.text and "mode NOPE" not in env.link.calls
    assert env.c.post("/mode", json={"mode": "ACRO"}).status_code == 200
    env.fly()
    r = env.c.post("/mode", json={"mode": "STABILIZE"})
    assert r.status_code == 409 and "ACRO" in r.json()["detail"] and env.link.mode == "ACRO"
    r = env.c.post("/mode", json={"mode": "NOPE"})  # issue 18: in the air an unknown mode was 409 "unsafe"
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "mode"] and "unknown ArduCopter mode" in r.text


def test_loop_mode_names_are_the_mavlink_modules() -> None:
    from groundstation.link.mavlink import ARDUCOPTER_MODES
    from groundstation.loop import ARDUCOPTER_MODE_NAMES

    assert frozenset(ARDUCOPTER_MODES) == ARDUCOPTER_MODE_NAMES


def test_controller_get_put(env: Env) -> None:
    env.wait_state("ready")
    g = env.c.get("/controller").json()
    assert g["kb"] == 0.5 and g["variant"] == "bounded" and g["k_i"] == [1.5, 1.5, 2.0]
    before = _key_state(env.state())
    r = env.c.put("/controller", json={**g, "k_tilde": 1.5})  # sigma~ = 1.5 > 1
    assert r.status_code == 422 and "sigma_tilde<=1" in json.dumps(r.json())
    r = env.c.put("/controller", json={**g, "kb": 5.0})  # 3 (0.5 + 5 * 0.5 + 0.75) = 11.25 > g: [4.2.36]
    assert r.status_code == 422 and "4.2.36" in json.dumps(r.json())
    r = env.c.put("/controller", json={**g, "ks": -1.0})
    assert r.status_code == 422 and "ks" in json.dumps(r.json())
    r = env.c.put("/controller", json={**g, "bogus": 1})
    assert r.status_code == 422
    env.wait_ticks()
    assert _key_state(env.state()) == before
    r = env.c.put("/controller", json={**g, "kb": 0.4, "variant": "pd"})
    assert r.status_code == 200
    env.wait_ticks()
    s = env.state()
    assert s["gains"]["kb"] == 0.4 and s["controller"]["variant"] == "pd"
    env.fly()
    before = _key_state(env.state())
    r = env.c.put("/controller", json={**g, "kb": 5.0})  # in flight too: an invalid change is 422, state unchanged
    assert r.status_code == 422 and "4.2.36" in json.dumps(r.json())
    env.wait_ticks()
    assert _key_state(env.state()) == before
    r = env.c.put("/controller", json={**g, "kb": 0.45})  # bounded: the law cannot be switched in flight (409)
    assert r.status_code == 409 and "land first" in r.json()["detail"]
    # a valid one is ramped to in flight (delta-hat carried over; docs/runtime.md §Gains)
    r = env.c.put("/controller", json={**g, "k1": 1.2, "variant": "pd"})
    assert r.status_code == 200 and "ramping" in r.json()["detail"] and "delta-hat kept" in r.json()["detail"]
    t_end = time.monotonic() + 10.0
    while env.state()["gains"]["k1"] != 1.2 and time.monotonic() < t_end:
        time.sleep(0.05)
    s = env.state()
    assert s["gains"]["k1"] == 1.2 and s["supervisor"]["state"] == "flying", s["supervisor"]


def test_controller_non_finite_and_huge_gains_get_422_and_nothing_is_stored(env: Env) -> None:
    """Issue 16 item 3: NaN, Infinity and 1e308 were accepted and stored on the ground (k1 = NaN: 200)."""
    env.wait_state("ready")
    g = env.c.get("/controller").json()
    for key, val in (("kb", math.nan), ("k1", math.nan), ("kn", math.inf), ("ky", -math.inf), ("kn", 1e308),
                     ("ks", 1e308), ("k_i", [1.5, math.nan, 2.0]), ("delta_max_m_s2", [3.0, 3.0, math.inf])):
        body = json.dumps({**g, key: val})  # JSON's NaN / Infinity extensions, as a hostile client sends them
        r = env.c.put("/controller", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 422, (key, val, r.status_code, r.text)
        assert key in json.dumps(r.json()), r.text  # the error names the gain
    env.wait_ticks()
    assert env.c.get("/controller").json() == g


def test_trajectory_endpoint(env: Env) -> None:
    env.wait_state("ready")
    r = env.c.post("/trajectory", json={"kind": "goto", "target_m": [0.5, 0.0, 1.0]})
    assert r.status_code == 409 and "flying" in r.json()["detail"]
    env.fly()
    before = _key_state(env.state())
    bad = [
        ({"kind": "goto", "target_m": [5.0, 0.0, 1.0]}, "geofence on x"),
        ({"kind": "circle", "centre_m": [0, 0, 1.5], "radius_m": 1.0, "omega_rad_s": 2.5, "duration_s": 10},
         "4.2.36"),
        ({"kind": "circle", "centre_m": [0, 0, 1.5], "radius_m": -1.0, "omega_rad_s": 0.1, "duration_s": 10},
         "radius_m"),
        ({"kind": "warp", "target_m": [0, 0, 1]}, "kind"),
        ({"kind": "planner", "text": "0: goto 1 2"}, "takes 3"),
        ({"kind": "goto", "target_m": [0.0, "x", 1.0]}, "target_m"),
    ]
    for body, needle in bad:
        r = env.c.post("/trajectory", json=body)
        assert r.status_code == 422, (body, r.text)
        assert needle in json.dumps(r.json()), (needle, r.text)
    env.wait_ticks()
    assert _key_state(env.state()) == before
    ok = [
        {"kind": "goto", "target_m": [0.5, 0.5, 1.5], "speed_m_s": 0.5},
        {"kind": "hold"},
        {"kind": "circle", "centre_m": [0.6, -0.3, 1.5], "radius_m": 1.0, "omega_rad_s": 0.1, "duration_s": 30},
        {"kind": "sequence", "legs": [{"kind": "goto", "target_m": [0, 1, 1.5], "duration_s": 3},
                                      {"kind": "hold"}], "hold_s": [0, 2]},
        {"kind": "planner", "text": "0: goto 0 0 1.5\n10: goto 1 0 1.5\n20: hold"},
        {"kind": "thesis_sequence", "leg_s": 30},
    ]
    for body in ok:
        r = env.c.post("/trajectory", json=body)
        assert r.status_code == 200, (body, r.text)
        env.wait_ticks()
    s = env.state()
    # issue 18: the name was "thesissequence" (the spec's class name) and the reply said "inf s"
    assert s["trajectory"]["name"] == "thesis_sequence" and math.isfinite(s["reference"]["p_m"][2])
    assert s["trajectory"]["duration_s"] is None  # endless (inf -> null): it holds at the end for ever
    assert s["trajectory"]["motion_s"] == pytest.approx(5 * 30.0)  # 4 legs of 30 s and the return move of 30 s
    assert r.json()["detail"].startswith("thesis_sequence: 150.0 s, then holds") and "inf" not in r.json()["detail"]
    r = env.c.post("/trajectory", json={"kind": "land"})
    assert r.status_code == 200


def test_manipulator(env: Env) -> None:
    env.wait_state("ready")
    before = _key_state(env.state())
    for body, needle in (({"arm_angle_rad": 4.0}, "arm_angle_rad"), ({"m_load_kg": -1}, "m_load_kg"),
                         ({"gripper_closed": "maybe"}, "gripper_closed")):
        r = env.c.put("/manipulator", json=body)
        assert r.status_code == 422 and needle in json.dumps(r.json())
    env.wait_ticks()
    assert _key_state(env.state()) == before
    # no arm fitted in the default profile: a load has nowhere to hang
    r = env.c.put("/manipulator", json={"m_load_kg": 0.236})
    assert r.status_code == 422 and "m_load_kg" in json.dumps(r.json())
    r = env.c.put("/manipulator", json={"arm_angle_rad": 0.5, "gripper_closed": True})
    assert r.status_code == 200
    env.wait_ticks()
    m = env.state()["manipulator"]
    assert m["arm_angle_rad"] == 0.5 and m["gripper_closed"] is True
    assert env.link.sent[-1].arm_angle_rad == 0.5 and env.link.sent[-1].gripper_closed is True


def test_mocap_endpoints(env: Env) -> None:
    env.wait_state("ready")
    m = env.c.get("/mocap").json()
    assert m["kind"] == "udp" and m["vehicle_body_id"] == 1 and m["stats"]["frames"] > 0
    assert env.c.put("/mocap", json={"vehicle_body_id": -3}).status_code == 422
    assert env.c.put("/mocap", json={"vehicle_body_id": 7}).status_code == 200
    env.wait_state("connected")  # body 7 is not in the stream: mocap not fresh
    assert env.c.put("/mocap", json={"vehicle_body_id": 1}).status_code == 200
    env.fly()
    r = env.c.put("/mocap", json={"vehicle_body_id": 2})
    assert r.status_code == 409 and "armed" in r.json()["detail"]


def test_recorder_endpoints(env: Env) -> None:
    env.wait_state("ready")
    assert env.c.post("/recorder/stop").status_code == 409
    assert env.c.post("/recorder/start", json={"name": "../x"}).status_code == 422
    r = env.c.post("/recorder/start", json={"name": "api_run"})
    assert r.status_code == 200 and r.json()["detail"].endswith("api_run.csv")
    assert env.c.post("/recorder/start", json={"name": "again"}).status_code == 409
    env.fly()
    env.wait_ticks(20)
    assert env.c.post("/recorder/stop").status_code == 200
    t_end = time.monotonic() + 20.0
    files: list = []
    while time.monotonic() < t_end:
        files = env.c.get("/recorder").json()["files"]
        if files and files[0]["summary"] is not None and files[0]["plot"]:
            break
        time.sleep(0.1)
    assert files and files[0]["name"] == "api_run.csv" and files[0]["summary"]["rows"] > 10
    csv_text = env.c.get("/recorder/api_run.csv").text
    assert csv_text.splitlines()[0].startswith("t_s,tick,supervisor_state")
    assert env.c.get("/recorder/api_run.png").content[:4] == b"\x89PNG"
    assert env.c.get("/recorder/nothing.csv").status_code == 404


def test_shutdown_lands_and_disarms_a_flying_vehicle(tmp_path: Path) -> None:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                    "safety": {"mocap_timeout_s": 0.5}})
    link, mocap = FakeLink(), FakeMocap(rate_hz=100.0)
    app = create_app(lambda: build_runtime(settings, link=link, mocap=mocap))
    with api_client(app) as client:
        env = Env(client, link, mocap)
        env.fly()
        assert link.armed and "disarm" not in link.calls
    # leaving the lifespan (Ctrl-C in `serve`/`demo`) landed first, then disarmed, then stopped the link
    assert not link.armed
    assert link.calls.index("disarm") < link.calls.index("stop")
    assert link.released >= 1


def test_events_in_time_order_state_entry_time_and_latency_basis(env: Env) -> None:
    """Issue 18: events came out of time order (a supervisor event of the last tick drained after a command's
    event), ``since_s`` was a time stamp under a duration's name; ``clocks_comparable`` says why ``latency_ms`` may
    be null (tests/test_mocap_qualisys_reconnect.py has the FrameChecker's side)."""
    env.fly()
    for body in ({"kind": "goto", "target_m": [0.5, 0.0, 1.5], "speed_m_s": 0.5}, {"kind": "hold"},
                 {"kind": "land"}):
        assert env.c.post("/trajectory", json=body).status_code == 200
        assert env.c.post("/arm").status_code == 409  # refusals are events too
    env.wait_ticks(5)
    s = env.state()
    ts = [e["t_s"] for e in s["events"]]
    assert len(ts) >= 5 and ts == sorted(ts), s["events"]
    sup = s["supervisor"]
    assert "since_s" not in sup and sup["entered_t_s"] <= s["t_s"]
    entered = [e for e in s["events"] if f"-> {sup['state']}" in e["text"]]
    assert entered and entered[-1]["t_s"] == pytest.approx(sup["entered_t_s"])
    assert env.c.get("/mocap").json()["stats"]["clocks_comparable"] is False


def test_status_says_what_the_vehicle_does_not_taking_off_all_flight(env: Env) -> None:
    """Issue 18: the status line (the supervisor's reason, shown by the dashboard) and refusals said "taking off"
    for the whole flight."""
    env.fly()
    assert env.state()["supervisor"]["reason"].startswith("taking off")
    x, y, z = env.state()["reference"]["p_m"]
    r = env.c.post("/trajectory", json={"kind": "goto", "target_m": [x + 0.1, y, z], "duration_s": 1.0})
    assert r.status_code == 200, r.text
    env.wait_ticks()
    sup = env.state()["supervisor"]
    assert sup["state"] == "flying" and sup["reason"] == "flying goto (1.0 s)", sup
    r = env.c.post("/arm")
    assert r.status_code == 409 and "flying goto" in r.json()["detail"] and "taking off" not in r.json()["detail"]
    t_end = time.monotonic() + 5.0
    while "goto done" not in env.state()["supervisor"]["reason"] and time.monotonic() < t_end:
        time.sleep(0.02)
    assert env.state()["supervisor"]["reason"] == f"holding at ({x + 0.1:.2f}, {y:.2f}, {z:.2f}) m (goto done)"
    assert env.c.post("/trajectory", json={"kind": "thesis_sequence", "leg_s": 30}).status_code == 200
    env.wait_ticks()
    assert env.state()["supervisor"]["reason"] == "flying thesis_sequence (150.0 s, then holds)"
    assert env.c.post("/land").status_code == 200
    env.wait_ticks()
    assert env.state()["supervisor"]["state"] == "landing"
