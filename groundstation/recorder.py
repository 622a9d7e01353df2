"""The recorder ("Save data"): one CSV per recording under the data directory, written off the loop.

The loop hands every published ``Snapshot`` to ``push`` (a reference to an immutable object, no
copy, never blocks: a bounded queue, rows are counted as dropped when it is full). A background
thread formats and writes the rows, flushes (and fsyncs) at least every second, so a crash loses at
most ~1 s. Disk errors (disk full, ...) stop the recording with ``status().error`` set; the flight is
not affected. ``start`` and ``stop`` never wait for a writer either: each recording has its own queue, stop
event and thread, so a stopped recording's writer drains its queue and writes its summary and plot while the
next recording may already run (``Recorder`` docstring).

Format: a CSV whose header names every column with its unit suffix (``_m``, ``_m_s``, ``_rad``,
``_N``, ``_us``, ...; text/flag columns have none). It holds everything the thesis's 33-column file
had (time, mocap pose and Euler angles, velocities, reference, thrust, rates, PWM) and more: CoM,
end effector, full reference derivatives, controller errors, delta-hat, V2/V3, supervisor state,
failsafe, link and mocap health. NaN marks a value not available in that tick.

At stop the thread writes ``<name>.summary.json`` (RMS and max position error per axis and in
norm, over the rows with a reference) and ``<name>.png`` (position vs reference per axis, like the
thesis's Fig. 11.1) with matplotlib's Agg backend. Memory stays flat however long the recording: the
summary is accumulated as it goes (``ErrorAccumulator``) and the plot keeps a decimated trace of at most
20 000 samples (``PlotTrace``).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import queue
import re
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from groundstation.logs.mcap_writer import McapRecording, column_kinds
from groundstation.logs.tlog import TlogWriter
from groundstation.plot_scale import display_scale
from groundstation.snapshot import RecorderStatus, Snapshot

_NAN = float("nan")
_NAN3 = (_NAN, _NAN, _NAN)
_FLUSH_S = 1.0
_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

log = logging.getLogger(__name__)


def _v3(prefix: str, unit: str, get: Callable[[Snapshot], tuple[float, float, float] | None]
        ) -> list[tuple[str, Callable[[Snapshot], object]]]:
    cols: list[tuple[str, Callable[[Snapshot], object]]] = []
    for i, ax in enumerate("xyz"):
        cols.append((f"{prefix}_{ax}_{unit}", lambda s, i=i: (get(s) or _NAN3)[i]))
    return cols


def _columns() -> list[tuple[str, Callable[[Snapshot], object]]]:
    c: list[tuple[str, Callable[[Snapshot], object]]] = [
        ("t_s", lambda s: s.t_s),
        ("tick", lambda s: s.seq),
        ("supervisor_state", lambda s: s.supervisor.state.value),
        ("failsafe", lambda s: s.supervisor.failsafe.value),
        ("t_mocap_s", lambda s: s.vehicle.t_mocap_s if s.vehicle else _NAN),
        ("mocap_age_s", lambda s: s.vehicle.age_s if s.vehicle else _NAN),
    ]
    c += _v3("p_vehicle", "m", lambda s: s.vehicle.p_m if s.vehicle else None)
    for i, n in enumerate("wxyz"):
        c.append((f"q_vehicle_{n}", lambda s, i=i: s.vehicle.q_wxyz[i] if s.vehicle else _NAN))
    for i, n in enumerate(("roll", "pitch", "yaw")):
        c.append((f"{n}_rad", lambda s, i=i: s.vehicle.rpy_rad[i] if s.vehicle else _NAN))
    c += _v3("v_vehicle", "m_s", lambda s: s.vehicle.v_m_s if s.vehicle else None)
    c += _v3("omega_b_flu", "rad_s", lambda s: s.vehicle.omega_b_rad_s if s.vehicle else None)
    c += _v3("p_com", "m", lambda s: s.com.p_m if s.com else None)
    c += _v3("v_com", "m_s", lambda s: s.com.v_m_s if s.com else None)
    c += _v3("p_eef", "m", lambda s: s.p_eef_m)
    c += _v3("p_ref", "m", lambda s: s.reference.p_m if s.reference else None)
    c += _v3("v_ref", "m_s", lambda s: s.reference.v_m_s if s.reference else None)
    c += _v3("a_ref", "m_s2", lambda s: s.reference.a_m_s2 if s.reference else None)
    c += _v3("j_ref", "m_s3", lambda s: s.reference.j_m_s3 if s.reference else None)
    c += [
        ("yaw_ref_rad", lambda s: s.reference.yaw_rad if s.reference else _NAN),
        ("yaw_rate_ref_rad_s", lambda s: s.reference.yaw_rate_rad_s if s.reference else _NAN),
    ]
    c += _v3("e_p", "m", lambda s: s.control.e_p_m if s.control else None)
    c += _v3("e_v", "m_s", lambda s: s.control.e_v_m_s if s.control else None)
    c += _v3("u_c", "m_s2", lambda s: s.control.u_c_m_s2 if s.control else None)
    c += _v3("n_des", "1", lambda s: s.control.n_des if s.control else None)
    c += _v3("delta_hat", "m_s2", lambda s: s.control.delta_hat_m_s2 if s.control else None)
    c += [
        ("thrust_acc_m_s2", lambda s: s.control.thrust_acc_m_s2 if s.control else _NAN),
        ("V2", lambda s: s.control.V2 if s.control else _NAN),
        ("V3", lambda s: s.control.V3 if s.control else _NAN),
    ]
    c += _v3("rates_cmd_b_flu", "rad_s", lambda s: s.command.rates_b_flu_rad_s if s.command else None)
    c += [
        ("thrust_cmd_N", lambda s: s.command.thrust_N if s.command else _NAN),
        ("mass_total_kg", lambda s: s.m_total_kg),
        ("arm_angle_cmd_rad", lambda s: s.manipulator.arm_angle_rad),
        ("gripper_closed", lambda s: int(s.manipulator.gripper_closed)),
        ("m_load_kg", lambda s: s.manipulator.m_load_kg),
    ]
    for ch in range(8):
        c.append((f"pwm_ch{ch + 1}_us", lambda s, ch=ch: s.link.last_pwm_us[ch] if len(s.link.last_pwm_us) > ch
                  else _NAN))
    c += [
        ("link_connected", lambda s: int(s.link.connected)),
        ("vehicle_armed", lambda s: int(s.link.armed)),
        ("vehicle_mode", lambda s: s.link.mode),
        ("battery_V", lambda s: s.link.battery_v),
        ("mocap_rate_Hz", lambda s: s.mocap.rate_hz),
        ("loop_tick_us", lambda s: s.loop.tick_us_last),
        ("trajectory", lambda s: s.trajectory.name),
        ("t_trajectory_s", lambda s: s.trajectory.t_s),
    ]
    return c


COLUMNS = _columns()
HEADER = tuple(name for name, _ in COLUMNS)


def row_values(s: Snapshot) -> list[object]:
    """One row's values (float, int or str), column by column: the CSV's and the MCAP's ``/row``."""
    return [get(s) for _, get in COLUMNS]


