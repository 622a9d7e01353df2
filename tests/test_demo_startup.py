"""Start-up of ``groundstation demo`` (what ``bash scripts/run.sh`` runs): a message at every step with the time
since the start, up to a ready vehicle (issue 18 item 1: nothing was printed while waiting; ``/state`` and the
Arm refusal said "no vehicle heartbeat" with nothing saying "waiting for the simulated vehicle")."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from runtime_doubles import FakeLink, FakeMocap, api_client

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.commands.demo import waiting_text
from groundstation.messages import MocapStats
from groundstation.settings import load_settings
from groundstation.snapshot import Snapshot, SupervisorState, SupervisorView

ROOT = Path(__file__).resolve().parents[1]


def test_the_waiting_steps_name_what_is_awaited() -> None:
    def snap(state: SupervisorState, reason: str, frames: int = 0, seq: int = 5) -> Snapshot:
        return Snapshot(seq=seq, supervisor=SupervisorView(state=state, reason=reason), mocap=MocapStats(frames=frames))

    assert "control loop" in waiting_text(snap(SupervisorState.DISCONNECTED, "x", seq=0))[0]
    text, ready = waiting_text(snap(SupervisorState.DISCONNECTED, "no vehicle heartbeat"))
    assert "waiting for the simulated vehicle" in text and not ready
    text, ready = waiting_text(snap(SupervisorState.CONNECTED, "mocap not fresh (never)"))
    assert "waiting for mocap and the estimator (no mocap frame yet)" in text and not ready
    text, ready = waiting_text(snap(SupervisorState.CONNECTED, "preflight: ARMING_CHECK", frames=10))
    assert "waiting for the preflight" in text and not ready
    assert waiting_text(snap(SupervisorState.READY, "ready to arm", frames=10))[1]


def test_state_and_arm_refusal_say_what_vehicle_is_awaited(tmp_path: Path) -> None:

    settings = load_settings(None, {"data_dir": str(tmp_path), "link": {"vehicle_name": "simulated vehicle",
                                                                         "url": "udpout:127.0.0.1:40001"}})
    link = FakeLink()
    link.connected = False
    with api_client(create_app(lambda: build_runtime(settings, link=link, mocap=FakeMocap()))) as c:
        t_end = time.monotonic() + 5.0
        while c.get("/state").json()["seq"] < 3 and time.monotonic() < t_end:
            time.sleep(0.02)
        sup = c.get("/state").json()["supervisor"]
        assert sup["state"] == "disconnected"
        assert sup["reason"] == "no vehicle heartbeat: waiting for the simulated vehicle (udpout:127.0.0.1:40001)"
        r = c.post("/arm")
        assert r.status_code == 409 and "waiting for the simulated vehicle" in r.json()["detail"]


def test_demo_prints_every_step_with_the_time_up_to_ready(tmp_path: Path) -> None:
    """The real ``groundstation demo`` (fake vehicle in its child process, the loop in its own): the console says
    each step, each line with the time since GS_STARTUP_T0, and the total once the vehicle is ready."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1",
           "GS_STARTUP_T0": f"{time.time() - 5.0:.3f}"}  # as if scripts/run.sh had started 5 s ago
    p = subprocess.Popen([sys.executable, "-m", "groundstation", "demo", "--no-dashboard", "--set", "api.port=0",
                          "--set", f"data_dir={tmp_path}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env=env, cwd=tmp_path, start_new_session=True)
    lines: list[str] = []
    done = threading.Event()

    def pump() -> None:
        assert p.stdout is not None
        for line in p.stdout:
            lines.append(line.rstrip())
            if "start-up done in" in line:
                done.set()
        done.set()

    threading.Thread(target=pump, daemon=True).start()
    try:
        done.wait(240.0)  # a bound, not a timing assertion: the first start compiles the simulator's kernels
    finally:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(60.0)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10.0)
    steps = [ln for ln in lines if re.match(r"^\[\s*\d+\.\d s\] ", ln)]
    text = "\n".join(steps)
    order = ["starting the simulated vehicle", "starting the ground station", "waiting for",
             "ready: the vehicle can be armed", "start-up done in"]
    pos = [text.find(k) for k in order]
    assert all(i >= 0 for i in pos) and pos == sorted(pos), "\n".join(lines[-60:])
    assert 0 <= text.find("REST:") < pos[3] and "heartbeat" in text, text
    t = [float(re.match(r"^\[\s*(\d+\.\d) s\]", ln).group(1)) for ln in steps]  # type: ignore[union-attr]
    assert t == sorted(t) and t[0] >= 5.0, steps  # counted from the script's start
    total = float(re.search(r"start-up done in (\d+\.\d) s", text).group(1))  # type: ignore[union-attr]
    assert total >= t[0]
    assert any("stopping (the vehicle is disarmed)" in ln for ln in lines), lines[-5:]
