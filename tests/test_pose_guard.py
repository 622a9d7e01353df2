"""PoseGuard (groundstation/pose_guard.py): a single outlier is dropped while the stream goes on, a jump of the
stream itself latches until landed, replayed frames and frozen poses are rejected (frozen counts airborne time
only), a smoothly moving pose is accepted (including its constant-velocity prediction). Every test runs both ways
(compiled and CPython: tests/jit_modes.py)."""

from __future__ import annotations

import math

import pytest
from jit_modes import jit_mode  # noqa: F401  (every test both ways)

from groundstation.pose_guard import PoseGuard, PoseGuardConfig, PoseVerdict

Q0 = (1.0, 0.0, 0.0, 0.0)


def _yaw_q(a: float) -> tuple[float, float, float, float]:
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


def _fly_straight(g: PoseGuard, n: int, v_m_s: float = 1.0, dt: float = 0.01) -> float:
    t = 0.0
    for i in range(n):
        t = i * dt
        assert g.check(t, (v_m_s * t, 0.0, 1.0 + 1e-9 * (i % 2)), Q0, True) is PoseVerdict.OK
    return t


def test_constant_velocity_flight_is_accepted_and_predicted() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 50, v_m_s=2.0)
    # 0.4 s gap at 2 m/s: 0.8 m from the last pose but on the prediction -> accepted
    assert g.check(t + 0.4, (2.0 * (t + 0.4), 0.0, 1.0), Q0, True) is PoseVerdict.OK
    assert g.rejected == 0


def test_position_jump_of_the_stream_latches_until_on_the_ground() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 20)
    # the stream itself moves 1 m down (a body swap): outliers first, a jump once 3 frames over 30 ms agree there
    verdicts = [g.check(t + 0.01 * k, (t, 0.0, 0.0), Q0, True) for k in range(1, 6)]
    assert verdicts == [PoseVerdict.OUTLIER] * 3 + [PoseVerdict.JUMP, PoseVerdict.LATCHED]
    assert "jumped 1.00 m" in g.last_reason
    # even a plausible pose afterwards: latched (which of the two is the vehicle is unknown)
    assert g.check(t + 0.06, (t + 0.06, 0.0, 1.0), Q0, True) is PoseVerdict.LATCHED
    assert g.rejected == 6
    assert g.check(t + 0.07, (0.0, 0.0, 0.0), Q0, False) is PoseVerdict.OK  # landed, disarmed: unlatched
    assert not g.latched


def test_attitude_jump_of_the_stream_latches() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 10)
    verdicts = [g.check(t + 0.01 * k, (t + 0.01 * k, 0.0, 1.0), _yaw_q(2.0), True) for k in range(1, 5)]
    assert verdicts[-1] is PoseVerdict.JUMP and set(verdicts[:-1]) == {PoseVerdict.OUTLIER}
    assert g.latched


def test_a_single_teleport_frame_is_dropped_and_the_stream_goes_on() -> None:
    """Issue 16: one forged frame elsewhere latched a landing though the genuine stream went on."""
    g = PoseGuard()
    t = _fly_straight(g, 20)
    assert g.check(t + 0.005, (5.0, 5.0, 1.0), Q0, True) is PoseVerdict.OUTLIER
    assert not g.latched and "outlier" in g.last_reason
    for k in range(1, 20):
        assert g.check(t + 0.01 * k, (t + 0.01 * k, 0.0, 1.0), Q0, True) is PoseVerdict.OK
    assert g.outliers == 1


def test_a_train_of_forged_frames_does_not_latch_while_the_genuine_stream_goes_on() -> None:
    """Ten consistent forged frames 2 m away between every two genuine frames (100 Hz): each dropped, no latch."""
    g = PoseGuard()
    t = _fly_straight(g, 20)
    for k in range(1, 100):
        tk = t + 0.01 * k
        for j in range(10):
            assert g.check(tk - 0.009 + 0.0009 * j, (tk, 2.0, 1.0), Q0, True) in (PoseVerdict.OUTLIER,
                                                                                  PoseVerdict.OLD)
        assert g.check(tk, (tk, 0.0, 1.0), Q0, True) is PoseVerdict.OK
    assert not g.latched and g.outliers > 900


def test_old_frame_rejected_not_latched() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 10)
    assert g.check(t - 0.05, (t, 0.0, 1.0), Q0, True) is PoseVerdict.OLD
    assert not g.latched
    assert g.check(t + 0.01, (t + 0.01, 0.0, 1.0), Q0, True) is PoseVerdict.OK


