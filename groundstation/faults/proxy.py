"""Loopback UDP man-in-the-middle proxies that inject faults into the mocap and MAVLink wires.

Both run one daemon thread each (``select`` with a 50 ms timeout, so ``close()`` returns promptly) and are
driven by **mocap time** (the ``t_capture_us`` of the frames they relay; in the simulator that is simulated
time, in lockstep and in real time alike). A fault is injected with ``inject(fault)``: it starts at the next
frame and lasts ``duration_s`` of mocap time.

Lockstep (docs/architecture.md §Lockstep): the simulator waits for the ground station's TIMESYNC ack of every
frame, so a proxy that withholds a frame (reordering) or the GS's uplink (a cut) must ack that frame itself,
on behalf of the GCS (``MavlinkFaultProxy.ack_to_vehicle``); otherwise simulated time would stop. And because
the lockstep ground station's clock *is* mocap time, a dropout cannot withhold datagrams there (its clock
would stop with them): in lockstep a dropout forwards frames that carry the time but no body (n_bodies = 0);
in real time it withholds the datagrams. Both are what the ground station sees of a mocap outage: no pose
for the duration.

The proxies use the MCP1 codec (``groundstation.mocap.wire``) and pymavlink's encoder (for the acks it
fabricates); they play the radio and the mocap network, not the ground station.
"""

from __future__ import annotations

import heapq
import itertools
import math
import random
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import StrEnum

from groundstation.mocap.wire import WireBody, WireError, WireFrame, decode, encode

_POLL_S = 0.05  # thread poll period: close() latency, s
_RECV = 65535


class MocapFaultKind(StrEnum):
    DROPOUT = "dropout"  # no pose at all (lockstep: empty frames; real time: datagrams withheld)
    BODY_LOST = "body_lost"  # the vehicle's body reported untracked
    BODY_SWAP = "body_swap"  # the vehicle's and another body's ids (and names) exchanged
    BODY_ID_CHANGED = "body_id_changed"  # the vehicle's body arrives under another id (a re-created rigid body)
    REORDER = "reorder"  # every other frame held back and sent after its successor
    JITTER = "jitter"  # each datagram delayed by U(0, delay_s) wall seconds (real time only: reorders too)
    DUPLICATE = "duplicate"  # every datagram sent twice
    STALE = "stale"  # after each frame, the frame from delay_s ago is sent again
    FROZEN = "frozen"  # the vehicle's pose at the fault's start repeated (fresh timestamps)
    ROUNDED = "rounded"  # the vehicle's pose rounded (position to quantum_m, quaternion to 1e-4): a rounded or
    #                      filtered SDK stream, which repeats the pose bit for bit while the vehicle sits


@dataclass(frozen=True, slots=True)
class MocapFault:
    kind: MocapFaultKind
    duration_s: float  # mocap time, s
    body_id: int = 1  # the vehicle's rigid body
    other_body_id: int = 2  # BODY_SWAP partner / BODY_ID_CHANGED new id
    delay_s: float = 0.0  # JITTER: max delay (wall); STALE: age of the resent frame (mocap time), s
    seed: int = 0
    quantum_m: float = 0.001  # ROUNDED: position step, m

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay_s must be >= 0, got {self.delay_s}")


@dataclass
class _Active:
    fault: MocapFault
    t_start_s: float = math.nan  # set by the first frame after inject
    frozen: WireBody | None = None
    rng: random.Random = field(default_factory=random.Random)

    def covers(self, t_s: float) -> bool:
        if math.isnan(self.t_start_s):
            self.t_start_s = t_s
        return self.t_start_s <= t_s < self.t_start_s + self.fault.duration_s


@dataclass(frozen=True, slots=True)
class MocapProxyStats:
    frames_in: int
    forwarded: int  # datagrams sent to the ground station (duplicates and stale resends included)
    withheld: int  # dropped (real-time dropout)
    emptied: int  # forwarded without bodies (lockstep dropout)
    altered: int  # body lost / swapped / renamed / frozen
    reordered: int
    delayed: int
    duplicated: int
    stale_sent: int
    fabricated_acks: int
    undecodable: int  # not MCP1: forwarded unchanged


