"""Benchmark: the real runtime hovering the fake vehicle while forgers flood its MAVLink port (issue 16 targets).

As ``groundstation demo`` runs it (the fake vehicle in a child process, the control loop in its own process, 100 Hz
periodic loop, 100 Hz mocap), hovering at 1 m. Three windows of 1 s each: quiet; 10 000 forged datagrams from one
address; 10 000 from 1000 addresses (forged disarmed / LAND heartbeats, EMERGENCY texts, ACKs, junk: the mix of
``tests/test_attack_mavlink.py``). Per window:

* ``mavlink_<window>_tick_us_p99`` / ``_tick_cpu_us_p99``: the loop's tick (frame or period to command sent), wall
  and thread-CPU time;
* ``mavlink_<window>_jitter_ms_p99``: |period - 10 ms|;
* ``mavlink_<window>_sent`` / ``_flood_s``: datagrams the forger got out, and over how long (wall s);
* and at the end ``mavlink_attack_foreign`` (the link's ``packets_foreign``), ``mavlink_attack_received_by_forgers``
  (must be 0), ``mavlink_attack_still_flying`` (1: no landing, no failsafe, armed).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import socket
import statistics
import tempfile
import threading
import time

from groundstation.bench_suites.runtime import _pct, _Session, _TickLog


def _forged_mix() -> list[bytes]:
    from groundstation.link.mavlink import mavlink as mav2  # (pymavlink through the MAVLink module only)

    enc = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    custom = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def hb(base: int, mode: int) -> bytes:
        return bytes(enc.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode,
                                          mav2.MAV_STATE_ACTIVE).pack(enc))
    text = bytes(enc.statustext_encode(mav2.MAV_SEVERITY_EMERGENCY, b"FORGED: motors off").pack(enc))
    ack = bytes(enc.command_ack_encode(mav2.MAV_CMD_COMPONENT_ARM_DISARM, mav2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
                .pack(enc))
    return [hb(custom, 1), hb(custom | mav2.MAV_MODE_FLAG_SAFETY_ARMED, 9), text, ack, b"\xfd", b"\x00" * 40]


def _flood(target: tuple[str, int], n: int, socks: list[socket.socket], duration_s: float
           ) -> tuple[int, float, float]:
    """Send ``n`` datagrams of the forged mix round-robin from ``socks`` over ``duration_s``: (sent, start, end) on
    the monotonic clock."""
    mix, sent, t0, batch = _forged_mix(), 0, time.monotonic(), 100
    for i in range(0, n, batch):
        for j in range(i, min(i + batch, n)):
            try:
                socks[j % len(socks)].sendto(mix[j % len(mix)], target)
                sent += 1
            except OSError:
                pass
        lag = t0 + duration_s * (i + batch) / n - time.monotonic()
        if lag > 0:
            time.sleep(lag)
    return sent, t0, time.monotonic()


def _link_port(pid: int, mocap_port: int) -> int:
    """The control loop process's MAVLink socket (udpout: an ephemeral port): its UDP socket that is not the mocap's."""
    import psutil

    ports = {c.laddr.port for c in psutil.Process(pid).net_connections(kind="udp")} - {mocap_port}
    if len(ports) != 1:
        raise RuntimeError(f"cannot tell the loop's MAVLink socket among UDP ports {sorted(ports)}")
    return ports.pop()


def _window(log: _TickLog, t0: float, t1: float) -> dict[str, float]:
    rows = [(log.t_s[i], log.tick_us[i], log.cpu_us[i]) for i in range(log.n) if t0 <= log.t_s[i] < t1]
    stamps = sorted({r[0] for r in rows})
    jit = [abs(b - a - 0.01) * 1e3 for a, b in zip(stamps, stamps[1:], strict=False)]
    return {"tick_us_p99": round(_pct([r[1] for r in rows if r[1] > 0], 0.99), 1),
            "tick_cpu_us_p99": round(_pct([r[2] for r in rows if r[2] > 0], 0.99), 1),
            "tick_us_median": round(statistics.median([r[1] for r in rows if r[1] > 0]), 1),
            "jitter_ms_p99": round(_pct(jit, 0.99), 3), "ticks": float(len(rows))}


async def _run() -> dict[str, float]:
    from groundstation import commands_api as ca
    from groundstation.loop_process import make_runtime
    from groundstation.snapshot import Failsafe, SupervisorState

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        ses = _Session(100.0, 100.0, tmp)
        rt = make_runtime(ses.settings)
        await rt.start()
        socks: list[socket.socket] = []
        try:
            t_end = time.monotonic() + 30.0
            while rt.loop.latest().supervisor.state is not SupervisorState.READY and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            for cmd in (ca.Arm(), ca.Takeoff(1.0, 0.5)):
                res = await rt.commands.call(cmd, timeout_s=10.0)
                if not res.ok:
                    raise RuntimeError(f"bench flight: {type(cmd).__name__} {res.status}: {res.detail}")
            await asyncio.sleep(5.0)  # climb and settle
            mocap_port = int(ses.settings.mocap.address.rsplit(":", 1)[1])
            target = ("127.0.0.1", _link_port(int(getattr(rt, "pid", 0) or os.getpid()), mocap_port))
            for _ in range(1000):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", 0))
                s.setblocking(False)
                socks.append(s)
            log = _TickLog(5000)
            rt.loop.on_tick = log.on_tick
            windows: list[tuple[str, float, float, int]] = []
            t0 = time.monotonic()
            await asyncio.sleep(1.0)
            windows.append(("quiet", t0, time.monotonic(), 0))
            for name, senders in (("one_address", socks[:1]), ("1000_addresses", socks)):
                t0 = time.monotonic()
                box: dict[str, tuple[int, float, float]] = {}
                th = threading.Thread(target=lambda b=box, s=senders: b.update(r=_flood(target, 10_000, s, 1.0)))
                th.start()
                while th.is_alive():
                    await asyncio.sleep(0.05)
                sent, f0, f1 = box.get("r", (0, t0, time.monotonic()))
                windows.append((name, f0, f1 + 0.02, sent))  # the flood's span (and the tick after it)
                out[f"mavlink_{name}_flood_s"] = round(f1 - f0, 3)
            await asyncio.sleep(1.0)
            rt.loop.on_tick = None
            snap = rt.loop.latest()
            # the tick log's t_s is the loop clock (monotonic in real time, as time.monotonic here)
            for name, a, b, sent in windows:
                for k, v in _window(log, a, b).items():
                    out[f"mavlink_{name}_{k}"] = v
                if name != "quiet":
                    out[f"mavlink_{name}_sent"] = float(sent)
            received = 0
            for s in socks:
                while True:
                    try:
                        s.recv(65535)
                    except OSError:
                        break
                    received += 1
            sup = snap.supervisor
            out["mavlink_attack_foreign"] = float(snap.link.packets_foreign)
            out["mavlink_attack_received_by_forgers"] = float(received)
            out["mavlink_attack_still_flying"] = float(sup.state is SupervisorState.FLYING and snap.link.armed
                                                       and sup.failsafe is Failsafe.NONE)
            out["mavlink_attack_max_z_error_cm"] = round(100 * abs(snap.com.p_m[2] - 1.0), 1) if snap.com else math.nan
        finally:
            for s in socks:
                s.close()
            await rt.stop(land_first=True)
            ses.stop()
    return out


def run_bench(quick: bool) -> dict[str, float]:
    return asyncio.run(_run())


if __name__ == "__main__":
    print(json.dumps(run_bench(True), indent=1))
