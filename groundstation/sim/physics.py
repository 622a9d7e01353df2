"""The fake vehicle's physics: MuJoCo rigid-body dynamics and contacts, with ArduCopter's onboard loop in the middle.

``QuadArmPhysics`` advances MuJoCo at ``dt_s`` (1 kHz) and, at the onboard loop rate (400 Hz: every 2 or 3
steps, scheduled exactly on the 2.5 ms grid), runs

1. ArduCopter's ACRO attitude/rate controller and X mixer (``groundstation.sim.rate_loop``), giving each
   ESC an actuator value;
2. the rotors' true thrust curve (``ThrustModel``), scaled by battery sag and ground effect, written as the
   control of the rotor actuators, whose ``filterexact`` dynamics is the first-order motor lag and whose 6-D
   gear adds the drag torque c_tau T_i about the rotor axis ([2.0.1]);
3. airframe drag against wind and gusts, and ground-effect turbulence, as ``xfrc_applied`` on the vehicle;
4. the arm servo (speed-limited target for MuJoCo's position actuator) or the arm torque (torque mode);
5. the crash check.

The gripper acts on each ``step`` call: closing within ``grasp_tolerance_m`` of a free load activates a weld
equality to the arm at the current relative pose, opening deactivates it. Loads can be added during a run
(``spawn_load``): the model is regenerated with the load appended and the state copied over.

Frames: world ENU, vehicle body FLU (``q_wxyz`` body -> world), gyro reported FRD (docs/conventions.md).
Everything runs on simulated time; the same seed and the same inputs give bit-identical states.
"""

from __future__ import annotations

import ctypes
import math
import struct
import threading
from collections.abc import Sequence
from dataclasses import replace
from fractions import Fraction

import mujoco
import numpy as np

from groundstation.mocap.wire import WireError
from groundstation.sim import physics_jit as ff
from groundstation.sim.config import G_M_S2, ArmKind, CrashConfig, DisturbanceConfig, LoadConfig, PhysicsConfig
from groundstation.sim.disturbances import (
    Battery,
    GroundEffect,
    ThrustModel,
    Wind,
    drag_force_enu,
    hover_weight_N,
    rotor_thrusts_N,
)
from groundstation.sim.equations import (
    NO_TABLE,
    contact_possible,
    cos_tilt,
    crash_step,
    rigid_body_pose,
    rotate,
    servo_slew,
    tick_schedule,
)
from groundstation.sim.interface import BodyPose, FlightInputs, PhysicsState, Quat, ServoInputs, Vec3
from groundstation.sim.mocap_jit import MOCAP_JIT_AVAILABLE, Mcp1VehicleFrame
from groundstation.sim.model import compile_model, rotor_positions_flu, vehicle_reach_m
from groundstation.sim.rate_loop import SPOOLS as _SPOOLS
from groundstation.sim.rate_loop import AcroController

# _free_flight's views of the kernel's vectors (physics_jit's layout): runs of neighbouring float64 / int64 entries
_FF_D1, _FF_D2 = struct.Struct("=d"), struct.Struct("=2d")
_FF_FLIGHT, _FF_FLIGHT_AT = struct.Struct("=5d"), 8 * ff.F_ARMED  # F_ARMED, F_R0, F_R1, F_R2, F_THR
_FF_SERVO_ON_AT, _FF_SERVO_TGT_AT, _FF_SCALE_AT = 8 * ff.F_SERVO_ON, 8 * ff.F_SERVO_TGT, 8 * ff.F_SCALE
_FF_BAT, _FF_BAT_AT = struct.Struct("=4d"), 8 * ff.F_BAT_SOC  # F_BAT_SOC, F_BAT_I, F_BAT_MAH, F_BAT_V
_FF_CRASH_IN, _FF_CRASH_AT = struct.Struct("=3d"), 8 * ff.F_CRASH_TIMER  # F_CRASH_TIMER, F_CRASHED, F_LAST_SPEED
_FF_CRASHED_AT = 8 * ff.F_CRASHED
_FF_OUT = struct.Struct("=9d")  # F_CRASH_TIMER, F_CRASHED, F_LAST_SPEED, F_ATT_ERR, F_PWM..F_PWM + 3, F_SPOOL
_FF_I1, _FF_I3, _FF_PROBE_AT = struct.Struct("=q"), struct.Struct("=3q"), 8 * ff.I_PROBE
_FF_IOUT = struct.Struct("=9q")  # I_STEP, I_TICK, I_NEXT_TICK, ..., I_TICKS
if not (ff.F_R0 == ff.F_ARMED + 1 and ff.F_THR == ff.F_ARMED + 4 and ff.F_SERVO_CMD == ff.F_SERVO_TGT + 1
        and ff.F_BAT_V == ff.F_BAT_SOC + 3 and ff.F_CRASHED == ff.F_CRASH_TIMER + 1
        and ff.F_LAST_SPEED == ff.F_CRASH_TIMER + 2 and ff.F_ATT_ERR == ff.F_CRASH_TIMER + 3
        and ff.F_PWM == ff.F_CRASH_TIMER + 4 and ff.F_SPOOL == ff.F_CRASH_TIMER + 8
        and (ff.I_STEP, ff.I_TICK, ff.I_NEXT_TICK, ff.I_TICKS) == (0, 1, 2, 8)):
    raise RuntimeError("physics_jit's vector layout changed: update _free_flight's structs")
_BAR = ArmKind.BAR  # an enum member read through its class costs ~0.25 us in CPython 3.11 (mocap_bodies, per frame)
VEHICLE_BODY_ID = 1
BAR_BODY_ID = 2
TARGET_BODY_ID0 = 10  # targets: 10, 11, ... in configuration order
LOAD_BODY_ID0 = 20  # loads: 20, 21, ... in the order they appeared (configuration, then spawn_load)


