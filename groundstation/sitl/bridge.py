"""SIM_STATE -> MCP1 mocap: the "motion capture" of an ArduCopter SITL vehicle, and its ground truth.

SIM_STATE (MAVLink id 108, asked for with MAV_CMD_SET_MESSAGE_INTERVAL) carries the simulator's true state:
attitude (exact floats), NED velocity (exact floats) and position quantised to 1e-7 deg of latitude/longitude
(about 1.1 cm north, 0.6 cm east at 59 deg) and altitude in centimetres. Streamed as it is, the ground station
would see a 1 cm staircase that no mocap has, and bit-identical poses while the vehicle is still.

``PositionFuser`` is the complementary filter: predict with the exact velocity, correct toward the quantised
position with time constant ``tau_s``::

    p <- p + v dt;   p <- p + (dt / (tau + dt)) (p_quantised - p)

so the staircase is low-passed away (its error is ~ step / 2 * sqrt(dt / tau) while moving) and the filter
follows the motion without lag (the velocity is exact). At rest it converges to the quantised position (a
constant bias under half a step, like a mocap calibration offset). ``MocapBridge`` sends it as MCP1 frames
(``groundstation.mocap.wire.encode``) at the SIM_STATE rate, with optional Gaussian position noise (seeded),
and keeps the noise-free fused state as the ground truth that flights are scored against.

Frames: SITL's NED world / FRD body -> the mocap's ENU world / FLU body (docs/conventions.md); the origin is
the vehicle's first reported position (on the ground at home), so z is the height of the vehicle's origin above
where it stood at boot.

The bridge talks MAVLink with its own system id (``BRIDGE_SYSID``, not the ground station's 255) and sends no
heartbeat: ArduCopter's GCS failsafe and RC override acceptance only count the ground station's system id, so
the bridge never keeps a vehicle alive whose station died.
"""

from __future__ import annotations

import logging
import math
import os
import random
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from groundstation.mocap import wire
from groundstation.mocap.convert import matrix_from_quat, quat_from_matrix

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

log = logging.getLogger(__name__)

BRIDGE_SYSID = 250
BRIDGE_COMPID = 191
SIM_STATE_ID = 108
HEARTBEAT_ID = 0
LOCATION_SCALING_M = 0.011131884502145034  # ArduPilot: metres per 1e-7 degree of latitude


class PositionFuser:
    """Complementary filter of a quantised position and an exact velocity (module docstring)."""

    def __init__(self, tau_s: float = 0.5) -> None:
        if not tau_s > 0.0:
            raise ValueError(f"tau_s must be > 0, got {tau_s!r}")
        self._tau = tau_s
        self._p: tuple[float, float, float] | None = None
        self._v = (0.0, 0.0, 0.0)

    def update(self, dt_s: float, p_q: tuple[float, float, float], v: tuple[float, float, float]
               ) -> tuple[float, float, float]:
        if self._p is None or not dt_s >= 0.0 or dt_s > 1.0:  # first sample, or a gap: restart at the measurement
            self._p, self._v = p_q, v
            return p_q
        p, vp = self._p, self._v
        # predict with the mean of the previous and the current velocity (trapezoid), then correct
        h = 0.5 * dt_s
        pred = (p[0] + h * (vp[0] + v[0]), p[1] + h * (vp[1] + v[1]), p[2] + h * (vp[2] + v[2]))
        k = dt_s / (self._tau + dt_s)
        self._p = (pred[0] + k * (p_q[0] - pred[0]), pred[1] + k * (p_q[1] - pred[1]),
                   pred[2] + k * (p_q[2] - pred[2]))
        self._v = v
        return self._p


# ENU <- NED (x_e = y_n, y_e = x_n, z_e = -z_n) and FRD <- FLU (y, z flipped)
_A = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
_B = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


def _mm(a: tuple[tuple[float, ...], ...], b: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, float, float], ...]:
    def row(i: int) -> tuple[float, float, float]:
        c0, c1, c2 = (float(sum(a[i][k] * b[k][j] for k in range(3))) for j in range(3))
        return (c0, c1, c2)
    return (row(0), row(1), row(2))


