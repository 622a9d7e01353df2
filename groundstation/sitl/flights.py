"""Scripted SITL flights, scored against SIM_STATE ground truth (tests/test_sitl_flights.py, the ``sitl`` bench).

A flight runs as one process inside a loopback-only network namespace: it starts a ``SitlStack`` (SITL, the
mocap bridge, ``groundstation serve``), drives the station through its REST API as an operator would, scores
the bridge's ground truth, and writes one JSON object (``FlightResult``) to ``--out``. ``run_isolated`` starts
such a process from outside (``unshare -n``) and returns the JSON; ``run_many`` runs several in parallel, each
with its own SITL instance number and directory.

    python -m groundstation.sitl.flights basic --backend rc_override --out r.json --workdir /tmp/x   # (inside)

Scenarios: ``basic`` (ready, arm, take-off to 1 m, 15 s hover, a 0.5 m circle at 0.25 m/s, land, disarmed, then
Ctrl-C), ``ctrl_c`` (Ctrl-C while hovering), ``mocap_loss``, ``server_killed`` (the REST server process killed,
the loop's process lives on), ``station_killed`` (the whole station killed; ``--no-receiver``: SIM_RC_FAIL 1),
``frozen`` (a mocap without noise: bit-identical poses at rest), ``thesis_11_1`` (the §11.1 sequence, 2 m).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from groundstation.sitl import netns
from groundstation.sitl.bridge import TruthSample
from groundstation.sitl.stack import SITL_TUNE, SitlStack, StackConfig

SCENARIOS = ("basic", "ctrl_c", "mocap_loss", "server_killed", "station_killed", "frozen", "thesis_11_1")
_BACKENDS = {"rc": "rc_override", "rc_override": "rc_override", "att": "attitude_target",
             "attitude_target": "attitude_target"}
HOVER_Z_M = 1.0
CIRCLE_RAMP_S = 2.5  # the circle's angular speed rises (and falls) over this (Flight.circle)


class FlightError(RuntimeError):
    pass


class Flight:
    """One scripted flight: the operator's REST calls, the snapshots and the ground truth."""

    def __init__(self, stack: SitlStack, result: dict[str, Any], record: bool = False) -> None:
        self.stack = stack
        self.r = result
        self.record = record  # the station's own recording (POST /recorder/start) from arming to the end
        self.metrics: dict[str, float] = result.setdefault("metrics", {})
        self.log: list[str] = result.setdefault("log", [])
        self.snaps: list[tuple[float, dict[str, Any]]] = []  # (loop t_s, snapshot) recorded by ``watch``
        self.t0 = time.monotonic()

    # --- REST --------------------------------------------------------------------------------------
    def note(self, text: str) -> None:
        self.log.append(f"{time.monotonic() - self.t0:7.2f} {text}")

    def get(self, path: str, timeout_s: float = 2.0) -> dict[str, Any]:
        with urllib.request.urlopen(self.stack.api_url + path, timeout=timeout_s) as resp:
            return json.loads(resp.read())  # type: ignore[no-any-return]

    def post(self, path: str, body: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
        data = json.dumps(body or {}).encode()
        req = urllib.request.Request(self.stack.api_url + path, data=data, method="POST",
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=15.0) as resp:
                out = resp.status, json.loads(resp.read())
        except urllib.error.HTTPError as exc:
            out = exc.code, json.loads(exc.read() or b"{}")
        self.note(f"POST {path} -> {out[0]} {out[1].get('detail', '')}")
        return out

    def state(self) -> dict[str, Any] | None:
        try:
            return self.get("/state")
        except (OSError, ValueError):
            return None

    def watch(self, seconds: float, until: Callable[[dict[str, Any]], bool] | None = None,
              period_s: float = 0.1) -> dict[str, Any] | None:
        """Poll /state for ``seconds`` (or until ``until(snapshot)``), recording the snapshots."""
        end = time.monotonic() + seconds
        last: dict[str, Any] | None = None
        while time.monotonic() < end:
            s = self.state()
            if s is not None:
                last = s
                self.snaps.append((float(s["t_s"]), s))
                if until is not None and until(s):
                    return s
            time.sleep(period_s)
        return last if until is None else None

    def sup_state(self, s: dict[str, Any] | None) -> str:
        return "" if s is None else str(s["supervisor"]["state"])

    # --- phases ------------------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float = 120.0) -> None:
        reasons: list[str] = []

        def ready(s: dict[str, Any]) -> bool:
            why = s["supervisor"]["reason"]
            if not reasons or reasons[-1] != why:
                reasons.append(why)
                self.note(f"state {s['supervisor']['state']}: {why}")
            return self.sup_state(s) == "ready"

        t = time.monotonic()
        if self.watch(timeout_s, ready, period_s=0.2) is None:
            raise FlightError(f"not ready after {timeout_s:g} s; reasons seen: {reasons[-5:]}")
        self.metrics["ready_after_s"] = time.monotonic() - t
        self.r["ready_reasons"] = reasons

    def arm(self) -> None:
        refusals = 0
        for _ in range(5):
            code, body = self.post("/arm")
            if code == 200:
                break
            refusals += 1
            self.wait_ready()
        else:
            raise FlightError("arm refused 5 times")
        self.metrics["arm_refusals"] = float(refusals)
        if self.record:
            self.post("/recorder/start", {"name": "flight"})
        self.watch(1.0)

    def takeoff(self, altitude_m: float = HOVER_Z_M, hover_s: float = 15.0) -> None:
        truth = self.stack.bridge.latest() if self.stack.bridge else None
        self.r["z_ground_m"] = truth.p_enu_m[2] if truth else 0.0
        self.t_takeoff = time.monotonic()
        code, body = self.post("/takeoff", {"altitude_m": altitude_m})
        if code != 200:
            raise FlightError(f"take-off refused: {body}")
        self.watch(hover_s)
        self.t_hover_end = time.monotonic()

    def circle(self, radius_m: float = 0.5, speed_m_s: float = 0.25, ramp_s: float = CIRCLE_RAMP_S) -> None:
        """One lap at ``speed_m_s``, its angular speed rising and falling over ``ramp_s`` (0: a velocity step of
        ``speed_m_s`` at the start and at the end, which no vehicle follows: issue 14's first figures)."""
        s = self.state()
        assert s is not None and s["reference"] is not None
        p = s["reference"]["p_m"]
        omega = speed_m_s / radius_m
        lap = 2.0 * math.pi / omega + ramp_s  # the two ramps together cover omega ramp_s less than full speed
        centre = [p[0] - radius_m, p[1], p[2]]  # the hover point is on the circle: no approach leg
        self.t_circle = time.monotonic()
        code, body = self.post("/trajectory", {"kind": "circle", "centre_m": centre, "radius_m": radius_m,
                                               "omega_rad_s": omega, "duration_s": lap, "ramp_s": ramp_s})
        if code != 200:
            raise FlightError(f"circle refused: {body}")
        self.watch(lap)
        self.t_circle_end = time.monotonic()
        self.watch(3.0)

    def land(self) -> None:
        self.t_land = time.monotonic()
        code, body = self.post("/land")
        if code != 200:
            raise FlightError(f"land refused: {body}")

    def wait_disarmed(self, timeout_s: float) -> float:
        """Seconds until the ground truth (the vehicle's heartbeat) says disarmed; inf if it never did."""
        t = time.monotonic()
        end = t + timeout_s
        bridge = self.stack.bridge
        assert bridge is not None
        while time.monotonic() < end:
            last = bridge.latest()
            if last is not None and not last.armed:
                return time.monotonic() - t
            if self.stack.serve is not None and self.stack.serve.poll() is None:
                self.watch(0.2)
            else:
                time.sleep(0.1)
        return math.inf

    # --- scoring -----------------------------------------------------------------------------------
    def truth(self) -> list[TruthSample]:
        assert self.stack.bridge is not None
        return self.stack.bridge.truth()

    def truth_at(self, samples: list[TruthSample], times: list[float], t: float) -> tuple[float, float, float]:
        i = bisect.bisect_left(times, t)
        if i <= 0:
            return samples[0].p_enu_m
        if i >= len(samples):
            return samples[-1].p_enu_m
        a, b = samples[i - 1], samples[i]
        f = (t - a.t_s) / (b.t_s - a.t_s) if b.t_s > a.t_s else 0.0
        return (a.p_enu_m[0] + f * (b.p_enu_m[0] - a.p_enu_m[0]), a.p_enu_m[1] + f * (b.p_enu_m[1] - a.p_enu_m[1]),
                a.p_enu_m[2] + f * (b.p_enu_m[2] - a.p_enu_m[2]))

    def tracking_rms(self, t_from: float, t_to: float, trajectory: str | None = None) -> float:
        """RMS 3-D distance between the ground truth and the station's reference, over snapshots in [from, to]
        (and, given ``trajectory``, only while the station flew the trajectory of that name: not a failsafe's)."""
        samples = self.truth()
        times = [s.t_s for s in samples]
        sq: list[float] = []
        for t, s in self.snaps:
            if trajectory is not None and (s.get("trajectory") or {}).get("name") != trajectory:
                continue
            if t_from <= t <= t_to and s.get("reference") is not None:
                ref = s["reference"]["p_m"]
                p = self.truth_at(samples, times, t)
                sq.append(sum((p[i] - ref[i]) ** 2 for i in range(3)))
        if not sq:
            return math.nan
        return math.sqrt(sum(sq) / len(sq))

    def takeoff_overshoot(self, target_z: float) -> float:
        zs = [s.p_enu_m[2] for s in self.truth() if self.t_takeoff <= s.t_s <= self.t_hover_end]
        return max(zs) - target_z if zs else math.nan

    def touchdown(self, t_from: float) -> tuple[float, float, tuple[float, float, float]] | None:
        """(time, speed, position) of the first ground contact after ``t_from``: the truth's height within 2 cm of
        where it stood at arming; the speed is the largest 3-D speed in the 0.3 s before it (the impact)."""
        z0 = float(self.r.get("z_ground_m", 0.0))
        samples = [s for s in self.truth() if s.t_s >= t_from]
        for i, s in enumerate(samples):
            if s.p_enu_m[2] - z0 < 0.02:
                before = [q for q in samples[:i + 1] if q.t_s >= s.t_s - 0.3]
                speed = max(math.sqrt(sum(c * c for c in q.v_enu_m_s)) for q in before)
                return s.t_s, speed, s.p_enu_m
        return None

    def events(self) -> list[str]:
        seen: list[str] = []
        for _, s in self.snaps:
            for e in s.get("events", []):
                text = f"{e['t_s']:.2f} {e['level']}: {e['text']}"
                if text not in seen:
                    seen.append(text)
        return seen


def _armed_truth_after(f: Flight, t: float) -> float:
    """The first time after ``t`` the ground truth says disarmed (inf: never)."""
    for s in f.truth():
        if s.t_s >= t and not s.armed:
            return s.t_s
    return math.inf


def _score_landing(f: Flight, t_from: float, prefix: str) -> None:
    td = f.touchdown(t_from)
    if td is None:
        f.metrics[prefix + "touchdown_speed_m_s"] = math.nan
        return
    t_td, speed, p_td = td
    f.metrics[prefix + "touchdown_speed_m_s"] = speed
    t_dis = _armed_truth_after(f, t_from)
    f.metrics[prefix + "touchdown_to_disarmed_s"] = t_dis - t_td
    f.r.setdefault("points", {})[prefix + "touchdown_p_m"] = p_td


def _sigint_and_wait(f: Flight, prefix: str) -> None:
    """Ctrl-C (SIGINT to the station's process group); how long until disarmed, and until the station exited."""
    t = time.monotonic()
    f.stack.signal_station(signal.SIGINT)
    serve = f.stack.serve
    assert serve is not None
    f.metrics[prefix + "ctrl_c_to_disarmed_s"] = f.wait_disarmed(30.0)
    try:
        rc = serve.wait(max(0.1, 40.0 - (time.monotonic() - t)))
        f.metrics[prefix + "ctrl_c_to_exit_s"] = time.monotonic() - t
        f.metrics[prefix + "exit_code"] = float(rc)
    except subprocess.TimeoutExpired:
        f.metrics[prefix + "ctrl_c_to_exit_s"] = math.inf


def scenario_basic(f: Flight) -> None:
    f.wait_ready()
    f.arm()
    f.takeoff(HOVER_Z_M, 22.0)
    f.metrics["takeoff_overshoot_m"] = f.takeoff_overshoot(HOVER_Z_M)
    f.metrics["hover_rms_m"] = f.tracking_rms(f.t_hover_end - 10.0, f.t_hover_end)
    f.circle(0.5, 0.25)
    f.metrics["circle_rms_m"] = f.tracking_rms(f.t_circle, f.t_circle_end)
    f.land()
    f.metrics["land_to_disarmed_s"] = f.wait_disarmed(30.0)
    f.watch(2.0)
    s = f.state()
    f.r["state_after_landing"] = f.sup_state(s)
    f.r["armed_after_landing"] = bool(s["link"]["armed"]) if s else None
    _score_landing(f, f.t_land, "")
    _sigint_and_wait(f, "")


def scenario_ctrl_c(f: Flight) -> None:
    f.wait_ready()
    f.arm()
    f.takeoff(HOVER_Z_M, 8.0)
    t = time.monotonic()
    _sigint_and_wait(f, "")
    _score_landing(f, t, "")


def _hover_then(f: Flight, hover_s: float = 15.0) -> tuple[float, tuple[float, float, float]]:
    f.wait_ready()
    f.arm()
    f.takeoff(HOVER_Z_M, hover_s)
    last = f.stack.bridge.latest() if f.stack.bridge else None
    assert last is not None
    return time.monotonic(), last.p_enu_m


def _failsafe_trace(f: Flight, t: float, step_s: float = 0.25) -> list[list[float]]:
    """The ground truth after ``t`` every ``step_s``: [t - t_kill, x, y, z, vx, vy, vz, tilt_deg, mode] (what drives a
    failsafe's drift: the velocity at the failsafe, the tilt it then flies, the time until touchdown)."""
    rows: list[list[float]] = []
    nxt = t
    for s in f.truth():
        if s.t_s < nxt:
            continue
        nxt = s.t_s + step_s
        w, x, y, z = s.q_wxyz
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))
        rows.append([round(s.t_s - t, 3), *(round(c, 4) for c in s.p_enu_m), *(round(c, 4) for c in s.v_enu_m_s),
                     round(tilt, 2), float(s.mode)])
        if not s.armed:
            break
    return rows