def format_values(values: list[object]) -> list[str]:
    """A row's values as CSV text. Floats are written as ``repr`` (the shortest text that reads back as the same
    double): a fixed count of significant digits would lose precision on large values, e.g. ``t_s`` on the
    monotonic clock, whose resolution at 10 digits was 10 us after a few hours' uptime and 100 us after a day."""
    return [repr(v) if isinstance(v, float) else str(v) for v in values]


_KINDS = column_kinds(row_values(Snapshot()))  # the JSON schema types of the columns (MCAP /row)


@dataclass(frozen=True, slots=True)
class AxisError:
    rms_m: float
    max_m: float


@dataclass(frozen=True, slots=True)
class Summary:
    rows: int
    rows_with_reference: int
    duration_s: float
    x: AxisError
    y: AxisError
    z: AxisError
    norm: AxisError


class ErrorAccumulator:
    """Running RMS and max of the CoM position error p - p* per axis and in norm: O(1) memory however
    long the recording (the writer used to keep every row's p and p* until stop: ~300 B a row, 36 MB for
    10 min at 200 Hz)."""

    __slots__ = ("n", "_sq", "_max")

    def __init__(self) -> None:
        self.n = 0
        self._sq = [0.0, 0.0, 0.0, 0.0]  # sum of squares: x, y, z, norm, m^2
        self._max = [0.0, 0.0, 0.0, 0.0]  # max |error|: x, y, z, norm, m

    def add(self, p: tuple[float, float, float], r: tuple[float, float, float]) -> None:
        ex, ey, ez = p[0] - r[0], p[1] - r[1], p[2] - r[2]
        n2 = ex * ex + ey * ey + ez * ez
        sq, mx = self._sq, self._max
        sq[0] += ex * ex
        sq[1] += ey * ey
        sq[2] += ez * ez
        sq[3] += n2
        for i, a in enumerate((abs(ex), abs(ey), abs(ez), math.sqrt(n2))):
            if a > mx[i] or a != a:  # a NaN error stays visible (max is NaN from then on)
                mx[i] = a
        self.n += 1

    def axis(self, i: int) -> AxisError:
        if self.n == 0:
            return AxisError(_NAN, _NAN)
        return AxisError(math.sqrt(self._sq[i] / self.n), self._max[i])

    def summary(self, rows: int, duration_s: float) -> Summary:
        return Summary(rows, self.n, duration_s, self.axis(0), self.axis(1), self.axis(2), self.axis(3))


