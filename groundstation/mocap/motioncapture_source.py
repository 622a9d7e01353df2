"""Vicon, OptiTrack, VRPN, ... through ``motioncapture`` (libmotioncapture's Python binding).

The binding is blocking (``waitForNextFrame`` has no timeout) and exposes no capture timestamp, so:

* one daemon thread connects and waits for frames, and hands each to the loop with
  ``call_soon_threadsafe`` (``on_frame`` always runs on the loop thread);
* the frame's time is the receiver's monotonic clock **taken in that thread right after
  ``waitForNextFrame`` returns** (the closest to capture this library allows). This is the one
  source whose ``t_mocap_s`` is an arrival time; ``latency_ms`` is then NaN.

``address`` is ``'<type>:<host>'`` (``vicon``, ``optitrack``, ``vrpn``, ``qualisys``, ``mock``...).
Positions are metres, rotations ``Quaternion(w, x, y, z)`` body->world in the system's world;
``MocapConfig.up_axis`` converts y-up systems (OptiTrack's default) to ENU.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

from groundstation.messages import MocapFrame, MocapPose, MocapStats
from groundstation.mocap.bodies import BodyTable
from groundstation.mocap.checks import FrameChecker, Verdict
from groundstation.mocap.config import MocapConfig, UpAxis
from groundstation.mocap.convert import NAN3, NAN4, Quat, to_enu

log = logging.getLogger(__name__)

Connector = Callable[[str, dict[str, str]], Any]  # motioncapture.connect(type, {"hostname": ...})


def parse_address(address: str) -> tuple[str, dict[str, str]]:
    """'vicon:192.168.1.2' -> ('vicon', {'hostname': '192.168.1.2'}); 'mock' -> ('mock', {})."""
    kind, sep, host = address.partition(":")
    if not kind:
        raise ValueError(f"motioncapture address needs '<type>:<host>', got {address!r}")
    return kind.lower(), ({"hostname": host} if sep and host else {})


def pose_from_rigid_body(position: Any, rotation: Any, up: UpAxis) -> tuple[bool, tuple[float, float, float], Quat]:
    """libmotioncapture RigidBody (position metres, rotation .w .x .y .z) -> (tracked, p ENU, q ENU)."""
    try:
        p = (float(position[0]), float(position[1]), float(position[2]))
        q = (float(rotation.w), float(rotation.x), float(rotation.y), float(rotation.z))
        if not all(math.isfinite(v) for v in (*p, *q)):
            return False, NAN3, NAN4
        p_enu, q_enu = to_enu(p, q, up)
    except (ValueError, TypeError, IndexError, AttributeError):
        return False, NAN3, NAN4
    return True, p_enu, q_enu


def _resolve(fut: asyncio.Future[None], error: BaseException | None) -> None:
    if not fut.done():
        if error is None:
            fut.set_result(None)
        else:
            fut.set_exception(error)


class MotionCaptureSource:
    """``MocapSource`` over libmotioncapture. ``connect`` is injectable (tests, other bindings)."""

    name = "motioncapture"

    def __init__(self, cfg: MocapConfig, arrival_clock: Callable[[], float] = time.monotonic,
                 connect: Connector | None = None) -> None:
        self.cfg = cfg
        self._clock = arrival_clock
        self._connect = connect
        self._bodies = BodyTable(cfg)
        # capture time = arrival time here: clocks are trivially comparable, latency is not measurable
        self.checker = FrameChecker(cfg.stale_timeout_s, clocks_comparable=False)
        self._on_frame: Callable[[MocapFrame], None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._ready: asyncio.Future[None] | None = None
        self._extra_ids: dict[str, int] = {}
        self._frame_counter = 0
        self.error: str | None = None

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        kind, options = parse_address(self.cfg.address)
        connect = self._connect
        if connect is None:
            import motioncapture  # lazy: a C++ binding, only this source needs it

            connect = motioncapture.connect
        self._on_frame = on_frame
        self._loop = asyncio.get_running_loop()
        self._ready = self._loop.create_future()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(connect, kind, options), name="motioncapture",
                                        daemon=True)
        self._thread.start()
        try:
            await asyncio.wait_for(asyncio.shield(self._ready), 10.0)
        except TimeoutError as exc:
            self._stop.set()
            raise ConnectionError(f"motioncapture {kind} {options}: no connection within 10 s") from exc

    def _run(self, connect: Connector, kind: str, options: dict[str, str]) -> None:
        loop = self._loop
        assert loop is not None and self._ready is not None
        ready = self._ready
        try:
            mc = connect(kind, options)
        except Exception as exc:
            loop.call_soon_threadsafe(_resolve, ready, ConnectionError(f"motioncapture {kind} {options}: {exc!r}"))
            return
        loop.call_soon_threadsafe(_resolve, ready, None)
        while not self._stop.is_set():
            try:
                mc.waitForNextFrame()
                t = self._clock()
                raw = [(name, rb.position, rb.rotation) for name, rb in mc.rigidBodies.items()]
                converted = [(str(name), *pose_from_rigid_body(pos, rot, self.cfg.up_axis)) for name, pos, rot in raw]
            except Exception as exc:
                self.error = repr(exc)
                log.warning("motioncapture frame failed: %r", exc)
                loop.call_soon_threadsafe(self.checker.bad_packet)
                time.sleep(0.01)
                continue
            if self._stop.is_set():
                break
            try:
                loop.call_soon_threadsafe(self.handle_bodies, t, converted)
            except RuntimeError:  # loop closed
                break

    async def stop(self) -> None:
        self._stop.set()  # the thread ends after its current waitForNextFrame (daemon: never blocks exit)
        self._thread = None
        self._on_frame = None

    def stats(self) -> MocapStats:
        return self.checker.stats(self._clock())

    def is_stale(self) -> bool:
        return self.checker.is_stale(self._clock())

    def _id_for(self, name: str) -> int:
        bid = self._bodies.id_for_name(name, -1)
        if bid >= 0:
            return bid
        if name not in self._extra_ids:
            self._extra_ids[name] = 1000 + len(self._extra_ids)
        return self._extra_ids[name]

    def handle_bodies(self, t_s: float, bodies: list[tuple[str, bool, tuple[float, float, float], Quat]]) -> \
            MocapFrame | None:
        """Loop thread: one converted frame -> checks -> ``on_frame``."""
        t_arrival = self._clock()
        self._frame_counter += 1
        verdict, frame_no = self.checker.check(self._frame_counter, t_s, t_arrival)
        if verdict is not Verdict.OK:
            return None
        poses = [MocapPose(self._id_for(name), name, frame_no, t_s, t_arrival, p, q, tracked)
                 for name, tracked, p, q in bodies]
        frame = self._bodies.assemble(frame_no, t_s, t_arrival, poses)
        if self._on_frame is not None:
            try:
                self._on_frame(frame)
            except Exception:
                log.exception("mocap on_frame callback failed")
        return frame
