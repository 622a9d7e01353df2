"""Operator notifications (viser ``add_notification``): to the client that acted, or to every client.

Failed commands (REFUSED / INVALID / FAILED outcomes, e.g. a denied COMMAND_ACK) go to the browser
that sent them; failsafes and warning/error events from the loop go to every connected browser.
Each notification is also kept in ``sent`` (bounded), which the headless tests read.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING

import viser

if TYPE_CHECKING:
    from viser._gui_api import LiteralColor  # viser's colour names (a type alias only)

log = logging.getLogger(__name__)


class Level(StrEnum):
    INFO = "info"
    SUCCESS = "success"
    WARNING = "warning"
    ERROR = "error"


_COLOUR: dict[Level, LiteralColor] = {Level.INFO: "blue", Level.SUCCESS: "green", Level.WARNING: "yellow",
                                      Level.ERROR: "red"}
_AUTO_CLOSE_S = {Level.INFO: 4.0, Level.SUCCESS: 3.0, Level.WARNING: 10.0, Level.ERROR: None}


@dataclass(frozen=True, slots=True)
class Notice:
    title: str
    body: str
    level: Level
    client_id: int | None  # None: broadcast


class Notifier:
    def __init__(self, server: viser.ViserServer | None, keep: int = 200) -> None:
        self._server = server
        self._lock = threading.Lock()
        self.sent: deque[Notice] = deque(maxlen=keep)

    def to_client(self, client: viser.ClientHandle | None, title: str, body: str, level: Level) -> None:
        """Notify one browser (``client`` None, e.g. a headless test: recorded and logged only)."""
        with self._lock:
            self.sent.append(Notice(title, body, level, None if client is None else client.client_id))
        (log.warning if level in (Level.WARNING, Level.ERROR) else log.info)("dashboard: %s: %s", title, body)
        if client is not None:
            _show(client, title, body, level)

    def broadcast(self, title: str, body: str, level: Level) -> None:
        with self._lock:
            self.sent.append(Notice(title, body, level, None))
        (log.warning if level in (Level.WARNING, Level.ERROR) else log.info)("dashboard: %s: %s", title, body)
        if self._server is None:
            return
        for client in list(self._server.get_clients().values()):
            _show(client, title, body, level)


def _show(client: viser.ClientHandle, title: str, body: str, level: Level) -> None:
    try:
        client.add_notification(title, body, auto_close_seconds=_AUTO_CLOSE_S[level], color=_COLOUR[level])
    except Exception:  # a client that just left: nothing to show it
        log.debug("notification to client %s failed", client.client_id, exc_info=True)
