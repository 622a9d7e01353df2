"""§11.1 in simulation: the flight-test sequence flown by the real ground station against the fake vehicle.

The sequence (spec §The thesis's experiments, ``controllers.trajectory.thesis_sequence`` with the thesis's
steps): hover at (0, 0, 2), then (0, 1, 2), then (1, −1, 2), then a circle centred (0.6, −0.3, 2), r = 1 m,
0.1 rad/s, then back to (0, 0, 2); ``leg_s`` per leg (30 s; ``--quick``: 8 s). Lockstep, the §11.1 gains
(kb 0.5, ks 0.15, kn 4, ky 5, k_I (1.5, 1.5, 2), k̃ 0.5, c̃ 1), a 35 Hz loop, 28 ms mocap latency, mocap
noise and battery sag.

Configurations:

* ``a``  no arm;
* ``b``  the bar fitted, the controller flies the robot's CoM (the CoM transform [10.2.5]);
* ``c``  the bar fitted, the controller oblivious to it (flies the vehicle's CoM with the vehicle's mass);
* ``b_no_integral``  (b) with the integral action off [5.1.10] (ablation);
* ``b_pd``  (b) with the PD law [3.2.3] instead of the bounded law [4.2.26] (ablation).

Every configuration is the same operator session, as a user would fly it: wait for ``ready``, arm (the
ground station selects ACRO first), take off to 2 m, hold, start the §11.1 trajectory. The vehicle's
MOT_THST_HOVER was learned with what it carries (docs/simulator.md), and ``link.thrust.hover_mass_kg`` says so
in every configuration: the station's thrust -> throttle map is then the vehicle's true one whatever the
controller believes, so the oblivious controller (c) commands the thrust for m_q alone (19.5 % short of the
robot's weight) and its integral action makes up the difference, -g (m / m_q - 1) = -2.4 m/s^2 of its 3 m/s^2 box:
the thesis's "seen as a disturbance" (ch. 5 lists an imperfectly known mass among the disturbances δ). The
vehicle compensates the battery's voltage as ArduCopter does (MOT_BAT_VOLT_MAX/MIN, SITL's copter.parm), so the
sag that is left is the pack's I R drop under load (docs/experiments.md §thesis-11.1).

Command backend: the thesis's RC override in ACRO (ArduCopter's default ACRO, the sim airframe's yaw tune), the
thesis's heading gain ky = 5 1/s.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import queue
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from controllers.com import com_offset_b
from controllers.geometry import R_from_quat_wxyz, add, mat_vec
from controllers.trajectory import ThesisSequenceSpec
from controllers.types import ControllerVariant, FixedBar, RobotModel, Vec3
from groundstation import commands_api as ca
from groundstation.experiments.metrics import FlightSummary, LegMetrics, Sample, leg_metrics, summarize
from groundstation.lockstep_harness import LockstepRig, RigConfig
from groundstation.sim.config import ArmKind, AxisPidConfig, BatteryConfig, DisturbanceConfig, PhysicsConfig
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.snapshot import Snapshot, SupervisorState

LEG_NAMES = ("hover (0,0,2)", "to A (0,1,2)", "to B (1,-1,2)", "circle c=(0.6,-0.3,2) r=1", "home (0,0,2)")
ALTITUDE_M = 2.0
LEG_S = 30.0
QUICK_LEG_S = 12.0
RATE_HZ = 35.0  # thesis §11.1: 35 Hz (about 28 ms)
MOCAP_RATE_HZ = 100.0
MOCAP_LATENCY_S = 0.028
MOCAP_POS_NOISE_M = 0.001  # 1 mm, per axis
MOCAP_ROT_NOISE_RAD = 0.0005
BATTERY_INITIAL_01 = 1.0  # a full pack: it sags over the flight (internal resistance at once, then the drain)
M_VEHICLE_KG = 1.442


@dataclass(frozen=True, slots=True)
class Configuration:
    key: str
    label: str
    bar_fitted: bool  # the bar hangs under the vehicle (physics)
    oblivious: bool  # the controller ignores it
    variant: ControllerVariant = ControllerVariant.BOUNDED
    integral: bool = True


CONFIGURATIONS: tuple[Configuration, ...] = (
    Configuration("a", "(a) no arm", bar_fitted=False, oblivious=False),
    Configuration("b", "(b) bar, CoM-aware", bar_fitted=True, oblivious=False),
    Configuration("c", "(c) bar, oblivious", bar_fitted=True, oblivious=True),
    Configuration("b_no_integral", "(b) integral off", bar_fitted=True, oblivious=False, integral=False),
    Configuration("b_pd", "(b) PD law", bar_fitted=True, oblivious=False, variant=ControllerVariant.PD),
)


@dataclass(frozen=True, slots=True)
class Params:
    seed: int = 0
    leg_s: float = LEG_S
    hold_before_s: float = 5.0  # hover after the climb before the sequence starts
    wall_limit_s: float = 110.0  # per configuration (wall clock)
    data_dir: Path = Path("/tmp/gs-experiments")

    @staticmethod
    def quick(seed: int = 0) -> Params:
        return Params(seed=seed, leg_s=QUICK_LEG_S, hold_before_s=2.0)

    def sim_seconds(self) -> float:
        """Simulated seconds of one configuration (for the progress bar; the climb is ~5 s)."""
        return 6.0 + self.hold_before_s + 5.0 * self.leg_s


@dataclass(frozen=True, slots=True)
class FlightRecord:
    """What one configuration's flight produced (picklable: it crosses a process boundary)."""

    config: Configuration
    samples: tuple[Sample, ...]
    t_sequence_s: float  # loop time the §11.1 trajectory started
    leg_s: float
    ok: bool
    problem: str  # why it is not ok ("" when ok)
    crashed: bool
    wall_s: float
    sim_s: float
    events: tuple[str, ...] = ()

    def legs(self) -> list[LegMetrics]:
        return [leg_metrics(self.samples, self.t_sequence_s + i * self.leg_s, self.leg_s, i, LEG_NAMES[i])
                for i in range(len(LEG_NAMES))]


