"""The physics' compiled free-flight path (groundstation/sim/physics_jit.py): the Python loop's results bit for bit.

Each case flies the same input sequence twice, with and without the kernel, through take-off from the ground,
free flight with changing rates, servo commands, the torque-driven arm, a flip that trips the crash check (bar)
and a landing, and compares every ``PhysicsState`` and the raw MuJoCo state. The kernel must also have run most
of the ticks (the comparison would otherwise be vacuous).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from groundstation.sim import physics_jit
from groundstation.sim.config import ArmKind, BatteryConfig, DisturbanceConfig, PhysicsConfig
from groundstation.sim.interface import FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.physics import QuadArmPhysics

# the kernel itself (not there with GS_SIM_NO_JIT set: test_kernel_available allows that run)
needs_kernel = pytest.mark.skipif(not physics_jit.FREE_FLIGHT_AVAILABLE, reason="no free-flight kernel (GS_SIM_NO_JIT)")


def test_kernel_available() -> None:
    """numba is a dependency and libmujoco ships with the mujoco wheel: the fast path exists here."""
    assert physics_jit.FREE_FLIGHT_AVAILABLE or os.environ.get("GS_SIM_NO_JIT")


class _TickCounter:
    """Counts the ticks the kernel ran (wraps physics_jit.free_flight for one test)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.ticks = 0
        orig = physics_jit.free_flight

        def counted(*args: object) -> int:
            rest = orig(*args)  # type: ignore[arg-type]
            self.ticks += int(args[1][physics_jit.I_TICKS])  # type: ignore[index]
            return rest

        monkeypatch.setattr(physics_jit, "free_flight", counted)


def _fly(cfg: PhysicsConfig, compiled: bool, sim_s: float, seed: int = 3) -> tuple[list[PhysicsState], QuadArmPhysics]:
    ph = QuadArmPhysics(cfg, seed=seed, compiled_free_flight=compiled)
    rng = np.random.default_rng(11)
    out = []
    i = 0
    while ph.time_s < sim_s:
        t = ph.time_s
        rates = tuple(float(x) for x in rng.normal(0.0, 0.3, 3)) if i % 20 else (0.0, 0.0, 0.0)
        if 6.0 < t < 8.5:
            rates = (6.0, 0.0, 0.0)  # a flip held > 2 s: the crash check's timer (unless it recovers)
        thr = 0.55 if t < 2.0 else (0.42 + 0.05 * math.sin(i / 30.0) if t < 9.0 else 0.25)
        servo = ServoInputs(arm_pwm_us=1000 + (i * 37) % 1000, gripper_pwm_us=1000 if i % 400 < 200 else 1600)
        if 3.0 < t < 4.5:  # torque-driven arm (ch. 8 controller), then bumpless back to the servo
            servo = ServoInputs(arm_pwm_us=0, arm_torque_Nm=0.3 * math.sin(4.0 * t))
        ph.step(FlightInputs(armed=t > 0.3, rate_sp_frd_rad_s=rates, throttle_01=thr), servo, 5 if i % 3 else 4)
        out.append(ph.state())
        i += 1
    return out, ph


@pytest.mark.parametrize(("kind", "battery"), [(ArmKind.ARM, False), (ArmKind.BAR, False), (ArmKind.NONE, False),
                                               (ArmKind.ARM, True)])
