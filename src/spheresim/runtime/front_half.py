"""The front half of the live pipeline, per sample: the source's poll, the sample gate, the
resynchronisation decision, the cueing and the inverse kinematics, ending in one record per
accepted sample in the :class:`~.front_ring.FrontRing`.

One implementation, two hosts: :class:`FrontHalf` runs in the front-end worker's process
(:mod:`~.front_worker`, the real clock's default: no tick of the loop carries any of it) or,
stepped inside the tick, in the loop's own process (the fake clock, ``--front-worker off``).
Either way the loop reads the same records with the same compiled call
(:func:`~.front_ring.ring_ingest`) and shapes and plays them itself, so its reference stays
continuous whatever the front half's latency.

What the loop asks of it goes through the ring's control block: the anchor (the reference's
joint angles) for a resynchronisation the front half decides itself (a new stream, a gap), a
requested resynchronisation (the supervisor engaging: nearest home), a release of the
source's sender lock. What it tells the loop besides the records: events (rejected samples
by reason, the source's own events, a failure of the cueing or the IK), and statistics
(:meth:`FrontHalf.stats`: received = accepted + sum(rejected)).
"""

from __future__ import annotations

import collections
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..control.shaping import AxisLimits
from ..cueing import give_flight, known_flight
from ..pipeline.front import FrontEnd
from .front_ring import (
    C_ANCHOR,
    C_RELOCK,
    C_REQ,
    C_REQ_ANCHOR,
    K_RESYNC,
    K_SAMPLE,
    FrontRing,
)
from .gate import CheckedSample, SampleGate
from .log import SourceFields

__all__ = ["FrontHalf"]

_SOURCE_EVENTS_PER_S = 100  # source events (rejections) logged per second at most
_EVENTS_KEPT = 4096  # events waiting for the loop at most (a flood is counted, not queued)
#: The source's changes of state (not rejections), logged whatever the rate of rejections.
_STATE_EVENTS = ("resync", "sender_lock_released", "flood_start", "flood_end",
                 "conflict_start", "conflict_end", "rate_mismatch_start")


def _from_network(source: Any) -> bool:
    """Whether ``source`` is a stream from the network: its class has ``poll_all`` (the live
    sources). On the class, not the instance: a wrapper that defines poll and hands the rest
    to a source (``__getattr__``) is not, and its poll must be called."""
    return callable(getattr(type(source), "poll_all", None))


