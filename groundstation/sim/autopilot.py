"""The fake vehicle's flight software: an ArduCopter (4.x) emulation on simulated time.

It is the vehicle's side of the MAVLink link. ``ArduCopterSim`` holds the parameter table, the RC
inputs (RC_CHANNELS_OVERRIDE from the GCS), the flight mode, arming and the failsafes, and turns
pilot/GCS input into ``FlightInputs`` (FRD body-rate targets + throttle) and ``ServoInputs``. The
physics (``groundstation.sim.physics``) runs ArduCopter's rate PID, mixer [2.0.1] and motors from
those. No sockets here: ``handle`` takes decoded MAVLink messages, outgoing packets collect in an
outbox that ``groundstation.sim.vehicle`` sends; everything runs on the simulated time passed in.

What follows ArduCopter (names are its parameters, in its units):

* ACRO (``mode_acro.cpp``): sticks ``norm_input_dz`` with RCn_DZ, circular roll/pitch limit, rate =
  ACRO_RP_RATE / ACRO_Y_RATE (deg/s) x ``input_expo(stick, ACRO_*_EXPO)``, ACRO_TRAINER 1 (levelling,
  mixed out by stick) or 2 (levelling + angle limit at ANGLE_MAX via ``sqrt_controller``),
  throttle through ``get_pilot_desired_throttle`` (mid stick = MOT_THST_HOVER or ACRO_THR_MID).
* Angle modes use ``sqrt_controller`` on the attitude error with ATC_ANG_{RLL,PIT,YAW}_P and
  ATC_ACCEL_{R,P,Y}_MAX. The rate-input shaping (acceleration limits) of ``input_rate_bf_roll_pitch_yaw``,
  the rate PIDs and the mixer run in the physics (``RateLoopConfig``), as they run on the flight
  controller below the mode code.
* STABILIZE (lean angle = stick x ANGLE_MAX, angle boost), ALT_HOLD (climb rate = throttle stick
  around mid with THR_DZ, PILOT_SPEED_UP/DN), LAND (descend at LAND_SPEED, level, disarm on
  touchdown), GUIDED_NOGPS (SET_ATTITUDE_TARGET, GUID_OPTIONS bit 3 = thrust, GUID_TIMEOUT).
* Arming: "Arm: Throttle too high", "Arm: Mode not armable", "PreArm: RC not found"; the ACK is
  MAV_RESULT_FAILED as ArduPilot's. Auto-disarm after DISARM_DELAY landed with throttle low.
* Failsafes: RC (no receiver and no new override for RC_FS_TIMEOUT, or overrides older than RC_OVERRIDE_TIME
  and no receiver -> "Radio Failsafe", LAND when FS_THR_ENABLE, disarm if landed), GCS (no heartbeat from
  SYSID_MYGCS for FS_GCS_TIMEOUT -> "GCS Failsafe", LAND when FS_GCS_ENABLE), crash (PhysicsState.crashed ->
  "Crash: Disarming"). A failsafe's LAND holds its altitude LAND_PAUSE_S before descending.
  RTL needs a position estimate the vehicle does not have, so an RTL action lands, as ArduCopter's
  fallback does.

Simplified (documented in docs/simulator.md): the vertical position controller is a PI velocity
loop (PSC_POSZ_P, PSC_VELZ_P, PSC_VELZ_I) instead of ArduPilot's three-stage one; altitude and
attitude are the true state (no EKF, no sensor noise); no battery failsafe; no RC receiver.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from controllers import geometry as geo
from controllers._fastinit import fast_init  # a dataclass utility (no controller math)
from controllers.jit import Kernel, jit_enabled, jitable
from groundstation.sim.disturbances import inverse_thrust_curve
from groundstation.sim.interface import FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.mavlink_fast import MavFramer
from groundstation.sim.rate_loop import sqrt_controller  # AP_Math's, one copy for the sim

GRAVITY_M_S2 = 9.80665
UINT16_MAX = 65535
FORCE_ARM_MAGIC = 21196.0  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips the checks
# SYS_STATUS onboard_control_sensors_{present,enabled,health} as ArduCopter 4.7 SITL sends them on the ground
# before its pre-arm checks pass (read off ../shared/sitl, docs/simulator.md): the geofence (bit 20) present and
# healthy but not enabled (a peer that finds it present and unhealthy reports a fence breach: MAVProxy does), the
# pre-arm check (bit 28) present and enabled, healthy once the checks pass; the RC receiver bit (16) is kept only
# while RC input is live.
SYS_STATUS_PRESENT = 0x5371FC0F
SYS_STATUS_ENABLED = 0x52419C0F
SYS_STATUS_HEALTH = 0x47519C0F
# The parameters (0-based) each COMMAND_LONG/COMMAND_INT reads: a NaN there is refused; elsewhere it means
# "unused / current value" (MAVLink's convention: MAVSDK's land() sends NaN latitude, longitude, altitude, yaw)
_COMMAND_PARAMS_USED: dict[int, tuple[int, ...]] = {
    mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: (0,),
    mavlink2.MAV_CMD_DO_SET_MODE: (0, 1),
    mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: (0, 1),
    mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: (0,),
    mavlink2.MAV_CMD_REQUEST_MESSAGE: (0,),
    mavlink2.MAV_CMD_DO_SET_SERVO: (0, 1),
    mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: (0,),
    mavlink2.MAV_CMD_NAV_LAND: (),
    mavlink2.MAV_CMD_NAV_TAKEOFF: (),
}
# MAVFTP (FILE_TRANSFER_PROTOCOL payload): the fake has no file system; it NAKs every request at once, so that a
# peer falls back to the parameter protocol without waiting for its FTP timeout (MAVProxy: 12 s)
FTP_OPCODE_NAK = 129
FTP_OPEN_OPCODES = frozenset({4, 6, 11})  # OpenFileRO, CreateFile, OpenFileWO
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
LAND_DETECT_S = 1.0  # ArduCopter LAND_DETECTOR_TRIGGER_SEC
# a failsafe's LAND (set_mode_land_with_pause: radio, GCS) holds its altitude this long before descending
# (LAND_WITH_DELAY_MS): SITL, radio failsafe without a receiver, held 1.24 m for ~4 s, then descended
LAND_PAUSE_S = 4.0
# ArduCopter SITL's pre-arm checks pass 22.5 s after boot (measured on ../shared/sitl; before that "PreArm: EKF
# attitude is bad", "Gyros inconsistent", "Accels inconsistent")
PREARM_DELAY_SITL_S = 22.0
PREARM_SETTLING_TEXT = "PreArm: EKF attitude is bad"
THROTTLE_ZERO_HOLD_S = 3.0  # ArduCopter: throttle_zero after 3 s at zero stick
# ArduCopter's ARMING_DELAY_SEC: the motor interlock stays off this long after arming (motors stopped, whatever the
# throttle), every mode but THROW; then the spool (MOT_SPOOL_TIME) to ground idle and up to the throttle
ARMING_DELAY_S = 2.0
ACRO_LEVEL_MAX_ANGLE_CD = 3000.0
ACRO_LEVEL_MAX_OVERSHOOT_CD = 1000.0
N_RC = 8
STATUSTEXT_LEN = 50


class Mode(IntEnum):
    """ArduCopter's custom_mode numbers (HEARTBEAT.custom_mode)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21


SUPPORTED_MODES = frozenset({Mode.STABILIZE, Mode.ACRO, Mode.ALT_HOLD, Mode.GUIDED_NOGPS, Mode.LAND})
ARMABLE_MODES = frozenset({Mode.STABILIZE, Mode.ACRO, Mode.ALT_HOLD, Mode.GUIDED_NOGPS})
MANUAL_THROTTLE_MODES = frozenset({Mode.STABILIZE, Mode.ACRO})
THST_HOVER_TC_S = 10.0  # AP_MOTORS_THST_HOVER_TC
HOVER_LEARN_LEVEL_RAD = math.radians(5.0)  # Copter::update_throttle_hover: roll and pitch within 5 deg
_RC_MEMO_MAX = 4096  # _refresh_rc's decoded PWM values kept (all channels) before they are dropped
# the members as plain module names for the per-pass comparisons: ``Mode.ACRO`` is a ~0.25 us lookup through the
# enum's metaclass in CPython 3.11, the global ~0.01 us (the same objects)
_ACRO, _STABILIZE, _ALT_HOLD, _LAND, _GUIDED_NOGPS = Mode.ACRO, Mode.STABILIZE, Mode.ALT_HOLD, Mode.LAND, \
    Mode.GUIDED_NOGPS


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------

P_INT8 = mavlink2.MAV_PARAM_TYPE_INT8
P_INT16 = mavlink2.MAV_PARAM_TYPE_INT16
P_INT32 = mavlink2.MAV_PARAM_TYPE_INT32
P_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True, slots=True)
class ParamDef:
    name: str
    default: float
    lo: float
    hi: float
    mav_type: int = P_REAL32  # ArduPilot's storage type; the value always travels as a float


def _rc_defs() -> list[ParamDef]:
    out: list[ParamDef] = []
    for ch in range(1, N_RC + 1):
        dz = {1: 20.0, 2: 20.0, 3: 30.0, 4: 20.0}.get(ch, 0.0)  # Copter's set_default_dead_zone
        out += [ParamDef(f"RC{ch}_MIN", 1000, 800, 2200, P_INT16), ParamDef(f"RC{ch}_MAX", 2000, 800, 2200, P_INT16),
                ParamDef(f"RC{ch}_TRIM", 1500, 800, 2200, P_INT16), ParamDef(f"RC{ch}_DZ", dz, 0, 200, P_INT16)]
    return out


