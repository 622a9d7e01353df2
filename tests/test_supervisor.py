"""Safety supervisor: states, refusals and every failsafe, driven tick by tick with explicit inputs."""

from __future__ import annotations

import math

import pytest

from controllers.geometry import R_from_euler_zyx
from groundstation.settings import GeofenceAction, SafetySettings
from groundstation.snapshot import Failsafe, SupervisorState
from groundstation.supervisor import ActionKind, BlindLander, ControlMode, Decision, Supervisor, SupervisorInputs

S = SupervisorState
DT = 0.02


def inputs(t: float, **kw: object) -> SupervisorInputs:
    base: dict[str, object] = dict(t_s=t, link_connected=True, vehicle_armed=False, mocap_age_s=0.01,
                                   com_p_m=(0.0, 0.0, 0.1), com_v_m_s=(0.0, 0.0, 0.0), tilt_rad=0.0)
    base.update(kw)
    return SupervisorInputs(**base)  # type: ignore[arg-type]


def flying(sup: Supervisor, t: float = 0.0) -> float:
    sup.update(inputs(t))
    assert sup.state is S.READY
    assert sup.request_arm() is None
    sup.on_armed(t, (0.0, 0.0, 0.1))
    assert sup.request_takeoff() is None
    sup.on_takeoff(t)
    d = sup.update(inputs(t + DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.state is S.FLYING and d.mode is ControlMode.TRACK
    return t + DT


def test_ground_states_and_arming_refusals() -> None:
    sup = Supervisor(SafetySettings())
    sup.update(inputs(0.0, link_connected=False))
    assert sup.state is S.DISCONNECTED and "heartbeat" in sup.view.reason
    assert "cannot arm" in (sup.request_arm() or "")
    sup.update(inputs(0.1, mocap_age_s=math.inf))
    assert sup.state is S.CONNECTED and "mocap" in sup.view.reason
    sup.update(inputs(0.2, preflight_problems=("ACRO_TRAINER: must be 0",)))
    assert sup.state is S.CONNECTED and "ACRO_TRAINER" in sup.view.reason and not sup.view.preflight_ok
    assert sup.request_arm() is not None
    sup.update(inputs(0.3))
    assert sup.state is S.READY and sup.request_arm() is None
    assert sup.request_takeoff() is not None  # not armed
    assert sup.request_disarm(False) is not None


def test_takeoff_land_touchdown_disarm() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    assert sup.request_disarm(False) is not None  # in the air
    assert sup.request_land() is None
    sup.on_land(t)
    assert sup.state is S.LANDING and sup.request_land() == "already landing"
    actions = []
    for k in range(100):  # on the ground, the landing reference pressing 0.25 m below the CoM
        d = sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.12), ref_below_m=0.25))
        actions += d.actions
    assert sup.state is S.LANDED and sup.mode is ControlMode.GROUND
    assert [a.kind for a in actions] == [ActionKind.DISARM]
    sup.on_disarmed(t + 3.0)
    sup.update(inputs(t + 3.1))
    assert sup.state is S.READY


