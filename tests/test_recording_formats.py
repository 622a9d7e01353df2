"""A recording's ``.tlog`` and ``.mcap`` beside its CSV (issue 18: the ecosystem's log formats).

A real flight (the fake vehicle in lockstep over real MAVLink and MCP1 sockets, the ground station's runtime as in
a flight) is recorded; the files are read back with pymavlink's ``mavutil`` and the ``mcap`` reader, and every CSV
row and every MAVLink frame is checked against them. Disk errors in either writer are reported, not raised, and
the CSV goes on.
"""

from __future__ import annotations

import csv
import json
import math
import struct
import time
from pathlib import Path

import pytest
from test_closed_loop_sim import Flight, fly

from groundstation import commands_api as ca
from groundstation.logs.tlog import TlogWriter
from groundstation.recorder import HEADER, Recorder
from groundstation.snapshot import Snapshot


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _same(text: str, value: object) -> bool:
    """A CSV cell against the MCAP /row value (NaN/inf are null in JSON)."""
    if value is None:
        return text in ("nan", "inf", "-inf")
    if isinstance(value, bool):
        return False
    if isinstance(value, int | float) and not isinstance(value, bool):
        try:
            return float(text) == float(value)
        except ValueError:
            return False
    return text == value


def _mcap(path: Path) -> tuple[dict[str, list[dict]], dict[str, str], dict[str, list[int]]]:
    from mcap.reader import make_reader

    topics: dict[str, list[dict]] = {}
    schemas: dict[str, str] = {}
    times: dict[str, list[int]] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema is not None and schema.encoding == "jsonschema"
            json.loads(schema.data)  # a valid JSON schema document
            schemas[channel.topic] = schema.name
            topics.setdefault(channel.topic, []).append(json.loads(message.data))
            times.setdefault(channel.topic, []).append(message.log_time)
    return topics, schemas, times


def _tlog(path: Path) -> list[tuple[float, object]]:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        out.append((m._timestamp, m))
    conn.close()
    return out


def _raw_tlog_records(path: Path) -> int:
    """Records in the tlog by its framing (8-byte stamp, then one MAVLink 1/2 frame), independent of pymavlink."""
    data = path.read_bytes()
    i = n = 0
    while i < len(data):
        magic = data[i + 8]
        length = data[i + 9]
        if magic == 0xFD:
            incompat = data[i + 10]
            size = 12 + length + (13 if incompat & 1 else 0)
        else:
            assert magic == 0xFE, (i, magic)
            size = 8 + length
        i += 8 + size
        n += 1
    assert i == len(data)
    return n


def test_a_flight_recording_has_a_tlog_and_an_mcap_holding_every_row_and_frame(tmp_path: Path) -> None:
    walls: dict[str, float] = {}

    async def script(f: Flight) -> None:
        await f.until(lambda s: s.supervisor.state.value == "ready", 30.0, "ready")
        walls["start"] = time.time()
        await f.call(ca.RecorderStart("fmt"))
        await f.take_off(1.0)
        await f.wait_sim(2.0)
        await f.land_and_disarm()
        await f.call(ca.RecorderStop())
        walls["stop"] = time.time()

    f, _ = fly(tmp_path, script)
    f.rt.recorder.wait(30.0)
    st = f.rt.recorder.status()
    rows = _csv(tmp_path / "fmt.csv")
    assert len(rows) == st.rows > 100 and st.dropped_rows == 0 and st.logs_error == "" and st.error == ""

    # --- MCAP: every CSV row, the poses of each, Foxglove's schemas
    topics, schemas, times = _mcap(tmp_path / "fmt.mcap")
    assert st.mcap_rows == len(rows) == len(topics["/row"])
    for r_csv, r_mcap in zip(rows, topics["/row"], strict=True):
        assert list(r_mcap) == list(HEADER)
        bad = [h for h in HEADER if not _same(r_csv[h], r_mcap[h])]
        assert not bad, (bad[:5], [(r_csv[h], r_mcap[h]) for h in bad[:5]])
    assert schemas["/tf"] == "foxglove.FrameTransform" and schemas["/row"] == "groundstation.RecordingRow"
    for t in ("/vehicle/pose", "/com/pose", "/reference/pose"):
        assert schemas[t] == "foxglove.PoseInFrame"
    with_vehicle = [r for r in rows if math.isfinite(float(r["p_vehicle_x_m"]))]
    poses = topics["/vehicle/pose"]
    assert len(poses) == len(with_vehicle)
    for r, m in zip(with_vehicle, poses, strict=True):
        p, q = m["pose"]["position"], m["pose"]["orientation"]
        assert m["frame_id"] == "world"
        assert (p["x"], p["y"], p["z"]) == tuple(float(r[f"p_vehicle_{a}_m"]) for a in "xyz")
        assert (q["w"], q["x"], q["y"], q["z"]) == tuple(float(r[f"q_vehicle_{a}"]) for a in "wxyz")
    tf = [m for m in topics["/tf"] if m["child_frame_id"] == "vehicle"]
    assert len(tf) == len(with_vehicle) and all(m["parent_frame_id"] == "world" for m in tf)
    with_com = [r for r in rows if math.isfinite(float(r["p_com_z_m"]))]
    assert [m["pose"]["position"]["z"] for m in topics["/com/pose"]] == [float(r["p_com_z_m"]) for r in with_com]
    with_ref = [r for r in rows if math.isfinite(float(r["p_ref_z_m"]))]
    assert [m["pose"]["position"]["z"] for m in topics["/reference/pose"]] == [float(r["p_ref_z_m"]) for r in with_ref]
    assert times["/row"] == sorted(times["/row"])
    assert walls["start"] - 1.0 <= times["/row"][0] * 1e-9 <= walls["stop"] + 1.0  # wall-clock times
    texts = [m["message"] for m in topics.get("/events", [])]
    assert any("armed -> flying" in t for t in texts) and any("-> landing" in t for t in texts), texts

    # --- tlog: every frame both ways, pymavlink reads it, the commands match the CSV's PWM
    tl = tmp_path / "fmt.tlog"
    assert _raw_tlog_records(tl) == st.tlog_frames > 0 and st.tlog_dropped == 0
    msgs = _tlog(tl)
    assert len(msgs) == st.tlog_frames  # pymavlink parses every record (none bad)
    stamps = [t for t, _ in msgs]
    assert stamps == sorted(stamps) and walls["start"] - 1.0 <= stamps[0] and stamps[-1] <= walls["stop"] + 1.0
    ours = [m for _, m in msgs if m.get_srcSystem() == 255]
    theirs = [m for _, m in msgs if m.get_srcSystem() != 255]
    assert {m.get_type() for m in ours} >= {"HEARTBEAT", "RC_CHANNELS_OVERRIDE"}
    assert "HEARTBEAT" in {m.get_type() for m in theirs}
    rc = [tuple(getattr(m, f"chan{i}_raw") for i in range(1, 9)) for m in ours
          if m.get_type() == "RC_CHANNELS_OVERRIDE"]
    csv_pwm = [tuple(int(float(r[f"pwm_ch{i}_us"])) for i in range(1, 9)) for r in rows
               if math.isfinite(float(r["pwm_ch1_us"]))]
    assert len(rc) >= len(csv_pwm) > 50
    k = 0  # every row's PWM is a sent RC override, in the same order
    for pwm in csv_pwm:
        while k < len(rc) and rc[k] != pwm:
            k += 1
        assert k < len(rc), f"row PWM {pwm} not in the tlog's RC overrides (in order)"
    hb_in = [m for m in theirs if m.get_type() == "HEARTBEAT"]
    assert len(hb_in) >= 1


