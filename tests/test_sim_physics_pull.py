"""The free-flight kernel's outputs are read into the Python-side state only when needed (``QuadArmPhysics._ff_pull``):
flights that read ``state()`` rarely, or never between the events that consume those outputs (new servo inputs, new
disturbances, a spawned load, ``reset``, the hand-back to the Python ticks at a landing, the crash check), end bit for
bit where the Python loop ends, and ``pass_flags`` (read every lockstep frame without a pull) is always the Python
loop's."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from groundstation.sim import physics_jit
from groundstation.sim.config import ArmKind, BatteryConfig, DisturbanceConfig, PhysicsConfig
from groundstation.sim.interface import FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.physics import QuadArmPhysics

pytestmark = pytest.mark.skipif(not physics_jit.FREE_FLIGHT_AVAILABLE, reason="no free-flight kernel (GS_SIM_NO_JIT)")

_SAG = DisturbanceConfig(battery=BatteryConfig(enabled=True, capacity_mAh=400.0))


def _throttle(t: float, i: int, after_reset: bool) -> float:
    """Take-off, hover, a descent to a landing (3-4 s), a second take-off (6.5 s); after the reset a climb."""
    if after_reset:
        return 0.6 if t < 4.0 else 0.45
    if t < 1.0 or 6.5 < t < 7.3:
        return 0.5
    if 3.0 < t < 6.5:
        return 0.25
    return 0.38 + 0.03 * math.sin(i / 25.0)


def _script(cfg: PhysicsConfig, compiled: bool, read_every: int, seed: int = 7
            ) -> tuple[list[PhysicsState], list[tuple[float, bool, bool]], QuadArmPhysics, int]:
    """Take-off, free flight with rates and servo commands, new disturbances and a spawned load far away (in free
    flight), a landing (the kernel hands back to the Python ticks), a second take-off, a flip (the crash check's timer,
    then the impact), a reset, a take-off from the reset state and a second flip (the crash check's timer in the
    kernel); ``state()`` every ``read_every`` calls (0: never before the end), never just before an event. Returns
    the states read, the flags after every call, the physics and how many calls left the kernel's outputs pending."""
    ph = QuadArmPhysics(cfg, seed=seed, compiled_free_flight=compiled)
    rng = np.random.default_rng(5)
    states: list[PhysicsState] = []
    flags: list[tuple[float, bool, bool]] = []
    pending = 0
    servo = ServoInputs(arm_pwm_us=1500)
    for i in range(4400):
        t, after_reset = ph.time_s, i >= 2300
        rates = tuple(float(x) for x in rng.normal(0.0, 0.25, 3))
        if (8.0 < t < 9.5 and not after_reset) or (after_reset and 5.5 < t < 8.5):
            rates = (6.0, 0.0, 0.0)  # a flip held
        if i % 97 == 0:
            servo = ServoInputs(arm_pwm_us=1000 + (i * 53) % 1000, gripper_pwm_us=1000 if i % 500 < 250 else 1600)
        if i == 350:
            ph.set_disturbances(_SAG if cfg.disturbances.battery.enabled else DisturbanceConfig())
        if i == 420:
            ph.spawn_load("far", (5.0, 5.0, 0.05))
        if i == 2300:
            ph.reset(seed=seed + 1)
        ph.step(FlightInputs(armed=t > 0.3, rate_sp_frd_rad_s=rates, throttle_01=_throttle(t, i, after_reset)), servo,
                5 if i % 3 else 4)
        pending += ph._ff_out_pending  # noqa: SLF001
        flags.append(ph.pass_flags())
        if read_every and i % read_every == 0 and (i + 1) % 97 and i + 1 not in (350, 420, 2300):
            states.append(ph.state())
    return states, flags, ph, pending


@pytest.mark.parametrize(("kind", "battery"), [(ArmKind.ARM, False), (ArmKind.BAR, False), (ArmKind.ARM, True)])
@pytest.mark.parametrize("read_every", [0, 1, 7, 50])
def test_deferred_outputs_are_the_python_loops(kind: ArmKind, battery: bool, read_every: int) -> None:
    base = PhysicsConfig()
    cfg = replace(base, arm_kind=kind, disturbances=_SAG if battery else base.disturbances)
    fast, fast_flags, ph_fast, pending = _script(cfg, True, read_every)
    slow, slow_flags, ph_slow, _ = _script(cfg, False, read_every)
    assert pending > 300  # the outputs were left in the kernel's vectors most of the time
    assert fast_flags == slow_flags
    assert fast == slow
    assert ph_fast.state() == ph_slow.state()
    for name in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
        assert np.array_equal(getattr(ph_fast.data, name), getattr(ph_slow.data, name)), name
    ground = [f[2] for f in fast_flags]
    # the events at 350 and 420 in free flight, a landing after them, the second take-off
    assert ground[0] and not any(ground[300:450]) and any(ground[450:1400]) and not all(ground[1450:1800])
    assert any(f[1] for f in fast_flags[:2300])  # the first flip ends in a crash
