"""Stateless geometry on plain float tuples (see docs/conventions.md for the frames).

Everything here is a free function of 3-vectors (``Vec3``) and row-major 3x3 matrices (``Mat3``).
Plain tuples and the ``math`` module are used on purpose: a numpy call on a 3-vector costs about a
microsecond in CPython, which the 20 us controller budget cannot afford.

* ``skew``: S(x), with S(x) y = x x y. Rows [0 -c b; c 0 -a; -b a 0] for x = (a, b, c). (The thesis's
  App. A misprints the last row.)
* ``proj``: Pi(x) y with Pi(x) = I - x x^T.
* ZYX Euler angles [C.0.5-C.0.7]: R = Rz(psi) Ry(theta) Rx(phi), and the Euler-rate <-> body-rate
  maps [C.0.8].
* Frame changes at the MAVLink edge: FLU <-> FRD, ENU <-> NED, for vectors and rotations.
* Quaternions ``q_wxyz`` (scalar first, body to world) <-> R.
"""

from __future__ import annotations

import math

from controllers.jit import jitable
from controllers.types import Mat3, Vec3

Quat = tuple[float, float, float, float]
"""A unit quaternion (w, x, y, z), scalar first, rotating body to world."""


# --------------------------------------------------------------------------------------------------
# vector algebra
# --------------------------------------------------------------------------------------------------
def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a: Vec3, b: Vec3) -> Vec3:
    """a x b = S(a) b."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def normalize(a: Vec3) -> Vec3:
    """a / ||a||. Raises ValueError for a zero (or non-finite) vector instead of returning NaN."""
    n = norm(a)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"cannot normalise {a!r}")
    return (a[0] / n, a[1] / n, a[2] / n)


def skew(x: Vec3) -> Mat3:
    """S(x): the matrix with S(x) y = x x y."""
    a, b, c = x
    return ((0.0, -c, b), (c, 0.0, -a), (-b, a, 0.0))


def proj(x: Vec3, y: Vec3) -> Vec3:
    """Pi(x) y = y - x (x^T y), the projection orthogonal to the unit vector x."""
    k = x[0] * y[0] + x[1] * y[1] + x[2] * y[2]
    return (y[0] - k * x[0], y[1] - k * x[1], y[2] - k * x[2])


# --------------------------------------------------------------------------------------------------
# matrices (row-major tuples)
# --------------------------------------------------------------------------------------------------
@jitable
def mat_vec(M: Mat3, x: Vec3) -> Vec3:
    """M x."""
    r0, r1, r2 = M
    return (
        r0[0] * x[0] + r0[1] * x[1] + r0[2] * x[2],
        r1[0] * x[0] + r1[1] * x[1] + r1[2] * x[2],
        r2[0] * x[0] + r2[1] * x[1] + r2[2] * x[2],
    )


def mat_T_vec(M: Mat3, x: Vec3) -> Vec3:
    """M^T x (e.g. body rates omega_b = R^T omega [2.0.4])."""
    r0, r1, r2 = M
    return (
        r0[0] * x[0] + r1[0] * x[1] + r2[0] * x[2],
        r0[1] * x[0] + r1[1] * x[1] + r2[1] * x[2],
        r0[2] * x[0] + r1[2] * x[1] + r2[2] * x[2],
    )


def transpose(M: Mat3) -> Mat3:
    return ((M[0][0], M[1][0], M[2][0]), (M[0][1], M[1][1], M[2][1]), (M[0][2], M[1][2], M[2][2]))


def mat_mul(A: Mat3, B: Mat3) -> Mat3:
    Bt = transpose(B)
    return (
        (dot(A[0], Bt[0]), dot(A[0], Bt[1]), dot(A[0], Bt[2])),
        (dot(A[1], Bt[0]), dot(A[1], Bt[1]), dot(A[1], Bt[2])),
        (dot(A[2], Bt[0]), dot(A[2], Bt[1]), dot(A[2], Bt[2])),
    )


def thrust_axis(R_wb: Mat3) -> Vec3:
    """n-bar = R e3, the third column of R (world frame)."""
    return (R_wb[0][2], R_wb[1][2], R_wb[2][2])


# --------------------------------------------------------------------------------------------------
# rotations
# --------------------------------------------------------------------------------------------------
def rot_x(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def rot_y(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def rot_z(a: float) -> Mat3:
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def R_from_euler_zyx(phi_rad: float, theta_rad: float, psi_rad: float) -> Mat3:
    """R = Rz(psi) Ry(theta) Rx(phi) [C.0.4]."""
    return mat_mul(rot_z(psi_rad), mat_mul(rot_y(theta_rad), rot_x(phi_rad)))


def euler_zyx_from_R(R_wb: Mat3) -> Vec3:
    """(phi, theta, psi) = (atan2(R32, R33), asin(-R31), atan2(R21, R11)) [C.0.5-C.0.7], radians.

    R31 is clamped to [-1, 1] so that rounding never makes asin fail.
    """
    r31 = min(1.0, max(-1.0, R_wb[2][0]))
    return (math.atan2(R_wb[2][1], R_wb[2][2]), math.asin(-r31), math.atan2(R_wb[1][0], R_wb[0][0]))


def body_rates_from_euler_rates(euler_rad: Vec3, euler_rates_rad_s: Vec3) -> Vec3:
    """omega_b (FLU) from (phi-dot, theta-dot, psi-dot) for R = Rz Ry Rx [C.0.8]."""
    phi, theta, _ = euler_rad
    dphi, dtheta, dpsi = euler_rates_rad_s
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return (dphi - st * dpsi, cp * dtheta + sp * ct * dpsi, -sp * dtheta + cp * ct * dpsi)


def euler_rates_from_body_rates(euler_rad: Vec3, rates_b_rad_s: Vec3) -> Vec3:
    """(phi-dot, theta-dot, psi-dot) from omega_b = (p, q, r) (FLU) [C.0.8].

    psi-dot = (q sin phi + r cos phi) / cos theta. Singular at cos(theta) = 0 (gimbal lock): raises
    ValueError there rather than returning inf.
    """
    phi, theta, _ = euler_rad
    p, q, r = rates_b_rad_s
    sp, cp, ct = math.sin(phi), math.cos(phi), math.cos(theta)
    if abs(ct) < 1e-9:
        raise ValueError("Euler rates are undefined at cos(theta) = 0 (gimbal lock)")
    tt = math.tan(theta)
    return (p + sp * tt * q + cp * tt * r, cp * q - sp * r, (sp * q + cp * r) / ct)


def so3_exp(w: Vec3) -> Mat3:
    """exp(S(w)) by Rodrigues' formula (a rotation of angle ||w|| about w)."""
    th = norm(w)
    if th < 1e-8:
        # second-order series: I + S + S^2/2
        S = skew(w)
        S2 = mat_mul(S, S)
        return tuple(  # type: ignore[return-value]
            tuple((1.0 if i == j else 0.0) + S[i][j] + 0.5 * S2[i][j] for j in range(3)) for i in range(3)
        )
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / (th * th)
    S = skew(w)
    S2 = mat_mul(S, S)
    return tuple(  # type: ignore[return-value]
        tuple((1.0 if i == j else 0.0) + a * S[i][j] + b * S2[i][j] for j in range(3)) for i in range(3)
    )