def q_enu_flu(q_ned_frd: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """Body FRD -> world NED quaternion (w, x, y, z) -> body FLU -> world ENU."""
    R = matrix_from_quat(q_ned_frd)
    return quat_from_matrix(_mm(_mm(_A, R), _B))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class TruthSample:
    t_s: float  # capture time: time.monotonic() at arrival, on a regular grid (MocapBridge._capture_time)
    p_enu_m: tuple[float, float, float]  # fused, noise-free (what the mocap shows, before noise)
    v_enu_m_s: tuple[float, float, float]  # exact (SIM_STATE)
    q_wxyz: tuple[float, float, float, float]  # body FLU -> world ENU
    armed: bool  # the vehicle's last heartbeat on the bridge's channel
    mode: int  # ArduCopter custom mode of that heartbeat


@dataclass
class BridgeConfig:
    url: str  # pymavlink string of a spare SITL serial port, e.g. tcp:127.0.0.1:5762
    mocap_target: tuple[str, int] = ("127.0.0.1", 5005)
    rate_hz: float = 100.0
    noise_m: float = 0.0003  # 1-sigma per axis, m (0: bit-identical poses at rest)
    seed: int = 0
    tau_s: float = 0.5
    body_id: int = 1
    body_name: str = "vehicle"
    texts: list[str] = field(default_factory=list)  # STATUSTEXTs seen (for logs)


class MocapBridge:
    """Reads SIM_STATE on its own thread, sends MCP1 frames, keeps the ground truth (``truth()``)."""

    def __init__(self, cfg: BridgeConfig) -> None:
        self.cfg = cfg
        self._rng = random.Random(cfg.seed)
        self._fuser = PositionFuser(cfg.tau_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._truth: list[TruthSample] = []
        self._stop = threading.Event()
        self._sending = threading.Event()
        self._sending.set()
        self._thread: threading.Thread | None = None
        self._conn: object = None
        self._origin: tuple[int, int, float] | None = None
        self._armed = False
        self._mode = -1
        self._frame = 0
        self._t_prev = math.nan
        self._t_cap = math.nan  # the last capture time given (see _capture_time)
        self.on_sample: Callable[[TruthSample], None] | None = None
        self.error: str = ""

    # --- control ---------------------------------------------------------------------------------
    def start(self, connect_timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + connect_timeout_s
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                conn = mavutil.mavlink_connection(self.cfg.url, source_system=BRIDGE_SYSID,
                                                  source_component=BRIDGE_COMPID, retries=0, autoreconnect=False)
                break
            except OSError as exc:
                last = exc
                time.sleep(0.2)
        else:
            raise ConnectionError(f"bridge: cannot connect to SITL at {self.cfg.url}: {last!r}")
        self._conn = conn
        self._thread = threading.Thread(target=self._run, name="sitl-bridge", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)
        conn: object = self._conn
        if conn is not None:
            try:
                conn.close()  # type: ignore[attr-defined]
            except Exception:  # noqa: BLE001 - closing a dead socket
                pass
        self._sock.close()

    def set_sending(self, on: bool) -> None:
        """False: the mocap goes silent (a mocap loss); the ground truth keeps being recorded."""
        if on:
            self._sending.set()
        else:
            self._sending.clear()

    def truth(self) -> list[TruthSample]:
        with self._lock:
            return list(self._truth)

    def latest(self) -> TruthSample | None:
        with self._lock:
            return self._truth[-1] if self._truth else None

    # --- thread ----------------------------------------------------------------------------------
    def _request_streams(self, conn: object) -> None:
        mav = conn.mav  # type: ignore[attr-defined]
        interval_us = 1e6 / self.cfg.rate_hz
        for msg_id, us in ((SIM_STATE_ID, interval_us), (HEARTBEAT_ID, 1e5)):
            mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0)

    def _run(self) -> None:
        conn: object = self._conn
        next_request = 0.0
        got_state = 0.0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_request and now - got_state > 1.0:  # (re)ask until SIM_STATE flows
                    self._request_streams(conn)
                    next_request = now + 1.0
                msg = conn.recv_match(blocking=True, timeout=0.2)  # type: ignore[attr-defined]
                if msg is None:
                    continue
                mtype = msg.get_type()
                if mtype == "SIM_STATE":
                    got_state = time.monotonic()
                    self._on_state(msg, got_state)
                elif mtype == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.get_srcSystem() == 1:
                    self._armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    self._mode = int(msg.custom_mode)
                elif mtype == "STATUSTEXT":
                    self.cfg.texts.append(f"{time.monotonic():.2f} {msg.text}")
        except Exception as exc:  # noqa: BLE001 - the thread reports, the flight script decides
            self.error = repr(exc)
            log.exception("sitl bridge stopped")

    def _capture_time(self, t_rx: float) -> float:
        """A capture time on a regular grid: SIM_STATE carries no time, and TCP delivers it in bursts (three frames
        within 0.1 ms, then 30 ms of nothing, on a loaded machine), which would give the station's velocity
        estimate (pose differences over capture-time differences) spikes of metres per second and its pose guard
        false jumps. So one period of the requested rate per message, pulled slowly toward the arrival time (a real
        mocap's clock is as regular); restarted after a gap of more than 0.2 s."""
        period = 1.0 / self.cfg.rate_hz
        t_est = self._t_cap + period
        if not math.isfinite(self._t_cap) or abs(t_rx - t_est) > 0.2:
            t_est = t_rx
        else:
            t_est += 0.02 * (t_rx - t_est)
            t_est = max(t_est, self._t_cap + 0.5 * period)  # strictly increasing, at least half a period apart
        self._t_cap = t_est
        return t_est

    def _on_state(self, msg: object, t: float) -> None:
        lat, lon, alt = int(msg.lat_int), int(msg.lon_int), float(msg.alt)  # type: ignore[attr-defined]
        if self._origin is None:
            self._origin = (lat, lon, alt)
        lat0, lon0, alt0 = self._origin
        north = (lat - lat0) * LOCATION_SCALING_M
        east = (lon - lon0) * LOCATION_SCALING_M * math.cos(math.radians(lat0 * 1e-7))
        p_q = (east, north, alt - alt0)
        v = (float(msg.ve), float(msg.vn), -float(msg.vd))  # type: ignore[attr-defined]
        t = self._capture_time(t)
        dt = t - self._t_prev if math.isfinite(self._t_prev) else -1.0
        self._t_prev = t
        p = self._fuser.update(dt, p_q, v)
        q = q_enu_flu((float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4)))  # type: ignore[attr-defined]
        sample = TruthSample(t, p, v, q, self._armed, self._mode)
        with self._lock:
            self._truth.append(sample)
        if self.on_sample is not None:
            self.on_sample(sample)
        if not self._sending.is_set():
            return
        s = self.cfg.noise_m
        pm = (p[0] + self._rng.gauss(0.0, s), p[1] + self._rng.gauss(0.0, s),
              p[2] + self._rng.gauss(0.0, s)) if s > 0.0 else p
        body = wire.WireBody(self.cfg.body_id, self.cfg.body_name, True, pm, q)
        self._frame += 1
        data = wire.encode(wire.WireFrame(self._frame, int(t * 1e6), (body,)))
        try:
            self._sock.sendto(data, self.cfg.mocap_target)
        except OSError:
            pass  # the ground station is not listening (yet, or any more): mocap is best effort


# --- as its own process (the flights run it so: it keeps real time beside a busy driver) ---------------------------
TRUTH_HEADER = "t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz,armed,mode\n"


def truth_line(s: TruthSample) -> str:
    p, v, q = s.p_enu_m, s.v_enu_m_s, s.q_wxyz
    return (f"{s.t_s:.4f},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f},{v[0]:.5f},{v[1]:.5f},{v[2]:.5f},"
            f"{q[0]:.6f},{q[1]:.6f},{q[2]:.6f},{q[3]:.6f},{int(s.armed)},{s.mode}\n")


def parse_truth_line(line: str) -> TruthSample | None:
    f = line.rstrip("\n").split(",")
    if len(f) != 13 or f[0] == "t_s":
        return None
    try:
        x = [float(a) for a in f[:11]]
        return TruthSample(x[0], (x[1], x[2], x[3]), (x[4], x[5], x[6]), (x[7], x[8], x[9], x[10]),
                           f[11] == "1", int(f[12]))
    except ValueError:
        return None


class TruthReader:
    """The ground truth a bridge process appends to its CSV file, read incrementally."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self._path = path
        self._pos = 0
        self._partial = ""
        self._samples: list[TruthSample] = []
        self.texts: list[str] = []

    def _poll(self) -> None:
        try:
            with open(self._path, encoding="utf-8") as f:
                f.seek(self._pos)
                data = f.read()
                self._pos = f.tell()
        except OSError:
            return
        data = self._partial + data
        lines = data.split("\n")
        self._partial = lines.pop()
        for line in lines:
            s = parse_truth_line(line)
            if s is not None:
                self._samples.append(s)

    def truth(self) -> list[TruthSample]:
        self._poll()
        return list(self._samples)

    def latest(self) -> TruthSample | None:
        self._poll()
        return self._samples[-1] if self._samples else None


def main(argv: list[str] | None = None) -> int:
    import argparse
    import signal
    import sys

    p = argparse.ArgumentParser(prog="python -m groundstation.sitl.bridge", description="SIM_STATE -> MCP1 mocap")
    p.add_argument("--url", required=True)
    p.add_argument("--target", required=True, help="host:port of the station's mocap receiver")
    p.add_argument("--noise-m", type=float, default=0.0003)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--truth", required=True, help="CSV file the ground truth is appended to")
    p.add_argument("--control", default=None, help="file: 'off' in it silences the mocap (a mocap loss)")
    a = p.parse_args(argv)
    host, _, port = a.target.rpartition(":")
    bridge = MocapBridge(BridgeConfig(url=a.url, mocap_target=(host, int(port)), noise_m=a.noise_m, seed=a.seed))
    out = open(a.truth, "w", encoding="utf-8", buffering=1 << 16)
    out.write(TRUTH_HEADER)
    pending: list[str] = []
    lock = threading.Lock()

    def on_sample(s: TruthSample) -> None:
        with lock:
            pending.append(truth_line(s))

    bridge.on_sample = on_sample
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        bridge.start()
    except ConnectionError as exc:
        print(exc, file=sys.stderr)
        return 1
    n_texts = 0
    while not stop.is_set():
        stop.wait(0.05)
        texts = bridge.cfg.texts
        while n_texts < len(texts):
            print(texts[n_texts], flush=True)
            n_texts += 1
        with lock:
            chunk, pending[:] = "".join(pending), []
        if chunk:
            out.write(chunk)
            out.flush()
        if a.control is not None:
            try:
                with open(a.control, encoding="utf-8") as c:
                    bridge.set_sending(c.read().strip() != "off")
            except OSError:
                pass
        if bridge.error:
            print(f"bridge: {bridge.error}", file=sys.stderr)
            break
    bridge.stop()
    out.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
