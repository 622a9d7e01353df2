"""'flying' but on the ground, end to end: the real runtime flying the fake vehicle in lockstep
(groundstation/lockstep_harness.py, the lab) is sent down to a reference 5 cm below its take-off height (the
operator's mistake, or a task's): it settles on the ground while the supervisor still says flying. The snapshot
reports it (``SupervisorView.grounded``, the reason, a warning event) and clears it when the vehicle climbs back."""

from __future__ import annotations

import asyncio

from controllers.trajectory import GotoSpec
from groundstation import commands_api as ca
from groundstation.lockstep_harness import LockstepRig, lab_rig_config
from groundstation.snapshot import SupervisorState


def test_vehicle_sunk_onto_the_ground_mid_flight_is_reported_grounded() -> None:
    async def body() -> None:
        async with LockstepRig(lab_rig_config(7, with_load=False, wall_limit_s=60.0)) as rig:
            await rig.arm()
            assert (await rig.call(ca.Takeoff(0.8, 0.5))).ok
            assert await rig.run_until(lambda s: s.trajectory.t_s > 4.0, 10.0)
            s = rig.snap()
            assert s.supervisor.state is SupervisorState.FLYING and not s.supervisor.grounded
            assert s.com is not None
            ground_z = rig.rt.loop._sup.ground_z_m  # noqa: SLF001  (the CoM height at arming)
            out = await rig.call(ca.FlyTrajectory(GotoSpec((s.com.p_m[0], s.com.p_m[1], ground_z - 0.05),
                                                           speed_m_s=0.4)))
            assert out.ok, out
            assert await rig.run_until(lambda s: s.supervisor.grounded, 10.0), rig.snap().supervisor
            s = rig.snap()
            truth = rig.truth()
            assert truth is not None and truth.on_ground and not truth.crashed  # really on the ground
            assert s.supervisor.state is SupervisorState.FLYING and s.link.armed
            assert "on the ground while flying" in s.supervisor.reason
            assert any("on the ground while flying" in e.text for e in s.events), s.events[-5:]
            # back up: cleared
            out = await rig.call(ca.FlyTrajectory(GotoSpec((s.com.p_m[0], s.com.p_m[1], 0.8), speed_m_s=0.4)))
            assert out.ok, out
            assert await rig.run_until(lambda s: not s.supervisor.grounded, 5.0)
            assert await rig.run_until(lambda s: s.com is not None and s.com.p_m[2] > 0.7, 8.0)
            s = rig.snap()
            assert s.supervisor.state is SupervisorState.FLYING and not s.supervisor.grounded
            truth = rig.truth()
            assert truth is not None and not truth.on_ground

    asyncio.run(asyncio.wait_for(body(), 90.0))
