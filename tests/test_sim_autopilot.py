"""ArduCopter emulation of the fake vehicle, driven directly (no sockets, no physics): modes, arming, RC,
parameters, failsafe timing, telemetry. The end-to-end behaviour over sockets is in test_sim_lockstep.py."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.autopilot import (
    ArduCopterSim,
    Mode,
    ParamError,
    ParamTable,
    input_expo,
    norm_input_dz,
    pilot_desired_throttle,
    throttle_control_in,
)
from groundstation.sim.interface import PhysicsState

GCS = 255
DT = 0.005  # 200 Hz main loop


class _Sink:
    def __init__(self) -> None:
        self.buf: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.buf.append(bytes(b))


class Harness:
    """Feeds an ArduCopterSim messages 'from' a GCS and a fixed or scripted physics state."""

    def __init__(self, params: tuple[tuple[str, float], ...] = (("ACRO_TRAINER", 0),)) -> None:
        if not any(name == "SIM_RC_FAIL" for name, _ in params):
            # no RC receiver unless a test says so (SIM_RC_FAIL 1, the indoor lab's set-up): the GCS's overrides are
            # the only RC input, and stopping them is the radio failsafe
            params = (*params, ("SIM_RC_FAIL", 1))
        self.ap = ArduCopterSim(params)
        self.sink = _Sink()
        self.gcs = mavlink2.MAVLink(self.sink, srcSystem=GCS, srcComponent=190)
        self.other = mavlink2.MAVLink(self.sink, srcSystem=42, srcComponent=1)
        self.parser = mavlink2.MAVLink(None)
        self.t = 0.0
        self.state = state()
        self.received: list[tuple[float, Any]] = []

    def send(self, msg: Any, via: Any = None) -> None:
        (via or self.gcs).send(msg)
        for b in self.sink.buf:
            for m in self.parser.parse_buffer(b) or []:
                self.ap.handle(m)
        self.sink.buf.clear()
        self.collect()

    def rc(self, *ch: int, via: Any = None) -> None:
        vals = list(ch) + [UINT16] * (8 - len(ch))
        self.send((via or self.gcs).rc_channels_override_encode(1, 1, *vals), via)

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.t += DT
            self.ap.update(replace(self.state, t_s=self.t))
            self.collect()

    def collect(self) -> None:
        for b in self.ap.drain():
            for m in self.parser.parse_buffer(b) or []:
                self.received.append((self.t, m))

    def of(self, type_: str) -> list[Any]:
        return [m for _, m in self.received if m.get_type() == type_]

    def texts(self) -> list[str]:
        return [m.text for m in self.of("STATUSTEXT")]

    def command(self, cmd: int, *p: float) -> int:
        n = len(self.of("COMMAND_ACK"))
        params = list(p) + [0.0] * (7 - len(p))
        self.send(self.gcs.command_long_encode(1, 1, cmd, 0, *params))
        acks = [a for a in self.of("COMMAND_ACK")[n:] if a.command == cmd]
        assert acks, f"no COMMAND_ACK for {cmd}"
        return int(acks[-1].result)

    def arm(self) -> int:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def mode(self, m: Mode) -> int:
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(m))


UINT16 = 65535


def state(**kw: Any) -> PhysicsState:
    base = dict(t_s=0.0, p_enu_m=(0.0, 0.0, 0.0), v_enu_m_s=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0),
                gyro_frd_rad_s=(0.0, 0.0, 0.0), arm_angle_rad=math.pi / 2, gripper_closed=False, grasped_load=None,
                on_ground=True, motor_thrust_N=(0.0, 0.0, 0.0, 0.0), battery_v=12.4, battery_remaining_01=1.0,
                crashed=False)
    base.update(kw)
    return PhysicsState(**base)  # type: ignore[arg-type]


def flying() -> PhysicsState:
    return state(p_enu_m=(0.0, 0.0, 2.0), on_ground=False)


# ------------------------------------------------------------------------------ ArduPilot maths
def test_expo_and_stick_maps_match_arducopter() -> None:
    assert input_expo(1.0, 0.3) == pytest.approx(1.0) and input_expo(-1.0, 0.3) == pytest.approx(-1.0)
    assert input_expo(0.5, 0.3) == pytest.approx(0.7 * 0.5 / (1 - 0.15))
    assert input_expo(0.5, 0.0) == 0.5
    cal = ParamTable().view.rc[0]
    assert norm_input_dz(2000, cal) == 1.0 and norm_input_dz(1000, cal) == -1.0
    assert norm_input_dz(1515, cal) == 0.0  # inside the 20 us dead zone
    assert norm_input_dz(1760, cal) == pytest.approx(240 / 480)
    thr = ParamTable().view.rc[2]
    assert throttle_control_in(1000, thr) == 0.0 and throttle_control_in(1030, thr) == 0.0  # RC3_DZ 30
    assert throttle_control_in(2000, thr) == 1000.0 and throttle_control_in(1515, thr) == 500.0
    for hover in (0.2, 0.35, 0.5):
        assert pilot_desired_throttle(500.0, hover) == pytest.approx(hover)  # mid stick = hover
    assert pilot_desired_throttle(0.0, 0.35) == 0.0 and pilot_desired_throttle(1000.0, 0.35) == pytest.approx(1.0)


# ------------------------------------------------------------------------------ parameters
def test_params_have_arducopter_defaults_and_refuse_bad_values() -> None:
    t = ParamTable()
    assert t.get("ACRO_RP_RATE") == 360.0 and t.get("ACRO_Y_RATE") == 202.5
    assert t.get("RC_OVERRIDE_TIME") == 3.0 and t.get("SYSID_MYGCS") == 255
    for name in ("ACRO_RP_EXPO", "ACRO_Y_EXPO", "ACRO_TRAINER", "ACRO_BAL_ROLL", "ACRO_BAL_PITCH",
                 "MOT_THST_HOVER", "MOT_THST_EXPO", "FS_GCS_ENABLE", "FS_THR_ENABLE"):
        t.get(name)
    with pytest.raises(ParamError, match="unknown"):
        t.set("NOPE", 1.0)
    with pytest.raises(ParamError, match="non-finite"):
        t.set("ACRO_RP_RATE", math.nan)
    with pytest.raises(ParamError, match="outside"):
        t.set("ACRO_RP_RATE", -5.0)
    assert t.set("ACRO_TRAINER", 1.2) == 1.0  # integer parameter rounds
    assert t.view.acro_trainer == 1


def test_param_protocol_list_read_set() -> None:
    h = Harness()
    h.send(h.gcs.param_request_list_encode(1, 1))
    vals = h.of("PARAM_VALUE")
    assert len(vals) == vals[0].param_count == len(h.ap.params)
    assert sorted(v.param_index for v in vals) == list(range(len(vals)))
    h.send(h.gcs.param_set_encode(1, 1, b"ACRO_RP_RATE", 180.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert h.of("PARAM_VALUE")[-1].param_id == "ACRO_RP_RATE" and h.of("PARAM_VALUE")[-1].param_value == 180.0
    h.send(h.gcs.param_request_read_encode(1, 1, b"ACRO_RP_RATE", -1))
    assert h.of("PARAM_VALUE")[-1].param_value == 180.0
    h.send(h.gcs.param_set_encode(1, 1, b"ACRO_RP_RATE", math.inf, mavlink2.MAV_PARAM_TYPE_REAL32))
    assert h.of("PARAM_VALUE")[-1].param_value == 180.0  # refused: current value echoed
    assert any("non-finite" in s for s in h.texts())


# ------------------------------------------------------------------------------ arming
def test_arming_refusals_and_reasons() -> None:
    h = Harness()
    assert h.arm() == mavlink2.MAV_RESULT_FAILED  # no RC seen yet, FS_THR_ENABLE = 1
    assert h.texts()[-1] == "PreArm: RC not found"
    h.mode(Mode.ACRO)
    h.rc(1500, 1500, 1500, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_FAILED and h.texts()[-1] == "Arm: Throttle too high"
    h.rc(1500, 1500, 1000, 1500)
    assert h.mode(Mode.LAND) == mavlink2.MAV_RESULT_ACCEPTED
    assert h.arm() == mavlink2.MAV_RESULT_FAILED and h.texts()[-1] == "Arm: Mode not armable"
    assert not h.ap.armed
    h.mode(Mode.ACRO)
    h.tick(int(3.1 / DT))  # the overrides stop: RC failsafe, no arming
    assert h.arm() == mavlink2.MAV_RESULT_FAILED and h.texts()[-1] == "PreArm: Radio failsafe on"
    h.rc(1500, 1500, 1000, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED and h.ap.armed
    assert h.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HEARTBEAT) == 0
    hb = h.of("HEARTBEAT")[-1]
    assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == Mode.ACRO
    assert hb.type == mavlink2.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA


def test_alt_hold_arms_only_with_throttle_at_or_below_mid() -> None:
    h = Harness()
    h.mode(Mode.ALT_HOLD)
    h.rc(1500, 1500, 1800, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_FAILED and "Throttle too high" in h.texts()[-1]
    h.rc(1500, 1500, 1515, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED


def test_unsupported_mode_is_refused() -> None:
    h = Harness()
    assert h.mode(Mode.LOITER) == mavlink2.MAV_RESULT_FAILED  # needs a position estimate
    assert h.ap.mode == Mode.STABILIZE and h.texts()[-1] == "Flight mode change failed"
    h.send(h.gcs.set_mode_encode(1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(Mode.GUIDED_NOGPS)))
    assert h.ap.mode == Mode.GUIDED_NOGPS


# ------------------------------------------------------------------------------ ACRO
def _armed_acro(params: tuple[tuple[str, float], ...] = (("ACRO_TRAINER", 0),)) -> Harness:
    h = Harness(params)
    h.mode(Mode.ACRO)
    h.rc(1500, 1500, 1000, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED
    h.state = flying()
    return h


def test_acro_full_stick_is_acro_rates_with_directions() -> None:
    h = _armed_acro()
    full = math.radians(360.0)
    cases = [((2000, 1500, 1515, 1500), (full, 0, 0)),  # roll high: roll right (+p)
             ((1000, 1500, 1515, 1500), (-full, 0, 0)),
             ((1500, 1000, 1515, 1500), (0, -full, 0)),  # pitch low: nose down (-q)
             ((1500, 1500, 1515, 2000), (0, 0, math.radians(202.5)))]  # yaw high: clockwise (+r)
    for rc, expected in cases:
        h.rc(*rc)
        h.tick()
        assert h.ap.flight.rate_sp_frd_rad_s == pytest.approx(expected, abs=1e-9)
        assert h.ap.flight.throttle_01 == pytest.approx(h.ap.params.get("MOT_THST_HOVER"))
    h.rc(2000, 2000, 1515, 1500)  # circular limit: both axes scaled to a unit stick
    h.tick()
    r = h.ap.flight.rate_sp_frd_rad_s
    each = full * input_expo(math.sqrt(0.5), 0.3)  # ArduCopter limits the stick circle, then applies expo
    assert r[0] == pytest.approx(each) and r[1] == pytest.approx(each)


def test_acro_expo_applies() -> None:
    h = _armed_acro()
    h.rc(1740, 1500, 1515, 1500)  # half stick after the dead zone: (1740 - 1520) / 480
    h.tick()
    x = 220 / 480
    assert h.ap.flight.rate_sp_frd_rad_s[0] == pytest.approx(math.radians(360 * input_expo(x, 0.3)))
    assert h.ap.flight.rate_sp_frd_rad_s[0] < math.radians(360 * x)  # expo softens the centre


def test_acro_trainer_levels_when_set() -> None:
    h = _armed_acro((("ACRO_TRAINER", 1),))
    a = math.radians(20.0)  # rolled 20 deg right (FLU +x rotation)
    h.state = replace(flying(), q_wxyz=(math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
    h.rc(1500, 1500, 1515, 1500)
    h.tick()
    assert h.ap.flight.rate_sp_frd_rad_s[0] == pytest.approx(-math.radians(20.0), rel=1e-6)  # ACRO_BAL_ROLL 1
    h.ap.params.set("ACRO_TRAINER", 0)
    h.tick()
    assert h.ap.flight.rate_sp_frd_rad_s[0] == 0.0


def test_acro_throttle_zero_spools_down() -> None:
    h = _armed_acro()
    for _ in range(8):
        h.rc(2000, 1500, 1000, 1500)  # overrides keep coming (RC_OVERRIDE_TIME)
        h.tick(int(0.5 / DT))
    assert h.ap.flight.armed and h.ap.flight.throttle_01 == 0.0 and h.ap.flight.rate_sp_frd_rad_s == (0, 0, 0)


# ------------------------------------------------------------------------------ RC override semantics
def test_rc_override_release_ignore_and_sysid() -> None:
    h = Harness()
    h.rc(1600, 1400, 1200, 1700, 0, 1800, 1100, 0)
    assert h.ap.rc_pwm_us() == (1600, 1400, 1200, 1700, 0, 1800, 1100, 0)
    h.rc(UINT16, 0, UINT16, UINT16, UINT16, UINT16, 1600, UINT16)
    assert h.ap.rc_pwm_us() == (1600, 0, 1200, 1700, 0, 1800, 1600, 0)  # 65535 keeps, 0 releases
    h.rc(1000, 1000, 1000, 1000, via=h.other)  # sysid 42 is not SYSID_MYGCS
    assert h.ap.rc_pwm_us()[0] == 1600 and h.ap.counters.ignored >= 1
    h.tick()
    assert h.ap.servo.arm_pwm_us == 1800 and h.ap.servo.gripper_pwm_us == 1600


def test_do_set_servo_drives_arm_and_gripper() -> None:
    h = Harness()
    assert h.command(mavlink2.MAV_CMD_DO_SET_SERVO, 6, 1460) == mavlink2.MAV_RESULT_ACCEPTED
    assert h.command(mavlink2.MAV_CMD_DO_SET_SERVO, 7, 1600) == mavlink2.MAV_RESULT_ACCEPTED
    assert h.command(mavlink2.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink2.MAV_RESULT_DENIED  # a motor
    assert h.command(mavlink2.MAV_CMD_DO_SET_SERVO, 7, 5000) == mavlink2.MAV_RESULT_DENIED
    h.tick()
    assert (h.ap.servo.arm_pwm_us, h.ap.servo.gripper_pwm_us) == (1460, 1600)
    h.tick(int(0.3 / DT))
    raw = h.of("SERVO_OUTPUT_RAW")[-1]
    assert (raw.servo6_raw, raw.servo7_raw) == (1460, 1600)


# ------------------------------------------------------------------------------ failsafes
def _first_time(h: Harness, text: str) -> float:
    return next(t for t, m in h.received if m.get_type() == "STATUSTEXT" and m.text == text)


def test_rc_failsafe_lands_after_rc_fs_timeout() -> None:
    """No receiver: the radio failsafe comes RC_FS_TIMEOUT (1 s) after the last override, though the override itself
    is held for RC_OVERRIDE_TIME (3 s): ArduCopter's read_radio counts new frames (SITL, SIM_RC_FAIL 1: 0.99 s)."""
    h = _armed_acro()
    h.rc(1500, 1500, 1515, 1500)
    t_last = h.t
    h.tick(int(0.9 / DT))
    assert h.ap.mode == Mode.ACRO and "Radio Failsafe" not in h.texts()
    h.tick(int(0.2 / DT))
    t_fs = _first_time(h, "Radio Failsafe")
    assert 1.0 - 1e-9 <= t_fs - t_last <= 1.0 + DT + 1e-9
    assert h.ap.mode == Mode.LAND and h.ap.armed
    # a failsafe's LAND holds its altitude 4 s first (LAND_WITH_DELAY_MS; SITL held 1.24 m for ~4 s): at rest at the
    # height it entered at, the thrust stays at hover; then it descends (at rest, LAND asks for less than hover)
    hover = h.ap.params.get("MOT_THST_HOVER")
    h.tick(int(3.5 / DT))
    assert h.ap.flight.throttle_01 == pytest.approx(hover, abs=0.01)
    h.tick(int(0.8 / DT))
    assert h.ap.flight.throttle_01 < hover - 0.02