def summarize(t: list[float], p: list[tuple[float, float, float]], r: list[tuple[float, float, float]]) -> Summary:
    """RMS / max of the CoM position error p - p* per axis and in norm (rows with both present)."""
    acc = ErrorAccumulator()
    for a, b in zip(p, r, strict=True):
        acc.add(a, b)
    return acc.summary(len(t), (t[-1] - t[0]) if len(t) > 1 else 0.0)


class PlotTrace:
    """Time, CoM position and reference kept for the stop-time plot, bounded: when ``max_points`` samples
    are held, every second one is dropped and from then on only every ``stride``-th sample (doubled) is kept,
    so a recording of any length keeps between max_points/2 and max_points evenly spaced samples."""

    def __init__(self, max_points: int = 20_000) -> None:
        self._max = max(2, max_points)
        self._stride = 1
        self._k = 0  # samples offered so far
        self._cols: tuple[array[float], ...] = tuple(array("d") for _ in range(7))  # t, p xyz, r xyz

    def add(self, t_s: float, p: tuple[float, float, float], r: tuple[float, float, float]) -> None:
        k, self._k = self._k, self._k + 1
        if k % self._stride:
            return
        if len(self._cols[0]) >= self._max:  # full: keep every second sample, halve the rate from now on
            self._cols = tuple(col[::2] for col in self._cols)
            self._stride *= 2
            if k % self._stride:
                return
        for col, v in zip(self._cols, (t_s, *p, *r), strict=True):
            col.append(v)

    def __len__(self) -> int:
        return len(self._cols[0])

    def series(self) -> tuple[list[float], list[tuple[float, float, float]], list[tuple[float, float, float]]]:
        t, px, py, pz, rx, ry, rz = self._cols
        return list(t), list(zip(px, py, pz, strict=True)), list(zip(rx, ry, rz, strict=True))


