"""Tasks flown by the real ground-station runtime against the fake vehicle in lockstep
(groundstation/lockstep_harness.py, the §11.2 lab), seeded, with the lab disturbances on (ground-effect thrust
gain and turbulence, wind and gusts, battery sag, thrust-model mismatch).

Backend: RC override in ACRO (the thesis's), arm joint on RC6 and gripper on RC7 through the link's PWM
calibration; ArduCopter's default ACRO and the thesis's §11.1 gains (kb 0.5, ky 5, k_I (1.5, 1.5, 2): the
settings' defaults).
"""

from __future__ import annotations

import asyncio
import math
from math import dist

from groundstation import commands_api as ca
from groundstation.lockstep_harness import (
    LOAD_HALF_M,
    LOAD_M,
    TARGET2_M,
    LockstepRig,
    lab_disturbances,
    lab_rig_config,
)
from groundstation.snapshot import Snapshot, SupervisorState

# A compact pick-and-place (transit 0.25 m above the targets, quicker steps): 20 seeded flights in one test
COMPACT = {"transit_height_m": 0.25, "speed_m_s": 0.6, "step_m": 0.06, "step_speed_m_s": 0.25, "settle_s": 0.3,
           "gripper_s": 0.4, "err_min_m": 0.02, "lift_m": 0.06}


def test_failed_grasp_is_retried_then_aborted_safely_with_pauses_reported() -> None:
    seen_paused: list[str] = []
    phases: list[str] = []
    events: dict[str, None] = {}  # every task event seen (the TaskView keeps only the last 20)

    def watch(s: Snapshot) -> None:
        events.update(dict.fromkeys(s.task.events))
        if s.task.paused and s.task.pause_reason:
            seen_paused.append(s.task.pause_reason)
        if not phases or phases[-1] != s.task.phase:
            phases.append(s.task.phase)

    async def body() -> None:
        cfg = lab_rig_config(1, lab_disturbances(), wall_limit_s=100.0)
        async with LockstepRig(cfg) as rig:
            await rig.arm()
            home = rig.snap().com
            assert home is not None
            # the gripper is told to close 8 cm above the load's centre (within 2 cm of that point): the
            # gripper (4 cm reach, groundstation.sim) cannot catch it there, so every grasp really fails
            out = await rig.call(ca.StartTask("pick_and_place", {"max_grasp_attempts": 3, "grasp_above_m": 0.08,
                                                                 "confirm_s": 2.0}))
            assert out.ok, out
            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 120.0,
                                       on_snapshot=watch)
            assert done, rig.snap().task
            s = rig.snap()
            assert s.task.status == "failed" and "grasp failed 3 times" in s.task.result, s.task
            ev = "\n".join(events)
            assert ev.count("closing the gripper") == 3 and ev.count("grasp attempt") == 2, ev
            assert "giving up" in ev and "landed safely at home" in ev
            # the descent paused (error outside the shrinking threshold) and said so, and it never aborted on it
            assert seen_paused and all("descent paused" in r or "release held" in r for r in seen_paused)
            assert any("descent paused" in r and "horizontal error" in r for r in seen_paused), seen_paused[:3]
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
        async with LockstepRig(lab_rig_config(2, lab_disturbances(), with_load=False, wall_limit_s=60.0)) as rig:
            await rig.arm()
            assert (await rig.call(ca.StartTask("takeoff_hover_land", {"altitude_m": 1.0, "hover_s": 20.0}))).ok
            assert await rig.run_until(lambda s: s.task.phase == "fly", 20.0)
            s0 = await rig.wait_sim(2.0)  # held there: the abort lands at this frame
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


def _pick_and_place(seed: int) -> dict:
    async def body() -> dict:
        async with LockstepRig(lab_rig_config(seed, lab_disturbances())) as rig:
            await rig.arm()
            assert (await rig.call(ca.StartTask("pick_and_place", COMPACT))).ok
            pauses: list[str] = []
            events: dict[str, None] = {}  # every task event seen (the TaskView keeps only the last 20)

            def watch(s: Snapshot) -> None:
                events.update(dict.fromkeys(s.task.events))
                if s.task.paused and (not pauses or pauses[-1] != s.task.pause_reason):
                    pauses.append(s.task.pause_reason)

            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 200.0,
                                       on_snapshot=watch)
            s = rig.snap()
            await rig.run_until(lambda s: False, 1.0)
            truth = rig.truth()
            assert truth is not None
            goal = (TARGET2_M[0], TARGET2_M[1], TARGET2_M[2] + LOAD_HALF_M[2])  # resting on target 2
            return {"seed": seed, "done": done, "status": s.task.status, "result": s.task.result,
                    "load_err_m": dist(rig.load_position(), goal), "t_sim_s": s.t_s, "events": list(events),
                    "pauses": pauses, "crashed": truth.crashed, "armed": rig.snap().link.armed}

    return asyncio.run(asyncio.wait_for(body(), 180.0))


def test_pick_and_place_succeeds_in_19_of_20_seeds_with_turbulence_and_gusts() -> None:
    """20 seeds, lab disturbances: >= 19 place the load within 3 cm of target 2 and land; none crashes; the
    descent pauses (and says so) when turbulence or a gust pushes the error out, and resumes."""
    runs = [_pick_and_place(seed) for seed in range(20)]
    ok = [r for r in runs if r["status"] == "succeeded" and r["load_err_m"] < 0.03]
    summary = [(r["seed"], r["status"], round(r["load_err_m"], 3), round(r["t_sim_s"], 1)) for r in runs]
    print("pick_and_place seeds:", summary)
    assert len(ok) >= 19, summary
    for r in runs:  # every run ends safely, success or not
        assert r["done"] and not r["crashed"] and not r["armed"], (r["seed"], r["result"])
        assert r["status"] in ("succeeded", "failed"), (r["seed"], r["result"])
    # pauses: reported in the TaskView while held, logged with the error and the threshold, then resumed
    paused_runs = [r for r in runs if r["pauses"]]
    assert len(paused_runs) >= 15, [len(r["pauses"]) for r in runs]
    descent_paused = [r for r in paused_runs if any(p.startswith("descent paused") for p in r["pauses"])]
    print("runs with a descent pause:", len(descent_paused))
    assert len(descent_paused) >= 10, [r["pauses"] for r in runs]
    for r in paused_runs:
        text = "\n".join(r["events"])
        assert all(p.startswith(("descent paused", "release held")) for p in r["pauses"]), r["pauses"]
        if not any(p.startswith("descent paused") for p in r["pauses"]):
            continue  # held only at the release (the descent stayed within its band)
        assert "descent paused" in text and "descent resumed" in text
        assert any("descent paused" in p and "horizontal error" in p and " > " in p for p in r["pauses"])
