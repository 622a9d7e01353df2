"""The fake vehicle answers as ArduCopter 4.7 does, to the operations a third-party GCS uses (issue 15).

What ArduCopter does was read off the real autopilot (../shared/sitl, docs/simulator.md §What SITL showed):
a GCS disarm in the air without force -> MAV_RESULT_FAILED and still armed; MAV_CMD_NAV_LAND -> LAND (NaN in the
position parameters: unused); MAVFTP answered at once; SYS_STATUS with the geofence present and healthy;
EXTENDED_SYS_STATE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD streamed; MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN
accepted on the ground (refused armed). The unit tests drive the autopilot directly; the socket tests use pymavlink
against ``SimVehicle`` on loopback, as MAVProxy and MAVSDK would (their own runs: docs/simulator.md).
"""

from __future__ import annotations

import math
import time
from collections import Counter

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.autopilot import SYS_STATUS_PRESENT, Mode
from tests.sim_pilot import loopback_vehicle
from tests.test_sim_autopilot import DT, Harness, flying, state

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
FAILED, ACCEPTED, DENIED = mavlink2.MAV_RESULT_FAILED, mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED
NAN = math.nan


def _airborne_acro() -> Harness:
    """Armed in ACRO on the ground, throttle raised, then flying: ArduCopter's land_complete is clear."""
    h = Harness()
    assert h.mode(Mode.ACRO) == ACCEPTED
    h.rc(1500, 1500, 1000, 1500)
    h.tick(2)
    assert h.arm() == ACCEPTED
    h.rc(1500, 1500, 1800, 1500)  # throttle above MOT_THST_HOVER / 2: ArduCopter clears land_complete
    h.tick(5)
    h.state = flying()
    h.tick(20)
    assert h.ap.armed
    return h


def test_gcs_disarm_in_the_air_without_force_is_refused_as_arducopter_does() -> None:
    h = _airborne_acro()
    assert h.command(ARM, 0) == FAILED  # SITL: result 4, no text, still armed
    assert h.ap.armed
    assert not [t for t in h.texts() if "Disarm" in t]
    h.rc(1500, 1500, 1800, 1500)
    h.tick(5)
    assert h.ap.armed and h.ap.flight.throttle_01 > 0.0, "the motors still run"
    assert h.command(ARM, 0, 21196) == ACCEPTED  # forced: ArduCopter disarms in the air (the vehicle falls)
    assert not h.ap.armed


def test_gcs_disarm_is_accepted_once_the_land_detector_fired() -> None:
    h = _airborne_acro()
    h.state = state()  # touched down
    h.rc(1500, 1500, 1000, 1500)  # throttle at the bottom
    h.tick(int(0.3 / DT))
    assert h.command(ARM, 0) == FAILED, "just touched down: the land detector needs its 1 s"
    h.tick(int(1.0 / DT))
    assert h.command(ARM, 0) == ACCEPTED
    assert not h.ap.armed


def test_guided_nogps_with_direct_thrust_never_completes_a_landing_land_mode_does() -> None:
    h = Harness(params=(("ACRO_TRAINER", 0), ("GUID_OPTIONS", 8)))
    assert h.mode(Mode.GUIDED_NOGPS) == ACCEPTED
    h.rc(1500, 1500, 1000, 1500)
    assert h.arm() == ACCEPTED

    def target(thrust: float) -> None:
        h.rc(1500, 1500, 1000, 1500)  # the receiver stays live (no radio failsafe)
        h.send(h.gcs.set_attitude_target_encode(0, 1, 1, 0b0000_0111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust))

    for _ in range(40):
        target(0.6)
        h.tick()
    h.state = flying()
    for _ in range(40):
        target(0.35)
        h.tick()
    h.state = state()  # on the floor, thrust commanded to zero for 5 s
    for _ in range(int(5.0 / DT)):
        target(0.0)
        h.tick()
    assert h.ap.armed and h.command(ARM, 0) == FAILED, "ArduCopter's land detector never fires here (SITL)"
    assert h.mode(Mode.LAND) == ACCEPTED
    h.tick(int(2.0 / DT))
    assert not h.ap.armed, "LAND's land detector disarms"


def test_nav_land_switches_to_land_and_nan_in_unused_parameters_is_accepted() -> None:
    h = _airborne_acro()
    # MAVSDK's land(): NaN latitude, longitude, altitude, yaw
    assert h.command(mavlink2.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    assert h.ap.mode == Mode.LAND
    # a NaN where a command reads its value is refused; a NaN it does not read is not
    assert h.command(mavlink2.MAV_CMD_DO_SET_MODE, NAN, int(Mode.ACRO)) == DENIED
    assert h.ap.mode == Mode.LAND
    assert h.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, int(Mode.ACRO), NAN) == ACCEPTED
    assert h.command(ARM, NAN) == DENIED and h.ap.armed


