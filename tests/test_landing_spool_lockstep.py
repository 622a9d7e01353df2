"""Landing on the floor in the lab's turbulence (lockstep, the fake vehicle): the motors spool down on the ground.

Before the spool-down, 2 of 8 seeded landings were declared touched down while the vehicle floated still in
ground effect ~10 cm up at near-hover thrust; the disarm then dropped it (1.2 m/s at impact). Seeds 2 and 6 are
those two. Now the landing caps the thrust by a ramp from the first still, pressed-down contact, and ``landed``
waits for a low commanded thrust: the vehicle is on the floor when it is disarmed.
"""

from __future__ import annotations

import asyncio

import pytest

from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_disturbances, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState


@pytest.mark.parametrize("seed", [2, 6])
def test_floor_landing_in_turbulence_is_on_the_floor_at_the_disarm(seed: int) -> None:
    async def body() -> None:
        cfg = lab_rig_config(seed, lab_disturbances(), with_load=False, wall_limit_s=60.0)
        async with LockstepRig(cfg) as rig:
            await rig.take_off(1.0)
            await rig.run_until(lambda s: False, 2.0)
            out = await rig.call(ca.Land())
            assert out.ok, out
            down_m_s = [0.0]
            events: dict[str, None] = {}
            contact_t: list[float] = []  # sim time of the first ground contact (the fake's physics)

            def watch(s: Snapshot) -> None:
                tr = rig.truth()
                events.update(dict.fromkeys(e.text for e in s.events))
                if tr is not None and tr.p_enu_m[2] < 0.30:
                    down_m_s[0] = max(down_m_s[0], -tr.v_enu_m_s[2])
                if tr is not None and tr.on_ground and not contact_t:
                    contact_t.append(s.t_s)

            landed = await rig.run_until(lambda s: s.supervisor.state is not SupervisorState.LANDING, 30.0,
                                         on_snapshot=watch)
            assert landed and rig.snap().supervisor.state in (SupervisorState.LANDED, SupervisorState.READY)
            at_decision = rig.truth()
            assert at_decision is not None and contact_t
            # contact -> landed: 0.64 / 1.00 s (seeds 2 / 6); 1.94 / 2.40 s when the reference had to run 12 cm below
            # the CoM first (issue 14: touchdown -> disarmed <= 2 s on ArduCopter SITL)
            contact_to_landed_s = rig.snap().t_s - contact_t[0]
            assert contact_to_landed_s < 1.5, f"landed {contact_to_landed_s:.2f} s after the ground contact"
            await rig.run_until(lambda s: False, 2.0, on_snapshot=watch)
            rest = rig.truth()
            assert rest is not None and rest.on_ground and not rest.crashed and not rig.snap().link.armed
            drop_m = at_decision.p_enu_m[2] - rest.p_enu_m[2]
            assert drop_m < 0.01, f"declared landed {drop_m * 100:.1f} cm above the floor"
            assert down_m_s[0] < 0.5, f"{down_m_s[0]:.2f} m/s down near the floor"
            assert any("ground contact" in e for e in events), list(events)[-5:]
            print(f"\nseed {seed}: drop after the decision {drop_m * 100:.1f} cm, max down speed below 0.3 m "
                  f"{down_m_s[0]:.2f} m/s, contact -> landed {contact_to_landed_s:.2f} s")

    asyncio.run(asyncio.wait_for(body(), 120.0))
