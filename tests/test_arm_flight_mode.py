"""The arm procedure selects the command backend's flight mode and confirms it before arming (thesis: ACRO,
throttle low, arm, take off); a vehicle that does not enter it is not armed (409); leaving it while armed is an
event. Fake link + fake mocap through the REST API (no sockets)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.interfaces import CommandReply, CommandResult
from groundstation.link.config import CommandBackendKind, LinkConfig
from groundstation.settings import load_settings


class StubbornLink(FakeLink):
    """Accepts DO_SET_MODE but its heartbeat keeps saying the old mode (as a vehicle whose mode change failed)."""

    async def set_mode(self, mode: str) -> CommandReply:
        self.calls.append(f"mode {mode}")
        return CommandReply(CommandResult.ACCEPTED)


def _client(tmp_path: Path, link: FakeLink, backend: str = "rc_override") -> TestClient:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                    "link": {"backend": backend},
                                    "safety": {"fence_lower_m": [-2, -2, -0.5], "fence_upper_m": [2, 2, 2.5],
                                               "mocap_timeout_s": 0.5}})
    return api_client(create_app(lambda: build_runtime(settings, link=link, mocap=FakeMocap(rate_hz=100.0))))


def _wait(c: TestClient, pred, max_s: float = 5.0) -> dict:  # type: ignore[no-untyped-def]
    t_end = time.monotonic() + max_s
    s = c.get("/state").json()
    while not pred(s) and time.monotonic() < t_end:
        time.sleep(0.02)
        s = c.get("/state").json()
    assert pred(s), s["supervisor"]
    return s


@pytest.fixture()
def stabilize_link() -> Iterator[FakeLink]:
    link = FakeLink()
    link.mode = "STABILIZE"  # ArduCopter boots in STABILIZE
    yield link


def test_required_mode_follows_backend() -> None:
    assert LinkConfig().required_mode() == "ACRO"
    assert LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET).required_mode() == "GUIDED_NOGPS"
    assert LinkConfig(flight_mode="alt_hold").required_mode() == "ALT_HOLD"
    with pytest.raises(ValueError):
        LinkConfig(flight_mode="ACRO; rm")


@pytest.mark.parametrize(("backend", "mode"), [("rc_override", "ACRO"), ("attitude_target", "GUIDED_NOGPS")])
def test_arm_selects_backend_mode_first(tmp_path: Path, stabilize_link: FakeLink, backend: str, mode: str) -> None:
    with _client(tmp_path, stabilize_link, backend) as c:
        _wait(c, lambda s: s["supervisor"]["state"] == "ready")
        r = c.post("/arm")
        assert r.status_code == 200, r.text
        calls = stabilize_link.calls
        assert f"mode {mode}" in calls and calls.index(f"mode {mode}") < calls.index("arm")
        assert stabilize_link.mode == mode and stabilize_link.armed


def test_arm_skips_set_mode_when_already_in_mode(tmp_path: Path) -> None:
    link = FakeLink()  # already ACRO
    with _client(tmp_path, link) as c:
        _wait(c, lambda s: s["supervisor"]["state"] == "ready")
        assert c.post("/arm").status_code == 200
        assert not any(x.startswith("mode") for x in link.calls) and link.armed


def test_arm_refused_when_vehicle_stays_in_other_mode(tmp_path: Path) -> None:
    link = StubbornLink()
    link.mode = "STABILIZE"
    with _client(tmp_path, link) as c:
        _wait(c, lambda s: s["supervisor"]["state"] == "ready")
        r = c.post("/arm")
        assert r.status_code == 409, r.text
        assert "ACRO" in r.json()["detail"] and "STABILIZE" in r.json()["detail"]
        assert "arm" not in link.calls and not link.armed
        assert c.get("/state").json()["supervisor"]["state"] == "ready"


def test_arm_refused_when_mode_denied(tmp_path: Path, stabilize_link: FakeLink) -> None:
    with _client(tmp_path, stabilize_link, "attitude_target") as c:
        _wait(c, lambda s: s["supervisor"]["state"] == "ready")

        async def deny(mode: str) -> CommandReply:
            return CommandReply(CommandResult.DENIED, "Flight mode change failed")

        stabilize_link.set_mode = deny  # type: ignore[method-assign]
        r = c.post("/arm")
        assert r.status_code == 409 and "Flight mode change failed" in r.json()["detail"]
        assert not stabilize_link.armed


def test_mode_mismatch_while_flying_is_an_event(tmp_path: Path) -> None:
    link = FakeLink()
    with _client(tmp_path, link) as c:
        _wait(c, lambda s: s["supervisor"]["state"] == "ready")
        assert c.post("/arm").status_code == 200
        assert c.post("/takeoff", json={"altitude_m": 1.5}).status_code == 200
        _wait(c, lambda s: s["supervisor"]["state"] == "flying")
        link.mode = "LAND"  # e.g. the vehicle's RC failsafe
        s = _wait(c, lambda s: any("LAND" in e["text"] and "ACRO" in e["text"] for e in s["events"]))
        warn = [e for e in s["events"] if "switched to LAND" in e["text"]]
        assert len(warn) == 1 and warn[0]["level"] == "warning"
