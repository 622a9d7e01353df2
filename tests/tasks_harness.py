"""Lockstep closed loop for the task tests: the real ground-station ``Runtime`` (control loop, supervisor,
MAVLink link, MCP1 receiver, command queue) flying the fake vehicle (``SimVehicle``: MuJoCo physics,
ArduCopter emulation) over loopback sockets, in lockstep (docs/architecture.md §Lockstep).

Everything runs on one asyncio loop in the test's thread, except the simulator's own thread. Every wait is
bounded by simulated time *and* by a wall-clock ceiling, so a stalled run fails instead of hanging.

``Rig(...)`` is an async context manager::

    async with Rig(seed=3, disturbances=True) as rig:
        await rig.fly_to_ready(); await rig.call(ca.Arm()) ...
        await rig.run_until(lambda s: s.task.finished, max_sim_s=120.0)
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from groundstation import commands_api as ca
from groundstation.app import Runtime, build_runtime
from groundstation.commands_api import CommandOutcome
from groundstation.settings import Settings, load_settings
from groundstation.sim.config import (
    DisturbanceConfig,
    GroundEffectConfig,
    LoadConfig,
    PhysicsConfig,
    RateLoopConfig,
    SceneConfig,
    TableConfig,
    TargetConfig,
    WindConfig,
)
from groundstation.sim.interface import PhysicsState
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig
from groundstation.snapshot import Snapshot, SupervisorState

# A compact lab: a low table 0.9 m east of the take-off point, target 1 (with the brick on it) and target 2
# 0.5 m apart on it. The thesis's §11.2 layout is the same, scaled down to keep lockstep runs short.
TABLE_XY_M = (0.9, 0.0)
TABLE_SIZE_M = (0.5, 0.9)
TABLE_H_M = 0.40
TARGET1_M = (0.9, -0.25, TABLE_H_M)
TARGET2_M = (0.9, 0.25, TABLE_H_M)
LOAD_HALF_M = (0.03, 0.05, 0.025)
LOAD_M = (TARGET1_M[0], TARGET1_M[1], TABLE_H_M + LOAD_HALF_M[2])

# mocap ids as the simulator streams them: vehicle 1, targets 10.., loads 20..
BODIES = [{"id": 1, "name": "vehicle", "role": "vehicle"},
          {"id": 10, "name": "target1", "role": "target"},
          {"id": 11, "name": "target2", "role": "target"},
          {"id": 20, "name": "brick", "role": "load"}]


# ArduCopter's default ACRO (attitude target on, ACRO_OPTIONS 0), selected by the ground station's arm procedure
RATE_LOOP_ONLY = False


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def lab_disturbances(gust_std_m_s: float = 0.3, mean_wind_m_s: float = 0.2) -> DisturbanceConfig:
    """Ground-effect thrust gain and turbulence (the §11.2 downwash) plus draughts and gusts (lab preset)."""
    lab = DisturbanceConfig.lab()
    return replace(lab, wind=WindConfig(mean_enu_m_s=(mean_wind_m_s, 0.0, 0.0), gust_std_m_s=gust_std_m_s,
                                        gust_tau_s=2.0),
                   ground_effect=GroundEffectConfig(thrust_gain=True, force_std_N=(0.6, 0.6, 1.0),
                                                    torque_std_Nm=0.03))


def physics_config(disturbances: DisturbanceConfig | None, with_load: bool = True) -> PhysicsConfig:
    scene = SceneConfig(table=TableConfig(TABLE_XY_M, TABLE_SIZE_M, TABLE_H_M),
                        targets=(TargetConfig("target1", TARGET1_M), TargetConfig("target2", TARGET2_M)),
                        loads=(LoadConfig("brick", LOAD_M, half_extents_m=LOAD_HALF_M),) if with_load else ())
    return PhysicsConfig(scene=scene, disturbances=disturbances or DisturbanceConfig(),
                         rate_loop=RateLoopConfig(rate_loop_only=RATE_LOOP_ONLY))


def gs_settings(mocap_port: int, mavlink: tuple[str, int], data_dir: Path,
                extra: dict[str, Any] | None = None) -> Settings:
    over: dict[str, Any] = {
        # the vehicle learned MOT_THST_HOVER carrying the arm (m_q + m_l), so that is the thrust model's hover mass
        "link": {"url": f"udpout:{mavlink[0]}:{mavlink[1]}", "ack_timeout_s": 2.0,
                 "thrust": {"hover_mass_kg": 1.442 + 0.290}},
        "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}", "bodies": BODIES},
        "loop": {"lockstep": True, "rate_hz": 50.0},
        "vehicle": {"arm": {}},
        # heading gain: the thesis's ky = 5 1/s (FlightGains' default; the sim airframe's yaw tune has margin)
        # position loop: stiffer than the thesis's kb = 0.5 (which holds off only ~0.47 m/s^2 by itself, spec
        # §Outer loop): near the table the downwash turbulence needs it; both conditions ([4.2.36], sigma~) hold
        "gains": {"kb": 1.5, "k_i": [2.5, 2.5, 3.0]},
        "safety": {"fence_lower_m": [-1.0, -1.5, -0.5], "fence_upper_m": [2.0, 1.5, 2.5]},
        "data_dir": str(data_dir),
    }
    for k, v in (extra or {}).items():
        if isinstance(v, dict) and isinstance(over.get(k), dict):
            over[k] = {**over[k], **v}
        else:
            over[k] = v
    return load_settings(None, over)


@dataclass
class Rig:
    """The lockstep closed loop (see the module doc). ``wall_limit_s`` bounds every wait."""

    seed: int = 0
    disturbances: DisturbanceConfig | None = None
    with_load: bool = True
    data_dir: Path = Path("/tmp/gs-tasks-test")
    settings_extra: dict[str, Any] | None = None
    physics: Any = None  # a PhysicsModel to fly instead of QuadArmPhysics (e.g. the torque-driven arm)
    wall_limit_s: float = 120.0
    sim_params: tuple[tuple[str, float], ...] = ()
    mocap_rate_hz: float = 100.0

    async def __aenter__(self) -> Rig:
        self._wall0 = time.monotonic()
        mocap_port = free_udp_port()
        pcfg = physics_config(self.disturbances, self.with_load)
        self.vehicle = SimVehicle(
            SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, seed=self.seed,
                             mocap=MocapStreamConfig(target=("127.0.0.1", mocap_port), rate_hz=self.mocap_rate_hz),
                             params=(("ACRO_TRAINER", 0.0), ("DISARM_DELAY", 0.0), *self.sim_params)),
            physics=self.physics, physics_config=pcfg if self.physics is None else None)
        if self.physics is None:
            from groundstation.sim.physics import QuadArmPhysics

            assert isinstance(self.vehicle.physics, QuadArmPhysics)
        self.settings = gs_settings(mocap_port, self.vehicle.mavlink_address, self.data_dir, self.settings_extra)
        self.rt: Runtime = build_runtime(self.settings)
        await self.rt.start()
        self.vehicle.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.rt.stop(land_first=False)
        finally:
            self.vehicle.stop()
            assert self.vehicle.join(10.0)

    # -------------------------------------------------------------- reading
    def snap(self) -> Snapshot:
        return self.rt.loop.latest()

    def truth(self) -> PhysicsState | None:
        return self.vehicle.latest_state

    def load_position(self, name: str = "brick") -> tuple[float, float, float]:
        """Ground truth of a load's centre (physics), world ENU, m."""
        def read(ph: Any) -> tuple[float, float, float]:
            for b in ph.mocap_bodies():
                if b.name == name:
                    return tuple(b.p_enu_m)
            raise KeyError(name)
        return self.vehicle.call(read)

    # -------------------------------------------------------------- driving
    async def call(self, cmd: Any) -> CommandOutcome:
        return await self.rt.commands.call(cmd, timeout_s=10.0)

    async def run_until(self, pred: Callable[[Snapshot], bool], max_sim_s: float,
                        on_snapshot: Callable[[Snapshot], None] | None = None) -> bool:
        """Let the closed loop run until ``pred(snapshot)`` or ``max_sim_s`` more simulated seconds."""
        t_end = self.snap().t_s + max_sim_s
        last = -1
        while True:
            s = self.snap()
            if on_snapshot is not None and s.seq != last:
                on_snapshot(s)
                last = s.seq
            if pred(s):
                return True
            if s.t_s >= t_end:
                return False
            if time.monotonic() - self._wall0 > self.wall_limit_s:
                raise TimeoutError(f"lockstep run exceeded {self.wall_limit_s} s of wall time at t_sim {s.t_s:.1f}")
            if self.vehicle.error is not None:
                raise RuntimeError(f"simulator failed: {self.vehicle.error!r}")
            await asyncio.sleep(0.002)

    async def until_ready(self) -> None:
        ok = await self.run_until(lambda s: s.supervisor.state is SupervisorState.READY, 15.0)
        assert ok, f"never ready: {self.snap().supervisor}"

    async def take_off(self, altitude_m: float = 0.9) -> None:
        await self.until_ready()
        out = await self.call(ca.Arm())
        assert out.ok, out
        out = await self.call(ca.Takeoff(altitude_m, 0.5))
        assert out.ok, out
        ok = await self.run_until(lambda s: s.com is not None and abs(s.com.p_m[2] - altitude_m) < 0.05
                                  and s.trajectory.t_s > 4.0, 20.0)
        assert ok, self.snap().trajectory


def dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b, strict=True)))