def test_rc_failsafe_after_override_time_when_shorter() -> None:
    """RC_OVERRIDE_TIME below RC_FS_TIMEOUT (the station's preflight writes 1 s; here 0.5 s): the failsafe at the
    override's expiry."""
    h = _armed_acro((("ACRO_TRAINER", 0), ("RC_OVERRIDE_TIME", 0.5)))
    h.rc(1500, 1500, 1515, 1500)
    t_last = h.t
    h.tick(int(0.7 / DT))
    assert 0.5 - 1e-9 <= _first_time(h, "Radio Failsafe") - t_last <= 0.5 + DT + 1e-9
    assert h.ap.mode == Mode.LAND


def test_rc_failsafe_disabled_keeps_mode() -> None:
    h = _armed_acro((("ACRO_TRAINER", 0), ("FS_THR_ENABLE", 0)))
    h.rc(1500, 1500, 1515, 1500)
    h.tick(int(3.5 / DT))
    assert "Radio Failsafe" in h.texts() and h.ap.mode == Mode.ACRO


@pytest.mark.parametrize("enabled", [0, 1])
def test_gcs_failsafe(enabled: int) -> None:
    h = _armed_acro((("ACRO_TRAINER", 0), ("FS_GCS_ENABLE", enabled)))
    h.send(h.gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    t_hb = h.t
    for _ in range(int(6.0 / DT)):
        if h.t - t_hb < 6.0 and round(h.t / DT) % 100 == 0:
            h.rc(1500, 1500, 1515, 1500)  # RC stays alive, only the heartbeat stops
        h.tick()
    if enabled:
        assert 5.0 - 1e-9 <= _first_time(h, "GCS Failsafe") - t_hb <= 5.0 + DT + 1e-9
        assert h.ap.mode == Mode.LAND
    else:
        assert "GCS Failsafe" not in h.texts() and h.ap.mode == Mode.ACRO


def test_crash_disarms() -> None:
    h = _armed_acro()
    h.rc(1500, 1500, 1515, 1500)
    h.state = replace(flying(), crashed=True)
    h.tick()
    assert not h.ap.armed and "Crash: Disarming" in h.texts()


# ------------------------------------------------------------------------------ LAND, ALT_HOLD, GUIDED_NOGPS
def test_land_descends_and_disarms_on_touchdown() -> None:
    h = _armed_acro()
    h.rc(1500, 1500, 1515, 1500)
    h.mode(Mode.LAND)
    h.state = replace(flying(), v_enu_m_s=(0.0, 0.0, -0.5))  # descending at LAND_SPEED
    h.tick(20)
    hover = h.ap.params.get("MOT_THST_HOVER")
    assert h.ap.flight.throttle_01 == pytest.approx(hover, abs=0.02)  # at the target speed: ~hover
    h.state = replace(flying(), v_enu_m_s=(0.0, 0.0, 0.0))
    h.tick(20)
    assert h.ap.flight.throttle_01 < hover  # too slow: less thrust
    h.state = state(on_ground=True)
    h.tick(int(1.1 / DT))
    assert h.ap.armed and h.ap.flight.throttle_01 == 0.0  # the land detector fired (1 s): spooling down
    h.tick(int(0.3 / DT))
    assert h.ap.armed
    h.tick(int(0.2 / DT))  # 1 s + MOT_SPOOL_TIME 0.5 s after touchdown, as SITL's LAND (2.75-3.13 s with its
    assert not h.ap.armed and "Disarming: landed" in h.texts()  # throttle wind-down)


def test_alt_hold_climb_rate_around_mid_stick() -> None:
    h = Harness()
    h.mode(Mode.ALT_HOLD)
    h.rc(1500, 1500, 1515, 1500)
    assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED
    h.tick(10)
    assert h.ap.flight.throttle_01 == 0.0  # landed, stick at mid: ground idle
    hover = h.ap.params.get("MOT_THST_HOVER")
    h.rc(1500, 1500, 2000, 1500)  # full up: PILOT_SPEED_UP
    h.tick(1)
    assert h.ap.flight.throttle_01 > hover + 0.05  # takes off
    h.state = flying()
    h.tick()
    h.mode(Mode.STABILIZE)
    h.mode(Mode.ALT_HOLD)  # re-entering in flight holds the current altitude
    h.rc(1500, 1500, 1515, 1500)
    h.tick(10)
    assert h.ap.flight.throttle_01 == pytest.approx(hover, abs=0.01)
    h.rc(1500, 1500, 1200, 1500)  # below the THR_DZ band: descend
    h.tick(1)
    assert h.ap.flight.throttle_01 < hover - 0.05


def test_guided_nogps_attitude_target_rates_and_thrust() -> None:
    h = Harness((("FS_THR_ENABLE", 0),))
    h.mode(Mode.GUIDED_NOGPS)
    assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED  # no RC needed with FS_THR_ENABLE = 0
    h.state = flying()
    mask = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    h.send(h.gcs.set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0.3, -0.2, 0.1, 0.42))
    h.tick()
    assert h.ap.flight.rate_sp_frd_rad_s == pytest.approx((0.3, -0.2, 0.1), rel=1e-6)  # float32 on the wire
    assert h.ap.flight.throttle_01 == pytest.approx(0.42, rel=1e-6)
    h.send(h.gcs.set_attitude_target_encode(0, 1, 1, mask | 1, [1, 0, 0, 0], 9, 9, 9, 0.9))  # partial: refused
    h.tick()
    assert h.ap.flight.throttle_01 == pytest.approx(0.42, rel=1e-6)
    h.tick(int(3.1 / DT))  # GUID_TIMEOUT: level and hold
    assert h.ap.flight.rate_sp_frd_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    assert h.ap.flight.throttle_01 == pytest.approx(h.ap.params.get("MOT_THST_HOVER"), abs=0.02)


