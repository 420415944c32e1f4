"""Run logs: one CSV row per tick, and an event log of JSON lines beside it.

The real-time thread writes each tick row into a preallocated ring buffer of float64 rows, one
column per entry of :data:`COLUMNS` (its width comes from the column definitions; the string
columns ``state`` and ``mode`` hold their index in :data:`~.states.STATES` and
:data:`~.states.MODES`): the compiled :func:`~.rtcore.write_row` fills it, nothing is allocated
and nothing blocks (when ``max_queue`` rows wait, the row is dropped and counted). Events (rare)
go to a ``collections.deque``. Every 10 ms the sender — a thread, or, in the real-time loop, the
loop itself after a tick (``sender="caller"``, :meth:`RunLog.pump`: no second thread competing
for the interpreter lock) — takes both and pipes them to a writer *process*
(:mod:`~spheresim.runtime._log_writer`): the rows as one block of raw float64 bytes, which
the writer decodes, formats and writes, flushing both files after every batch: formatting
1000 CSV rows a second in the real-time process held its interpreter lock often enough to double
the missed deadlines at 1 kHz (measured). A crash of
the real-time process loses only what it had not sent (~10-20 ms): the writer sees the pipe end
and writes the rest. It ``fsync``\\ s every ``fsync_interval_s`` against a power loss.

Files
-----
``PATH`` (CSV, header line, then a row per tick): :data:`COLUMNS`. Angles in rad, rates in
rad/s, accelerations in rad/s², currents in A, voltages in V (the command after the limits;
for a servo axis its current demand, A, in the same columns),
``tick_us`` the tick's compute time up to its command to the drive, ``residual_*_Nm`` the
torque on each ring its machine file does not explain, as of the last fresh feedback (a real
drive's momentum observer, :mod:`~.momentum_observer`; NaN with the simulated drive). The
source columns
(:data:`SOURCE_COLUMNS`) are those of
the sample the tick plays, the last accepted one (NaN before the first): its time, attitude in
degrees, body rates (rad/s, body axes) and body-axis specific force (m/s², NaN when the source
gives none): what the cue-quality metric of ``spheresim run`` needs of the aircraft
(:mod:`~spheresim.runtime.log_flight`).

``PATH`` with the suffix replaced by ``.events.jsonl``: one JSON object per line with at least
``t`` (loop time, s) and ``kind``: ``run_start`` (with ``clock_t0_ns``, the monotonic clock at
time zero, and the configuration), ``transition`` (``frm``, ``to``, ``reason``),
``rejected`` (a rejected packet: ``reason``, ``detail``, ``origin``), ``command``, ``fault``,
``hold``, ``soft_start``, ``refused``, ``exception``, ``run_end`` (the report), ...

:func:`read_log` reads both back (tolerating a torn last line after a crash).
"""

from __future__ import annotations

import collections
import csv
import json
import math
import os
import pickle
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .states import MODES, STATES

__all__ = ["COLUMNS", "COLUMN_INDEX", "ROW_GROUPS", "ROW_WIDTH", "STRING_COLUMNS", "LogData",
           "RunLog", "SOURCE_COLUMNS", "SourceFields", "decode_rows", "encode_row",
           "events_path_for", "read_log"]

#: The columns of the source sample a tick plays (they follow ``t_s, state, mode``).
SOURCE_COLUMNS: tuple[str, ...] = (
    "source_t_s", "source_roll_deg", "source_pitch_deg", "source_heading_deg",
    "source_p_rad_s", "source_q_rad_s", "source_r_rad_s",
    "source_fx_m_s2", "source_fy_m_s2", "source_fz_m_s2",
)

#: Columns of the tick log, in order.
COLUMNS: tuple[str, ...] = (
    "t_s", "state", "mode", *SOURCE_COLUMNS,
    "theta_target_rad", "psi_target_rad", "phi_target_rad",
    "theta_ref_rad", "psi_ref_rad", "phi_ref_rad",
    "theta_dot_ref_rad_s", "psi_dot_ref_rad_s", "phi_dot_ref_rad_s",
    "theta_ddot_ref_rad_s2", "psi_ddot_ref_rad_s2", "phi_ddot_ref_rad_s2",
    "theta_rad", "psi_rad", "phi_rad", "theta_dot_rad_s", "psi_dot_rad_s", "phi_dot_rad_s",
    "i_outer_A", "i_middle_A", "i_inner_A",
    "v_outer_V", "v_middle_V", "v_inner_V",
    "tick_us", "drive_ok", "fault_latched",
    "residual_outer_Nm", "residual_middle_Nm", "residual_inner_Nm",
)
_NO_SOURCE = (math.nan,) * len(SOURCE_COLUMNS)
#: The string columns and the names their codes index.
STRING_COLUMNS: dict[str, tuple[str, ...]] = {"state": STATES, "mode": MODES}
_STRING_COLUMNS = tuple(STRING_COLUMNS)
#: Width of a tick row (float64 entries): one per column.
ROW_WIDTH = len(COLUMNS)
#: Column name -> its index in a row (a block filling a column of its own writes
#: ``row[COLUMN_INDEX[name]]`` after :func:`~.rtcore.write_row`).
COLUMN_INDEX: dict[str, int] = {name: k for k, name in enumerate(COLUMNS)}
_INDEX = COLUMN_INDEX