def set_mujoco_stage_timers(enabled: bool) -> bool:
    """Switch MuJoCo's per-stage profiling timers (``MjData.timer``) on or off, process-wide; True if done.

    The ``mujoco`` Python bindings install a default ``mjcb_time`` (a clock read through their callback module), so
    every ``mj_step`` reads the clock ~30 times (TM_START/TM_END around each pipeline stage): ~0.9 us of a
    ~1.6 us free-flight step on this model. The simulator never reads ``MjData.timer``; with ``mjcb_time`` NULL,
    MuJoCo's C default, the stages only count their calls (``timer[i].number``) and ``duration`` stays 0. The
    dynamics do not depend on it (bit-identical states: tests/test_sim_physics.py). ``enabled=True`` puts the
    bindings' timer back. False when the symbol cannot be reached (another platform): nothing changed.
    """
    global _BINDINGS_TIMER
    ptr = _mjcb_time_ptr()
    if ptr is None:
        return False
    if not enabled:
        if ptr.value is not None:
            _BINDINGS_TIMER = ptr.value
        ptr.value = None
    elif _BINDINGS_TIMER is not None:
        ptr.value = _BINDINGS_TIMER
    return True


_BINDINGS_TIMER: int | None = None  # the bindings' mjcb_time, kept to restore it
_MJCB_TIME: ctypes.c_void_p | None = None


def _mjcb_time_ptr() -> ctypes.c_void_p | None:
    global _MJCB_TIME
    if _MJCB_TIME is None:
        lib = ff.libmujoco_path()
        if lib is not None:
            try:
                _MJCB_TIME = ctypes.c_void_p.in_dll(ctypes.CDLL(lib), "mjcb_time")
            except (OSError, ValueError):
                return None
    return _MJCB_TIME


class PhysicsInputError(ValueError):
    """An input the physics refuses (NaN/inf setpoint, negative step count, bad load); state is unchanged."""


class CrashCheck:
    """The crash flag, latched until reset.

    ArduCopter's crash_check.cpp: armed, flying (throttle up, not touching), lean above 30 deg and attitude
    error above 30 deg, continuously for 2 s. Plus what the real vehicle would not survive: touching the
    ground/table faster than ``impact_speed_m_s``, or lying on its back.
    """

    def __init__(self, cfg: CrashConfig) -> None:
        self.lim_rad = math.radians(cfg.angle_deg)
        self.cos_lim = math.cos(self.lim_rad)
        self._time_s = cfg.time_s
        self._impact = cfg.impact_speed_m_s
        self.timer_s = 0.0
        self.crashed = False
        self.was_touching = True
        self.last_speed = 0.0

    def update(self, flying: bool, touching: bool, cos_lean: float, att_error_rad: float, speed_m_s: float,
               dt: float) -> bool:
        """One step (``equations.crash_step``); returns the latched flag."""
        self.crashed, self.timer_s = crash_step(self.crashed, self.timer_s, self.was_touching, self.last_speed, flying,
                                                touching, cos_lean, att_error_rad, speed_m_s, dt, self.cos_lim,
                                                self.lim_rad, self._time_s, self._impact)
        self.was_touching = touching
        self.last_speed = speed_m_s
        return self.crashed


