"""The runtime -> dashboard gaps, closed: mocap bodies (loads, targets, others) from the loop's snapshot in
the scene, the path ahead of a trajectory the dashboard did not send, the Controller panel's model form
against a real loop, and the Connection panel's reconnect."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from browser.runtime_thread import RuntimeThread
from runtime_doubles import FakeLink, FakeMocap
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from controllers.trajectory import GotoSpec
from groundstation import commands_api as ca
from groundstation.app import build_runtime
from groundstation.messages import MocapFrame, MocapPose
from groundstation.snapshot import BodyRoleView, SupervisorState
from web import dashboard


class BodiesMocap(FakeMocap):
    """FakeMocap plus a load (id 20, configured), a target lost in every frame (id 10) and an unknown body (77)."""

    async def _run(self, on_frame: Callable[[MocapFrame], None]) -> None:
        while True:
            await asyncio.sleep(1.0 / self.rate_hz)
            t = time.monotonic()
            self._frames += 1
            q = (1.0, 0.0, 0.0, 0.0)
            bodies = (MocapPose(self.body_id, "vehicle", self._frames, t, t, self.pose(t), q, True),
                      MocapPose(20, "box", self._frames, t, t, (0.5, 0.25, 0.03), q, True),
                      MocapPose(10, "pad", self._frames, t, t, (math.nan,) * 3, (math.nan,) * 4, False),
                      MocapPose(77, "stray", self._frames, t, t, (-1.0, 1.0, 0.5), q, True))
            on_frame(MocapFrame(self._frames, t, t, bodies))



def test_loop_bodies_reach_the_scene_and_the_path_ahead_is_the_loops(tmp_path: Path) -> None:
    s = settings(str(tmp_path), loop={"rate_hz": 100.0},
                 safety={"mocap_timeout_s": 0.5, "fence_lower_m": [-2, -2, -0.5], "fence_upper_m": [2, 2, 2.5]})
    link = FakeLink()
    with RuntimeThread(lambda: build_runtime(s, link=link, mocap=BodiesMocap(rate_hz=100.0))) as rth:
        rt = rth.runtime
        assert rt is not None
        assert rth.wait_for(lambda sn: sn.supervisor.state is SupervisorState.READY, 10.0), rth.latest().supervisor
        snap = rth.latest()
        views = {b.body_id: b for b in snap.bodies}
        assert set(views) == {20, 10, 77}  # the vehicle body is not among them
        assert views[20].role is BodyRoleView.LOAD and views[20].name == "box" and views[20].tracked
        assert views[20].p_m == (0.5, 0.25, 0.03) and 0.0 <= views[20].age_s < 1.0
        assert views[10].role is BodyRoleView.TARGET and not views[10].tracked
        assert views[77].role is BodyRoleView.OTHER and views[77].name == "stray"
        dash = dashboard.start(rt.loop, rt.commands, s)
        try:
            dash.update_once(0)
            sc = dash.scene
            assert sc._bodies[20].visible and tuple(sc._bodies[20].position) == pytest.approx((0.5, 0.25, 0.03))
            assert not sc._bodies[10].visible
            assert 77 in sc._bodies and tuple(sc._bodies[77].position) == pytest.approx((-1.0, 1.0, 0.5))
            # a trajectory from somewhere else than this dashboard (REST, a task): the path ahead is still the real one
            assert rt.commands.call_blocking(ca.Arm()).ok
            assert rt.commands.call_blocking(ca.Takeoff(1.5, 0.5)).ok
            out = rt.commands.call_blocking(ca.FlyTrajectory(GotoSpec((1.0, 0.5, 1.5), None, 5.0, None)))
            assert out.ok, out
            assert rth.wait_for(lambda sn: sn.trajectory.name == "goto", 5.0)
            snap = rth.latest()
            dash.history.add(snap)
            _, ahead = dash._paths(snap)  # from the loop's preview (the history fallback has one point only)
            assert len(ahead) >= 2 and np.asarray(ahead)[-1] == pytest.approx((1.0, 0.5, 1.5), abs=1e-6)
        finally:
            dash.stop()


def test_controller_model_form_against_a_real_loop(tmp_path: Path) -> None:
    """Apply with the bar and CoM-oblivious on the ground: the loop's model changes; in flight it is refused."""
    s = settings(str(tmp_path), loop={"rate_hz": 100.0}, safety={"mocap_timeout_s": 0.5})
    with RuntimeThread(lambda: build_runtime(s, link=FakeLink(), mocap=FakeMocap(rate_hz=100.0))) as rth:
        rt = rth.runtime
        assert rt is not None
        assert rth.wait_for(lambda sn: sn.supervisor.state is SupervisorState.READY, 10.0)
        dash = dashboard.start(rt.loop, rt.commands, s)
        try:
            c = dash.controller
            c.load_from(rth.latest())
            c.attachment.value = "bar"
            c.oblivious.value = True
            c.scalars["kb"].value = 0.4
            out = c.apply()
            assert out.ok, out
            m = rth.latest().model
            assert m.bar is not None and m.arm is None and m.oblivious and rth.latest().gains.kb == 0.4
            c.attachment.value = "arm"
            c.m_load.value = 0.1
            c.oblivious.value = False
            assert c.apply().ok
            assert rth.latest().m_total_kg == pytest.approx(1.442 + 0.290 + 0.1)
            assert rt.commands.call_blocking(ca.Arm()).ok and rt.commands.call_blocking(ca.Takeoff(1.5, 0.5)).ok
            c.m_vehicle.value = 1.6
            c.scalars["kb"].value = 0.45
            out = c.apply()
            assert out.status is ca.OutcomeStatus.REFUSED and "ground" in out.detail
            assert rth.latest().model.m_vehicle_kg == pytest.approx(1.442) and rth.latest().gains.kb == 0.4
            c.m_vehicle.value = 1.442  # the model as in use: only the gains go, and apply in flight
            assert c.apply().ok  # in flight a change ramps in over gain_change.ramp_s (2 s)
            t_end = time.monotonic() + 15.0
            while rth.latest().gains.kb != 0.45 and time.monotonic() < t_end:
                time.sleep(0.05)
            assert rth.latest().gains.kb == 0.45
        finally:
            dash.stop()


