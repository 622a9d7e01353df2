"""Crash-safe recording: kill -9 loses at most ~1 s, a full disk stops the recording and not the flight.

Both run the real code in a subprocess: a ``Recorder`` fed snapshots at 100 Hz killed with SIGKILL, and the
whole runtime (control loop with the fake link and mocap doubles) recording under RLIMIT_FSIZE, which makes
a write past the limit fail with EFBIG exactly like a full disk (ENOSPC) does, without privileges.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from groundstation.recorder import HEADER
from groundstation.recording_reader import RecordingError, read_recording

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0
FLUSH_S = 1.0  # the recorder's durability period (groundstation/recorder.py)

WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from groundstation.recorder import Recorder
    from groundstation.snapshot import Snapshot
    rec = Recorder(Path(sys.argv[1]))
    rec.start("crash")
    k = 0
    t_next = time.monotonic()
    while True:  # until SIGKILL; t_s = the system-wide monotonic clock at push
        rec.push(Snapshot(seq=k, t_s=time.monotonic()))
        k += 1
        if k == 150:
            print("running", flush=True)
        t_next += 1.0 / float(sys.argv[2])
        time.sleep(max(0.0, t_next - time.monotonic()))
""")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    return env


@pytest.mark.parametrize("run_s", [2.3, 3.7])
def test_kill_9_loses_at_most_a_second(tmp_path: Path, run_s: float) -> None:
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path), str(RATE_HZ)], stdout=subprocess.PIPE,
                         env=_env(), text=True)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()  # bounded: the child prints after 1.5 s or dies (EOF)
        assert line.strip() == "running", line
        time.sleep(run_s - 1.5)
        t_kill = time.monotonic()
        p.send_signal(signal.SIGKILL)
        assert p.wait(10.0) == -signal.SIGKILL
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5.0)
    rec = read_recording(tmp_path / "crash.csv")
    assert rec.header == HEADER
    t = rec.column("t_s")
    ticks = [int(float(x)) for x in rec.column("tick")]
    assert ticks == list(range(len(ticks)))  # nothing missing or reordered before the cut
    lost_s = t_kill - t[-1]
    print(f"\nkill -9 after {run_s} s: {len(t)} rows kept, last {lost_s:.3f} s lost, partial tail {rec.partial_tail}")
    # the flush period plus one row interval and the writer's 0.2 s poll (a loaded 2-core machine)
    assert lost_s <= FLUSH_S + 1.0 / RATE_HZ + 0.2


def test_reader_drops_a_partial_tail_and_refuses_damage_in_the_middle(tmp_path: Path) -> None:
    f = tmp_path / "r.csv"
    f.write_text("t_s,tick\n0.0,0\n0.01,1\n0.02,")
    rec = read_recording(f)
    assert rec.partial_tail and rec.column("tick") == [0.0, 1.0]
    f.write_text("t_s,tick\n0.0,0\n0.01\n0.02,2\n")
    with pytest.raises(RecordingError, match="line 3"):
        read_recording(f)
    f.write_text("")
    with pytest.raises(RecordingError, match="no header"):
        read_recording(f)


DISK_FULL = textwrap.dedent("""
    import asyncio, json, resource, signal, sys, time
    from pathlib import Path
    from runtime_doubles import FakeLink, FakeMocap
    from groundstation import commands_api as ca
    from groundstation.app import build_runtime
    from groundstation.settings import load_settings

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))

    async def main():
        s = load_settings(None, {"data_dir": sys.argv[1], "loop": {"rate_hz": 100.0}})
        rt = build_runtime(s, link=FakeLink(), mocap=FakeMocap())
        await rt.start()
        out = {}
        try:
            out["start"] = (await rt.commands.call(ca.RecorderStart("full"))).status.value
            t_end = time.monotonic() + 20.0
            while time.monotonic() < t_end and not rt.loop.latest().recorder.error:
                await asyncio.sleep(0.05)
            s1 = rt.loop.latest()
            await asyncio.sleep(1.0)
            s2 = rt.loop.latest()
            out.update(error=s1.recorder.error, recording=s1.recorder.recording, rows=s1.recorder.rows,
                       ticks_after=s2.seq - s1.seq, tick_errors=s2.loop.tick_errors,
                       events=[e.text for e in s2.events], state=s2.supervisor.state.value)
        finally:
            await rt.stop(land_first=False)
        print(json.dumps(out))

    asyncio.run(main())
""")


def test_disk_full_stops_the_recording_with_an_error_and_the_loop_goes_on(tmp_path: Path) -> None:
    limit = 200_000  # bytes: ~2-3 s of rows at 100 Hz
    r = subprocess.run([sys.executable, "-c", DISK_FULL, str(tmp_path), str(limit)], capture_output=True,
                       text=True, env=_env(), timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["start"] == "ok"
    assert out["error"].startswith("recording stopped") and "large" in out["error"].lower(), out["error"]
    assert not out["recording"] and out["rows"] > 50
    assert out["ticks_after"] > 50 and out["tick_errors"] == 0  # the loop kept ticking at ~100 Hz
    size = (tmp_path / "full.csv").stat().st_size
    assert size <= limit
    rec = read_recording(tmp_path / "full.csv")  # what was written is readable (a partial tail dropped)
    assert len(rec.rows) >= 1
    print(f"\ndisk full at {size} B: {out['error']!r}; {len(rec.rows)} rows readable; loop ticked "
          f"{out['ticks_after']} times in the next second")
