"""Benchmark of the control core: one full flight-controller step and one manipulator step.

``controller_step_us_median``/``_p99``: the CoM transform to a FlightState (``com_flight_state``, arm
at gamma with a load, [10.2.2]) plus ``FlightController.step`` (bounded law, integral action, heading,
analytic omega*): what the runtime calls once a tick. The states are replayed from a closed-loop flight
of the ideal model (a 4.5 m / 150 deg recovery, then hover), so every branch of the bounded law is
exercised, not one cached state. ``manipulator_step_us_median``: ``manipulator_step`` on random states.
"""

from __future__ import annotations

import math
import random
import time

from controllers.com import com_flight_state, total_mass
from controllers.flight import FlightController
from controllers.geometry import R_from_euler_zyx, R_from_quat_wxyz, so3_exp
from controllers.manipulator import ManipulatorGains, ManipulatorParams, manipulator_step
from controllers.types import ArmGeometry, FlightState, RobotModel, Setpoint, Vec3


def _recorded_states(n: int, dt_s: float) -> list[tuple[Vec3, Vec3, tuple[Vec3, Vec3, Vec3], Vec3]]:
    """(p_q, v_q, R, omega) along a closed-loop flight of the ideal model (Euler, exact rotation)."""
    ctrl = FlightController()
    ref = Setpoint(p_m=(0.0, 0.0, 2.0), yaw_rad=0.3)
    p, v = (4.0, -2.0, 0.5), (1.5, 2.0, -1.0)
    R = R_from_euler_zyx(math.radians(100.0), math.radians(-40.0), math.radians(150.0))
    out: list[tuple[Vec3, Vec3, tuple[Vec3, Vec3, Vec3], Vec3]] = []
    w: Vec3 = (0.0, 0.0, 0.0)
    for _ in range(n):
        out.append((p, v, R, w))
        o = ctrl.step(FlightState(p, v, R), ref, dt_s, 1.5)
        w = o.omega_rad_s
        T = o.thrust_acc_m_s2
        nx, ny, nz = R[0][2], R[1][2], R[2][2]
        a = (T * nx, T * ny, T * nz - 9.81 + 0.3)
        p = (p[0] + dt_s * v[0], p[1] + dt_s * v[1], p[2] + dt_s * v[2])
        v = (v[0] + dt_s * a[0], v[1] + dt_s * a[1], v[2] + dt_s * a[2])
        E = so3_exp((w[0] * dt_s, w[1] * dt_s, w[2] * dt_s))
        R = tuple(tuple(sum(E[i][k] * R[k][j] for k in range(3)) for j in range(3)) for i in range(3))  # type: ignore[assignment]
    return out


def _percentile(sorted_values: list[float], q: float) -> float:
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def bench_flight_step(n: int) -> tuple[float, float]:
    """(median, p99) in microseconds of com_from_vehicle + FlightController.step."""
    states = _recorded_states(min(n, 3000), 1.0 / 35.0)
    model = RobotModel(arm=ArmGeometry(), arm_angle_rad=1.2, m_load_kg=0.236)
    m = total_mass(model)
    ref = Setpoint(p_m=(0.0, 0.0, 2.0), yaw_rad=0.3)
    ctrl = FlightController()
    dt = 1.0 / 35.0
    times: list[float] = []
    clock = time.perf_counter
    k = 0
    for _ in range(n):
        p_q, v_q, R, w = states[k]
        k = (k + 1) % len(states)
        t0 = clock()
        ctrl.step(com_flight_state(p_q, v_q, R, w, model), ref, dt, m)
        times.append(clock() - t0)
    times.sort()
    return _percentile(times, 0.5) * 1e6, _percentile(times, 0.99) * 1e6


def bench_manipulator_step(n: int) -> float:
    """Median in microseconds of one manipulator_step on random states."""
    rng = random.Random(1)
    gains = ManipulatorGains()
    params = ManipulatorParams.from_model(RobotModel(arm=ArmGeometry()))
    cases = []
    for _ in range(256):
        q = (rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))
        R = R_from_quat_wxyz(q)
        r = R_from_quat_wxyz((rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1)))[2]
        wl = (rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))
        cases.append((R, r, wl))
    r_star: Vec3 = (0.0, 0.0, 1.0)
    zero: Vec3 = (0.0, 0.0, 0.0)
    times: list[float] = []
    clock = time.perf_counter
    for i in range(n):
        R, r, wl = cases[i & 255]
        t0 = clock()
        manipulator_step(r, wl, r_star, zero, zero, 9.81, R, gains, params)
        times.append(clock() - t0)
    times.sort()
    return _percentile(times, 0.5) * 1e6


def run_bench(quick: bool) -> dict[str, float]:
    n = 2000 if quick else 20000
    med, p99 = bench_flight_step(n)
    return {
        "controller_step_us_median": round(med, 2),
        "controller_step_us_p99": round(p99, 2),
        "manipulator_step_us_median": round(bench_manipulator_step(n), 2),
    }