def test_connection_panel_reconnect_and_state_text(tmp_path: Path) -> None:
    q = FakeQueue()
    dash = dashboard.start(Source(flying_snapshot()), q, settings(str(tmp_path)))
    try:
        dash.connection.reconnect()
        assert q.commands == [ca.ReconnectLink()]
        dash.connection.refresh(flying_snapshot())  # LinkStatus() default: no heartbeat yet
        assert "no heartbeat yet" in dash.connection.link.content
    finally:
        dash.stop()


def test_connection_panel_switches_the_mocap_source_against_a_real_loop(tmp_path: Path) -> None:
    """The dashboard's mocap switch goes through the loop: a bad kind is refused with the field named and the
    source unchanged; a good one (a free UDP port, the address stripped) is taken."""
    from groundstation.netutil import free_port as free_udp_port

    s = settings(str(tmp_path))
    with RuntimeThread(lambda: build_runtime(s, link=FakeLink(), mocap=FakeMocap())) as rth:
        rt = rth.runtime
        assert rt is not None
        dash = dashboard.start(rt.loop, rt.commands, s)
        try:
            c = dash.connection
            before = rt.loop.mocap_config  # an immutable model, replaced by the loop on a switch
            c.mocap_kind.value = "vicon"  # not a MocapKind
            out = c.switch_mocap()
            assert out.status is ca.OutcomeStatus.INVALID and "kind" in out.detail, out
            assert rt.loop.mocap_config is before
            port = free_udp_port()
            c.mocap_kind.value, c.mocap_address.value = "udp", f" 127.0.0.1:{port} "
            out = c.switch_mocap()
            assert out.ok, out
            cfg = rt.loop.mocap_config  # the reply comes after the switch
            assert cfg.kind.value == "udp" and cfg.address == f"127.0.0.1:{port}", cfg
            assert rth.latest().mocap_source == "udp"
        finally:
            dash.stop()
