"""Dashboard panels without a browser: call the handlers, check the command that reaches the queue.

The dashboard runs on a free loopback port (a real viser server, no client); GUI values are set
through the same handles a browser would change.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from controllers import trajectory as tr
from controllers.types import ControllerVariant
from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome, OutcomeStatus
from groundstation.snapshot import TaskView
from groundstation.tasks import default_registry
from web import dashboard
from web.notify import Level
from web.panels.tasks import param_fields


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dashboard.Dashboard, FakeQueue, Source, Path]]:
    d = tmp_path_factory.mktemp("data")
    q, src = FakeQueue(), Source(flying_snapshot())
    dash = dashboard.start(src, q, settings(str(d)), update_hz=30.0)
    try:
        yield dash, q, src, d
    finally:
        dash.stop()


@pytest.fixture
def fresh(rig: tuple[dashboard.Dashboard, FakeQueue, Source, Path]) -> tuple[dashboard.Dashboard, FakeQueue, Source,
                                                                               Path]:
    dash, q, src, d = rig
    q.commands.clear()
    q.outcomes.clear()
    q.outcome = CommandOutcome(OutcomeStatus.OK, "done")
    dash.notifier.sent.clear()
    src.snap = flying_snapshot()
    return dash, q, src, d


# ------------------------------------------------------------------------------------------ vehicle
def test_vehicle_buttons_submit_the_matching_commands(fresh) -> None:
    dash, q, _, _ = fresh
    v = dash.vehicle
    v.force.value = False
    assert v.arm().ok
    v.mode.value = "LAND"
    v.set_mode()
    v.altitude.value = 1.5
    v.climb_speed.value = 0.4
    v.takeoff()
    v.land_speed.value = 0.25
    v.land()
    v.disarm()
    assert q.commands == [ca.Arm(False), ca.SetMode("LAND"), ca.Takeoff(1.5, 0.4), ca.Land(0.25), ca.Disarm(False)]


def test_force_checkbox_reaches_arm_and_disarm(fresh) -> None:
    dash, q, _, _ = fresh
    dash.vehicle.force.value = True
    dash.vehicle.arm()
    dash.vehicle.disarm()
    dash.vehicle.force.value = False
    assert q.commands == [ca.Arm(True), ca.Disarm(True)]


def test_emergency_stop_needs_confirmation(fresh) -> None:
    dash, q, _, _ = fresh
    dash.vehicle.request_emergency_stop(None)  # first click: only asks
    assert q.commands == []
    dash.vehicle.confirm_emergency_stop(None)
    assert q.commands == [ca.Disarm(force=True)]


def test_bad_takeoff_altitude_is_refused_before_the_queue(fresh) -> None:
    dash, q, _, _ = fresh
    dash.vehicle.altitude.value = math.nan
    out = dash.vehicle.takeoff()
    dash.vehicle.altitude.value = 1.0
    assert out.status is OutcomeStatus.INVALID and "altitude" in out.detail
    assert q.commands == []
    assert dash.notifier.sent[-1].level is Level.ERROR


def test_refused_outcome_is_notified_with_its_reason(fresh) -> None:
    dash, q, _, _ = fresh
    q.outcomes[ca.Arm] = CommandOutcome(OutcomeStatus.REFUSED, "not ready: mocap stale")
    out = dash.vehicle.arm()
    assert out.status is OutcomeStatus.REFUSED
    last = dash.notifier.sent[-1]
    assert last.level is Level.ERROR and "refused" in last.title and "mocap stale" in last.body


def test_failed_ack_is_notified(fresh) -> None:
    dash, q, _, _ = fresh
    q.outcomes[ca.SetMode] = CommandOutcome(OutcomeStatus.FAILED, "COMMAND_ACK: MAV_RESULT_DENIED")
    dash.vehicle.set_mode()
    assert "failed" in dash.notifier.sent[-1].title and "DENIED" in dash.notifier.sent[-1].body


def test_queue_exception_becomes_failed_outcome(fresh) -> None:
    dash, q, _, _ = fresh

    def boom(command: ca.Command, timeout_s: float = 5.0) -> CommandOutcome:
        raise RuntimeError("queue broke")

    orig = dash.ctx.commands
    dash.ctx.commands = type("Q", (), {"call_blocking": staticmethod(boom)})()
    try:
        out = dash.vehicle.land()
    finally:
        dash.ctx.commands = orig
    assert out.status is OutcomeStatus.FAILED and "queue broke" in out.detail


# ------------------------------------------------------------------------------------------ manipulator
def test_manipulator_angle_gripper_load(fresh) -> None:
    dash, q, _, _ = fresh
    m = dash.manipulator
    m.angle_deg.value = 45.0
    m.set_angle()
    m.set_gripper(True)
    m.set_gripper(False)
    m.load_kg.value = 0.12
    m.set_load()
    assert q.commands[0] == ca.SetManipulator(arm_angle_rad=pytest.approx(math.pi / 4))
    assert q.commands[1:] == [ca.SetManipulator(gripper_closed=True), ca.SetManipulator(gripper_closed=False),
                              ca.SetManipulator(m_load_kg=0.12)]


# ------------------------------------------------------------------------------------------ controller
def test_controller_form_is_sent_as_one_gains_command(fresh) -> None:
    dash, q, _, _ = fresh
    c = dash.controller
    c.load_from(fresh[2].snap)
    c.scalars["kb"].value = 0.4
    c.vectors["k_i"].value = (1.0, 1.2, 1.8)
    c.variant.value = "bounded"
    c.integral.value = False
    c.apply()
    (gains,) = q.commands  # the model fields equal the model in use: no SetRobotModel
    assert isinstance(gains, ca.SetGains) and gains.gains.kb == 0.4 and gains.gains.k_i == (1.0, 1.2, 1.8)
    assert gains.config is not None and gains.config.variant is ControllerVariant.BOUNDED
    assert gains.config.integral_enabled is False
    c.load_from(fresh[2].snap)


def test_controller_form_sends_a_changed_model_first(fresh) -> None:
    dash, q, src, _ = fresh
    c = dash.controller
    c.load_from(src.snap)
    c.m_vehicle.value = 1.5
    c.attachment.value = "bar"
    c.oblivious.value = True
    c.m_load.value = 0.0
    c.apply()
    assert q.commands[0] == ca.SetRobotModel(1.5, ca.Attachment.BAR, 0.0, True)
    assert isinstance(q.commands[1], ca.SetGains)
    q.commands.clear()
    q.outcomes[ca.SetRobotModel] = CommandOutcome(OutcomeStatus.REFUSED, "only on the ground")
    out = c.apply()  # refused (in flight): the gains are not sent either
    assert out.status is OutcomeStatus.REFUSED and [type(x) for x in q.commands] == [ca.SetRobotModel]
    c.load_from(src.snap)


def test_controller_form_breaking_sigma_bound_is_not_sent(fresh) -> None:
    dash, q, _, _ = fresh
    c = dash.controller
    c.load_from(fresh[2].snap)
    c.scalars["k_tilde"].value = 2.0
    c.scalars["c_tilde"].value = 1.0  # sigma~ = 2 > 1 (Note 4.2.1)
    out = c.apply()
    assert out.status is OutcomeStatus.INVALID and "sigma" in out.detail
    assert q.commands == []
    assert "⚠" in c._bounds_text()
    c.load_from(fresh[2].snap)
    assert "largest ||a*||" in c._bounds_text()


def test_reset_integral_sends_reset_integral(fresh) -> None:
    dash, q, src, _ = fresh
    dash.controller.reset_integral()
    assert q.commands == [ca.ResetIntegral()]


# ------------------------------------------------------------------------------------------ trajectory
def test_goto_spec_from_fields_and_send(fresh) -> None:
    dash, q, _, _ = fresh
    t = dash.trajectory
    t.kind.value = "goto"
    t.goto_p.value = (1.0, 0.5, 1.2)
    t.goto_speed.value = 0.6
    t.goto_duration.value = 0.0
    t.keep_yaw.value = False
    t.yaw_deg.value = 90.0
    t.send()
    t.keep_yaw.value = True
    (cmd,) = q.commands
    assert isinstance(cmd, ca.FlyTrajectory)
    assert cmd.spec == tr.GotoSpec((1.0, 0.5, 1.2), pytest.approx(math.pi / 2), None, 0.6)


def test_every_kind_builds_a_spec(fresh) -> None:
    dash, _, _, _ = fresh
    t = dash.trajectory
    expected = {"hold": tr.HoldSpec, "goto": tr.GotoSpec, "circle": tr.CircleSpec, "land": tr.LandSpec,
                "thesis_sequence": tr.ThesisSequenceSpec, "planner": tr.PlannerTextSpec}
    for kind, cls in expected.items():
        t.kind.value = kind
        assert isinstance(t.spec(), cls), kind
    t.kind.value = "circle"
    t.circle_c.value = (0.5, 0.0, 1.5)
    t.circle_r.value = 0.8
    t.circle_w.value = 0.2
    t.circle_t.value = 20.0
    t.circle_tilt.value = 10.0
    spec = t.spec()
    assert spec == tr.CircleSpec((0.5, 0.0, 1.5), 0.8, 0.2, 20.0, pytest.approx(math.radians(10.0)), 0.5)


def test_preview_starts_at_reference_and_ends_at_target(fresh) -> None:
    dash, q, src, _ = fresh
    t = dash.trajectory
    t.kind.value = "goto"
    t.goto_p.value = (1.0, 1.0, 1.5)
    t.goto_duration.value = 4.0
    pts = t.preview()
    t.goto_duration.value = 0.0
    assert pts is not None and q.commands == []  # preview sends nothing
    assert pts[0] == pytest.approx(src.snap.reference.p_m, abs=1e-9)
    assert pts[-1] == pytest.approx((1.0, 1.0, 1.5), abs=1e-9)
    assert dash.scene.preview.visible
    assert "4.0 s" in t.preview_text.content


def test_preview_flags_a_fence_breach(fresh) -> None:
    dash, _, _, _ = fresh
    t = dash.trajectory
    t.kind.value = "goto"
    t.goto_p.value = (9.0, 0.0, 1.0)  # the fence is +-3 m
    t.preview()
    assert "would be refused" in t.preview_text.content and "geofence" in t.preview_text.content


def test_bad_planner_text_is_rejected_locally(fresh) -> None:
    dash, q, _, _ = fresh
    t = dash.trajectory
    t.kind.value = "planner"
    t.planner_text.value = "0: goto 0 0 1\n5 hold"  # second line has no ':'
    out = t.send()
    t.planner_text.value = "0: goto 0 0 1.5\n10: hold"
    assert out.status is OutcomeStatus.INVALID and "line 2" in out.detail
    assert q.commands == []


def test_thesis_preset_and_home(fresh) -> None:
    dash, q, src, _ = fresh
    t = dash.trajectory
    t.kind.value = "goto"
    t.preset_thesis()
    assert t.kind.value == "thesis_sequence"
    t.send()
    assert q.commands == [ca.FlyTrajectory(tr.ThesisSequenceSpec(30.0, True, 6.0))]
    t.home_m = None
    assert t.go_home().status is OutcomeStatus.INVALID
    assert t.save_home() == src.snap.reference.p_m
    t.go_home()
    assert q.commands[-1] == ca.FlyTrajectory(tr.GotoSpec(src.snap.reference.p_m, None, None, t.goto_speed.value))


def test_gizmo_release_sets_the_goto_target(fresh) -> None:
    dash, q, _, _ = fresh
    t = dash.trajectory
    t.kind.value = "hold"
    t.target_from_gizmo((0.7, -0.4, 1.3))
    assert t.kind.value == "goto" and tuple(t.goto_p.value) == pytest.approx((0.7, -0.4, 1.3))
    assert q.commands == []  # sending stays a separate click


# ------------------------------------------------------------------------------------------ data
def test_recording_start_stop_and_names(fresh) -> None:
    dash, q, _, _ = fresh
    d = dash.data
    d.name.value = "run_1"
    d.start()
    d.name.value = "../etc/passwd"
    bad = d.start()
    d.name.value = ""
    d.start()
    d.stop()
    assert bad.status is OutcomeStatus.INVALID
    assert q.commands == [ca.RecorderStart("run_1"), ca.RecorderStart(None), ca.RecorderStop()]


def test_recordings_are_listed_and_downloaded(fresh) -> None:
    dash, _, _, data_dir = fresh
    (data_dir / "flight_a.csv").write_text("t_s,x\n0,1\n")
    (data_dir / "flight_a.png").write_bytes(b"\x89PNG fake")
    names = dash.data.refresh_list()
    assert "flight_a.csv" in names
    dash.data.files.value = "flight_a.csv"
    assert dash.data.download(".csv", None) == b"t_s,x\n0,1\n"
    assert dash.data.download(".png", None) == b"\x89PNG fake"
    assert dash.data.download(".summary.json", None) is None  # not written: a warning, no crash
    assert dash.notifier.sent[-1].level is Level.WARNING


def test_the_tlog_and_mcap_beside_each_csv_are_listed_and_downloaded(fresh) -> None:
    from groundstation.recorder import Recorder
    from groundstation.snapshot import RecorderStatus

    dash, _, src, data_dir = fresh
    rec = Recorder(data_dir)  # the real recorder: CSV, .tlog (the MAVLink tap), .mcap, plot, summary
    rec.start("flight_t")
    for k in range(20):
        rec.push(flying_snapshot(seq=k, t_s=10.0 + 0.02 * k))
        rec.mavlink_tap(k % 2 == 0, bytes([0xFD, 1, 0, 0, k, 1, 1, 0, 0, 0, 0, 0]))
    rec.stop()
    rec.wait(30.0)
    tlog, mcap = data_dir / "flight_t.tlog", data_dir / "flight_t.mcap"
    assert tlog.stat().st_size > 0 and mcap.stat().st_size > 0
    (data_dir / "flight_u.csv").write_text("t_s,x\n0,1\n")  # a CSV alone (an older recorder): its row says so
    d = dash.data
    d.refresh_list()
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in str(d.table.content).splitlines() if line.startswith("| flight_")}
    assert rows["flight_t"][1] != "—" and rows["flight_t"][2] != "—"  # tlog, mcap: their sizes
    assert rows["flight_t"][1].endswith(("B", "kB", "MB")) and rows["flight_u"][1:3] == ["—", "—"]
    d.files.value = "flight_t.csv"
    assert d.download(".tlog", None) == tlog.read_bytes()
    assert d.download(".mcap", None) == mcap.read_bytes()
    d.files.value = "flight_u.csv"
    assert d.download(".mcap", None) is None and dash.notifier.sent[-1].level is Level.WARNING
    # the table follows the recorder: a recording that ends (status change) is listed without Refresh
    (data_dir / "flight_v.csv").write_text("t_s,x\n0,1\n")
    d.refresh(replace(src.snap, recorder=RecorderStatus(recording=True, path=str(data_dir / "flight_v.csv"))))
    d.refresh(replace(src.snap, recorder=RecorderStatus(recording=False, path=str(data_dir / "flight_v.csv"),
                                                       rows=1)))
    assert "| flight_v |" in str(d.table.content)


# ------------------------------------------------------------------------------------------ tasks / simulator
def test_tasks_panel_without_registry_is_disabled(fresh) -> None:
    dash, _, _, _ = fresh
    assert dash.tasks.registry is None
    assert "no tasks registry" in dash.tasks.status.content
    assert dash.tasks.task.disabled
    assert dash.tasks.start() is None


class _Sim:
    def __init__(self) -> None:
        self.calls: list[tuple[str, object]] = []

    def set_wind(self, mean_enu_m_s: tuple[float, float, float], gust_std_m_s: float) -> str:
        self.calls.append(("wind", (mean_enu_m_s, gust_std_m_s)))
        return "wind set"

    def set_disturbances(self, enabled: bool) -> str:
        self.calls.append(("dist", enabled))
        return "ok"

    def reset(self) -> str:
        self.calls.append(("reset", None))
        return "reset"

    def set_fixed_bar(self, attached: bool) -> str:
        raise ValueError("bar change needs a reset")

    def spawn_load(self, name: str, p_m: tuple[float, float, float], m_kg: float) -> str:
        self.calls.append(("spawn", (name, p_m, m_kg)))
        return f"spawned {name}"


def test_task_parameters_from_the_registry_schema() -> None:
    infos = {i.name: i for i in default_registry().list()}
    fields = {f.name: f for f in param_fields(infos["inspection_circle"].params_schema)}
    assert fields["point_m"].kind == "vec3" and fields["point_m"].required
    assert fields["radius_m"].kind == "number" and fields["radius_m"].maximum == 3.0
    pick = {f.name: f for f in param_fields(infos["pick_and_place"].params_schema)}
    assert pick["load_body"].optional and pick["pick_m"].kind == "vec3" and pick["max_grasp_attempts"].kind == "integer"


def test_tasks_and_simulator_hooks(tmp_path: Path) -> None:
    sim = _Sim()
    q, src = FakeQueue(), Source(flying_snapshot())
    dash = dashboard.start(src, q, settings(str(tmp_path)), tasks=default_registry(), simulator=sim)
    try:
        t = dash.tasks
        t.task.value = "takeoff_hover_land"
        t.widgets["takeoff_hover_land"]["altitude_m"].value = 1.5
        assert t.start() is not None
        t.task.value = "inspection_circle"
        missing = t.start()  # point_m is required and empty
        assert missing is not None and missing.status is OutcomeStatus.INVALID and "point_m" in missing.detail
        t.widgets["inspection_circle"]["point_m"].value = "0.5 0 1"
        t.start()
        t.task.value = "pick_and_place"
        t.widgets["pick_and_place"]["pick_m"].value = "0.5 0.2 nope"
        assert t.start().status is OutcomeStatus.INVALID  # type: ignore[union-attr]
        t.widgets["pick_and_place"]["pick_m"].value = ""
        t.start()
        t.pause()
        t.resume()
        t.abort()
        starts = [c for c in q.commands if isinstance(c, ca.StartTask)]
        assert starts[0] == ca.StartTask("takeoff_hover_land", {"altitude_m": 1.5, "hover_s": 5.0})
        assert starts[1].name == "inspection_circle" and starts[1].params["point_m"] == [0.5, 0.0, 1.0]
        assert "pick_m" not in starts[2].params and "load_body" not in starts[2].params  # empty = not given
        assert starts[2].params["max_grasp_attempts"] == 3
        assert q.commands[-3:] == [ca.PauseTask(), ca.ResumeTask(), ca.AbortTask()]
        # the loop's snapshot itself carries the task, and one dashboard update shows it (serialised with the
        # update thread, which would otherwise refresh the panel from the old snapshot in between)
        src.snap = replace(flying_snapshot(), task=TaskView("pick_and_place", "running", "descend_pick", 0.4, True,
                                                            "error too large", "", ("1.00: started",)))
        dash.update_once(0)
        assert "descend_pick" in t.status.content and "error too large" in t.status.content
        assert t.progress.value == pytest.approx(40.0) and "started" in t.events.content
        s = dash.simulator
        assert s is not None
        s.wind.value = (0.3, 0.0, 0.0)
        s.gust.value = 0.2
        assert s.apply_wind() == "wind set"
        s.load_p.value = (0.5, 0.1, 0.0)
        assert s.spawn() == "spawned load1"
        assert s.reset() == "reset"
        s.bar.value = True
        assert s.apply_bar() is None and "refused" in dash.notifier.sent[-1].title
        assert ("wind", ((0.3, 0.0, 0.0), 0.2)) in sim.calls and ("spawn", ("load1", (0.5, 0.1, 0.0), 0.1)) in sim.calls
    finally:
        dash.stop()


def test_no_simulator_panel_for_a_real_vehicle(fresh) -> None:
    dash, _, _, _ = fresh
    assert dash.simulator is None
