"""Typed runtime messages (frozen dataclasses). Units and frames in every name; see docs/conventions.md.

These are the only coupling between the runtime's parts (mocap source -> estimator -> loop ->
link, loop -> snapshot -> REST/dashboard). Control-core messages (Setpoint, ControlOutput, ...) are
in ``controllers.types``.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers._fastinit import fast_init
from controllers.types import Vec3


@fast_init
@dataclass(frozen=True, slots=True)
class MocapPose:
    """One rigid body's pose in one mocap frame (world ENU, body FLU as defined in the mocap system).

    ``tracked`` False means the mocap system lost the body in this frame: ``p_m``/``q_wxyz`` are then
    NaN and must not be used. Times: ``t_mocap_s`` is the mocap system's capture time (its own
    clock, seconds); ``t_arrival_s`` is the receiver's monotonic clock at arrival (for latency and
    staleness only, never for differentiation).
    """

    body_id: int
    name: str
    frame: int  # mocap frame number, strictly increasing per source
    t_mocap_s: float
    t_arrival_s: float
    p_m: Vec3
    q_wxyz: tuple[float, float, float, float]
    tracked: bool = True


@fast_init
@dataclass(frozen=True, slots=True)
class MocapFrame:
    """All bodies of one mocap frame."""

    frame: int
    t_mocap_s: float
    t_arrival_s: float
    bodies: tuple[MocapPose, ...]

    def body(self, body_id: int) -> MocapPose | None:
        for b in self.bodies:
            if b.body_id == body_id:
                return b
        return None


@dataclass(frozen=True, slots=True)
class MocapStats:
    """Health of a mocap source since it started."""

    frames: int = 0
    rate_hz: float = 0.0  # from mocap timestamps, over the last ~1 s
    # arrival - capture, mean of the last 100 frames; only when ``clocks_comparable`` (otherwise NaN, served as
    # null: the capture clock is the mocap system's own, so arrival - capture holds an unknown clock offset)
    latency_ms: float = float("nan")
    bad_packets: int = 0  # malformed / wrong magic / bad CRC
    duplicates: int = 0
    out_of_order: int = 0
    stale: int = 0
    # latest (arrival - capture) above the smallest seen recently, ms: delay on top of the best case,
    # valid even when the clocks are not comparable (their offset cancels). NaN: no frame yet.
    latency_excess_ms: float = float("nan")
    age_s: float = float("inf")  # arrival-clock time since the latest accepted frame (inf: none yet)
    future: int = 0  # capture time leading the arrival clock's prediction by more than the bound (udp: max_lead_s)
    foreign: int = 0  # datagrams from a sender other than the pinned one (udp: source)
    clocks_comparable: bool = False  # capture times are on this host's clock (mocap.clocks_comparable): latency_ms
    #                                  is measured; False: only latency_excess_ms is (why latency_ms is null)
