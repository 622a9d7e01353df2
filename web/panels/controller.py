"""Controller panel: variant, every gain with its bound, integral enable/reset, mass/load/arm, all one form.

The gains are checked here first with the same model REST uses (``groundstation.settings.GainSettings``,
which runs ``controllers.gains.validate_gains``: positive gains, sigma~ = k~ c~ <= 1 (Note 4.2.1) and
3 (rho~ + kb sigma~ + M sigma~') < g [4.2.36]). "Apply" then sends, in this order:

1. ``SetRobotModel`` (as ``PUT /model``), only when the model fields (vehicle mass, load, arm / fixed bar /
   nothing, CoM-aware vs oblivious §11.1 (c)) differ from the model in use; the loop validates it with
   ``controllers.com.validate_model`` and refuses a change while armed (409): then nothing else is sent;
2. ``SetGains(gains, config)`` (as ``PUT /controller``): variant and gains in one all-or-nothing step;
   allowed in flight, the new controller keeps delta-hat [5.1.10].

"Reset integral" sends ``ResetIntegral`` (in flight refused while |delta-hat| is large).
"""

from __future__ import annotations

import math

import viser
from pydantic import ValidationError

from controllers.gains import max_reference_acceleration
from controllers.types import ControllerVariant, FlightGains, OmegaStarMode, RobotModel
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
    ("omega_y_max_rad_s", "yaw-rate limit ω_y max (rad/s)", "> 0 when heading control is on"),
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
        v = ctx.settings.vehicle
        self.m_vehicle = gui.add_number("vehicle mass m_q (kg)", v.m_vehicle_kg, min=0.1, max=20.0, step=0.001,
                                        hint="with battery; the CoM model [10.2.2] (on the ground only)")
        self.m_load = gui.add_number("load m_L (kg)", 0.0, min=0.0, max=2.0, step=0.001, hint="needs the arm")
        fitted = "arm" if v.arm is not None else ("bar" if v.bar is not None else "none")
        self.attachment = gui.add_dropdown("attached", tuple(a.value for a in ca.Attachment), initial_value=fitted,
                                           hint="arm + gripper (§9.4), fixed bar (§11.1), or nothing")
        self.oblivious = gui.add_checkbox("CoM-oblivious (§11.1 c)", v.oblivious,
                                          hint="off: CoM-aware [10.2.2]; on: the controller ignores arm/bar/load")
        self.apply_button = gui.add_button("Apply controller", color="blue",
                                           hint="gains: also in flight; model: on the ground only")
        self.reset_button = gui.add_button("Reset integral δ̂", hint="δ̂ := 0 (in flight only while |δ̂| is small)")
        self.load_button = gui.add_button("Load values in use")
        self.apply_button.on_click(lambda e: self.apply(client_of(e)))
        self.reset_button.on_click(lambda e: self.reset_integral(client_of(e)))
        self.load_button.on_click(lambda _e: self.load_from(self.ctx.snapshots.latest()))
        for h in self.scalars.values():
            h.on_update(lambda _e: self._update_bounds())
        for hv in self.vectors.values():
            hv.on_update(lambda _e: self._update_bounds())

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

    def model_command(self) -> ca.SetRobotModel:
        """The form's model fields as a command (``ValueError`` for a non-finite mass)."""
        m_q, m_l = float(self.m_vehicle.value), float(self.m_load.value)
        if not (math.isfinite(m_q) and math.isfinite(m_l)):
            raise ValueError(f"masses must be finite, got m_q {m_q}, m_L {m_l}")
        return ca.SetRobotModel(m_q, ca.Attachment(self.attachment.value), m_l, bool(self.oblivious.value))

    def apply(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        try:
            gs = self.form()
            model = self.model_command()
        except (ValidationError, ValueError) as exc:
            return self.ctx.reject("controller", _first_error(exc), client)
        if not _same_model(model, self.ctx.snapshots.latest().model):
            out = self.ctx.send("robot model", model, client)
            if not out.ok:
                return out
        return self.ctx.send("controller", ca.SetGains(gs.flight_gains(), gs.controller_config()), client)

    def reset_integral(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        return self.ctx.send("reset integral", ca.ResetIntegral(), client)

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
        m = snap.model
        self.m_vehicle.value = m.m_vehicle_kg
        self.m_load.value = m.m_load_kg
        self.attachment.value = _attachment(m).value
        self.oblivious.value = m.oblivious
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
        c, m = snap.controller, snap.model
        dh = snap.control.delta_hat_m_s2 if snap.control is not None else None
        dh_text = f" · δ̂ ({dh[0]:.2f}, {dh[1]:.2f}, {dh[2]:.2f}) m/s²" if dh is not None else ""
        set_text(self.status, (f"in use: **{c.variant.value}** · integral {'on' if c.integral_enabled else 'off'} · "
                               f"heading {'on' if c.heading_enabled else 'off'} · kb {snap.gains.kb:g}{dh_text}"))
        set_text(self.model, (f"model in use: m_q {fmt(m.m_vehicle_kg, 3, 'kg')} · total "
                              f"{fmt(snap.m_total_kg, 3, 'kg')} · load {fmt(m.m_load_kg, 3, 'kg')} · "
                              f"attached: {_attachment(m).value} · "
                              f"{'CoM-oblivious (§11.1 c)' if m.oblivious else 'CoM-aware [10.2.2]'}"))


def _attachment(m: RobotModel) -> ca.Attachment:
    return ca.Attachment.ARM if m.arm is not None else (ca.Attachment.BAR if m.bar is not None else ca.Attachment.NONE)


def _same_model(cmd: ca.SetRobotModel, m: RobotModel) -> bool:
    """Whether sending ``cmd`` would leave the model ``m`` as it is (so it need not be sent, e.g. in flight)."""
    return (cmd.attachment is _attachment(m) and cmd.oblivious is m.oblivious
            and abs((cmd.m_vehicle_kg or 0.0) - m.m_vehicle_kg) < 1e-6
            and abs((cmd.m_load_kg or 0.0) - m.m_load_kg) < 1e-6)


def _first_error(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        e = exc.errors()[0]
        loc = ".".join(str(p) for p in e.get("loc", ())) or "gains"
        return f"{loc}: {e.get('msg', '')}"
    return str(exc)
