"""Tasks flown by the real ground-station runtime against the fake vehicle in lockstep (tests/tasks_harness.py),
seeded, with the lab disturbances on (ground-effect thrust gain and turbulence, wind and gusts, battery sag,
thrust-model mismatch).

Backend: RC override in ACRO (the thesis's), arm joint on RC6 and gripper on RC7 through the link's PWM
calibration; the harness runs ArduCopter's rate loop only (ACRO_OPTIONS bit 1) and ky = 1 (see the harness).
"""

from __future__ import annotations

import asyncio
import math

from tasks_harness import LOAD_M, Rig, dist, lab_disturbances

from groundstation import commands_api as ca
from groundstation.snapshot import Snapshot, SupervisorState


async def _armed(rig: Rig) -> None:
    await rig.until_ready()
    assert (await rig.call(ca.Arm())).ok


def test_failed_grasp_is_retried_then_aborted_safely_with_pauses_reported() -> None:
    seen_paused: list[str] = []
    phases: list[str] = []

    def watch(s: Snapshot) -> None:
        if s.task.paused and s.task.pause_reason:
            seen_paused.append(s.task.pause_reason)
        if not phases or phases[-1] != s.task.phase:
            phases.append(s.task.phase)

    async def body() -> None:
        async with Rig(seed=1, disturbances=lab_disturbances(), wall_limit_s=100.0) as rig:
            await _armed(rig)
            home = rig.snap().com
            assert home is not None
            # the gripper closes 6 cm above the load's centre: the task's own tolerance accepts that, the
            # gripper (4 cm, groundstation.sim) cannot hold it, so every grasp really fails
            out = await rig.call(ca.StartTask("pick_and_place", {"max_grasp_attempts": 3, "grasp_above_m": 0.05,
                                                                 "grasp_tol_m": 0.05, "confirm_s": 2.0}))
            assert out.ok, out
            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 120.0,
                                       on_snapshot=watch)
            assert done, rig.snap().task
            s = rig.snap()
            assert s.task.status == "failed" and "grasp failed 3 times" in s.task.result, s.task
            ev = "\n".join(s.task.events)
            assert ev.count("closing the gripper") == 3 and ev.count("grasp attempt") == 2, ev
            assert "giving up" in ev and "landed safely at home" in ev
            # the descent paused (error outside the shrinking threshold) and said so, and it never aborted on it
            assert seen_paused and all("descent paused" in r for r in seen_paused), seen_paused[:3]
            assert phases.count("descend_pick") == 3
            # safe end: on the ground at home, disarmed, not crashed, the model without a load
            await rig.run_until(lambda s: s.supervisor.state is SupervisorState.READY, 10.0)
            await rig.run_until(lambda s: False, 1.5)  # the supervisor disarms a few cm up: let it settle
            s = rig.snap()
            truth = rig.truth()
            assert truth is not None and not truth.crashed and truth.on_ground
            assert s.supervisor.state is SupervisorState.READY and not s.link.armed
            assert math.hypot(truth.p_enu_m[0] - home.p_m[0], truth.p_enu_m[1] - home.p_m[1]) < 0.15
            assert s.manipulator.m_load_kg == 0.0 and not s.manipulator.gripper_closed
            assert dist(rig.load_position(), LOAD_M) < 0.01  # the load was never carried off

    asyncio.run(asyncio.wait_for(body(), 150.0))


def test_abort_mid_task_hovers_then_lands_safely() -> None:
    async def body() -> None:
        async with Rig(seed=2, disturbances=lab_disturbances(), with_load=False, wall_limit_s=60.0) as rig:
            await _armed(rig)
            assert (await rig.call(ca.StartTask("takeoff_hover_land", {"altitude_m": 1.0, "hover_s": 20.0}))).ok
            assert await rig.run_until(lambda s: s.task.phase == "fly", 20.0)
            await rig.run_until(lambda s: False, 2.0)
            s0 = rig.snap()
            assert s0.com is not None and abs(s0.com.p_m[2] - 1.0) < 0.1
            out = await rig.call(ca.AbortTask())
            assert out.ok and out.detail == "aborting", out
            t_abort = rig.snap().t_s
            # hovers in place during the abort hold (10 s), then lands by itself
            assert await rig.run_until(lambda s: s.supervisor.state is SupervisorState.LANDING, 15.0)
            s1 = rig.snap()
            assert s1.t_s - t_abort >= 9.9
            assert s1.com is not None and dist(s1.com.p_m, s0.com.p_m) < 0.15
            assert await rig.run_until(lambda s: s.task.status == "aborted", 20.0)
            await rig.run_until(lambda s: s.supervisor.state is SupervisorState.READY, 10.0)
            await rig.run_until(lambda s: False, 1.5)
            truth = rig.truth()
            assert truth is not None and truth.on_ground and not truth.crashed
            assert rig.snap().supervisor.state is SupervisorState.READY
            assert any("abort: landing" in e for e in rig.snap().task.events)

    asyncio.run(asyncio.wait_for(body(), 90.0))
