"""Scene geometry (pure functions) and the scene nodes following a Snapshot (no browser)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from hypothesis import given
from hypothesis import strategies as st
from web_fixtures import flying_snapshot, settings

from controllers.geometry import R_from_quat_wxyz, mat_vec
from groundstation.messages import MocapPose
from groundstation.snapshot import Snapshot
from web.scene import (
    Scene,
    arm_direction_flu,
    arm_joint_wxyz,
    finger_offsets_m,
    path_segments,
    quat_z_to,
    rotor_offsets_flu_m,
    thrust_axis_from_quat,
)


@given(st.floats(0.0, math.pi))
def test_arm_joint_frame_points_along_a_gamma(gamma: float) -> None:
    # the link is drawn along the joint frame's x: it must be a(gamma) = (cos g, 0, -sin g) in FLU
    x_joint = mat_vec(R_from_quat_wxyz(arm_joint_wxyz(gamma)), (1.0, 0.0, 0.0))
    assert x_joint == pytest.approx(arm_direction_flu(gamma), abs=1e-12)


def test_arm_conventions() -> None:
    assert arm_direction_flu(0.0) == pytest.approx((1.0, 0.0, 0.0))  # forward
    assert arm_direction_flu(math.pi / 2) == pytest.approx((0.0, 0.0, -1.0), abs=1e-12)  # straight down
    assert arm_direction_flu(math.pi) == pytest.approx((-1.0, 0.0, 0.0), abs=1e-12)  # backward


unit = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda v: math.hypot(*v) > 1e-3)


@given(unit)
def test_quat_z_to_turns_e3_onto_the_vector(v: tuple[float, float, float]) -> None:
    n = math.hypot(*v)
    q = quat_z_to(v)
    assert math.hypot(*q) == pytest.approx(1.0)
    assert mat_vec(R_from_quat_wxyz(q), (0.0, 0.0, 1.0)) == pytest.approx(tuple(c / n for c in v), abs=1e-9)


def test_quat_z_to_degenerate_inputs() -> None:
    assert mat_vec(R_from_quat_wxyz(quat_z_to((0.0, 0.0, -2.0))), (0.0, 0.0, 1.0)) == pytest.approx((0, 0, -1))
    assert quat_z_to((0.0, 0.0, 0.0)) == (1.0, 0.0, 0.0, 0.0)
    assert quat_z_to((math.nan, 0.0, 1.0)) == (1.0, 0.0, 0.0, 0.0)


def test_rotors_gripper_and_paths() -> None:
    rotors = rotor_offsets_flu_m()
    assert len(rotors) == 4 and all(math.hypot(*r) == pytest.approx(0.275) for r in rotors)
    assert np.sum(np.asarray(rotors), axis=0) == pytest.approx((0, 0, 0), abs=1e-12)
    open_gap = abs(finger_offsets_m(False)[0][1] - finger_offsets_m(False)[1][1])
    closed_gap = abs(finger_offsets_m(True)[0][1] - finger_offsets_m(True)[1][1])
    assert closed_gap < open_gap
    seg = path_segments(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [1, 1, 0]], float))
    assert seg.shape == (2, 2, 3) and np.all(np.isfinite(seg))  # NaN rows dropped
    assert path_segments(np.zeros((0, 3))).shape == (1, 2, 3)


class _Holder:
    def __init__(self, scene: Scene) -> None:
        self.scene = scene


@pytest.fixture(scope="module")
def dash(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_Holder]:
    # the scene alone on a viser server (no dashboard update thread racing the test)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield _Holder(Scene(server, settings(str(tmp_path_factory.mktemp("d")))))
    finally:
        server.stop()


def test_nodes_follow_the_snapshot(dash: _Holder) -> None:
    sc = dash.scene
    sc.update(Snapshot())
    assert not sc.vehicle.visible and not sc.m_robot_com.visible and not sc.n_frame.visible
    snap = flying_snapshot(yaw=0.4, arm_angle_rad=0.3, gripper_closed=True, n_des=(0.0, 0.6, 0.8))
    sc.update(snap)
    v = snap.vehicle
    assert v is not None and snap.com is not None and snap.reference is not None
    assert sc.vehicle.visible and tuple(sc.vehicle.position) == pytest.approx(v.p_m)
    assert tuple(sc.vehicle.wxyz) == pytest.approx(v.q_wxyz)
    assert tuple(sc.m_robot_com.position) == pytest.approx(snap.com.p_m)
    assert tuple(sc.m_reference.position) == pytest.approx(snap.reference.p_m)
    assert tuple(sc.m_eef.position) == pytest.approx(snap.p_eef_m)
    assert tuple(sc.arm_joint.wxyz) == pytest.approx(arm_joint_wxyz(0.3))
    assert tuple(sc.fingers[0].position) == pytest.approx(finger_offsets_m(True)[0])
    # thrust arrows: the frames' z axes are n = R e3 and n*
    n_drawn = mat_vec(R_from_quat_wxyz(tuple(sc.n_frame.wxyz)), (0.0, 0.0, 1.0))
    assert n_drawn == pytest.approx(thrust_axis_from_quat(v.q_wxyz), abs=1e-6)
    nd_drawn = mat_vec(R_from_quat_wxyz(tuple(sc.n_des_frame.wxyz)), (0.0, 0.0, 1.0))
    assert nd_drawn == pytest.approx((0.0, 0.6, 0.8), abs=1e-6)
    # gripper opens again
    sc.update(flying_snapshot(gripper_closed=False))
    assert tuple(sc.fingers[0].position) == pytest.approx(finger_offsets_m(False)[0])


def test_mocap_bodies_move_and_hide(dash: _Holder) -> None:
    sc = dash.scene
    load = MocapPose(20, "box", 5, 1.0, 1.0, (0.5, 0.5, 0.03), (1.0, 0.0, 0.0, 0.0), True)
    lost = MocapPose(10, "pad", 5, 1.0, 1.0, (math.nan,) * 3, (math.nan,) * 4, False)
    sc.update(flying_snapshot(), (load, lost))
    node = sc._bodies[20]
    assert node.visible and tuple(node.position) == pytest.approx((0.5, 0.5, 0.03))
    assert not sc._bodies[10].visible
    assert {b.role for b in sc.body_markers} == {"load", "target"}


def test_fence_and_paths(dash: _Holder) -> None:
    sc = dash.scene
    edges = np.asarray(sc.fence.points)
    assert edges.shape == (12, 2, 3)
    assert edges[..., 0].min() == pytest.approx(-3.0) and edges[..., 2].max() == pytest.approx(3.0)
    flown = np.array([[0, 0, 1], [0.1, 0, 1], [0.2, 0, 1]], float)
    sc.set_paths(flown, flown + 1.0)
    assert np.asarray(sc.flown.points).shape == (2, 2, 3)
    assert np.asarray(sc.ahead.points)[0, 0] == pytest.approx((1.0, 1.0, 2.0))


def test_gizmo_release_reports_its_position(dash: _Holder) -> None:
    got: list[tuple[float, float, float]] = []
    dash.scene.on_gizmo_release(got.append)
    dash.scene.gizmo.position = (0.4, -0.6, 1.2)
    dash.scene.gizmo_event(type("E", (), {"phase": "update"})())  # still dragging: nothing yet
    assert got == []
    dash.scene.gizmo_event(type("E", (), {"phase": "end"})())
    assert got == [pytest.approx((0.4, -0.6, 1.2))]
