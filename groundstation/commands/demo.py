"""`groundstation demo`: the fake vehicle in real time + the ground station + REST (+ dashboard), loopback.

The fake vehicle runs in a child process on free loopback ports; the ground station connects to it
exactly as to a real vehicle (MAVLink over UDP, MCP1 mocap over UDP).
``--fly`` takes off and flies the §11.1 sequence by itself. Ctrl-C lands and disarms first, then
stops the fake vehicle and exits.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import Any

from groundstation.netutil import free_port
from groundstation.settings import Settings, add_settings_arguments, overrides_to_dict, settings_from_args


def _vehicle_fitting(settings: Settings) -> str:
    return "arm" if settings.vehicle.arm is not None else ("bar" if settings.vehicle.bar is not None else "none")


def run_fake_vehicle(mavlink_port: int, mocap_port: int, mocap_rate_hz: float, seed: int, fitting: str,
                     stop: Any, control: Any = None) -> None:
    """Child process: the fake vehicle in real time until ``stop`` is set (or the parent dies).

    ``control``: this process's end of the demo's pipe, served by ``groundstation.sim.control`` (the
    dashboard's Simulator panel: disturbances, wind, reset, fixed bar, spawn a load).

    SIGINT is ignored here: on Ctrl-C the ground station lands the vehicle first, and only then stops
    this process. ACRO as the airframe boots it (``groundstation sim --rate-loop-only`` gives the "rate
    loop only" option, ACRO_OPTIONS bit 1, for comparison).
    """
    import dataclasses
    import os
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from groundstation.sim.config import ArmKind, PhysicsConfig
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    physics = dataclasses.replace(PhysicsConfig(), arm_kind=ArmKind(fitting))  # default ACRO, the airframe's tune
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", mavlink_port), seed=seed,
                                          mocap=MocapStreamConfig(rate_hz=mocap_rate_hz,
                                                                  target=("127.0.0.1", mocap_port))),
                         physics_config=physics)
    parent = os.getppid()

    def watchdog() -> None:
        while not stop.wait(0.5):
            if os.getppid() != parent:  # the ground station died: do not fly on forever
                break
        vehicle.stop()

    threading.Thread(target=watchdog, daemon=True).start()
    if control is not None:
        from groundstation.sim.control import start_control_thread

        start_control_thread(control, vehicle, stop)
    try:
        vehicle.run()
    finally:
        vehicle.close()


def startup_t0() -> float:
    """Wall-clock time the start-up began: ``scripts/run.sh``'s start (``GS_STARTUP_T0``, epoch s), else now."""
    import os

    try:
        t0 = float(os.environ.get("GS_STARTUP_T0", ""))
    except ValueError:
        return time.time()
    return t0 if 0.0 < t0 <= time.time() else time.time()


class StartupSteps:
    """The start-up's steps on the console, each with the time since ``t0`` ("[ 12.3 s] ..."); ``say`` prints."""

    def __init__(self, t0: float, say: Any = None) -> None:
        self.t0 = t0
        self._say = say or (lambda line: print(line, flush=True))

    def __call__(self, text: str) -> None:
        self._say(f"[{time.time() - self.t0:6.1f} s] {text}")


def waiting_text(snap: Any) -> tuple[str, bool]:
    """(what the start-up is waiting for, ready) from a snapshot: the vehicle's heartbeat, then mocap and the
    estimator, then the preflight; ready once the supervisor says so."""
    from groundstation.snapshot import SupervisorState

    sup = snap.supervisor
    st = sup.state
    if snap.seq == 0:
        return "waiting for the control loop's first tick (its process is starting)", False
    if st is SupervisorState.READY:
        return "ready: the vehicle can be armed", True
    if st is SupervisorState.DISCONNECTED:
        return f"waiting for the simulated vehicle's heartbeat ({sup.reason})", False
    if st is SupervisorState.CONNECTED:
        if sup.reason.startswith("mocap"):
            what = "no mocap frame yet" if snap.mocap.frames == 0 else sup.reason
            return f"heartbeat received; waiting for mocap and the estimator ({what})", False
        return f"heartbeat and mocap received; waiting for the preflight ({sup.reason})", False
    return f"{st.value}: {sup.reason}", st in (SupervisorState.ARMED, SupervisorState.FLYING)


class _StartupReporter:
    """Prints each step from REST up to a ready vehicle, a reminder every ``remind_s`` while one takes long, and
    the total time once ready (``groundstation demo``; scripts/run.sh starts the clock)."""

    def __init__(self, rt: Any, steps: StartupSteps, remind_s: float = 10.0) -> None:
        import asyncio

        self._rt, self._steps, self._remind_s = rt, steps, remind_s
        self._task = asyncio.get_event_loop().create_task(self._run())

    async def _run(self) -> None:
        import asyncio

        last, since = "", time.monotonic()
        while True:
            text, ready = waiting_text(self._rt.loop.latest())
            if text != last:
                self._steps(text)
                last, since = text, time.monotonic()
            elif time.monotonic() - since >= self._remind_s:
                self._steps(f"still {text[0].lower()}{text[1:]}" if not text.startswith("still") else text)
                since = time.monotonic()
            if ready:
                self._steps(f"start-up done in {time.time() - self._steps.t0:.1f} s: arm from the dashboard or "
                            "POST /arm")
                return
            await asyncio.sleep(0.1)

    def stop(self) -> None:
        self._task.cancel()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=None, help="REST port (default settings.api.port = 8000)")
    p.add_argument("--no-dashboard", action="store_true", help="REST only")
    p.add_argument("--fly", action="store_true", help="arm, take off and fly the §11.1 sequence automatically")
    add_settings_arguments(p)


def run(args: argparse.Namespace) -> int:
    from groundstation.api import run_server
    from groundstation.loop_process import make_runtime as runtime_for

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    step = StartupSteps(startup_t0())
    mav_port, mocap_port = free_port(), free_port()
    extra: dict[str, Any] = {"link": {"url": f"udpout:127.0.0.1:{mav_port}"},
                             "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}"},
                             "loop": {"lockstep": False}}
    if args.port is not None:
        extra["api"] = {"port": args.port}
    given = overrides_to_dict(list(args.overrides or []))
    # The fake vehicle's RC calibration is 1000..2000 us and it boots with ACRO_TRAINER on (fixed on
    # connect); the arm procedure selects ACRO; the thesis's gains (ky = 5 1/s) unless --set gains.* says otherwise.
    pwm = {"min_us": 1000, "max_us": 2000}
    for key, value in (("fix_params", True), ("roll_pwm", pwm), ("pitch_pwm", pwm), ("yaw_pwm", pwm),
                       ("throttle_pwm", pwm), ("vehicle_name", "simulated vehicle")):
        if key not in given.get("link", {}):
            extra["link"][key] = value
    try:
        settings = settings_from_args(args, extra)
    except (ValueError, OSError) as exc:
        print(f"groundstation demo: {exc}", file=sys.stderr)
        return 2
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    ours, theirs = ctx.Pipe()  # the Simulator panel's control channel (groundstation/sim/control.py)
    sim = ctx.Process(target=run_fake_vehicle, name="fake-vehicle", daemon=True,
                      args=(mav_port, mocap_port, settings.sim.mocap_rate_hz, settings.sim.seed,
                            _vehicle_fitting(settings), stop, theirs))
    step("starting the simulated vehicle (a child process: MuJoCo physics, ArduCopter-like autopilot; its first "
         "start on a machine compiles its kernels with numba, cached for the next starts)")
    sim.start()
    try:
        time.sleep(1.0)
        if not sim.is_alive():
            print(f"groundstation demo: the fake vehicle did not start (exit code {sim.exitcode})", file=sys.stderr)
            return 1
        print(f"fake vehicle: pid {sim.pid}, MAVLink udp 127.0.0.1:{mav_port}, mocap MCP1 -> 127.0.0.1:{mocap_port} "
              f"at {settings.sim.mocap_rate_hz:g} Hz (real time); the same as: groundstation sim --arm "
              f"{_vehicle_fitting(settings)} --seed {settings.sim.seed} --mavlink-port {mav_port} "
              f"--no-gcs-out --mocap-target 127.0.0.1:{mocap_port} --mocap-rate {settings.sim.mocap_rate_hz:g}",
              flush=True)
        from groundstation.sim.control import PipeSimulatorControl

        simulator = PipeSimulatorControl(ours)

        step("starting the ground station (the control loop's process, REST" +
             ("" if args.no_dashboard else ", dashboard") + ")")

        def make_runtime():  # type: ignore[no-untyped-def]
            rt = runtime_for(settings)
            rt.extras.append(_StartupReporter(rt, step))
            if args.fly:
                rt.extras.append(_AutoPilot(rt))
            return rt

        return run_server(settings, make_runtime, dashboard=not args.no_dashboard,
                          banner=step, dashboard_options={"simulator": simulator})
    finally:
        stop.set()
        sim.join(5.0)
        if sim.is_alive():
            sim.terminate()
            sim.join(5.0)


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
