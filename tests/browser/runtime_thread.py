"""Run a real ground-station ``Runtime`` (control loop, command queue, supervisor) on its own asyncio
thread, for the dashboard tests: against the fake vehicle (``SimVehicle`` in lockstep over loopback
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
from pathlib import Path
from typing import Any

from groundstation.app import Runtime, build_runtime
from groundstation.settings import Settings
from groundstation.snapshot import Snapshot


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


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


class LockstepSim:
    """The fake vehicle (``SimVehicle``, MuJoCo + ArduCopter emulation) in lockstep on a thread, with the
    flight recipe of ``groundstation/lockstep_harness.py``'s lab (the §11.2 lab: table, two targets, a brick;
    the arm fitted, hover mass with the arm; docs/runtime.md §Tasks). In lockstep the simulated time only
    advances as the ground station answers, so the flight does not depend on how busy the machine is
    (this one also renders WebGL in software for the browser test)."""

    def __init__(self, data_dir: str, extra: dict[str, Any] | None = None) -> None:
        from groundstation.lockstep_harness import LAB_SIM_PARAMS, lab_physics_config, lab_settings
        from groundstation.sim.mocap_stream import MocapStreamConfig
        from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

        mocap_port = free_udp_port()
        self.vehicle = SimVehicle(
            SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True,
                             mocap=MocapStreamConfig(target=("127.0.0.1", mocap_port)),
                             # pure rate control; no auto-disarm while a test reads the page (sim time runs fast)
                             params=LAB_SIM_PARAMS),
            physics_config=lab_physics_config(None, with_load=True))
        self.settings: Settings = lab_settings(mocap_port, self.vehicle.mavlink_address, Path(data_dir),
                                               {"api": {"dashboard_port": 0}, **(extra or {})})

    def start(self) -> None:
        """After the runtime is up: the first mocap frame must find the ground station listening."""
        self.vehicle.start()

    def make_runtime(self) -> Runtime:
        return build_runtime(self.settings)

    def stop(self) -> None:
        self.vehicle.stop()
        self.vehicle.join(10.0)
        self.vehicle.close()
