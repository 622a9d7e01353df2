"""Benchmarks of the fake vehicle (``groundstation bench --only sim``).

* ``sim_lockstep_realtime_factor``: simulated seconds per wall second in lockstep, quadrotor + servo arm,
  1 kHz physics, 100 Hz mocap, over real loopback sockets, not counting the time the simulator is blocked
  waiting for the GCS's ack (the GCS's compute and the IPC wake-up). The GCS is a minimal responder in its
  own process: per mocap frame it sends one RC override and the TIMESYNC ack. The vehicle is armed in ACRO
  and hovers. Target >= 100. ``sim_lockstep_realtime_factor_e2e`` is the same run including the wait.
* ``sim_realtime_jitter_p99_ms``: real-time mode, p99 of |period - 1/rate| of the mocap stream's send
  times (perf_counter at each sendto), 100 Hz over 10 s (quick: 3 s). Target <= 2 ms.
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import statistics
import time
from typing import Any

RESPONDER_TIMEOUT_S = 20.0


def _responder(port_q: Any, addr_q: Any, stop_ev: Any) -> None:
    """Minimal lockstep GCS: ACRO, arm, mid-stick hover; ack every frame. Runs in a child process."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    class Sink:
        def __init__(self) -> None:
            self.buf = b""

        def write(self, b: bytes) -> None:
            self.buf += bytes(b)

    sink = Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)

    def pack(msg: Any) -> bytes:
        sink.buf = b""
        mav.send(msg)
        return sink.buf

    ms = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ms.bind(("127.0.0.1", 0))
    ms.settimeout(1.0)
    port_q.put(ms.getsockname()[1])
    vehicle = addr_q.get(timeout=RESPONDER_TIMEOUT_S)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.setblocking(False)
    hb = pack(mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    low = pack(mav.rc_channels_override_encode(1, 1, 1500, 1500, 1000, 1500, 0, 1500, 1000, 0))
    hover = pack(mav.rc_channels_override_encode(1, 1, 1500, 1500, 1515, 1500, 0, 1500, 1000, 0))
    acro = pack(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 1, 0, 0, 0, 0, 0))
    arm = pack(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    n = 0
    while not stop_ev.is_set():
        try:
            data = ms.recv(65535)
        except TimeoutError:
            continue
        t_us = struct.unpack_from("<Q", data, 12)[0]  # MCP1 header: t_capture_us at byte 12
        out.sendto(low if n < 100 else hover, vehicle)
        if n % 100 == 0:
            out.sendto(hb, vehicle)
        if n == 20:
            out.sendto(acro, vehicle)
        if n == 50:
            out.sendto(arm, vehicle)
        out.sendto(pack(mav.timesync_encode(0, t_us * 1000)), vehicle)
        n += 1


def bench_lockstep(sim_s: float, warmup_s: float = 2.0) -> dict[str, float]:
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    ctx = mp.get_context("spawn")
    port_q, addr_q, stop_ev = ctx.Queue(), ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=_responder, args=(port_q, addr_q, stop_ev), daemon=True)
    proc.start()
    try:
        port = port_q.get(timeout=RESPONDER_TIMEOUT_S)
        cfg = SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True,
                               mocap=MocapStreamConfig(rate_hz=100.0, target=("127.0.0.1", port)))
        vehicle = SimVehicle(cfg)
        addr_q.put(vehicle.mavlink_address)
        runner = _Bounded(vehicle)
        runner.run(warmup_s)
        if not vehicle.autopilot.armed:
            raise RuntimeError("bench vehicle did not arm")
        blocked0 = vehicle.stats().lockstep_blocked_s
        t0 = time.perf_counter()
        runner.run(warmup_s + sim_s)
        wall = time.perf_counter() - t0
        blocked = vehicle.stats().lockstep_blocked_s - blocked0
        vehicle.close()
        return {
            # the simulator's own cost: wall time minus the time blocked waiting for the GCS's ack
            "sim_lockstep_realtime_factor": round(sim_s / max(wall - blocked, 1e-9), 2),
            "sim_lockstep_realtime_factor_e2e": round(sim_s / wall, 2),  # including the GCS and the round trips
            "sim_lockstep_blocked_per_frame_us": round(blocked / (sim_s * 100.0) * 1e6, 1),
        }
    finally:
        stop_ev.set()
        proc.join(5.0)
        if proc.is_alive():
            proc.terminate()


class _Bounded:
    """Runs a vehicle to a simulated time in a thread, with a wall-clock guard (the responder may die)."""

    def __init__(self, vehicle: Any) -> None:
        self.v = vehicle

    def run(self, until_s: float) -> None:
        import threading

        def target() -> None:
            try:
                self.v.run(until_s=until_s)
            except BaseException as exc:
                self.v.error = exc

        th = threading.Thread(target=target, daemon=True)
        th.start()
        th.join(RESPONDER_TIMEOUT_S + until_s)
        if self.v.error is not None:
            raise RuntimeError(f"vehicle failed: {self.v.error!r}")
        if th.is_alive():
            self.v.stop()
            th.join(2.0)
            raise RuntimeError("lockstep bench stalled (responder not acking)")


def bench_jitter(sim_s: float) -> dict[str, float]:
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    try:
        cfg = SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=False,
                               mocap=MocapStreamConfig(rate_hz=100.0, target=sink.getsockname()))
        vehicle = SimVehicle(cfg)
        vehicle.run(until_s=sim_s)
        vehicle.close()
    finally:
        sink.close()
    t = list(vehicle.send_times_s)[5:]  # skip the start-up frames
    jit = sorted(abs((b - a) - 0.01) * 1e3 for a, b in zip(t, t[1:], strict=False))
    if not jit:
        raise RuntimeError("no mocap frames sent")
    p99 = jit[min(len(jit) - 1, int(0.99 * len(jit)))]
    return {"sim_realtime_jitter_p99_ms": round(p99, 4),
            "sim_realtime_jitter_median_ms": round(statistics.median(jit), 4),
            "sim_realtime_overruns": float(vehicle.stats().overruns)}


def run_bench(quick: bool) -> dict[str, float]:
    out: dict[str, float] = {}
    out.update(bench_lockstep(5.0 if quick else 30.0))
    out.update(bench_jitter(3.0 if quick else 10.0))
    return out