def _group(first: str, names: tuple[str, ...] = ()) -> int:
    """The column of ``first``, checking that ``names`` follow it in order."""
    k = _INDEX[first]
    if tuple(COLUMNS[k:k + len(names)]) != names:
        raise RuntimeError(f"log columns: {names} do not follow each other in COLUMNS")
    return k


def _axes(fmt: str) -> tuple[str, ...]:
    return tuple(fmt.format(a) for a in ("theta", "psi", "phi"))


#: First column of each group :func:`~.rtcore.write_row` fills, found by name in
#: :data:`COLUMNS` (so a column added anywhere moves them along).
ROW_GROUPS = np.array([
    _group("t_s"), _group("state"), _group("mode"),
    _group("source_t_s", SOURCE_COLUMNS),
    _group("theta_target_rad", _axes("{}_target_rad")),
    _group("theta_ref_rad", _axes("{}_ref_rad")),
    _group("theta_dot_ref_rad_s", _axes("{}_dot_ref_rad_s")),
    _group("theta_ddot_ref_rad_s2", _axes("{}_ddot_ref_rad_s2")),
    _group("theta_rad", _axes("{}_rad") + _axes("{}_dot_rad_s")
           + ("i_outer_A", "i_middle_A", "i_inner_A")),
    _group("v_outer_V", ("v_outer_V", "v_middle_V", "v_inner_V")),
    _group("tick_us"), _group("drive_ok"), _group("fault_latched"),
], dtype=np.int64)
ROW_GROUPS.setflags(write=False)
_FORMAT = ",".join("%s" if c in STRING_COLUMNS else "%.6f" if c == "t_s" else "%.10g"
                   for c in COLUMNS) + "\n"
_STOP = object()


def encode_row(values) -> np.ndarray:
    """A row given as values in the order of :data:`COLUMNS` (strings for ``state`` and
    ``mode``) as the ring's (ROW_WIDTH,) float64 row."""
    if len(values) != ROW_WIDTH:
        raise ValueError(f"a log row has {ROW_WIDTH} values ({len(values)} given)")
    row = np.empty(ROW_WIDTH)
    for k, (name, v) in enumerate(zip(COLUMNS, values, strict=True)):
        table = STRING_COLUMNS.get(name)
        row[k] = table.index(v) if table is not None else float(v)
    return row


def decode_rows(block: np.ndarray) -> dict[str, np.ndarray]:
    """Rows of the ring (n, ROW_WIDTH) as columns: floats, and the names for the string
    columns."""
    out: dict[str, np.ndarray] = {}
    for k, name in enumerate(COLUMNS):
        table = STRING_COLUMNS.get(name)
        if table is None:
            out[name] = np.array(block[:, k], dtype=float)
        else:
            out[name] = np.array([table[int(c)] for c in block[:, k]], dtype=object)
    return out


class SourceFields:
    """The :data:`SOURCE_COLUMNS` of a tick row, from the sample the tick plays.

    Call it with the live chain's last accepted sample (a
    :class:`~spheresim.runtime.gate.CheckedSample`, or None before the first) on every
    tick: the values are computed once per sample and the same tuple is returned until the
    sample changes (a checked sample is immutable), so the tick pays one identity test.
    """

    def __init__(self) -> None:
        self._sample: object = None
        self._values: tuple = _NO_SOURCE

    def __call__(self, sample) -> tuple:
        """The source values (:data:`SOURCE_COLUMNS` order) of ``sample``."""
        if sample is not self._sample:
            self._sample = sample
            self._values = _NO_SOURCE if sample is None else self._of(sample)
        return self._values

    @staticmethod
    def _of(s) -> tuple:
        eul = s.euler_rad
        w = s.omega_body_rad_s
        f = s.specific_force_body_m_s2
        force = (math.nan,) * 3 if f is None else (float(f[0]), float(f[1]), float(f[2]))
        return (float(s.t_s), math.degrees(eul[0]), math.degrees(eul[1]), math.degrees(eul[2]),
                float(w[0]), float(w[1]), float(w[2]), *force)


