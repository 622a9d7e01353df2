"""Benchmarks of the fake vehicle (``groundstation bench --only sim``).

* ``sim_lockstep_realtime_factor``: simulated seconds per wall second in lockstep, quadrotor + servo arm,
  1 kHz physics, 100 Hz mocap, over real loopback sockets, not counting the time the simulator is blocked
  waiting for the GCS's ack (the GCS's compute and the IPC wake-up: the time in ``poll``). The GCS is a minimal
  responder in its
  own process: per mocap frame it sends one RC override (throttle from a PD that holds 1 m, a yaw stick that
  changes every frame) and the TIMESYNC ack. The vehicle is armed in ACRO and hovers in the air (checked), and
  its commanded yaw rate is non-zero at the end (checked). Target >= 100.
  ``sim_lockstep_realtime_factor_e2e`` is the same run including the wait. The vehicle runs with
  ``cpu_latency_us = 0`` (a PM QoS request while it runs: no CPU halts while it waits for its GCS,
  groundstation/cpu_latency.py, docs/simulator.md §Speed), as a fast lockstep test is run
  (``groundstation sim --lockstep --cpu-latency-us 0``); ``sim_lockstep_cpu_latency_held`` is 0 where that was
  refused (not root). The ``*_default_idle`` keys are the same run with the system's idle policy (no request).
  ``sim_lockstep_cpu_realtime_factor``: simulated seconds per CPU second of the vehicle's thread (kernel time
  of its socket calls included): what the simulator costs, less dependent on other
  load on the machine than wall time (on the shared 2-core VM both swing 2-3x with the other engineers' runs:
  the same tree measures 50-130x CPU within minutes; compare medians of many interleaved runs).
* ``sim_frame_{physics,mujoco,autopilot,mavlink_in,mocap,python}_us``: where one lockstep frame's CPU goes,
  without the sockets (``bench_breakdown``).
* ``sim_realtime_jitter_p99_ms``: real-time mode, p99 of |period - 1/rate| of the mocap stream's send
  times (perf_counter at each sendto), 100 Hz over 10 s (quick: 3 s), with the same PM QoS request. Target <= 2 ms.
  ``sim_realtime_jitter_steal_pct``: the hypervisor's share of the CPUs during that window (a frame due while the
  host holds the vCPU is late by as long; 3 s at 0.1 % steal is ~6 ms taken away).
"""

from __future__ import annotations

import multiprocessing as mp
import socket
import statistics
import time
from typing import Any

from groundstation.procstat import StealMeter

RESPONDER_TIMEOUT_S = 20.0
# SimVehicleConfig.cpu_latency_us of the measured vehicle (PM QoS: no CPU idles while it runs), as a fast lockstep
# test runs it (``groundstation sim --cpu-latency-us 0``); the ``_default_idle`` keys are the same run without it
CPU_LATENCY_US = 0
HOVER_RATE_HZ = 100.0  # the bench's mocap rate (frame period for the responder's climb-rate estimate)
HOVER_Z_M = 1.0  # the responder holds this height (vehicle mocap z, ENU)
HOVER_KP_US_M = 100.0  # throttle PWM per metre of height error
HOVER_KD_US_M_S = 120.0  # throttle PWM per m/s of climb rate
WARMUP_S = 4.0  # simulated: mode, arm, climb to HOVER_Z_M and settle before the timed part
# yaw stick offsets (us) cycled one per frame: +40..+89 then -40..-89, each frame a new value outside RC4_DZ
# (20 us), so the commanded yaw rate changes every frame; zero mean
YAW_DITHER_US = (*range(40, 90), *range(-40, -90, -1))


