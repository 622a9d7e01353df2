"""SITL + mocap bridge + ``groundstation serve``: one process tree, run inside a loopback-only network namespace.

``SitlStack`` starts, in a fresh directory: ArduCopter SITL (``-I instance``: its ports are 5760 + 10 N ...),
the ``MocapBridge`` on SITL's SERIAL1 (SIM_STATE -> MCP1 to the station's mocap port) and the ground station
through its real ``serve`` path (``python -m groundstation serve``, its own session, so that a test can Ctrl-C
or kill it as a whole) on SITL's SERIAL0. It refuses to start outside an isolated namespace
(``groundstation.sitl.netns``) unless told the network is safe.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.sitl import netns
from groundstation.sitl.binary import defaults_file, find_binary, missing_reason
from groundstation.sitl.bridge import TruthReader, TruthSample

_PROJECT_ROOT = Path(__file__).resolve().parents[2]
HOME = "59.35,18.07,20,0"  # lat, lon, alt (m AMSL), heading (deg)


SITL_TUNE: tuple[str, ...] = (
    # The station's settings for SITL's quad (its "airframe tune", as a lab tunes a real vehicle; the defaults stay
    # the thesis's, on the IRIS+). Measured on SITL (docs/simulator.md §Tracking accuracy on SITL): the 0.3 mm
    # mocap noise differentiated at 100 Hz gives the median estimator 22 mm/s of velocity noise, which the
    # thesis's soft gains (u_b ~ -0.5 e_p - 1.0 e_v near 0, the integral making it a lightly damped loop at
    # ~1.5 rad/s) turn into ~5 mm of slow position error per axis; the Kalman filter halves the velocity noise and
    # stiffer gains (u_b ~ -3 e_p - 2 e_v near 0, k_I 2.5) reject it, and a disturbance that rotates with the
    # circle (the vehicle realises ~30 % more horizontal acceleration than the model there), several times better.
    'estimator.kind="kalman"',
    "estimator.kf_accel_psd=0.1",
    "gains.kb=2.0",
    "gains.k_tilde=1.0",
    "gains.c_tilde=0.5",
    "gains.k_i=[2.5,2.5,2.0]",
    "gains.delta_max_m_s2=[1.5,1.5,2.5]",
    "link.rc_rate_error_feedback=true",
)
"""``StackConfig.tune``'s default: ``--set`` items for the station flying SITL's quad (before ``serve_sets``)."""

SITL_HOVER_THROTTLE: dict[str, float] = {"rc_override": 0.356, "attitude_target": 0.370}
"""MOT_THST_HOVER for SITL's quad per command path, measured (delta-hat z -> 0 in a hover): copter.parm's 0.39 is
not what it hovers at, ArduCopter does not learn it in ACRO or GUIDED_NOGPS, and the station's thrust model reads
it; with 0.39 the vehicle made 10 % (ACRO) / 5 % (GUIDED_NOGPS thrust) more thrust than asked, so every tilt the
controller asked for gave that much more horizontal acceleration too (delta-hat z took up the vertical part only)."""


class SitlError(RuntimeError):
    """The stack could not start (no binary, not isolated, a port that never opened, ...)."""


@dataclass
class StackConfig:
    workdir: Path
    instance: int = 0
    backend: str = "rc_override"  # link.backend
    receiver: bool = True  # False: SIM_RC_FAIL 1 (no RC receiver: the usual indoor lab)
    mocap_noise_m: float = 0.0003
    seed: int = 0
    binary: str | None = None  # None: groundstation.sitl.binary.find_binary()
    api_port: int = 8000
    mocap_port: int = 5005
    fix_params: bool = True
    sitl_params: dict[str, float] = field(default_factory=dict)  # extra SITL defaults (name -> value)
    serve_sets: tuple[str, ...] = ()  # extra `--set key=value` for serve (after ``tune``: they win)
    tune: tuple[str, ...] = SITL_TUNE  # the station's settings for SITL's quad; () for the thesis's defaults
    hover_throttle: float | None = None  # MOT_THST_HOVER for SITL; None: SITL_HOVER_THROTTLE[backend] (tune on)
    dashboard: bool = False
    require_isolated: bool = True
    serve_log: bool = True


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_PROJECT_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def tcp_port(instance: int, serial: int) -> int:
    """SITL's TCP port of SERIALn for ``-I instance`` (SERIAL0 5760, SERIAL1 5762, SERIAL2 5763; + 10 N)."""
    return {0: 5760, 1: 5762, 2: 5763}[serial] + 10 * instance


