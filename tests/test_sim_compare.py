"""The side-by-side script (groundstation/sim/compare.py) flies the fake vehicle and ArduCopter SITL the same way;
docs/simulator.md §Side by side tabulates its figures. Here: it measures the fake (real time) and SITL (where the
binary is), and each figure is what that autopilot's own logic implies (behaviours, not wall-clock figures); and the
fake's ACRO yaw step, flown on the physics alone (deterministic), answers like SITL's (the figures measured there)."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from dataclasses import replace

import pytest

from groundstation.sim import compare
from groundstation.sim.autopilot import LAND_DETECT_S
from groundstation.sim.config import IRIS_AUTOTUNED_YAW, PhysicsConfig
from groundstation.sim.interface import FlightInputs, ServoInputs
from groundstation.sim.physics import QuadArmPhysics

# ArduCopter SITL's ACRO yaw step (compare.py, docs/simulator.md §Side by side): 0.3 stick, 0.957 rad/s asked
SITL_YAW_RISE_S, SITL_YAW_PEAK_RATIO = 0.38, 1.17


def _check(fig: dict[str, float]) -> None:
    nan_ok = {"death_rx_mode_s"}  # no mode change when the receiver takes over
    assert all(math.isfinite(v) for k, v in fig.items() if k not in nan_ok), fig
    assert 0.25 < fig["hover_demand"] < 0.6, fig
    assert fig["liftoff_delay_s"] > 0.0
    assert 0.0 <= fig["takeoff_overshoot_m"] < 0.5, fig  # ALT_HOLD stops the climb near where the stick centred
    for axis in ("roll", "pitch"):
        assert 0.8 < fig[f"acro_{axis}_peak_ratio"] < 1.5, fig  # ACRO flies the rate its sticks ask for
    assert 1.0 < fig["acro_yaw_peak_ratio"] < 1.6, fig  # yaw overshoots the rate asked...
    assert 0.9 < fig["acro_yaw_settled_ratio"] < 1.1, fig  # ...and settles on it
    # LAND disarms through its land detector: not before it can have fired, and not never
    assert LAND_DETECT_S <= fig["touchdown_to_disarmed_s"] < 10.0, fig
    # the station dies, receiver present: no failsafe (mode unchanged); the last override is flown for
    # RC_OVERRIDE_TIME (3 s), then the receiver's low throttle: ALT_HOLD sinks at full rate, lands, disarms
    assert fig["death_rx_mode"] == -1.0 and math.isnan(fig["death_rx_mode_s"]), fig
    assert fig["death_rx_touchdown_s"] > 3.0 and fig["death_rx_touchdown_m_s"] > 1.0, fig
    # no receiver (SIM_RC_FAIL 1): radio failsafe 1 s after the last frame, LAND (no GPS: no RTL), a LAND_SPEED
    # touchdown, disarmed by the land detector
    assert fig["death_norx_mode"] == 9.0 and 0.8 <= fig["death_norx_mode_s"] < 2.0, fig  # RC_FS_TIMEOUT: 1 s
    assert fig["death_norx_touchdown_m_s"] < 0.8, fig
    assert fig["death_norx_disarmed_s"] > fig["death_norx_touchdown_s"], fig
    for k in ("death_rx", "death_norx"):
        assert 0.5 < fig[f"{k}_height_m"] < 2.0, fig  # the gentle climb stopped near 1 m
        # no horizontal position control without GPS: SITL drifts 1.7-3.1 m (its EKF's attitude), the fake ~0
        assert fig[f"{k}_drift_m"] < 5.0, fig
    # a failsafe's LAND pauses 4 s at its height before its LAND_SPEED descent
    assert fig["death_norx_touchdown_s"] > fig["death_norx_mode_s"] + 4.0 + 0.5 * fig["death_norx_height_m"], fig


def test_the_fake_vehicle_measured_by_the_side_by_side_script() -> None:
    _check(compare._run_fake(argparse.Namespace(instance=0)))  # noqa: SLF001


@pytest.mark.slow
def test_arducopter_sitl_measured_by_the_same_script() -> None:
    if compare.sitl_binary() is None:
        pytest.skip("ArduCopter SITL binary absent ($ARDUCOPTER_SITL, ../shared/sitl/arducopter)")
    if os.geteuid() != 0:
        pytest.skip("SITL runs in a loopback-only network namespace (unshare -n): needs root")
    out = subprocess.run([sys.executable, "-m", "groundstation.sim.compare", "--target", "sitl", "--json",
                          "--instance", "39"], capture_output=True, text=True, timeout=400)
    assert out.returncode == 0, out.stderr[-2000:]
    fig = {k.removeprefix("sitl_"): v for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items()}
    _check(fig)


def _yaw_step(cfg: PhysicsConfig, want_rad_s: float, hold_s: float = 2.0) -> list[tuple[float, float]]:
    """The ACRO controller and the physics alone (lockstep), hovering at 1 m: a yaw-rate step of ``want_rad_s``
    held ``hold_s``; (t, FRD yaw rate) every 10 ms."""
    ph = QuadArmPhysics(replace(cfg, initial_height_m=1.0), seed=0)
    thr = cfg.ideal_hover_throttle(cfg.carried_mass_kg())
    out = []
    for k in range(int(hold_s * 100)):
        ph.step(FlightInputs(armed=True, rate_sp_frd_rad_s=(0.0, 0.0, want_rad_s), throttle_01=thr),
                ServoInputs(arm_pwm_us=1460), n_steps=10)
        out.append(((k + 1) * 0.01, ph.state().gyro_frd_rad_s[2]))
    return out


def _step_figures(series: list[tuple[float, float]], want: float) -> tuple[float, float, float]:
    rise = next((t for t, r in series if r >= 0.63 * want), math.nan)
    late = [r for t, r in series if t >= series[-1][0] - 0.5]
    return rise, max(r for _, r in series) / want, sum(late) / len(late) / want


def test_the_fakes_acro_yaw_step_answers_like_sitls() -> None:
    """The airframe's yaw damping (SITL's quad's decay rate) under the IRIS+'s autotuned ATC_RAT_YAW: the 0.3 stick
    ACRO yaw step rises, overshoots and settles like SITL's: within 0.3 s on the rise (issue 15's tolerance), within
    15 % on the peak (a margin under its 20 % for the real-time figures' spread), on the commanded rate at the end.
    Undamped (the fake before) it overshot 1.39x: 19 % over SITL's."""
    want = math.radians(202.5) * compare._expo(compare._stick_dz(compare.STICK_STEP, 20.0), 0.0)  # noqa: SLF001
    base = PhysicsConfig()
    assert base.rate_loop.yaw == IRIS_AUTOTUNED_YAW
    rise, peak, settled = _step_figures(_yaw_step(base, want), want)
    assert abs(rise - SITL_YAW_RISE_S) < 0.3, rise
    assert abs(peak / SITL_YAW_PEAK_RATIO - 1.0) < 0.15, peak
    assert abs(settled - 1.0) < 0.02, settled
    undamped = replace(base, airframe=replace(base.airframe, yaw_damping_Nm_s_rad=0.0))
    _, peak_u, _ = _step_figures(_yaw_step(undamped, want), want)
    assert peak_u / SITL_YAW_PEAK_RATIO - 1.0 > 0.15, peak_u
