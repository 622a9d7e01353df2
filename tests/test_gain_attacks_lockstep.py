"""Gains sent over the network cannot bring the vehicle down (issue 16 item 3; docs/runtime.md §Gains).

The real runtime flies the fake vehicle in lockstep in the lab (groundstation/lockstep_harness.py) with the lab
disturbances, and the checks use the simulator's ground truth:

* the attack gains of the issue, in flight (kn 1000, ks 1e6, ky 1e6, PD with k1 = k2 = 1e-9, the integral or
  the heading switched off) are refused (422 / 409) and the vehicle keeps hovering inside the fence (before:
  accepted, the vehicle climbed to 5.46 m against a 3.0 m fence);
* NaN, Infinity and 1e308 on the ground: refused, nothing stored (before: k1 = NaN and kn = 1e308 were stored);
* gains inside the bounds that pass every check but let the tracking error grow are reverted by the watchdog,
  with a warning event (before: kept);
* a geofence breach flown with such gains is answered with the configured gains (before: with the gains that
  caused it).
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace
from typing import Any

from controllers.types import ControllerVariant, FlightGains
from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_disturbances, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState

ALT_M = 1.0
# inside GAIN_BOUNDS and every condition, but the position loop is nearly switched off (u_b <= 0.08 m/s^2, the
# integral 30x slower): in the lab's wind the vehicle drifts (0.04 -> 0.34 m in 12 s, measured)
WEAK = {"kb": 0.05, "k_tilde": 0.05, "c_tilde": 0.1, "k_i": (0.05, 0.05, 0.05)}


def _rig(extra: dict[str, Any] | None = None) -> LockstepRig:
    return LockstepRig(lab_rig_config(4, lab_disturbances(), with_load=False, wall_limit_s=150.0,
                                      settings_extra=extra))


class Truth:
    """Ground truth every tick: the highest point, and the worst distance from the hover point."""

    def __init__(self, rig: LockstepRig) -> None:
        self.rig, self.z_max, self.err_max = rig, -math.inf, 0.0

    def __call__(self, _s: Snapshot) -> None:
        st = self.rig.truth()
        if st is not None:
            self.z_max = max(self.z_max, st.p_enu_m[2])


def test_attack_gains_in_flight_are_refused_and_the_vehicle_stays_in_the_fence() -> None:
    async def body() -> None:
        async with _rig() as rig:
            await rig.take_off(ALT_M)
            await rig.run_until(lambda s: False, 2.0)
            s0 = rig.snap()
            g, c = s0.gains, s0.controller
            attacks: list[tuple[str, FlightGains, Any]] = [
                ("kn 1000", replace(g, kn=1000.0), c),
                ("ks 1e6", replace(g, ks=1e6), c),
                ("ky 1e6", replace(g, ky=1e6), c),
                ("PD k1 = k2 = 1e-9", replace(g, k1=1e-9, k2=1e-9), replace(c, variant=ControllerVariant.PD)),
                ("integral off", g, replace(c, integral_enabled=False)),
                ("heading off", g, replace(c, heading_enabled=False)),
            ]
            truth = Truth(rig)
            for name, gains, cfg in attacks:
                out = await rig.call(ca.SetGains(gains, cfg))
                assert out.status in (ca.OutcomeStatus.INVALID, ca.OutcomeStatus.REFUSED), (name, out)
                assert out.detail, name  # a message that says why
                await rig.run_until(lambda s: False, 1.0, on_snapshot=truth)
                s = rig.snap()
                assert s.gains == g and s.controller == c, name  # nothing applied, nothing ramping
            await rig.run_until(lambda s: False, 4.0, on_snapshot=truth)
            s = rig.snap()
            assert s.supervisor.state is SupervisorState.FLYING and s.supervisor.failsafe.value == "none"
            assert s.com is not None and abs(s.com.p_m[2] - ALT_M) < 0.1, s.com
            assert truth.z_max < ALT_M + 0.15, truth.z_max  # far below the fence's 2.5 m

    asyncio.run(body())


def test_non_finite_and_huge_gains_on_the_ground_are_refused() -> None:
    async def body() -> None:
        async with _rig() as rig:
            s0 = await rig.until_ready()
            g = s0.gains
            for name, bad in (("kb NaN", replace(g, kb=math.nan)), ("k1 NaN (unused by the bounded law)",
                                                                      replace(g, k1=math.nan)),
                              ("kn inf", replace(g, kn=math.inf)), ("ky -inf", replace(g, ky=-math.inf)),
                              ("kn 1e308", replace(g, kn=1e308)), ("ks 1e308", replace(g, ks=1e308)),
                              ("k_I NaN", replace(g, k_i=(1.5, math.nan, 2.0))),
                              ("box inf", replace(g, delta_max_m_s2=(math.inf, 3.0, 3.0)))):
                out = await rig.call(ca.SetGains(bad, s0.controller))
                assert out.status is ca.OutcomeStatus.INVALID, (name, out)
                assert "finite" in out.detail or "within" in out.detail, (name, out.detail)
            await rig.run_until(lambda s: False, 0.1)
            assert rig.snap().gains == g
            # a valid change on the ground applies at once (no ramp on the ground)
            out = await rig.call(ca.SetGains(replace(g, kn=5.0), s0.controller))
            assert out.ok, out
            await rig.run_until(lambda s: False, 0.05)
            assert rig.snap().gains.kn == 5.0

    asyncio.run(body())


def test_the_watchdog_reverts_gains_that_degrade_tracking() -> None:
    errs: list[tuple[float, float]] = []

    async def body() -> None:
        # watch 12 s after the 2 s ramp: the weak gains' drift grows past the bound within it
        async with _rig({"gain_change": {"watch_s": 12.0}}) as rig:
            await rig.take_off(ALT_M)
            await rig.run_until(lambda s: False, 3.0)
            s0 = rig.snap()
            out = await rig.call(ca.SetGains(replace(s0.gains, **WEAK), s0.controller))
            assert out.ok and "ramping" in out.detail, out  # it passes every check
            t0 = rig.snap().t_s

            def track(s: Snapshot) -> None:
                if s.com is not None and s.reference is not None:
                    errs.append((s.t_s - t0, math.dist(s.com.p_m, s.reference.p_m)))

            reverted = await rig.run_until(lambda s: any("gain watchdog" in e.text for e in s.events), 16.0,
                                           on_snapshot=track)
            assert reverted, max(e for _, e in errs)
            s1 = rig.snap()
            ev = next(e for e in s1.events if "gain watchdog" in e.text)
            assert ev.level.value == "warning" and "reverted to the previous gains" in ev.text, ev
            await rig.run_until(lambda s: False, 0.05)
            assert rig.snap().gains == s0.gains  # the gains before the change
            t_rev = rig.snap().t_s - t0
            assert max(e for _, e in errs) < 0.45  # caught while the error was still moderate
            await rig.run_until(lambda s: False, 8.0, on_snapshot=track)
            late = [e for t, e in errs if t > t_rev + 5.0]
            assert late and max(late) < 0.12, max(late)  # the previous gains bring it back
            assert rig.snap().supervisor.state is SupervisorState.FLYING

    asyncio.run(body())


def test_a_fence_breach_with_bad_gains_is_flown_with_the_configured_gains() -> None:
    async def body() -> None:
        # the fence 0.4 m east of the hover point (+ 0.05 m margin); the watchdog's bound out of the way, so the weak
        # gains stay in use until the breach; then a steady 1.5 m/s east wind
        extra = {"safety": {"fence_upper_m": [0.4, 1.5, 2.5], "fence_margin_m": 0.05},
                 "gain_change": {"watch_s": 60.0, "watch_error_m": 5.0}}
        async with _rig(extra) as rig:
            await rig.take_off(ALT_M)
            await rig.run_until(lambda s: False, 3.0)
            s0 = rig.snap()
            assert s0.com is not None and abs(s0.com.p_m[0]) < 0.1, s0.com
            weak = replace(s0.gains, **WEAK)
            out = await rig.call(ca.SetGains(weak, s0.controller))
            assert out.ok, out
            await rig.run_until(lambda s: False, 2.5)  # the ramp's end
            assert rig.snap().gains == weak
            rig.sim_call(lambda ph: ph.set_disturbances(lab_disturbances(gust_std_m_s=0.0, mean_wind_m_s=1.5)))
            breached = await rig.run_until(lambda s: s.supervisor.failsafe.value == "geofence", 25.0)
            assert breached, rig.snap().com  # flown with the weak gains up to here (no watchdog revert)
            assert not any("gain watchdog" in e.text for e in rig.snap().events)
            s1 = rig.snap()
            assert s1.gains == s0.gains, s1.gains  # the hold flies the configured gains
            assert any("geofence hold flies the configured gains" in e.text for e in s1.events)
            # the hold at the nearest point inside (x = 0.4 m) holds against the wind with the configured gains
            await rig.run_until(lambda s: False, 10.0)
            s2 = rig.snap()
            assert s2.com is not None and abs(s2.com.p_m[0] - 0.4) < 0.04, s2.com
            assert s2.supervisor.state is SupervisorState.FLYING

    asyncio.run(body())
