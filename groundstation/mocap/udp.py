"""The project's UDP mocap receiver (MCP1 datagrams, decoded by ``groundstation.mocap.wire``).

An asyncio datagram endpoint: datagrams are handled on the loop thread as they arrive, checked
(duplicates, out-of-order, stale, a capture time ahead of the arrival clock; see ``checks``), named by the
settings and handed to ``on_frame``. Malformed datagrams are counted and dropped. MCP1 is already ENU/FLU, so
no frame conversion.

Anyone who can reach the port can send it a frame (docs/reliability.md §Threat model, Mocap). Defences here:
``mocap.source`` pins the sender (a configured address, or the first sender of a valid frame): other senders'
datagrams are counted (``MocapStats.foreign``) and dropped before they are decoded; ``mocap.max_lead_s`` bounds
how far a capture time may lead the arrival clock's prediction, and the ordering watermark moves by the
stream's agreement only (``checks.FrameChecker``).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import replace

from groundstation.messages import MocapFrame, MocapPose, MocapStats
from groundstation.mocap.bodies import BodyTable, deliver
from groundstation.mocap.checks import FrameChecker, Verdict
from groundstation.mocap.config import SOURCE_FIRST, MocapConfig, parse_source
from groundstation.mocap.convert import NAN3, NAN4
from groundstation.mocap.wire import WireError, decode

log = logging.getLogger(__name__)


def parse_host_port(address: str, default_port: int) -> tuple[str, int]:
    """'host:port' / 'host' / ':port' -> (host, port)."""
    host, sep, port = address.rpartition(":")
    if not sep:
        return address or "0.0.0.0", default_port
    return host or "0.0.0.0", int(port)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpMocapSource) -> None:
        self._owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self._owner.handle_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.warning("mocap udp socket error: %r", exc)


class UdpMocapSource:
    """``MocapSource`` for MCP1 over UDP. ``arrival_clock`` is the receiver's monotonic clock."""

    name = "udp"

    def __init__(self, cfg: MocapConfig, arrival_clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self._clock = arrival_clock
        self._bodies = BodyTable(cfg)
        self.checker = FrameChecker(cfg.stale_timeout_s, cfg.clocks_comparable, max_lead_s=cfg.max_lead_s,
                                    slew=cfg.capture_rate_max - 1.0)
        # the pinned sender: (host, port or None for any port), None for any sender; "first": set by the first
        # sender of an accepted frame
        self._pin_first = cfg.source == SOURCE_FIRST
        self._pin: tuple[str, int | None] | None = None if self._pin_first else parse_source(cfg.source)
        self.foreign = 0
        self._on_frame: Callable[[MocapFrame], None] | None = None
        self._transport: asyncio.DatagramTransport | None = None

    @property
    def bound_address(self) -> tuple[str, int] | None:
        if self._transport is None:
            return None
        addr = self._transport.get_extra_info("sockname")
        return (addr[0], addr[1])

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        self._on_frame = on_frame
        host, port = parse_host_port(self.cfg.address, 5005)
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), local_addr=(host, port))
        self._transport = transport

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        self._on_frame = None

    @property
    def pinned_sender(self) -> tuple[str, int | None] | None:
        return self._pin

    def stats(self) -> MocapStats:
        st = self.checker.stats(self._clock())
        return replace(st, foreign=st.foreign + self.foreign) if self.foreign else st

    def is_stale(self) -> bool:
        return self.checker.is_stale(self._clock())

    def handle_datagram(self, data: bytes, addr: tuple[str, int] | None = None) -> MocapFrame | None:
        """Decode, check and deliver one datagram from ``addr``; returns the frame delivered (None if dropped)."""
        pin = self._pin
        if pin is not None and (addr is None or addr[0] != pin[0] or (pin[1] is not None and addr[1] != pin[1])):
            self.foreign += 1
            return None
        t_arrival = self._clock()
        try:
            wf = decode(data)
        except WireError as exc:
            self.checker.bad_packet()
            log.debug("bad mocap datagram: %s", exc)
            return None
        t_mocap = wf.t_capture_us * 1e-6
        verdict, frame_no = self.checker.check(wf.frame, t_mocap, t_arrival, addr)
        if verdict is not Verdict.OK:
            return None
        if self._pin_first and addr is not None:
            self._pin_first = False
            self._pin = (addr[0], addr[1])
            log.info("mocap: pinned to the first sender %s:%d (mocap.source 'first')", addr[0], addr[1])
        resolve = self._bodies.resolve
        poses = []
        for b in wf.bodies:
            bid, name = resolve(b.body_id, b.name)
            poses.append(MocapPose(body_id=bid, name=name, frame=frame_no, t_mocap_s=t_mocap, t_arrival_s=t_arrival,
                                   p_m=b.p_m if b.tracked else NAN3, q_wxyz=b.q_wxyz if b.tracked else NAN4,
                                   tracked=b.tracked))
        return deliver(self._bodies.assemble(frame_no, t_mocap, t_arrival, poses), self._on_frame)
