"""Qualisys (the thesis's system, §9.3) through the QTM real-time protocol library ``qtm-rt``.

``qtm-rt`` is asyncio-native: its protocol callbacks run on the loop thread, so frames are handed to
``on_frame`` directly. Conversion (``pose_from_qtm``): QTM 6D positions are millimetres, the
rotation is nine floats column by column (body -> world), untracked bodies are NaN; the QTM world
is z-up (its L-frame calibration) and taken as ENU per ``MocapConfig.up_axis``. Capture times are
QTM's ``timestamp`` (microseconds on the QTM clock), never the arrival time.

Reconnection: after the first connection (``start``, which raises ``MocapConnectError`` if QTM cannot be reached),
a supervising task keeps the stream alive. When QTM closes the connection (a QTM restart, a new measurement) or
goes silent for ``silence_timeout_s`` with the TCP connection still open (a hung QTM), the source drops the
connection and reconnects with exponential backoff (``backoff_initial_s`` doubling up to ``backoff_max_s``),
fetches the 6DOF body names again (they may have changed) and resumes streaming. ``stats()`` meanwhile shows the
outage: ``age_s`` grows and ``rate_hz`` falls to 0 (``FrameChecker.stats``); ``reconnects`` counts the
connections made after the first, ``connected`` says whether one is up now.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from typing import Any

from controllers.types import Vec3
from groundstation.messages import MocapFrame, MocapPose, MocapStats
from groundstation.mocap.bodies import BodyTable, deliver
from groundstation.mocap.checks import FrameChecker, Verdict
from groundstation.mocap.config import MocapConfig, UpAxis
from groundstation.mocap.convert import (
    NAN3,
    NAN4,
    Quat,
    column_major_to_rows,
    is_rotation,
    quat_from_matrix,
    to_enu,
)
from groundstation.mocap.udp import parse_host_port

log = logging.getLogger(__name__)
QTM_PORT = 22223  # little-endian RT port
QTM_PROTOCOL_VERSION = "1.20"


class MocapConnectError(ConnectionError):
    """The mocap system could not be reached or refused the request (reason in the message)."""


def body_names_from_6d_xml(xml: bytes | str) -> list[str]:
    """Names of the 6DOF bodies, in QTM's order, from ``getparameters 6d`` XML."""
    root = ET.fromstring(xml)
    six = root.find("The_6D")
    if six is None:
        raise MocapConnectError("QTM parameters have no The_6D section (no 6DOF bodies defined?)")
    names = []
    for body in six.iter("Body"):
        name = body.findtext("Name")
        if name is not None:
            names.append(name.strip())
    return names


def pose_from_qtm(position_mm: Sequence[float], rotation9: Sequence[float], up: UpAxis) -> tuple[bool, Vec3, Quat]:
    """One QTM 6D body -> (tracked, p_m ENU, q_wxyz body->world ENU)."""
    vals = (*position_mm, *rotation9)
    if not all(math.isfinite(v) for v in vals):
        return False, NAN3, NAN4
    p = (position_mm[0] * 1e-3, position_mm[1] * 1e-3, position_mm[2] * 1e-3)
    R = column_major_to_rows(tuple(rotation9))
    if not is_rotation(R):
        return False, NAN3, NAN4
    try:
        q = quat_from_matrix(R)
        p_enu, q_enu = to_enu(p, q, up)
    except ValueError:
        return False, NAN3, NAN4
    return True, p_enu, q_enu


