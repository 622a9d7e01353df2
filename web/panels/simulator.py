"""Simulator panel (only when flying the fake vehicle): disturbances, reset, the fixed bar, spawning loads.

The fake vehicle runs in its own process or thread; the app passes a ``SimulatorControl`` that
reaches it (None: a real vehicle, and the panel is hidden). Its methods return a short description
of what was done and raise ``ValueError`` for a bad request; the panel reports both.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import viser

from controllers.types import Vec3
from web.notify import Level
from web.panels import PanelContext, client_of


class SimulatorControl(Protocol):
    def set_wind(self, mean_enu_m_s: Vec3, gust_std_m_s: float) -> str: ...
    def set_disturbances(self, enabled: bool) -> str: ...
    def reset(self) -> str: ...
    def set_fixed_bar(self, attached: bool) -> str: ...
    def spawn_load(self, name: str, p_m: Vec3, m_kg: float) -> str: ...


class SimulatorPanel:
    def __init__(self, ctx: PanelContext, sim: SimulatorControl | None, folder: viser.GuiFolderHandle | None) -> None:
        self.ctx = ctx
        self.sim = sim
        if folder is not None:
            folder.visible = sim is not None
        gui = ctx.server.gui
        self.disturbances = gui.add_checkbox("lab disturbances", False,
                                             hint="battery sag, ground-effect turbulence, wrong thrust model")
        self.wind = gui.add_vector3("wind mean ENU (m/s)", (0.0, 0.0, 0.0), step=0.05)
        self.gust = gui.add_number("gust σ (m/s)", 0.0, min=0.0, max=5.0, step=0.05)
        self.wind_button = gui.add_button("Apply wind")
        self.bar = gui.add_checkbox("fixed bar attached (§11.1)", False)
        self.load_name = gui.add_text("load name", "load1")
        self.load_p = gui.add_vector3("load position (m)", (0.5, 0.0, 0.0), step=0.05)
        self.load_m = gui.add_number("load mass (kg)", 0.1, min=0.0, max=2.0, step=0.01)
        self.spawn_button = gui.add_button("Spawn load")
        self.reset_button = gui.add_button("Reset simulator", color="orange")
        self.disturbances.on_update(lambda e: self.apply_disturbances(client_of(e)))
        self.wind_button.on_click(lambda e: self.apply_wind(client_of(e)))
        self.bar.on_update(lambda e: self.apply_bar(client_of(e)))
        self.spawn_button.on_click(lambda e: self.spawn(client_of(e)))
        self.reset_button.on_click(lambda e: self.reset(client_of(e)))

    def _call(self, label: str, client: viser.ClientHandle | None,
              act: Callable[[SimulatorControl], str]) -> str | None:
        if self.sim is None:
            return None
        try:
            detail = act(self.sim)
        except (ValueError, RuntimeError, OSError) as exc:
            self.ctx.notifier.to_client(client, f"simulator {label}: refused", str(exc), Level.ERROR)
            return None
        self.ctx.notifier.to_client(client, f"simulator {label}", str(detail), Level.SUCCESS)
        return str(detail)

    def apply_disturbances(self, client: viser.ClientHandle | None = None) -> str | None:
        on = bool(self.disturbances.value)
        return self._call("disturbances", client, lambda s: s.set_disturbances(on))

    def apply_wind(self, client: viser.ClientHandle | None = None) -> str | None:
        w = tuple(float(c) for c in self.wind.value)
        g = float(self.gust.value)
        if not all(math.isfinite(c) for c in (*w, g)) or g < 0:
            self.ctx.notifier.to_client(client, "simulator wind: invalid", f"wind {w}, gust {g}", Level.ERROR)
            return None
        return self._call("wind", client, lambda s: s.set_wind((w[0], w[1], w[2]), g))

    def apply_bar(self, client: viser.ClientHandle | None = None) -> str | None:
        attached = bool(self.bar.value)
        return self._call("fixed bar", client, lambda s: s.set_fixed_bar(attached))

    def spawn(self, client: viser.ClientHandle | None = None) -> str | None:
        p = tuple(float(c) for c in self.load_p.value)
        m = float(self.load_m.value)
        name = str(self.load_name.value).strip()
        if not name or not all(math.isfinite(c) for c in (*p, m)) or m < 0:
            self.ctx.notifier.to_client(client, "simulator spawn: invalid", f"name {name!r}, p {p}, m {m}", Level.ERROR)
            return None
        return self._call("spawn", client, lambda s: s.spawn_load(name, (p[0], p[1], p[2]), m))

    def reset(self, client: viser.ClientHandle | None = None) -> str | None:
        return self._call("reset", client, lambda s: s.reset())
