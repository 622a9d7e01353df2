"""The fake vehicle's disturbances: battery sag, wind and gusts, ground effect, a mismatched thrust model.

Each is a small class with memory, stepped at the onboard loop's rate by ``QuadArmPhysics``, drawing its
randomness from its own ``numpy.random.Generator`` (spawned from the physics seed), so that enabling one
disturbance does not change the random sequence of another, and a seed gives bit-identical runs.
Forces are returned as plain float tuples (world ENU, N; torques N m, body FLU) for MuJoCo's ``xfrc_applied``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers.jit import jitable
from groundstation.sim.config import (
    G_M_S2,
    BatteryConfig,
    GroundEffectConfig,
    MotorConfig,
    PhysicsConfig,
    ThrustMismatchConfig,
    WindConfig,
)
from groundstation.sim.interface import Vec3

# Open-circuit voltage of one LiPo cell vs state of charge (typical discharge curve at low C, estimate).
_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
_OCV = (3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 4.00, 4.08, 4.20)
CELL_FULL_V = _OCV[-1]


@jitable
def cell_ocv_v(soc_01: float) -> float:
    """Open-circuit cell voltage at a state of charge (piecewise linear in the table above)."""
    s = soc_01 if not (0.0 > soc_01) else 0.0  # min(max(soc, 0), 1) as CPython evaluates it (NaN, -0.0)
    s = s if not (1.0 < s) else 1.0
    for i in range(1, len(_SOC)):
        if s <= _SOC[i]:
            f = (s - _SOC[i - 1]) / (_SOC[i] - _SOC[i - 1])
            return _OCV[i - 1] + f * (_OCV[i] - _OCV[i - 1])
    return _OCV[len(_OCV) - 1]


@jitable
def thrust_curve(actuator_01: float, expo: float) -> float:
    """Normalised thrust of a normalised actuator value (or lift at a voltage ratio): (1 - e) a + e a^2
    (ArduCopter's MOT_THST_EXPO model)."""
    return (1.0 - expo) * actuator_01 + expo * actuator_01 * actuator_01


@jitable
def inverse_thrust_curve(thrust_01: float, expo: float) -> float:
    """The actuator value whose ``thrust_curve`` is ``thrust_01`` (in [0, 1]): the root in [0, 1] of
    (1 - e) a + e a^2 = t, a = (e - 1) / (2e) + sqrt((1 - e)^2 + 4 e t) / (2e); t itself for e = 0 (ArduCopter's
    thrust linearisation)."""
    if expo == 0.0:
        return thrust_01
    return ((expo - 1.0) / (2.0 * expo) + math.sqrt((1.0 - expo) ** 2 + 4.0 * expo * thrust_01)
            * (1.0 / (2.0 * expo)))


def compensation_ratio(motors: MotorConfig, resting_v: float) -> float:
    """ArduCopter's settled voltage ratio v = constrain(V, MIN', MAX) / MOT_BAT_VOLT_MAX (``rate_loop``'s filter at
    rest; MIN' = max(MOT_BAT_VOLT_MIN, 0.6 MAX)); 1 when the compensation is off or has no reading."""
    vmax = motors.mot_bat_volt_max
    vmin = max(motors.mot_bat_volt_min, 0.6 * vmax)
    if vmax <= 0.0 or vmin >= vmax or resting_v < 0.25 * vmin:
        return 1.0
    return min(max(resting_v, vmin), vmax) / vmax


def hover_demand(motors: MotorConfig, weight_N: float, resting_v: float | None, loaded_v: float | None,
                 cells: int = 3, true_expo: float | None = None, total_max_thrust_N: float | None = None) -> float:
    """The steady thrust demand t (ArduCopter's normalised throttle) that holds ``weight_N`` up: the compensation
    gives the actuator a = inv_curve(t) / v (v = ``compensation_ratio`` of the resting voltage), the rotors make
    T_total curve_true(a) ``lift_scale``(loaded V / full V); so t = curve(v inv_curve_true(W / (T_total lift_scale))).
    ``resting_v`` / ``loaded_v`` None: the ideal full supply (``cells`` x 4.2 V, no sag). ``true_expo`` /
    ``total_max_thrust_N``: the rotors' true curve and summed maximum thrust (``ThrustModel``; None: ArduCopter's
    MOT_THST_EXPO and 4 ``max_thrust_N``)."""
    full = cells * CELL_FULL_V
    v_rest = full if resting_v is None else resting_v
    v_load = full if loaded_v is None else loaded_v
    e = motors.mot_thst_expo
    e_true = e if true_expo is None else true_expo
    t_total = 4.0 * motors.max_thrust_N if total_max_thrust_N is None else total_max_thrust_N
    t = min(max(weight_N / (t_total * lift_scale(v_load / full, e)), 0.0), 1.0)
    a = min(max(inverse_thrust_curve(t, e_true), 0.0), 1.0)
    return thrust_curve(a * compensation_ratio(motors, v_rest), e)


def loaded_voltage_v(cfg: BatteryConfig, v_oc: float, power_W: float) -> float:
    """The pack's terminal voltage delivering ``power_W`` at open-circuit ``v_oc`` (``battery_step``'s current)."""
    r = cfg.internal_resistance_ohm
    return max(v_oc - pack_current_A(v_oc, power_W, r) * r, 0.0)


def learned_hover_demand(cfg: PhysicsConfig, mass_kg: float,
                         rotor_max_thrust_N: Sequence[float] | None = None) -> float:
    """What MOT_HOVER_LEARN converges to for ``mass_kg`` on this vehicle: ``hover_demand`` of its true rotors
    (the thrust mismatch's curve ``true_expo`` and maximum thrusts: ``rotor_max_thrust_N``, the physics' seeded
    rotors, or 4 x ``max_thrust_N`` x ``max_thrust_scale`` without them; learning converges to the demand the
    real rotors hover at, not to ArduCopter's model of them) on the configured battery at its initial charge,
    loaded by the hover power of that weight (P_hover (m / m_q)^1.5, as ``Battery``), or on the ideal supply
    when the battery model is off. The compensation takes out the open-circuit voltage; the I R sag under load
    remains in it (ArduPilot compensates for the resting voltage)."""
    b, tm = cfg.disturbances.battery, cfg.disturbances.thrust_mismatch
    total = (4.0 * cfg.motors.max_thrust_N * tm.max_thrust_scale if rotor_max_thrust_N is None
             else float(sum(rotor_max_thrust_N)))
    w = mass_kg * G_M_S2
    if not b.enabled:
        return hover_demand(cfg.motors, w, None, None, b.cells, tm.true_expo, total)
    v_oc = b.cells * cell_ocv_v(b.initial_remaining_01)
    t = w / hover_weight_N(cfg.airframe.mass_kg)
    return hover_demand(cfg.motors, w, v_oc, loaded_voltage_v(b, v_oc, b.hover_power_W * t * math.sqrt(t)), b.cells,
                        tm.true_expo, total)


@jitable
def lift_scale(voltage_ratio: float, expo: float) -> float:
    """Thrust at a voltage relative to full, same actuator: (1 - e) v + e v^2 (ArduCopter's lift_max model)."""
    return thrust_curve(voltage_ratio if not (0.0 > voltage_ratio) else 0.0, expo)


@jitable
def rotor_thrusts_N(max_thrust_N: tuple[float, float, float, float], actuator_01: tuple[float, float, float, float],
                    expo: float, scale: float) -> tuple[float, float, float, float]:
    """Each rotor's thrust T_max,i ((1 - e) a_i + e a_i^2) x ``scale`` (the battery's lift scale), N."""
    return (max_thrust_N[0] * thrust_curve(actuator_01[0], expo) * scale,
            max_thrust_N[1] * thrust_curve(actuator_01[1], expo) * scale,
            max_thrust_N[2] * thrust_curve(actuator_01[2], expo) * scale,
            max_thrust_N[3] * thrust_curve(actuator_01[3], expo) * scale)


@jitable
def pack_current_A(v_oc: float, power_W: float, r_ohm: float) -> float:
    """The current delivering ``power_W`` from a pack at open-circuit ``v_oc`` with internal resistance ``r_ohm``:
    P = V I with V = V_oc - I R (the smaller root), collapsing to V_oc / 2R beyond the pack's maximum power, A."""
    if r_ohm > 0.0:
        disc = v_oc * v_oc - 4.0 * r_ohm * power_W
        return (v_oc - math.sqrt(disc)) / (2.0 * r_ohm) if disc > 0.0 else v_oc / (2.0 * r_ohm)
    return power_W / v_oc if v_oc > 0.0 else 0.0


@jitable
def battery_step(soc_01: float, consumed_mAh: float, total_thrust_N: float, dt: float, hover_weight_N: float,
                 hover_power_W: float, cells: float, r_ohm: float, capacity_mAh: float, v_full: float,
                 expo: float) -> tuple[float, float, float, float, float]:
    """One step of the pack drained by the rotor power P = P_hover (T / m_q g)^1.5, V = n OCV(soc) - I R:
    (soc_01, current_A, consumed_mAh, voltage_v, thrust_scale) after it."""
    t = (total_thrust_N if not (0.0 > total_thrust_N) else 0.0) / hover_weight_N
    power_w = hover_power_W * t * math.sqrt(t)
    v_oc = cells * cell_ocv_v(soc_01)
    i = pack_current_A(v_oc, power_w, r_ohm)
    used_mAh = i * dt / 3.6
    soc = soc_01 - used_mAh / capacity_mAh
    v = v_oc - i * r_ohm
    v = v if not (0.0 > v) else 0.0
    return (soc if not (0.0 > soc) else 0.0), i, consumed_mAh + used_mAh, v, lift_scale(v / v_full, expo)


@jitable
def resting_voltage_v(voltage_v: float, current_A: float, r_ohm: float) -> float:
    """The pack's resting (open-circuit) voltage as ArduPilot's battery monitor estimates it: V + I R, V."""
    return voltage_v + current_A * r_ohm


class Battery:
    """A LiPo pack drained by the rotor power P = P_hover (T / m_q g)^1.5; V = n OCV(soc) - I R.

    Disabled: an ideal supply at full voltage (``thrust_scale`` 1, ``remaining_01`` constant).
    """

    def __init__(self, cfg: BatteryConfig, hover_weight_N: float, expo: float) -> None:
        self._cfg = cfg
        self._w_hover = hover_weight_N
        self._expo = expo
        self._v_full = cfg.cells * CELL_FULL_V
        self.soc_01 = cfg.initial_remaining_01
        self.current_A = 0.0
        self.consumed_mAh = 0.0
        self.voltage_v = cfg.cells * cell_ocv_v(self.soc_01) if cfg.enabled else self._v_full
        self.thrust_scale = lift_scale(self.voltage_v / self._v_full, expo) if cfg.enabled else 1.0

    @property
    def enabled(self) -> bool:
        return self._cfg.enabled

    def constants(self) -> tuple[float, float, float, float, float, float, float]:
        """``battery_step``'s constants: (hover weight N, hover power W, cells, R ohm, capacity mAh, full voltage V,
        expo), for a compiled step."""
        c = self._cfg
        return (self._w_hover, c.hover_power_W, float(c.cells), c.internal_resistance_ohm, c.capacity_mAh,
                self._v_full, self._expo)

    def resting_voltage_v(self) -> float:
        """What ArduPilot's battery monitor estimates as the resting voltage (``voltage_resting_estimate``: the
        voltage with the sag I R removed; its resistance estimate taken as converged to the pack's R): the input of
        ArduCopter's voltage compensation. The ideal supply (disabled): its full voltage."""
        if not self._cfg.enabled:
            return self._v_full
        return resting_voltage_v(self.voltage_v, self.current_A, self._cfg.internal_resistance_ohm)

    def step(self, total_thrust_N: float, dt: float) -> None:
        """Drain the pack for ``dt`` at the rotors' total thrust (``battery_step``); nothing when disabled."""
        cfg = self._cfg
        if not cfg.enabled:
            return
        self.soc_01, self.current_A, self.consumed_mAh, self.voltage_v, self.thrust_scale = battery_step(
            self.soc_01, self.consumed_mAh, total_thrust_N, dt, self._w_hover, cfg.hover_power_W, float(cfg.cells),
            cfg.internal_resistance_ohm, cfg.capacity_mAh, self._v_full, self._expo)


class GaussMarkov3:
    """Three independent first-order Gauss-Markov processes, unit variance, correlation time ``tau_s``.

    Normal draws come from the generator in blocks (one numpy call per ``_BLOCK`` steps): the sequence is
    the generator's, so it stays seeded and deterministic.
    """

    _BLOCK = 512

    def __init__(self, rng: np.random.Generator, tau_s: float) -> None:
        self._rng = rng
        self._tau = tau_s
        self._dt = -1.0
        self._phi = 0.0
        self._sig = 0.0
        self._buf: list[list[float]] = []
        self._k = 0
        self.x: list[float] = list(self._draw())  # start in the stationary distribution

    def _draw(self) -> list[float]:
        if self._k >= len(self._buf):
            self._buf = self._rng.standard_normal((self._BLOCK, 3)).tolist()
            self._k = 0
        n = self._buf[self._k]
        self._k += 1
        return n

    def step(self, dt: float) -> None:
        if dt != self._dt:
            self._dt = dt
            self._phi = math.exp(-dt / self._tau)
            self._sig = math.sqrt(1.0 - self._phi * self._phi)
        n = self._draw()
        phi, sig, x = self._phi, self._sig, self.x
        x[0] = phi * x[0] + sig * n[0]
        x[1] = phi * x[1] + sig * n[1]
        x[2] = phi * x[2] + sig * n[2]


class Wind:
    """Constant wind plus gusts (ENU, m/s)."""

    def __init__(self, cfg: WindConfig, rng: np.random.Generator) -> None:
        self._cfg = cfg
        self._gust = GaussMarkov3(rng, cfg.gust_tau_s) if cfg.gust_std_m_s > 0.0 else None

    def step(self, dt: float) -> Vec3:
        mx, my, mz = self._cfg.mean_enu_m_s
        g = self._gust
        if g is None:
            return (mx, my, mz)
        g.step(dt)
        s = self._cfg.gust_std_m_s
        return (mx + s * g.x[0], my + s * g.x[1], mz + s * g.x[2])


@jitable
def drag_force_enu(v_enu: Vec3, wind_enu: Vec3, k_lin: float, k_quad: float) -> Vec3:
    """Airframe drag against the air velocity: F = (k_lin + k_quad |w - v|)(w - v), N."""
    rx, ry, rz = wind_enu[0] - v_enu[0], wind_enu[1] - v_enu[1], wind_enu[2] - v_enu[2]
    k = k_lin + k_quad * math.sqrt(rx * rx + ry * ry + rz * rz)
    return (k * rx, k * ry, k * rz)


class GroundEffect:
    """Ground effect near the surface below (thesis §11.2: the downwash bounces back chaotically)."""

    def __init__(self, cfg: GroundEffectConfig, rng: np.random.Generator, rotor_diameter_m: float) -> None:
        self._cfg = cfg
        self._radius = rotor_diameter_m / 2.0
        self._h0 = cfg.height_scale * rotor_diameter_m
        active = any(s > 0.0 for s in cfg.force_std_N) or cfg.torque_std_Nm > 0.0
        self._force = GaussMarkov3(rng, cfg.tau_s) if active else None
        self._torque = GaussMarkov3(rng, cfg.tau_s) if active else None

    @property
    def influence_height_m(self) -> float:
        return self._h0

    def thrust_gain(self, height_m: float) -> float:
        """Cheeseman-Bennett T_IGE / T_OGE for a rotor ``height_m`` above the surface (1 when disabled)."""
        if not self._cfg.thrust_gain:
            return 1.0
        z = max(height_m, self._radius / 2.0)  # the formula diverges at z = R/4; cap the gain at 4/3
        r = self._radius / (4.0 * z)
        return 1.0 / (1.0 - r * r)

    def turbulence(self, height_m: float, dt: float) -> tuple[Vec3, Vec3]:
        """Random force (ENU, N) and torque (body FLU, N m), std growing as (1 - h/h0)^2 below h0."""
        f, t = self._force, self._torque
        if f is None or t is None:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        f.step(dt)
        t.step(dt)
        if height_m >= self._h0:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        w = 1.0 - max(height_m, 0.0) / self._h0
        w *= w
        sf = self._cfg.force_std_N
        st = self._cfg.torque_std_Nm * w
        return (
            (w * sf[0] * f.x[0], w * sf[1] * f.x[1], w * sf[2] * f.x[2]),
            (st * t.x[0], st * t.x[1], st * t.x[2]),
        )


class ThrustModel:
    """The rotors' true thrust: T_i = T_max s_i ((1 - e) a + e a^2), e and s_i possibly not ArduCopter's."""

    def __init__(self, cfg: ThrustMismatchConfig, motors: MotorConfig, rng: np.random.Generator) -> None:
        self.expo = motors.mot_thst_expo if cfg.true_expo is None else cfg.true_expo
        spread = rng.standard_normal(4) * cfg.per_motor_scale_std
        self.max_thrust_N: tuple[float, float, float, float] = tuple(  # type: ignore[assignment]
            motors.max_thrust_N * cfg.max_thrust_scale * max(1.0 + float(s), 0.3) for s in spread
        )

    def thrust_N(self, motor: int, actuator_01: float) -> float:
        return self.max_thrust_N[motor] * thrust_curve(actuator_01, self.expo)


def hover_weight_N(mass_kg: float) -> float:
    return mass_kg * G_M_S2
