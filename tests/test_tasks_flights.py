"""The success paths of ``takeoff_hover_land`` and ``flight_test_11_1`` (the §11.1 flight test), flown as tasks by
the real ground-station runtime against the fake vehicle in lockstep (groundstation/lockstep_harness.py, the lab
without the load), seeded, with the thesis's §11.1 gains (the settings' defaults: kb 0.5, k_I (1.5, 1.5, 2)).

The thrust model's hover mass is not set: it defaults to the vehicle profile's carried mass (m_q + m_l with the
arm fitted), which is what the fake vehicle learned MOT_THST_HOVER with, so the take-off does not overshoot.
The same take-off with the former fixed default (1.442 kg, m_q alone) is flown too, to show the difference.
"""

from __future__ import annotations

import asyncio
import math

from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_disturbances, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState

ALT_M = 1.0
HOVER_S = 8.0
# stated bounds; measured (seed 3, 2026-12-25, the fake's boot MOT_THST_HOVER on its true rotors): peak 3.0 cm over
# the hover height, hover RMS 28.5 mm; with the former 1.442 kg hover mass the same take-off peaks 82 cm over it and
# the hover RMS is 123 mm (the thrust 20 % high until k_I integrates the difference)
TAKEOFF_OVERSHOOT_MAX_M = 0.05  # the CoM never climbs more than 5 cm over the hover height
HOVER_RMS_MAX_M = 0.03  # RMS of |p - p*| while hovering (turbulence and gusts on)

# §11.1, per leg (30 s each; the moves between the points are min-jerk over 6 s): stated RMS bounds of |p - p*|
# over the whole leg and over its last third (steady). Measured (seed 5, lab disturbances at 2 m): RMS 49.8, 26.0,
# 30.8, 35.6, 25.3 mm, steady 30.3, 31.7, 31.5, 22.3, 20.1 mm (the first leg carries the end of the 2 m climb).
LEG_NAMES = ("hover (0,0,2)", "to (0,1,2)", "to (1,-1,2)", "circle c (0.6,-0.3,2) r 1", "home (0,0,2)")
LEG_RMS_MAX_M = (0.07, 0.045, 0.05, 0.055, 0.045)
LEG_STEADY_RMS_MAX_M = 0.045


def _err(s: Snapshot) -> float | None:
    if s.com is None or s.reference is None:
        return None
    return math.dist(s.com.p_m, s.reference.p_m)


async def _landed_and_disarmed(rig: LockstepRig) -> None:
    assert await rig.run_until(lambda s: s.supervisor.state is SupervisorState.READY, 10.0), rig.snap().supervisor
    await rig.run_until(lambda s: False, 1.0)
    truth = rig.truth()
    s = rig.snap()
    assert truth is not None and truth.on_ground and not truth.crashed
    assert not s.link.armed and s.supervisor.state is SupervisorState.READY


def _takeoff_hover_land(hover_mass_kg: float | None) -> dict[str, float]:
    """One takeoff_hover_land (seed 3, lab disturbances); returns the measured figures."""
    peak = [-math.inf]
    hover_err: list[float] = []
    extra = {} if hover_mass_kg is None else {"link": {"thrust": {"hover_mass_kg": hover_mass_kg}}}

    def watch(s: Snapshot) -> None:
        if s.com is None or s.task.name != "takeoff_hover_land":
            return
        if s.task.phase in ("takeoff", "fly"):
            peak[0] = max(peak[0], s.com.p_m[2])
        e = _err(s)
        if s.task.phase == "fly" and s.trajectory.t_s > 1.0 and e is not None:
            hover_err.append(e)

    async def body() -> dict[str, float]:
        cfg = lab_rig_config(3, lab_disturbances(), with_load=False, settings_extra=extra, wall_limit_s=60.0)
        async with LockstepRig(cfg) as rig:
            await rig.arm()
            settings_mass = rig.settings.link.thrust.hover_mass_kg
            out = await rig.call(ca.StartTask("takeoff_hover_land", {"altitude_m": ALT_M, "hover_s": HOVER_S}))
            assert out.ok, out
            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 60.0,
                                       on_snapshot=watch)
            s = rig.snap()
            assert done and s.task.status == "succeeded" and s.task.result == "landed and disarmed", s.task
            assert s.task.progress == 1.0
            await _landed_and_disarmed(rig)
            assert settings_mass is not None
            return {"overshoot_m": peak[0] - ALT_M, "hover_rms_m": math.sqrt(sum(e * e for e in hover_err)
                                                                              / len(hover_err)),
                    "hover_n": float(len(hover_err)), "hover_mass_kg": settings_mass}

    return asyncio.run(asyncio.wait_for(body(), 90.0))


