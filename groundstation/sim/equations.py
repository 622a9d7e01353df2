"""The physics tick's and the mocap frame's equations, each written once as a plain function (``controllers.jit``).

``QuadArmPhysics._tick`` (Python) calls them as they are; the compiled kernels (``physics_jit``'s free-flight loop,
``mocap_jit``'s datagram) compile the same functions into themselves (``jitable``: registered with numba where it is
installed). ``tests/test_sim_equations.py`` runs each one compiled and in CPython on the same inputs (bit for bit,
NaN and signed zeros included). The battery, thrust-curve and drag equations live in ``disturbances`` beside the
classes that own their memory, the quaternion product and normalisation (``qmul``, ``unit_quat``) in
``controllers.geometry``; they are ``jitable`` the same way.

min/max are written out as CPython evaluates ``max(a, b)`` (``b if b > a else a``; ``min``: ``b if b < a else a``) so
that NaN and -0.0 come out the same both ways (numba's own min/max differ there).
"""

from __future__ import annotations

from controllers.geometry import qmul
from controllers.jit import jitable
from groundstation.sim.interface import Quat, Vec3

NO_TABLE = (0.0, 0.0, -float("inf"), -float("inf"), 0.0)
"""``contact_possible``'s table box where there is no table (no position is within a half-extent of -inf)."""


@jitable
def tick_schedule(tick_index: int, next_tick_step: int, steps_num: int, steps_den: int, dt_s: float) -> tuple[int,
                                                                                                                 float]:
    """The onboard tick ``tick_index`` on the exact grid of ``steps_num / steps_den`` physics steps per tick: (the
    step of the next tick, this tick's period in s) = (ceil((k + 1) num / den), (that - this tick's step) dt)."""
    nxt = -((-(tick_index + 1) * steps_num) // steps_den)
    return nxt, (nxt - next_tick_step) * dt_s


@jitable
def contact_possible(px: float, py: float, z: float, vx: float, vy: float, vz: float, reach_m: float,
                     table_box: tuple[float, float, float, float, float]) -> bool:
    """May any vehicle part touch the ground or the table within the next tick (with margin)? Every vehicle geom is
    within ``reach_m`` of the CoM; the table counts only when the vehicle is over or beside it. ``table_box``: its
    centre x, y, half-extents grown by the reach + 5 cm, top height (``NO_TABLE``: none); m, m/s, world ENU."""
    top = 0.0
    if abs(px - table_box[0]) <= table_box[2] + 0.01 * abs(vx) and \
            abs(py - table_box[1]) <= table_box[3] + 0.01 * abs(vy):
        top = table_box[4]
    return z - reach_m - 0.05 - 0.01 * abs(vz) <= top


@jitable
def cos_tilt(qx: float, qy: float) -> float:
    """R33 of a unit quaternion (w, x, y, z): cos(roll) cos(pitch), the body z axis against the world's."""
    return 1.0 - 2.0 * (qx * qx + qy * qy)


@jitable
def servo_slew(target_rad: float, command_rad: float, speed_rad_s: float, dt: float) -> float:
    """The arm servo's target moved towards the command by at most ``speed_rad_s dt``."""
    err = command_rad - target_rad
    lim = speed_rad_s * dt
    return target_rad + (lim if err > lim else (-lim if err < -lim else err))


@jitable
def crash_step(crashed: bool, timer_s: float, was_touching: bool, last_speed_m_s: float, flying: bool,
               touching: bool, cos_lean: float, att_error_rad: float, speed_m_s: float, dt: float, cos_lim: float,
               lim_rad: float, time_s: float, impact_m_s: float) -> tuple[bool, float]:
    """One step of the crash check (``physics.CrashCheck``): (crashed, timer_s) after it.

    ArduCopter's crash_check.cpp: flying (armed, throttle up), not touching, lean above the limit (cos_lean below
    ``cos_lim``) and attitude error above ``lim_rad``, continuously for ``time_s``. Plus what the real vehicle would
    not survive: touching down faster than ``impact_m_s`` (this step's or the last step's speed), lying on its back.
    Latched: a crashed state stays crashed (and its timer as it was).
    """
    if crashed:
        return True, timer_s
    peak = last_speed_m_s if last_speed_m_s > speed_m_s else speed_m_s  # CPython's max(speed, last)
    if touching and not was_touching and peak > impact_m_s:
        crashed = True
    if touching and cos_lean < 0.0:
        crashed = True
    if flying and not touching and cos_lean < cos_lim and att_error_rad > lim_rad:
        timer_s += dt
        if timer_s >= time_s - 1e-9:
            crashed = True
    else:
        timer_s = 0.0
    return crashed, timer_s


@jitable
def rotate(q: Quat, v: Vec3) -> Vec3:
    """R(q) v for a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


@jitable
def rigid_body_pose(p: Vec3, q: Quat, origin_body_m: Vec3, axes_q_wxyz: Quat) -> tuple[Vec3, Quat]:
    """The mocap rigid body's pose from the vehicle's (CoM ``p``, body FLU -> world ``q``): its origin at
    ``origin_body_m`` in the body frame, its axes ``axes_q_wxyz`` relative to the body's."""
    r = rotate(q, origin_body_m)
    return (p[0] + r[0], p[1] + r[1], p[2] + r[2]), qmul(q, axes_q_wxyz)