PARAM_DEFS: tuple[ParamDef, ...] = tuple([
    ParamDef("SYSID_THISMAV", 1, 1, 255, P_INT16),
    ParamDef("SYSID_MYGCS", 255, 1, 255, P_INT16),
    ParamDef("ACRO_RP_RATE", 360.0, 1.0, 1080.0),  # deg/s at full stick
    ParamDef("ACRO_Y_RATE", 202.5, 1.0, 1080.0),
    ParamDef("ACRO_RP_EXPO", 0.3, -0.5, 0.95),
    ParamDef("ACRO_Y_EXPO", 0.0, -0.5, 0.95),
    ParamDef("ACRO_TRAINER", 2, 0, 2, P_INT8),  # 0 off, 1 levelling, 2 levelling + limited
    ParamDef("ACRO_BAL_ROLL", 1.0, 0.0, 3.0),
    ParamDef("ACRO_BAL_PITCH", 1.0, 0.0, 3.0),
    ParamDef("ACRO_THR_MID", 0.0, 0.0, 1.0),
    ParamDef("ANGLE_MAX", 3000, 1000, 8000, P_INT16),  # centidegrees
    ParamDef("PILOT_Y_RATE", 202.5, 1.0, 500.0),
    ParamDef("PILOT_Y_EXPO", 0.0, -0.5, 1.0),
    ParamDef("PILOT_SPEED_UP", 250, 50, 500, P_INT16),  # cm/s
    ParamDef("PILOT_SPEED_DN", 0, 0, 500, P_INT16),  # cm/s, 0: PILOT_SPEED_UP
    ParamDef("PILOT_ACCEL_Z", 250, 50, 500, P_INT16),  # cm/s/s
    ParamDef("THR_DZ", 100, 0, 300, P_INT16),  # of 1000
    ParamDef("LAND_SPEED", 50, 30, 200, P_INT16),  # cm/s
    ParamDef("RC_OVERRIDE_TIME", 3.0, -1.0, 120.0),  # s; 0 disables overrides, -1 never times out
    # s: ArduCopter's radio failsafe when no new RC frame (override or receiver) came for this long (Copter::read_radio)
    ParamDef("RC_FS_TIMEOUT", 1.0, 0.1, 10.0),
    ParamDef("MOT_THST_HOVER", 0.35, 0.125, 0.6875),
    ParamDef("MOT_HOVER_LEARN", 2, 0, 2, P_INT8),  # 0 off, 1 learn, 2 learn and save (the table is the EEPROM)
    ParamDef("MOT_THST_EXPO", 0.65, -1.0, 1.0),
    ParamDef("MOT_SPIN_ARM", 0.10, 0.0, 0.2),
    ParamDef("MOT_SPOOL_TIME", 0.5, 0.05, 2.0),
    ParamDef("MOT_SPIN_MIN", 0.15, 0.0, 0.3),
    ParamDef("MOT_PWM_MIN", 1000, 0, 2000, P_INT16),
    ParamDef("MOT_PWM_MAX", 2000, 0, 2000, P_INT16),
    # the thrust's battery-voltage compensation (ArduCopter's default 0: off); the vehicle's param file (boot_params)
    # carries what its physics flies (MotorConfig: SITL's copter.parm 12.8 / 9.6)
    ParamDef("MOT_BAT_VOLT_MAX", 0.0, 0.0, 60.0),
    ParamDef("MOT_BAT_VOLT_MIN", 0.0, 0.0, 60.0),
    ParamDef("FS_THR_ENABLE", 1, 0, 7, P_INT8),
    ParamDef("FS_THR_VALUE", 975, 910, 1100, P_INT16),
    ParamDef("FS_GCS_ENABLE", 0, 0, 7, P_INT8),
    ParamDef("FS_GCS_TIMEOUT", 5.0, 0.1, 120.0),  # ArduCopter documents 2..120 but takes less (SITL: 0.5 works)
    ParamDef("EK3_GYRO_P_NSE", 0.015, 0.0001, 0.1),  # read and set by the preflight; the fake has no EKF (no effect)
    ParamDef("EK3_NOAID_M_NSE", 10.0, 0.5, 50.0),  # the same
    ParamDef("FS_CRASH_CHECK", 1, 0, 2, P_INT8),
    ParamDef("DISARM_DELAY", 10, 0, 127, P_INT8),
    ParamDef("ARMING_CHECK", 1, 0, 1048575, P_INT32),
    ParamDef("ATC_ANG_RLL_P", 4.5, 0.0, 12.0),
    ParamDef("ATC_ANG_PIT_P", 4.5, 0.0, 12.0),
    ParamDef("ATC_ANG_YAW_P", 4.5, 0.0, 12.0),
    ParamDef("ATC_ACCEL_R_MAX", 110000.0, 0.0, 180000.0),  # cd/s/s, 0 disables shaping
    ParamDef("ATC_ACCEL_P_MAX", 110000.0, 0.0, 180000.0),
    ParamDef("ATC_ACCEL_Y_MAX", 27000.0, 0.0, 72000.0),
    ParamDef("ATC_ANGLE_BOOST", 1, 0, 1, P_INT8),
    ParamDef("PSC_POSZ_P", 1.0, 0.0, 3.0),
    ParamDef("PSC_VELZ_P", 5.0, 0.0, 10.0),
    ParamDef("PSC_VELZ_I", 1.0, 0.0, 10.0),
    ParamDef("GUID_OPTIONS", 8, 0, 255, P_INT32),  # bit 3: SET_ATTITUDE_TARGET thrust is thrust
    ParamDef("GUID_TIMEOUT", 3.0, 0.1, 5.0),
    # SITL's own: 0 (its default) a receiver is present with its sticks at rest (throttle low), so overrides that
    # stop (RC_OVERRIDE_TIME) hand the channels back to it; 1 no receiver (the usual indoor lab): the channels then
    # have no signal and the radio failsafe acts
    ParamDef("SIM_RC_FAIL", 0, 0, 1, P_INT8),
    # the fake's own: 1 = ArduCopter's motor start after arming (the 2 s arming delay, MOT_SPOOL_TIME), as SITL and a
    # real ArduCopter do it (``ArduCopterSim._spool_gate``, tests/test_sim_liftoff.py); 0 (default, the fake's
    # behaviour before): the motors follow the throttle at once
    ParamDef("SIM_TKOFF_SPOOL", 0, 0, 1, P_INT8),
    ParamDef("SERVO6_FUNCTION", 56, 0, 200, P_INT16),  # RCIN6 passthrough: arm joint
    ParamDef("SERVO7_FUNCTION", 57, 0, 200, P_INT16),  # RCIN7 passthrough: gripper
    # output limits (ArduPilot's SERVOn_MIN/MAX, defaults 1100/1900 us); the vehicle's param file (boot_params)
    # sets them to the fitted servo's and gripper's PWM range
    ParamDef("SERVO6_MIN", 1100, 500, 2200, P_INT16), ParamDef("SERVO6_MAX", 1900, 800, 2200, P_INT16),
    ParamDef("SERVO7_MIN", 1100, 500, 2200, P_INT16), ParamDef("SERVO7_MAX", 1900, 800, 2200, P_INT16),
    *_rc_defs(),
    # ArduCopter's failsafe options, default 16 (bit 4: continue in pilot modes on GCS failsafe): stored and read by
    # the station's preflight; the fake's failsafes do not act on it. Without it, the preflight's read waited its
    # whole timeout (3 s wall: 30 s of lockstep time) for a parameter every ArduCopter has
    ParamDef("FS_OPTIONS", 16, 0, 65535, P_INT32),
])
_DEF_BY_NAME = {d.name: d for d in PARAM_DEFS}


@dataclass(frozen=True, slots=True)
class RcCal:
    min_us: int
    max_us: int
    trim_us: int
    dz_us: int


@dataclass(frozen=True, slots=True)
class ServoRange:
    """SERVOn_MIN/MAX: the PWM an output is constrained to, in us."""

    min_us: int
    max_us: int

    def constrain(self, pwm_us: int) -> int:
        return self.min_us if pwm_us < self.min_us else self.max_us if pwm_us > self.max_us else pwm_us


@dataclass(frozen=True, slots=True)
class CopterParams:
    """Typed view of the parameter table (rebuilt on every PARAM_SET). ArduPilot units kept."""

    sysid: int
    gcs_sysid: int
    acro_rp_rate_dps: float
    acro_y_rate_dps: float
    acro_rp_expo: float
    acro_y_expo: float
    acro_trainer: int
    acro_bal_roll: float
    acro_bal_pitch: float
    acro_thr_mid: float
    angle_max_cd: float
    pilot_y_rate_dps: float
    pilot_y_expo: float
    pilot_speed_up_cm_s: float
    pilot_speed_dn_cm_s: float
    pilot_accel_z_cm_s2: float
    thr_dz: float
    land_speed_cm_s: float
    rc_override_time_s: float
    rc_fs_timeout_s: float
    mot_thst_hover: float
    mot_hover_learn: int
    mot_spool_time_s: float
    spool_gate: bool
    fs_thr_enable: int
    fs_gcs_enable: int
    fs_gcs_timeout_s: float
    fs_crash_check: int
    disarm_delay_s: float
    arming_check: int
    ang_p_rpy: tuple[float, float, float]
    accel_max_rpy_cdss: tuple[float, float, float]
    angle_boost: bool
    posz_p: float
    velz_p: float
    velz_i: float
    guid_options: int
    guid_timeout_s: float
    rc: tuple[RcCal, ...]  # RC1..RC8
    receiver_rc: tuple[int, ...] | None  # a receiver's channels at rest (SIM_RC_FAIL 0), us; None: no receiver
    servo6_range: ServoRange  # the arm joint's output
    servo7_range: ServoRange  # the gripper's output

    @staticmethod
    def from_values(v: dict[str, float]) -> CopterParams:
        rc = tuple(RcCal(int(v[f"RC{c}_MIN"]), int(v[f"RC{c}_MAX"]), int(v[f"RC{c}_TRIM"]), int(v[f"RC{c}_DZ"]))
                   for c in range(1, N_RC + 1))
        return CopterParams(
            sysid=int(v["SYSID_THISMAV"]), gcs_sysid=int(v["SYSID_MYGCS"]),
            acro_rp_rate_dps=v["ACRO_RP_RATE"], acro_y_rate_dps=v["ACRO_Y_RATE"],
            acro_rp_expo=v["ACRO_RP_EXPO"], acro_y_expo=v["ACRO_Y_EXPO"], acro_trainer=int(v["ACRO_TRAINER"]),
            acro_bal_roll=v["ACRO_BAL_ROLL"], acro_bal_pitch=v["ACRO_BAL_PITCH"], acro_thr_mid=v["ACRO_THR_MID"],
            angle_max_cd=v["ANGLE_MAX"], pilot_y_rate_dps=v["PILOT_Y_RATE"], pilot_y_expo=v["PILOT_Y_EXPO"],
            pilot_speed_up_cm_s=v["PILOT_SPEED_UP"],
            pilot_speed_dn_cm_s=v["PILOT_SPEED_DN"] if v["PILOT_SPEED_DN"] > 0 else v["PILOT_SPEED_UP"],
            pilot_accel_z_cm_s2=v["PILOT_ACCEL_Z"],
            thr_dz=v["THR_DZ"], land_speed_cm_s=v["LAND_SPEED"], rc_override_time_s=v["RC_OVERRIDE_TIME"],
            rc_fs_timeout_s=v["RC_FS_TIMEOUT"], mot_thst_hover=v["MOT_THST_HOVER"],
            mot_hover_learn=int(v["MOT_HOVER_LEARN"]),
            mot_spool_time_s=v["MOT_SPOOL_TIME"], spool_gate=int(v["SIM_TKOFF_SPOOL"]) != 0,
            fs_thr_enable=int(v["FS_THR_ENABLE"]),
            fs_gcs_enable=int(v["FS_GCS_ENABLE"]), fs_gcs_timeout_s=v["FS_GCS_TIMEOUT"],
            fs_crash_check=int(v["FS_CRASH_CHECK"]), disarm_delay_s=v["DISARM_DELAY"],
            arming_check=int(v["ARMING_CHECK"]),
            ang_p_rpy=(v["ATC_ANG_RLL_P"], v["ATC_ANG_PIT_P"], v["ATC_ANG_YAW_P"]),
            accel_max_rpy_cdss=(v["ATC_ACCEL_R_MAX"], v["ATC_ACCEL_P_MAX"], v["ATC_ACCEL_Y_MAX"]),
            angle_boost=bool(v["ATC_ANGLE_BOOST"]), posz_p=v["PSC_POSZ_P"], velz_p=v["PSC_VELZ_P"],
            velz_i=v["PSC_VELZ_I"], guid_options=int(v["GUID_OPTIONS"]), guid_timeout_s=v["GUID_TIMEOUT"], rc=rc,
            receiver_rc=(tuple(rc[2].min_us if c == 2 else 1500 for c in range(N_RC))
                         if int(v["SIM_RC_FAIL"]) == 0 else None),
            servo6_range=ServoRange(int(v["SERVO6_MIN"]), int(v["SERVO6_MAX"])),
            servo7_range=ServoRange(int(v["SERVO7_MIN"]), int(v["SERVO7_MAX"])),
        )


class ParamError(ValueError):
    """A parameter name or value the table refuses (unknown, non-finite, out of range)."""


class ParamTable:
    """ArduPilot-style parameter store: ordered definitions, float values, typed snapshot."""

    def __init__(self, overrides: Iterable[tuple[str, float]] = ()) -> None:
        self._values = {d.name: float(d.default) for d in PARAM_DEFS}
        for name, value in overrides:
            self.set(name, value)
        self.view = CopterParams.from_values(self._values)

    def __len__(self) -> int:
        return len(PARAM_DEFS)

    def index(self, name: str) -> int:
        for i, d in enumerate(PARAM_DEFS):
            if d.name == name:
                return i
        raise ParamError(f"unknown parameter {name!r}")

    def get(self, name: str) -> float:
        if name not in self._values:
            raise ParamError(f"unknown parameter {name!r}")
        return self._values[name]

    def set(self, name: str, value: float) -> float:
        d = _DEF_BY_NAME.get(name)
        if d is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"{name}: non-finite value {value!r}")
        if d.mav_type != P_REAL32:
            value = float(round(value))
        if not d.lo <= value <= d.hi:
            raise ParamError(f"{name}: {value:g} outside [{d.lo:g}, {d.hi:g}]")
        self._values[name] = float(value)
        self.view = CopterParams.from_values(self._values)
        return self._values[name]


# ---------------------------------------------------------------------------------------------
# ArduPilot helper maths (AP_Math / RC_Channel), plain floats for speed
# ---------------------------------------------------------------------------------------------


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@jitable
def input_expo(x: float, expo: float) -> float:
    """ArduPilot ``input_expo``: (1 − e)·x / (1 − e·|x|), identity for e >= 0.95; full stick stays 1."""
    x = -1.0 if x < -1.0 else 1.0 if x > 1.0 else x  # _clamp, inlined (per-frame hot path)
    if expo < 0.95:
        return (1.0 - expo) * x / (1.0 - expo * abs(x))
    return x


def norm_input_dz(pwm_us: int, cal: RcCal) -> float:
    """``RC_Channel::norm_input_dz``: stick in [−1, 1] around trim with a dead zone."""
    dz_min = cal.trim_us - cal.dz_us
    dz_max = cal.trim_us + cal.dz_us
    if pwm_us < dz_min and dz_min > cal.min_us:
        r = (pwm_us - dz_min) / (dz_min - cal.min_us)
    elif pwm_us > dz_max and cal.max_us > dz_max:
        r = (pwm_us - dz_max) / (cal.max_us - dz_max)
    else:
        r = 0.0
    return -1.0 if r < -1.0 else 1.0 if r > 1.0 else r  # _clamp, inlined


