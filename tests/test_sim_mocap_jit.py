"""The compiled MCP1 datagram (``groundstation.sim.mocap_jit``) is ``MocapStreamer.capture_split``'s, byte for byte.

* ``Mcp1VehicleFrame.encode`` against ``capture_split(t, *QuadArmPhysics.mocap_split())`` on random free-joint
  poses (signed zeros, large values, quaternions far from unit length), random rigid-body origins and axes, target
  sets of 0 to 3 bodies with multi-byte names, frame numbers across the 32-bit wrap, capture times up to ~2**62 us;
* ``QuadArmPhysics.mocap_frame`` in a flight (contacts on the ground and free flight), after ``reset`` (a new MjData)
  and declining (None) with a bar or a load in the body set; the streamer's ``capture_encoded`` counts nothing when
  it declines or when the stream has noise or dropouts;
* ``GS_SIM_NO_JIT=1``: no kernel, ``mocap_frame`` declines and the vehicle streams through ``capture_split``.
"""

from __future__ import annotations

import math
import os
import random
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from groundstation.mocap import wire
from groundstation.sim import mocap_jit
from groundstation.sim.config import ArmKind, MocapBodyConfig, PhysicsConfig, SceneConfig, TargetConfig
from groundstation.sim.interface import BodyPose, FlightInputs, ServoInputs
from groundstation.sim.mocap_stream import MocapStreamConfig, MocapStreamer
from groundstation.sim.physics import QuadArmPhysics, hover_inputs

needs_jit = pytest.mark.skipif(not mocap_jit.MOCAP_JIT_AVAILABLE, reason="numba unavailable or GS_SIM_NO_JIT set")


def _random_float(rng: random.Random) -> float:
    kind = rng.random()
    if kind < 0.05:
        return rng.choice((0.0, -0.0))
    if kind < 0.1:
        return rng.choice((1.0, -1.0)) * rng.uniform(1e3, 1e8)
    return rng.gauss(0.0, 1.0)


def _random_unit_q(rng: random.Random) -> tuple[float, float, float, float]:
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@needs_jit
@pytest.mark.parametrize("seed", range(6))
def test_encode_is_capture_split_on_random_poses_and_body_sets(seed: int) -> None:
    rng = random.Random(seed)
    n_targets = seed % 4
    origin = (0.0, 0.0, 0.0) if seed == 0 else tuple(rng.uniform(-0.2, 0.2) for _ in range(3))
    axes = (1.0, 0.0, 0.0, 0.0) if seed == 0 else _random_unit_q(rng)
    names = ["T1", "tärget-ü", "x" * 16, "∆"][:n_targets]
    scene = SceneConfig(targets=tuple(TargetConfig(nm, (rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0, 2)))
                                      for nm in names))
    cfg = replace(PhysicsConfig(), scene=scene, mocap=MocapBodyConfig(origin_body_m=origin, axes_q_wxyz=axes,
                                                                      vehicle_name="vehicle" if seed % 2 else "büro"))
    ph = QuadArmPhysics(cfg, seed=seed)
    streamer = MocapStreamer(MocapStreamConfig(), seed=seed)
    body_id, name, _, _, rest = ph.mocap_split()
    frame = mocap_jit.Mcp1VehicleFrame(body_id, name, rest, origin, axes)
    qpos = ph.data.qpos
    frame.bind(qpos, ph._vq)  # noqa: SLF001
    streamer._frame = 2**32 - 100 if seed % 2 else 0  # noqa: SLF001 - across the 32-bit wrap of the frame number
    for _ in range(300):
        qpos[ph._vq:ph._vq + 7] = [_random_float(rng) for _ in range(7)]  # noqa: SLF001
        if rng.random() < 0.05:
            qpos[ph._vq + 3:ph._vq + 7] = 0.0  # noqa: SLF001 - far from unit length: the norm divides it out
            qpos[ph._vq + 3] = rng.choice((1e-150, -5.0))  # noqa: SLF001
        t_s = rng.choice((rng.uniform(0.0, 1e4), rng.uniform(0.0, 4.6e12)))
        ref = streamer.capture_split(t_s, *ph.mocap_split())
        assert ref.payload is not None
        got = frame.encode(ref.frame, ref.t_capture_us)
        assert got == ref.payload, (ref.frame, ref.t_capture_us)
        assert wire.decode(got).frame == ref.frame & 0xFFFFFFFF


