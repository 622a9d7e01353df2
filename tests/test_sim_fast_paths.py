"""The fake vehicle's lockstep fast paths give exactly what the plain paths give, and SERVO6/7 are constrained.

* ``hot_fields`` (groundstation.sim.mavlink_fast, in CPython here; compiled too in tests/test_sim_mavlink_jit.py):
  the fields of RC_CHANNELS_OVERRIDE and TIMESYNC datagrams, against pymavlink's own decode; anything else
  (another type, a bad CRC, MAVLink 1, signed) is left to pymavlink.
* ``SimVehicle.fast_inbound``, ``SimVehicle.skip_silent_passes``, ``SimVehicle.compiled_mocap``,
  ``ArduCopterSim.fast_telemetry`` and ``ArduCopterSim.compiled_acro``: a scripted flight over the real sockets
  (ACRO take-off, stick moves, telemetry at 25 Hz, PARAM_SET, DO_SET_SERVO, RC6/RC7 passthrough, a mode change
  after skipped passes, the RC failsafe and LAND) sends the same mocap bytes and MAVLink bytes, bit for bit, and
  ends in the same state, with them on and off.
* SERVO6/7 pass RC6/RC7 through constrained to SERVOn_MIN/MAX, as ArduPilot's output stage does.
"""

from __future__ import annotations

import random
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim import physics_jit
from groundstation.sim.autopilot import STREAM_DEFAULT_HZ, ArduCopterSim, Mode
from groundstation.sim.config import PhysicsConfig
from groundstation.sim.interface import PhysicsState
from groundstation.sim.mavlink_fast import NOT_HOT, RC_OVERRIDE_ID, hot_fields
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig, boot_params

sys.path.insert(0, str(Path(__file__).parent))
from sim_pilot import SimPilot  # noqa: E402


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf += bytes(b)


def _packet(mav: Any, sink: _Sink, msg: Any) -> bytes:
    sink.buf = b""
    mav.send(msg)
    return sink.buf


def test_hot_fields_are_pymavlinks() -> None:
    rng = random.Random(3)
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    parser = mavlink2.MAVLink(None)
    u16 = lambda: rng.choice([0, 65535, 1500, rng.randrange(65536)])  # noqa: E731
    for _ in range(300):
        rc = mav.rc_channels_override_encode(rng.randrange(256), rng.randrange(256), *[u16() for _ in range(8)],
                                             *[u16() for _ in range(10)])
        ts = mav.timesync_encode(rng.choice([0, rng.randrange(-2**63, 2**63)]), rng.randrange(-2**63, 2**63))
        short = mav.rc_channels_override_encode(0, 0, 1500, 0, 0, 0, 0, 0, 0, 0)  # trailing zeros trimmed
        for msg in (rc, ts, short):
            data = _packet(mav, sink, msg)
            (ref,) = parser.parse_buffer(data)
            msg_id, sysid, *values = hot_fields(data)
            assert (msg_id, sysid) == (ref.get_msgId(), ref.get_srcSystem())
            if msg_id == RC_OVERRIDE_ID:
                assert values == [*(getattr(ref, f"chan{i}_raw") for i in range(1, 9)), ref.target_system]
            else:
                assert values == [ref.tc1, ref.ts1, *(0,) * 7]


def test_hot_fields_leave_everything_else_to_pymavlink() -> None:
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    good = _packet(mav, sink, mav.rc_channels_override_encode(1, 1, 1500, 1500, 1000, 1500, 0, 0, 0, 0))
    assert hot_fields(good)[0] == RC_OVERRIDE_ID
    bad_crc = good[:-1] + bytes([good[-1] ^ 0x01])
    flipped = good[:12] + bytes([good[12] ^ 0x40]) + good[13:]  # a payload bit: the CRC no longer matches
    hb = _packet(mav, sink, mav.heartbeat_encode(6, 8, 0, 0, 0))  # not a hot type
    v1 = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190, use_native=False)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    sink.buf = b""
    v1.send(v1.timesync_encode(0, 5), force_mavlink1=True)
    assert sink.buf[0] == 0xFE  # MAVLink 1
    # a bad CRC, a length other than the header's, two packets in one datagram, garbage, another type, MAVLink 1
    for data in (bad_crc, flipped, good[:-3], good + b"\x00", good + good, b"", bytes(40), hb, sink.buf):
        assert hot_fields(data) == (NOT_HOT,) + (0,) * 10


