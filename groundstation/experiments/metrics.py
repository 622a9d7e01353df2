"""Tracking metrics of a recorded flight, per leg (pure functions: no I/O, no clocks).

A flight is a ``Trace``: per control tick, the loop time, the reference p* [10.3.1], the point the controller
tracks (the CoM of its own model: the vehicle for (a) and (c), the whole robot for (b)), the robot's CoM as
built (the CoM transform [10.2.2]/[10.2.5] with the true bar, whatever the controller believes), and the
controller's saturation flags. Errors are measured from the mocap estimate (noise included), as the thesis
measured them.

Per leg ``[t0, t0 + leg_s)`` of the §11.1 sequence:

* ``rms_m`` / ``max_m``: RMS and max of ``||p_com - p*||`` over the leg;
* ``steady_m``: RMS over the last third of the leg (the steady state after a step; on the circle leg the
  steady tracking error);
* ``settling_s``: time from the leg's start until ``||p_com - p*||`` stays below ``band_m`` to the leg's
  end (``inf``: never settled);
* ``sat_frac``: share of ticks with any component of the bounded law u_b beyond 90 % of its bound
  [4.2.26] (``ControlFlags.bounded_saturated``); ``clip_frac``: share with δ̂ at its box [5.1.10].
* the same RMS / steady / settling on the *tracked* point (``track_*``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.types import Vec3

SETTLE_BAND_M = 0.05  # settling band on ||e||, m


@dataclass(frozen=True, slots=True)
class Sample:
    """One control tick of a flight (loop clock in s, world ENU in m)."""

    t_s: float
    ref_p_m: Vec3
    tracked_p_m: Vec3  # the CoM of the controller's model (what it flies)
    com_p_m: Vec3  # the robot's CoM as built (true bar geometry), from the mocap estimate
    vehicle_p_m: Vec3  # the vehicle's mocap body
    saturated: bool  # any |u_b,i| > 90 % of its bound
    integral_clipped: bool  # any δ̂_i at its box
    delta_hat_z_m_s2: float  # integral state, z component


@dataclass(frozen=True, slots=True)
class LegMetrics:
    leg: int
    name: str
    rms_m: float
    max_m: float
    steady_m: float
    settling_s: float
    sat_frac: float
    clip_frac: float
    track_rms_m: float
    track_steady_m: float
    track_settling_s: float
    steady_z_m: float  # mean of (p_com - p*)_z over the last third (signed: the battery-sag signature)
    delta_hat_z_end_m_s2: float  # the integral state δ̂_z at the leg's end [5.1.10] (the thrust the model lacks)


def _dist(a: Vec3, b: Vec3) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def rms(values: Sequence[float]) -> float:
    """Root mean square (NaN for no values)."""
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def settling_time_s(t_s: Sequence[float], err_m: Sequence[float], t0_s: float, band_m: float) -> float:
    """Time after ``t0_s`` from which every error stays below ``band_m`` (``inf`` if the last one is outside)."""
    last_out = None
    for t, e in zip(t_s, err_m, strict=True):
        if e >= band_m:
            last_out = t
    if not err_m or err_m[-1] >= band_m:
        return math.inf
    return 0.0 if last_out is None else max(0.0, last_out - t0_s)


def leg_metrics(samples: Sequence[Sample], t0_s: float, leg_s: float, leg: int, name: str,
                band_m: float = SETTLE_BAND_M) -> LegMetrics:
    """Metrics of one leg ``[t0_s, t0_s + leg_s)`` (see the module doc). Raises ``ValueError`` when empty."""
    win = [s for s in samples if t0_s <= s.t_s < t0_s + leg_s]
    if len(win) < 3:
        raise ValueError(f"leg {leg} ({name}): only {len(win)} samples in [{t0_s:.2f}, {t0_s + leg_s:.2f}) s")
    t = [s.t_s for s in win]
    e = [_dist(s.com_p_m, s.ref_p_m) for s in win]
    et = [_dist(s.tracked_p_m, s.ref_p_m) for s in win]
    tail = [i for i, s in enumerate(win) if s.t_s >= t0_s + leg_s * 2.0 / 3.0]
    ez_tail = [win[i].com_p_m[2] - win[i].ref_p_m[2] for i in tail]
    return LegMetrics(
        leg=leg, name=name, rms_m=rms(e), max_m=max(e), steady_m=rms([e[i] for i in tail]),
        settling_s=settling_time_s(t, e, t0_s, band_m),
        sat_frac=sum(s.saturated for s in win) / len(win),
        clip_frac=sum(s.integral_clipped for s in win) / len(win),
        track_rms_m=rms(et), track_steady_m=rms([et[i] for i in tail]),
        track_settling_s=settling_time_s(t, et, t0_s, band_m),
        steady_z_m=sum(ez_tail) / len(ez_tail) if ez_tail else math.nan,
        delta_hat_z_end_m_s2=win[-1].delta_hat_z_m_s2,
    )


@dataclass(frozen=True, slots=True)
class FlightSummary:
    """Whole-sequence figures: mean over the legs of the per-leg RMS / steady errors, worst max, mean settling."""

    rms_m: float
    max_m: float
    steady_m: float
    track_rms_m: float
    track_steady_m: float
    settling_s: float  # mean over the legs that settled (inf when none did)
    settled_legs: int
    sat_frac: float
    clip_frac: float  # share of ticks with δ̂ at its box
    steady_z_m: float  # mean over legs of the signed steady z error


def summarize(legs: Sequence[LegMetrics]) -> FlightSummary:
    n = len(legs)
    settled = [m.settling_s for m in legs if math.isfinite(m.settling_s)]
    return FlightSummary(
        rms_m=sum(m.rms_m for m in legs) / n, max_m=max(m.max_m for m in legs),
        steady_m=sum(m.steady_m for m in legs) / n, track_rms_m=sum(m.track_rms_m for m in legs) / n,
        track_steady_m=sum(m.track_steady_m for m in legs) / n,
        settling_s=sum(settled) / len(settled) if settled else math.inf, settled_legs=len(settled),
        sat_frac=sum(m.sat_frac for m in legs) / n, clip_frac=sum(m.clip_frac for m in legs) / n,
        steady_z_m=sum(m.steady_z_m for m in legs) / n,
    )
