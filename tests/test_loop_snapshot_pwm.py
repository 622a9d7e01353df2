"""The published snapshot shows the RC override sent in *its* tick (``link.last_pwm_us``), not the previous
tick's: the loop reads the link status again after the send (groundstation/loop.py ``_tick``).

Lockstep rig (the real runtime, MAVLink link and RC backend flying the fake vehicle): while hovering, every
snapshot's PWM must be the encoding of that snapshot's own command, and the PWM must actually vary between
ticks (otherwise a one-tick lag could not show).
"""

from __future__ import annotations

import asyncio

from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState


def test_snapshot_pwm_is_this_ticks_command() -> None:
    pairs: list[tuple[tuple[int, ...], tuple[int, ...]]] = []

    async def main() -> None:
        async with LockstepRig(lab_rig_config(seed=2, wall_limit_s=60.0)) as rig:
            await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s=15.0)
            await rig.call(ca.Arm())
            await rig.call(ca.Takeoff(1.0, 0.5))
            rig.release()
            await rig.run_until(lambda s: s.t_s > 4.0, max_sim_s=10.0)
            link = rig.gate.inner

            def record(s: Snapshot) -> None:
                if s.command is not None and s.supervisor.state is SupervisorState.FLYING and link.last_rc:
                    pairs.append((s.link.last_pwm_us, link.last_rc.pwm_us))

            rig.on_snapshot = record
            await rig.run_until(lambda s: s.t_s > 6.0, max_sim_s=10.0)

    asyncio.run(main())
    assert len(pairs) > 50
    assert all(shown == sent for shown, sent in pairs), [p for p in pairs if p[0] != p[1]][:3]
    assert len({sent for _, sent in pairs}) > 10  # the command changes from tick to tick