class MocapFaultProxy:
    """Relays MCP1 datagrams received on ``address`` to ``target`` (the ground station's receiver).

    ``acker(t_s)``: in lockstep, acks a frame the ground station will not see in order (set by the rig to
    ``MavlinkFaultProxy.ack_to_vehicle``). ``on_frame(t_s)``: called for every frame relayed (the MAVLink
    proxy uses it as its clock and to ack frames while the uplink is cut).
    """

    def __init__(self, target: tuple[str, int], lockstep: bool, bind: tuple[str, int] = ("127.0.0.1", 0)) -> None:
        self.target = target
        self.lockstep = lockstep
        self.acker: Callable[[float], None] | None = None
        self.on_frame: Callable[[float], None] | None = None
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._faults: list[_Active] = []
        self._history: deque[tuple[float, bytes]] = deque()  # (t, datagram) of the last few seconds
        self._held: tuple[float, bytes] | None = None
        self._heap: list[tuple[float, int, bytes]] = []  # (wall send time, seq, datagram): jitter
        self._seq = itertools.count()
        self.now_s = math.nan  # mocap time of the latest frame relayed
        self._n = dict.fromkeys(MocapProxyStats.__slots__, 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mocap-fault-proxy", daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return (str(host), int(port))

    def inject(self, fault: MocapFault) -> None:
        with self._lock:
            self._faults.append(_Active(fault, rng=random.Random(fault.seed)))

    def clear(self) -> None:
        with self._lock:
            self._faults.clear()

    def active(self) -> tuple[MocapFaultKind, ...]:
        with self._lock:
            return tuple(a.fault.kind for a in self._faults)

    def stats(self) -> MocapProxyStats:
        with self._lock:
            return MocapProxyStats(**self._n)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._sock.close()
        self._out.close()

    # ------------------------------------------------------------------ relay thread
    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = _POLL_S
            if self._heap:
                timeout = max(0.0, min(timeout, self._heap[0][0] - time.monotonic()))
            r, _, _ = select.select([self._sock], [], [], timeout)
            if r:
                try:
                    data, _addr = self._sock.recvfrom(_RECV)
                except OSError:
                    continue
                self._relay(data)
            now = time.monotonic()
            while self._heap and self._heap[0][0] <= now:
                self._send(heapq.heappop(self._heap)[2])

    def _send(self, data: bytes) -> None:
        try:
            self._out.sendto(data, self.target)
        except OSError:
            return  # nobody listening (the ground station was stopped): UDP semantics
        self._n["forwarded"] += 1

    def _ack(self, t_s: float) -> None:
        if self.lockstep and self.acker is not None:
            self.acker(t_s)
            self._n["fabricated_acks"] += 1

    def _relay(self, data: bytes) -> None:
        try:
            wf = decode(data)
        except WireError:
            self._n["undecodable"] += 1
            self._send(data)
            return
        t = wf.t_capture_us * 1e-6
        self._n["frames_in"] += 1
        self.now_s = t
        hist = self._history
        hist.append((t, data))
        while hist and hist[0][0] < t - 5.0:
            hist.popleft()
        with self._lock:
            self._faults = [a for a in self._faults
                            if math.isnan(a.t_start_s) or t < a.t_start_s + a.fault.duration_s]
            active = [a for a in self._faults if a.covers(t)]
        if self._held is not None and not any(a.fault.kind is MocapFaultKind.REORDER for a in active):
            self._send(self._held[1])  # a reorder window closed with a frame still held
            self._held = None
        out: list[bytes] = [data]
        delay_max = 0.0
        rng: random.Random | None = None
        for a in active:
            k = a.fault.kind
            if k is MocapFaultKind.DROPOUT:
                if self.lockstep:
                    out = [encode(WireFrame(wf.frame, wf.t_capture_us, ()))]
                    self._n["emptied"] += 1
                else:
                    out = []
                    self._n["withheld"] += 1
                break
            if k in (MocapFaultKind.BODY_LOST, MocapFaultKind.BODY_SWAP, MocapFaultKind.BODY_ID_CHANGED,
                     MocapFaultKind.FROZEN, MocapFaultKind.ROUNDED):
                wf = _alter(wf, a)
                out = [encode(wf)]
                self._n["altered"] += 1
            elif k is MocapFaultKind.DUPLICATE:
                out = out + out
                self._n["duplicated"] += 1
            elif k is MocapFaultKind.STALE:
                old = next((d for (ts, d) in hist if ts >= t - a.fault.delay_s), None)
                if old is not None and old is not data:
                    out = [*out, old]
                    self._n["stale_sent"] += 1
            elif k is MocapFaultKind.JITTER:
                delay_max, rng = a.fault.delay_s, a.rng
            elif k is MocapFaultKind.REORDER:
                if self._held is None:  # hold this one, ack it (lockstep), send it after the next
                    self._held = (t, out[0])
                    out = out[1:]
                    self._n["reordered"] += 1
                    self._ack(t)
                    continue
                held = self._held
                self._held = None
                out = [*out, held[1]]
        if self.on_frame is not None:
            self.on_frame(t)
        if rng is not None and delay_max > 0.0:
            now = time.monotonic()
            for d in out:
                heapq.heappush(self._heap, (now + rng.uniform(0.0, delay_max), next(self._seq), d))
                self._n["delayed"] += 1
            return
        for d in out:
            self._send(d)


def _alter(wf: WireFrame, a: _Active) -> WireFrame:
    f = a.fault
    k = f.kind
    bodies = list(wf.bodies)
    if k is MocapFaultKind.BODY_LOST:
        bodies = [WireBody(b.body_id, b.name, False, b.p_m, b.q_wxyz) if b.body_id == f.body_id else b
                  for b in bodies]
    elif k is MocapFaultKind.BODY_SWAP:
        ia = next((i for i, b in enumerate(bodies) if b.body_id == f.body_id), None)
        ib = next((i for i, b in enumerate(bodies) if b.body_id == f.other_body_id), None)
        if ia is not None and ib is not None:
            ba, bb = bodies[ia], bodies[ib]
            bodies[ia] = replace(ba, body_id=bb.body_id, name=bb.name)
            bodies[ib] = replace(bb, body_id=ba.body_id, name=ba.name)
    elif k is MocapFaultKind.BODY_ID_CHANGED:
        bodies = [replace(b, body_id=f.other_body_id, name=f"rb{f.other_body_id}") if b.body_id == f.body_id else b
                  for b in bodies]
    elif k is MocapFaultKind.FROZEN:
        cur = next((b for b in bodies if b.body_id == f.body_id), None)
        if a.frozen is None and cur is not None and cur.tracked:
            a.frozen = cur
        if a.frozen is not None:
            frozen = a.frozen
            bodies = [frozen if b.body_id == f.body_id else b for b in bodies]
    elif k is MocapFaultKind.ROUNDED:
        qm = f.quantum_m
        bodies = [replace(b, p_m=tuple(round(c / qm) * qm for c in b.p_m),  # type: ignore[arg-type]
                          q_wxyz=tuple(round(c, 4) for c in b.q_wxyz))  # type: ignore[arg-type]
                  if b.body_id == f.body_id and b.tracked else b for b in bodies]
    return WireFrame(wf.frame, wf.t_capture_us, tuple(bodies))


# ================================================================================================ MAVLink
class LinkFaultKind(StrEnum):
    CUT = "cut"  # nothing passes either way (a dead radio; also a vehicle's boot time)
    CUT_UPLINK = "cut_uplink"  # GCS -> vehicle lost
    CUT_DOWNLINK = "cut_downlink"  # vehicle -> GCS lost
    GARBAGE = "garbage"  # random datagrams both ways, noise before real packets, corrupted downlink packets


@dataclass(frozen=True, slots=True)
class LinkFault:
    kind: LinkFaultKind
    duration_s: float  # on the proxy's clock (mocap time), s
    garbage_per_packet: float = 0.5  # GARBAGE: expected junk datagrams per relayed datagram
    corrupt_prob: float = 0.2  # GARBAGE: probability a downlink datagram gets bytes flipped
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not (0.0 <= self.corrupt_prob <= 1.0 and 0.0 <= self.garbage_per_packet <= 10.0):
            raise ValueError("corrupt_prob must be in [0, 1] and garbage_per_packet in [0, 10]")


@dataclass(frozen=True, slots=True)
class LinkProxyStats:
    up: int  # GCS -> vehicle datagrams relayed
    down: int  # vehicle -> GCS datagrams relayed
    up_dropped: int
    down_dropped: int
    garbage_sent: int
    corrupted: int
    fabricated_acks: int


# MAVLink start-of-frame bytes: junk sent *up* in lockstep never contains them, so the vehicle's stream
# parser cannot be left mid-"packet" and swallow the GCS's next TIMESYNC ack (the sim would wait forever).
_STX = (0xFD, 0xFE)


class MavlinkFaultProxy:
    """GCS <-> vehicle MAVLink relay. The GCS sends to ``address``; replies go to whoever sent last.

    ``clock()`` is the fault clock (the mocap proxy's ``now_s`` in the rigs). ``signing_key`` (32 bytes) signs
    the TIMESYNC acks it fabricates when the vehicle requires signing (timestamps on the fault clock in
    lockstep, ``link.signing.ClockedSigning``). ``tap`` (a list) gets every datagram relayed, as
    ``("up" | "down", bytes)`` in relay order (the wire, for reproducibility checks).
    """

    def __init__(self, vehicle: tuple[str, int], clock: Callable[[], float], lockstep: bool,
                 gcs_sysid: int = 255, signing_key: bytes | None = None,
                 tap: list[tuple[str, bytes]] | None = None) -> None:
        self.tap = tap
        self.vehicle = vehicle
        self.clock = clock
        self.lockstep = lockstep
        self._gs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._gs_sock.bind(("127.0.0.1", 0))
        self._v_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._v_sock.bind(("127.0.0.1", 0))
        self.gcs: tuple[str, int] | None = None
        self._lock = threading.Lock()
        # each active fault: (fault, start time, (uplink rng, downlink rng)): one stream per direction, so that in
        # lockstep the downlink's corruption depends only on the downlink's packets (the uplink carries
        # wall-clock traffic too: the GCS heartbeat, the preflight's retries)
        self._faults: list[tuple[LinkFault, float, tuple[random.Random, random.Random]]] = []
        self._pending: list[LinkFault] = []
        self._n = dict.fromkeys(LinkProxyStats.__slots__, 0)
        from pymavlink.dialects.v20 import ardupilotmega as mav2

        self._enc = mav2.MAVLink(None, srcSystem=gcs_sysid, srcComponent=190)
        if signing_key is not None:
            from groundstation.link.signing import LOCKSTEP_EPOCH_10US, WALL_EPOCH_10US, ClockedSigning

            fault_clock = self._fault_clock_s
            self._enc.signing = (ClockedSigning(fault_clock, LOCKSTEP_EPOCH_10US) if lockstep
                                 else ClockedSigning(time.time, WALL_EPOCH_10US))
            self._enc.signing.secret_key = signing_key
            self._enc.signing.link_id = 7
            self._enc.signing.sign_outgoing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-fault-proxy", daemon=True)
        self._thread.start()

    def _fault_clock_s(self) -> float:
        t = self.clock()
        return 0.0 if math.isnan(t) else t

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._gs_sock.getsockname()[:2]
        return (str(host), int(port))

    def inject(self, fault: LinkFault) -> None:
        with self._lock:
            self._pending.append(fault)

    def clear(self) -> None:
        with self._lock:
            self._faults.clear()
            self._pending.clear()

    def pending(self) -> bool:
        """An injected fault waits for its first frame (lockstep)."""
        with self._lock:
            return bool(self._pending)

    def active(self) -> tuple[LinkFaultKind, ...]:
        with self._lock:
            return tuple(f.kind for f, _, _ in self._faults) + tuple(f.kind for f in self._pending)

    def stats(self) -> LinkProxyStats:
        with self._lock:
            return LinkProxyStats(**self._n)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._gs_sock.close()
        self._v_sock.close()

    # ------------------------------------------------------------------ the clock and the faults
    def _current(self, at_frame: bool = False) -> list[tuple[LinkFault, tuple[random.Random, random.Random]]]:
        """The active faults. In lockstep an injected fault starts only at a frame boundary (``at_frame``):
        the GCS's ack of the previous frame has then passed, and every later frame is acked by someone."""
        t = self.clock()
        if math.isnan(t):
            return []
        with self._lock:
            if at_frame or not self.lockstep:
                self._faults.extend((f, t, (random.Random(f"{f.seed}/uplink"), random.Random(f.seed)))
                                    for f in self._pending)
                self._pending.clear()
            self._faults = [(f, t0, r) for (f, t0, r) in self._faults if t < t0 + f.duration_s]
            return [(f, r) for (f, _t0, r) in self._faults]

    def _uplink_cut(self, cur: list[tuple[LinkFault, tuple[random.Random, random.Random]]]) -> bool:
        return any(f.kind in (LinkFaultKind.CUT, LinkFaultKind.CUT_UPLINK) for f, _ in cur)

    def on_frame(self, t_s: float) -> None:
        """Mocap proxy hook (its thread): while the uplink is cut in lockstep, ack the frame for the GCS."""
        if self.lockstep and self._uplink_cut(self._current(at_frame=True)):
            self.ack_to_vehicle(t_s)

    def ack_to_vehicle(self, t_s: float) -> None:
        """Send the vehicle a lockstep ack for mocap time ``t_s`` as if from the GCS (any thread)."""
        with self._lock:
            pkt = self._enc.timesync_encode(0, int(round(t_s * 1e9))).pack(self._enc)
            self._n["fabricated_acks"] += 1
        try:
            self._v_sock.sendto(pkt, self.vehicle)
        except OSError:
            pass

    # ------------------------------------------------------------------ relay thread
    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self._gs_sock, self._v_sock], [], [], _POLL_S)
            for s in r:
                try:
                    data, addr = s.recvfrom(_RECV)
                except OSError:
                    continue
                cur = self._current()
                if s is self._gs_sock:
                    self.gcs = (str(addr[0]), int(addr[1]))
                    self._up(data, cur)
                elif self.gcs is not None:
                    self._down(data, cur)

    def _junk(self, rng: random.Random, uplink: bool) -> bytes:
        n = rng.randint(1, 300)
        b = bytearray(rng.getrandbits(8) for _ in range(n))
        if uplink and self.lockstep:
            b = bytearray(x for x in b if x not in _STX) or bytearray(b"\x00")
        return bytes(b)

    def _up(self, data: bytes, cur: list[tuple[LinkFault, tuple[random.Random, random.Random]]]) -> None:
        if self._uplink_cut(cur):
            with self._lock:
                self._n["up_dropped"] += 1
            return
        for f, (rng, _) in cur:
            if f.kind is LinkFaultKind.GARBAGE:
                if rng.random() < f.garbage_per_packet:
                    self._sendto(self._v_sock, self._junk(rng, True), self.vehicle, "garbage_sent")
                if not self.lockstep and rng.random() < f.corrupt_prob:
                    data = _flip(data, rng)
                    with self._lock:
                        self._n["corrupted"] += 1
        self._sendto(self._v_sock, data, self.vehicle, "up")

    def _down(self, data: bytes, cur: list[tuple[LinkFault, tuple[random.Random, random.Random]]]) -> None:
        assert self.gcs is not None
        if any(f.kind in (LinkFaultKind.CUT, LinkFaultKind.CUT_DOWNLINK) for f, _ in cur):
            with self._lock:
                self._n["down_dropped"] += 1
            return
        for f, (_, rng) in cur:
            if f.kind is LinkFaultKind.GARBAGE:
                if rng.random() < f.garbage_per_packet:
                    self._sendto(self._gs_sock, self._junk(rng, False), self.gcs, "garbage_sent")
                if rng.random() < f.corrupt_prob:
                    data = _flip(data, rng)
                    with self._lock:
                        self._n["corrupted"] += 1
        self._sendto(self._gs_sock, data, self.gcs, "down")

    def send_to_gcs(self, data: bytes) -> bool:
        """One datagram to the GCS from the vehicle side's address: a forger spoofing the (pinned) vehicle's
        address (tests/test_attack_mavlink.py). False (nothing sent) before the GCS has sent anything."""
        gcs = self.gcs
        if gcs is None:
            return False
        try:
            self._gs_sock.sendto(data, gcs)
        except OSError:
            return False
        return True

    def _sendto(self, sock: socket.socket, data: bytes, dest: tuple[str, int], counter: str) -> None:
        try:
            sock.sendto(data, dest)
        except OSError:
            return
        with self._lock:
            self._n[counter] += 1
            if self.tap is not None and counter in ("up", "down"):
                self.tap.append((counter, data))


def _flip(data: bytes, rng: random.Random) -> bytes:
    """``data`` with 1-3 random bytes replaced (the CRC or signature then fails)."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        if b:
            b[rng.randrange(len(b))] = rng.getrandbits(8)
    return bytes(b)
