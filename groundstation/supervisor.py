"""Safety supervisor: the state machine every snapshot shows, and its failsafes (docs/runtime.md).

States: disconnected -> connected -> ready (fresh mocap, live link, preflight ok) -> armed ->
flying -> landing -> landed (-> ready after the disarm).

``Supervisor.update(inputs)`` is called once per tick by the control loop with what the loop
knows (link, mocap age, estimate, faults); it returns a ``Decision``: the ``ControlMode`` to command
with and edge-triggered ``Action``s (land here, hold at a point, disarm, ...) that the loop applies.
Operator requests (arm, takeoff, land, disarm) go through ``request_*`` methods that return a
refusal reason (``None`` when allowed). The supervisor has no I/O and no clock of its own: all
times come in ``inputs.t_s`` (seconds on the loop clock).

Failsafes (each with its reason recorded in the view and as an event):

* mocap lost > ``mocap_timeout_s`` (100 ms): ``BLIND``, level the attitude open loop for ``mocap_hold_s``,
  then descend at ``blind_descent_m_s`` and disarm after the predicted touchdown; if mocap returns,
  land closed-loop from there;
* link lost: shown; commands keep being computed fresh each tick (never replayed); on return, hold here;
* geofence breach: hold (or land) at the nearest point inside the fence;
* NaN / controller error / tilt > max: closed-loop landing; if faults persist, blind descent.
* the vehicle reports disarmed while armed here: believed only when confirmed (``_vehicle_disarmed``: at least
  ``DISARM_CONFIRM_HEARTBEATS`` of the pinned autopilot's heartbeats saying disarmed, none saying armed between,
  over ``DISARM_CONFIRM_S``); then on the ground (armed, landed, or in the air by state but down and still on the
  mocap) it is taken as a disarm; in the air, where the mocap contradicts it, the answer is a closed-loop landing,
  never the throttle low of a disarmed vehicle (one forged heartbeat dropped a hovering vehicle, issue 16).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

from controllers._fastinit import fast_init
from controllers.geometry import mat_mul, mat_T_vec, so3_exp
from controllers.trajectory import Geofence
from controllers.types import Mat3, Vec3
from groundstation.settings import GeofenceAction, SafetySettings
from groundstation.snapshot import Event, EventLevel, Failsafe, SupervisorState, SupervisorView

_ARM_GRACE_S = 3.0  # vehicle may report 'disarmed' for this long after an accepted arm (heartbeat lag)
DISARM_CONFIRM_HEARTBEATS = 3  # heartbeats saying disarmed (none saying armed between) before it is believed
DISARM_CONFIRM_S = 2.0  # ... reported for at least this long (ArduCopter: 1 Hz heartbeats, so 3 take >= 2 s)
_DISARM_WARN_S = 10.0  # at most one "not believed" warning this often
_FAULT_PERSIST_S = 0.5  # controller faults persisting this long during a landing: go blind
_GROUNDED_HOLD_S = 1.0  # 'flying' but down and still this long: reported as grounded
_GROUNDED_HEIGHT_M = 0.03  # "down" for it: CoM within this of its height at arming, m (tighter than the touchdown
# band: a vehicle hovering a few cm up in ground effect, e.g. after a bounce, is not on the ground)
_STILL_M_S = 0.15  # "still": CoM speed below this, m/s
_HANGING_WARN_S = 3.0  # landing but holding still on its reference this long: warned (see _check_hanging)
_HANGING_VZ_M_S = 0.03  # "holding": vertical speed below this, m/s (a slow landing, 0.1 m/s, descends faster)
BLIND_MARGIN_S = 2.0  # blind landing: from the predicted contact to the disarm, s (BlindLander presses down in it)
_FORCE_AFTER_LANDED_S = 0.0  # landed this long before a forced disarm, s ('landed' already needs the thrust
# below touchdown_thrust_ratio of hover for touchdown_hold_s after the spool-down ramp; GROUND commands 0 since)
_HOVER_TAU_S = 2.0  # time constant of the hover-thrust average learned while flying, s
# landing at the take-off height, a hover thrust learned: the reference this far below the CoM (with the vehicle
# near its height at arming and not moving vertically) is a first contact: the spool-down starts. The landing
# decision then needs the thrust below touchdown_thrust_ratio of hover for touchdown_hold_s as well, which only a
# support survives; so the reference need not first run touchdown_height_m (0.12 m) below the CoM (~1 s more), m
_PRESSED_M = 0.03
_CAP_RELEASE_M_S = 0.3  # ... the spool-down is released when the vehicle sinks faster than this: not on the ground
_S = SupervisorState
_ARMED_STATES = frozenset((_S.ARMED, _S.FLYING, _S.LANDING, _S.LANDED))


class ControlMode(StrEnum):
    OFF = "off"  # not armed: nothing is commanded (RC released)
    GROUND = "ground"  # armed on the ground: throttle held low, zero rates
    TRACK = "track"  # closed loop on the reference
    BLIND = "blind"  # mocap lost: open-loop level hold, then descent (see BlindLander)


class ActionKind(StrEnum):
    LAND_HERE = "land_here"  # replace the reference by a landing from the current position
    HOLD_HERE = "hold_here"  # replace the reference by a hold at the current position
    HOLD_AT = "hold_at"  # hold at ``point_m``
    LAND_AT = "land_at"  # land below ``point_m`` (after moving there)
    START_BLIND = "start_blind"  # begin the open-loop hold + descent
    DISARM = "disarm"


@fast_init
@dataclass(frozen=True, slots=True)
class Action:
    kind: ActionKind
    reason: str
    point_m: Vec3 | None = None


@fast_init
@dataclass(frozen=True, slots=True)
class SupervisorInputs:
    t_s: float  # loop clock, s
    link_connected: bool
    vehicle_armed: bool  # as the vehicle reports it
    mocap_age_s: float  # loop clock - arrival of the latest tracked vehicle pose, s (inf: never)
    preflight_problems: tuple[str, ...] = ()
    com_p_m: Vec3 | None = None  # estimated CoM, world ENU
    com_v_m_s: Vec3 | None = None
    tilt_rad: float = 0.0  # angle between thrust axis and world z (NaN: unknown)
    fault: str = ""  # non-empty: NaN or exception in this tick (description)
    ref_below_m: float = math.nan  # CoM z minus the previous tick's reference z, m (> 0: pulled down; NaN: none)
    thrust_acc_m_s2: float = math.nan  # previous tick's commanded collective thrust / mass [5.1.1], m/s^2 (NaN: none)
    disarmed_reports: int = 0  # the autopilot's heartbeats saying disarmed since its last saying armed (the link's)
    disarmed_for_s: float = 0.0  # since the first of those heartbeats, s (the link's: it sees every heartbeat)


@fast_init
@dataclass(frozen=True, slots=True)
class Decision:
    mode: ControlMode
    actions: tuple[Action, ...] = ()
    events: tuple[Event, ...] = ()


class Supervisor:
    """The state machine (memory: state, failsafe latch, timers)."""

    def __init__(self, safety: SafetySettings, no_heartbeat_reason: str = "no vehicle heartbeat") -> None:
        """``no_heartbeat_reason``: the 'disconnected' reason (the loop names the vehicle and its address)."""
        self._cfg = safety
        self._no_heartbeat = no_heartbeat_reason
        self._fence = Geofence(safety.fence_lower_m, safety.fence_upper_m)
        # the box with the margin, precomputed (``Geofence.contains(p, margin)``: lower - margin <= p <= upper + margin)
        m = safety.fence_margin_m
        self._outer_lo_m: Vec3 = (self._fence.lower_m[0] - m, self._fence.lower_m[1] - m, self._fence.lower_m[2] - m)
        self._outer_hi_m: Vec3 = (self._fence.upper_m[0] + m, self._fence.upper_m[1] + m, self._fence.upper_m[2] + m)
        self._quiet: dict[ControlMode, Decision] = {}  # the action- and event-free Decision per mode (frozen: shared)
        self._view = SupervisorView(reason=no_heartbeat_reason)
        self._mode = ControlMode.OFF
        self._t = 0.0
        self._armed_at_s = -math.inf
        self._z_ground_m = safety.ground_z_m  # CoM height at arming (on the ground)
        self._down_since_s: float | None = None
        self._contact_t0_s: float | None = None  # landing: ground contact at the take-off height since (spool-down)
        self._hanging_since_s: float | None = None  # landing, still on its reference in the air, since (None: not)
        self._hanging_warned = False
        # the commanded thrust per unit mass while flying, low-passed (its hover value: what holds the vehicle up,
        # with what the integral learned), m/s^2; NaN until flown; frozen outside 'flying' (see _supported)
        self._hover_acc_m_s2 = math.nan
        self._t_hover_s = math.nan
        self._grounded_since_s: float | None = None  # 'flying', down and still since (None: not)
        self._fault_since_s: float | None = None
        self._blind_end_s = math.inf
        self._blind_contact_s = math.inf  # predicted contact, from the start of the blind landing (s)
        self._fence_latched = False
        self._pending: list[Action] = []
        self._events: list[Event] = []
        self._last: SupervisorInputs | None = None
        self._disarmed_since_s: float | None = None  # armed here, the vehicle saying disarmed since (None: not)
        self._disarm_warned_s = -math.inf  # the last "not believed" warning (at most one per _DISARM_WARN_S)

    # ------------------------------------------------------------------ views
    @property
    def view(self) -> SupervisorView:
        return self._view

    @property
    def state(self) -> SupervisorState:
        return self._view.state

    @property
    def mode(self) -> ControlMode:
        return self._mode

    @property
    def blind_contact_after_s(self) -> float:
        """The blind landing's predicted contact, s after its start (its hold and descent to the lower of the
        take-off height and the floor); ``BlindLander`` lowers its thrust from there. inf before one started."""
        return self._blind_contact_s

    @property
    def ground_z_m(self) -> float:
        """Height of the CoM when the vehicle was armed (its height standing on the ground), m."""
        return self._z_ground_m

    # ------------------------------------------------------------------ operator requests
    def request_arm(self) -> str | None:
        if self.state is not _S.READY:
            return f"cannot arm in state '{self.state}': {self._view.reason}"
        return None

    def on_armed(self, t_s: float, com_p_m: Vec3 | None) -> None:
        """The vehicle accepted the arm command."""
        self._armed_at_s = t_s
        if com_p_m is not None:
            self._z_ground_m = com_p_m[2]
        self._hover_acc_m_s2 = self._t_hover_s = math.nan
        self._disarmed_since_s, self._disarm_warned_s = None, -math.inf
        self._set(_S.ARMED, "armed, throttle held low", t_s)
        self._mode = ControlMode.GROUND

    def request_takeoff(self) -> str | None:
        if self.state is not _S.ARMED:
            return f"take-off needs state 'armed', now '{self.state}'"
        if self._view.failsafe is not Failsafe.NONE:
            return f"failsafe active: {self._view.failsafe_reason}"
        return None

    def on_takeoff(self, t_s: float) -> None:
        self._set(_S.FLYING, "taking off", t_s)
        self._mode = ControlMode.TRACK

    def set_activity(self, reason: str, t_s: float) -> None:
        """While flying, the reason says what the vehicle does ("flying thesis_sequence (150.0 s, then holds)",
        "hovering at 2.00 m"): the status line and the refusals said "taking off" for the whole flight. Only the
        reason changes (no event, no state change); ignored in any other state."""
        if self._view.state is _S.FLYING and not self._view.grounded:
            self._set(_S.FLYING, reason, t_s)

    def request_trajectory(self) -> str | None:
        if self.state is not _S.FLYING:
            return f"trajectories need state 'flying', now '{self.state}'"
        if self._view.failsafe not in (Failsafe.NONE, Failsafe.GEOFENCE):
            return f"failsafe active: {self._view.failsafe_reason}"
        return None

    def request_land(self) -> str | None:
        if self.state in (_S.FLYING,):
            return None
        if self.state is _S.LANDING:
            return "already landing"
        return f"nothing to land in state '{self.state}'"

    def on_land(self, t_s: float, reason: str = "landing (operator)") -> None:
        self._set(_S.LANDING, reason, t_s)
        self._mode = ControlMode.TRACK
        self._hanging_since_s, self._hanging_warned = None, False

    def request_disarm(self, force: bool) -> str | None:
        if force:
            return None
        if self.state in (_S.FLYING, _S.LANDING):
            return f"refusing to disarm in the air (state '{self.state}'): land first, or force"
        if self.state not in (_S.ARMED, _S.LANDED):
            return f"not armed (state '{self.state}')"
        return None

    def on_disarmed(self, t_s: float, reason: str = "disarmed") -> None:
        self._mode = ControlMode.OFF
        self._armed_at_s = -math.inf
        self._disarmed_since_s, self._disarm_warned_s = None, -math.inf
        self._view = replace(self._view, failsafe=Failsafe.NONE, failsafe_reason="")
        self._set(_S.CONNECTED, reason, t_s)  # the next update settles connected/ready

    def ground_contact_confirmed(self) -> str | None:
        """None when the mocap confirms the vehicle stands on the ground with its thrust spooled down, so that a
        forced disarm is safe: 'landed' by the touchdown detector (not a blind landing's prediction), for
        ``_FORCE_AFTER_LANDED_S`` (thrust commanded 0 since), fresh mocap, CoM within ``touchdown_height_m`` of its
        height at arming (or below), still. Else why not (the caller then asks the autopilot to land itself)."""
        v, inp = self._view, self._last
        if v.state is not _S.LANDED or self._mode is not ControlMode.GROUND:
            return f"state '{v.state}', not landed"
        if v.reason.startswith("blind"):
            return "blind landing: the touchdown is predicted, not seen"
        if inp is None or not inp.mocap_age_s <= self._cfg.mocap_timeout_s or inp.com_p_m is None \
                or inp.com_v_m_s is None:
            return "no fresh mocap to confirm the vehicle is on the ground"
        if inp.t_s - v.entered_t_s < _FORCE_AFTER_LANDED_S:
            return f"landed {inp.t_s - v.entered_t_s:.2f} s ago: motors still spooling down"
        h = inp.com_p_m[2] - self._z_ground_m
        if h > self._cfg.touchdown_height_m:
            return f"CoM {h:+.2f} m above its height at arming"
        w = inp.com_v_m_s
        speed = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if not speed < _STILL_M_S:
            return f"moving at {speed:.2f} m/s"
        return None

    def note_disarm_pending(self, t_s: float, why: str) -> None:
        """Landed, but the autopilot has not disarmed yet: shown in the state's reason."""
        if self._view.state is _S.LANDED:
            self._set(_S.LANDED, f"landed, waiting for autopilot disarm ({why})", t_s)

    def request_shutdown(self, t_s: float) -> tuple[Action, ...]:
        """Ctrl-C / lifespan end: land a flying vehicle, disarm one on the ground."""
        if self.state is _S.FLYING:
            self._failsafe(Failsafe.OPERATOR, "shutdown requested: landing before exit")
            self.on_land(t_s, "landing for shutdown")
            return (Action(ActionKind.LAND_HERE, "shutdown"),)
        if self.state in (_S.ARMED, _S.LANDED):
            return (Action(ActionKind.DISARM, "shutdown"),)
        return ()

    # ------------------------------------------------------------------ per tick
    def update(self, inp: SupervisorInputs) -> Decision:
        self._t = inp.t_s
        self._last = inp
        cfg = self._cfg
        mocap_fresh = inp.mocap_age_s <= cfg.mocap_timeout_s
        st = self._view.state

        if st not in _ARMED_STATES:
            self._mode = ControlMode.OFF
            if not inp.link_connected:
                self._set(_S.DISCONNECTED, self._no_heartbeat, inp.t_s)
            elif not mocap_fresh:
                age = "never" if math.isinf(inp.mocap_age_s) else f"{inp.mocap_age_s * 1e3:.0f} ms old"
                self._set(_S.CONNECTED, f"mocap not fresh ({age})", inp.t_s)
            elif inp.preflight_problems:
                self._set(_S.CONNECTED, "preflight: " + "; ".join(inp.preflight_problems), inp.t_s)
            else:
                self._set(_S.READY, "ready to arm", inp.t_s)
            v = self._view
            if v.preflight_problems != inp.preflight_problems or v.preflight_ok == bool(inp.preflight_problems):
                self._view = replace(v, preflight_ok=not inp.preflight_problems,
                                     preflight_problems=inp.preflight_problems)
            return self._decision()

        # The vehicle disarmed itself (or confirmed our disarm): believed once confirmed, and on the ground only.
        if inp.link_connected and not inp.vehicle_armed and inp.t_s - self._armed_at_s > _ARM_GRACE_S:
            if self._vehicle_disarmed(inp, st, mocap_fresh):
                return self._decision()
        elif self._disarmed_since_s is not None and inp.vehicle_armed:
            self._disarmed_since_s = None

        self._check_link(inp)  # a no-op while the link is up and no link failsafe is set
        if self._mode is ControlMode.BLIND:
            self._blind_step(inp, mocap_fresh)
            return self._decision()
        if not mocap_fresh and st in (_S.FLYING, _S.LANDING):
            self._start_blind(inp)
            return self._decision()
        if not mocap_fresh and st in (_S.ARMED, _S.LANDED):
            if self._view.failsafe is not Failsafe.MOCAP_LOST:
                self._failsafe(Failsafe.MOCAP_LOST, "mocap lost on the ground: disarming")
                self._act(ActionKind.DISARM, "mocap lost on the ground")
            return self._decision()

        fault = inp.fault
        if not fault and st in (_S.FLYING, _S.LANDING) and math.isfinite(inp.tilt_rad) \
                and inp.tilt_rad > cfg.max_tilt_rad:
            fault = f"tilt {math.degrees(inp.tilt_rad):.0f} deg > max {math.degrees(cfg.max_tilt_rad):.0f} deg"
        if fault:
            self._on_fault(inp, fault)
            return self._decision()
        self._fault_since_s = None

        if st is _S.FLYING:
            self._learn_hover(inp)
            self._check_fence(inp)
            self._check_grounded(inp)
        if st is _S.LANDING:
            self._check_touchdown(inp)
        return self._decision()

    # ------------------------------------------------------------------ internals
    def _vehicle_disarmed(self, inp: SupervisorInputs, st: SupervisorState, mocap_fresh: bool) -> bool:
        """The vehicle says disarmed while armed here. True when taken as a disarm, or when it starts a landing (the
        caller returns); else the tick goes on. See the module doc: confirmed reports only, a disarm on the ground
        only."""
        if self._disarmed_since_s is None:
            self._disarmed_since_s = inp.t_s
        # both counted by the link, which sees every heartbeat: a genuine 'armed' one between resets them, even when
        # forged ones follow it before the next tick (a tick sees only the last)
        since = inp.disarmed_for_s
        confirmed = inp.disarmed_reports >= DISARM_CONFIRM_HEARTBEATS and since >= DISARM_CONFIRM_S
        airborne = st in (_S.FLYING, _S.LANDING)
        p, v = inp.com_p_m, inp.com_v_m_s
        down = (mocap_fresh and p is not None and v is not None
                and p[2] - self._z_ground_m < self._cfg.touchdown_height_m
                and math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < _STILL_M_S)
        if confirmed and (not airborne or down):
            self._event(EventLevel.WARNING if airborne else EventLevel.INFO,
                        f"vehicle reports disarmed (was '{st}'; {inp.disarmed_reports} heartbeats over {since:.1f} s"
                        f"{', down and still' if airborne else ''})")
            self.on_disarmed(inp.t_s, "vehicle disarmed")
            return True
        if not airborne:
            return False  # on the ground, throttle held low: wait for the confirmation
        if inp.t_s - self._disarm_warned_s >= _DISARM_WARN_S:  # (a forger's stream: not an event per heartbeat)
            self._disarm_warned_s = inp.t_s
            self._event(EventLevel.WARNING, f"vehicle reports disarmed while '{st}': not believed until "
                        f"{DISARM_CONFIRM_HEARTBEATS} heartbeats over {DISARM_CONFIRM_S:g} s say so; flying on")
        if confirmed and st is _S.FLYING:  # (landing already: it goes on, and ends on the ground)
            self._failsafe(Failsafe.VEHICLE_STATE, f"vehicle reports disarmed in the air ({inp.disarmed_reports} "
                           f"heartbeats over {since:.1f} s; the mocap shows it flying): landing")
            self.on_land(inp.t_s, "vehicle reports disarmed in the air: landing")
            self._act(ActionKind.LAND_HERE, "vehicle reports disarmed in the air")
            return True
        return False

    def _check_link(self, inp: SupervisorInputs) -> None:
        lost = self._view.failsafe is Failsafe.LINK_LOST
        if not inp.link_connected and not lost and self._view.failsafe is Failsafe.NONE:
            self._failsafe(Failsafe.LINK_LOST, "vehicle heartbeat lost: commands continue, vehicle failsafes apply")
        elif inp.link_connected and lost:
            self._clear_failsafe("link back")
            if self.state is _S.FLYING:
                self._act(ActionKind.HOLD_HERE, "link back: holding at the current position")

    def _check_fence(self, inp: SupervisorInputs) -> None:
        if inp.com_p_m is None:
            return
        p = inp.com_p_m
        lo, hi = self._outer_lo_m, self._outer_hi_m
        inside = lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and lo[2] <= p[2] <= hi[2]
        if inside:
            if self._fence_latched and self._fence.contains(inp.com_p_m):
                self._fence_latched = False
                if self._view.failsafe is Failsafe.GEOFENCE:
                    self._clear_failsafe("back inside the geofence")
            return
        if self._fence_latched:
            return
        self._fence_latched = True
        target = self._fence.clamp(p)
        self._failsafe(Failsafe.GEOFENCE, f"CoM ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m outside the geofence")
        if self._cfg.geofence_action is GeofenceAction.LAND:
            self.on_land(inp.t_s, "geofence breach: landing")
            self._act(ActionKind.LAND_AT, "geofence breach", target)
        else:
            self._act(ActionKind.HOLD_AT, "geofence breach: holding at the fence", target)

    def _on_fault(self, inp: SupervisorInputs, fault: str) -> None:
        st = self.state
        if self._fault_since_s is None:
            self._fault_since_s = inp.t_s
        if st is _S.FLYING:
            self._failsafe(Failsafe.CONTROLLER_ERROR, fault)
            self.on_land(inp.t_s, f"controller fault: landing ({fault})")
            self._act(ActionKind.LAND_HERE, fault)
        elif st is _S.LANDING:
            if self._view.failsafe is Failsafe.NONE:
                self._failsafe(Failsafe.CONTROLLER_ERROR, fault)
            if inp.t_s - self._fault_since_s >= _FAULT_PERSIST_S:
                self._start_blind(inp, f"controller faults persist ({fault}): blind descent")
        elif st in (_S.ARMED, _S.LANDED):
            if self._view.failsafe is not Failsafe.CONTROLLER_ERROR:
                self._failsafe(Failsafe.CONTROLLER_ERROR, fault)
                self._act(ActionKind.DISARM, f"fault on the ground: {fault}")

    def _start_blind(self, inp: SupervisorInputs, reason: str = "") -> None:
        age = inp.mocap_age_s
        why = reason or (f"mocap lost ({'never seen' if math.isinf(age) else f'{age * 1e3:.0f} ms'} "
                         f"> {self._cfg.mocap_timeout_s * 1e3:.0f} ms): level hold, then descent")
        self._failsafe(Failsafe.MOCAP_LOST if not reason else Failsafe.CONTROLLER_ERROR, why)
        self._set(_S.LANDING, why, inp.t_s)
        self._mode = ControlMode.BLIND
        height = 2.0
        if inp.com_p_m is not None:
            # above the lower of the take-off height and the floor: after a take-off from a table, flying beside it
            # at the table's height, the descent to the floor must not be predicted over at once (a disarm in the
            # air); on the floor this over-counts the CoM's height at rest (~0.1 m), a longer descent: the safe side
            height = max(0.0, inp.com_p_m[2] - min(self._z_ground_m, self._cfg.ground_z_m))
        # Predicted touchdown: hold, then descent at blind speed (the contact, ``blind_contact_after_s``), plus a
        # margin in which the lander lowers its thrust to press the vehicle down (s)
        self._blind_contact_s = self._cfg.mocap_hold_s + height / self._cfg.blind_descent_m_s
        self._blind_end_s = inp.t_s + self._blind_contact_s + BLIND_MARGIN_S
        self._act(ActionKind.START_BLIND, why)

    def _blind_step(self, inp: SupervisorInputs, mocap_fresh: bool) -> None:
        if mocap_fresh and not inp.fault and inp.com_p_m is not None:
            self._mode = ControlMode.TRACK
            self._event(EventLevel.WARNING, "mocap back during blind descent: closed-loop landing from here")
            self._act(ActionKind.LAND_HERE, "mocap back")
            self._down_since_s = None
            return
        if inp.t_s >= self._blind_end_s:
            self._mode = ControlMode.GROUND
            self._set(_S.LANDED, "blind descent finished (predicted touchdown)", inp.t_s)
            self._act(ActionKind.DISARM, "blind landing complete")

    def _learn_hover(self, inp: SupervisorInputs) -> None:
        """Low-pass the commanded thrust per unit mass while flying clear of the ground and near the reference
        (time constant ``_HOVER_TAU_S``): the hover thrust, with the thrust-model error and the battery sag the
        integral learned [5.1.1]. Not learned on the ground or while pressed onto something (reference well
        below), so a vehicle resting on a table does not teach it a low value."""
        a, p, band = inp.thrust_acc_m_s2, inp.com_p_m, self._cfg.touchdown_height_m
        if not (0.0 < a < math.inf and p is not None and p[2] - self._z_ground_m > band
                and not inp.ref_below_m > band):  # NaN thrust: not learned; NaN reference (none): learned
            return
        h, t0 = self._hover_acc_m_s2, self._t_hover_s
        if not math.isfinite(h):
            self._hover_acc_m_s2, self._t_hover_s = a, inp.t_s
            return
        dt = inp.t_s - t0
        k = dt / (_HOVER_TAU_S + dt) if dt > 0.0 else 0.0
        self._hover_acc_m_s2, self._t_hover_s = h + k * (a - h), inp.t_s

    def _supported(self, inp: SupervisorInputs) -> bool:
        """Resting on something at any height (a table, a platform, the floor after mocap drift): still, its
        reference more than ``touchdown_height_m`` below it, and the commanded thrust below
        ``touchdown_thrust_ratio`` of the hover thrust learned in flight. In free air that thrust would
        accelerate it down at (1 - ratio) g or more, about 1.5 m/s^2, so it would not stay still (0.15 m/s
        within ~0.1 s); only a support holds it there. False until a hover thrust was learned."""
        v, h = inp.com_v_m_s, self._hover_acc_m_s2
        return (v is not None and h > 0.0 and inp.ref_below_m > self._cfg.touchdown_height_m
                and inp.thrust_acc_m_s2 < self._cfg.touchdown_thrust_ratio * h
                and math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < _STILL_M_S)

    def _check_grounded(self, inp: SupervisorInputs) -> None:
        """'flying' but standing on the ground (sank onto it, or never lifted off) or resting on something
        (``_supported``: a table): shown in the view (``grounded`` and the reason) and as an event, after
        ``_GROUNDED_HOLD_S``; cleared when it moves or rises. Only reported: the controller keeps flying the
        reference, and landing or disarming stays the operator's (or the task's) decision."""
        # down and still: CoM within 3 cm of its height at arming (or below it), slower than 0.15 m/s (3-D), and not
        # holding its reference there (within 3 cm of it: hovering at the take-off height beside the table it took
        # off from; unknown reference: not known to hold it)
        p, v = inp.com_p_m, inp.com_v_m_s
        on_ground = (p is not None and v is not None and p[2] - self._z_ground_m < _GROUNDED_HEIGHT_M
                     and math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) < _STILL_M_S
                     and not abs(inp.ref_below_m) < _GROUNDED_HEIGHT_M)
        if not (on_ground or inp.ref_below_m > self._cfg.touchdown_height_m and self._supported(inp)):
            self._grounded_since_s = None
            if self._view.grounded:
                self._view = replace(self._view, grounded=False)
                self._set(_S.FLYING, "flying (off the ground again)", inp.t_s)
                self._event(EventLevel.INFO, "off the ground again")
            return
        if self._grounded_since_s is None:
            self._grounded_since_s = inp.t_s
        if not self._view.grounded and inp.t_s - self._grounded_since_s >= _GROUNDED_HOLD_S:
            assert inp.com_p_m is not None
            h = inp.com_p_m[2] - self._z_ground_m
            where = "on the ground" if on_ground else "resting on a surface"
            why = (f"{where} while flying: CoM {h:+.2f} m from its height at arming, still for "
                   f"{_GROUNDED_HOLD_S:g} s (land or disarm)")
            self._view = replace(self._view, grounded=True)
            self._set(_S.FLYING, why, inp.t_s)
            self._event(EventLevel.WARNING, why)

    def _check_touchdown(self, inp: SupervisorInputs) -> None:
        """Landed after ``touchdown_hold_s`` either near the take-off height (CoM within ``touchdown_height_m``
        of it or below, vertical speed < 0.15 m/s, the reference more than ``touchdown_height_m`` below the CoM)
        or on a support at any height (``_supported``)."""
        if inp.com_p_m is None or inp.com_v_m_s is None:
            return
        # near the take-off height (or below it), not moving vertically, and its reference well below it: pressed
        # down, not following the reference (a vehicle slowing to a stop in the air at that height, beside the table
        # it took off from, has its reference at it)
        # and, once a hover thrust was learned, its commanded thrust below touchdown_thrust_ratio of it: in ground
        # effect and turbulence a vehicle can hover still ~10 cm up at near-hover thrust, and cutting the motors
        # there dropped it (1.2 m/s at impact in 2 of 8 seeded lab landings). From the first such contact the thrust
        # is capped by a ramp to zero (``thrust_cap_acc_m_s2``): on the ground the thrust falls below the ratio
        # within ~0.2 s; floating, the vehicle settles onto the ground as the cap falls.
        # Without a learned hover thrust (no thrust condition, no cap) the reference must be touchdown_height_m
        # below the CoM; with one, _PRESSED_M: the thrust condition and the spool-down prove the support.
        cfg, h = self._cfg, self._hover_acc_m_s2
        vz = inp.com_v_m_s[2]
        near = inp.com_p_m[2] - self._z_ground_m < cfg.touchdown_height_m
        pressed_m = _PRESSED_M if h > 0.0 else cfg.touchdown_height_m
        contact = near and abs(vz) < 0.15 and inp.ref_below_m > pressed_m
        if not near or vz < -_CAP_RELEASE_M_S:
            # rose away (or not down yet), or sinking under the cap (it was in the air: at the take-off height beside
            # the table it took off from): no cap, the controller catches it
            self._contact_t0_s = None
        elif contact and h > 0.0 and self._contact_t0_s is None:
            self._contact_t0_s = inp.t_s
            self._event(EventLevel.INFO, f"ground contact: thrust ramping down over {cfg.touchdown_spool_s:.1f} s")
        on_floor = contact and (not h > 0.0 or inp.thrust_acc_m_s2 < cfg.touchdown_thrust_ratio * h)  # NaN: unknown
        if on_floor or self._supported(inp):
            if self._down_since_s is None:
                self._down_since_s = inp.t_s
            elif inp.t_s - self._down_since_s >= cfg.touchdown_hold_s:
                self._down_since_s = None
                self._mode = ControlMode.GROUND
                h = inp.com_p_m[2] - self._z_ground_m
                why = "touched down" if on_floor else (
                    f"touched down on a surface {h:+.2f} m from the take-off height (still, commanded thrust "
                    f"{inp.thrust_acc_m_s2 / self._hover_acc_m_s2:.0%} of hover)")
                self._set(_S.LANDED, why, inp.t_s)
                if cfg.disarm_on_landed:
                    self._act(ActionKind.DISARM, "landed")
        else:
            self._down_since_s = None
            self._check_hanging(inp)

    @property
    def thrust_cap_acc_m_s2(self) -> float:
        """The most thrust per unit mass the loop may command now, m/s^2: ``inf`` but while landing after ground
        contact at the take-off height, where it falls linearly from the learned hover thrust to 0 over
        ``safety.touchdown_spool_s`` (then held at 0 until ``landed``)."""
        t0 = self._contact_t0_s
        if t0 is None or self._view.state is not _S.LANDING:
            return math.inf
        r = 1.0 - (self._t - t0) / self._cfg.touchdown_spool_s
        return self._hover_acc_m_s2 * r if r > 0.0 else 0.0

    def _check_hanging(self, inp: SupervisorInputs) -> None:
        """Landing, but holding still on its reference in the air (the reference at its lowest: the floor setting
        ``safety.ground_z_m`` above the real floor, after a take-off from a raised surface) for
        ``_HANGING_WARN_S``: one warning event a landing (the vehicle keeps holding there; the operator decides)."""
        v = inp.com_v_m_s
        if v is not None and abs(inp.ref_below_m) < _GROUNDED_HEIGHT_M and abs(v[2]) < _HANGING_VZ_M_S:
            if self._hanging_since_s is None:
                self._hanging_since_s = inp.t_s
            elif not self._hanging_warned and inp.t_s - self._hanging_since_s >= _HANGING_WARN_S:
                self._hanging_warned = True
                assert inp.com_p_m is not None
                self._event(EventLevel.WARNING, (
                    f"landing: holding still on its reference at z {inp.com_p_m[2]:.2f} m for {_HANGING_WARN_S:g} s, "
                    f"not touching down (floor setting safety.ground_z_m = {self._cfg.ground_z_m:g} m; land again "
                    "lower or disarm on the ground)"))
        else:
            self._hanging_since_s = None

    def _set(self, state: SupervisorState, reason: str, t_s: float) -> None:
        v = self._view
        if v.state is state and v.reason == reason:
            return
        if v.state is not state:
            self._event(EventLevel.INFO, f"{v.state} -> {state}: {reason}", t_s)
            self._contact_t0_s = None  # a spool-down belongs to one landing
            self._view = replace(v, state=state, reason=reason, entered_t_s=t_s, grounded=False)
            self._grounded_since_s = None
        else:
            self._view = replace(v, reason=reason)

    def _failsafe(self, kind: Failsafe, reason: str) -> None:
        self._view = replace(self._view, failsafe=kind, failsafe_reason=reason)
        self._event(EventLevel.ERROR if kind is not Failsafe.OPERATOR else EventLevel.WARNING,
                    f"failsafe {kind}: {reason}")

    def _clear_failsafe(self, reason: str) -> None:
        self._event(EventLevel.INFO, f"failsafe {self._view.failsafe} cleared: {reason}")
        self._view = replace(self._view, failsafe=Failsafe.NONE, failsafe_reason="")

    def _act(self, kind: ActionKind, reason: str, point_m: Vec3 | None = None) -> None:
        self._pending.append(Action(kind, reason, point_m))

    def _event(self, level: EventLevel, text: str, t_s: float | None = None) -> None:
        """``t_s``: when it happened (a command handler's time, later than the last tick's); default the tick's."""
        self._events.append(Event(self._t if t_s is None else max(self._t, t_s), level, text))

    def _decision(self) -> Decision:
        if not self._pending and not self._events:  # the usual tick: nothing happened
            d = self._quiet.get(self._mode)
            if d is None:
                d = self._quiet[self._mode] = Decision(self._mode)
            return d
        d = Decision(self._mode, tuple(self._pending), tuple(self._events))
        self._pending.clear()
        self._events.clear()
        return d

    def take_events(self) -> tuple[Event, ...]:
        """Events raised by request/on_* calls outside ``update`` (e.g. from a command handler)."""
        ev = tuple(self._events)
        self._events.clear()
        return ev


