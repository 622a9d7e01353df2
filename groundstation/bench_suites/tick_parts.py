"""The pieces of one control tick, each timed alone in CPU time (``groundstation bench --only tick_parts``).

``tick_us_median`` (the runtime suite) is one frame-driven tick of the real runtime; this suite splits it into
the calls the tick makes, in order, so that the effect of a change on one piece shows without the rest of the
machine's load: the figures are the calling thread's CPU time (``time.thread_time``), medians, with the timer's
own cost (an empty call timed the same way) subtracted.

Two conditions per piece:

* ``tick_part_<piece>_cpu_us_median``: **cold**, as in the runtime, where between two ticks (5 ms at 200 Hz) the
  event loop serves REST clients, the telemetry websocket, the recorder and the snapshot: the pieces take turns
  (one call of each per round) and before each timed call an unrelated burst of Python work (a JSON encoding of
  1200 small dicts, ~110 kB) evicts the tick's code and data from the caches. A piece costs 3-10x its tight-loop
  figure this way, about what it costs inside the running runtime (in-situ timings of the estimator, the
  controller and the link under the runtime bench's load agree within ~30 %); it is sensitive to the machine's
  load (other processes share the caches), so compare figures of the same run, or medians of several.
* ``tick_part_<piece>_warm_cpu_us_median``: the same call in a tight loop (caches hot): its pure compute cost.
* ``tick_part_<piece>_idle_cpu_us_median``: each call after a 5 ms sleep (``IDLE_S``, the loop thread's wait
  between two frames at 200 Hz; a quarter of the calls). On this shared 2-core VM this is the condition that
  predicts the runtime (tests of session 4: a controller step costs 2-10 us warm, 22-40 us after the JSON burst,
  55-60 us after a 5 ms sleep, whether compiled or pure Python; a call that does nothing ~6 us; spinning for the
  5 ms instead of sleeping did not help): while the thread waits, other threads and processes evict its code
  and data from every cache level, and the refill, not the interpretation, is most of a tick's cost. (Each piece
  pays the whole refill here; in a tick the pieces share part of it, the interpreter's own code and data, so
  the idle sum overstates a tick.)

Pieces (inputs: a hover at 1 m with a small attitude wobble and noise, 200 Hz, the default settings' vehicle,
gains and link as the runtime bench flies them; the supervisor in ``flying``):

* ``pose_guard``: ``PoseGuard.check`` (airborne);
* ``estimator``: ``MedianDifferenceEstimator.update`` (``make_estimator()``: compiled when numba is available);
* ``link_status``: ``MavlinkLink.status`` (once in the timed tick; the loop calls it again after the send);
* ``com_model``: ``com_from_vehicle`` [10.2.2];
* ``supervisor``: ``SupervisorInputs(...)`` and ``Supervisor.update``;
* ``trajectory``: the take-off trajectory's ``sample`` in its hold (what a hover flies);
* ``controller``: ``FlightState(...)`` and ``FlightController.step`` (compiled when numba is available);
* ``rc_encode``: ``RcOverrideBackend.encode`` (FLU -> FRD, ACRO sticks, throttle curve, servos; compiled when
  numba is available);
* ``rc_frame_send``: RC_CHANNELS_OVERRIDE framing and the UDP send (to a socket nobody waits on: the wake-up of
  a sleeping receiver, which the runtime's sender also pays, is not included);
* ``send_command``: ``MavlinkLink.send_command`` (= ``rc_encode`` + ``rc_frame_send`` + checks);
* ``udp_sendto``: the bare ``sendto`` of a datagram of that size (the floor of ``rc_frame_send``);
* ``tick_parts_sum_cpu_us_median`` (``_warm_``, ``_idle_``: the other conditions): the sum of the medians of the
  pieces of the timed tick (``send_command`` standing for its parts), the compute the loop's own glue comes on top
  of.
"""

from __future__ import annotations

import asyncio
import json
import math
import random
import socket
import statistics
import time
from collections.abc import Callable
from typing import Any

from groundstation.bench_suites.runtime_io import drain as drain_sink

IDLE_S = 0.005  # the time between two mocap frames at 200 Hz
_POLLUTE = [{"id": i, "name": f"body{i}", "p": [0.1 * i, 0.2, 1.0], "ok": True} for i in range(1200)]