def _responder(port_q: Any, addr_q: Any, stop_ev: Any) -> None:
    """Minimal lockstep GCS, in a child process: ACRO, arm, then hold 1 m with a PD on the mocap height.

    Per frame it reads t_capture_us and the vehicle's z from the MCP1 bytes (fixed offsets, no decode), sends
    one RC override (throttle from the PD, sticks centred) and the TIMESYNC ack, both framed by
    ``FramePacker`` (pymavlink's bytes, ~10x cheaper to make): the GCS's own compute is kept out of the
    number as far as possible, while the vehicle does the full work of a flight (commands that change every
    frame, the vehicle in the air).
    """
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from groundstation.sim.mavlink_fast import FramePacker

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

    import os

    # SCHED_BATCH: the responder never preempts the task that wakes it, so the vehicle's mocap sendto is not
    # charged with the GCS's compute (it runs when the vehicle blocks on the ack, or on the other core)
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_BATCH"):
        try:
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass  # not permitted here: the numbers then include some GCS compute, nothing breaks
    ms = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ms.bind(("127.0.0.1", 0))
    ms.settimeout(1.0)
    port_q.put(ms.getsockname()[1])
    vehicle = addr_q.get(timeout=RESPONDER_TIMEOUT_S)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.setblocking(False)
    rc_pk = FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190)
    ts_pk = FramePacker(mavlink2.MAVLink_timesync_message, 255, 190)

    def fast(packer: FramePacker, *fields: Any) -> bytes:
        b = packer.pack(mav.seq, *fields)
        mav.seq = (mav.seq + 1) % 256  # one sequence counter for both framings, as one MAVLink link
        return b

    n = 0
    z_prev = None
    while not stop_ev.is_set():
        try:
            data = ms.recv(65535)
        except TimeoutError:
            continue
        t_us = struct.unpack_from("<Q", data, 12)[0]  # MCP1 header: t_capture_us at byte 12
        z = struct.unpack_from("<d", data, 60)[0]  # first body (the vehicle): x, y, z at bytes 44, 52, 60
        vz = 0.0 if z_prev is None else (z - z_prev) * HOVER_RATE_HZ
        z_prev = z
        thr = 1000
        yaw = 1500
        if n >= 60:  # armed: PD on height around mid stick (1515 us = MOT_THST_HOVER in ACRO)
            thr = int(min(max(1515.0 + HOVER_KP_US_M * (HOVER_Z_M - z) - HOVER_KD_US_M_S * vz, 1300.0), 1800.0))
            # a yaw stick that moves every frame (outside the dead zone): the commanded rates change every frame,
            # so every frame takes the autopilot's full pass, as with a GCS flying rates; it does not touch height
            yaw = 1500 + YAW_DITHER_US[n % len(YAW_DITHER_US)]
        out.sendto(fast(rc_pk, 1, 1, 1500, 1500, thr, yaw, 0, 1500, 1000, 0, *(0,) * 10), vehicle)
        if n % 100 == 0:  # 1 Hz GCS heartbeat on mocap time
            out.sendto(pack(mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)),
                       vehicle)
        if n == 10:  # as the project's GCS requires before flying rates (link/params.py preflight): no trainer
            out.sendto(pack(mav.param_set_encode(1, 1, b"ACRO_TRAINER", 0.0, mavlink2.MAV_PARAM_TYPE_INT8)), vehicle)
        if n == 20:
            out.sendto(pack(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 1, 0, 0, 0, 0, 0)),
                       vehicle)
        if n == 50:
            out.sendto(pack(mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0,
                                                    0, 0)), vehicle)
        out.sendto(fast(ts_pk, 0, t_us * 1000), vehicle)
        n += 1


def bench_lockstep(sim_s: float, warmup_s: float = WARMUP_S, cpu_latency_us: int | None = CPU_LATENCY_US,
                   suffix: str = "") -> dict[str, float]:
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    ctx = mp.get_context("spawn")
    port_q, addr_q, stop_ev = ctx.Queue(), ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=_responder, args=(port_q, addr_q, stop_ev), daemon=True)
    proc.start()
    try:
        port = port_q.get(timeout=RESPONDER_TIMEOUT_S)
        cfg = SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, cpu_latency_us=cpu_latency_us,
                               mocap=MocapStreamConfig(rate_hz=100.0, target=("127.0.0.1", port)))
        vehicle = SimVehicle(cfg)
        addr_q.put(vehicle.mavlink_address)
        runner = _Bounded(vehicle)
        runner.run(warmup_s)
        if not vehicle.autopilot.armed:
            raise RuntimeError("bench vehicle did not arm")
        if vehicle.autopilot.params.get("ACRO_TRAINER") != 0.0:
            raise RuntimeError("bench vehicle: ACRO_TRAINER was not set to 0")
        st = vehicle.physics.state()
        if abs(st.p_enu_m[2] - HOVER_Z_M) > 0.3:  # the number is for a flight, not a vehicle sitting on the ground
            raise RuntimeError(f"bench vehicle not hovering at {HOVER_Z_M} m: z = {st.p_enu_m[2]:.2f} m")
        blocked0 = vehicle.stats().lockstep_blocked_s
        t0 = time.perf_counter()
        runner.run(warmup_s + sim_s)
        wall = time.perf_counter() - t0
        held = runner.cpu_latency_held
        blocked = vehicle.stats().lockstep_blocked_s - blocked0
        z_end = vehicle.physics.state().p_enu_m[2]
        yaw_cmd = vehicle.autopilot.flight.rate_sp_frd_rad_s[2]
        vehicle.close()
        if abs(z_end - HOVER_Z_M) > 0.3 or yaw_cmd == 0.0:  # still flying, and flying the changing yaw stick
            raise RuntimeError(f"bench vehicle not flying the responder's commands: z = {z_end:.2f} m, "
                               f"yaw rate command {yaw_cmd!r}")
        out = {
            # the simulator's own cost: wall time minus the time blocked waiting for the GCS's ack
            "sim_lockstep_realtime_factor": round(sim_s / max(wall - blocked, 1e-9), 2),
            "sim_lockstep_realtime_factor_e2e": round(sim_s / wall, 2),  # including the GCS and the round trips
            "sim_lockstep_blocked_per_frame_us": round(blocked / (sim_s * 100.0) * 1e6, 1),
            "sim_lockstep_cpu_realtime_factor": round(sim_s / max(runner.cpu_s, 1e-9), 2),
        }
        if not suffix:
            out["sim_lockstep_cpu_latency_held"] = 1.0 if held else 0.0  # 0: refused here (not root), no PM QoS
        return {k + suffix: v for k, v in out.items()}
    finally:
        stop_ev.set()
        proc.join(5.0)
        if proc.is_alive():
            proc.terminate()