@needs_kernel
def test_free_flight_kernel_is_bit_identical(kind: ArmKind, battery: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    # a small pack so that the sag is large within the run
    dist = DisturbanceConfig(battery=BatteryConfig(enabled=True, capacity_mAh=60.0)) if battery else DisturbanceConfig()
    cfg = replace(PhysicsConfig(), arm_kind=kind, disturbances=dist)
    counter = _TickCounter(monkeypatch)
    fast, ph_fast = _fly(cfg, True, 12.0)
    slow, ph_slow = _fly(cfg, False, 12.0)
    assert counter.ticks > 0.5 * 12.0 * cfg.rate_loop.loop_hz  # most of the 400 Hz ticks ran compiled
    assert any(s.on_ground for s in fast) and max(s.p_enu_m[2] for s in fast) > 2.0  # ground and free flight
    for a, b in zip(fast, slow, strict=True):
        assert a == b, (a.t_s, a, b)
    if battery:
        assert fast[-1].battery_remaining_01 < 0.5 and fast[-1].battery_v < 12.0  # it did sag (12.6 V full)
    for name in ("qpos", "qvel", "act", "ctrl", "xfrc_applied"):
        assert np.array_equal(getattr(ph_fast.data, name), getattr(ph_slow.data, name)), name


def test_kernel_runs_the_crash_check(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = replace(PhysicsConfig(), arm_kind=ArmKind.BAR)
    fast, _ = _fly(cfg, True, 12.0)
    slow, _ = _fly(cfg, False, 12.0)
    crashed_fast = [s.t_s for s in fast if s.crashed]
    assert crashed_fast and crashed_fast[0] == next(s.t_s for s in slow if s.crashed)


def test_disturbances_use_the_python_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Gusts and ground effect are not in the kernel: with them the Python tick runs every time."""
    cfg = replace(PhysicsConfig(), initial_height_m=2.0, disturbances=DisturbanceConfig.lab())
    counter = _TickCounter(monkeypatch)
    fast, _ = _fly(cfg, True, 1.0)
    slow, _ = _fly(cfg, False, 1.0)
    assert counter.ticks == 0
    assert fast == slow


def test_no_jit_environment_disables_the_kernel() -> None:
    code = ("from groundstation.sim import physics_jit as f; from groundstation.sim.physics import QuadArmPhysics, "
            "hover_inputs; from groundstation.sim.config import PhysicsConfig; from groundstation.sim.interface "
            "import ServoInputs; p = QuadArmPhysics(PhysicsConfig()); p.step(hover_inputs(p.config), ServoInputs(), "
            "50); print(f.FREE_FLIGHT_AVAILABLE, p._ff_ok, p.time_s)")
    env = {**os.environ, "GS_SIM_NO_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "0.05"]


@needs_kernel
def test_kernel_rebinds_to_a_rebuilt_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel works on MjData through the addresses ``physics_jit.bind`` wrote: after ``reset`` (a new MjData)
    it flies the new one, exactly as the Python loop does."""
    cfg = replace(PhysicsConfig(), initial_height_m=1.5)
    counter = _TickCounter(monkeypatch)
    runs = []
    for compiled in (True, False):
        ph = QuadArmPhysics(cfg, seed=4, compiled_free_flight=compiled)
        out = []
        for k in range(2):
            if k:
                ph.reset(seed=5)
            for i in range(150):
                ph.step(FlightInputs(armed=True, rate_sp_frd_rad_s=(0.2 * k, -0.1, 0.3), throttle_01=0.45 + 0.001 * i),
                        ServoInputs(arm_pwm_us=1200 + 3 * i), 5)
                out.append(ph.state())
        runs.append(out)
    assert counter.ticks > 400
    assert runs[0] == runs[1]


def test_bind_refuses_arrays_the_kernel_cannot_address() -> None:
    iv = np.zeros(physics_jit.N_I, dtype=np.int64)
    good = {n: np.zeros(8) for n in ("qpos", "qvel", "ctrl", "act", "xfrc", "s", "c")}
    kept = physics_jit.bind(iv, 1, 2, **good)
    assert len(kept) == 7 and iv[physics_jit.I_QPOS] == good["qpos"].ctypes.data and iv[physics_jit.I_QPOS + 1] == 8
    for bad in (np.zeros(16)[::2], np.zeros(8, dtype=np.float32), np.zeros((2, 4))):
        with pytest.raises(ValueError, match="contiguous float64"):
            physics_jit.bind(iv, 1, 2, **{**good, "qvel": bad})
