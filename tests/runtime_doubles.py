"""Test doubles for the runtime's protocols (VehicleLink, MocapSource): no sockets, deterministic.

``FakeLink`` records every command and answers arm/disarm/mode like a cooperative vehicle (its
``deny_arm`` / ``connected`` switches make it refuse or vanish). ``FakeMocap`` publishes a
stationary (or scripted) vehicle pose at a fixed rate from an asyncio task, on the loop thread,
with mocap timestamps on the monotonic clock.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import urljoin

from fastapi.testclient import TestClient

from groundstation.interfaces import CommandReply, CommandResult, LinkStatus, RateThrustCommand
from groundstation.messages import MocapFrame, MocapPose, MocapStats


class FakeLink:
    name = "fake"

    def __init__(self) -> None:
        self.connected = True
        self.armed = False
        self.deny_arm = False
        self.mode = "ACRO"
        self.texts: list[str] = []  # every STATUSTEXT "received" ("SEVERITY: text"); status() keeps the last 50
        self.sent: list[RateThrustCommand] = []
        self.acks: list[float] = []
        self.released = 0
        self.calls: list[str] = []

    async def start(self) -> None:
        self.calls.append("start")

    async def stop(self) -> None:
        self.calls.append("stop")

    def status(self) -> LinkStatus:
        return LinkStatus(connected=self.connected, heartbeat_age_s=0.1 if self.connected else 5.0, armed=self.armed,
                          mode=self.mode, system_id=1, statustext=tuple(self.texts[-50:]),
                          statustext_total=len(self.texts))

    def send_command(self, cmd: RateThrustCommand) -> None:
        self.sent.append(cmd)
        if len(self.sent) > 5000:
            del self.sent[:2500]

    def release(self) -> None:
        self.released += 1

    async def arm(self, force: bool = False) -> CommandReply:
        self.calls.append("arm")
        if self.deny_arm:
            return CommandReply(CommandResult.DENIED, "PreArm: test denial")
        self.armed = True
        return CommandReply(CommandResult.ACCEPTED)

    async def disarm(self, force: bool = False) -> CommandReply:
        self.calls.append("disarm")
        self.armed = False
        return CommandReply(CommandResult.ACCEPTED)

    async def set_mode(self, mode: str) -> CommandReply:
        self.calls.append(f"mode {mode}")
        if mode not in ("ACRO", "LAND", "STABILIZE", "GUIDED_NOGPS"):
            return CommandReply(CommandResult.DENIED, f"unknown mode {mode}")
        self.mode = mode
        return CommandReply(CommandResult.ACCEPTED)

    def lockstep_ack(self, t_mocap_s: float) -> None:
        self.acks.append(t_mocap_s)


class FakeMocap:
    name = "fake-mocap"

    def __init__(self, rate_hz: float = 100.0, body_id: int = 1,
                 pose: Callable[[float], tuple[float, float, float]] | None = None) -> None:
        self.rate_hz = rate_hz
        self.body_id = body_id
        # a real mocap pose is never bit-identical frame to frame (noise); a constant one is a frozen pose
        # (groundstation/pose_guard.py), so the default dithers by 1 nm
        self.pose = pose or (lambda t: (0.0, 0.0, 0.1 + 1e-9 * (self._frames % 2)))
        self.enabled = True
        self._task: asyncio.Task[None] | None = None
        self._frames = 0

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        self._task = asyncio.create_task(self._run(on_frame))

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    def stats(self) -> MocapStats:
        return MocapStats(frames=self._frames, rate_hz=self.rate_hz if self.enabled else 0.0, latency_ms=0.0)

    async def _run(self, on_frame: Callable[[MocapFrame], None]) -> None:
        period = 1.0 / self.rate_hz
        while True:
            await asyncio.sleep(period)
            if not self.enabled:
                continue
            t = time.monotonic()
            self._frames += 1
            p = self.pose(t)
            body = MocapPose(self.body_id, "vehicle", self._frames, t, t, p, (1.0, 0.0, 0.0, 0.0), True)
            on_frame(MocapFrame(self._frames, t, t, (body,)))


def finite(x: float) -> bool:
    return math.isfinite(x)


def poll_state(state: Callable[[], dict], pred: Callable[[dict], bool], max_s: float) -> dict:
    """Poll ``state()`` (a REST ``/state`` body) every 20 ms until ``pred`` holds or ``max_s`` passed (wall clock);
    asserts ``pred`` on the last one and returns it."""
    t_end = time.monotonic() + max_s
    s = state()
    while not pred(s) and time.monotonic() < t_end:
        time.sleep(0.02)
        s = state()
    assert pred(s), s["supervisor"]
    return s



class _LoopbackClient(TestClient):
    def websocket_connect(self, url: str, *args: Any, **kwargs: Any) -> Any:
        """starlette joins a relative URL to ``ws://testserver`` whatever the base URL is: use the loopback host."""
        return super().websocket_connect(urljoin("ws://127.0.0.1", url), *args, **kwargs)


def api_client(app: Any, headers: dict[str, str] | None = None, **kwargs: Any) -> TestClient:
    """A ``TestClient`` as a well-behaved local client talks to the REST API: a loopback ``Host`` (the request
    guard refuses other names on a loopback bind: DNS rebinding) and ``Content-Type: application/json`` on every
    request (state changes without it get 415), body or not (groundstation/security.py ``RequestGuard``)."""
    return _LoopbackClient(app, base_url="http://127.0.0.1",
                           headers={"content-type": "application/json", **(headers or {})}, **kwargs)