def true_model(cfg: Configuration) -> RobotModel:
    """The robot as built (what the physics flies), for the CoM error whatever the controller believes."""
    return RobotModel(M_VEHICLE_KG, None, FixedBar() if cfg.bar_fitted else None)


def bar_inertia_ratio(physics: PhysicsConfig) -> float:
    """(I_xx of the vehicle + the bar's end mass about the vehicle's CoM) / I_xx of the vehicle (roll/pitch)."""
    i_v = physics.airframe.inertia_kg_m2[0]
    lever_m = physics.arm.joint_offset_m + physics.bar.length_m
    return (i_v + physics.bar.mass_kg * lever_m**2) / i_v


def tuned_for_bar(physics: PhysicsConfig) -> PhysicsConfig:
    """The vehicle's roll/pitch rate PIDs (ATC_RAT_RLL/PIT_P, I, D) scaled by the inertia ratio the bar adds.

    A vehicle flown with the bar is re-tuned for it (ArduCopter AUTOTUNE scales the rate gains with the
    inertia). With the bare IRIS+'s gains the simulated bar configurations oscillate in roll/pitch from the
    first metre of the climb and tip over (the bar's 0.35 kg 0.36 m below the CoM makes I_xx ~2.6x larger).
    """
    k = bar_inertia_ratio(physics)
    rl = physics.rate_loop

    def scaled(a: AxisPidConfig) -> AxisPidConfig:
        return replace(a, p=a.p * k, i=a.i * k, d=a.d * k)
    return replace(physics, rate_loop=replace(rl, roll=scaled(rl.roll), pitch=scaled(rl.pitch)))


