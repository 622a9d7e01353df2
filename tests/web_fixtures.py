"""Shared pieces of the dashboard tests: a recording fake command queue, a settable snapshot source,
a dashboard on a free loopback port, and snapshot builders."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from controllers.types import ControlOutput, FlightState, Setpoint
from groundstation.commands_api import Command, CommandOutcome, OutcomeStatus
from groundstation.settings import Settings, load_settings
from groundstation.snapshot import ManipulatorView, Snapshot, VehicleView


class FakeQueue:
    """Records every command; answers with ``outcome`` (or ``outcomes[type]``)."""

    def __init__(self) -> None:
        self.commands: list[Command] = []
        self.outcome = CommandOutcome(OutcomeStatus.OK, "done", supervisor_state="ready")
        self.outcomes: dict[type, CommandOutcome] = {}
        self._lock = threading.Lock()

    def call_blocking(self, command: Command, timeout_s: float = 5.0) -> CommandOutcome:
        with self._lock:
            self.commands.append(command)
        return self.outcomes.get(type(command), self.outcome)


class Source:
    def __init__(self, snap: Snapshot | None = None) -> None:
        self.snap = snap or Snapshot()

    def latest(self) -> Snapshot:
        return self.snap


def settings(tmp_dir: str, **extra: object) -> Settings:
    over: dict[str, object] = {"vehicle": {"arm": {}}, "api": {"dashboard_port": 0}, "data_dir": tmp_dir,
                               "mocap": {"bodies": [{"id": 1, "name": "vehicle", "role": "vehicle"},
                                                    {"id": 20, "name": "box", "role": "load"},
                                                    {"id": 10, "name": "pad", "role": "target"}]}}
    over.update(extra)
    return load_settings(None, over)


def rot_z(psi: float) -> tuple[tuple[float, float, float], ...]:
    c, s = math.cos(psi), math.sin(psi)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def flying_snapshot(seq: int = 1, t_s: float = 10.0, p: tuple[float, float, float] = (0.3, -0.2, 1.1),
                    ref: tuple[float, float, float] = (0.35, -0.2, 1.0), yaw: float = 0.4,
                    arm_angle_rad: float = math.pi / 2, gripper_closed: bool = False,
                    n_des: tuple[float, float, float] = (0.0, 0.6, 0.8)) -> Snapshot:
    """A plausible in-flight snapshot: vehicle yawed by ``yaw`` (level), CoM 2 cm below it."""
    q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    R = rot_z(yaw)
    com_p = (p[0], p[1], p[2] - 0.02)
    e_p = (com_p[0] - ref[0], com_p[1] - ref[1], com_p[2] - ref[2])
    ctl = ControlOutput(thrust_acc_m_s2=9.8, thrust_N=17.0, n_des=n_des, u_c_m_s2=(0.0, 0.0, 9.8),
                        omega_rad_s=(0.0, 0.0, 0.0), omega_b_rad_s=(0.0, 0.0, 0.0), e_p_m=e_p, e_v_m_s=(0.0, 0.0, 0.0),
                        V2=0.0, V3=0.0, delta_hat_m_s2=(0.1, -0.2, 0.3), delta_hat_dot_m_s3=(0.0, 0.0, 0.0))
    return Snapshot(seq=seq, t_s=t_s,
                    vehicle=VehicleView(t_s, 0.01, p, (0.0, 0.0, 0.0), q, (0.01, 0.02, 0.03), (0.0, 0.0, yaw)),
                    com=FlightState(com_p, (0.0, 0.0, 0.0), R), p_eef_m=(p[0], p[1], p[2] - 0.2),
                    reference=Setpoint(p_m=ref, yaw_rad=yaw), control=ctl, m_total_kg=1.73,
                    manipulator=ManipulatorView(arm_angle_rad, gripper_closed, 0.0))


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, poll_s: float = 0.02) -> bool:
    """Poll ``pred`` every ``poll_s`` until it holds or ``timeout_s`` passed (wall clock); its last value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())
