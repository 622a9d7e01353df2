"""Frame checks shared by every mocap source: duplicates, out-of-order, stale, rate and latency.

Everything derived uses the **mocap timestamps** (``t_mocap_s``); the arrival clock only measures
latency and staleness, and, with ``max_lead_s`` (the UDP receiver: anyone can send it a frame), bounds
the capture time. One ``FrameChecker`` per source, fed from the loop thread.

**The capture timeline** (``max_lead_s`` set; issue 16: one MCP1 datagram with a capture time 0.9 s ahead made the
receiver drop 126 genuine frames as out of order, then mocap_lost and a landing). The stream's clock offset
``o = t_capture - t_arrival`` is anchored by the stream (its upper envelope: the least-delayed frames; it follows
a drifting clock at most ``slew`` s/s, ``SLEW`` for real clocks; a lockstep simulation runs its capture
clock faster than real time):

* a frame whose capture time leads the prediction ``t_arrival + o`` by more than ``max_lead_s`` is dropped
  (``future``), and moves nothing;
* the stream is one sender's (the UDP source address that anchored it): frames from other senders are dropped
  (``foreign``) and move nothing, so no number of them, from however many addresses, holds the stream back;
* the ordering watermark (the stream's frames at or before it are duplicates or out of order) moves to a frame's
  capture time but never past the prediction of *now* (a frame ahead of the stream from a spoofed address);
* a new timeline (the mocap restarted, a sender restarted with another clock, the first anchor was forged) is
  taken only by agreement: ``agree_frames`` consecutive rejected frames consistent with each other (one sender,
  increasing capture times, offsets within ``max_lead_s``) while the current timeline is silent for at least
  ``quiet_s`` (2.5 frame periods, at least 30 ms). A stream that goes on is never displaced by frames of another
  timeline, however many.

Without ``max_lead_s`` (QTM, libmotioncapture: a connection of our own to a configured host) the older rules hold:
a capture time going back by more than ``RESTART_JUMP_S`` is a restart.
"""

from __future__ import annotations

import math
from collections import deque
from enum import StrEnum

from groundstation.messages import MocapStats

RESTART_JUMP_S = 1.0  # capture time going back by more than this = the mocap system restarted
SLEW = 1e-3  # how fast the anchored clock offset may follow the stream upward, s/s (clock drift: ~1e-5)
QUIET_MIN_S = 0.03  # a new timeline is taken only after the current one has been silent this long, s (at least)
_WRAP = 1 << 32


