"""Manipulator panel: arm joint angle gamma (0 forward, 90 down, 180 back), gripper open/close, load mass.

Angles are degrees on screen only; the command carries radians (docs/conventions.md §Units).
"""

from __future__ import annotations

import math

import viser

from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, fmt, set_text


class ManipulatorPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.server.gui
        self.status = gui.add_markdown("arm: —")
        fitted = ctx.settings.vehicle.arm is not None
        self.angle_deg = gui.add_slider("arm angle γ (deg)", 0.0, 180.0, 1.0,
                                        math.degrees(ctx.settings.vehicle.arm_angle_rad), disabled=not fitted,
                                        hint="0 forward, 90 straight down, 180 backward")
        self.angle_button = gui.add_button("Set arm angle", disabled=not fitted)
        self.open_button = gui.add_button("Open gripper", disabled=not fitted)
        self.close_button = gui.add_button("Close gripper", disabled=not fitted)
        self.load_kg = gui.add_number("load mass (kg)", 0.0, min=0.0, max=2.0, step=0.01,
                                      hint="grasped load the CoM model [10.2.2] assumes, 0 .. 2 kg")
        self.load_button = gui.add_button("Set load mass")
        self.angle_button.on_click(lambda e: self.set_angle(client_of(e)))
        self.open_button.on_click(lambda e: self.set_gripper(False, client_of(e)))
        self.close_button.on_click(lambda e: self.set_gripper(True, client_of(e)))
        self.load_button.on_click(lambda e: self.set_load(client_of(e)))

    def set_angle(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        deg = float(self.angle_deg.value)
        if not (math.isfinite(deg) and 0.0 <= deg <= 180.0):
            return self.ctx.reject("arm angle", f"must be within [0, 180] deg, got {deg}", client)
        return self.ctx.send(f"arm angle {deg:.0f} deg", ca.SetManipulator(arm_angle_rad=math.radians(deg)), client)

    def set_gripper(self, closed: bool, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send("close gripper" if closed else "open gripper", ca.SetManipulator(gripper_closed=closed),
                             client)

    def set_load(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        m = float(self.load_kg.value)
        if not (math.isfinite(m) and 0.0 <= m <= 2.0):
            return self.ctx.reject("load mass", f"must be within [0, 2] kg, got {m}", client)
        return self.ctx.send(f"load {m:.3f} kg", ca.SetManipulator(m_load_kg=m), client)

    def refresh(self, snap: Snapshot) -> None:
        man = snap.manipulator
        set_text(self.status, (f"γ {fmt(math.degrees(man.arm_angle_rad), 0, 'deg')} · gripper "
                               f"**{'closed' if man.gripper_closed else 'open'}** · "
                               f"load {fmt(man.m_load_kg, 3, 'kg')}"))
