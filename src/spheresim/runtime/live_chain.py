"""The loop's side of the live pipeline: the records of the front half (:mod:`.front_half`:
source, sample gate, cueing, inverse kinematics, in the worker process or in the tick) shaped
(the very shaper of the offline ``fly`` pipeline) into a playback that turns the shaped
reference into one reference per tick. One compiled call per tick
(:func:`~.front_ring.ring_ingest`) takes the new records into the playback.

Rates and playback
------------------
As in ``spheresim.pipeline.fly``, cueing, inverse kinematics and shaping run once per accepted
sample, over the sample interval ``dt`` of the source's time stamps; the shaper holds a constant
acceleration over each interval, so its motion over the interval is an exact quadratic
*segment* ``(dt, q0, qd0, qdd)``. Segments are queued and played back to back at the tick rate,
so the reference is continuous in angle and rate whatever the arrival jitter:

- a *jitter margin* (default 5 ms) of playback backlog is kept: at a (re)start the playback
  holds still for one sample interval plus the margin, then plays; the reference thus reaches
  a sample's shaped target one sample interval plus the margin after the sample arrived;
- the playback speed is trimmed within [0.9, 1.1] so that the backlog found at each arrival
  returns to the margin (source clock drift, bursts); rates scale with the speed and
  accelerations with its square, which the hard limits of the supervisor (margin 1 against the
  shaping's 0.8) absorb;
- when the queue runs dry (a late or lost packet), the shaper is stepped towards the *last
  target*, held, over the nominal interval: between packets the last target is held and the
  reference brakes onto it within the shaping limits;
- a gap longer than ``max_gap_s`` (or a new stream) *resynchronises* (the front half decides):
  cueing restarts on the new sample, the inverse kinematics takes the solution nearest an
  anchor (where the reference is: the loop writes it into the ring's control block every
  tick), the shaper restarts at rest there, and ``epoch`` increments, so the supervisor
  soft-starts from where it is to the new reference. The supervisor asks for one when it
  engages (:meth:`LiveChain.resync`, nearest home) and engages once the new epoch is read.
"""

from __future__ import annotations

import math

import numpy as np

from ..control.shaping import AxisLimits, ReferenceShaper
from ..errors import InputError
from . import front_ring as fr
from . import rtcore
from .log import SOURCE_COLUMNS

__all__ = ["LiveChain"]


#: Segments the playback's queue holds before it grows (a 100-Hz source keeps 1-2 queued).
_RING = 64


