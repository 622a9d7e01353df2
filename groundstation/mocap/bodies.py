"""Naming the bodies of a frame by the settings, and filling in configured bodies a frame lacks."""

from __future__ import annotations

import logging
from collections.abc import Callable

from groundstation.messages import MocapFrame, MocapPose
from groundstation.mocap.config import MocapConfig
from groundstation.mocap.convert import NAN3, NAN4

log = logging.getLogger(__name__)


def deliver(frame: MocapFrame, on_frame: Callable[[MocapFrame], None] | None) -> MocapFrame:
    """Hand ``frame`` to the consumer (if any) and return it. The consumer's exception is logged, never raised: its
    bug must not kill the receiver."""
    if on_frame is not None:
        try:
            on_frame(frame)
        except Exception:
            log.exception("mocap on_frame callback failed")
    return frame


class BodyTable:
    """The configured bodies: id <-> name. Frames always carry every configured body (untracked when
    the mocap system did not report it), followed by any unconfigured ones it sent."""

    def __init__(self, cfg: MocapConfig) -> None:
        self._by_id = {b.id: b.name for b in cfg.bodies}
        self._by_name = {b.name: b.id for b in cfg.bodies}
        self._order = tuple(b.id for b in cfg.bodies)

    def id_for_name(self, name: str, fallback_id: int) -> int:
        return self._by_name.get(name, fallback_id)

    def resolve(self, body_id: int, name: str) -> tuple[int, str]:
        """A body as the mocap system sent it -> (id, name) per the settings: by id first, then by name;
        unconfigured bodies keep what they were sent as."""
        cfg_name = self._by_id.get(body_id)
        if cfg_name is not None:
            return body_id, cfg_name
        cfg_id = self._by_name.get(name)
        if cfg_id is not None:
            return cfg_id, name
        return body_id, name

    def assemble(self, frame: int, t_mocap_s: float, t_arrival_s: float,
                 poses: list[MocapPose]) -> MocapFrame:
        seen = {p.body_id for p in poses}
        missing = [MocapPose(bid, self._by_id[bid], frame, t_mocap_s, t_arrival_s, NAN3, NAN4, tracked=False)
                   for bid in self._order if bid not in seen]
        configured = {bid: i for i, bid in enumerate(self._order)}
        ordered = sorted(poses + missing, key=lambda p: configured.get(p.body_id, len(configured) + p.body_id))
        return MocapFrame(frame=frame, t_mocap_s=t_mocap_s, t_arrival_s=t_arrival_s, bodies=tuple(ordered))
