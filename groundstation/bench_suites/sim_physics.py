"""Benchmark of the fake vehicle's physics alone (no MAVLink, no mocap): simulated seconds per wall second.

``sim_physics_realtime_factor``: quadrotor + arm, MuJoCo at 1 kHz, ArduCopter's rate loop at 400 Hz, hover
inputs (armed, zero rates, the hover throttle of the carried mass), default disturbances (none), in the air.
Also ``sim_physics_mj_step_us`` (MuJoCo's step alone, same model, same state) and ``sim_physics_tick_us`` (the
Python part per onboard-loop tick, derived), to show where the time goes, and
``sim_physics_cpu_realtime_factor`` (per CPU second of this thread: steadier on a shared machine). In free flight
the ticks and MuJoCo's steps run in one compiled kernel (``groundstation.sim.physics_jit``) when numba is installed;
``sim_physics_python_loop_cpu_realtime_factor`` is the same flight through the Python tick loop (the onboard
controller still compiled), measured in the same run; with ``GS_SIM_NO_JIT=1`` everything is pure Python.
Medians over repeats.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import mujoco

from groundstation.sim.config import DisturbanceConfig, PhysicsConfig
from groundstation.sim.interface import ServoInputs
from groundstation.sim.physics import QuadArmPhysics, hover_inputs


def _physics(disturbances: DisturbanceConfig | None = None,
             compiled_free_flight: bool = True) -> tuple[QuadArmPhysics, PhysicsConfig]:
    cfg = replace(PhysicsConfig(), initial_height_m=2.0)
    if disturbances is not None:
        cfg = replace(cfg, disturbances=disturbances)
    return QuadArmPhysics(cfg, seed=1, compiled_free_flight=compiled_free_flight), cfg


def _rtf(ph: QuadArmPhysics, cfg: PhysicsConfig, sim_s: float, repeats: int) -> tuple[float, float]:
    flight = hover_inputs(cfg, cfg.ideal_hover_throttle(cfg.carried_mass_kg()))
    servo = ServoInputs()
    n = int(round(sim_s / ph.dt_s))
    ph.step(flight, servo, 200)  # warm up
    out, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        for _ in range(n // 10):
            ph.step(flight, servo, 10)  # 10 ms per call, as a 100 Hz mocap/lockstep driver calls it
        out.append(sim_s / (time.perf_counter() - t0))
        cpu.append(sim_s / (time.thread_time() - c0))
    return statistics.median(out), statistics.median(cpu)


def run_bench(quick: bool) -> dict[str, float]:
    sim_s = 2.0 if quick else 10.0
    repeats = 3 if quick else 5
    ph, cfg = _physics()
    rtf, rtf_cpu = _rtf(ph, cfg, sim_s, repeats)
    ph_lab, cfg_lab = _physics(DisturbanceConfig.lab())
    rtf_lab, _ = _rtf(ph_lab, cfg_lab, sim_s, repeats)
    ph_py, cfg_py = _physics(compiled_free_flight=False)  # the same flight through the Python tick loop (A/B)
    _, rtf_py_cpu = _rtf(ph_py, cfg_py, sim_s, repeats)
    # MuJoCo alone on the same model and state (contacts as the physics leaves them in free flight)
    m, d = ph.model, ph.data
    steps = int(sim_s / ph.dt_s)
    mj = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=steps)
        mj.append((time.perf_counter() - t0) / steps * 1e6)
    mj_us = statistics.median(mj)
    ticks_per_s = cfg.rate_loop.loop_hz
    wall_per_sim_s_us = 1e6 / rtf
    tick_us = (wall_per_sim_s_us - mj_us / ph.dt_s) / ticks_per_s
    return {
        "sim_physics_realtime_factor": round(rtf, 1),
        "sim_physics_cpu_realtime_factor": round(rtf_cpu, 1),
        "sim_physics_python_loop_cpu_realtime_factor": round(rtf_py_cpu, 1),
        "sim_physics_lab_disturbances_realtime_factor": round(rtf_lab, 1),
        "sim_physics_mj_step_us": round(mj_us, 2),
        "sim_physics_tick_us": round(tick_us, 2),
    }


if __name__ == "__main__":
    print(run_bench(quick=False))