class LiveChain:
    """The front half's records shaped and played back per tick (module docstring).

    Parameters
    ----------
    limits : AxisLimits
        Shaping limits (``AxisLimits.from_machine(machine)`` in the loop).
    ring : FrontRing, optional
        The records' ring (a fresh in-process one if omitted).
    jitter_margin_s : float
        Playback backlog kept against arrival jitter (s).

    Attributes
    ----------
    epoch : int
        The epoch of the records played (0: none yet).
    q_target : (3,) array
        Joint angles (rad) of the cueing target of the last record (NaN before the first).
    source_fields : (10,) array
        The log's source columns of the last record (:data:`~.log.SOURCE_COLUMNS`).
    """

    def __init__(self, limits: AxisLimits, *, ring: fr.FrontRing | None = None,
                 jitter_margin_s: float = 0.005, speed_time_constant_s: float = 0.2) -> None:
        self.ring = ring if ring is not None else fr.FrontRing()
        self.margin_s = float(jitter_margin_s)
        self._speed_tc = float(speed_time_constant_s)
        self.shaper = ReferenceShaper(limits)
        #: The shaper's capability flags as the chain's compiled calls write them: the
        #: chain's own array for the run (the shaper's Python step rebinds its attribute).
        self.capability = np.zeros(3, dtype=bool)
        self.q_target = np.full(3, np.nan)
        self.source_fields = np.full(len(SOURCE_COLUMNS), np.nan)
        self.cursor, self.info = fr.new_cursor()
        self._local = np.zeros(fr.RECORD_WIDTH)
        self._local_w = self._local.view(np.uint64)
        # The playback (rtcore.playback_advance): its state, the current segment (start angle,
        # start rate, acceleration) and the queue after it, a ring of preallocated segments
        # (grown, outside the tick's compiled code, if a burst ever fills it).
        self._pb = np.zeros(len(rtcore.PLAYBACK_FIELDS))
        self._pb[rtcore.PB_TPREV] = np.nan
        self._pb[rtcore.PB_ARRIVAL] = np.nan
        self._pb[rtcore.PB_SPEED] = 1.0
        self._cur = np.zeros((3, 3))
        self._segs = np.zeros((_RING, 3, 3))
        self._segdt = np.zeros(_RING)
        self._ref = np.zeros((3, 3))
        self._resync_asked = 0

    @property
    def epoch(self) -> int:
        """The epoch of the records played (0: none yet)."""
        return int(self.info[fr.I_EPOCH])

    @property
    def has_target(self) -> bool:
        """Whether a live reference exists (a record was taken since the first epoch)."""
        return self._pb[rtcore.PB_HAS] != 0.0

    @property
    def _has_cur(self) -> bool:
        return self.has_target

    @_has_cur.setter
    def _has_cur(self, value: bool) -> None:
        self._pb[rtcore.PB_HAS] = 1.0 if value else 0.0

    @property
    def playback_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray]:
        """The playback's own arrays ``(state, current segment, queue, queue lengths,
        reference)`` (:func:`~.rtcore.playback_advance`; no copies, for the steady tick: ask
        again each tick, the queue's arrays grow after a burst)."""
        return self._pb, self._cur, self._segs, self._segdt, self._ref

    @property
    def queue_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The playback queue's ``(segments, lengths)``: the two arrays a burst replaces
        (:meth:`_grow`), which the steady tick therefore takes anew each tick."""
        return self._segs, self._segdt

    def age(self, t: float) -> float:
        """Time since the last record's sample arrived (s); inf if none."""
        a = self._pb[rtcore.PB_ARRIVAL]
        return math.inf if math.isnan(a) else t - float(a)

    @property
    def nominal_dt(self) -> float:
        """The source's typical sample interval (s), as the front half last gave it."""
        return float(self.info[fr.I_NOM])

    def backlog(self) -> float:
        """Playback time queued ahead of the current point (s)."""
        if not self.has_target:
            return 0.0
        pb, K = self._pb, self._segdt.shape[0]
        head, n = int(pb[rtcore.PB_HEAD]), int(pb[rtcore.PB_COUNT])
        return (float(pb[rtcore.PB_CURDT]) - float(pb[rtcore.PB_TAU])) + \
            sum(float(self._segdt[(head + k) % K]) for k in range(n))

    @property
    def speed(self) -> float:
        """Current playback speed."""
        return float(self._pb[rtcore.PB_SPEED])

    @speed.setter
    def speed(self, value: float) -> None:
        self._pb[rtcore.PB_SPEED] = value

    @property
    def last_arrival_s(self) -> float | None:
        """Loop time of the last record's sample (None before the first)."""
        a = float(self._pb[rtcore.PB_ARRIVAL])
        return None if math.isnan(a) else a

    def _grow(self) -> None:
        """Twice the queue's ring, in order from slot 0 (a burst filled it)."""
        pb = self._pb
        K = self._segdt.shape[0]
        n = int(pb[rtcore.PB_COUNT])
        order = [(int(pb[rtcore.PB_HEAD]) + k) % K for k in range(n)]
        self._segs = np.concatenate([self._segs[order], np.zeros((K, 3, 3))])
        self._segdt = np.concatenate([self._segdt[order], np.zeros(K)])
        pb[rtcore.PB_HEAD] = 0.0

    # -- input -----------------------------------------------------------------------------------
    def ingest(self, anchor: np.ndarray | None = None) -> int:
        """Take the records published since the last call into the playback (one compiled
        call; call once per tick, before :meth:`reference`), after writing ``anchor`` (the
        reference's joint angles, rad; default: the last one) as the front half's anchor.
        Returns the :func:`~.front_ring.ring_ingest` bits."""
        ring = self.ring
        ctl = ring.control
        if anchor is None:
            anchor = ctl[fr.C_ANCHOR:fr.C_ANCHOR + 3].copy()
        rows = ring.rows
        nxt = int(self.cursor[fr.U_NEXT])
        if rows[nxt % rows.shape[0], fr.R_SEQ] < nxt:  # nothing new (most ticks): no call
            ctl[fr.C_ANCHOR:fr.C_ANCHOR + 3] = anchor
            return 0
        while True:
            flags = fr.ring_ingest(ring.rows, ring.words, self.cursor, self.info, self._pb,
                                   self._cur, self._segs, self._segdt, self.shaper.row,
                                   self.shaper.state, self.shaper.tolerance_rad,
                                   self.capability, self.margin_s,
                                   self._speed_tc, self.source_fields, self.q_target,
                                   self._local, self._local_w, ctl, anchor)
            if not flags & fr.F_FULL:
                return flags
            self._grow()  # (rare: a burst; outside the compiled call) and take the rest

    def publish_anchor(self, q: np.ndarray) -> None:
        """Write the reference's joint angles (rad) as the anchor of the front half's own
        resynchronisations (every tick; a torn read only mixes two ticks' angles)."""
        self.ring.control[fr.C_ANCHOR:fr.C_ANCHOR + 3] = q

    def resync(self, anchor_q: np.ndarray) -> bool:
        """Ask the front half for a new epoch on its last sample, nearest ``anchor_q`` (rad).
        Returns False: the new epoch arrives with a later :meth:`ingest` (:attr:`epoch`
        changes)."""
        ctl = self.ring.control
        ctl[fr.C_REQ_ANCHOR:fr.C_REQ_ANCHOR + 3] = np.asarray(anchor_q, dtype=float)
        ctl[fr.C_REQ] = ctl[fr.C_REQ] + 1.0  # after the anchor: the request is whole once seen
        return False

    def release_sender_lock(self) -> None:
        """Ask the front half to release the source's sender lock (the operator's reset)."""
        self.ring.control[fr.C_RELOCK] += 1.0

    @property
    def counts(self) -> dict:
        """The reader's counts: records taken, stale (wrong epoch), bad (torn), overruns."""
        c = self.cursor
        return {"taken": int(c[fr.U_TAKEN]), "stale": int(c[fr.U_STALE]),
                "bad": int(c[fr.U_BAD]), "overruns": int(c[fr.U_OVERRUN])}

    # -- output ----------------------------------------------------------------------------------
    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the playback to loop time ``t`` and return ``(q, qd, qdd)`` (call once per
        tick, after :meth:`ingest`)."""
        ref = self.reference_into(t)
        return ref[0].copy(), ref[1].copy(), ref[2].copy()

    def reference_into(self, t: float) -> np.ndarray:
        """:meth:`reference` into the chain's own (3, 3) buffer (rows angle, rate,
        acceleration), valid until the next call: for the tick."""
        if not self.has_target:
            raise RuntimeError("LiveChain.reference before any sample")
        # starved: the compiled playback holds the last target, braking onto it within the
        # shaping limits (the steady tick's same law, on the same arguments)
        if not rtcore.playback_point(self._pb, self._cur, self._segs, self._segdt,
                                     *self.hold_args(), t, self._ref):
            raise InputError(f"live chain: the playback ran dry and cannot hold the last "
                             f"target {self.q_target.tolist()} (rad) for {self.nominal_dt!r} s; "
                             "expected finite angles and a positive interval")
        return self._ref

    @property
    def hold_steps(self) -> int:
        """Hold segments queued so far (the playback ran dry: a late or ended source)."""
        return int(self._pb[rtcore.PB_HOLDS])

    def hold_args(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray, float]:
        """The playback's hold for :func:`~.rtcore.playback_point` (the Python tick's
        playback, :meth:`reference_into`): the shaper's row, state, tolerance (rad) and flags,
        the last target (rad) and the hold's length (s). The steady tick reads the same
        buffers through its handle (:mod:`~.steady`)."""
        sh = self.shaper
        return (sh.row, sh.state, sh.tolerance_rad, self.capability, self.q_target,
                float(self.info[fr.I_NOM]))

    def restart_playback_clock(self, t: float) -> None:
        """Make the next :meth:`reference` call advance from ``t`` (after a pause)."""
        self._pb[rtcore.PB_TPREV] = t
