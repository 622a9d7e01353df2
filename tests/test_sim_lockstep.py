"""The fake vehicle end to end: real MuJoCo physics, MAVLink and MCP1 over loopback sockets, in lockstep,
flown by tests/sim_pilot.py in ACRO. Times below are simulated (mocap) seconds, never wall-clock."""

from __future__ import annotations

import math
import struct
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.mocap import wire
from groundstation.sim.autopilot import Mode
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

sys.path.insert(0, str(Path(__file__).parent))
from sim_pilot import SimPilot  # noqa: E402

HOVER_PWM = 1515  # RC3: control_in 500 (RC3_DZ 30) = mid stick = MOT_THST_HOVER
ATTITUDE_100HZ = (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 10_000)


@contextmanager
def sim(params: tuple[tuple[str, float], ...] = (("ACRO_TRAINER", 0),), seed: int = 0,
        mocap: MocapStreamConfig | None = None) -> Iterator[tuple[SimPilot, SimVehicle]]:
    pilot = SimPilot()
    m = mocap or MocapStreamConfig()
    m = MocapStreamConfig(**{**{f: getattr(m, f) for f in m.__dataclass_fields__}, "target": pilot.mocap_address})
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, seed=seed, mocap=m,
                                          params=params))
    pilot.connect(vehicle.mavlink_address)
    vehicle.start()
    try:
        pilot.step(2)
        yield pilot, vehicle
    finally:
        vehicle.stop()
        assert vehicle.join(5.0), "vehicle thread did not stop"
        pilot.close()
        assert vehicle.error is None, vehicle.error


def takeoff(p: SimPilot, climb_s: float = 1.0, pwm: int = 1600) -> None:
    assert p.set_mode(Mode.ACRO) == mavlink2.MAV_RESULT_ACCEPTED
    assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
    p.rc[2] = pwm
    p.run_for(climb_s)
    p.rc[2] = HOVER_PWM


def z_of(p: SimPilot, i: int) -> float:
    return p.log.frames[i].bodies[0].p_m[2]


def test_arms_only_when_it_should() -> None:
    with sim() as (p, v):
        p.set_mode(Mode.ACRO)
        p.rc[2] = 1600
        assert p.arm() == mavlink2.MAV_RESULT_FAILED
        assert "Arm: Throttle too high" in p.log.statustext
        p.rc[2] = 1000
        assert p.set_mode(Mode.LAND) == mavlink2.MAV_RESULT_ACCEPTED
        assert p.arm() == mavlink2.MAV_RESULT_FAILED and "Arm: Mode not armable" in p.log.statustext
        assert not v.autopilot.armed
        p.set_mode(Mode.ACRO)
        assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
        assert p.wait_for(p.armed, 1.5) and p.mode() == Mode.ACRO  # the next HEARTBEAT says so


def test_hover_holds_at_hover_throttle_and_full_stick_gives_acro_rate() -> None:
    with sim() as (p, v):
        assert p.command(*ATTITUDE_100HZ) == mavlink2.MAV_RESULT_ACCEPTED
        takeoff(p, climb_s=1.5, pwm=1580)
        p.rc[2] = 1450
        p.wait_for(lambda: v.latest_state is not None and v.latest_state.v_enu_m_s[2] < 0.05, 3.0)
        p.rc[2] = HOVER_PWM
        p.run_for(0.5)
        i0 = len(p.log.frames) - 1
        p.run_for(2.0)
        i1 = len(p.log.frames) - 1
        v0 = (z_of(p, i0) - z_of(p, i0 - 10)) / 0.1
        v1 = (z_of(p, i1) - z_of(p, i1 - 10)) / 0.1
        assert z_of(p, i1) > 0.5, "airborne"
        assert abs(v1 - v0) / 2.0 < 0.1  # m/s^2: thrust = weight at MOT_THST_HOVER
        assert abs(v1) < 0.3
        # full right roll: ACRO_RP_RATE (360 deg/s) once the acceleration limit has been reached
        p.rc[2] = 1600
        p.run_for(1.0)
        n0 = len(p.log.attitude)
        p.rc[0] = 2000
        p.run_for(1.2)
        late = [a.rollspeed for a in p.log.attitude[n0:]][-30:]
        assert len(late) == 30
        assert sum(late) / len(late) == pytest.approx(math.radians(360.0), rel=0.06)


