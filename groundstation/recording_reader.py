"""Reading a recorder CSV back, including one cut short by a crash (kill -9, power loss).

The recorder (groundstation/recorder.py) flushes and fsyncs at least every second, so after a crash the
file holds every row up to the last flush, possibly followed by **one partial row** (the OS wrote part of a
buffer). ``read_recording`` returns the complete rows and says whether a partial tail was dropped; a row is
complete when it ends with a newline and has as many fields as the header.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path


class RecordingError(ValueError):
    """Not a recorder CSV (no header), or a damaged row in the middle of the file."""


@dataclass(frozen=True, slots=True)
class Recording:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    partial_tail: bool  # a last, incomplete row was dropped (the file was cut by a crash)

    def column(self, name: str) -> list[float]:
        """One numeric column (NaN for empty / non-numeric cells)."""
        i = self.header.index(name)
        out = []
        for r in self.rows:
            try:
                out.append(float(r[i]))
            except ValueError:
                out.append(math.nan)
        return out


def read_recording(path: Path) -> Recording:
    data = path.read_bytes()
    text = data.decode("utf-8", errors="replace")
    partial = bool(text) and not text.endswith("\n")
    body = text if not partial else text[: text.rfind("\n") + 1]
    rows = list(csv.reader(io.StringIO(body)))
    if not rows:
        raise RecordingError(f"{path.name}: no header")
    header = tuple(rows[0])
    good: list[tuple[str, ...]] = []
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(header):
            raise RecordingError(f"{path.name}: line {k} has {len(r)} fields, the header {len(header)}")
        good.append(tuple(r))
    return Recording(header, tuple(good), partial)
