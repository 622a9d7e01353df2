"""Readable plot axes on small ranges, for the dashboard's live plots and the recorder's PNGs.

A browser's number format (uPlot's default tick labels: at most 3 decimals) and a plain formatter read
"0 0 0 0" or "1.5 1.5 1.5" on a range of a few micrometres, and matplotlib's offset notation ("1e-5+1.5") is
easy to misread. ``display_scale`` picks, for the data's range, an offset and a power-of-1000 factor so that
the shown values span at least ``MIN_SPAN`` (ticks at >= 0.01 then: distinct labels with 3 decimals), and a
label that says what is shown: ``z - 1.50000 m, in um``. Ranges of ``MIN_SPAN`` or more are shown as they are.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

MIN_SPAN = 0.05  # shown units: below this, labels with 3 decimals repeat
_PREFIXES = ((1.0, ""), (1e3, "m"), (1e6, "u"), (1e9, "n"), (1e12, "p"))
_PREFIXABLE = ("m", "m/s", "m/s^2", "N", "rad", "rad/s", "s")


@dataclass(frozen=True, slots=True)
class DisplayScale:
    offset: float  # subtracted first, in the data's unit
    factor: float  # then multiplied by this
    unit: str  # of the shown values
    note: str  # for a title / axis label: "" when nothing is changed, else e.g. "z - 1.50000 m, in um"

    def apply(self, v: float) -> float:
        return (v - self.offset) * self.factor


def display_scale(values: Iterable[float], unit: str, name: str = "value") -> DisplayScale:
    """The offset and factor that make the finite ``values`` readable (identity for a wide or empty range)."""
    lo, hi = math.inf, -math.inf
    for v in values:
        if v == v and v not in (math.inf, -math.inf):
            lo = min(lo, v)
            hi = max(hi, v)
    if not lo <= hi:
        return DisplayScale(0.0, 1.0, unit, "")
    span = hi - lo
    if span >= MIN_SPAN:
        return DisplayScale(0.0, 1.0, unit, "")
    if span <= 0.0:  # flat: an offset only if the value itself would read badly (never: it is one number)
        return DisplayScale(0.0, 1.0, unit, "")
    factor, prefix = _PREFIXES[-1]
    for f, p in _PREFIXES:
        if span * f >= MIN_SPAN:
            factor, prefix = f, p
            break
    if unit not in _PREFIXABLE:
        prefix = ""
        shown_unit = f"{unit} x 1e-{round(math.log10(factor))}" if factor > 1.0 else unit
    else:
        shown_unit = f"{prefix}{unit}"
    mid = 0.5 * (lo + hi)
    offset = 0.0
    if abs(mid) > span:  # the values sit far from 0 compared with their spread: show them relative to an offset
        decimals = max(0, -math.floor(math.log10(span)) + 1)
        offset = round(mid, decimals)
    if offset == 0.0:
        note = f"{name} in {shown_unit}" if factor > 1.0 else ""
    else:
        note = f"{name} - {offset:.{max(0, -math.floor(math.log10(span)) + 1)}f} {unit}, in {shown_unit}"
    return DisplayScale(offset, factor, shown_unit, note)
