"""Run a real ground-station ``Runtime`` (control loop, command queue, supervisor) on its own asyncio
thread, for the dashboard tests: against the fake vehicle (``SimVehicle`` in real time over loopback
UDP, MAVLink + MCP1) or against the socket-free doubles of ``tests/runtime_doubles``.

Every wait is bounded: ``RuntimeThread.__enter__`` fails after ``start_timeout_s``, ``wait_for``
returns False at its timeout, and ``__exit__`` stops everything with timeouts.
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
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
        # the fake vehicle's RC calibration (1000..2000 us); fix_params sets what the preflight needs (ACRO_TRAINER 0)
        "link": {"url": f"udpout:127.0.0.1:{mavlink_port}", "fix_params": True,
                 **{f"{ch}_pwm": {"min_us": 1000, "max_us": 2000} for ch in ("roll", "pitch", "yaw", "throttle")}},
        "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}",
                  "bodies": [{"id": 1, "name": "vehicle", "role": "vehicle"},
                             {"id": 10, "name": "target0", "role": "target"}]},
        "loop": {"lockstep": False, "rate_hz": 35.0},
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


class SimProcess:
    """The fake vehicle as its own process (``groundstation sim``, as ``groundstation demo`` runs it), so its
    1 kHz physics does not share the test process's GIL with the control loop and the dashboard."""

    def __init__(self, mavlink_port: int, mocap_port: int, lockstep: bool = False, arm: bool = True) -> None:
        cmd = [sys.executable, "-m", "groundstation.cli", "sim", "--mavlink-port", str(mavlink_port), "--no-gcs-out",
               "--mocap-target", f"127.0.0.1:{mocap_port}", "--mocap-rate", "100", "--arm", "arm" if arm else "none",
               "--param", "ACRO_TRAINER=0",  # the controller needs pure rate control
               # lockstep runs faster than the wall clock: no auto-disarm while the browser test reads the page
               *(["--lockstep", "--param", "DISARM_DELAY=0"] if lockstep else [])]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def stop(self) -> str:
        """Stop it (SIGTERM, then kill after 10 s); returns its stderr tail for diagnostics."""
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10.0)
        return (err or b"").decode(errors="replace")[-2000:]


def sim_runtime(data_dir: str, extra: dict[str, Any] | None = None,
                lockstep: bool = False, arm: bool = True) -> tuple[SimProcess, Callable[[], Runtime], Settings]:
    """A started fake vehicle (arm fitted, own process) and a runtime factory connected to it over loopback.

    ``lockstep``: the simulator waits for the ground station's ack of every mocap frame
    (docs/architecture.md §Lockstep), so the flight does not depend on how busy the machine is.
    """
    mocap_port, mavlink_port = free_udp_port(), free_udp_port()
    over = {"loop": {"lockstep": lockstep, "rate_hz": 35.0}, **({} if arm else {"vehicle": {"arm": None}}),
            **(extra or {})}
    settings = sim_settings(mocap_port, mavlink_port, data_dir, over)
    return SimProcess(mavlink_port, mocap_port, lockstep, arm), (lambda: build_runtime(settings)), settings
