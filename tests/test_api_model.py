"""REST for the gaps between the runtime and the dashboard: PUT/GET /model (the CoM model [10.2.2]),
POST /controller/reset_integral, POST /link/reconnect, the snapshot's bodies and path ahead, and the
dashboard port policy of ``run_server`` (a taken port fails start-up; no REST-only fallback)."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client, poll_state

from groundstation.api import create_app, run_server
from groundstation.app import build_runtime
from groundstation.settings import load_settings


class Env:
    def __init__(self, client: TestClient, link: FakeLink) -> None:
        self.c, self.link = client, link

    def state(self) -> dict:
        return self.c.get("/state").json()

    def wait(self, pred, max_s: float = 5.0) -> dict:  # type: ignore[no-untyped-def]
        return poll_state(self.state, pred, max_s)

    def fly(self) -> None:
        self.wait(lambda s: s["supervisor"]["state"] == "ready")
        assert self.c.post("/arm").status_code == 200
        assert self.c.post("/takeoff", json={"altitude_m": 1.5}).status_code == 200
        self.wait(lambda s: s["supervisor"]["state"] == "flying")


def _settings(tmp_path: Path, **more: object):  # type: ignore[no-untyped-def]
    return load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                "vehicle": {"arm": {}},
                                "safety": {"fence_lower_m": [-2, -2, -0.5], "fence_upper_m": [2, 2, 2.5],
                                           "mocap_timeout_s": 0.5}, **more})


@pytest.fixture()
def env(tmp_path: Path) -> Iterator[Env]:
    settings = _settings(tmp_path)
    link, mocap = FakeLink(), FakeMocap(rate_hz=100.0)
    with api_client(create_app(lambda: build_runtime(settings, link=link, mocap=mocap))) as client:
        yield Env(client, link)


def test_model_get_put_on_the_ground_and_refused_in_flight(env: Env) -> None:
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    m = env.c.get("/model").json()
    assert m["attachment"] == "arm" and m["m_vehicle_kg"] == pytest.approx(1.442) and not m["oblivious"]
    total0 = m["m_total_kg"]
    assert total0 == pytest.approx(1.442 + 0.290)
    # invalid: a load without an arm (validate_model), a mass out of bounds: 422, nothing changes
    r = env.c.put("/model", json={"attachment": "bar", "m_load_kg": 0.2})
    assert r.status_code == 422 and "arm" in r.text
    assert env.c.put("/model", json={"m_vehicle_kg": -1.0}).status_code == 422
    assert env.c.get("/model").json() == m
    # on the ground: applied at once, seen in the snapshot (model and total mass)
    r = env.c.put("/model", json={"attachment": "bar", "oblivious": True})
    assert r.status_code == 200, r.text
    s = env.state()
    assert s["model"]["bar"] is not None and s["model"]["arm"] is None and s["model"]["oblivious"] is True
    assert s["m_total_kg"] == pytest.approx(1.442)  # oblivious: the controller uses m_q alone [10.2.4]
    assert env.c.put("/model", json={"oblivious": False}).status_code == 200
    assert env.state()["m_total_kg"] == pytest.approx(1.442 + 0.350)
    assert env.c.put("/model", json={"attachment": "arm", "oblivious": False, "m_load_kg": 0.1}).status_code == 200
    assert env.state()["m_total_kg"] == pytest.approx(1.442 + 0.290 + 0.1)
    # armed (still on the ground): refused, the touchdown check's reference height was taken at arming
    assert env.c.post("/arm").status_code == 200
    r = env.c.put("/model", json={"attachment": "none", "m_load_kg": 0.0})
    assert r.status_code == 409 and "disarmed" in r.json()["detail"]
    # flying: a change is refused (409) and the model stays; re-sending the model in use is fine
    assert env.c.post("/takeoff", json={"altitude_m": 1.5}).status_code == 200
    env.wait(lambda s: s["supervisor"]["state"] == "flying")
    r = env.c.put("/model", json={"m_vehicle_kg": 1.6})
    assert r.status_code == 409 and "ground" in r.json()["detail"]
    assert env.state()["model"]["m_vehicle_kg"] == pytest.approx(1.442)
    assert env.c.put("/model", json={"m_vehicle_kg": 1.442}).status_code == 200


def test_reset_integral_and_link_reconnect(env: Env) -> None:
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    r = env.c.post("/link/reconnect")
    assert r.status_code == 200, r.text
    assert env.link.calls.count("start") >= 2 and "stop" in env.link.calls  # the loop restarted its link
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    assert env.c.post("/controller/reset_integral").status_code == 200
    env.fly()
    r = env.c.post("/link/reconnect")
    assert r.status_code == 409 and "armed" in r.json()["detail"]


class _CheckedLink(FakeLink):
    """A FakeLink with a parameter preflight: the first vehicle passes, the one after a reconnect has
    ACRO_TRAINER on (an error: arming must stay refused)."""

    def __init__(self) -> None:
        super().__init__()
        self.preflights = 0

    async def preflight(self):  # type: ignore[no-untyped-def]
        from groundstation.link.config import AcroRates, PwmRange, ThrottlePwm
        from groundstation.link.params import ParamIssue, PreflightReport, Severity

        self.preflights += 1
        starts = self.calls.count("start")
        issues = () if starts < 2 else (ParamIssue("ACRO_TRAINER", 2.0, Severity.ERROR, "trainer on"),)
        return PreflightReport(issues, AcroRates(), 0.39, 0.65, 0.39, PwmRange(), PwmRange(), PwmRange(),
                               ThrottlePwm())


def test_link_reconnect_runs_the_preflight_again(tmp_path: Path) -> None:
    link, mocap = _CheckedLink(), FakeMocap(rate_hz=100.0)
    settings = _settings(tmp_path)
    with api_client(create_app(lambda: build_runtime(settings, link=link, mocap=mocap))) as client:
        env = Env(client, link)
        env.wait(lambda s: s["supervisor"]["state"] == "ready")
        assert link.preflights == 1
        r = client.post("/link/reconnect")
        assert r.status_code == 200 and "re-checked" in r.json()["detail"], r.text
        s = env.wait(lambda s: any("ACRO_TRAINER" in p for p in s["supervisor"]["preflight_problems"]))
        assert link.preflights >= 2 and s["supervisor"]["state"] == "connected"
        r = client.post("/arm")
        assert r.status_code == 409 and "ACRO_TRAINER" in r.text  # the new vehicle's parameters hold arming back


def test_put_mocap_switches_the_source_on_the_ground_and_refuses_in_flight(env: Env) -> None:
    """PUT /mocap {kind, address}: the fake source is replaced by a UDP receiver that flies on (its MCP1 frames
    make the supervisor ready); a source that cannot start is refused (409) and the one in use kept; armed: 409."""
    from groundstation.mocap.wire import WireBody, WireFrame, encode

    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert env.c.put("/mocap", json={"kind": "udp"}).status_code == 422  # kind without address
    assert env.c.put("/mocap", json={"kind": "vicon", "address": "x"}).status_code == 422
    r = env.c.put("/mocap", json={"kind": "udp", "address": f"127.0.0.1:{port}"})
    assert r.status_code == 200, r.text
    m = env.c.get("/mocap").json()
    assert m["kind"] == "udp" and m["address"] == f"127.0.0.1:{port}" and m["source"] == "udp"
    # the fake source is stopped: without frames on the new port the vehicle pose goes stale
    env.wait(lambda s: s["supervisor"]["state"] == "connected")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        t_end = time.monotonic() + 5.0
        k = 0
        while env.state()["supervisor"]["state"] != "ready" and time.monotonic() < t_end:
            k += 1
            z = 0.1 + 1e-6 * (k % 2)
            tx.sendto(encode(WireFrame(k, 10_000 * k, (WireBody(1, "vehicle", True, (0.0, 0.0, z),
                                                                (1.0, 0.0, 0.0, 0.0)),))), ("127.0.0.1", port))
            time.sleep(0.01)
        s = env.state()
        assert s["supervisor"]["state"] == "ready" and s["mocap"]["frames"] > 0 and s["mocap_source"] == "udp"
        # a port that cannot be bound: refused, the UDP source in use stays
        r = env.c.put("/mocap", json={"kind": "udp", "address": "203.0.113.1:9"})
        assert r.status_code == 409 and "kept udp" in r.json()["detail"], r.text
        assert env.c.get("/mocap").json()["address"] == f"127.0.0.1:{port}"
        frames = env.state()["mocap"]["frames"]
        tx.sendto(encode(WireFrame(k + 1, 10_000 * (k + 1), (WireBody(1, "vehicle", True, (0.0, 0.0, 0.1),
                                                                      (1.0, 0.0, 0.0, 0.0)),))), ("127.0.0.1", port))
        env.wait(lambda s: s["mocap"]["frames"] > frames)  # the restored receiver still receives
        assert env.c.post("/arm").status_code == 200
        r = env.c.put("/mocap", json={"kind": "udp", "address": f"127.0.0.1:{port}"})
        assert r.status_code == 409 and "armed" in r.json()["detail"]
    finally:
        tx.close()


def test_snapshot_path_ahead_follows_a_rest_trajectory(env: Env) -> None:
    env.fly()
    r = env.c.post("/trajectory", json={"kind": "goto", "target_m": [1.0, 0.0, 1.5], "duration_s": 4.0})
    assert r.status_code == 200
    s = env.wait(lambda s: s["trajectory"]["name"] == "goto")
    pv = s["trajectory"]["preview"]
    # t_s may be a hair below 0 right after the command (published at the last tick's time); t0 is >= 0
    assert pv["dt_s"] == pytest.approx(0.2) and 0.0 <= pv["t0_s"] <= max(0.0, s["trajectory"]["t_s"]) + 1e-9
    pts = pv["points_m"]
    assert pts[-1] == pytest.approx([1.0, 0.0, 1.5], abs=1e-6)  # ends where the goto ends (4 s: 21 samples)
    assert len(pts) == int(round((4.0 - pv["t0_s"]) / 0.2)) + 1
    xs = [p[0] for p in pts]
    assert xs == sorted(xs) and xs[0] < 0.5


def _taken_port() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s


def test_run_server_fails_when_the_dashboard_port_is_taken(tmp_path: Path) -> None:
    with _taken_port() as held:
        port = held.getsockname()[1]
        settings = _settings(tmp_path, api={"port": 0, "dashboard_port": port})
        built: list[object] = []
        lines: list[str] = []

        def make():  # type: ignore[no-untyped-def]
            rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap())
            built.append(rt)
            return rt

        rc = run_server(settings, make, dashboard=True, banner=lines.append)
    assert rc != 0 and not built  # refused before the runtime (sockets, link) was even built
    assert any(f"dashboard port {port}" in ln and "in use" in ln for ln in lines), lines


def test_lifespan_fails_when_the_dashboard_cannot_start(tmp_path: Path) -> None:
    """The port is taken between run_server's check and the lifespan: start-up fails, the runtime stops."""
    from web.dashboard import DashboardPortError

    with _taken_port() as held:
        settings = _settings(tmp_path, api={"dashboard_port": held.getsockname()[1]})
        link = FakeLink()
        app = create_app(lambda: build_runtime(settings, link=link, mocap=FakeMocap()), start_dashboard=True)
        with pytest.raises(DashboardPortError), api_client(app):
            pass
    assert "stop" in link.calls and isinstance(app.state.startup_error, DashboardPortError)


def test_run_server_banner_prints_the_dashboard_url(tmp_path: Path) -> None:
    """Port 0 (any free port): the banner shows the port the dashboard really bound, then a SIGINT stops it."""
    import os
    import signal
    import threading

    settings = _settings(tmp_path, api={"port": 0, "dashboard_port": 0})
    lines: list[str] = []

    def banner(line: str) -> None:
        lines.append(line)
        if line.startswith("dashboard:"):
            threading.Timer(0.2, lambda: os.kill(os.getpid(), signal.SIGINT)).start()

    rc = run_server(settings, lambda: build_runtime(settings, link=FakeLink(), mocap=FakeMocap()), banner=banner)
    dash = [ln for ln in lines if ln.startswith("dashboard:")]
    assert rc == 0 and dash, lines
    url = dash[0].split()[-1]
    assert url.startswith("http://127.0.0.1:") and not url.endswith(":0")
    rest = [ln for ln in lines if ln.startswith("REST:")]
    assert rest and ":0 " not in rest[0], rest  # the REST port really bound, too
