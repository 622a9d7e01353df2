"""A small pymavlink test pilot for the fake vehicle, flying it over real loopback sockets in lockstep.

It is deliberately independent of the ground station's runtime: it speaks MAVLink 2 as a GCS
(sysid 255), reads the MCP1 mocap stream with ``groundstation.mocap.wire.decode`` and, on each
mocap frame, sends its RC override (ACRO sticks) and GCS heartbeat (1 Hz on mocap time), then the
lockstep ack (TIMESYNC tc1 = 0, ts1 = t_k in ns). Every wait is bounded (socket timeouts, step
counts), so a broken simulator fails a test instead of hanging it.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.mocap import wire

UINT16_MAX = 65535


class _Sink:
    def __init__(self) -> None:
        self.buf: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.buf.append(bytes(b))


@dataclass
class PilotLog:
    frames: list[wire.WireFrame] = field(default_factory=list)
    raw_frames: list[bytes] = field(default_factory=list)
    attitude: list[Any] = field(default_factory=list)  # ATTITUDE messages
    heartbeats: list[Any] = field(default_factory=list)
    statustext: list[str] = field(default_factory=list)
    acks: list[Any] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    by_type: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)  # type -> (t_mocap_s, msg)


class SimPilot:
    """GCS-side test pilot. Create it first (it owns the mocap port), then ``connect`` to the sim."""

    def __init__(self, sysid: int = 255, compid: int = 190, recv_timeout_s: float = 10.0) -> None:
        self.sysid = sysid
        self.mocap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mocap_sock.bind(("127.0.0.1", 0))
        self.mocap_sock.settimeout(recv_timeout_s)
        self.mav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mav_sock.bind(("127.0.0.1", 0))
        self.mav_sock.setblocking(False)
        self._sink = _Sink()
        self.mav = mavlink2.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.vehicle: tuple[str, int] | None = None
        self.log = PilotLog()
        # ch1..ch8; ch3 low, sticks centred; ch6/ch7 0 = not overridden
        self.rc: list[int] = [1500, 1500, 1000, 1500, 0, 0, 0, 0]
        self.overriding = True
        self.heartbeats = True
        self.acking = True
        self.t_s = 0.0  # mocap time of the latest frame
        self._next_hb_s = 0.0
        self._queued: list[Any] = []

    @property
    def mocap_address(self) -> tuple[str, int]:
        host, port = self.mocap_sock.getsockname()[:2]
        return (str(host), int(port))

    def connect(self, vehicle: tuple[str, int]) -> None:
        self.vehicle = vehicle

    def close(self) -> None:
        self.mocap_sock.close()
        self.mav_sock.close()

    # -------------------------------------------------------------- sending
    def send(self, msg: Any) -> None:
        """Queue a message for the next frame (sent before its lockstep ack)."""
        self._queued.append(msg)

    def send_raw(self, data: bytes) -> None:
        assert self.vehicle is not None
        self.mav_sock.sendto(data, self.vehicle)

    def _tx(self, msg: Any) -> None:
        self.mav.send(msg)
        for b in self._sink.buf:
            self.send_raw(b)
        self._sink.buf.clear()

    # -------------------------------------------------------------- the lockstep cycle
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._one_frame()

    def run_for(self, seconds: float, rate_hz: float = 100.0) -> None:
        self.step(max(1, int(round(seconds * rate_hz))))

    def _one_frame(self) -> None:
        data = self.mocap_sock.recv(65535)  # raises socket.timeout when the sim is stuck
        f = wire.decode(data)
        self.log.raw_frames.append(data)
        self.log.frames.append(f)
        self.t_s = f.t_capture_us * 1e-6
        self.drain()
        if self.heartbeats and self.t_s + 1e-9 >= self._next_hb_s:
            self._tx(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            self._next_hb_s += 1.0
        if self.overriding:
            self._tx(self.mav.rc_channels_override_encode(1, 1, *self.rc))
        queued, self._queued = self._queued, []
        for m in queued:
            self._tx(m)
        if self.acking:
            self._tx(self.mav.timesync_encode(0, f.t_capture_us * 1000))

    def drain(self) -> None:
        while True:
            try:
                data = self.mav_sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return
            for m in self._parser.parse_buffer(data) or []:
                self._record(m)

    def _record(self, m: Any) -> None:
        t = m.get_type()
        self.log.by_type.setdefault(t, []).append((self.t_s, m))
        if t == "ATTITUDE":
            self.log.attitude.append(m)
        elif t == "HEARTBEAT":
            self.log.heartbeats.append(m)
        elif t == "STATUSTEXT":
            self.log.statustext.append(m.text)
        elif t == "COMMAND_ACK":
            self.log.acks.append(m)
        elif t == "PARAM_VALUE":
            self.log.params[m.param_id] = m.param_value

    # -------------------------------------------------------------- helpers
    def wait_for(self, pred: Callable[[], bool], max_s: float) -> bool:
        for _ in range(int(max_s * 100) + 1):
            if pred():
                return True
            self.step()
        return pred()

    def command(self, cmd: int, *params: float, max_s: float = 2.0) -> int:
        """COMMAND_LONG and its COMMAND_ACK result (-1 if none within max_s of sim time)."""
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.log.acks)
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        for _ in range(int(max_s * 100) + 1):
            self.step()
            for a in self.log.acks[n0:]:
                if a.command == cmd:
                    return int(a.result)
        return -1

    def arm(self, force: bool = False) -> int:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0)

    def disarm(self) -> int:
        return self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def set_mode(self, custom_mode: int) -> int:
        return self.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def param_set(self, name: str, value: float, max_s: float = 1.0) -> float:
        self.log.params.pop(name, None)
        self.send(self.mav.param_set_encode(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32))
        self.wait_for(lambda: name in self.log.params, max_s)
        return self.log.params.get(name, math.nan)

    def param_get(self, name: str, max_s: float = 1.0) -> float:
        self.log.params.pop(name, None)
        self.send(self.mav.param_request_read_encode(1, 1, name.encode(), -1))
        self.wait_for(lambda: name in self.log.params, max_s)
        return self.log.params.get(name, math.nan)

    def heartbeat(self) -> Any | None:
        return self.log.heartbeats[-1] if self.log.heartbeats else None

    def armed(self) -> bool:
        hb = self.heartbeat()
        return hb is not None and bool(hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    def mode(self) -> int:
        hb = self.heartbeat()
        return -1 if hb is None else int(hb.custom_mode)

    def vehicle_pose(self, name: str = "") -> wire.WireBody | None:
        if not self.log.frames:
            return None
        bodies = self.log.frames[-1].bodies
        for b in bodies:
            if not name or b.name == name:
                return b
        return None


def wait_real(pred: Callable[[], bool], timeout_s: float) -> bool:
    """Bounded wall-clock wait for non-lockstep helpers (never asserted on, only a guard)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def loopback_vehicle(**config: Any) -> Any:
    """A started real-time ``SimVehicle`` on a free loopback MAVLink port, its mocap to a closed port (for the
    tests that talk MAVLink to it as a third-party GCS would); ``config``: more ``SimVehicleConfig`` fields."""
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(target=sink.getsockname()),
                                    **config))
    sink.close()
    v.start()
    return v
