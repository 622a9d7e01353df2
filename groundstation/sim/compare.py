"""The fake vehicle and ArduCopter SITL flown by the same pymavlink script, side by side (issue 15).

Each figure is measured the same way on both (the autopilot alone, no ground station in the loop, real time):

* ``liftoff_delay_s``: from the throttle stick raised in ALT_HOLD (full climb) until the vehicle is 5 cm up;
* ``takeoff_overshoot_m``: that climb, the stick back to centre at 0.9 m: the highest height reached above the
  height ALT_HOLD then holds (the mean of the last 3 s of a 6 s hold);
  ``takeoff_climb_m_s`` the climb rate (VFR_HUD.climb) when the stick centred;
* ``hover_demand``: the throttle output (VFR_HUD.throttle, %) ArduCopter needs in that hold, mean of its last 3 s;
* ``acro_<axis>_rise_s``, ``acro_<axis>_peak_ratio``: in ACRO (ACRO_TRAINER 0) at hover, a 0.3 stick step, held
  0.4 s on roll and pitch, 2 s on yaw: until the body rate (ATTITUDE at 50 Hz) reaches 63 % of the rate ACRO
  commands, and the highest rate over the commanded. The commanded rate is ArduCopter's own: the stick through its
  dead zone (``RCn_DZ``, read from the vehicle: 0.3 stick is 0.271 of full travel with the default 20 us), times
  ``ACRO_*_RATE`` x ``input_expo(., ACRO_*_EXPO)``. ``acro_yaw_settled_ratio``: the mean yaw rate over the last
  0.5 s of its 2 s step over the commanded (a yaw step settles in ~1.5 s on SITL: 0.4 s was too short);
* ``touchdown_to_disarmed_s``: LAND from 1 m: from touchdown (5 cm up) to the heartbeat saying disarmed;
* ``death_rx_*`` (the simulated receiver present, SIM_RC_FAIL 0) and ``death_norx_*`` (SIM_RC_FAIL 1): in an
  ALT_HOLD hover at ~1 m (a gentle climb; ``_height_m`` the height then) the pilot falls silent (no RC override,
  no heartbeat):
  ``_mode_s`` until the flight mode changes (NaN: it did not; ``_mode`` the mode number then, -1 none),
  ``_touchdown_s`` until 5 cm up, ``_touchdown_m_s`` the sink rate then (VFR_HUD.climb, the fastest over the last
  0.5 s), ``_disarmed_s`` until the heartbeat says disarmed (NaN: not within ``DEATH_WAIT_S``), ``_drift_m`` the
  horizontal distance from where the pilot fell silent to the touchdown (SITL: SIM_STATE; the fake:
  LOCAL_POSITION_NED). ``GS_COMPARE_TRACE=1`` prints the timelines to stderr.

Heights and positions are each vehicle's truth: SITL's SIM_STATE, the fake's VFR_HUD.alt and LOCAL_POSITION_NED
(which it streams from its true state). SITL flies without GPS (``GPS1_TYPE 0``, an indoor lab: RTL then fails and
the radio failsafe lands).
``python -m groundstation.sim.compare --target fake|sitl --json``; SITL runs in a loopback-only network namespace
(``unshare -n``, root), the binary at ``$ARDUCOPTER_SITL`` or ../shared/sitl/arducopter. docs/simulator.md §Side by
side has the table.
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
DEATH_WAIT_S = 45.0
# the station-death flights climb gently (0.6 m/s: (1700 - 1600) / 400 x PILOT_SPEED_UP) so that both vehicles stop
# near 1 m (at full stick ALT_HOLD's decelerating target carries SITL to ~3 m)
DEATH_CLIMB_STICK_US = 1700
_EARTH_R_M = 6378137.0


def sitl_binary() -> Path | None:
    for cand in (os.environ.get("ARDUCOPTER_SITL"), ROOT.parent / "shared/sitl/arducopter",
                 Path("/work/shared/sitl/arducopter")):
        if cand and Path(cand).is_file():
            return Path(cand)
    return None


class Pilot:
    """A pymavlink GCS: RC overrides at 25 Hz, heartbeats at 1 Hz, messages pumped while it
    waits; ``overriding`` False is a dead station (neither)."""

    def __init__(self, url: str) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=190)
        self.rc = [1500, 1500, 1000, 1500, 0, 0, 0, 0]
        self.last: dict[str, Any] = {}
        self.att: list[tuple[float, Any]] = []
        self.hud: list[tuple[float, Any]] = []
        self.armed = False
        self._next_rc = self._next_hb = 0.0
        self.overriding = True
        self.climb_at_release_m_s = math.nan
        self.trace: list[str] = []  # the station-death timelines (printed to stderr with --trace)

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
            elif ty == "VFR_HUD":
                self.hud.append((time.monotonic(), msg))
            elif ty == "HEARTBEAT" and msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1:
                self.armed = bool(msg.base_mode & 128)

    def until(self, pred: Any, timeout_s: float, what: str) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.pump(0.02)
            if pred():
                return time.monotonic() - t0
        lp, hud = self.last.get("LOCAL_POSITION_NED"), self.last.get("VFR_HUD")
        raise TimeoutError(f"{what} (armed {self.armed}, {lp}, {hud}, mode {self.mode_number()})")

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

    def mode_number(self) -> int:
        hb = self.last.get("HEARTBEAT")
        return int(hb.custom_mode) if hb is not None else -1

    def param(self, name: str, value: float) -> None:
        self.m.mav.param_set_send(1, 1, name.encode(), value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        self.pump(0.3)

    def read_param(self, name: str, default: float, timeout_s: float = 1.5) -> float:
        """The vehicle's value (PARAM_REQUEST_READ), ``default`` if it does not answer."""
        self.last.pop("PARAM_VALUE", None)
        self.m.mav.param_request_read_send(1, 1, name.encode(), -1)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.02)
            pv = self.last.get("PARAM_VALUE")
            if pv is not None and pv.param_id == name:
                return float(pv.param_value)
        return default

    def alt_m(self) -> float:
        """Altitude, differences only: SITL's SIM_STATE (its truth; without GPS its EKF has no origin and VFR_HUD.alt
        stays 0), else VFR_HUD.alt (the fake: its truth)."""
        ss = self.last.get("SIM_STATE")
        if ss is not None:
            return float(ss.alt)
        hud = self.last.get("VFR_HUD")
        return float(hud.alt) if hud is not None else math.nan

    def xy_m(self) -> tuple[float, float]:
        """Horizontal position, m: SITL's SIM_STATE (truth; north, east from lat/lon), else LOCAL_POSITION_NED."""
        ss = self.last.get("SIM_STATE")
        if ss is not None:  # lat_int/lon_int (1e-7 deg) where sent, else the float degrees
            lat = ss.lat_int * 1e-7 if getattr(ss, "lat_int", 0) else float(ss.lat)
            lon = ss.lon_int * 1e-7 if getattr(ss, "lon_int", 0) else float(ss.lon)
            return (math.radians(lat) * _EARTH_R_M, math.radians(lon) * _EARTH_R_M * math.cos(math.radians(lat)))
        lp = self.last.get("LOCAL_POSITION_NED")
        return (float(lp.x), float(lp.y)) if lp is not None else (math.nan, math.nan)

    def interval(self, msg_id: int, hz: float) -> None:
        self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)


