"""`groundstation sitl`: fly ArduCopter SITL (the real autopilot) with the ground station (docs/simulator.md).

    groundstation sitl                                  # SITL + mocap bridge + serve; REST on 127.0.0.1:8000
    groundstation sitl --backend attitude_target --no-receiver --binary ~/ardupilot/build/sitl/bin/arducopter

SITL binds every interface and takes RC input from any UDP sender, so it runs, with the mocap bridge and
``groundstation serve``, in a new loopback-only network namespace (``unshare -n``; root, or user namespaces). Only
the REST API and the dashboard are reachable from outside: this command binds them on the host's loopback before
entering the namespace and forwards each connection inside. Ctrl-C lands and disarms the vehicle (the station's
own shutdown), then stops SITL. The binary: ``--binary``, else ``$ARDUCOPTER_SITL``, else
``<project>/../shared/sitl/arducopter``, else ``/work/shared/sitl/arducopter``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from groundstation.sitl import netns
from groundstation.sitl.binary import find_binary, missing_reason


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--binary", default=None, help="the ArduCopter SITL executable (default: $ARDUCOPTER_SITL, "
                   "../shared/sitl/arducopter)")
    p.add_argument("--backend", default="rc_override", choices=("rc_override", "attitude_target"))
    p.add_argument("--instance", type=int, default=0, help="SITL instance -I N (ports 5760 + 10 N)")
    p.add_argument("--no-receiver", action="store_true", help="SIM_RC_FAIL 1: no RC receiver (an indoor lab)")
    p.add_argument("--noise-mm", type=float, default=0.3, help="mocap position noise, 1-sigma per axis, mm")
    p.add_argument("--port", type=int, default=8000, help="REST port on the host's loopback")
    p.add_argument("--dashboard-port", type=int, default=8080, help="dashboard port on the host's loopback")
    p.add_argument("--no-dashboard", action="store_true")
    p.add_argument("--workdir", type=Path, default=None, help="fresh directory for SITL and the recordings "
                   "(default: a new temporary one)")
    p.add_argument("--no-fix-params", action="store_true", help="do not let the station write the preflight "
                   "fixes (ACRO_TRAINER, failsafes, ...); it then refuses to arm until they are set")
    p.add_argument("--thesis-tune", action="store_true", help="fly with the thesis's gains, estimator and SITL's "
                   "copter.parm hover throttle instead of the SITL quad's tune (groundstation.sitl.stack.SITL_TUNE)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="a ground-station setting for serve (repeatable)")
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)  # (the namespace's side)
    p.add_argument("--listen-fds", default="", help=argparse.SUPPRESS)  # host sockets handed to the inside


def run(args: argparse.Namespace) -> int:
    if find_binary(args.binary) is None:
        print(f"groundstation sitl: {missing_reason(args.binary)}", file=sys.stderr)
        return 2
    if args.inside:
        return _inside(args)
    why = netns.unavailable_reason()
    if why is not None:
        print(f"groundstation sitl: cannot make a network namespace for SITL: {why}", file=sys.stderr)
        return 2
    listeners: list[socket.socket] = []
    try:
        for port in (args.port, *(() if args.no_dashboard else (args.dashboard_port,))):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind(("127.0.0.1", port))
            s.listen(16)
            listeners.append(s)
    except OSError as exc:
        print(f"groundstation sitl: cannot listen on 127.0.0.1: {exc}", file=sys.stderr)
        return 2
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="gs-sitl-"))
    argv = [sys.executable, "-m", "groundstation", "sitl", "--inside", "--workdir", str(workdir),
            "--backend", args.backend, "--instance", str(args.instance), "--noise-mm", repr(args.noise_mm),
            "--port", str(args.port), "--dashboard-port", str(args.dashboard_port),
            "--listen-fds", ",".join(str(s.fileno()) for s in listeners)]
    for flag, on in (("--no-receiver", args.no_receiver), ("--no-dashboard", args.no_dashboard),
                     ("--no-fix-params", args.no_fix_params), ("--thesis-tune", args.thesis_tune)):
        if on:
            argv.append(flag)
    if args.binary:
        argv += ["--binary", str(Path(args.binary).resolve())]
    for o in args.overrides:
        argv += ["--set", o]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    print(f"SITL in a loopback-only network namespace; files in {workdir}", flush=True)
    print(f"REST:      http://127.0.0.1:{args.port}" + ("" if args.no_dashboard else
                                                      f"   dashboard: http://127.0.0.1:{args.dashboard_port}"),
          flush=True)
    proc = subprocess.Popen(netns.wrap(argv), env=env, pass_fds=[s.fileno() for s in listeners])
    for s in listeners:
        s.close()
    while True:
        try:
            return proc.wait()
        except KeyboardInterrupt:  # the child got it too (same process group): it lands, disarms, exits
            continue


def _forward(listener: socket.socket, port: int, stop: threading.Event) -> None:
    """Accept on ``listener`` (a host-namespace socket) and pipe each connection to 127.0.0.1:port here."""
    listener.settimeout(0.5)
    while not stop.is_set():
        try:
            client, _ = listener.accept()
        except TimeoutError:
            continue
        except OSError:
            return
        try:
            inner = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        except OSError:
            client.close()
            continue
        for a, b in ((client, inner), (inner, client)):
            threading.Thread(target=_pump, args=(a, b), daemon=True).start()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    with contextlib.suppress(OSError):
        src.settimeout(None)
        while True:
            data = src.recv(65536)
            if not data:
                break
            dst.sendall(data)
    with contextlib.suppress(OSError):
        dst.shutdown(socket.SHUT_WR)


def _inside(args: argparse.Namespace) -> int:
    from groundstation.sitl.stack import SITL_TUNE, SitlError, SitlStack, StackConfig

    cfg = StackConfig(workdir=args.workdir, instance=args.instance, backend=args.backend,
                      receiver=not args.no_receiver, mocap_noise_m=args.noise_mm * 1e-3, binary=args.binary,
                      api_port=args.port, fix_params=not args.no_fix_params, dashboard=not args.no_dashboard,
                      serve_sets=tuple(args.overrides) + (f"api.dashboard_port={args.dashboard_port}",),
                      tune=() if args.thesis_tune else SITL_TUNE)
    stack = SitlStack(cfg)
    stop = threading.Event()
    fds = [int(x) for x in args.listen_fds.split(",") if x] if args.listen_fds else []
    ports = [args.port, args.dashboard_port]
    for fd, port in zip(fds, ports, strict=False):
        sock = socket.socket(fileno=fd)
        threading.Thread(target=_forward, args=(sock, port, stop), daemon=True).start()
    interrupted = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: interrupted.set())
    signal.signal(signal.SIGTERM, lambda *_: interrupted.set())
    try:
        stack.start()
        while not interrupted.is_set():
            if stack.serve is not None and stack.serve.poll() is not None:
                print(f"groundstation sitl: the station exited ({stack.serve.returncode})", file=sys.stderr)
                return 1
            time.sleep(0.2)
        # serve runs in its own session (Ctrl-C does not reach it): pass it on, it lands and disarms, then exits
        stack.signal_station(signal.SIGINT)
        if stack.serve is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                stack.serve.wait(70.0)
        return 0
    except SitlError as exc:
        print(f"groundstation sitl: {exc}", file=sys.stderr)
        return 2
    finally:
        stop.set()
        stack.stop()
