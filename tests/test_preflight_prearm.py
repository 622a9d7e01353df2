"""`ready` waits for the autopilot's own pre-arm checks (issue 14: on ArduCopter SITL the arm got 409 seven times in
21 s while the station said 'ready'). The link reports SYS_STATUS's pre-arm bit; the preflight holds arming back
while it says the checks fail, with a clear reason. The SITL flights check it on the real autopilot (no arm refused:
tests/test_sitl_flights.py); this is the cheap check of the wiring."""

from __future__ import annotations

from groundstation.app import PREARM_WAIT, Preflight
from groundstation.settings import SafetySettings
from groundstation.snapshot import SupervisorState
from groundstation.supervisor import Supervisor, SupervisorInputs


class _Link:
    def __init__(self) -> None:
        self.prearm: bool | None = False

    def prearm_ok(self) -> bool | None:
        return self.prearm

    async def preflight(self) -> None:  # (its presence makes Preflight check; not run here)
        raise AssertionError


def test_ready_waits_for_the_autopilot_pre_arm_checks() -> None:
    link = _Link()
    pf = Preflight(link)  # type: ignore[arg-type]
    pf._problems = ()  # the parameter check passed
    sup = Supervisor(SafetySettings())

    def tick(t: float) -> None:
        sup.update(SupervisorInputs(t_s=t, link_connected=True, vehicle_armed=False, mocap_age_s=0.01,
                                    preflight_problems=pf.problems()))

    tick(0.0)
    assert pf.problems() == PREARM_WAIT
    assert sup.state is SupervisorState.CONNECTED and "waiting for autopilot pre-arm checks" in sup.view.reason
    assert sup.request_arm() is not None
    link.prearm = True
    tick(0.1)
    assert sup.state is SupervisorState.READY and sup.request_arm() is None
    link.prearm = None  # a vehicle that does not report the bit: not held back
    tick(0.2)
    assert sup.state is SupervisorState.READY


def test_parameter_problems_come_first() -> None:
    link = _Link()
    pf = Preflight(link)  # type: ignore[arg-type]
    assert pf.problems() == ("vehicle parameters not read yet",)