def _stick(x: float) -> int:
    return int(round(1500 + 500 * x))


def _stick_dz(x: float, dz_us: float) -> float:
    """``RC_Channel::norm_input_dz`` of the stick at ``x`` of its half travel (500 us): what the autopilot reads."""
    us = 500.0 * abs(x)
    return math.copysign(max(0.0, us - dz_us) / (500.0 - dz_us), x)


def _expo(x: float, e: float) -> float:
    """ArduPilot ``input_expo``."""
    return x if e >= 0.95 else (1.0 - e) * x / (1.0 - e * abs(x))


def _climb_to(p: Pilot, z0: float, height_m: float, stick_us: int = 2000) -> float:
    """ALT_HOLD, the throttle stick at ``stick_us`` (2000: full climb, PILOT_SPEED_UP) until ``height_m`` up, then
    to centre; returns the lift-off delay."""
    p.rc[2] = stick_us
    delay = p.until(lambda: p.alt_m() - z0 > 0.05, 15.0, "never left the ground")
    p.until(lambda: p.alt_m() - z0 > height_m, 15.0, f"never climbed to {height_m} m")
    p.rc[2] = 1500
    p.trace.append(f"climb released at {p.alt_m() - z0:.3f} m (ground {z0:.3f})")
    hud = p.last.get("VFR_HUD")
    p.climb_at_release_m_s = float(hud.climb) if hud is not None else math.nan
    return delay