def throttle_control_in(pwm_us: int, cal: RcCal) -> float:
    """``RC_Channel::pwm_to_range_dz`` for the throttle: 0..1000 above RC3_MIN + RC3_DZ (integer maths)."""
    lo, hi = cal.min_us, cal.max_us
    r_in = int(lo if pwm_us < lo else hi if pwm_us > hi else pwm_us)  # _clamp, inlined
    low = cal.min_us + cal.dz_us
    if r_in > low and cal.max_us > low:
        return float((1000 * (r_in - low)) // (cal.max_us - low))
    return 0.0


def pilot_desired_throttle(control_in: float, thr_mid: float) -> float:
    """``Mode::get_pilot_desired_throttle``: stick 0..1000 -> throttle 0..1 with mid stick = thr_mid."""
    mid = 500.0
    c = 0.0 if control_in < 0.0 else 1000.0 if control_in > 1000.0 else control_in  # _clamp, inlined
    t_in = c * 0.5 / mid if c < mid else 0.5 + (c - mid) * 0.5 / (1000.0 - mid)
    e = -(thr_mid - 0.5) / 0.375
    expo = -0.5 if e < -0.5 else 1.0 if e > 1.0 else e
    return t_in * (1.0 - expo) + expo * t_in * t_in * t_in


AcroConstants = tuple[float, float, float, float, float]


def acro_constants(acro_rp_rate_dps: float, acro_y_rate_dps: float, acro_rp_expo: float, acro_y_expo: float,
                   thr_mid: float) -> AcroConstants:
    """``acro_output``'s constants from the parameters (ACRO_THR_MID, or MOT_THST_HOVER where it is 0: ``thr_mid``):
    full-stick roll/pitch and yaw rates (centidegrees/s), ACRO_RP_EXPO, ACRO_Y_EXPO, and the throttle curve's expo
    of ``get_pilot_desired_throttle`` for that mid stick."""
    e = -(thr_mid - 0.5) / 0.375
    expo = -0.5 if e < -0.5 else 1.0 if e > 1.0 else e
    return (float(acro_rp_rate_dps) * 100.0, float(acro_y_rate_dps) * 100.0, float(acro_rp_expo),
            float(acro_y_expo), float(expo))


@jitable
def acro_output(k: AcroConstants, r_in: float, p_in: float, y_in: float, thr_in: float,
                rp_norm: float) -> tuple[float, float, float, float]:
    """ACRO with ACRO_TRAINER 0 (what a GCS flying rates sets): (roll, pitch, yaw rate FRD rad/s, throttle 0..1) for
    the sticks in [-1, 1], the throttle stick ``thr_in`` (0..1000) and ``rp_norm`` = ``math.hypot(r_in, p_in)``
    (CPython's, passed in: a C library's ``hypot`` need not round as CPython's does).

    ``ModeAcro::get_pilot_desired_angle_rates`` (the circular roll/pitch limit, ACRO_RP_RATE / ACRO_Y_RATE x
    ``input_expo``) and ``get_pilot_desired_throttle`` (``pilot_desired_throttle``) on ``acro_constants``. One
    function: numba compiles it where it is installed (``ArduCopterSim.compiled_acro``; ``GS_SIM_NO_JIT``), CPython
    runs it where not."""
    if rp_norm > 1.0:
        r_in, p_in = r_in / rp_norm, p_in / rp_norm
    rp = k[0]
    cd_to_rad = math.pi / 18000.0
    er = input_expo(r_in, k[2])
    ep = input_expo(p_in, k[2])
    ey = input_expo(y_in, k[3])
    c = 0.0 if thr_in < 0.0 else 1000.0 if thr_in > 1000.0 else thr_in
    t_in = c * 0.5 / 500.0 if c < 500.0 else 0.5 + (c - 500.0) * 0.5 / 500.0
    expo = k[4]
    thr = t_in * (1.0 - expo) + expo * t_in * t_in * t_in
    return (rp * er * cd_to_rad, rp * ep * cd_to_rad, k[1] * ey * cd_to_rad, thr)


def _acro_signature(nt: Any) -> tuple[Any, ...]:
    f = nt.float64
    return (nt.UniTuple(f, 5), f, f, f, f, f)


ACRO_KERNEL = Kernel(acro_output, _acro_signature, env="GS_SIM_NO_JIT")


def euler_ned_from_q_enu_flu(q_wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of body FRD in world NED, as ArduPilot reports them, from q (FLU -> ENU).

    R_ned_frd = T R_enu_flu D with T = ENU->NED, D = FLU->FRD (docs/conventions.md); ZYX Euler [C.0.5-7].
    """
    return geo.euler_zyx_from_R(geo.R_ned_frd_from_R_enu_flu(geo.R_from_unit_quat_wxyz(q_wxyz)))


def _memo_decode(memo: dict[int, float], pwm_us: int, decode: Any, cal: Any) -> float:
    """``memo[pwm_us]``, decoded by ``decode(pwm_us, cal)`` and kept on a miss (0 us, released: 0.0)."""
    v = memo.get(pwm_us)
    if v is None:
        v = memo[pwm_us] = 0.0 if pwm_us == 0 else decode(pwm_us, cal)
    return v


# ---------------------------------------------------------------------------------------------
# Telemetry streams
# ---------------------------------------------------------------------------------------------

STREAM_DEFAULT_HZ: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    mavlink2.MAVLINK_MSG_ID_RC_CHANNELS: 4.0,
    mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 4.0,
    # what MAVSDK's telemetry (in_air, landed_state, position) and MAVProxy's HUD read; ArduCopter streams them
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mavlink2.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}
# the origin the fake reports GLOBAL_POSITION_INT from (ENU metres on a local tangent plane): SITL's test home
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 59.35, 18.07, 20.0
_EARTH_RADIUS_M = 6378137.0
MIN_INTERVAL_S = 0.001
# the streamed telemetry framed without pymavlink's message objects (the same bytes: tests/test_sim_mavlink_fast.py)
_FRAMERS: dict[int, MavFramer] = {cls.id: MavFramer(cls) for cls in (
    mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_rc_channels_message, mavlink2.MAVLink_servo_output_raw_message)}


@dataclass(slots=True)
class _Stream:
    interval_s: float  # 0: off
    next_due_s: float = 0.0


@dataclass(slots=True)
class AutopilotCounters:
    ignored: int = 0  # wrong target, not from the GCS, unsupported
    commands: int = 0


class _Outbox:
    """File-like sink for pymavlink's ``MAVLink.send``."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))


@dataclass(slots=True)
class _GuidedTarget:
    t_s: float
    q_ned_frd: tuple[float, float, float, float] | None  # attitude target (None: rates)
    rates_frd_rad_s: tuple[float, float, float]
    thrust_01: float | None  # None: climb-rate interpretation
    climb_m_s: float = 0.0


@dataclass(slots=True)
class _Timers:
    last_override_s: float = -math.inf
    land_pause_until_s: float = -math.inf  # a failsafe's LAND holds its altitude until then
    overrides_seen: bool = False
    rc_failsafe: bool = False
    last_gcs_hb_s: float = -math.inf
    gcs_seen: bool = False
    gcs_failsafe: bool = False
    last_nonzero_thr_s: float = 0.0
    landed_since_s: float | None = None
    disarm_low_since_s: float | None = None
    # ArduCopter's ap.land_complete: set while disarmed and by the land detector; cleared once the throttle output
    # exceeds the non-takeoff throttle (MOT_THST_HOVER / 2). A GCS disarm without force needs it.
    land_complete: bool = True
    # the motor start after arming (``ArduCopterSim._spool_gate``): arming time; the spool-up ramp's start (None:
    # not begun); spooling: the gate still limits the output (False once the ramp reached the throttle)
    armed_s: float = 0.0
    ramp_t0_s: float | None = None
    spooling: bool = False


@dataclass(slots=True)
class _CtrlState:
    yaw_tgt: float = 0.0  # NED yaw target of angle modes, rad
    z_tgt_m: float = 0.0
    vz_tgt_m_s: float = 0.0  # ALT_HOLD's climb-rate target, shaped by PILOT_ACCEL_Z
    velz_i: float = 0.0  # m/s/s
    last_t_s: float | None = None


@fast_init
@dataclass(frozen=True, slots=True)
class PassFlags:
    """What a pass in STABILIZE/ACRO reads of the physics state (``ArduCopterSim.update_from_flags``)."""

    t_s: float
    crashed: bool
    on_ground: bool


class ArduCopterSim:
    """ArduCopter's MAVLink behaviour and flight modes on simulated time (see module docstring).

    Call ``update(state)`` at the loop rate with the latest physics state, ``handle(msg)`` for each
    decoded message (in arrival order), read ``flight``/``servo`` for the physics, and send the
    packets returned by ``drain()``.
    """

    # ATTITUDE, RC_CHANNELS and SERVO_OUTPUT_RAW framed by ``MavFramer`` (no message object) on an unsigned link;
    # False: all through pymavlink. The same bytes either way (tests/test_sim_fast_paths.py)
    fast_telemetry = True
    # ACRO without the trainer (acro_output) compiled where numba is; False: CPython runs it. The same outputs
    # (tests/test_sim_rc_decode.py, tests/test_sim_fast_paths.py)
    compiled_acro = jit_enabled("GS_SIM_NO_JIT")

    def __init__(self, params: Iterable[tuple[str, float]] = (), compid: int = 1,
                 motor_max_thrust_N: float = 8.0, gcs_timesync_is_ack: bool = False,
                 prearm_delay_s: float = 0.0) -> None:
        if not (math.isfinite(prearm_delay_s) and prearm_delay_s >= 0.0):
            raise ValueError(f"prearm_delay_s must be finite and >= 0, got {prearm_delay_s!r}")
        self._prearm_delay_s = prearm_delay_s
        self.params = ParamTable(params)
        self.compid = compid
        self._motor_max_thrust_N = motor_max_thrust_N
        # lockstep: the GCS's TIMESYNC requests are lockstep acks (consumed by the vehicle loop), not answered
        self._gcs_timesync_is_ack = gcs_timesync_is_ack
        self._out = _Outbox()
        self._mav = mavlink2.MAVLink(self._out, srcSystem=self.params.view.sysid, srcComponent=compid)
        self.mode = Mode.STABILIZE
        self.armed = False
        self.counters = AutopilotCounters()
        self.flight = FlightInputs()
        self.servo = ServoInputs()
        # _refresh_rc: per parameter view, the decoded roll, pitch, yaw stick and throttle by PWM value
        self._rc_memo: tuple[Any, dict[int, float], dict[int, float], dict[int, float], dict[int, float]] = (
            None, {}, {}, {}, {})
        self._servo_key: tuple[Any, ...] = ()  # _servo_outputs: its inputs and servo object after its last call
        self._acro_k: tuple[Any, Any] = (None, None)  # _run_acro: the parameter view and its acro_constants
        # compiled (or loaded from numba's cache) now, not at the first ACRO pass of a flight
        self._acro_compiled = ACRO_KERNEL.entry() if self.compiled_acro else acro_output
        self._rc = [0] * N_RC  # override values in us, 0 = released / none
        self._servo_pwm = [0] * 16  # last DO_SET_SERVO per output (0: none)
        self._t = _Timers()
        self._c = _CtrlState()
        self._guided: _GuidedTarget | None = None
        self._state: PhysicsState | None = None
        self._state_stale = False  # passes were skipped since _state (skip_silent_pass): fetch it when needed
        # where skip_silent_pass's caller gets the state now (the vehicle: its physics' state); None: never skip
        self.state_source: Callable[[], PhysicsState] | None = None
        self._next_stream_due_s = 0.0
        self._rc_live = False
        self._sticks = (0.0, 0.0, 0.0)
        self._thr_in = 0.0
        self._rc_key: tuple[object, ...] | None = None  # inputs of the last _refresh_rc
        self._changed_flag = False  # an input that changes the outputs arrived since take_inputs_changed()
        self._dirty = True  # _changed was set since the last full main-loop pass (see _steady_pass)
        self._hover_learned: float | None = None  # MOT_HOVER_LEARN's value (the parameter holds it to 1e-4)
        self._steady_key: tuple[object, ...] | None = None  # the RC key of the last full pass
        self._now_s = 0.0
        self._euler_q: tuple[float, float, float, float] | None = None  # the attitude _euler_v was computed from
        self._euler_v = (0.0, 0.0, 0.0)
        self._streams = {mid: _Stream(1.0 / hz if hz > 0 else 0.0) for mid, hz in STREAM_DEFAULT_HZ.items()}
        self._handlers: dict[str, Callable[[Any], None]] = {
            "HEARTBEAT": self._on_heartbeat, "RC_CHANNELS_OVERRIDE": self._on_rc_override,
            "COMMAND_LONG": self._on_command, "COMMAND_INT": self._on_command, "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_list, "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set, "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "TIMESYNC": self._on_timesync, "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }
        # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN accepted: the vehicle (which owns the physics) reboots us after the ACK
        self.reboot_requested = False
        self._boot_s = 0.0  # simulated time of the last boot (time_boot_ms counts from it)
        self._refresh_rc()  # a receiver's channels (SIM_RC_FAIL 0) are there from boot

    # ----------------------------------------------------------------------------- public API
    @property
    def gcs_sysid(self) -> int:
        return self.params.view.gcs_sysid

    @property
    def sysid(self) -> int:
        return self.params.view.sysid

    @property
    def _changed(self) -> bool:
        return self._changed_flag

    @_changed.setter
    def _changed(self, v: bool) -> None:
        # every site that changes what update() outputs sets _changed: it also forces the next pass to be full
        self._changed_flag = v
        if v:
            self._dirty = True

    def take_inputs_changed(self) -> bool:
        """True (once) if a message since the last call changed what ``update`` would output."""
        c = self._changed_flag
        self._changed_flag = False  # the ``_changed`` setter with False (it leaves _dirty alone)
        return c

    def drain(self) -> list[bytes]:
        """Packets to send (in order) since the last call."""
        out, self._out.packets = self._out.packets, []
        return out

    def rc_pwm_us(self) -> tuple[int, ...]:
        """RC1..RC8 as the autopilot sees them (0: no signal)."""
        return tuple(self._rc)

    def handle(self, msg: Any) -> None:
        """One decoded MAVLink message, applied at the current simulated time."""
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            self.counters.ignored += 1
            return
        handler(msg)

    def update(self, state: PhysicsState) -> None:
        """One pass of the main loop at ``state.t_s``: failsafes, mode, outputs, due telemetry.

        Idempotent at an unchanged time (dt = 0 integrates nothing), so the vehicle may call it again
        right after applying commands so that they act from this instant.
        """
        self._state = state
        self._state_stale = False
        self._pass(state)

    def update_from_flags(self, t_s: float, crashed: bool, on_ground: bool) -> bool:
        """``update`` at ``t_s`` without a ``PhysicsState``, in STABILIZE and ACRO when no telemetry is due.

        Their pass reads only the time and the crashed/on-ground flags of the state (the attitude and the
        vertical speed are fetched from ``state_source`` if a branch needs them). Returns False (nothing done)
        where that does not hold: run ``update``. The same outputs and packets as ``update``
        (tests/test_sim_fast_paths.py).
        """
        return self.pass_from_flags(t_s, crashed, on_ground, False) == 2

    def _acro_flags_pass(self, t: float) -> bool:
        """``_pass(PassFlags(t, False, False))`` in armed ACRO, airborne, uncrashed, no telemetry due, with the calls
        that then decide nothing left out (``_check_failsafes`` finding none due, ``_run_mode``'s dispatch,
        ``_land_and_disarm_checks`` off the ground, ``_send_due_streams`` with nothing due): the same state changes
        in the same order. False, with nothing changed that ``_pass`` would not set the same way (the clock and the
        idempotent RC refresh), where a failsafe is due: the caller runs ``_pass`` (tests/test_sim_fast_paths.py,
        tests/test_sim_autopilot_steady.py fly both against each other). False at once while the motors spool up
        after arming (``_spool_gate`` runs in the full pass)."""
        if self._t.spooling:
            return False
        self._now_s = t
        self._refresh_rc()
        pv, tm = self.params.view, self._t
        if not self._dirty and self._steady_at(t, pv, tm):  # _steady_pass (_steady_ok(False, False))
            self._c.last_t_s = t
            tm.last_nonzero_thr_s = t
            tm.landed_since_s = None
            tm.disarm_low_since_s = None
            return True
        if self._radio_lost(t, pv, tm) or (
                tm.gcs_seen and not tm.gcs_failsafe and pv.fs_gcs_enable != 0
                and t - tm.last_gcs_hb_s >= pv.fs_gcs_timeout_s):
            return False  # _check_failsafes acts: the full pass
        self._c.last_t_s = t  # (ACRO's pass does not use dt)
        self._steady_key = self._rc_key  # _steady_pass: a full pass records its RC key
        self._dirty = False
        self._run_acro(0.0)
        tm.landed_since_s = None  # _land_and_disarm_checks, armed and off the ground
        tm.disarm_low_since_s = None
        self._servo_outputs()
        return True

    def _full_state(self, st: PhysicsState | PassFlags) -> PhysicsState:
        if isinstance(st, PhysicsState):
            return st
        full = self._current_state()
        assert full is not None  # a PassFlags pass has a state_source
        return full

    def _pass(self, state: PhysicsState | PassFlags) -> None:
        self._now_s = t = state.t_s
        c = self._c
        last = c.last_t_s
        dt = 0.0 if last is None else max(0.0, t - last)
        c.last_t_s = t
        self._refresh_rc()
        if self._steady_pass(state):
            self._send_due_streams(t)
            return
        self._check_failsafes(state)
        self._run_mode(state, dt)
        self._land_and_disarm_checks(state)
        self._servo_outputs()
        self._send_due_streams(t)

    def _servo_outputs(self) -> None:
        """_servo_out(6) and _servo_out(7), inlined: the last DO_SET_SERVO, else RC6/RC7 (0: no signal) constrained.

        The same inputs (those four values, the parameter view) and the same ``servo`` object as after the last call
        give the same outputs: nothing to do."""
        sp, rc = self._servo_pwm, self._rc
        arm_us, grip_us = sp[5], sp[6]
        key = (arm_us, grip_us, rc[5], rc[6], self.params.view, self.servo)
        if key == self._servo_key:
            return
        if not arm_us and rc[5]:
            lo, hi = self.params.view.servo6_range.min_us, self.params.view.servo6_range.max_us
            v = rc[5]
            arm_us = lo if v < lo else hi if v > hi else v
        if not grip_us and rc[6]:
            lo, hi = self.params.view.servo7_range.min_us, self.params.view.servo7_range.max_us
            v = rc[6]
            grip_us = lo if v < lo else hi if v > hi else v
        if arm_us != self.servo.arm_pwm_us or grip_us != self.servo.gripper_pwm_us:  # a new value object only on change
            self.servo = ServoInputs(arm_pwm_us=arm_us, gripper_pwm_us=grip_us, arm_torque_Nm=self.servo.arm_torque_Nm)
        self._servo_key = (*key[:5], self.servo)

    def skip_silent_pass(self, t_s: float, crashed: bool, on_ground: bool) -> bool:
        """The pass at ``t_s`` without a ``PhysicsState``, when it would be a steady pass that sends nothing.

        ``crashed``/``on_ground``: the state's flags at ``t_s`` (all a steady pass reads of it). Returns True after
        doing exactly what ``update`` would do in that pass (the clock, the throttle-up time and land-detector
        timers of ``_steady_pass``); the state is then fetched from ``state_source`` when next needed (a message
        handler, an attitude). False: nothing changed, run ``update``. Identical outputs and packets either way
        (tests/test_sim_fast_paths.py flies both).
        """
        if not self.would_skip_pass(t_s, crashed, on_ground):
            return False
        self.skip_checked_pass(t_s)
        return True

    def pass_from_flags(self, t_s: float, crashed: bool, on_ground: bool, may_skip: bool = True) -> int:
        """``skip_silent_pass`` (1 when it skipped; not tried without ``may_skip``), else ``update_from_flags`` (2 when
        it ran), else 0 (nothing done: run ``update``), in one call (the vehicle's pass between physics calls). The
        same outputs as the two (``update_from_flags`` is this call without ``may_skip``)."""
        if may_skip and not self._dirty and self.would_skip_pass(t_s, crashed, on_ground):  # (dirty: it'd say no)
            self.skip_checked_pass(t_s)
            return 1
        if self.state_source is None or self.mode not in MANUAL_THROTTLE_MODES \
                or t_s + 1e-9 >= self._next_stream_due_s:
            return 0
        self._state_stale = True
        if self.mode is _ACRO and self.armed and not crashed and not on_ground and self._acro_flags_pass(t_s):
            return 2
        self._pass(PassFlags(t_s, crashed, on_ground))
        return 2

    def skip_checked_pass(self, t_s: float) -> None:
        """``skip_silent_pass(t_s, False, False)`` for a caller that got True from ``would_skip_pass(t_s)`` with
        nothing but the physics run since (no message, no call here) and airborne, uncrashed flags at ``t_s``."""
        c = self._c
        self._now_s = t_s
        c.last_t_s = t_s
        self._t.last_nonzero_thr_s = t_s
        self._t.landed_since_s = None
        self._t.disarm_low_since_s = None
        self._state_stale = True

    def would_skip_pass(self, t_s: float, crashed: bool = False, on_ground: bool = False) -> bool:
        """Whether ``skip_silent_pass(t_s, crashed, on_ground)`` would skip, changing nothing (as long as no message
        arrives in between: a caller may then run the physics through ``t_s`` and skip the pass afterwards)."""
        if self._dirty or crashed or on_ground or self._c.last_t_s is None or self.state_source is None \
                or t_s + 1e-9 >= self._next_stream_due_s:
            return False
        pv, tm = self.params.view, self._t
        rot = pv.rc_override_time_s
        present = False if rot == 0.0 or not tm.overrides_seen else (rot < 0 or t_s - tm.last_override_s < rot)
        if not present and pv.receiver_rc is not None:
            if tuple(self._rc) != pv.receiver_rc:
                return False  # the channels go back to the receiver in this pass
            present = True
        if present != self._rc_live:  # _refresh_rc's live flag at t_s: the RC key would change
            return False
        return self._steady_at(t_s, pv, tm)  # else update() decides otherwise (the RC key changes, or a full pass)

    def _current_state(self) -> PhysicsState | None:
        """The state at the current time (fetched after skipped passes)."""
        if self._state_stale and self.state_source is not None:
            self._state = self.state_source()
            self._state_stale = False
        return self._state

    @property
    def _euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) NED/FRD of the current state, computed when first needed for an attitude."""
        st = self._current_state()
        if st is None:
            return self._euler_v
        q = st.q_wxyz
        if q is not self._euler_q:
            self._euler_v = euler_ned_from_q_enu_flu(q)
            self._euler_q = q
        return self._euler_v

    def _steady_pass(self, st: PhysicsState | PassFlags) -> bool:
        """True when this pass would reproduce the last one, after doing the little it would change.

        Armed ACRO without the trainer (ACRO_TRAINER 0, as a GCS that commands rates sets it) outputs a function of
        the RC inputs and the parameters only: with the same RC key (live flag, channels, parameter view) as the
        last full pass, no output-changing message since (``_changed``), the throttle up (no ground-idle timer),
        RC live (no radio failsafe), no GCS failsafe due, not crashed and not on the ground (no land detector,
        no crash disarm), a full pass would only refresh the throttle-up time and clear the land-detector timers:
        that is done here and the rest skipped (half the lockstep autopilot cost; identical outputs, tested in
        tests/test_sim_autopilot_steady.py). Anything else runs the full pass and records its RC key.
        """
        if not self._steady_ok(st.crashed, st.on_ground):
            self._steady_key = self._rc_key
            self._dirty = False
            return False
        self._t.last_nonzero_thr_s = self._now_s
        self._t.landed_since_s = None
        self._t.disarm_low_since_s = None
        return True

    def _steady_ok(self, crashed: bool, on_ground: bool) -> bool:
        """``_steady_pass``'s condition at ``_now_s`` (after ``_refresh_rc``)."""
        return not (self._dirty or crashed or on_ground) and self._steady_at(self._now_s, self.params.view, self._t)

    def _steady_at(self, t_s: float, pv: CopterParams, tm: _Timers) -> bool:
        """``_steady_ok(False, False)`` at time ``t_s`` with ``_dirty`` clear, given ``params.view`` and ``_t``: armed
        trainer-less ACRO, RC live, throttle up, the RC key of the last full pass, no GCS failsafe due at ``t_s``."""
        return not (not self.armed or tm.spooling or self.mode != _ACRO or pv.acro_trainer != 0
                    or not self._rc_live
                    or self._thr_in <= 0.0 or self._rc_key is not self._steady_key or self._radio_lost(t_s, pv, tm)
                    or (tm.gcs_seen and not tm.gcs_failsafe and pv.fs_gcs_enable != 0
                        and t_s - tm.last_gcs_hb_s >= pv.fs_gcs_timeout_s))

    # ----------------------------------------------------------------------------- sending
    def _send(self, msg: Any) -> None:
        self._mav.send(msg)

    def _time_boot_ms(self) -> int:
        return int((self._now_s - self._boot_s) * 1000.0) & 0xFFFFFFFF

    def statustext(self, severity: int, text: str) -> None:
        self._send(self._mav.statustext_encode(severity, text[:STATUSTEXT_LEN].encode("ascii", "replace")))

    def _ack(self, command: int, result: int, src: Any) -> None:
        self._send(self._mav.command_ack_encode(command, result, 0, 0, src.get_srcSystem(), src.get_srcComponent()))

    def _send_due_streams(self, t: float) -> None:
        if t + 1e-9 < self._next_stream_due_s:
            return
        for mid, s in self._streams.items():
            if s.interval_s > 0.0 and t + 1e-9 >= s.next_due_s:
                self._send_message(mid)
                # fixed-rate schedule on sim time; skip missed slots instead of bursting
                s.next_due_s += s.interval_s
                if s.next_due_s <= t:
                    s.next_due_s = t + s.interval_s
        self._next_stream_due_s = min((s.next_due_s for s in self._streams.values() if s.interval_s > 0.0),
                                      default=math.inf)

    def _send_message(self, mid: int) -> bool:
        st = self._current_state()
        m = self._mav
        if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            base = (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
            if self.mode == _GUIDED_NOGPS:
                base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
            if self._t.rc_failsafe or self._t.gcs_failsafe:
                status = mavlink2.MAV_STATE_CRITICAL
            self._send(m.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          base, int(self.mode), status))
        elif mid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
            health = SYS_STATUS_HEALTH | mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            if not self._rc_live:
                health &= ~mavlink2.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
            if self._prearm_failure() is None:
                health |= mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            v = st.battery_v if st is not None else 0.0
            rem = int(round(100 * st.battery_remaining_01)) if st is not None else -1
            self._send(m.sys_status_encode(SYS_STATUS_PRESENT, SYS_STATUS_ENABLED, health, 0, int(v * 1000) & 0xFFFF,
                                           -1, rem, 0, 0, 0, 0, 0, 0))
        elif mid == mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self._t.land_complete or not self.armed:
                landed = mavlink2.MAV_LANDED_STATE_ON_GROUND
            elif self.mode == _LAND:
                landed = mavlink2.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink2.MAV_LANDED_STATE_IN_AIR
            self._send(m.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_MC, landed))
        elif mid in (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                     mavlink2.MAVLINK_MSG_ID_VFR_HUD):
            self._send_position(mid, st)
        elif mid == mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS:
            v = st.battery_v if st is not None else 0.0
            rem = int(round(100 * st.battery_remaining_01)) if st is not None else -1
            cells = [int(v * 1000) & 0xFFFF] + [UINT16_MAX] * 9
            self._send(m.battery_status_encode(0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO,
                                               32767, cells, -1, -1, -1, rem))
        elif mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            r, p, y = self._euler
            g = st.gyro_frd_rad_s if st is not None else (0.0, 0.0, 0.0)
            if self.fast_telemetry and MavFramer.usable(m):  # pymavlink's bytes, without the message object
                self._out.packets.append(_FRAMERS[mid].frame(m, self._time_boot_ms(), r, p, y, g[0], g[1], g[2]))
            else:
                self._send(m.attitude_encode(self._time_boot_ms(), r, p, y, g[0], g[1], g[2]))
        elif mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = _q_ned_frd(st.q_wxyz) if st is not None else (1.0, 0.0, 0.0, 0.0)
            g = st.gyro_frd_rad_s if st is not None else (0.0, 0.0, 0.0)
            self._send(m.attitude_quaternion_encode(self._time_boot_ms(), *q, *g))
        elif mid == mavlink2.MAVLINK_MSG_ID_RC_CHANNELS:
            ch = list(self._rc) + [0] * (18 - N_RC)
            if self.fast_telemetry and MavFramer.usable(m):
                self._out.packets.append(_FRAMERS[mid].frame(m, self._time_boot_ms(), N_RC if self._rc_live else 0,
                                                             *ch, 255))
            else:
                self._send(m.rc_channels_encode(self._time_boot_ms(), N_RC if self._rc_live else 0, *ch, 255))
        elif mid == mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            motors = self._motor_pwm(st)
            servos = [*motors, self._servo_pwm[4], self._servo_out(6), self._servo_out(7), self._servo_pwm[7]]
            extra = self._servo_pwm[8:16]
            if self.fast_telemetry and MavFramer.usable(m):
                self._out.packets.append(_FRAMERS[mid].frame(m, int(self._now_s * 1e6) & 0xFFFFFFFF, 0, *servos,
                                                             *extra))
            else:
                self._send(m.servo_output_raw_encode(int(self._now_s * 1e6) & 0xFFFFFFFF, 0, *servos, *extra))
        elif mid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            version = (4 << 24) | (5 << 16) | (7 << 8) | mavlink2.FIRMWARE_VERSION_TYPE_OFFICIAL
            self._send(m.autopilot_version_encode(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                  0x5349_4D00_0000_0001))
        else:
            return False
        return True

    def _send_position(self, mid: int, st: PhysicsState | None) -> None:
        """LOCAL_POSITION_NED, GLOBAL_POSITION_INT and VFR_HUD from the true state (the fake has no EKF: its
        estimate is the truth, as SITL's is nearly), NED about the world origin, the origin at ``HOME_*``."""
        m = self._mav
        p = st.p_enu_m if st is not None else (0.0, 0.0, 0.0)
        v = st.v_enu_m_s if st is not None else (0.0, 0.0, 0.0)
        n, e, d = p[1], p[0], -p[2]
        vn, ve, vd = v[1], v[0], -v[2]
        yaw = self._euler[2]
        hdg_deg = math.degrees(yaw) % 360.0
        if mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            self._send(m.local_position_ned_encode(self._time_boot_ms(), n, e, d, vn, ve, vd))
        elif mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat = HOME_LAT_DEG + math.degrees(n / _EARTH_RADIUS_M)
            lon = HOME_LON_DEG + math.degrees(e / (_EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT_DEG))))
            self._send(m.global_position_int_encode(
                self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round((HOME_ALT_M - d) * 1000)), int(round(-d * 1000)), int(round(vn * 100)),
                int(round(ve * 100)), int(round(vd * 100)), int(round(hdg_deg * 100)) % 36000))
        else:
            thr = int(round(100 * self.flight.throttle_01)) if self.armed else 0
            self._send(m.vfr_hud_encode(0.0, math.hypot(vn, ve), int(round(hdg_deg)) % 360, thr, -d, -vd))

    def _motor_pwm(self, st: PhysicsState | None) -> list[int]:
        pmin = int(self.params.get("MOT_PWM_MIN"))
        pmax = int(self.params.get("MOT_PWM_MAX"))
        if st is None or not self.armed:
            return [pmin] * 4
        if any(st.motor_pwm_us):
            return list(st.motor_pwm_us)  # the physics' ESC outputs
        e = self.params.get("MOT_THST_EXPO")
        out = []
        for f in st.motor_thrust_N:
            a = inverse_thrust_curve(_clamp(f / self._motor_max_thrust_N, 0.0, 1.0), e)  # ArduPilot's thrust curve
            out.append(int(round(pmin + (pmax - pmin) * _clamp(a, 0.0, 1.0))))
        return out

    # ----------------------------------------------------------------------------- inputs
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, self.sysid)

    def _on_request_data_stream(self, msg: Any) -> None:
        """The legacy stream request (MAVProxy, Mission Planner): ArduPilot's SRx_ groups."""
        if not self._for_us(msg):
            return
        groups = {
            mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
                                                       mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS),
            mavlink2.MAV_DATA_STREAM_RC_CHANNELS: (mavlink2.MAVLINK_MSG_ID_RC_CHANNELS,
                                                   mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW),
            mavlink2.MAV_DATA_STREAM_EXTRA1: (mavlink2.MAVLINK_MSG_ID_ATTITUDE,),
        }
        sid = msg.req_stream_id
        ids = [m for g in groups.values() for m in g] if sid == mavlink2.MAV_DATA_STREAM_ALL else groups.get(sid, ())
        for mid in ids:
            if not msg.start_stop or msg.req_message_rate == 0:
                self._set_interval(mid, -1)
            else:
                self._set_interval(mid, 1e6 / max(1, msg.req_message_rate))

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.get_srcSystem() == self.gcs_sysid:
            self._t.last_gcs_hb_s = self._now_s
            self._t.gcs_seen = True
            if self._t.gcs_failsafe:
                self._t.gcs_failsafe = False
                self.statustext(mavlink2.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    def handle_timesync(self, src_system: int, tc1: int, ts1: int) -> None:
        """``handle`` of a TIMESYNC given its fields (for a decoder that builds no message object)."""
        if self._gcs_timesync_is_ack and src_system == self.params.view.gcs_sysid:
            return  # _timesync's first case, checked here: the lockstep ack of every frame
        self._timesync(src_system, tc1, ts1)


    def _on_timesync(self, msg: Any) -> None:
        self._timesync(msg.get_srcSystem(), msg.tc1, msg.ts1)

    def _timesync(self, src_system: int, tc1: int, ts1: int) -> None:
        if self._gcs_timesync_is_ack and src_system == self.gcs_sysid:
            return
        if tc1 == 0:  # a request: answer as ArduPilot does
            self._send(self._mav.timesync_encode(int(self._now_s * 1e9), ts1))

    def _on_rc_override(self, msg: Any) -> None:
        self.handle_rc_override(msg.get_srcSystem(), msg.target_system,
                                (msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw,
                                 msg.chan5_raw, msg.chan6_raw, msg.chan7_raw, msg.chan8_raw))

    def handle_rc_override(self, src_system: int, target_system: int, vals: tuple[int, ...]) -> None:
        """``handle`` of an RC_CHANNELS_OVERRIDE given its fields (``vals``: chan1_raw..chan8_raw, us), for a decoder
        that builds no message object."""
        pv = self.params.view
        if src_system != pv.gcs_sysid or target_system not in (0, pv.sysid):
            self.counters.ignored += 1  # ArduPilot: only accept control from our GCS
            return
        if pv.rc_override_time_s == 0.0:
            self.counters.ignored += 1  # overrides disabled
            return
        was_live = self._rc_live
        rc, changed = self._rc, False
        sp = self._servo_pwm
        if UINT16_MAX not in vals and not sp[5] and not sp[6]:  # every channel given, no DO_SET_SERVO to take back
            if tuple(rc) != vals:
                rc[:] = vals
                changed = True
        else:
            changed = self._rc_override_fields(vals)
        if changed or not was_live:
            self._changed_flag = self._dirty = True  # the ``_changed`` setter with True
        tm = self._t
        tm.last_override_s = self._now_s
        tm.overrides_seen = True
        self._refresh_rc()
        if tm.rc_failsafe:
            tm.rc_failsafe = False
            self.statustext(mavlink2.MAV_SEVERITY_INFO, "Radio Failsafe Cleared")

    def _rc_override_fields(self, vals: tuple[int, ...]) -> bool:
        """The channels one by one (65535 fields, passthrough taking servos back); True if anything changed."""
        rc, changed = self._rc, False
        for i in range(N_RC):
            v = vals[i]
            if v == UINT16_MAX:
                continue  # MAVLink: ignore this field (keep the last value)
            if rc[i] != v:
                rc[i] = int(v)  # 0 releases the channel
                changed = True
            if (i == 5 or i == 6) and v != 0 and self._servo_pwm[i]:
                self._servo_pwm[i] = 0  # RC passthrough takes the servo back from DO_SET_SERVO
                changed = True
        return changed

    def _on_set_mode(self, msg: Any) -> None:
        if not self._for_us(msg):
            self.counters.ignored += 1
            return
        ok = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self.set_mode(int(msg.custom_mode))
        self._send(self._mav.command_ack_encode(mavlink2.MAV_CMD_DO_SET_MODE,
                                                mavlink2.MAV_RESULT_ACCEPTED if ok else mavlink2.MAV_RESULT_FAILED,
                                                0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_command(self, msg: Any) -> None:
        if not self._for_us(msg):
            self.counters.ignored += 1
            return
        self.counters.commands += 1
        c = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        ok, bad, fail, unsup = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_FAILED,
                                mavlink2.MAV_RESULT_UNSUPPORTED)
        if any(not math.isfinite(p[i]) for i in _COMMAND_PARAMS_USED.get(c, range(4))):
            self._ack(c, bad, msg)  # a NaN where the command reads a value (elsewhere NaN: unused)
        elif c == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_ARM_MAGIC) < 0.5  # (False for NaN)
            if p[0] >= 0.5:
                self._ack(c, ok if self.arm(force) else fail, msg)
            elif self.armed and not force and not self._t.land_complete:
                # ArduCopter refuses a GCS disarm until its land detector has fired (ap.land_complete): FAILED,
                # no text, still armed (SITL: a disarm in the air); param2 21196 forces it
                self._ack(c, fail, msg)
            else:
                self.disarm("Disarming")
                self._ack(c, ok, msg)
        elif c == mavlink2.MAV_CMD_NAV_TAKEOFF:
            # ArduCopter's do_user_takeoff: only in a mode with a user take-off that navigates (GUIDED, AUTO...),
            # none of which flies here without a position estimate; ACRO, STABILIZE, ALT_HOLD, LAND: FAILED
            self._ack(c, fail, msg)
        elif c == mavlink2.MAV_CMD_NAV_LAND:
            self._enter(Mode.LAND)  # ArduCopter switches to LAND, armed or not (the position params: unused)
            self._ack(c, ok, msg)
        elif c == mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(round(p[0])) != 1:
                self._ack(c, unsup, msg)  # shutdown / bootloader: not on this vehicle
            elif self.armed:
                self._ack(c, fail, msg)  # ArduPilot refuses to reboot armed
            else:
                self._ack(c, ok, msg)
                self.reboot_requested = True
        elif c == mavlink2.MAV_CMD_DO_SET_MODE:
            self._ack(c, ok if self.set_mode(int(p[1])) else fail, msg)
        elif c == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(c, ok if self._set_interval(int(p[0]), p[1]) else fail, msg)
        elif c == mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL:
            s = self._streams.get(int(p[0]))
            if s is None:
                self._ack(c, fail, msg)
            else:
                self._ack(c, ok, msg)
                us = int(s.interval_s * 1e6) if s.interval_s else -1
                self._send(self._mav.message_interval_encode(int(p[0]), us))
        elif c == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            self._ack(c, ok if mid in self._streams or mid == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION else fail, msg)
            self._send_message(mid)
        elif c == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(c, ok, msg)
            self._send_message(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        elif c == mavlink2.MAV_CMD_DO_SET_SERVO:
            self._ack(c, ok if self._do_set_servo(int(p[0]), p[1]) else bad, msg)
        else:
            self.counters.ignored += 1
            self._ack(c, unsup, msg)

    def _set_interval(self, mid: int, interval_us: float) -> bool:
        s = self._streams.get(mid)
        if s is None:
            return False
        if interval_us < 0:
            s.interval_s = 0.0
        elif interval_us == 0:
            hz = STREAM_DEFAULT_HZ[mid]
            s.interval_s = 1.0 / hz if hz > 0 else 0.0
        else:
            s.interval_s = max(MIN_INTERVAL_S, interval_us * 1e-6)
        s.next_due_s = self._now_s
        self._next_stream_due_s = min(self._next_stream_due_s, s.next_due_s)
        return True

    def _do_set_servo(self, servo: int, pwm: float) -> bool:
        if not 5 <= servo <= 16 or not 800 <= pwm <= 2200:
            return False  # 1-4 are the motors
        self._servo_pwm[servo - 1] = int(round(pwm))
        self._changed = True
        return True

    def _on_set_attitude_target(self, msg: Any) -> None:
        if not self._for_us(msg) or self.mode != Mode.GUIDED_NOGPS:
            self.counters.ignored += 1
            return
        tm = msg.type_mask
        rr, pr, yr = bool(tm & 1), bool(tm & 2), bool(tm & 4)
        thr_ignore = bool(tm & mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        att_ignore = bool(tm & mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        vals = (*msg.q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust)
        if thr_ignore or not all(math.isfinite(v) for v in vals) or (rr or pr or yr) and not (rr and pr and yr):
            self.counters.ignored += 1  # ArduCopter refuses ignored thrust and partial rate masks
            return
        q: tuple[float, float, float, float] | None = None
        if not att_ignore:
            qn = math.sqrt(sum(v * v for v in msg.q))
            if abs(qn - 1.0) > 1e-3:
                self.counters.ignored += 1
                return
            q = (msg.q[0], msg.q[1], msg.q[2], msg.q[3])
        rates = (0.0, 0.0, 0.0) if rr else (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if q is None and rr:
            self.counters.ignored += 1  # neither attitude nor rates
            return
        if self.params.view.guid_options & 8:
            self._guided = _GuidedTarget(self._now_s, q, rates, _clamp(msg.thrust, 0.0, 1.0))
            self._changed = True
        else:
            th = _clamp(msg.thrust, 0.0, 1.0)
            up, dn = self.params.view.pilot_speed_up_cm_s / 100.0, self.params.view.pilot_speed_dn_cm_s / 100.0
            climb = (th - 0.5) * 2.0 * (up if th > 0.5 else dn)
            self._guided = _GuidedTarget(self._now_s, q, rates, None, climb)
            self._changed = True

    def _on_ftp(self, msg: Any) -> None:
        """MAVFTP: a NAK at once for every request (no file system), so the peer falls back to the parameter
        protocol (``FTP_*`` above). The reply: seq + 1, the session, NAK, size 1, the request's opcode, the error."""
        if not self._for_us(msg) or msg.target_component not in (0, self.compid):
            self.counters.ignored += 1
            return
        pl = bytes(msg.payload)
        if len(pl) < 12:
            self.counters.ignored += 1
            return
        seq = (pl[0] | pl[1] << 8) + 1 & 0xFFFF
        req = pl[3]
        err = FTP_ERR_FILE_NOT_FOUND if req in FTP_OPEN_OPCODES else FTP_ERR_UNKNOWN_COMMAND
        reply = bytes([seq & 0xFF, seq >> 8, pl[2], FTP_OPCODE_NAK, 1, req, 0, 0, 0, 0, 0, 0, err])
        self._send(self._mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                           list(reply.ljust(251, b"\0"))))

    def reboot(self) -> None:
        """The autopilot's state after a reboot (the parameters stay, as in its EEPROM): disarmed, STABILIZE, no RC,
        no failsafes, default telemetry, time_boot_ms from zero. The vehicle calls it after the ACK went out."""
        self.reboot_requested = False
        self.armed = False
        self.mode = Mode.STABILIZE
        self.flight = FlightInputs()
        self._rc = [0] * N_RC
        self._servo_pwm = [0] * 16
        self._t = _Timers()
        self._c = _CtrlState()
        self._guided = None
        self._rc_live = False
        self._rc_key = None
        self._steady_key = None
        self._boot_s = self._now_s
        self._streams = {mid: _Stream(1.0 / hz if hz > 0 else 0.0, self._now_s)
                         for mid, hz in STREAM_DEFAULT_HZ.items()}
        self._next_stream_due_s = self._now_s
        self._changed = True
        self._refresh_rc()

    def _on_param_list(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        for i in range(len(self.params)):
            self._send_param(i)

    def _on_param_read(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        try:
            i = msg.param_index if msg.param_index >= 0 else self.params.index(_param_name(msg.param_id))
        except ParamError:
            self.counters.ignored += 1
            return
        if 0 <= i < len(self.params):
            self._send_param(i)

    def _on_param_set(self, msg: Any) -> None:
        if not self._for_us(msg):
            return
        name = _param_name(msg.param_id)
        try:
            self.params.set(name, float(msg.param_value))
        except ParamError as exc:
            self.statustext(mavlink2.MAV_SEVERITY_WARNING, f"Param: {exc}")
            if name in _DEF_BY_NAME:
                self._send_param(self.params.index(name))  # current value: the GCS sees the set failed
            return
        self._changed = True
        self._refresh_rc()
        if name == "SYSID_THISMAV":
            self._mav.srcSystem = self.sysid
        self._send_param(self.params.index(name))

    def _send_param(self, i: int) -> None:
        d = PARAM_DEFS[i]
        self._send(self._mav.param_value_encode(d.name.encode("ascii"), self.params.get(d.name), d.mav_type,
                                                len(self.params), i))

    # ----------------------------------------------------------------------------- modes, arming
    def _refresh_rc(self) -> None:
        """Decode the RC inputs once (per loop pass and per override): live flag, sticks, throttle.

        Whether RC is live (fresh overrides, else a receiver's channels); each channel's decode
        (``norm_input_dz``, ``throttle_control_in``: functions of the
        PWM and the calibration) is kept per PWM value for the current parameter view (a GCS flying rates moves one
        or two sticks a frame)."""
        pv = self.params.view
        rot, tm = pv.rc_override_time_s, self._t
        live = False if rot == 0.0 or not tm.overrides_seen else (rot < 0 or self._now_s - tm.last_override_s < rot)
        rc = self._rc
        rest = pv.receiver_rc
        if rest is not None and not live:  # the overrides stopped (or never came): the receiver's channels
            live = True
            if tuple(rc) != rest:
                rc[:] = rest
                self._servo_pwm[5] = self._servo_pwm[6] = 0  # RC6/RC7 passthrough takes the servos back
                self._changed = True
        self._rc_live = live
        key = (live, tuple(rc), pv)  # the view is rebuilt on every PARAM_SET, so identity covers the calibration
        if key == self._rc_key:
            return  # same inputs, same sticks and throttle
        self._rc_key = key
        if not live:
            self._sticks = (0.0, 0.0, 0.0)
            self._thr_in = 0.0
            return
        memo = self._rc_memo
        if memo[0] is not pv:
            memo = self._rc_memo = (pv, {}, {}, {}, {})
        _, m_r, m_p, m_y, m_t = memo
        r, p, y, t = rc[0], rc[1], rc[3], rc[2]
        s_r, s_p, s_y, thr = m_r.get(r), m_p.get(p), m_y.get(y), m_t.get(t)
        if s_r is None or s_p is None or s_y is None or thr is None:
            s_r, s_p, s_y, thr = self._rc_decode_fill(r, p, y, t)
        self._sticks = (s_r, s_p, s_y)  # roll, pitch, yaw in [-1, 1]
        self._thr_in = thr  # 0..1000

    def _rc_decode_fill(self, r: int, p: int, y: int, t: int) -> tuple[float, float, float, float]:
        """_refresh_rc's decode of the PWM values its memo lacks (roll, pitch, yaw stick, throttle), kept there; the
        memo starts afresh past ``_RC_MEMO_MAX`` entries."""
        memo = self._rc_memo
        if len(memo[1]) + len(memo[2]) + len(memo[3]) + len(memo[4]) >= _RC_MEMO_MAX:
            memo = self._rc_memo = (memo[0], {}, {}, {}, {})
        _, m_r, m_p, m_y, m_t = memo
        cal = memo[0].rc
        return (_memo_decode(m_r, r, norm_input_dz, cal[0]), _memo_decode(m_p, p, norm_input_dz, cal[1]),
                _memo_decode(m_y, y, norm_input_dz, cal[3]), _memo_decode(m_t, t, throttle_control_in, cal[2]))

    def _pilot_climb_rate_m_s(self) -> float:
        """``get_pilot_desired_climb_rate``: 0 without RC or in radio failsafe."""
        if not self._rc_live:
            return 0.0
        pv = self.params.view
        c = self._thr_in
        top, bottom = 500.0 + pv.thr_dz, 500.0 - pv.thr_dz
        if c < bottom:
            return pv.pilot_speed_dn_cm_s / 100.0 * (c - bottom) / bottom
        if c > top:
            return pv.pilot_speed_up_cm_s / 100.0 * (c - top) / (1000.0 - top)
        return 0.0

    def _prearm_failure(self) -> str | None:
        pv = self.params.view
        if pv.arming_check == 0:
            return None
        if self._now_s - self._boot_s < self._prearm_delay_s:
            return PREARM_SETTLING_TEXT  # the EKF and the IMUs still settling after boot
        if pv.fs_thr_enable != 0 and not self._t.overrides_seen and pv.receiver_rc is None:
            return "PreArm: RC not found"
        if pv.fs_thr_enable != 0 and not self._rc_live:
            return "PreArm: Radio failsafe on"  # overrides stopped (RC_OVERRIDE_TIME)
        return None

    def arm(self, force: bool = False) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM(1): ArduCopter's pre-arm and arm checks (skipped with force)."""
        if self.armed:
            return True
        reason = None if force else self._arm_failure()
        if reason is not None:
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, reason)
            return False
        self.armed = True
        self._changed = True
        st = self._current_state()
        self._c = _CtrlState(yaw_tgt=self._euler[2], z_tgt_m=st.p_enu_m[2] if st else 0.0)
        self._t.last_nonzero_thr_s = self._now_s
        self._t.disarm_low_since_s = None
        self._t.landed_since_s = None
        self._t.armed_s, self._t.ramp_t0_s, self._t.spooling = self._now_s, None, self.params.view.spool_gate
        return True

    def _arm_failure(self) -> str | None:
        pre = self._prearm_failure()
        if pre is not None:
            return pre
        if self.mode not in ARMABLE_MODES:
            return "Arm: Mode not armable"
        st = self._current_state()
        if st is not None and st.crashed:
            return "Arm: Vehicle crashed"
        if self.mode == _GUIDED_NOGPS:
            return None  # ArduCopter skips the throttle check when armed from the GCS in guided
        if self._pilot_climb_rate_m_s() > 0.0 and self.mode not in MANUAL_THROTTLE_MODES:
            return "Arm: Throttle too high"
        if self.mode in MANUAL_THROTTLE_MODES and self._thr_in > 0.0:
            return "Arm: Throttle too high"
        return None

    def disarm(self, reason: str) -> None:
        if not self.armed:
            return
        self.armed = False
        self._changed = True
        self._t.spooling = False
        self.statustext(mavlink2.MAV_SEVERITY_INFO, reason)
        self.flight = FlightInputs()

    def set_mode(self, number: int) -> bool:
        try:
            mode = Mode(number)
        except ValueError:
            mode = None
        if mode is None or mode not in SUPPORTED_MODES:
            self.statustext(mavlink2.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        self._enter(mode)
        return True

    def _enter(self, mode: Mode) -> None:
        if mode == self.mode:
            return
        self.mode = mode
        self._changed = True
        self._t.land_pause_until_s = -math.inf  # (a failsafe's LAND sets its pause after this)
        st = self._current_state()
        self._c.yaw_tgt = self._euler[2]
        self._c.z_tgt_m = st.p_enu_m[2] if st is not None else 0.0
        self._c.vz_tgt_m_s = st.v_enu_m_s[2] if st is not None else 0.0  # init_z_controller: from the vehicle's
        self._c.velz_i = 0.0
        self._guided = None
        self._send_message(mavlink2.MAVLINK_MSG_ID_HEARTBEAT)  # ArduCopter's set_mode notifies the GCS at once

    # ----------------------------------------------------------------------------- failsafes
    def _radio_lost(self, t_s: float, pv: CopterParams, tm: _Timers) -> bool:
        """The radio failsafe is due at ``t_s``: the overrides stopped, and either they timed out with no receiver
        to take over (RC_OVERRIDE_TIME) or, with no receiver, no new RC frame came for RC_FS_TIMEOUT (ArduCopter's
        ``Copter::read_radio``: an override held by RC_OVERRIDE_TIME is not a new frame; SITL with SIM_RC_FAIL 1 enters
        radio failsafe ~1 s after the last override)."""
        if not tm.overrides_seen or tm.rc_failsafe or pv.rc_override_time_s <= 0:
            return False
        return not self._rc_live or (pv.receiver_rc is None and t_s - tm.last_override_s >= pv.rc_fs_timeout_s)

    def _check_failsafes(self, st: PhysicsState | PassFlags) -> None:
        pv = self.params.view
        t = self._now_s
        if self._radio_lost(t, pv, self._t):
            self._t.rc_failsafe = True
            if self.armed and self._landed_now(st) and self.mode in MANUAL_THROTTLE_MODES:
                self.statustext(mavlink2.MAV_SEVERITY_WARNING, "Radio Failsafe - Disarming")
                self.disarm("Disarming")
            else:
                self.statustext(mavlink2.MAV_SEVERITY_WARNING, "Radio Failsafe")
                if self.armed and pv.fs_thr_enable != 0:
                    self._enter(Mode.LAND)
                    self._t.land_pause_until_s = t + LAND_PAUSE_S
        if (self._t.gcs_seen and not self._t.gcs_failsafe and pv.fs_gcs_enable != 0
                and t - self._t.last_gcs_hb_s >= pv.fs_gcs_timeout_s and self.armed):
            self._t.gcs_failsafe = True
            self.statustext(mavlink2.MAV_SEVERITY_WARNING, "GCS Failsafe")
            self._enter(Mode.LAND)
            self._t.land_pause_until_s = t + LAND_PAUSE_S
        if st.crashed and self.armed and pv.fs_crash_check != 0:
            self.statustext(mavlink2.MAV_SEVERITY_EMERGENCY, "Crash: Disarming")
            self.disarm("Disarming")

    def _landed_now(self, st: PhysicsState | PassFlags) -> bool:
        return st.on_ground and abs(self._full_state(st).v_enu_m_s[2]) < 1.0

    def _land_and_disarm_checks(self, st: PhysicsState | PassFlags) -> None:
        t = self._now_s
        pv = self.params.view
        if not self.armed:
            self._t.landed_since_s = None
            self._t.disarm_low_since_s = None
            self._t.land_complete = True
            return
        # land detector: on the ground, not moving vertically, throttle at the bottom or descending (the throttle
        # tests, side-effect free, are evaluated only where they decide: in the air every pass skips them). In
        # GUIDED_NOGPS with direct thrust ArduCopter's detector never fires (its throttle mix never goes to minimum:
        # SITL), so only LAND or a forced disarm ends such a flight.
        tm = self._t
        if tm.land_complete and self.flight.throttle_01 > 0.5 * pv.mot_thst_hover:
            tm.land_complete = False  # ArduCopter: throttle above the non-takeoff throttle
        detector = not (self.mode == _GUIDED_NOGPS and self._guided is not None and self._guided.thrust_01 is not None)
        if detector and self._landed_now(st) and (self.flight.throttle_01 <= 0.5 * pv.mot_thst_hover
                                                  or self.mode == _LAND):
            if tm.landed_since_s is None:
                tm.landed_since_s = t
        else:
            tm.landed_since_s = None
        landed = tm.landed_since_s is not None and t - tm.landed_since_s >= LAND_DETECT_S
        if landed:
            tm.land_complete = True
        if landed and self.mode == _LAND:
            # disarmed once the motors have spooled down to ground idle after the land detector fired (mode_land.cpp):
            # MOT_SPOOL_TIME (default 0.5 s; MOT_SPOOL_TIM_DN 0: the same); SITL disarms 2.75-3.13 s after touchdown
            if t - tm.landed_since_s >= LAND_DETECT_S + pv.mot_spool_time_s:  # type: ignore[operator]
                self.disarm("Disarming: landed")
            return
        if landed and ((self._thr_in <= 0.0) if self.mode in MANUAL_THROTTLE_MODES
                       else self._pilot_climb_rate_m_s() < 0.0 or not self._rc_live) and pv.disarm_delay_s > 0:
            if self._t.disarm_low_since_s is None:
                self._t.disarm_low_since_s = t
            elif t - self._t.disarm_low_since_s >= pv.disarm_delay_s:
                self.disarm("Disarming: auto (landed)")
        else:
            self._t.disarm_low_since_s = None

    # ----------------------------------------------------------------------------- flight modes
    def _run_mode(self, st: PhysicsState | PassFlags, dt: float) -> None:
        if not self.armed:
            self.flight = FlightInputs()
            return
        if self.mode == _ACRO:
            self._run_acro(dt)
        elif self.mode == _STABILIZE:
            self._run_stabilize(dt)
        else:  # these read the state (a failsafe may have just switched to LAND in a flags-only pass: fetch it)
            full = self._full_state(st)
            if self.mode == _ALT_HOLD:
                self._run_alt_hold(full, dt)
                if self._pilot_climb_rate_m_s() == 0.0:  # no climb or descent asked for
                    self._update_throttle_hover(full, dt)
            elif self.mode == _LAND:
                self._run_land(full, dt)  # (always descending: no learning)
            elif self.mode == _GUIDED_NOGPS:
                self._run_guided_nogps(full, dt)
                self._update_throttle_hover(full, dt)
        if self._t.spooling:
            if st.on_ground:
                self._spool_gate()
            else:  # off the ground (armed in the air: a start "as if it had been hovering"): nothing to spool
                self._t.spooling = False

    def _spool_gate(self) -> None:
        """ArduCopter's motor start after arming, on the mode's output (every mode): for ``ARMING_DELAY_S`` the
        interlock is off (motors stopped: ``Copter::motors_output``, ``ap.in_arming_delay``), then MOT_SPOOL_TIME
        spinning up to ground idle (throttle 0), then the spool-up: the throttle limited by a ramp from 0 at
        1/MOT_SPOOL_TIME per second (``AP_MotorsMulticopter::output_logic``, SPOOLING_UP) until it reaches the
        demand, free from then on. A demand of 0 keeps it at ground idle (the ramp starts again later). Measured on
        SITL (dataflash RCOU/MOTB): motors at 1000 us for 2.0 s after arming, 1014 -> 1136 us over 0.5 s, ThrOut
        0.10, 0.30, 0.46 at 0.1 s steps."""
        tm, f = self._t, self.flight
        t = self._now_s - tm.armed_s
        spool_s = self.params.view.mot_spool_time_s
        if t < ARMING_DELAY_S:
            self.flight = FlightInputs()  # interlock off: SHUT_DOWN
            return
        if t < ARMING_DELAY_S + spool_s or f.throttle_01 <= 0.0:
            tm.ramp_t0_s = None
            self.flight = FlightInputs(armed=True, throttle_01=0.0)  # GROUND_IDLE
            return
        if tm.ramp_t0_s is None:
            tm.ramp_t0_s = self._now_s
        limit = (self._now_s - tm.ramp_t0_s) / spool_s
        if limit >= f.throttle_01:
            tm.spooling = False  # THROTTLE_UNLIMITED
            return
        self.flight = FlightInputs(True, f.rate_sp_frd_rad_s, limit)

    def _update_throttle_hover(self, st: PhysicsState, dt: float) -> None:
        """MOT_HOVER_LEARN (``Copter::update_throttle_hover``, ``AP_MotorsMulticopter::update_throttle_hover``): in a
        mode without manual throttle, in the air (not land_complete), level within 5 deg and climbing or sinking
        slower than 0.6 m/s, MOT_THST_HOVER follows the throttle demand with a 10 s time constant, within
        [0.125, 0.6875]. The parameter is written when it moved by 1e-4 (a GCS reading it sees the learned value)."""
        pv = self.params.view
        thr = self.flight.throttle_01
        if (pv.mot_hover_learn == 0 or dt <= 0.0 or self._t.land_complete or thr <= 0.0
                or abs(st.v_enu_m_s[2]) >= 0.6):
            return
        roll, pitch, _ = self._euler
        if abs(roll) >= HOVER_LEARN_LEVEL_RAD or abs(pitch) >= HOVER_LEARN_LEVEL_RAD:
            return
        h = self._hover_learned  # the learned value below the parameter's write step (unless the GCS set it since)
        if h is None or abs(h - pv.mot_thst_hover) >= 1e-4:
            h = pv.mot_thst_hover
        h = _clamp(h + dt / (dt + THST_HOVER_TC_S) * (thr - h), 0.125, 0.6875)
        self._hover_learned = h
        if abs(h - pv.mot_thst_hover) >= 1e-4:
            self.params.set("MOT_THST_HOVER", h)

    def _throttle_zero(self) -> bool:
        if self._thr_in > 0.0:
            self._t.last_nonzero_thr_s = self._now_s
            return False
        return self._now_s - self._t.last_nonzero_thr_s > THROTTLE_ZERO_HOLD_S or not self._rc_live

    def acro_rate_request_frd_rad_s(self) -> tuple[float, float, float]:
        """``ModeAcro::get_pilot_desired_angle_rates`` (FRD body rates, rad/s) from the sticks and attitude."""
        pv = self.params.view
        r_in, p_in, y_in = self._sticks[0], self._sticks[1], self._sticks[2]
        total = math.hypot(r_in, p_in)
        if total > 1.0:
            r_in, p_in = r_in / total, p_in / total
        rp = pv.acro_rp_rate_dps * 100.0
        if pv.acro_trainer == 0:  # the rates alone (what a GCS flying rates sets)
            r0, r1, r2, _ = acro_output(self._acro_constants(pv), r_in, p_in, y_in, 0.0, 1.0)
            return (r0, r1, r2)
        req = [rp * input_expo(r_in, pv.acro_rp_expo), rp * input_expo(p_in, pv.acro_rp_expo),
               pv.acro_y_rate_dps * 100.0 * input_expo(y_in, pv.acro_y_expo)]  # cd/s
        if pv.acro_trainer != 0:
            roll_cd = math.degrees(self._euler[0]) * 100.0
            pitch_cd = math.degrees(self._euler[1]) * 100.0
            lv = [-_clamp(roll_cd, -ACRO_LEVEL_MAX_ANGLE_CD, ACRO_LEVEL_MAX_ANGLE_CD) * pv.acro_bal_roll,
                  -_clamp(pitch_cd, -ACRO_LEVEL_MAX_ANGLE_CD, ACRO_LEVEL_MAX_ANGLE_CD) * pv.acro_bal_pitch, 0.0]
            if pv.acro_trainer == 2:
                amax = pv.angle_max_cd
                p_lim = rp / ACRO_LEVEL_MAX_OVERSHOOT_CD
                for i, ang in ((0, roll_cd), (1, pitch_cd)):
                    acc = pv.accel_max_rpy_cdss[i]
                    if ang > amax:
                        lv[i] += sqrt_controller(amax - ang, p_lim, acc, 0.0)
                    elif ang < -amax:
                        lv[i] += sqrt_controller(-amax - ang, p_lim, acc, 0.0)
            bf = geo.body_rates_from_euler_rates(self._euler, (lv[0], lv[1], lv[2]))
            if pv.acro_trainer == 2:
                req = [req[i] + bf[i] for i in range(3)]
            else:
                mix = _clamp(1.0 - max(abs(r_in), abs(p_in), abs(y_in)), 0.0, 1.0) * math.cos(self._euler[1])
                for i in range(3):
                    b = bf[i] * mix
                    lim = abs(abs(req[i]) - abs(b))
                    req[i] = _clamp(req[i] + b, -lim, lim)
        k = math.pi / 18000.0
        return (req[0] * k, req[1] * k, req[2] * k)

    def _run_acro(self, dt: float) -> None:
        pv = self.params.view
        c = self._thr_in
        if c > 0.0:  # _throttle_zero(), inlined: False, and the throttle-up time refreshed
            self._t.last_nonzero_thr_s = self._now_s
        elif self._now_s - self._t.last_nonzero_thr_s > THROTTLE_ZERO_HOLD_S or not self._rc_live:
            self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=(0.0, 0.0, 0.0), throttle_01=0.0)
            return
        if pv.acro_trainer == 0:  # the rest of this pass: acro_output (compiled where numba is)
            s_r, s_p, s_y = self._sticks
            fn = self._acro_compiled if self.compiled_acro else acro_output
            r0, r1, r2, thr = fn(self._acro_constants(pv), s_r, s_p, s_y, c, math.hypot(s_r, s_p))
            self.flight = FlightInputs(True, (r0, r1, r2), thr)  # armed, rates, throttle
            return
        thr_mid = pv.acro_thr_mid if pv.acro_thr_mid > 0.0 else pv.mot_thst_hover
        # pilot_desired_throttle(c, thr_mid), inlined (mid stick 500)
        c = 0.0 if c < 0.0 else 1000.0 if c > 1000.0 else c
        t_in = c * 0.5 / 500.0 if c < 500.0 else 0.5 + (c - 500.0) * 0.5 / 500.0
        e = -(thr_mid - 0.5) / 0.375
        expo = -0.5 if e < -0.5 else 1.0 if e > 1.0 else e
        thr = t_in * (1.0 - expo) + expo * t_in * t_in * t_in
        self.flight = FlightInputs(True, self.acro_rate_request_frd_rad_s(), thr)  # armed, rates, throttle

    def _acro_constants(self, pv: Any) -> AcroConstants:
        """``acro_constants`` of the parameter view ``pv`` (kept per view)."""
        k = self._acro_k
        if k[0] is not pv:
            thr_mid = pv.acro_thr_mid if pv.acro_thr_mid > 0.0 else pv.mot_thst_hover
            k = self._acro_k = (pv, acro_constants(pv.acro_rp_rate_dps, pv.acro_y_rate_dps, pv.acro_rp_expo,
                                                   pv.acro_y_expo, thr_mid))
        return k[1]  # type: ignore[no-any-return]

    def _angle_rates(self, roll_t: float, pitch_t: float, yaw_rate_t: float, dt: float,
                     q_target: tuple[float, float, float, float] | None = None) -> tuple[float, float, float]:
        """Attitude controller: sqrt_controller on the body-frame attitude error + yaw-rate feedforward."""
        pv = self.params.view
        c = self._c
        c.yaw_tgt = geo.wrap_pi(c.yaw_tgt + yaw_rate_t * dt)
        q_t = q_target if q_target is not None else _q_from_euler(roll_t, pitch_t, c.yaw_tgt)
        q = _q_from_euler(*self._euler)
        e = _rotvec(geo.qmul(_qconj(q), q_t))  # body-frame (FRD) error rotation
        out = []
        for i in range(3):
            acc = math.radians(pv.accel_max_rpy_cdss[i] / 100.0)
            out.append(sqrt_controller(e[i], pv.ang_p_rpy[i], acc, 0.0))
        ff = geo.body_rates_from_euler_rates(self._euler, (0.0, 0.0, yaw_rate_t))
        return (out[0] + ff[0], out[1] + ff[1], out[2] + ff[2])

    def _boost(self, thr: float) -> float:
        """``get_throttle_boost``: 1/cos(tilt), faded out when inverted."""
        if not self.params.view.angle_boost:
            return thr
        ct = math.cos(self._euler[0]) * math.cos(self._euler[1])
        inverted = _clamp(10.0 * ct, 0.0, 1.0)
        return thr * inverted / _clamp(ct, 0.5, 1.0)

    def _pilot_lean(self) -> tuple[float, float, float]:
        pv = self.params.view
        r_in, p_in = self._sticks[0], self._sticks[1]
        total = math.hypot(r_in, p_in)
        if total > 1.0:
            r_in, p_in = r_in / total, p_in / total
        amax = math.radians(pv.angle_max_cd / 100.0)
        yaw_rate = math.radians(pv.pilot_y_rate_dps) * input_expo(self._sticks[2], pv.pilot_y_expo)
        return r_in * amax, p_in * amax, yaw_rate

    def _run_stabilize(self, dt: float) -> None:
        pv = self.params.view
        if self._throttle_zero():
            self._c.yaw_tgt = self._euler[2]
            self.flight = FlightInputs(armed=True, throttle_01=0.0)
            return
        r, p, yr = self._pilot_lean()
        rates = self._angle_rates(r, p, yr, dt)
        thr = self._boost(pilot_desired_throttle(self._thr_in, pv.mot_thst_hover))
        self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates, throttle_01=_clamp(thr, 0.0, 1.0))

    def _vertical(self, st: PhysicsState, climb_m_s: float, dt: float, hold_alt: bool,
                  accel_m_s2: float = 0.0) -> float:
        """Simplified position-z controller: z target -> velocity (PSC_POSZ_P) -> accel (PI, PSC_VELZ_*).
        ``accel_m_s2`` > 0: the climb-rate target moves towards ``climb_m_s`` at most that fast (ALT_HOLD's
        PILOT_ACCEL_Z, ``set_pos_target_z_from_climb_rate``, its acceleration fed forward: full stick from a hover
        asks 1 + 2.5/9.81 = 1.25x hover, as SITL; the stick centred, the target decelerates to a stop and ALT_HOLD
        holds where it stopped, as SITL: 3 cm above it, not the 18 cm of an instant stop)."""
        pv = self.params.view
        c = self._c
        z, vz = st.p_enu_m[2], st.v_enu_m_s[2]
        a_ff = 0.0
        if hold_alt:
            if accel_m_s2 > 0.0:
                prev = c.vz_tgt_m_s
                c.vz_tgt_m_s = _clamp(climb_m_s, prev - accel_m_s2 * dt, prev + accel_m_s2 * dt)
                a_ff = (c.vz_tgt_m_s - prev) / dt if dt > 0.0 else 0.0  # the shaped target's acceleration, fed forward
            else:
                c.vz_tgt_m_s = climb_m_s
            c.z_tgt_m += c.vz_tgt_m_s * dt
            # keep the target reachable (ArduPilot limits the position error)
            c.z_tgt_m = _clamp(c.z_tgt_m, z - 1.0, z + 1.0)
            v_sp = c.vz_tgt_m_s + pv.posz_p * (c.z_tgt_m - z)
        else:
            v_sp = climb_m_s
        ev = v_sp - vz
        c.velz_i = _clamp(c.velz_i + pv.velz_i * ev * dt, -0.5 * GRAVITY_M_S2, 0.5 * GRAVITY_M_S2)
        a = pv.velz_p * ev + c.velz_i + a_ff
        return _clamp(self._boost(pv.mot_thst_hover * (1.0 + a / GRAVITY_M_S2)), 0.0, 1.0)

    def _run_alt_hold(self, st: PhysicsState, dt: float) -> None:
        climb = self._pilot_climb_rate_m_s()
        if st.on_ground and climb <= 0.0:
            # landed: ground idle, targets follow the vehicle
            self._c.z_tgt_m = st.p_enu_m[2]
            self._c.vz_tgt_m_s = 0.0
            self._c.velz_i = 0.0
            self._c.yaw_tgt = self._euler[2]
            self.flight = FlightInputs(armed=True, throttle_01=0.0)
            return
        r, p, yr = self._pilot_lean()
        rates = self._angle_rates(r, p, yr, dt)
        acc = self.params.view.pilot_accel_z_cm_s2 / 100.0
        self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates,
                                   throttle_01=self._vertical(st, climb, dt, hold_alt=True, accel_m_s2=acc))

    def _run_land(self, st: PhysicsState, dt: float) -> None:
        rates = self._angle_rates(0.0, 0.0, 0.0, dt)
        if self._t.land_complete and st.on_ground:  # the land detector fired: spooling down to ground idle
            self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates, throttle_01=0.0)
            return
        if self._now_s < self._t.land_pause_until_s and self.mode == _LAND:  # a failsafe's LAND: the pause
            thr = self._vertical(st, 0.0, dt, hold_alt=True)
        else:
            thr = self._vertical(st, -self.params.view.land_speed_cm_s / 100.0, dt, hold_alt=False)
        self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates, throttle_01=thr)

    def _run_guided_nogps(self, st: PhysicsState, dt: float) -> None:
        g = self._guided
        if g is None or self._now_s - g.t_s > self.params.view.guid_timeout_s:
            # no target yet / timed out: level, hold altitude (ArduCopter's guided angle timeout)
            rates = self._angle_rates(0.0, 0.0, 0.0, dt)
            self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates,
                                       throttle_01=self._vertical(st, 0.0, dt, hold_alt=True))
            return
        if g.q_ned_frd is not None:
            rates = self._angle_rates(0.0, 0.0, 0.0, 0.0, q_target=g.q_ned_frd)
            rates = (rates[0] + g.rates_frd_rad_s[0], rates[1] + g.rates_frd_rad_s[1],
                     rates[2] + g.rates_frd_rad_s[2])
        else:
            rates = g.rates_frd_rad_s
            self._c.yaw_tgt = self._euler[2]
        if g.thrust_01 is not None:
            thr = g.thrust_01
            self._c.z_tgt_m = st.p_enu_m[2]
        else:
            thr = self._vertical(st, g.climb_m_s, dt, hold_alt=True)
        self.flight = FlightInputs(armed=True, rate_sp_frd_rad_s=rates, throttle_01=thr)

    def _servo_out(self, servo: int) -> int:
        """SERVO6/7: the last DO_SET_SERVO, else RC6/RC7 passed through and constrained to SERVOn_MIN/MAX as
        ArduPilot's output stage does (0: no signal, the servo holds)."""
        cmd = self._servo_pwm[servo - 1]
        if cmd:
            return cmd
        rc = self._rc[servo - 1]
        if rc == 0:
            return 0
        pv = self.params.view
        return (pv.servo6_range if servo == 6 else pv.servo7_range).constrain(rc)


# ---------------------------------------------------------------------------------------------
# quaternion helpers (NED/FRD, w x y z)
# ---------------------------------------------------------------------------------------------
Q = tuple[float, float, float, float]


def _q_from_euler(roll: float, pitch: float, yaw: float) -> Q:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def _qconj(a: Q) -> Q:
    return (a[0], -a[1], -a[2], -a[3])


def _rotvec(q: Q) -> tuple[float, float, float]:
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2 * x, 2 * y, 2 * z)
    ang = 2.0 * math.atan2(s, w)
    return (x / s * ang, y / s * ang, z / s * ang)


def _q_ned_frd(q_enu_flu: Q) -> Q:
    """q (FRD -> NED) from q (FLU -> ENU): q_ned_enu ⊗ q ⊗ q_flu_frd (both 180° rotations)."""
    s = math.sqrt(0.5)
    q_ne = (0.0, s, s, 0.0)  # ENU -> NED: 180° about (1, 1, 0)/√2
    q_fl = (0.0, 1.0, 0.0, 0.0)  # FRD -> FLU: 180° about x
    return geo.qmul(geo.qmul(q_ne, q_enu_flu), q_fl)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]
