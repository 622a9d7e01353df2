"""Vehicle panel: arm/disarm, mode, takeoff, land, emergency stop (with confirmation), battery."""

from __future__ import annotations

import math

import viser

from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, fmt, set_text

MODES = ("ACRO", "STABILIZE", "ALT_HOLD", "GUIDED_NOGPS", "LAND")


class VehiclePanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.server.gui
        sf = ctx.settings.safety
        self.status = gui.add_markdown("vehicle: —")
        self.force = gui.add_checkbox("force", False, hint="arm: skip the vehicle's pre-arm checks; "
                                      "disarm: even in the air (motors stop!)")
        self.arm_button = gui.add_button("Arm", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.disarm_button = gui.add_button("Disarm", icon=viser.Icon.PLAYER_STOP)
        self.mode = gui.add_dropdown("mode", MODES, initial_value="ACRO")
        self.mode_button = gui.add_button("Set mode")
        self.altitude = gui.add_number("takeoff altitude (m)", sf.takeoff_altitude_m, min=0.2, max=10.0, step=0.1,
                                       hint="hover height of the robot CoM, world ENU z, m (0.2 .. 10)")
        self.climb_speed = gui.add_number("climb speed (m/s)", sf.takeoff_speed_m_s, min=0.05, max=2.0, step=0.05)
        self.takeoff_button = gui.add_button("Takeoff", color="blue", icon=viser.Icon.ARROW_UP)
        self.land_speed = gui.add_number("land speed (m/s)", sf.land_speed_m_s, min=0.05, max=1.5, step=0.05)
        self.land_button = gui.add_button("Land", color="orange", icon=viser.Icon.ARROW_DOWN)
        self.estop_button = gui.add_button("EMERGENCY STOP", color="red", icon=viser.Icon.ALERT_OCTAGON,
                                           hint="disarm at once, even in the air (asks for confirmation)")
        self.arm_button.on_click(lambda e: self.arm(client_of(e)))
        self.disarm_button.on_click(lambda e: self.disarm(client_of(e)))
        self.mode_button.on_click(lambda e: self.set_mode(client_of(e)))
        self.takeoff_button.on_click(lambda e: self.takeoff(client_of(e)))
        self.land_button.on_click(lambda e: self.land(client_of(e)))
        self.estop_button.on_click(lambda e: self.request_emergency_stop(client_of(e)))

    # ----------------------------------------------------------------------------- handlers
    def arm(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send("arm", ca.Arm(force=bool(self.force.value)), client)

    def disarm(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send("disarm", ca.Disarm(force=bool(self.force.value)), client)

    def set_mode(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send(f"mode {self.mode.value}", ca.SetMode(str(self.mode.value)), client)

    def takeoff(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        alt, speed = float(self.altitude.value), float(self.climb_speed.value)
        if not (math.isfinite(alt) and 0.2 <= alt <= 10.0):
            return self.ctx.reject("takeoff", f"altitude must be within [0.2, 10] m, got {alt}", client)
        if not (math.isfinite(speed) and 0.0 < speed <= 2.0):
            return self.ctx.reject("takeoff", f"climb speed must be within (0, 2] m/s, got {speed}", client)
        return self.ctx.send(f"takeoff to {alt:.2f} m", ca.Takeoff(alt, speed), client)

    def land(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        speed = float(self.land_speed.value)
        if not (math.isfinite(speed) and 0.0 < speed <= 1.5):
            return self.ctx.reject("land", f"land speed must be within (0, 1.5] m/s, got {speed}", client)
        return self.ctx.send("land", ca.Land(speed), client)

    def request_emergency_stop(self, client: viser.ClientHandle | None) -> None:
        """First step: a modal in the operator's browser asks to confirm (nothing is sent yet)."""
        if client is None:
            return
        with client.gui.add_modal("Emergency stop") as modal:
            client.gui.add_markdown("**Stop the motors now?** The vehicle falls if it is in the air.")
            yes = client.gui.add_button("STOP MOTORS", color="red")
            no = client.gui.add_button("Cancel")

            def confirmed(_e: object) -> None:
                modal.close()
                self.confirm_emergency_stop(client)

            yes.on_click(confirmed)
            no.on_click(lambda _e: modal.close())

    def confirm_emergency_stop(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        """Second step: forced disarm (motors stop, even in the air)."""
        return self.ctx.send("EMERGENCY STOP", ca.Disarm(force=True), client)

    # ----------------------------------------------------------------------------- display
    def refresh(self, snap: Snapshot) -> None:
        ln, sup = snap.link, snap.supervisor
        pct = ln.battery_remaining_pct
        set_text(self.status, (
            f"**{sup.state.value}** · {'ARMED' if ln.armed else 'disarmed'} · mode {ln.mode}  \n"
            f"battery {fmt(ln.battery_v, 2, 'V')} ({fmt(pct, 0, '%')})"))
