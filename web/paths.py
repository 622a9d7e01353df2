"""The reference path ahead for the scene, from the loop's own trajectory.

The loop publishes the active trajectory's reference sampled at 5 Hz (``Snapshot.trajectory.preview``,
a ``PathPreview`` it resamples only when the trajectory changes or the window runs short), so the path
ahead is the real one for any trajectory, whoever sent it (REST, this dashboard, a task, a failsafe).
``sample_path`` samples a locally built trajectory (the Trajectory panel's preview).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.trajectory import Trajectory
from groundstation.snapshot import Snapshot


def sample_path(traj: Trajectory, t0_s: float, horizon_s: float, n: int = 200) -> np.ndarray:
    """p*(t) for t in [t0, t0 + horizon] (clamped to the trajectory's end), (n, 3) world ENU, m."""
    t_end = t0_s + horizon_s
    if math.isfinite(traj.duration_s):
        t_end = min(t_end, traj.duration_s)
    t_end = max(t_end, t0_s)
    return np.array([traj.sample(float(t)).p_m for t in np.linspace(t0_s, t_end, n)], dtype=float)


class ReferenceAhead:
    """The next ``horizon_s`` of the loop's reference, from the snapshot (stateless; kept as a class for the
    dashboard's wiring)."""

    def ahead(self, snap: Snapshot, horizon_s: float = 10.0) -> np.ndarray | None:
        """(N, 3) world ENU, m: the current reference, then the published samples up to ``t + horizon_s``.
        None without an active trajectory (or before its first preview)."""
        tv = snap.trajectory
        if tv.name == "none" or not tv.preview.points_m:
            return None
        pts = tv.preview.window(tv.t_s, horizon_s)
        head = [snap.reference.p_m] if snap.reference is not None else []
        arr = np.array([*head, *pts], dtype=float).reshape(-1, 3)
        return arr if len(arr) else None
