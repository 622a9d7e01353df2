"""§11.2 in simulation: the pick-and-place task flown through the runtime, as a user would.

The operator session: wait for ``ready``, arm, ``StartTask("pick_and_place")`` (the registered task of
groundstation/tasks: take-off, over Target 1, stepped descent with the shrinking horizontal-error threshold,
grasp, confirm, climb, transit, stepped descent, release, confirm, home, land), then watch it. The lab is
the thesis's layout scaled down (a table 0.9 m east of home, Target 1 with the 0.236 kg brick and Target 2
0.5 m apart on it), with the §11.2 disturbances: ground-effect thrust gain and turbulence close to the
table and the floor, draughts and gusts, battery sag. 35 Hz loop, 100 Hz mocap, 28 ms latency, noise.

Figures: the 3D path of the end effector against its reference (Fig. 11.2a) and x, y, z in time with the
descent pauses shaded (Fig. 11.2b). ``--json`` prints the outcome and the errors.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from controllers.geometry import add
from controllers.types import Vec3
from groundstation import commands_api as ca
from groundstation.lockstep_harness import (
    LAB_BODIES,
    LAB_SIM_PARAMS,
    LOAD_HALF_M,
    TABLE_H_M,
    TARGET1_M,
    TARGET2_M,
    LockstepRig,
    RigConfig,
    lab_disturbances,
    lab_physics_config,
)
from groundstation.sim.config import ThrustMismatchConfig
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.snapshot import Snapshot, SupervisorState

# the lab (table, targets, brick, mocap bodies) is groundstation.lockstep_harness's §11.2 lab
LOAD_KG = 0.236
PLACE_TOL_M = 0.05
MAX_SIM_S = 240.0  # the task gives up after 3 failed grasps and lands by ~200 s
QUICK_MAX_SIM_S = 90.0


@dataclass(frozen=True, slots=True)
class Params:
    seed: int = 0
    max_sim_s: float = MAX_SIM_S
    wall_limit_s: float = 110.0
    data_dir: Path = Path("/tmp/gs-experiments")
    backend: str = "rc_override"  # the only backend that carries the gripper (RC7)

    @staticmethod
    def quick(seed: int = 0) -> Params:
        return Params(seed=seed, max_sim_s=QUICK_MAX_SIM_S)


@dataclass(frozen=True, slots=True)
class PPSample:
    t_s: float
    ref_p_m: Vec3  # CoM reference
    com_p_m: Vec3
    eef_p_m: Vec3  # gripper tip (mocap estimate) [10.2.3]
    ref_eef_p_m: Vec3  # the end effector's reference (the CoM reference shifted by the model's tip offset)
    phase: str
    paused: bool


@dataclass(frozen=True)
class PickPlaceResult:
    seed: int
    status: str  # succeeded / failed / aborted / running (out of time) / crashed
    result: str
    sim_s: float
    wall_s: float
    placed: bool
    load_to_target2_m: float
    rms_m: float
    max_m: float
    pauses: list[tuple[float, float]]
    gripper_closings: int  # "closing the gripper" events (the tip was within grasp_tol_m of the load)
    grasp_failures: int  # "grasp attempt N failed" events (tip too far, or the test lift lost the load)
    events: list[str]
    samples: list[PPSample] = field(default_factory=list)
    home_m: Vec3 = (0.0, 0.0, 0.0)
    target1_m: Vec3 = TARGET1_M
    target2_m: Vec3 = TARGET2_M
    place_tol_m: float = PLACE_TOL_M
    notes: list[str] = field(default_factory=list)


def rig_config(p: Params) -> RigConfig:
    # the lab's disturbances (battery, draughts and gusts, ground-effect turbulence) with the vehicle's own
    # thrust model (no mismatch): the experiment is about the task, not about a mis-identified vehicle
    physics = lab_physics_config(replace(lab_disturbances(), thrust_mismatch=ThrustMismatchConfig()))
    overrides: dict[str, Any] = {
        "link": {"backend": p.backend, "fix_params": True, "thrust": {"hover_mass_kg": physics.carried_mass_kg()}},
        "mocap": {"bodies": [dict(b) for b in LAB_BODIES]},
        "loop": {"rate_hz": 35.0},
        "vehicle": {"arm": {}},
        "safety": {"fence_lower_m": [-1.0, -1.5, -0.5], "fence_upper_m": [2.0, 1.5, 2.5]},
    }
    return RigConfig(seed=p.seed, physics=physics,
                     mocap=MocapStreamConfig(rate_hz=100.0, latency_s=0.028, pos_noise_m=0.001,
                                             rot_noise_rad=0.0005),
                     sim_params=LAB_SIM_PARAMS,
                     settings_overrides=overrides, data_dir=p.data_dir / "11_2", wall_limit_s=p.wall_limit_s)


def _eef_ref(s: Snapshot) -> Vec3 | None:
    """The end effector's reference: the CoM reference plus the current CoM-to-tip offset [10.3.1]."""
    if s.reference is None or s.com is None or s.p_eef_m is None:
        return None
    off = (s.p_eef_m[0] - s.com.p_m[0], s.p_eef_m[1] - s.com.p_m[1], s.p_eef_m[2] - s.com.p_m[2])
    return add(s.reference.p_m, off)


