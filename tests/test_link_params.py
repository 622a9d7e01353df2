"""Preflight parameter checks (pure): clear issues, fixes, effective ACRO rates / thrust model."""

from __future__ import annotations

from groundstation.link.config import AcroRates, CommandBackendKind, LinkConfig
from groundstation.link.params import Severity, check_params, preflight_param_names

GOOD = {
    "ACRO_RP_RATE": 360.0, "ACRO_Y_RATE": 202.5, "ACRO_RP_EXPO": 0.0, "ACRO_Y_EXPO": 0.0, "ACRO_TRAINER": 0.0,
    "MOT_THST_HOVER": 0.42, "MOT_THST_EXPO": 0.6, "RC_OVERRIDE_TIME": 1.0,
    "RC1_MIN": 1100, "RC1_MAX": 1900, "RC1_TRIM": 1500, "RC1_DZ": 20,
    "RC2_MIN": 1100, "RC2_MAX": 1900, "RC2_TRIM": 1500, "RC2_DZ": 20,
    "RC4_MIN": 1100, "RC4_MAX": 1900, "RC4_TRIM": 1500, "RC4_DZ": 20,
    "RC3_MIN": 1100, "RC3_MAX": 1900, "RC3_DZ": 30,
}


def names(report) -> set[str]:  # type: ignore[no-untyped-def]
    return {i.name for i in report.issues}


def test_good_vehicle_passes_and_its_values_are_used() -> None:
    r = check_params(GOOD, LinkConfig())
    assert r.ok and r.issues == ()
    assert r.acro == AcroRates(rp_rate_deg_s=360.0, y_rate_deg_s=202.5)
    assert r.hover_throttle == 0.42 and r.thrust_expo == 0.6
    assert set(GOOD) | {"ACRO_THR_MID"} == set(preflight_param_names(LinkConfig()))


def test_trainer_on_is_an_error_with_a_fix() -> None:
    r = check_params({**GOOD, "ACRO_TRAINER": 2.0}, LinkConfig())
    assert not r.ok
    (issue,) = r.issues
    assert issue.name == "ACRO_TRAINER" and issue.severity is Severity.ERROR and issue.fix == 0.0
    assert "ACRO_TRAINER" in r.summary()


def test_expo_is_compensated_with_a_warning() -> None:
    r = check_params({**GOOD, "ACRO_RP_EXPO": 0.3}, LinkConfig())
    assert r.ok
    assert r.acro.rp_expo == 0.3
    assert [i.severity for i in r.issues] == [Severity.WARNING]


def test_rc_override_time() -> None:
    assert not check_params({**GOOD, "RC_OVERRIDE_TIME": 0.0}, LinkConfig()).ok
    r = check_params({**GOOD, "RC_OVERRIDE_TIME": -1.0}, LinkConfig())
    assert not r.ok and r.fixes() == (("RC_OVERRIDE_TIME", 1.0),)
    r = check_params({**GOOD, "RC_OVERRIDE_TIME": 10.0}, LinkConfig())
    assert r.ok and names(r) == {"RC_OVERRIDE_TIME"}


def test_override_mismatch_is_an_error() -> None:
    cfg = LinkConfig(acro=AcroRates(rp_rate_deg_s=180.0, y_rate_deg_s=90.0))
    r = check_params(GOOD, cfg)
    assert not r.ok and {"ACRO_RP_RATE", "ACRO_Y_RATE"} <= names(r)
    assert r.acro == cfg.acro


def test_missing_params_warn_and_fall_back() -> None:
    r = check_params({}, LinkConfig())
    assert r.ok  # nothing known to be wrong, but every missing one is listed
    assert {"ACRO_RP_RATE", "ACRO_TRAINER", "RC_OVERRIDE_TIME"} <= names(r)
    assert r.acro == AcroRates()
    assert r.hover_throttle == LinkConfig().thrust.hover_throttle


def test_rc_calibration_from_the_vehicle_or_a_warning() -> None:
    r = check_params({**GOOD, "RC1_MAX": 2000, "RC3_MIN": 1000}, LinkConfig())
    assert r.ok and r.issues == ()
    assert r.roll_pwm.max_us == 2000 and r.throttle_pwm.min_us == 1000 and r.pitch_pwm.max_us == 1900
    pinned = LinkConfig(rc_calibration_from_vehicle=False)
    r = check_params({**GOOD, "RC1_MAX": 2000}, pinned)
    assert r.ok and names(r) == {"RC1_MAX"} and r.roll_pwm.max_us == 1900
    broken = check_params({**GOOD, "RC1_TRIM": 1000}, LinkConfig())  # trim at the bottom: unusable
    assert not broken.ok and broken.roll_pwm == LinkConfig().roll_pwm


def test_acro_thr_mid_sets_the_throttle_curve() -> None:
    assert check_params({**GOOD, "ACRO_THR_MID": 0.5}, LinkConfig()).throttle_mid == 0.5
    r = check_params({**GOOD, "ACRO_THR_MID": 0.0}, LinkConfig())
    assert r.throttle_mid == r.hover_throttle == 0.42


def test_attitude_target_needs_thrust_as_thrust() -> None:
    cfg = LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET)
    base = {k: v for k, v in GOOD.items() if not k.startswith("RC")}
    r = check_params({**base, "GUID_OPTIONS": 0.0}, cfg)
    assert not r.ok and r.fixes() == (("GUID_OPTIONS", 8.0),)
    assert check_params({**base, "GUID_OPTIONS": 8.0}, cfg).ok
