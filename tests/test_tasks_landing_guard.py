"""A task that asks for a new reference, or fails, while the vehicle is landing does not cancel the landing.

The loop applies a task's requests every tick; once the task (or a failsafe, or the operator) has started the
landing, a trajectory request would replace the landing reference while the supervisor still says ``landing``:
the vehicle would hover, rotors spinning, waiting for a touchdown that never comes. The same held for a task
that raised while landing (the loop then set a hold). Flown in lockstep against the fake vehicle.
"""

from __future__ import annotations

import asyncio

import pytest

from controllers.trajectory import HoldSpec
from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_rig_config
from groundstation.snapshot import SupervisorState
from groundstation.tasks.base import NOTHING, Task, TaskContext, TaskInputs, TaskOutputs, TaskParams


class _LandThenMeddle(Task):
    """Lands at its first step, then, while landing, asks for a hold (``mode="hold"``) or raises (``"raise"``)."""

    name = "land_then_meddle"

    def __init__(self, mode: str) -> None:
        super().__init__()
        self.mode = mode
        self.meddled = 0

    def _step(self, inp: TaskInputs) -> TaskOutputs:
        if self.phase == "start":
            self.phase = "landing"
            return TaskOutputs(land=True)
        if inp.state is SupervisorState.LANDING:
            self.meddled += 1
            if self.mode == "raise":
                raise ValueError("task broke while landing")
            return TaskOutputs(trajectory=HoldSpec())
        return NOTHING


@pytest.mark.parametrize("mode", ["hold", "raise"])
def test_a_task_cannot_stop_a_landing(mode: str) -> None:
    tasks: list[_LandThenMeddle] = []

    def factory(p: TaskParams, ctx: TaskContext) -> Task:
        tasks.append(_LandThenMeddle(mode))
        return tasks[-1]

    async def body() -> None:
        async with LockstepRig(lab_rig_config(3, with_load=False, wall_limit_s=60.0)) as rig:
            rig.rt.loop.tasks.register("land_then_meddle", "test", TaskParams, factory)
            await rig.take_off(1.0)
            out = await rig.call(ca.StartTask("land_then_meddle", {}))
            assert out.ok, out
            landed = await rig.run_until(lambda s: s.supervisor.state in (SupervisorState.LANDED,
                                                                        SupervisorState.READY), 20.0)
            s = rig.snap()
            assert tasks and tasks[0].meddled >= 1  # it did try
            assert landed, s.supervisor
            assert s.task.status != "running", s.task
            assert any("refused" in e or "broke" in e for e in s.task.events) or "refused" in s.task.result \
                or "broke" in s.task.result, s.task
            await rig.run_until(lambda s: False, 1.5)  # touchdown is declared a few cm up: let it settle
            truth = rig.truth()
            assert truth is not None and truth.on_ground and not truth.crashed

    asyncio.run(asyncio.wait_for(body(), 90.0))
