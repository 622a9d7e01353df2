"""Data panel: recording start/stop (the loop's recorder, via the command queue), and the list of
recordings in the data directory with downloads of each CSV and of the files beside it: the MAVLink traffic
(``.tlog``: QGroundControl / MAVProxy / MAVExplorer / pymavlink), the MCAP (Foxglove), the plot (PNG) and the
summary (JSON). The "files" table lists, for each CSV, which of these exist and their sizes.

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
# the files beside a recording's CSV: (suffix, column heading of the files table)
COMPANIONS = ((".tlog", "tlog"), (".mcap", "mcap"), (".png", "plot"), (".summary.json", "summary"))
IDLE_RESCAN = 50  # panel refreshes (5 Hz: 10 s) between rescans of the data directory while not recording
MAX_LISTED = 30  # rows of the files table (the newest by name; the dropdown holds every recording)


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.0f} kB" if n >= 1e3 else f"{n} B"


def files_table(store: RecordingStore, csvs: list[Path]) -> str:
    """A markdown table: each recording (CSV) and the files beside it (size, or — when absent)."""
    if not csvs:
        return "no recordings in the data directory yet"
    head = "| recording | csv | " + " | ".join(h for _, h in COMPANIONS) + " |"
    rows = [head, "|" + " --- |" * (2 + len(COMPANIONS))]
    shown = csvs[-MAX_LISTED:]
    for p in shown:
        stem = p.name.removesuffix(".csv")
        cells = []
        for suffix, _ in ((".csv", ""), *COMPANIONS):
            q = store.path_of(stem + suffix)
            try:
                cells.append(_size(q.stat().st_size) if q is not None else "—")
            except OSError:  # removed meanwhile
                cells.append("—")
        rows.append(f"| {stem} | " + " | ".join(cells) + " |")
    more = f"\n\n({len(csvs) - len(shown)} older recordings in the list above)" if len(csvs) > len(shown) else ""
    return "\n".join(rows) + more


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
        self.tlog_button = gui.add_button("Download MAVLink log (.tlog)", icon=viser.Icon.DOWNLOAD,
                                          hint="the MAVLink traffic: QGroundControl, MAVProxy, MAVExplorer, pymavlink")
        self.mcap_button = gui.add_button("Download MCAP (.mcap)", icon=viser.Icon.DOWNLOAD,
                                          hint="the recording for Foxglove (3D panel, plots)")
        self.png_button = gui.add_button("Download plot (PNG)", icon=viser.Icon.DOWNLOAD)
        self.json_button = gui.add_button("Download summary (JSON)", icon=viser.Icon.DOWNLOAD)
        self.table = gui.add_markdown("")
        self._last_key: tuple[object, ...] | None = None
        self._idle_refreshes = 0
        self.start_button.on_click(lambda e: self.start(client_of(e)))
        self.stop_button.on_click(lambda e: self.stop(client_of(e)))
        self.refresh_button.on_click(lambda _e: self.refresh_list())
        self.csv_button.on_click(lambda e: self.download(".csv", client_of(e)))
        self.tlog_button.on_click(lambda e: self.download(".tlog", client_of(e)))
        self.mcap_button.on_click(lambda e: self.download(".mcap", client_of(e)))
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
        csvs = self.store.list()
        names = tuple(p.name for p in csvs) or ("—",)
        current = self.files.value
        self.files.options = names
        self.files.value = current if current in names else names[-1]
        set_text(self.table, files_table(self.store, csvs))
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
        # the files table follows the recorder: a recording started (its files appear) or its writer progressed
        # after the stop (the tlog and MCAP closed: their final sizes); and every IDLE_RESCAN refreshes while idle
        # (the plot and summary are written last). Not while recording: the rows change at every tick.
        key = (True, r.path) if r.recording else (False, r.path, r.rows, r.tlog_frames, r.mcap_rows, r.error,
                                                  r.logs_error)
        self._idle_refreshes = 0 if r.recording else self._idle_refreshes + 1
        if key != self._last_key or (not r.recording and self._idle_refreshes % IDLE_RESCAN == 0):
            if self._last_key is not None:
                self.refresh_list()
            self._last_key = key
        state = "**recording**" if r.recording else "idle"
        err = f" · ⚠ {r.error}" if r.error else ""
        set_text(self.status, (f"recorder {state} · {Path(r.path).name or '—'} · {r.rows} rows · "
                               f"dropped {r.dropped_rows}{err}"))
