"""The fake vehicle driven by the MAVLink software a user would point at it (issue 15): MAVProxy headless and
MAVSDK-Python, real time on loopback.

MAVProxy runs from ``.venv-peers`` (``scripts/test.sh`` makes it: MAVProxy without its GUI dependencies, which
are a gigabyte of VTK and OpenCV); MAVSDK (a ctypes binding with its own native library) is a test dependency.
Each test skips, saying why, where its tool is absent. What they check is what a user sees: the vehicle found,
parameters fetched without a MAVFTP timeout, no fence breach, mode changes, arm refusals with ArduCopter's text,
arm/disarm, land, and the telemetry MAVSDK's API exposes.
"""

from __future__ import annotations

import math
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from groundstation.sim.autopilot import ParamTable
from groundstation.sim.vehicle import SimVehicle
from tests.sim_pilot import loopback_vehicle

ROOT = Path(__file__).resolve().parents[1]
PEERS_PY = Path(os.environ.get("GS_PEERS_PYTHON", ROOT / ".venv-peers" / "bin" / "python"))


@pytest.fixture
def vehicle() -> Iterator[SimVehicle]:
    v = loopback_vehicle(params=(("SIM_RC_FAIL", 1),))  # no receiver: the GCS's overrides are the RC
    yield v
    v.stop()
    assert v.join(5.0)


class _Console:
    """MAVProxy's console over pipes: lines out, commands in, waits on what it prints."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.p = subprocess.Popen(args, cwd=cwd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        self._q: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self._q.put(line.rstrip("\n"))

    def expect(self, text: str, timeout_s: float = 20.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; it printed:\n" + "\n".join(self.lines[-40:]))

    def send(self, cmd: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def close(self) -> None:
        try:
            self.send("exit")
        except (BrokenPipeError, OSError):
            pass
        try:
            self.p.wait(5.0)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(5.0)
        while not self._q.empty():
            self.lines.append(self._q.get())


def _mavproxy() -> list[str]:
    if not PEERS_PY.exists():
        pytest.skip(f"MAVProxy's venv {PEERS_PY.parent.parent} is absent (scripts/test.sh makes it)")
    script = PEERS_PY.parent / "mavproxy.py"
    if not script.exists():
        pytest.skip(f"{script} is absent")
    return [str(PEERS_PY), str(script)]


def test_mavproxy_headless_connects_fetches_parameters_changes_mode_arms_and_disarms(
        vehicle: SimVehicle, tmp_path: Path) -> None:
    host, port = vehicle.mavlink_address
    con = _Console([*_mavproxy(), f"--master=udpout:{host}:{port}", "--state-basedir", str(tmp_path)], tmp_path)
    try:
        con.expect("Detected vehicle 1:1")
        n_params = int(con.expect("Received ").split()[1])  # "Received 82 parameters"
        assert n_params == len(ParamTable())
        con.send("mode ACRO")
        con.expect("Mode ACRO")
        con.send("arm throttle")  # no RC yet: ArduCopter's refusal, as text
        con.expect("PreArm: RC not found")
        con.send("rc 3 1000")  # MAVProxy's rc module now overrides the throttle, low
        time.sleep(0.5)
        con.send("arm throttle")
        con.expect("ARMED")
        con.send("disarm")
        con.expect("DISARMED")
        con.send("mode FOO")
        con.expect("Unknown mode")
    finally:
        con.close()
    out = "\n".join(con.lines)
    assert "fence breach" not in out, out  # SYS_STATUS: the geofence present and healthy, as ArduCopter's
    assert "FTP: request timed out" not in out, out  # MAVFTP refused at once: the parameter protocol took over


def test_mavsdk_sees_the_vehicle_its_telemetry_and_flies_arm_takeoff_land() -> None:
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python (mavsdk>=4) is a test dependency")
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.telemetry import LandedState, Telemetry

    v = loopback_vehicle(params=(("FS_THR_ENABLE", 0.0),))  # no RC in MAVSDK's hands: no radio pre-arm check
    host, port = v.mavlink_address
    m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
    try:
        assert m.add_any_connection(f"udpout://{host}:{port}") == mavsdk.ConnectionResult.SUCCESS
        system = m.first_autopilot(15.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act = Telemetry(system), Action(system)

        def until(pred: Any, what: str, timeout_s: float = 10.0) -> None:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                if pred():
                    return
                time.sleep(0.05)
            raise AssertionError(what)

        until(lambda: tel.landed_state() == LandedState.ON_GROUND, "landed_state never arrived")
        assert tel.in_air() is False
        until(lambda: math.isfinite(tel.position().latitude_deg), "position never arrived")
        pos = tel.position()
        assert abs(pos.latitude_deg - 59.35) < 1e-3 and abs(pos.relative_altitude_m) < 0.5
        act.arm()
        until(lambda: tel.armed(), "not armed")
        with pytest.raises(ActionError):  # no take-off in STABILIZE: ArduCopter's FAILED
            act.takeoff()
        act.land()  # MAV_CMD_NAV_LAND with NaN position: LAND, and LAND's land detector disarms on the ground
        until(lambda: not tel.armed(), "LAND never disarmed on the ground", 15.0)
    finally:
        del m
        v.stop()
        assert v.join(5.0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
