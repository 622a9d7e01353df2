"""MCP1 UDP receiver on loopback: several bodies, malformed datagrams, duplicates, reordering,
staleness, rate and latency (mocap timestamps; arrival clock injected so nothing depends on wall time)."""

from __future__ import annotations

import math
import socket

import pytest
from async_helpers import run, until

from groundstation.messages import MocapFrame
from groundstation.mocap.checks import FrameChecker, Verdict
from groundstation.mocap.config import BodyConfig, BodyRole, MocapConfig, MocapKind
from groundstation.mocap.factory import make_mocap_source
from groundstation.mocap.udp import UdpMocapSource
from groundstation.mocap.wire import WireBody, WireFrame, encode

Q0 = (1.0, 0.0, 0.0, 0.0)


class ManualClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def cfg(**kw: object) -> MocapConfig:
    return MocapConfig(address="127.0.0.1:0", bodies=(
        BodyConfig(id=1, name="vehicle", role=BodyRole.VEHICLE),
        BodyConfig(id=7, name="box", role=BodyRole.LOAD),
        BodyConfig(id=9, name="goal", role=BodyRole.TARGET)), **kw)  # type: ignore[arg-type]


def frame(n: int, t_s: float, bodies: tuple[WireBody, ...] | None = None) -> bytes:
    if bodies is None:
        bodies = (WireBody(1, "quad", True, (0.1 * n, 0.0, 1.0), Q0),
                  WireBody(7, "box", True, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    return encode(WireFrame(n, int(round(t_s * 1e6)), bodies))




def test_loopback_multi_body_malformed_duplicates_reordered_stale() -> None:
    clock = ManualClock(50.0)

    async def body() -> None:
        got: list[MocapFrame] = []
        src = UdpMocapSource(cfg(stale_timeout_s=0.1), clock)
        await src.start(got.append)
        addr = src.bound_address
        assert addr is not None
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = 0

        async def send(data: bytes, t_arrival: float) -> None:
            nonlocal sent
            clock.t = t_arrival
            tx.sendto(data, addr)
            sent += 1
            n = sent
            assert await until(lambda: src.stats().frames + src.stats().bad_packets + src.stats().duplicates
                               + src.stats().out_of_order >= n)

        try:
            for k in range(10):  # 100 Hz on the mocap clock
                await send(frame(k, 1.0 + 0.01 * k), 50.0 + 0.01 * k)
            f = got[-1]
            assert [b.body_id for b in f.bodies] == [1, 7, 9]  # configured order, goal missing
            veh, box, goal = f.bodies
            assert veh.name == "vehicle" and veh.tracked and veh.p_m == pytest.approx((0.9, 0.0, 1.0))
            assert box.q_wxyz == (0.0, 0.0, 0.0, 1.0)
            assert not goal.tracked and math.isnan(goal.p_m[0])  # configured but not sent: untracked
            assert f.t_mocap_s == pytest.approx(1.09) and veh.t_arrival_s == pytest.approx(50.09)
            assert f.frame == 9 and f.body(7) is box
            # malformed: too short, bad CRC, bad magic, random bytes
            good = frame(10, 1.10)
            for bad in (b"MCP1", good[:-1] + bytes([good[-1] ^ 1]), b"XXXX" + good[4:], bytes(200)):
                await send(bad, 50.1)
            assert src.stats().bad_packets == 4
            await send(frame(9, 1.09), 50.1)  # duplicate (resent)
            await send(frame(8, 1.08), 50.1)  # out of order (older)
            st = src.stats()
            assert st.duplicates == 1 and st.out_of_order == 1 and st.frames == 10 and len(got) == 10
            await send(frame(10, 1.10), 50.1)
            assert len(got) == 11
            assert st.rate_hz == pytest.approx(100.0, rel=1e-6)  # from mocap timestamps
            # stale: nothing for 0.3 s of arrival time, then a frame
            clock.t = 50.45
            assert src.is_stale() and src.stats().age_s == pytest.approx(0.35)
            await send(frame(11, 1.11), 50.45)
            assert src.stats().stale == 1 and not src.is_stale()
        finally:
            tx.close()
            await src.stop()

    run(body)


def test_latency_with_comparable_and_uncomparable_clocks() -> None:
    c = FrameChecker(stale_timeout_s=0.1, clocks_comparable=True)
    for k in range(20):
        assert c.check(k, 10.0 + 0.01 * k, 10.0 + 0.01 * k + 0.004)[0] is Verdict.OK
    assert c.stats().latency_ms == pytest.approx(4.0)
    assert c.stats().latency_excess_ms == pytest.approx(0.0, abs=1e-9)
    # a frame already older than the stale timeout on arrival is dropped as stale
    assert c.check(99, 10.5, 10.7)[0] is Verdict.STALE
    u = FrameChecker(stale_timeout_s=0.1, clocks_comparable=False)
    for k in range(20):
        u.check(k, 0.01 * k, 1000.0 + 0.01 * k + (0.002 if k == 19 else 0.0))  # offset 1000 s: other clock
    st = u.stats()
    assert math.isnan(st.latency_ms)
    assert st.latency_excess_ms == pytest.approx(2.0)


def test_frame_numbers_unwrap_and_capture_restart() -> None:
    c = FrameChecker(stale_timeout_s=1.0)
    assert c.check(2**32 - 2, 1.0, 1.0) == (Verdict.OK, 2**32 - 2)
    assert c.check(2**32 - 1, 1.01, 1.01) == (Verdict.OK, 2**32 - 1)
    assert c.check(0, 1.02, 1.02) == (Verdict.OK, 2**32)  # wrapped: still increasing
    v, n = c.check(5, 0.0, 1.03)  # capture clock restarted (jump back > 1 s)
    assert v is Verdict.OK and n > 2**32 and c.restarts == 1
    assert c.check(6, 0.01, 1.04)[0] is Verdict.OK
    assert c.check(6, math.nan, 1.05)[0] is not Verdict.OK


def test_untracked_body_flag_passes_through() -> None:
    src = UdpMocapSource(cfg(), ManualClock(1.0))
    out = src.handle_datagram(frame(1, 0.5, (WireBody(1, "vehicle", False, (0.0, 0.0, 0.0), Q0),)))
    assert out is not None
    veh = out.body(1)
    assert veh is not None and not veh.tracked and all(math.isnan(v) for v in veh.q_wxyz)


def test_callback_errors_do_not_kill_the_receiver() -> None:
    def boom(_: MocapFrame) -> None:
        raise RuntimeError("consumer bug")

    src = UdpMocapSource(cfg(), ManualClock(1.0))
    src._on_frame = boom  # as after start()
    assert src.handle_datagram(frame(1, 0.5)) is not None
    assert src.handle_datagram(frame(2, 0.51)) is not None


def test_factory_chooses_by_kind() -> None:
    assert make_mocap_source(MocapConfig(kind=MocapKind.UDP)).name == "udp"
    assert make_mocap_source(MocapConfig(kind=MocapKind.QUALISYS, address="127.0.0.1")).name == "qualisys"
    assert make_mocap_source(MocapConfig(kind=MocapKind.MOTIONCAPTURE, address="vicon:10.0.0.1")).name == \
        "motioncapture"
    with pytest.raises(ValueError):
        make_mocap_source(MocapConfig(kind=MocapKind.MOTIONCAPTURE, address=":10.0.0.1"))
    with pytest.raises(ValueError):
        MocapConfig(bodies=(BodyConfig(id=1, name="a"), BodyConfig(id=1, name="b")))


def test_bodies_matched_by_id_then_by_name() -> None:
    src = UdpMocapSource(cfg(), ManualClock(1.0))
    out = src.handle_datagram(frame(1, 0.5, (WireBody(42, "box", True, (1.0, 0.0, 0.0), Q0),  # id unknown, name known
                                             WireBody(1, "rigid_body_1", True, (0.0, 0.0, 1.0), Q0),
                                             WireBody(77, "stray", True, (5.0, 5.0, 5.0), Q0))))
    assert out is not None
    assert [(b.body_id, b.name) for b in out.bodies] == [(1, "vehicle"), (7, "box"), (9, "goal"), (77, "stray")]
    box = out.body(7)
    assert box is not None and box.p_m == (1.0, 0.0, 0.0)