def _scripted_flight(fast: bool, rc_fail: int = 1) -> tuple[list[bytes], list[tuple[float, str, bytes]], Any, Any]:
    pilot = SimPilot()
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, seed=5,
                                          mocap=MocapStreamConfig(target=pilot.mocap_address),
                                          params=(("ACRO_TRAINER", 0), ("SIM_RC_FAIL", rc_fail))))
    vehicle.fast_inbound = vehicle.skip_silent_passes = vehicle.autopilot.fast_telemetry = fast
    vehicle.compiled_mocap = vehicle.autopilot.compiled_acro = fast
    pilot.connect(vehicle.mavlink_address)
    vehicle.start()
    p = pilot
    try:
        p.step(2)
        assert p.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 40_000) == 0
        assert p.set_mode(Mode.ACRO) == mavlink2.MAV_RESULT_ACCEPTED
        assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[2] = 1600
        p.run_for(1.2)
        p.rc[2] = 1515
        p.rc[5], p.rc[6] = 1700, 1600  # arm servo and gripper by passthrough
        p.run_for(0.6)
        p.rc[0], p.rc[3] = 1560, 1440
        p.run_for(0.4)
        p.rc[0], p.rc[3] = 1500, 1500
        p.param_set("ACRO_RP_RATE", 200.0)
        assert p.command(mavlink2.MAV_CMD_DO_SET_SERVO, 6, 1300) == mavlink2.MAV_RESULT_ACCEPTED
        p.run_for(0.6)
        p.rc[5] = 1710  # RC6 takes the servo back
        p.run_for(0.6)
        # after many skipped steady passes: ALT_HOLD takes its altitude target from the state at this instant
        assert p.set_mode(Mode.ALT_HOLD) == mavlink2.MAV_RESULT_ACCEPTED
        p.run_for(0.8)
        assert p.set_mode(Mode.ACRO) == mavlink2.MAV_RESULT_ACCEPTED
        p.run_for(0.4)
        p.overriding = False  # after RC_OVERRIDE_TIME: RC failsafe, LAND (no receiver), or the receiver's sticks
        p.run_for(3.4)
        assert vehicle.autopilot.mode == (Mode.LAND if rc_fail else Mode.ACRO)
        msgs = sorted(((t, typ, bytes(m.get_msgbuf())) for typ, lst in p.log.by_type.items() for t, m in lst),
                      key=lambda e: e[0])
        stats = vehicle.stats()
        if fast:  # the fast paths did run (most datagrams, most passes)
            assert stats.fast_datagrams > 0.8 * stats.mavlink_in and stats.passes_skipped > 600, stats
            assert stats.passes_from_flags > 20, stats
        else:
            assert stats.fast_datagrams == stats.passes_skipped == stats.passes_from_flags == 0, stats
        # read the end state where the vehicle is certainly stopped: it has sent the next frame and waits for
        # its ack (read right after the last ack it may still be stepping towards that frame, under load)
        p.mocap_sock.recv(65535)
        st, qpos = vehicle.call(lambda phys: (vehicle.latest_state, phys.data.qpos.copy()))
        return list(p.log.raw_frames), msgs, st, qpos
    finally:
        vehicle.stop()
        assert vehicle.join(5.0), "vehicle thread did not stop"
        pilot.close()
        assert vehicle.error is None, vehicle.error


