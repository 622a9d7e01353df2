"""The vehicle's STATUSTEXTs reach the events at their severity, none lost once the link's buffer is full.

The link keeps the last ``link.statustext_max`` (50) texts; the loop used to count them by that tuple's length,
so from the 51st on (ArduPilot sends dozens at boot, a PreArm line every 30 s) no vehicle message reached the
events any more, and every one was a warning, an INFO "Disarming" included."""

from __future__ import annotations

from runtime_doubles import FakeLink, FakeMocap

from groundstation.commands_api import CommandQueue
from groundstation.estimator import make_estimator
from groundstation.loop import ControlLoop
from groundstation.settings import load_settings
from groundstation.snapshot import EventLevel


def _loop(link: FakeLink) -> tuple[ControlLoop, list[tuple[EventLevel, str]]]:
    loop = ControlLoop(load_settings(None, {}), link, FakeMocap(), make_estimator(),  # type: ignore[arg-type]
                       CommandQueue())
    seen: list[tuple[EventLevel, str]] = []
    inner = loop._event

    def record(level: EventLevel, text: str) -> None:
        seen.append((level, text))
        inner(level, text)

    loop._event = record  # type: ignore[method-assign]
    return loop, seen


def _publish(loop: ControlLoop, link: FakeLink, t: float) -> None:
    loop._link_status = link.status()
    loop._publish(t, None, None, None, record=False)


def test_every_vehicle_text_is_shown_in_order_past_the_buffer_and_at_its_severity() -> None:
    link = FakeLink()
    loop, seen = _loop(link)
    sev = ("INFO", "WARNING", "CRITICAL", "NOTICE", "ERROR")
    sent = []
    for k in range(170):  # 3 a snapshot, far past the 50 the link keeps
        for j in range(3):
            sent.append(f"{sev[(3 * k + j) % 5]}: message {3 * k + j}")
        link.texts += sent[-3:]
        _publish(loop, link, 0.02 * k)
    shown = [(lvl, txt) for lvl, txt in seen if txt.startswith("vehicle: ")]
    assert [txt for _, txt in shown] == [f"vehicle: {t}" for t in sent]
    level = {"INFO": EventLevel.INFO, "NOTICE": EventLevel.INFO, "WARNING": EventLevel.WARNING,
             "CRITICAL": EventLevel.ERROR, "ERROR": EventLevel.ERROR}
    assert all(lvl is level[txt.split()[1].rstrip(":")] for lvl, txt in shown)
    s = loop.latest()
    assert s.events[-1].text == f"vehicle: {sent[-1]}"


def test_a_burst_larger_than_the_buffer_says_how_many_were_not_shown() -> None:
    link = FakeLink()
    loop, seen = _loop(link)
    link.texts += [f"INFO: boot {k}" for k in range(80)]
    _publish(loop, link, 0.0)
    texts = [txt for _, txt in seen if txt.startswith("vehicle: ")]
    assert texts[0] == "vehicle: 30 earlier messages not shown (more than 50 arrived at once)"
    assert texts[1:] == [f"vehicle: INFO: boot {k}" for k in range(30, 80)]
    _publish(loop, link, 0.02)  # nothing new: nothing again
    assert len([t for _, t in seen if t.startswith("vehicle: ")]) == 51


def test_events_stay_in_time_order_when_a_tick_event_is_drained_after_a_later_one() -> None:
    """Issue 18: events came out of time order. The supervisor stamps its events with the tick's start; the loop
    stamps its own (a vehicle text, a command's outcome) when it logs them, later in the tick, and drained the
    supervisor's after them. The log stays append-only (the dashboard's ``new_events`` relies on that)."""
    link = FakeLink()
    loop, _ = _loop(link)
    t_tick = loop._clock.now_s()
    link.texts += ["WARNING: later in the tick"]
    _publish(loop, link, t_tick)  # the vehicle text is logged at now_s() > t_tick
    loop._sup._t = t_tick
    loop._sup._event(EventLevel.WARNING, "failsafe stamped at the tick's start")
    loop._drain_sup_events()
    _publish(loop, link, t_tick)
    ev = loop.latest().events
    assert [e.text for e in ev[-2:]] == ["vehicle: WARNING: later in the tick", "failsafe stamped at the tick's start"]
    ts = [e.t_s for e in ev]
    assert ts == sorted(ts), ev
