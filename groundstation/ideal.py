"""`groundstation ideal`: fly the flight controller on the ideal model and print the tracking error.

The ideal model of the robot's CoM (spec "Closed loop on the ideal model", [2.0.10] with [5.0.1]):

    p-dot = v,   v-dot = T n - g e3 + delta,   R-dot = S(omega) R,   n = R e3

with T and omega (world frame) applied exactly and held over each controller period (zero-order hold).
``IdealPlant`` integrates a batch of N such robots at once with numpy: over a substep of length h the
rotation is exact (R <- exp(S(omega) h) R, Rodrigues), and (p, v) take an RK4 step of the
time-varying acceleration T n(t) - g e3 + delta (n(t) is known exactly inside the substep), so R stays
on SO(3) up to rounding. The controllers under test are the real scalar ``FlightController``s, one per
robot; only the plant is vectorised.

The CLI flies the §11.1 sequence (hover (0,0,2), (0,1,2), (1,-1,2), the circle c = (0.6,-0.3,2),
r = 1 m, 0.1 rad/s, back to (0,0,2); 30 s each) with the §11.1 gains at 35 Hz and prints per-leg RMS
and max position error.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controllers.flight import FlightController
from controllers.types import ControllerConfig, ControlOutput, FlightGains, FlightState, Setpoint

G_M_S2 = 9.81
FloatArray = NDArray[np.float64]


def rodrigues(w: FloatArray) -> FloatArray:
    """exp(S(w)) for a batch of rotation vectors w (N, 3) -> (N, 3, 3)."""
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    S = np.zeros((w.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -w[:, 2], w[:, 1]
    S[:, 1, 0], S[:, 1, 2] = w[:, 2], -w[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -w[:, 1], w[:, 0]
    out: np.ndarray = np.eye(3)[None] + a[:, None, None] * S + b[:, None, None] * (S @ S)
    return out


@dataclass
class IdealPlant:
    """N ideal robots: positions p (N, 3) m, velocities v (N, 3) m/s, attitudes R (N, 3, 3), disturbance
    delta (N, 3) m/s^2 (constant), all world ENU."""

    p: FloatArray
    v: FloatArray
    R: FloatArray
    delta: FloatArray
    g_m_s2: float = G_M_S2

    def step(self, T_m_s2: FloatArray, omega_rad_s: FloatArray, dt_s: float, substeps: int = 2) -> None:
        """Advance dt_s with thrust acceleration T (N,) and world angular velocity omega (N, 3) held."""
        h = dt_s / substeps
        E_half = rodrigues(omega_rad_s * (0.5 * h))
        g = np.array([0.0, 0.0, self.g_m_s2])
        for _ in range(substeps):
            n0 = self.R[:, :, 2]
            n_mid = np.einsum("nij,nj->ni", E_half, n0)
            n1 = np.einsum("nij,nj->ni", E_half, n_mid)
            a0 = T_m_s2[:, None] * n0 - g + self.delta
            am = T_m_s2[:, None] * n_mid - g + self.delta
            a1 = T_m_s2[:, None] * n1 - g + self.delta
            # RK4 for p-dot = v, v-dot = a(t) (a known in closed form along the substep)
            self.p = self.p + h * self.v + (h * h / 6.0) * (a0 + 2.0 * am)
            self.v = self.v + (h / 6.0) * (a0 + 4.0 * am + a1)
            self.R = E_half @ (E_half @ self.R)

    def states(self) -> list[FlightState]:
        """The controllers' inputs (plain float tuples)."""
        P, V, R = self.p.tolist(), self.v.tolist(), self.R.tolist()
        return [
            FlightState(tuple(p), tuple(v), (tuple(r[0]), tuple(r[1]), tuple(r[2])))
            for p, v, r in zip(P, V, R, strict=True)
        ]