def _score_failsafe(f: Flight, t: float, p0: tuple[float, float, float], prefix: str = "") -> None:
    f.r[prefix + "trace"] = _failsafe_trace(f, t)
    after = [s for s in f.truth() if s.t_s >= t]
    if after:  # the vehicle's own failsafe: its first mode change (heartbeats at 10 Hz on the bridge's channel)
        changed = next((s for s in after if s.mode != after[0].mode), None)
        f.metrics[prefix + "mode_change_after_s"] = changed.t_s - t if changed is not None else math.inf
        if changed is not None:  # the horizontal speed it then has: what the stale commands put on it
            f.metrics[prefix + "speed_at_mode_change_m_s"] = math.hypot(*changed.v_enu_m_s[:2])
    td = f.touchdown(t)
    f.metrics[prefix + "disarmed_after_s"] = _armed_truth_after(f, t) - t
    if td is None:
        f.metrics[prefix + "touchdown_speed_m_s"] = math.nan
        f.metrics[prefix + "drift_m"] = math.nan
        return
    t_td, speed, p = td
    f.metrics[prefix + "touchdown_after_s"] = t_td - t
    f.metrics[prefix + "touchdown_speed_m_s"] = speed
    f.metrics[prefix + "drift_m"] = math.hypot(p[0] - p0[0], p[1] - p0[1])


