"""``SimVehicleConfig.cpu_latency_us`` / ``groundstation sim --cpu-latency-us``: the fake vehicle holds a PM QoS
request (groundstation/cpu_latency.py) exactly while it runs, refuses a bad value at construction, and a refused
request (not root, no device) changes nothing but a warning. Times are simulated; nothing waits on the clock."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

import pytest

from groundstation import cpu_latency
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

sys.path.insert(0, str(Path(__file__).parent))
from sim_pilot import SimPilot  # noqa: E402


def _device_value() -> int:
    with open(cpu_latency.CPU_LATENCY_DEVICE, "rb") as f:
        return int.from_bytes(f.read(4), sys.byteorder, signed=True)


def _fly(cpu_latency_us: int | None, during: list[tuple[bool, int | None]]) -> SimVehicle:
    """A lockstep vehicle flown 0.5 s by the test pilot; ``during`` gets (held, device value) mid-run."""
    pilot = SimPilot()
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, cpu_latency_us=cpu_latency_us,
                                          mocap=MocapStreamConfig(target=pilot.mocap_address)))
    pilot.connect(vehicle.mavlink_address)
    vehicle.start()
    try:
        pilot.step(2)
        pilot.run_for(0.5)  # the vehicle is inside run(): it advances only on the pilot's acks
        readable = os.path.exists(cpu_latency.CPU_LATENCY_DEVICE) and os.access(cpu_latency.CPU_LATENCY_DEVICE,
                                                                                 os.R_OK)
        during.append((vehicle.cpu_latency_held, _device_value() if readable else None))
        assert vehicle.t_sim_s >= 0.5
    finally:
        vehicle.stop()
        assert vehicle.join(5.0), "vehicle thread did not stop"
        pilot.close()
    assert vehicle.error is None, vehicle.error
    return vehicle


def test_bad_values_are_refused_at_construction() -> None:
    for bad in (-1, cpu_latency.MAX_CPU_LATENCY_US + 1):
        with pytest.raises(ValueError, match="cpu_latency_us"):
            SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), cpu_latency_us=bad))


def test_no_request_by_default() -> None:
    during: list[tuple[bool, int | None]] = []
    _fly(None, during)
    assert during[0][0] is False


def test_request_is_held_while_running_and_ends_with_the_run() -> None:
    if not (os.path.exists(cpu_latency.CPU_LATENCY_DEVICE)
            and os.access(cpu_latency.CPU_LATENCY_DEVICE, os.W_OK | os.R_OK)):
        pytest.skip("no writable /dev/cpu_dma_latency here (not root, or not Linux)")
    before = _device_value()
    if before <= 7:
        pytest.skip(f"another process already holds a PM QoS request of {before} us")
    during: list[tuple[bool, int | None]] = []
    _fly(7, during)
    held, value = during[0]
    assert held is True
    assert value is not None and value <= 7  # the effective limit is the strictest request alive
    assert _device_value() == before  # the vehicle's request ended with its run


def test_a_refused_request_flies_on_with_a_warning(monkeypatch: pytest.MonkeyPatch,
                                                  caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="groundstation.cpu_latency")
    monkeypatch.setattr(cpu_latency, "CPU_LATENCY_DEVICE", "/nonexistent/cpu_dma_latency")
    during: list[tuple[bool, int | None]] = []
    vehicle = _fly(0, during)
    assert during[0][0] is False
    assert vehicle.stats().frames_sent >= 50  # it flew: 0.5 s of 100 Hz mocap, each frame acked
    assert "SimVehicleConfig.cpu_latency_us=0 refused" in caplog.text


def test_cli_flag_reaches_the_config_and_a_bad_value_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    from groundstation.sim import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    base = ["--mavlink-port", "0", "--no-gcs-out", "--arm", "none"]
    for argv, want in ((["--cpu-latency-us", "0"], 0), ([], None)):
        vehicle = cli.build(p.parse_args([*base, *argv]))
        try:
            assert vehicle.config.cpu_latency_us == want
        finally:
            vehicle.close()
    assert cli.run(p.parse_args([*base, "--cpu-latency-us", "-5"])) == 2
    assert "cpu_latency_us -5 is outside" in capsys.readouterr().err
