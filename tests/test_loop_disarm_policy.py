"""Ending a flight on the ground against an ArduCopter-like autopilot (issue 14 problems 2 and 3).

ArduCopter refuses a plain GCS disarm until its own land detector fires: in ACRO 9-13 s after touchdown, in
GUIDED_NOGPS with direct thrust never (SITL). The station used to try once (ACRO: refused, then it showed 'landed'
while the vehicle stayed armed) or, on Ctrl-C, 20 times a second for ever. Now: a plain disarm, then a forced one
when the mocap confirms the vehicle stands still on the ground with the thrust spooled down, else a switch to LAND;
a bounded number of rounds. The SITL flights (tests/test_sitl_flights.py) fly the real thing; this is the cheap
check of the policy itself, with a link double that behaves like ArduCopter."""

from __future__ import annotations

import asyncio

from runtime_doubles import FakeLink, FakeMocap

from groundstation.commands_api import CommandQueue
from groundstation.estimator import make_estimator
from groundstation.interfaces import CommandReply, CommandResult
from groundstation.loop import DISARM_ATTEMPTS, ControlLoop
from groundstation.settings import load_settings
from groundstation.snapshot import SupervisorState
from groundstation.supervisor import SupervisorInputs


class ArduCopterLikeLink(FakeLink):
    """Refuses a plain disarm until its land detector fires (``land_complete``; set by LAND mode here)."""

    def __init__(self) -> None:
        super().__init__()
        self.land_complete = False
        self.forced = 0
        self.plain = 0

    async def disarm(self, force: bool = False) -> CommandReply:
        self.calls.append(f"disarm force={force}")
        if force:
            self.forced += 1
        else:
            self.plain += 1
            if not self.land_complete:
                return CommandReply(CommandResult.DENIED, "MAV_RESULT_DENIED: Disarm: not landed")
        self.armed = False
        return CommandReply(CommandResult.ACCEPTED)

    async def set_mode(self, mode: str) -> CommandReply:
        rep = await super().set_mode(mode)
        if mode == "LAND":
            self.land_complete = True  # LAND's land detector fires on the ground (and ArduCopter disarms)
        return rep


def _landed(loop: ControlLoop, *, mocap_age_s: float = 0.01, t_landed: float = 10.0, t_now: float = 11.0,
            blind: bool = False) -> None:
    """Drive the supervisor through arm, take-off, landing and touchdown (ground at z 0.1)."""
    sup = loop._sup
    p0 = (0.0, 0.0, 0.1)

    def inp(t: float, **kw: object) -> SupervisorInputs:
        base: dict[str, object] = dict(t_s=t, link_connected=True, vehicle_armed=True, mocap_age_s=0.01,
                                       com_p_m=p0, com_v_m_s=(0.0, 0.0, 0.0), tilt_rad=0.0)
        base.update(kw)
        return SupervisorInputs(**base)  # type: ignore[arg-type]

    sup.update(inp(0.0, vehicle_armed=False))
    sup.on_armed(0.0, p0)
    sup.on_takeoff(0.1)
    sup.update(inp(0.2, com_p_m=(0.0, 0.0, 1.0)))
    sup.on_land(5.0)
    t = 5.0
    while sup.state is not SupervisorState.LANDED and t < t_landed:
        t += 0.02
        sup.update(inp(t, ref_below_m=0.25))
    assert sup.state is SupervisorState.LANDED
    if blind:  # the supervisor's view as after a blind landing (predicted touchdown)
        sup._set(SupervisorState.LANDED, "blind descent finished (predicted touchdown)", t)
    sup.update(inp(t_now, ref_below_m=0.25, mocap_age_s=mocap_age_s))


def _loop(link: FakeLink) -> ControlLoop:
    link.armed = True
    return ControlLoop(load_settings(None, {}), link, FakeMocap(), make_estimator(),  # type: ignore[arg-type]
                       CommandQueue())


def test_refused_disarm_is_forced_when_the_mocap_confirms_the_vehicle_is_down() -> None:
    link = ArduCopterLikeLink()
    loop = _loop(link)
    _landed(loop)
    assert asyncio.run(loop._disarm_on_ground("landed"))
    assert link.calls == ["disarm force=False", "disarm force=True"] and not link.armed
    assert loop._sup.state is SupervisorState.CONNECTED  # disarmed: no longer 'landed'


def test_without_mocap_confirmation_it_asks_for_land_and_never_forces() -> None:
    for kw in ({"mocap_age_s": 5.0}, {"blind": True}):
        link = ArduCopterLikeLink()
        loop = _loop(link)
        _landed(loop, **kw)  # type: ignore[arg-type]
        asyncio.run(loop._disarm_on_ground("landed"))
        assert link.forced == 0, kw
        assert "mode LAND" in link.calls, kw
        assert link.plain == 2 and not link.armed, (kw, link.calls)  # refused, LAND, then accepted


def test_a_vehicle_that_never_disarms_gets_a_bounded_number_of_attempts() -> None:
    class Stubborn(ArduCopterLikeLink):
        async def disarm(self, force: bool = False) -> CommandReply:
            self.calls.append(f"disarm force={force}")
            return CommandReply(CommandResult.DENIED, "MAV_RESULT_DENIED")

    link = Stubborn()
    loop = _loop(link)
    _landed(loop)
    assert not asyncio.run(loop._disarm_on_ground("shutdown"))
    plain = [c for c in link.calls if c == "disarm force=False"]
    assert len(plain) == DISARM_ATTEMPTS  # never a retry loop
    assert loop._sup.state is SupervisorState.LANDED
    assert "waiting for autopilot disarm" in loop._sup.view.reason
