"""The autopilot's steady-pass shortcut (``ArduCopterSim._steady_pass``) changes nothing a full pass would do.

Two autopilots get the same messages and states pass by pass; the reference always runs the full main loop. A
scripted flight goes through arming, ACRO with held and changing sticks, a parameter change, DO_SET_SERVO, the
GCS failsafe (timed while passes are skipped), ground idle after the throttle-zero hold, the RC failsafe and a
crash: after every pass the outputs, the mode, the armed flag and the bytes sent must be identical, and most
passes of the steady flight must have taken the shortcut (else the comparison proves nothing).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.autopilot import ArduCopterSim, Mode
from groundstation.sim.interface import PhysicsState

DT = 0.005
UINT16 = 65535


def _state(**kw: Any) -> PhysicsState:
    base: dict[str, Any] = dict(
        t_s=0.0, p_enu_m=(0.0, 0.0, 0.0), v_enu_m_s=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0),
        gyro_frd_rad_s=(0.0, 0.0, 0.0), arm_angle_rad=math.pi / 2, gripper_closed=False, grasped_load=None,
        on_ground=True, motor_thrust_N=(0.0, 0.0, 0.0, 0.0), battery_v=12.4, battery_remaining_01=1.0, crashed=False)
    base.update(kw)
    return PhysicsState(**base)


class _Pair:
    """The same inputs to an autopilot with the shortcut and one that always runs the full pass."""

    def __init__(self, rc_fail: int = 1) -> None:
        params = (("ACRO_TRAINER", 0.0), ("FS_GCS_ENABLE", 1.0), ("SIM_RC_FAIL", float(rc_fail)))
        self.fast = ArduCopterSim(params)
        self.ref = ArduCopterSim(params)
        self.ref._steady_pass = lambda st: False  # type: ignore[method-assign]
        self.steady = 0
        orig = self.fast._steady_pass

        def counted(st: PhysicsState) -> bool:
            r = orig(st)
            self.steady += r
            return r

        self.fast._steady_pass = counted  # type: ignore[method-assign]

        class Sink:
            buf = b""

            def write(self, b: bytes) -> None:
                self.buf += bytes(b)

        self.sink = Sink()
        self.gcs = mavlink2.MAVLink(self.sink, srcSystem=255, srcComponent=190)
        self.parser = mavlink2.MAVLink(None)
        self.t = 0.0
        self.state = _state()
        self.passes = 0

    def send(self, msg: Any) -> None:
        self.sink.buf = b""
        self.gcs.send(msg)
        for m in self.parser.parse_buffer(self.sink.buf) or []:
            self.fast.handle(m)
            self.ref.handle(m)
        self._compare()

    def rc(self, roll: int, pitch: int, thr: int, yaw: int, ch6: int = UINT16) -> None:
        self.send(self.gcs.rc_channels_override_encode(1, 1, roll, pitch, thr, yaw, UINT16, ch6, UINT16, UINT16))

    def rc8(self, *chans: int) -> None:
        """All eight channels given (no 65535 field), as the project's GCS and the lockstep bench send them."""
        self.send(self.gcs.rc_channels_override_encode(1, 1, *chans))

    def hb(self) -> None:
        self.send(self.gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def command(self, cmd: int, *p: float) -> None:
        self.send(self.gcs.command_long_encode(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))

    def tick(self) -> None:
        self.t += DT
        st = replace(self.state, t_s=self.t)
        self.fast.update(st)
        self.ref.update(st)
        self.passes += 1
        self._compare()

    def _compare(self) -> None:
        f, r = self.fast, self.ref
        assert f.flight == r.flight, (self.t, f.flight, r.flight)
        assert f.servo == r.servo and f.mode == r.mode and f.armed == r.armed, self.t
        assert f.drain() == r.drain(), self.t  # telemetry, STATUSTEXTs, ACKs: byte for byte
        assert f.take_inputs_changed() == r.take_inputs_changed(), self.t


def _fly(p: _Pair, seconds: float, sticks: Any, hb: bool = True, rc: bool = True) -> None:
    """Overrides every 2 passes (10 ms, as a 100 Hz lockstep GCS), heartbeat at 1 Hz, ``sticks(i)`` channels."""
    for i in range(int(round(seconds / DT))):
        if rc and i % 2 == 0:
            p.rc(*sticks(i))
        if hb and i % 200 == 0:
            p.hb()
        p.tick()


@pytest.mark.parametrize("rc_fail", [1, 0], ids=["no_receiver", "receiver"])
def test_steady_passes_give_the_full_passes_outputs(rc_fail: int) -> None:
    p = _Pair(rc_fail)
    _fly(p, 0.5, lambda i: (1500, 1500, 1000, 1500))  # disarmed, on the ground
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert p.fast.armed
    _fly(p, 0.3, lambda i: (1500, 1500, 1600, 1500))  # spooling up, still touching
    p.state = _state(p_enu_m=(0.0, 0.0, 1.0), on_ground=False)
    steady0, passes0 = p.steady, p.passes
    # held sticks for 20 passes at a time, then a step (a GCS's changing commands)
    _fly(p, 4.0, lambda i: (1500 + 40 * ((i // 20) % 3 - 1), 1500, 1600 + 5 * ((i // 40) % 2), 1500))
    assert p.steady - steady0 > 0.8 * (p.passes - passes0)  # the shortcut did run
    p.send(p.gcs.param_set_encode(1, 1, b"ACRO_RP_RATE", 200.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    p.command(mavlink2.MAV_CMD_DO_SET_SERVO, 6, 1200)
    _fly(p, 1.0, lambda i: (1700, 1400, 1620, 1550))
    _fly(p, 1.0, lambda i: (1700, 1400, 1620, 1550, 1800))  # RC6 takes the servo back
    # GCS heartbeats stop: the failsafe (FS_GCS_TIMEOUT 5 s) must fire on the same pass while passes are skipped
    _fly(p, 6.0, lambda i: (1500, 1500, 1600, 1500), hb=False)
    assert p.fast.mode == Mode.LAND
    p.hb()
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    _fly(p, 1.0, lambda i: (1500, 1500, 1600, 1500))
    # throttle to zero in the air, roll stick held: rates follow the stick until the 3 s hold ends (measured from
    # the last pass with the throttle up, which the shortcut must keep refreshing)
    _fly(p, 1.0, lambda i: (1700, 1500, 1000, 1500))
    assert p.fast.flight.throttle_01 == 0.0 and p.fast.flight.rate_sp_frd_rad_s[0] > 0.0
    _fly(p, 2.5, lambda i: (1700, 1500, 1000, 1500))
    assert p.fast.flight.rate_sp_frd_rad_s == (0.0, 0.0, 0.0)
    _fly(p, 1.0, lambda i: (1500, 1500, 1600, 1500))
    # overrides stop: radio failsafe after RC_OVERRIDE_TIME (no receiver), or the receiver's sticks at rest
    _fly(p, 4.0, lambda i: (1500, 1500, 1600, 1500), rc=False)
    assert p.fast.mode == (Mode.LAND if rc_fail else Mode.ACRO)
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    _fly(p, 1.0, lambda i: (1500, 1500, 1600, 1500))
    # a crash disarms on the next pass, skipped or not
    p.state = replace(p.state, crashed=True)
    _fly(p, 0.1, lambda i: (1500, 1500, 1600, 1500))
    assert not p.fast.armed


def test_disarm_and_rearm_between_passes_runs_a_full_pass() -> None:
    p = _Pair()
    p.state = _state(p_enu_m=(0.0, 0.0, 1.0), on_ground=False)
    _fly(p, 0.2, lambda i: (1500, 1500, 1000, 1500))
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)  # forced: in the air
    _fly(p, 1.0, lambda i: (1500, 1500, 1600, 1500))
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    _fly(p, 0.2, lambda i: (1500, 1500, 1600, 1500))
    assert p.fast.flight.armed


def test_land_detector_timers_restart_after_a_skipped_lift_off() -> None:
    """Landed at low throttle, lifted off with the same sticks (skipped passes), back down, throttle cut: the
    auto-disarm (DISARM_DELAY after 1 s landed) is timed from the touchdown, as with full passes."""
    p = _Pair()
    _fly(p, 0.2, lambda i: (1500, 1500, 1000, 1500))
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    _fly(p, 1.5, lambda i: (1500, 1500, 1100, 1500))  # on the ground, throttle low but not zero: landed
    p.state = _state(p_enu_m=(0.0, 0.0, 0.5), on_ground=False)
    steady0 = p.steady
    _fly(p, 2.0, lambda i: (1500, 1500, 1100, 1500))
    assert p.steady - steady0 > 300
    p.state = _state()
    _fly(p, 0.5, lambda i: (1500, 1500, 1100, 1500))
    _fly(p, 12.0, lambda i: (1500, 1500, 1000, 1500))  # disarms during this, at the same pass for both
    assert not p.fast.armed


def test_new_sticks_every_frame_give_the_full_passes_outputs() -> None:
    """A GCS flying rates sends new sticks every frame (all eight channels, the override's one-comparison path):
    the passes between the overrides take the shortcut, with the same outputs as full passes, through a parameter
    change, a servo taken back from DO_SET_SERVO, a mode change, a throttle cut and the GCS failsafe."""
    p = _Pair()
    _fly(p, 0.2, lambda i: (1500, 1500, 1000, 1500))
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    p.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    p.state = _state(p_enu_m=(0.0, 0.0, 1.0), on_ground=False)

    def frames(n: int, thr: int = 1600, ch6: int = 1500, k0: int = 0) -> None:
        for i in range(n):
            k = k0 + i
            if i % 2 == 0:  # every 10 ms: roll, pitch, throttle, yaw and the arm servo all move
                p.rc8(1500 + (k * 37) % 200 - 100, 1500 - (k * 13) % 90, thr + (k % 5), 1460 + (k * 7) % 80, 0,
                      ch6 + (k * 11) % 60, 1000 + 600 * ((k // 40) % 2), 0)
            if i % 200 == 0:
                p.hb()
            p.tick()

    steady0, passes0 = p.steady, p.passes
    frames(800)
    assert p.steady - steady0 > 0.4 * (p.passes - passes0)  # the pass after each override is full, the next not
    p.send(p.gcs.param_set_encode(1, 1, b"ACRO_Y_RATE", 90.0, mavlink2.MAV_PARAM_TYPE_REAL32))
    frames(100, k0=800)
    p.command(mavlink2.MAV_CMD_DO_SET_SERVO, 6, 1250)
    frames(60, ch6=0, k0=900)  # RC6 0: the DO_SET_SERVO holds
    frames(60, k0=960)  # RC6 back: takes the servo back
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.STABILIZE)
    frames(100, k0=1020)
    p.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, Mode.ACRO)
    frames(100, k0=1120)
    frames(700, thr=1000, k0=1220)  # throttle cut in the air: rates follow the sticks until the 3 s hold ends
    frames(200, k0=1920)
    _fly(p, 6.0, lambda i: (1500, 1500, 1600, 1500), hb=False)  # the GCS failsafe: LAND
    assert p.fast.mode == Mode.LAND