@pytest.mark.parametrize("rc_fail", [1, 0], ids=["no_receiver", "receiver"])
def test_fast_paths_fly_bit_for_bit_like_the_plain_paths(rc_fail: int) -> None:
    frames_f, msgs_f, st_f, qpos_f = _scripted_flight(fast=True, rc_fail=rc_fail)
    frames_p, msgs_p, st_p, qpos_p = _scripted_flight(fast=False, rc_fail=rc_fail)
    assert len(frames_f) > 800 and len(msgs_f) > 200
    assert frames_f == frames_p  # every mocap datagram
    # every MAVLink packet the pilot received, in order (per type the arrival order is the send order)
    by_type_f = sorted(msgs_f, key=lambda e: e[1])
    by_type_p = sorted(msgs_p, key=lambda e: e[1])
    assert by_type_f == by_type_p
    assert st_f == st_p and (qpos_f == qpos_p).all()
    assert {typ for _, typ, _ in msgs_f} >= {"ATTITUDE", "HEARTBEAT", "COMMAND_ACK", "PARAM_VALUE",
                                             "SERVO_OUTPUT_RAW", "RC_CHANNELS", *(["STATUSTEXT"] if rc_fail else [])}


def _state(t: float) -> PhysicsState:
    return PhysicsState(t_s=t, p_enu_m=(0.0, 0.0, 1.0), v_enu_m_s=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0),
                        gyro_frd_rad_s=(0.0, 0.0, 0.0), arm_angle_rad=1.57, gripper_closed=False, grasped_load=None,
                        on_ground=False, motor_thrust_N=(3.5,) * 4, battery_v=12.4, battery_remaining_01=0.9,
                        crashed=False)


def _rc(ap: ArduCopterSim, *ch: int) -> None:
    ap.handle_rc_override(255, 1, tuple(ch) + (65535,) * (8 - len(ch)))


def test_servo6_servo7_follow_rc_within_servo_min_max() -> None:
    ap = ArduCopterSim((("ACRO_TRAINER", 0),))  # ArduPilot's defaults: SERVOn_MIN 1100, SERVOn_MAX 1900
    ap.update(_state(0.0))
    _rc(ap, 1500, 1500, 1000, 1500, 0, 2200, 800)
    ap.update(_state(0.005))
    assert (ap.servo.arm_pwm_us, ap.servo.gripper_pwm_us) == (1900, 1100)
    _rc(ap, 1500, 1500, 1000, 1500, 0, 1450, 1600)
    ap.update(_state(0.01))
    assert (ap.servo.arm_pwm_us, ap.servo.gripper_pwm_us) == (1450, 1600)  # inside: passed through
    _rc(ap, 1500, 1500, 1000, 1500, 0, 0, 0)
    ap.update(_state(0.015))
    assert (ap.servo.arm_pwm_us, ap.servo.gripper_pwm_us) == (0, 0)  # no signal stays no signal (servo holds)
    ap.params.set("SERVO6_MAX", 2050)
    ap.params.set("SERVO7_MIN", 950)
    _rc(ap, 1500, 1500, 1000, 1500, 0, 2200, 800)
    ap.update(_state(0.02))
    assert (ap.servo.arm_pwm_us, ap.servo.gripper_pwm_us) == (2050, 950)
    ap.drain()
    ap.handle(mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                                                    mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 0, 0, 0, 0, 0, 0))
    parser = mavlink2.MAVLink(None)
    raw = [m for b in ap.drain() for m in parser.parse_buffer(b) or [] if m.get_type() == "SERVO_OUTPUT_RAW"]
    assert raw and (raw[-1].servo6_raw, raw[-1].servo7_raw) == (2050, 950)  # what the GCS sees, too