@pytest.mark.parametrize("channel, pwm, axis, sign", [
    (0, 1700, "rollspeed", +1),  # roll high: roll right
    (1, 1300, "pitchspeed", -1),  # pitch low: nose down
    (3, 1700, "yawspeed", +1),  # yaw high: clockwise seen from above
])
def test_stick_directions(channel: int, pwm: int, axis: str, sign: int) -> None:
    with sim() as (p, v):
        assert p.command(*ATTITUDE_100HZ) == mavlink2.MAV_RESULT_ACCEPTED
        takeoff(p, climb_s=1.0)
        p.run_for(0.3)
        q0 = p.log.frames[-1].bodies[0].q_wxyz
        n0 = len(p.log.attitude)
        p.rc[channel] = pwm
        p.run_for(0.4)
        rates = [getattr(a, axis) for a in p.log.attitude[n0:]]
        assert sign * rates[-1] > 0.5  # rad/s, FRD
        q1 = p.log.frames[-1].bodies[0].q_wxyz  # and the mocap (ENU/FLU) agrees
        r0, r1 = _rpy_enu(q0), _rpy_enu(q1)
        if channel == 0:
            assert r1[0] - r0[0] > 0.1  # FLU roll + = right wing down
        elif channel == 1:
            assert r1[1] - r0[1] > 0.1  # FLU pitch + = nose down
        else:
            assert _wrap(r1[2] - r0[2]) < -0.1  # ENU yaw decreases = clockwise


def _rpy_enu(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q  # ZYX Euler of R_wb [C.0.5-C.0.7]
    roll = math.atan2(2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - x * z))))
    return (roll, pitch, math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _texts_at(p: SimPilot, text: str) -> list[float]:
    return [t for t, m in p.log.by_type.get("STATUSTEXT", []) if m.text == text]


def test_rc_failsafe_lands_after_rc_fs_timeout_and_land_disarms() -> None:
    with sim(params=(("ACRO_TRAINER", 0), ("SIM_RC_FAIL", 1))) as (p, v):  # no receiver: the radio failsafe
        takeoff(p, climb_s=0.8)
        p.run_for(0.5)
        p.overriding = False  # the pilot goes quiet (the lockstep ack continues)
        t_last = p.t_s - 0.01
        p.run_for(1.2)
        t_fs = _texts_at(p, "Radio Failsafe")
        assert t_fs, p.log.statustext
        # STATUSTEXT is seen with the next frame: RC_FS_TIMEOUT (1 s) after the last override, within a mocap tick
        # (the override itself would be held for RC_OVERRIDE_TIME, 3 s: no new frame is what counts, as SITL shows)
        assert 1.0 <= t_fs[0] - t_last <= 1.0 + 0.011
        assert v.autopilot.mode == Mode.LAND
        assert p.wait_for(lambda: not v.autopilot.armed, 20.0), "LAND did not disarm"
        assert "Disarming: landed" in p.log.statustext
        st = v.latest_state
        assert st is not None and st.on_ground and st.p_enu_m[2] < 0.3


@pytest.mark.parametrize("enabled", [1, 0])
def test_gcs_heartbeat_loss(enabled: int) -> None:
    with sim(params=(("ACRO_TRAINER", 0), ("FS_GCS_ENABLE", enabled))) as (p, v):
        takeoff(p, climb_s=0.5)
        p.run_for(0.2)
        p.heartbeats = False
        t_hb = math.floor(p.t_s + 1e-9)  # the pilot's last heartbeat went out at a whole mocap second
        p.run_for(5.5)
        got = _texts_at(p, "GCS Failsafe")
        if enabled:
            assert got and 5.0 <= got[0] - t_hb <= 5.0 + 0.011
            assert v.autopilot.mode == Mode.LAND
        else:
            assert not got and v.autopilot.mode == Mode.ACRO


def test_gripper_grasps_and_releases_via_rc7() -> None:
    with sim() as (p, v):
        tip = v.call(lambda ph: ph.gripper_tip_enu_m())  # on the loop thread: the physics is not thread-safe
        v.call(lambda ph: ph.spawn_load("brick", (tip[0], tip[1], 0.03)))
        p.rc[6] = 1000  # open
        p.run_for(0.3)
        assert v.latest_state is not None and v.latest_state.grasped_load is None
        assert any(b.name == "brick" for b in p.log.frames[-1].bodies)  # the load is tracked
        p.rc[6] = 1600  # close
        p.run_for(0.5)
        assert v.latest_state.gripper_closed and v.latest_state.grasped_load == "brick"
        raw = p.log.by_type["SERVO_OUTPUT_RAW"][-1][1]
        assert raw.servo7_raw == 1600
        p.rc[6] = 1000
        p.run_for(0.5)
        assert v.latest_state.grasped_load is None and not v.latest_state.gripper_closed


def _scripted_flight(seed: int) -> tuple[list[bytes], list[tuple[float, ...]]]:
    noisy = MocapStreamConfig(pos_noise_m=0.001, rot_noise_rad=0.002, frame_drop_prob=0.05)
    with sim(seed=seed, mocap=noisy) as (p, v):
        p.command(*ATTITUDE_100HZ)
        takeoff(p, climb_s=0.6)
        p.rc[0], p.rc[3] = 1620, 1400
        p.run_for(0.5)
        p.rc[1] = 1350
        p.run_for(0.5)
        atts = [(a.time_boot_ms, a.roll, a.pitch, a.yaw, a.rollspeed, a.pitchspeed, a.yawspeed)
                for a in p.log.attitude]
        return list(p.log.raw_frames), atts


def test_lockstep_is_deterministic_for_a_seed() -> None:
    f1, a1 = _scripted_flight(seed=7)
    f2, a2 = _scripted_flight(seed=7)
    assert len(f1) == len(f2) > 150 and len(a1) == len(a2) > 100
    assert f1 == f2 and a1 == a2  # bit for bit
    f3, _ = _scripted_flight(seed=8)
    assert f3 != f1  # the seed matters (mocap noise)


def test_mocap_frames_parse_and_bad_input_is_counted_and_ignored() -> None:
    with sim() as (p, v):
        p.run_for(0.5)
        frames = p.log.frames
        assert [f.frame for f in frames] == list(range(frames[0].frame, frames[0].frame + len(frames)))
        dts = {b.t_capture_us - a.t_capture_us for a, b in zip(frames, frames[1:], strict=False)}
        assert dts == {10_000}  # 100 Hz on the mocap clock = sim time
        names = {b.name for b in frames[-1].bodies}
        assert {"vehicle", "target1", "target2"} <= names
        veh = frames[-1].bodies[0]
        assert veh.tracked and 0.1 < veh.p_m[2] < 0.3  # on its legs
        bad0 = v.stats().mavlink_bad
        p.send_raw(b"\xfd\x09garbage-not-mavlink")
        good = p.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, 0, 0, 0, 0).pack(p.mav)
        p.send_raw(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))  # CRC broken
        p.run_for(0.3)
        assert v.stats().mavlink_bad >= bad0 + 2
        n = len(p.log.frames)
        p.run_for(0.3)
        assert len(p.log.frames) == n + 30  # still running
        assert p.param_get("ACRO_RP_RATE") == 360.0


