"""A 1 m take-off on the fake vehicle with ArduCopter SITL's lift-off (tests/test_sim_liftoff.py: the 2 s arming
delay, the spool, the ground contact that pins the vehicle and releases it at ~1.2 m/s), both backends, through
the real runtime in lockstep (issue 14's take-off overshoot <= 5 cm; docs/runtime.md §Late lift-off).

Also with SITL's thrust model error: MOT_THST_HOVER set 9.6 % above the vehicle's real hover (SITL: 0.39 against
0.356), so the station's thrust is ~13 % strong once airborne.

Before (the climb re-planned from rest at 0.2 m/s peak when the vehicle left the band): the vehicle released at
1.2 m/s ran through its slow plan and overshot 12.8 cm, then oscillated (0.70-1.13 m). Now (``ControlLoop.
_check_liftoff``): braked from the release speed (``controllers.trajectory.Brake``), the rest climbed slowly,
delta-hat z seeded from the acceleration the thrust model does not explain once braked. Measured (no
disturbances, seed 3, the station's CoM estimate): 1.5 / 2.0 cm (RC / attitude target); with the thrust model
error 1.4 / 1.3 cm (38 cm braking without the seed). Thrust steps 0.06-0.09 m g per tick.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import pytest

from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_rig_config
from groundstation.loop import LIFTOFF_FAST_M_S
from groundstation.sim.config import SITL_GROUND_RELEASE_M_S
from groundstation.sim.vehicle import boot_params
from groundstation.snapshot import Snapshot

ALT_M = 1.0
OVERSHOOT_MAX_M = 0.05  # issue 14's target
THRUST_STEP_MAX = 0.15  # largest change of the commanded thrust between two 50 Hz ticks, in units of m g


def _takeoff(backend: str, hover_error: float = 1.0) -> dict[str, float]:
    peak = [-math.inf]
    thrust: list[float] = []
    mg = [math.nan]

    def watch(s: Snapshot) -> None:
        if s.com is not None:
            peak[0] = max(peak[0], s.com.p_m[2])
        if s.command is not None:
            thrust.append(s.command.thrust_N)
        mg[0] = s.m_total_kg * 9.81

    async def body() -> dict[str, float]:
        cfg = lab_rig_config(3, None, with_load=False, settings_extra={"link": {"backend": backend}},
                             wall_limit_s=90.0)
        cfg = replace(cfg, physics=replace(cfg.physics, ground_release_m_s=SITL_GROUND_RELEASE_M_S),  # SITL's contact
                      sim_params=cfg.sim_params + (("SIM_TKOFF_SPOOL", 1.0),))  # ArduCopter's arming delay, spool
        if hover_error != 1.0:
            hover = dict(boot_params(cfg.physics))["MOT_THST_HOVER"]
            cfg = replace(cfg, sim_params=cfg.sim_params + (("MOT_THST_HOVER", round(hover * hover_error, 4)),))
        async with LockstepRig(cfg) as rig:
            await rig.arm()
            await rig.run_until(lambda s: False, 1.0)  # the station's take-off ~1 s after arming (as on SITL)
            out = await rig.call(ca.Takeoff(ALT_M))
            assert out.ok, out
            await rig.run_until(lambda s: False, 12.0, on_snapshot=watch)
            texts = [e.text for e in rig.snap().events]
        lift = [t for t in texts if t.startswith("lift-off")]
        assert len(lift) == 1, texts
        seeded = any(t.startswith("after the lift-off") for t in texts)
        speed = float(lift[0].split(" at ")[1].split(" m/s")[0])
        steps = [abs(b - a) for a, b in zip(thrust, thrust[1:], strict=False)]
        return {"overshoot_m": peak[0] - ALT_M, "liftoff_m_s": speed, "thrust_step": max(steps) / mg[0],
                "seeded": float(seeded)}

    return asyncio.run(asyncio.wait_for(body(), 120.0))


@pytest.mark.parametrize("backend", ["rc_override", "attitude_target"])
def test_takeoff_released_at_sitl_speed_overshoots_at_most_5_cm(backend: str) -> None:
    r = _takeoff(backend)
    print(backend, r)
    # it was SITL's release that the station planned from: a fast one (the vehicle leaves the ground at ~1.2 m/s; the
    # station's estimate when it sees the lift-off lags: 0.84 m/s with the boot MOT_THST_HOVER on the true rotors, the
    # thrust then ~2 % less strong than before; faster than LIFTOFF_FAST_M_S is what the take-off brakes from)
    assert r["liftoff_m_s"] > LIFTOFF_FAST_M_S, r
    assert r["overshoot_m"] <= OVERSHOOT_MAX_M, r
    assert r["thrust_step"] < THRUST_STEP_MAX, r


@pytest.mark.parametrize("backend", ["rc_override", "attitude_target"])
def test_takeoff_with_sitls_thrust_model_error_overshoots_at_most_5_cm(backend: str) -> None:
    r = _takeoff(backend, hover_error=0.39 / 0.356)
    print(backend, r)
    assert r["liftoff_m_s"] > 0.3 and r["seeded"], r  # the integral was seeded from the free-flight acceleration
    assert r["overshoot_m"] <= OVERSHOOT_MAX_M, r
    assert r["thrust_step"] < THRUST_STEP_MAX, r