def test_frozen_pose_rejected_after_frozen_s_then_accepted_when_it_moves() -> None:
    g = PoseGuard(PoseGuardConfig(frozen_s=0.1))
    assert g.check(-0.01, (0.0, 0.0, 1.0 - 1e-6), Q0, True) is PoseVerdict.OK  # flying: it moved
    p = (0.0, 0.0, 1.0)
    verdicts = [g.check(0.01 * i, p, Q0, True) for i in range(20)]
    assert verdicts[:10] == [PoseVerdict.OK] * 10  # < 0.10 s of the same pose: not yet frozen
    assert set(verdicts[11:]) == {PoseVerdict.FROZEN}
    assert g.check(0.2, (0.0, 0.0, 1.0 + 1e-6), Q0, True) is PoseVerdict.OK
    assert not g.latched


def test_identical_pose_at_rest_then_take_off_is_not_frozen() -> None:
    """Issue 14 (1): a mocap repeating the identical pose while the vehicle sits (rounded stream, replay, SITL)
    made the first airborne frame "frozen for 23 s"; time on the ground no longer counts."""
    g = PoseGuard()
    p = (0.0, 0.0, 0.05)
    for i in range(2300):  # 23 s at 100 Hz, on the ground, the same pose bit for bit
        assert g.check(0.01 * i, p, Q0, False) is PoseVerdict.OK
    t0 = 23.0
    # take-off: the motors spool up for 1.5 s with the pose still identical, then it rises
    for i in range(150):
        assert g.check(t0 + 0.01 * i, p, Q0, True) is PoseVerdict.OK, i
    for i in range(150, 300):
        z = 0.05 + 0.002 * (i - 149)
        assert g.check(t0 + 0.01 * i, (0.0, 0.0, z), Q0, True) is PoseVerdict.OK, i


def test_a_rounded_pose_flipping_a_digit_while_the_motors_spool_up_is_not_frozen() -> None:
    """A rounded stream (0.1 mm) on a vehicle that still sits after the take-off command (ArduCopter's 2 s arming
    delay and spool-up): its last digit flips now and then, then repeats. Before, the first flip counted as "moved in
    the air", so the next 0.1 s of the same pose was "frozen in the air" and a blind landing followed."""
    g = PoseGuard(PoseGuardConfig(frozen_s=0.1, frozen_takeoff_s=2.5))
    p, p_flip = (0.0, 0.0, 0.0500), (0.0, 0.0, 0.0501)
    for i in range(100):
        assert g.check(0.01 * i, p, Q0, False) is PoseVerdict.OK
    for i in range(250):  # 2.5 s spooling on the ground: a flip every 0.5 s, identical between
        pose = p_flip if i % 50 == 25 else p
        assert g.check(1.0 + 0.01 * i, pose, Q0, True) is PoseVerdict.OK, i
    for i in range(100):  # lift-off: it rises, then a freeze in the air is caught after frozen_s
        assert g.check(3.5 + 0.01 * i, (0.0, 0.0, 0.05 + 0.003 * (i + 1)), Q0, True) is PoseVerdict.OK, i
    up = (0.0, 0.0, 0.05 + 0.003 * 100)
    verdicts = [g.check(4.5 + 0.01 * k, up, Q0, True) for k in range(1, 20)]
    assert verdicts[:9] == [PoseVerdict.OK] * 9 and set(verdicts[11:]) == {PoseVerdict.FROZEN}


def test_a_stream_frozen_in_the_air_is_still_detected() -> None:
    g = PoseGuard(PoseGuardConfig(frozen_s=0.1))
    for i in range(100):
        g.check(0.01 * i, (0.0, 0.0, 0.05), Q0, False)
    t = 1.0
    for i in range(50):  # flying: the pose changes every frame
        t = 1.0 + 0.01 * i
        assert g.check(t, (0.0, 0.0, 0.05 + 0.01 * i), Q0, True) is PoseVerdict.OK
    p = (0.0, 0.0, 0.05 + 0.01 * 49)
    verdicts = [g.check(t + 0.01 * k, p, Q0, True) for k in range(1, 20)]
    assert verdicts[:9] == [PoseVerdict.OK] * 9 and set(verdicts[11:]) == {PoseVerdict.FROZEN}  # after 0.1 s
    assert "frozen for 0.1" in g.last_reason


def test_a_stream_frozen_since_before_take_off_is_detected_after_frozen_takeoff_s() -> None:
    g = PoseGuard(PoseGuardConfig(frozen_takeoff_s=2.5))
    p = (0.0, 0.0, 0.05)
    for i in range(100):
        g.check(0.01 * i, p, Q0, False)
    verdicts = [g.check(1.0 + 0.01 * i, p, Q0, True) for i in range(300)]
    assert set(verdicts[:245]) == {PoseVerdict.OK} and set(verdicts[255:]) == {PoseVerdict.FROZEN}  # 2.5 s


@pytest.mark.parametrize("field", ["gate_m", "accel_max_m_s2", "gate_rad", "omega_max_rad_s", "frozen_s",
                                   "frozen_takeoff_s", "jump_s"])
def test_config_rejects_bad_values(field: str) -> None:
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=field):
            PoseGuardConfig(**{field: bad})