def test_no_touchdown_when_stopped_in_the_air_at_the_take_off_height() -> None:
    """Took off from a table, flown beside it and landing: slowing down in the air at the table's height (the
    landing's first leg ends there) is not a touchdown: the reference is at the CoM, not pressing below it. The
    old detector (height and vertical speed only) disarmed here, 0.4 m above the floor."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.on_land(t)
    actions = []
    for k in range(100):
        d = sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1), ref_below_m=0.01))
        actions += d.actions
    assert sup.state is S.LANDING and actions == []


def test_no_touchdown_while_still_moving_down() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.on_land(t)
    for k in range(100):
        sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.15), com_v_m_s=(0.0, 0.0, -0.3),
                          ref_below_m=0.25))
    assert sup.state is S.LANDING


def test_mocap_loss_goes_blind_then_lands_and_disarms() -> None:
    cfg = SafetySettings(mocap_timeout_s=0.1, mocap_hold_s=1.0, blind_descent_m_s=0.5)
    sup = Supervisor(cfg)
    t = flying(sup)
    d = sup.update(inputs(t, vehicle_armed=True, mocap_age_s=0.05, com_p_m=(0.0, 0.0, 1.1)))
    assert sup.state is S.FLYING  # 50 ms: still fresh
    d = sup.update(inputs(t + DT, vehicle_armed=True, mocap_age_s=0.12, com_p_m=(0.0, 0.0, 1.1)))
    assert sup.state is S.LANDING and d.mode is ControlMode.BLIND
    assert sup.view.failsafe is Failsafe.MOCAP_LOST and "120 ms" in sup.view.failsafe_reason
    assert [a.kind for a in d.actions] == [ActionKind.START_BLIND]
    # predicted: hold 1 s + 1.1 m (above the floor, z 0, lower than the take-off height 0.1) / 0.5 m/s + 2 s = 5.2 s
    kinds = []
    k = 2
    while sup.state is S.LANDING and k < 1000:
        kinds += [a.kind for a in sup.update(inputs(t + k * DT, vehicle_armed=True,
                                               mocap_age_s=0.12 + k * DT)).actions]
        k += 1
    assert sup.state is S.LANDED and kinds == [ActionKind.DISARM]
    assert 5.1 <= (k - 1) * DT <= 5.3


def test_blind_descent_after_a_take_off_from_a_table_is_predicted_down_to_the_floor() -> None:
    """Armed on a 0.45 m table, flying beside it at 0.6 m when mocap is lost: the predicted descent is 0.6 m (to the
    floor), not 0.05 m (to the take-off height): 1 s hold + 0.6 / 0.5 + 2 s margin = 4.2 s before the disarm."""
    sup = Supervisor(SafetySettings(mocap_timeout_s=0.1, mocap_hold_s=1.0, blind_descent_m_s=0.5))
    sup.update(inputs(0.0, com_p_m=(0.9, 0.0, 0.55)))
    assert sup.request_arm() is None
    sup.on_armed(0.0, (0.9, 0.0, 0.55))
    sup.on_takeoff(0.0)
    t = 0.0
    for _ in range(100):
        t += DT
        sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.6)))
    assert sup.state is S.FLYING
    t0 = t + DT
    sup.update(inputs(t0, vehicle_armed=True, mocap_age_s=0.12, com_p_m=(0.0, 0.0, 0.6)))
    assert sup.mode is ControlMode.BLIND
    k = 1
    while sup.state is S.LANDING and k < 1000:
        sup.update(inputs(t0 + k * DT, vehicle_armed=True, mocap_age_s=0.12 + k * DT))
        k += 1
    assert sup.state is S.LANDED
    assert 4.1 <= (k - 1) * DT <= 4.3


def test_mocap_back_during_blind_lands_closed_loop() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.update(inputs(t, vehicle_armed=True, mocap_age_s=0.5, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.mode is ControlMode.BLIND
    d = sup.update(inputs(t + DT, vehicle_armed=True, mocap_age_s=0.01, com_p_m=(0.0, 0.0, 0.9)))
    assert d.mode is ControlMode.TRACK and sup.state is S.LANDING
    assert [a.kind for a in d.actions] == [ActionKind.LAND_HERE]


def test_link_loss_shown_and_resume_holds_here() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    d = sup.update(inputs(t, vehicle_armed=True, link_connected=False, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.view.failsafe is Failsafe.LINK_LOST and sup.state is S.FLYING and d.mode is ControlMode.TRACK
    assert any("heartbeat lost" in e.text for e in d.events)
    d = sup.update(inputs(t + 1.0, vehicle_armed=True, link_connected=True, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.view.failsafe is Failsafe.NONE
    assert [a.kind for a in d.actions] == [ActionKind.HOLD_HERE]


def test_vehicle_disarming_itself_is_noticed() -> None:
    """Down and still on the mocap (it fell, or landed), its heartbeats confirming: taken as a disarm."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.update(inputs(t + 1.0, vehicle_armed=False, disarmed_reports=1))  # within the heartbeat grace after arming
    assert sup.state is S.FLYING
    sup.update(inputs(t + 5.0, vehicle_armed=False, disarmed_reports=1))
    assert sup.state is S.FLYING and sup.mode is ControlMode.TRACK  # one heartbeat: not believed yet
    sup.update(inputs(t + 6.0, vehicle_armed=False, disarmed_reports=2, disarmed_for_s=1.0))
    assert sup.state is S.FLYING
    sup.update(inputs(t + 6.5, vehicle_armed=False, disarmed_reports=8, disarmed_for_s=1.5))  # many, too soon
    assert sup.state is S.FLYING
    sup.update(inputs(t + 7.0, vehicle_armed=False, disarmed_reports=3, disarmed_for_s=2.0))  # 3 over 2 s, down
    assert sup.state in (S.CONNECTED, S.READY) and sup.mode is ControlMode.OFF


