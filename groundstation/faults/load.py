"""Load test in real time: the ground station flying the fake vehicle while many clients watch it.

``python -m groundstation.faults.load [--duration 60] [--rest 50] [--ws 20] [--dashboards 5]`` (also
``groundstation bench --only load``, ``groundstation/bench_suites/load.py``):

1. starts ``groundstation demo`` (the fake vehicle in real time in its own process, the ground station with
   REST and the viser dashboard) on free loopback ports, arms it, takes off to 1 m and hovers;
2. records ``idle_s`` of hover with no client (``idle.csv``): the idle tick-period jitter;
3. records ``duration_s`` with the clients attached (``load.csv``): ``rest`` clients polling ``GET /state``
   at ``rest_hz`` each, ``ws`` telemetry websockets at ``ws_hz``, ``dashboards`` websocket clients of the viser
   server reading every scene/GUI update (what a browser tab receives);
4. records ``idle_s`` of idle hover again (``idle_after.csv``);
5. lands, disarms, stops; compares the recordings.

Jitter is measured from the recordings (each row is one tick, ``t_s`` is the tick's monotonic time): p99 of
|period - 1/rate|. "Nothing dropped": the recorder's ``dropped_rows`` is 0 and no period is longer than 1.5
nominal periods (a missing row would show as a gap).

Fairness on a shared machine: the idle baseline is the periods of *both* idle windows pooled (before and after
the load, so a change of background load during the run shows in both), each half as long as the loaded one by
default (a p99 of 350 periods, what 10 s at 35 Hz gave, is the 4th-largest value: it swung 0.09-0.6 ms between
runs on this VM; pooled, the two p99s rest on the same number of periods), and each phase records the 1-minute
load average and the ground station's CPU use (server + control-loop processes), so a ratio can be read
against what else ran. The clients run in ``client_procs`` worker processes (not the ground station's, nor this
driver's), their share of each client kind spread evenly, so one client process's own event loop does not cap
the load offered; they run at a lower priority (``client_nice``), as remote clients would not take the ground
station's CPU.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import contextlib
import json
import math
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from groundstation.netutil import free_port
from groundstation.procstat import StealMeter
from groundstation.recording_reader import read_recording

RATE_HZ = 35.0


@dataclass(frozen=True, slots=True)
class LoadConfig:
    duration_s: float = 60.0
    idle_s: float = 30.0  # each idle window; the two pooled give as many periods as the loaded one (60 s)
    rest: int = 50
    rest_hz: float = 10.0
    ws: int = 20
    ws_hz: float = 10.0
    dashboards: int = 5
    client_procs: int = 2  # worker processes the clients are spread over
    client_nice: int = 10  # their nice increment: remote clients would not use the ground station's CPU
    gs_realtime_priority: int | None = None  # loop.realtime_priority of the ground station (None: its default)
    loop_process: bool = True  # loop.process: the control loop in its own process (False: a thread of the server's)
    loop_cpus: tuple[int, ...] = ()  # loop.cpus: the loop's process pinned there; the clients keep off them
    cpu_latency_us: int | None = -1  # loop.cpu_latency_us of the ground station (-1: its default; None: none)
    unprivileged: bool = False  # run the ground station as user nobody (when root): the OS's real refusals
    settings: tuple[str, ...] = ()  # more ``--set section.key=value`` for the ground station
    # SCHED_FIFO priority for the fake vehicle's process (when this driver may set it; 0: normal scheduling). The
    # vehicle and its mocap stream stand for other machines: starved by this machine's other load, its mocap came
    # 110 ms late under a load average of 27 (a mocap_lost failsafe the ground station did not cause)
    vehicle_priority: int = 5
    wall_limit_s: float = 240.0  # the whole run, s


@dataclass
class ClientStats:
    rest_requests: int = 0
    rest_errors: int = 0
    rest_latency_ms: list[float] = field(default_factory=list)
    ws_messages: int = 0
    ws_errors: int = 0
    dash_messages: int = 0
    dash_bytes: int = 0
    dash_errors: int = 0

    def merge(self, other: ClientStats) -> None:
        for k, v in asdict(other).items():
            setattr(self, k, getattr(self, k) + v)


@dataclass(frozen=True, slots=True)
class PhaseLoad:
    """What else the machine did during one phase (wall clock)."""

    loadavg_1min: float  # os.getloadavg()[0] at the end of the phase
    gs_cpu_share: float  # ground-station process CPU seconds per wall second (1.0 = one core)
    steal_pct: float = math.nan  # CPU time the hypervisor gave other tenants, % of all CPUs (NaN: unknown)


@dataclass(frozen=True, slots=True)
class PeriodStats:
    rows: int
    jitter_ms_p50: float
    jitter_ms_p99: float
    jitter_ms_max: float
    gaps: int  # periods longer than 1.5 nominal (a missing row)


@dataclass(frozen=True, slots=True)
class LoadResult:
    idle: PeriodStats
    loaded: PeriodStats
    dropped_rows_idle: int
    dropped_rows_loaded: int
    rest_requests: int
    rest_errors: int
    rest_latency_ms_p50: float
    rest_latency_ms_p99: float
    ws_messages: int
    ws_errors: int
    dash_messages: int
    dash_errors: int
    landed_after_s: float
    config: LoadConfig
    failsafes: tuple[str, ...] = ()  # failsafes seen in the recordings ("phase t_s: reason"), () = none
    idle_before: PeriodStats | None = None  # the two idle windows alone (``idle`` pools them)
    idle_after: PeriodStats | None = None
    phases: tuple[PhaseLoad, ...] = ()  # idle before, loaded, idle after
    scheduling: dict[str, Any] = field(default_factory=dict)  # GET /health's "scheduling": what the loop was granted
    vehicle_sched: str = ""  # how the fake vehicle's process was scheduled
    not_flying_rows: int = 0  # rows of the three recordings with the vehicle not flying (it must hover throughout)

    @property
    def jitter_ratio(self) -> float:
        return self.loaded.jitter_ms_p99 / max(self.idle.jitter_ms_p99, 1e-6)


def _pct(vals: list[float], q: float) -> float:
    if not vals:
        return math.nan
    s = sorted(vals)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def period_stats(*recordings: list[float], rate_hz: float = RATE_HZ) -> PeriodStats:
    """Tick-period jitter of one or more recordings' tick times (periods pooled; never across recordings)."""
    nominal = 1.0 / rate_hz
    periods = [b - a for t_s in recordings for a, b in zip(t_s, t_s[1:], strict=False)]
    jit = [abs(p - nominal) * 1e3 for p in periods]
    return PeriodStats(sum(len(t) for t in recordings), _pct(jit, 0.5), _pct(jit, 0.99), max(jit, default=math.nan),
                       sum(1 for p in periods if p > 1.5 * nominal))