def scenario_mocap_loss(f: Flight) -> None:
    t, p0 = _hover_then(f)
    assert f.stack.bridge is not None
    f.stack.bridge.set_sending(False)
    f.note("mocap silenced")
    f.metrics["disarmed_wait_s"] = f.wait_disarmed(30.0)
    f.watch(1.0)
    _score_failsafe(f, t, p0)
    s = f.state()
    f.r["state_after"] = f.sup_state(s)


def scenario_server_killed(f: Flight) -> None:
    t, p0 = _hover_then(f)
    f.stack.kill_server_only()
    f.note("server process killed (SIGKILL)")
    f.metrics["disarmed_wait_s"] = f.wait_disarmed(40.0)
    _score_failsafe(f, t, p0)


def scenario_station_killed(f: Flight) -> None:
    t, p0 = _hover_then(f)
    f.stack.signal_station(signal.SIGKILL)
    f.note("whole station killed (SIGKILL to its process group)")
    f.metrics["disarmed_wait_s"] = f.wait_disarmed(40.0)
    _score_failsafe(f, t, p0)


def scenario_frozen(f: Flight) -> None:
    f.wait_ready()
    f.arm()
    f.takeoff(HOVER_Z_M, 8.0)
    f.metrics["takeoff_overshoot_m"] = f.takeoff_overshoot(HOVER_Z_M)
    s = f.state()
    f.r["failsafe_in_hover"] = s["supervisor"]["failsafe"] if s else None
    f.r["state_in_hover"] = f.sup_state(s)
    f.land()
    f.metrics["land_to_disarmed_s"] = f.wait_disarmed(30.0)