def test_tlog_disk_error_is_reported_and_nothing_raises(tmp_path: Path) -> None:
    w = TlogWriter(tmp_path / "x.tlog")

    class Full:
        def __init__(self, fh: object) -> None:
            self._fh = fh

        def write(self, b: bytes) -> int:
            raise OSError(28, "No space left on device")

        def __getattr__(self, name: str) -> object:
            return getattr(self._fh, name)

    w._fh = Full(w._fh)  # type: ignore[assignment]
    frame = bytes([0xFD, 9, 0, 0, 0, 255, 190, 0, 0, 0]) + bytes(9) + b"\0\0"
    for _ in range(10):
        w.put(True, frame)
    t_end = time.monotonic() + 5.0
    while not w.error and time.monotonic() < t_end:
        time.sleep(0.01)
    assert "No space left" in w.error
    w.put(False, frame)  # after the error: counted as dropped, never raised
    w.close()
    w.join(5.0)
    assert w.dropped >= 1 and w.frames == 0


def test_mcap_disk_error_stops_the_mcap_and_the_csv_goes_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import groundstation.logs.mcap_writer as mw

    real = mw.McapRecording.write
    calls = {"n": 0}

    def failing(self: mw.McapRecording, snap: Snapshot, values: list[object]) -> None:
        calls["n"] += 1
        if calls["n"] > 5:
            raise OSError(28, "No space left on device")
        real(self, snap, values)

    monkeypatch.setattr(mw.McapRecording, "write", failing)
    rec = Recorder(tmp_path)
    rec.start("m")
    for k in range(40):
        rec.push(Snapshot(seq=k, t_s=0.01 * k))
    rec.stop()
    rec.wait(10.0)
    st = rec.status()
    assert st.rows == 40 and st.error == "" and "No space left" in st.logs_error and st.mcap_rows == 5
    assert len(_csv(tmp_path / "m.csv")) == 40
    assert (tmp_path / "m.tlog").is_file()  # empty: nothing was tapped, but there


def test_tlog_framing_is_the_big_endian_microsecond_stamp(tmp_path: Path) -> None:
    w = TlogWriter(tmp_path / "y.tlog")
    frame = bytes([0xFD, 9, 0, 0, 0, 255, 190, 0, 0, 0]) + bytes(9) + b"\0\0"
    t0 = time.time()
    w.put(True, frame)
    w.close()
    w.join(5.0)
    data = (tmp_path / "y.tlog").read_bytes()
    (us,) = struct.unpack(">Q", data[:8])
    assert abs(us * 1e-6 - t0) < 1.0 and data[8:] == frame
