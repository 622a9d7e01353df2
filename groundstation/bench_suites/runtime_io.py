"""Benchmark of the runtime's I/O edge: command encode + send, mocap decode, estimator step.

* ``link_encode_send_us_median``/``_p99``: ``MavlinkLink.send_command`` with the RC-override backend
  (FLU -> FRD, ACRO scaling, throttle inverse, servos, RC_CHANNELS_OVERRIDE pack, UDP sendto on
  loopback); commands vary each call.
* ``link_attitude_target_us_median``: the same through the SET_ATTITUDE_TARGET backend.
* ``mocap_decode_us_median``/``_p99``: ``UdpMocapSource.handle_datagram`` on a 3-body MCP1 datagram
  (CRC + decode + duplicate/order checks + naming + ``MocapFrame``), fresh timestamps each call.
* ``estimator_step_us_median`` (thesis median filter) and ``estimator_kalman_step_us_median``.
"""

from __future__ import annotations

import asyncio
import math
import socket
import time

from groundstation.estimator import KalmanEstimator, MedianDifferenceEstimator
from groundstation.interfaces import RateThrustCommand
from groundstation.link.config import CommandBackendKind, LinkConfig
from groundstation.messages import MocapPose
from groundstation.mocap.config import BodyConfig, MocapConfig
from groundstation.mocap.udp import UdpMocapSource
from groundstation.mocap.wire import WireBody, WireFrame, encode


def drain(sock: socket.socket) -> None:
    """Read a non-blocking socket until it is empty (the benches' datagram sinks)."""
    try:
        while True:
            sock.recv(512)
    except BlockingIOError:
        pass


def _stats(samples_s: list[float]) -> tuple[float, float]:
    s = sorted(samples_s)
    return 1e6 * s[len(s) // 2], 1e6 * s[min(len(s) - 1, int(0.99 * len(s)))]


def _timed(fn, n: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    out = []
    pc = time.perf_counter
    for i in range(n):
        t0 = pc()
        fn(i)
        out.append(pc() - t0)
    return _stats(out)


async def _bench_link(n: int, backend: CommandBackendKind) -> tuple[float, float]:
    from groundstation.link.mavlink import MavlinkLink

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{port}", backend=backend))
    await link.start()
    cmds = [RateThrustCommand((0.3 * math.sin(0.01 * i), -0.2 * math.cos(0.013 * i), 0.1), 12.0 + math.sin(0.02 * i),
                              arm_angle_rad=1.0 + 0.5 * math.sin(0.001 * i), gripper_closed=(i // 100) % 2 == 0)
            for i in range(1000)]

    def step(i: int) -> None:
        link.send_command(cmds[i % 1000])
        if i % 64 == 63:  # drain the sink outside the hot path's typical cost
            drain(sink)

    try:
        return _timed(step, n)
    finally:
        await link.stop()
        sink.close()


def bench_mocap(n: int) -> tuple[float, float]:
    cfg = MocapConfig(bodies=(BodyConfig(id=1, name="vehicle"), BodyConfig(id=2, name="box", role="load"),
                              BodyConfig(id=3, name="goal", role="target")))
    clock = [0.0]
    src = UdpMocapSource(cfg, lambda: clock[0])
    q = (math.cos(0.2), 0.0, 0.0, math.sin(0.2))
    datagrams = [encode(WireFrame(k, 1000 + 5000 * k, (WireBody(1, "vehicle", True, (0.001 * k, 0.5, 1.0), q),
                                                        WireBody(2, "box", True, (1.0, 2.0, 0.0), q),
                                                        WireBody(3, "goal", True, (0.0, 0.0, 0.0), q))))
                 for k in range(n)]

    def step(i: int) -> None:
        clock[0] = 0.005 * i
        src.handle_datagram(datagrams[i])

    return _timed(step, n)


def bench_estimator(n: int, kalman: bool) -> tuple[float, float]:
    est = KalmanEstimator() if kalman else MedianDifferenceEstimator()
    poses = []
    for k in range(n):
        t = 0.01 * k
        a = 0.5 * t
        poses.append(MocapPose(1, "vehicle", k, t, t, (math.cos(t), math.sin(t), 1.0),
                               (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))))
    return _timed(lambda i: est.update(poses[i]), n)


def run_bench(quick: bool) -> dict[str, float]:
    n = 2_000 if quick else 20_000
    out: dict[str, float] = {}
    med, p99 = asyncio.run(_bench_link(n, CommandBackendKind.RC_OVERRIDE))
    out["link_encode_send_us_median"], out["link_encode_send_us_p99"] = round(med, 2), round(p99, 2)
    med, _ = asyncio.run(_bench_link(n, CommandBackendKind.ATTITUDE_TARGET))
    out["link_attitude_target_us_median"] = round(med, 2)
    med, p99 = bench_mocap(n)
    out["mocap_decode_us_median"], out["mocap_decode_us_p99"] = round(med, 2), round(p99, 2)
    med, p99 = bench_estimator(n, kalman=False)
    out["estimator_step_us_median"], out["estimator_step_us_p99"] = round(med, 2), round(p99, 2)
    med, _ = bench_estimator(n, kalman=True)
    out["estimator_kalman_step_us_median"] = round(med, 2)
    return out