class GroundStationProcess:
    """``groundstation demo`` in a child process on free ports (REST + dashboard), data in ``data_dir``."""

    def __init__(self, data_dir: Path, dashboard: bool = True, realtime_priority: int | None = None,
                 loop_process: bool = True, loop_cpus: tuple[int, ...] = (), cpu_latency_us: int | None = -1,
                 unprivileged: bool = False, settings: tuple[str, ...] = ()) -> None:
        self.port = free_port(socket.SOCK_STREAM)
        self.dash_port = free_port(socket.SOCK_STREAM)
        self.data_dir = data_dir
        cmd = [sys.executable, "-m", "groundstation.cli", "demo", "--port", str(self.port),
               "--set", f"api.dashboard_port={self.dash_port}", "--set", f"data_dir={json.dumps(str(data_dir))}",
               "--set", f"loop.rate_hz={RATE_HZ}"]
        if realtime_priority is not None:
            cmd += ["--set", f"loop.realtime_priority={realtime_priority}"]
        cmd += ["--set", f"loop.process={json.dumps(loop_process)}"]
        if loop_cpus:
            cmd += ["--set", f"loop.cpus={json.dumps(list(loop_cpus))}"]
        if cpu_latency_us != -1:
            cmd += ["--set", f"loop.cpu_latency_us={json.dumps(cpu_latency_us)}"]
        for item in settings:
            cmd += ["--set", item]
        if not dashboard:
            cmd.append("--no-dashboard")
        self.log_path = data_dir / "groundstation.log"
        data_dir.mkdir(parents=True, exist_ok=True)
        env = None
        if unprivileged:
            cmd, env = unprivileged_command(cmd, data_dir)
        self._log = open(self.log_path, "w")  # noqa: SIM115  (closed in stop)
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True, env=env)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def stop(self, timeout_s: float = 60.0) -> int | None:
        """Ctrl-C (the ground station lands first), then wait; kill the group if it does not exit."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10.0)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # the fake vehicle child, if still there
        self._log.close()
        return self.proc.returncode


def unprivileged_command(cmd: list[str], data_dir: Path) -> tuple[list[str], dict[str, str] | None]:
    """``cmd`` as user nobody when this process is root (``setpriv``): the OS then refuses SCHED_FIFO, a negative
    nice and the PM QoS device for real. Only CAP_DAC_READ_SEARCH is kept (ambient), so that nobody can reach an
    interpreter installed under /root; it changes nothing the scheduling needs. Not root: ``cmd`` as it is."""
    if os.geteuid() != 0:
        return cmd, None
    import shutil

    setpriv = shutil.which("setpriv")
    if setpriv is None:
        raise RuntimeError("--unprivileged as root needs setpriv (util-linux)")
    home = data_dir / "home"
    home.mkdir(parents=True, exist_ok=True)
    for d in (data_dir, home):
        d.chmod(0o1777)
    numba_dir = home / "numba"
    _copy_numba_cache(numba_dir)
    env = {**os.environ, "HOME": str(home), "NUMBA_CACHE_DIR": str(numba_dir)}
    return [setpriv, "--reuid=nobody", "--regid=nogroup", "--clear-groups", "--inh-caps=+dac_read_search",
            "--ambient-caps=+dac_read_search", *cmd], env


def _copy_numba_cache(target: Path) -> None:
    """numba's compiled kernels (in-tree ``__pycache__``, which nobody cannot write) copied where numba looks with
    ``NUMBA_CACHE_DIR`` (``<dir name>_<sha1 of the dir>``), readable by all: a cold compile as nobody takes about
    a minute, beyond the loop process's start-up limit."""
    import hashlib
    import shutil

    root = Path(__file__).resolve().parents[2]
    for pkg in ("groundstation", "controllers"):
        for cache in (root / pkg).rglob("__pycache__"):
            files = [f for f in cache.iterdir() if f.suffix in (".nbi", ".nbc")]
            if not files:
                continue
            src_dir = str(cache.parent.resolve())
            dst = target / f"{cache.parent.name}_{hashlib.sha1(src_dir.encode()).hexdigest()}"
            dst.mkdir(parents=True, exist_ok=True)
            for f in files:
                shutil.copy2(f, dst / f.name)
    for d in [target, *[p for p in target.rglob("*") if p.is_dir()]] if target.exists() else []:
        d.chmod(0o1777)


