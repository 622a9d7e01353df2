"""The Simulator panel's control channel (groundstation/sim/control.py): a running ``SimVehicle`` (real time,
its own thread, loopback sockets) served over a multiprocessing pipe, driven by ``PipeSimulatorControl``
exactly as the demo's dashboard drives the child process."""

from __future__ import annotations

import dataclasses
import multiprocessing
import threading
from collections.abc import Iterator

import pytest

from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.control import PipeSimulatorControl, start_control_thread
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig


@pytest.fixture()
def rig() -> Iterator[tuple[SimVehicle, PipeSimulatorControl]]:
    ours, theirs = multiprocessing.Pipe()
    vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(
        rate_hz=50.0, target=("127.0.0.1", 9))), physics_config=dataclasses.replace(PhysicsConfig(),
                                                                                   arm_kind=ArmKind.NONE))
    stop = threading.Event()
    vehicle.start()
    server = start_control_thread(theirs, vehicle, stop)
    try:
        yield vehicle, PipeSimulatorControl(ours, timeout_s=10.0)
    finally:
        stop.set()
        server.join(5.0)
        vehicle.stop()
        vehicle.join(5.0)
        ours.close()
        theirs.close()
    assert not server.is_alive()


def _names(vehicle: SimVehicle) -> set[str]:
    return {b.name for b in vehicle.call(lambda ph: ph.mocap_bodies())}


def test_disturbances_wind_spawn_bar_reset(rig: tuple[SimVehicle, PipeSimulatorControl]) -> None:
    vehicle, sim = rig
    assert "wind (0.50, -0.20, 0.00)" in sim.set_wind((0.5, -0.2, 0.0), 0.3)
    d = vehicle.call(lambda ph: ph._dist_cfg)
    assert d.wind.mean_enu_m_s == (0.5, -0.2, 0.0) and d.wind.gust_std_m_s == 0.3 and not d.battery.enabled
    assert "on" in sim.set_disturbances(True)
    d = vehicle.call(lambda ph: ph._dist_cfg)
    assert d.battery.enabled and d.ground_effect.thrust_gain and d.wind.mean_enu_m_s == (0.5, -0.2, 0.0)
    sim.set_disturbances(False)
    assert not vehicle.call(lambda ph: ph._dist_cfg).battery.enabled
    # a load appears in the mocap stream under the next load id
    detail = sim.spawn_load("crate", (0.5, 0.0, 0.05), 0.2)
    assert "crate" in detail and "mocap body id 20" in detail and "crate" in _names(vehicle)
    with pytest.raises(ValueError, match="exists"):  # the physics refuses a duplicate name: the reply says why
        sim.spawn_load("crate", (0.0, 0.5, 0.05), 0.2)
    with pytest.raises(ValueError, match="0 < m"):
        sim.spawn_load("feather", (0.0, 0.5, 0.05), 0.0)
    # the fixed bar: the physics is rebuilt with it (its mocap body appears), and back
    assert "bar" in sim.set_fixed_bar(True)
    assert vehicle.physics.config.arm_kind is ArmKind.BAR and "bar" in _names(vehicle)
    assert "none" in sim.set_fixed_bar(False)
    assert vehicle.physics.config.arm_kind is ArmKind.NONE and "bar" not in _names(vehicle)
    # reset: the initial scene (spawned loads gone), the configured disturbances
    sim.spawn_load("crate2", (0.5, 0.5, 0.05), 0.2)
    assert "reset" in sim.reset()
    assert "crate2" not in _names(vehicle) and vehicle.call(lambda ph: ph._dist_cfg).wind.mean_enu_m_s == (0, 0, 0)


def test_refused_while_armed(rig: tuple[SimVehicle, PipeSimulatorControl]) -> None:
    vehicle, sim = rig
    vehicle.call(lambda ph: setattr(vehicle.autopilot, "armed", True))  # as if a GCS had armed it
    try:
        with pytest.raises(ValueError, match="armed"):
            sim.reset()
        with pytest.raises(ValueError, match="armed"):
            sim.set_fixed_bar(True)
        assert vehicle.physics.config.arm_kind is ArmKind.NONE
    finally:
        vehicle.call(lambda ph: setattr(vehicle.autopilot, "armed", False))


def test_no_answer_is_a_timeout_not_a_hang() -> None:
    ours, theirs = multiprocessing.Pipe()
    try:
        with pytest.raises(TimeoutError, match="did not answer"):
            PipeSimulatorControl(ours, timeout_s=0.2).reset()
    finally:
        ours.close()
        theirs.close()


def test_sim_cli_rate_loop_only_flag() -> None:
    """`groundstation sim --rate-loop-only` builds the demo's fake vehicle (ACRO rate loop only, ACRO_OPTIONS bit 1)."""
    import argparse

    from groundstation.sim import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    for argv, want in ((["--rate-loop-only"], True), ([], False)):
        vehicle = cli.build(p.parse_args(["--mavlink-port", "0", "--no-gcs-out", "--arm", "none", *argv]))
        try:
            assert vehicle.physics.config.rate_loop.rate_loop_only is want
            assert vehicle.physics.config.arm_kind is ArmKind.NONE
        finally:
            vehicle.close()
