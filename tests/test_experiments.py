"""`groundstation experiment` (the thesis's §11.1 and §11.2 in simulation), the bench table, docker/.

The small versions (``--quick``: 12 s legs, a 90 s pick-and-place) fly the real runtime against the fake
vehicle in lockstep, and assert the direction of each §11.1 claim as the physics of this simulator supports
it (docs/experiments.md says which hold and why); reproducibility is asserted bit for bit on a short flight.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from groundstation.bench import table_rows
from groundstation.cli import main as cli_main
from groundstation.experiments import thesis_11_1 as t111
from groundstation.experiments.metrics import Sample, leg_metrics, rms, settling_time_s, summarize
from groundstation.experiments.progress import Progress

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- pure metrics
def _sample(t: float, err_x: float, sat: bool = False) -> Sample:
    ref = (0.0, 0.0, 2.0)
    return Sample(t, ref, (err_x, 0.0, 2.0), (err_x, 0.0, 2.0 - 0.01), (err_x, 0.0, 2.0), sat, False, -0.2)


def test_settling_time_is_the_last_exit_from_the_band() -> None:
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    assert settling_time_s(t, [0.5, 0.01, 0.2, 0.01, 0.01], 0.0, 0.05) == 2.0  # left the band again at 2 s
    assert settling_time_s(t, [0.01] * 5, 0.0, 0.05) == 0.0
    assert math.isinf(settling_time_s(t, [0.01, 0.01, 0.01, 0.01, 0.3], 0.0, 0.05))  # outside at the end
    assert rms([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    assert math.isnan(rms([]))


def test_leg_metrics_on_a_first_order_step_response() -> None:
    # error e(t) = exp(-t / 2 s) over a 10 s leg sampled at 35 Hz; saturated while e > 0.5
    dt = 1.0 / 35.0
    samples = [_sample(k * dt, math.exp(-k * dt / 2.0), sat=math.exp(-k * dt / 2.0) > 0.5) for k in range(350)]
    m = leg_metrics(samples, 0.0, 10.0, 0, "step")
    # the true CoM is 10 mm below the reference point here: sqrt(e^2 + 0.01^2)
    assert m.max_m == pytest.approx(math.hypot(1.0, 0.01), rel=1e-9)
    assert m.settling_s == pytest.approx(2.0 * math.log(1.0 / math.sqrt(0.05**2 - 0.01**2)), abs=dt)
    assert m.track_settling_s == pytest.approx(2.0 * math.log(1.0 / 0.05), abs=dt)
    assert m.sat_frac == pytest.approx(2.0 * math.log(2.0) / 10.0, abs=2 * dt / 10.0)
    assert m.steady_z_m == pytest.approx(-0.01)
    assert m.steady_m < 0.04 and m.rms_m > m.steady_m
    with pytest.raises(ValueError, match="samples"):
        leg_metrics(samples, 100.0, 10.0, 1, "empty")
    s = summarize([m, m])
    assert s.rms_m == pytest.approx(m.rms_m) and s.settled_legs == 2


def test_progress_plain_lines_when_not_a_tty() -> None:
    buf = io.StringIO()
    p = Progress("x", {"a": 10.0, "b": 10.0}, stream=buf)
    for t in range(11):
        p.update("a", float(t))
    p.finish("b")
    p.close()
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("x:   0%") and lines[-1].startswith("x: 100%")
    assert "\r" not in buf.getvalue()
    assert len(lines) <= 11  # at most one line per 10 %


def test_bench_table_pairs_medians_and_p99s() -> None:
    rows = table_rows({"tick_us_median": 10.0, "tick_us_p99": 30.0, "loop_jitter_ms_median_35hz": 0.1,
                       "loop_jitter_ms_p99_35hz": 0.9, "rss_mb": 200.0, "sim_error": "boom"})
    assert rows == [("tick_us", "10", "30", ""), ("loop_jitter_ms_35hz", "0.1", "0.9", ""),
                    ("rss_mb", "", "", "200"), ("sim_error", "", "", "boom")]


# ---------------------------------------------------------------------- §11.1
def _run_cli(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli_main(argv)
    return rc, out.getvalue()


def test_thesis_11_1_quick_claims_and_report(tmp_path: Path) -> None:
    rc, out = _run_cli(["experiment", "thesis-11.1", "--quick", "--json", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0, out
    res = json.loads(out)
    cfgs = res["configurations"]
    for k in ("a", "b", "c", "b_no_integral"):
        assert cfgs[k]["ok"], (k, cfgs[k]["problem"])
        assert len(cfgs[k]["legs"]) == 5
    a, b, c, ni = (cfgs[k]["summary"] for k in ("a", "b", "c", "b_no_integral"))
    # (b) ~ (a): the CoM transform makes the robot track like the bare quadrotor
    assert abs(b["rms_m"] - a["rms_m"]) <= max(0.01, 0.25 * a["rms_m"])
    assert b["steady_m"] < 0.06 and a["steady_m"] < 0.06
    # (c) is worse, on the robot's CoM and on its own tracked point
    assert c["rms_m"] > max(a["rms_m"], b["rms_m"]) and c["track_rms_m"] > b["track_rms_m"]
    assert c["settled_legs"] < b["settled_legs"]  # on the CoM: the bar's 70 mm offset is outside the 50 mm band
    # ... slightly worse, as the thesis saw (issue 15's target band): (c) / (b) RMS is ~1.5 here, ~1.7 in the full run
    assert 1.1 <= c["rms_m"] / b["rms_m"] <= 2.0, (c["rms_m"], b["rms_m"])
    # the oblivious controller's integral makes up the bar's weight it does not know, -g (m / m_q - 1) = -2.4 m/s^2,
    # inside its 3 m/s^2 box (the voltage compensation holds the thrust as the battery sags)
    for leg in cfgs["c"]["legs"]:
        assert -2.9 < leg["delta_hat_z_end_m_s2"] < -2.0, leg
    # the integral action is needed: without it the altitude follows the battery down (the I R sag ArduCopter's
    # resting-voltage compensation leaves), with it the altitude holds
    assert ni["steady_z_m"] < -0.02 and abs(b["steady_z_m"]) < 0.01
    # the bounded law is at least as good as PD with k1 = k2 = 1 (PD loses the vehicle in this simulator)
    pd = cfgs["b_pd"]
    assert not pd["ok"] or pd["summary"]["rms_m"] >= b["rms_m"]
    claims = {cl["claim"]: cl["holds"] for cl in res["claims"]}
    assert len(claims) >= 6, claims
    # every claim holds but (c)'s convergence on every leg, which needs the full legs: a 12 s hover leg starting 2 s
    # after the climb ends while (c)'s integral is still winding up to the bar's weight (test below: the full run)
    assert all(v for k, v in claims.items() if not k.startswith(C_SLIGHTLY_WORSE)), claims
    md = (tmp_path / "report_11_1.md").read_text()
    assert "| (b) bar, CoM-aware | hover (0,0,2) |" in md and "## Claims" in md
    for k in ("a", "b", "c", "b_no_integral", "3d"):
        png = tmp_path / f"fig_11_1_{k}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


C_SLIGHTLY_WORSE = "(c) is slightly worse than (b), as the thesis saw"


@pytest.mark.slow
def test_thesis_11_1_full_run_every_claim_holds(tmp_path: Path) -> None:
    """The full §11.1 (30 s legs, seed 0; ~2-3 min on 2 cores): every claim holds, (c) included: it flies every leg,
    converges on its tracked point (steady < 50 mm on every leg) and its RMS CoM error is 1.1-2x (b)'s. The wall
    limit per configuration (a hang guard, 110 s by default) is lifted: on a loaded machine a 165 s flight may
    need more, and the figures do not depend on it (lockstep)."""
    from groundstation.experiments import thesis_11_1 as e

    p = replace(e.Params(), data_dir=tmp_path, wall_limit_s=900.0)
    res = e.evaluate(e.fly_all(e.CONFIGURATIONS, p, workers=2), p)
    claims = {c.text: (c.holds, c.evidence) for c in res.claims}
    assert any(k.startswith(C_SLIGHTLY_WORSE) for k in claims), claims
    assert all(h for h, _ in claims.values()), claims


def test_thesis_11_1_same_seed_same_flight(tmp_path: Path) -> None:
    p = t111.Params(seed=4, leg_s=2.0, hold_before_s=0.5, data_dir=tmp_path)
    cfg = t111.CONFIGURATIONS[1]  # (b): the CoM transform and the bar's physics in the loop
    r1 = t111.fly_configuration(cfg, p)
    r2 = t111.fly_configuration(cfg, p)
    assert r1.ok and r2.ok and len(r1.samples) > 300
    assert r1.samples == r2.samples  # bit for bit: every reference, estimate, CoM, flag of every tick
    assert t111.to_json(t111.evaluate({"b": r1}, p)) == t111.to_json(t111.evaluate({"b": r2}, p))
    r3 = t111.fly_configuration(cfg, t111.Params(seed=5, leg_s=2.0, hold_before_s=0.5, data_dir=tmp_path))
    assert r3.samples != r1.samples  # the seed matters (mocap noise, disturbances)


# ---------------------------------------------------------------------- §11.2
def test_thesis_11_2_quick_pauses_marked(tmp_path: Path) -> None:
    rc, out = _run_cli(["experiment", "thesis-11.2", "--quick", "--json", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    res = json.loads(out)
    assert res["status"] in ("succeeded", "failed", "aborted", "running")
    assert res["status"] != "crashed"
    assert res["rms_com_error_m"] is not None and res["rms_com_error_m"] < 0.3
    # §11.2: close to the table the turbulence pushes the end effector out of the tolerance and the descent
    # pauses until it is back inside; every pause is reported and ends with a resume (or the run's end)
    pauses = res["pauses"]
    assert pauses and all(b > a for a, b in pauses)
    ev = res["events"]
    paused = [e for e in ev if "descent paused" in e]
    resumed = [e for e in ev if "descent resumed" in e]
    assert paused and len(resumed) >= len(paused) - 1
    for e in resumed:  # resumed only once the error is within the threshold again
        m = re.search(r"horizontal error ([0-9.]+) cm <= ([0-9.]+) cm", e)
        assert m is not None and float(m.group(1)) <= float(m.group(2)), e
    for name in ("fig_11_2a.png", "fig_11_2b.png", "report_11_2.md"):
        assert (tmp_path / name).stat().st_size > 0


# ---------------------------------------------------------------------- docker/
def test_dockerfile_and_compose() -> None:
    import yaml
    text = (REPO / "docker" / "Dockerfile").read_text()
    instr = [ln.split(None, 1) for ln in text.replace("\\\n", " ").splitlines() if ln.strip()
             and not ln.lstrip().startswith("#")]
    kinds = [k for k, *_ in instr]
    assert instr[0] == ["FROM", "python:3.11-slim"]
    users = [rest[0].strip() for k, *rest in instr if k == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert kinds.index("USER") > max(i for i, k in enumerate(kinds) if k == "RUN")  # nothing runs as root after
    assert any(k == "RUN" and "pip install ." in rest[0] for k, *rest in instr)
    hc = next(rest[0] for k, *rest in instr if k == "HEALTHCHECK")
    assert "gs-healthcheck" in hc and "--timeout=" in hc
    assert any(k == "COPY" and "docker/healthcheck.py /usr/local/bin/gs-healthcheck" in rest[0] for k, *rest in instr)
    compose = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    svc = compose["services"]
    assert set(svc) == {"vehicle", "groundstation"}
    assert svc["vehicle"]["command"][0] == "sim" and "groundstation:14550" in svc["vehicle"]["command"]
    gs_cmd = svc["groundstation"]["command"]
    assert gs_cmd[0] == "serve" and "udpin:0.0.0.0:14550" in gs_cmd
    assert "8000:8000" in svc["groundstation"]["ports"]
    # the CLI accepts both commands as written
    from groundstation.commands import serve as serve_cmd
    from groundstation.sim import cli as sim_cli
    for mod, argv in ((sim_cli, svc["vehicle"]["command"][1:]), (serve_cmd, gs_cmd[1:])):
        import argparse
        ap = argparse.ArgumentParser()
        mod.add_arguments(ap)
        ap.parse_args(argv)


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_healthcheck_command_against_a_running_server(tmp_path: Path) -> None:
    import asyncio

    import uvicorn

    from groundstation.api import create_app
    from groundstation.app import build_runtime
    from groundstation.netutil import free_port as free_udp_port
    from groundstation.settings import load_settings

    port = _free_tcp_port()
    settings = load_settings(None, {"link": {"url": f"udpout:127.0.0.1:{free_udp_port()}"},
                                    "mocap": {"kind": "udp", "address": f"127.0.0.1:{free_udp_port()}"},
                                    "data_dir": str(tmp_path)})
    server = uvicorn.Server(uvicorn.Config(create_app(lambda: build_runtime(settings)), host="127.0.0.1",
                                           port=port, log_level="error"))
    th = threading.Thread(target=lambda: asyncio.run(server.serve()), daemon=True)
    hc = [sys.executable, str(REPO / "docker" / "healthcheck.py")]
    env = {**os.environ, "GS_API__PORT": str(port)}
    down = subprocess.run(hc, env=env, capture_output=True, text=True, timeout=20)
    assert down.returncode == 1 and "unhealthy" in down.stderr  # nothing listening yet
    th.start()
    try:
        for _ in range(200):  # bounded: 200 x 50 ms
            if server.started:
                break
            time.sleep(0.05)
        assert server.started
        up = subprocess.run(hc, env=env, capture_output=True, text=True, timeout=20)
        assert up.returncode == 0, up.stderr
        assert "healthy" in up.stdout and "link down" in up.stdout
    finally:
        server.should_exit = True
        th.join(10.0)