class Verdict(StrEnum):
    OK = "ok"
    DUPLICATE = "duplicate"  # same capture time as the last accepted frame (resent / duplicated datagram)
    OUT_OF_ORDER = "out_of_order"  # older than the last accepted frame: dropped
    STALE = "stale"  # older than the stale timeout on arrival (comparable clocks only): dropped
    FUTURE = "future"  # capture time ahead of the arrival clock's prediction by more than max_lead_s: dropped
    FOREIGN = "foreign"  # from another sender than the stream's (max_lead_s set): dropped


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

    def __init__(self, stale_timeout_s: float, clocks_comparable: bool = False, rate_window_s: float = 1.0,
                 max_lead_s: float | None = None, agree_frames: int = 3, slew: float = SLEW) -> None:
        self.stale_timeout_s = stale_timeout_s
        self.max_lead_s = max_lead_s
        self.agree_frames = agree_frames
        self.slew = slew
        self._offset = math.nan  # the anchored clock offset t_capture - t_arrival (NaN: none yet)
        self._wm = -math.inf  # the ordering watermark
        self._cand_n = 0  # the candidate timeline: consecutive rejected frames consistent with each other
        self._cand_t = -math.inf
        self._cand_o = math.nan
        self._cand_omax = -math.inf
        self._cand_sender: object = None
        self._sender: object = None  # the stream's sender (its frames alone move the watermark)
        self.future = 0
        self.foreign = 0
        self.clocks_comparable = clocks_comparable
        self.rate_window_s = rate_window_s
        self._t_window: deque[float] = deque()
        self._offsets: deque[float] = deque(maxlen=100)
        self._last_t: float = -math.inf
        self._last_arrival: float = -math.inf
        self._last_raw_frame: int | None = None
        self._last_frame_out = -1
        self.frames = 0
        self.bad_packets = 0
        self.duplicates = 0
        self.out_of_order = 0
        self.stale = 0
        self.restarts = 0

    def bad_packet(self) -> None:
        self.bad_packets += 1

    def check(self, frame_raw: int, t_mocap_s: float, t_arrival_s: float, sender: object = None
              ) -> tuple[Verdict, int]:
        """Classify one frame (from ``sender``: the UDP source address); for OK frames also return its unwrapped,
        strictly increasing number."""
        if not math.isfinite(t_mocap_s):
            self.bad_packets += 1
            return Verdict.OUT_OF_ORDER, -1
        if self.max_lead_s is not None:
            rejected = self._timeline(t_mocap_s, t_arrival_s, self.max_lead_s, sender)
            if rejected is not None:
                return rejected, -1
        elif t_mocap_s == self._last_t:
            self.duplicates += 1
            return Verdict.DUPLICATE, -1
        elif t_mocap_s < self._last_t:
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

    def _timeline(self, t: float, t_arrival: float, max_lead: float, sender: object) -> Verdict | None:
        """The capture timeline's verdict (see the module doc): None to accept the frame (and it moved the
        watermark, or anchored a new timeline), else why it is dropped."""
        o = t - t_arrival
        off = self._offset
        if off != off:  # nothing anchored yet: the first frame anchors (a forged one is replaced by agreement)
            self._anchor(t, t_arrival, o, sender)
            return None
        lead = o - off
        same = sender == self._sender
        if t == self._last_t and same:
            self.duplicates += 1
            return Verdict.DUPLICATE
        if same and lead <= max_lead and t > self._wm:
            rise = self.slew * (t_arrival - self._last_arrival)
            if o > off:
                self._offset = off = o if o - off <= rise else off + rise
            self._wm = t if t < t_arrival + off else t_arrival + off
            self._cand_n = 0
            return None
        verdict = Verdict.FUTURE if lead > max_lead else (Verdict.OUT_OF_ORDER if same else Verdict.FOREIGN)
        # a candidate for a new timeline: consistent with the previous rejected frame (the same sender)?
        if self._cand_n > 0 and sender == self._cand_sender and t > self._cand_t \
                and abs(o - self._cand_o) <= max_lead:
            self._cand_n += 1
            self._cand_omax = max(self._cand_omax, o)
        else:
            self._cand_n, self._cand_omax = 1, o
        self._cand_t, self._cand_o, self._cand_sender = t, o, sender
        if self._cand_n >= self.agree_frames and t_arrival - self._last_arrival >= self._quiet_s():
            self.restarts += 1  # the stream is on another timeline now (restarted, or the old anchor was forged)
            self._t_window.clear()
            self._offsets.clear()
            self._anchor(t, t_arrival, self._cand_omax, sender)
            return None
        if verdict is Verdict.FUTURE:
            self.future += 1
        elif verdict is Verdict.FOREIGN:
            self.foreign += 1
        else:
            self.out_of_order += 1
        return verdict

    def _anchor(self, t: float, t_arrival: float, offset: float, sender: object) -> None:
        self._sender = sender
        self._offset = offset
        self._wm = t if t < t_arrival + offset else t_arrival + offset
        self._cand_n = 0

    def _quiet_s(self) -> float:
        w = self._t_window
        if len(w) >= 2 and w[-1] > w[0]:
            return max(QUIET_MIN_S, 2.5 * (w[-1] - w[0]) / (len(w) - 1))
        return QUIET_MIN_S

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
                          latency_excess_ms=excess, age_s=age, future=self.future,
                          foreign=self.foreign, clocks_comparable=self.clocks_comparable)
