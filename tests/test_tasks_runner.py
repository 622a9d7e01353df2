"""``TaskRunner``'s operator controls, tick by tick with explicit inputs (no loop, no sockets)."""

from __future__ import annotations

from controllers.types import RobotModel
from groundstation.snapshot import SupervisorState
from groundstation.tasks.base import NOTHING, Task, TaskInputs, TaskOutputs, TaskRunner, TaskStatus


class _Idle(Task):
    name = "idle"

    def _step(self, inp: TaskInputs) -> TaskOutputs:
        return NOTHING


def _inputs(t: float, state: SupervisorState = SupervisorState.FLYING) -> TaskInputs:
    return TaskInputs(t, state, (0.0, 0.0, 1.0), None, 0.0, False, (0.0, 0.0, 1.0), RobotModel())


def test_abort_twice_before_a_tick_lands_and_never_sends_the_hold_after_the_landing() -> None:
    """First abort: hold (pending); second abort at once: land now. The landing must not be followed by the
    first abort's hold (which replaced the landing reference: 'landing' for ever, hovering; a CI run caught it)."""
    r = TaskRunner(abort_hold_s=10.0)
    r.start(_Idle(), 0.0)
    assert r.abort(0.1) is None and r.abort(0.1) is None
    outs = [r.step(_inputs(0.2 + 0.01 * k, SupervisorState.FLYING if k == 0 else SupervisorState.LANDING))
            for k in range(50)]
    assert outs[0].land and outs[0].trajectory is None
    assert all(o == NOTHING for o in outs[1:]), [o for o in outs[1:] if o != NOTHING][:2]
    r.step(_inputs(1.0, SupervisorState.LANDED))
    assert str(r.view().status) == TaskStatus.ABORTED.value


def test_abort_once_holds_then_lands_after_the_hold_time() -> None:
    r = TaskRunner(abort_hold_s=2.0)
    r.start(_Idle(), 0.0)
    assert r.abort(0.0) is None
    first = r.step(_inputs(0.01))
    assert first.trajectory is not None and not first.land  # the hold
    mid = [r.step(_inputs(0.02 + 0.01 * k)) for k in range(150)]  # < 2 s
    assert all(o == NOTHING for o in mid)
    late = r.step(_inputs(2.5))
    assert late.land


def test_takeoff_ends_only_when_the_reference_has_reached_the_altitude_too() -> None:
    """takeoff_hover_land's hover holds the reference where it is: a vehicle climbing ahead of its take-off
    reference (CoM at 0.97 m, reference still at 0.80 m) must not end the take-off, or it hovers 20 cm low (the old
    check looked at the CoM alone: the lab's take-off held 0.80 m for 1 m, the hover RMS 89 mm)."""
    from groundstation.tasks.flights import TakeoffHoverLand, TakeoffHoverLandParams

    task = TakeoffHoverLand(TakeoffHoverLandParams(altitude_m=1.0, hover_s=5.0))

    def at(t: float, com_z: float, ref_z: float | None, state: SupervisorState = SupervisorState.FLYING) -> TaskOutputs:
        ref = None if ref_z is None else (0.0, 0.0, ref_z)
        return task.step(TaskInputs(t, state, (0.0, 0.0, com_z), None, 0.0, False, ref, RobotModel()))

    assert at(0.0, 0.15, None, SupervisorState.ARMED).takeoff_altitude_m == 1.0
    for k in range(100):  # 2 s at 50 Hz: the CoM within 5 cm of the altitude, the reference 20 cm short
        at(0.02 * (k + 1), 0.97, 0.80)
        assert task.phase == "takeoff", k
    at(2.1, 0.97, None)  # no reference: not climbed either
    assert task.phase == "takeoff"
    at(2.2, 0.97, 0.96)  # both there: the hover starts
    assert task.phase == "fly"
    assert at(2.22, 0.97, 0.96).trajectory is not None