def events_path_for(path: str | Path) -> Path:
    """The event log beside the tick log ``path`` (``run.csv`` -> ``run.events.jsonl``)."""
    p = Path(path)
    return p.with_name(p.stem + ".events.jsonl")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def _clean(o):
    """Replace non-finite floats (not JSON) by None, recursively."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


class RunLog:
    """The tick log and the event log, written by a separate process (module docstring).

    Parameters
    ----------
    path : path
        The CSV file (created, or overwritten); the event log goes beside it.
    send_interval_s : float
        How often the sender thread pipes the queued items to the writer (s).
    fsync_interval_s : float or None
        Time between ``os.fsync`` calls of the writer (s), None for never.
    max_queue : int
        Rows the ring holds (and events the event queue holds) before dropping.

    Attributes
    ----------
    rows, events, dropped : int
        Rows and events handed to the writer, items dropped because the ring or the queue was
        full.
    error : str or None
        Why writing stopped early (the writer process died, ...).
    """

    def __init__(self, path: str | Path, *, send_interval_s: float = 0.01,
                 fsync_interval_s: float | None = 1.0, max_queue: int = 200_000,
                 sender: str = "thread") -> None:
        if sender not in ("thread", "caller"):
            raise ValueError(f"sender = {sender!r}; expected 'thread' or 'caller'")
        self.path = Path(path)
        self.events_path = events_path_for(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.send_interval_s = float(send_interval_s)
        self.fsync_interval_s = fsync_interval_s
        self._q: collections.deque = collections.deque()
        self._max_queue = int(max_queue)
        # The ring of tick rows: written at _w, sent from _r (counts; the slot is count % n).
        self._ring = np.full((max(1, self._max_queue), ROW_WIDTH), np.nan)
        self._w = self._r = 0
        with open(self.path, "w", newline="") as fh:
            fh.write(",".join(COLUMNS) + "\n")
        open(self.events_path, "w").close()
        self._proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("_log_writer.py")), str(self.path),
             str(self.events_path), str(fsync_interval_s or 0.0), _FORMAT,
             json.dumps({str(_INDEX[c]): list(t) for c, t in STRING_COLUMNS.items()})],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, close_fds=True)
        assert self._proc.stdin is not None, "stdin=PIPE gives a pipe"
        self._pipe = self._proc.stdin
        self.rows = self.events = self.dropped = 0
        self.error: str | None = None
        self._closed = False
        self.sender = sender
        self._thread: threading.Thread | None = None
        if sender == "thread":
            self._thread = threading.Thread(target=self._run, name="run-log-sender",
                                            daemon=True)
            self._thread.start()
        else:
            # The caller sends (pump): no second thread in the real-time process. A sender
            # thread there took the interpreter lock from the loop every 10 ms, and whenever
            # the loop made a system call (each releases the lock), for up to the switch
            # interval: ~1 % of the ticks 100-300 µs longer (measured).
            self._fd = self._pipe.fileno()
            os.set_blocking(self._fd, False)
            self._unsent = b""
            self._last_send = -math.inf

    @property
    def helper_ids(self) -> list[int]:
        """The writer's process id and the sender thread's id (kept off the loop's core)."""
        tid = self._thread.native_id if self._thread is not None else None
        return [self._proc.pid] + ([tid] if tid else [])

    @property
    def alive(self) -> bool:
        """The sender (thread, or the caller's pipe) and the writer process are running."""
        sending = self._thread.is_alive() if self._thread is not None else self.error is None
        return sending and self._proc.poll() is None

    # -- the caller as the sender (sender="caller") ----------------------------------------------
    def pump(self, *, max_events: int = 4) -> None:
        """Send what waits to the writer, at most every ``send_interval_s`` and never blocking
        (``sender="caller"``; the real-time loop calls it after each tick's row). A writer
        that is behind keeps the rows in the ring until the pipe takes them again; at most
        ``max_events`` events are serialised per call (each costs tens of µs)."""
        now = time.monotonic()
        if now - self._last_send < self.send_interval_s or self.error is not None:
            return
        self._last_send = now
        if self._unsent:
            self._write_unsent()
            if self._unsent:
                return
        msg = self._message(max_events)
        if msg:
            self._unsent = msg
            self._write_unsent()

    def _message(self, max_events: int | None) -> bytes:
        """The rows and events waiting, framed for the writer (b"" if none)."""
        items: list = []
        block = self._take_rows()
        if block is not None:
            items.append(block)
        q = self._q
        while q and (max_events is None or len(items) < max_events + 1):
            it = q.popleft()
            if isinstance(it, dict):
                items.append(json.dumps(_clean(it), default=_json_default) + "\n")
                self.events += 1
        if not items:
            return b""
        data = pickle.dumps(items, protocol=pickle.HIGHEST_PROTOCOL)
        return struct.pack("<I", len(data)) + data

    def _write_unsent(self) -> None:
        try:
            n = os.write(self._fd, self._unsent)
        except BlockingIOError:
            return
        except OSError as exc:  # the writer died: record, stop sending
            self.error = repr(exc)
            self._unsent = b""
            return
        self._unsent = self._unsent[n:]

    # -- producer side (the real-time thread) ----------------------------------------------------
    def _put(self, item) -> None:
        if len(self._q) >= self._max_queue:
            self.dropped += 1
        else:
            self._q.append(item)

    def row(self, values: tuple) -> None:
        """Queue one tick row given as values in the order of :data:`COLUMNS` (the slow path,
        for tools and tests: the loop uses :meth:`put`)."""
        self.put(encode_row(values))

    def put(self, row: np.ndarray) -> None:
        """Queue one tick row already encoded ((ROW_WIDTH,) float64, :func:`encode_row`):
        copied into the ring, or dropped and counted when the ring is full."""
        w = self._w
        n = self._ring.shape[0]
        if w - self._r >= n:
            self.dropped += 1
            return
        self._ring[w % n] = row
        self._w = w + 1

    def event(self, t: float, kind: str, **fields) -> None:
        """Queue one event."""
        self._put({"t": round(float(t), 6), "kind": kind, **fields})

    def event_dict(self, ev: dict) -> None:
        """Queue one event given as a dict (with ``t`` and ``kind``)."""
        self._put(dict(ev))

    # -- sender thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        q, pipe = self._q, self._pipe
        stop = False
        try:
            while not stop:
                # Every interval, whatever waits: a sender looping on each new row would take
                # the interpreter lock from the real-time thread a thousand times a second.
                time.sleep(self.send_interval_s)
                items: list = []
                block = self._take_rows()
                if block is not None:
                    items.append(block)
                while q and len(items) < 5000:
                    it = q.popleft()
                    if it is _STOP:
                        stop = True
                    elif isinstance(it, dict):
                        # Events are rare: serialised here, where numpy values can be turned
                        # into JSON (the writer imports no numpy).
                        items.append(json.dumps(_clean(it), default=_json_default) + "\n")
                        self.events += 1
                if stop:  # rows queued before the stop
                    block = self._take_rows()
                    if block is not None:
                        items.append(block)
                if items:
                    data = pickle.dumps(items, protocol=pickle.HIGHEST_PROTOCOL)
                    pipe.write(struct.pack("<I", len(data)) + data)
                    pipe.flush()
        except Exception as exc:  # the writer died, a broken pipe: record, stop sending
            self.error = repr(exc)
        finally:
            try:
                pipe.close()
            except Exception:
                pass

    def _close_caller(self, timeout_s: float) -> None:
        """The caller's last send: everything left, waiting for the pipe (bounded)."""
        end = time.monotonic() + timeout_s
        if self.error is None:
            self._unsent += self._message(None)
            while self._unsent and self.error is None and time.monotonic() < end:
                self._write_unsent()
                if self._unsent:
                    time.sleep(0.001)
            if self._unsent and self.error is None:
                self.error = "the log writer did not take the last rows in time"
        try:
            self._pipe.close()
        except Exception:
            pass

    def _take_rows(self) -> bytes | None:
        """The rows written since the last call, as raw float64 bytes (sender thread)."""
        w, r = self._w, self._r
        if w == r:
            return None
        n = self._ring.shape[0]
        a, b = r % n, w % n
        if a < b:
            data = self._ring[a:b].tobytes()
        else:  # wrapped (or exactly full)
            data = self._ring[a:].tobytes() + self._ring[:b].tobytes()
        self._r = w  # after the copy: the loop never overwrites rows not yet taken
        self.rows += w - r
        return data

    def close(self, timeout_s: float = 10.0) -> None:
        """Send everything queued, let the writer write, flush and ``fsync`` it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._q.append(_STOP)
            self._thread.join(timeout_s)
        else:
            self._close_caller(timeout_s)
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.error = self.error or "the log writer did not finish in time"
            self._proc.kill()
        if self._proc.returncode not in (0, None) and self.error is None:
            self.error = f"the log writer exited with status {self._proc.returncode}"


@dataclass
class LogData:
    """A run log read back.

    Attributes
    ----------
    columns : dict[str, numpy.ndarray]
        Numeric columns (float arrays; NaN where empty).
    state, mode : numpy.ndarray of str
    events : list of dict
    missing_columns : list of str
        Columns of :data:`COLUMNS` the file lacks (read as NaN).
    skipped_rows : int
        Torn or malformed rows left out (a cut-off last row, ...).
    """

    columns: dict[str, np.ndarray]
    state: np.ndarray
    mode: np.ndarray
    events: list[dict] = field(default_factory=list)
    missing_columns: list[str] = field(default_factory=list)
    skipped_rows: int = 0

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "state":
            return self.state
        if name == "mode":
            return self.mode
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.state)

    @property
    def t(self) -> np.ndarray:
        """Tick times (s)."""
        return self.columns["t_s"]

    def transitions(self) -> list[list]:
        """``[t, from, to, reason]`` of the transition events."""
        return [[e["t"], e.get("frm"), e.get("to"), e.get("reason")] for e in self.events
                if e.get("kind") == "transition"]


#: Columns without which a file is not a tick log at all.
_KEY_COLUMNS = ("t_s", "state", "mode")


def read_log(path: str | Path) -> LogData:
    """Read a tick log and its event log.

    A log cut off by a crash or a full disk is read up to its last complete row (a torn last
    row is skipped); columns of :data:`COLUMNS` missing from an older or cut header read as NaN
    and are listed in :attr:`LogData.missing_columns`.

    Raises
    ------
    InputError
        The file cannot be read, is empty, is not a tick log (no ``t_s``, ``state``, ``mode``
        columns, e.g. ``spheresim fly``'s ``trace.csv``), is cut off inside its header, or holds
        no complete row. The message names the file.
    """
    from ..errors import InputError

    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            all_rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: cannot read the run log ({exc})") from None
    if not header:
        raise InputError(f"{path}: the file is empty; expected a tick log of spheresim run --log")
    header = [h.strip() for h in header]
    if not all_rows and len(header) < len(COLUMNS) and \
            header[:-1] == list(COLUMNS[:len(header) - 1]):
        raise InputError(f"{path}: the log is cut off inside its header line ({len(header)} "
                         f"of {len(COLUMNS)} columns) and holds no ticks")
    missing_key = [c for c in _KEY_COLUMNS if c not in header]
    if missing_key:
        raise InputError(
            f"{path}: not a tick log of spheresim run --log: no column(s) "
            f"{', '.join(missing_key)} (the header starts {', '.join(header[:4])}); "
            "expected the columns of docs/outputs.md (a fly trace.csv is not replayed: its "
            "plots are already in the fly --out directory)")
    n = len(header)
    rows = [r for r in all_rows if len(r) == n]
    cols: dict[str, np.ndarray] = {}
    idx = {name: k for k, name in enumerate(header)}
    good = []
    for r in rows:
        try:
            float(r[idx["t_s"]])
            float(r[-1])
            good.append(r)
        except (ValueError, IndexError):
            continue
    if not good:
        what = "a header but no tick rows" if not all_rows else \
            f"no complete tick row ({len(all_rows)} torn or malformed)"
        raise InputError(f"{path}: the log has {what}; nothing to replay")
    for name, k in idx.items():
        if name in _STRING_COLUMNS:
            continue
        vals = []
        for r in good:
            try:
                vals.append(float(r[k]) if r[k] != "" else math.nan)
            except ValueError:
                vals.append(math.nan)
        cols[name] = np.array(vals, dtype=float)
    t_log = cols["t_s"]
    back = np.flatnonzero(np.diff(t_log) < 0)
    if back.size:  # (a reversed log replayed to a negative duration, exit 0)
        k = int(back[0]) + 1
        raise InputError(f"{path}: tick row {k + 1} has t_s = {t_log[k]:g} s after "
                         f"{t_log[k - 1]:g} s; expected the increasing times spheresim run "
                         "writes (a log sorted or joined from pieces?)")
    missing = [c for c in COLUMNS if c not in idx]
    for name in missing:
        if name not in _STRING_COLUMNS:
            cols[name] = np.full(len(good), math.nan)
    state = np.array([r[idx["state"]] for r in good], dtype=object)
    mode = np.array([r[idx["mode"]] for r in good], dtype=object)
    events: list[dict] = []
    ep = events_path_for(path)
    if ep.exists():
        from ..inputs import read_user_text

        for line in read_user_text(ep, what="the log's event file",
                                   expected="the JSON lines spheresim run wrote beside "
                                            "the log", torn_ok=True).splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return LogData(columns=cols, state=state, mode=mode, events=events,
                   missing_columns=missing, skipped_rows=len(all_rows) - len(good))