class FrontHalf:
    """Source -> gate -> resynchronisation -> cueing -> IK, one record per accepted sample.

    Parameters
    ----------
    source
        A live source (``poll(now_s)`` or ``poll_all(now_s)``, optional ``stats``, ``events``,
        ``reset_sender_lock``, ``close``).
    limits : AxisLimits
        Shaping limits (the cueing keeps within them).
    cueing, cueing_params
        As for :class:`~spheresim.pipeline.front.FrontEnd`.
    ring : FrontRing
        Where the records go; its control block is read for the loop's requests.
    max_gap_s : float
        A gap between samples (source time or arrival) beyond which a new epoch starts.

    Attributes
    ----------
    epoch : int
        Incremented at every resynchronisation (0: no sample yet).
    events : deque of (t, kind, fields)
        For the loop's event log (:meth:`pop_events`).
    """

    def __init__(self, source: Any, limits: AxisLimits, *, cueing: str,
                 cueing_params: str | Path | None = None, ring: FrontRing,
                 max_gap_s: float = 0.1) -> None:
        self.source = source
        # A stream from the network (a source whose class has poll_all) must come alone for a
        # while before the gate takes it (gate notes: a forger sending from the start); a
        # recording played back is one stream by construction, taken at once.
        net = _from_network(source)
        self.gate = SampleGate(need_specific_force=(cueing == "specific-force"),
                               confirm_after=None if net else 1, confirm_s=None if net else 0.0)
        self.front = FrontEnd(limits, cueing=cueing, cueing_params=cueing_params)
        # A cueing that needs the flight in advance gets it from a source that knows it (a
        # recording played back); the loop has refused the others before starting.
        give_flight(self.front.cue, known_flight(source))
        self.ring = ring
        self.max_gap_s = float(max_gap_s)
        self.epoch = 0
        self.last: CheckedSample | None = None
        self.last_arrival_s: float | None = None
        self._dts: collections.deque = collections.deque(maxlen=15)
        self._nominal: float | None = None
        self._req_seen = 0.0
        self._relock_seen = 0.0
        self._started = False
        self.events: collections.deque = collections.deque(maxlen=_EVENTS_KEPT)
        self.polled = 0
        self.chain_errors = 0
        self.events_not_logged = 0
        self._fields = SourceFields()
        self._seen_event: Any = None
        self._ev_window = -math.inf
        self._ev_left = _SOURCE_EVENTS_PER_S
        self._ev_suppressed_window = 0

    @property
    def nominal_dt(self) -> float:
        """The source's typical sample interval (s): the median of the recent ones."""
        if self._nominal is None:
            self._nominal = 0.01 if not self._dts else \
                min(0.05, max(1e-3, float(np.median(self._dts))))
        return self._nominal

    def _event(self, t: float, kind: str, **fields) -> None:
        self.events.append((t, kind, fields))

    def pop_events(self) -> list:
        """The events since the last call, oldest first."""
        out = list(self.events)
        self.events.clear()
        return out

    # -- one step --------------------------------------------------------------------------------
    def step(self, t: float) -> None:
        """At loop time ``t`` (s): the loop's requests, the source's poll, the gate, and the
        accepted sample's record. Never raises for a bad packet or a failing block (counted
        and reported as an event)."""
        ctl = self.ring.control
        if ctl[C_RELOCK] != self._relock_seen:
            self._relock_seen = float(ctl[C_RELOCK])
            unlock = getattr(self.source, "reset_sender_lock", None)
            if callable(unlock):
                try:
                    unlock()
                    self._event(t, "source_event", origin="operator",
                                reason="sender_lock_released", detail="reset")
                except Exception as exc:
                    self._event(t, "block_error", block="source", error=repr(exc)[:300])
        if ctl[C_REQ] != self._req_seen:  # the supervisor asks for a new epoch (engaging)
            self._req_seen = float(ctl[C_REQ])
            if self.last is not None and self.last_arrival_s is not None:
                self._resync(self.last_arrival_s, ctl[C_REQ_ANCHOR:C_REQ_ANCHOR + 3].copy())
        if not self._started:
            # What a live source received before the run is no motion to fly, and its backlog
            # read at once would look like a flood (sources/live/base.py, Before the first poll).
            self._started = True
            discard = getattr(self.source, "discard_waiting", None)
            if callable(discard):
                try:
                    discard(t)
                except Exception as exc:
                    self._event(t, "block_error", block="source", error=repr(exc)[:300])
        raws = self._poll(t)
        if raws:
            self.polled += len(raws)
            try:
                verdicts = self.gate.check_poll(raws, t)
            except Exception as exc:  # the gate rejects, it should never raise: still
                verdicts = [(None, "gate_error", repr(exc)[:200], False)] * len(raws)
                self.gate.rejected["gate_error"] = \
                    self.gate.rejected.get("gate_error", 0) + len(raws)
            for checked, reason, detail, new_stream in verdicts:
                if checked is None:
                    self._limited_event(t, "rejected", origin="gate", reason=reason,
                                        detail=detail[:200])
                else:
                    if new_stream and detail:
                        self._event(t, "source_event", origin="gate", reason="resync",
                                    detail=detail)
                    self.accept(checked, t, new_stream=new_stream)
            for reason, detail in self.gate.take_events():  # rare by construction: all logged
                self._event(t, "source_event", origin="gate", reason=reason, detail=detail)
        self._drain_source_events(t)

    def _poll(self, t: float) -> list:
        """The source's samples of this poll, oldest first: all of them from a source whose
        class has ``poll_all`` (the live sources: the gate prefers the one that continues the
        stream), else the one ``poll`` returns (a recording played back, a wrapper)."""
        try:
            if _from_network(self.source):
                return list(self.source.poll_all(t))
            raw = self.source.poll(t)
            return [] if raw is None else [raw]
        except Exception as exc:
            self._event(t, "block_error", block="source", error=repr(exc)[:300])
            return []

    def accept(self, sample: CheckedSample, t: float, *, new_stream: bool = False) -> None:
        """Take a sample the gate passed, arriving at loop time ``t`` (s): a record of the
        current epoch, or a new epoch (a new stream, or a gap longer than ``max_gap_s``)."""
        last, arrival = self.last, self.last_arrival_s
        self.last, self.last_arrival_s = sample, t
        ctl = self.ring.control
        if (new_stream or last is None or arrival is None or self.epoch == 0
                or not (0.0 < sample.t_s - last.t_s <= self.max_gap_s)
                or t - arrival > self.max_gap_s):
            self._resync(t, ctl[C_ANCHOR:C_ANCHOR + 3].copy())
            return
        dt = sample.t_s - last.t_s
        self._dts.append(dt)
        self._nominal = None
        try:
            _, q_t = self.front.target(sample, dt)
        except Exception as exc:  # that sample is lost: counted with its reason
            self.chain_errors += 1
            self._event(t, "block_error", block="live chain", error=repr(exc)[:300])
            return
        self.ring.write(K_SAMPLE, self.epoch, t, dt, self.nominal_dt, q_t,
                        self._fields(sample))

    def _resync(self, t_arrival: float, anchor: np.ndarray) -> None:
        """Restart the cueing on the last sample, its joint angles nearest ``anchor`` (rad),
        as a new epoch."""
        assert self.last is not None
        try:
            q = self.front.reset(self.last, q_anchor=anchor, start_at_anchor=True).q_target
        except Exception as exc:
            self.chain_errors += 1
            self._event(t_arrival, "block_error", block="live chain", error=repr(exc)[:300])
            return
        self.epoch += 1
        self.ring.write(K_RESYNC, self.epoch, t_arrival, 0.0, self.nominal_dt, q,
                        self._fields(self.last))

    def _drain_source_events(self, t: float) -> None:
        evs = getattr(self.source, "events", None)
        if not evs:
            return
        try:
            if evs[-1] is self._seen_event:  # nothing new (most polls): no snapshot
                return
            snapshot = list(evs)
        except Exception:
            return
        new = []
        for e in reversed(snapshot):
            if e is self._seen_event:
                break
            new.append(e)
        if snapshot:
            self._seen_event = snapshot[-1]
        for e in reversed(new):
            try:
                ts, reason, detail = e
            except (TypeError, ValueError):
                ts, reason, detail = t, "event", repr(e)
            fields = dict(origin="source", source_t=ts, reason=str(reason),
                          detail=str(detail)[:200])
            if reason in _STATE_EVENTS:  # rare by construction: always logged
                self._event(t, "source_event", **fields)
            else:
                self._limited_event(t, "source_event" if reason == "transport_error" else
                                    "rejected", **fields)

    def _limited_event(self, t: float, kind: str, **fields) -> None:
        """An event of the source or the gate, at most _SOURCE_EVENTS_PER_S a second: a flood
        of rejections would otherwise fill the loop's event log. Every rejection is counted in
        the statistics all the same, and the events left out in a ``source_events_suppressed``
        event."""
        if t - self._ev_window >= 1.0:
            if self._ev_suppressed_window:
                self._event(t, "source_events_suppressed", count=self._ev_suppressed_window,
                            since=round(self._ev_window, 6))
            self._ev_window, self._ev_left = t, _SOURCE_EVENTS_PER_S
            self._ev_suppressed_window = 0
        if self._ev_left <= 0:
            self.events_not_logged += 1
            self._ev_suppressed_window += 1
            return
        self._ev_left -= 1
        self._event(t, kind, **fields)

    def stats(self) -> dict:
        """The counts for the run report: ``received``, ``accepted``, ``rejected`` (by reason;
        the gate's prefixed ``gate:``, the chain's ``chain:error``), ``kernel_drops``, ``lost``,
        ``gate_resyncs``, ``gate_conflicts``, ``epochs``, ``events_not_logged``."""
        src = getattr(self.source, "stats", None)
        rejected: dict[str, int] = {}
        received = self.polled
        kernel_drops = lost = None
        if src is not None:
            try:
                received = int(src.received)
                rejected.update({str(k): int(v) for k, v in dict(src.rejected).items()})
                kd = getattr(src, "kernel_drops", None)
                kernel_drops = None if kd is None else int(kd)
                n_lost = getattr(src, "lost", None)
                lost = None if n_lost is None else int(n_lost)
            except Exception:
                pass
        for k, v in self.gate.rejected.items():
            rejected[f"gate:{k}"] = int(v)
        if self.chain_errors:
            rejected["chain:error"] = self.chain_errors
        return {"received": received, "accepted": self.gate.accepted - self.chain_errors,
                "rejected": rejected, "kernel_drops": kernel_drops, "lost": lost,
                "gate_resyncs": self.gate.resyncs, "gate_conflicts": self.gate.conflicts,
                "epochs": self.epoch,
                "events_not_logged": self.events_not_logged}

    def close(self) -> None:
        """Close the source."""
        close = getattr(self.source, "close", None)
        if callable(close):
            try:
                close()
            except Exception:
                pass