def plot(path: Path, t: list[float], p: list[tuple[float, float, float]], r: list[tuple[float, float, float]],
         title: str) -> Any:
    """Position vs reference per axis (thesis Fig. 11.1 style), PNG via Agg; returns the matplotlib Figure."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 7), dpi=100)
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax in enumerate(axes):
        pi, ri = [q[i] for q in p], [q[i] for q in r]
        sc = display_scale(pi + ri, "m", "xyz"[i])  # small ranges: an offset and mm/um, said in the label
        ax.plot(t, [sc.apply(v) for v in pi], label=f"{'xyz'[i]} (CoM)", lw=1.2)
        ax.plot(t, [sc.apply(v) for v in ri], "--", label=f"{'xyz'[i]}* (reference)", lw=1.0)
        ax.yaxis.get_major_formatter().set_useOffset(False)  # the offset is ours, in the label
        ax.set_ylabel(sc.note if sc.note else f"{'xyz'[i]} [m]", fontsize=9 if sc.note else None)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.savefig(path)
    return fig


def connect_traffic(link: object, recorder: Recorder) -> bool:
    """Feed the link's MAVLink traffic to the recorder's ``.tlog`` (``set_traffic_sink``; through a wrapper's
    ``inner`` link, e.g. the lockstep harness's ``GatedLink``). False when the link has no traffic (a test double)."""
    for candidate in (link, getattr(link, "inner", None)):
        tap = getattr(candidate, "set_traffic_sink", None)
        if callable(tap):
            tap(recorder.mavlink_tap)
            return True
    return False


def list_recordings(data_dir: Path) -> list[Path]:
    """The recordings (CSV files) in ``data_dir``, sorted by name."""
    return sorted(data_dir.glob("*.csv")) if data_dir.is_dir() else []


def recording_path(data_dir: Path, name: str) -> Path | None:
    """The file ``name`` (csv, png or summary json) in ``data_dir``, or None (no path tricks)."""
    if not re.match(r"^[A-Za-z0-9_.-]{1,80}$", name) or name.startswith("."):
        return None
    p = data_dir / name
    return p if p.is_file() else None


class _Session:
    """One recording: its file, its bounded queue, its stop event and its writer thread. A recording that was
    stopped keeps its own queue and thread until the writer has drained every queued row and written the
    summary and plot, while the next recording (a new ``_Session``) may already be running."""

    __slots__ = ("path", "fh", "q", "stop", "thread", "active", "dropped", "tlog")

    def __init__(self, path: Path, fh: object, queue_size: int, tlog: TlogWriter | None = None) -> None:
        self.path = path
        self.fh = fh
        self.tlog = tlog  # the MAVLink traffic beside the CSV (its own writer thread)
        self.q: queue.Queue[Snapshot | None] = queue.Queue(maxsize=queue_size)
        self.stop = threading.Event()  # set by Recorder.stop: the writer drains what is queued, then finishes
        self.thread: threading.Thread | None = None
        self.active = True  # rows are accepted (False after stop or a disk error)
        self.dropped = 0  # rows refused because the queue was full


class Recorder:
    """Start/stop from the loop thread; each recording's writer thread does all its file I/O.

    No method the loop calls (``push``, ``start``, ``stop``, ``status``) waits for a writer: ``stop`` sets the
    recording's stop event (and queues a wake-up only if there is room), ``start`` never joins the previous
    writer, which may still be draining its queue or writing its summary and plot: several finishing writers
    can coexist, each with its own queue, so every row queued before ``stop`` is written. ``wait`` (tests,
    shutdown) joins them all."""

    def __init__(self, data_dir: Path, queue_size: int = 4096, formats: bool = True) -> None:
        """``formats``: also write the ``.tlog`` (MAVLink traffic, fed by ``mavlink_tap``) and the ``.mcap``."""
        self._dir = Path(data_dir)
        self._formats = formats
        self._queue_size = queue_size
        self._lock = threading.Lock()
        self._status = RecorderStatus()
        self._current: _Session | None = None  # the latest recording (running or stopped)
        self._writers: list[threading.Thread] = []  # writer threads not known to have ended

    # -- loop side ------------------------------------------------------------------------------
    def status(self) -> RecorderStatus:
        with self._lock:
            return self._status

    def push(self, snap: Snapshot) -> None:
        s = self._current
        if s is None or not s.active:
            return
        try:
            s.q.put_nowait(snap)
        except queue.Full:
            s.dropped += 1

    def mavlink_tap(self, outgoing: bool, frame: bytes) -> None:
        """The link's traffic tap (loop thread): each MAVLink frame sent or received goes to the current
        recording's ``.tlog`` queue (never blocks); dropped when nothing records."""
        s = self._current
        if s is not None and s.active and s.tlog is not None:
            s.tlog.put(outgoing, frame)

    def start(self, name: str | None = None) -> str:
        """Open ``<data_dir>/<name>.csv`` (``ValueError`` for a bad name, ``OSError`` if it cannot).

        Without a name: ``flight_<date>_<time>``, with ``_2``, ``_3``, ... when that file exists (two recordings
        started in the same second). Never waits for a previous recording's writer."""
        cur = self._current
        if cur is not None and cur.active:
            raise ValueError("already recording")
        if name and not _NAME_RE.match(name):
            raise ValueError(f"recording name must match {_NAME_RE.pattern}, got {name!r}")
        self._dir.mkdir(parents=True, exist_ok=True)
        path, fh = self._open(name)
        tlog = None
        if self._formats:
            try:
                tlog = TlogWriter(path.with_suffix(".tlog"))
            except OSError as exc:  # the CSV records anyway; the status says why there is no tlog
                log.error("%s: no tlog: %s", path.name, exc)
        s = _Session(path, fh, self._queue_size, tlog)
        with self._lock:
            self._status = RecorderStatus(recording=True, path=str(path))
            self._current = s
            self._writers = [t for t in self._writers if t.is_alive()]
            s.thread = threading.Thread(target=self._writer, args=(s,), name=f"gs-recorder-{path.stem}",
                                        daemon=True)
            self._writers.append(s.thread)
        s.thread.start()
        return str(path)

    def _open(self, name: str | None) -> tuple[Path, object]:
        """Create the CSV exclusively (a file that exists is never truncated, even one a finishing writer of an
        earlier recording still writes)."""
        if name:
            path = self._dir / f"{name}.csv"
            try:
                return path, open(path, "x", newline="")  # noqa: SIM115 - owned by the writer thread
            except FileExistsError:
                raise ValueError(f"recording {path.name} already exists") from None
        base = time.strftime("flight_%Y%m%d_%H%M%S")
        for k in range(1, 1000):
            path = self._dir / (f"{base}.csv" if k == 1 else f"{base}_{k}.csv")
            try:
                return path, open(path, "x", newline="")  # noqa: SIM115 - owned by the writer thread
            except FileExistsError:
                continue
        raise OSError(f"no free default recording name for {base} in {self._dir}")

    def stop(self) -> str:
        """Stop; the writer drains every row queued so far, then writes the summary and plot. Returns the CSV
        path. Never blocks: the stop event is what the writer waits on; the ``None`` put (only when the queue
        has room) merely wakes it sooner."""
        s = self._current
        if s is None:
            return self.status().path
        with self._lock:  # the writer's progress updates read ``active`` under the lock: no 'recording' after this
            s.active = False
            st = self._status
            if self._current is s and st.recording:
                self._status = replace(st, recording=False, dropped_rows=s.dropped)
        s.stop.set()
        if s.tlog is not None:
            s.tlog.close()  # its thread writes what is queued, then closes the file
        try:
            s.q.put_nowait(None)
        except queue.Full:
            pass  # the writer sees the event after its next get
        return str(s.path)

    def wait(self, timeout_s: float = 30.0) -> None:
        """Wait for every writer, the finishing ones included (tests, shutdown); ``timeout_s`` in all."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            writers = list(self._writers)
        for t in writers:
            t.join(max(0.0, deadline - time.monotonic()))
        with self._lock:
            self._writers = [t for t in self._writers if t.is_alive()]

    def list(self) -> list[Path]:
        return list_recordings(self._dir)

    def path_of(self, name: str) -> Path | None:
        return recording_path(self._dir, name)

    # -- writer thread --------------------------------------------------------------------------
    def _progress(self, s: _Session, rows: int, mcap_rows: int = 0, logs_error: str = "", error: str = "",
                  active: bool | None = None) -> None:
        tl = s.tlog
        with self._lock:
            if self._current is s:
                err = logs_error or (tl.error if tl is not None else "")
                self._status = RecorderStatus(s.active if active is None else active, str(s.path), rows, s.dropped,
                                              error, tl.frames if tl else 0, tl.dropped if tl else 0, mcap_rows, err)

    def _writer(self, s: _Session) -> None:
        import io

        fh, path, q = s.fh, s.path, s.q
        assert isinstance(fh, io.TextIOWrapper)
        w = csv.writer(fh)
        rows = 0
        errors = ErrorAccumulator()  # bounded memory: the summary's sums, the plot's decimated trace
        trace = PlotTrace()
        t_first = t_last = _NAN
        last_flush = time.monotonic()
        error = ""
        mc: McapRecording | None = None
        mcap_error = ""
        mcap_rows = 0
        if self._formats:
            try:
                mc = McapRecording(path.with_suffix(".mcap"), HEADER, _KINDS)
            except Exception as exc:  # no MCAP (e.g. the disk, the package): the CSV records anyway
                mcap_error = f"mcap not written: {exc}"
                log.error("%s: %s", path.name, mcap_error)
        try:
            w.writerow(HEADER)
            while True:
                try:  # once stopped: take what is left without waiting, then finish
                    snap: Snapshot | None = q.get_nowait() if s.stop.is_set() else q.get(timeout=0.2)
                except queue.Empty:
                    if s.stop.is_set():
                        break
                    snap = _EMPTY
                if snap is None:  # the wake-up of stop: nothing was queued after it
                    break
                if snap is not _EMPTY:
                    values = row_values(snap)
                    w.writerow(format_values(values))
                    rows += 1
                    if mc is not None:
                        try:
                            mc.write(snap, values)
                            mcap_rows = mc.rows
                        except Exception as exc:  # disk full...: the MCAP stops, the CSV goes on
                            mcap_error = f"mcap stopped: {exc}"
                            log.error("%s: %s (%d rows in it)", path.name, mcap_error, mc.rows)
                            _close_quietly(mc)
                            mc = None
                    if rows == 1:
                        t_first = snap.t_s
                    t_last = snap.t_s
                    if snap.com is not None and snap.reference is not None:
                        errors.add(snap.com.p_m, snap.reference.p_m)
                        trace.add(snap.t_s, snap.com.p_m, snap.reference.p_m)
                    if rows % 64 == 0:
                        self._progress(s, rows, mcap_rows, mcap_error)
                if time.monotonic() - last_flush >= _FLUSH_S:  # durability: lose at most ~1 s
                    fh.flush()
                    os.fsync(fh.fileno())
                    last_flush = time.monotonic()
            fh.flush()
        except OSError as exc:  # disk full, removed medium...: stop recording, flight continues
            error = f"recording stopped: {exc.strerror or exc}"
            s.active = False
            if s.tlog is not None:
                s.tlog.close()
        finally:
            s.fh = None
            try:
                fh.close()
            except OSError as exc:
                error = error or f"recording stopped: {exc.strerror or exc}"
        if mc is not None:
            try:
                mc.close()
            except Exception as exc:
                mcap_error = f"mcap not finished: {exc}"
                log.error("%s: %s", path.name, mcap_error)
        if s.tlog is not None:
            s.tlog.join(30.0)  # this thread, not the loop's: the tlog's frames are all written before the status
        self._progress(s, rows, mcap_rows, mcap_error, error, active=False)
        if error:
            log.error("%s: %s (%d rows written)", path.name, error, rows)
            return
        try:
            summ = errors.summary(rows, (t_last - t_first) if rows > 1 else 0.0)
            stem = path.with_suffix("")
            Path(f"{stem}.summary.json").write_text(json.dumps(_summary_dict(summ), indent=2))
            if len(trace):
                t_plot, p_plot, r_plot = trace.series()
                plot(Path(f"{stem}.png"), [t - t_plot[0] for t in t_plot], p_plot, r_plot, path.name)
        except Exception as exc:  # summary/plot failure must not hide the CSV
            log.error("%s: summary failed: %r", path.name, exc)
            self._progress(s, rows, mcap_rows, mcap_error, f"summary failed: {exc!r}", active=False)


def _close_quietly(mc: McapRecording) -> None:
    try:
        mc.close()
    except Exception as exc:
        log.debug("mcap close after an error: %r", exc)


_EMPTY: Snapshot = Snapshot(seq=-1)  # 'no row this time' marker of the writer loop


def _summary_dict(s: Summary) -> dict[str, object]:
    def ax(a: AxisError) -> dict[str, float | None]:
        return {"rms_m": None if math.isnan(a.rms_m) else a.rms_m, "max_m": None if math.isnan(a.max_m) else a.max_m}

    return {"rows": s.rows, "rows_with_reference": s.rows_with_reference, "duration_s": s.duration_s,
            "error_x": ax(s.x), "error_y": ax(s.y), "error_z": ax(s.z), "error_norm": ax(s.norm)}
