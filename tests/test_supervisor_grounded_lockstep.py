"""'flying' but on the ground, end to end: the real runtime flying the fake vehicle in lockstep
(groundstation/lockstep_harness.py, the lab) is sent down to a reference 5 cm below its take-off height (the
operator's mistake, or a task's): it settles on the ground while the supervisor still says flying. The snapshot
reports it (``SupervisorView.grounded``, the reason, a warning event) and clears it when the vehicle climbs back.

A landing over the lab's table (0.40 m high) ends on it, not on the floor: the supervisor must see the touchdown
there too (still, pulled down, thrust well below hover) and disarm, not stay 'landing' with the rotors spinning."""

from __future__ import annotations

import asyncio
from dataclasses import replace

from controllers.trajectory import GotoSpec
from groundstation import commands_api as ca
from groundstation.lockstep_harness import TABLE_H_M, TABLE_XY_M, LockstepRig, lab_rig_config
from groundstation.snapshot import SupervisorState


async def _airborne(rig: LockstepRig, altitude_m: float) -> None:
    """Arm, take off to ``altitude_m`` at 0.5 m/s, and fly until 4 s into the climb."""
    await rig.arm()
    assert (await rig.call(ca.Takeoff(altitude_m, 0.5))).ok
    assert await rig.run_until(lambda s: s.trajectory.t_s > 4.0, 10.0)


def test_vehicle_sunk_onto_the_ground_mid_flight_is_reported_grounded() -> None:
    async def body() -> None:
        async with LockstepRig(lab_rig_config(7, with_load=False, wall_limit_s=60.0)) as rig:
            await _airborne(rig, 0.8)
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


def test_a_landing_over_the_table_touches_down_on_it_and_disarms() -> None:
    async def body() -> None:
        async with LockstepRig(lab_rig_config(7, with_load=False, wall_limit_s=60.0)) as rig:
            await _airborne(rig, 1.0)
            out = await rig.call(ca.FlyTrajectory(GotoSpec((TABLE_XY_M[0], TABLE_XY_M[1], 1.0), speed_m_s=0.4)))
            assert out.ok, out
            assert await rig.run_until(lambda s: s.trajectory.t_s > s.trajectory.duration_s + 1.0, 15.0)
            assert (await rig.call(ca.Land())).ok
            t_land = rig.snap().t_s
            assert await rig.run_until(lambda s: s.supervisor.state is not SupervisorState.LANDING, 20.0), \
                rig.snap().supervisor
            s = rig.snap()
            assert "touched down on a surface" in s.supervisor.reason or not s.link.armed, s.supervisor
            assert any("touched down on a surface" in e.text for e in s.events), s.events[-6:]
            assert await rig.run_until(lambda s: not s.link.armed, 5.0)  # the vehicle confirmed the disarm
            truth = rig.truth()
            assert truth is not None and truth.on_ground and not truth.crashed
            assert s.com is not None and abs(s.com.p_m[0] - TABLE_XY_M[0]) < 0.1
            assert s.com.p_m[2] > TABLE_H_M  # on the table, not beside it on the floor
            assert s.t_s - t_land < 12.0  # 0.9 m down at 0.3 m/s, then the detector's hold
            assert not any("holding still on its reference" in e.text for e in s.events)  # a normal landing

    asyncio.run(asyncio.wait_for(body(), 90.0))


def test_a_vehicle_that_took_off_from_the_table_lands_on_the_floor_beside_it() -> None:
    """Armed on the table (the take-off height is the table's), flown off it and landed: the landing continues past
    the take-off height down to the floor (``safety.ground_z_m``). Before, its reference stopped 5 cm below the
    take-off height and the vehicle hovered there, 'landing', for ever."""
    async def body() -> None:
        cfg = lab_rig_config(7, with_load=False, wall_limit_s=60.0)
        # the CoM on the floor rests ~0.1 m up: start it just above the table's top, it settles on the table
        cfg = replace(cfg, physics=replace(cfg.physics, initial_xy_enu_m=TABLE_XY_M, initial_height_m=TABLE_H_M + 0.15))
        async with LockstepRig(cfg) as rig:
            assert await rig.run_until(lambda s: s.supervisor.state is SupervisorState.READY, 10.0)
            await rig.run_until(lambda s: False, 1.0)  # settle on the table
            truth = rig.truth()
            assert truth is not None and truth.on_ground and truth.p_enu_m[2] > TABLE_H_M
            await _airborne(rig, 1.2)
            assert rig.rt.loop._sup.ground_z_m > TABLE_H_M  # noqa: SLF001  (the take-off height: the table's)
            out = await rig.call(ca.FlyTrajectory(GotoSpec((0.0, 0.0, 1.2), speed_m_s=0.4)))  # off the table
            assert out.ok, out
            assert await rig.run_until(lambda s: s.trajectory.t_s > s.trajectory.duration_s + 1.0, 15.0)
            assert (await rig.call(ca.Land())).ok
            assert await rig.run_until(lambda s: s.supervisor.state is not SupervisorState.LANDING, 20.0), \
                (rig.snap().supervisor, rig.snap().com)
            # the touchdown is declared at the floor (CoM at rest 0.154 m), not in the air at the table's height
            truth = rig.truth()
            assert truth is not None and truth.p_enu_m[2] < 0.18, (truth, rig.snap().supervisor)
            assert await rig.run_until(lambda s: not s.link.armed, 5.0)
            s, truth = rig.snap(), rig.truth()
            assert truth is not None and truth.on_ground and not truth.crashed
            assert s.com is not None and s.com.p_m[2] < 0.2 and abs(s.com.p_m[0]) < 0.1  # on the floor, not the table
            assert not any("holding still on its reference" in e.text for e in s.events)  # (the legs' joint included)

    asyncio.run(asyncio.wait_for(body(), 90.0))
