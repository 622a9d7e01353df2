"""`groundstation bench --json`: stdout carries exactly one JSON object, whatever the suites print."""

import json
import os
import subprocess
import sys

from groundstation import bench


def test_banners_printed_by_suites_go_to_stderr(capfd) -> None:  # type: ignore[no-untyped-def]
    with bench._stdout_to_stderr():
        print("viser banner via print")
        os.write(1, b"banner via fd 1\n")
        subprocess.run([sys.executable, "-c", "print('child banner')"], check=True)
    print("after")
    out, err = capfd.readouterr()
    assert out == "after\n"
    assert "viser banner via print" in err and "banner via fd 1" in err and "child banner" in err


def test_bench_json_is_one_object_with_the_controller_keys() -> None:
    proc = subprocess.run([sys.executable, "-m", "groundstation.cli", "bench", "--only", "controllers", "--quick",
                           "--json"], capture_output=True, text=True, timeout=300, check=True)
    data = json.loads(proc.stdout)
    assert data["machine"]["cpus"] >= 1
    for key in ("controller_step_us_median", "controller_step_us_p99", "manipulator_step_us_median"):
        assert data[key] > 0.0


def test_platform_suite_measures_every_gap() -> None:
    """``--only platform``: every gap's sendto and Python figure is a positive CPU time (what they are relative to
    each other is the machine's, printed, not asserted)."""
    from groundstation.bench_suites import platform

    data = platform.run_bench(quick=True)
    gaps = ("back_to_back", "after_1ms_spin", "after_2ms_spin", "after_5ms_spin", "after_5ms_sleep",
            "after_5ms_kept_warm")
    for gap in gaps:
        assert data[f"platform_udp_sendto_us_{gap}"] > 0.0
    for gap in ("back_to_back", "after_5ms_spin"):
        assert data[f"platform_python_us_{gap}"] > 0.0
    assert data["platform_udp_sendto_cold_ratio"] == round(
        data["platform_udp_sendto_us_after_5ms_spin"] / data["platform_udp_sendto_us_back_to_back"], 2)
    print({k: v for k, v in data.items()})
