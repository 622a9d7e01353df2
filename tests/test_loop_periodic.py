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


@pytest.mark.parametrize("held, guard_us, want_s",
                         [(True, None, 0.003), (False, None, 0.0015), (False, 2500.0, 0.0025)])
def test_the_default_guard_follows_whether_the_cpu_latency_request_was_held(
        tmp_path: Path, held: bool, guard_us: float | None, want_s: float) -> None:
    """``loop.cpu_latency_us`` asked for but refused (not root): the CPUs may halt, so the default guard is the short
    one (the long one's sleep would oversleep there); an explicit ``loop.guard_us`` stays."""
    from sched_doubles import FakeSchedOS

    loop_cfg: dict[str, object] = {"rate_hz": 20.0, "cpu_latency_us": 0}
    if guard_us is not None:
        loop_cfg["guard_us"] = guard_us
    rt = build_runtime(load_settings(None, {"data_dir": str(tmp_path), "loop": loop_cfg}), link=FakeLink(),
                       mocap=FakeMocap())
    rt.sched_os = FakeSchedOS(pm_qos_error=None if held else PermissionError(13, "Permission denied"))

    async def body() -> float:
        await rt.start(own_thread=False)
        try:
            return rt.loop._guard_s
        finally:
            await rt.stop(land_first=False)

    assert asyncio.run(body()) == pytest.approx(want_s)
    assert rt.scheduling is not None and (rt.scheduling.cpu_latency_us == 0) is held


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


def _probe_order(tmp: Path, guard_us: float, rate_hz: float = 20.0, n_probes: int = 20) -> list[bool]:
    """After each tick, a callback (standing for a mocap frame's handling) is set for 0.8 ms before the next
    deadline; returns, per probe, whether it ran after that next tick had started."""
    settings = load_settings(None, {"data_dir": str(tmp), "loop": {"rate_hz": rate_hz, "guard_us": guard_us,
                                                                   "spin_us": 500.0}})
    rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap(rate_hz=1.0))
    period = 1.0 / rate_hz
    ticks: list[float] = []
    after: list[bool] = []

    async def run() -> None:
        aloop = asyncio.get_running_loop()
        await rt.start(own_thread=False)
        try:
            await asyncio.sleep(0.2)

            def on_tick(s: object) -> None:
                ticks.append(s.t_s)  # type: ignore[attr-defined]
                if len(ticks) <= n_probes:
                    k = len(ticks)
                    aloop.call_at(s.t_s + period - 0.0008,  # type: ignore[attr-defined]
                                  lambda k=k: after.append(len(ticks) > k))

            rt.loop.on_tick = on_tick
            while len(after) < n_probes:
                await asyncio.sleep(0.05)
            rt.loop.on_tick = None
        finally:
            await rt.stop(land_first=False)

    asyncio.run(asyncio.wait_for(run(), 30.0))
    return after


def test_callbacks_due_inside_the_guard_run_after_the_tick(tmp_path: Path) -> None:
    """``loop.guard_us``: a callback that becomes due in the last stretch before a deadline (a mocap frame, a MAVLink
    message) waits until the tick has started, instead of delaying it; with the guard no longer than the spin it
    runs before the tick (what made ticks late when mocap frames phase-locked to the deadlines)."""
    def guard_s(loop: dict[str, object]) -> float:
        return build_runtime(load_settings(None, {"loop": loop}), link=FakeLink(), mocap=FakeMocap()).loop._guard_s

    # until the runtime says what the OS granted (set_scheduling), no PM QoS request is assumed: the short guard,
    # whatever loop.cpu_latency_us asks (a request may be refused)
    assert guard_s({"rate_hz": 20.0}) == pytest.approx(0.0015)  # CPUs may halt: a short sleep to the spin
    assert guard_s({"rate_hz": 20.0, "cpu_latency_us": 0}) == pytest.approx(0.0015)
    assert guard_s({"rate_hz": 20.0, "guard_us": 2000.0}) == pytest.approx(0.002)
    assert guard_s({"rate_hz": 500.0, "guard_us": 3000.0}) == pytest.approx(0.3 / 500.0)  # <= 30 % of the period
    assert guard_s({"rate_hz": 20.0, "guard_us": 0.0}) == pytest.approx(0.001)  # >= the spin (1 ms without PM QoS)
    assert guard_s({"rate_hz": 20.0, "guard_us": 0.0, "spin_us": 500.0}) == pytest.approx(0.0005)
    with pytest.raises(ValueError, match="guard_us"):
        load_settings(None, {"loop": {"guard_us": -1.0}})
    from groundstation.procstat import StealMeter

    steal = StealMeter()
    guarded = _probe_order(tmp_path / "g", 3000.0)
    share = steal.share()
    unguarded = _probe_order(tmp_path / "u", 0.0)  # the guard is then the 0.5 ms spin: 0.8 ms is outside it
    print(f"\nafter the tick: guard 3 ms {sum(guarded)}/{len(guarded)}, guard = spin {sum(unguarded)}/{len(unguarded)}"
          f"; steal {share}")
    assert sum(unguarded) <= 0.2 * len(unguarded)  # holds even on a contended host (the probe is due first)
    if share is not None and share > 0.02:  # a vCPU taken away for ms lets the probe's timer come due with the wake-up
        pytest.skip(f"the hypervisor took {100 * share:.0f} % of the CPUs during the guarded run: ordering untestable")
    assert sum(guarded) >= 0.8 * len(guarded)


def test_a_command_before_the_first_tick_is_in_the_snapshot_its_reply_follows(tmp_path: Path) -> None:
    """Readers see a command's effect when its reply arrives, also before the loop has ticked (lockstep with no
    mocap frame yet: no tick at all), so a client that commands at start-up never reads the old state after the
    reply."""
    from groundstation import commands_api as ca

    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 35.0, "lockstep": True}})
    mocap = FakeMocap(rate_hz=1.0)
    mocap.enabled = False  # no frame: in lockstep, no tick
    rt = build_runtime(settings, link=FakeLink(), mocap=mocap)

    async def run() -> tuple[int, int, float, bool]:
        await rt.start(own_thread=False)
        try:
            seq0 = rt.loop.latest().seq
            out = await rt.commands.call(ca.SetManipulator(arm_angle_rad=1.2, gripper_closed=True), timeout_s=5.0)
            assert out.ok, out
            s = rt.loop.latest()
            return seq0, s.seq, s.manipulator.arm_angle_rad, s.manipulator.gripper_closed
        finally:
            await rt.stop(land_first=False)

    seq0, seq, angle, closed = asyncio.run(asyncio.wait_for(run(), 30.0))
    assert rt.loop._ticks == 0  # nothing ticked: the snapshot came from the command
    assert seq > seq0
    assert angle == pytest.approx(1.2) and closed is True
