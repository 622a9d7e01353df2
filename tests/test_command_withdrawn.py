"""A command whose caller stopped waiting (its REST call answered 502 "no reply") does not run later.

The control loop handles commands one at a time; behind slow link commands (a mode change the vehicle does not
ACK takes 3 x 1.5 s) a take-off used to wait, time out at the REST layer, and then run anyway seconds later:
an unexpected take-off. Now the timeout withdraws it (its reply future is cancelled) and the loop, in this
process or in the loop's own process, drops a command it has not started, with a warning event."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path

from runtime_doubles import FakeLink, FakeMocap
from test_loop_process import _Vehicle, _wait

from groundstation import commands_api as ca
from groundstation.app import build_runtime
from groundstation.interfaces import CommandReply, CommandResult
from groundstation.loop_process import ProcessRuntime
from groundstation.settings import load_settings
from groundstation.snapshot import SupervisorState


class _SlowModeLink(FakeLink):
    """A vehicle that does not ACK mode changes: each takes 0.6 s (the link's retries) and fails."""

    async def set_mode(self, mode: str) -> CommandReply:
        self.calls.append(f"mode {mode}")
        await asyncio.sleep(0.6)
        return CommandReply(CommandResult.TIMEOUT, "no COMMAND_ACK")


def test_a_timed_out_command_is_dropped_not_run_later(tmp_path: Path) -> None:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                    "safety": {"mocap_timeout_s": 0.5}})
    link, mocap = _SlowModeLink(), FakeMocap(rate_hz=100.0)

    async def body() -> None:
        rt = build_runtime(settings, link=link, mocap=mocap)
        await rt.start(own_thread=False)
        try:
            t_end = time.monotonic() + 10.0
            while rt.loop.latest().supervisor.state is not SupervisorState.READY:
                assert time.monotonic() < t_end, rt.loop.latest().supervisor
                await asyncio.sleep(0.02)
            assert (await rt.commands.call(ca.Arm(), timeout_s=5.0)).ok
            slow = [asyncio.ensure_future(rt.commands.call(ca.SetMode("ACRO"), timeout_s=5.0)) for _ in range(2)]
            await asyncio.sleep(0.05)
            out = await rt.commands.call(ca.Takeoff(1.0, 0.5), timeout_s=0.3)  # queued behind 1.2 s of modes
            assert out.status is ca.OutcomeStatus.FAILED and "withdrawn" in out.detail, out
            # a viser callback's blocking call from another thread, withdrawn the same way
            res: list[ca.CommandOutcome] = []
            th = threading.Thread(target=lambda: res.append(rt.commands.call_blocking(ca.Takeoff(1.0, 0.5), 0.2)))
            th.start()
            await asyncio.gather(*slow)
            th.join(5.0)
            assert res and "withdrawn" in res[0].detail, res
            await asyncio.sleep(0.5)  # the queue has drained
            s = rt.loop.latest()
            assert s.supervisor.state is SupervisorState.ARMED, s.supervisor  # never took off
            assert rt.loop._traj is None or rt.loop._traj_name != "takeoff"
            assert sum("Takeoff: dropped" in e.text for e in s.events) == 2, [e.text for e in s.events][-6:]
            assert (await rt.commands.call(ca.Takeoff(1.0, 0.5), timeout_s=5.0)).ok  # a patient caller: runs
        finally:
            await rt.stop(land_first=False)

    asyncio.run(asyncio.wait_for(body(), 60.0))


def test_the_loop_process_drops_a_command_its_caller_withdrew(tmp_path: Path) -> None:
    """Across the process boundary: a CancelRequest follows the CommandRequest; the child drops the command if
    its loop has not started it. The child's queue is held by a mocap switch to a QTM that accepts the
    connection and never answers (5 s connect timeout), so the take-off behind it is still waiting when the
    cancel arrives."""
    veh = _Vehicle(tmp_path)
    silent = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    silent.bind(("127.0.0.1", 0))
    silent.listen(4)  # the kernel completes the connection; nobody ever writes the QTM greeting

    async def fly() -> None:
        rt = ProcessRuntime(veh.settings)
        await rt.start()
        try:
            await _wait(lambda: rt.loop.latest().supervisor.state is SupervisorState.READY, 30.0, "ready", rt)
            switch = asyncio.ensure_future(rt.commands.call(
                ca.SetMocapSource("qualisys", f"127.0.0.1:{silent.getsockname()[1]}"), timeout_s=20.0))
            await asyncio.sleep(0.3)  # the child's loop is now waiting for the QTM
            out = await rt.commands.call(ca.Takeoff(1.0, 0.5), timeout_s=0.5)
            assert out.status is ca.OutcomeStatus.FAILED and "withdrawn" in out.detail, out
            refused = await switch
            assert refused.status is ca.OutcomeStatus.REFUSED, refused  # back on the UDP mocap
            await _wait(lambda: any("Takeoff: dropped" in e.text for e in rt.loop.latest().events), 5.0,
                        "the dropped event", rt)
            await _wait(lambda: rt.loop.latest().supervisor.state is SupervisorState.READY, 10.0, "ready again", rt)
            assert (await rt.commands.call(ca.Arm(), timeout_s=10.0)).ok  # the queue works on
            await asyncio.sleep(1.0)
            assert rt.loop.latest().supervisor.state is SupervisorState.ARMED  # the take-off never ran
            assert (await rt.commands.call(ca.Disarm(), timeout_s=10.0)).ok
        finally:
            await rt.stop(land_first=True, land_timeout_s=30.0)

    try:
        asyncio.run(asyncio.wait_for(fly(), 90.0))
    finally:
        silent.close()
        veh.close()
