"""The simulator's tick and mocap equations (``groundstation.sim.equations``, ``disturbances``' battery, thrust and
drag), each one plain function: compiled by numba (as the kernels compile it in) and run by CPython (as the Python
tick runs it), the same results bit for bit.

Not a comparison of two implementations (there is one): a check that numba compiles the reference faithfully, on
inputs that reach every branch, with NaN, infinities and signed zeros, compared by ``repr`` (so -0.0 and NaN count);
an exception must be the same type both ways. The physics' trajectories with and without the free-flight kernel
(tests/test_sim_physics_jit.py) and the closed-loop flights cover the orchestration around them.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import Any

import pytest

from controllers import geometry
from controllers.jit import njit, numba_installed
from groundstation.sim import disturbances, equations

pytestmark = pytest.mark.skipif(not numba_installed(), reason="numba not installed: one way only")

_SPECIAL = (0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, -1e-300, 1e300, math.inf, -math.inf, math.nan)


def _f(rng: random.Random, scale: float = 1.0, special: float = 0.1) -> float:
    if rng.random() < special:
        return rng.choice(_SPECIAL)
    return rng.gauss(0.0, scale)


def _outcome(fn: Callable[..., Any], args: tuple[Any, ...]) -> str:
    try:
        return repr(fn(*args))
    except Exception as exc:  # noqa: BLE001 - the same exception type both ways is the assertion
        return f"raised {type(exc).__name__}"


_COMPILED: dict[str, Any] = {}


def _check(fn: Callable[..., Any], cases: list[tuple[Any, ...]]) -> None:
    compiled = _COMPILED.get(fn.__name__)
    if compiled is None:
        compiled = _COMPILED[fn.__name__] = njit(fn)
    for args in cases:
        assert _outcome(compiled, args) == _outcome(fn, args), (fn.__name__, args)
    assert compiled.signatures  # it did compile (not one call of ``fn`` itself)


def _q(rng: random.Random) -> tuple[float, float, float, float]:
    return (_f(rng, 1.0, 0.03), _f(rng, 1.0, 0.03), _f(rng, 1.0, 0.03), _f(rng, 1.0, 0.03))


def _v(rng: random.Random, scale: float = 1.0) -> tuple[float, float, float]:
    return (_f(rng, scale, 0.03), _f(rng, scale, 0.03), _f(rng, scale, 0.03))


def test_tick_schedule() -> None:
    rng = random.Random(1)
    cases = []
    for _ in range(500):
        num, den = rng.choice(((5, 2), (1, 1), (10, 3), (2500, 1000),
                               (rng.randrange(1, 10**6), rng.randrange(1, 10**6))))
        k = rng.randrange(0, 10**9)
        nxt = -((-k * num) // den)
        cases.append((k, nxt, num, den, rng.choice((0.001, 0.0005, _f(rng)))))
    _check(equations.tick_schedule, cases)
    # the grid: 400 Hz ticks on 1 kHz steps are 3, 2, 3, 2, ... steps, 2.5 ms on average
    nxt, periods = 0, []
    for k in range(8):
        nxt_new, dt = equations.tick_schedule(k, nxt, 5, 2, 0.001)
        periods.append(nxt_new - nxt)
        assert dt == (nxt_new - nxt) * 0.001
        nxt = nxt_new
    assert periods == [3, 2, 3, 2, 3, 2, 3, 2]


def test_contact_possible() -> None:
    rng = random.Random(2)
    cases = []
    for _ in range(1500):
        table = equations.NO_TABLE if rng.random() < 0.3 else (
            _f(rng), _f(rng), abs(_f(rng)) + 0.3, abs(_f(rng)) + 0.3, abs(_f(rng, 0.5)))
        cases.append((_f(rng), _f(rng), _f(rng, 0.5) + 0.3, _f(rng, 3.0), _f(rng, 3.0), _f(rng, 3.0),
                      rng.choice((0.3, 0.6, _f(rng))), table))
    _check(equations.contact_possible, cases)
    assert equations.contact_possible(0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.3, equations.NO_TABLE)
    assert not equations.contact_possible(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.3, equations.NO_TABLE)
    assert not equations.contact_possible(0.0, 0.0, 1.0, math.inf, math.inf, 0.0, 0.3, equations.NO_TABLE)
    table = (0.0, 0.0, 1.0, 1.0, 0.8)
    assert equations.contact_possible(0.5, 0.5, 1.0, 0.0, 0.0, 0.0, 0.3, table)  # over the table
    assert not equations.contact_possible(2.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.3, table)  # beside it


def test_servo_slew_and_cos_tilt() -> None:
    rng = random.Random(3)
    _check(equations.servo_slew, [(_f(rng), _f(rng), abs(_f(rng, 5.0)), rng.choice((0.002, 0.003, _f(rng))))
                                  for _ in range(1000)])
    _check(equations.cos_tilt, [(_f(rng), _f(rng)) for _ in range(300)])
    assert equations.servo_slew(0.0, 1.0, 2.0, 0.01) == 0.02 and equations.servo_slew(0.0, 0.01, 2.0, 0.01) == 0.01


def test_crash_step() -> None:
    rng = random.Random(4)
    cases = []
    for _ in range(3000):
        cases.append((rng.random() < 0.1, abs(_f(rng)), rng.random() < 0.5, abs(_f(rng, 3.0)), rng.random() < 0.7,
                      rng.random() < 0.3, rng.uniform(-1.0, 1.0) if rng.random() < 0.9 else _f(rng),
                      abs(_f(rng, 0.8)), abs(_f(rng, 3.0)), rng.choice((0.0025, 0.003, _f(rng))),
                      math.cos(math.radians(30.0)), math.radians(30.0), rng.choice((2.0, 0.01)),
                      rng.choice((0.0, 2.0, _f(rng)))))
    _check(equations.crash_step, cases)


def test_quaternion_and_rigid_body_pose() -> None:
    rng = random.Random(5)
    _check(equations.rotate, [(_q(rng), _v(rng)) for _ in range(500)])
    _check(geometry.qmul, [(_q(rng), _q(rng)) for _ in range(500)])
    _check(geometry.unit_quat, [(_q(rng),) for _ in range(500)] + [((0.0, 0.0, 0.0, 0.0),)])
    _check(equations.rigid_body_pose, [(_v(rng, 3.0), _q(rng), _v(rng, 0.1), _q(rng)) for _ in range(500)])


def test_battery_equations() -> None:
    rng = random.Random(6)
    _check(disturbances.cell_ocv_v, [(rng.uniform(-0.2, 1.2) if rng.random() < 0.9 else _f(rng),) for _ in range(500)])
    _check(disturbances.thrust_curve, [(_f(rng), rng.choice((0.0, 0.65, _f(rng)))) for _ in range(300)])
    _check(disturbances.inverse_thrust_curve, [(rng.uniform(0.0, 1.0), rng.choice((0.0, 0.65, rng.uniform(1e-3, 1.0))))
                                               for _ in range(300)])
    _check(disturbances.lift_scale, [(_f(rng), rng.choice((0.0, 0.65, _f(rng)))) for _ in range(300)])
    # the constants as BatteryConfig validates them (weight, power, capacity > 0, R >= 0): CPython's math.sqrt of a
    # negative raises where numba's gives NaN, and those are the only square roots of a possibly negative number
    cases = []
    for _ in range(1500):
        cases.append((rng.uniform(-0.1, 1.1) if rng.random() < 0.9 else _f(rng), abs(_f(rng, 100.0)),
                      _f(rng, 15.0), rng.choice((0.002, 0.003, _f(rng))),
                      rng.choice((14.7, 1e-300, rng.uniform(1, 30))),
                      rng.choice((180.0, 1e6, rng.uniform(1.0, 500.0))), rng.choice((3.0, 4.0)),
                      rng.choice((0.0, 0.02, 5.0, 1e6, abs(_f(rng)))), rng.choice((5100.0, 60.0, 1e-300)),
                      rng.choice((12.6, 16.8)), rng.choice((0.0, 0.65))))
    _check(disturbances.battery_step, cases)


def test_battery_step_is_the_battery() -> None:
    """``Battery.step`` is ``battery_step`` on its state (the kernel steps the same function on its copy)."""
    from groundstation.sim.config import BatteryConfig

    b = disturbances.Battery(BatteryConfig(enabled=True, capacity_mAh=60.0), 14.7, 0.65)
    soc, mah = b.soc_01, b.consumed_mAh
    b.step(15.0, 0.0025)
    expect = disturbances.battery_step(soc, mah, 15.0, 0.0025, *b.constants())
    assert (b.soc_01, b.current_A, b.consumed_mAh, b.voltage_v, b.thrust_scale) == expect
    assert b.current_A > 0.0 and b.soc_01 < soc and 0.0 < b.thrust_scale < 1.0


def test_rotor_thrust_and_drag() -> None:
    rng = random.Random(7)
    _check(disturbances.rotor_thrusts_N, [((10.34, 10.0, abs(_f(rng, 10.0)), 11.0), _q(rng),
                                           rng.choice((0.0, 0.65, _f(rng))), rng.choice((1.0, 0.93, _f(rng))))
                                          for _ in range(500)])
    _check(disturbances.drag_force_enu, [(_v(rng, 5.0), _v(rng, 2.0), abs(_f(rng, 0.2)), abs(_f(rng, 0.05)))
                                         for _ in range(500)])
