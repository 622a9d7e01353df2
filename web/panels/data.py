"""Data panel: recording start/stop (the loop's recorder, via the command queue), and the list of
recordings in the data directory with downloads of each CSV, its plot (PNG) and summary (JSON).

Listing/reading files is not loop state: it goes through a ``RecordingStore`` (the runtime's
``Recorder`` has ``list``/``path_of``; the default scans ``settings.data_dir``). Downloads are sent
to the browser that asked (viser ``send_file_download``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Protocol

import viser

from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.snapshot import Snapshot
from web.notify import Level
from web.panels import PanelContext, client_of, set_text

_NAME = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
MAX_DOWNLOAD_BYTES = 200 * 1024 * 1024


class RecordingStore(Protocol):
    def list(self) -> list[Path]: ...
    def path_of(self, name: str) -> Path | None: ...


class DirectoryStore:
    """Recordings (``*.csv``) in one directory; ``path_of`` accepts plain names only (no path tricks)."""

    def __init__(self, directory: Path) -> None:
        self._dir = Path(directory)

    def list(self) -> list[Path]:
        return sorted(self._dir.glob("*.csv")) if self._dir.is_dir() else []

    def path_of(self, name: str) -> Path | None:
        if not re.match(r"^[A-Za-z0-9_.-]{1,80}$", name) or name.startswith("."):
            return None
        p = self._dir / name
        return p if p.is_file() else None


class DataPanel:
    def __init__(self, ctx: PanelContext, store: RecordingStore) -> None:
        self.ctx = ctx
        self.store = store
        gui = ctx.server.gui
        self.status = gui.add_markdown("recorder: —")
        self.name = gui.add_text("name (empty: timestamp)", "", hint="letters, digits, _ . - (max 64)")
        self.start_button = gui.add_button("Start recording", color="red", icon=viser.Icon.PLAYER_RECORD)
        self.stop_button = gui.add_button("Stop recording", icon=viser.Icon.PLAYER_STOP)
        self.files = gui.add_dropdown("recording", ("—",))
        self.refresh_button = gui.add_button("Refresh list", icon=viser.Icon.REFRESH)
        self.csv_button = gui.add_button("Download CSV", icon=viser.Icon.DOWNLOAD)
        self.png_button = gui.add_button("Download plot (PNG)", icon=viser.Icon.DOWNLOAD)
        self.json_button = gui.add_button("Download summary (JSON)", icon=viser.Icon.DOWNLOAD)
        self.start_button.on_click(lambda e: self.start(client_of(e)))
        self.stop_button.on_click(lambda e: self.stop(client_of(e)))
        self.refresh_button.on_click(lambda _e: self.refresh_list())
        self.csv_button.on_click(lambda e: self.download(".csv", client_of(e)))
        self.png_button.on_click(lambda e: self.download(".png", client_of(e)))
        self.json_button.on_click(lambda e: self.download(".summary.json", client_of(e)))
        self.refresh_list()

    def start(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        name = str(self.name.value).strip() or None
        if name is not None and not _NAME.match(name):
            return self.ctx.reject("record", f"name {name!r}: use letters, digits, _ . - (max 64)", client)
        return self.ctx.send("start recording", ca.RecorderStart(name), client)

    def stop(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        out = self.ctx.send("stop recording", ca.RecorderStop(), client)
        self.refresh_list()
        return out

    def refresh_list(self) -> tuple[str, ...]:
        names = tuple(p.name for p in self.store.list()) or ("—",)
        current = self.files.value
        self.files.options = names
        self.files.value = current if current in names else names[-1]
        return names

    def download(self, suffix: str, client: viser.ClientHandle | None) -> bytes | None:
        """Send ``<selected stem><suffix>`` to the browser (returns the bytes; None when missing)."""
        sel = str(self.files.value)
        if not sel.endswith(".csv"):
            self.ctx.notifier.to_client(client, "download", "no recording selected", Level.WARNING)
            return None
        name = sel.removesuffix(".csv") + suffix
        p = self.store.path_of(name)
        if p is None:
            self.ctx.notifier.to_client(client, "download", f"{name} does not exist (yet)", Level.WARNING)
            return None
        size = p.stat().st_size
        if size > MAX_DOWNLOAD_BYTES:
            self.ctx.notifier.to_client(client, "download", f"{name} is {size / 1e6:.0f} MB: use REST "
                                        f"GET /recorder/{name}", Level.WARNING)
            return None
        data = p.read_bytes()
        if client is not None:
            client.send_file_download(name, data, save_immediately=True)
        return data

    def refresh(self, snap: Snapshot) -> None:
        r = snap.recorder
        state = "**recording**" if r.recording else "idle"
        err = f" · ⚠ {r.error}" if r.error else ""
        set_text(self.status, (f"recorder {state} · {Path(r.path).name or '—'} · {r.rows} rows · "
                               f"dropped {r.dropped_rows}{err}"))
