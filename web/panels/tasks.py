"""Tasks panel: the registered tasks, their parameters, start/pause/resume/abort, phase and progress.

The list comes from the task registry the app passes (``groundstation.tasks.TaskRegistry``: ``list()``
of ``TaskInfo`` with each task's JSON schema; read once, at start). The parameter widgets are built
from that schema (numbers with their bounds, booleans, optional strings and 3-vectors, where empty
means "not given"). Actions go through the one command queue like REST (``StartTask``,
``PauseTask``, ``ResumeTask``, ``AbortTask``); the loop validates the parameters against the schema
and refuses a task that cannot start now. Status, phase, progress and the task's events come from
``Snapshot.task``. Without a registry the panel is shown disabled with "no tasks registry".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import viser

from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, set_text


class TaskInfoLike(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def params_schema(self) -> dict[str, Any]: ...


class TaskCatalogue(Protocol):
    """What the panel needs of ``groundstation.tasks.TaskRegistry``."""

    def list(self) -> Sequence[TaskInfoLike]: ...


@dataclass(frozen=True, slots=True)
class ParamField:
    """One parameter as the panel shows it (from the JSON schema)."""

    name: str
    kind: str  # "number" | "integer" | "boolean" | "string" | "vec3"
    default: Any
    optional: bool  # null allowed: an empty field is not sent
    required: bool
    minimum: float | None
    maximum: float | None
    description: str


def param_fields(schema: dict[str, Any]) -> tuple[ParamField, ...]:
    """The parameters of a task's JSON schema (pydantic's ``model_json_schema``), in order."""
    required = set(schema.get("required", ()))
    out: list[ParamField] = []
    for name, prop in schema.get("properties", {}).items():
        variants = prop.get("anyOf", [prop])
        optional = any(v.get("type") == "null" for v in variants)
        main: dict[str, Any] = next((v for v in variants if v.get("type") != "null"), {})
        t = main.get("type")
        if t == "array" and main.get("minItems") == 3 and main.get("maxItems") == 3:
            kind = "vec3"
        elif t in ("number", "integer", "boolean", "string"):
            kind = t
        else:
            kind = "string"
        lo = main.get("minimum", main.get("exclusiveMinimum"))
        hi = main.get("maximum", main.get("exclusiveMaximum"))
        bound = ""
        if lo is not None or hi is not None:
            bound = f" [{'' if lo is None else f'{lo:g}'} .. {'' if hi is None else f'{hi:g}'}]"
        out.append(ParamField(name, kind, prop.get("default"), optional, name in required,
                              None if lo is None else float(lo), None if hi is None else float(hi),
                              f"{prop.get('description', '')}{bound}"))
    return tuple(out)


def _vec3_text(v: Any) -> str:
    return "" if v is None else " ".join(f"{float(c):g}" for c in v)


class TasksPanel:
    def __init__(self, ctx: PanelContext, registry: TaskCatalogue | None) -> None:
        self.ctx = ctx
        self.registry = registry
        gui = ctx.server.gui
        self.fields: dict[str, tuple[ParamField, ...]] = {}
        self.widgets: dict[str, dict[str, Any]] = {}
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        infos = list(registry.list()) if registry is not None else []
        names = tuple(i.name for i in infos) or ("—",)
        self.status = gui.add_markdown("**no tasks registry** (the runtime exposes none)" if registry is None
                                       else "task: —")
        self.task = gui.add_dropdown("task", names, initial_value=names[0], disabled=not infos)
        for info in infos:
            fields = param_fields(info.params_schema)
            self.fields[info.name] = fields
            with gui.add_folder(info.name, visible=info.name == names[0]) as f:
                self.folders[info.name] = f
                gui.add_markdown(info.description)
                self.widgets[info.name] = {p.name: self._widget(gui, p) for p in fields}
        self.progress = gui.add_progress_bar(0.0)
        self.events = gui.add_markdown("")
        self.buttons = {label: gui.add_button(label, disabled=not infos)
                        for label in ("Start task", "Pause task", "Resume task", "Abort task")}
        self.task.on_update(lambda _e: self._show_params())
        self.buttons["Start task"].on_click(lambda e: self.start(client_of(e)))
        self.buttons["Pause task"].on_click(lambda e: self.pause(client_of(e)))
        self.buttons["Resume task"].on_click(lambda e: self.resume(client_of(e)))
        self.buttons["Abort task"].on_click(lambda e: self.abort(client_of(e)))

    @staticmethod
    def _widget(gui: viser.GuiApi, p: ParamField) -> Any:
        hint = p.description or None
        if p.kind in ("number", "integer") and not p.optional:
            default = p.default if p.default is not None else (p.minimum if p.minimum is not None else 0.0)
            return gui.add_number(p.name, float(default) if p.kind == "number" else int(default),
                                  min=p.minimum, max=p.maximum, step=1 if p.kind == "integer" else 0.01, hint=hint)
        if p.kind == "boolean":
            return gui.add_checkbox(p.name, bool(p.default), hint=hint)
        if p.kind == "vec3":
            return gui.add_text(p.name, _vec3_text(p.default), hint=f"x y z (m){'; empty: none' if p.optional else ''}"
                                f" — {p.description}")
        text = "" if p.default is None else str(p.default)
        return gui.add_text(p.name, text, hint=f"{p.description}{'; empty: none' if p.optional else ''}")

    def _show_params(self) -> None:
        for name, f in self.folders.items():
            f.visible = name == self.task.value

    # ----------------------------------------------------------------------------- form
    def params(self, name: str) -> dict[str, Any]:
        """The form's parameters for ``name`` (``ValueError`` names a field that cannot be read)."""
        out: dict[str, Any] = {}
        for p in self.fields.get(name, ()):
            w = self.widgets[name][p.name]
            if p.kind in ("number", "integer") and not p.optional:
                v = float(w.value)
                if not math.isfinite(v):
                    raise ValueError(f"{p.name} must be finite")
                out[p.name] = int(v) if p.kind == "integer" else v
            elif p.kind == "boolean":
                out[p.name] = bool(w.value)
            else:
                text = str(w.value).strip()
                if not text:
                    if p.required:
                        raise ValueError(f"{p.name} is required")
                    continue
                if p.kind == "vec3":
                    try:
                        xyz = [float(c) for c in text.replace(",", " ").split()]
                    except ValueError as exc:
                        raise ValueError(f"{p.name}: three numbers 'x y z', got {text!r}") from exc
                    if len(xyz) != 3 or not all(math.isfinite(c) for c in xyz):
                        raise ValueError(f"{p.name}: three finite numbers 'x y z', got {text!r}")
                    out[p.name] = xyz
                elif p.kind in ("number", "integer"):
                    try:
                        out[p.name] = float(text) if p.kind == "number" else int(text)
                    except ValueError as exc:
                        raise ValueError(f"{p.name}: not a number: {text!r}") from exc
                else:
                    out[p.name] = text
        return out

    # ----------------------------------------------------------------------------- handlers
    def start(self, client: viser.ClientHandle | None = None) -> CommandOutcome | None:
        if self.registry is None:
            return None
        name = str(self.task.value)
        try:
            params = self.params(name)
        except ValueError as exc:
            return self.ctx.reject(f"task {name}", str(exc), client)
        return self.ctx.send(f"task {name}", ca.StartTask(name, params), client)

    def pause(self, client: viser.ClientHandle | None = None) -> CommandOutcome | None:
        return None if self.registry is None else self.ctx.send("pause task", ca.PauseTask(), client)

    def resume(self, client: viser.ClientHandle | None = None) -> CommandOutcome | None:
        return None if self.registry is None else self.ctx.send("resume task", ca.ResumeTask(), client)

    def abort(self, client: viser.ClientHandle | None = None) -> CommandOutcome | None:
        """First abort: hover, land after the abort timeout; a second one lands at once (the loop decides)."""
        return None if self.registry is None else self.ctx.send("abort task", ca.AbortTask(), client)

    def refresh(self, snap: Snapshot) -> None:
        if self.registry is None:
            return
        t = snap.task
        extra = f" · phase {t.phase}" if t.phase else ""
        if t.paused:
            extra += f" · paused: {t.pause_reason}"
        if t.result:
            extra += f"  \n{t.result}"
        set_text(self.status, f"**{t.name or 'no task'}** · {t.status}{extra}")
        p = t.progress
        self.progress.value = 100.0 * min(max(p, 0.0), 1.0) if math.isfinite(p) else 0.0
        set_text(self.events, "  \n".join(t.events[-5:]))