def test_vehicle_boot_params_cover_the_fitted_servo_and_gripper() -> None:
    cfg = PhysicsConfig()
    ap = ArduCopterSim(boot_params(cfg))
    arm = cfg.arm
    assert ap.params.get("SERVO6_MIN") == min(arm.servo_pwm_at_0_us, arm.servo_pwm_at_pi_us)
    assert ap.params.get("SERVO6_MAX") == max(arm.servo_pwm_at_0_us, arm.servo_pwm_at_pi_us)
    assert ap.params.get("SERVO7_MIN") == min(arm.gripper_pwm_open_us, arm.gripper_pwm_closed_us)
    assert ap.params.get("SERVO7_MAX") == max(arm.gripper_pwm_open_us, arm.gripper_pwm_closed_us)
    ap.update(_state(0.0))
    _rc(ap, 1500, 1500, 1000, 1500, 0, 2150, 2000)  # beyond the servo's 0 rad end and the gripper's closed end
    ap.update(_state(0.005))
    assert (ap.servo.arm_pwm_us, ap.servo.gripper_pwm_us) == (2000, 1600)
    assert arm.servo_angle_rad(ap.servo.arm_pwm_us) == 0.0 and arm.gripper_closed(ap.servo.gripper_pwm_us)


def _twin_script(k: int, rng: random.Random) -> tuple[bool, int | None, int, str | None]:
    """(on_ground, RC3 throttle or None for no override now, RC2 pitch, mode to set) of pass k (5 ms)."""
    if k < 2800:  # armed at 200 on the ground at zero throttle: the land detector's auto-disarm (DISARM_DELAY)
        return True, 1000, 1500, "ACRO" if k == 200 else None
    if k < 2900:
        return True, 1000, 1500, "ACRO" if k == 2850 else None
    if 3600 <= k < 4400:  # a long steady stretch: only skipped and flags-only passes
        return False, 1515 if k % 7 == 0 else None, 1500, None
    if 4400 <= k < 4450:  # throttle cut with the stick off centre: ACRO's throttle-zero hold (3 s since throttle up)
        return False, 1000, 1600, None
    if 4600 <= k < 5000:  # on the ground at a low but non-zero throttle: the land detector runs
        return True, 1100 if k % 7 == 0 else None, 1500, None
    if 5000 <= k < 5100:  # LAND there (disarms at once: landed for 2 s, past the detector's 1 s and the 0.5 s
        # spool-down), then ACRO at zero throttle to arm again
        return True, 1000, 1500, "LAND" if k == 5000 else ("ACRO" if k == 5090 else None)
    if k >= 6500:  # LAND (the GCS failsafe, ~k 6200) touches down and disarms
        return True, 1515, 1500, None
    if k % 7 == 0 or rng.random() < 0.05:  # flying: the GCS's inputs, often the same, now and then a change
        return False, 1515 + rng.choice([0, 0, 0, 30]), 1500 + rng.choice([0, 0, 100]), None
    return False, None, 1500, None