def scenario_thesis_11_1(f: Flight) -> None:
    f.wait_ready()
    f.arm()
    f.takeoff(2.0, 10.0)
    t = time.monotonic()
    code, body = f.post("/trajectory", {"kind": "thesis_sequence", "leg_s": 30.0, "smooth": True})
    if code != 200:
        raise FlightError(f"§11.1 refused: {body}")
    f.watch(5 * 30.0 + 4.0)
    name = next((s["trajectory"]["name"] for _, s in reversed(f.snaps) if s.get("trajectory")
                 and s["trajectory"]["name"].startswith("thesis")), "thesissequence")
    f.metrics["thesis_11_1_rms_m"] = f.tracking_rms(t, time.monotonic(), name)
    flown = [tt for tt, s in f.snaps if (s.get("trajectory") or {}).get("name") == name]
    f.metrics["thesis_11_1_flown_s"] = (flown[-1] - flown[0]) if flown else 0.0  # < 150 s: a failsafe ended it
    code, _ = f.post("/land")
    if code == 200:
        f.metrics["land_to_disarmed_s"] = f.wait_disarmed(30.0)


_RUN: dict[str, Callable[[Flight], None]] = {
    "basic": scenario_basic, "ctrl_c": scenario_ctrl_c, "mocap_loss": scenario_mocap_loss,
    "server_killed": scenario_server_killed, "station_killed": scenario_station_killed,
    "frozen": scenario_frozen, "thesis_11_1": scenario_thesis_11_1,
}


