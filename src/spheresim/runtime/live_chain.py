"""The live half of the pipeline: on every sample the gate has accepted, cueing, inverse
kinematics and reference shaping (the very blocks of the offline ``fly`` pipeline), and a
playback that turns the shaped reference into one reference per tick.

Every sample first passes the sample gate (:mod:`.gate`).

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
- a gap longer than ``max_gap_s`` (or a new stream) *resynchronises*: cueing restarts on the new
  sample, the inverse kinematics takes the solution nearest an anchor (where the reference is),
  the shaper restarts at rest there, and ``epoch`` increments, so the supervisor soft-starts
  from where it is to the new reference.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..control.shaping import AxisLimits
from ..cueing import CUEING_MODES
from ..pipeline.front import FrontEnd
from . import rtcore
from .gate import CheckedSample

if TYPE_CHECKING:
    from .front_worker import FrontWorker

__all__ = ["CUEING_MODES", "LiveChain"]


#: Segments the playback's queue holds before it grows (a 100-Hz source keeps 1-2 queued).
_RING = 64


class LiveChain:
    """Cueing -> inverse kinematics -> shaping on accepted samples, played back per tick.

    Parameters
    ----------
    limits : AxisLimits
        Shaping limits (``AxisLimits.from_machine(machine)`` in the loop).
    cueing : str
        ``"attitude"`` or ``"specific-force"``.
    cueing_params : path, optional
        TOML file of cueing parameters.
    max_gap_s : float
        A gap between samples (source time or arrival) beyond which the chain resynchronises.
    jitter_margin_s : float
        Playback backlog kept against arrival jitter (s).

    Attributes
    ----------
    epoch : int
        Incremented at every resynchronisation (0: no sample yet).
    last_sample : CheckedSample or None
    last_arrival_s : float or None
        Loop time of the last accepted sample.
    q_target : (3,) array
        Joint angles (rad) of the cueing target of the last sample (NaN before the first).
    speed : float
        Current playback speed.
    """

    def __init__(self, limits: AxisLimits, *, cueing: str = "attitude",
                 cueing_params: str | Path | None = None, max_gap_s: float = 0.1,
                 jitter_margin_s: float = 0.005, speed_time_constant_s: float = 0.2) -> None:
        self.cueing_mode = cueing
        # The pipeline's front half, the very block fly and the batch engine use.
        self.front = FrontEnd(limits, cueing=cueing, cueing_params=cueing_params)
        self.max_gap_s = float(max_gap_s)
        self.margin_s = float(jitter_margin_s)
        self._speed_tc = float(speed_time_constant_s)
        self.epoch = 0
        self.last_sample: CheckedSample | None = None
        self.q_target = np.full(3, np.nan)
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
        self._has_cur = False
        self._ref = np.zeros((3, 3))
        self._dts: deque = deque(maxlen=15)
        self._dts_added = 0  # intervals appended so far (the median is kept until the next)
        self._nominal: tuple | None = None
        self.hold_steps = 0
        #: A :class:`~spheresim.runtime.front_worker.FrontWorker` running the cueing and IK,
        #: or None to run them here (tests, the fake clock).
        self.worker: FrontWorker | None = None
        #: Hold the requests to the worker until :meth:`send_requests` (the real-time loop sends
        #: them after the tick's command: the write wakes the worker's process, which cost the
        #: tick ~40 µs here, measured); False: sent at once.
        self.defer_requests = False
        self._outbox: deque = deque()
        self._worker_failed = False
        self._pending: deque = deque()

    @property
    def has_target(self) -> bool:
        """Whether a live reference exists (a sample was accepted since the last resync)."""
        return self._has_cur

    @property
    def playback_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                       np.ndarray]:
        """The playback's own arrays ``(state, current segment, queue, queue lengths,
        reference)`` (:func:`~.rtcore.playback_advance`; no copies, for the steady tick: ask
        again each tick, the queue's arrays grow after a burst)."""
        return self._pb, self._cur, self._segs, self._segdt, self._ref

    def age(self, t: float) -> float:
        """Time since the last accepted sample arrived (s); inf if none."""
        return math.inf if self.last_arrival_s is None else t - self.last_arrival_s

    @property
    def nominal_dt(self) -> float:
        """The source's typical sample interval (s): the median of the recent ones."""
        if self._nominal is None or self._nominal[0] != self._dts_added:
            m = 0.01 if not self._dts else min(0.05, max(1e-3, float(np.median(self._dts))))
            self._nominal = (self._dts_added, m)  # until the next interval arrives
        return self._nominal[1]

    def backlog(self) -> float:
        """Playback time queued ahead of the current point (s)."""
        if not self._has_cur:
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
        """Loop time of the last accepted sample (None before the first)."""
        a = float(self._pb[rtcore.PB_ARRIVAL])
        return None if math.isnan(a) else a

    @last_arrival_s.setter
    def last_arrival_s(self, value: float | None) -> None:
        self._pb[rtcore.PB_ARRIVAL] = math.nan if value is None else value

    def _slot(self) -> int:
        """The ring slot after the queued segments (the ring grows if a burst filled it)."""
        pb = self._pb
        K = self._segdt.shape[0]
        n = int(pb[rtcore.PB_COUNT])
        if n == K:  # full (a burst): twice the ring, in order from slot 0
            order = [(int(pb[rtcore.PB_HEAD]) + k) % K for k in range(n)]
            self._segs = np.concatenate([self._segs[order], np.zeros((K, 3, 3))])
            self._segdt = np.concatenate([self._segdt[order], np.zeros(K)])
            pb[rtcore.PB_HEAD] = 0.0
            K *= 2
        return (int(pb[rtcore.PB_HEAD]) + n) % K

    def _push(self, dt: float, q0, qd0, qdd) -> None:
        """Queue a segment ``(dt, q0, qd0, qdd)`` after the others."""
        k = self._slot()
        self._segdt[k] = float(dt)
        seg = self._segs[k]
        seg[0], seg[1], seg[2] = q0, qd0, qdd
        self._pb[rtcore.PB_COUNT] += 1.0

    # -- input -----------------------------------------------------------------------------------
    def accept(self, sample: CheckedSample, t: float, anchor_q: np.ndarray, *,
               new_stream: bool = False) -> bool:
        """Take an accepted sample arriving at loop time ``t``. Returns whether the chain
        resynchronised (new epoch) on it, with the inverse kinematics nearest ``anchor_q``."""
        last, arrival = self.last_sample, self.last_arrival_s
        self.last_sample, self.last_arrival_s = sample, t
        if (new_stream or last is None or arrival is None or not self._has_cur
                or not (0.0 < sample.t_s - last.t_s <= self.max_gap_s)
                or t - arrival > self.max_gap_s):
            self.resync(anchor_q)
            return True
        dt = sample.t_s - last.t_s
        self._dts.append(dt)
        self._dts_added += 1
        if self.worker is not None:
            # The costly cueing and IK run in the worker; collect() shapes its answer.
            if self.defer_requests:
                self._outbox.append((self.worker.step, (self.epoch, sample, dt)))
            else:
                self.worker.step(self.epoch, sample, dt)
            self._pending.append(dt)
            return False
        _, q_t = self.front.target(sample, dt)
        self._queue_segment(q_t, dt)
        return False

    @property
    def requests_waiting(self) -> bool:
        """Requests to the worker held for :meth:`send_requests`."""
        return bool(self._outbox)

    def send_requests(self) -> None:
        """Send the requests held for the worker (``defer_requests``), in order."""
        out = self._outbox
        while out:
            send, args = out.popleft()
            send(*args)

    def collect(self) -> int:
        """Shape and queue the joint targets the worker has answered since the last call (call
        once per tick, before :meth:`reference`; without a worker there is nothing to do).
        Returns how many arrived. Raises RuntimeError when the worker is gone or failed."""
        if self.worker is None or self._worker_failed:
            return 0
        n = 0
        error = None
        for epoch, q_t in self.worker.replies():
            if epoch != self.epoch:
                continue  # asked before a resynchronisation
            dt = self._pending.popleft() if self._pending else self.nominal_dt
            if isinstance(q_t, str):  # that sample is lost (the worker goes on)
                error = f"front-end worker: {q_t}"
                continue
            self._queue_segment(q_t, dt)
            n += 1
        if error is not None:
            raise RuntimeError(error)
        if not self.worker.alive:
            self._worker_failed = True  # said once; no more targets: the watchdog parks
            raise RuntimeError("the front-end worker process is gone")
        return n

    def _queue_segment(self, q_t: np.ndarray, dt: float) -> None:
        backlog = self.backlog()
        k = self._slot()
        self.front.shape_into(q_t, dt, self._segs[k])
        self._segdt[k] = float(dt)
        self._pb[rtcore.PB_COUNT] += 1.0
        self.q_target = q_t
        self.speed = min(1.1, max(0.9, 1.0 + (backlog - self.margin_s) / self._speed_tc))

    def resync(self, anchor_q: np.ndarray) -> None:
        """Restart the chain on the last sample, nearest ``anchor_q`` (rad), at rest."""
        if self.last_sample is None:
            raise RuntimeError("LiveChain.resync before any sample")
        anchor = np.asarray(anchor_q, dtype=float)
        q_t = self.front.reset(self.last_sample, q_anchor=anchor).q_target
        self.q_target = q_t
        self._pb[rtcore.PB_COUNT] = 0.0
        self._pb[rtcore.PB_HEAD] = 0.0
        self._pending.clear()
        if self.worker is not None:  # the same reset there, tagged with the new epoch
            if self.defer_requests:
                self._outbox.append((self.worker.reset, (self.epoch + 1, self.last_sample,
                                                         anchor)))
            else:
                self.worker.reset(self.epoch + 1, self.last_sample, anchor)
        # Pre-roll: hold still for one sample interval plus the margin, so the next sample's
        # segment is queued before the playback needs it.
        pb = self._pb
        pb[rtcore.PB_CURDT] = float(self.nominal_dt + self.margin_s)
        self._cur[0] = q_t
        self._cur[1:] = 0.0
        pb[rtcore.PB_TAU] = 0.0
        pb[rtcore.PB_SPEED] = 1.0
        pb[rtcore.PB_HAS] = 1.0
        self._has_cur = True
        self.epoch += 1

    # -- output ----------------------------------------------------------------------------------
    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the playback to loop time ``t`` and return ``(q, qd, qdd)`` (call once per
        tick, after :meth:`accept`)."""
        ref = self.reference_into(t)
        return ref[0].copy(), ref[1].copy(), ref[2].copy()

    def reference_into(self, t: float) -> np.ndarray:
        """:meth:`reference` into the chain's own (3, 3) buffer (rows angle, rate,
        acceleration), valid until the next call: for the tick."""
        if not self._has_cur:
            raise RuntimeError("LiveChain.reference before any sample")
        while rtcore.playback_advance(self._pb, self._cur, self._segs, self._segdt, t,
                                      self._ref):
            # starved: hold the last target, braking onto it within the shaping limits
            self._push(*self.front.hold(self.nominal_dt))
            self.hold_steps += 1
        return self._ref

    def restart_playback_clock(self, t: float) -> None:
        """Make the next :meth:`reference` call advance from ``t`` (after a pause)."""
        self._pb[rtcore.PB_TPREV] = t