def test_passes_without_a_state_do_what_update_does() -> None:
    """Twin autopilots, one skipping or running on flags every pass it may, the other always updating with the
    state: the same outputs and packets after every pass, through ``_twin_script`` (ground idle to auto-disarm,
    flight, a long steady stretch, a throttle cut, the land detector, LAND, the GCS failsafe's switch to LAND
    inside a pass, touch-down)."""
    rng = random.Random(11)
    states: list[PhysicsState] = []
    src = lambda: states[-1]  # noqa: E731
    params = (("ACRO_TRAINER", 0), ("FS_GCS_ENABLE", 1))
    a, b = ArduCopterSim(params), ArduCopterSim(params)
    a.state_source = src
    for ap in (a, b):  # no periodic telemetry: nothing forces a full pass now and then (STATUSTEXT, ACKs remain)
        for mid in STREAM_DEFAULT_HZ:
            ap.handle(_from_gcs(lambda mav, mid=mid: mav.command_long_encode(
                1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, -1, 0, 0, 0, 0, 0)))
    skipped = flagged = 0
    t = 0.0
    texts: list[str] = []
    parser = mavlink2.MAVLink(None)
    for k in range(7000):
        t = round(t + 0.005, 9)
        on_ground, thr, pitch, mode = _twin_script(k, rng)
        z = 0.05 if on_ground else 1.0 + 1e-4 * (k % 1000)
        st = replace(_state(t), on_ground=on_ground, p_enu_m=(0.0, 0.0, z), v_enu_m_s=(0.0, 0.0, -0.3 * (k >= 6300)))
        states.append(st)
        for ap in (a, b):
            if thr is not None:
                _rc(ap, 1500, pitch, thr, 1500)
            if mode is not None:
                assert ap.set_mode(int(Mode[mode]))
                if mode == "ACRO":
                    assert ap.arm()
            if k % 200 == 0 and k < 5200:  # GCS heartbeats: the failsafe fires FS_GCS_TIMEOUT after they stop
                ap.handle(_heartbeat_from_gcs())
        if a.skip_silent_pass(st.t_s, st.crashed, st.on_ground):
            skipped += 1
        elif a.update_from_flags(st.t_s, st.crashed, st.on_ground):
            flagged += 1
        else:
            a.update(st)
        b.update(st)
        assert (a.flight, a.servo, a.mode, a.armed) == (b.flight, b.servo, b.mode, b.armed), k
        out = a.drain()
        assert out == b.drain(), k
        texts += [m.text for pkt in out for m in parser.parse_buffer(pkt) or [] if m.get_type() == "STATUSTEXT"]
        if k in (2799, 5001):
            assert not a.armed, k
    assert skipped > 2000 and flagged > 2000
    assert texts.count("Disarming: landed") == 2 and "Disarming: auto (landed)" in texts and "GCS Failsafe" in texts
    assert a.mode == Mode.LAND and not a.armed


def _from_gcs(make: Any) -> Any:
    """The message ``make(mav)`` as the vehicle receives it from the GCS (sysid 255)."""
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    mav.send(make(mav))
    (m,) = mavlink2.MAVLink(None).parse_buffer(sink.buf)
    return m


def _heartbeat_from_gcs() -> Any:
    return _from_gcs(lambda mav: mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def test_physics_step_through_a_probe_is_two_steps_or_stops_there() -> None:
    """``QuadArmPhysics.step(..., n, probe_steps=p)``: all n steps only when the state at p is certainly airborne
    and not crashed (then bit for bit two calls), else exactly p steps."""
    from groundstation.sim.interface import ServoInputs
    from groundstation.sim.physics import QuadArmPhysics, hover_inputs

    cfg = PhysicsConfig()
    one, two = QuadArmPhysics(cfg, seed=2), QuadArmPhysics(cfg, seed=2)
    servo = ServoInputs(arm_pwm_us=1460, gripper_pwm_us=1000)
    climb, hover = hover_inputs(cfg, 0.62), hover_inputs(cfg)
    # on the ground: the probe cannot be certain, the call stops there
    assert one.step(climb, servo, 10, 5) == 5 and two.step(climb, servo, 5) == 5
    assert one.state() == two.state()
    merged = 0
    for k in range(400):
        fl = climb if k < 150 else hover
        done = one.step(fl, servo, 10, 5)
        assert done in (5, 10)
        two.step(fl, servo, 5)
        if done == 10:
            merged += 1
            two.step(fl, servo, 5)
        else:  # stopped at the probe (allowed whenever it cannot be sure): the caller runs its pass, then on
            one.step(fl, servo, 5)
            two.step(fl, servo, 5)
        assert one.state() == two.state(), k
    assert (one.data.qpos == two.data.qpos).all() and (one.data.qvel == two.data.qvel).all()
    # merged only through the free-flight kernel (GS_SIM_NO_JIT: never certain, always two calls)
    assert (merged > 300 if physics_jit.FREE_FLIGHT_AVAILABLE else merged == 0) and not one.state().on_ground
    py = QuadArmPhysics(cfg, seed=2, compiled_free_flight=False)  # no kernel: never certain, always stops
    py.step(climb, servo, 1500)
    assert not py.state().on_ground and py.step(hover, servo, 10, 5) == 5