def test_param_round_trip_and_message_interval_over_the_wire() -> None:
    with sim() as (p, v):
        assert p.param_set("ACRO_RP_RATE", 270.0) == 270.0
        assert p.param_get("ACRO_RP_RATE") == 270.0
        assert p.param_get("SYSID_MYGCS") == 255.0
        assert p.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 20_000) == 0
        n0 = len(p.log.attitude)
        p.run_for(2.0)
        assert len(p.log.attitude) - n0 == pytest.approx(100, abs=2)  # 50 Hz
        p.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HEARTBEAT, 200_000)
        n0 = len(p.log.heartbeats)
        p.run_for(2.0)
        assert len(p.log.heartbeats) - n0 == pytest.approx(10, abs=1)  # 5 Hz


def test_mocap_wire_header_carries_capture_time() -> None:
    with sim() as (p, v):
        p.run_for(0.2)
        raw = p.log.raw_frames[-1]
        assert raw[:4] == b"MCP1"
        (t_us,) = struct.unpack_from("<Q", raw, 12)
        assert t_us == wire.decode(raw).t_capture_us == round(p.t_s * 1e6)


def test_real_time_mode_streams_and_answers() -> None:
    """Real time (the default): the same sockets, no acks; bounded by socket timeouts, no timing asserted."""
    pilot = SimPilot(recv_timeout_s=5.0)
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0),
                                          mocap=MocapStreamConfig(target=pilot.mocap_address)))
    pilot.connect(vehicle.mavlink_address)
    pilot.acking = False
    vehicle.start()
    try:
        pilot.step(5)
        assert pilot.param_get("ACRO_Y_RATE") == 202.5
        t = [f.t_capture_us for f in pilot.log.frames]
        assert all(b - a == 10_000 for a, b in zip(t, t[1:], strict=False))
    finally:
        vehicle.stop()
        assert vehicle.join(5.0)
        pilot.close()
    assert vehicle.error is None and vehicle.stats().lockstep_acks == 0


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_cli_prints_addresses_and_exits_cleanly_on_ctrl_c(sig: str) -> None:
    import os
    import signal
    import subprocess

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "sim", "--lockstep", "--mavlink-port", "0",
                             "--no-gcs-out", "--mocap-target", "127.0.0.1:9"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()  # blocks until the vehicle is up (or the process died: "")
        second = proc.stdout.readline()
        assert first.startswith("MAVLink: udp 127.0.0.1:"), first
        assert second.startswith("mocap:   MCP1 to udp 127.0.0.1:9"), second
        proc.send_signal(getattr(signal, sig))  # lockstep with a silent GCS: it is waiting for an ack
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert rc == 0


