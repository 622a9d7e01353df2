"""The capture clock goes back (QTM starts a new measurement, the MCP1 sender restarts) with the vehicle on the
ground, here moved 1 m meanwhile: the estimate restarts from the new poses instead of standing still.

Before: the receiver's FrameChecker accepted the restart and the pose guard (on the ground) the poses, but the
estimator ignored every sample whose time was not after the last old one and returned its previous estimate,
marked valid; the loop took it as fresh (mocap age ~2 ms), showed the old position and accepted Arm, for as
long as the new clock stayed behind the old one (hours, for a restart at 0 after a long measurement). And a
pose the estimator ignored refreshed the mocap age: a sender stuck on one timestamp never looked lost."""

from __future__ import annotations

import math

import pytest
from runtime_doubles import FakeLink, FakeMocap

from groundstation.commands_api import CommandQueue
from groundstation.estimator import EstimatorConfig, EstimatorKind, make_estimator
from groundstation.loop import ControlLoop
from groundstation.messages import MocapFrame, MocapPose
from groundstation.settings import load_settings

Q = (1.0, 0.0, 0.0, 0.0)


def _pose(k: int, t: float, x: float) -> MocapPose:
    return MocapPose(1, "vehicle", k, t, 50.0 + 0.01 * k, (x, 0.0, 0.1 + 1e-6 * (k % 2)), Q, True)


@pytest.mark.parametrize("kind", list(EstimatorKind))
def test_estimator_restarts_when_the_capture_clock_goes_back(kind: EstimatorKind) -> None:
    est = make_estimator(EstimatorConfig(kind=kind))
    for k in range(50):
        e = est.update(_pose(k, 1000.0 + 0.01 * k, 0.0))
    assert e.valid and e.p_m[0] == 0.0
    ignored = est.ignored  # type: ignore[attr-defined]
    e = est.update(_pose(50, 1000.0 + 0.01 * 48, 0.0))  # a reordered sample (10 ms back): ignored, as before
    assert est.ignored == ignored + 1 and e.t_s == 1000.49  # type: ignore[attr-defined]
    out = [est.update(_pose(51 + k, 0.01 * k, 1.0)) for k in range(10)]  # restarted at 0 s, 1 m away
    assert not out[0].valid and out[0].t_s == 0.0  # the first after the restart: no difference yet
    assert all(e.valid for e in out[2:]) and all(e.t_s == 0.01 * k for k, e in enumerate(out))
    assert all(abs(e.p_m[0] - 1.0) < 1e-6 for e in out[2:])
    assert all(math.isfinite(c) and abs(c) < 1e-3 for e in out[3:] for c in e.v_m_s)  # no 1 m jump as a speed


def _loop() -> ControlLoop:
    return ControlLoop(load_settings(None, {}), FakeLink(), FakeMocap(), make_estimator(),  # type: ignore[arg-type]
                       CommandQueue())


def test_loop_shows_the_restarted_poses_and_a_stuck_clock_ages() -> None:
    loop = _loop()
    for k in range(50):
        loop._on_frame(MocapFrame(k, 1000.0 + 0.01 * k, 50.0 + 0.01 * k, (_pose(k, 1000.0 + 0.01 * k, 0.0),)))
    assert loop._est is not None and loop._est.p_m[0] == 0.0
    for k in range(50, 60):  # restarted, 1 m away
        t = 0.01 * (k - 50)
        loop._on_frame(MocapFrame(k, t, 50.0 + 0.01 * k, (_pose(k, t, 1.0),)))
    assert loop._est.p_m[0] == pytest.approx(1.0) and loop._est.t_s == pytest.approx(0.09)
    fresh = loop._last_pose_t_s
    for k in range(60, 70):  # a sender stuck on its last timestamp: nothing new, the mocap age grows
        loop._on_frame(MocapFrame(k, 0.09, 50.0 + 0.01 * k, (_pose(k, 0.09, 1.0),)))
    assert loop._last_pose_t_s == fresh
