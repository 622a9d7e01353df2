"""The manipulator with the attitude-target backend (SET_ATTITUDE_TARGET in GUIDED_NOGPS), against the fake
vehicle in lockstep (groundstation/lockstep_harness.py, the lab): the arm joint and the gripper go as
MAV_CMD_DO_SET_SERVO on SERVO6/SERVO7 (groundstation.link.backends.ServoCommander), which the fake vehicle's
ArduCopter emulation applies to its servo outputs like RC passthrough. Sent on change at most 10 Hz per output
and refreshed at 1 Hz, so a hover costs ~2 COMMAND_LONGs a second and the inspection circle's sweeping gamma
~10 more."""

from __future__ import annotations

import asyncio
import math

from groundstation import commands_api as ca
from groundstation.link.backends import arm_pwm_from_angle
from groundstation.link.config import ArmServo
from groundstation.lockstep_harness import TABLE_H_M, TABLE_XY_M, LockstepRig, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState

POINT = (TABLE_XY_M[0], TABLE_XY_M[1], TABLE_H_M)


def test_attitude_target_backend_drives_the_arm_and_the_gripper_through_do_set_servo() -> None:
    arm_err: list[float] = []

    async def body() -> None:
        # no RC radio at all (FS_THR_ENABLE 0, as a GUIDED_NOGPS vehicle flown from the ground station is set up)
        cfg = lab_rig_config(6, with_load=False, settings_extra={"link": {"backend": "attitude_target"}},
                             wall_limit_s=90.0, sim_params=(("FS_THR_ENABLE", 0.0),))
        async with LockstepRig(cfg) as rig:
            ap = rig.vehicle.autopilot
            await rig.take_off(0.9)
            s = rig.snap()
            assert s.supervisor.state is SupervisorState.FLYING and s.link.mode == "GUIDED_NOGPS"
            assert ap.servo.arm_pwm_us == arm_pwm_from_angle(math.pi / 2, ArmServo())  # set since the ground
            assert ap.servo.gripper_pwm_us == 1000  # open
            out = await rig.call(ca.SetManipulator(arm_angle_rad=0.6, gripper_closed=True))
            assert out.ok, out
            await rig.run_until(lambda s: False, 2.0)
            truth = rig.truth()
            assert truth is not None and truth.gripper_closed and abs(truth.arm_angle_rad - 0.6) < 0.03, truth
            assert ap.servo.arm_pwm_us == arm_pwm_from_angle(0.6, ArmServo()) and ap.servo.gripper_pwm_us == 1600
            # unchanged values: only the 1 Hz refresh of the two outputs (ARM/mode commands are long done)
            n0 = ap.counters.commands
            await rig.wait_sim(5.0)
            n_hover = ap.counters.commands - n0
            assert 8 <= n_hover <= 12, n_hover
            # the inspection circle moves gamma every tick: the arm follows, at most 10 DO_SET_SERVO a second
            out = await rig.call(ca.StartTask("inspection_circle", {"point_m": list(POINT), "radius_m": 0.7,
                                                                    "height_m": 0.5, "omega_rad_s": 0.4}))
            assert out.ok, out
            rig.release()
            n1, t1 = ap.counters.commands, rig.snap().t_s

            def watch(s: Snapshot) -> None:
                st = rig.truth()
                if s.task.phase == "circle" and s.trajectory.t_s > 2.0 and st is not None:
                    arm_err.append(abs(st.arm_angle_rad - s.manipulator.arm_angle_rad))

            done = await rig.run_until(lambda s: s.task.status in ("succeeded", "failed", "aborted"), 40.0,
                                       on_snapshot=watch)
            assert done and rig.snap().task.status == "succeeded", rig.snap().task
            rate = (ap.counters.commands - n1) / (rig.snap().t_s - t1)
            print(f"DO_SET_SERVO: hover {n_hover / 5.0:.1f}/s, circle {rate:.1f}/s; arm error on the circle: max "
                  f"{max(arm_err):.3f} rad over {len(arm_err)} ticks")
            assert 2.0 < rate <= 12.0, rate
            assert rig.snap().supervisor.state is SupervisorState.FLYING

    asyncio.run(asyncio.wait_for(body(), 120.0))
    assert len(arm_err) > 500
    assert max(arm_err) < 0.08  # the servo follows gamma (10 Hz set-points, its own slew) within ~4.5 degrees
