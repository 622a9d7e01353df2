"""Run a real ground-station ``Runtime`` (control loop, command queue, supervisor) on its own asyncio
thread, for the dashboard tests: against the fake vehicle (``SimVehicle`` in real time over loopback
UDP, MAVLink + MCP1) or against the socket-free doubles of ``tests/runtime_doubles``.

Every wait is bounded: ``RuntimeThread.__enter__`` fails after ``start_timeout_s``, ``wait_for``
returns False at its timeout, and ``__exit__`` stops everything with timeouts.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from groundstation.app import Runtime, build_runtime
from groundstation.settings import Settings, load_settings
from groundstation.snapshot import Snapshot


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sim_settings(mocap_port: int, mavlink_port: int, data_dir: str, extra: dict[str, Any] | None = None) -> Settings:
    """Settings for the fake vehicle with the servo arm fitted (matches ``ArmKind.ARM``), loopback only."""
    over: dict[str, Any] = {
        "link": {"url": f"udpout:127.0.0.1:{mavlink_port}"},
        "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}",
                  "bodies": [{"id": 1, "name": "vehicle", "role": "vehicle"},
                             {"id": 10, "name": "target0", "role": "target"}]},
        "loop": {"lockstep": False, "rate_hz": 50.0},
        "vehicle": {"arm": {}},
        "api": {"dashboard_port": 0},
        "data_dir": data_dir,
    }
    for k, v in (extra or {}).items():
        over[k] = v
    return load_settings(None, over)


class RuntimeThread:
    """``with RuntimeThread(make_runtime) as rt:`` -- the runtime runs until the block ends."""

    def __init__(self, make_runtime: Callable[[], Runtime], start_timeout_s: float = 20.0) -> None:
        self._make = make_runtime
        self._timeout = start_timeout_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._done: asyncio.Event | None = None
        self.runtime: Runtime | None = None
        self.error: BaseException | None = None

    def __enter__(self) -> RuntimeThread:
        self._thread = threading.Thread(target=self._main, name="test-runtime", daemon=True)
        self._thread.start()
        if not self._ready.wait(self._timeout) or self.runtime is None:
            raise RuntimeError(f"runtime did not start within {self._timeout} s: {self.error!r}")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._loop is not None and self._done is not None:
            self._loop.call_soon_threadsafe(self._done.set)
        if self._thread is not None:
            self._thread.join(timeout=30.0)

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._run())
        except BaseException as exc:  # surfaced through self.error / __enter__
            self.error = exc
            self._ready.set()
        finally:
            loop.close()

    async def _run(self) -> None:
        self._done = asyncio.Event()
        rt = self._make()
        await rt.start()
        self.runtime = rt
        self._ready.set()
        try:
            await self._done.wait()
        finally:
            await rt.stop(land_first=False)

    def latest(self) -> Snapshot:
        assert self.runtime is not None
        return self.runtime.loop.latest()

    def wait_for(self, pred: Callable[[Snapshot], bool], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if pred(self.latest()):
                return True
            time.sleep(0.05)
        return pred(self.latest())


def sim_runtime(data_dir: str, extra: dict[str, Any] | None = None) -> tuple[Any, Callable[[], Runtime], Settings]:
    """A started real-time ``SimVehicle`` (arm fitted) and a runtime factory connected to it over loopback."""
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    mocap_port = free_udp_port()
    sim = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0),
                                      mocap=MocapStreamConfig(rate_hz=100.0, target=("127.0.0.1", mocap_port)),
                                      params=(("ACRO_TRAINER", 0.0),)))  # the controller needs pure rate control
    settings = sim_settings(mocap_port, sim.mavlink_address[1], data_dir, extra)
    sim.start()
    return sim, (lambda: build_runtime(settings)), settings
