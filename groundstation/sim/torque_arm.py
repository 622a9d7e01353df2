"""The arm's joint driven by the ch. 8 manipulator controller, running on the vehicle (the joint's own
onboard controller), as the thesis intended but never flew (§12.1: its arm was a position servo).

Wiring (vehicle side only; nothing new on the link): the ground station keeps commanding the joint through
RC6 exactly as for the servo (the link's PWM calibration, γ* = ArmConfig.servo_angle_rad(pwm)). Instead of
the MG995 position servo, ``TorqueArmPhysics`` turns that set-point into the reference r̄*(t) of [8.2.3]:

* γ*(t) from RC6 is shaped by a critically damped second-order filter (``ref_bandwidth_rad_s``), giving
  γ_r, γ̇_r, γ̈_r (the reference must be twice differentiable);
* r̄* = −R (o + δ_l a(γ_r)) / d (the direction [10.2.1] of ``controllers.manipulator.r_bar_from_arm`` at γ_r),
  ω_l* = ω + γ̇_r R e2, ω̇_l* = γ̈_r R e2 (the vehicle's angular acceleration is not measured: left out);
* every ``ctrl_period_steps`` physics steps it reads the joint's sensors (γ, γ̇, the attitude and gyro, the
  rotor thrusts: the state an onboard joint controller would have), runs ``manipulator_step``
  ([8.2.3]-[8.2.6], [7.1.16]) and applies y_bᵀτ as ``ServoInputs.arm_torque_Nm`` (the physics' torque
  mode; clamped at the stall torque there). The gripper (RC7) passes through unchanged.

The exact law for the simulator's link (``controllers.manipulator``, issue 17 (a), (b)): τ = δl m_l T S(j) n −
(μ δl² + I_cm) α is the torque the link exerts *on the vehicle* (the α term has the sign of a reaction: the link
accelerates as α under −τ), so the joint applies −y_bᵀτ to the link; δl is the joint-to-link-CoM distance (the
gripper's state sets it), I_cm the link's own inertia, j the direction from the link's CoM to the joint, and a
grasped load is part of the link (its mass, centre and inertia: ``ManipulatorParams.from_arm``). With l = the
0.14 m arm length the thrust term over-compensates the pseudo-gravity torque by 2.5 times and the arm falls over
like an inverted pendulum; with the point mass at d (μ d², lever d) the joint got ~56 % of α.

It wraps a ``QuadArmPhysics`` and is given to ``SimVehicle(physics=...)``; ``stats`` records |e_r|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from controllers.com import arm_com_offset_b
from controllers.geometry import R_from_quat_wxyz, mat_vec
from controllers.manipulator import (
    ManipulatorGains,
    ManipulatorParams,
    joint_direction,
    link_with_load,
    manipulator_step,
)
from controllers.types import ArmGeometry, Mat3, Vec3
from groundstation.sim.config import PhysicsConfig
from groundstation.sim.interface import BodyPose, FlightInputs, PhysicsState, ServoInputs


@dataclass
class TorqueArmStats:
    """|e_r| = |S(r̄*) r̄| = sin(angle between r̄* and r̄) [8.2.5], over the samples recorded while ``recording``."""

    recording: bool = False
    n: int = 0
    e_r_max: float = 0.0
    e_r_sq_sum: float = 0.0
    torque_max_Nm: float = 0.0
    samples: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, gamma*, gamma, |e_r|

    @property
    def e_r_rms(self) -> float:
        return math.sqrt(self.e_r_sq_sum / self.n) if self.n else 0.0


class TorqueArmPhysics:
    """A ``PhysicsModel`` (groundstation.sim.vehicle) whose arm joint is torque-driven by the ch. 8 controller."""

    def __init__(self, inner: Any, gains: ManipulatorGains | None = None, ref_bandwidth_rad_s: float = 6.0,
                 ctrl_period_steps: int = 2) -> None:
        self.inner = inner
        cfg: PhysicsConfig = inner.config
        self.config = cfg
        self.dt_s: float = inner.dt_s
        self.gains = gains or ManipulatorGains(kr=40.0, kl=10.0, komega=12.0)
        self.wn = ref_bandwidth_rad_s
        self.n_ctrl = ctrl_period_steps
        a = cfg.arm
        self._arm_closed = ArmGeometry(a.mass_kg, a.length_m, a.com_closed_m, a.joint_offset_m, a.i_cm_kg_m2)
        self._arm_open = ArmGeometry(a.mass_kg, a.length_m, a.com_open_m, a.joint_offset_m, a.i_cm_kg_m2)
        st = inner.state()
        self._g_ref = st.arm_angle_rad  # gamma_r, its rate and acceleration (the shaped reference)
        self._gd_ref = 0.0
        self._gdd_ref = 0.0
        self._g_cmd = st.arm_angle_rad
        self._load_mass = {ld.name: ld.mass_kg for ld in cfg.scene.loads}
        self.stats = TorqueArmStats()

    def __getattr__(self, name: str) -> Any:  # spawn_load, gripper_tip_enu_m, reset, ... of the wrapped physics
        return getattr(self.inner, name)

    def state(self) -> PhysicsState:
        st: PhysicsState = self.inner.state()
        return st

    def mocap_bodies(self) -> list[BodyPose]:
        bodies: list[BodyPose] = self.inner.mocap_bodies()
        return bodies

    def step(self, flight: FlightInputs, servo: ServoInputs, n_steps: int = 1) -> None:
        if servo.arm_pwm_us > 0:
            self._g_cmd = self.config.arm.servo_angle_rad(servo.arm_pwm_us)  # RC6: gamma* (servo calibration)
        done = 0
        while done < n_steps:
            k = min(self.n_ctrl, n_steps - done)
            tau = self._control(k * self.dt_s)
            self.inner.step(flight, ServoInputs(arm_pwm_us=0, gripper_pwm_us=servo.gripper_pwm_us,
                                                arm_torque_Nm=tau), k)
            done += k

    def _control(self, h_s: float) -> float:
        """One onboard joint-controller tick: shape gamma*, build (r*, w*, w-dot*), run [8.2.3]/[7.1.16]."""
        wn = self.wn
        self._gdd_ref = wn * wn * (self._g_cmd - self._g_ref) - 2.0 * wn * self._gd_ref
        self._gd_ref += self._gdd_ref * h_s
        self._g_ref = min(math.pi, max(0.0, self._g_ref + self._gd_ref * h_s))
        st = self.inner.state()
        R = R_from_quat_wxyz(st.q_wxyz)
        p, q, r = st.gyro_frd_rad_s
        omega = mat_vec(R, (p, -q, -r))  # world angular velocity of the vehicle, from the FRD gyro
        y_b = (R[0][1], R[1][1], R[2][1])
        m_load = self._load_mass.get(st.grasped_load or "", 0.0)
        # the link with a grasped load (its mass, centre and inertia), issue 17 (b)
        base = self._arm_closed if st.gripper_closed else self._arm_open
        arm = link_with_load(base, m_load)
        r_bar = self._r_bar(R, arm, st.arm_angle_rad)
        r_star = self._r_bar(R, arm, self._g_ref)
        w_l = tuple(omega[i] + st.arm_rate_rad_s * y_b[i] for i in range(3))
        w_star = tuple(omega[i] + self._gd_ref * y_b[i] for i in range(3))
        wd_star = tuple(self._gdd_ref * y_b[i] for i in range(3))
        m_total = self.config.carried_mass_kg() + m_load
        T = sum(st.motor_thrust_N) / m_total  # thrust acceleration, m/s^2
        prm = ManipulatorParams.from_arm(self.config.airframe.mass_kg, base, st.arm_angle_rad, m_load)  # the exact law
        out = manipulator_step(r_bar, w_l, r_star, w_star, wd_star, T, R, self.gains, prm,
                               joint_direction(R, st.arm_angle_rad))
        s = self.stats
        if s.recording:
            e = math.sqrt(sum(c * c for c in out.e_r))
            s.n += 1
            s.e_r_max = max(s.e_r_max, e)
            s.e_r_sq_sum += e * e
            s.torque_max_Nm = max(s.torque_max_Nm, abs(out.joint_torque_Nm))
            if s.n % 50 == 0:
                s.samples.append((st.t_s, self._g_cmd, st.arm_angle_rad, e))
        return -out.joint_torque_Nm  # tau of [7.1.16] acts on the vehicle; the joint applies -tau on the link

    @staticmethod
    def _r_bar(R: Mat3, arm: ArmGeometry, gamma: float) -> Vec3:
        ox, _, oz = arm_com_offset_b(arm, gamma)
        d = math.hypot(ox, oz)
        v = mat_vec(R, (ox, 0.0, oz))
        return (-v[0] / d, -v[1] / d, -v[2] / d)