# ------------------------------------------------------------------------------ telemetry
def test_message_interval_and_requests() -> None:
    h = Harness()
    assert h.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 20_000) == 0
    n0 = len(h.of("ATTITUDE"))
    h.tick(int(1.0 / DT))
    assert len(h.of("ATTITUDE")) - n0 == pytest.approx(50, abs=1)
    assert h.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    n0 = len(h.of("ATTITUDE"))
    h.tick(int(1.0 / DT))
    assert len(h.of("ATTITUDE")) == n0
    assert h.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == mavlink2.MAV_RESULT_FAILED
    assert h.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = h.of("AUTOPILOT_VERSION")[-1]
    assert av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert h.command(mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0 and len(h.of("AUTOPILOT_VERSION")) == 2
    assert h.command(31999) == mavlink2.MAV_RESULT_UNSUPPORTED


def test_default_telemetry_and_prearm_bit() -> None:
    h = Harness()
    h.tick(int(1.0 / DT))
    for t in ("HEARTBEAT", "SYS_STATUS", "BATTERY_STATUS", "ATTITUDE", "RC_CHANNELS", "SERVO_OUTPUT_RAW"):
        assert h.of(t), t
    assert len(h.of("HEARTBEAT")) == pytest.approx(1, abs=1)
    ss = h.of("SYS_STATUS")[-1]
    assert ss.onboard_control_sensors_present & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert not ss.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK  # RC not found
    assert h.of("BATTERY_STATUS")[-1].voltages[0] == 12400
    h.rc(1500, 1500, 1000, 1500)
    h.tick(int(1.0 / DT))
    assert h.of("SYS_STATUS")[-1].onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    a = math.radians(10)
    h.state = replace(state(), q_wxyz=(math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)))  # ENU yaw +10: heading 80
    h.tick(int(0.2 / DT))
    assert math.degrees(h.of("ATTITUDE")[-1].yaw) == pytest.approx(80.0, abs=1e-4)


