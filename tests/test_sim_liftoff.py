"""The fake vehicle leaves the ground as ArduCopter SITL does (issue 15; docs/simulator.md §Take-off).

Measured on SITL (its dataflash log, a ground-station take-off in ACRO and in GUIDED_NOGPS): the motors stay at
1000 us for 2.0 s after arming whatever the throttle (ArduCopter's arming delay), spin up to ground idle over
MOT_SPOOL_TIME (0.5 s), the throttle output then ramps up at 1/MOT_SPOOL_TIME per second; with the thrust above
the weight the position stays pinned while an upward velocity builds (SIM_Aircraft's ground contact), and the
vehicle leaves at ~1.2-1.25 m/s (1 mm per 1200 Hz physics step). The autopilot and the physics are driven here
directly, pass by pass (400 Hz), as the vehicle's loop drives them. Both are opt-in (SIM_TKOFF_SPOOL 1,
``PhysicsConfig.ground_release_m_s`` = ``SITL_GROUND_RELEASE_M_S``): the fake's other tests fly its former
climb-at-once take-off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.autopilot import ARMING_DELAY_S, ArduCopterSim, Mode
from groundstation.sim.config import SITL_GROUND_RELEASE_M_S, PhysicsConfig
from groundstation.sim.physics import QuadArmPhysics

U = 65535


@dataclass
class _Row:
    t_s: float  # since arming
    motors_armed: bool
    throttle_01: float
    dz_m: float
    vz_m_s: float


class _Sink:
    buf = b""

    def write(self, b: bytes) -> None:
        self.buf += bytes(b)


def _fly(release_m_s: float, thr_pwm: int, seconds: float = 5.0, spool: bool = True) -> list[_Row]:
    """Arm in ACRO (trainer off), throttle stick to ``thr_pwm`` at once, fly ``seconds``: one row per pass."""
    cfg = PhysicsConfig(ground_release_m_s=release_m_s)
    ph = QuadArmPhysics(cfg)
    ap = ArduCopterSim((("ACRO_TRAINER", 0.0), ("SIM_RC_FAIL", 1.0), ("SIM_TKOFF_SPOOL", float(spool))),
                       prearm_delay_s=0.0)
    sink = _Sink()
    gcs = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    parser = mavlink2.MAVLink(None)

    def send(m: Any) -> None:
        sink.buf = b""
        gcs.send(m)
        for x in parser.parse_buffer(sink.buf) or []:
            ap.handle(x)

    n = max(1, int(round(0.0025 / cfg.dt_s)))

    def run_pass() -> None:
        ap.update(ph.state())
        ph.step(ap.flight, ap.servo, n)

    run_pass()
    send(gcs.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    send(gcs.set_mode_encode(1, 1, int(Mode.ACRO)))
    send(gcs.rc_channels_override_encode(1, 1, 1500, 1500, 1000, 1500, U, U, U, U))
    for _ in range(20):
        run_pass()
    send(gcs.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert ap.armed
    t0, z0 = ph.state().t_s, ph.state().p_enu_m[2]
    rows: list[_Row] = []
    k = 0
    while ph.state().t_s - t0 < seconds:
        if k % 40 == 0:  # the GCS's override at 10 Hz
            send(gcs.rc_channels_override_encode(1, 1, 1500, 1500, thr_pwm, 1500, U, U, U, U))
        k += 1
        st = ph.state()
        run_pass()
        rows.append(_Row(st.t_s - t0, ap.flight.armed, ap.flight.throttle_01, st.p_enu_m[2] - z0,
                         st.v_enu_m_s[2]))
    return rows


def _liftoff(rows: list[_Row]) -> _Row | None:
    return next((r for r in rows if r.dz_m > 0.01), None)


def test_motors_stay_stopped_for_the_arming_delay_then_spool_up_over_mot_spool_time() -> None:
    rows = _fly(SITL_GROUND_RELEASE_M_S, 1600, seconds=3.5)
    assert all(not r.motors_armed for r in rows if r.t_s < ARMING_DELAY_S - 0.01)  # interlock off: stopped
    assert all(r.motors_armed and r.throttle_01 == 0.0 for r in rows if ARMING_DELAY_S + 0.01 < r.t_s
               < ARMING_DELAY_S + 0.49)  # ground idle while spinning up
    demand = rows[-1].throttle_01
    assert demand > 0.4
    ramp = [r for r in rows if r.t_s > ARMING_DELAY_S + 0.5 and 0.0 < r.throttle_01 < demand]
    assert ramp, "no spool-up ramp"
    # the ramp rises at 1/MOT_SPOOL_TIME per second (2/s): never a step to the demand
    assert max(r.throttle_01 - 2.0 * (r.t_s - ARMING_DELAY_S - 0.5) for r in ramp) < 0.02


def test_the_vehicle_stays_pinned_then_leaves_at_sitls_release_speed() -> None:
    rows = _fly(SITL_GROUND_RELEASE_M_S, 1600)
    off = _liftoff(rows)
    assert off is not None
    full = next(r for r in rows if r.throttle_01 >= rows[-1].throttle_01 - 1e-9 and r.t_s > ARMING_DELAY_S)
    # pinned for a while at full demand (SITL: 0.9 s at 1.3 m/s^2 of excess), not a climb at once
    assert off.t_s - full.t_s > 0.5, (off, full)
    assert all(abs(r.dz_m) < 0.002 for r in rows if r.t_s < off.t_s - 0.05)
    assert 1.1 < off.vz_m_s < 1.4, off  # it leaves with the velocity kept while pinned


def test_an_ordinary_contact_climbs_away_slowly() -> None:
    """``ground_release_m_s`` 0 (a real frame's contact): the same take-off leaves the ground at once and slowly."""
    rows = _fly(0.0, 1600)
    off = _liftoff(rows)
    assert off is not None and off.vz_m_s < 0.5, off


def test_both_are_off_by_default() -> None:
    """The fake's defaults (SIM_TKOFF_SPOOL 0, ``ground_release_m_s`` 0): the motors follow the throttle at once."""
    assert PhysicsConfig().ground_release_m_s == 0.0
    rows = _fly(0.0, 1600, seconds=1.0, spool=False)
    assert rows[5].motors_armed and rows[5].throttle_01 > 0.4
