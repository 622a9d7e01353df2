"""The MAVLink traffic of a recording as a ``.tlog``: what QGroundControl and MAVProxy write, and what pymavlink's
``mavutil.mavlink_connection("x.tlog")``, MAVExplorer and Mission Planner read.

Format: each MAVLink frame as it went over the wire (sent and received, in the order the link saw them), prefixed
by the host's wall-clock time of that moment as a big-endian uint64 of microseconds since the Unix epoch.

``TlogWriter.put`` is called by the link on the control loop's thread with each frame (``MavlinkLink``'s traffic
tap): it stamps the time and puts the frame on a bounded queue, never blocking (a full queue counts the frame as
dropped). The writer's own thread appends to the file, flushing and fsyncing at least every second; a disk error
stops the tlog with ``error`` set (the flight and the CSV go on). ``close`` never waits: the thread drains what was
queued, then closes the file; ``join`` waits for it (tests, shutdown).
"""

from __future__ import annotations

import logging
import os
import queue
import struct
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)
_STAMP = struct.Struct(">Q")
_FLUSH_S = 1.0


class TlogWriter:
    """One ``.tlog`` file: a bounded queue filled by ``put`` (any thread, never blocks) and a writer thread."""

    def __init__(self, path: Path, queue_size: int = 65536) -> None:
        self.path = Path(path)
        self._fh = open(self.path, "xb")  # noqa: SIM115 - owned by the writer thread; never truncate a file
        self._q: queue.Queue[bytes] = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()  # set by close (loop side): drain, then finish
        self._time = time.time
        self.dropped = 0  # loop side only: refused because the queue was full or the tlog was closed / failed
        self.frames = 0  # writer side only: written
        self.error = ""  # writer side only
        self._thread = threading.Thread(target=self._run, name=f"gs-tlog-{self.path.stem}", daemon=True)
        self._thread.start()

    def put(self, outgoing: bool, frame: bytes) -> None:
        """One MAVLink frame (``outgoing``: sent by us); stamped now. Never blocks, never raises."""
        if self._stop.is_set() or self.error:
            self.dropped += 1
            return
        try:
            self._q.put_nowait(_STAMP.pack(int(self._time() * 1e6)) + bytes(frame))
        except queue.Full:
            self.dropped += 1

    def close(self) -> None:
        """No more frames; the thread writes what is queued, then closes the file. Never blocks."""
        self._stop.set()

    def join(self, timeout_s: float = 10.0) -> None:
        self._thread.join(timeout_s)

    def _run(self) -> None:
        q = self._q
        last_flush = time.monotonic()
        try:
            while True:
                try:
                    rec = q.get_nowait() if self._stop.is_set() else q.get(timeout=0.2)
                except queue.Empty:
                    if self._stop.is_set():
                        break
                    rec = b""
                fh = self._fh
                if rec:
                    fh.write(rec)
                    self.frames += 1
                if time.monotonic() - last_flush >= _FLUSH_S:
                    fh.flush()
                    os.fsync(fh.fileno())
                    last_flush = time.monotonic()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError as exc:  # disk full, medium removed: the tlog stops, nothing else does
            self.error = f"tlog stopped: {exc.strerror or exc}"
            log.error("%s: %s (%d frames written)", self.path.name, self.error, self.frames)
        finally:
            try:
                self._fh.close()
            except OSError as exc:
                self.error = self.error or f"tlog stopped: {exc.strerror or exc}"
