"""`groundstation sim`: run the fake vehicle alone and print its MAVLink and mocap addresses.

Any MAVLink client can connect: send to the printed UDP address (the vehicle replies to every
address it hears from), or pass ``--gcs host:port`` to push telemetry to a GCS that listens
(``udpout``-style, e.g. QGroundControl on 14550). Mocap (MCP1, docs/simulator.md §Mocap) goes to
``--mocap-target``. ``--lockstep`` waits for the GCS's TIMESYNC ack after each mocap frame
(docs/architecture.md §Lockstep). ``--rate-loop-only`` runs ACRO as a rate loop only (ACRO_OPTIONS bit 1:
the GCS closes the attitude loop), the option the demo and the tests used before the sim's yaw was tuned;
``groundstation demo`` prints the ``groundstation sim`` command equivalent to its fake vehicle. Ctrl-C (SIGINT)
and SIGTERM exit cleanly with status 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from pathlib import Path

from groundstation.sim.autopilot import PREARM_DELAY_SITL_S
from groundstation.sim.mocap_stream import MocapStreamConfig


def _hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected host:port, got {text!r}")
    try:
        p = int(port)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"bad port in {text!r}") from exc
    if not 0 < p < 65536:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return (host, p)


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        v = float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from exc
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return (name.strip().upper(), v)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lockstep", action="store_true", help="lockstep with the GCS (default: real time)")
    p.add_argument("--mavlink-host", default="127.0.0.1", help="address to bind the MAVLink UDP port on")
    p.add_argument("--mavlink-port", type=int, default=14555, help="MAVLink UDP port (0: any free port)")
    p.add_argument("--gcs", type=_hostport, action="append", default=[], metavar="HOST:PORT",
                   help="also send telemetry to this address (udpout), repeatable; default 127.0.0.1:14550, "
                        "where the ground station's link listens (udpin:127.0.0.1:14550)")
    p.add_argument("--no-gcs-out", action="store_true", help="only reply to addresses that send to the vehicle")
    p.add_argument("--mocap-target", type=_hostport, default=("127.0.0.1", 5005), metavar="HOST:PORT",
                   help="where MCP1 mocap datagrams go")
    p.add_argument("--mocap-rate", type=float, default=100.0, help="mocap rate, Hz (1..500)")
    p.add_argument("--mocap-latency-ms", type=float, default=0.0, help="capture-to-send latency, ms")
    p.add_argument("--mocap-noise-mm", type=float, default=0.0, help="position noise 1-sigma, mm")
    p.add_argument("--mocap-noise-deg", type=float, default=0.0, help="orientation noise 1-sigma, deg")
    p.add_argument("--mocap-drop", type=float, default=0.0, help="probability a mocap datagram is lost")
    p.add_argument("--seed", type=int, default=0, help="seed of the physics and the mocap noise")
    p.add_argument("--arm", choices=("none", "arm", "bar"), default="arm",
                   help="what is fitted under the vehicle: nothing, the servo arm + gripper, or the test bar")
    p.add_argument("--disturbances", choices=("none", "lab"), default="none",
                   help="battery sag, wind, ground-effect turbulence and a wrong thrust model ('lab')")
    p.add_argument("--rate-loop-only", action="store_true",
                   help="ACRO 'rate loop only' (ACRO_OPTIONS bit 1, RateLoopConfig.rate_loop_only): the GCS closes the "
                        "attitude loop, ArduCopter's own ACRO attitude target is off")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="boot parameter value (ArduPilot units), repeatable")
    p.add_argument("--signing-key-file", type=Path, default=None, metavar="PATH",
                   help="MAVLink 2 signing with this key file (64 hex characters; the ground station's "
                        "link.signing_key_file, which it needs beyond loopback)")
    p.add_argument("--duration", type=float, default=None, help="stop after this much simulated time, s")
    p.add_argument("--prearm-delay", type=float, default=PREARM_DELAY_SITL_S, metavar="S",
                   help="simulated seconds after boot before the pre-arm checks pass (default: what ArduCopter SITL "
                        f"takes, {PREARM_DELAY_SITL_S:g} s; 0: a vehicle powered up long ago)")
    p.add_argument("--cpu-latency-us", type=int, default=None, metavar="US",
                   help="while running, ask Linux (PM QoS, /dev/cpu_dma_latency, root) to keep every CPU out of idle "
                        "states slower to wake than this (0: no idle state at all); for fast lockstep runs on a "
                        "machine whose CPUs halt while the vehicle waits for its GCS; machine-wide, costs power")


def build(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The SimVehicle the arguments describe (not started)."""
    import math

    from groundstation.sim.config import ArmKind, DisturbanceConfig, PhysicsConfig
    from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

    mocap = MocapStreamConfig(rate_hz=args.mocap_rate, latency_s=args.mocap_latency_ms / 1000.0,
                              pos_noise_m=args.mocap_noise_mm / 1000.0,
                              rot_noise_rad=math.radians(args.mocap_noise_deg), frame_drop_prob=args.mocap_drop,
                              target=args.mocap_target)
    dist = DisturbanceConfig.lab() if args.disturbances == "lab" else DisturbanceConfig()
    base = PhysicsConfig()
    rate_loop = dataclasses.replace(base.rate_loop, rate_loop_only=True) if args.rate_loop_only else base.rate_loop
    phys = dataclasses.replace(base, arm_kind=ArmKind(args.arm), disturbances=dist, rate_loop=rate_loop)
    gcs = () if args.no_gcs_out else tuple(args.gcs or [("127.0.0.1", 14550)])
    cfg = SimVehicleConfig(mavlink_bind=(args.mavlink_host, args.mavlink_port), gcs_targets=gcs,
                           mocap=mocap, lockstep=args.lockstep, seed=args.seed, params=tuple(args.param),
                           cpu_latency_us=args.cpu_latency_us, signing_key=_key(args.signing_key_file),
                           prearm_delay_s=args.prearm_delay)
    return SimVehicle(cfg, physics_config=phys)