def prioritise_vehicle(log_path: Path, priority: int) -> str:
    """SCHED_FIFO ``priority`` for every thread of the demo's fake vehicle (its pid from the demo's banner in
    ``log_path``); returns what it runs at. The vehicle and its mocap stand for machines of their own."""
    import re

    if priority <= 0:
        return "fake vehicle: normal scheduling"
    m = re.search(r"fake vehicle: pid (\d+)", log_path.read_text(errors="replace"))
    if m is None:
        return "fake vehicle: not found (normal scheduling)"
    pid = int(m.group(1))
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except OSError as exc:
        return f"fake vehicle: SCHED_FIFO {priority} refused ({exc.strerror or exc}): normal scheduling"
    return f"fake vehicle: SCHED_FIFO {priority}"


async def wait_state(client: Any, base: str, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
    t_end = time.monotonic() + timeout_s
    last: dict[str, Any] = {}
    while time.monotonic() < t_end:
        with contextlib.suppress(Exception):
            r = await client.get(f"{base}/state", timeout=2.0)
            if r.status_code == 200:
                got: dict[str, Any] = r.json()
                last = got
                if pred(got):
                    return got
        await asyncio.sleep(0.1)
    raise TimeoutError(f"timed out waiting for {what}; last supervisor {last.get('supervisor')}")


TAKEOFF_RETRIES: list[str] = []  # take-offs that ended disarmed on the ground and were retried (known issue)


async def take_off(client: Any, base: str, altitude_m: float = 1.0) -> dict[str, Any]:
    """Arm, take off, wait for the hover. Known issue (docs/reliability.md): rarely, in real time, the vehicle
    auto-disarms on the ground right after 'Takeoff: ok' (the ground station then shows 'ready'); one retry."""
    for attempt in range(2):
        await wait_state(client, base, lambda s: s["supervisor"]["state"] == "ready", 60.0, "ready")
        r = await client.post(f"{base}/arm", json={})
        assert r.status_code == 200, r.text
        r = await client.post(f"{base}/takeoff", json={"altitude_m": altitude_m, "speed_m_s": 0.5})
        assert r.status_code == 200, r.text
        s = await wait_state(client, base, lambda s: s["supervisor"]["state"] in ("ready", "connected") or (
            s["com"] is not None and abs(s["com"]["p_m"][2] - altitude_m) < 0.1 and s["trajectory"]["t_s"] > 5.0),
            40.0, "hover")
        if s["supervisor"]["state"] == "flying":
            return s
        TAKEOFF_RETRIES.append(f"attempt {attempt + 1}: {[e['text'] for e in s['events']][-3:]}")
    raise AssertionError(f"take-off failed twice: {TAKEOFF_RETRIES[-2:]}")


async def land(client: Any, base: str) -> float:
    t0 = time.monotonic()
    r = await client.post(f"{base}/land", json={})
    state = r.json().get("supervisor_state") if r.status_code == 409 else None
    if state in ("connected", "ready"):
        return 0.0  # already down (a failsafe landed it during the load: see LoadResult.failsafes)
    assert r.status_code == 200 or state == "landing", r.text  # landing: a failsafe is landing it
    await wait_state(client, base, lambda s: not s["link"]["armed"] and s["supervisor"]["state"] in
                     ("connected", "ready"), 60.0, "landed and disarmed")
    return time.monotonic() - t0


async def _rest_client(client: Any, base: str, hz: float, stop: asyncio.Event, cs: ClientStats) -> None:
    period = 1.0 / hz
    while not stop.is_set():
        t0 = time.perf_counter()
        try:
            r = await client.get(f"{base}/state", timeout=5.0)
            cs.rest_requests += 1
            if r.status_code != 200:
                cs.rest_errors += 1
            cs.rest_latency_ms.append((time.perf_counter() - t0) * 1e3)
        except Exception:
            cs.rest_errors += 1
        await asyncio.sleep(max(0.0, period - (time.perf_counter() - t0)))


async def _ws_client(url: str, stop: asyncio.Event, cs: ClientStats, dashboard: bool) -> None:
    import viser
    import websockets

    protocols = [f"viser-v{viser.__version__}"] if dashboard else None  # viser refuses other clients
    try:
        async with websockets.connect(url, max_size=None, open_timeout=10.0,
                                      subprotocols=protocols) as ws:  # type: ignore[arg-type]
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if dashboard:
                    cs.dash_messages += 1
                    cs.dash_bytes += len(msg)
                else:
                    cs.ws_messages += 1
    except Exception:
        if dashboard:
            cs.dash_errors += 1
        else:
            cs.ws_errors += 1


async def _clients(base: str, dash_port: int, rest: int, ws: int, dashboards: int, cfg: LoadConfig,
                   seconds: float) -> ClientStats:
    """``rest`` + ``ws`` + ``dashboards`` clients for ``seconds`` (one event loop), their stats."""
    import httpx

    cs = ClientStats()
    stop = asyncio.Event()
    limits = httpx.Limits(max_connections=rest + 5, max_keepalive_connections=rest + 5)
    port = int(base.rsplit(":", 1)[1])
    async with httpx.AsyncClient(limits=limits) as load_client:
        tasks = [asyncio.create_task(_rest_client(load_client, base, cfg.rest_hz, stop, cs)) for _ in range(rest)]
        tasks += [asyncio.create_task(_ws_client(f"ws://127.0.0.1:{port}/telemetry?rate_hz={cfg.ws_hz}", stop, cs,
                                                 False)) for _ in range(ws)]
        tasks += [asyncio.create_task(_ws_client(f"ws://127.0.0.1:{dash_port}", stop, cs, True))
                  for _ in range(dashboards)]
        await asyncio.sleep(seconds)
        stop.set()
        await asyncio.sleep(0.5)
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t
    return cs


def _client_worker(args: tuple[str, int, int, int, int, LoadConfig, float]) -> ClientStats:
    """One client process (``multiprocessing``, spawn): its share of the clients."""
    return asyncio.run(_clients(*args))


def _client_init(nice: int, avoid_cpus: tuple[int, ...] = ()) -> None:
    """Worker start-up: lower priority, and off the control loop's CPUs (``--loop-cpu``) when it has some (on one
    machine the clients share the ground station's cores; remote clients would not)."""
    with contextlib.suppress(OSError):
        os.nice(nice)
    if avoid_cpus:
        from groundstation.loop_process import keep_off_cpus

        keep_off_cpus(avoid_cpus)


def _warm_up() -> bool:
    """Import what a client process needs before anything is measured."""
    import httpx  # noqa: F401
    import viser  # noqa: F401
    import websockets  # noqa: F401

    return True


def _shares(n: int, k: int) -> list[int]:
    return [n // k + (1 if i < n % k else 0) for i in range(k)]


def _cpu_s(pid: int) -> float:
    import psutil

    with contextlib.suppress(Exception):
        proc = psutil.Process(pid)
        procs = [proc] + [c for c in proc.children() if c.name() == "gs-loop"]  # + its control loop's process
        return float(sum(t.user + t.system for t in (p.cpu_times() for p in procs)))
    return math.nan


async def _record(client: Any, base: str, name: str, seconds: float, cfg: LoadConfig | None,
                  cs: ClientStats, gs_pid: int, dash_port: int,
                  pool: concurrent.futures.ProcessPoolExecutor | None = None) -> tuple[dict[str, Any], PhaseLoad]:
    r = await client.post(f"{base}/recorder/start", json={"name": name})
    assert r.status_code == 200, r.text
    cpu0, wall0 = _cpu_s(gs_pid), time.monotonic()
    steal = StealMeter()
    if cfg is not None and pool is not None:
        k = max(1, cfg.client_procs)
        jobs = [(base, dash_port, a, b, c, cfg, seconds)
                for a, b, c in zip(_shares(cfg.rest, k), _shares(cfg.ws, k), _shares(cfg.dashboards, k), strict=True)]
        futs = [asyncio.wrap_future(pool.submit(_client_worker, j)) for j in jobs]
        for part in await asyncio.wait_for(asyncio.gather(*futs), seconds + 60.0):
            cs.merge(part)
    else:
        await asyncio.sleep(seconds)
    phase = PhaseLoad(os.getloadavg()[0], (_cpu_s(gs_pid) - cpu0) / max(1e-9, time.monotonic() - wall0),
                      steal.pct(3))
    r = await client.post(f"{base}/recorder/stop", json={})  # the recording covers the span (+ the clients' exit)
    assert r.status_code == 200, r.text
    await asyncio.sleep(1.5)  # the writer finishes the file
    return (await client.get(f"{base}/recorder")).json(), phase


async def run_load(cfg: LoadConfig, data_dir: Path) -> LoadResult:
    import httpx

    gs = GroundStationProcess(data_dir, realtime_priority=cfg.gs_realtime_priority, loop_process=cfg.loop_process,
                              loop_cpus=cfg.loop_cpus, cpu_latency_us=cfg.cpu_latency_us,
                              unprivileged=cfg.unprivileged, settings=cfg.settings)
    t_wall0 = time.monotonic()
    try:
        async with httpx.AsyncClient() as client:
            base = gs.base
            await wait_state(client, base, lambda s: True, 60.0, "the REST server")
            health = (await client.get(f"{base}/health", timeout=5.0)).json()
            scheduling = health.get("scheduling") or {}
            vehicle_sched = prioritise_vehicle(gs.log_path, cfg.vehicle_priority)
            await take_off(client, base)
            rec_idle, ph_idle = await _record(client, base, "idle", cfg.idle_s, None, ClientStats(), gs.proc.pid,
                                              gs.dash_port)
            cs = ClientStats()
            k = max(1, cfg.client_procs)
            with concurrent.futures.ProcessPoolExecutor(k, mp_context=multiprocessing.get_context("spawn"),
                                                        initializer=_client_init,
                                                        initargs=(cfg.client_nice, cfg.loop_cpus)) as pool:
                warm = [asyncio.wrap_future(pool.submit(_warm_up)) for _ in range(k)]
                await asyncio.wait_for(asyncio.gather(*warm), 60.0)  # processes up and imported, not measured
                rec_load, ph_load = await _record(client, base, "load", cfg.duration_s, cfg, cs, gs.proc.pid,
                                                  gs.dash_port, pool)
            _, ph_after = await _record(client, base, "idle_after", cfg.idle_s, None, ClientStats(), gs.proc.pid,
                                        gs.dash_port)
            landed_s = await land(client, base)
            if time.monotonic() - t_wall0 > cfg.wall_limit_s:
                raise TimeoutError("load run exceeded its wall-clock limit")
    finally:
        gs.stop()
    idle = read_recording(data_dir / "idle.csv")
    after = read_recording(data_dir / "idle_after.csv")
    loaded = read_recording(data_dir / "load.csv")
    st_idle = rec_idle.get("status", rec_idle)
    st_load = rec_load.get("status", rec_load)
    t_idle, t_after = idle.column("t_s"), after.column("t_s")
    return LoadResult(
        idle=period_stats(t_idle, t_after), loaded=period_stats(loaded.column("t_s")),
        dropped_rows_idle=int(st_idle.get("dropped_rows", -1)) if isinstance(st_idle, dict) else -1,
        dropped_rows_loaded=int(st_load.get("dropped_rows", -1)) if isinstance(st_load, dict) else -1,
        rest_requests=cs.rest_requests, rest_errors=cs.rest_errors,
        rest_latency_ms_p50=_pct(cs.rest_latency_ms, 0.5), rest_latency_ms_p99=_pct(cs.rest_latency_ms, 0.99),
        ws_messages=cs.ws_messages, ws_errors=cs.ws_errors, dash_messages=cs.dash_messages,
        dash_errors=cs.dash_errors, landed_after_s=landed_s, config=cfg,
        failsafes=_failsafes(idle, "idle_before") + _failsafes(loaded, "loaded") + _failsafes(after, "idle_after"),
        not_flying_rows=sum(_not_flying(rec) for rec in (idle, loaded, after)),
        idle_before=period_stats(t_idle), idle_after=period_stats(t_after), phases=(ph_idle, ph_load, ph_after),
        scheduling=scheduling, vehicle_sched=vehicle_sched)


def _failsafes(rec: Any, phase: str = "loaded") -> tuple[str, ...]:
    """The failsafes that start in one recording ("<phase> <t> s: <reason>", t from its first row)."""
    i, j = rec.header.index("failsafe"), rec.header.index("t_s")
    out: list[str] = []
    prev = "none"
    for row in rec.rows:
        if row[i] != prev and row[i] != "none":
            out.append(f"{phase} {float(row[j]) - float(rec.rows[0][j]):.2f} s: {row[i]}")
        prev = row[i]
    return tuple(out)


def _not_flying(rec: Any) -> int:
    """Rows of a recording with the supervisor not in ``flying``: a failsafe between two recordings (no row shows
    it) landed the vehicle, and the rest of the run measured it on the ground."""
    i = rec.header.index("supervisor_state")
    return sum(1 for row in rec.rows if row[i] != "flying")


def scheduling_line(sched: dict[str, Any]) -> str:
    """What the loop was granted, from ``/health`` (one line)."""
    return str(sched.get("summary", "scheduling: not reported"))


def summary(r: LoadResult) -> dict[str, Any]:
    sched = r.scheduling
    return {
        "load_sched": scheduling_line(sched),
        "load_vehicle_sched": r.vehicle_sched,
        "load_sched_fifo_priority": float(sched.get("priority", 0) if sched.get("policy") == "fifo" else 0),
        "load_sched_nice": float(sched.get("nice", math.nan)),
        "load_sched_cpus": ",".join(map(str, sched.get("cpus", []))) or "none",
        "load_sched_cpu_latency_held": 0.0 if sched.get("cpu_latency_us") is None else 1.0,
        "load_idle_jitter_ms_p99": r.idle.jitter_ms_p99, "load_loaded_jitter_ms_p99": r.loaded.jitter_ms_p99,
        "load_jitter_ratio": r.jitter_ratio, "load_idle_jitter_ms_max": r.idle.jitter_ms_max,
        "load_loaded_jitter_ms_max": r.loaded.jitter_ms_max, "load_rows_loaded": float(r.loaded.rows),
        "load_gaps_loaded": float(r.loaded.gaps), "load_dropped_rows": float(r.dropped_rows_loaded),
        "load_rest_requests": float(r.rest_requests), "load_rest_errors": float(r.rest_errors),
        "load_rest_latency_ms_p50": r.rest_latency_ms_p50, "load_rest_latency_ms_p99": r.rest_latency_ms_p99,
        "load_ws_messages": float(r.ws_messages), "load_ws_errors": float(r.ws_errors),
        "load_dashboard_messages": float(r.dash_messages), "load_dashboard_errors": float(r.dash_errors),
        "load_landed_after_s": r.landed_after_s, "load_failsafes": float(len(r.failsafes)),
        "load_not_flying_rows": float(r.not_flying_rows),
        "load_idle_before_jitter_ms_p99": r.idle_before.jitter_ms_p99 if r.idle_before else math.nan,
        "load_idle_after_jitter_ms_p99": r.idle_after.jitter_ms_p99 if r.idle_after else math.nan,
        **{f"load_{name}_loadavg": ph.loadavg_1min for name, ph in zip(_PHASES, r.phases, strict=False)},
        **{f"load_{name}_gs_cpu_share": ph.gs_cpu_share for name, ph in zip(_PHASES, r.phases, strict=False)},
        **{f"load_{name}_steal_pct": ph.steal_pct for name, ph in zip(_PHASES, r.phases, strict=False)},
    }


_PHASES = ("idle_before", "loaded", "idle_after")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation.faults.load", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="loaded recording, s")
    p.add_argument("--idle", type=float, default=None, help="each idle recording (before, after), s; default half "
                   "the loaded duration, so that the pooled idle p99 rests on as many periods as the loaded one")
    p.add_argument("--rest", type=int, default=50)
    p.add_argument("--ws", type=int, default=20)
    p.add_argument("--dashboards", type=int, default=5)
    p.add_argument("--client-procs", type=int, default=2, help="worker processes for the clients")
    p.add_argument("--client-nice", type=int, default=10, help="the clients' nice increment (0: same priority)")
    p.add_argument("--gs-priority", type=int, default=None, help="the ground station's loop.realtime_priority "
                   "(SCHED_FIFO 1-99 for its control loop; 0: normal scheduling; default: its default, auto)")
    p.add_argument("--unprivileged", action="store_true", help="run the ground station as user nobody (when "
                   "root): SCHED_FIFO, a negative nice and PM QoS refused by the OS")
    p.add_argument("--thread", action="store_true", help="loop.process=false: the control loop on a thread of the "
                   "server's process (the default is a process of its own)")
    p.add_argument("--loop-cpu", type=int, action="append", default=[], help="loop.cpus: pin the control loop's "
                   "process to this CPU (repeatable); the server's process and the clients keep off it")
    p.add_argument("--cpu-latency-us", type=int, default=-1, help="loop.cpu_latency_us of the ground station "
                   "(0: no deep CPU idle while it runs; needs root; -1: its default, auto)")
    p.add_argument("--vehicle-priority", type=int, default=5, help="SCHED_FIFO priority of the fake vehicle's "
                   "process (it stands for other machines; 0: normal scheduling)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="another setting for the ground station (repeatable), e.g. --set 'loop.cpus=[]'")
    p.add_argument("--data-dir", type=Path, default=None)
    a = p.parse_args(argv)
    idle_s = a.idle if a.idle is not None else a.duration / 2.0
    cfg = LoadConfig(duration_s=a.duration, idle_s=idle_s, rest=a.rest, ws=a.ws, dashboards=a.dashboards,
                     client_procs=a.client_procs, client_nice=a.client_nice, gs_realtime_priority=a.gs_priority,
                     loop_process=not a.thread, loop_cpus=tuple(a.loop_cpu), cpu_latency_us=a.cpu_latency_us,
                     unprivileged=a.unprivileged, settings=tuple(a.settings), vehicle_priority=a.vehicle_priority,
                     wall_limit_s=a.duration + 2 * idle_s + 180.0)
    data_dir = a.data_dir or Path(tempfile.mkdtemp(prefix="gs-load-"))
    r = asyncio.run(run_load(cfg, data_dir))
    out = summary(r)
    print(f"{scheduling_line(r.scheduling)}; {r.vehicle_sched}", file=sys.stderr)
    print(json.dumps({**out, "failsafes": r.failsafes, "config": asdict(cfg), "data_dir": str(data_dir)}, indent=2))
    failures = verdict(r)
    for line in steal_warnings(r):
        print(line, file=sys.stderr)
    print("PASS" if not failures else "FAIL: " + "; ".join(failures), file=sys.stderr)
    return 0 if not failures else 1


STEAL_WARN_PCT = 1.0  # a phase whose CPUs lost more than this to the hypervisor: its jitter is the host's too


LOADED_P99_MAX_MS = 1.0  # issue 19: the loaded tick-period jitter p99, at most
IDLE_FLOOR_MS = 0.1  # the 2x-idle criterion's baseline is at least this (2x a few microseconds is the VM's noise)


def verdict(r: LoadResult) -> list[str]:
    """What failed, one reason each (empty: the load test passed): loaded p99 <= 1 ms and <= 2x the idle p99 (the
    idle p99 taken as at least 0.1 ms), nothing dropped, no gap, no failsafe."""
    out = []
    if not r.loaded.jitter_ms_p99 <= LOADED_P99_MAX_MS:
        out.append(f"loaded jitter p99 {r.loaded.jitter_ms_p99:.4f} ms is above {LOADED_P99_MAX_MS:g} ms")
    if not r.loaded.jitter_ms_p99 <= 2.0 * max(r.idle.jitter_ms_p99, IDLE_FLOOR_MS):
        out.append(f"loaded jitter p99 {r.loaded.jitter_ms_p99:.4f} ms is {r.jitter_ratio:.2f}x the idle "
                   f"{r.idle.jitter_ms_p99:.4f} ms (limit 2x, the idle taken as at least {IDLE_FLOOR_MS:g} ms)")
    if r.dropped_rows_loaded:
        out.append(f"{r.dropped_rows_loaded} rows dropped from the loaded recording")
    if r.loaded.gaps:
        out.append(f"{r.loaded.gaps} tick periods longer than 1.5 nominal in the loaded recording")
    if r.failsafes:
        out.append(f"failsafes: {', '.join(r.failsafes)}")
    if r.not_flying_rows:
        out.append(f"the vehicle was not flying in {r.not_flying_rows} recorded ticks (landed by a failsafe between "
                   f"recordings?)")
    return out


def steal_warnings(r: LoadResult) -> list[str]:
    """A line for each phase in which the hypervisor took more than ``STEAL_WARN_PCT`` of the CPUs."""
    return [f"warning: {name}: the hypervisor took {ph.steal_pct:.1f} % of the CPUs (steal time); a vCPU taken "
            f"away at a deadline makes that tick late by as long, so this phase's jitter is the host's as much "
            f"as the ground station's" for name, ph in zip(_PHASES, r.phases, strict=False)
            if ph.steal_pct > STEAL_WARN_PCT]


if __name__ == "__main__":
    sys.exit(main())