class QualisysSource:
    """``MocapSource`` for QTM. ``address`` is 'host[:port]' (port 22223 by default)."""

    name = "qualisys"

    def __init__(self, cfg: MocapConfig, arrival_clock: Callable[[], float] = time.monotonic,
                 connect_timeout_s: float = 5.0, backoff_initial_s: float = 0.5, backoff_max_s: float = 10.0,
                 silence_timeout_s: float = 3.0) -> None:
        self.cfg = cfg
        self._clock = arrival_clock
        self._timeout = connect_timeout_s
        self._backoff0 = backoff_initial_s
        self._backoff_max = max(backoff_initial_s, backoff_max_s)
        self._silence_s = silence_timeout_s
        self._supervisor: asyncio.Task[None] | None = None
        self._last_packet_s = -math.inf  # arrival clock of the latest packet of any kind, s
        self.reconnects = 0  # connections made after the first (QTM restarts, network outages)
        self.last_error = ""  # why the latest connection attempt or connection failed ("" : none)
        self._bodies = BodyTable(cfg)
        self.checker = FrameChecker(cfg.stale_timeout_s, cfg.clocks_comparable)
        self._conn: Any = None
        self._names: list[str] = []
        self._ids: list[int] = []
        self._on_frame: Callable[[MocapFrame], None] | None = None
        self.connected = False

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        self._on_frame = on_frame
        await self._connect()
        self._supervisor = asyncio.get_running_loop().create_task(self._keep_alive(), name="qtm-reconnect")

    async def _connect(self) -> None:
        """One connection: connect, read the 6DOF body names, start streaming (``MocapConnectError`` if any fails)."""
        import qtm_rt  # lazy: only this source needs it

        host, port = parse_host_port(self.cfg.address, QTM_PORT)
        try:
            conn = await asyncio.wait_for(
                qtm_rt.connect(host, port=port, version=QTM_PROTOCOL_VERSION, timeout=self._timeout,
                               on_disconnect=self._on_disconnect),
                self._timeout)
        except (TimeoutError, OSError) as exc:
            raise MocapConnectError(f"QTM at {host}:{port}: {exc!r}") from exc
        if conn is None:
            raise MocapConnectError(f"QTM at {host}:{port}: connection refused or version {QTM_PROTOCOL_VERSION} "
                                    "not accepted")
        self._conn = conn
        self.connected = True
        try:
            xml = await conn.get_parameters(parameters=["6d"])
            self._names = body_names_from_6d_xml(xml)
            # configured bodies get their configured id; others 1000 + QTM index
            self._ids = [self._bodies.id_for_name(n, 1000 + i) for i, n in enumerate(self._names)]
            missing = [b.name for b in self.cfg.bodies if b.name not in self._names]
            if missing:
                log.warning("QTM has no 6DOF body named %s (it has %s)", missing, self._names)
            self._last_packet_s = self._clock()  # the silence watchdog counts from the start of the stream
            await conn.stream_frames(frames="allframes", components=["6d"], on_packet=self.handle_packet)
        except Exception as exc:
            conn.disconnect()
            self.connected = False
            self._conn = None
            raise MocapConnectError(f"QTM at {host}:{port}: {exc!r}") from exc

    async def _keep_alive(self) -> None:
        """Watch the connection; reconnect with exponential backoff when QTM closed it or went silent."""
        backoff = self._backoff0
        while True:
            await asyncio.sleep(min(0.2, self._backoff0))
            if self.connected and self._clock() - self._last_packet_s > self._silence_s:
                self.last_error = f"no data from QTM for {self._clock() - self._last_packet_s:.1f} s"
                log.warning("QTM: %s: dropping the connection, reconnecting in %.1f s", self.last_error, backoff)
                self._drop()
                await asyncio.sleep(backoff)  # a QTM that accepts but never streams is not retried in a tight loop
                backoff = min(2.0 * backoff, self._backoff_max)
            if self.connected:
                if self.checker.frames and self._clock() - self._last_packet_s < self._silence_s:
                    backoff = self._backoff0  # streaming again
                continue
            self._drop()
            try:
                await self._connect()
            except MocapConnectError as exc:
                self.last_error = str(exc)
                log.warning("QTM reconnect failed (next try in %.1f s): %s", backoff, exc)
                await asyncio.sleep(backoff)
                backoff = min(2.0 * backoff, self._backoff_max)
                continue
            self.reconnects += 1
            self.last_error = ""
            log.warning("QTM reconnected (reconnect %d)", self.reconnects)

    def _drop(self) -> None:
        conn, self._conn = self._conn, None
        self.connected = False
        if conn is not None:
            try:
                conn.disconnect()
            except Exception as exc:
                log.debug("QTM disconnect: %r", exc)

    def _on_disconnect(self, exc: Exception | None) -> None:
        self.connected = False
        self.last_error = f"QTM disconnected: {exc!r}"
        log.warning("QTM disconnected: %r", exc)

    async def stop(self) -> None:
        task, self._supervisor = self._supervisor, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if self._conn is not None:
            try:
                if self.connected:
                    await asyncio.wait_for(self._conn.stream_frames_stop(), 1.0)
            except Exception as exc:
                log.debug("QTM stream stop: %r", exc)
            self._conn.disconnect()
            self._conn = None
        self.connected = False
        self._on_frame = None

    def stats(self) -> MocapStats:
        return self.checker.stats(self._clock())

    def is_stale(self) -> bool:
        return self.checker.is_stale(self._clock())

    def handle_packet(self, packet: Any) -> MocapFrame | None:
        """One QTM data packet (``qtm_rt.QRTPacket``) -> checked ``MocapFrame`` delivered to ``on_frame``."""
        t_arrival = self._clock()
        self._last_packet_s = t_arrival
        try:
            t_mocap = packet.timestamp * 1e-6  # QTM timestamp: microseconds
            frame_raw = int(packet.framenumber)
            got = packet.get_6d()
            bodies = got[1] if got is not None else []
        except Exception as exc:  # truncated / malformed component
            self.checker.bad_packet()
            log.debug("bad QTM packet: %r", exc)
            return None
        verdict, frame_no = self.checker.check(frame_raw, t_mocap, t_arrival)
        if verdict is not Verdict.OK:
            return None
        poses = []
        for i, (pos, rot) in enumerate(bodies):
            name = self._names[i] if i < len(self._names) else f"body{i}"
            bid = self._ids[i] if i < len(self._ids) else 1000 + i
            tracked, p, q = pose_from_qtm((pos.x, pos.y, pos.z), rot.matrix, self.cfg.up_axis)
            poses.append(MocapPose(bid, name, frame_no, t_mocap, t_arrival, p, q, tracked))
        return deliver(self._bodies.assemble(frame_no, t_mocap, t_arrival, poses), self._on_frame)
