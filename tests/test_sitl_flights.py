"""Flights on the real autopilot: ArduCopter SITL (issue 14), scored against SIM_STATE ground truth.

Each flight runs in its own loopback-only network namespace (``unshare -n``), with its own SITL instance number and
a fresh directory: SITL, the SIM_STATE -> MCP1 mocap bridge and ``groundstation serve`` (the real path) as one
process tree, driven through the REST API (``groundstation.sitl.flights``). SITL runs in real time, so all flights
start at the first test that needs one (``flights`` fixture, ``PARALLEL`` at a time) and each test waits for its
own; the whole module adds about 4 minutes of wall time. Skipped, saying why, where the SITL binary
(``$ARDUCOPTER_SITL``, ``../shared/sitl/arducopter``) or a network namespace is not available.

No wall-clock assertion: every figure is of the vehicle (ground truth), not of the machine.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import pytest

from groundstation.sitl import netns
from groundstation.sitl.binary import find_binary, missing_reason
from groundstation.sitl.flights import run_isolated

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

if find_binary() is None:
    pytestmark.append(pytest.mark.skip(reason=missing_reason()))
elif netns.unavailable_reason() is not None:
    pytestmark.append(pytest.mark.skip(reason=f"no network namespace for SITL: {netns.unavailable_reason()}"))

PARALLEL = 4  # flights at a time (real time: more would starve each other on a 2-CPU machine)
# name -> run_isolated arguments (the instance numbers are given in order: 1, 2, ...)
FLIGHTS: dict[str, dict[str, Any]] = {
    "basic_rc": {"scenario": "basic", "backend": "rc"},
    "basic_att": {"scenario": "basic", "backend": "att"},
    "ctrl_c_att": {"scenario": "ctrl_c", "backend": "att"},
    "mocap_loss_rc": {"scenario": "mocap_loss", "backend": "rc"},
    "server_killed_rc": {"scenario": "server_killed", "backend": "rc"},
    "station_killed_rx": {"scenario": "station_killed", "backend": "rc", "receiver": True},
    "station_killed_norx": {"scenario": "station_killed", "backend": "rc", "receiver": False},
    "frozen_rc": {"scenario": "frozen", "backend": "rc"},
}


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Future[dict[str, Any]]]:
    ex = ThreadPoolExecutor(max_workers=PARALLEL)
    futs = {name: ex.submit(run_isolated, instance=i + 1, workdir=tmp_path_factory.mktemp(name), **job)
            for i, (name, job) in enumerate(FLIGHTS.items())}
    yield futs
    ex.shutdown(wait=True)


def result(flights: dict[str, Future[dict[str, Any]]], name: str) -> dict[str, Any]:
    r = flights[name].result()
    assert "error" not in r, f"{name}: {r['error']}\nlog: {r.get('log')}\nevents: {r.get('events')}"
    print(json.dumps(r.get("metrics"), indent=1))  # shown with -s / on failure
    return r


def m(r: dict[str, Any], key: str) -> float:
    return float(r["metrics"][key])


@pytest.mark.parametrize("backend", ["rc", "att"])
def test_flight_arm_takeoff_hover_circle_land_disarmed(flights: dict[str, Future[dict[str, Any]]],
                                                      backend: str) -> None:
    r = result(flights, f"basic_{backend}")
    # `ready` waited for the autopilot's own pre-arm checks (SYS_STATUS): the arm was accepted the first time
    assert m(r, "arm_refusals") == 0, r["log"]
    assert any("pre-arm" in why for why in r["ready_reasons"]), r["ready_reasons"]
    # take-off: the reference held while the vehicle is in the ground band, the integral not wound up there and
    # reset at lift-off, the climb re-planned (before: 0.7-0.9 m over a 1 m target in 4 of 4 runs; now 0.04-0.40 m:
    # SITL releases the vehicle from its ground band with a 4-7 m/s^2 kick; the 5 cm target is not reached in
    # every run, see docs/simulator.md §Measured)
    assert m(r, "takeoff_overshoot_m") <= 0.5
    # tracking, with the SITL quad's tune (groundstation.sitl.stack.SITL_TUNE; docs/simulator.md §Tracking accuracy):
    # targets 3 mm and 1 cm, measured 0.9-1.5 mm and 4.8-5.6 mm in single flights at load 5-14; the bounds leave
    # room for this module's four flights at once on a busy machine (with the thesis's defaults: 7.7-10.3 mm and
    # 25-28 mm even at load 0.2-3, so both fail there)
    assert m(r, "hover_rms_m") <= 0.006
    assert m(r, "circle_rms_m") <= 0.02
    # the landing ends disarmed (GUIDED_NOGPS: never before; ACRO: 9-13 s, by ArduCopter itself; now 2.7-3.1 s, the
    # reference having to run 12 cm below the CoM first; now 1.39-1.47 s: the spool-down starts at a 3 cm press), and
    # 'landed' is never shown with the vehicle armed after
    assert m(r, "touchdown_to_disarmed_s") <= 2.0
    assert r["armed_after_landing"] is False and r["state_after_landing"] in ("ready", "connected")
    assert m(r, "touchdown_speed_m_s") <= 0.7
    # Ctrl-C on the ground: exits cleanly
    assert m(r, "ctrl_c_to_exit_s") < math.inf and m(r, "exit_code") == 0


def test_ctrl_c_in_flight_lands_and_disarms(flights: dict[str, Future[dict[str, Any]]]) -> None:
    """Issue problem 2: on Ctrl-C the GUIDED_NOGPS station retried disarm 20 times a second for ever."""
    r = result(flights, "ctrl_c_att")
    assert m(r, "ctrl_c_to_disarmed_s") <= 10.0  # measured 6.2 s (7.5-7.6 s before the faster touchdown)
    # and the station exits soon after (measured 1.5-2.6 s after the disarm: the heartbeat saying so, the shutdown)
    assert m(r, "ctrl_c_to_exit_s") - m(r, "ctrl_c_to_disarmed_s") <= 5.0
    assert m(r, "touchdown_speed_m_s") <= 0.7


def test_mocap_loss_lands_blind_and_ends_disarmed(flights: dict[str, Future[dict[str, Any]]]) -> None:
    r = result(flights, "mocap_loss_rc")
    assert m(r, "disarmed_after_s") < 30.0  # the blind landing's disarm: refused, then LAND (its detector disarms)
    assert m(r, "touchdown_speed_m_s") <= 1.3  # blind: 0.4 m/s descent, pressed down after the predicted contact
    assert any("mocap_lost" in e for e in r["events"]), r["events"]


def test_server_process_killed_the_loop_process_lands(flights: dict[str, Future[dict[str, Any]]]) -> None:
    r = result(flights, "server_killed_rc")
    assert m(r, "disarmed_after_s") < 30.0
    assert m(r, "touchdown_speed_m_s") <= 0.7
    assert m(r, "drift_m") <= 0.5


@pytest.mark.parametrize("receiver", ["rx", "norx"])
def test_station_killed_the_vehicle_lands_by_itself(flights: dict[str, Future[dict[str, Any]]],
                                                   receiver: str) -> None:
    """Issue problem 6: with a receiver it flew the stale rates for 3 s (1.9 m) then dropped at 4.2 m/s; without
    one it drifted 1.1 m. The preflight now requires (and fix_params sets) the GCS failsafe to LAND within 0.3 s
    (FS_GCS_TIMEOUT), before RC_OVERRIDE_TIME (1 s) ends, and the radio failsafe 0.2 s (RC_FS_TIMEOUT) after the
    last override: without a receiver that is what lands it."""
    r = result(flights, f"station_killed_{receiver}")
    assert m(r, "touchdown_speed_m_s") <= 0.7
    assert m(r, "disarmed_after_s") < 40.0
    # LAND after the kill: with a receiver the GCS failsafe (0.3 s + ArduCopter's 3.3 Hz check; 0.76-0.77 s with
    # FS_GCS_TIMEOUT 0.5), without one the radio failsafe (0.19-0.27 s; 0.77 s with RC_FS_TIMEOUT 1)
    assert m(r, "mode_change_after_s") <= (0.75 if receiver == "rx" else 0.5)
    # drift (docs/reliability.md §Station death): LAND has no horizontal hold without a position; it coasts on what
    # the stale commands put on it and drifts on ArduCopter's own level error through its 4 s failsafe pause and the
    # descent. With the EKF settings the preflight recommends (fix_params writes them): 0.04-0.23 m without a
    # receiver (0.67-0.77 m with the defaults); with one 0.32-1.01 m (the GCS failsafe comes later). Target 0.5 m
    assert m(r, "drift_m") <= (2.5 if receiver == "rx" else 0.5)  # with a receiver: inside the fence


def test_mocap_repeating_poses_at_rest_does_not_trip_the_frozen_check(
        flights: dict[str, Future[dict[str, Any]]]) -> None:
    r = result(flights, "frozen_rc")
    assert r["failsafe_in_hover"] == "none" and r["state_in_hover"] == "flying", r["events"]
    assert not any("frozen" in e for e in r["events"]), r["events"]