def test_takeoff_hover_land_succeeds_without_overshoot_with_the_derived_hover_mass() -> None:
    derived = _takeoff_hover_land(None)
    print("takeoff_hover_land, derived hover mass:", derived)
    assert derived["hover_mass_kg"] == 1.442 + 0.290  # m_q + m_l: the arm is fitted in the lab
    assert derived["hover_n"] > 0.9 * (HOVER_S - 1.0) * 50.0  # the hover was flown (50 Hz loop)
    assert derived["overshoot_m"] < TAKEOFF_OVERSHOOT_MAX_M, derived
    assert derived["hover_rms_m"] < HOVER_RMS_MAX_M, derived
    # the former default (m_q alone, the arm left out): the take-off thrust is 20 % too high and overshoots
    old = _takeoff_hover_land(1.442)
    print("takeoff_hover_land, hover mass 1.442 kg:", old)
    assert old["overshoot_m"] > 2.0 * max(derived["overshoot_m"], 0.02), (old, derived)


def test_flight_test_11_1_task_flies_the_five_legs_within_the_stated_rms_and_lands() -> None:
    leg_s = 30.0
    errs: list[list[float]] = [[] for _ in LEG_NAMES]
    t_leg: list[list[float]] = [[] for _ in LEG_NAMES]
    phases: list[str] = []

    def watch(s: Snapshot) -> None:
        if not phases or phases[-1] != s.task.phase:
            phases.append(s.task.phase)
        e = _err(s)
        if s.task.phase != "fly" or e is None:
            return
        t = s.trajectory.t_s
        k = int(t // leg_s)
        if 0 <= k < len(LEG_NAMES):
            errs[k].append(e)
            t_leg[k].append(t - k * leg_s)

    async def body() -> None:
        async with LockstepRig(lab_rig_config(5, lab_disturbances(), with_load=False, wall_limit_s=120.0)) as rig:
            await rig.arm()
            out = await rig.call(ca.StartTask("flight_test_11_1", {"leg_s": leg_s}))
            assert out.ok, out
            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 200.0,
                                       on_snapshot=watch)
            s = rig.snap()
            assert done and s.task.status == "succeeded" and s.task.result == "landed and disarmed", s.task
            await _landed_and_disarmed(rig)

    asyncio.run(asyncio.wait_for(body(), 150.0))
    assert [ph for ph in phases if ph] == ["takeoff", "fly", "land"], phases
    report = []
    for k, name in enumerate(LEG_NAMES):
        e, t = errs[k], t_leg[k]
        assert len(e) > 0.9 * leg_s * 50.0, (name, len(e))  # every leg flown for its 30 s (50 Hz loop)
        rms = math.sqrt(sum(x * x for x in e) / len(e))
        tail = [x for x, tt in zip(e, t, strict=True) if tt >= 2.0 * leg_s / 3.0]
        steady = math.sqrt(sum(x * x for x in tail) / len(tail))
        report.append((name, round(rms, 4), round(steady, 4), round(max(e), 4)))
    print("§11.1 task legs (name, rms, steady rms, max) [m]:", report)
    for (name, rms, steady, _), bound in zip(report, LEG_RMS_MAX_M, strict=True):
        assert rms < bound, (name, rms, bound)
        assert steady < LEG_STEADY_RMS_MAX_M, (name, steady)
