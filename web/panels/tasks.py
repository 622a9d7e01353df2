"""Tasks panel: the list of tasks, their parameters, start/pause/resume/abort, phase and progress.

The tasks registry (issue 5) is not part of the runtime yet, so the dashboard takes it as an
optional ``TaskRegistry`` (the app passes whatever it has). Without one the panel is shown
disabled with "no tasks registry". A registry's operations return ``CommandOutcome``s, like the
command queue, so refusals are reported the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import viser

from groundstation.commands_api import CommandOutcome
from web.panels import PanelContext, client_of, set_text


@dataclass(frozen=True, slots=True)
class TaskParameter:
    name: str  # with its unit, e.g. "height_m"
    default: float
    minimum: float
    maximum: float
    description: str = ""


@dataclass(frozen=True, slots=True)
class TaskInfo:
    name: str
    description: str
    parameters: tuple[TaskParameter, ...] = ()


@dataclass(frozen=True, slots=True)
class TaskStatus:
    active: str = ""  # name of the running task ("" : none)
    state: str = "idle"  # idle | running | paused | done | aborted | failed
    phase: str = ""
    progress_01: float = 0.0  # 0 .. 1 (NaN: unknown)
    detail: str = ""


class TaskRegistry(Protocol):
    def tasks(self) -> tuple[TaskInfo, ...]: ...
    def status(self) -> TaskStatus: ...
    def start(self, name: str, parameters: dict[str, float]) -> CommandOutcome: ...
    def pause(self) -> CommandOutcome: ...
    def resume(self) -> CommandOutcome: ...
    def abort(self) -> CommandOutcome: ...


class TasksPanel:
    def __init__(self, ctx: PanelContext, registry: TaskRegistry | None) -> None:
        self.ctx = ctx
        self.registry = registry
        gui = ctx.server.gui
        self.params: dict[str, dict[str, viser.GuiNumberHandle[float]]] = {}
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        if registry is None:
            self.status = gui.add_markdown("**no tasks registry** (the runtime exposes none)")
            self.task = gui.add_dropdown("task", ("—",), disabled=True)
            for label in ("Start", "Pause", "Resume", "Abort"):
                gui.add_button(label, disabled=True)
            self.progress = gui.add_progress_bar(0.0)
            return
        infos = registry.tasks()
        names = tuple(t.name for t in infos) or ("—",)
        self.status = gui.add_markdown("task: —")
        self.task = gui.add_dropdown("task", names, initial_value=names[0], disabled=not infos)
        for info in infos:
            with gui.add_folder(info.name, visible=info.name == names[0]) as f:
                self.folders[info.name] = f
                gui.add_markdown(info.description)
                self.params[info.name] = {
                    p.name: gui.add_number(p.name, p.default, min=p.minimum, max=p.maximum,
                                           hint=f"{p.description} [{p.minimum:g} .. {p.maximum:g}]")
                    for p in info.parameters}
        self.progress = gui.add_progress_bar(0.0)
        buttons = {label: gui.add_button(label, disabled=not infos) for label in ("Start", "Pause", "Resume", "Abort")}
        self.task.on_update(lambda _e: self._show_params())
        buttons["Start"].on_click(lambda e: self.start(client_of(e)))
        buttons["Pause"].on_click(lambda e: self._act("pause", client_of(e)))
        buttons["Resume"].on_click(lambda e: self._act("resume", client_of(e)))
        buttons["Abort"].on_click(lambda e: self._act("abort", client_of(e)))

    def _show_params(self) -> None:
        for name, f in self.folders.items():
            f.visible = name == self.task.value

    def start(self, client: viser.ClientHandle | None = None) -> CommandOutcome | None:
        if self.registry is None:
            return None
        name = str(self.task.value)
        values = {k: float(h.value) for k, h in self.params.get(name, {}).items()}
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        if bad:
            return self.ctx.reject(f"task {name}", f"parameters must be finite: {', '.join(bad)}", client)
        return self._report(f"task {name}", self.registry.start(name, values), client)

    def _act(self, what: str, client: viser.ClientHandle | None) -> CommandOutcome | None:
        if self.registry is None:
            return None
        op = {"pause": self.registry.pause, "resume": self.registry.resume, "abort": self.registry.abort}[what]
        return self._report(f"task {what}", op(), client)

    def _report(self, label: str, out: CommandOutcome, client: viser.ClientHandle | None) -> CommandOutcome:
        from web.notify import Level

        if out.ok:
            self.ctx.notifier.to_client(client, label, out.detail or "done", Level.SUCCESS)
        else:
            self.ctx.notifier.to_client(client, f"{label}: {out.status.value}", out.detail, Level.ERROR)
        return out

    def refresh(self) -> None:
        if self.registry is None:
            return
        st = self.registry.status()
        phase = f" · phase {st.phase}" if st.phase else ""
        detail = f"  \n{st.detail}" if st.detail else ""
        set_text(self.status, f"**{st.active or 'no task'}** · {st.state}{phase}{detail}")
        p = st.progress_01
        self.progress.value = 100.0 * min(max(p, 0.0), 1.0) if math.isfinite(p) else 0.0
