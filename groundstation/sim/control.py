"""The fake vehicle's control channel: the dashboard's Simulator panel reaching a ``SimVehicle`` in another process.

``groundstation demo`` runs the fake vehicle in a child process. It owns one ``multiprocessing.Pipe``
(a private, unnamed connection between its two processes: nothing listens on a port) and hands one end
to the child, which serves it with ``serve_control``; the other end becomes a ``PipeSimulatorControl``,
the ``web.panels.simulator.SimulatorControl`` the dashboard is given.

Protocol: one request at a time, each a frozen dataclass below (``SetWind``, ``SetDisturbances``,
``ResetSim``, ``SetFixedBar``, ``SpawnLoad``), answered by one ``SimReply(ok, detail)``. The server runs
each request on the vehicle's loop thread (``SimVehicle.call``), between physics steps. A request the
vehicle cannot do now (reset or swap the bar while armed, a bad load) gets ``ok=False`` and the
reason; the client raises ``ValueError`` with it. No reply within ``timeout_s``: ``TimeoutError``
(a ``RuntimeError`` for the panel); the channel then stays usable (a late reply is discarded by
its sequence number).

What each does to the physics (``QuadArmPhysics``):

* ``SetWind``: mean wind ENU and gust std (``WindConfig``, Gauss-Markov gusts) via ``set_disturbances``;
* ``SetDisturbances``: the lab set on/off (battery sag, ground-effect thrust gain and turbulence, a wrong
  thrust model: ``DisturbanceConfig.lab()``), the wind kept as set;
* ``ResetSim``: back to the initial scene (spawned loads removed, disturbances as configured); disarmed only;
* ``SetFixedBar``: rebuild the physics with the §11.1 test bar (or back to the configured fitting) where the
  vehicle stands; disarmed only. The ground station's CoM model is separate: change it with ``PUT /model``;
* ``SpawnLoad``: a free load at rest; it appears in the mocap stream as the next load body id (20, 21, ...).
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Protocol

from controllers.geometry import R_from_quat_wxyz, euler_zyx_from_R
from controllers.types import Vec3
from groundstation.sim.config import (
    ArmKind,
    BatteryConfig,
    DisturbanceConfig,
    GroundEffectConfig,
    ThrustMismatchConfig,
    WindConfig,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SetWind:
    mean_enu_m_s: Vec3  # mean wind, world ENU, m/s
    gust_std_m_s: float  # gust 1-sigma per axis, m/s (0: steady)


@dataclass(frozen=True, slots=True)
class SetDisturbances:
    enabled: bool  # battery sag + ground effect + thrust-model mismatch (the lab set)


@dataclass(frozen=True, slots=True)
class ResetSim:
    pass


@dataclass(frozen=True, slots=True)
class SetFixedBar:
    attached: bool


@dataclass(frozen=True, slots=True)
class SpawnLoad:
    name: str
    p_m: Vec3  # world ENU, m
    m_kg: float


SimRequest = SetWind | SetDisturbances | ResetSim | SetFixedBar | SpawnLoad


@dataclass(frozen=True, slots=True)
class SimReply:
    seq: int
    ok: bool
    detail: str


class _Vehicle(Protocol):  # what the server needs of SimVehicle
    physics: Any

    def call(self, fn: Any, timeout_s: float = 5.0) -> Any: ...


# ------------------------------------------------------------------------------------------ server (child)
class SimControlServer:
    """Executes requests on a ``SimVehicle`` (thread-safe through ``SimVehicle.call``)."""

    def __init__(self, vehicle: _Vehicle) -> None:
        self._v = vehicle
        self._base_cfg = vehicle.physics.config  # the configured fitting and disturbances (reset restores them)
        self._dist = self._base_cfg.disturbances
        self._seed = int(getattr(getattr(vehicle, "config", None), "seed", 0))

    def _armed(self) -> bool:
        ap = getattr(self._v, "autopilot", None)
        return bool(getattr(ap, "armed", False))

    def handle(self, req: object) -> tuple[bool, str]:
        if isinstance(req, SetWind):
            w = tuple(float(c) for c in req.mean_enu_m_s)
            g = float(req.gust_std_m_s)
            if len(w) != 3 or not all(math.isfinite(c) for c in (*w, g)) or g < 0 or max(map(abs, w)) > 20.0:
                return False, f"wind must be finite, |mean| <= 20 m/s per axis, gust >= 0; got {w}, {g}"
            wind = WindConfig((w[0], w[1], w[2]), g, self._dist.wind.gust_tau_s)
            self._set(dataclasses.replace(self._dist, wind=wind))
            return True, f"wind ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f}) m/s, gusts {g:.2f} m/s"
        if isinstance(req, SetDisturbances):
            lab = DisturbanceConfig.lab()
            on = bool(req.enabled)
            self._set(dataclasses.replace(
                self._dist, battery=lab.battery if on else BatteryConfig(),
                ground_effect=lab.ground_effect if on else GroundEffectConfig(),
                thrust_mismatch=lab.thrust_mismatch if on else ThrustMismatchConfig()))
            return True, ("battery sag, ground effect, thrust-model mismatch on" if on else "lab disturbances off")
        if isinstance(req, ResetSim):
            if self._armed():
                return False, "the fake vehicle is armed: disarm (land) before resetting it"
            self._v.call(lambda ph: ph.reset())
            self._set(self._base_cfg.disturbances)  # as configured (a bar swap may have rebuilt with others)
            return True, "simulator reset: initial scene, configured disturbances"
        if isinstance(req, SetFixedBar):
            if self._armed():
                return False, "the fake vehicle is armed: land and disarm before changing what is fitted"
            kind = ArmKind.BAR if req.attached else (
                self._base_cfg.arm_kind if self._base_cfg.arm_kind is not ArmKind.BAR else ArmKind.NONE)
            self._v.call(lambda ph: self._swap_physics(ph, kind))
            return True, f"fitted: {kind.value} (the ground station's model: PUT /model or the Controller panel)"
        if isinstance(req, SpawnLoad):
            name = str(req.name).strip()
            p = tuple(float(c) for c in req.p_m)
            m = float(req.m_kg)
            if not name or len(p) != 3 or not all(math.isfinite(c) for c in (*p, m)) or not 0.0 < m <= 2.0:
                return False, f"a load needs a name, a finite position and 0 < m <= 2 kg; got {name!r}, {p}, {m}"
            self._v.call(lambda ph: ph.spawn_load(name, (p[0], p[1], p[2]), m))  # PhysicsInputError: a reply
            new = [b for b in self._v.call(lambda ph: ph.mocap_bodies()) if b.name == name]
            bid = f" (mocap body id {new[0].body_id})" if new else ""
            return True, f"spawned {name}{bid}, {m:.3f} kg at ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m"
        return False, f"unknown simulator request {type(req).__name__}"

    def _set(self, cfg: Any) -> None:
        self._v.call(lambda ph: ph.set_disturbances(cfg))
        self._dist = cfg

    def _swap_physics(self, ph: Any, kind: Any) -> None:
        """On the vehicle's loop thread: a new physics with ``kind`` fitted, standing where the vehicle stands."""
        from groundstation.sim.physics import QuadArmPhysics

        st = ph.state()
        yaw = euler_zyx_from_R(R_from_quat_wxyz(st.q_wxyz))[2]
        cfg = dataclasses.replace(ph.config, arm_kind=kind, initial_xy_enu_m=(st.p_enu_m[0], st.p_enu_m[1]),
                                  initial_yaw_rad=yaw, disturbances=self._dist, initial_height_m=None)
        self._v.physics = QuadArmPhysics(cfg, seed=self._seed)
        if hasattr(self._v, "physics_config"):
            self._v.physics_config = cfg


