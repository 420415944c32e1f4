"""The record ring between the front half and the real-time loop, and its control block.

The front half (:class:`~.front_half.FrontHalf`: source, sample gate, resynchronisation,
cueing, inverse kinematics) writes one fixed-size record per accepted sample into a ring of
float64 rows; the loop reads them with one compiled call per tick (:func:`ring_ingest`), which
shapes each sample's joint target into the playback's queue. The ring lives in shared memory
when the front half runs in its worker process (:mod:`~.front_worker`), in a plain array when
it runs in the loop's own process (the fake clock, ``--front-worker off``): the same records,
the same reader. Single producer, single consumer, no lock:

- record ``seq`` (1, 2, ...) goes to row ``seq % N``; the producer writes the payload, its
  checksum, the tail copy of ``seq``, and the head ``seq`` last (separate stores, in this
  order; x86 keeps stores in order);
- the reader takes row ``next % N`` only if head and tail both equal ``next`` and the checksum
  (:func:`record_checksum`, over the payload's bits and ``seq``) matches: a record being
  written, overwritten or torn is never played (it is read again on the next tick, or, if
  it stays bad, counted and skipped once the producer has written past it);
- a record's epoch must be the loop's current one (a sample) or a later one (a
  resynchronisation): anything else is counted as stale and never played.

Record fields (:data:`RECORD_FIELDS`): ``seq, kind, epoch, t_arrival_s`` (loop time of the
sample's arrival), ``dt_s`` (its source interval), ``nominal_dt_s`` (the median of the recent
ones), ``q_target`` (3, rad), the log's source columns (:data:`~.log.SOURCE_COLUMNS`), the
checksum's bits and ``seq`` again.

The control block (:data:`CONTROL_FIELDS`, float64) carries the loop's side: the clock's start
(``perf_counter`` seconds, NaN until the loop starts), the anchor (the reference's joint angles,
written every tick), a resynchronisation request (a counter and its anchor), a sender-lock
release counter and the stop flag; and the worker's: its state and heartbeat (its loop time).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..control.shaping import shaper_reset, shaper_segment
from . import rtcore
from .log import SOURCE_COLUMNS

__all__ = ["CONTROL_FIELDS", "RECORD_FIELDS", "FrontRing", "ring_ingest"]

RECORD_FIELDS: tuple[str, ...] = ("seq", "kind", "epoch", "t_arrival_s", "dt_s", "nominal_dt_s",
                                  "q0", "q1", "q2", *SOURCE_COLUMNS, "check", "seq_tail")
_R = {n: k for k, n in enumerate(RECORD_FIELDS)}  # offsets from the names, never by hand
R_SEQ, R_KIND, R_EPOCH, R_TARR, R_DT, R_NOM, R_Q = (_R[n] for n in (
    "seq", "kind", "epoch", "t_arrival_s", "dt_s", "nominal_dt_s", "q0"))
R_SRC, R_CHECK, R_TAIL = _R[SOURCE_COLUMNS[0]], _R["check"], _R["seq_tail"]
RECORD_WIDTH = len(RECORD_FIELDS)
#: Record kinds: a sample of the current stream; a resynchronisation (the first sample of a
#: new epoch, its target at rest).
K_SAMPLE, K_RESYNC = 1.0, 2.0

CONTROL_FIELDS: tuple[str, ...] = ("t0_s", "anchor0", "anchor1", "anchor2", "resync_req",
                                   "resync_anchor0", "resync_anchor1", "resync_anchor2",
                                   "relock", "stop", "state", "heartbeat_s")
_C = {n: k for k, n in enumerate(CONTROL_FIELDS)}
C_T0, C_ANCHOR, C_REQ, C_REQ_ANCHOR, C_RELOCK, C_STOP, C_STATE, C_HEART = (_C[n] for n in (
    "t0_s", "anchor0", "resync_req", "resync_anchor0", "relock", "stop", "state",
    "heartbeat_s"))
CONTROL_WIDTH = len(CONTROL_FIELDS)
#: Worker states in the control block.
S_STARTING, S_READY, S_FAILED, S_ENDED = 0.0, 1.0, 2.0, 3.0

#: The reader's cursor (int64): the next sequence number, records taken, stale, bad
#: (unreadable records skipped), overruns (records overwritten before they were read).
CURSOR_FIELDS: tuple[str, ...] = ("next", "taken", "stale", "bad", "overruns")
U_NEXT, U_TAKEN, U_STALE, U_BAD, U_OVERRUN = range(len(CURSOR_FIELDS))
#: The reader's facts (float64): epoch, nominal interval (s), last arrival (s), a bad
#: record's sequence number seen on the previous call (NaN: none).
INFO_FIELDS: tuple[str, ...] = ("epoch", "nominal_dt_s", "t_arrival_s", "bad_seen")
I_EPOCH, I_NOM, I_TARR, I_BADSEEN = range(len(INFO_FIELDS))

#: :func:`ring_ingest`'s result bits.
F_NEW, F_RESYNC, F_FULL, F_STALE = 1, 2, 4, 8

#: Rows of the ring (at 100 Hz, 2.5 s of samples; the loop reads every tick).
RING_ROWS = 256


@nb.njit(cache=True)
def record_checksum(words: np.ndarray, seq: float) -> np.uint64:
    """FNV-style hash of a record's payload bits ``words`` (uint64 view of the fields between
    ``seq`` and ``check``) and its ``seq``: a record mixed from two writes fails it."""
    h = np.uint64(14695981039346656037) ^ np.uint64(int(seq))
    for i in range(R_KIND, R_CHECK):
        h = (h ^ words[i]) * np.uint64(0x100000001B3)
    return h


class FrontRing:
    """The ring (``rows`` records) and the control block, on ``buffer`` (a shared-memory
    buffer of :meth:`nbytes` bytes) or on fresh arrays.

    Attributes
    ----------
    rows : (N, RECORD_WIDTH) float64 array
    words : the same memory as uint64
    control : (CONTROL_WIDTH,) float64 array
    """

    def __init__(self, buffer=None, *, rows: int = RING_ROWS) -> None:
        n = rows * RECORD_WIDTH + CONTROL_WIDTH
        if buffer is None:
            flat = np.zeros(n)
        else:
            flat = np.ndarray((n,), dtype=np.float64, buffer=buffer)
        self.rows = flat[:rows * RECORD_WIDTH].reshape(rows, RECORD_WIDTH)
        self.words = self.rows.view(np.uint64)
        self.control = flat[rows * RECORD_WIDTH:]
        self._seq = 0  # the producer's last sequence number
        if buffer is None:
            self.reset()

    def reset(self) -> None:
        """Empty ring, no clock, no request."""
        self.rows[:] = 0.0
        self.control[:] = 0.0
        self.control[C_T0] = math.nan
        self._seq = 0

    @staticmethod
    def nbytes(rows: int = RING_ROWS) -> int:
        """The bytes a ring of ``rows`` records and its control block take."""
        return 8 * (rows * RECORD_WIDTH + CONTROL_WIDTH)

    def write(self, kind: float, epoch: int, t_arrival_s: float, dt_s: float,
              nominal_dt_s: float, q_target, source_fields) -> int:
        """Publish one record (the producer's side; module docstring). Returns its ``seq``."""
        seq = self._seq + 1
        row = self.rows[seq % self.rows.shape[0]]
        row[R_KIND], row[R_EPOCH], row[R_TARR] = kind, float(epoch), t_arrival_s
        row[R_DT], row[R_NOM] = dt_s, nominal_dt_s
        row[R_Q:R_Q + 3] = q_target
        row[R_SRC:R_CHECK] = source_fields
        w = self.words[seq % self.rows.shape[0]]
        w[R_CHECK] = record_checksum(w, float(seq))
        row[R_TAIL] = float(seq)
        row[R_SEQ] = float(seq)  # last: the record is readable from here on
        self._seq = seq
        return seq


def new_cursor() -> tuple[np.ndarray, np.ndarray]:
    """The reader's cursor (int64, :data:`CURSOR_FIELDS`) and facts (float64,
    :data:`INFO_FIELDS`) before any record."""
    cursor = np.zeros(len(CURSOR_FIELDS), dtype=np.int64)
    cursor[U_NEXT] = 1
    info = np.zeros(len(INFO_FIELDS))
    info[I_NOM] = 0.01
    info[I_TARR] = math.nan
    info[I_BADSEEN] = math.nan
    return cursor, info


@nb.njit(cache=True)
def ring_ingest(rows, words, cursor, info, pb, cur, segs, segdt, srow, sstate, tol, cap,
                margin_s, speed_tc_s, src_out, qt_out, local, local_w, control, anchor) -> int:
    """Take the records published since the last call (module docstring) into the playback.

    A sample of the current epoch is shaped (:func:`~spheresim.control.shaping.shaper_segment`
    on the shaper row ``srow`` and state ``sstate``) into the playback's next queue slot
    (``pb``, ``cur``, ``segs``, ``segdt``: :func:`~.rtcore.playback_advance`'s arrays), and the
    speed is trimmed so the backlog returns to ``margin_s`` (time constant ``speed_tc_s``). A
    resynchronisation empties the queue and holds still at its target for one nominal interval
    plus the margin, with the shaper at rest there. ``src_out`` gets the record's source
    columns, ``qt_out`` its target; ``local`` is (RECORD_WIDTH,) float64 scratch and
    ``local_w`` the same memory as uint64. ``anchor`` (3,), the reference's joint angles (rad),
    is written into the control block ``control`` first (the front half's anchor for a
    resynchronisation it decides itself).

    Returns the :data:`F_NEW` | :data:`F_RESYNC` | :data:`F_FULL` | :data:`F_STALE` bits;
    :data:`F_FULL`: the playback's queue is full, the record not taken (grow it, call again).
    """
    for j in range(3):
        control[C_ANCHOR + j] = anchor[j]
    flags = 0
    n_rows = rows.shape[0]
    K = segdt.shape[0]
    while True:
        nxt = cursor[U_NEXT]
        slot = nxt % n_rows
        head = rows[slot, R_SEQ]
        if head < nxt:
            break  # not written yet
        for i in range(RECORD_WIDTH):
            local[i] = rows[slot, i]
        lw = local_w
        ok = (head == nxt and local[R_SEQ] == head and local[R_TAIL] == head
              and record_checksum(lw, head) == lw[R_CHECK])
        if not ok:
            if head > nxt and local[R_TAIL] == head:  # lapped: records were overwritten
                cursor[U_OVERRUN] += int(head - nxt)
                cursor[U_NEXT] = int(head)
                continue
            # being written, or torn: try again next call; a record still bad then is skipped
            if info[I_BADSEEN] == nxt:
                cursor[U_BAD] += 1
                cursor[U_NEXT] = nxt + 1
                info[I_BADSEEN] = math.nan
                continue
            info[I_BADSEEN] = nxt
            break
        kind, epoch = local[R_KIND], local[R_EPOCH]
        q_ok = (math.isfinite(local[R_Q]) and math.isfinite(local[R_Q + 1])
                and math.isfinite(local[R_Q + 2]))
        dt = local[R_DT]
        nom = local[R_NOM]
        if kind == K_RESYNC and epoch > info[I_EPOCH] and q_ok and nom > 0.0:
            pb[rtcore.PB_COUNT] = 0.0
            pb[rtcore.PB_HEAD] = 0.0
            pb[rtcore.PB_CURDT] = nom + margin_s
            for j in range(3):
                cur[0, j] = local[R_Q + j]
                cur[1, j] = 0.0
                cur[2, j] = 0.0
                qt_out[j] = local[R_Q + j]
            pb[rtcore.PB_TAU] = 0.0
            pb[rtcore.PB_SPEED] = 1.0
            pb[rtcore.PB_HAS] = 1.0
            shaper_reset(sstate, 0, qt_out, cur[1])
            info[I_EPOCH] = epoch
            flags |= F_RESYNC | F_NEW
        elif (kind == K_SAMPLE and epoch == info[I_EPOCH] and pb[rtcore.PB_HAS] != 0.0
              and q_ok and dt > 0.0 and math.isfinite(dt)):
            n = int(pb[rtcore.PB_COUNT])
            if n >= K:
                flags |= F_FULL
                break
            head_k = int(pb[rtcore.PB_HEAD])
            backlog = pb[rtcore.PB_CURDT] - pb[rtcore.PB_TAU]
            for k in range(n):
                backlog += segdt[(head_k + k) % K]
            k = (head_k + n) % K
            shaper_segment(srow, sstate, local[R_Q:R_Q + 3], dt, tol, segs[k], cap)
            segdt[k] = dt
            pb[rtcore.PB_COUNT] = n + 1.0
            for j in range(3):
                qt_out[j] = local[R_Q + j]
            pb[rtcore.PB_SPEED] = min(1.1, max(0.9, 1.0 + (backlog - margin_s) / speed_tc_s))
            flags |= F_NEW
        else:
            cursor[U_STALE] += 1
            cursor[U_NEXT] = nxt + 1
            flags |= F_STALE
            continue
        info[I_NOM] = nom if nom > 0.0 else info[I_NOM]
        info[I_TARR] = local[R_TARR]
        pb[rtcore.PB_ARRIVAL] = local[R_TARR]
        for i in range(src_out.shape[0]):
            src_out[i] = local[R_SRC + i]
        cursor[U_TAKEN] += 1
        cursor[U_NEXT] = nxt + 1
    return flags
