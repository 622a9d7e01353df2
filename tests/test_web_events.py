"""Dashboard notifications for loop events: each new warning/error once, an old one never again.

The snapshot's events are the loop's last ``loop.snapshot_events_max`` (up to 1000); the dashboard used to
remember only the last 500 event keys, so with a longer window every update re-broadcast the older ones.
"""

from __future__ import annotations

import threading
from dataclasses import replace
from pathlib import Path

from web_fixtures import FakeQueue, Source, flying_snapshot, settings, wait_until

from groundstation.snapshot import Event, EventLevel
from web import dashboard
from web.notify import Level


def _warnings(lo: int, hi: int) -> tuple[Event, ...]:
    return tuple(Event(float(k), EventLevel.WARNING, f"warning {k}") for k in range(lo, hi))


def test_a_window_longer_than_500_never_re_notifies(tmp_path: Path) -> None:
    cfg = settings(str(tmp_path), loop={"snapshot_events_max": 1000})
    assert cfg.loop.snapshot_events_max == 1000
    limit = cfg.loop.snapshot_events_max
    log = list(_warnings(0, 800))  # the loop's event log; the snapshot shows its last `limit`
    src = Source(replace(flying_snapshot(seq=1), events=tuple(log)))
    dash = dashboard.start(src, FakeQueue(), cfg)
    sent: list[str] = []
    lock = threading.Lock()
    broadcast = dash.notifier.broadcast

    def counting(title: str, body: str, level: Level) -> None:
        with lock:
            sent.append(body)
        broadcast(title, body, level)

    dash.notifier.broadcast = counting  # type: ignore[method-assign]
    try:
        for k in range(5):  # the same 800 events (history before the dashboard started): nothing to say
            dash.update_once(k + 1)
        assert sent == []
        seq = 2
        for k in range(800, 1300):  # one new warning per snapshot; past 1000 the window slides
            log.append(Event(float(k), EventLevel.WARNING, f"warning {k}"))
            src.snap = replace(flying_snapshot(seq=seq), events=tuple(log[-limit:]))
            seq += 1
            if k % 50 == 0:  # and sometimes the same window a few more times
                for _ in range(3):
                    dash.update_once(1)
            dash.update_once(1)
        assert wait_until(lambda: len(sent) >= 500, timeout_s=5.0)
        dash.update_once(1)
        with lock:
            assert sent == [f"warning {k}" for k in range(800, 1300)]  # each new one once, in order
    finally:
        dash.stop()


def test_new_events_is_the_part_after_the_overlap() -> None:
    new_events = dashboard.new_events
    a = _warnings(0, 10)
    assert new_events(a, a) == ()  # the same tuple
    assert new_events(a, tuple(replace(e) for e in a)) == ()  # an equal copy (another process)
    assert tuple(new_events(a, a + _warnings(10, 12))) == _warnings(10, 12)  # appended, window not full
    assert tuple(new_events(a, a[3:] + _warnings(10, 13))) == _warnings(10, 13)  # full window slid by 3
    assert tuple(new_events(a, _warnings(20, 25))) == _warnings(20, 25)  # nothing in common
    assert tuple(new_events((), a)) == a
    assert tuple(new_events(a, ())) == ()
    assert tuple(new_events(a, a[9:] + _warnings(10, 11))) == _warnings(10, 11)  # a one-event overlap
    # same text at another time is a new event; the same text at the same time appended again too
    again = Event(9.0, EventLevel.WARNING, "warning 9")
    assert tuple(new_events(a, a + (again,))) == (again,)
    later = Event(30.0, EventLevel.WARNING, "warning 9")
    assert tuple(new_events(a, a[1:] + (later,))) == (later,)
