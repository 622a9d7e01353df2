"""``ControlLoop._supervisor_inputs`` (the mocap age and the tilt written out, positional construction) against
the form it replaced: ``SupervisorInputs(...)`` by keyword with ``max(0, now - t_pose)`` (inf before a pose) and
``acos(max(-1, min(1, R33)))`` (NaN without an estimate; a NaN R33 clamps to 1, tilt 0, as before); the land
detector's inputs are the previous tick's reference and thrust (NaN without them)."""

from __future__ import annotations

import asyncio
import math
import random
from dataclasses import replace
from pathlib import Path

import pytest
from runtime_doubles import FakeLink, FakeMocap

from controllers.geometry import R_from_quat_wxyz
from controllers.types import ControlOutput, Setpoint
from groundstation.app import build_runtime
from groundstation.commands_api import CommandQueue
from groundstation.estimator import VehicleEstimate, make_estimator
from groundstation.interfaces import LinkStatus, RateThrustCommand
from groundstation.loop import ControlLoop, LockstepClock
from groundstation.settings import load_settings
from groundstation.snapshot import SupervisorState
from groundstation.supervisor import SupervisorInputs

_Z3 = (0.0, 0.0, 0.0)
_OUT = ControlOutput(9.8, 14.1, (0.0, 0.0, 1.0), (0.0, 0.0, 9.8), _Z3, _Z3, _Z3, _Z3, 0.0, 0.0, _Z3, _Z3)


def _old_form(loop: ControlLoop, now: float, est: VehicleEstimate | None, com_p: tuple[float, float, float] | None,
              com_v: tuple[float, float, float] | None, t_mono: float) -> SupervisorInputs:
    ls = loop._link_status
    fault = loop._fault
    if not fault and com_p is not None and not (all(math.isfinite(c) for c in com_p)
                                                and (com_v is None or all(math.isfinite(c) for c in com_v))):
        fault = "non-finite estimate"
    if not math.isfinite(loop._last_pose_t_s):
        age = math.inf
    else:
        age = max(0.0, (now if loop._lockstep else t_mono) - loop._last_pose_t_s)
    return SupervisorInputs(t_s=now, link_connected=ls.connected, vehicle_armed=ls.armed, mocap_age_s=age,
                            preflight_problems=loop._preflight(), com_p_m=com_p, com_v_m_s=com_v,
                            tilt_rad=math.acos(max(-1.0, min(1.0, est.R_wb[2][2]))) if est is not None else math.nan,
                            fault=fault,
                            ref_below_m=(com_p[2] - loop._last_ref.p_m[2]
                                         if loop._last_ref is not None and com_p is not None else math.nan),
                            thrust_acc_m_s2=(loop._last_cmd.thrust_N / loop._mass  # commanded, after the cap
                                             if loop._last_out is not None and loop._last_cmd is not None
                                             else math.nan))


@pytest.mark.parametrize("lockstep", [True, False])
def test_supervisor_inputs_are_the_keyword_form(lockstep: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    settings = load_settings(None, {"loop": {"lockstep": lockstep}})
    problems: list[tuple[str, ...]] = [()]
    loop = ControlLoop(settings, FakeLink(), FakeMocap(), make_estimator(), CommandQueue(),  # type: ignore[arg-type]
                       clock=LockstepClock() if lockstep else None, preflight=lambda: problems[0])
    rng = random.Random(3)
    t_mono = 1234.5
    monkeypatch.setattr("groundstation.loop._monotonic", lambda: t_mono)
    for k in range(400):
        now = rng.uniform(0, 100)
        loop._last_pose_t_s = rng.choice((-math.inf, now - rng.uniform(-0.01, 0.5), t_mono - rng.uniform(-0.01, 0.5)))
        loop._fault = rng.choice(("", "", "tick error"))
        problems[0] = rng.choice(((), ("ACRO_TRAINER is 2",)))
        R = R_from_quat_wxyz(tuple(rng.gauss(0, 1) for _ in range(4)))  # type: ignore[arg-type]
        r33 = rng.choice((R[2][2], 1.0, -1.0, 1.0000000000000002, -1.0000000000000002, math.nan))
        R = (R[0], R[1], (R[2][0], R[2][1], r33))
        est = None if k % 9 == 0 else VehicleEstimate(now, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), R, (1.0, 0.0, 0.0, 0.0),
                                                       (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True)
        com_p = None if est is None else rng.choice(((0.1, 0.2, 1.0), (math.nan, 0.0, 1.0)))
        com_v = None if com_p is None else rng.choice(((0.0, 0.1, 0.0), (0.0, math.inf, 0.0)))
        loop._last_ref = rng.choice((None, Setpoint(p_m=(0.0, 0.0, rng.uniform(-1.0, 2.0)))))
        loop._last_out = None if k % 5 == 0 else replace(_OUT, thrust_acc_m_s2=rng.uniform(0.0, 20.0))
        loop._last_cmd = None if k % 7 == 0 else RateThrustCommand((0.0, 0.0, 0.0), rng.uniform(0.0, 30.0))
        got = loop._supervisor_inputs(now, est, com_p, com_v)
        assert repr(got) == repr(_old_form(loop, now, est, com_p, com_v, t_mono)), k


class _CountingLink(FakeLink):
    def __init__(self) -> None:
        super().__init__()
        self.status_calls = 0

    def status(self) -> LinkStatus:
        self.status_calls += 1
        return super().status()


def test_a_tick_reads_the_link_once_and_sees_a_change_a_tick_later(tmp_path: Path) -> None:
    """The status read after a tick's send is the next tick's input (one ``status()`` a tick, not two); a link that
    drops reaches the supervisor within two ticks, and with nothing sent each tick reads the link itself."""
    link = _CountingLink()
    rt = build_runtime(load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 50.0}}), link=link,
                       mocap=FakeMocap(rate_hz=100.0))

    async def body() -> None:
        await rt.start(own_thread=False)
        try:
            while rt.loop.latest().seq < 20:
                await asyncio.sleep(0.01)
            calls0, ticks0 = link.status_calls, rt.loop._ticks
            await asyncio.sleep(0.5)
            calls, ticks = link.status_calls - calls0, rt.loop._ticks - ticks0
            assert ticks >= 10
            assert calls <= ticks + 2, (calls, ticks)  # one per tick (+ a command's or the preflight's)
            link.connected = False
            t_drop = rt.loop._ticks
            while rt.loop.latest().supervisor.state is not SupervisorState.DISCONNECTED:
                await asyncio.sleep(0.002)
                assert rt.loop._ticks - t_drop <= 3, "the supervisor did not see the link drop within two ticks"
            calls0, ticks0 = link.status_calls, rt.loop._ticks
            await asyncio.sleep(0.3)
            assert link.status_calls - calls0 >= rt.loop._ticks - ticks0 >= 5  # nothing sent: read at each tick
        finally:
            await rt.stop(land_first=False)

    asyncio.run(body())