class BlindLander:
    """Open-loop attitude levelling and descent without mocap (ControlMode.BLIND).

    At the loss the last estimated attitude R is known. The lander commands body rates that level
    the thrust axis, omega = k (n x e3) (world) so that n-dot = omega x n = k (e3 - (n.e3) n),
    omega_b = R^T omega [2.0.4], and dead-reckons R with R <- R exp(S(omega_b) dt) assuming the
    vehicle's rate loop tracks. Thrust: hover thrust m g / n_z during ``hold_s``, then a descent
    entry at -a_d until the descent speed, then hover thrust (constant speed). ``g_m_s2`` is the hover
    thrust per unit mass: pass g - delta-hat_z so that what the integral action learned (a sagging
    battery, a wrong thrust model) still holds without mocap. From ``settle_after_s`` (the predicted contact,
    ``Supervisor.blind_contact_after_s``) the thrust falls linearly over ``settle_ramp_s`` to ``settle_fraction``
    of hover and stays there until the disarm: a vehicle standing on the ground at hover thrust floats (in ground
    effect it rose a few cm in the fake vehicle and was disarmed there); pressed down it stays put.
    """

    def __init__(self, R_wb: Mat3, mass_kg: float, g_m_s2: float, hold_s: float, descent_m_s: float,
                 k_level_1_s: float = 2.0, a_entry_m_s2: float = 1.0, settle_after_s: float = math.inf,
                 settle_ramp_s: float = 1.0, settle_fraction: float = 0.5) -> None:
        self._settle_s = settle_after_s
        self._settle_ramp_s = settle_ramp_s
        self._settle_fraction = settle_fraction
        self._R = R_wb
        self._m = mass_kg
        self._g = g_m_s2
        self._hold_s = hold_s
        self._vd = descent_m_s
        self._k = k_level_1_s
        self._ad = a_entry_m_s2
        self._t = 0.0

    def step(self, dt_s: float) -> tuple[Vec3, float]:
        """(body FLU rates rad/s, thrust N) for the next ``dt_s`` seconds."""
        R = self._R
        n = (R[0][2], R[1][2], R[2][2])
        w_world = (self._k * n[1], -self._k * n[0], 0.0)  # k (n x e3)
        w_b = mat_T_vec(R, w_world)
        self._R = mat_mul(R, so3_exp((w_b[0] * dt_s, w_b[1] * dt_s, w_b[2] * dt_s)))
        t_desc = self._t - self._hold_s
        acc = -self._ad if 0.0 <= t_desc < self._vd / self._ad else 0.0
        nz = max(n[2], 0.5)
        thrust = self._m * (self._g + acc) / nz
        t_settle = self._t - self._settle_s
        if t_settle > 0.0:  # past the predicted contact: press down
            f = min(1.0, t_settle / self._settle_ramp_s)
            thrust *= 1.0 - f * (1.0 - self._settle_fraction)
        self._t += dt_s
        return w_b, thrust

    @property
    def level_error_rad(self) -> float:
        R = self._R
        return math.acos(max(-1.0, min(1.0, R[2][2])))

