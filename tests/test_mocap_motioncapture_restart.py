"""motioncapture source: stop() then start() leaves exactly one reader.

The binding's ``waitForNextFrame`` blocks with no timeout, so ``stop`` cannot end a reader that is waiting; a
later ``start`` (the loop's fall-back to the old source after a refused ``PUT /mocap``, or a plain restart) must
not revive it. The fake backend here blocks ``waitForNextFrame`` until the test releases one frame on that
connection, so which reader delivers what is deterministic. Frames carry their connection in ``p_m[0]``.
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from async_helpers import run, until

from groundstation.messages import MocapFrame
from groundstation.mocap.config import BodyConfig, MocapConfig, MocapKind
from groundstation.mocap.motioncapture_source import STOP_JOIN_S, MotionCaptureSource


@dataclass
class _Quat:
    w: float = 1.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


@dataclass
class _Body:
    position: Any
    rotation: _Quat


class GatedMocap:
    """One connection: ``waitForNextFrame`` returns only when the test has released a frame (bounded: 10 s)."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.gate = threading.Semaphore(0)
        self.waiting = threading.Event()  # set while a reader is blocked in waitForNextFrame
        self.read = threading.Event()  # set when a frame's bodies were read
        self.thread: threading.Thread | None = None
        self.frames = 0

    def waitForNextFrame(self) -> None:  # noqa: N802 (the binding's name)
        self.thread = threading.current_thread()
        self.waiting.set()
        released = self.gate.acquire(timeout=10.0)
        self.waiting.clear()
        if not released:
            raise TimeoutError("test never released a frame")
        self.frames += 1

    @property
    def rigidBodies(self) -> dict[str, _Body]:  # noqa: N802
        self.read.set()
        return {"cf1": _Body(np.array([float(self.index), float(self.frames), 1.0]), _Quat())}

    def release(self, n: int = 1) -> None:
        for _ in range(n):
            self.gate.release()


class GatedBackend:
    """Stands in for ``motioncapture.connect``: a new ``GatedMocap`` per connection."""

    def __init__(self) -> None:
        self.connections: list[GatedMocap] = []

    def connect(self, kind: str, options: dict[str, str]) -> GatedMocap:
        mc = GatedMocap(len(self.connections))
        self.connections.append(mc)
        return mc


def _source(backend: GatedBackend) -> MotionCaptureSource:
    cfg = MocapConfig(kind=MocapKind.MOTIONCAPTURE, address="vicon:10.0.0.2", bodies=(BodyConfig(id=1, name="cf1"),))
    return MotionCaptureSource(cfg, connect=backend.connect)


def _connection_of(f: MocapFrame) -> int:
    b = f.body(1)
    assert b is not None and b.tracked
    return int(b.p_m[0])


async def _started(n_frames: int) -> tuple[GatedBackend, MotionCaptureSource, list[MocapFrame], Any]:
    """A started source on a gated backend whose first connection has delivered ``n_frames`` frames."""
    backend = GatedBackend()
    src = _source(backend)
    first: list[MocapFrame] = []
    await src.start(first.append)
    old = backend.connections[0]
    old.release(n_frames)
    assert await until(lambda: len(first) == n_frames)
    return backend, src, first, old


def test_stop_then_start_leaves_one_reader() -> None:
    async def body() -> None:
        backend, src, first, old = await _started(3)
        assert await until(old.waiting.is_set)  # the reader is blocked in waitForNextFrame, as in the field
        await src.stop()
        second: list[MocapFrame] = []
        await src.start(second.append)
        assert len(backend.connections) == 2
        new = backend.connections[1]
        old.release(5)  # the stale reader wakes up: it must end, delivering nothing
        assert old.thread is not None
        assert await until(lambda: not old.thread.is_alive())  # type: ignore[union-attr]
        new.release(4)
        assert await until(lambda: len(second) >= 4)
        await asyncio.sleep(0.05)  # room for any duplicate
        assert [_connection_of(f) for f in second] == [1, 1, 1, 1]
        assert len(first) == 3 and old.frames == 4  # after stop the stale reader took one frame and ended
        assert [f.frame for f in second] == sorted({f.frame for f in second})  # no frame twice
        readers = [t for t in threading.enumerate() if t.name == "motioncapture"]
        assert readers == [new.thread]
        await src.stop()
        new.release()
        assert await until(lambda: not new.thread.is_alive())  # type: ignore[union-attr]
        assert len(second) == 4

    run(body)


def test_a_frame_queued_before_stop_is_not_delivered_after_it() -> None:
    """The reader handed a frame to the loop just before ``stop``; the restarted source must not receive it."""

    async def body() -> None:
        backend, src, first, old = await _started(1)
        old.read.clear()
        old.release()
        # hold the loop thread (synchronously) while the reader reads the frame and queues its hand-over
        assert old.read.wait(5.0)
        deadline = time.monotonic() + 5.0
        while not old.waiting.is_set() and time.monotonic() < deadline:  # back in waitForNextFrame: queued
            time.sleep(0.001)
        await src.stop()  # sets the flag before the loop runs the queued hand-over
        second: list[MocapFrame] = []
        await src.start(second.append)
        await asyncio.sleep(0.05)
        assert len(first) == 1 and second == []
        new = backend.connections[1]
        new.release(2)
        assert await until(lambda: len(second) == 2)
        assert [_connection_of(f) for f in second] == [1, 1]
        await src.stop()
        old.release()
        new.release()

    run(body)


def test_stop_does_not_block_the_loop() -> None:
    """``stop`` waits for the reader (so its connection is normally closed before a new one opens), but at most
    ``STOP_JOIN_S`` for one blocked for good (a silent stream), and in a worker thread: the loop keeps running."""

    async def body() -> None:
        backend = GatedBackend()
        src = _source(backend)
        await src.start(lambda f: None)
        mc = backend.connections[0]
        assert await until(mc.waiting.is_set)
        ticks = 0

        async def ticker() -> None:
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.01)

        task = asyncio.create_task(ticker())
        t0 = time.monotonic()
        await src.stop()
        elapsed = time.monotonic() - t0
        task.cancel()
        assert STOP_JOIN_S * 0.8 <= elapsed < 2.0 and ticks >= 5  # the loop ran during the bounded join
        mc.release()
        assert mc.thread is not None
        assert await until(lambda: not mc.thread.is_alive())  # type: ignore[union-attr]

    run(body)