def _disarmed_reports(sup: Supervisor, t0: float, n: int, z_m: float, armed_every: int = 0) -> list[Decision]:
    """``n`` ticks 0.5 s apart (one heartbeat a second), the vehicle at ``z_m``: the link's count of disarmed
    heartbeats (reset by an armed one every ``armed_every`` ticks, 0: never)."""
    out, count, t_first = [], 0, 0.0
    for i in range(n):
        t = t0 + 0.5 * i
        armed = armed_every > 0 and i % armed_every == armed_every - 1
        if armed:
            count = 0
        elif i % 2 == 0:
            t_first = t if count == 0 else t_first
            count += 1
        out.append(sup.update(inputs(t, vehicle_armed=armed, disarmed_reports=count,
                                     disarmed_for_s=t - t_first if count else 0.0, com_p_m=(0.0, 0.0, z_m))))
    return out


def test_one_disarmed_heartbeat_in_flight_changes_nothing() -> None:
    """Issue 16: one (forged) heartbeat saying disarmed set throttle low at once, and the vehicle fell."""
    sup = Supervisor(SafetySettings())
    t = flying(sup) + 5.0
    d = sup.update(inputs(t, vehicle_armed=False, disarmed_reports=1, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.state is S.FLYING and d.mode is ControlMode.TRACK and not d.actions
    assert any("not believed" in e.text for e in d.events)
    d = sup.update(inputs(t + 0.02, vehicle_armed=True, com_p_m=(0.0, 0.0, 1.0)))  # the genuine stream goes on
    assert sup.state is S.FLYING and sup.view.failsafe is Failsafe.NONE
    # many disarmed heartbeats, fast, but a genuine armed one each second between (the link resets its counts)
    ds = [sup.update(inputs(t + 1.0 + 0.1 * i, vehicle_armed=False, disarmed_reports=1 + i % 10,
                            disarmed_for_s=0.1 * (i % 10), com_p_m=(0.0, 0.0, 1.0))) for i in range(60)]
    assert sup.state is S.FLYING and all(d.mode is ControlMode.TRACK and not d.actions for d in ds)
    assert sum("not believed" in e.text for d in ds for e in d.events) <= 1  # not an event per forged heartbeat


def test_confirmed_disarmed_reports_in_the_air_land_never_throttle_low() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup) + 5.0
    ds = _disarmed_reports(sup, t, 10, 1.0)
    acts = [a.kind for d in ds for a in d.actions]
    assert acts == [ActionKind.LAND_HERE] and sup.state is S.LANDING
    assert all(d.mode is ControlMode.TRACK for d in ds)  # never OFF / GROUND (throttle low) in the air
    assert sup.view.failsafe is Failsafe.VEHICLE_STATE
    first = next(i for i, d in enumerate(ds) if d.actions)
    assert 0.5 * first >= 2.0  # not before 3 heartbeats over 2 s


def test_confirmed_disarmed_reports_on_the_ground_disarm() -> None:
    sup = Supervisor(SafetySettings())
    t = 0.0
    sup.update(inputs(t))
    sup.on_armed(t, (0.0, 0.0, 0.1))
    ds = _disarmed_reports(sup, t + 4.0, 6, 0.1)  # after the arming grace; heartbeats at 4, 5, 6 s
    assert all(d.mode is ControlMode.GROUND for d in ds[:4])  # throttle held low until confirmed
    assert ds[4].mode is ControlMode.OFF and sup.state in (S.CONNECTED, S.READY)


@pytest.mark.parametrize("action", [GeofenceAction.HOLD, GeofenceAction.LAND])
def test_geofence_breach(action: GeofenceAction) -> None:
    sup = Supervisor(SafetySettings(fence_lower_m=(-1.0, -1.0, -0.5), fence_upper_m=(1.0, 1.0, 2.0),
                                    fence_margin_m=0.2, geofence_action=action))
    t = flying(sup)
    d = sup.update(inputs(t, vehicle_armed=True, com_p_m=(1.1, 0.0, 1.0)))  # within the margin
    assert not d.actions
    d = sup.update(inputs(t + DT, vehicle_armed=True, com_p_m=(1.3, 0.0, 1.0)))
    assert sup.view.failsafe is Failsafe.GEOFENCE
    assert len(d.actions) == 1 and d.actions[0].point_m == (1.0, 0.0, 1.0)
    if action is GeofenceAction.HOLD:
        assert d.actions[0].kind is ActionKind.HOLD_AT and sup.state is S.FLYING
        d = sup.update(inputs(t + 2 * DT, vehicle_armed=True, com_p_m=(1.35, 0.0, 1.0)))
        assert not d.actions  # latched: one action per breach
        sup.update(inputs(t + 3 * DT, vehicle_armed=True, com_p_m=(0.9, 0.0, 1.0)))
        assert sup.view.failsafe is Failsafe.NONE
    else:
        assert d.actions[0].kind is ActionKind.LAND_AT and sup.state is S.LANDING


def test_controller_fault_lands_and_persisting_faults_go_blind() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    d = sup.update(inputs(t, vehicle_armed=True, fault="non-finite estimate", com_p_m=(0.0, 0.0, 1.0)))
    assert sup.state is S.LANDING and sup.view.failsafe is Failsafe.CONTROLLER_ERROR
    assert [a.kind for a in d.actions] == [ActionKind.LAND_HERE]
    mode = d.mode
    for k in range(1, 40):
        mode = sup.update(inputs(t + k * DT, vehicle_armed=True, fault="tick error", com_p_m=(0.0, 0.0, 1.0))).mode
    assert mode is ControlMode.BLIND


def test_excess_tilt_is_a_fault() -> None:
    sup = Supervisor(SafetySettings(max_tilt_rad=0.8))
    t = flying(sup)
    sup.update(inputs(t, vehicle_armed=True, tilt_rad=0.9, com_p_m=(0.0, 0.0, 1.0)))
    assert sup.state is S.LANDING and "tilt" in sup.view.failsafe_reason


def test_shutdown_lands_when_flying() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    acts = sup.request_shutdown(t)
    assert [a.kind for a in acts] == [ActionKind.LAND_HERE] and sup.state is S.LANDING
    assert sup.view.failsafe is Failsafe.OPERATOR


def test_blind_lander_levels_and_descends() -> None:
    R = R_from_euler_zyx(0.2, -0.15, 1.0)
    bl = BlindLander(R, mass_kg=1.5, g_m_s2=9.81, hold_s=1.0, descent_m_s=0.4)
    thrusts = []
    for _ in range(int(3.0 / 0.01)):
        _, thrust = bl.step(0.01)
        thrusts.append(thrust)
    assert bl.level_error_rad < 0.01  # levelled (dead-reckoned)
    hover = 1.5 * 9.81
    assert min(thrusts[100:140]) == pytest.approx(1.5 * (9.81 - 1.0), rel=1e-3)  # descent entry
    assert thrusts[-1] == pytest.approx(hover, rel=1e-3)  # then constant speed


def test_flying_but_on_the_ground_is_reported_as_grounded_then_cleared() -> None:
    """Down (CoM within 3 cm of its arming height) and still for 1 s while 'flying': the view says
    grounded (state stays flying, the controller keeps the vehicle), with a warning; moving again clears it."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    events: list[str] = []

    def step(t: float, z: float, vz: float = 0.0) -> None:
        d = sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.3, 0.0, z), com_v_m_s=(0.0, 0.0, vz)))
        events.extend(e.text for e in d.events)

    for k in range(100):  # hovering at 1 m: never grounded
        step(t + k * DT, 1.0)
    for k in range(100, 200):  # hovering still 6 cm over the ground (ground effect, after a bounce): not grounded
        step(t + k * DT, 0.16)
    assert not sup.view.grounded
    t += 200 * DT
    for k in range(45):  # sank onto the ground (2 cm above its height at arming, 0.1 m), still: not yet 1 s
        step(t + k * DT, 0.12)
    assert not sup.view.grounded and sup.state is S.FLYING
    for k in range(45, 60):
        step(t + k * DT, 0.12)
    assert sup.view.grounded and sup.state is S.FLYING and sup.mode is ControlMode.TRACK
    assert "on the ground while flying" in sup.view.reason
    assert sum("on the ground while flying" in e for e in events) == 1
    assert sup.request_disarm(False) is not None  # still refused without force: only reported
    t += 60 * DT
    step(t, 0.12, vz=0.4)  # lifting off again
    assert not sup.view.grounded and "off the ground again" in events[-1]
    # down but moving (sliding, bouncing) is not grounded; a still spell shorter than 1 s is not either
    for k in range(1, 200):
        step(t + k * DT, 0.12, vz=0.3 if (k // 40) % 2 else 0.0)
    assert not sup.view.grounded
    # landing resets it (the touchdown logic owns the ground from there)
    for k in range(60):
        step(t + 4.0 + k * DT, 0.12)
    assert sup.view.grounded
    sup.on_land(t + 5.3)
    assert sup.state is S.LANDING and not sup.view.grounded


def test_slow_lift_off_reports_grounded_until_it_rises() -> None:
    """A take-off that does not lift the vehicle (too heavy, wrong thrust model) is on the ground, and says so."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    for k in range(1, 80):
        sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1)))
    assert sup.view.grounded
    sup.update(inputs(t + 80 * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.5), com_v_m_s=(0.0, 0.0, 0.5)))
    assert not sup.view.grounded and sup.state is S.FLYING


