"""motioncapture (libmotioncapture) source and the frame conversions.

libmotioncapture talks to Vicon/OptiTrack/VRPN servers we do not have; tested here: the thread ->
loop hand-over and the checks with an injected fake binding, the real binding's own ``mock``
backend (no bodies: every configured body reported untracked), the y-up -> ENU conversion and the
matrix/quaternion helpers. Untested: a real Vicon/OptiTrack/VRPN stream.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from async_helpers import run, started, until
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.messages import MocapFrame
from groundstation.mocap.config import BodyConfig, MocapConfig, MocapKind, UpAxis
from groundstation.mocap.convert import matrix_from_quat, quat_from_matrix, to_enu
from groundstation.mocap.motioncapture_source import MotionCaptureSource, parse_address, pose_from_rigid_body


@dataclass
class FakeQuat:
    w: float
    x: float
    y: float
    z: float


@dataclass
class FakeBody:
    name: str
    position: Any
    rotation: FakeQuat


class FakeMocap:
    """Mimics motioncapture.MotionCapture: a blocking waitForNextFrame and a rigidBodies dict."""

    def __init__(self) -> None:
        self.k = 0
        self.thread: str | None = None

    def waitForNextFrame(self) -> None:  # noqa: N802 (the binding's name)
        time.sleep(0.002)
        self.k += 1
        self.thread = threading.current_thread().name

    @property
    def rigidBodies(self) -> dict[str, FakeBody]:  # noqa: N802
        s = math.sqrt(0.5)
        bodies = {"cf1": FakeBody("cf1", np.array([0.1 * self.k, 0.0, 1.0]), FakeQuat(s, 0.0, 0.0, s))}
        if self.k % 2 == 0:
            bodies["other"] = FakeBody("other", np.array([math.nan, 0.0, 0.0]), FakeQuat(1.0, 0.0, 0.0, 0.0))
        return bodies




def test_thread_hands_frames_to_the_loop() -> None:
    fake = FakeMocap()
    seen: list[tuple[str, dict[str, str]]] = []

    def connect(kind: str, options: dict[str, str]) -> FakeMocap:
        seen.append((kind, options))
        return fake

    async def body() -> None:
        cfg = MocapConfig(kind=MocapKind.MOTIONCAPTURE, address="vicon:192.168.1.2",
                          bodies=(BodyConfig(id=3, name="cf1"),))
        got: list[MocapFrame] = []
        loop_thread = threading.current_thread().name
        threads: list[str] = []

        def on_frame(f: MocapFrame) -> None:
            threads.append(threading.current_thread().name)
            got.append(f)

        src = MotionCaptureSource(cfg, connect=connect)
        async with started(src, on_frame):
            assert await until(lambda: len(got) >= 6)
        assert seen == [("vicon", {"hostname": "192.168.1.2"})]
        assert set(threads) == {loop_thread} and fake.thread == "motioncapture"
        f = got[-1]
        cf1 = f.body(3)
        assert cf1 is not None and cf1.name == "cf1" and cf1.tracked
        assert cf1.q_wxyz == pytest.approx((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)))
        frames = [g.frame for g in got]
        assert frames == sorted(frames) and len(set(frames)) == len(frames)
        times = [g.t_mocap_s for g in got]
        assert all(b > a for a, b in zip(times, times[1:], strict=False))
        others = [b for g in got for b in g.bodies if b.name == "other"]
        assert others and all(not b.tracked and b.body_id >= 1000 for b in others)  # NaN -> untracked
        assert math.isnan(src.stats().latency_ms)  # no capture timestamp in this binding

    run(body)


def test_connect_failure_is_reported() -> None:
    def connect(kind: str, options: dict[str, str]) -> Any:
        raise RuntimeError("Unknown motion capture type!")

    async def body() -> None:
        src = MotionCaptureSource(MocapConfig(kind=MocapKind.MOTIONCAPTURE, address="nosuch:host"), connect=connect)
        with pytest.raises(ConnectionError, match="Unknown motion capture type"):
            await src.start(lambda f: None)

    run(body)


def test_real_binding_mock_backend() -> None:
    async def body() -> None:
        cfg = MocapConfig(kind=MocapKind.MOTIONCAPTURE, address="mock", bodies=(BodyConfig(id=1, name="cf1"),))
        got: list[MocapFrame] = []
        src = MotionCaptureSource(cfg)  # the real motioncapture.connect
        async with started(src, got.append):
            assert await until(lambda: len(got) >= 3)
        b = got[-1].body(1)
        assert b is not None and not b.tracked  # the mock streams no bodies

    run(body)


def test_parse_address() -> None:
    assert parse_address("optitrack:10.0.0.5") == ("optitrack", {"hostname": "10.0.0.5"})
    assert parse_address("mock") == ("mock", {})
    with pytest.raises(ValueError):
        parse_address(":x")


def test_y_up_to_enu() -> None:
    # OptiTrack y-up: a body 1 m up (y), 2 m toward the viewer (z) -> ENU z = 1, y = -2
    p, q = to_enu((0.5, 1.0, 2.0), (1.0, 0.0, 0.0, 0.0), UpAxis.Y)
    assert p == pytest.approx((0.5, -2.0, 1.0)) and q == pytest.approx((1.0, 0.0, 0.0, 0.0))
    # a yaw about the y-up vertical becomes a yaw about ENU z
    a = 0.3
    _, q = to_enu((0.0, 0.0, 0.0), (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0), UpAxis.Y)
    assert q == pytest.approx((math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)))
    ok, _, _ = pose_from_rigid_body(np.array([0.0, 0.0]), FakeQuat(1, 0, 0, 0), UpAxis.Z)
    assert not ok  # malformed position -> untracked, no crash


quats = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(v * v for v in q) > 0.01)


@settings(max_examples=200, deadline=None)
@given(quats)
def test_matrix_quaternion_round_trip(q_raw: tuple[float, float, float, float]) -> None:
    n = math.sqrt(sum(v * v for v in q_raw))
    q = tuple(v / n for v in q_raw)
    if q[0] < 0:
        q = tuple(-v for v in q)
    back = quat_from_matrix(matrix_from_quat(q))  # type: ignore[arg-type]
    assert back == pytest.approx(q, abs=1e-9) or (abs(q[0]) < 1e-9 and back == pytest.approx(
        tuple(-v for v in q), abs=1e-9))
