"""Gains and variant changed in flight (docs/runtime.md §Supervisor): the real runtime flying the fake vehicle in
lockstep (groundstation/lockstep_harness.py, the lab) with the lab disturbances (battery sag, thrust-model
mismatch, wind), so the integral delta-hat [5.1.10] carries a real hover correction. The gains are ramped to
(docs/runtime.md §Gains) and every step's controller starts from the old delta-hat (clipped to its box): the vehicle
keeps hovering across the change, with no altitude drop. The law itself (bounded <-> PD) is not switched in flight."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

from controllers.types import ControllerVariant
from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_disturbances, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState

ALT_M = 0.9


def test_gain_and_variant_change_in_flight_keeps_hovering() -> None:
    errs: list[float] = []

    def track(s: Snapshot) -> None:
        if s.com is not None and s.reference is not None:
            errs.append(math.dist(s.com.p_m, s.reference.p_m))

    async def body() -> None:
        async with LockstepRig(lab_rig_config(4, lab_disturbances(), with_load=False,
                                              wall_limit_s=90.0)) as rig:
            await rig.take_off(ALT_M)
            await rig.run_until(lambda s: False, 6.0)  # hover: delta-hat learns the hover correction
            s0 = rig.snap()
            assert s0.control is not None and s0.supervisor.state is SupervisorState.FLYING
            dh0 = s0.control.delta_hat_m_s2
            assert max(abs(c) for c in dh0) > 0.05, dh0  # a real correction to carry over
            # an invalid change in flight: 422-style refusal naming the condition, the controller unchanged
            bad = await rig.call(ca.SetGains(replace(s0.gains, kb=5.0)))
            assert bad.status is ca.OutcomeStatus.INVALID and "4.2.36" in bad.detail
            assert rig.snap().gains == s0.gains
            # the law cannot be switched in flight (409: land first; docs/runtime.md §Gains)
            new_gains = replace(s0.gains, kb=1.2, k_i=(2.0, 2.0, 2.5))
            out = await rig.call(ca.SetGains(new_gains, replace(s0.controller, variant=ControllerVariant.PD)))
            assert out.status is ca.OutcomeStatus.REFUSED and "land first" in out.detail, out
            # a valid change of gains, in flight: ramped to (gain_change.ramp_s = 2 s), then watched
            out = await rig.call(ca.SetGains(new_gains, s0.controller))
            assert out.ok and "ramping" in out.detail, out
            errs.clear()
            await rig.run_until(lambda s: False, 0.1)
            s2 = rig.snap()
            assert s2.control is not None
            assert s0.gains.kb < s2.gains.kb < 1.2, s2.gains.kb  # part of the way
            # delta-hat carried over (one tick of integration later), not restarted from zero
            assert math.dist(s2.control.delta_hat_m_s2, dh0) < 0.05, (s2.control.delta_hat_m_s2, dh0)
            await rig.run_until(lambda s: False, 6.0, on_snapshot=track)
            s3 = rig.snap()
            assert s3.gains == new_gains
            assert s3.supervisor.state is SupervisorState.FLYING and s3.supervisor.failsafe.value == "none"
            assert errs and max(errs) < 0.10, max(errs)  # still hovering at the reference (no drop, no drift)
            assert s3.com is not None and abs(s3.com.p_m[2] - ALT_M) < 0.06
            # back to the bounded law with a delta-hat box smaller than delta-hat: clipped into the new box
            small = replace(s0.gains, delta_max_m_s2=(0.02, 0.02, 0.02))
            out = await rig.call(ca.SetGains(small, s0.controller))
            assert out.ok, out
            await rig.run_until(lambda s: False, 2.5)  # the ramp's end
            assert rig.snap().gains == small
            dh = rig.snap().control.delta_hat_m_s2  # type: ignore[union-attr]
            assert all(abs(c) <= 0.02 + 1e-12 for c in dh), dh

    asyncio.run(body())