def test_hovering_on_its_reference_at_the_take_off_height_is_not_grounded() -> None:
    """Took off from a table and hovering beside it at the table's height: still, at the take-off height, but on
    its reference (in the air): not reported as on the ground. The same with the reference 5 cm below: grounded."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    for k in range(1, 100):
        sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1), ref_below_m=0.004))
    assert not sup.view.grounded and sup.state is S.FLYING
    t += 100 * DT
    for k in range(1, 100):
        sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1), ref_below_m=0.05))
    assert sup.view.grounded


def _fly_and_learn_hover(sup: Supervisor, t: float, hover: float = 9.6, seconds: float = 6.0) -> float:
    """Fly at 1 m on the reference with the commanded thrust at ``hover`` (what the supervisor learns)."""
    for _ in range(int(seconds / DT)):
        t += DT
        sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.9, 0.0, 1.0), ref_below_m=0.0, thrust_acc_m_s2=hover))
    return t


def _rest_on_table(sup: Supervisor, t: float, seconds: float, **kw: object) -> tuple[float, list[ActionKind]]:
    """The vehicle sits on a table (CoM 0.45 m above its height at arming), its landing reference below it."""
    base: dict[str, object] = dict(vehicle_armed=True, com_p_m=(0.9, 0.0, 0.55), com_v_m_s=(0.0, 0.0, 0.0),
                                   ref_below_m=0.45, thrust_acc_m_s2=7.5)
    base.update(kw)
    actions: list[ActionKind] = []
    for _ in range(int(seconds / DT)):
        t += DT
        actions += [a.kind for a in sup.update(inputs(t, **base)).actions]
    return t, actions


def test_landing_on_a_table_above_the_take_off_height_touches_down_and_disarms() -> None:
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup))
    sup.on_land(t)
    t, actions = _rest_on_table(sup, t, 0.4)  # 7.5 / 9.6 = 78 % of hover < 85 %, but not yet 0.5 s
    assert sup.state is S.LANDING and actions == []
    t, actions = _rest_on_table(sup, t, 0.3)
    assert sup.state is S.LANDED and sup.mode is ControlMode.GROUND
    assert actions == [ActionKind.DISARM]
    assert "surface +0.45 m" in sup.view.reason and "78% of hover" in sup.view.reason, sup.view.reason


@pytest.mark.parametrize("why, kw", [
    ("thrust near hover (held up by its rotors)", dict(thrust_acc_m_s2=9.0)),
    ("reference at the CoM (not pulled down)", dict(ref_below_m=0.05)),
    ("moving", dict(com_v_m_s=(0.2, 0.0, 0.0))),
    ("no reference", dict(ref_below_m=math.nan)),
    ("no thrust", dict(thrust_acc_m_s2=math.nan)),
])
def test_no_touchdown_above_the_take_off_height_without_every_sign_of_support(why: str, kw: dict[str, object]) -> None:
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup))
    sup.on_land(t)
    t, actions = _rest_on_table(sup, t, 5.0, **kw)
    assert sup.state is S.LANDING and actions == [], why


def test_no_touchdown_above_the_take_off_height_before_a_hover_thrust_was_learned() -> None:
    sup = Supervisor(SafetySettings())
    t = flying(sup)  # one tick in the air, without a thrust: nothing learned
    sup.on_land(t)
    t, actions = _rest_on_table(sup, t, 5.0)
    assert sup.state is S.LANDING and actions == []


def test_hover_thrust_is_not_learned_while_pressed_onto_a_surface() -> None:
    """'flying' onto the table (a goto into it): reported grounded, and the low thrust there does not become
    the hover value (were it learned, 8.0 would be 100 % of hover and the landing from there would never end)."""
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    t, _ = _rest_on_table(sup, t, 20.0, thrust_acc_m_s2=8.0)
    assert sup.state is S.FLYING and sup.view.grounded and "resting on a surface" in sup.view.reason
    sup.on_land(t)
    t, actions = _rest_on_table(sup, t, 1.0, thrust_acc_m_s2=8.0)  # 83 % of the 9.6 learned in flight
    assert sup.state is S.LANDED and actions == [ActionKind.DISARM]


def test_hover_thrust_follows_a_slow_change_in_flight() -> None:
    """The battery sags: the hover thrust the integral asks for rises; the learned value follows it (2 s)."""
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.0, seconds=10.0)
    t = _fly_and_learn_hover(sup, t, hover=11.0, seconds=10.0)
    sup.on_land(t)
    t, actions = _rest_on_table(sup, t, 2.0, thrust_acc_m_s2=9.6)  # 87 % of 11: held up, not landed
    assert sup.state is S.LANDING
    t, actions = _rest_on_table(sup, t, 1.0, thrust_acc_m_s2=9.0)  # 82 %
    assert sup.state is S.LANDED


def _on_the_floor_with_the_loop(sup: Supervisor, t: float, seconds: float, z_m: float = 0.12,
                                thrust_wanted: float = 9.5, texts: list[str] | None = None
                                ) -> tuple[float, list[ActionKind], list[float]]:
    """Landing, CoM at ``z_m`` (at the take-off height: 0.1) and still, the reference 0.25 m below it; the
    controller asks ``thrust_wanted`` and the loop commands the least of it and the supervisor's cap."""
    actions: list[ActionKind] = []
    caps: list[float] = []
    thrust = thrust_wanted
    for _ in range(int(seconds / DT)):
        t += DT
        d = sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.0, 0.0, z_m), ref_below_m=0.25,
                              thrust_acc_m_s2=thrust))
        actions += [a.kind for a in d.actions]
        if texts is not None:
            texts += [e.text for e in d.events]
        caps.append(sup.thrust_cap_acc_m_s2)
        thrust = min(thrust_wanted, caps[-1])
    return t, actions, caps