def rig_config(cfg: Configuration, p: Params) -> RigConfig:
    physics = PhysicsConfig(
        arm_kind=ArmKind.BAR if cfg.bar_fitted else ArmKind.NONE,
        disturbances=DisturbanceConfig(battery=BatteryConfig(enabled=True, initial_remaining_01=BATTERY_INITIAL_01)))
    if cfg.bar_fitted:
        physics = tuned_for_bar(physics)
    carried = physics.carried_mass_kg()
    overrides: dict[str, Any] = {
        "link": {"backend": "rc_override", "fix_params": True, "thrust": {"hover_mass_kg": carried}},
        "loop": {"rate_hz": RATE_HZ},
        "vehicle": {"bar": {} if cfg.bar_fitted else None, "oblivious": cfg.oblivious},
        "gains": {"variant": cfg.variant.value, "integral_enabled": cfg.integral},
    }
    return RigConfig(
        seed=p.seed, physics=physics,
        mocap=MocapStreamConfig(rate_hz=MOCAP_RATE_HZ, latency_s=MOCAP_LATENCY_S, pos_noise_m=MOCAP_POS_NOISE_M,
                                rot_noise_rad=MOCAP_ROT_NOISE_RAD),
        sim_params=(("DISARM_DELAY", 0.0),),
        settings_overrides=overrides, data_dir=p.data_dir / f"11_1_{cfg.key}", wall_limit_s=p.wall_limit_s)


def sample_of(s: Snapshot, model: RobotModel) -> Sample | None:
    """The figures of one tick (None before tracking starts)."""
    if s.reference is None or s.com is None or s.vehicle is None or s.control is None:
        return None
    R = R_from_quat_wxyz(s.vehicle.q_wxyz)
    com: Vec3 = add(s.vehicle.p_m, mat_vec(R, com_offset_b(model)))  # [10.2.5] with the true bar
    fl = s.control.flags
    return Sample(t_s=s.t_s, ref_p_m=s.reference.p_m, tracked_p_m=s.com.p_m, com_p_m=com, vehicle_p_m=s.vehicle.p_m,
                  saturated=any(fl.bounded_saturated), integral_clipped=any(fl.integral_clipped),
                  delta_hat_z_m_s2=s.control.delta_hat_m_s2[2])


async def _fly(cfg: Configuration, p: Params, report: Callable[[float], None]) -> FlightRecord:
    wall0 = time.monotonic()
    model = true_model(cfg)
    samples: list[Sample] = []
    t_seq = math.nan
    problem = ""
    rig = LockstepRig(rig_config(cfg, p))

    def on_tick(s: Snapshot) -> None:
        if math.isfinite(t_seq) and s.t_s >= t_seq - 1e-9:
            smp = sample_of(s, model)
            if smp is not None:
                samples.append(smp)
        if s.seq % 35 == 0:
            report(s.t_s)

    rig.on_snapshot = on_tick
    async with rig:
        s = await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s=20.0)
        if s.supervisor.state is not SupervisorState.READY:
            raise RuntimeError(f"{cfg.key}: never ready: {s.supervisor}")
        for cmd in (ca.Arm(), ca.Takeoff(ALTITUDE_M, 0.5)):
            out = await rig.call(cmd)
            if not out.ok:
                raise RuntimeError(f"{cfg.key}: {type(cmd).__name__} refused: {out.detail}")
        rig.release()
        t_climb = rig.snap().t_s
        s = await rig.hold_when(lambda s: s.trajectory.t_s >= 5.0 + p.hold_before_s or
                                s.supervisor.state is not SupervisorState.FLYING and s.t_s > t_climb + 2.0,
                                max_sim_s=30.0)
        if s.supervisor.state is not SupervisorState.FLYING:
            problem = f"not flying after the climb: {s.supervisor.state} {s.supervisor.reason}"
        else:
            out = await rig.call(ca.FlyTrajectory(ThesisSequenceSpec(leg_s=p.leg_s, smooth=False)))
            if not out.ok:
                raise RuntimeError(f"{cfg.key}: the §11.1 trajectory was refused: {out.detail}")
            t_seq = rig.snap().t_s
            t_end = t_seq + 5.0 * p.leg_s
            s = await rig.hold_when(lambda s: s.t_s >= t_end or s.supervisor.state is not SupervisorState.FLYING,
                                    max_sim_s=5.0 * p.leg_s + 1.0)
            if s.supervisor.state is not SupervisorState.FLYING or s.supervisor.failsafe.value != "none":
                problem = f"left the flight at t {s.t_s:.1f} s: {s.supervisor.state} {s.supervisor.failsafe_reason}"
        truth = rig.truth()
        crashed = bool(truth is not None and truth.crashed)
        events = tuple(f"{e.t_s:.2f}: {e.text}" for e in rig.snap().events)
        sim_s = rig.snap().t_s
    return FlightRecord(cfg, tuple(samples), t_seq, p.leg_s, ok=not problem and not crashed,
                        problem=problem or ("the vehicle crashed" if crashed else ""), crashed=crashed,
                        wall_s=time.monotonic() - wall0, sim_s=sim_s, events=events)


