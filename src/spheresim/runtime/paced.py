"""Recorded flights as live sources, paced in real time.

:class:`PacedTraceSource` wraps a :class:`~spheresim.sources.FlightTrace` (from the embedded
JSBSim maneuvers or a CSV replay) behind the live-source interface of the real-time loop:
``poll(now_s)`` returns the newest sample whose time since the trace's first sample is at most
the time since the first poll, or None when no new one is due (older samples due at the same
poll, after a late tick, count as rejected ``superseded``: ``received == accepted +
rejected``); ``close()``; ``stats`` (``received``, ``accepted``, ``rejected``) and
``events``; and, unlike a live simulator, ``known_flight``: the flight it will send, for a
cueing that needs it in advance (``mpc-preview``).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..sources.base import FlightSample, FlightTrace, collect

__all__ = ["PacedTraceSource", "TraceStats"]


@dataclass
class TraceStats:
    """Counters of a paced trace (the live-source ``stats`` interface)."""

    received: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    last_accepted_s: float | None = None

    @property
    def rejected_total(self) -> int:
        """Rejections of all reasons."""
        return sum(self.rejected.values())


class PacedTraceSource:
    """A flight trace played back in real time (module docstring).

    Parameters
    ----------
    trace : FlightTrace or an iterable of FlightSample
        The flight (an iterable, e.g. a :class:`~spheresim.sources.JSBSimSource`, is collected
        first).
    time_offset_s : float, keyword-only
        Start the playback this far into the trace (s).
    rebase_time : bool, keyword-only
        Stamp samples with the loop time at which they became due (like a live source stamping
        arrivals) instead of the trace's own times.

    Attributes
    ----------
    finished : bool
        The last sample has been delivered.
    """

    def __init__(self, trace: FlightTrace | Any, *, time_offset_s: float = 0.0,
                 rebase_time: bool = False) -> None:
        if not isinstance(trace, FlightTrace):
            trace = collect(trace)
        self.trace = trace
        self.name = f"paced:{trace.name}"
        self._t = np.asarray(trace.t_s) - float(trace.t_s[0])
        if not (0.0 <= time_offset_s <= self._t[-1]):
            raise InputError(f"time_offset_s = {time_offset_s!r}; expected a time within the "
                             f"trace (0 .. {self._t[-1]:g} s)")
        self.time_offset_s = float(time_offset_s)
        self.rebase_time = bool(rebase_time)
        self.stats = TraceStats()
        self.events: collections.deque = collections.deque(maxlen=256)
        self._start: float | None = None
        self._next = int(np.searchsorted(self._t, self.time_offset_s, side="left"))
        self.finished = False
        self._closed = False

    @property
    def started(self) -> bool:
        """Whether the playback's clock has started (at the first :meth:`poll`)."""
        return self._start is not None

    @property
    def known_flight(self) -> FlightTrace | None:
        """The whole flight this source will send (``spheresim.cueing.known_flight``: what a
        cueing that needs the flight in advance is given), or None when its samples are
        stamped with loop times instead of the trace's (``rebase_time``)."""
        return None if self.rebase_time else self.trace

    @property
    def duration_s(self) -> float:
        """Playback length (s)."""
        return float(self._t[-1] - self.time_offset_s)

    def poll(self, now_s: float) -> FlightSample | None:
        """The newest sample due at loop time ``now_s`` that was not returned yet, or None."""
        if self._closed or self.finished:
            return None
        if self._start is None:
            self._start = float(now_s) - self.time_offset_s
        elapsed = float(now_s) - self._start
        if elapsed + 1e-9 < self._t[self._next]:  # nothing due yet (most ticks): no search
            return None
        k = int(np.searchsorted(self._t, elapsed + 1e-9, side="right")) - 1
        if k < self._next:
            return None
        n_new = k - self._next + 1
        self.stats.received += n_new
        self.stats.accepted += 1  # the newest is flown; a late tick's older ones have a reason
        if n_new > 1:
            self.stats.rejected["superseded"] = self.stats.rejected.get("superseded", 0) + \
                n_new - 1
        self.stats.last_accepted_s = float(now_s)
        self._next = k + 1
        if self._next >= len(self._t):
            self.finished = True
        s = self.trace.sample(k)
        if self.rebase_time:
            s = FlightSample(t_s=float(now_s), R_nb=s.R_nb, euler_rad=s.euler_rad,
                             omega_body_rad_s=s.omega_body_rad_s,
                             specific_force_body_m_s2=s.specific_force_body_m_s2,
                             extras=s.extras)
        return s

    def next_due_s(self) -> float | None:
        """Loop time (s) at which the next sample becomes due (inf when finished; None before
        the first poll): how long a poller may sleep."""
        if self._closed or self.finished:
            return float("inf")
        if self._start is None:
            return None
        return self._start + float(self._t[self._next])

    def close(self) -> None:
        """Stop the playback."""
        self._closed = True