def _pollute() -> None:
    """An unrelated burst of Python work (about what a snapshot's JSON costs): evicts the tick from the caches."""
    json.dumps(_POLLUTE)


def _idle() -> None:
    """What the loop thread does between two frames at 200 Hz: nothing, for 5 ms (others run meanwhile)."""
    time.sleep(IDLE_S)


def _timed_all(pieces: dict[str, Callable[[int], Any]], n: int, cold: bool | str) -> dict[str, float]:
    """Median CPU time of each ``step(i)``, us, with the timer's own cost subtracted. The pieces take turns
    (one call of each per round), so that a change of the machine's load shifts them all alike. ``cold``: True
    (the JSON burst before each call), False (nothing: warm), "idle" (a 5 ms sleep before each call)."""
    tt = time.thread_time
    pol = _idle if cold == "idle" else (_pollute if cold else (lambda: None))
    samples: dict[str, list[float]] = {name: [] for name in pieces}
    base: list[float] = []
    steps = list(pieces.items())
    for i in range(n):
        for name, step in steps:
            pol()
            c0 = tt()
            step(i)
            samples[name].append(tt() - c0)
        pol()
        c0 = tt()
        base.append(tt() - c0)
    b = statistics.median(base)
    return {name: max(0.0, (statistics.median(v) - b) * 1e6) for name, v in samples.items()}


def _hover(n: int, dt_s: float, seed: int = 1) -> list[tuple[float, tuple[float, float, float],
                                                              tuple[float, float, float, float]]]:
    """(t, p, q) samples of a hover at 1 m: slow wobble plus 0.2 mm / 0.05 deg noise."""
    rng = random.Random(seed)
    out = []
    for k in range(n):
        t = 10.0 + k * dt_s
        p = (0.01 * math.sin(0.7 * t) + rng.gauss(0, 2e-4), 0.01 * math.cos(0.5 * t) + rng.gauss(0, 2e-4),
             1.0 + 0.005 * math.sin(1.3 * t) + rng.gauss(0, 2e-4))
        roll, pitch, yaw = 0.02 * math.sin(2.0 * t), 0.02 * math.cos(1.7 * t), 0.1 + rng.gauss(0, 1e-3)
        cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                                  math.cos(yaw / 2), math.sin(yaw / 2))
        q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
             cr * cp * sy - sr * sp * cy)
        out.append((t, p, q))
    return out


