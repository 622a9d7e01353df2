"""The station's tune for SITL's quad (groundstation.sitl.stack.SITL_TUNE) is a valid configuration, leaves the
defaults (the thesis's, on the IRIS+) alone, and admits every reference the SITL flights fly. No SITL here."""

from __future__ import annotations

import pytest

from controllers.gains import max_reference_acceleration
from controllers.trajectory import Circle
from groundstation.estimator import EstimatorKind
from groundstation.settings import Settings, load_settings, overrides_to_dict
from groundstation.sitl.flights import CIRCLE_RAMP_S
from groundstation.sitl.stack import SITL_HOVER_THROTTLE, SITL_TUNE, StackConfig


def _tuned() -> Settings:
    return load_settings(None, overrides_to_dict(list(SITL_TUNE)))


def test_the_tune_is_valid_and_not_the_default() -> None:
    s, d = _tuned(), load_settings(None, {})
    assert s.estimator.kind is EstimatorKind.KALMAN and d.estimator.kind is EstimatorKind.MEDIAN
    assert s.gains != d.gains and s.link.rc_rate_error_feedback and not d.link.rc_rate_error_feedback
    assert d.gains.kb == 0.5 and d.gains.k_i == (1.5, 1.5, 2.0)  # the thesis's §11.1 gains stay the default


def test_the_tune_admits_the_flights_references() -> None:
    g = _tuned().gains
    a_max = max_reference_acceleration(g.flight_gains(), g.controller_config())
    lap = Circle((0.0, 0.0, 1.0), 0.5, 0.5, 12.57 + CIRCLE_RAMP_S, ramp_s=CIRCLE_RAMP_S)
    assert lap.max_accel_m_s2() < a_max
    assert 0.45 < a_max  # take-off and landing moves (a 1 m min-jerk climb at 0.5 m/s peaks at 0.41 m/s^2)


@pytest.mark.parametrize("backend", ["rc_override", "attitude_target"])
def test_stack_passes_the_tune_unless_told_not_to(backend: str, tmp_path: object) -> None:
    assert StackConfig(workdir=tmp_path, backend=backend).tune == SITL_TUNE  # type: ignore[arg-type]
    assert 0.3 < SITL_HOVER_THROTTLE[backend] < 0.39
