"""How the flight controller's gains change while the vehicle flies (issue 16 item 3; docs/runtime.md §Gains).

``GainGovernor`` decides; the control loop applies (it builds the controller for the gains the governor names
and carries delta-hat over). Its memory: the gains in use, a ramp in progress, the watch window after it, the
last accepted gains (what a revert goes back to), the configured gains (what the geofence hold flies) and the
recent tracking error (the watchdog's baseline).

* Every request: every gain finite and inside ``GAIN_BOUNDS``, then sigma~ <= 1, [4.2.36] and the delta-hat
  box condition for the current reference's ||a*||max (``controllers.gains``): INVALID (422) otherwise.
* On the ground (not armed): applied at once; it becomes the accepted set.
* Armed or in the air:
  - the controller's structure may not lose a part: the variant (bounded <-> PD) cannot be switched, and
    the integral or the heading cannot be switched off (REFUSED, 409: land first). Switching the integral
    off would freeze delta-hat, which carries the hover correction (battery sag, thrust model, load), at
    whatever it holds, and the vehicle would no longer follow a changing disturbance; switching the heading
    off leaves the yaw to drift; a law switch cannot be ramped. Switching the integral or the heading on, and
    the omega* mode, are allowed (they take effect with the ramp's first step);
  - g - ||a*||max - sup ||u_b - delta-hat|| must be at least ``gain_change.margin_m_s2`` for the new gains and
    for every step of the ramp to them (REFUSED, 409, naming the step and the numbers);
  - the gains move from the ones in use to the new ones in ``ramp_steps`` equal steps over ``ramp_s``
    (linear in every gain), then the watchdog watches for ``watch_s``;
  - from the request to the end of the watch, a tracking error ||p - p*|| above the largest one in the
    ``baseline_s`` before the request by more than ``watch_error_m`` reverts to the last accepted gains at
    once, with a warning event saying so; at the end of the watch the new gains are accepted (info event).
    A new request during a ramp or a watch starts from the gains in use; a revert still goes back to the
    last accepted set.
* A geofence breach: the hold (or landing) flies the configured gains (``Settings.gains``, which no request
  can change), whatever gains were in use; any ramp or watch is dropped (``fence_hold``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields, replace
from enum import Enum

from controllers.gains import GainError, check_gain_bounds, stability_margin, validate_gains
from controllers.types import ControllerConfig, FlightGains
from groundstation.settings import GainChangeSettings


class Verdict(Enum):
    APPLY = "apply"  # applied at once (on the ground)
    RAMP = "ramp"  # ramp started (in flight)
    INVALID = "invalid"  # 422: the gains themselves are wrong
    REFUSED = "refused"  # 409: not now (in flight)


@dataclass(frozen=True, slots=True)
class GainDecision:
    """What the governor says about a request. ``field`` names the condition / gain for a refusal."""

    verdict: Verdict
    message: str
    field: str | None = None


@dataclass(frozen=True, slots=True)
class GainSwitch:
    """Fly these gains from now on (a ramp step, the end of a ramp, a revert, the fence hold).

    ``event``: the text of an event to publish (None: a silent ramp step); ``warning``: its level."""

    gains: FlightGains
    config: ControllerConfig
    event: str | None = None
    warning: bool = False


def interpolate_gains(a: FlightGains, b: FlightGains, s: float) -> FlightGains:
    """a + s (b - a), every gain (vector gains per component), 0 <= s <= 1; s = 1 gives ``b`` exactly."""
    if s >= 1.0:
        return b
    upd: dict[str, object] = {}
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, tuple):
            upd[f.name] = tuple(xi + s * (yi - xi) for xi, yi in zip(x, y, strict=True))
        else:
            upd[f.name] = x + s * (y - x)
    return replace(a, **upd)  # type: ignore[arg-type]


def _lost_parts(old: ControllerConfig, new: ControllerConfig) -> str | None:
    if new.variant is not old.variant:
        return f"the control law cannot be switched in flight ({old.variant.value} -> {new.variant.value}): land first"
    if old.integral_enabled and not new.integral_enabled:
        return ("the integral action cannot be switched off in flight: delta-hat carries the hover correction "
                "(battery sag, thrust model, load) and would stop following it; land first")
    if old.heading_enabled and not new.heading_enabled:
        return "heading control cannot be switched off in flight (the yaw would drift): land first"
    return None


class GainGovernor:
    """Ramp, watchdog and fence-hold gains of the in-flight gain change (module doc). Times are the loop's clock."""

    def __init__(self, cfg: GainChangeSettings, safe_gains: FlightGains, safe_config: ControllerConfig) -> None:
        self._cfg = cfg
        self._safe = (safe_gains, safe_config)
        self._gains, self._config = safe_gains, safe_config  # in use
        self._accepted = (safe_gains, safe_config)  # what a revert goes back to
        self._ramp: list[FlightGains] = []  # the steps still to fly
        self._ramp_config = safe_config
        self._next_step_s = math.inf
        self._step_s = 0.0
        self._watch_until_s = -math.inf  # the watchdog runs while now < this (from the request on)
        self._baseline_m = 0.0
        self._target: FlightGains | None = None
        self._errors: deque[tuple[float, float]] = deque()  # (t, ||e_p||) of the last baseline_s

    @property
    def gains(self) -> FlightGains:
        return self._gains

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def target(self) -> tuple[FlightGains, ControllerConfig] | None:
        """The gains a ramp or watch in progress is going to (None: no change in progress)."""
        return None if self._target is None else (self._target, self._ramp_config)

    @property
    def changing(self) -> bool:
        """A ramp or a watch is in progress."""
        return bool(self._ramp) or self._target is not None

    def request(self, gains: FlightGains, config: ControllerConfig, airborne: bool, a_ref_max_m_s2: float,
                now_s: float) -> GainDecision:
        """Check a request (module doc). APPLY: the caller flies ``self.gains`` at once; RAMP: ``tick`` will
        hand out the steps; INVALID/REFUSED: nothing changed."""
        try:
            validate_gains(gains, config, a_ref_max_m_s2)
            check_gain_bounds(gains)
        except GainError as exc:
            return GainDecision(Verdict.INVALID, str(exc), exc.condition)
        if not airborne:
            self._drop_change()
            self._gains, self._config = gains, config
            self._accepted = (gains, config)
            return GainDecision(Verdict.APPLY, "controller updated")
        lost = _lost_parts(self._config, config)
        if lost is not None:
            return GainDecision(Verdict.REFUSED, lost, "config")
        n = self._cfg.ramp_steps
        steps = [interpolate_gains(self._gains, gains, k / n) for k in range(1, n + 1)]
        for k, g in enumerate(steps, 1):
            try:
                validate_gains(g, config, a_ref_max_m_s2)
            except GainError as exc:
                return GainDecision(Verdict.REFUSED, f"ramp step {k}/{n} breaks a condition: {exc}", exc.condition)
            margin = stability_margin(g, config, a_ref_max_m_s2)
            if margin < self._cfg.margin_m_s2:
                return GainDecision(
                    Verdict.REFUSED,
                    f"stability margin: g - ||a*||max - sup ||u_b - delta-hat|| = {margin:.3f} m/s^2 < "
                    f"{self._cfg.margin_m_s2:.3f} m/s^2 (gain_change.margin_m_s2) at ramp step {k}/{n} with "
                    f"||a*||max {a_ref_max_m_s2:.3f} m/s^2; lower the gains or the delta-hat box", "margin")
        recent = [e for t, e in self._errors if t >= now_s - self._cfg.baseline_s]
        self._baseline_m = max(recent, default=0.0) if not self.changing else self._baseline_m
        self._ramp, self._ramp_config, self._target = steps, config, gains
        self._step_s = self._cfg.ramp_s / n
        self._next_step_s = now_s  # the first step on the next tick
        self._watch_until_s = now_s + self._cfg.ramp_s + self._cfg.watch_s
        return GainDecision(Verdict.RAMP, f"ramping to the new gains over {self._cfg.ramp_s:.1f} s, then watching "
                            f"the tracking error for {self._cfg.watch_s:.1f} s (revert if it grows by "
                            f"{self._cfg.watch_error_m:.2f} m over {self._baseline_m:.3f} m)")

    def tick(self, now_s: float, error_m: float | None) -> GainSwitch | None:
        """One control tick: ``error_m`` = ||p - p*|| of this tick (None: not tracking). Returns the gains to
        fly from the next tick when they change (a ramp step, a revert, the acceptance's event)."""
        if error_m is not None and math.isfinite(error_m):
            self._errors.append((now_s, error_m))
        while self._errors and self._errors[0][0] < now_s - self._cfg.baseline_s:
            self._errors.popleft()
        if self._target is None:
            return None
        bound = self._baseline_m + self._cfg.watch_error_m
        if error_m is not None and not error_m <= bound:  # NaN too
            before, before_cfg = self._accepted
            target = self._target
            self._drop_change()
            self._gains, self._config = before, before_cfg
            return GainSwitch(before, before_cfg,
                              f"gain watchdog: tracking error {error_m:.3f} m > {bound:.3f} m (baseline "
                              f"{self._baseline_m:.3f} m + {self._cfg.watch_error_m:.2f} m) after the change to "
                              f"{_describe(target)}: reverted to the previous gains", warning=True)
        if self._ramp and now_s >= self._next_step_s:
            g = self._ramp.pop(0)
            self._next_step_s = now_s + self._step_s
            self._gains, self._config = g, self._ramp_config
            text = None if self._ramp else (f"gain ramp done ({_describe(g)}); the watchdog watches until "
                                            f"t = {self._watch_until_s:.1f} s")
            return GainSwitch(g, self._ramp_config, text)
        if not self._ramp and now_s >= self._watch_until_s:
            self._accepted = (self._gains, self._config)
            self._drop_change()
            return GainSwitch(self._gains, self._config, "gain change accepted (tracking error stayed within the "
                              "watchdog's bound)")
        return None

    def fence_hold(self) -> GainSwitch:
        """A geofence breach: fly the configured gains (module doc); drops any ramp or watch."""
        self._drop_change()
        g, c = self._safe
        changed = (g, c) != (self._gains, self._config)
        self._gains, self._config = g, c
        self._accepted = (g, c)
        return GainSwitch(g, c, "geofence hold flies the configured gains" + (" (the gains in use were replaced)"
                                                                              if changed else ""),
                          warning=changed)

    def _drop_change(self) -> None:
        self._ramp, self._target = [], None
        self._next_step_s, self._watch_until_s = math.inf, -math.inf


def _describe(g: FlightGains) -> str:
    return (f"kb {g.kb:g}, ks {g.ks:g}, kn {g.kn:g}, ky {g.ky:g}, k_I ({g.k_i[0]:g}, {g.k_i[1]:g}, {g.k_i[2]:g}), "
            f"k~ {g.k_tilde:g}, c~ {g.c_tilde:g}, k1 {g.k1:g}, k2 {g.k2:g}")


__all__ = ["GainDecision", "GainGovernor", "GainSwitch", "Verdict", "interpolate_gains"]