def _arm_althold(p: Pilot) -> float:
    """ALT_HOLD, throttle low, arm; returns the ground altitude (VFR_HUD.alt)."""
    assert p.mode(2) == 0, "ALT_HOLD refused"
    p.rc[2] = 1000
    p.pump(0.5)
    if p.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        raise RuntimeError("arm refused")
    p.pump(1.0)
    return p.alt_m()


def _station_death(p: Pilot, out: dict[str, float], key: str) -> None:
    """Hover in ALT_HOLD at 1 m, then the pilot falls silent: what the autopilot does (module docstring)."""
    z0 = _arm_althold(p)
    _climb_to(p, z0, 0.9, DEATH_CLIMB_STICK_US)
    p.pump(4.0)
    mode0, xy0 = p.mode_number(), p.xy_m()
    out[f"{key}_height_m"] = p.alt_m() - z0
    p.overriding = False
    t_trace = -1.0
    t0 = time.monotonic()
    t_mode = t_touch = t_disarm = math.nan
    sink = math.nan
    xy_touch = (math.nan, math.nan)
    while time.monotonic() - t0 < DEATH_WAIT_S:
        p.pump(0.02)
        t = time.monotonic() - t0
        if math.isnan(t_mode) and p.mode_number() != mode0:
            t_mode, out[f"{key}_mode"] = t, float(p.mode_number())
        if math.isnan(t_touch) and p.alt_m() - z0 < 0.05:
            t_touch, xy_touch = t, p.xy_m()
            recent = [float(h.climb) for th, h in p.hud if th >= time.monotonic() - 0.5]
            sink = -min(recent) if recent else math.nan
        if not p.armed:
            t_disarm = t
            break
        if t >= t_trace + 0.5:
            t_trace = t
            p.trace.append(f"{key} {t:.2f} alt {p.alt_m() - z0:.3f} mode {p.mode_number()} armed {p.armed}")
    out.setdefault(f"{key}_mode", -1.0)
    out[f"{key}_mode_s"], out[f"{key}_touchdown_s"], out[f"{key}_disarmed_s"] = t_mode, t_touch, t_disarm
    out[f"{key}_touchdown_m_s"] = sink
    out[f"{key}_drift_m"] = math.hypot(xy_touch[0] - xy0[0], xy_touch[1] - xy0[1])
    # the station is back: throttle low, and a disarmed vehicle before the next flight
    p.rc[2] = 1000
    p.overriding = True
    p.pump(1.0)
    if p.armed:
        assert p.mode(9) == 0, "LAND refused"
        p.until(lambda: not p.armed, 40.0, "never disarmed after the station death")
    p.pump(1.0)


