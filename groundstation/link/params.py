"""Preflight check of the ArduCopter parameters the command backends depend on (issue 4).

Pure: takes the values read from the vehicle (name -> value, ArduPilot's own units) and the link
settings, returns a typed report: clear issues, the fixes to PARAM_SET if the user opted in, and the
effective ACRO rates / thrust model the backends must use.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from enum import StrEnum

from groundstation.link.config import AcroRates, CommandBackendKind, LinkConfig, PwmRange, ThrottlePwm

GUID_OPTIONS_THRUST_AS_THRUST = 1 << 3  # "SetAttitudeTarget interprets Thrust As Thrust"


class Severity(StrEnum):
    WARNING = "warning"  # flyable, but the operator should know
    ERROR = "error"  # flying would be wrong or unsafe: preflight fails


@dataclass(frozen=True, slots=True)
class ParamIssue:
    name: str
    value: float | None  # as read; None: not read
    severity: Severity
    message: str
    fix: float | None = None  # value PARAM_SET would write when fixing is enabled; None: no automatic fix


@dataclass(frozen=True, slots=True)
class PreflightReport:
    issues: tuple[ParamIssue, ...]
    acro: AcroRates  # rates/expo the RC backend uses (the vehicle's, or the settings' override)
    hover_throttle: float  # MOT_THST_HOVER in use (thrust model)
    thrust_expo: float  # MOT_THST_EXPO in use
    throttle_mid: float  # mid-stick throttle of ACRO's curve: ACRO_THR_MID if > 0, else MOT_THST_HOVER
    roll_pwm: PwmRange  # RC calibration the sticks use (the vehicle's, or the settings')
    pitch_pwm: PwmRange
    yaw_pwm: PwmRange
    throttle_pwm: ThrottlePwm

    @property
    def ok(self) -> bool:
        return not any(i.severity is Severity.ERROR for i in self.issues)

    def fixes(self) -> tuple[tuple[str, float], ...]:
        return tuple((i.name, i.fix) for i in self.issues if i.fix is not None)

    def summary(self) -> str:
        if not self.issues:
            return "preflight: parameters ok"
        return "; ".join(f"{i.severity.value.upper()} {i.name}: {i.message}" for i in self.issues)


FS_GCS_LAND = 5.0  # FS_GCS_ENABLE: Land
FS_THR_LAND = 3.0  # FS_THR_ENABLE: always Land
FS_OPTIONS_CONTINUE_GUIDED_RC = 1 << 2  # FS_OPTIONS bit 2: continue in Guided on RC failsafe
FS_OPTIONS_CONTINUE_PILOT_GCS = 1 << 4  # bit 4 (default 16): continue in pilot modes (ACRO) on GCS failsafe
_FS_OPTIONS_BAD = FS_OPTIONS_CONTINUE_GUIDED_RC | FS_OPTIONS_CONTINUE_PILOT_GCS
STATION_FAILSAFE_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "FS_THR_ENABLE", "EK3_GYRO_P_NSE",
                           "EK3_NOAID_M_NSE")
# EK3_GYRO_P_NSE at least this (ArduCopter's default 0.015): a dead station's vehicle lands in LAND on ArduCopter's
# own level, its EKF attitude, which without position aiding lags the gyro drift (SITL: 0.35-0.5 deg off, 0.67-0.80
# m of drift without a receiver; with 0.05: 0.22 deg, 0.40-0.49 m; docs/reliability.md §Station death)
EK3_GYRO_P_NSE_MIN = 0.05
# EK3_NOAID_M_NSE at most this (default 10 m; ArduCopter's minimum 0.5): the position uncertainty the EKF allows
# without aiding; an indoor vehicle the station holds within centimetres: its tilt is corrected harder (SITL, with
# the gyro noise above: 0.10 deg off in LAND, 0.26 m of drift)
EK3_NOAID_M_NSE_MAX = 0.5


def preflight_param_names(cfg: LinkConfig) -> tuple[str, ...]:
    """The parameters read on connect for this configuration (backend-specific: the attitude-target backend
    never uses ACRO, so its parameters are neither read nor checked)."""
    names = ["MOT_THST_HOVER", "MOT_THST_EXPO", *(STATION_FAILSAFE_PARAMS if cfg.station_failsafe_required else ())]
    if cfg.backend is CommandBackendKind.RC_OVERRIDE:
        names += ["ACRO_RP_RATE", "ACRO_Y_RATE", "ACRO_RP_EXPO", "ACRO_Y_EXPO", "ACRO_TRAINER", "RC_OVERRIDE_TIME",
                  "ACRO_THR_MID"]
        if cfg.station_failsafe_required:
            names.append("RC_FS_TIMEOUT")
        ch = cfg.channels
        for n in (ch.roll, ch.pitch, ch.yaw):
            names += [f"RC{n}_MIN", f"RC{n}_MAX", f"RC{n}_TRIM", f"RC{n}_DZ"]
        names += [f"RC{ch.throttle}_MIN", f"RC{ch.throttle}_MAX", f"RC{ch.throttle}_DZ"]
    else:
        names.append("GUID_OPTIONS")
    return tuple(names)


def check_params(values: Mapping[str, float], cfg: LinkConfig) -> PreflightReport:
    issues: list[ParamIssue] = []

    def get(name: str) -> float | None:
        v = values.get(name)
        if v is None:
            issues.append(ParamIssue(name, None, Severity.WARNING, "not read from the vehicle; using the settings"))
        return v

    rc = cfg.backend is CommandBackendKind.RC_OVERRIDE
    # ACRO rates and expo (the RC backend only): the vehicle's values unless the settings override them.
    read = {n: get(n) if rc else None for n in ("ACRO_RP_RATE", "ACRO_Y_RATE", "ACRO_RP_EXPO", "ACRO_Y_EXPO")}
    default = AcroRates()
    if not rc:
        acro = cfg.acro if cfg.acro is not None else default
    elif cfg.acro is None:
        rp = read["ACRO_RP_RATE"] if read["ACRO_RP_RATE"] is not None else default.rp_rate_deg_s
        yr = read["ACRO_Y_RATE"] if read["ACRO_Y_RATE"] is not None else default.y_rate_deg_s
        rpe = read["ACRO_RP_EXPO"] if read["ACRO_RP_EXPO"] is not None else default.rp_expo
        ye = read["ACRO_Y_EXPO"] if read["ACRO_Y_EXPO"] is not None else default.y_expo
        for name, v in (("ACRO_RP_RATE", rp), ("ACRO_Y_RATE", yr)):
            if v <= 0.0:
                issues.append(ParamIssue(name, v, Severity.ERROR, f"{v:g} deg/s: ACRO would not rotate"))
        for name, e in (("ACRO_RP_EXPO", rpe), ("ACRO_Y_EXPO", ye)):
            if not -0.5 <= e <= 0.95:
                issues.append(ParamIssue(name, e, Severity.ERROR, f"expo {e:g} outside [-0.5, 0.95]", fix=0.0))
            elif e != 0.0:
                issues.append(ParamIssue(name, e, Severity.WARNING, f"expo {e:g}: compensated by the RC backend "
                                         "(inverse expo); 0 is simpler", fix=0.0))
        rp, yr = max(rp, 1.0), max(yr, 1.0)
        rpe, ye = min(0.95, max(-0.5, rpe)), min(0.95, max(-0.5, ye))
        acro = AcroRates(rp_rate_deg_s=min(rp, 1080.0), y_rate_deg_s=min(yr, 1080.0), rp_expo=rpe, y_expo=ye)
    else:
        acro = cfg.acro
        want = {"ACRO_RP_RATE": acro.rp_rate_deg_s, "ACRO_Y_RATE": acro.y_rate_deg_s,
                "ACRO_RP_EXPO": acro.rp_expo, "ACRO_Y_EXPO": acro.y_expo}
        for name, w in want.items():
            got = read[name]
            if got is not None and abs(got - w) > 1e-3 * max(1.0, abs(w)):
                issues.append(ParamIssue(name, got, Severity.ERROR, f"vehicle has {got:g}, settings override {w:g}: "
                                         "the stick scaling would be wrong", fix=w))
    if rc:
        res = acro.rp_rate_deg_s / 400.0  # deg/s per microsecond of stick travel (~400 us per half stick)
        if res > 1.5:
            issues.append(ParamIssue("ACRO_RP_RATE", acro.rp_rate_deg_s, Severity.WARNING,
                                     f"coarse: about {res:.1f} deg/s per PWM microsecond"))
        trainer = get("ACRO_TRAINER")
        if trainer is not None and trainer != 0.0:
            issues.append(ParamIssue("ACRO_TRAINER", trainer, Severity.ERROR,
                                     f"{trainer:g}: the trainer levels/limits the attitude; the controller needs "
                                     "pure rate control (0)", fix=0.0))
    if cfg.station_failsafe_required:
        _station_failsafe(issues, get, cfg)

    hover = cfg.thrust.hover_throttle
    expo = cfg.thrust.thrust_expo
    v_hover = get("MOT_THST_HOVER")
    v_expo = get("MOT_THST_EXPO")
    if cfg.thrust_params_from_vehicle:
        if v_hover is not None:
            if not 0.125 <= v_hover <= 0.6875:
                issues.append(ParamIssue("MOT_THST_HOVER", v_hover, Severity.WARNING,
                                         f"{v_hover:g} outside ArduCopter's [0.125, 0.6875]: clamped"))
            hover = min(0.6875, max(0.125, v_hover))
        if v_expo is not None:
            expo = min(1.0, max(-1.0, v_expo))

    if cfg.backend is CommandBackendKind.RC_OVERRIDE:
        t = get("RC_OVERRIDE_TIME")
        if t is not None:
            if t == 0.0:
                issues.append(ParamIssue("RC_OVERRIDE_TIME", t, Severity.ERROR, "0 disables RC overrides",
                                         fix=cfg.rc_override_time_s))
            elif t < 0.0:
                issues.append(ParamIssue("RC_OVERRIDE_TIME", t, Severity.ERROR, f"{t:g}: overrides never time out, "
                                         "a dead ground station would keep the last command",
                                         fix=cfg.rc_override_time_s))
            elif t > 3.0 and not cfg.station_failsafe_required:
                issues.append(ParamIssue("RC_OVERRIDE_TIME", t, Severity.WARNING, f"{t:g} s: a lost link keeps the "
                                         "last command that long", fix=cfg.rc_override_time_s))
            elif t > cfg.rc_override_time_s + 1e-6 and cfg.station_failsafe_required:
                issues.append(ParamIssue("RC_OVERRIDE_TIME", t, Severity.ERROR, f"{t:g} s: a dead station's last "
                                         f"sticks are flown that long, then a receiver's (throttle low: the vehicle "
                                         f"drops); at most {cfg.rc_override_time_s:g} s (link.rc_override_time_s)",
                                         fix=cfg.rc_override_time_s))
        ch = cfg.channels
        rc_ranges = [_rc_range(issues, values, n, rng, axis, cfg.rc_calibration_from_vehicle)
                     for n, rng, axis in ((ch.roll, cfg.roll_pwm, "roll"), (ch.pitch, cfg.pitch_pwm, "pitch"),
                                          (ch.yaw, cfg.yaw_pwm, "yaw"))]
        roll_pwm, pitch_pwm, yaw_pwm = rc_ranges
        throttle_pwm = _throttle_range(issues, values, ch.throttle, cfg.throttle_pwm, cfg.rc_calibration_from_vehicle)
        thr_mid_v = values.get("ACRO_THR_MID")
        throttle_mid = thr_mid_v if thr_mid_v is not None and thr_mid_v > 0.0 else hover
    else:
        roll_pwm, pitch_pwm, yaw_pwm, throttle_pwm = cfg.roll_pwm, cfg.pitch_pwm, cfg.yaw_pwm, cfg.throttle_pwm
        throttle_mid = hover
        g = get("GUID_OPTIONS")
        if g is not None and not int(g) & GUID_OPTIONS_THRUST_AS_THRUST:
            issues.append(ParamIssue("GUID_OPTIONS", g, Severity.ERROR, "bit 3 (thrust as thrust) is clear: "
                                     "ArduCopter would read the thrust as a climb rate",
                                     fix=float(int(g) | GUID_OPTIONS_THRUST_AS_THRUST)))
    if not cfg.fix_params:  # say how to fix it: the station writes every fix when allowed to
        issues = [replace(i, message=f"{i.message} (link.fix_params=true sets {i.name}={i.fix:g})")
                  if i.fix is not None and i.severity is Severity.ERROR else i for i in issues]
    return PreflightReport(issues=tuple(issues), acro=acro, hover_throttle=hover, thrust_expo=expo,
                           throttle_mid=throttle_mid, roll_pwm=roll_pwm, pitch_pwm=pitch_pwm, yaw_pwm=yaw_pwm,
                           throttle_pwm=throttle_pwm)


def _station_failsafe(issues: list[ParamIssue], get: Callable[[str], float | None], cfg: LinkConfig) -> None:
    """A station that dies (killed, crashed, its computer off) must leave a vehicle that lands by itself
    (docs/reliability.md §Station death): ArduCopter's GCS failsafe set to LAND, soon (``FS_GCS_TIMEOUT`` at most
    ``link.gcs_failsafe_timeout_s``; with the RC backend it fires before RC_OVERRIDE_TIME ends and clears the
    overrides, so a receiver's throttle-low sticks never fly), not continued in ACRO (FS_OPTIONS bit 4, set by
    default) nor in Guided; and the radio failsafe lands too: without a receiver (RC backend) it comes
    ``RC_FS_TIMEOUT`` (at most ``link.rc_failsafe_timeout_s``) after the last override, before the GCS failsafe."""
    v = get("FS_GCS_ENABLE")
    if v is not None and v != FS_GCS_LAND:
        issues.append(ParamIssue("FS_GCS_ENABLE", v, Severity.ERROR, f"{v:g}: a dead station must leave a vehicle "
                                 "that lands by itself (5: Land; RTL needs a position the vehicle does not have "
                                 "indoors)", fix=FS_GCS_LAND))
    v = get("FS_GCS_TIMEOUT")
    if v is not None and not 0.0 < v <= cfg.gcs_failsafe_timeout_s + 1e-6:
        issues.append(ParamIssue("FS_GCS_TIMEOUT", v, Severity.ERROR, f"{v:g} s: the last command is flown that "
                                 f"long after the station died; at most {cfg.gcs_failsafe_timeout_s:g} s "
                                 "(link.gcs_failsafe_timeout_s)", fix=cfg.gcs_failsafe_timeout_s))
    v = get("FS_OPTIONS")
    if v is not None and int(v) & _FS_OPTIONS_BAD:
        issues.append(ParamIssue("FS_OPTIONS", v, Severity.ERROR, f"{int(v)}: bit 4 (continue in pilot modes such "
                                 "as ACRO on GCS failsafe) or bit 2 (continue in Guided on RC failsafe) keeps a "
                                 "dead station's vehicle flying", fix=float(int(v) & ~_FS_OPTIONS_BAD)))
    if cfg.backend is CommandBackendKind.RC_OVERRIDE:
        # without a receiver the overrides are the only RC input: ArduCopter's radio failsafe comes RC_FS_TIMEOUT
        # after the last one (it keeps the last sticks until then, and the GCS failsafe comes later); with one, the
        # receiver's frames keep it off and the GCS failsafe lands the vehicle
        v = get("RC_FS_TIMEOUT")
        if v is not None and not 0.0 < v <= cfg.rc_failsafe_timeout_s + 1e-6:
            issues.append(ParamIssue("RC_FS_TIMEOUT", v, Severity.ERROR, f"{v:g} s: without a receiver a dead "
                                     "station's last sticks are flown that long (the vehicle picks up speed it "
                                     "cannot brake without a position); at most "
                                     f"{cfg.rc_failsafe_timeout_s:g} s (link.rc_failsafe_timeout_s)",
                                     fix=cfg.rc_failsafe_timeout_s))
    v = get("EK3_GYRO_P_NSE")
    if v is not None and not v >= EK3_GYRO_P_NSE_MIN - 1e-9:
        issues.append(ParamIssue("EK3_GYRO_P_NSE", v, Severity.WARNING, f"{v:g}: after a station death ArduCopter "
                                 "lands on its own level, and without a position its EKF tilt lags the gyro drift "
                                 f"(the vehicle drifts on the error); {EK3_GYRO_P_NSE_MIN:g} halves it (not for an EKF "
                                 "with a position source, tuned for it)", fix=EK3_GYRO_P_NSE_MIN))
    v = get("EK3_NOAID_M_NSE")
    if v is not None and not v <= EK3_NOAID_M_NSE_MAX + 1e-9:
        issues.append(ParamIssue("EK3_NOAID_M_NSE", v, Severity.WARNING, f"{v:g} m: without a position the EKF "
                                 "corrects its tilt by the vehicle staying where it is, this loosely; the station "
                                 f"holds it within centimetres: {EK3_NOAID_M_NSE_MAX:g} m (with EK3_GYRO_P_NSE "
                                 f"{EK3_GYRO_P_NSE_MIN:g}) quarters the level error a dead station's LAND drifts on",
                                 fix=EK3_NOAID_M_NSE_MAX))
    v = get("FS_THR_ENABLE")
    if v is not None and v == 0.0:
        issues.append(ParamIssue("FS_THR_ENABLE", v, Severity.ERROR, "0: no radio failsafe (without a receiver "
                                 "it is what lands the vehicle when the overrides stop)", fix=FS_THR_LAND))
    elif v is not None and v != FS_THR_LAND:
        issues.append(ParamIssue("FS_THR_ENABLE", v, Severity.WARNING, f"{v:g}: the radio failsafe tries RTL "
                                 "(or SmartRTL) first, which fails without a position, then lands; 3 lands at once",
                                 fix=FS_THR_LAND))


def _rc_range(issues: list[ParamIssue], values: Mapping[str, float], n: int, rng: PwmRange, axis: str,
              from_vehicle: bool) -> PwmRange:
    """The stick calibration in use: the vehicle's RCn_* when read and allowed, else the settings'."""
    want = {"MIN": rng.min_us, "MAX": rng.max_us, "TRIM": rng.trim_us, "DZ": rng.deadzone_us}
    got = {k: values.get(f"RC{n}_{k}") for k in want}
    if from_vehicle and all(v is not None for v in got.values()):
        try:
            return PwmRange(min_us=int(round(got["MIN"])), max_us=int(round(got["MAX"])),  # type: ignore[arg-type]
                            trim_us=int(round(got["TRIM"])), deadzone_us=int(round(got["DZ"])))  # type: ignore[arg-type]
        except ValueError as exc:
            issues.append(ParamIssue(f"RC{n}_MIN", got["MIN"], Severity.ERROR, f"{axis} RC calibration unusable: "
                                     f"{_first_error(exc)}"))
            return rng
    for k, w in want.items():
        v = got[k]
        if v is not None and int(round(v)) != w:
            issues.append(ParamIssue(f"RC{n}_{k}", v, Severity.WARNING, f"vehicle {v:g} us, settings {w} us: the "
                                     f"{axis} stick mapping assumes the settings (fix the settings to match)"))
    return rng


def _throttle_range(issues: list[ParamIssue], values: Mapping[str, float], n: int, rng: ThrottlePwm,
                    from_vehicle: bool) -> ThrottlePwm:
    want = {"MIN": rng.min_us, "MAX": rng.max_us, "DZ": rng.deadzone_us}
    got = {k: values.get(f"RC{n}_{k}") for k in want}
    if from_vehicle and all(v is not None for v in got.values()):
        try:
            return ThrottlePwm(min_us=int(round(got["MIN"])), max_us=int(round(got["MAX"])),  # type: ignore[arg-type]
                               deadzone_us=int(round(got["DZ"])))  # type: ignore[arg-type]
        except ValueError as exc:
            issues.append(ParamIssue(f"RC{n}_MIN", got["MIN"], Severity.ERROR, f"throttle RC calibration unusable: "
                                     f"{_first_error(exc)}"))
            return rng
    for k, w in want.items():
        v = got[k]
        if v is not None and int(round(v)) != w:
            issues.append(ParamIssue(f"RC{n}_{k}", v, Severity.WARNING, f"vehicle {v:g} us, settings {w} us: the "
                                     "throttle mapping assumes the settings (fix the settings to match)"))
    return rng


def _first_error(exc: ValueError) -> str:
    errors = getattr(exc, "errors", None)
    if callable(errors):
        errs = errors()
        if errs:
            return str(errs[0].get("msg", exc))
    return str(exc)
