"""Choose the mocap source from the settings (``MocapConfig.kind``)."""

from __future__ import annotations

import time
from collections.abc import Callable

from groundstation.interfaces import MocapSource
from groundstation.mocap.config import MocapConfig, MocapKind


def make_mocap_source(cfg: MocapConfig, arrival_clock: Callable[[], float] = time.monotonic) -> MocapSource:
    """A ``MocapSource`` for ``cfg.kind``. Nothing is opened until ``start``; optional SDKs (qtm-rt,
    motioncapture) are imported only by the source that needs them, at ``start``."""
    if cfg.kind is MocapKind.UDP:
        from groundstation.mocap.udp import UdpMocapSource

        return UdpMocapSource(cfg, arrival_clock)
    if cfg.kind is MocapKind.QUALISYS:
        from groundstation.mocap.qualisys import QualisysSource

        return QualisysSource(cfg, arrival_clock)
    if cfg.kind is MocapKind.MOTIONCAPTURE:
        from groundstation.mocap.motioncapture_source import MotionCaptureSource, parse_address

        parse_address(cfg.address)  # fail now, with the reason, on a malformed address
        return MotionCaptureSource(cfg, arrival_clock)
    raise ValueError(f"unknown mocap kind {cfg.kind!r}")