def fly(scenario: str, backend: str, workdir: Path, instance: int = 0, receiver: bool = True,
        noise_m: float | None = None, seed: int = 0, sitl_params: dict[str, float] | None = None,
        record: bool = False, serve_sets: Sequence[str] = (), thesis_tune: bool = False) -> dict[str, Any]:
    """Fly one scenario (in this process: must be inside an isolated namespace). Never raises: errors are in
    ``result['error']``. ``record``: the station records every tick from arming on (its CSV and tlog under
    ``workdir/data``); ``serve_sets``: extra ``--set key=value`` for the station (after the flights' own);
    ``thesis_tune``: the thesis's gains and estimator and copter.parm's hover throttle instead of
    ``stack.SITL_TUNE`` (issue 14's first figures were flown so)."""
    backend = _BACKENDS[backend]
    if noise_m is None:
        noise_m = 0.0 if scenario == "frozen" else 0.0003
    result: dict[str, Any] = {"scenario": scenario, "backend": backend, "receiver": receiver, "instance": instance,
                              "workdir": str(workdir), "loadavg_start": _loadavg()}
    cfg = StackConfig(workdir=workdir, instance=instance, backend=backend, receiver=receiver, mocap_noise_m=noise_m,
                      seed=seed, sitl_params=dict(sitl_params or {}),
                      # the loop as a lab runs it (root here: keeps its rate); and a 0.3 s mocap timeout: on a loaded
                      # 2-CPU machine SITL itself stalls its output 0.1-0.4 s now and then, no mocap does that (the
                      # station's default, 0.1 s, then lands blind: safe, but not what the flight was to measure)
                      serve_sets=("loop.realtime_priority=10", "safety.mocap_timeout_s=0.3", *serve_sets),
                      tune=() if thesis_tune else SITL_TUNE)
    stack = SitlStack(cfg)
    f = Flight(stack, result, record)
    try:
        stack.start()
        _RUN[scenario](f)
    except Exception as exc:  # noqa: BLE001 - reported in the result
        result["error"] = f"{type(exc).__name__}: {exc}"
        result["traceback"] = traceback.format_exc()
    finally:
        if record and stack.serve is not None and stack.serve.poll() is None:
            try:
                f.post("/recorder/stop")
            except (OSError, ValueError):
                pass
        result["events"] = f.events()
        _write_snaps(workdir / "snapshots.csv", f.snaps)
        if stack.bridge is not None:
            result["vehicle_texts"] = stack.bridge.texts[-60:]
            result["bridge_error"] = stack.bridge.error
        stack.stop()
        result["loadavg_end"] = _loadavg()
        result["wall_s"] = time.monotonic() - f.t0
    return result