def test_reboot_is_refused_armed_and_clears_a_crash_on_the_ground() -> None:
    h = _airborne_acro()
    assert h.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == FAILED
    assert not h.ap.reboot_requested
    h.state = state(crashed=True)
    h.tick(2)
    assert not h.ap.armed and any("Crash" in t for t in h.texts())
    assert h.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0) == mavlink2.MAV_RESULT_UNSUPPORTED
    assert h.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == ACCEPTED
    assert h.ap.reboot_requested  # the vehicle clears its physics' crash latch, then reboots the autopilot
    h.ap.reboot()
    assert h.ap.mode == Mode.STABILIZE and not h.ap.armed and not h.ap.reboot_requested


def test_extended_state_and_position_streams_and_sys_status_bits() -> None:
    h = Harness()
    h.tick(int(1.1 / DT))
    ext = h.of("EXTENDED_SYS_STATE")
    assert ext and ext[-1].landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
    assert h.of("LOCAL_POSITION_NED") and h.of("GLOBAL_POSITION_INT") and h.of("VFR_HUD")
    ss = h.of("SYS_STATUS")[-1]
    fence = mavlink2.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_present == SYS_STATUS_PRESENT
    assert ss.onboard_control_sensors_present & fence and ss.onboard_control_sensors_health & fence, \
        "a present, unhealthy geofence is a breach to MAVProxy"
    assert not ss.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK  # no RC: PreArm fails
    h2 = _airborne_acro()
    h2.state = state(p_enu_m=(1.0, 2.0, 3.0), v_enu_m_s=(0.5, -0.25, 1.0), on_ground=False)
    h2.tick(int(1.1 / DT))
    assert h2.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink2.MAV_LANDED_STATE_IN_AIR
    lp = h2.of("LOCAL_POSITION_NED")[-1]
    assert (lp.x, lp.y, lp.z) == (2.0, 1.0, -3.0) and (lp.vx, lp.vy, lp.vz) == (-0.25, 0.5, -1.0)  # NED
    gp = h2.of("GLOBAL_POSITION_INT")[-1]
    assert gp.relative_alt == 3000 and gp.vz == -100
    assert h2.of("VFR_HUD")[-1].climb == 1.0 and h2.of("VFR_HUD")[-1].alt == 3.0


def test_ftp_is_refused_at_once_with_the_request_echoed() -> None:
    h = Harness()
    open_ro = bytes([7, 0, 0, 4, 19, 0, 0, 0, 0, 0, 0, 0]) + b"@PARAM/param.pck"
    h.send(h.gcs.file_transfer_protocol_encode(0, 1, 1, list(open_ro.ljust(251, b"\0"))))
    reply = h.of("FILE_TRANSFER_PROTOCOL")
    assert len(reply) == 1 and reply[0].target_system == 255
    pl = bytes(reply[0].payload)
    assert (pl[0] | pl[1] << 8, pl[3], pl[4], pl[5], pl[12]) == (8, 129, 1, 4, 10)  # seq+1, NAK, OpenFileRO, ENOENT


# ------------------------------------------------------------------------------ over sockets (pymavlink)
def test_a_gcs_that_listens_on_the_gcs_port_and_talks_from_it_gets_each_packet_once() -> None:
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = gcs.port.getsockname()[1]
    v = loopback_vehicle(gcs_targets=(("localhost", port),))  # the README's pair: sim --gcs + serve --mavlink udpin
    try:
        hb = gcs.wait_heartbeat(timeout=15)
        assert hb is not None
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # now it is a peer too
        seen: Counter[tuple[str, int]] = Counter()
        end = time.monotonic() + 2.5
        while time.monotonic() < end:
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if m is not None and m.get_type() != "BAD_DATA":
                seen[(m.get_type(), m.get_seq())] += 1
        assert sum(seen.values()) > 20
        assert max(seen.values()) == 1, [k for k, n in seen.items() if n > 1][:5]
    finally:
        v.stop()
        assert v.join(5.0)
        gcs.close()