def wait_port(port: int, timeout_s: float, proc: subprocess.Popen[bytes] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise SitlError(f"process exited ({proc.returncode}) before port {port} opened")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
        time.sleep(0.1)
    raise SitlError(f"port {port} did not open within {timeout_s:g} s")


class BridgeProcess:
    """The mocap bridge in its own process (``python -m groundstation.sitl.bridge``): it keeps real time beside a
    busy flight script. The ground truth comes back through its CSV file; ``set_sending(False)`` silences it."""

    def __init__(self, url: str, target: tuple[str, int], noise_m: float, seed: int, workdir: Path,
                 env: dict[str, str]) -> None:
        self.truth_path = workdir / "truth.csv"
        self.control_path = workdir / "bridge.control"
        self.log_path = workdir / "bridge.log"
        self.control_path.write_text("on")
        argv = [sys.executable, "-m", "groundstation.sitl.bridge", "--url", url, "--target", f"{target[0]}:{target[1]}",
                "--noise-m", repr(noise_m), "--seed", str(seed), "--truth", str(self.truth_path),
                "--control", str(self.control_path)]
        self.proc = subprocess.Popen(argv, env=env, stdout=open(self.log_path, "wb"), stderr=subprocess.STDOUT,
                                     start_new_session=True)
        _boost(self.proc.pid)
        self._reader = TruthReader(self.truth_path)

    def truth(self) -> list[TruthSample]:
        return self._reader.truth()

    def latest(self) -> TruthSample | None:
        return self._reader.latest()

    def set_sending(self, on: bool) -> None:
        self.control_path.write_text("on" if on else "off")

    @property
    def texts(self) -> list[str]:
        try:
            return self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return []

    @property
    def error(self) -> str:
        rc = self.proc.poll()
        return "" if rc in (None, 0, -15) else f"bridge exited {rc}: " + " | ".join(self.texts[-3:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(3.0)
        if self.proc.poll() is None:
            self.proc.kill()


def _boost(pid: int) -> None:
    """Nice -5 for SITL and the bridge when allowed (root): they are the simulated world, and keep real time first
    on a loaded machine (the station is what is tested, and has loop.realtime_priority for itself)."""
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, pid, -5)


class SitlStack:
    def __init__(self, cfg: StackConfig) -> None:
        self.cfg = cfg
        self.sitl: subprocess.Popen[bytes] | None = None
        self.serve: subprocess.Popen[bytes] | None = None
        self.bridge: BridgeProcess | None = None
        self.t_serve_start = float("nan")

    @property
    def api_url(self) -> str:
        return f"http://127.0.0.1:{self.cfg.api_port}"

    def start_sitl(self) -> None:
        cfg = self.cfg
        if cfg.require_isolated and not netns.isolated():
            raise SitlError("refusing to start SITL outside a loopback-only network namespace (it binds 0.0.0.0 "
                            "and takes RC input from any UDP sender): run it under groundstation.sitl.netns.wrap")
        binary = find_binary(cfg.binary)
        if binary is None:
            raise SitlError(missing_reason(cfg.binary))
        cfg.workdir.mkdir(parents=True, exist_ok=True)
        sitl_dir = cfg.workdir / "sitl"
        sitl_dir.mkdir()  # fresh: a stale eeprom.bin would change the run
        params = dict(cfg.sitl_params)
        params.setdefault("SIM_RC_FAIL", 0.0 if cfg.receiver else 1.0)
        # an indoor lab: no GPS (with one, SITL stalls its output ~0.4 s when the EKF starts using it, on a loaded
        # machine: a mocap gap the station rightly lands blind for)
        params.setdefault("GPS1_TYPE", 0.0)
        hover = cfg.hover_throttle if cfg.hover_throttle is not None else (
            SITL_HOVER_THROTTLE.get(cfg.backend) if cfg.tune else None)
        if hover is not None:
            params.setdefault("MOT_THST_HOVER", hover)
        extra = sitl_dir / "extra.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        defaults = [str(p) for p in (defaults_file(binary), extra) if p is not None]
        argv = [str(binary), "--model", "quad", "--speedup", "1", "--defaults", ",".join(defaults),
                f"-I{cfg.instance}", "--home", HOME]
        self.sitl = subprocess.Popen(argv, cwd=sitl_dir, stdout=open(sitl_dir / "sitl.log", "wb"),
                                     stderr=subprocess.STDOUT, start_new_session=True)
        _boost(self.sitl.pid)
        wait_port(tcp_port(cfg.instance, 0), 30.0, self.sitl)

    def start_serve(self) -> None:
        cfg = self.cfg
        argv = [sys.executable, "-m", "groundstation", "serve",
                "--mavlink", f"tcp:127.0.0.1:{tcp_port(cfg.instance, 0)}",
                "--mocap", f"udp:127.0.0.1:{cfg.mocap_port}", "--host", "127.0.0.1", "--port", str(cfg.api_port),
                "--set", f"link.backend=\"{cfg.backend}\"",
                "--set", f"link.fix_params={'true' if cfg.fix_params else 'false'}",
                "--set", f"data_dir=\"{cfg.workdir / 'data'}\""]
        if not cfg.dashboard:
            argv.append("--no-dashboard")
        for s in (*cfg.tune, *cfg.serve_sets):
            argv += ["--set", s]
        env = _env()
        out = open(cfg.workdir / "serve.log", "ab") if cfg.serve_log else subprocess.DEVNULL
        self.t_serve_start = time.monotonic()
        self.serve = subprocess.Popen(argv, cwd=cfg.workdir, env=env, stdout=out, stderr=subprocess.STDOUT,
                                      start_new_session=True)

    def start_bridge(self) -> None:
        cfg = self.cfg
        self.bridge = BridgeProcess(f"tcp:127.0.0.1:{tcp_port(cfg.instance, 1)}", ("127.0.0.1", cfg.mocap_port),
                                    cfg.mocap_noise_m, cfg.seed, cfg.workdir, _env())

    def start(self) -> None:
        self.start_sitl()
        self.start_serve()  # SERIAL0: the autopilot boots once a client is there
        self.start_bridge()

    # --- the station ------------------------------------------------------------------------------
    def signal_station(self, sig: int) -> None:
        """``sig`` to the whole ground station (its process group: the server and the loop's process)."""
        if self.serve is not None and self.serve.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.serve.pid, sig)

    def kill_server_only(self) -> None:
        """SIGKILL the server process alone (the loop's own process lives on)."""
        if self.serve is not None and self.serve.poll() is None:
            os.kill(self.serve.pid, signal.SIGKILL)

    def stop(self) -> None:
        if self.serve is not None and self.serve.poll() is None:
            self.signal_station(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.serve.wait(5.0)
        if self.serve is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.serve.pid, signal.SIGKILL)  # a loop process left behind by a killed server
        if self.bridge is not None:
            self.bridge.stop()
        if self.sitl is not None and self.sitl.poll() is None:
            self.sitl.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.sitl.wait(5.0)

    def __enter__(self) -> SitlStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