def fly_configuration(cfg: Configuration, p: Params, report: Callable[[float], None] | None = None) -> FlightRecord:
    """Fly one configuration in this process (blocking)."""
    return asyncio.run(_fly(cfg, p, report or (lambda _t: None)))


# ---------------------------------------------------------------------- parallel runs
_progress_q: Any = None


def _init_worker(q: Any) -> None:
    global _progress_q
    _progress_q = q
    import logging

    logging.disable(logging.WARNING)  # the vehicle's STATUSTEXTs are in the record's events


def _worker(cfg: Configuration, p: Params) -> FlightRecord:
    def report(t: float) -> None:
        if _progress_q is not None:
            _progress_q.put((cfg.key, t))
    return fly_configuration(cfg, p, report)


def fly_all(configs: tuple[Configuration, ...], p: Params, workers: int,
            on_progress: Callable[[str, float], None] | None = None,
            on_done: Callable[[str], None] | None = None) -> dict[str, FlightRecord]:
    """Fly ``configs`` in ``workers`` processes (1: in this process). Results keyed by configuration."""
    out: dict[str, FlightRecord] = {}
    if workers <= 1:
        for c in configs:
            out[c.key] = fly_configuration(c, p, (lambda t, k=c.key: on_progress(k, t)) if on_progress else None)
            if on_done:
                on_done(c.key)
        return out
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,)) as ex:
        futs = {c.key: ex.submit(_worker, c, p) for c in configs}
        pending = set(futs)
        deadline = time.monotonic() + p.wall_limit_s * (len(configs) / workers + 1) + 60.0
        while pending:
            if time.monotonic() > deadline:
                raise TimeoutError("experiment workers exceeded their wall-clock budget")
            try:
                key, t = q.get(timeout=0.1)
                if on_progress:
                    on_progress(key, t)
            except queue.Empty:
                pass
            for k in [k for k in pending if futs[k].done()]:
                pending.discard(k)
                out[k] = futs[k].result()  # re-raises a worker's exception
                if on_done:
                    on_done(k)
    return {c.key: out[c.key] for c in configs}


# ---------------------------------------------------------------------- results and claims
@dataclass(frozen=True, slots=True)
class Claim:
    text: str
    holds: bool
    evidence: str


@dataclass(frozen=True, slots=True)
class Results:
    params: Params
    records: dict[str, FlightRecord]
    legs: dict[str, list[LegMetrics]]
    summary: dict[str, FlightSummary]
    claims: list[Claim] = field(default_factory=list)


SIMILAR_REL = 0.25  # (b) ~ (a): RMS within 25 % ...
SIMILAR_ABS_M = 0.01  # ... or within 1 cm
C_VS_B_RMS = (1.1, 2.0)  # (c) "slightly worse" than (b): its RMS CoM error in this band of (b)'s (issue 15)
C_CONVERGED_M = 0.05  # (c) converges: the steady error of the point it tracks within the settling band


