"""The periodic loop's wait (``ControlLoop._periodic_task``; docs/runtime.md §The tick): await, sleep, then spin the
last ``loop.spin_us`` on the clock. Real clock, fake link and mocap. Timing is wall clock, so what is asserted is
what holds on any machine: absolute deadlines (the mean period is the nominal one: no drift), the spin
is bounded by 20 % of the period, and 0 turns it off. The lateness figures are printed, not asserted."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from runtime_doubles import FakeLink, FakeMocap

from groundstation.app import build_runtime
from groundstation.settings import load_settings

RATE_HZ = 100.0


def _fly(tmp: Path, spin_us: float) -> tuple[list[float], float, float]:
    settings = load_settings(None, {"data_dir": str(tmp), "loop": {"rate_hz": RATE_HZ, "spin_us": spin_us}})
    rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap(rate_hz=100.0))
    ticks: list[float] = []

    async def run() -> float:
        await rt.start(own_thread=False)
        try:
            await asyncio.sleep(0.3)
            rt.loop.on_tick = lambda s: ticks.append(s.t_s)
            c0 = time.process_time()
            await asyncio.sleep(2.0)
            rt.loop.on_tick = None
            return time.process_time() - c0
        finally:
            await rt.stop(land_first=False)

    cpu_s = asyncio.run(run())
    return ticks, cpu_s, rt.loop._spin_s


@pytest.mark.parametrize("spin_us", [500.0, 0.0])
def test_periodic_ticks_keep_absolute_deadlines(tmp_path: Path, spin_us: float) -> None:
    ticks, cpu_s, spin_s = _fly(tmp_path, spin_us)
    period = 1.0 / RATE_HZ
    assert spin_s == pytest.approx(spin_us * 1e-6)
    assert len(ticks) > 0.8 * 2.0 * RATE_HZ
    # absolute deadlines (t0 + k * period), not a sleep after each tick: no drift over 200 periods (a late tick is
    # followed by one on time, a short period: that is the point of absolute deadlines)
    periods = [b - a for a, b in zip(ticks, ticks[1:], strict=False)]
    mean = (ticks[-1] - ticks[0]) / len(periods)
    assert abs(mean - period) < 0.01 * period, mean
    assert min(periods) > 0.0
    base = ticks[0]
    lateness = [t - (base + round((t - base) / period) * period) for t in ticks]
    lat = sorted(abs(x) for x in lateness)
    print(f"\nspin {spin_us:.0f} us: lateness vs the first tick's grid p50 {lat[len(lat) // 2] * 1e3:.3f} ms, "
          f"p99 {lat[int(0.99 * len(lat))] * 1e3:.3f} ms; CPU {cpu_s / 2.0 * 100:.1f} % of a core")


def test_spin_is_bounded_by_a_fifth_of_the_period(tmp_path: Path) -> None:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 500.0, "spin_us": 5000.0}})
    rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap())
    assert rt.loop._spin_s == pytest.approx(0.2 / 500.0)
    with pytest.raises(ValueError, match="spin_us"):
        load_settings(None, {"loop": {"spin_us": -1.0}})


def test_cpu_latency_request_is_held_while_open_and_refusals_are_safe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                       caplog: pytest.LogCaptureFixture) -> None:
    """``loop.cpu_latency_us``: None asks nothing; a device that cannot be opened gives a warning and no request
    (the loop runs on); as root on Linux the request is the device's value while its file is open."""
    import logging
    import os

    from groundstation import cpu_latency

    caplog.set_level(logging.WARNING, logger="groundstation.cpu_latency")
    assert cpu_latency.request_cpu_latency(None) is None
    monkeypatch.setattr(cpu_latency, "CPU_LATENCY_DEVICE", str(tmp_path / "no_such_device"))
    assert cpu_latency.request_cpu_latency(0) is None
    assert "cpu_latency_us=0 refused" in caplog.text
    monkeypatch.undo()
    if not (os.path.exists(cpu_latency.CPU_LATENCY_DEVICE) and os.access(cpu_latency.CPU_LATENCY_DEVICE, os.W_OK)):
        pytest.skip("no writable /dev/cpu_dma_latency here")
    fd = cpu_latency.request_cpu_latency(7)
    assert fd is not None
    try:
        with open(cpu_latency.CPU_LATENCY_DEVICE, "rb") as f:
            now = int.from_bytes(f.read(4), "little", signed=True)
        assert now <= 7  # the effective limit is the strictest request alive
    finally:
        os.close(fd)
