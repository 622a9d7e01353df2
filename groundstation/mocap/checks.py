"""Frame checks shared by every mocap source: duplicates, out-of-order, stale, rate and latency.

Everything derived uses the **mocap timestamps** (``t_mocap_s``); the arrival clock only measures
latency and staleness. One ``FrameChecker`` per source, fed from the loop thread.
"""

from __future__ import annotations

import math
from collections import deque
from enum import StrEnum

from groundstation.messages import MocapStats

RESTART_JUMP_S = 1.0  # capture time going back by more than this = the mocap system restarted
_WRAP = 1 << 32


class Verdict(StrEnum):
    OK = "ok"
    DUPLICATE = "duplicate"  # same capture time as the last accepted frame (resent / duplicated datagram)
    OUT_OF_ORDER = "out_of_order"  # older than the last accepted frame: dropped
    STALE = "stale"  # older than the stale timeout on arrival (comparable clocks only): dropped


class FrameChecker:
    """Classifies each incoming frame and keeps the statistics of ``MocapStats``.

    * rate: accepted frames over the last ``rate_window_s`` of **mocap** time; 0 once no frame has arrived for a
      whole window (arrival clock), so a dead stream never shows the rate it had before it stopped;
    * latency: mean (arrival - capture) over the last 100 frames when the clocks are comparable;
      otherwise ``latency_excess_ms``: the latest (arrival - capture) above the smallest seen in the
      window (network / processing delay on top of the best case; the clock offset cancels);
    * stale: episodes of no accepted frame for longer than ``stale_timeout_s`` (arrival clock), plus
      frames already older than that on arrival (comparable clocks only).
    """

    def __init__(self, stale_timeout_s: float, clocks_comparable: bool = False, rate_window_s: float = 1.0) -> None:
        self.stale_timeout_s = stale_timeout_s
        self.clocks_comparable = clocks_comparable
        self.rate_window_s = rate_window_s
        self._t_window: deque[float] = deque()
        self._offsets: deque[float] = deque(maxlen=100)
        self._last_t: float = -math.inf
        self._last_arrival: float = -math.inf
        self._last_raw_frame: int | None = None
        self._frame_offset = 0
        self._last_frame_out = -1
        self.frames = 0
        self.bad_packets = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.stale = 0
        self.restarts = 0

    def bad_packet(self) -> None:
        self.bad_packets += 1

    def check(self, frame_raw: int, t_mocap_s: float, t_arrival_s: float) -> tuple[Verdict, int]:
        """Classify one frame; for OK frames also return its unwrapped, strictly increasing number."""
        if not math.isfinite(t_mocap_s):
            self.bad_packets += 1
            return Verdict.OUT_OF_ORDER, -1
        if t_mocap_s == self._last_t:
            self.duplicates += 1
            return Verdict.DUPLICATE, -1
        if t_mocap_s < self._last_t:
            if self._last_t - t_mocap_s <= RESTART_JUMP_S:
                self.out_of_order += 1
                return Verdict.OUT_OF_ORDER, -1
            self.restarts += 1  # capture clock restarted: start over
            self._t_window.clear()
            self._offsets.clear()
        offset = t_arrival_s - t_mocap_s
        if self.clocks_comparable and offset > self.stale_timeout_s:
            self.stale += 1
            return Verdict.STALE, -1
        if t_arrival_s - self._last_arrival > self.stale_timeout_s and self.frames > 0:
            self.stale += 1  # a gap: one stale episode just ended
        self._last_t = t_mocap_s
        self._last_arrival = t_arrival_s
        self._offsets.append(offset)
        w = self._t_window
        w.append(t_mocap_s)
        while w and w[0] < t_mocap_s - self.rate_window_s:
            w.popleft()
        self.frames += 1
        return Verdict.OK, self._unwrap(frame_raw)

    def _unwrap(self, raw: int) -> int:
        if self._last_raw_frame is not None:
            step = (raw - self._last_raw_frame) % _WRAP
            out = self._last_frame_out + (step if 0 < step < _WRAP // 2 else 1)
        else:
            out = raw
        self._last_raw_frame = raw
        self._last_frame_out = out
        return out

    def is_stale(self, now_arrival_s: float) -> bool:
        return now_arrival_s - self._last_arrival > self.stale_timeout_s

    def stats(self, now_arrival_s: float | None = None) -> MocapStats:
        w = self._t_window
        rate = (len(w) - 1) / (w[-1] - w[0]) if len(w) >= 2 and w[-1] > w[0] else 0.0
        if now_arrival_s is not None and now_arrival_s - self._last_arrival > self.rate_window_s:
            rate = 0.0  # nothing arrived for a whole window: the window's old rate is not the stream's rate now
        lat = math.nan
        excess = math.nan
        if self._offsets:
            if self.clocks_comparable:
                lat = 1000.0 * sum(self._offsets) / len(self._offsets)
            excess = 1000.0 * (self._offsets[-1] - min(self._offsets))
        age = math.inf if now_arrival_s is None or self.frames == 0 else now_arrival_s - self._last_arrival
        return MocapStats(frames=self.frames, rate_hz=rate, latency_ms=lat, bad_packets=self.bad_packets,
                          duplicates=self.duplicates, out_of_order=self.out_of_order, stale=self.stale,
                          latency_excess_ms=excess, age_s=age, clocks_comparable=self.clocks_comparable)
