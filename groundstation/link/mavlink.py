"""``MavlinkLink``: the vehicle over MAVLink 2 (the only ground-station module importing pymavlink).

* Any pymavlink connection string: ``udpin:``/``udpout:``/``tcp:``/``tcpin:`` host:port, or a serial
  device ``/dev/ttyUSB0,57600``.
* Never blocks the event loop: the connection's fd is watched with ``loop.add_reader`` (one
  non-blocking read burst per wake-up); without an fd, one reader thread hands messages over with
  ``call_soon_threadsafe``. Sends are immediate. Opening a TCP/serial connection runs in a thread.
* Periodic work (GCS heartbeat at 1 Hz as sysid 255 / compid 190, link-loss detection) is timed on the
  injected ``Clock``: in lockstep it follows simulated time. It is serviced on every send, every
  ``lockstep_ack`` and by a 20 Hz housekeeping task.
* Arm / disarm / mode / land are ``async`` with COMMAND_ACK, per-attempt timeouts and retries.
* Parameters the preflight needs are read with PARAM_REQUEST_READ (retried until the deadline);
  ``groundstation.link.params`` checks them; fixes are PARAM_SET only when ``fix_params`` is set.
* Bytes that are not MAVLink are counted (``LinkStatus.packets_bad``), never raised.
* **One autopilot** (UDP; docs/reliability.md §Threat model): the link is pinned to one sender's address, the
  configured ``peer`` or the first valid autopilot (CRC and signature good, ``target_system`` /
  ``target_component``, an autopilot's HEARTBEAT). Datagrams from any other address are dropped before parsing
  and counted (``LinkStatus.packets_foreign``); there is no client list (pymavlink's ``udpin`` adds every sender
  as a permanent client and sends it the command stream): commands go to the pinned peer only, and the cost of a
  datagram does not depend on how many senders there are.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import math
import os
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from controllers._fastinit import fast_constructor
from groundstation.interfaces import Clock, CommandReply, CommandResult, LinkStatus, RateThrustCommand
from groundstation.link.backends import (
    RC_RELEASE,
    AttitudeTarget,
    AttitudeTargetBackend,
    RcOverride,
    RcOverrideBackend,
)
from groundstation.link.config import AcroRates, CommandBackendKind, LinkConfig, split_host_port
from groundstation.link.params import PreflightReport, check_params, preflight_param_names

os.environ["MAVLINK20"] = "1"  # MAVLink 2 framing (must be set before the dialect is chosen)
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink: Any = mavutil.mavlink

log = logging.getLogger(__name__)

ARDUCOPTER_MODES: dict[str, int] = {name: num for num, name in mavutil.mode_mapping_acm.items()}
_MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)
_FORCE_MAGIC = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2: bypass pre-arm / in-flight checks
_READ_BURST = 256  # messages handled per reader wake-up at most (keeps the loop responsive)
_RECONNECT_S = 1.0  # TCP reconnect period, s
_PREARM_WAIT_S = 5.0  # no SYS_STATUS this long after the first heartbeat: the vehicle does not report pre-arm
_ATT_IGNORE = 0b1000_0000  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE: fly the body rates and thrust
_UDP_MAX = 65535  # largest datagram read
_UDP_BURST = 64  # datagrams read per wake-up at most: a flood delays a tick by one burst, ~0.25 ms (the bench's
# mavlink_attack: 256 gave a period jitter p99 of 0.7-1.0 ms under 10 000 datagrams/s)


class LinkConnectError(ConnectionError):
    """The connection string could not be opened (bad device, port in use, ...)."""


class _Framer:
    """One message type framed directly (MAVLink 2, unsigned): the per-tick path without pymavlink's generic
    message objects. Byte-identical to pymavlink's ``pack`` (tested): the wire order, CRC_EXTRA and the CRC
    (``mcrf4xx``, pymavlink's C implementation from ``fastcrc``) come from pymavlink itself. ``send`` takes the
    payload fields in wire order (``cls.ordered_fieldnames``, arrays flattened); MAVLink 2 trailing-zero
    truncation as pymavlink does it.

    Per payload length the 256 headers (one per sequence number) and the CRC of their bytes after the magic are
    precomputed, so a send is: pack, strip, one CRC call over payload + CRC_EXTRA continued from the header's,
    one concatenation, one write. ``send`` returns False (nothing sent) when the connection signs its output:
    the caller then sends through pymavlink, which signs."""

    __slots__ = ("_mav", "_signing", "_write", "_payload", "_crc_extra", "_msg_id", "_crc", "_n", "_heads",
                 "_head_crcs")

    def __init__(self, conn: Any, cls: Any, write: Any = None) -> None:
        from pymavlink.generator import mavcrc

        self._mav = conn.mav
        self._signing = conn.mav.signing
        self._write = write if write is not None else conn.write
        self._payload = cls.unpacker  # struct in wire order
        self._crc_extra = bytes([cls.crc_extra])
        self._msg_id = (cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16)
        fast = getattr(mavcrc, "mcrf4xx", None)  # None without fastcrc: pymavlink's pure-Python CRC (~17 us)
        self._crc: Any = fast if fast is not None else _slow_crc(mavcrc)
        self._n = -1  # the payload length the tables are for
        self._heads: list[bytes] = []
        self._head_crcs: list[int] = []

    def _tables(self, n: int) -> None:
        mav, crc = self._mav, self._crc
        heads = [bytes((0xFD, n, 0, 0, seq, mav.srcSystem, mav.srcComponent, *self._msg_id)) for seq in range(256)]
        self._heads, self._head_crcs, self._n = heads, [crc(h[1:], 0xFFFF) for h in heads], n

    def send(self, *fields: float) -> bool:
        if self._signing.sign_outgoing:
            return False
        mav = self._mav
        payload = self._payload.pack(*fields).rstrip(b"\0") or b"\0"
        if len(payload) != self._n:
            self._tables(len(payload))
        seq = mav.seq
        crc = self._crc(payload + self._crc_extra, self._head_crcs[seq])
        self._write(self._heads[seq] + payload + _CRC.pack(crc))
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        return True


_CRC = struct.Struct("<H")


class _RcFramer(_Framer):
    """RC_CHANNELS_OVERRIDE with chan9..chan18 not overridden (0) and a non-zero target component: the payload is
    then always chan1..8, target system, target component (18 bytes; the zeros after it truncated, MAVLink 2), so
    the frame is two fixed-layout packs around one CRC call (``send_rc``). Anything else goes through ``send``."""

    __slots__ = ("_body", "_frame", "_extra")

    _BODY = struct.Struct("<8HBBB")  # chan1..8, target system, component, CRC_EXTRA: the CRC's input after the header
    _FRAME = struct.Struct("<10s8HBBH")  # header, chan1..8, target system, component, CRC

    def __init__(self, conn: Any, write: Any = None) -> None:
        cls = mavlink.MAVLink_rc_channels_override_message
        super().__init__(conn, cls, write)
        self._extra = cls.crc_extra
        self._tables(18)
        self._body, self._frame = self._BODY.pack, self._FRAME.pack

    def send_rc(self, pwm: tuple[int, ...], target_system: int, target_component: int) -> bool:
        """Send ch1..ch8 (us); False (nothing sent) when signing (the caller then uses pymavlink)."""
        if self._signing.sign_outgoing:
            return False
        if not target_component or self._n != 18:
            return self.send(*pwm, target_system, target_component, *_RC_TAIL)
        mav = self._mav
        seq = mav.seq
        crc = self._crc(self._body(*pwm, target_system, target_component, self._extra), self._head_crcs[seq])
        self._write(self._frame(self._heads[seq], *pwm, target_system, target_component, crc))
        mav.seq = (seq + 1) % 256
        mav.total_packets_sent += 1
        return True


def _slow_crc(mavcrc: Any) -> Any:
    """``mcrf4xx(buf, crc)`` (continue a CRC-16/MCRF4XX from ``crc``) on pymavlink's pure-Python CRC."""
    def crc(buf: bytes, start: int) -> int:
        c = mavcrc.x25crc()
        c.crc = start
        c.accumulate(buf)
        return int(c.crc)
    return crc


class _PinnedUdp(mavutil.mavudp):  # type: ignore[misc]
    """pymavlink's UDP connection talking to one peer. ``udpin``: no client list (pymavlink's grows by every
    sender, for good with ``udp_timeout`` 0, and ``write`` sends to each): ``write`` sends to ``peer`` only, and
    nothing before one is pinned. ``udpout``: to the destination, as pymavlink. ``recv`` (pymavlink's read path,
    unused by ``MavlinkLink``, which reads datagrams itself) returns the peer's datagrams only."""

    def __init__(self, device: str, input: bool, source_system: int, source_component: int) -> None:  # noqa: A002
        super().__init__(device, input=input, source_system=source_system, source_component=source_component)
        self.peer: tuple[str, int] | None = None

    def recv(self, n: int | None = None) -> bytes:
        while True:
            try:
                data, addr = self.port.recvfrom(_UDP_MAX)
            except OSError:
                return b""
            if addr == self.peer:
                return bytes(data)

    def write(self, buf: bytes) -> None:
        if not self.udp_server:
            super().write(buf)
        elif self.peer is not None:
            try:
                self.port.sendto(buf, self.peer)
            except OSError:
                pass  # best effort, as pymavlink: the next tick sends again


def _reset_parser(mav: Any) -> None:
    """Empty pymavlink's parse buffer: bytes of one sender never join the next sender's datagram."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def _udp_writer(conn: Any) -> Any:
    """For a plain ``udpout:`` connection whose destination pymavlink has resolved (after its first write): a
    ``write`` that sends straight to that address, as ``mavudp.write`` does on that path (send errors dropped,
    as pymavlink drops them: UDP is best effort and the next tick sends again). None otherwise (use
    ``conn.write``)."""
    if not isinstance(conn, mavutil.mavudp) or conn.udp_server or conn.broadcast:
        return None
    dest = conn.destination_addr
    if dest[0] != conn.resolved_destination_addr or not _is_ip(dest[0]):
        return None  # pymavlink would still resolve it on the next write
    sendto = conn.port.sendto

    def write(buf: bytes) -> None:
        try:
            sendto(buf, dest)
        except OSError:
            pass
    return write


def _is_ip(host: str) -> bool:
    try:
        socket.inet_aton(host)
    except OSError:
        return False
    return True


_make_status = fast_constructor(LinkStatus, 15)  # == LinkStatus(*all fifteen fields), faster
_RC_TAIL = (0,) * 10  # chan9..chan18: not overridden


class _MonotonicClock:
    def now_s(self) -> float:
        return time.monotonic()


@dataclass(frozen=True, slots=True)
class StatusText:
    t_s: float  # link clock when received
    severity: int  # MAV_SEVERITY (0 emergency .. 7 debug)
    text: str


def split_serial(url: str) -> tuple[str, int] | None:
    """'/dev/ttyUSB0,57600' -> ('/dev/ttyUSB0', 57600); None for network URLs."""
    if url.startswith(("udp", "tcp", "mcast:", "ws")):
        return None
    if "," in url:
        dev, baud = url.rsplit(",", 1)
        return dev, int(baud)
    return url, 57600


class MavlinkLink:
    """``VehicleLink`` over pymavlink. Construct, ``await start()``, then use from the loop thread."""

    name = "mavlink"

    def __init__(self, cfg: LinkConfig, clock: Clock | None = None) -> None:
        self.cfg = cfg
        # per-tick constants of the (immutable) configuration
        self._rc_backend = cfg.backend is CommandBackendKind.RC_OVERRIDE
        self._min_cmd_period_s = 1.0 / cfg.command_rate_max_hz if cfg.command_rate_max_hz > 0.0 else 0.0
        self._target_sys, self._target_comp = cfg.target_system, cfg.target_component
        self._loss_timeout_s = cfg.link_loss_timeout_s
        # ArduCopter's GCS failsafe (FS_GCS_TIMEOUT, link.gcs_failsafe_timeout_s: 0.3 s) counts the GCS's heartbeats
        # (and, SITL shows, its RC overrides; not SET_ATTITUDE_TARGET): the heartbeat comes 4 times within it
        self._hb_period_s = (min(cfg.heartbeat_period_s, cfg.gcs_failsafe_timeout_s / 4.0)
                             if cfg.station_failsafe_required else cfg.heartbeat_period_s)
        self._clock: Clock = clock if clock is not None else _MonotonicClock()
        self._conn: Any = None
        self._sink: Callable[[bool, bytes], None] | None = None  # traffic tap (set_traffic_sink)
        self._rc_framer: _RcFramer | None = None
        self._att_framer: _Framer | None = None
        self._started = False
        self._reconnect_task: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader_fd: int | None = None
        self._reader_thread: threading.Thread | None = None
        self._stop_thread = threading.Event()
        self._house_task: asyncio.Task[None] | None = None
        self._t0 = self._clock.now_s()
        self._next_hb_s = -math.inf
        self._last_cmd_s = -math.inf
        # vehicle state (written only by the reader, on the loop thread)
        self._hb_t_s = -math.inf  # the autopilot's last HEARTBEAT (clock s)
        self._rx_t_s = -math.inf  # the autopilot's last valid message of any kind (clock s): the liveness
        self._ap_comp = cfg.target_component or -1  # the autopilot's component (from its heartbeat when 0)
        self._armed = False
        self._custom_mode = -1
        self._disarmed_hb = 0  # its heartbeats saying disarmed since the last saying armed
        self._disarmed_t0_s = math.inf  # the first of them (clock s; inf: none)
        # UDP: the autopilot's address (the pin) and what a pin may be (configured host and/or port)
        peer_host, peer_port = split_host_port(cfg.peer) if cfg.peer is not None else (None, None)
        self._peer_host_cfg, self._peer_port_cfg = peer_host, peer_port
        self._peer_ip_cfg: str | None = None  # peer_host_cfg resolved (at open)
        self._peer: tuple[str, int] | None = None
        self._peer_text = ""
        self._foreign = 0
        self._battery_v = math.nan
        self._battery_pct = math.nan
        self._prearm_ok: bool | None = None  # SYS_STATUS pre-arm bit (None: the vehicle does not report it)
        self._sys_status_t_s = -math.inf  # the last SYS_STATUS (clock s): asked for while it does not come
        self._first_hb_t_s = -math.inf  # the autopilot's first HEARTBEAT on this link (clock s)
        self._bad = 0
        self._received = 0
        self._statustext: deque[StatusText] = deque(maxlen=cfg.statustext_max)
        self._text_count = 0
        self._text_view: tuple[str, ...] = ()
        self._text_view_count = 0
        self._last_pwm: tuple[int, ...] = ()
        self._params: dict[str, float] = {}
        self._param_types: dict[str, int] = {}
        self._ack_waiters: dict[int, list[asyncio.Future[tuple[int, int]]]] = {}
        self._param_event = asyncio.Event()
        acro = cfg.acro if cfg.acro is not None else AcroRates()
        # its encode compiled where numba is installed (numba loaded only where a link is built, docs/runtime.md)
        self._rc = RcOverrideBackend(cfg, acro, cfg.thrust.hover_throttle)
        self._att = AttitudeTargetBackend(cfg, cfg.thrust.hover_throttle)
        self.last_rc: RcOverride | None = None
        self.last_attitude_target: AttitudeTarget | None = None

    # --- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        """Open the connection. A TCP vehicle that is not up yet is retried in the background (status:
        disconnected); any other failure raises ``LinkConnectError``."""
        self._loop = asyncio.get_running_loop()
        self._param_event = asyncio.Event()
        self._params.clear()  # a (re)start may reach a rebooted or another vehicle: read its parameters anew
        self._set_peer(None)  # ... and pin it anew
        self._disarmed_hb, self._disarmed_t0_s = 0, math.inf
        self._param_types.clear()
        self._prearm_ok, self._sys_status_t_s, self._first_hb_t_s = None, -math.inf, -math.inf  # (its pre-arm too)
        self._started = True
        try:
            conn = await asyncio.to_thread(self._open)
        except (OSError, ValueError) as exc:
            if not self._stream:
                raise LinkConnectError(f"cannot open {self.cfg.url!r}: {exc!r}") from exc
            log.warning("mavlink %s: %r; retrying every %.1f s", self.cfg.url, exc, _RECONNECT_S)
            self._reconnect_task = asyncio.create_task(self._reconnect(), name="mavlink-reconnect")
        else:
            self._attach(conn)
        self._house_task = asyncio.create_task(self._housekeeping(), name="mavlink-housekeeping")

    @property
    def _stream(self) -> bool:
        return self.cfg.url.startswith("tcp:")

    @property
    def _tcp_server(self) -> bool:
        return self.cfg.url.startswith("tcpin:")

    def _open(self) -> Any:
        serial = split_serial(self.cfg.url)
        kw = {"source_system": self.cfg.source_system, "source_component": self.cfg.source_component,
              "dialect": "ardupilotmega"}
        if serial is not None:
            conn = mavutil.mavlink_connection(serial[0], baud=serial[1], autoreconnect=True, **kw)
        elif self._stream:
            conn = mavutil.mavlink_connection(self.cfg.url, retries=0, reconnect_delay=0.1, autoreconnect=False,
                                              **kw)
        elif self.cfg.url.startswith(("udpin:", "udpout:", "udp:")):
            scheme, _, device = self.cfg.url.partition(":")
            conn = _PinnedUdp(device, input=scheme != "udpout", source_system=self.cfg.source_system,
                              source_component=self.cfg.source_component)
            if self._peer_host_cfg is not None:
                self._peer_ip_cfg = socket.gethostbyname(self._peer_host_cfg)
                if self._peer_port_cfg is not None:  # pinned from the start
                    self._peer = (self._peer_ip_cfg, self._peer_port_cfg)
                    self._peer_text = f"{self._peer[0]}:{self._peer[1]}"
            conn.peer = self._peer
        else:
            conn = mavutil.mavlink_connection(self.cfg.url, **kw)
        conn.mav.robust_parsing = True
        if self.cfg.signing_key_file is not None:  # sign all output, refuse unsigned input but RADIO_STATUS
            from groundstation.link.signing import apply_signing, load_key

            apply_signing(conn.mav, load_key(self.cfg.signing_key_file), clock=self._clock)  # lockstep: sim time
        return conn

    def _attach(self, conn: Any) -> None:
        assert self._loop is not None
        self._conn = conn
        conn.write = self._tapped(conn.write)  # traffic tap: pymavlink's own sends (set_traffic_sink)
        self._service()  # the first heartbeat (pymavlink resolves a udpout destination on its first write)
        if mavlink.WIRE_PROTOCOL_VERSION == "2.0":  # (always: MAVLINK20 is set above) the framers are MAVLink 2
            write = _udp_writer(conn)
            write = self._tapped(write) if write is not None else None  # traffic tap: the framers' direct sends
            self._rc_framer = _RcFramer(conn, write)
            self._att_framer = _Framer(conn, mavlink.MAVLink_set_attitude_target_message, write)
        fd = getattr(conn, "fd", None)
        if isinstance(fd, int) and fd >= 0:
            self._reader_fd = fd
            self._loop.add_reader(fd, self._on_readable)
        else:
            self._stop_thread.clear()
            self._reader_thread = threading.Thread(target=self._thread_reader, name="mavlink-reader", daemon=True)
            self._reader_thread.start()

    def _detach(self) -> None:
        if self._reader_fd is not None and self._loop is not None:
            self._loop.remove_reader(self._reader_fd)
            self._reader_fd = None
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
        self._conn = None
        self._rc_framer = self._att_framer = None

    def _connection_lost(self, why: str) -> None:
        """TCP: the vehicle closed or reset the connection. Drop it and reconnect in the background."""
        self._bad += 1
        log.warning("mavlink %s lost: %s; reconnecting", self.cfg.url, why)
        self._detach()
        if self._started and (self._reconnect_task is None or self._reconnect_task.done()):
            self._reconnect_task = asyncio.get_running_loop().create_task(self._reconnect(), name="mavlink-reconnect")

    async def _reconnect(self) -> None:
        while self._started:
            await asyncio.sleep(_RECONNECT_S)
            try:
                conn = await asyncio.to_thread(self._open)
            except (OSError, ValueError) as exc:
                log.debug("mavlink reconnect %s: %r", self.cfg.url, exc)
                continue
            if not self._started:
                with contextlib.suppress(Exception):
                    conn.close()
                return
            self._attach(conn)
            log.warning("mavlink %s reconnected", self.cfg.url)
            return

    async def stop(self) -> None:
        if not self._started:
            return
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self.release()
        self._started = False
        for task in (self._house_task, self._reconnect_task):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        self._house_task = self._reconnect_task = None
        if self._reader_thread is not None:
            self._stop_thread.set()
            await asyncio.to_thread(self._reader_thread.join, 2.0)
            self._reader_thread = None
        for waiters in self._ack_waiters.values():
            for f in waiters:
                if not f.done():
                    f.cancel()
        self._ack_waiters.clear()
        self._detach()

    async def _housekeeping(self) -> None:
        while True:
            await asyncio.sleep(0.05)
            self._service()

    def _service(self) -> None:
        """Periodic duties on the injected clock: the GCS heartbeat."""
        if self._conn is None:
            return
        now = self._clock.now_s()
        if now >= self._next_hb_s:
            period = self._hb_period_s
            # keep a 1/period cadence; after a gap (or the first time) restart from now
            self._next_hb_s = now + period if now - self._next_hb_s > period else self._next_hb_s + period
            self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                          mavlink.MAV_STATE_ACTIVE)
            if now - self._sys_status_t_s > 3.0 and now - self._hb_t_s < 3.0:
                # no SYS_STATUS (pre-arm state, battery) although the vehicle is there: its stream rate on this
                # port may be 0 (ArduCopter's SRn_EXT_STAT); ask for 2 Hz (fire and forget, asked again)
                self._conn.mav.command_long_send(self._target_sys, self._target_comp,
                                                 mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                 mavlink.MAVLINK_MSG_ID_SYS_STATUS, 500000, 0, 0, 0, 0, 0)

    # --- traffic tap (issue 18: the MAVLink traffic as a .tlog beside each recording) ---------------------
    def set_traffic_sink(self, sink: Callable[[bool, bytes], None] | None) -> None:
        """``sink(outgoing, frame)`` receives every MAVLink frame as it goes over the wire, sent (``True``) and
        received (``False``), on the thread that sends / reads (the loop's). It must not block: the recorder's
        ``mavlink_tap`` only queues the frame for the ``.tlog`` writer's thread. None: no tap (the default)."""
        self._sink = sink

    def _tapped(self, write: Callable[[bytes], Any]) -> Callable[[bytes], Any]:
        def tapped_write(buf: bytes) -> Any:
            sink = self._sink
            if sink is not None:
                try:
                    sink(True, buf)
                except Exception as exc:  # a tap never stops a send
                    log.debug("traffic tap: %r", exc)
            return write(buf)
        return tapped_write

    def _tap_in(self, msg: Any) -> None:
        sink = self._sink
        try:
            if sink is not None and msg.get_type() != "BAD_DATA":
                sink(False, msg.get_msgbuf())
        except Exception as exc:  # a tap never stops a read
            log.debug("traffic tap: %r", exc)

    # --- receive ---------------------------------------------------------------------------------

    def _on_readable(self) -> None:
        conn = self._conn
        if conn is None:
            return
        if isinstance(conn, _PinnedUdp):
            self._read_udp(conn)
            return
        port = getattr(conn, "port", None) if self._stream or self._tcp_server else None
        if port is not None:  # pymavlink's TCP recv hides EOF (returns b""): look first, or we would spin
            try:
                eof = port.recv(1, socket.MSG_PEEK) == b""
                why = "closed by the peer"
            except BlockingIOError:
                return
            except OSError as exc:
                eof, why = True, repr(exc)
            if eof:
                if self._stream:
                    self._connection_lost(why)
                    return
                port.close()  # tcpin: back to listening for the next client
                conn.port = None
                conn.fd = conn.listen.fileno()
                self._swap_reader(conn)
                return
        for _ in range(_READ_BURST):
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # a broken socket: count it, keep the loop alive
                if self._stream:
                    self._connection_lost(repr(exc))
                    return
                self._bad += 1
                log.warning("mavlink read error: %r", exc)
                return
            if msg is None:
                break
            self._handle(msg)
        self._swap_reader(conn)

    def _read_udp(self, conn: _PinnedUdp) -> None:
        """Up to ``_UDP_BURST`` datagrams: the pinned peer's are parsed and handled; any other sender's are dropped
        unparsed and counted (one ``recvfrom`` and one comparison each, whatever the number of senders), except
        while no peer is pinned (or the pin may move, ``repin_after_s``): then ``_probe`` looks for the autopilot."""
        recvfrom = conn.port.recvfrom
        mav = conn.mav
        for _ in range(_UDP_BURST):
            try:
                data, addr = recvfrom(_UDP_MAX)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ECONNREFUSED after an ICMP port unreachable (udpout): nothing to read
                if exc.errno != errno.ECONNREFUSED:
                    self._bad += 1
                    log.warning("mavlink read error: %r", exc)
                return
            if addr == self._peer:
                try:
                    msgs = mav.parse_buffer(data)
                except Exception as exc:  # robust parsing returns BAD_DATA; anything else: counted, never raised
                    self._bad += 1
                    log.warning("mavlink parse error: %r", exc)
                    _reset_parser(mav)
                    continue
            else:
                msgs = self._probe(mav, data, addr) if self._may_pin(addr) else None
                if msgs is None:
                    self._foreign += 1
                    continue
            if msgs:
                for m in msgs:
                    self._handle(m)
                    if self._conn is not conn:  # stopped by a handler
                        return

    def _may_pin(self, addr: tuple[str, int]) -> bool:
        """May ``addr`` take the pin: none is pinned, or the pinned peer has been silent ``repin_after_s`` (no
        'host:port' peer configured) and, unsigned, its last heartbeat said disarmed (a vehicle that may be flying
        is not handed to whoever speaks next without a key); and it matches the configured peer host / port."""
        if self._peer is not None:
            after = self.cfg.repin_after_s
            if after is None or self._peer_port_cfg is not None and self._peer_host_cfg is not None:
                return False
            if self._clock.now_s() - self._rx_t_s <= after or self._armed and self.cfg.signing_key_file is None:
                return False
        ip, port = self._peer_ip_cfg, self._peer_port_cfg
        return (ip is None or addr[0] == ip) and (port is None or addr[1] == port)

    def _probe(self, mav: Any, data: bytes, addr: tuple[str, int]) -> list[Any] | None:
        """A datagram from a sender that may take the pin, parsed on its own (the parse buffer emptied before and
        after): its messages if it carries a valid autopilot HEARTBEAT (``addr`` is pinned then), else None."""
        _reset_parser(mav)
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:
            msgs = []
        _reset_parser(mav)
        if not any(self._autopilot_heartbeat(m) for m in msgs):
            return None
        if self._peer is not None:
            log.warning("mavlink: the autopilot at %s was silent %.1f s; %s:%d takes the pin", self._peer_text,
                        self._clock.now_s() - self._rx_t_s, addr[0], addr[1])
        else:
            log.info("mavlink: pinned to the autopilot at %s:%d", addr[0], addr[1])
        self._set_peer(addr)
        return msgs

    def _autopilot_heartbeat(self, msg: Any) -> bool:
        """A HEARTBEAT of the autopilot this link flies (not of a GCS, a gimbal, a companion computer, ...)."""
        return bool(msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.cfg.target_system
                    and msg.type != mavlink.MAV_TYPE_GCS and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                    and (not self.cfg.target_component or msg.get_srcComponent() == self.cfg.target_component))

    def _set_peer(self, addr: tuple[str, int] | None) -> None:
        self._peer = addr
        self._peer_text = "" if addr is None else f"{addr[0]}:{addr[1]}"
        if isinstance(self._conn, _PinnedUdp):
            self._conn.peer = addr

    def _swap_reader(self, conn: Any) -> None:
        """tcpin: pymavlink replaces the listening fd by the accepted client's (and back)."""
        fd = getattr(conn, "fd", None)
        if self._conn is conn and isinstance(fd, int) and fd >= 0 and fd != self._reader_fd and self._loop:
            if self._reader_fd is not None:
                self._loop.remove_reader(self._reader_fd)
            self._reader_fd = fd
            self._loop.add_reader(fd, self._on_readable)

    def _thread_reader(self) -> None:
        loop = self._loop
        assert loop is not None
        while not self._stop_thread.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.1)
            except Exception as exc:
                log.warning("mavlink read error: %r", exc)
                loop.call_soon_threadsafe(self._count_bad)
                time.sleep(0.1)
                continue
            if msg is not None:
                loop.call_soon_threadsafe(self._handle, msg)

    def _count_bad(self) -> None:
        self._bad += 1

    def _handle(self, msg: Any) -> None:
        if self._sink is not None:  # traffic tap (set_traffic_sink)
            self._tap_in(msg)
        try:
            self._dispatch(msg)
        except Exception as exc:  # a message with unexpected content: count it, never crash the reader
            self._bad += 1
            log.warning("mavlink message %s not handled: %r", getattr(msg, "get_type", lambda: "?")(), exc)

    def _dispatch(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._bad += 1
            return
        self._received += 1
        if msg.get_srcSystem() != self.cfg.target_system:
            return
        if mtype != "HEARTBEAT" and msg.get_srcComponent() == self._ap_comp:
            self._rx_t_s = self._clock.now_s()  # its telemetry passed the CRC (and signature): the link is alive
        if mtype == "HEARTBEAT":
            if not self._autopilot_heartbeat(msg):
                return
            self._hb_t_s = self._rx_t_s = self._clock.now_s()
            if self._first_hb_t_s == -math.inf:
                self._first_hb_t_s = self._hb_t_s
            self._ap_comp = msg.get_srcComponent()
            self._armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if self._armed:
                self._disarmed_hb, self._disarmed_t0_s = 0, math.inf
            else:
                if not self._disarmed_hb:
                    self._disarmed_t0_s = self._hb_t_s
                self._disarmed_hb += 1
            self._custom_mode = int(msg.custom_mode)
        elif mtype == "COMMAND_ACK":
            tgt = getattr(msg, "target_system", 0)
            if tgt not in (0, self.cfg.source_system):
                return
            for f in self._ack_waiters.get(int(msg.command), []):
                if not f.done():
                    f.set_result((int(msg.command), int(msg.result)))
        elif mtype == "STATUSTEXT":
            if msg.get_srcComponent() != self._ap_comp:  # the autopilot's texts only (not another component's)
                return
            text = "".join(c if c.isprintable() else "?" for c in str(msg.text))
            self._statustext.append(StatusText(self._clock.now_s(), int(msg.severity), text))
            self._text_count += 1
        elif mtype == "PARAM_VALUE":
            name = str(msg.param_id)
            self._params[name] = float(msg.param_value)
            self._param_types[name] = int(msg.param_type)
            self._param_event.set()
        elif mtype == "SYS_STATUS":
            self._sys_status_t_s = self._clock.now_s()
            if msg.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
                self._prearm_ok = bool(msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            if msg.voltage_battery != 65535:
                self._battery_v = msg.voltage_battery / 1000.0
            if msg.battery_remaining >= 0:
                self._battery_pct = float(msg.battery_remaining)

    # --- status ----------------------------------------------------------------------------------

    def status(self) -> LinkStatus:
        hb = self._hb_t_s
        now = self._clock.now_s()
        age = now - hb
        # alive: any valid autopilot message within the timeout (a 1 Hz heartbeat alone would be lost for good
        # after two corrupted in a row), and its heartbeat (armed state, mode) no older than 3 timeouts
        alive = now - self._rx_t_s <= self._loss_timeout_s and age <= 3.0 * self._loss_timeout_s
        texts = self._text_view if self._text_view_count == self._text_count else self._statustext_view()
        # LinkStatus(connected, heartbeat_age_s, armed, mode, system_id, battery_v, battery_remaining_pct,
        #            last_pwm_us, statustext, packets_bad, statustext_total, peer, packets_foreign,
        #            disarmed_heartbeats, disarmed_for_s), positional (twice a tick)
        return _make_status(alive, age, self._armed,
                            _MODE_NAMES.get(self._custom_mode, "UNKNOWN"), self._target_sys if hb > -math.inf else 0,
                            self._battery_v, self._battery_pct, self._last_pwm, texts, self._bad, self._text_count,
                            self._peer_text, self._foreign, self._disarmed_hb,
                            now - self._disarmed_t0_s if self._disarmed_hb else 0.0)

    def _statustext_view(self) -> tuple[str, ...]:
        """'SEVERITY: text', most recent last; rebuilt only when a new STATUSTEXT arrived."""
        if self._text_view_count != self._text_count:
            self._text_view = tuple(f"{_severity_name(s.severity)}: {s.text}" for s in self._statustext)
            self._text_view_count = self._text_count
        return self._text_view

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) of the link's own UDP socket (where the autopilot, or a forger, sends); None otherwise."""
        conn = self._conn
        if not isinstance(conn, _PinnedUdp):
            return None
        host, port = conn.port.getsockname()[:2]
        return str(host), int(port)

    def prearm_ok(self) -> bool | None:
        """The autopilot's own pre-arm checks (SYS_STATUS): True passed, False failing (or no SYS_STATUS yet, for
        up to ``_PREARM_WAIT_S`` after the link came up: asked for, it comes within ~1 s), None not reported."""
        if self._prearm_ok is not None or self._sys_status_t_s > -math.inf:
            return self._prearm_ok
        hb0 = self._first_hb_t_s
        return False if hb0 > -math.inf and self._clock.now_s() - hb0 < _PREARM_WAIT_S else None

    @property
    def messages_received(self) -> int:
        return self._received

    def params(self) -> dict[str, float]:
        """Parameters read so far (ArduPilot names and units), a copy."""
        return dict(self._params)

    # --- commands --------------------------------------------------------------------------------

    def send_command(self, cmd: RateThrustCommand) -> None:
        """Encode and send now with the configured backend. Raises ``CommandValueError`` on NaN/inf
        (nothing is sent: the caller's failsafe decides; the vehicle keeps the previous command until
        RC_OVERRIDE_TIME)."""
        conn = self._conn
        if conn is None:
            return
        now = self._clock.now_s()
        if self._min_cmd_period_s > 0.0 and now - self._last_cmd_s < self._min_cmd_period_s:
            return
        if now >= self._next_hb_s:
            self._service()
        if self._rc_backend:
            rc = self._rc.encode(cmd)
            pwm = rc.pwm_us
            framer = self._rc_framer
            if framer is None or not framer.send_rc(pwm, self._target_sys, self._target_comp):
                conn.mav.rc_channels_override_send(self._target_sys, self._target_comp, *pwm)
            self._last_pwm = pwm
            self.last_rc = rc
        else:
            att = self._att.encode(cmd, now)
            t_ms = int((now - self._t0) * 1000.0) & 0xFFFFFFFF
            rates = att.rates_frd_rad_s
            att_framer = self._att_framer
            # wire order: time, q, rates, thrust, target, type mask
            if att_framer is None or not att_framer.send(t_ms, 1.0, 0.0, 0.0, 0.0, rates[0], rates[1], rates[2],
                                                 att.thrust_01, self._target_sys, self._target_comp, _ATT_IGNORE):
                conn.mav.set_attitude_target_send(t_ms, self.cfg.target_system, self.cfg.target_component,
                                                  _ATT_IGNORE, (1.0, 0.0, 0.0, 0.0), *rates, att.thrust_01)
            for sv in att.servos:  # arm joint / gripper (backends.ServoCommander); the ACK is not awaited
                conn.mav.command_long_send(self.cfg.target_system, self.cfg.target_component,
                                           mavlink.MAV_CMD_DO_SET_SERVO, 0, sv.servo, sv.pwm_us, 0, 0, 0, 0, 0)
            self.last_attitude_target = att
        self._last_cmd_s = now

    def send_throttle_low(self) -> None:
        """RC backend: sticks centred and throttle at the bottom (arming and on the ground)."""
        if self._conn is None or self.cfg.backend is not CommandBackendKind.RC_OVERRIDE:
            return
        self._service()
        rc = self._rc.throttle_low()
        self._send_rc(rc.pwm_us)
        self.last_rc = rc

    def _send_rc(self, pwm: tuple[int, ...]) -> None:
        framer = self._rc_framer
        if framer is None or not framer.send_rc(pwm, self._target_sys, self._target_comp):
            self._conn.mav.rc_channels_override_send(self._target_sys, self._target_comp, *pwm)
        self._last_pwm = pwm

    def release(self) -> None:
        """All-zero overrides: every channel goes back to the RC radio / the vehicle's failsafes."""
        if self._conn is None:
            return
        pwm = (RC_RELEASE,) * 8
        self._send_rc(pwm)

    def lockstep_ack(self, t_mocap_s: float) -> None:
        """TIMESYNC(tc1=0, ts1=t ns): every command for mocap frames up to t is on the wire."""
        if self._conn is None:
            return
        self._service()
        self._conn.mav.timesync_send(0, int(round(t_mocap_s * 1e9)))

    async def arm(self, force: bool = False) -> CommandReply:
        return await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, _FORCE_MAGIC if force else 0.0)

    async def disarm(self, force: bool = False) -> CommandReply:
        return await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, _FORCE_MAGIC if force else 0.0)

    async def set_mode(self, mode: str) -> CommandReply:
        num = ARDUCOPTER_MODES.get(mode.upper())
        if num is None:
            return CommandReply(CommandResult.UNSUPPORTED, f"unknown ArduCopter mode {mode!r}; "
                                f"known: {', '.join(sorted(ARDUCOPTER_MODES))}")
        return await self.command_long(mavlink.MAV_CMD_DO_SET_MODE,
                                       float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(num))

    async def land(self) -> CommandReply:
        return await self.set_mode("LAND")

    async def command_long(self, command: int, *params: float) -> CommandReply:
        """COMMAND_LONG with retries (confirmation counts up); waits for the matching COMMAND_ACK."""
        if self._conn is None:
            return CommandReply(CommandResult.FAILED, "link not started")
        p = list(params) + [0.0] * (7 - len(params))
        loop = asyncio.get_running_loop()
        n_text = self._text_count
        attempts = 1 + self.cfg.command_retries
        for confirmation in range(attempts):
            fut: asyncio.Future[tuple[int, int]] = loop.create_future()
            self._ack_waiters.setdefault(command, []).append(fut)
            try:
                self._conn.mav.command_long_send(self.cfg.target_system, self.cfg.target_component, command,
                                                 confirmation, *p)
                deadline = loop.time() + self.cfg.ack_timeout_s
                while True:
                    remaining = deadline - loop.time()
                    if remaining <= 0:
                        break
                    try:
                        _, result = await asyncio.wait_for(asyncio.shield(fut), remaining)
                    except TimeoutError:
                        break
                    if result == mavlink.MAV_RESULT_IN_PROGRESS:
                        fut = loop.create_future()
                        self._ack_waiters[command].append(fut)
                        continue
                    return _reply(result, self._texts_since(n_text))
            finally:
                waiters = self._ack_waiters.get(command, [])
                self._ack_waiters[command] = [f for f in waiters if not f.done() and f is not fut]
                if not fut.done():
                    fut.cancel()
        name = mavlink.enums["MAV_CMD"][command].name if command in mavlink.enums["MAV_CMD"] else str(command)
        return CommandReply(CommandResult.TIMEOUT, f"no COMMAND_ACK for {name} after {attempts} attempt(s) of "
                            f"{self.cfg.ack_timeout_s:g} s")

    def _texts_since(self, count_before: int) -> str:
        """The STATUSTEXTs that arrived since ``count_before`` (ArduCopter explains refusals there)."""
        n_new = min(self._text_count - count_before, len(self._statustext), 3)
        return "; ".join(s.text for s in list(self._statustext)[len(self._statustext) - n_new:]) if n_new > 0 else ""

    # --- parameters ------------------------------------------------------------------------------

    async def read_params(self, names: Iterable[str], timeout_s: float | None = None) -> dict[str, float]:
        """PARAM_REQUEST_READ each name not read yet, re-requesting the missing ones every 0.3 s until
        all arrived or the deadline. Returns what was read (missing names are absent)."""
        names = tuple(names)
        if self._conn is None:
            return {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + (self.cfg.param_timeout_s if timeout_s is None else timeout_s)
        while True:
            missing = [n for n in names if n not in self._params]
            if not missing:
                break
            remaining = deadline - loop.time()
            if remaining <= 0:
                break
            for n in missing:
                self._conn.mav.param_request_read_send(self.cfg.target_system, self.cfg.target_component,
                                                       n.encode("ascii"), -1)
            wait_until = loop.time() + min(0.3, remaining)
            while loop.time() < wait_until and any(n not in self._params for n in missing):
                self._param_event.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._param_event.wait(), max(0.0, wait_until - loop.time()))
        return {n: self._params[n] for n in names if n in self._params}

    async def set_param(self, name: str, value: float) -> CommandReply:
        """PARAM_SET and wait for the PARAM_VALUE echo carrying the new value (retried)."""
        if self._conn is None:
            return CommandReply(CommandResult.FAILED, "link not started")
        ptype = self._param_types.get(name, mavlink.MAV_PARAM_TYPE_REAL32)
        loop = asyncio.get_running_loop()
        for _ in range(1 + self.cfg.command_retries):
            self._params.pop(name, None)
            self._conn.mav.param_set_send(self.cfg.target_system, self.cfg.target_component, name.encode("ascii"),
                                          float(value), ptype)
            deadline = loop.time() + self.cfg.ack_timeout_s
            while name not in self._params and loop.time() < deadline:
                self._param_event.clear()
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._param_event.wait(), max(0.0, deadline - loop.time()))
            got = self._params.get(name)
            if got is not None:
                if abs(got - value) <= 1e-4 * max(1.0, abs(value)):
                    return CommandReply(CommandResult.ACCEPTED, f"{name} = {got:g}")
                return CommandReply(CommandResult.DENIED, f"{name} is {got:g} after setting {value:g}")
        return CommandReply(CommandResult.TIMEOUT, f"no PARAM_VALUE echo for {name}")

    async def preflight(self) -> PreflightReport:
        """Read the parameters that matter, check them, apply the fixes if ``fix_params``, and switch
        the backends to the vehicle's ACRO rates / thrust model. Returns the (post-fix) report."""
        names = preflight_param_names(self.cfg)
        values = await self.read_params(names)
        report = check_params(values, self.cfg)
        if self.cfg.fix_params and report.fixes():
            for name, value in report.fixes():
                reply = await self.set_param(name, value)
                log.warning("preflight fix %s=%g: %s %s", name, value, reply.result.value, reply.detail)
            # set_param stored each echo: re-check what is known now (no second full read)
            report = check_params({n: self._params[n] for n in names if n in self._params}, self.cfg)
        self._apply_report(report)
        for issue in report.issues:
            log.warning("preflight %s %s: %s", issue.severity.value, issue.name, issue.message)
        return report

    def _apply_report(self, report: PreflightReport) -> None:
        cfg = self.cfg
        update: dict[str, Any] = {"roll_pwm": report.roll_pwm, "pitch_pwm": report.pitch_pwm,
                                  "yaw_pwm": report.yaw_pwm, "throttle_pwm": report.throttle_pwm}
        if cfg.thrust_params_from_vehicle:
            update["thrust"] = cfg.thrust.model_copy(update={"thrust_expo": report.thrust_expo})
        cfg = cfg.model_copy(update=update)
        self._rc = RcOverrideBackend(cfg, report.acro, report.hover_throttle, report.throttle_mid)
        self._att = AttitudeTargetBackend(cfg, report.hover_throttle)


def _reply(result: int, texts: str) -> CommandReply:
    m = mavlink
    name = m.enums["MAV_RESULT"][result].name if result in m.enums["MAV_RESULT"] else str(result)
    detail = f"{name}{': ' + texts if texts else ''}"
    if result == m.MAV_RESULT_ACCEPTED:
        return CommandReply(CommandResult.ACCEPTED, detail)
    if result in (m.MAV_RESULT_TEMPORARILY_REJECTED, m.MAV_RESULT_DENIED):
        return CommandReply(CommandResult.DENIED, detail)
    if result == m.MAV_RESULT_UNSUPPORTED:
        return CommandReply(CommandResult.UNSUPPORTED, detail)
    return CommandReply(CommandResult.FAILED, detail)


def _severity_name(sev: int) -> str:
    names = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")
    return names[sev] if 0 <= sev < len(names) else str(sev)
