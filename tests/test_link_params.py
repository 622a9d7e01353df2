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
    "FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": 0.3, "FS_OPTIONS": 0.0, "FS_THR_ENABLE": 3.0, "RC_FS_TIMEOUT": 0.2,
    "EK3_GYRO_P_NSE": 0.05, "EK3_NOAID_M_NSE": 0.5,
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
    # longer than 1 s: a dead station's last sticks are flown that long, then a receiver's throttle-low ones
    # (ArduCopter SITL, issue 14: 3 s flew 1.9 m of stale rates, then dropped at 4.2 m/s): an error now
    r = check_params({**GOOD, "RC_OVERRIDE_TIME": 3.0}, LinkConfig())
    assert not r.ok and names(r) == {"RC_OVERRIDE_TIME"} and r.fixes() == (("RC_OVERRIDE_TIME", 1.0),)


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


def test_attitude_target_backend_neither_reads_nor_checks_acro() -> None:
    """Issue 14 problem 4: GUIDED_NOGPS never uses ACRO, so ACRO_TRAINER 2 (ArduCopter's default) is no error and
    fix_params does not rewrite ACRO parameters."""
    cfg = LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET, fix_params=True)
    assert not any(n.startswith("ACRO_") for n in preflight_param_names(cfg))
    r = check_params({**GOOD, "ACRO_TRAINER": 2.0, "ACRO_RP_EXPO": 0.3, "GUID_OPTIONS": 8.0}, cfg)
    assert r.ok and r.issues == () and r.fixes() == ()
    r = check_params({**GOOD, "ACRO_TRAINER": 2.0}, LinkConfig(fix_params=True))  # the RC backend still needs 0
    assert not r.ok and ("ACRO_TRAINER", 0.0) in r.fixes()


def test_refusal_says_how_to_fix_it() -> None:
    r = check_params({**GOOD, "ACRO_TRAINER": 2.0}, LinkConfig())
    (issue,) = r.issues
    assert "link.fix_params=true" in issue.message and "ACRO_TRAINER=0" in issue.message
    r = check_params({**GOOD, "ACRO_TRAINER": 2.0}, LinkConfig(fix_params=True))  # fixing: it will be written
    assert "link.fix_params" not in r.issues[0].message


def test_station_death_failsafes_are_required() -> None:
    """Issue 14 problem 6: a station that dies must leave a vehicle that lands by itself."""
    for backend in CommandBackendKind:
        cfg = LinkConfig(backend=backend)
        assert {"FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_OPTIONS", "FS_THR_ENABLE"} <= set(preflight_param_names(cfg))
    # ArduCopter's defaults: GCS failsafe off, 5 s, continue in ACRO on GCS failsafe (16), radio failsafe RTL, 1 s
    defaults = {**GOOD, "FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "FS_OPTIONS": 16.0, "FS_THR_ENABLE": 1.0,
                "RC_FS_TIMEOUT": 1.0}
    r = check_params(defaults, LinkConfig())
    assert not r.ok
    assert dict(r.fixes()) == {"FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": 0.3, "FS_OPTIONS": 0.0, "FS_THR_ENABLE": 3.0,
                               "RC_FS_TIMEOUT": 0.2}
    assert {i.name for i in r.issues if i.severity is Severity.ERROR} == {"FS_GCS_ENABLE", "FS_GCS_TIMEOUT",
                                                                          "FS_OPTIONS", "RC_FS_TIMEOUT"}
    assert check_params({**GOOD, "FS_OPTIONS": 17.0}, LinkConfig()).fixes() == (("FS_OPTIONS", 1.0),)
    assert not check_params({**GOOD, "FS_THR_ENABLE": 0.0}, LinkConfig()).ok
    assert check_params({**GOOD, "FS_THR_ENABLE": 1.0}, LinkConfig()).ok  # RTL fails indoors, then lands: a warning


def test_a_short_radio_failsafe_is_required_with_the_rc_backend() -> None:
    """Without a receiver ArduCopter's radio failsafe comes RC_FS_TIMEOUT after the station's last override (its
    default, 1 s: 0.26 m/s picked up in SITL before LAND, 0.42-1.34 m drift); the preflight requires it short, says
    how to fix it, and reads it only where it matters (the attitude-target backend sends no overrides)."""
    r = check_params({**GOOD, "RC_FS_TIMEOUT": 1.0}, LinkConfig())
    assert not r.ok
    (issue,) = r.issues
    assert issue.name == "RC_FS_TIMEOUT" and issue.fix == 0.2 and "link.fix_params=true sets RC_FS_TIMEOUT=0.2" \
        in issue.message
    assert check_params({**GOOD, "RC_FS_TIMEOUT": 0.5}, LinkConfig(rc_failsafe_timeout_s=0.5)).ok
    att = LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET)
    assert "RC_FS_TIMEOUT" not in preflight_param_names(att)
    assert "RC_FS_TIMEOUT" not in preflight_param_names(LinkConfig(station_failsafe_required=False))
    assert "RC_FS_TIMEOUT" not in names(check_params({**GOOD, "RC_FS_TIMEOUT": 1.0, "GUID_OPTIONS": 8.0}, att))


def test_the_ekf_settings_that_cut_a_dead_stations_drift_are_recommended_with_a_fix() -> None:
    """ArduCopter's LAND without a position flies its EKF's level; with EK3_GYRO_P_NSE and EK3_NOAID_M_NSE at their
    defaults (0.015, 10 m) that lagged SITL's gyro drift by 0.39-0.41 deg (0.67-0.80 m of drift without a
    receiver); with 0.05 by 0.21-0.25 deg, with 0.5 m as well by 0.10 deg (0.26 m). Warnings (flyable: the vehicle
    still lands), written by fix_params, for both backends."""
    for backend in CommandBackendKind:
        cfg = LinkConfig(backend=backend)
        assert "EK3_GYRO_P_NSE" in preflight_param_names(cfg)
        extra = {"GUID_OPTIONS": 8.0} if backend is CommandBackendKind.ATTITUDE_TARGET else {}
        assert "EK3_NOAID_M_NSE" in preflight_param_names(cfg)
        r = check_params({**GOOD, **extra, "EK3_GYRO_P_NSE": 0.015, "EK3_NOAID_M_NSE": 10.0}, cfg)
        assert r.ok and r.fixes() == (("EK3_GYRO_P_NSE", 0.05), ("EK3_NOAID_M_NSE", 0.5))
        assert {i.severity for i in r.issues} == {Severity.WARNING}
    assert check_params({**GOOD, "EK3_GYRO_P_NSE": 0.08}, LinkConfig()).issues == ()


def test_gcs_failsafe_must_end_before_the_overrides() -> None:
    import pytest
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="gcs_failsafe_timeout_s"):
        LinkConfig(gcs_failsafe_timeout_s=0.8, rc_override_time_s=1.0)
    LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET, gcs_failsafe_timeout_s=0.8)  # no overrides: any order
