"""MCP1 UDP receiver on loopback: several bodies, malformed datagrams, duplicates, reordering,
staleness, rate and latency (mocap timestamps; arrival clock injected so nothing depends on wall time)."""

from __future__ import annotations

import math
import socket
from collections.abc import Callable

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


# ------------------------------------------------------------------------------ forged frames (issue 16, item 5)
GENUINE = ("127.0.0.1", 40000)
FORGER = ("127.0.0.1", 40001)


def _stream(src: UdpMocapSource, clock: ManualClock, got: list[MocapFrame], k0: int, n: int,
            forge: Callable[[int, float], list[bytes]] | None = None, rate_hz: float = 100.0,
            forger: tuple[str, int] = FORGER) -> int:
    """``n`` genuine frames from k0 (capture 0.01 k s, arriving 1000 s + capture + 2 ms on the receiver's clock);
    ``forge(k, t)``: datagrams the forger sends just after frame k. Returns the genuine frames delivered."""
    delivered = 0
    for k in range(k0, k0 + n):
        t = k / rate_hz
        clock.t = 1000.0 + t + 0.002
        if src.handle_datagram(frame(k, t), GENUINE) is not None:
            delivered += 1
        for j, data in enumerate(forge(k, t) if forge else ()):
            clock.t = 1000.0 + t + 0.002 + 1e-5 * (j + 1)
            out = src.handle_datagram(data, forger)
            if out is not None:
                got.append(out)
    return delivered


def test_a_future_capture_time_does_not_hold_the_genuine_frames_back() -> None:
    """One datagram with no bodies and a capture time 0.9 s ahead (before: the next 90 genuine frames were dropped as
    out of order; in the attack on the running station 126, then mocap_lost and a landing), and one every 0.9 s."""
    clock, got = ManualClock(), []
    src = UdpMocapSource(cfg(), clock)
    assert _stream(src, clock, got, 0, 50) == 50
    every = lambda k, t: [frame(10**6 + k, t + 0.9, ())] if k % 90 == 0 else []  # noqa: E731
    assert _stream(src, clock, got, 50, 400, every) == 400  # every genuine frame delivered
    assert got == [] and src.stats().future == 4 and src.stats().out_of_order == 0


def test_frames_of_another_sender_move_nothing() -> None:
    """Forged frames 40 ms ahead (inside the bound) after every genuine frame, from another address: dropped
    (``foreign``), the genuine stream goes on."""
    clock, got = ManualClock(), []
    src = UdpMocapSource(cfg(max_lead_s=0.05), clock)
    _stream(src, clock, got, 0, 50)
    assert _stream(src, clock, got, 50, 200, lambda k, t: [frame(10**6 + k, t + 0.04, ())]) == 200
    assert got == [] and src.stats().foreign == 200


def test_a_spoofed_frame_inside_the_lead_bound_holds_back_at_most_the_frame_in_flight() -> None:
    """The same from the genuine sender's own address (spoofed): delivered, but the watermark moves to the
    prediction of now, not to their capture time, so the genuine stream goes on."""
    clock, got = ManualClock(), []
    src = UdpMocapSource(cfg(max_lead_s=0.05), clock)
    _stream(src, clock, got, 0, 50)
    assert _stream(src, clock, got, 50, 200, lambda k, t: [frame(10**6 + k, t + 0.04, ())], forger=GENUINE) == 200
    assert len(got) == 200


def test_a_forged_timeline_never_displaces_a_stream_that_goes_on() -> None:
    """Ten forged frames after every genuine one, consistent with each other on a clock 0.9 s ahead (or 0.4 s
    behind): every genuine frame delivered, no restart."""
    for shift in (0.9, -0.4):
        clock, got = ManualClock(), []
        src = UdpMocapSource(cfg(), clock)
        _stream(src, clock, got, 0, 50)
        forged = lambda k, t: [frame(10**6 + 10 * k + j, t + shift + 0.001 * j, ()) for j in range(10)]  # noqa: B023, E731
        assert _stream(src, clock, got, 50, 300, forged) == 300
        assert got == [] and src.checker.restarts == 0


def test_a_restarted_capture_clock_is_taken_by_agreement() -> None:
    """The mocap restarted (capture time 1000 s back): after the old timeline is silent and 3 frames agree on
    the new one, the stream goes on (a few frames lost, well inside the mocap timeout)."""
    clock, got = ManualClock(), []
    src = UdpMocapSource(cfg(), clock)
    _stream(src, clock, got, 100_000, 50)  # capture 1000 s on
    out = []
    for k in range(20):  # restarted at capture 0, arriving right after the old stream's last frame
        clock.t = 1000.0 + 1000.5 + 0.01 * k
        out.append(src.handle_datagram(frame(k, 0.01 * k), GENUINE) is not None)
    assert src.checker.restarts == 1
    assert out.index(True) <= 4 and all(out[out.index(True):])


def test_a_forged_first_frame_is_replaced_by_the_stream() -> None:
    clock = ManualClock()
    src = UdpMocapSource(cfg(), clock)
    clock.t = 999.0
    assert src.handle_datagram(frame(0, 50.0, ()), FORGER) is not None  # forged, first: anchors
    delivered = [src.handle_datagram(frame(k, 0.01 * k), GENUINE) is not None
                 for k in range(1, 30) if not setattr(clock, "t", 1000.0 + 0.01 * k)]
    assert delivered.index(True) <= 4 and all(delivered[delivered.index(True):])


def test_source_pinning() -> None:
    clock = ManualClock(1000.0)
    pinned = UdpMocapSource(cfg(source="127.0.0.1:40000"), clock)
    assert pinned.handle_datagram(frame(1, 0.0), FORGER) is None
    assert pinned.handle_datagram(frame(1, 0.0), GENUINE) is not None
    assert pinned.stats().foreign == 1 and pinned.stats().bad_packets == 0  # dropped before decoding
    host_only = UdpMocapSource(cfg(source="127.0.0.1"), clock)
    assert host_only.handle_datagram(frame(1, 0.0), FORGER) is not None  # any port of that host
    assert host_only.handle_datagram(frame(2, 0.01), ("10.0.0.9", 40000)) is None
    first = UdpMocapSource(cfg(source="first"), clock)
    assert first.handle_datagram(b"junk", FORGER) is None  # junk does not pin
    assert first.pinned_sender is None
    assert first.handle_datagram(frame(1, 0.0), GENUINE) is not None
    assert first.pinned_sender == GENUINE
    assert first.handle_datagram(frame(2, 0.01), FORGER) is None and first.stats().foreign == 1


@pytest.mark.parametrize("address", ["0", "", "foo:5005", "1.2.3.4:70000", "127.0.0.1:x", "[::1"])
def test_unusable_mocap_addresses_are_refused_clearly(address: str) -> None:
    """Issue 16: a mocap address of "0" was accepted and the mocap silently disappeared."""
    with pytest.raises(ValueError, match="mocap.address"):
        MocapConfig(address=address)
    for good in ("0.0.0.0:5005", "127.0.0.1:0", ":5005", "[::1]:5005", "localhost:6000"):
        MocapConfig(address=good)
    with pytest.raises(ValueError, match="mocap.address"):
        MocapConfig(kind=MocapKind.QUALISYS, address="0")
    with pytest.raises(ValueError, match="mocap.source"):
        MocapConfig(source="somewhere")