def test_touchdown_at_the_take_off_height_spools_the_thrust_down_before_landed() -> None:
    """A landing at the take-off height after a hover thrust was learned: from the first still, pressed-down
    contact the thrust is capped by a ramp from hover to 0 over touchdown_spool_s; ``landed`` (and the disarm)
    follow once the commanded thrust has been below 85 % of hover for touchdown_hold_s, not before."""
    cfg = SafetySettings()
    sup = Supervisor(cfg)
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    assert sup.thrust_cap_acc_m_s2 == math.inf  # flying: no cap
    sup.on_land(t)
    assert sup.thrust_cap_acc_m_s2 == math.inf  # landing, not yet down: no cap
    texts: list[str] = []
    t, actions, caps = _on_the_floor_with_the_loop(sup, t, 3.0, texts=texts)
    assert actions == [ActionKind.DISARM] and sup.state is S.LANDED
    assert sup.thrust_cap_acc_m_s2 == math.inf  # landed: the cap belongs to the landing
    ramp = [c for c in caps if c < math.inf]
    assert ramp[0] == pytest.approx(9.6, rel=0.01) and all(b <= a for a, b in zip(ramp, ramp[1:], strict=False))
    # the cap falls 9.6 / 1.5 s per second: below 85 % of hover after 0.225 s, + the 0.5 s hold (DT steps)
    n_landed = len(ramp)
    assert (0.225 + cfg.touchdown_hold_s) / DT <= n_landed <= (0.225 + cfg.touchdown_hold_s) / DT + 3
    assert sum("ground contact" in x for x in texts) == 1, texts


