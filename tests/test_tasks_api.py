"""Tasks over REST with the socket-free doubles (FakeLink + a mocap double with a load and two targets):
the registry listing with schemas, 422 for an unknown task / bad parameters / a target outside the fence or
the arm's reach, 409 when the vehicle is not armed or flying, and the start / pause / resume / abort cycle
with the TaskView in the snapshot. State is unchanged after every refusal."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from runtime_doubles import FakeLink, FakeMocap, api_client, poll_state

from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.messages import MocapFrame, MocapPose
from groundstation.settings import load_settings

LOAD = (0.9, -0.25, 0.425)
T1, T2 = (0.9, -0.25, 0.4), (0.9, 0.25, 0.4)


class SceneMocap(FakeMocap):
    """Vehicle (id 1) standing at the origin, target1 (10), target2 (11), brick (20); 100 Hz, loop thread."""

    name = "scene-mocap"

    async def _run(self, on_frame: Callable[[MocapFrame], None]) -> None:
        q = (1.0, 0.0, 0.0, 0.0)
        while True:
            await asyncio.sleep(0.01)
            t = time.monotonic()
            self._frames += 1
            n = self._frames
            vz = 0.1 + 1e-9 * (n % 2)  # dithered: a bit-identical pose is a frozen pose (pose_guard)
            bodies = (MocapPose(1, "vehicle", n, t, t, (0.0, 0.0, vz), q), MocapPose(10, "target1", n, t, t, T1, q),
                      MocapPose(11, "target2", n, t, t, T2, q), MocapPose(20, "brick", n, t, t, LOAD, q))
            on_frame(MocapFrame(n, t, t, bodies))


BODIES = [{"id": 1, "name": "vehicle", "role": "vehicle"}, {"id": 10, "name": "target1", "role": "target"},
          {"id": 11, "name": "target2", "role": "target"}, {"id": 20, "name": "brick", "role": "load"}]


class Env:
    def __init__(self, c: TestClient, link: FakeLink) -> None:
        self.c, self.link = c, link

    def state(self) -> dict:
        r = self.c.get("/state")
        assert r.status_code == 200
        return r.json()

    def wait(self, pred: Callable[[dict], bool], max_s: float = 15.0) -> dict:
        return poll_state(self.state, pred, max_s)


@pytest.fixture()
def env(tmp_path: Path) -> Iterator[Env]:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0}, "vehicle": {"arm": {}},
                                    "mocap": {"bodies": BODIES},
                                    "safety": {"fence_lower_m": [-1, -1.5, -0.5], "fence_upper_m": [2, 1.5, 2.5]}})
    link = FakeLink()
    app = create_app(lambda: build_runtime(settings, link=link, mocap=SceneMocap()))  # type: ignore[arg-type]
    with api_client(app) as client:
        yield Env(client, link)


def _key(s: dict) -> tuple:
    return (s["supervisor"]["state"], s["trajectory"]["name"], s["task"]["name"], s["task"]["status"],
            str(s["manipulator"]))


def test_list_tasks_with_schemas(env: Env) -> None:
    tasks = {t["name"]: t for t in env.c.get("/tasks").json()}
    assert set(tasks) == {"pick_and_place", "takeoff_hover_land", "flight_test_11_1", "inspection_circle"}
    pp = tasks["pick_and_place"]["params_schema"]
    assert pp["type"] == "object" and "grasp_tol_m" in pp["properties"] and "max_grasp_attempts" in pp["properties"]
    assert tasks["inspection_circle"]["params_schema"]["required"] == ["point_m"]
    st = env.c.get("/tasks/status").json()
    assert st["status"] == "idle" and st["name"] == ""


def test_bad_input_is_422_with_the_reason_and_state_unchanged(env: Env) -> None:
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    assert env.c.post("/arm").status_code == 200
    before = _key(env.state())
    cases = [
        ("nosuchtask", {}, "unknown task 'nosuchtask'"),
        ("takeoff_hover_land", {"altitude_m": "high"}, "altitude_m"),
        ("takeoff_hover_land", {"altitude_m": 1.0, "bogus": 1}, "bogus"),
        ("inspection_circle", {}, "point_m"),  # missing required parameter
        ("pick_and_place", {"grasp_tol_m": -1.0}, "grasp_tol_m"),
        ("pick_and_place", {"place_m": [5.0, 0.0, 0.4]}, "geofence"),  # target outside the fence
        ("pick_and_place", {"load_body": "nosuchbody"}, "nosuchbody"),
        ("pick_and_place", {"pick_m": [0.5, 0.5, 0.4]}, "no tracked load body"),
        ("pick_and_place", {"place_m": [0.5, 0.0, 0.02]}, "reach"),  # on the floor: the CoM would be too low
        ("inspection_circle", {"point_m": [0.5, 0.0, 1.0], "height_m": 0.0}, "reach"),  # above the joint
        ("inspection_circle", {"point_m": [1.8, 0.0, 1.0], "radius_m": 0.6}, "geofence"),
    ]
    for name, params, needle in cases:
        r = env.c.post(f"/tasks/{name}/start", json=params)
        assert r.status_code == 422, (name, params, r.text)
        assert needle in r.text, (needle, r.text)
    assert _key(env.state()) == before


def test_not_ready_or_not_flying_is_409(env: Env) -> None:
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    before = _key(env.state())
    r = env.c.post("/tasks/pick_and_place/start", json={})  # ready but not armed
    assert r.status_code == 409 and "armed" in r.json()["detail"], r.text
    assert env.c.post("/arm").status_code == 200
    r = env.c.post("/tasks/inspection_circle/start", json={"point_m": [0.5, 0.0, 0.5]})  # armed, not flying
    assert r.status_code == 409 and "flying" in r.json()["detail"], r.text
    for ep in ("pause", "resume", "abort"):
        assert env.c.post(f"/tasks/{ep}").status_code == 409
    assert _key(env.state())[2:] == before[2:]


def test_start_pause_resume_abort_cycle(env: Env) -> None:
    env.wait(lambda s: s["supervisor"]["state"] == "ready")
    assert env.c.post("/arm").status_code == 200
    r = env.c.post("/tasks/takeoff_hover_land/start", json={"altitude_m": 1.0, "hover_s": 30.0})
    assert r.status_code == 200, r.text
    s = env.wait(lambda s: s["supervisor"]["state"] == "flying")
    assert s["task"]["name"] == "takeoff_hover_land" and s["task"]["status"] == "running"
    assert env.c.post("/tasks/takeoff_hover_land/start", json={}).status_code == 409  # one at a time
    assert env.c.post("/tasks/pause").status_code == 200
    s = env.state()
    assert s["task"]["paused"] and s["task"]["status"] == "paused" and "operator" in s["task"]["pause_reason"]
    env.wait(lambda s: s["trajectory"]["name"] == "task:takeoff_hover_land")  # the hold, from the next tick
    assert env.c.post("/tasks/resume").status_code == 200
    assert env.state()["task"]["status"] == "running"
    assert env.c.post("/tasks/abort").status_code == 200
    s = env.state()
    assert s["task"]["status"] == "aborting" and s["supervisor"]["state"] == "flying"  # hovering in place first
    assert env.c.post("/tasks/abort").status_code == 200  # second abort: land now
    s = env.wait(lambda s: s["supervisor"]["state"] in ("landing", "landed", "ready"), 15.0)
    s = env.wait(lambda s: s["task"]["status"] == "aborted", 30.0)
    ev = env.c.get("/tasks/status").json()["events"]
    assert any("paused by the operator" in e for e in ev) and any("second abort" in e for e in ev)
    assert any("task:" in e["text"] for e in s["events"])  # also in the snapshot's event list
