"""The lockstep wait (``SimVehicle._poll_ack``): whatever the gap between the GCS's commands and its ack, the frame
waits for the ack, applies everything that came before it, and the flight is the same bit for bit.

A raw-socket GCS flies a fixed script: per mocap frame an RC override (the throttle and yaw stick change), on
some frames a HEARTBEAT between the override and the ack, then the TIMESYNC ack after a gap: none, a few
microseconds (often while the vehicle still handles the override), or milliseconds (the vehicle blocks again).
While the GCS holds the ack, no new frame may arrive. The mocap bytes and the vehicle's final state must not
depend on the gaps. Wall-clock gaps only shape the arrival pattern; nothing here asserts a duration.
"""

from __future__ import annotations

import socket
import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.mavlink_fast import FramePacker
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

FRAMES = 160


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf += bytes(b)


def _fly(gaps_s: tuple[float, ...]) -> tuple[list[bytes], tuple[object, ...], object]:
    """The script with the ack of frame n sent ``gaps_s[n % len(gaps_s)]`` after the override."""
    mocap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mocap.bind(("127.0.0.1", 0))
    mocap.settimeout(10.0)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, seed=3,
                                    params=(("ACRO_TRAINER", 0),),
                                    mocap=MocapStreamConfig(target=mocap.getsockname())))
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    rc = FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190)
    ts = FramePacker(mavlink2.MAVLink_timesync_message, 255, 190)

    def fast(pk: FramePacker, *fields: int) -> bytes:
        b = pk.pack(mav.seq, *fields)
        mav.seq = (mav.seq + 1) % 256
        return b

    def slow(msg: object) -> bytes:
        sink.buf = b""
        mav.send(msg)
        return sink.buf

    frames: list[bytes] = []
    v.start()
    try:
        addr = v.mavlink_address
        for n in range(FRAMES):
            data = mocap.recv(65535)
            frames.append(data)
            t_us = struct.unpack_from("<Q", data, 12)[0]
            thr, yaw = (1000, 1500) if n < 40 else (1580 + (n % 7) * 5, 1460 + (n % 11) * 8)
            out.sendto(fast(rc, 1, 1, 1500, 1500, thr, yaw, 0, 1500, 1000, 0, *(0,) * 10), addr)
            if n == 10:
                out.sendto(slow(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 1, 0, 0, 0, 0, 0)),
                           addr)
            if n == 30:
                out.sendto(slow(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0,
                                                        0, 0, 0)), addr)
            if n % 9 == 4:  # a datagram that is neither hot nor the ack between the two
                out.sendto(slow(mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)),
                           addr)
            gap = gaps_s[n % len(gaps_s)]
            if gap > 0.0:
                t_end = time.perf_counter() + gap
                while time.perf_counter() < t_end:
                    pass
                mocap.settimeout(0.0)
                try:
                    early = mocap.recv(65535)
                except BlockingIOError:
                    early = None
                mocap.settimeout(10.0)
                assert early is None, f"frame {n + 1} sent before the ack of frame {n}"
            if n < FRAMES - 1:  # the last ack is held: the vehicle waits at that frame while it is read
                out.sendto(fast(ts, 0, t_us * 1000), addr)
        stats = v.stats()
        state = v.call(lambda ph: ph.state())
        armed = v.autopilot.armed
    finally:
        v.stop()
        assert v.join(5.0)
        mocap.close()
        out.close()
    assert v.error is None, v.error
    assert armed and stats.lockstep_acks == FRAMES - 1 and stats.mavlink_bad == 0, stats
    return frames, (state,), stats


def test_any_gap_before_the_ack_gives_the_same_flight() -> None:
    ref_frames, ref_state, _ = _fly((0.0,))
    frames, state, stats = _fly((0.0, 5e-6, 2e-3, 0.0, 10e-3))
    assert len(frames) == len(ref_frames) == FRAMES
    assert frames == ref_frames  # every mocap datagram, bit for bit
    assert state == ref_state
    assert stats.lockstep_blocked_s > 0.0  # type: ignore[attr-defined]
    z = struct.unpack_from("<d", frames[-1], 60)[0]
    assert z > 0.3, "the script's vehicle flew"


def test_ack_wait_without_poll_object_is_the_same_flight(monkeypatch: object) -> None:
    """The fallback wait (``select``, where ``select.poll`` is missing) flies the same script identically."""
    ref_frames, ref_state, _ = _fly((0.0, 2e-3))
    orig_init = SimVehicle.__init__

    def no_poll(self: SimVehicle, *a: object, **k: object) -> None:
        orig_init(self, *a, **k)  # type: ignore[arg-type]
        self._poller = None

    monkeypatch.setattr(SimVehicle, "__init__", no_poll)  # type: ignore[attr-defined]
    frames, state, _ = _fly((0.0, 2e-3))
    assert frames == ref_frames and state == ref_state