def test_a_touchdown_at_the_take_off_height_needs_only_a_3_cm_press_once_a_hover_thrust_is_learned() -> None:
    """On the floor at the take-off height with the landing's first leg ending 4 cm below the CoM: the spool-down
    starts there and ``landed`` follows 0.225 s + touchdown_hold_s later. Before, the reference had to run
    touchdown_height_m (12 cm) below the CoM first: ~1 s more after the contact, and never with this reference
    (issue 14: touchdown -> disarmed <= 2 s on ArduCopter SITL)."""
    cfg = SafetySettings()
    sup = Supervisor(cfg)
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    sup.on_land(t)
    actions: list[ActionKind] = []
    thrust, n = 9.5, 0
    while sup.state is S.LANDING and n < int(3.0 / DT):
        t, n = t + DT, n + 1
        actions += [a.kind for a in sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1),
                                                      ref_below_m=0.04, thrust_acc_m_s2=thrust)).actions]
        thrust = min(9.5, sup.thrust_cap_acc_m_s2)
    assert sup.state is S.LANDED and actions == [ActionKind.DISARM]
    assert n * DT <= 0.225 + cfg.touchdown_hold_s + 4 * DT, n * DT  # (the first tick starts the ramp; DT steps)


def test_no_press_is_a_touchdown_without_a_learned_hover_thrust() -> None:
    """Nothing learned: no thrust condition and no spool-down to prove the support, so the 12 cm press stays."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.on_land(t)
    for k in range(100):
        sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.1), ref_below_m=0.1))
    assert sup.state is S.LANDING


def test_a_spool_down_started_in_the_air_at_the_take_off_height_lets_go() -> None:
    """Took off from a table, flown beside it and landing: the second leg starts from rest 5 cm below the table's
    height, the vehicle still there for a moment with its reference 4 cm below: a 'contact' at the take-off
    height (nothing below it but the floor, 0.75 m down). The spool-down starts, the vehicle sinks, and once
    faster than 0.3 m/s the cap is released and the controller catches it: never 'landed' in the air, never a
    free fall (a point mass under the loop's thrust: the controller's PD on the reference, capped)."""
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    sup.on_land(t)
    z, vz, ref = 0.1, 0.0, 0.06  # CoM at the take-off height (0.1), the reference 4 cm below, descending
    states, released, v_min = set(), False, 0.0
    for _ in range(int(3.0 / DT)):
        t += DT
        ref = max(-0.65, ref - 0.05 * DT)
        want = 9.6 + 6.0 * (ref - z) - 4.0 * vz
        d = sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.0, 0.0, z), com_v_m_s=(0.0, 0.0, vz),
                              ref_below_m=z - ref, thrust_acc_m_s2=want))
        assert ActionKind.DISARM not in [a.kind for a in d.actions]
        cap = sup.thrust_cap_acc_m_s2
        released |= cap == math.inf and v_min < -0.3
        vz += (min(want, cap) - 9.6) * DT
        z += vz * DT
        v_min = min(v_min, vz)
        states.add(sup.state)
    assert states == {S.LANDING}
    assert released, "the spool-down was never released"
    assert v_min > -0.6, f"fell at {-v_min:.2f} m/s"


def test_held_up_at_near_hover_thrust_at_the_take_off_height_is_not_a_touchdown() -> None:
    """Floating still in ground effect 10 cm up at 97 % of hover, the reference below: not landed (cutting the
    motors there dropped the vehicle 10 cm). Only once the commanded thrust falls (the loop's cap) is it."""
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    sup.on_land(t)
    actions: list[ActionKind] = []
    for _ in range(int(5.0 / DT)):  # the controller's thrust, ignoring the cap
        t += DT
        actions += [a.kind for a in sup.update(inputs(t, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.2),
                                                      ref_below_m=0.25, thrust_acc_m_s2=9.3)).actions]
    assert sup.state is S.LANDING and actions == []
    assert sup.thrust_cap_acc_m_s2 == 0.0  # the cap has run down meanwhile: the loop would have settled it


