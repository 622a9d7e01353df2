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