def serve_control(conn: Connection, vehicle: _Vehicle, stop: Any, poll_s: float = 0.2) -> None:
    """Serve ``conn`` until ``stop`` (an Event) is set or the other end closes. Never raises."""
    server = SimControlServer(vehicle)
    while not stop.is_set():
        try:
            if not conn.poll(poll_s):
                continue
            seq, req = conn.recv()
        except (EOFError, OSError):
            return
        except Exception as exc:  # an unreadable message: answer nothing, keep serving
            log.warning("simulator control: bad message: %r", exc)
            continue
        try:
            ok, detail = server.handle(req)
        except ValueError as exc:  # the physics refused it (PhysicsInputError): the reason is the answer
            ok, detail = False, str(exc)
        except Exception as exc:  # a physics error is the caller's answer, never the server's end
            log.exception("simulator control request %r failed", req)
            ok, detail = False, f"{type(exc).__name__}: {exc}"
        try:
            conn.send(SimReply(int(seq), ok, detail))
        except (OSError, ValueError):
            return


def start_control_thread(conn: Connection, vehicle: _Vehicle, stop: Any) -> threading.Thread:
    th = threading.Thread(target=serve_control, args=(conn, vehicle, stop), name="sim-control", daemon=True)
    th.start()
    return th


# ------------------------------------------------------------------------------------------ client (parent)
class PipeSimulatorControl:
    """``web.panels.simulator.SimulatorControl`` over the demo's pipe. Thread-safe (one request at a time)."""

    def __init__(self, conn: Connection, timeout_s: float = 5.0) -> None:
        self._conn = conn
        self._timeout_s = timeout_s
        self._lock = threading.Lock()
        self._seq = itertools.count(1)

    def _request(self, req: SimRequest) -> str:
        with self._lock:
            seq = next(self._seq)
            self._conn.send((seq, req))
            while True:
                if not self._conn.poll(self._timeout_s):
                    raise TimeoutError(f"the fake vehicle did not answer {type(req).__name__} within "
                                       f"{self._timeout_s} s")
                reply = self._conn.recv()
                if isinstance(reply, SimReply) and reply.seq == seq:
                    break  # older (timed-out) replies are dropped
        if not reply.ok:
            raise ValueError(reply.detail)
        return reply.detail

    def set_wind(self, mean_enu_m_s: Vec3, gust_std_m_s: float) -> str:
        return self._request(SetWind(mean_enu_m_s, gust_std_m_s))

    def set_disturbances(self, enabled: bool) -> str:
        return self._request(SetDisturbances(enabled))

    def reset(self) -> str:
        return self._request(ResetSim())

    def set_fixed_bar(self, attached: bool) -> str:
        return self._request(SetFixedBar(attached))

    def spawn_load(self, name: str, p_m: Vec3, m_kg: float) -> str:
        return self._request(SpawnLoad(name, p_m, m_kg))

    def close(self) -> None:
        self._conn.close()


__all__ = ["PipeSimulatorControl", "ResetSim", "SetDisturbances", "SetFixedBar", "SetWind", "SimControlServer",
           "SimReply", "SimRequest", "SpawnLoad", "serve_control", "start_control_thread"]