def fly(
    plant: IdealPlant,
    controllers: Sequence[FlightController],
    reference: Callable[[float], Setpoint],
    duration_s: float,
    dt_s: float,
    mass_kg: float = 1.442,
    substeps: int = 2,
    on_step: Callable[[float, list[ControlOutput]], None] | None = None,
    thrust_nonnegative: bool = False,
) -> None:
    """Close the loop for ``duration_s``: each period every controller steps once on its robot's state.

    ``thrust_nonnegative``: apply max(T, 0) like real rotors (the ideal model itself allows T < 0).
    """
    n_steps = int(round(duration_s / dt_s))
    for k in range(n_steps):
        t = k * dt_s
        ref = reference(t)
        outs = [c.step(s, ref, dt_s, mass_kg) for c, s in zip(controllers, plant.states(), strict=True)]
        if on_step is not None:
            on_step(t, outs)
        T = np.array([o.thrust_acc_m_s2 for o in outs])
        if thrust_nonnegative:
            T = np.maximum(T, 0.0)
        W = np.array([o.omega_rad_s for o in outs])
        plant.step(T, W, dt_s, substeps)


@dataclass(frozen=True)
class LegError:
    name: str
    rms_m: float
    max_m: float
    final_m: float


def fly_thesis_sequence(
    gains: FlightGains | None = None,
    config: ControllerConfig | None = None,
    rate_hz: float = 35.0,
    leg_s: float = 30.0,
    delta_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> list[LegError]:
    """Fly the §11.1 sequence from hover at (0, 0, 2); per-leg position-error statistics."""
    from controllers.trajectory import thesis_sequence  # the project's trajectory library

    traj = thesis_sequence(Setpoint(p_m=(0.0, 0.0, 2.0)), leg_s=leg_s)
    names = ["hover (0,0,2)", "hover (0,1,2)", "hover (1,-1,2)", "circle", "back to (0,0,2)"]
    plant = IdealPlant(
        p=np.array([[0.0, 0.0, 2.0]]),
        v=np.zeros((1, 3)),
        R=np.eye(3)[None].copy(),
        delta=np.array([delta_m_s2], dtype=float),
    )
    ctrl = FlightController(gains, config, a_ref_max_m_s2=traj.max_accel_m_s2())
    dt = 1.0 / rate_hz
    errs: list[list[float]] = [[] for _ in names]

    def record(t: float, outs: list[ControlOutput]) -> None:
        leg = min(len(names) - 1, int(t // leg_s))
        errs[leg].append(math.sqrt(sum(e * e for e in outs[0].e_p_m)))

    fly(plant, [ctrl], traj.sample, leg_s * len(names), dt, on_step=record)
    return [
        LegError(n, math.sqrt(sum(x * x for x in e) / len(e)), max(e), e[-1]) for n, e in zip(names, errs, strict=True)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate-hz", type=float, default=35.0, help="controller rate (thesis: 35 Hz)")
    parser.add_argument("--leg-s", type=float, default=30.0, help="duration of each leg, s")
    parser.add_argument("--variant", choices=["bounded", "pd"], default="bounded")
    parser.add_argument("--no-integral", action="store_true", help="switch the integral action off")
    parser.add_argument(
        "--delta", type=float, nargs=3, default=(0.0, 0.0, -0.3), metavar=("DX", "DY", "DZ"),
        help="constant disturbance acceleration, m/s^2 (default: a 0.3 m/s^2 downward battery sag)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from controllers.types import ControllerVariant

    if not (args.rate_hz > 0 and args.leg_s > 0):
        print("groundstation ideal: --rate-hz and --leg-s must be > 0")
        return 2
    config = ControllerConfig(variant=ControllerVariant(args.variant), integral_enabled=not args.no_integral)
    legs = fly_thesis_sequence(
        FlightGains(), config, args.rate_hz, args.leg_s, (args.delta[0], args.delta[1], args.delta[2])
    )
    print(
        f"§11.1 sequence on the ideal model: {args.variant}, integral {'off' if args.no_integral else 'on'}, "
        f"{args.rate_hz:g} Hz, delta = {tuple(args.delta)} m/s^2"
    )
    print(f"  {'leg':<18} {'RMS [m]':>9} {'max [m]':>9} {'final [m]':>10}")
    for leg in legs:
        print(f"  {leg.name:<18} {leg.rms_m:9.4f} {leg.max_m:9.4f} {leg.final_m:10.5f}")
    return 0