async def _bench(n: int) -> dict[str, float]:
    from controllers.com import com_from_vehicle, total_mass
    from controllers.flight import FlightController
    from controllers.trajectory import takeoff
    from controllers.types import FlightState, Setpoint
    from groundstation.estimator import Estimator, make_estimator
    from groundstation.interfaces import RateThrustCommand
    from groundstation.link.mavlink import MavlinkLink
    from groundstation.messages import MocapPose
    from groundstation.pose_guard import PoseGuard
    from groundstation.settings import load_settings
    from groundstation.supervisor import Supervisor, SupervisorInputs
    from groundstation.tick_jit import make_pose_guard

    dt = 0.005
    pwm = {"min_us": 1000, "max_us": 2000}
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    port = sink.getsockname()[1]
    s = load_settings(None, {"link": {"url": f"udpout:127.0.0.1:{port}", "roll_pwm": pwm, "pitch_pwm": pwm,
                                      "yaw_pwm": pwm, "throttle_pwm": pwm}})
    samples = _hover(n + 8, dt)
    poses = [MocapPose(1, "vehicle", k, t, t, p, q) for k, (t, p, q) in enumerate(samples)]
    # the estimates, CoM states and commands the later pieces see (computed once, outside the timing)
    est = make_estimator()
    ests = [e for e in (est.update(p) for p in poses) if e.valid]
    model = s.vehicle.robot_model(s.vehicle.arm_angle_rad, 0.0)
    mass = total_mass(model)
    coms = [com_from_vehicle(e.p_m, e.v_m_s, e.R_wb, e.omega_rad_s, model) for e in ests]
    m = len(ests)
    out: dict[str, float] = {}

    pieces: dict[str, Callable[[int], Any]] = {}
    fresh: list[Callable[[], Any]] = []  # restart the stateful pieces (before each condition)

    def both(name: str, step: Callable[[int], Any], restart: Callable[[], Any] | None = None) -> None:
        pieces[name] = step
        if restart is not None:
            fresh.append(restart)

    guard: list[PoseGuard] = []  # as the loop builds it (compiled when numba is available)

    def new_guard() -> None:
        guard[:] = [make_pose_guard()]
        guard[0].check(samples[0][0] - dt, samples[0][1], samples[0][2], True)

    both("pose_guard", lambda i: guard[0].check(samples[i][0], samples[i][1], samples[i][2], True), new_guard)
    estimators: list[Estimator] = []
    both("estimator", lambda i: estimators[0].update(poses[i]),
         lambda: estimators.__setitem__(slice(None), [make_estimator()]))  # as the runtime builds it
    both("com_model", lambda i: com_from_vehicle(ests[i % m].p_m, ests[i % m].v_m_s, ests[i % m].R_wb,
                                                 ests[i % m].omega_rad_s, model))

    sup = Supervisor(s.safety)
    sup.update(SupervisorInputs(0.0, True, False, 0.0))
    sup.on_armed(0.1, coms[0][0])
    sup.on_takeoff(0.2)
    sup.take_events()

    def sup_step(i: int) -> None:
        k = i % m
        p, v = coms[k]
        sup.update(SupervisorInputs(t_s=5.0 + i * dt, link_connected=True, vehicle_armed=True, mocap_age_s=0.001,
                                    preflight_problems=(), com_p_m=p, com_v_m_s=v, tilt_rad=0.02, fault=""))

    both("supervisor", sup_step)
    traj = takeoff(Setpoint(p_m=(0.0, 0.0, 0.1), yaw_rad=0.1), 1.0, 0.5)
    both("trajectory", lambda i: traj.sample(10.0 + i * dt))
    ref = traj.sample(10.0)
    ctrl = FlightController(s.gains.flight_gains(), s.gains.controller_config())  # as the loop builds it

    def ctrl_step(i: int) -> None:
        k = i % m
        p, v = coms[k]
        ctrl.step(FlightState(p, v, ests[k].R_wb), ref, dt, mass)

    both("controller", ctrl_step)
    outs = []
    ctrl.reset()
    for k in range(m):
        p, v = coms[k]
        outs.append(ctrl.step(FlightState(p, v, ests[k].R_wb), ref, dt, mass))
    cmds = [RateThrustCommand(o.omega_b_rad_s, o.thrust_N, s.vehicle.arm_angle_rad, False) for o in outs]

    link = MavlinkLink(s.link)
    await link.start()

    def drain() -> None:
        drain_sink(sink)

    try:
        link._hb_t_s = time.monotonic()  # a live vehicle: status() reports connected
        both("link_status", lambda i: link.status())
        rc = link._rc
        both("rc_encode", lambda i: rc.encode(cmds[i % m]))
        pwms = [rc.encode(c).pwm_us for c in cmds]

        def frame_send(i: int) -> None:
            link._send_rc(pwms[i % m])
            if i % 64 == 63:
                drain()

        both("rc_frame_send", frame_send)

        def send_cmd(i: int) -> None:
            link.send_command(cmds[i % m])
            if i % 64 == 63:
                drain()

        both("send_command", send_cmd)
        raw = bytes(30)
        addr = ("127.0.0.1", port)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def sendto(i: int) -> None:
            tx.sendto(raw, addr)
            if i % 64 == 63:
                drain()

        both("udp_sendto", sendto)
        conditions: tuple[tuple[bool | str, str, int], ...] = (
            (True, "", n), (False, "_warm", n), ("idle", "_idle", max(100, n // 4)))
        for cold, suffix, n_cond in conditions:
            for f in fresh:
                f()
            for name, us in _timed_all(pieces, n_cond, cold).items():
                out[f"tick_part_{name}{suffix}_cpu_us_median"] = round(us, 2)
        tx.close()
    finally:
        await link.stop()
        sink.close()
    parts = ("pose_guard", "estimator", "com_model", "supervisor", "trajectory", "controller", "link_status",
             "send_command")
    for suffix in ("", "_warm", "_idle"):
        out[f"tick_parts_sum{suffix}_cpu_us_median"] = round(
            sum(out[f"tick_part_{p}{suffix}_cpu_us_median"] for p in parts), 2)
    return out


def run_bench(quick: bool) -> dict[str, float]:
    return asyncio.run(_bench(600 if quick else 3_000))


if __name__ == "__main__":
    import sys

    print(json.dumps(run_bench("--quick" in sys.argv), indent=1))
