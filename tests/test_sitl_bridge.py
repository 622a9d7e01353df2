"""The SIM_STATE -> MCP1 bridge's pieces (no SITL needed): the complementary filter, the frames, the capture clock,
the truth file round trip, the namespace check."""

from __future__ import annotations

import math
import random

from groundstation.sitl import netns
from groundstation.sitl.bridge import (
    BridgeConfig,
    MocapBridge,
    PositionFuser,
    TruthSample,
    parse_truth_line,
    q_enu_flu,
    truth_line,
)


def test_fuser_removes_the_quantisation_staircase_without_lag() -> None:
    """1 cm quantised position + exact velocity of a 0.25 m/s circle: the fused error is sub-millimetre, where the
    quantised position alone is off by up to 5 mm."""
    f = PositionFuser(0.5)
    dt, r, w = 0.01, 0.5, 0.5
    errs, raw = [], []
    for k in range(3000):
        t = k * dt
        p = (r * math.cos(w * t), r * math.sin(w * t), 1.0 + 0.1 * math.sin(0.3 * t))
        v = (-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.03 * math.cos(0.3 * t))
        q = tuple(round(c / 0.01) * 0.01 for c in p)
        out = f.update(dt if k else -1.0, q, v)  # type: ignore[arg-type]
        if t > 5.0:
            errs.append(math.dist(out, p))
            raw.append(math.dist(q, p))
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 0.001 and max(errs) < 0.0025
    assert max(raw) > 0.004


def test_fuser_at_rest_converges_to_the_quantised_position() -> None:
    f = PositionFuser(0.5)
    out = (0.0, 0.0, 0.0)
    for k in range(500):
        out = f.update(0.01 if k else -1.0, (0.01, 0.02, 0.0), (0.0, 0.0, 0.0))
    assert math.dist(out, (0.01, 0.02, 0.0)) < 1e-9


def test_ned_frd_to_enu_flu() -> None:
    q = q_enu_flu((1.0, 0.0, 0.0, 0.0))  # level, facing north: in ENU a yaw of +90 deg about z (up)
    c = math.sqrt(0.5)
    assert max(abs(a - b) for a, b in zip(q, (c, 0.0, 0.0, c), strict=True)) < 1e-9
    yaw_e = math.radians(90.0)  # NED yaw 90 deg: facing east = ENU yaw 0
    q = q_enu_flu((math.cos(yaw_e / 2), 0.0, 0.0, math.sin(yaw_e / 2)))
    assert max(abs(a - b) for a, b in zip(q, (1.0, 0.0, 0.0, 0.0), strict=True)) < 1e-9


def test_capture_times_are_regular_despite_bursty_arrival() -> None:
    b = MocapBridge(BridgeConfig(url="tcp:127.0.0.1:1"))
    rng = random.Random(1)
    t_rx, caps = 100.0, []
    for k in range(400):  # 100 Hz, delivered in bursts of 3 with up to 20 ms of extra delay
        if k % 3 == 0:
            t_rx = 100.0 + k * 0.01 + rng.uniform(0.0, 0.02)
        caps.append(b._capture_time(t_rx + 1e-5 * (k % 3)))
    gaps = [b2 - a for a, b2 in zip(caps[50:], caps[51:], strict=False)]
    assert min(gaps) > 0.009 and max(gaps) < 0.011
    b._sock.close()


def test_truth_line_round_trip() -> None:
    s = TruthSample(12.5, (0.1, -0.2, 1.0), (0.01, 0.0, -0.3), (1.0, 0.0, 0.0, 0.0), True, 1)
    back = parse_truth_line(truth_line(s))
    assert back is not None and back.armed and back.mode == 1 and math.dist(back.p_enu_m, s.p_enu_m) < 1e-6
    assert parse_truth_line("t_s,x_m\n") is None and parse_truth_line("1,2,3") is None


def test_this_namespace_is_not_taken_for_an_isolated_one_unless_it_is() -> None:
    names = netns.interfaces()
    assert netns.isolated() == (names == ("lo",) and netns._lo_up())
    argv = netns.wrap(["echo", "hi"])
    assert argv[0] == "unshare" and "-n" in argv and argv[-2:] == ["echo", "hi"]