def _write_snaps(path: Path, snaps: list[tuple[float, dict[str, Any]]]) -> None:
    """What the station showed at each poll (reference, estimate, thrust, integral) beside the ground truth."""
    try:
        with open(path, "w", encoding="utf-8") as out:
            out.write("t_s,state,ref_z_m,com_z_m,thrust_acc_m_s2,delta_hat_z_m_s2,uc_z_m_s2,pwm3_us\n")
            for t, s in snaps:
                ref, com, c = s.get("reference"), s.get("com"), s.get("control")
                pwm = (s.get("link") or {}).get("last_pwm_us") or []
                out.write(f"{t:.3f},{s['supervisor']['state']},{ref['p_m'][2] if ref else ''},"
                          f"{com['p_m'][2] if com else ''},{c['thrust_acc_m_s2'] if c else ''},"
                          f"{c['delta_hat_m_s2'][2] if c else ''},{c['u_c_m_s2'][2] if c else ''},"
                          f"{pwm[2] if len(pwm) > 2 else ''}\n")
    except (OSError, KeyError, TypeError):
        pass


def _loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return ""


# --- from outside the namespace ------------------------------------------------------------------------
def run_isolated(scenario: str, backend: str, instance: int, receiver: bool = True, workdir: Path | None = None,
                 timeout_s: float = 600.0, noise_m: float | None = None,
                 sitl_params: dict[str, float] | None = None, record: bool = False,
                 serve_sets: Sequence[str] = (), thesis_tune: bool = False) -> dict[str, Any]:
    """Fly one scenario in a new loopback-only network namespace (a child process tree); its JSON result."""
    wd = Path(tempfile.mkdtemp(prefix=f"sitl-{scenario}-{instance}-")) if workdir is None else workdir
    out = wd / "result.json"
    argv = [sys.executable, "-m", "groundstation.sitl.flights", scenario, "--backend", backend, "--instance",
            str(instance), "--workdir", str(wd / "run"), "--out", str(out)]
    if not receiver:
        argv.append("--no-receiver")
    if noise_m is not None:
        argv += ["--noise-m", repr(noise_m)]
    for k, v in (sitl_params or {}).items():
        argv += ["--sitl-param", f"{k}={v:g}"]
    if record:
        argv.append("--record")
    if thesis_tune:
        argv.append("--thesis-tune")
    for item in serve_sets:
        argv += ["--serve-set", item]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with open(wd / "flight.log", "wb") as log:
        proc = subprocess.Popen(netns.wrap(argv), env=env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return {"scenario": scenario, "error": f"flight process timed out after {timeout_s:g} s",
                    "workdir": str(wd)}
    try:
        return json.loads(out.read_text())  # type: ignore[no-any-return]
    except (OSError, ValueError) as exc:
        tail = (wd / "flight.log").read_text(errors="replace")[-3000:]
        return {"scenario": scenario, "error": f"no result ({exc!r}); flight log: {tail}", "workdir": str(wd)}


def run_many(jobs: Sequence[dict[str, Any]], parallel: int) -> list[dict[str, Any]]:
    """``run_isolated(**job)`` for each job (its ``instance`` given here: 1, 2, ...), ``parallel`` at a time."""
    with ThreadPoolExecutor(max_workers=max(1, parallel)) as ex:
        futs = [ex.submit(run_isolated, instance=i + 1, **job) for i, job in enumerate(jobs)]
        return [fu.result() for fu in futs]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation.sitl.flights", description=__doc__.splitlines()[0])
    p.add_argument("scenario", choices=SCENARIOS)
    p.add_argument("--backend", default="rc_override", choices=sorted(_BACKENDS))
    p.add_argument("--instance", type=int, default=0)
    p.add_argument("--no-receiver", action="store_true")
    p.add_argument("--noise-m", type=float, default=None)
    p.add_argument("--sitl-param", action="append", default=[], metavar="NAME=VALUE",
                   help="an extra SITL default parameter (repeatable)")
    p.add_argument("--record", action="store_true", help="the station records every tick (under WORKDIR/data)")
    p.add_argument("--serve-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an extra setting for the station, as its --set (repeatable)")
    p.add_argument("--thesis-tune", action="store_true", help="the thesis's gains/estimator, copter.parm's hover "
                   "throttle (not groundstation.sitl.stack.SITL_TUNE)")
    p.add_argument("--workdir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    params = {k: float(v) for k, v in (item.split("=", 1) for item in a.sitl_param)}
    res = fly(a.scenario, a.backend, a.workdir, a.instance, not a.no_receiver, a.noise_m, sitl_params=params,
              record=a.record, serve_sets=a.serve_set, thesis_tune=a.thesis_tune)
    a.out.write_text(json.dumps(res, indent=1, default=str))
    return 0 if "error" not in res else 1


if __name__ == "__main__":
    raise SystemExit(main())