# ------------------------------------------------------------------------------ mocap stream
def _pose(name: str = "vehicle", p: tuple[float, float, float] = (1.0, 2.0, 3.0)):  # type: ignore[no-untyped-def]
    from groundstation.sim.interface import BodyPose

    return BodyPose(1, name, p, (1.0, 0.0, 0.0, 0.0))


def test_mocap_streamer_noise_and_dropouts_are_seeded_and_sized() -> None:
    from groundstation.sim.mocap_stream import MocapStreamer

    cfg = MocapStreamConfig(pos_noise_m=0.002, rot_noise_rad=0.01, frame_drop_prob=0.1, body_drop_prob=0.05)
    a, b, c = MocapStreamer(cfg, seed=1), MocapStreamer(cfg, seed=1), MocapStreamer(cfg, seed=2)
    fa = [a.capture(k * 0.01, [_pose()]) for k in range(2000)]
    fb = [b.capture(k * 0.01, [_pose()]) for k in range(2000)]
    fc = [c.capture(k * 0.01, [_pose()]) for k in range(2000)]
    assert fa == fb and fa != fc
    assert [f.frame for f in fa] == list(range(1, 2001))  # lost frames still use up their number
    sent = [wire.decode(f.payload) for f in fa if f.payload is not None]
    assert 0.07 < 1 - len(sent) / 2000 < 0.13 and a.frames_dropped == 2000 - len(sent)
    tracked = [fr.bodies[0] for fr in sent if fr.bodies[0].tracked]
    assert 0.02 < 1 - len(tracked) / len(sent) < 0.08
    xs = [bd.p_m[0] - 1.0 for bd in tracked]
    mean = sum(xs) / len(xs)
    std = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert abs(mean) < 0.0003 and std == pytest.approx(0.002, rel=0.1)
    angles = [2 * math.acos(min(1.0, abs(bd.q_wxyz[0]))) for bd in tracked]
    rms = math.sqrt(sum(x * x for x in angles) / len(angles))
    assert rms == pytest.approx(0.01 * math.sqrt(3), rel=0.1)  # 3-axis rotation vector, 0.01 rad per axis
    assert sent[0].t_capture_us == 0 and sent[-1].t_capture_us % 10_000 == 0


def test_mocap_config_is_validated() -> None:
    for bad in ({"rate_hz": 0.5}, {"rate_hz": 501.0}, {"latency_s": -0.001}, {"pos_noise_m": math.nan},
                {"frame_drop_prob": 1.0}, {"target": ("127.0.0.1", 0)}):
        with pytest.raises(ValueError):
            MocapStreamConfig(**bad)  # type: ignore[arg-type]


def test_lockstep_with_dropped_frames_and_latency_never_stalls() -> None:
    lossy = MocapStreamConfig(rate_hz=200.0, latency_s=0.012, frame_drop_prob=0.2)
    with sim(seed=3, mocap=lossy) as (p, v):
        p.command(*ATTITUDE_100HZ)
        p.step(200)
        nums = [f.frame for f in p.log.frames]
        assert nums == sorted(nums) and nums[-1] - nums[0] + 1 > len(nums)  # gaps: lost datagrams
        t = [f.t_capture_us for f in p.log.frames]
        assert all((b - a) % 5_000 == 0 for a, b in zip(t, t[1:], strict=False))  # 200 Hz grid
        # each frame is sent `latency` after its capture: while the GCS holds its ack, the vehicle waits there
        p.acking = False
        for _ in range(5):
            p.step(1)
            assert v.t_sim_s - p.t_s == pytest.approx(0.012, abs=1e-9)
            p.send_raw(_ack_bytes(p))
        p.acking = True
        p.step(20)


