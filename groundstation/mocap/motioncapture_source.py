"""Vicon, OptiTrack, VRPN, ... through ``motioncapture`` (libmotioncapture's Python binding).

The binding is blocking (``waitForNextFrame`` has no timeout) and exposes no capture timestamp, so:

* one daemon thread connects and waits for frames, and hands each to the loop with
  ``call_soon_threadsafe`` (``on_frame`` always runs on the loop thread);
* every ``start`` gets its own stop ``Event`` and connection, handed to its own thread: ``stop`` sets that
  event, and a thread still blocked in ``waitForNextFrame`` (the binding cannot be interrupted) sees it when
  the call returns, even if a later ``start`` has begun a new thread meanwhile. Its frames are dropped twice:
  the thread checks its event before handing a frame over, and the hand-over itself (on the loop thread)
  checks it again, so nothing it read after ``stop`` returned reaches ``on_frame``. ``stop`` then waits (in a
  worker thread, at most ``STOP_JOIN_S``) for the old thread to end, so its connection is normally closed
  before a new one opens; a stream that has gone silent leaves it blocked, harmless (a daemon, its frames
  dropped);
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
from groundstation.mocap.bodies import BodyTable, deliver
from groundstation.mocap.checks import FrameChecker, Verdict
from groundstation.mocap.config import MocapConfig, UpAxis
from groundstation.mocap.convert import NAN3, NAN4, Quat, to_enu

log = logging.getLogger(__name__)

Connector = Callable[[str, dict[str, str]], Any]  # motioncapture.connect(type, {"hostname": ...})

STOP_JOIN_S = 0.25  # how long stop() waits for the reader to leave waitForNextFrame (a few frames at 100 Hz)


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
        self._thread: threading.Thread | None = None
        self._stop: threading.Event | None = None  # the running reader's own stop flag (a new one per start)
        self._extra_ids: dict[str, int] = {}
        self._frame_counter = 0
        self.error: str | None = None

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        kind, options = parse_address(self.cfg.address)
        connect = self._connect
        if connect is None:
            import motioncapture  # lazy: a C++ binding, only this source needs it

            connect = motioncapture.connect
        if self._stop is not None:  # started twice without a stop: end the running reader first
            await self.stop()
        self._on_frame = on_frame
        loop = asyncio.get_running_loop()
        ready: asyncio.Future[None] = loop.create_future()
        # this start's own flag: a reader of an earlier start keeps its own (set) flag and so always ends
        stop = threading.Event()
        self._stop = stop
        self._thread = threading.Thread(target=self._run, args=(connect, kind, options, loop, ready, stop),
                                        name="motioncapture", daemon=True)
        self._thread.start()
        try:
            await asyncio.wait_for(asyncio.shield(ready), 10.0)
        except TimeoutError as exc:
            await self.stop()
            raise ConnectionError(f"motioncapture {kind} {options}: no connection within 10 s") from exc
        except BaseException:  # connect failed (or cancelled): the reader has ended or will on its flag
            await self.stop()
            raise

    def _run(self, connect: Connector, kind: str, options: dict[str, str], loop: asyncio.AbstractEventLoop,
             ready: asyncio.Future[None], stop: threading.Event) -> None:
        """Reader thread of one ``start``: reads only its own ``stop`` (never ``self._stop``, which a later
        ``start`` replaces), and its connection ``mc`` is local, closed when the thread ends."""
        try:
            mc = connect(kind, options)
        except Exception as exc:
            loop.call_soon_threadsafe(_resolve, ready, ConnectionError(f"motioncapture {kind} {options}: {exc!r}"))
            return
        try:
            loop.call_soon_threadsafe(_resolve, ready, None)
        except RuntimeError:  # loop closed
            return
        while not stop.is_set():
            try:
                mc.waitForNextFrame()
                if stop.is_set():
                    break
                t = self._clock()
                raw = [(name, rb.position, rb.rotation) for name, rb in mc.rigidBodies.items()]
                converted = [(str(name), *pose_from_rigid_body(pos, rot, self.cfg.up_axis)) for name, pos, rot in raw]
            except Exception as exc:
                if stop.is_set():
                    break
                self.error = repr(exc)
                log.warning("motioncapture frame failed: %r", exc)
                try:
                    loop.call_soon_threadsafe(self._bad_packet, stop)
                except RuntimeError:  # loop closed
                    break
                time.sleep(0.01)
                continue
            if stop.is_set():  # stopped while converting: this reader delivers nothing more
                break
            try:
                loop.call_soon_threadsafe(self._deliver, stop, t, converted)
            except RuntimeError:  # loop closed
                break

    def _deliver(self, stop: threading.Event, t_s: float,
                 bodies: list[tuple[str, bool, tuple[float, float, float], Quat]]) -> None:
        """Loop thread: a frame scheduled by a reader that has since been stopped is dropped here (``stop``
        runs on this thread too, so after it returns none of that reader's frames gets through)."""
        if not stop.is_set():
            self.handle_bodies(t_s, bodies)

    def _bad_packet(self, stop: threading.Event) -> None:
        if not stop.is_set():
            self.checker.bad_packet()

    async def stop(self) -> None:
        stop, thread = self._stop, self._thread
        self._stop = None
        self._thread = None
        self._on_frame = None
        if stop is None:
            return
        stop.set()  # that reader ends after its current waitForNextFrame, delivering nothing more
        if thread is not None and thread.is_alive() and thread is not threading.current_thread():
            # bounded, off the loop: waitForNextFrame has no timeout, a silent stream keeps the (daemon) thread
            await asyncio.to_thread(thread.join, STOP_JOIN_S)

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
        return deliver(self._bodies.assemble(frame_no, t_s, t_arrival, poses), self._on_frame)
