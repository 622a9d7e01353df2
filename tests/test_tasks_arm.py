"""The ch. 8 manipulator controller flying: the arm joint torque-driven on the vehicle by [8.2.3]/[7.1.16]
(groundstation.sim.torque_arm, fed by the r̄*(t) built from the RC6 set-point) while the real ground station
flies the inspection circle in lockstep, facing the point, with gamma pointing the arm at it every tick.

Stated bound: |e_r| = |S(r̄*) r̄| <= 0.10 (about 5.7 degrees) throughout the circle, gusts and ground-effect
turbulence on; and the arm really points at the point (the angle between the arm and the line from the
joint to the point stays under 0.25 rad, mostly the heading lag)."""

from __future__ import annotations

import asyncio
import math

from controllers.com import arm_direction_b
from controllers.geometry import R_from_quat_wxyz
from groundstation import commands_api as ca
from groundstation.lockstep_harness import (
    TABLE_H_M,
    TABLE_XY_M,
    LockstepRig,
    lab_disturbances,
    lab_physics_config,
    lab_rig_config,
)
from groundstation.sim.physics import QuadArmPhysics
from groundstation.sim.torque_arm import TorqueArmPhysics
from groundstation.snapshot import Snapshot, SupervisorState

E_R_BOUND = 0.10
POINT = (TABLE_XY_M[0], TABLE_XY_M[1], TABLE_H_M)  # inspect the middle of the table


def test_ch8_arm_controller_tracks_while_the_vehicle_flies_the_inspection_circle() -> None:
    phys = TorqueArmPhysics(QuadArmPhysics(lab_physics_config(lab_disturbances(), with_load=False), seed=4))
    pointing_err: list[float] = []
    gammas: list[float] = []

    async def body() -> None:
        async with LockstepRig(lab_rig_config(4, with_load=False), physics=phys) as rig:
            await rig.take_off(0.9)
            out = await rig.call(ca.StartTask("inspection_circle", {"point_m": list(POINT), "radius_m": 0.7,
                                                                    "height_m": 0.5, "omega_rad_s": 0.4}))
            assert out.ok, out

            def watch(s: Snapshot) -> None:
                phys.stats.recording = s.task.phase == "circle" and s.trajectory.t_s > 2.0
                if not phys.stats.recording:
                    return
                st = rig.truth()
                if st is None:
                    return
                R = R_from_quat_wxyz(st.q_wxyz)
                a_b = arm_direction_b(st.arm_angle_rad)
                a_w = [sum(R[i][j] * a_b[j] for j in range(3)) for i in range(3)]
                joint = [st.p_enu_m[i] - 0.01 * R[i][2] for i in range(3)]
                d = [POINT[i] - joint[i] for i in range(3)]
                nd = math.sqrt(sum(c * c for c in d))
                pointing_err.append(math.acos(max(-1.0, min(1.0, sum(a_w[i] * d[i] for i in range(3)) / nd))))
                gammas.append(st.arm_angle_rad)

            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 60.0,
                                       on_snapshot=watch)
            assert done and rig.snap().task.status == "succeeded", rig.snap().task
            assert rig.snap().supervisor.state is SupervisorState.FLYING
            truth = rig.truth()
            assert truth is not None and not truth.crashed

    asyncio.run(asyncio.wait_for(body(), 150.0))
    s = phys.stats
    print(f"ch.8 arm on the circle: |e_r| max {s.e_r_max:.4f} rms {s.e_r_rms:.4f} over {s.n} ticks, "
          f"|tau| max {s.torque_max_Nm:.3f} N m; pointing error max {max(pointing_err):.3f} rad")
    assert s.n > 5000  # ~15 s of the circle at 500 Hz
    assert s.e_r_max <= E_R_BOUND, s.e_r_max
    # gamma moved (the pointing angle follows the circle) and the arm points at the point within ~10 degrees
    assert max(gammas) - min(gammas) < 1.0 and 0.3 < sum(gammas) / len(gammas) < 1.2
    assert max(pointing_err) < 0.25, max(pointing_err)  # heading lag on the circle included
