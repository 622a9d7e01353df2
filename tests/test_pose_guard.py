"""PoseGuard (groundstation/pose_guard.py): jumps latch until landed, replayed frames and frozen poses are
rejected, a smoothly moving pose is accepted (including its constant-velocity prediction)."""

from __future__ import annotations

import math

import pytest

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


def test_position_jump_latches_until_on_the_ground() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 20)
    assert g.check(t + 0.01, (t, 0.0, 0.0), Q0, True) is PoseVerdict.JUMP  # 1 m down in 10 ms
    assert "jumped 1.00 m" in g.last_reason
    # even a plausible pose afterwards: latched (which of the two is the vehicle is unknown)
    assert g.check(t + 0.02, (t + 0.02, 0.0, 1.0), Q0, True) is PoseVerdict.LATCHED
    assert g.rejected == 2
    assert g.check(t + 0.03, (0.0, 0.0, 0.0), Q0, False) is PoseVerdict.OK  # landed, disarmed: unlatched
    assert not g.latched


def test_attitude_jump_latches() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 10)
    assert g.check(t + 0.01, (t + 0.01, 0.0, 1.0), _yaw_q(1.0), True) is PoseVerdict.JUMP
    assert g.latched


def test_old_frame_rejected_not_latched() -> None:
    g = PoseGuard()
    t = _fly_straight(g, 10)
    assert g.check(t - 0.05, (t, 0.0, 1.0), Q0, True) is PoseVerdict.OLD
    assert not g.latched
    assert g.check(t + 0.01, (t + 0.01, 0.0, 1.0), Q0, True) is PoseVerdict.OK


def test_frozen_pose_rejected_after_frozen_s_then_accepted_when_it_moves() -> None:
    g = PoseGuard(PoseGuardConfig(frozen_s=0.1))
    p = (0.0, 0.0, 1.0)
    verdicts = [g.check(0.01 * i, p, Q0, True) for i in range(20)]
    assert verdicts[:11] == [PoseVerdict.OK] * 11  # 0.10 s of the same pose: not yet frozen
    assert set(verdicts[11:]) == {PoseVerdict.FROZEN}
    assert g.check(0.2, (0.0, 0.0, 1.0 + 1e-6), Q0, True) is PoseVerdict.OK
    assert not g.latched


@pytest.mark.parametrize("field", ["gate_m", "accel_max_m_s2", "gate_rad", "omega_max_rad_s", "frozen_s"])
def test_config_rejects_bad_values(field: str) -> None:
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=field):
            PoseGuardConfig(**{field: bad})
