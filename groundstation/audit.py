"""Audit log of every operator command: time, source, command, result (JSON lines, ``data_dir/audit.jsonl``).

``AuditedCommands(queue, log, source)`` wraps the ``CommandQueue`` a front end submits to (REST gives one
per request with the client's address, the dashboard one for itself): every command submitted through it
is written once its outcome is known, including refusals and timeouts. The file is appended by a writer
thread fed by a bounded queue, so the control loop (which resolves the outcome) never waits on the disk; a
full queue drops the record and counts it (``dropped``), and a disk error stops the log with ``error`` set.
Each line is flushed at once (the log is small) and fsynced at most every second. The file is created (and kept)
mode 0600: it names who did what; no HTTP route serves it (``GET /recorder/audit.jsonl`` is 404).

Arguments are truncated (``MAX_STR_CHARS`` per string, ``MAX_ITEMS`` per list or object, ``MAX_DEPTH`` levels,
``MAX_ARGS_CHARS`` for the whole): a request body can be 1 MiB, its audit line stays small.

Refused requests (401/403/413/415/422... that never became a command: ``security.RequestGuard``) are recorded
too (``refusal_record``), with the client's origin and user agent; at most ``REFUSALS_PER_S`` a second (a flood of
refusals must not fill the disk): the next record written says how many were left out (``suppressed``).

A line::

    {"t_unix_s": 1765584000.123, "source": "rest 127.0.0.1 POST /arm", "command": "Arm",
     "args": {"force": false}, "status": "refused", "detail": "cannot arm in state 'connected': ...",
     "supervisor_state": "connected", "latency_ms": 0.4}

and a refused request::

    {"t_unix_s": 1765584001.5, "source": "rest 127.0.0.1 POST /arm", "command": null, "status": "http_403",
     "http_status": 403, "detail": "cross-site request refused: Origin 'http://evil.example' ...",
     "origin": "http://evil.example", "user_agent": "Mozilla/5.0 ...", "host": "127.0.0.1:8000"}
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
FILE_MODE = 0o600
MAX_STR_CHARS = 200  # a longer string is cut, with how much was left out
MAX_ITEMS = 20  # per list or object
MAX_DEPTH = 6
MAX_ARGS_CHARS = 2000  # the arguments of one line, serialised, at most
MAX_DETAIL_CHARS = 500
REFUSALS_PER_S = 20.0  # refusal records a second (token bucket), burst REFUSAL_BURST
REFUSAL_BURST = 100.0


def clip(text: str, limit: int = MAX_STR_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how many were left out."""
    return text if len(text) <= limit else f"{text[:limit]}...(+{len(text) - limit} chars)"


def _jsonable(x: Any, depth: int = 0) -> Any:
    """A JSON-safe, bounded copy of ``x`` (dataclasses as objects with their kind; non-finite floats as text)."""
    if depth > MAX_DEPTH:
        return "...(too deep)"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {"kind": type(x).__name__,
                **{f.name: _jsonable(getattr(x, f.name), depth + 1) for f in dataclasses.fields(x)}}
    if isinstance(x, dict):
        items = list(x.items())
        out = {clip(str(k), 64): _jsonable(v, depth + 1) for k, v in items[:MAX_ITEMS]}
        if len(items) > MAX_ITEMS:
            out["..."] = f"+{len(items) - MAX_ITEMS} more"
        return out
    if isinstance(x, list | tuple):
        seq = [_jsonable(v, depth + 1) for v in x[:MAX_ITEMS]]
        if len(x) > MAX_ITEMS:
            seq.append(f"...(+{len(x) - MAX_ITEMS} more)")
        return seq
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    if isinstance(x, bool) or x is None or isinstance(x, float):
        return x
    if isinstance(x, int):
        return x if abs(x) < 1 << 63 else clip(str(x), 40)
    return clip(x if isinstance(x, str) else str(x))


def bounded_args(x: Any) -> Any:
    """``_jsonable(x)``, replaced by a clipped text of it when it still serialises to over ``MAX_ARGS_CHARS``."""
    out = _jsonable(x)
    text = json.dumps(out, separators=(",", ":"))
    return out if len(text) <= MAX_ARGS_CHARS else {"truncated": clip(text, MAX_ARGS_CHARS)}


def command_record(t_unix_s: float, source: str, command: Command, outcome: CommandOutcome,
                   latency_ms: float) -> dict[str, Any]:
    """One audit line (pure)."""
    args = _jsonable(command)
    args.pop("kind", None)
    return {"t_unix_s": round(t_unix_s, 6), "source": source, "command": type(command).__name__,
            "args": bounded_args(args), "status": outcome.status.value,
            "detail": clip(outcome.detail, MAX_DETAIL_CHARS), "supervisor_state": outcome.supervisor_state,
            "latency_ms": round(latency_ms, 3)}


def refusal_record(t_unix_s: float, source: str, http_status: int, detail: str, origin: str | None,
                   user_agent: str | None, host: str | None) -> dict[str, Any]:
    """The audit line of a refused request that never became a command (pure; every field bounded)."""
    return {"t_unix_s": round(t_unix_s, 6), "source": clip(source), "command": None, "status": f"http_{http_status}",
            "http_status": http_status, "detail": clip(detail, MAX_DETAIL_CHARS),
            "origin": None if origin is None else clip(origin), "user_agent": None if user_agent is None else
            clip(user_agent), "host": None if host is None else clip(host, 100)}


class AuditLog:
    """Append-only JSON-lines writer on its own thread. ``close()`` drains and closes."""

    def __init__(self, path: Path, maxsize: int = 4096) -> None:
        self.path = path
        self._q: queue.Queue[dict[str, Any] | None] = queue.Queue(maxsize)
        self.written = 0
        self.dropped = 0
        self.error: str | None = None
        self.refusals_suppressed = 0  # refusal records left out by the rate limit (in total)
        self._bucket = REFUSAL_BURST
        self._bucket_t = time.monotonic()
        self._pending_suppressed = 0
        self._rate_lock = threading.Lock()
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

    def record_refusal(self, rec: dict[str, Any]) -> bool:
        """Record a refusal, at most ``REFUSALS_PER_S`` a second (burst ``REFUSAL_BURST``); False when left out
        (counted; the next one written carries ``suppressed``: how many were left out before it)."""
        with self._rate_lock:
            now = time.monotonic()
            self._bucket = min(REFUSAL_BURST, self._bucket + (now - self._bucket_t) * REFUSALS_PER_S)
            self._bucket_t = now
            if self._bucket < 1.0:
                self._pending_suppressed += 1
                self.refusals_suppressed += 1
                return False
            self._bucket -= 1.0
            if self._pending_suppressed:
                rec = {**rec, "suppressed": self._pending_suppressed}
                self._pending_suppressed = 0
        self.record(rec)
        return True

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
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, FILE_MODE)
            try:
                os.fchmod(fd, FILE_MODE)  # an older file (0644 before) is closed to others too
            except OSError:
                os.close(fd)
                raise
            f = open(fd, "a", encoding="utf-8")  # noqa: SIM115  (lives as long as the thread)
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