class QuadArmPhysics:
    """The IRIS+ with arm/bar, loads, table and ground in MuJoCo; ArduCopter's rate loop runs inside ``step``."""

    def __init__(self, config: PhysicsConfig, seed: int = 0, compiled_free_flight: bool = True,
                 mujoco_timers: bool = False) -> None:
        """``compiled_free_flight``: use ``physics_jit``'s kernel for free-flight ticks when it is available (the
        same results: False is for A/B tests and benchmarks). ``mujoco_timers``: False switches MuJoCo's stage
        profiling timers off, process-wide (``set_mujoco_stage_timers``: ~0.9 us of each step; nothing here
        reads them); True leaves them as they are."""
        if not mujoco_timers:
            set_mujoco_stage_timers(False)
        self._cfg = config
        self._ff_allowed = bool(compiled_free_flight)
        self._ff_ok = False  # the compiled free-flight path is usable (set by _ff_setup, lazily after a rebuild)
        self.dt_s: float = config.dt_s
        # Public methods serialise on this lock: a runner thread may step while another spawns a load.
        self._lock = threading.Lock()
        self._seed = int(seed)
        period = Fraction(1) / (Fraction(config.rate_loop.loop_hz).limit_denominator(10**6)
                                * Fraction(config.dt_s).limit_denominator(10**9))
        self._tick_num, self._tick_den = period.numerator, period.denominator  # steps per tick = num / den
        self._rotors = rotor_positions_flu(config)
        self._reach_m = vehicle_reach_m(config)
        t = config.scene.table
        # the table as the contact check sees it: centre, half-extents grown by the vehicle's reach + 5 cm, top
        self._table_box = NO_TABLE if t is None else (
            t.center_enu_m[0], t.center_enu_m[1], t.size_m[0] / 2 + self._reach_m + 0.05,
            t.size_m[1] / 2 + self._reach_m + 0.05, t.height_m)
        self._drag_lin = config.airframe.drag_linear_N_s_m
        self._drag_quad = config.airframe.drag_quadratic_N_s2_m2
        self._servo_speed = config.arm.servo_speed_rad_s
        self._torque_applied = False
        self._grasped: int | None = None
        # the free-flight kernel's last outputs are in its vectors, not yet in the Python-side state (_ff_pull)
        self._ff_out_pending = False
        self._init_world(self._seed)
        self._ff_warm_up()

    def _ff_warm_up(self) -> None:
        """Load (or compile) the free-flight kernel (and mocap_frame's) now, not at the first take-off.

        numba compiles/loads a kernel on its first call; done lazily that is a multi-second stall of a real-time
        vehicle right as it leaves the ground (the ground station then sees mocap lost). A call with 0 steps
        runs no step and changes no state (the kernel only zeroes its tick counter), and the real bind still
        happens before the first use (``_ff_dirty``).
        """
        self._ff_setup()
        if self._ff_ok:
            ff.free_flight(*self._ff_args, 0)
        self._ff_dirty = True
        self._mcp1_setup()  # the same for mocap_frame's kernel (it writes only its own buffer)
        if self._mcp1 is not None:
            self._mcp1.encode(0, 0)

    # ------------------------------------------------------------------ construction
    def _init_world(self, seed: int) -> None:
        cfg = self._cfg
        self._state_cache: PhysicsState | None = None
        self._target_poses = tuple(BodyPose(TARGET_BODY_ID0 + i, t.name, t.p_enu_m, (1.0, 0.0, 0.0, 0.0))
                                   for i, t in enumerate(cfg.scene.targets))
        self._loads: list[LoadConfig] = list(cfg.scene.loads)
        self._grasped = None  # index into self._loads
        self._compile()
        d, idx = self._data, self._idx
        if idx.arm_qpos >= 0:
            d.qpos[idx.arm_qpos] = cfg.arm.initial_angle_rad
        if cfg.initial_height_m is not None:
            # started in the air "as if it had been hovering": rotors already at the carried weight's thrust
            d.act[0:4] = cfg.carried_mass_kg() * G_M_S2 / 4.0
        self._step_count = 0
        self._tick_index = 0
        self._next_tick_step = 0
        self._controller = AcroController(cfg.rate_loop, cfg.motors)  # compiled if numba is there
        self._pwm: tuple[int, int, int, int] = (cfg.motors.mot_pwm_min_us,) * 4
        self._att_error_rad = 0.0
        self._on_ground = True
        self._v_glued_m_s = 0.0  # SITL's ground contact: the upward velocity built up while pinned (see _ground_hold)
        self._glued_z_m: float | None = None  # ... the CoM height where it is pinned (None: not pinned)
        self._crash = CrashCheck(cfg.crash)
        # arm and gripper
        self._servo_cmd_rad = cfg.arm.initial_angle_rad
        self._servo_target_rad = cfg.arm.initial_angle_rad
        self._torque_mode = False
        self._arm_torque_Nm = 0.0
        self._gripper_closed = False
        # disturbances, each with its own random stream
        streams = np.random.SeedSequence(seed).spawn(3)
        self._rng_wind, self._rng_ground, self._rng_thrust = (np.random.default_rng(s) for s in streams)
        self._dist_cfg = cfg.disturbances
        self._battery = Battery(cfg.disturbances.battery, hover_weight_N(cfg.airframe.mass_kg),
                                cfg.motors.mot_thst_expo)
        # the battery monitor's resting voltage for ArduCopter's voltage compensation, its 0.5 Hz filter settled (the
        # autopilot has been running since boot)
        self._controller.set_battery_voltage(self._battery.resting_voltage_v(), settle=True)
        self._make_disturbances(cfg.disturbances)
        self._apply_model_overrides()
        mujoco.mj_forward(self._model, self._data)

    def _compile(self) -> None:
        self._model, self._idx = compile_model(self._cfg, self._loads)
        self._data = mujoco.MjData(self._model)
        self._bind_views()

    def _bind_views(self) -> None:
        """Memoryviews on MjData's arrays: element access from Python is ~8x cheaper than through numpy.

        They alias MjData's own buffers (valid as long as this MjData, rebound on every rebuild).
        """
        if self._ff_out_pending:
            self._ff_pull()  # (the kernel is un-synced below: its outputs first)
        d, idx = self._data, self._idx
        # float64 views (typed memoryview[float]: 'd' by way of bytes)
        self._qpos = memoryview(d.qpos).cast("B").cast("d")
        self._qvel = memoryview(d.qvel).cast("B").cast("d")
        self._ctrl = memoryview(d.ctrl).cast("B").cast("d")
        self._act = memoryview(d.act).cast("B").cast("d")
        self._xfrc = memoryview(d.xfrc_applied[idx.vehicle_body]).cast("B").cast("d")
        self._vq = idx.vehicle_qpos
        self._vd = idx.vehicle_dof
        self._servo_act = idx.servo_act
        self._contacts_on = True
        self._free_loads = len(self._loads) - (0 if self._grasped is None else 1)
        self._ff_dirty = True  # the free-flight kernel's constants and arrays are re-read before its next use
        self._ff_synced = False  # the kernel's state vectors hold the Python-side state (see _free_flight)
        self._ff_servo_stale = True  # ... and the servo's command, mode and target (see _free_flight)
        self._checked_flight: FlightInputs | None = None
        self._applied_servo: ServoInputs | None = None  # re-applied after every rebuild/reset
        self._mcp1: Mcp1VehicleFrame | None = None  # mocap_frame's compiled datagram, set up on its next call
        self._mcp1_stale = True

    def _make_disturbances(self, dcfg: DisturbanceConfig) -> None:
        if self._ff_out_pending:
            self._ff_pull()  # (the kernel is un-synced below: its outputs first)
        cfg = self._cfg
        self._wind = Wind(dcfg.wind, self._rng_wind)
        self._ground = GroundEffect(dcfg.ground_effect, self._rng_ground, cfg.airframe.rotor_diameter_m)
        self._thrust = ThrustModel(dcfg.thrust_mismatch, cfg.motors, self._rng_thrust)
        self._ge_active = dcfg.ground_effect.thrust_gain or any(s > 0.0 for s in dcfg.ground_effect.force_std_N) \
            or dcfg.ground_effect.torque_std_Nm > 0.0
        # no gusts: the air velocity is the constant mean wind (Wind.step would return it every tick)
        w = dcfg.wind
        self._wind_const: Vec3 | None = None if w.gust_std_m_s > 0.0 else (
            w.mean_enu_m_s[0], w.mean_enu_m_s[1], w.mean_enu_m_s[2])
        self._ff_dirty = True
        self._ff_synced = False

    def _apply_model_overrides(self) -> None:
        """Runtime model edits that must survive a rebuild: servo on/off, the arm CoM with the gripper state."""
        idx, m, arm = self._idx, self._model, self._cfg.arm
        if idx.servo_act >= 0:
            kp = 0.0 if self._torque_mode else arm.servo_kp_Nm_rad
            kv = 0.0 if self._torque_mode else arm.servo_kv_Nm_s_rad
            m.actuator_gainprm[idx.servo_act, 0] = kp
            m.actuator_biasprm[idx.servo_act, 1] = -kp
            m.actuator_biasprm[idx.servo_act, 2] = -kv
            self._ctrl[idx.servo_act] = self._servo_target_rad
            self._ctrl[idx.motor_torque_act] = self._arm_torque_Nm if self._torque_mode else 0.0
        if idx.arm_body >= 0:
            m.body_ipos[idx.arm_body, 0] = arm.com_closed_m if self._gripper_closed else arm.com_open_m

    # ------------------------------------------------------------------ public API
    @property
    def time_s(self) -> float:
        """Simulated time since the start/reset: step count x dt (exact, no float accumulation)."""
        return self._step_count * self.dt_s

    @property
    def config(self) -> PhysicsConfig:
        return self._cfg

    @property
    def rotor_max_thrust_N(self) -> tuple[float, float, float, float]:
        """The rotors' true maximum thrusts, MOT_1..4 (the thrust mismatch's scale and seeded spread in), N."""
        return self._thrust.max_thrust_N

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (read-only use: viewers, tests). Replaced by ``spawn_load``/``reset``."""
        return self._model

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo state (read-only use). Replaced by ``spawn_load``/``reset``."""
        return self._data

    def reset(self, seed: int | None = None) -> None:
        """Back to the configured initial scene (loads spawned during the run are removed), optionally reseeded."""
        with self._lock:
            if seed is not None:
                self._seed = int(seed)
            self._init_world(self._seed)

    def clear_crash(self) -> None:
        """Clear the latched crash flag, as the autopilot's reboot does (ArduCopter's crash check lives in the
        autopilot; the vehicle stays where it lies). The kernel takes the fresh check at its next call."""
        with self._lock:
            if self._ff_out_pending:
                self._ff_pull()
            self._crash = CrashCheck(self._cfg.crash)
            self._ff_synced = False

    def set_disturbances(self, cfg: DisturbanceConfig) -> None:
        """Swap the disturbance configuration mid-run. Random streams continue; the battery keeps its charge."""
        with self._lock:
            if self._ff_out_pending:
                self._ff_pull()  # the battery's charge, as the kernel left it
            old = self._battery
            w = hover_weight_N(self._cfg.airframe.mass_kg)
            self._battery = Battery(cfg.battery, w, self._cfg.motors.mot_thst_expo)
            if old.enabled and cfg.battery.enabled:
                b = self._battery
                b.soc_01, b.consumed_mAh, b.voltage_v, b.thrust_scale = (
                    old.soc_01, old.consumed_mAh, old.voltage_v, old.thrust_scale)
            self._controller.set_battery_voltage(self._battery.resting_voltage_v())  # what the monitor reads now
            self._dist_cfg = cfg
            self._make_disturbances(cfg)
            self._state_cache = None

    def spawn_load(self, name: str, p_enu_m: Vec3, mass_kg: float = 0.236) -> None:
        """Add a free load body (at rest at ``p_enu_m``) now; the run continues from the same state."""
        with self._lock:
            try:
                load = LoadConfig(name=name, p_enu_m=(float(p_enu_m[0]), float(p_enu_m[1]), float(p_enu_m[2])),
                                  mass_kg=float(mass_kg))
            except (ValueError, TypeError, IndexError) as exc:
                raise PhysicsInputError(f"spawn_load: {exc}") from exc
            taken = {ld.name for ld in self._loads} | {t.name for t in self._cfg.scene.targets} | {
                self._cfg.mocap.vehicle_name}
            if name in taken:
                raise PhysicsInputError(f"spawn_load: a body named {name!r} exists")
            old_m, old_d = self._model, self._data
            self._loads.append(load)
            self._compile()
            new_d = self._data
            # The new load's body and joint come last, so every old address is a prefix of the new ones.
            new_d.time = old_d.time
            new_d.qpos[: old_m.nq] = old_d.qpos
            new_d.qvel[: old_m.nv] = old_d.qvel
            new_d.qacc_warmstart[: old_m.nv] = old_d.qacc_warmstart
            new_d.act[: old_m.na] = old_d.act
            new_d.ctrl[: old_m.nu] = old_d.ctrl
            new_d.eq_active[: old_m.neq] = old_d.eq_active
            self._model.eq_data[: old_m.neq] = old_m.eq_data
            new_d.xfrc_applied[: old_m.nbody] = old_d.xfrc_applied
            self._apply_model_overrides()
            mujoco.mj_forward(self._model, new_d)
            self._state_cache = None

    def step(self, flight: FlightInputs, servo: ServoInputs, n_steps: int = 1, probe_steps: int = 0) -> int:
        """Advance ``n_steps`` x ``dt_s`` with these inputs held; returns the steps done (``n_steps``).

        ``probe_steps`` (0 < p < n_steps, for a caller whose autopilot pass at p steps would be a steady pass as
        long as the state then is neither crashed nor on the ground): stop after p steps and return p unless
        that is certain, i.e. unless every tick up to p ran in the free-flight kernel (never touching) and the
        crash flag is clear at p; else run all ``n_steps`` in this one call. The same states either way.
        Raises ``PhysicsInputError`` on NaN/inf.
        """
        with self._lock:
            if not isinstance(n_steps, int) or n_steps < 0 or not isinstance(probe_steps, int) or probe_steps < 0:
                raise PhysicsInputError(f"n_steps/probe_steps must be non-negative ints, got {n_steps!r}, "
                                        f"{probe_steps!r}")
            if flight is not self._checked_flight:  # inputs are immutable: one check per new object
                r = flight.rate_sp_frd_rad_s
                if not (math.isfinite(flight.throttle_01) and math.isfinite(r[0]) and math.isfinite(r[1])
                        and math.isfinite(r[2])):
                    raise PhysicsInputError(f"non-finite flight input: {flight!r}")
                self._checked_flight = flight
            if servo.arm_torque_Nm is not None and not math.isfinite(servo.arm_torque_Nm):
                raise PhysicsInputError(f"non-finite arm torque: {servo.arm_torque_Nm!r}")
            probe = -1  # absolute step of the probe
            if 0 < probe_steps < n_steps:
                if self._on_ground or not (self._ff_ok and not self._ff_dirty and not self._contacts_on):
                    n_steps = probe_steps  # it cannot be certain (Python ticks, or touching now): stop there
                else:
                    probe = self._step_count + probe_steps
            if n_steps == 0:
                return 0
            self._state_cache = None
            if servo is not self._applied_servo:
                # the same object again changes nothing: its values were applied, and only reset/rebuild (which
                # clear _applied_servo) or another servo input change what applying it would
                if self._ff_out_pending:
                    self._ff_pull()  # the servo target, as the kernel left it
                self._apply_servo_inputs(servo)
                self._applied_servo = servo
                self._ff_servo_stale = True  # the kernel's copy of the servo's command and mode
            remaining = n_steps
            if self._ff_dirty:
                self._ff_setup()
            if self._ff_ok and not self._contacts_on and not self._torque_applied and self._free_loads == 0:
                # compiled; hands back at a possible contact, and at the probe when crashed there
                remaining = self._free_flight(flight, n_steps, probe)
                if not remaining:
                    self._ff_synced = True
                    return n_steps
            if self._ff_out_pending:
                self._ff_pull()  # the Python ticks below read and move the state on
            self._ff_synced = False
            if self._step_count == probe:
                return n_steps - remaining
            model, data, mj_step = self._model, self._data, mujoco.mj_step
            while remaining > 0:
                if self._step_count == probe:
                    return n_steps - remaining  # reached in the Python loop: the caller's pass decides
                if self._step_count == self._next_tick_step:
                    self._tick(flight)
                k = self._next_tick_step - self._step_count
                if k > remaining:
                    k = remaining
                if self._step_count < probe < self._step_count + k:
                    k = probe - self._step_count
                mj_step(model, data, k)  # MuJoCo runs the k physics steps to the next onboard tick in C
                self._step_count += k
                remaining -= k
            return n_steps

    def time_after_s(self, n_steps: int) -> float:
        """Simulated time ``n_steps`` from now, as ``time_s`` will read then."""
        return (self._step_count + n_steps) * self.dt_s

    def state(self) -> PhysicsState:
        """Ground truth now (the same immutable object until the state changes: step, reset, load, disturbances)."""
        with self._lock:
            if self._state_cache is not None:
                return self._state_cache
            if self._ff_out_pending:
                self._ff_pull()
            qp, qv, vq, vd, idx, act = self._qpos, self._qvel, self._vq, self._vd, self._idx, self._act
            b = self._battery
            self._state_cache = PhysicsState(
                self._step_count * self.dt_s,  # t_s
                (qp[vq], qp[vq + 1], qp[vq + 2]),  # p_enu_m
                (qv[vd], qv[vd + 1], qv[vd + 2]),  # v_enu_m_s
                (qp[vq + 3], qp[vq + 4], qp[vq + 5], qp[vq + 6]),  # q_wxyz
                (qv[vd + 3], -qv[vd + 4], -qv[vd + 5]),  # gyro_frd_rad_s
                qp[idx.arm_qpos] if idx.arm_qpos >= 0 else 0.0,  # arm_angle_rad
                self._gripper_closed,
                self._loads[self._grasped].name if self._grasped is not None else None,  # grasped_load
                self._on_ground,
                (act[0], act[1], act[2], act[3]),  # motor_thrust_N
                b.voltage_v,
                b.soc_01,  # battery_remaining_01
                self._crash.crashed,
                self._pwm,  # motor_pwm_us
                b.current_A,
                b.consumed_mAh,
                qv[idx.arm_dof] if idx.arm_dof >= 0 else 0.0,  # arm_rate_rad_s
                self._att_error_rad,  # att_target_error_rad
            )
            return self._state_cache

    def pass_flags(self) -> tuple[float, bool, bool]:
        """(t_s, crashed, on_ground) of ``state()`` without building it: what a steady autopilot pass reads."""
        return self._step_count * self.dt_s, self._crash.crashed, self._on_ground

    def mocap_bodies(self) -> list[BodyPose]:
        """What the mocap sees: the vehicle rigid body (its own origin/axes), the bar, the targets, the loads."""
        body_id, name, p, q, rest = self.mocap_split()
        return [BodyPose(body_id, name, p, q), *rest]

    def mocap_split(self) -> tuple[int, str, Vec3, Quat, tuple[BodyPose, ...]]:
        """``mocap_bodies()`` as the vehicle rigid body's ``(body_id, name, p_enu_m, q_wxyz)`` and the other bodies
        (the same values, one read of the state), without building the vehicle's ``BodyPose``: what
        ``MocapStreamer.capture_split`` takes. While the others are only the fixed targets (no bar, no loads) their
        tuple is the same object every call."""
        with self._lock:
            cfg = self._cfg
            qp, vq = self._qpos, self._vq
            x, y, z, w, qx, qy, qz = qp[vq:vq + 7]  # the free joint: position, then orientation (one slice)
            mc = cfg.mocap
            p, q = rigid_body_pose((x, y, z), (w, qx, qy, qz), mc.origin_body_m, mc.axes_q_wxyz)
            rest = self._target_poses  # fixed markers: the same immutable poses every frame
            if cfg.arm_kind is _BAR or self._loads:
                out = []
                if cfg.arm_kind is _BAR:
                    qv = (w, qx, qy, qz)
                    e = rotate(qv, (0.0, 0.0, -(cfg.arm.joint_offset_m + cfg.bar.length_m)))
                    out.append(BodyPose(BAR_BODY_ID, "bar", (x + e[0], y + e[1], z + e[2]), qv))
                out.extend(rest)
                for i, (ld, adr) in enumerate(zip(self._loads, self._idx.load_qpos, strict=True)):
                    out.append(BodyPose(LOAD_BODY_ID0 + i, ld.name, (qp[adr], qp[adr + 1], qp[adr + 2]),
                                        (qp[adr + 3], qp[adr + 4], qp[adr + 5], qp[adr + 6])))
                rest = tuple(out)
            return VEHICLE_BODY_ID, mc.vehicle_name, p, q, rest

    def mocap_frame(self, frame: int, t_us: int) -> bytes | None:
        """``MocapStreamer.capture_split(t, *mocap_split())``'s datagram for frame number ``frame`` at ``t_us`` (the
        streamer's exact stream: no noise, no dropouts), by one compiled call (``mocap_jit``), where the other bodies
        are the fixed targets only (no bar, no loads); None elsewhere (or without numba): use ``mocap_split``."""
        with self._lock:
            if self._mcp1_stale:
                self._mcp1_setup()
            enc = self._mcp1
            if enc is None or self._loads:
                return None
            return enc.encode(frame, t_us)

    def _mcp1_setup(self) -> None:
        """mocap_frame's datagram for the current body set, bound to this MjData's qpos (None where it does not
        apply); after every rebuild/reset (``_bind_views``)."""
        self._mcp1_stale = False
        self._mcp1 = None
        cfg = self._cfg
        if not MOCAP_JIT_AVAILABLE or cfg.arm_kind is _BAR or self._loads:
            return
        mc = cfg.mocap
        try:
            enc = Mcp1VehicleFrame(VEHICLE_BODY_ID, mc.vehicle_name, self._target_poses, mc.origin_body_m,
                                   mc.axes_q_wxyz)
        except WireError:
            return  # too many bodies, a name too long: mocap_split and the streamer's checks report it
        enc.bind(self._data.qpos, self._vq)
        self._mcp1 = enc

    def gripper_tip_enu_m(self) -> Vec3:
        """World position of the gripper tip site (ARM only), from the current state."""
        with self._lock:
            if self._idx.tip_site < 0:
                raise PhysicsInputError("no arm fitted")
            mujoco.mj_kinematics(self._model, self._data)
            p = self._data.site_xpos[self._idx.tip_site].tolist()
            return (p[0], p[1], p[2])

    # ------------------------------------------------------------------ the compiled free-flight path
    def _ff_setup(self) -> None:
        """(Re)bind the free-flight kernel to this MjData and load its constants (physics_jit's layout)."""
        if self._ff_out_pending:
            self._ff_pull()  # from the vectors about to be replaced
        self._ff_dirty = False
        ctl = self._controller
        self._ff_ok = (self._ff_allowed and ff.FREE_FLIGHT_AVAILABLE and ctl.compiled
                       and not self._ge_active and self._wind_const is not None)
        if not self._ff_ok:
            return
        cfg, d, idx = self._cfg, self._data, self._idx
        f = np.zeros(ff.N_F)
        iv = np.zeros(ff.N_I, dtype=np.int64)
        f[ff.F_DT] = self.dt_s
        f[ff.F_REACH] = self._reach_m
        f[ff.F_TB_X:ff.F_TB_TOP + 1] = self._table_box
        f[ff.F_DRAG_LIN], f[ff.F_DRAG_QUAD] = self._drag_lin, self._drag_quad
        f[ff.F_WIND:ff.F_WIND + 3] = self._wind_const
        f[ff.F_TM:ff.F_TM + 4] = self._thrust.max_thrust_N
        f[ff.F_EXPO] = self._thrust.expo
        f[ff.F_SERVO_SPEED] = self._servo_speed
        b = self._battery
        self._ff_bat_on = b.enabled  # this battery object's (a new one comes with _ff_dirty)
        if b.enabled:
            f[ff.F_BAT_ON] = 1.0
            f[ff.F_BAT_W:ff.F_BAT_EXPO + 1] = b.constants()
        f[ff.F_COS_LIM], f[ff.F_LIM_RAD], f[ff.F_CRASH_T] = self._crash.cos_lim, self._crash.lim_rad, \
            cfg.crash.time_s
        iv[ff.I_TICK_NUM], iv[ff.I_TICK_DEN] = self._tick_num, self._tick_den
        iv[ff.I_VQ], iv[ff.I_VD], iv[ff.I_SERVO_ACT] = self._vq, self._vd, self._servo_act
        # cheap element access from Python (typed views: float64 'd', int64 'q')
        self._ff_fv, self._ff_iv = f.data.cast("B").cast("d"), iv.data.cast("B").cast("q")
        self._ff_fb, self._ff_ib = f.data, iv.data  # their bytes, for the _FF_* structs
        self._ff_flight: FlightInputs | None = None  # the flight inputs written into f
        self._ff_synced = False
        # the kernel reads and writes these in place through the addresses in iv: kept alive here with the MjData
        self._ff_bound = ff.bind(iv, self._model._address, d._address, qpos=d.qpos, qvel=d.qvel, ctrl=d.ctrl,
                                 act=d.act, xfrc=d.xfrc_applied[idx.vehicle_body], s=ctl._s, c=ctl._c)
        self._ff_args: tuple[np.ndarray, np.ndarray] = (f, iv)

    def _free_flight(self, flight: FlightInputs, n_steps: int, probe: int = -1) -> int:
        """Run ``n_steps`` in the compiled kernel as far as it goes; return the rest. The step counters and the crash
        and ground flags are synced now, the kernel's other outputs when read (``_ff_pull``).

        The vectors are read and written through their bytes, runs of neighbouring entries by one precompiled
        struct (``_FF_*``: the same float64/int64 values as element by element)."""
        fb, ib, cr = self._ff_fb, self._ff_ib, self._crash
        if flight is not self._ff_flight:  # the kernel only reads these: written once per new inputs object
            r = flight.rate_sp_frd_rad_s
            _FF_FLIGHT.pack_into(fb, _FF_FLIGHT_AT, 1.0 if flight.armed else 0.0, float(r[0]), float(r[1]),
                                 float(r[2]), float(flight.throttle_01))  # F_ARMED, F_R0..F_R2, F_THR
            self._ff_flight = flight
        b = self._battery
        if not self._ff_synced or self._ff_servo_stale:
            # the servo's state: set by the servo inputs (and a rebuild), else moved only by the ticks (the kernel's,
            # read back below, or Python's, which leave the kernel unsynced)
            _FF_D1.pack_into(fb, _FF_SERVO_ON_AT, 1.0 if self._servo_act >= 0 and not self._torque_mode else 0.0)
            _FF_D2.pack_into(fb, _FF_SERVO_TGT_AT, self._servo_target_rad, self._servo_cmd_rad)  # F_SERVO_TGT, _CMD
            self._ff_servo_stale = False
        if not self._ff_synced:
            # the state the kernel carries (step/tick counters, battery, crash check) moved on in Python since the
            # kernel's last call (or the arrays are new): copy it in. Synced, f/iv already hold exactly these values.
            _FF_D1.pack_into(fb, _FF_SCALE_AT, b.thrust_scale)
            if b.enabled:
                _FF_BAT.pack_into(fb, _FF_BAT_AT, b.soc_01, b.current_A, b.consumed_mAh, b.voltage_v)
            _FF_CRASH_IN.pack_into(fb, _FF_CRASH_AT, cr.timer_s, 1.0 if cr.crashed else 0.0, cr.last_speed)
            _FF_I3.pack_into(ib, 0, self._step_count, self._tick_index, self._next_tick_step)  # I_STEP.. I_NEXT_TICK
        _FF_I1.pack_into(ib, _FF_PROBE_AT, probe)
        remaining: int = ff.free_flight(*self._ff_args, n_steps)
        self._step_count, self._tick_index, self._next_tick_step, _, _, _, _, _, ticks = _FF_IOUT.unpack_from(ib)
        if ticks:  # I_TICKS: the crash and ground flags now (pass_flags reads them every frame), the rest when read
            cr.crashed = _FF_D1.unpack_from(fb, _FF_CRASHED_AT)[0] != 0.0
            self._on_ground = False
            self._ff_out_pending = True
        return remaining

    def _ff_pull(self) -> None:
        """The free-flight kernel's outputs of its last call with ticks into the Python-side state: PWM, spool and
        attitude error (here and on the controller), the servo target, the crash check's timer, speed and contact,
        the battery. They stay in the kernel's vectors until Python reads them or un-syncs the kernel (``state``, a
        Python tick, new servo inputs, new disturbances, a rebuild, the kernel's rebind: each calls this first while
        ``_ff_out_pending``); in free flight the kernel reads its own copy, so the frames between cost nothing."""
        self._ff_out_pending = False
        fb, cr, b = self._ff_fb, self._crash, self._battery
        timer, crashed, last_speed, att, p0, p1, p2, p3, spool = _FF_OUT.unpack_from(fb, _FF_CRASH_AT)
        pwm = (int(p0), int(p1), int(p2), int(p3))  # F_PWM..F_PWM + 3
        ctl = self._controller
        ctl.pwm_us = self._pwm = pwm
        ctl.spool = _SPOOLS[int(spool)]
        ctl.att_error_rad = self._att_error_rad = att
        self._servo_target_rad = _FF_D1.unpack_from(fb, _FF_SERVO_TGT_AT)[0]
        cr.timer_s, cr.crashed, cr.last_speed = timer, crashed != 0.0, last_speed
        cr.was_touching = False
        if self._ff_bat_on:
            b.soc_01, b.current_A, b.consumed_mAh, b.voltage_v = _FF_BAT.unpack_from(fb, _FF_BAT_AT)
            b.thrust_scale = _FF_D1.unpack_from(fb, _FF_SCALE_AT)[0]

    # ------------------------------------------------------------------ servo and gripper
    def _apply_servo_inputs(self, servo: ServoInputs) -> None:
        idx, arm = self._idx, self._cfg.arm
        if idx.arm_body < 0:
            return
        torque_mode = servo.arm_torque_Nm is not None
        if torque_mode != self._torque_mode:
            self._torque_mode = torque_mode
            # bumpless back to the servo: it starts from where the arm is
            self._servo_target_rad = self._servo_cmd_rad = float(self._qpos[idx.arm_qpos])
            self._apply_model_overrides()
        if torque_mode:
            tau = float(servo.arm_torque_Nm)  # type: ignore[arg-type]
            self._arm_torque_Nm = min(max(tau, -arm.torque_max_Nm), arm.torque_max_Nm)
            self._ctrl[idx.motor_torque_act] = self._arm_torque_Nm
        elif servo.arm_pwm_us > 0:  # 0: no signal, hold the last command
            self._servo_cmd_rad = arm.servo_angle_rad(float(servo.arm_pwm_us))
        if servo.gripper_pwm_us > 0:
            closed = arm.gripper_closed(float(servo.gripper_pwm_us))
            if closed != self._gripper_closed:
                self._set_gripper(closed)

    def _set_gripper(self, closed: bool) -> None:
        idx, m, d = self._idx, self._model, self._data
        self._gripper_closed = closed
        m.body_ipos[idx.arm_body, 0] = self._cfg.arm.com_closed_m if closed else self._cfg.arm.com_open_m
        if not closed:
            if self._grasped is not None:
                d.eq_active[idx.load_welds[self._grasped]] = 0
                self._grasped = None
                self._free_loads += 1
            return
        if not self._loads:
            return
        mujoco.mj_kinematics(m, d)
        tip = d.site_xpos[idx.tip_site]
        best, best_dist = None, self._cfg.arm.grasp_tolerance_m
        for i, b in enumerate(idx.load_bodies):
            dist = float(np.linalg.norm(d.xpos[b] - tip))
            if dist <= best_dist:
                best, best_dist = i, dist
        if best is None:
            return
        # weld at the current relative pose: pos and quat of the load in the arm's frame
        b1, b2 = idx.arm_body, idx.load_bodies[best]
        r1 = d.xmat[b1].reshape(3, 3)
        rel_p = r1.T @ (d.xpos[b2] - d.xpos[b1])
        q1_inv = np.empty(4)
        mujoco.mju_negQuat(q1_inv, d.xquat[b1])
        rel_q = np.empty(4)
        mujoco.mju_mulQuat(rel_q, q1_inv, d.xquat[b2])
        eq = idx.load_welds[best]
        m.eq_data[eq, 0:3] = 0.0
        m.eq_data[eq, 3:6] = rel_p
        m.eq_data[eq, 6:10] = rel_q
        d.eq_active[eq] = 1
        self._grasped = best
        self._free_loads -= 1

    # ------------------------------------------------------------------ the onboard loop tick
    def _surface_height_m(self, x: float, y: float) -> float:
        t = self._cfg.scene.table
        if t is not None and abs(x - t.center_enu_m[0]) <= t.size_m[0] / 2 and abs(y - t.center_enu_m[1]) <= \
                t.size_m[1] / 2:
            return t.height_m
        return 0.0

    def _vehicle_touching(self) -> bool:
        d = self._data
        n = d.ncon
        if n == 0:
            return False
        veh, env = self._idx.vehicle_geoms, self._idx.env_geoms
        for g1, g2 in d.contact.geom[:n].tolist():
            if (g1 in veh and g2 in env) or (g2 in veh and g1 in env):
                return True
        return False

    def _set_contacts(self, enabled: bool) -> None:
        """Collision detection only when something can touch: saves ~1/3 of MuJoCo's step in free flight."""
        if enabled != self._contacts_on:
            self._contacts_on = enabled
            opt = self._model.opt
            if enabled:
                opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
            else:
                opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def _tick(self, flight: FlightInputs) -> None:
        """One onboard tick: the equations of ``equations`` and ``disturbances`` (the free-flight kernel,
        ``physics_jit``, compiles the same functions) on this object's state, plus what the kernel leaves to
        Python (contacts, ground effect, gusts, the torque-driven arm)."""
        nxt, dt = tick_schedule(self._tick_index, self._next_tick_step, self._tick_num, self._tick_den, self.dt_s)
        self._tick_index += 1
        self._next_tick_step = nxt

        vq, vd = self._vq, self._vd
        qpos, qvel = self._qpos, self._qvel
        px, py, z = qpos[vq], qpos[vq + 1], qpos[vq + 2]
        q: Quat = (qpos[vq + 3], qpos[vq + 4], qpos[vq + 5], qpos[vq + 6])
        vx, vy, vz = qvel[vd], qvel[vd + 1], qvel[vd + 2]
        gyro: Vec3 = (qvel[vd + 3], -qvel[vd + 4], -qvel[vd + 5])
        low = contact_possible(px, py, z, vx, vy, vz, self._reach_m, self._table_box)
        touching = low and self._contacts_on and self._vehicle_touching()
        self._on_ground = touching
        contacts = low or self._free_loads > 0
        if contacts != self._contacts_on:
            self._set_contacts(contacts)

        ctl = self._controller
        a = ctl.update(flight.armed, flight.rate_sp_frd_rad_s, flight.throttle_01, q, gyro, touching, dt)
        self._pwm = ctl.pwm_us
        self._att_error_rad = ctl.att_error_rad

        # battery: drained by the thrust actually produced (the lagged actuator state)
        b = self._battery
        if b.enabled:
            act = self._act
            b.step(act[0] + act[1] + act[2] + act[3], dt)
            ctl.set_battery_voltage(b.resting_voltage_v())  # the next tick's voltage compensation reads it

        # rotor thrust = true curve x battery x ground effect; MuJoCo lags it (filterexact) and adds c_tau T
        t0, t1, t2, t3 = rotor_thrusts_N(self._thrust.max_thrust_N, a, self._thrust.expo, b.thrust_scale)
        ctrl = self._ctrl
        fx = fy = fz = tx = ty = tz = 0.0
        if self._ge_active:
            h = z - self._surface_height_m(px, py)
            ge = self._ground
            g = [1.0, 1.0, 1.0, 1.0]
            if h < ge.influence_height_m:
                w, qx, qy, qz = q
                r31, r32, r33 = 2.0 * (qx * qz - w * qy), 2.0 * (qy * qz + w * qx), cos_tilt(qx, qy)
                for i, p in enumerate(self._rotors):
                    g[i] = ge.thrust_gain(h + r31 * p[0] + r32 * p[1] + r33 * p[2])
            (fx, fy, fz), t_body = ge.turbulence(h, dt)
            if t_body[0] or t_body[1] or t_body[2]:
                tx, ty, tz = rotate(q, t_body)
            t0, t1, t2, t3 = t0 * g[0], t1 * g[1], t2 * g[2], t3 * g[3]
        ctrl[0], ctrl[1], ctrl[2], ctrl[3] = t0, t1, t2, t3

        # airframe drag against the air (wind + gusts), plus the turbulence
        air = self._wind_const
        dx, dy, dz = drag_force_enu((vx, vy, vz), self._wind.step(dt) if air is None else air, self._drag_lin,
                                    self._drag_quad)
        xf = self._xfrc
        xf[0] = dx + fx
        xf[1] = dy + fy
        xf[2] = dz + fz
        if tx or ty or tz or self._torque_applied:
            xf[3] = tx
            xf[4] = ty
            xf[5] = tz
            self._torque_applied = bool(tx or ty or tz)

        if (touching or self._glued_z_m is not None) and self._cfg.ground_release_m_s > 0.0:
            self._ground_hold(q, z, touching, dt)

        # arm servo: the target moves towards the command at the servo's speed
        if self._servo_act >= 0 and not self._torque_mode:
            self._servo_target_rad = servo_slew(self._servo_target_rad, self._servo_cmd_rad, self._servo_speed, dt)
            ctrl[self._servo_act] = self._servo_target_rad

        # crash check: the lean's cosine (R33); speed of the CoM
        self._crash.update(flight.armed and flight.throttle_01 > 0.0, touching, cos_tilt(q[1], q[2]),
                           self._att_error_rad, math.sqrt(vx * vx + vy * vy + vz * vz), dt)

    def _ground_hold(self, q: Quat, z: float, touching: bool, dt: float) -> None:
        """ArduCopter SITL's ground contact (``PhysicsConfig.ground_release_m_s``), touching: the vertical thrust in
        excess of the weight is held down (an opposing force on the body, so MuJoCo's contact keeps it resting) and
        integrated into a kept upward velocity instead, never reduced while touching; once that velocity reaches the
        release speed the hold ends and the body leaves the ground with it. Measured on SITL (its dataflash log:
        SIM2 position pinned, velocity rising 0.1 -> 1.25 m/s over 0.9 s, then free at 1.25 m/s)."""
        if self._glued_z_m is not None and not touching and z > self._glued_z_m + 0.005:
            self._glued_z_m, self._v_glued_m_s = None, 0.0  # lifted clear by something else: no longer pinned
            return
        act, ctrl = self._act, self._ctrl
        w, qx, qy, qz = q
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        m = float(self._model.body_subtreemass[self._idx.vehicle_body])
        xf = self._xfrc
        # the larger of the rotors' present thrust and the command they lag towards over this tick
        thrust_N = max(act[0] + act[1] + act[2] + act[3], ctrl[0] + ctrl[1] + ctrl[2] + ctrl[3])
        excess_N = r33 * thrust_N + xf[2] - m * G_M_S2
        if excess_N <= 0.0:
            return  # resting on the ground (the kept velocity stays: SITL zeroes only a downward one)
        if self._glued_z_m is None:
            self._glued_z_m = z
        v = self._v_glued_m_s + excess_N / m * dt
        if v >= self._cfg.ground_release_m_s:
            self._qvel[self._vd + 2] = v  # free: it leaves with the kept velocity
            self._glued_z_m, self._v_glued_m_s = None, 0.0
            return
        self._v_glued_m_s = v
        xf[2] -= excess_N  # held down: the excess goes into the kept velocity instead
        if self._qvel[self._vd + 2] > 0.0:
            self._qvel[self._vd + 2] = 0.0


def hover_inputs(config: PhysicsConfig, throttle_01: float | None = None) -> FlightInputs:
    """Armed, zero rates, throttle at MOT_THST_HOVER (or the given value): for tests and benchmarks."""
    thr = config.motors.mot_thst_hover if throttle_01 is None else throttle_01
    return FlightInputs(armed=True, rate_sp_frd_rad_s=(0.0, 0.0, 0.0), throttle_01=thr)


def with_loads(config: PhysicsConfig, loads: Sequence[LoadConfig]) -> PhysicsConfig:
    """The configuration with these loads in the initial scene."""
    return replace(config, scene=replace(config.scene, loads=tuple(loads)))
