"""The manipulator law [7.1.16] exact on the simulator's link (issue 17 (a), (b)): the link of
groundstation/sim/model.py (its mass, its own inertia I_cm = 4.7e-4 kg m^2 about y, its centre at delta_l from the
joint, the joint delta_b below the vehicle's CoM), in MuJoCo, with the vehicle free to translate (its attitude held,
the autopilot's job) and pushed by the thrust. The joint applies -y_b^T tau; MuJoCo's joint acceleration gamma-dd
must equal the y_b part of the commanded alpha, to 1e-6 rad/s^2, bare and with the 0.236 kg load in the gripper.
The point mass at d (the law before) gives ~56 % of alpha, which the test also shows."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import geometry as geo
from controllers.manipulator import (
    ManipulatorGains,
    ManipulatorParams,
    joint_direction,
    link_with_load,
    manipulator_step,
    r_bar_from_arm,
)
from controllers.types import ArmGeometry, RobotModel
from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.model import build_mjcf

CFG = PhysicsConfig(arm_kind=ArmKind.ARM)
LOAD_KG = 0.236
GAINS = ManipulatorGains(kr=40.0, kl=10.0, komega=12.0)


def _sim_link_model(load_kg: float) -> mujoco.MjModel:
    """The simulator's own MJCF with the vehicle's free joint replaced by three slides (translation free, attitude
    held), no contacts, no actuators (the test applies the thrust and the joint torque), no joint friction (the law
    does not model the gearbox), and optionally a point load at the gripper tip (as the CoM model has it)."""
    xml = build_mjcf(CFG, [], visual=False)
    xml = xml.replace('<freejoint name="vehicle_free"/>',
                      '<joint name="sx" type="slide" axis="1 0 0"/><joint name="sy" type="slide" axis="0 1 0"/>'
                      '<joint name="sz" type="slide" axis="0 0 1"/>')
    xml = re.sub(r"<actuator>.*</actuator>", "", xml, flags=re.S)
    xml = re.sub(r'(<joint name="arm_joint"[^>]*) damping="[^"]*"', r"\1", xml)
    xml = xml.replace('<compiler angle="radian" autolimits="true"/>',
                      '<compiler angle="radian" autolimits="true"/>'
                      '<option><flag contact="disable" limit="disable"/></option>')
    if load_kg > 0.0:
        tip = f'<site name="gripper_tip" pos="{CFG.arm.length_m!r} 0.0 0.0" size="0.008"/>'
        assert tip in xml
        xml = xml.replace(tip, tip + f'<body name="load" pos="{CFG.arm.length_m!r} 0 0"><inertial pos="0 0 0" '
                          f'mass="{load_kg!r}" diaginertia="1e-12 1e-12 1e-12"/></body>')
    return mujoco.MjModel.from_xml_string(xml)


def _arm(closed: bool) -> ArmGeometry:
    a = CFG.arm
    return ArmGeometry(a.mass_kg, a.length_m, a.com_closed_m if closed else a.com_open_m, a.joint_offset_m,
                       a.i_cm_kg_m2)


def _joint_accel_vs_alpha(load_kg: float, exact: bool, n: int = 200, seed: int = 7) -> np.ndarray:
    """|gamma-dd - y_b^T alpha| over ``n`` random states (attitude, gamma, rates, thrust, reference)."""
    m = _sim_link_model(load_kg)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    vehicle = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "vehicle")
    arm_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "arm")
    jq = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "arm_joint")]
    jv = m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "arm_joint")]
    closed = bool(rng.integers(2)) if load_kg == 0.0 else True
    m.body_ipos[arm_body, 0] = CFG.arm.com_closed_m if closed else CFG.arm.com_open_m  # as the physics does
    arm = _arm(closed)
    m_q = CFG.airframe.mass_kg
    errs = []
    for _ in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        if q[0] < 0.3:  # within ~145 deg of level
            q = np.array([1.0, *(0.3 * q[1:])])
            q /= np.linalg.norm(q)
        m.body_quat[vehicle] = q
        R = geo.R_from_quat_wxyz(tuple(float(c) for c in q))
        gamma, gamma_dot = float(rng.uniform(0.0, math.pi)), float(rng.normal(0.0, 3.0))
        mujoco.mj_resetData(m, d)
        d.qpos[jq], d.qvel[jv] = gamma, gamma_dot
        d.qvel[:3] = rng.normal(size=3)
        model = RobotModel(m_q, arm, None, gamma, load_kg)
        if exact:
            prm = ManipulatorParams.from_model(model)
            r_joint = joint_direction(R, gamma)
        else:  # the law before: the point mass at d, lever d, no I_cm, the bare arm's mass and centre
            ox, oz = arm.delta_l_m * math.cos(gamma), -arm.delta_b_m - arm.delta_l_m * math.sin(gamma)
            dd = math.hypot(ox, oz)
            prm, r_joint = ManipulatorParams(m_q, arm.m_arm_kg, dd, dd), None
        r_bar = r_bar_from_arm(R, model) if exact else r_bar_from_arm(R, RobotModel(m_q, arm, None, gamma))
        y_b = (R[0][1], R[1][1], R[2][1])
        w_l = tuple(gamma_dot * c for c in y_b)
        g_star = float(rng.uniform(0.0, math.pi))
        r_star = r_bar_from_arm(R, RobotModel(m_q, arm, None, g_star, load_kg))
        w_star = tuple(float(rng.normal()) * c for c in y_b)
        wd_star = tuple(float(rng.normal(0.0, 5.0)) * c for c in y_b)
        T = float(rng.uniform(4.0, 16.0))  # thrust acceleration of the whole robot
        m_total = m_q + CFG.arm.mass_kg + load_kg
        out = manipulator_step(r_bar, w_l, r_star, w_star, wd_star, T, R, GAINS, prm,  # type: ignore[arg-type]
                               r_joint)
        n_w = (R[0][2], R[1][2], R[2][2])
        d.xfrc_applied[vehicle, :3] = [m_total * T * c for c in n_w]  # thrust on the vehicle, along n
        d.qfrc_applied[jv] = -out.joint_torque_Nm  # the joint applies -y_b^T tau to the link
        mujoco.mj_forward(m, d)
        alpha_y = sum(out.alpha_rad_s2[i] * y_b[i] for i in range(3))
        errs.append(abs(float(d.qacc[jv]) - alpha_y) / (1.0 if exact else max(abs(alpha_y), 1e-9)))
    return np.array(errs)


@pytest.mark.parametrize("load_kg", [0.0, LOAD_KG])
def test_joint_acceleration_is_alpha_on_the_simulators_link(load_kg: float) -> None:
    errs = _joint_accel_vs_alpha(load_kg, exact=True)
    print(f"load {load_kg} kg: |gamma-dd - alpha| max {errs.max():.3e} rad/s^2")
    assert errs.max() < 1e-6, errs.max()


def test_the_point_mass_law_misses_alpha_on_the_simulators_link() -> None:
    """The law before (mu d^2, lever d): the joint acceleration misses alpha by 23 % (median) and up to 37 %."""
    rel = _joint_accel_vs_alpha(0.0, exact=False, n=100)
    assert np.median(rel) > 0.15 and rel.max() > 0.3, (np.median(rel), rel.max())


def test_a_load_is_part_of_the_link() -> None:
    """m_link = m_l + m_L, its centre the mass-weighted mean of dl and l, I_cm by parallel axes; 0 kg: the arm."""
    arm = ArmGeometry()
    assert link_with_load(arm, 0.0) is arm
    link = link_with_load(arm, LOAD_KG)
    m = arm.m_arm_kg + LOAD_KG
    assert link.m_arm_kg == pytest.approx(m)
    dc = (arm.m_arm_kg * arm.delta_l_m + LOAD_KG * arm.length_m) / m
    assert link.delta_l_m == pytest.approx(dc)
    # inertia about the joint is I_cm + m_l dl^2 + m_L l^2 either way
    assert link.i_cm_kg_m2 + m * dc**2 == pytest.approx(arm.i_cm_kg_m2 + arm.m_arm_kg * arm.delta_l_m**2
                                                          + LOAD_KG * arm.length_m**2)
    # gravity compensation: m_link dl' (the pseudo-gravity torque's factor) is ~3x the bare arm's with the load
    ratio = link.m_arm_kg * link.delta_l_m / (arm.m_arm_kg * arm.delta_l_m)
    assert 2.5 < ratio < 3.5, ratio
    with pytest.raises(ValueError):
        link_with_load(arm, -0.1)
    with pytest.raises(ValueError):
        link_with_load(arm, math.nan)


def test_joint_direction_points_from_the_link_centre_to_the_joint() -> None:
    R = geo.rot_z(0.4)
    for gamma in (0.0, 0.7, math.pi / 2, math.pi):
        j = joint_direction(R, gamma)
        a = geo.mat_vec(R, (math.cos(gamma), 0.0, -math.sin(gamma)))
        np.testing.assert_allclose(j, geo.scale(-1.0, a), atol=1e-15)
    # the joint at the vehicle's CoM (delta_b = 0): j = r-bar, and the default r_joint is r-bar
    arm0 = ArmGeometry(delta_b_m=0.0)
    np.testing.assert_allclose(joint_direction(R, 1.1), r_bar_from_arm(R, RobotModel(arm=arm0, arm_angle_rad=1.1)),
                               atol=1e-15)


_fin = st.floats(-1e3, 1e3, allow_nan=False)
_vec = st.tuples(_fin, _fin, _fin)


@settings(max_examples=300, deadline=None)
@given(gamma=st.floats(0.0, math.pi), load=st.floats(0.0, 2.0), w=_vec, ws=_vec, wds=_vec,
       T=st.floats(-50.0, 50.0), q=st.tuples(_fin, _fin, _fin, _fin), g_star=st.floats(0.0, math.pi))
def test_finite_inputs_give_finite_outputs(gamma: float, load: float, w: geo.Vec3, ws: geo.Vec3, wds: geo.Vec3,
                                           T: float, q: tuple[float, float, float, float], g_star: float) -> None:
    if math.sqrt(sum(c * c for c in q)) < 1e-6:
        q = (1.0, 0.0, 0.0, 0.0)
    R = geo.R_from_quat_wxyz(q)
    model = RobotModel(arm=ArmGeometry(), arm_angle_rad=gamma, m_load_kg=load)
    prm = ManipulatorParams.from_model(model)
    assert prm.alpha_inertia_kg_m2 > 0.0 and math.isfinite(prm.alpha_inertia_kg_m2)
    r_star = r_bar_from_arm(R, RobotModel(arm=ArmGeometry(), arm_angle_rad=g_star, m_load_kg=load))
    out = manipulator_step(r_bar_from_arm(R, model), w, r_star, ws, wds, T, R, GAINS, prm,
                           joint_direction(R, gamma))
    for v in (out.e_r, out.e_omega_rad_s, out.e_r_dot, out.alpha_rad_s2, out.tau_Nm):
        assert all(math.isfinite(c) for c in v)
    assert math.isfinite(out.joint_torque_Nm)
    assert math.sqrt(sum(c * c for c in out.e_r)) <= 1.0 + 1e-12  # |S(r*) r| = sin(angle) <= 1
