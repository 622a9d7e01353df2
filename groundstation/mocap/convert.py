"""Frame/quaternion conversions of the mocap receivers: each system's convention -> ENU/FLU ``q_wxyz``.

Pure functions on tuples (fast, no numpy in the per-frame path). docs/conventions.md: world ENU,
body FLU, ``q_wxyz`` scalar first, body-to-world (same rotation as ``R_wb``).
"""

from __future__ import annotations

import math

from controllers.geometry import R_from_unit_quat_wxyz, qmul, quat_wxyz_from_R
from controllers.types import Mat3, Vec3
from groundstation.mocap.config import UpAxis

Quat = tuple[float, float, float, float]
NAN3: Vec3 = (math.nan, math.nan, math.nan)
NAN4: Quat = (math.nan, math.nan, math.nan, math.nan)


def quat_from_matrix(R: Mat3) -> Quat:
    """Rotation matrix (rows) -> unit ``q_wxyz`` with w >= 0 (controllers.geometry, Shepperd's method)."""
    return normalize_quat(quat_wxyz_from_R(R))


def is_rotation(R: Mat3, tol: float = 1e-3) -> bool:
    """R R^T = I and det R = +1 within ``tol`` (float32 mocap matrices: 1e-3)."""
    for i in range(3):
        for j in range(i, 3):
            d = R[i][0] * R[j][0] + R[i][1] * R[j][1] + R[i][2] * R[j][2]
            if abs(d - (1.0 if i == j else 0.0)) > tol:
                return False
    (a, b, c), (d, e, f), (g, h, k) = R
    return abs(a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g) - 1.0) <= tol


matrix_from_quat = R_from_unit_quat_wxyz  # unit q_wxyz -> rotation matrix (rows): the one formula, in geometry


def normalize_quat(q: Quat) -> Quat:
    """Unit norm, scalar part >= 0 (q and -q are the same rotation). Raises ValueError on a zero/NaN q."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 1e-9 or not math.isfinite(n):
        raise ValueError(f"not a rotation quaternion: {q}")
    s = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    return (q[0] * s, q[1] * s, q[2] * s, q[3] * s)


def column_major_to_rows(m9: tuple[float, ...] | list[float]) -> Mat3:
    """QTM's 6D rotation: nine floats, column by column (r11 r21 r31 r12 ...) -> rows."""
    return ((m9[0], m9[3], m9[6]), (m9[1], m9[4], m9[7]), (m9[2], m9[5], m9[8]))


# Y-up (OptiTrack/Motive default: x, y up, z toward the viewer) -> Z-up: a +90 deg turn about x,
# p_enu = C p with C = [[1,0,0],[0,0,-1],[0,1,0]]. Quaternion of C: (cos 45, sin 45, 0, 0).
_C_YUP: Quat = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)


def to_enu(p_m: Vec3, q_wxyz: Quat, up: UpAxis) -> tuple[Vec3, Quat]:
    """Re-express a pose given in the mocap world (``up`` axis) in ENU.

    Z-up systems are taken as ENU as calibrated (x east, y north by the lab's L-frame). Y-up: both
    the world and the body axes (defined at rigid-body creation, aligned with the world) turn with
    C, so R' = C R C^T, i.e. q' = q_C q q_C^*.
    """
    if up is UpAxis.Z:
        return p_m, normalize_quat(q_wxyz)
    x, y, z = p_m
    qc = _C_YUP
    qc_conj = (qc[0], -qc[1], -qc[2], -qc[3])
    return (x, -z, y), normalize_quat(qmul(qmul(qc, q_wxyz), qc_conj))