def angle_between(a: Vec3, b: Vec3) -> float:
    """Angle between two vectors in [0, pi] (atan2 form, accurate near 0 and pi)."""
    return math.atan2(norm(cross(a, b)), dot(a, b))


def wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------------
# quaternions (w, x, y, z), body to world
# --------------------------------------------------------------------------------------------------
@jitable
def qmul(a: Quat, b: Quat) -> Quat:
    """The Hamilton product a b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@jitable
def unit_quat(q: Quat) -> Quat:
    """q / |q| (no check: a zero quaternion gives NaN or raises ZeroDivisionError in CPython)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def R_from_quat_wxyz(q_wxyz: Quat) -> Mat3:
    """Rotation matrix of a quaternion (normalised first; a zero quaternion raises ValueError)."""
    w, x, y, z = q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"invalid quaternion {q_wxyz!r}")
    return R_from_unit_quat_wxyz((w / n, x / n, y / n, z / n))


@jitable
def R_from_unit_quat_wxyz(q_wxyz: Quat) -> Mat3:
    """Rotation matrix of a unit quaternion, as it is (no normalisation: the caller's quaternion is unit)."""
    w, x, y, z = q_wxyz
    return (
        (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)),
        (2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)),
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)),
    )


def quat_wxyz_from_R(R: Mat3) -> Quat:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method, stable for all angles)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-300))
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 1e-300))
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-300))
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
    sgn = 1.0 if q[0] >= 0.0 else -1.0
    return (sgn * q[0] / n, sgn * q[1] / n, sgn * q[2] / n, sgn * q[3] / n)


# --------------------------------------------------------------------------------------------------
# frame changes at the MAVLink edge (docs/conventions.md)
# --------------------------------------------------------------------------------------------------
def flu_to_frd(v: Vec3) -> Vec3:
    """Body FLU -> body FRD: (x, y, z) -> (x, -y, -z). E.g. body rates (p, q, r)_FLU -> (p, -q, -r)_FRD."""
    return (v[0], -v[1], -v[2])


def frd_to_flu(v: Vec3) -> Vec3:
    """Body FRD -> body FLU: (x, y, z) -> (x, -y, -z) (the map is its own inverse)."""
    return (v[0], -v[1], -v[2])


def enu_to_ned(v: Vec3) -> Vec3:
    """World ENU -> world NED: (x, y, z) -> (y, x, -z)."""
    return (v[1], v[0], -v[2])


def ned_to_enu(v: Vec3) -> Vec3:
    """World NED -> world ENU: (x, y, z) -> (y, x, -z) (its own inverse)."""
    return (v[1], v[0], -v[2])


def R_ned_frd_from_R_enu_flu(R_wb: Mat3) -> Mat3:
    """R_NED<-FRD = P_ENU->NED  R_ENU<-FLU  P_FRD->FLU, with P_ENU->NED = [[0,1,0],[1,0,0],[0,0,-1]] and
    P_FRD->FLU = diag(1, -1, -1). Its own inverse (the same permutation: both maps are involutions)."""
    (a, b, c), (d, e, f), (g, h, i) = R_wb
    # rows swapped (0 <-> 1) and row 2 negated, then columns 1 and 2 negated
    return ((d, -e, -f), (a, -b, -c), (-g, h, i))
