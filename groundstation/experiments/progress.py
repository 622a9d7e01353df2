"""A progress bar on stderr: redrawn in place on a terminal, plain lines (at most every 10 %) otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Progress of several named jobs, each from 0 to its total (simulated seconds, for the experiments)."""

    def __init__(self, title: str, totals: dict[str, float], stream: TextIO | None = None,
                 enabled: bool = True) -> None:
        self.title = title
        self.totals = {k: max(v, 1e-9) for k, v in totals.items()}
        self.done = dict.fromkeys(totals, 0.0)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1
        self._last_draw = 0.0
        self._t0 = time.monotonic()

    def fraction(self) -> float:
        total = sum(self.totals.values())
        return sum(min(self.done[k], self.totals[k]) for k in self.totals) / total

    def update(self, job: str, value: float) -> None:
        if job in self.done:
            self.done[job] = max(self.done[job], value)
        self._draw()

    def finish(self, job: str) -> None:
        if job in self.done:
            self.done[job] = self.totals[job]
        self._draw()

    def close(self) -> None:
        if self.enabled and self.tty:
            self._draw(force=True)
            self.stream.write("\n")
            self.stream.flush()

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        f = self.fraction()
        elapsed = time.monotonic() - self._t0
        if self.tty:
            now = time.monotonic()
            if not force and now - self._last_draw < 0.1 and f < 1.0:
                return
            self._last_draw = now
            width = 30
            fill = int(round(f * width))
            jobs = " ".join(f"{k}:{int(100 * min(1.0, self.done[k] / self.totals[k])):3d}%" for k in self.totals)
            self.stream.write(f"\r{self.title} [{'#' * fill}{'.' * (width - fill)}] {100 * f:5.1f}% "
                              f"{elapsed:5.1f}s  {jobs}")
            self.stream.flush()
        else:
            decile = int(f * 10 + 1e-9)
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(f"{self.title}: {10 * decile:3d}% ({elapsed:.1f} s)\n")
                self.stream.flush()