def _key(path: Path | None) -> bytes | None:
    from groundstation.link.signing import load_key

    return None if path is None else load_key(path)  # SigningKeyError (a ValueError) names the problem


def run(args: argparse.Namespace) -> int:
    try:
        vehicle = build(args)
    except (ValueError, OSError) as exc:
        print(f"groundstation sim: {exc}", file=sys.stderr)
        return 2
    previous = None
    if threading.current_thread() is threading.main_thread():  # SIGTERM (e.g. from `groundstation demo`): stop
        previous = signal.signal(signal.SIGTERM, lambda *_: vehicle.stop())
    try:
        mh, mp = vehicle.mavlink_address
        th, tp = vehicle.mocap_target
        outs = "".join(f", udpout {h}:{p}" for h, p in vehicle.config.gcs_targets)
        ap = vehicle.autopilot
        print(f"MAVLink: udp {mh}:{mp} (sysid {ap.sysid}, GCS sysid {ap.gcs_sysid}){outs}")
        print(f"mocap:   MCP1 to udp {th}:{tp} at {args.mocap_rate:g} Hz")
        mode = "lockstep (waits for TIMESYNC acks)" if args.lockstep else "real time"
        print(f"time:    {mode}; Ctrl-C to stop", flush=True)
        if args.cpu_latency_us is not None:  # held by run(); a refusal has logged why
            print(f"cpu:     PM QoS latency <= {args.cpu_latency_us} us requested while running", flush=True)
        vehicle.run(until_s=args.duration)
    except KeyboardInterrupt:
        print("\nstopping", file=sys.stderr)
    finally:
        vehicle.stop()
        vehicle.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    s = vehicle.stats()
    print(f"stopped at t = {s.t_sim_s:.3f} s: {s.frames_sent} mocap frames, {s.mavlink_in} MAVLink in "
          f"({s.mavlink_bad} bad), {s.mavlink_out} out", file=sys.stderr)
    return 0
