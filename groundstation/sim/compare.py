"""The fake vehicle and ArduCopter SITL flown by the same pymavlink script, side by side (issue 15).

Each figure is measured the same way on both (the autopilot alone, no ground station in the loop, real time):

* ``hover_demand``: the throttle output (VFR_HUD.throttle, %) ArduCopter needs to hold 1 m in ALT_HOLD, mean of
  the last 3 s of a 6 s hold;
* ``liftoff_delay_s``: from the throttle stick raised in ALT_HOLD (full climb) until the vehicle is 5 cm up;
* ``acro_<axis>_rise_s``: in ACRO (ACRO_TRAINER 0) at hover, a 0.3 stick step: until the body rate
  (ATTITUDE at 50 Hz) reaches 63 % of the rate ACRO commands (``ACRO_*_RATE`` x ``input_expo(0.3, expo)``);
  ``acro_<axis>_rate_ratio``: the rate reached after 0.4 s over the commanded;
* ``touchdown_to_disarmed_s``: LAND from 1 m: from touchdown (5 cm up) to the heartbeat saying disarmed.

The altitude is VFR_HUD.alt (the fake streams its truth; SITL its EKF's; SITL sends no LOCAL_POSITION_NED without an
EKF origin), so both are measured by what their MAVLink says. ``python -m groundstation.sim.compare --target
fake|sitl --json``; SITL runs in a loopback-only network namespace (``unshare -n``, root), the binary at
``$ARDUCOPTER_SITL`` or ../shared/sitl/arducopter. docs/simulator.md §Side by side has the table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[2]
GCS_SYSID = 255
STICK_STEP = 0.3


def sitl_binary() -> Path | None:
    for cand in (os.environ.get("ARDUCOPTER_SITL"), ROOT.parent / "shared/sitl/arducopter",
                 Path("/work/shared/sitl/arducopter")):
        if cand and Path(cand).is_file():
            return Path(cand)
    return None


class Pilot:
    """A pymavlink GCS: RC overrides at 25 Hz, heartbeats at 1 Hz, messages pumped while it waits."""

    def __init__(self, url: str) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=190)
        self.rc = [1500, 1500, 1000, 1500, 0, 0, 0, 0]
        self.last: dict[str, Any] = {}
        self.att: list[tuple[float, Any]] = []
        self.armed = False
        self._next_rc = self._next_hb = 0.0
        self.overriding = True

    def pump(self, dur_s: float) -> None:
        end = time.monotonic() + dur_s
        while True:
            now = time.monotonic()
            if self.overriding and now >= self._next_rc:
                self.m.mav.rc_channels_override_send(1, 1, *self.rc)
                self._next_rc = now + 0.04
            if self.overriding and now >= self._next_hb:
                self.m.mav.heartbeat_send(6, 8, 0, 0, 0)
                self._next_hb = now + 1.0
            if now >= end:
                return
            msg = self.m.recv_match(blocking=True, timeout=min(0.01, max(0.0, end - now)))
            if msg is None:
                continue
            ty = msg.get_type()
            self.last[ty] = msg
            if ty == "ATTITUDE":
                self.att.append((time.monotonic(), msg))
            elif ty == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & 128)

    def until(self, pred: Any, timeout_s: float, what: str) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.pump(0.02)
            if pred():
                return time.monotonic() - t0
        lp, hud = self.last.get("LOCAL_POSITION_NED"), self.last.get("VFR_HUD")
        raise TimeoutError(f"{what} (armed {self.armed}, {lp}, {hud}, mode "
                           f"{getattr(self.last.get('HEARTBEAT'), 'custom_mode', None)})")

    def command(self, cmd: int, *p: float, timeout_s: float = 3.0) -> int:
        self.m.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
        self.last.pop("COMMAND_ACK", None)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.02)
            a = self.last.get("COMMAND_ACK")
            if a is not None and a.command == cmd:
                return int(a.result)
        raise TimeoutError(f"no ACK for command {cmd}")

    def mode(self, number: int) -> int:
        return self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, number)

    def param(self, name: str, value: float) -> None:
        self.m.mav.param_set_send(1, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        self.pump(0.3)

    def alt_m(self) -> float:
        """VFR_HUD.alt (SITL: above sea level from its EKF; the fake: its truth): differences only."""
        hud = self.last.get("VFR_HUD")
        return float(hud.alt) if hud is not None else math.nan

    def interval(self, msg_id: int, hz: float) -> None:
        self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)


def _stick(x: float) -> int:
    return int(round(1500 + 500 * x))


def fly(url: str, prearm_timeout_s: float = 60.0) -> dict[str, float]:
    """The scripted session; returns the figures (module docstring)."""
    p = Pilot(url)
    ml = mavutil.mavlink
    out: dict[str, float] = {}
    p.until(lambda: "HEARTBEAT" in p.last, 30.0, "no heartbeat")
    for mid, hz in ((ml.MAVLINK_MSG_ID_ATTITUDE, 50.0), (ml.MAVLINK_MSG_ID_VFR_HUD, 20.0),
                    (ml.MAVLINK_MSG_ID_SYS_STATUS, 2.0)):
        p.interval(mid, hz)
    p.param("ACRO_TRAINER", 0)
    p.param("RC_OVERRIDE_TIME", 3)
    p.until(lambda: "SYS_STATUS" in p.last and bool(p.last["SYS_STATUS"].onboard_control_sensors_health
                                                    & ml.MAV_SYS_STATUS_PREARM_CHECK), prearm_timeout_s,
            "pre-arm checks never passed")
    assert p.mode(2) == 0, "ALT_HOLD refused"  # ALT_HOLD
    p.rc[2] = 1000
    p.pump(0.5)
    if p.command(ml.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        raise RuntimeError("arm refused")
    p.pump(1.0)
    z0 = p.alt_m()
    p.rc[2] = 2000  # full climb
    out["liftoff_delay_s"] = p.until(lambda: p.alt_m() - z0 > 0.05, 15.0, "never left the ground")
    p.until(lambda: p.alt_m() - z0 > 0.9, 15.0, "never climbed to 1 m")
    p.rc[2] = 1500  # hold
    p.pump(3.0)
    hud: list[float] = []
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:
        p.pump(0.1)
        hud.append(float(p.last["VFR_HUD"].throttle))
    out["hover_demand"] = sum(hud) / len(hud) / 100.0
    rates = {"roll": (0, "rollspeed", "ACRO_RP_RATE", "ACRO_RP_EXPO"),
             "pitch": (1, "pitchspeed", "ACRO_RP_RATE", "ACRO_RP_EXPO"),
             "yaw": (3, "yawspeed", "ACRO_Y_RATE", "ACRO_Y_EXPO")}
    defaults = {"ACRO_RP_RATE": 360.0, "ACRO_Y_RATE": 202.5, "ACRO_RP_EXPO": 0.3, "ACRO_Y_EXPO": 0.0}
    for axis, (ch, field, rate_p, expo_p) in rates.items():
        assert p.mode(1) == 0, "ACRO refused"  # mid throttle stick: MOT_THST_HOVER (ACRO_THR_MID 0)
        p.pump(0.5)
        e = defaults[expo_p]
        want = math.radians(defaults[rate_p]) * (1 - e) * STICK_STEP / (1 - e * STICK_STEP)  # input_expo
        p.att.clear()
        t0 = time.monotonic()
        p.rc[ch] = _stick(STICK_STEP)  # stick up: +p, +q (nose up), +r (FRD)
        p.pump(0.4)
        p.rc[ch] = 1500
        series = [(t - t0, float(getattr(a, field))) for t, a in p.att]
        out[f"acro_{axis}_rise_s"] = next((t for t, v in series if v >= 0.63 * want), math.nan)
        at = [v for t, v in series if t <= 0.4]
        out[f"acro_{axis}_rate_ratio"] = max(at) / want if at else math.nan
        # back to level and height in ALT_HOLD
        assert p.mode(2) == 0
        p.pump(2.0)
    assert p.mode(9) == 0, "LAND refused"
    p.until(lambda: p.alt_m() - z0 < 0.05, 30.0, "LAND never touched down")
    out["touchdown_to_disarmed_s"] = p.until(lambda: not p.armed, 30.0, "LAND never disarmed")
    return out


def _run_sitl(args: argparse.Namespace) -> dict[str, float]:
    binary = sitl_binary()
    if binary is None:
        raise SystemExit("ArduCopter SITL not found ($ARDUCOPTER_SITL, ../shared/sitl/arducopter)")
    work = tempfile.mkdtemp(prefix="gs-compare-sitl-")
    parm = binary.parent / "copter.parm"
    proc = subprocess.Popen([str(binary), "--model", "quad", "--speedup", "1", "--defaults", str(parm),
                             f"-I{args.instance}", "--home", "59.35,18.07,20,0"], cwd=work,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        return fly(f"tcp:127.0.0.1:{5760 + 10 * args.instance}")
    finally:
        proc.terminate()
        proc.wait(10)
        shutil.rmtree(work, ignore_errors=True)


def _run_fake(args: argparse.Namespace) -> dict[str, float]:
    import socket

    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(target=sink.getsockname()),
                                    prearm_delay_s=0.0))
    v.start()
    try:
        host, port = v.mavlink_address
        return fly(f"udpout:{host}:{port}")
    finally:
        v.stop()
        v.join(5.0)
        sink.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m groundstation.sim.compare", description=__doc__.splitlines()[0])
    ap.add_argument("--target", choices=("fake", "sitl"), required=True)
    ap.add_argument("--instance", type=int, default=7, help="SITL instance number (ports 5760 + 10 N)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.target == "sitl" and not args.inside:
        cmd = ["unshare", "-n", "bash", "-c",
               "ip link set lo up && exec " + " ".join([sys.executable, "-m", "groundstation.sim.compare", *(
                   argv if argv is not None else sys.argv[1:]), "--inside"])]
        return subprocess.call(cmd)
    res = _run_sitl(args) if args.target == "sitl" else _run_fake(args)
    if args.json:
        print(json.dumps({f"{args.target}_{k}": v for k, v in res.items()}))
    else:
        for k, v in res.items():
            print(f"{args.target}_{k} {v:.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
