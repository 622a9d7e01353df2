"""RC backend, ``link.rc_rate_error_feedback``: the rate sticks' rounding residue is carried into the next command.

One microsecond of rate stick is ~0.5 deg/s (ACRO_RP_RATE 360 deg/s over 480 us, expo 0.3), about the size of the
rates a hover asks for. Rounded alone, a demand under half a step is flown as 0 for as long as it lasts (the attitude
drifts until the feedback grows past the step); with the residue carried, the flown rates average to the demanded
ones and their integral (the attitude) stays within a couple of steps x one period of the demanded one.
"""

from __future__ import annotations

import math

from groundstation.interfaces import RateThrustCommand
from groundstation.link.backends import RcOverrideBackend
from groundstation.link.config import AcroRates, LinkConfig

ACRO = AcroRates(rp_rate_deg_s=360.0, y_rate_deg_s=202.5, rp_expo=0.3, y_expo=0.0)


def _backend(feedback: bool) -> RcOverrideBackend:
    return RcOverrideBackend(LinkConfig(rc_rate_error_feedback=feedback), ACRO, 0.39)


def _step_rad_s() -> float:
    """One microsecond of roll stick at the centre, as ArduCopter flies it (rad/s)."""
    b = _backend(False)
    big = b.encode(RateThrustCommand((0.2, 0.0, 0.0), 14.0))
    return abs(big.rates_frd_rad_s[0]) / (big.pwm_us[0] - 1520)


def _fly(feedback: bool, rates_flu: tuple[float, float, float], n: int) -> list[tuple[float, float, float]]:
    b = _backend(feedback)
    out = []
    for _ in range(n):
        rc = b.encode(RateThrustCommand(rates_flu, 14.0))
        p, q, r = rc.rates_frd_rad_s
        out.append((p, -q, -r))  # FRD -> FLU
    return out


def test_a_rate_under_half_a_step_is_flown_on_average() -> None:
    step = _step_rad_s()
    demand = (0.3 * step, -0.45 * step, 0.2 * step)
    n = 200
    plain = _fly(False, demand, n)
    fed = _fly(True, demand, n)
    assert all(f == (0.0, 0.0, 0.0) for f in plain)  # rounded alone: never flown
    for i in range(3):
        mean = sum(f[i] for f in fed) / n
        assert math.isclose(mean, demand[i], rel_tol=0.02), (i, mean, demand[i])
        # the flown rate's integral stays within two steps of the demanded one's (here over n ticks)
        acc = 0.0
        for f in fed:
            acc += f[i] - demand[i]
            assert abs(acc) <= 2.0 * step + 1e-12


def test_large_rates_are_unchanged_and_saturation_does_not_wind_up() -> None:
    step = _step_rad_s()
    fed, plain = _backend(True), _backend(False)
    for w in ((1.0, -0.5, 0.3), (40.0, 0.0, 0.0), (40.0, 0.0, 0.0), (0.0, 0.0, 0.0)):
        a = fed.encode(RateThrustCommand(w, 14.0)).rates_frd_rad_s
        b = plain.encode(RateThrustCommand(w, 14.0)).rates_frd_rad_s
        for x, y in zip(a, b, strict=True):
            assert abs(x - y) <= 2.5 * step  # at most the bounded residue apart
    # after the saturated demand, a zero demand is flown as zero within a tick or two (no wound-up residue)
    rates = [fed.encode(RateThrustCommand((0.0, 0.0, 0.0), 14.0)).rates_frd_rad_s for _ in range(3)]
    assert rates[-1] == (0.0, 0.0, 0.0)


def test_throttle_low_clears_the_residue() -> None:
    step = _step_rad_s()
    b = _backend(True)
    b.encode(RateThrustCommand((0.4 * step, 0.0, 0.0), 14.0))
    b.throttle_low()
    assert b.encode(RateThrustCommand((0.0, 0.0, 0.0), 14.0)).rates_frd_rad_s == (0.0, 0.0, 0.0)
