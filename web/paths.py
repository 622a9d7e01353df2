"""The reference path ahead and the flown path for the scene.

``ReferenceAhead`` remembers the trajectories this dashboard sent (built the way the loop builds them,
``controllers.trajectory.build`` from the current reference) and samples the next ``horizon_s`` of
the one in use. It trusts a remembered trajectory only while it matches what the loop reports:
same kind (``TrajectoryView.name``) and ``sample(t)`` within ``MATCH_TOL_M`` of the published
reference. Otherwise (a REST client sent one, a failsafe took over) ``ahead`` returns None and
the scene falls back to the recent reference history.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from controllers.trajectory import Trajectory
from groundstation.snapshot import Snapshot

MATCH_TOL_M = 0.05


def sample_path(traj: Trajectory, t0_s: float, horizon_s: float, n: int = 200) -> np.ndarray:
    """p*(t) for t in [t0, t0 + horizon] (clamped to the trajectory's end), (n, 3) world ENU, m."""
    t_end = t0_s + horizon_s
    if math.isfinite(traj.duration_s):
        t_end = min(t_end, traj.duration_s)
    t_end = max(t_end, t0_s)
    return np.array([traj.sample(float(t)).p_m for t in np.linspace(t0_s, t_end, n)], dtype=float)


class ReferenceAhead:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._traj: Trajectory | None = None
        self._name = ""

    def remember(self, traj: Trajectory, name: str) -> None:
        with self._lock:
            self._traj, self._name = traj, name

    def forget(self) -> None:
        with self._lock:
            self._traj, self._name = None, ""

    def ahead(self, snap: Snapshot, horizon_s: float = 10.0) -> np.ndarray | None:
        with self._lock:
            traj, name = self._traj, self._name
        ref = snap.reference
        if traj is None or ref is None or snap.trajectory.name != name:
            return None
        t = snap.trajectory.t_s
        p = traj.sample(t).p_m
        if math.dist(p, ref.p_m) > MATCH_TOL_M:
            self.forget()
            return None
        return sample_path(traj, t, horizon_s)
