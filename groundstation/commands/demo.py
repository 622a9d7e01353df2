"""`groundstation demo`: the fake vehicle in real time + the ground station + REST (+ dashboard), loopback.

The fake vehicle runs as a subprocess (``groundstation sim``) on free loopback ports; the ground
station connects to it exactly as to a real vehicle (MAVLink over UDP, MCP1 mocap over UDP).
``--fly`` takes off and flies the §11.1 sequence by itself. Ctrl-C lands and disarms first, then
stops the fake vehicle and exits.
"""

from __future__ import annotations

import argparse
import logging
import socket
import subprocess
import sys
import time
from typing import Any

from groundstation.settings import Settings, add_settings_arguments, settings_from_args


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sim_command(settings: Settings, mavlink_port: int, mocap_port: int) -> list[str]:
    """The ``groundstation sim`` command line matching the vehicle profile."""
    fitted = "arm" if settings.vehicle.arm is not None else ("bar" if settings.vehicle.bar is not None else "none")
    return [sys.executable, "-m", "groundstation.cli", "sim", "--mavlink-port", str(mavlink_port), "--no-gcs-out",
            "--mocap-target", f"127.0.0.1:{mocap_port}", "--mocap-rate", f"{settings.sim.mocap_rate_hz:g}",
            "--seed", str(settings.sim.seed), "--arm", fitted]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=None, help="REST port (default settings.api.port = 8000)")
    p.add_argument("--no-dashboard", action="store_true", help="REST only")
    p.add_argument("--fly", action="store_true", help="arm, take off and fly the §11.1 sequence automatically")
    add_settings_arguments(p)


def run(args: argparse.Namespace) -> int:
    from groundstation.api import run_server
    from groundstation.app import build_runtime

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    mav_port, mocap_port = free_udp_port(), free_udp_port()
    extra: dict[str, Any] = {"link": {"url": f"udpout:127.0.0.1:{mav_port}"},
                             "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}"},
                             "loop": {"lockstep": False}}
    if args.port is not None:
        extra["api"] = {"port": args.port}
    try:
        settings = settings_from_args(args, extra)
    except (ValueError, OSError) as exc:
        print(f"groundstation demo: {exc}", file=sys.stderr)
        return 2
    cmd = sim_command(settings, mav_port, mocap_port)
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(0.5)
        if sim.poll() is not None:
            out = sim.stdout.read() if sim.stdout else ""
            print(f"groundstation demo: the fake vehicle did not start:\n{out}", file=sys.stderr)
            return 1
        print(f"fake vehicle: pid {sim.pid}, MAVLink udp 127.0.0.1:{mav_port}, mocap MCP1 -> 127.0.0.1:{mocap_port} "
              f"at {settings.sim.mocap_rate_hz:g} Hz (real time)", flush=True)

        def make_runtime():  # type: ignore[no-untyped-def]
            rt = build_runtime(settings)
            if args.fly:
                rt.extras.append(_AutoPilot(rt))
            return rt

        return run_server(settings, make_runtime, dashboard=not args.no_dashboard,
                          banner=lambda line: print(line, flush=True))
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            sim.kill()
            sim.wait(timeout=5.0)


class _AutoPilot:
    """``--fly``: waits for 'ready', arms, takes off to 2 m and flies the §11.1 sequence (via the command queue)."""

    def __init__(self, rt: Any) -> None:
        import asyncio

        self._rt = rt
        self._task = asyncio.get_event_loop().create_task(self._run())

    async def _run(self) -> None:
        import asyncio

        from controllers.trajectory import ThesisSequenceSpec
        from groundstation import commands_api as ca
        from groundstation.snapshot import SupervisorState

        log = logging.getLogger("demo")
        while self._rt.loop.latest().supervisor.state is not SupervisorState.READY:
            await asyncio.sleep(0.2)
        for cmd in (ca.RecorderStart(None), ca.Arm(), ca.Takeoff(2.0, 0.5)):
            out = await self._rt.commands.call(cmd)
            log.info("demo: %s -> %s %s", type(cmd).__name__, out.status, out.detail)
            if not out.ok and not isinstance(cmd, ca.RecorderStart):
                return
            await asyncio.sleep(1.0)
        await asyncio.sleep(8.0)
        out = await self._rt.commands.call(ca.FlyTrajectory(ThesisSequenceSpec()))
        log.info("demo: §11.1 sequence -> %s %s", out.status, out.detail)

    def stop(self) -> None:
        self._task.cancel()
