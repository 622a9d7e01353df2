"""The lockstep harness's start-up gate: the frame the supervisor becomes ``ready`` at (and so every frame of the
flight after it) does not depend on how fast the link's preflight runs against the simulator (wall clock).

Regression: the preflight started as soon as the link came up and ran on wall-clock round trips while simulated
time went on; the gate only waited for it at ``PREFLIGHT_GATE_T_S``. On a fast run it ended frames before the gate
(``ready`` at t 1.057 s), on a slow one during it (``ready`` at 1.114 s): the arm, the take-off and the §11.1
sequence all started one tick apart, and ``experiment thesis-11.1 --quick`` gave (c) 751.9 vs 772.3 mm RMS for one
seed. Here the two extremes are forced: simulated time slowed before the gate (the preflight ends long before it),
and a preflight that cannot end before the gate's frame.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from groundstation import commands_api as ca
from groundstation.experiments import thesis_11_1 as t111
from groundstation.interfaces import CommandReply
from groundstation.link.mavlink import MavlinkLink
from groundstation.lockstep_harness import PREFLIGHT_GATE_T_S, GatedLink, LockstepRig, lab_rig_config
from groundstation.snapshot import Snapshot, SupervisorState

SLOW_ACK_S = 0.05  # wall delay of each ack before the gate: 13 frames from link-up to the gate take ~0.65 s


class _SlowSimGate(GatedLink):
    """Each lockstep ack before the gate's frame goes out ``SLOW_ACK_S`` late: a slow simulator (a loaded machine)
    against a fast preflight."""

    def _send(self, t_mocap_s: float) -> None:
        if t_mocap_s >= PREFLIGHT_GATE_T_S - 1e-9:
            super()._send(t_mocap_s)
            return
        asyncio.get_running_loop().call_later(SLOW_ACK_S, GatedLink._send, self, t_mocap_s)


class _LatePreflightGate(GatedLink):
    """The preflight cannot end before simulated time reaches the gate's frame: a slow preflight (a slow link)."""

    async def preflight(self) -> Any:
        clock = self.inner._clock  # type: ignore[attr-defined]  # noqa: SLF001  (the lockstep clock: the frame time)
        while clock.now_s() < PREFLIGHT_GATE_T_S - 1e-9:
            await asyncio.sleep(0.005)
        return await super().preflight()


class _Rig(LockstepRig):
    def __init__(self, gate_cls: type[GatedLink], *a: Any, **k: Any) -> None:
        super().__init__(*a, **k)
        self._gate_cls = gate_cls

    def _make_gate(self, link: MavlinkLink) -> GatedLink:
        return self._gate_cls(link)


def _figures(s: Snapshot) -> tuple[Any, ...]:
    """What a tick flew and saw (no wall-clock statistics: docs/experiments.md §Reproducibility)."""
    v, ln = s.vehicle, s.link
    return (s.seq, s.t_s, s.supervisor.state, s.supervisor.entered_t_s, s.supervisor.preflight_problems,
            (ln.connected, ln.armed, ln.mode, ln.battery_v, ln.last_pwm_us),
            None if v is None else (v.p_m, v.q_wxyz, v.v_m_s), s.com, s.reference, s.control, s.command,
            s.trajectory)


async def _fly(gate_cls: type[GatedLink], data_dir: Path) -> tuple[float, list[tuple[Any, ...]]]:
    cfg = t111.CONFIGURATIONS[2]  # (c): the configuration the experiment was seen to differ in
    rig = _Rig(gate_cls, t111.rig_config(cfg, t111.Params(seed=1, data_dir=data_dir, wall_limit_s=300.0)))
    async with rig:
        s = await rig.until_ready(max_sim_s=20.0)
        t_ready = s.supervisor.entered_t_s
        for cmd in (ca.Arm(), ca.Takeoff(2.0, 0.5)):  # at the ready frame, as the experiment does
            out = await rig.call(cmd)
            assert out.ok, out
        await rig.wait_sim(1.5)
    return t_ready, [_figures(x) for x in rig.log]


def test_ready_frame_does_not_depend_on_the_preflight_speed(tmp_path: Path) -> None:
    t_fast, log_fast = asyncio.run(_fly(_SlowSimGate, tmp_path / "fast"))
    t_late, log_late = asyncio.run(_fly(_LatePreflightGate, tmp_path / "late"))
    # ready at the first tick after the gate's frame, whichever way the preflight's race went
    assert t_fast == t_late, (t_fast, t_late)
    assert PREFLIGHT_GATE_T_S <= t_fast < PREFLIGHT_GATE_T_S + 0.1
    assert len(log_fast) == len(log_late) > 90
    assert log_fast == log_late  # every tick to 1.5 s into the climb: estimate, CoM, reference, control, command


# ---------------------------------------------------------------------- a command's round trip while time runs
SLOW_REPLY_S = 0.3  # wall: the disarm's reply read this late (a busy machine); ~tens of frames at full speed


async def _land(slow_reply: bool, data_dir: Path) -> list[tuple[Any, ...]]:
    """Take off, land, run until 1 s after the loop's own disarm (a round trip started while time runs)."""
    async with LockstepRig(lab_rig_config(3, with_load=False, data_dir=data_dir, wall_limit_s=120.0)) as rig:
        if slow_reply:
            inner = rig.gate.inner
            disarm = inner.disarm

            async def late_disarm(force: bool = False) -> CommandReply:
                rep = await disarm(force)
                await asyncio.sleep(SLOW_REPLY_S)
                return rep
            inner.disarm = late_disarm  # type: ignore[method-assign]
        await rig.take_off(0.9)
        out = await rig.call(ca.Land())
        assert out.ok, out
        down = await rig.run_until(lambda s: s.supervisor.state in (SupervisorState.READY, SupervisorState.CONNECTED),
                                   40.0)
        assert down, rig.snap().supervisor
        await rig.wait_sim(1.0)
    return [_figures(x) for x in rig.log]


def test_disarm_after_landing_lands_at_the_same_frame_whatever_the_reply_delay(tmp_path: Path) -> None:
    fast = asyncio.run(_land(False, tmp_path / "fast"))
    slow = asyncio.run(_land(True, tmp_path / "slow"))
    def disarmed_at(log: list[tuple[Any, ...]]) -> float:  # the first tick back on the ground, disarmed
        flew = next(i for i, f in enumerate(log) if len(f) > 2 and f[2] is SupervisorState.FLYING)
        return float(next(f[1] for f in log[flew:] if f[2] in (SupervisorState.CONNECTED, SupervisorState.READY)))
    t_fast, t_slow = disarmed_at(fast), disarmed_at(slow)
    assert t_fast == t_slow, (t_fast, t_slow)  # before: the slow reply took effect ~a dozen frames later
    assert fast == slow
