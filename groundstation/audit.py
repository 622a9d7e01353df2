"""Audit log of every operator command: time, source, command, result (JSON lines, ``data_dir/audit.jsonl``).

``AuditedCommands(queue, log, source)`` wraps the ``CommandQueue`` a front end submits to (REST gives one
per request with the client's address, the dashboard one for itself): every command submitted through it
is written once its outcome is known, including refusals and timeouts. The file is appended by a writer
thread fed by a bounded queue, so the control loop (which resolves the outcome) never waits on the disk; a
full queue drops the record and counts it (``dropped``), and a disk error stops the log with ``error`` set.
Each line is flushed at once (the log is small) and fsynced at most every second.

A line::

    {"t_unix_s": 1765584000.123, "source": "rest 127.0.0.1 POST /arm", "command": "Arm",
     "args": {"force": false}, "status": "refused", "detail": "cannot arm in state 'connected': ...",
     "supervisor_state": "connected", "latency_ms": 0.4}
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import logging
import math
import os
import queue
import threading
import time
from pathlib import Path
from typing import Any

from groundstation.commands_api import Command, CommandOutcome, OutcomeStatus, SubmitCalls

log = logging.getLogger(__name__)
FILE_NAME = "audit.jsonl"


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {"kind": type(x).__name__, **{f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, str | int | float | bool) or x is None:
        return x
    return str(x)


def command_record(t_unix_s: float, source: str, command: Command, outcome: CommandOutcome,
                   latency_ms: float) -> dict[str, Any]:
    """One audit line (pure)."""
    args = _jsonable(command)
    args.pop("kind", None)
    return {"t_unix_s": round(t_unix_s, 6), "source": source, "command": type(command).__name__, "args": args,
            "status": outcome.status.value, "detail": outcome.detail, "supervisor_state": outcome.supervisor_state,
            "latency_ms": round(latency_ms, 3)}


class AuditLog:
    """Append-only JSON-lines writer on its own thread. ``close()`` drains and closes."""

    def __init__(self, path: Path, maxsize: int = 4096) -> None:
        self.path = path
        self._q: queue.Queue[dict[str, Any] | None] = queue.Queue(maxsize)
        self.written = 0
        self.dropped = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="gs-audit", daemon=True)
        self._thread.start()

    def record(self, rec: dict[str, Any]) -> None:
        """Thread-safe, never blocks."""
        if self.error is not None:
            self.dropped += 1
            return
        try:
            self._q.put_nowait(rec)
        except queue.Full:
            self.dropped += 1

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait (bounded) until everything recorded so far is on disk."""
        t_end = time.monotonic() + timeout_s
        while self._q.unfinished_tasks and time.monotonic() < t_end:
            time.sleep(0.005)
        return not self._q.unfinished_tasks

    def close(self, timeout_s: float = 5.0) -> None:
        try:
            self._q.put(None, timeout=timeout_s)
        except queue.Full:
            pass
        self._thread.join(timeout_s)

    def _run(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            f = open(self.path, "a", encoding="utf-8")  # noqa: SIM115  (lives as long as the thread)
        except OSError as exc:
            self.error = f"audit log {self.path}: {exc.strerror or exc}"
            log.error("%s", self.error)
            self._drain()
            return
        last_sync = time.monotonic()
        with f:
            while True:
                rec = self._q.get()
                try:
                    if rec is None:
                        f.flush()
                        os.fsync(f.fileno())
                        return
                    f.write(json.dumps(rec, separators=(",", ":")) + "\n")
                    f.flush()
                    self.written += 1
                    if time.monotonic() - last_sync >= 1.0:
                        os.fsync(f.fileno())
                        last_sync = time.monotonic()
                except OSError as exc:
                    self.error = f"audit log {self.path}: {exc.strerror or exc}"
                    log.error("%s: audit log stopped", self.error)
                    self._q.task_done()
                    self._drain()
                    return
                self._q.task_done()

    def _drain(self) -> None:
        while True:
            try:
                self._q.get_nowait()
            except queue.Empty:
                return
            self.dropped += 1
            self._q.task_done()


class AuditedCommands(SubmitCalls):
    """The ``CommandQueue`` interface (submit / call / call_blocking), recording every outcome in ``log``."""

    def __init__(self, inner: SubmitCalls, audit: AuditLog, source: str) -> None:
        self._inner = inner
        self._audit = audit
        self.source = source

    def submit(self, command: Command) -> concurrent.futures.Future[CommandOutcome]:
        t0_unix, t0 = time.time(), time.perf_counter()
        fut = self._inner.submit(command)

        def done(f: concurrent.futures.Future[CommandOutcome]) -> None:
            try:
                outcome = f.result()
            except (Exception, concurrent.futures.CancelledError) as exc:  # cancelled / failed: still audited
                outcome = CommandOutcome(OutcomeStatus.FAILED, f"no outcome: {exc!r}")
            self._audit.record(command_record(t0_unix, self.source, command, outcome,
                                              (time.perf_counter() - t0) * 1e3))

        fut.add_done_callback(done)
        return fut

    def __getattr__(self, name: str) -> Any:  # anything else of the queue (bind, close, get: the loop's side)
        return getattr(self._inner, name)