@needs_jit
def test_encode_refuses_what_capture_refuses() -> None:
    rest = tuple(BodyPose(10 + i, f"t{i}", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) for i in range(wire.MAX_BODIES))
    with pytest.raises(wire.WireError):
        mocap_jit.Mcp1VehicleFrame(1, "vehicle", rest, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    with pytest.raises(wire.WireError):
        mocap_jit.Mcp1VehicleFrame(1, "a-name-of-17-byte", (), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    frame = mocap_jit.Mcp1VehicleFrame(1, "vehicle", (), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    with pytest.raises(RuntimeError):
        frame.encode(1, 0)  # not bound
    with pytest.raises(ValueError):
        frame.bind(np.zeros(6), 0)  # no room for a free joint
    with pytest.raises(ValueError):
        frame.bind(np.zeros(14)[::2], 0)  # not contiguous


def _capture_both(ph: QuadArmPhysics, a: MocapStreamer, b: MocapStreamer, t_s: float) -> bytes | None:
    ref = a.capture_split(t_s, *ph.mocap_split())
    cf = b.capture_encoded(t_s, ph.mocap_frame)
    if cf is None:
        b.capture_split(t_s, *ph.mocap_split())
        return None
    assert (cf.frame, cf.t_capture_us, cf.payload) == (ref.frame, ref.t_capture_us, ref.payload)
    return cf.payload


@needs_jit
def test_physics_mocap_frame_in_a_flight_across_reset() -> None:
    ph = QuadArmPhysics(PhysicsConfig(), seed=3)
    a, b = MocapStreamer(MocapStreamConfig()), MocapStreamer(MocapStreamConfig())
    encoded = 0
    for reset_at in (None, 40):
        for k in range(150):
            if k == reset_at:
                ph.reset(seed=4)  # a new MjData: the datagram's qpos is rebound
            thr = 0.7 if k < 60 else 0.45
            ph.step(FlightInputs(armed=True, rate_sp_frd_rad_s=(0.3 * math.sin(k / 9), 0.2, -0.1), throttle_01=thr),
                    ServoInputs(arm_pwm_us=1500 + 4 * k), 10)
            encoded += _capture_both(ph, a, b, ph.time_s) is not None
    assert encoded == 300 and b.frames_captured == a.frames_captured


@needs_jit
def test_physics_mocap_frame_declines_for_a_bar_or_loads() -> None:
    bar = QuadArmPhysics(replace(PhysicsConfig(), arm_kind=ArmKind.BAR))
    assert bar.mocap_frame(1, 0) is None
    ph = QuadArmPhysics(replace(PhysicsConfig(), initial_height_m=1.0))
    a, b = MocapStreamer(MocapStreamConfig()), MocapStreamer(MocapStreamConfig())
    assert _capture_both(ph, a, b, 0.0) is not None
    ph.spawn_load("brick", (0.5, 0.0, 0.05))
    assert _capture_both(ph, a, b, 0.01) is None  # the load is in the frame: capture_split's path
    assert b.frames_captured == a.frames_captured == 2
    ph.reset()  # the spawned load is gone: compiled again
    ph.step(hover_inputs(ph.config), ServoInputs(), 10)
    assert _capture_both(ph, a, b, 0.02) is not None


def test_capture_encoded_counts_nothing_when_it_declines() -> None:
    noisy = MocapStreamer(MocapStreamConfig(pos_noise_m=0.001))
    called = []
    assert noisy.capture_encoded(0.01, lambda f, t: called.append(f) or b"x") is None and not called
    exact = MocapStreamer(MocapStreamConfig())
    assert exact.capture_encoded(0.01, lambda f, t: None) is None
    assert exact.frames_captured == 0
    cf = exact.capture_encoded(0.0100004, lambda f, t: b"%d:%d" % (f, t))
    assert cf is not None and (cf.frame, cf.t_capture_us, cf.payload) == (1, 10000, b"1:10000")


def test_without_jit_the_physics_declines_and_the_vehicle_streams_through_capture_split() -> None:
    code = ("from groundstation.sim import mocap_jit; from groundstation.sim.physics import QuadArmPhysics; "
            "from groundstation.sim.config import PhysicsConfig; p = QuadArmPhysics(PhysicsConfig()); "
            "print(mocap_jit.MOCAP_JIT_AVAILABLE, p.mocap_frame(1, 0))")
    env = {**os.environ, "GS_SIM_NO_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "None"]
