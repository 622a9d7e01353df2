"""Controller panel: variant, every gain with its bound, integral enable/reset, mass/load/arm, all one form.

The form is checked here first with the same model REST uses (``groundstation.settings.GainSettings``,
which runs ``controllers.gains.validate_gains``: positive gains, sigma~ = k~ c~ <= 1 (Note 4.2.1) and
3 (rho~ + kb sigma~ + M sigma~') < g [4.2.36]); then it goes as ``SetControllerConfig`` + ``SetGains``,
exactly like ``PUT /controller``. The loop re-checks [4.2.36] against the active trajectory and
refuses changes in flight. "Reset integral" re-sends the current configuration: the loop then builds
a new controller, whose delta-hat [5.1.10] starts at zero (on the ground only).

Mass, arm and the CoM-aware/oblivious choice (§11.1 (c)) come from the vehicle profile in the
settings; they are shown here read-only (the runtime has no command to change them in flight).
"""

from __future__ import annotations

import math

import viser
from pydantic import ValidationError

from controllers.gains import max_reference_acceleration
from controllers.types import ControllerVariant, FlightGains, OmegaStarMode
from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.settings import GainSettings
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, fmt, set_text

SCALAR_GAINS: tuple[tuple[str, str, str], ...] = (
    # (field, label, bound shown to the operator)
    ("kb", "kb [4.2.26] (1/s)", "> 0; with k~, c~: 3(ρ~ + kb σ~ + M σ~') < g − ||a*||max [4.2.36]"),
    ("ks", "ks [3.2.6]", "> 0"),
    ("kn", "kn [3.2.6] (1/s)", "> 0"),
    ("ky", "ky [6.1.3] (1/s)", "> 0 when heading control is on"),
    ("k_tilde", "k~ [4.3.1] (m/s²)", "> 0; σ~ = k~ c~ ≤ 1 (Note 4.2.1)"),
    ("c_tilde", "c~ [4.3.1]", "> 0; σ~ = k~ c~ ≤ 1 (Note 4.2.1)"),
    ("k1", "k1 PD [3.2.3] (1/s)", "> 0 (PD variant)"),
    ("k2", "k2 PD [3.2.3] (1/s)", "> 0 (PD variant)"),
    ("omega_y_max_rad_s", "ω_y max (rad/s)", "> 0 when heading control is on"),
)
VECTOR_GAINS: tuple[tuple[str, str, str], ...] = (
    ("k_i", "k_I x,y,z [5.1.10]", "each > 0 when the integral is on"),
    ("delta_max_m_s2", "δ̂ box x,y,z (m/s²)", "each > 0 when the integral is on"),
)


class ControllerPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.server.gui
        g = ctx.settings.gains
        self.status = gui.add_markdown("controller: —")
        self.variant = gui.add_dropdown("variant", tuple(v.value for v in ControllerVariant),
                                        initial_value=g.variant.value,
                                        hint="bounded: component-wise bounded law [4.2.26]; pd: [3.2.3]")
        self.scalars: dict[str, viser.GuiNumberHandle[float]] = {}
        for name, label, bound in SCALAR_GAINS:
            self.scalars[name] = gui.add_number(label, float(getattr(g, name)), step=0.01, hint=f"bound: {bound}")
        self.vectors: dict[str, viser.GuiVector3Handle] = {}
        for name, label, bound in VECTOR_GAINS:
            self.vectors[name] = gui.add_vector3(label, tuple(getattr(g, name)), step=0.01, hint=f"bound: {bound}")
        self.integral = gui.add_checkbox("integral δ̂ on [5.1.10]", g.integral_enabled)
        self.heading = gui.add_checkbox("heading control [6.1.3]", g.heading_enabled)
        self.omega_star = gui.add_dropdown("ω* mode [3.2.8]", tuple(m.value for m in OmegaStarMode),
                                           initial_value=g.omega_star_mode.value)
        self.bounds = gui.add_markdown(self._bounds_text())
        self.model = gui.add_markdown("model: —")
        self.apply_button = gui.add_button("Apply controller", color="blue", hint="on the ground only")
        self.reset_button = gui.add_button("Reset integral δ̂", hint="rebuilds the controller (on the ground only)")
        self.load_button = gui.add_button("Load values in use")
        self.apply_button.on_click(lambda e: self.apply(client_of(e)))
        self.reset_button.on_click(lambda e: self.reset_integral(client_of(e)))
        self.load_button.on_click(lambda _e: self.load_from(self.ctx.snapshots.latest()))
        for h in (*self.scalars.values(), *self.vectors.values()):
            h.on_update(lambda _e: self._update_bounds())

    # ----------------------------------------------------------------------------- form
    def form(self) -> GainSettings:
        """The form as validated settings (``ValidationError`` names the field and the bound)."""
        values: dict[str, object] = {name: float(h.value) for name, h in self.scalars.items()}
        values.update({name: tuple(float(c) for c in h.value) for name, h in self.vectors.items()})
        values.update(variant=self.variant.value, integral_enabled=bool(self.integral.value),
                      heading_enabled=bool(self.heading.value), omega_star_mode=self.omega_star.value)
        for k, v in values.items():
            vals = v if isinstance(v, tuple) else (v,)
            if any(isinstance(c, float) and not math.isfinite(c) for c in vals):
                raise ValueError(f"{k} must be finite, got {v}")
        return GainSettings.model_validate(values)

    def apply(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        try:
            gs = self.form()
        except (ValidationError, ValueError) as exc:
            return self.ctx.reject("controller", _first_error(exc), client)
        out = self.ctx.send("controller variant", ca.SetControllerConfig(gs.controller_config()), client)
        if not out.ok:
            return out
        return self.ctx.send("controller gains", ca.SetGains(gs.flight_gains()), client)

    def reset_integral(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        cfg = self.ctx.snapshots.latest().controller
        return self.ctx.send("reset integral", ca.SetControllerConfig(cfg), client)

    def load_from(self, snap: Snapshot) -> None:
        g, c = snap.gains, snap.controller
        for name, h in self.scalars.items():
            h.value = float(getattr(g, name))
        for name, hv in self.vectors.items():
            hv.value = tuple(getattr(g, name))
        self.variant.value = c.variant.value
        self.integral.value = c.integral_enabled
        self.heading.value = c.heading_enabled
        self.omega_star.value = c.omega_star_mode.value
        self._update_bounds()

    def _bounds_text(self) -> str:
        try:
            gs = self.form()
        except (ValidationError, ValueError) as exc:
            return f"⚠ {_first_error(exc)}"
        fg: FlightGains = gs.flight_gains()
        return (f"σ~ = k~ c~ = {fg.k_tilde * fg.c_tilde:.3f} (≤ 1) · largest ||a*|| allowed by [4.2.36]: "
                f"{max_reference_acceleration(fg):.2f} m/s²")

    def _update_bounds(self) -> None:
        set_text(self.bounds, self._bounds_text())

    def refresh(self, snap: Snapshot) -> None:
        v = self.ctx.settings.vehicle
        c = snap.controller
        set_text(self.status, (f"in use: **{c.variant.value}** · integral {'on' if c.integral_enabled else 'off'} · "
                               f"heading {'on' if c.heading_enabled else 'off'} · kb {snap.gains.kb:g}"))
        fitted = "arm" if v.arm is not None else ("bar" if v.bar is not None else "none")
        set_text(self.model, (f"mass (total) {fmt(snap.m_total_kg, 3, 'kg')} · load "
                              f"{fmt(snap.manipulator.m_load_kg, 3, 'kg')} · attached: {fitted} · "
                              f"{'CoM-oblivious (§11.1 c)' if v.oblivious else 'CoM-aware [10.2.2]'}"))


def _first_error(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        loc = ".".join(str(p) for p in e.get("loc", ())) or "gains"
        return f"{loc}: {e.get('msg', '')}"
    return str(exc)