def evaluate(records: dict[str, FlightRecord], p: Params) -> Results:
    legs = {k: r.legs() for k, r in records.items() if r.ok}
    summary = {k: summarize(v) for k, v in legs.items()}
    return Results(p, records, legs, summary, claims(summary, records))


def _mm(x: float) -> str:
    return f"{1e3 * x:.1f} mm" if math.isfinite(x) else "n/a"


def claims(sm: dict[str, FlightSummary], records: dict[str, FlightRecord] | None = None) -> list[Claim]:
    """One line per claim of §11.1, judged on the figures of this run (never adjusted to agree)."""
    out: list[Claim] = []
    a, b, c = sm.get("a"), sm.get("b"), sm.get("c")
    if a and b:
        d = abs(b.rms_m - a.rms_m)
        out.append(Claim("(b) tracks the robot's CoM about as well as (a) tracks the bare quadrotor's",
                         d <= max(SIMILAR_ABS_M, SIMILAR_REL * a.rms_m),
                         f"mean per-leg RMS CoM error (a) {_mm(a.rms_m)}, (b) {_mm(b.rms_m)} "
                         f"(similar: within {SIMILAR_REL:.0%} or {_mm(SIMILAR_ABS_M)}); steady (a) {_mm(a.steady_m)}, "
                         f"(b) {_mm(b.steady_m)}"))
    c_legs = records["c"].legs() if records and "c" in records and records["c"].ok else []
    dz_c = [m.delta_hat_z_end_m_s2 for m in c_legs]
    if a and b and c:
        out.append(Claim("(c) oblivious is worse than (a) and (b) on the robot's CoM",
                         c.rms_m > a.rms_m and c.rms_m > b.rms_m,
                         f"RMS CoM error (a) {_mm(a.rms_m)}, (b) {_mm(b.rms_m)}, (c) {_mm(c.rms_m)}; steady (c) "
                         f"{_mm(c.steady_m)}, of it {_mm(c.steady_z_m)} in z: the bar's 70 mm CoM offset (the "
                         f"controller flies the vehicle's CoM); δ̂_z makes up the bar's weight, which the controller "
                         f"does not know ({min(dz_c, default=math.nan):.2f} to {max(dz_c, default=math.nan):.2f} "
                         f"m/s² at the legs' ends; at its box on {100 * c.clip_frac:.0f} % of the ticks)"))
        c_track_settled = sum(1 for m in c_legs if math.isfinite(m.track_settling_s))
        out.append(Claim("(c) tracks even its own point (the vehicle) worse than (b) tracks the CoM "
                         "(slower convergence: the bar is a disturbance)",
                         c.track_rms_m > b.track_rms_m,
                         f"RMS tracked-point error (b) {_mm(b.track_rms_m)}, (c) {_mm(c.track_rms_m)}; legs settled "
                         f"on the CoM (b) {b.settled_legs}/5, (c) {c.settled_legs}/5, on the tracked point (c) "
                         f"{c_track_settled}/5"))
        ratio = c.rms_m / b.rms_m if b.rms_m > 0.0 else math.inf
        worst = max((m.track_steady_m for m in c_legs), default=math.nan)
        out.append(Claim("(c) is slightly worse than (b), as the thesis saw: it flies every leg, its RMS CoM error is "
                         f"{C_VS_B_RMS[0]}-{C_VS_B_RMS[1]}x (b)'s, and it converges on the point it tracks (steady "
                         f"error < {_mm(C_CONVERGED_M)} on every leg)",
                         len(c_legs) == len(LEG_NAMES) and C_VS_B_RMS[0] <= ratio <= C_VS_B_RMS[1]
                         and worst < C_CONVERGED_M,
                         f"RMS CoM error (c) / (b) = {ratio:.2f}; worst leg's steady tracked-point error "
                         f"{_mm(worst)}; legs flown {len(c_legs)}/{len(LEG_NAMES)}"))
    ni = sm.get("b_no_integral")
    if b and ni:
        ni_legs = records["b_no_integral"].legs() if records and "b_no_integral" in records else []
        zs = ", ".join(f"{1e3 * m.steady_z_m:.0f}" for m in ni_legs)
        out.append(Claim("the integral action is needed: without it the altitude follows the battery (thesis: "
                         "'especially the altitude ... affected by the discharging of the battery')",
                         abs(ni.steady_z_m) > 0.02 and abs(ni.steady_z_m) > 2.0 * abs(b.steady_z_m),
                         f"steady z error with the integral {_mm(b.steady_z_m)}, without {_mm(ni.steady_z_m)} "
                         f"(per leg without: {zs} mm); steady CoM error {_mm(b.steady_m)} vs {_mm(ni.steady_m)}; "
                         f"needed: |z| > 20 mm and > 2x"))
    pd_rec = records.get("b_pd") if records else None
    if b and pd_rec is not None:
        pd = sm.get("b_pd")
        if pd is None:
            holds, ev = True, f"PD lost the vehicle ({pd_rec.problem}); the bounded law flew every step"
        else:
            holds = pd.rms_m >= b.rms_m
            ev = (f"RMS CoM error bounded {_mm(b.rms_m)}, PD {_mm(pd.rms_m)}; max bounded {_mm(b.max_m)}, "
                  f"PD {_mm(pd.max_m)}")
        out.append(Claim("the bounded law [4.2.26] flies the large steps safely where PD [3.2.3] does not "
                         "(ch. 4: PD is only smooth in a region of initial errors)", holds,
                         f"{ev}; bounded law beyond 90 % of its bound on {100 * b.sat_frac:.1f} % of the ticks"))
    return out