def fly(url: str, prearm_timeout_s: float = 60.0) -> dict[str, float]:
    """The scripted session; returns the figures (module docstring)."""
    p = Pilot(url)
    ml = mavutil.mavlink
    out: dict[str, float] = {}
    p.until(lambda: "HEARTBEAT" in p.last, 30.0, "no heartbeat")
    for mid, hz in ((ml.MAVLINK_MSG_ID_ATTITUDE, 50.0), (ml.MAVLINK_MSG_ID_VFR_HUD, 20.0),
                    (ml.MAVLINK_MSG_ID_SYS_STATUS, 2.0), (ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0),
                    (ml.MAVLINK_MSG_ID_SIM_STATE, 50.0)):
        p.interval(mid, hz)  # (the fake has no SIM_STATE: it refuses that one)
    p.param("ACRO_TRAINER", 0)
    p.param("RC_OVERRIDE_TIME", 3)
    p.param("SIM_RC_FAIL", 0)
    rd = {n: p.read_param(n, d) for n, d in (("ACRO_RP_RATE", 360.0), ("ACRO_Y_RATE", 202.5), ("ACRO_RP_EXPO", 0.3),
                                             ("ACRO_Y_EXPO", 0.0), ("RC1_DZ", 20.0),
                                             ("RC2_DZ", 20.0), ("RC4_DZ", 20.0))}
    p.until(lambda: "SYS_STATUS" in p.last and bool(p.last["SYS_STATUS"].onboard_control_sensors_health
                                                    & ml.MAV_SYS_STATUS_PREARM_CHECK), prearm_timeout_s,
            "pre-arm checks never passed")
    z0 = _arm_althold(p)
    out["liftoff_delay_s"] = _climb_to(p, z0, 0.9)
    out["takeoff_climb_m_s"] = p.climb_at_release_m_s
    alts: list[float] = []
    t_end = time.monotonic() + 6.0
    hud: list[float] = []
    while time.monotonic() < t_end:
        p.pump(0.05)
        alts.append(p.alt_m() - z0)
        if t_end - time.monotonic() < 3.0:
            hud.append(float(p.last["VFR_HUD"].throttle))
    hold = alts[len(alts) // 2:]
    out["takeoff_overshoot_m"] = max(alts) - sum(hold) / len(hold)
    out["hover_demand"] = sum(hud) / len(hud) / 100.0
    rates = {"roll": (0, "rollspeed", "ACRO_RP_RATE", "ACRO_RP_EXPO", "RC1_DZ", 0.4),
             "pitch": (1, "pitchspeed", "ACRO_RP_RATE", "ACRO_RP_EXPO", "RC2_DZ", 0.4),
             "yaw": (3, "yawspeed", "ACRO_Y_RATE", "ACRO_Y_EXPO", "RC4_DZ", 2.0)}
    for axis, (ch, field, rate_p, expo_p, dz_p, hold_s) in rates.items():
        assert p.mode(1) == 0, "ACRO refused"  # mid throttle stick: MOT_THST_HOVER (ACRO_THR_MID 0)
        p.pump(0.5)
        want = math.radians(rd[rate_p]) * _expo(_stick_dz(STICK_STEP, rd[dz_p]), rd[expo_p])
        p.att.clear()
        t0 = time.monotonic()
        p.rc[ch] = _stick(STICK_STEP)  # stick up: +p, +q (nose up), +r (FRD)
        p.pump(hold_s)
        p.rc[ch] = 1500
        series = [(t - t0, float(getattr(a, field))) for t, a in p.att]
        out[f"acro_{axis}_rise_s"] = next((t for t, v in series if v >= 0.63 * want), math.nan)
        at = [v for t, v in series if t <= hold_s]
        out[f"acro_{axis}_peak_ratio"] = max(at) / want if at else math.nan
        if axis == "yaw":
            late = [v for t, v in series if hold_s - 0.5 <= t <= hold_s]
            out["acro_yaw_settled_ratio"] = sum(late) / len(late) / want if late else math.nan
        # back to level and height in ALT_HOLD
        assert p.mode(2) == 0
        p.pump(2.0)
    assert p.mode(9) == 0, "LAND refused"
    p.until(lambda: p.alt_m() - z0 < 0.05, 30.0, "LAND never touched down")
    out["touchdown_to_disarmed_s"] = p.until(lambda: not p.armed, 30.0, "LAND never disarmed")
    p.rc[2] = 1000
    p.pump(2.0)
    _station_death(p, out, "death_rx")
    p.param("SIM_RC_FAIL", 1)
    p.pump(1.0)
    _station_death(p, out, "death_norx")
    if os.environ.get("GS_COMPARE_TRACE"):
        print("\n".join(p.trace), file=sys.stderr)
    return out


def _run_sitl(args: argparse.Namespace) -> dict[str, float]:
    binary = sitl_binary()
    if binary is None:
        raise SystemExit("ArduCopter SITL not found ($ARDUCOPTER_SITL, ../shared/sitl/arducopter)")
    work = tempfile.mkdtemp(prefix="gs-compare-sitl-")
    parm = binary.parent / "copter.parm"
    extra = Path(work) / "extra.parm"
    extra.write_text("GPS1_TYPE 0\n")  # an indoor lab (module docstring)
    proc = subprocess.Popen([str(binary), "--model", "quad", "--speedup", "1", "--defaults", f"{parm},{extra}",
                             f"-I{args.instance}", "--home", "59.35,18.07,20,0"], cwd=work,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        return fly(f"tcp:127.0.0.1:{5760 + 10 * args.instance}")
    finally:
        proc.terminate()
        proc.wait(10)
        shutil.rmtree(work, ignore_errors=True)


def _run_fake(args: argparse.Namespace, physics: Any = None) -> dict[str, float]:
    """The fake vehicle (real time) with ``physics`` (a PhysicsConfig; None: the default)."""
    import socket

    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(target=sink.getsockname()),
                                    prearm_delay_s=0.0), physics_config=physics)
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
