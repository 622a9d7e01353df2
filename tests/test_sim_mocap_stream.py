"""The mocap streamer's precompiled-struct encoder (reusing the bytes of fixed bodies) gives ``wire.encode``'s
bytes (and its errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.mocap import wire
from groundstation.sim.interface import BodyPose
from groundstation.sim.mocap_stream import MocapStreamConfig, MocapStreamer


def _reference(frame: int, t_us: int, bodies: list[BodyPose]) -> bytes:
    def unit(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        n = math.sqrt(sum(x * x for x in q))
        return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)

    return wire.encode(wire.WireFrame(frame, t_us, tuple(
        wire.WireBody(b.body_id, b.name, True, b.p_enu_m, unit(b.q_wxyz)) for b in bodies)))


def _bodies(rng: np.random.Generator, n: int) -> list[BodyPose]:
    out = []
    for i in range(n):
        q = rng.normal(size=4) * rng.uniform(0.5, 2.0)  # not unit: the streamer normalises
        name = "vehicle" if i == 0 else ("b" * 16 if i == 1 else f"load{i}")  # 16 bytes: the longest name
        out.append(BodyPose(i + 1, name, tuple(float(x) for x in rng.normal(0.0, 3.0, 3)),  # type: ignore[arg-type]
                            (float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
    return out


def test_exact_frames_are_wire_encode_bytes() -> None:
    rng = np.random.default_rng(4)
    s = MocapStreamer(MocapStreamConfig(), seed=0)
    for k in range(300):
        bodies = _bodies(rng, int(rng.integers(0, 6)))
        cf = s.capture(k * 0.01, bodies)
        assert cf.payload == _reference(k + 1, int(round(k * 0.01 * 1e6)), bodies)
        assert wire.decode(cf.payload).frame == k + 1


def test_fixed_bodies_reuse_their_bytes_and_stay_exact() -> None:
    """Targets are the same pose objects every frame (their packed bytes are reused); the vehicle is new each frame;
    a fixed body dropping out and a new object at the same place are packed afresh: always wire.encode's bytes."""
    rng = np.random.default_rng(6)
    s = MocapStreamer(MocapStreamConfig(), seed=0)
    targets = _bodies(rng, 4)[1:]
    for k in range(60):
        vehicle = _bodies(rng, 1)
        fixed = targets if k % 20 != 7 else targets[:1]
        if k == 30:
            targets = [BodyPose(t.body_id, t.name, (t.p_enu_m[0] + 1.0, t.p_enu_m[1], t.p_enu_m[2]), t.q_wxyz)
                       for t in targets]  # the same names and ids at new poses
            fixed = targets
        bodies = vehicle + list(fixed)
        if k % 13 == 5:
            bodies = bodies[::-1]  # the same objects at other places (the bytes are reused by place)
        assert s.capture(k * 0.01, bodies).payload == _reference(k + 1, int(round(k * 0.01 * 1e6)), bodies), k


def test_body_sets_change_between_frames() -> None:
    """A load appearing mid-run (spawn_load) changes the body set: the next frame has it."""
    rng = np.random.default_rng(5)
    s = MocapStreamer(MocapStreamConfig(), seed=0)
    a, b = _bodies(rng, 2), _bodies(rng, 3)
    for k, bodies in enumerate((a, b, a, b)):
        assert s.capture(k * 0.01, bodies).payload == _reference(k + 1, k * 10_000, bodies)


def test_exact_encoder_keeps_wire_errors() -> None:
    s = MocapStreamer(MocapStreamConfig(), seed=0)
    with pytest.raises(wire.WireError):
        s.capture(0.0, [BodyPose(1, "x" * 17, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))])
    with pytest.raises(wire.WireError):  # 9 characters, 18 bytes of UTF-8
        s.capture(0.0, [BodyPose(1, "\u00e9" * 9, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))])
    for k in range(3):  # new pose objects under one name (its encoded name is kept after the first)
        ok = [BodyPose(1, "\u00e9" * 8, (0.1 * k, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]
        assert s.capture(0.0, ok).payload == _reference(s.frames_captured, 0, ok)
    with pytest.raises(wire.WireError):
        s.capture(0.0, [BodyPose(i, f"b{i}", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) for i in range(33)])


def test_config_swapped_mid_run_takes_effect() -> None:
    """A fault injector may replace the streamer's config during a run (e.g. bodies untracked): the next frame
    follows it, and switching back gives exact frames again."""
    from dataclasses import replace

    rng = np.random.default_rng(6)
    s = MocapStreamer(MocapStreamConfig(), seed=0)
    bodies = _bodies(rng, 2)
    assert all(b.tracked for b in wire.decode(s.capture(0.0, bodies).payload or b"").bodies)
    exact = s.config
    s.config = replace(exact, body_drop_prob=0.999999)
    assert not any(b.tracked for b in wire.decode(s.capture(0.01, bodies).payload or b"").bodies)
    s.config = exact
    assert s.capture(0.02, bodies).payload == _reference(3, 20_000, bodies)


def test_capture_split_is_capture() -> None:
    """``capture_split(t, id, name, p, q, rest)`` (the vehicle's path: QuadArmPhysics.mocap_split) gives the frame
    ``capture(t, [BodyPose(id, name, p, q), *rest])`` gives, interleaved with it on one streamer and against a
    twin streamer (the frame counters, the noise generator's draws): fixed ``rest`` tuples (reused bytes), new
    ones, an empty one, a config with noise and dropouts swapped in and out, names too long, too many bodies."""
    from dataclasses import replace

    rng = np.random.default_rng(9)
    a, b = MocapStreamer(MocapStreamConfig(), seed=2), MocapStreamer(MocapStreamConfig(), seed=2)
    fixed = tuple(_bodies(rng, 4)[1:])
    noisy = replace(a.config, pos_noise_m=0.01, rot_noise_rad=0.02, body_drop_prob=0.2, frame_drop_prob=0.1)
    for k in range(200):
        v = _bodies(rng, 1)[0]
        rest = fixed if k % 5 else tuple(_bodies(rng, int(rng.integers(0, 4))))
        if k % 17 == 3:
            rest = ()
        if k in (50, 120):
            a.config = b.config = noisy
        if k in (80, 150):
            a.config = b.config = MocapStreamConfig()
        t = k * 0.01
        if k % 3 == 0:
            got = a.capture(t, [v, *rest])  # the plain path in between: its caches and the split path's coexist
        else:
            got = a.capture_split(t, v.body_id, v.name, v.p_enu_m, v.q_wxyz, rest)
        want = b.capture(t, [v, *rest])
        assert got == want, k
    assert (a.frames_captured, a.frames_dropped) == (b.frames_captured, b.frames_dropped)
    with pytest.raises(wire.WireError):
        a.capture_split(0.0, 1, "x" * 17, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), fixed)
    with pytest.raises(wire.WireError):
        a.capture_split(0.0, 1, "v", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                        (BodyPose(2, "y" * 17, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),))
    with pytest.raises(wire.WireError):
        a.capture_split(0.0, 1, "v", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                        tuple(BodyPose(i + 2, f"b{i}", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)) for i in range(32)))
