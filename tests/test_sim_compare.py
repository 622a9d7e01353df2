"""The side-by-side script (groundstation/sim/compare.py) flies the fake vehicle and ArduCopter SITL the same way;
docs/simulator.md §Side by side tabulates its figures. Here: it measures the fake (real time) and SITL (where the
binary is), and each figure is what that autopilot's own logic implies."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import pytest

from groundstation.sim import compare
from groundstation.sim.autopilot import LAND_DETECT_S


def _check(fig: dict[str, float]) -> None:
    assert all(math.isfinite(v) for k, v in fig.items() if not k.endswith("_rise_s")), fig
    assert 0.25 < fig["hover_demand"] < 0.6, fig
    assert fig["liftoff_delay_s"] > 0.0
    for axis in ("roll", "pitch"):
        assert 0.6 < fig[f"acro_{axis}_rate_ratio"] < 1.5, fig  # ACRO flies the rate its sticks ask for
    assert 0.3 < fig["acro_yaw_rate_ratio"] < 1.5, fig
    # LAND disarms through its land detector: not before it can have fired, and not never
    assert LAND_DETECT_S <= fig["touchdown_to_disarmed_s"] < 10.0, fig


def test_the_fake_vehicle_measured_by_the_side_by_side_script() -> None:
    _check(compare._run_fake(compare.argparse.Namespace(instance=0)))  # noqa: SLF001


@pytest.mark.slow
def test_arducopter_sitl_measured_by_the_same_script() -> None:
    if compare.sitl_binary() is None:
        pytest.skip("ArduCopter SITL binary absent ($ARDUCOPTER_SITL, ../shared/sitl/arducopter)")
    if os.geteuid() != 0:
        pytest.skip("SITL runs in a loopback-only network namespace (unshare -n): needs root")
    out = subprocess.run([sys.executable, "-m", "groundstation.sim.compare", "--target", "sitl", "--json",
                          "--instance", "9"], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    fig = {k.removeprefix("sitl_"): v for k, v in json.loads(out.stdout.strip().splitlines()[-1]).items()}
    _check(fig)