async def _fly(p: Params, report: Callable[[float], None]) -> PickPlaceResult:
    wall0 = time.monotonic()
    rig = LockstepRig(rig_config(p))
    samples: list[PPSample] = []
    pauses: list[tuple[float, float]] = []
    pause_t0: list[float] = []
    task_events: list[str] = []  # every task event of the run (the snapshot keeps only the most recent)

    def on_tick(s: Snapshot) -> None:
        if s.seq % 35 == 0:
            report(s.t_s)
        if s.task.name != "pick_and_place":
            return
        if s.task.events and (not task_events or s.task.events[-1] != task_events[-1]):
            seen = set(task_events[-len(s.task.events):])
            task_events.extend(e for e in s.task.events if e not in seen)
        if s.task.paused and not pause_t0:
            pause_t0.append(s.t_s)
        elif not s.task.paused and pause_t0:
            pauses.append((pause_t0.pop(), s.t_s))
        if s.supervisor.state is SupervisorState.FLYING and s.reference is not None and s.com is not None \
                and s.p_eef_m is not None:
            ref_eef = _eef_ref(s)
            if ref_eef is not None:
                samples.append(PPSample(s.t_s, s.reference.p_m, s.com.p_m, s.p_eef_m, ref_eef, s.task.phase,
                                        s.task.paused))

    rig.on_snapshot = on_tick
    notes: list[str] = []
    async with rig:
        s = await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s=20.0)
        if s.supervisor.state is not SupervisorState.READY:
            raise RuntimeError(f"never ready: {s.supervisor}")
        home = s.com.p_m if s.com is not None else (0.0, 0.0, 0.0)
        if p.backend == "attitude_target":
            out = await rig.call(ca.SetMode("GUIDED_NOGPS"))
            if not out.ok:
                raise RuntimeError(f"GUIDED_NOGPS refused: {out.detail}")
        for cmd in (ca.Arm(), ca.StartTask("pick_and_place", {"m_load_kg": LOAD_KG})):
            out = await rig.call(cmd)
            if not out.ok:
                raise RuntimeError(f"{type(cmd).__name__} refused: {out.detail}")
        s = await rig.hold_when(lambda s: s.task.status in ("succeeded", "failed", "aborted")
                                or (s.supervisor.failsafe.value != "none" and s.task.status != "running"),
                                max_sim_s=p.max_sim_s)
        if pause_t0:
            pauses.append((pause_t0.pop(), s.t_s))
        truth = rig.truth()
        crashed = bool(truth is not None and truth.crashed)

        def read_load(ph: Any) -> Vec3:
            for b in ph.mocap_bodies():
                if b.name == "brick":
                    return tuple(b.p_enu_m)
            raise KeyError("brick")
        load = rig.sim_call(read_load)
        events = task_events
        status = "crashed" if crashed else s.task.status
        result = s.task.result or ("out of simulated time" if s.task.status == "running" else "")
        sim_s = s.t_s
    if p.backend == "rc_override":
        notes.append("RC override in ACRO (the only backend that drives the gripper, RC7), selected by the arm "
                     "procedure; the thesis's gains, heading ky = 5 1/s.")
    d_place = math.dist(load, (TARGET2_M[0], TARGET2_M[1], TABLE_H_M + LOAD_HALF_M[2]))
    errs = [math.dist(x.com_p_m, x.ref_p_m) for x in samples]
    return PickPlaceResult(
        seed=p.seed, status=status, result=result, sim_s=sim_s, wall_s=time.monotonic() - wall0,
        placed=d_place < PLACE_TOL_M, load_to_target2_m=d_place,
        rms_m=math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else math.nan,
        max_m=max(errs) if errs else math.nan, pauses=pauses,
        gripper_closings=sum("closing the gripper" in e for e in events),
        grasp_failures=sum("grasp attempt" in e and "failed" in e for e in events), events=events, samples=samples,
        home_m=home, notes=notes)


def fly(p: Params, report: Callable[[float], None] | None = None) -> PickPlaceResult:
    return asyncio.run(_fly(p, report or (lambda _t: None)))


def to_json(r: PickPlaceResult) -> dict[str, Any]:
    def num(x: float, nd: int = 4) -> float | None:
        return round(x, nd) if math.isfinite(x) else None
    return {"experiment": "thesis-11.2", "seed": r.seed, "status": r.status, "result": r.result,
            "placed": r.placed, "load_to_target2_m": num(r.load_to_target2_m), "rms_com_error_m": num(r.rms_m),
            "max_com_error_m": num(r.max_m), "gripper_closings": r.gripper_closings,
            "grasp_failures": r.grasp_failures,
            "pauses": [[num(a, 3), num(b, 3)] for a, b in r.pauses], "sim_s": num(r.sim_s, 3),
            "events": r.events}