class _Bounded:
    """Runs a vehicle to a simulated time in a thread, with a wall-clock guard (the responder may die)."""

    def __init__(self, vehicle: Any) -> None:
        self.v = vehicle
        self.cpu_s = 0.0  # CPU time of the vehicle's thread in the last run
        self.cpu_latency_held = False  # the vehicle held its PM QoS request during the last run

    def run(self, until_s: float) -> None:
        import threading

        def target() -> None:
            c0 = time.thread_time()
            try:
                self.v.run(until_s=until_s)
            except BaseException as exc:
                self.v.error = exc
            self.cpu_s = time.thread_time() - c0
            self.cpu_latency_held = self.v.cpu_latency_held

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
        cfg = SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=False, cpu_latency_us=CPU_LATENCY_US,
                               mocap=MocapStreamConfig(rate_hz=100.0, target=sink.getsockname()))
        vehicle = SimVehicle(cfg)
        steal = StealMeter()
        vehicle.run(until_s=sim_s)
        steal_pct = steal.pct(3)  # a vCPU the host takes away while a frame is due makes that frame late by as long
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
            "sim_realtime_overruns": float(vehicle.stats().overruns),
            "sim_realtime_jitter_steal_pct": steal_pct}


def bench_breakdown(frames: int) -> dict[str, float]:
    """The lockstep frame's pieces without the sockets, in this thread, CPU us per 10 ms frame (medians of 5 runs).

    The vehicle's own methods on the bench's situation (ACRO, trainer off, hovering at 1 m in free flight, an RC
    override whose yaw stick changes every frame and the TIMESYNC ack): ``physics`` the frame's ``step`` calls,
    ``mujoco`` the bare ``mj_step`` x 10 of the same model (part of ``physics``), ``autopilot`` the passes at
    t + 5 and t + 10 ms and the one after the ack, ``mavlink_in`` the two datagrams (decode + handlers),
    ``mocap`` the capture and MCP1 encode (``QuadArmPhysics.mocap_frame`` compiled, else ``mocap_split`` +
    ``capture_split``), the datagrams through
    ``_on_datagram`` (its ``mavlink_fast.hot_fields`` path, as ``_poll_ack``). The loop's socket calls and its cache
    misses after each wake-up are the rest of ``1e4 / sim_lockstep_cpu_realtime_factor``.
    """
    import mujoco
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from groundstation.sim.autopilot import Mode
    from groundstation.sim.mavlink_fast import FramePacker
    from groundstation.sim.mocap_stream import MocapStreamConfig
    from groundstation.sim.physics import QuadArmPhysics
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, params=(("ACRO_TRAINER", 0),),
                                    mocap=MocapStreamConfig(rate_hz=100.0, target=("127.0.0.1", 9))))
    try:
        rc = FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190)
        ts = FramePacker(mavlink2.MAVLink_timesync_message, 255, 190)
        peer = ("127.0.0.1", 9)  # never sent to: the bench only times the vehicle's side
        seq = [0]

        def pack(pk: FramePacker, *fields: int) -> bytes:  # the GCS's work: done outside the timed parts
            seq[0] += 1
            return pk.pack(seq[0] - 1, *fields)

        def rc_bytes(thr: int, yaw: int) -> bytes:
            return pack(rc, 1, 1, 1500, 1500, thr, yaw, 0, 1500, 1000, 0, *(0,) * 10)

        ph, ap = v.physics, v.autopilot
        assert isinstance(ph, QuadArmPhysics)  # built by SimVehicle (no physics given)
        v._autopilot_tick()  # noqa: SLF001
        v._on_datagram(rc_bytes(1000, 1500), peer)  # noqa: SLF001
        ap.set_mode(int(Mode.ACRO))
        if not ap.arm():
            raise RuntimeError("breakdown vehicle did not arm")
        t_us = 0
        thr = 1600
        cpu = {k: 0.0 for k in ("physics", "autopilot", "mavlink_in", "mocap")}
        rows: list[dict[str, float]] = []
        clock = time.thread_time
        for k in range(frames * 6 + 300):
            if k == 300 or (k > 300 and (k - 300) % frames == 0):
                if k > 300:
                    rows.append({n: c / frames * 1e6 for n, c in cpu.items()})
                cpu = dict.fromkeys(cpu, 0.0)
            # as SimVehicle._advance_one_event in lockstep: one physics call through the pass at t + 5 ms when the
            # autopilot will skip it and the physics is sure of the state there, else two calls and that pass; the
            # pass at t + 10 ms is skipped in the same check when it would be too
            c0 = clock()
            t_probe, t_end = ph.time_after_s(5), ph.time_after_s(10)
            both = ap.would_skip_pass(t_end)
            merged = (both or ap.would_skip_pass(t_probe)) and ph.step(ap.flight, ap.servo, 10, 5) == 10
            c1 = clock()
            if not merged:
                v._autopilot_tick()  # noqa: SLF001
            c2 = clock()
            if not merged:
                ph.step(ap.flight, ap.servo, 5)
            c3 = clock()
            _, crashed, on_ground = ph.pass_flags()
            if merged and both and not crashed and not on_ground:
                ap.skip_checked_pass(t_end)  # both skipped passes in one call, as the vehicle does
            else:
                if merged:
                    ap.skip_checked_pass(t_probe)
                v._autopilot_tick()  # noqa: SLF001
            c4 = clock()
            t_us += 10_000
            # as SimVehicle._after_step: the compiled datagram (QuadArmPhysics.mocap_frame), else capture_split
            encode = v._mocap_frame  # noqa: SLF001
            if encode is None or v.streamer.capture_encoded(t_us * 1e-6, encode) is None:
                v.streamer.capture_split(t_us * 1e-6, *ph.mocap_split())
            c5 = clock()
            st = ph.state()
            thr = int(min(max(1515.0 + HOVER_KP_US_M * (HOVER_Z_M - st.p_enu_m[2])
                              - HOVER_KD_US_M_S * st.v_enu_m_s[2], 1300.0), 1800.0)) if k > 150 else 1600
            rc_dg = rc_bytes(thr, 1500 + YAW_DITHER_US[k % len(YAW_DITHER_US)])
            ts_dg = pack(ts, 0, t_us * 1000)
            c6 = clock()
            v._on_datagram(rc_dg, peer)  # noqa: SLF001
            v._on_datagram(ts_dg, peer)  # noqa: SLF001
            c7 = clock()
            if ap.take_inputs_changed():
                v._autopilot_tick()  # noqa: SLF001
            c8 = clock()
            cpu["physics"] += (c1 - c0) + (c3 - c2)
            cpu["autopilot"] += (c2 - c1) + (c4 - c3) + (c8 - c7)
            cpu["mocap"] += c5 - c4
            cpu["mavlink_in"] += c7 - c6
        st = ph.state()
        if abs(st.p_enu_m[2] - HOVER_Z_M) > 0.5 or st.on_ground:
            raise RuntimeError(f"breakdown vehicle not flying: z = {st.p_enu_m[2]:.2f} m")
        m, d = ph.model, mujoco.MjData(ph.model)
        mujoco.mj_copyData(d, m, ph.data)
        mj = []
        for _ in range(5):
            c0 = clock()
            for _ in range(frames):
                mujoco.mj_step(m, d, 10)
                mujoco.mj_copyData(d, m, ph.data)  # stay in free flight
            c1 = clock()
            for _ in range(frames):
                mujoco.mj_copyData(d, m, ph.data)
            mj.append(((c1 - c0) - (clock() - c1)) / frames * 1e6)
    finally:
        v.close()
    out = {f"sim_frame_{n}_us": round(statistics.median(r[n] for r in rows), 1) for n in cpu}
    out["sim_frame_mujoco_us"] = round(statistics.median(mj), 1)
    out["sim_frame_python_us"] = round(sum(out[f"sim_frame_{n}_us"] for n in cpu) - out["sim_frame_mujoco_us"], 1)
    return out


def run_bench(quick: bool) -> dict[str, float]:
    out: dict[str, float] = {}
    out.update(bench_lockstep(5.0 if quick else 30.0))
    out.update(bench_lockstep(5.0 if quick else 30.0, cpu_latency_us=None, suffix="_default_idle"))
    out.update(bench_breakdown(200 if quick else 1000))
    out.update(bench_jitter(3.0 if quick else 10.0))
    return out