def test_timesync_is_answered() -> None:
    h = Harness()
    h.tick(200)
    h.send(h.gcs.timesync_encode(0, 123456789))
    ts = h.of("TIMESYNC")[-1]
    assert ts.ts1 == 123456789 and ts.tc1 == pytest.approx(h.t * 1e9, abs=1e3)


def test_legacy_request_data_stream_sets_rates() -> None:
    h = Harness()
    h.send(h.gcs.request_data_stream_encode(1, 1, mavlink2.MAV_DATA_STREAM_EXTRA1, 25, 1))
    n0 = len(h.of("ATTITUDE"))
    h.tick(int(1.0 / DT))
    assert len(h.of("ATTITUDE")) - n0 == pytest.approx(25, abs=1)
    h.send(h.gcs.request_data_stream_encode(1, 1, mavlink2.MAV_DATA_STREAM_ALL, 0, 0))
    n0 = len(h.of("ATTITUDE")) + len(h.of("SYS_STATUS"))
    h.tick(int(1.0 / DT))
    assert len(h.of("ATTITUDE")) + len(h.of("SYS_STATUS")) == n0 and h.of("HEARTBEAT")  # heartbeat stays


def test_mot_hover_learn_follows_the_hover_demand_outside_manual_throttle() -> None:
    """MOT_HOVER_LEARN 2 (ArduCopter's default; SITL's copter.parm leaves it): level and not climbing in a mode
    without manual throttle, MOT_THST_HOVER follows the throttle demand with a 10 s time constant; ACRO (manual
    throttle) learns nothing, nor does MOT_HOVER_LEARN 0."""
    def fly_guided(params: tuple[tuple[str, float], ...], thrust: float, seconds: float) -> Harness:
        h = Harness((("FS_THR_ENABLE", 0),) + params)
        h.mode(Mode.GUIDED_NOGPS)
        assert h.arm() == mavlink2.MAV_RESULT_ACCEPTED
        h.state = flying()
        mask = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        for _ in range(int(seconds / 0.5)):  # a target every 0.5 s (within GUID_TIMEOUT)
            h.send(h.gcs.set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust))
            h.tick(int(0.5 / DT))
        return h

    assert ParamTable().get("MOT_HOVER_LEARN") == 2
    h0 = ParamTable().get("MOT_THST_HOVER")  # 0.35
    h = fly_guided((), 0.45, 10.0)
    learned = h.ap.params.get("MOT_THST_HOVER")
    expected = 0.45 + (h0 - 0.45) * math.exp(-1.0)  # one time constant
    assert learned == pytest.approx(expected, abs=0.004), (learned, expected)
    assert fly_guided((("MOT_HOVER_LEARN", 0),), 0.45, 10.0).ap.params.get("MOT_THST_HOVER") == h0
    tilted = Harness((("FS_THR_ENABLE", 0),))  # leaning 10 deg: not a hover
    tilted.mode(Mode.GUIDED_NOGPS)
    assert tilted.arm() == mavlink2.MAV_RESULT_ACCEPTED
    s10 = math.sin(math.radians(5.0))
    tilted.state = replace(flying(), q_wxyz=(math.cos(math.radians(5.0)), s10, 0.0, 0.0))
    mask = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    tilted.send(tilted.gcs.set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.45))
    tilted.tick(int(2.0 / DT))
    assert tilted.ap.params.get("MOT_THST_HOVER") == h0
    a = _armed_acro()
    for _ in range(20):  # ACRO: manual throttle, 10 s above the hover value
        a.rc(1500, 1500, 1700, 1500)
        a.tick(int(0.5 / DT))
        assert a.ap.flight.throttle_01 > 0.45
    assert a.ap.params.get("MOT_THST_HOVER") == h0