def to_json(res: Results) -> dict[str, Any]:
    """The table's figures (finite floats rounded to 0.1 mm / 1 ms; inf and NaN as null)."""
    def num(x: float, nd: int = 4) -> float | None:
        return round(x, nd) if math.isfinite(x) else None

    configs: dict[str, Any] = {}
    for k, r in res.records.items():
        entry: dict[str, Any] = {"label": r.config.label, "ok": r.ok, "problem": r.problem,
                                 "sim_s": num(r.sim_s, 3)}
        if k in res.legs:
            entry["legs"] = [{"leg": m.leg, "name": m.name, "rms_m": num(m.rms_m), "max_m": num(m.max_m),
                              "steady_m": num(m.steady_m), "settling_s": num(m.settling_s, 3),
                              "sat_frac": num(m.sat_frac), "clip_frac": num(m.clip_frac),
                              "track_rms_m": num(m.track_rms_m), "track_steady_m": num(m.track_steady_m),
                              "track_settling_s": num(m.track_settling_s, 3), "steady_z_m": num(m.steady_z_m),
                              "delta_hat_z_end_m_s2": num(m.delta_hat_z_end_m_s2)}
                             for m in res.legs[k]]
            s = res.summary[k]
            entry["summary"] = {"rms_m": num(s.rms_m), "max_m": num(s.max_m), "steady_m": num(s.steady_m),
                                "track_rms_m": num(s.track_rms_m), "track_steady_m": num(s.track_steady_m),
                                "settling_s": num(s.settling_s, 3), "settled_legs": s.settled_legs,
                                "sat_frac": num(s.sat_frac), "clip_frac": num(s.clip_frac),
                                "steady_z_m": num(s.steady_z_m)}
        configs[k] = entry
    return {"experiment": "thesis-11.1", "seed": res.params.seed, "leg_s": res.params.leg_s,
            "configurations": configs,
            "claims": [{"claim": c.text, "holds": c.holds, "evidence": c.evidence} for c in res.claims]}


def with_data_dir(p: Params, d: Path) -> Params:
    return replace(p, data_dir=d)
