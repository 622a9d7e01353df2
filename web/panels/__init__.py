"""The dashboard's panels. Each one builds its GUI once (shared by every browser), acts only through
``PanelContext.send`` (the one ``CommandQueue``, exactly like REST) and refreshes its read-only
displays from the latest ``Snapshot`` in ``refresh`` (called by the dashboard's update thread).

Handlers are plain methods (``VehiclePanel.arm(client)``, ...) so the tests call them without a browser.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import viser

from groundstation.commands_api import Command, CommandOutcome, OutcomeStatus
from groundstation.settings import Settings
from groundstation.snapshot import SnapshotSource
from web.notify import Level, Notifier

log = logging.getLogger(__name__)


class CommandSink(Protocol):
    """What the panels need of ``groundstation.commands_api.CommandQueue``."""

    def call_blocking(self, command: Command, timeout_s: float = 5.0) -> CommandOutcome: ...


@dataclass
class PanelContext:
    server: viser.ViserServer
    commands: CommandSink
    snapshots: SnapshotSource
    settings: Settings
    notifier: Notifier
    timeout_s: float = 10.0  # longest wait for the loop's reply (a COMMAND_ACK round trip included)

    def send(self, label: str, command: Command, client: viser.ClientHandle | None = None) -> CommandOutcome:
        """Submit ``command`` and wait for its outcome (on a viser callback thread, never the loop's).

        A refused / invalid / failed outcome is shown to the browser that acted; OK shows briefly.
        """
        try:
            out = self.commands.call_blocking(command, timeout_s=self.timeout_s)
        except Exception as exc:  # the queue itself broke: tell the operator, never raise into viser
            out = CommandOutcome(OutcomeStatus.FAILED, f"could not submit: {exc!r}")
        if out.ok:
            self.notifier.to_client(client, label, out.detail or "done", Level.SUCCESS)
        else:
            where = f" [{out.field}]" if out.field else ""
            self.notifier.to_client(client, f"{label}: {out.status.value}", f"{out.detail}{where}", Level.ERROR)
        return out

    def reject(self, label: str, detail: str, client: viser.ClientHandle | None) -> CommandOutcome:
        """A form the dashboard itself refuses before sending (e.g. a NaN field): INVALID, nothing sent."""
        self.notifier.to_client(client, f"{label}: invalid", detail, Level.ERROR)
        return CommandOutcome(OutcomeStatus.INVALID, detail)


def client_of(event: object) -> viser.ClientHandle | None:
    """The browser behind a viser GUI event (None for synthetic events)."""
    return getattr(event, "client", None)


def fmt(x: float, digits: int = 2, unit: str = "") -> str:
    """A number for display; NaN / inf as an em dash."""
    if x != x or x in (float("inf"), float("-inf")):
        return "—"
    return f"{x:.{digits}f}{(' ' + unit) if unit else ''}"


def set_text(handle: viser.GuiMarkdownHandle | viser.GuiHtmlHandle, text: str) -> None:
    """Set a markdown/html element only when its text changed (re-rendering costs the update thread)."""
    if handle.content != text:
        handle.content = text
