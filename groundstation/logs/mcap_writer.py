"""A recording as MCAP (https://mcap.dev, ``mcap`` on PyPI) with JSON schemas, laid out for Foxglove.

Written by the recorder's writer thread from the same snapshots, in the same order, as the CSV rows (never on the
control loop's thread). Channels (message encoding ``json``, schema encoding ``jsonschema``):

* ``/row`` (``groundstation.RecordingRow``): every CSV column of the row, same names and units (NaN as null),
  so Foxglove's Plot panel plots e.g. ``/row.p_com_z_m`` against ``/row.p_ref_z_m``;
* ``/tf`` (``foxglove.FrameTransform``): ``world`` -> ``vehicle`` (the mocap body), and ``world`` -> each
  tracked load / target body: Foxglove's 3D panel draws the frames;
* ``/vehicle/pose``, ``/com/pose``, ``/eef/pose``, ``/reference/pose`` (``foxglove.PoseInFrame``, frame
  ``world``): vehicle, robot CoM, end effector, CoM reference (yaw from the reference yaw);
* ``/bodies/<name>/pose`` (``foxglove.PoseInFrame``): loads and targets seen by the mocap system;
* ``/events`` (``foxglove.Log``): the loop's events (state changes, failsafes, refusals, vehicle texts).

Frames are world ENU (x east, y north, z up), as everywhere in the ground station. Message times: the snapshot's
loop time ``t_s`` mapped to the wall clock by one offset taken at the first row (``time_offset_s`` in the
``groundstation`` metadata record), so the MCAP lines up with the ``.tlog``'s wall-clock stamps; ``/row`` keeps
``t_s`` itself.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

from groundstation.snapshot import EventLevel, Snapshot

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
                       "translation": _VEC3, "rotation": _QUAT}},
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer", "description": "1 debug .. 5 fatal"},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer"}}},
}
_LOG_LEVEL = {EventLevel.INFO: 2, EventLevel.WARNING: 3, EventLevel.ERROR: 4}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def row_schema(header: Sequence[str], kinds: Sequence[str]) -> dict[str, Any]:
    """JSON schema of ``/row``: one property per CSV column (``kinds``: 'number', 'integer' or 'string')."""
    return {"title": "groundstation.RecordingRow", "type": "object",
            "description": "one CSV row of a ground-station recording (column names carry their unit)",
            "properties": {h: {"type": [k, "null"] if k == "number" else k}
                           for h, k in zip(header, kinds, strict=True)}}


def _num(v: float) -> float | None:
    return v if v == v and v not in (math.inf, -math.inf) else None


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _vec(p: Sequence[float]) -> dict[str, float | None]:
    return {"x": _num(p[0]), "y": _num(p[1]), "z": _num(p[2])}


def _quat(q_wxyz: Sequence[float]) -> dict[str, float | None]:
    return {"x": _num(q_wxyz[1]), "y": _num(q_wxyz[2]), "z": _num(q_wxyz[3]), "w": _num(q_wxyz[0])}


def _yaw_quat(yaw: float) -> dict[str, float | None]:
    if not math.isfinite(yaw):
        return dict(_IDENTITY)
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def _finite3(p: Sequence[float] | None) -> bool:
    return p is not None and all(math.isfinite(v) for v in p)


class McapRecording:
    """One MCAP file, written by one thread (the recorder's writer): ``write(snap, values)`` per CSV row, then
    ``close``. Raises ``OSError`` on a disk error (the recorder then stops the MCAP, keeps the CSV)."""

    def __init__(self, path: Path, header: Sequence[str], kinds: Sequence[str], chunk_size: int = 256 * 1024) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self._fh: BinaryIO = open(self.path, "xb")  # noqa: SIM115 - closed by close()
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="groundstation")
        self._schema_ids = {name: self._w.register_schema(name=name, encoding="jsonschema",
                                                          data=json.dumps(sch).encode())
                            for name, sch in SCHEMAS.items()}
        row_id = self._w.register_schema(name="groundstation.RecordingRow", encoding="jsonschema",
                                         data=json.dumps(row_schema(header, kinds)).encode())
        self._header = tuple(header)
        self._channels: dict[str, int] = {"/row": self._w.register_channel("/row", "json", row_id)}
        for topic, schema in (("/tf", "foxglove.FrameTransform"), ("/vehicle/pose", "foxglove.PoseInFrame"),
                              ("/com/pose", "foxglove.PoseInFrame"), ("/eef/pose", "foxglove.PoseInFrame"),
                              ("/reference/pose", "foxglove.PoseInFrame"), ("/events", "foxglove.Log")):
            self._channels[topic] = self._w.register_channel(topic, "json", self._schema_ids[schema])
        self._offset_s: float | None = None  # wall - loop time, from the first row
        self._last_event: tuple[float, str] | None = None
        self.rows = 0
        self.messages = 0

    def _channel(self, topic: str, schema: str) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._w.register_channel(topic, "json", self._schema_ids[schema])
        return ch

    def _add(self, topic: str, t_ns: int, msg: dict[str, Any], seq: int) -> None:
        self._w.add_message(channel_id=self._channels[topic], log_time=t_ns, publish_time=t_ns, sequence=seq,
                            data=json.dumps(msg, allow_nan=False).encode())
        self.messages += 1

    def write(self, snap: Snapshot, values: Sequence[object]) -> None:
        """One CSV row (``values``: the row's values, as ``recorder.COLUMNS`` gets them) and the poses of it."""
        if self._offset_s is None:
            self._offset_s = time.time() - snap.t_s
            self._w.add_metadata("groundstation", {"time_offset_s": repr(self._offset_s),
                                                   "frames": "world ENU (x east, y north, z up), body FLU",
                                                   "csv": self.path.with_suffix(".csv").name})
        t_ns = int(round((snap.t_s + self._offset_s) * 1e9))
        seq = snap.seq & 0xFFFFFFFF
        ts = _stamp(t_ns)
        row = {h: (_num(v) if isinstance(v, float) else v) for h, v in zip(self._header, values, strict=True)}
        self._add("/row", t_ns, row, seq)
        self.rows += 1
        v = snap.vehicle
        if v is not None and _finite3(v.p_m):
            self._add("/tf", t_ns, {"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "vehicle",
                                    "translation": _vec(v.p_m), "rotation": _quat(v.q_wxyz)}, seq)
            self._pose("/vehicle/pose", t_ns, ts, v.p_m, _quat(v.q_wxyz), seq)
        if snap.com is not None and _finite3(snap.com.p_m):
            self._pose("/com/pose", t_ns, ts, snap.com.p_m, _quat(v.q_wxyz) if v is not None else _IDENTITY, seq)
        if _finite3(snap.p_eef_m):
            assert snap.p_eef_m is not None
            self._pose("/eef/pose", t_ns, ts, snap.p_eef_m, dict(_IDENTITY), seq)
        ref = snap.reference
        if ref is not None and _finite3(ref.p_m):
            self._pose("/reference/pose", t_ns, ts, ref.p_m, _yaw_quat(ref.yaw_rad), seq)
        for b in snap.bodies:
            if b.tracked and _finite3(b.p_m):
                name = "".join(c if c.isalnum() or c in "_-" else "_" for c in b.name) or f"body{b.body_id}"
                self._channel(f"/bodies/{name}/pose", "foxglove.PoseInFrame")
                self._pose(f"/bodies/{name}/pose", t_ns, ts, b.p_m, _quat(b.q_wxyz), seq)
                self._add("/tf", t_ns, {"timestamp": ts, "parent_frame_id": "world", "child_frame_id": name,
                                        "translation": _vec(b.p_m), "rotation": _quat(b.q_wxyz)}, seq)
        self._events(snap)

    def _pose(self, topic: str, t_ns: int, ts: dict[str, int], p: Sequence[float], q: dict[str, Any],
              seq: int) -> None:
        self._add(topic, t_ns, {"timestamp": ts, "frame_id": "world", "pose": {"position": _vec(p), "orientation": q}},
                  seq)

    def _events(self, snap: Snapshot) -> None:
        """The snapshot's events newer than the last one written (the log is append-only and in time order)."""
        ev = snap.events
        if not ev:
            return
        last = self._last_event
        start = 0
        if last is not None:
            for i in range(len(ev) - 1, -1, -1):
                if (ev[i].t_s, ev[i].text) == last:
                    start = i + 1
                    break
            else:
                start = next((i for i, e in enumerate(ev) if e.t_s > last[0]), len(ev))
        assert self._offset_s is not None
        for e in ev[start:]:
            t_ns = int(round((e.t_s + self._offset_s) * 1e9))
            self._add("/events", t_ns, {"timestamp": _stamp(t_ns), "level": _LOG_LEVEL.get(e.level, 2),
                                        "message": e.text, "name": "groundstation", "file": "", "line": 0}, 0)
        self._last_event = (ev[-1].t_s, ev[-1].text)

    def close(self) -> None:
        """Write the summary (index, statistics) and close; raises OSError on a disk error."""
        try:
            self._w.finish()  # type: ignore[no-untyped-call]
        finally:
            self._fh.close()


def column_kinds(sample: Sequence[object]) -> list[str]:
    """JSON schema types of a row's values (bool/int -> integer, float -> number, else string)."""
    return ["integer" if isinstance(v, int) else "number" if isinstance(v, float) else "string" for v in sample]