def test_reboot_over_the_link_lets_a_crashed_vehicle_arm_again() -> None:
    v = loopback_vehicle()
    host, port = v.mavlink_address
    gcs = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=255, source_component=190)
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
        assert gcs.wait_heartbeat(timeout=15) is not None
        v.call(lambda phys: setattr(phys._crash, "crashed", True))  # noqa: SLF001 - a crash, as the physics latches it

        def command(cmd: int, *p: float) -> int:
            gcs.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
            end = time.monotonic() + 5
            while time.monotonic() < end:
                a = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
                if a is not None and a.command == cmd:
                    return int(a.result)
            raise AssertionError(f"no ACK for {cmd}")

        for _ in range(5):
            gcs.mav.rc_channels_override_send(1, 1, 1500, 1500, 1000, 1500, 0, 0, 0, 0)
            time.sleep(0.02)
        assert command(ARM, 1) == FAILED  # "Arm: Vehicle crashed"
        assert command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == ACCEPTED
        time.sleep(0.2)
        for _ in range(5):
            gcs.mav.rc_channels_override_send(1, 1, 1500, 1500, 1000, 1500, 0, 0, 0, 0)
            time.sleep(0.02)
        assert command(ARM, 1) == ACCEPTED
    finally:
        v.stop()
        assert v.join(5.0)
        gcs.close()


# ------------------------------------------------------------------------------ the RC receiver (SIM_RC_FAIL)
def test_with_a_receiver_stopped_overrides_hand_the_sticks_back_and_the_throttle_falls() -> None:
    """SITL's default (SIM_RC_FAIL 0): the last override is flown for RC_OVERRIDE_TIME, then the channels are the
    receiver's at rest (throttle low): no radio failsafe, no LAND, the motors drop to idle."""
    h = Harness(params=(("ACRO_TRAINER", 0), ("SIM_RC_FAIL", 0)))
    assert h.mode(Mode.ACRO) == ACCEPTED
    assert h.arm() == ACCEPTED, "a receiver is present: RC found without overrides"
    h.rc(1500, 1500, 1800, 1500)
    h.tick(5)
    h.state = flying()
    h.tick(int(2.9 / DT))
    assert h.ap.flight.throttle_01 > 0.3, "the last override is flown for RC_OVERRIDE_TIME"
    h.tick(int(0.2 / DT))
    assert h.ap.rc_pwm_us()[:4] == (1500, 1500, 1000, 1500)
    assert h.ap.mode == Mode.ACRO and h.ap.armed and not any("Radio Failsafe" in t for t in h.texts())
    assert h.ap.flight.throttle_01 == 0.0


def test_without_a_receiver_stopped_overrides_are_a_radio_failsafe_that_lands() -> None:
    h = Harness(params=(("ACRO_TRAINER", 0), ("SIM_RC_FAIL", 1)))
    assert h.mode(Mode.ACRO) == ACCEPTED
    h.rc(1500, 1500, 1000, 1500)
    assert h.arm() == ACCEPTED
    h.rc(1500, 1500, 1800, 1500)
    h.tick(5)
    h.state = flying()
    h.tick(int(0.9 / DT))
    assert "Radio Failsafe" not in h.texts()
    h.tick(int(0.2 / DT))  # RC_FS_TIMEOUT (1 s) after the last override: SITL's 0.99 s
    assert "Radio Failsafe" in h.texts() and h.ap.mode == Mode.LAND and h.ap.armed


def test_the_pre_arm_checks_pass_only_after_the_boot_delay_and_again_after_a_reboot() -> None:
    """SITL's pre-arm checks pass ~22 s after boot (``groundstation sim`` boots with that delay); the SYS_STATUS
    pre-arm bit and the arm refusal say so until then."""
    from groundstation.sim.autopilot import PREARM_SETTLING_TEXT, ArduCopterSim

    h = Harness()
    h.ap = ArduCopterSim((("ACRO_TRAINER", 0), ("SIM_RC_FAIL", 0)), prearm_delay_s=5.0)
    assert h.mode(Mode.ACRO) == ACCEPTED
    h.tick(int(4.0 / DT))
    prearm = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
    assert not h.of("SYS_STATUS")[-1].onboard_control_sensors_health & prearm
    assert h.arm() == FAILED and h.texts()[-1] == PREARM_SETTLING_TEXT
    h.tick(int(2.5 / DT))
    assert h.of("SYS_STATUS")[-1].onboard_control_sensors_health & prearm
    assert h.command(mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == ACCEPTED
    h.ap.reboot()
    assert h.arm() == FAILED and h.texts()[-1] == PREARM_SETTLING_TEXT
    h.tick(int(5.5 / DT))
    assert h.mode(Mode.ACRO) == ACCEPTED and h.arm() == ACCEPTED