def test_the_spool_down_cap_is_released_when_the_vehicle_rises_away() -> None:
    sup = Supervisor(SafetySettings())
    t = _fly_and_learn_hover(sup, flying(sup), hover=9.6)
    sup.on_land(t)
    t, _, caps = _on_the_floor_with_the_loop(sup, t, 0.2, thrust_wanted=9.6)
    assert caps[-1] < 9.6
    sup.update(inputs(t + DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.5), ref_below_m=0.25, thrust_acc_m_s2=9.6))
    assert sup.thrust_cap_acc_m_s2 == math.inf and sup.state is S.LANDING


def test_no_spool_down_before_a_hover_thrust_was_learned() -> None:
    """Nothing learned (one tick in the air): no cap, and the touchdown needs no thrust condition."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.on_land(t)
    t, actions, caps = _on_the_floor_with_the_loop(sup, t, 1.0)
    assert all(c == math.inf for c in caps[:-1]) and actions == [ActionKind.DISARM]


def test_blind_lander_presses_down_after_the_predicted_contact() -> None:
    """Hover thrust until ``settle_after_s``, then a linear fall over ``settle_ramp_s`` to half of it, kept."""
    level = R_from_euler_zyx(0.0, 0.0, 0.0)
    bl = BlindLander(level, 1.5, 9.81, hold_s=1.0, descent_m_s=0.4, settle_after_s=3.0)
    hover = 1.5 * 9.81
    thrusts = [bl.step(0.01)[1] for _ in range(600)]  # t = 0 .. 5.99 s
    assert thrusts[250] == pytest.approx(hover)  # t 2.5 s: descending at constant speed
    assert thrusts[350] == pytest.approx(hover * 0.75, rel=0.02)  # half-way down the 1 s ramp
    assert thrusts[450] == pytest.approx(hover * 0.5) and thrusts[599] == pytest.approx(hover * 0.5)
    assert all(b <= a + 1e-9 for a, b in zip(thrusts[300:], thrusts[301:], strict=False))


def test_a_landing_holding_in_the_air_on_its_reference_is_warned_once() -> None:
    """The landing reference at its lowest but the vehicle in the air on it (the floor setting above the real
    floor): after 3 s still there, one warning naming the setting; no touchdown, no disarm."""
    sup = Supervisor(SafetySettings())
    t = flying(sup)
    sup.on_land(t)
    texts: list[str] = []
    actions = []
    for k in range(1, 400):  # 8 s holding at 0.35 m on the reference
        d = sup.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 0.35), ref_below_m=0.002))
        texts += [e.text for e in d.events]
        actions += d.actions
    warned = [x for x in texts if "holding still on its reference" in x]
    assert len(warned) == 1 and "safety.ground_z_m" in warned[0], texts
    assert sup.state is S.LANDING and actions == []
    # a slow landing (0.05 m/s) descending on its reference: never warned
    sup2 = Supervisor(SafetySettings())
    t = flying(sup2)
    sup2.on_land(t)
    for k in range(1, 400):
        d = sup2.update(inputs(t + k * DT, vehicle_armed=True, com_p_m=(0.0, 0.0, 1.0 - 0.001 * k),
                               com_v_m_s=(0.0, 0.0, -0.05), ref_below_m=0.01))
        assert not any("holding still" in e.text for e in d.events)
    assert sup2.state is S.LANDING