def _ack_bytes(p: SimPilot) -> bytes:
    return p.mav.timesync_encode(0, round(p.t_s * 1e6) * 1000).pack(p.mav)


# ------------------------------------------------------------------------------ the other modes, real physics
def test_alt_hold_climbs_on_stick_and_holds_at_mid_stabilize_leans_to_angle_max() -> None:
    with sim() as (p, v):
        assert p.command(*ATTITUDE_100HZ) == mavlink2.MAV_RESULT_ACCEPTED
        assert p.set_mode(Mode.ALT_HOLD) == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[2] = HOVER_PWM  # ALT_HOLD arms with the throttle in the mid band
        assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[2] = 1900  # climb rate = PILOT_SPEED_UP x (897 - 600) / 400 = 1.86 m/s
        p.run_for(1.5)
        st = v.latest_state
        assert st is not None and st.v_enu_m_s[2] == pytest.approx(1.86, abs=0.2)
        p.rc[2] = HOVER_PWM
        p.run_for(4.0)
        z0 = v.latest_state.p_enu_m[2]
        p.run_for(2.0)
        assert z0 > 2.0 and abs(v.latest_state.p_enu_m[2] - z0) < 0.05  # altitude held
        assert p.set_mode(Mode.STABILIZE) == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[0] = 2000  # full right stick = ANGLE_MAX (30 deg) of right roll
        p.run_for(1.0)
        assert math.degrees(p.log.attitude[-1].roll) == pytest.approx(30.0, abs=2.0)


def test_guided_nogps_set_attitude_target_flies_and_times_out_level() -> None:
    with sim(params=(("ACRO_TRAINER", 0), ("FS_THR_ENABLE", 0))) as (p, v):
        p.overriding = False  # no RC at all: SET_ATTITUDE_TARGET only
        assert p.set_mode(Mode.GUIDED_NOGPS) == mavlink2.MAV_RESULT_ACCEPTED
        assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
        mask = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        for _ in range(100):  # 1 s of body rates 0 and thrust 0.5 > MOT_THST_HOVER (0.41): climbs
            p.send(p.mav.set_attitude_target_encode(0, 1, 1, mask, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5))
            p.step()
        st = v.latest_state
        assert st is not None and st.p_enu_m[2] > 0.6 and st.v_enu_m_s[2] > 1.0
        p.run_for(3.5)  # GUID_TIMEOUT (3 s): level, hold altitude, still armed
        assert v.autopilot.armed and v.autopilot.flight.throttle_01 < 0.5
        assert abs(p.log.frames[-1].bodies[0].q_wxyz[0]) > math.cos(math.radians(5) / 2)  # level


def test_alt_hold_stops_a_full_stick_climb_where_its_target_stops() -> None:
    """ALT_HOLD at full stick, centred at 0.9 m: the climb-rate target decelerates at PILOT_ACCEL_Z (ArduCopter's
    set_pos_target_z_from_climb_rate) and the vehicle holds where it stopped, at most 2 cm above (SITL: 3 cm,
    compare.py; the fake stopping its target at once overshot 18 cm). The hold is above the release point (the
    stopping distance v^2 / 2a), and the climb itself asked 1.25x hover (the fed-forward 2.5 m/s^2)."""
    with sim() as (p, v):
        def z() -> float:
            st = v.latest_state
            assert st is not None
            return st.p_enu_m[2]
        assert p.set_mode(Mode.ALT_HOLD) == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[2] = 1000
        assert p.arm() == mavlink2.MAV_RESULT_ACCEPTED
        p.rc[2] = 2000
        hover = v.autopilot.params.get("MOT_THST_HOVER")
        thr: list[float] = []

        def climbed() -> bool:
            thr.append(v.autopilot.flight.throttle_01)
            return z() > 0.6
        assert p.wait_for(climbed, 10.0)
        assert max(thr) > 1.2 * hover
        assert p.wait_for(lambda: z() > 0.9 + 0.165, 10.0)
        p.rc[2] = 1500
        zs: list[float] = []
        for _ in range(400):
            p.run_for(0.01)
            zs.append(z())
        hold = sum(zs[-100:]) / 100
        assert hold > 0.9 + 0.165 + 0.3  # carried on to the target's stop (~2 m/s at release: ~0.8 m)
        assert max(zs) - hold < 0.02, (max(zs), hold)
