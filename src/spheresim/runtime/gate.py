"""The sample gate: the checks every live sample passes before it reaches the cueing.

:class:`SampleGate` accepts anything with the attributes of a
:class:`~spheresim.sources.FlightSample` (a live source is trusted for nothing): finite time,
finite 3x3 proper rotation ``R_nb`` (to 1e-3), Euler angles that describe it (to 1e-3), finite
body rates within ``max_rate_rad_s``, a finite specific force if the cueing needs one; time
strictly after the last accepted sample; and an attitude within
``max_jump_rad + max_rate_rad_s * min(dt, JUMP_DT_CAP_S)`` of the last accepted one (a single
corrupt packet cannot swing the target; at most 77 degrees with the defaults). Each rejection
has a reason (:data:`GATE_REASONS`).

A new stream
------------
A run of ``resync_after`` consecutive samples rejected only for their time (earlier than the last
accepted: a simulator restart) or their jump (the simulator moved the aircraft), consistent among
themselves, is accepted as a *new stream* once the current stream has been silent for
``resync_silence_s`` of loop time (arrival): no sample continuing it accepted for that long.

The silence is what tells a restart or a repositioning, after which the old stream is gone, from
a second stream interleaved with the current one (a forger sending from the locked sender's
address, a simulator sending two aircraft): as long as the current stream goes on, the other is
never taken, however consistent and however fast it comes (and soon neither is: below). Without
that rule, one forged packet sent right after each genuine one (and so read in the same poll,
where the genuine one was dropped as older), or a flood of them, took over the target after
five packets (measured through the live loop with a fake X-Plane: a 180 degree roll flown for
4 s, stop 23).

:meth:`SampleGate.check_poll` takes all the valid samples of one poll of the source: it accepts
the newest that continues the current stream, not the newest.

Two streams at once
-------------------
Which of two interleaved streams is the genuine one cannot be told from the packets: a forger
who sends from the start (from the locked sender's address, in the same polls as the genuine
packets) had its stream accepted first, and then the genuine one was the one rejected (measured
through ``spheresim run`` with a fake X-Plane: a 179 degree roll flown for the whole run, stop
24). So the gate does not choose. A sample *foreign* to the current stream (its attitude further
from an accepted sample than the jump allowance for their time apart, earlier or later) that
comes between two samples continuing the stream, or in the same poll as one, is an
*alternation*; ``conflict_after`` alternations within ``conflict_window_s`` of loop time are a
*conflict*: the gate then accepts nothing (``conflicting_streams``), so the loop holds and parks,
until one stream alone has come for ``conflict_clear_s`` (``resync_after`` samples at least, each
continuing the one before), which is accepted as a new stream. A conflict starts and ends with an
event (:meth:`SampleGate.take_events`). A stream that stops (a restart, a repositioning) gives no
alternation; a single corrupt packet one; packets of one stream out of order none (not foreign).

The first stream, too, must come alone before anything of it is accepted: ``confirm_after``
samples over ``confirm_s`` (default 5 and 0.25 s), each continuing the one before, are rejected
as ``unconfirmed`` first. Without that, a forger sending from the first packet had three of its
samples accepted before the conflict was seen, and the soft start and the hold that followed
rolled the cockpit 61 degrees towards its target (measured as above). With it, two streams from
the start are never accepted: the machine stays home and the watchdog parks it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.inverse_kinematics import rotation_defects
from ..sources.live.alternations import Alternations
from . import rtcore
from .rtcore import all_finite, euler_defect

__all__ = ["GATE_REASONS", "JUMP_DT_CAP_S", "CheckedSample", "SampleGate"]


#: Reasons the gate rejects a sample for.
GATE_REASONS = ("not_a_sample", "non_finite", "bad_shape", "bad_rotation", "euler_mismatch",
                "out_of_range", "incomplete", "out_of_order", "duplicate", "attitude_jump",
                "superseded", "unconfirmed", "conflicting_streams")


#: Longest sample interval the jump allowance grows with, s (the slowest source the live loop
#: expects sends at 20 Hz: the front half's nominal interval is capped there too).
JUMP_DT_CAP_S = 0.05


@dataclass(frozen=True)
class CheckedSample:
    """A sample that passed the gate (the fields the cueing uses, as clean arrays)."""

    t_s: float
    R_nb: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    specific_force_body_m_s2: np.ndarray | None


class _Reject(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(reason)
        self.reason, self.detail = reason, detail


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _Reject("not_a_sample", f"{name} is not numeric: {type(value).__name__}") from None
    if a.shape != shape:
        raise _Reject("bad_shape", f"{name} has shape {a.shape}, expected {shape}")
    if not all_finite(a):
        raise _Reject("non_finite", f"{name} holds NaN/inf")
    return a


class SampleGate:
    """Checks every sample before it reaches the cueing (module docstring).

    Parameters
    ----------
    need_specific_force : bool, keyword-only
        Reject samples without a finite specific force (the specific-force cueing needs it).
    max_rate_rad_s : float, keyword-only
        Largest accepted |body rate| per axis, and the rate used for the jump allowance.
    max_jump_rad : float, keyword-only
        Attitude change allowed between samples on top of ``max_rate_rad_s * dt``.
    resync_after : int, keyword-only
        Consecutive consistent out-of-order/jump samples accepted as a new stream.
    resync_silence_s : float, keyword-only
        Loop time (s) without a sample continuing the current stream before a new one is
        accepted (module notes).
    confirm_after, confirm_s : int, float, keyword-only
        The first stream (and the one after :meth:`reset`) is accepted once ``confirm_after``
        samples of it, each continuing the one before, have come alone for ``confirm_s`` of
        loop time (module notes; default ``resync_after`` and ``resync_silence_s``).
    conflict_after : int, keyword-only
        Alternations between the current stream and foreign samples that make a conflict.
    conflict_window_s : float, keyword-only
        Loop time (s) within which they must come.
    conflict_clear_s : float, keyword-only
        Loop time (s) one stream must come alone to end a conflict.

    Attributes
    ----------
    accepted : int
    rejected : dict[str, int]
    resyncs : int
    conflicts : int
        Conflicts begun (module notes).
    """

    def __init__(self, *, need_specific_force: bool = False, max_rate_rad_s: float = 20.0,
                 max_jump_rad: float = 0.35, resync_after: int = 5,
                 resync_silence_s: float = 0.25, confirm_after: int | None = None,
                 confirm_s: float | None = None, conflict_after: int = 3,
                 conflict_window_s: float = 1.0, conflict_clear_s: float = 1.0) -> None:
        self.need_specific_force = bool(need_specific_force)
        self.max_rate_rad_s = float(max_rate_rad_s)
        self.max_jump_rad = float(max_jump_rad)
        self.resync_after = int(resync_after)
        self.resync_silence_s = float(resync_silence_s)
        self.confirm_after = self.resync_after if confirm_after is None else int(confirm_after)
        self.confirm_s = self.resync_silence_s if confirm_s is None else float(confirm_s)
        self.conflict_after = int(conflict_after)
        self.conflict_window_s = float(conflict_window_s)
        self.conflict_clear_s = float(conflict_clear_s)
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.resyncs = 0
        self.conflicts = 0
        self._events: list[tuple[str, str]] = []
        self.reset()

    def reset(self) -> None:
        """Forget the last accepted sample and any conflict (the next valid sample starts a
        new stream)."""
        self._last: CheckedSample | None = None
        self._last_arrival_s = -math.inf
        self._pending: CheckedSample | None = None
        self._pending_n = 0
        self._foreign_since_accept = False
        self._alternations = Alternations(self.conflict_after, self.conflict_window_s)
        self._hold_back("unconfirmed", self.confirm_after, self.confirm_s)

    def _hold_back(self, reason: str, n: int, alone_s: float) -> None:
        """Accept nothing (each sample rejected with ``reason``) until ``n`` samples of one
        stream have come alone for ``alone_s`` of loop time (:meth:`_until_alone`): before
        the first stream (``unconfirmed``) and in a conflict (``conflicting_streams``)."""
        self._held_reason: str | None = reason
        self._held_n, self._held_alone_s = n, alone_s
        self._run_last: CheckedSample | None = None
        self._run_start_s = -math.inf
        self._run_n = 0

    @property
    def in_conflict(self) -> bool:
        """Whether the gate is in a conflict (module notes): nothing accepted."""
        return self._held_reason == "conflicting_streams"

    def take_events(self) -> list[tuple[str, str]]:
        """The ``(reason, detail)`` of the conflicts begun and ended since the last call
        (``conflict_start``, ``conflict_end``)."""
        out, self._events = self._events, []
        return out

    def _parse(self, s: Any) -> CheckedSample:
        try:
            t_raw, R_raw = s.t_s, s.R_nb
            e_raw, w_raw = s.euler_rad, s.omega_body_rad_s
            f_raw = getattr(s, "specific_force_body_m_s2", None)
        except Exception as exc:  # anything without the attributes, or raising properties
            raise _Reject("not_a_sample", f"{type(s).__name__}: {exc!r}"[:200]) from None
        try:
            t = float(t_raw)
        except (TypeError, ValueError):
            raise _Reject("not_a_sample", f"t_s = {t_raw!r}"[:200]) from None
        if not math.isfinite(t):
            raise _Reject("non_finite", f"t_s = {t}")
        good = self._parse_good(R_raw, e_raw, w_raw)
        if good is not None:  # (a sample that fails is checked again, step by step, below)
            R, eul, w = good
        else:
            R, eul, w = self._parse_steps(R_raw, e_raw, w_raw)
        f = None
        if f_raw is not None:
            try:
                f = _array("specific_force_body_m_s2", f_raw, (3,))
            except _Reject:
                if self.need_specific_force:
                    raise
                f = None
        if f is None and self.need_specific_force:
            raise _Reject("incomplete", "no specific force (the specific-force cueing needs it)")
        return CheckedSample(t, R, eul, w, f)

    def _parse_good(self, R_raw, e_raw, w_raw):
        """``(R, euler, omega)`` as arrays if they pass every numeric check at once (the
        compiled :func:`~.rtcore.sample_checks`: one call for the six checks below), else
        None."""
        try:
            R = np.array(R_raw, dtype=float)
            eul = np.array(e_raw, dtype=float)
            w = np.array(w_raw, dtype=float)
        except (TypeError, ValueError):
            return None
        if R.shape != (3, 3) or eul.shape != (3,) or w.shape != (3,):
            return None
        if not rtcore.sample_checks(R, eul, w, self.max_rate_rad_s):
            return None
        return R, eul, w

    def _parse_steps(self, R_raw, e_raw, w_raw):
        """The checks of :meth:`_parse_good` one by one, raising the first that fails."""
        R = _array("R_nb", R_raw, (3, 3))
        dev, det = rotation_defects(R)  # the inverse kinematics' own check, compiled
        if dev > 1e-3 or det < 0.0:
            raise _Reject("bad_rotation", "R_nb is not a proper rotation")
        eul = _array("euler_rad", e_raw, (3,))
        if euler_defect(R, eul) > 1e-3:
            raise _Reject("euler_mismatch", "euler_rad does not describe R_nb")
        w = _array("omega_body_rad_s", w_raw, (3,))
        w_max = rtcore.abs_max(w)
        if w_max > self.max_rate_rad_s:
            raise _Reject("out_of_range", f"body rate {w_max:.3g} rad/s")
        return R, eul, w

    def _against(self, ref: CheckedSample, c: CheckedSample) -> None:
        if c.t_s <= ref.t_s:
            raise _Reject("duplicate" if c.t_s == ref.t_s else "out_of_order",
                          f"t_s = {c.t_s:.6g} after {ref.t_s:.6g}")
        ang = rtcore.rotation_angle(ref.R_nb, c.R_nb)
        allow = self._allowance_rad(c.t_s - ref.t_s)
        if ang > allow:
            raise _Reject("attitude_jump", f"{math.degrees(ang):.1f} deg in "
                          f"{c.t_s - ref.t_s:.4g} s (allowed {math.degrees(allow):.1f} deg)")

    def check(self, sample: Any, arrival_s: float
              ) -> tuple[CheckedSample | None, str | None, str, bool]:
        """Check one sample that arrived at loop time ``arrival_s`` (s).

        Returns
        -------
        (checked, reason, detail, new_stream)
            ``checked`` is None when rejected (then ``reason`` and ``detail`` say why);
            ``new_stream`` is True when this sample starts a new stream (first one, or a resync).
        """
        return self.check_poll([sample], arrival_s)[0]

    def check_poll(self, samples: list[Any], arrival_s: float
                   ) -> list[tuple[CheckedSample | None, str | None, str, bool]]:
        """Check the samples of one poll of the source (oldest first), arrived at loop time
        ``arrival_s`` (s); accept at most one.

        The newest sample that continues the current stream is accepted and the poll's older
        samples are ``superseded``; the newer ones, which jump, are rejected with their reason
        and do not count towards a new stream (the current one is alive). When none continues,
        the newest goes to the new-stream rule (module notes) and the older ones are rejected
        with their reason. In a conflict (module notes) every sample is rejected, until one
        stream has come alone long enough.

        Returns
        -------
        list of (checked, reason, detail, new_stream)
            One verdict per sample, in their order, as :meth:`check` returns it.
        """
        verdicts: list[tuple[CheckedSample | None, str | None, str, bool]] = []
        parsed: list[tuple[int, CheckedSample]] = []
        for s in samples:
            try:
                parsed.append((len(verdicts), self._parse(s)))
                verdicts.append((None, "superseded", "a newer sample came in the same poll",
                                 False))
            except _Reject as rej:
                verdicts.append((None, rej.reason, rej.detail, False))
        if self._held_reason is not None:
            self._until_alone(parsed, verdicts, arrival_s)
        else:
            self._check_parsed(parsed, verdicts, arrival_s)
        for checked, reason, _, _ in verdicts:
            if checked is None and reason is not None:
                self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return verdicts

    def _check_parsed(self, parsed: list[tuple[int, CheckedSample]],
                      verdicts: list, arrival_s: float) -> None:
        """The verdicts on a poll's parsed samples once a stream is taken (outside a conflict
        and after the first stream's confirmation; :meth:`check_poll`)."""
        last = self._last
        assert last is not None  # a stream is taken only through _until_alone
        for k, c in reversed(parsed):  # newest first
            try:
                self._against(last, c)
            except _Reject as rej:
                verdicts[k] = (None, rej.reason, rej.detail, False)
                continue
            # c continues the stream: the poll's other samples, or those since the last
            # accepted one, foreign to it make an alternation (module notes)
            if self._foreign_since_accept or any(
                    self._foreign(c, o) for j, o in parsed if j != k):
                if self._alternations.add(arrival_s):
                    self._begin_conflict(parsed, verdicts, arrival_s)
                    return
            self._accept(c, arrival_s)
            verdicts[k] = (c, None, "", False)
            return  # the older ones stay superseded
        if any(self._foreign(last, c) for _, c in parsed):
            self._foreign_since_accept = True
        if parsed:
            k, c = parsed[-1]
            verdicts[k] = self._new_stream(c, arrival_s)

    def _foreign(self, a: CheckedSample, b: CheckedSample) -> bool:
        """Whether ``b``'s attitude is further from ``a``'s than the jump allowance for their
        time apart, either way round (out of order is not foreign by itself)."""
        return rtcore.rotation_angle(a.R_nb, b.R_nb) > self._allowance_rad(abs(b.t_s - a.t_s))

    def _allowance_rad(self, dt_s: float) -> float:
        """The attitude change (rad) a stream may make in ``dt_s`` (s) between samples."""
        # It stops growing after JUMP_DT_CAP_S: otherwise any attitude would "continue" a
        # stream silent for 0.14 s (pi = 0.35 + 20 rad/s x 0.14 s), and the new-stream rule
        # would not apply to a forger who starves the genuine stream that long.
        return self.max_jump_rad + self.max_rate_rad_s * min(dt_s, JUMP_DT_CAP_S)

    def _begin_conflict(self, parsed: list[tuple[int, CheckedSample]], verdicts: list,
                        arrival_s: float) -> None:
        self._hold_back("conflicting_streams", self.resync_after, self.conflict_clear_s)
        self.conflicts += 1
        n = len(self._alternations)
        self._events.append(("conflict_start", (
            f"{n} alternations in {self.conflict_window_s:g} s between the current stream and "
            "samples foreign to it: two streams from one sender; nothing accepted until one "
            f"comes alone for {self.conflict_clear_s:g} s")))
        self._alternations.clear()
        self._until_alone(parsed, verdicts, arrival_s)

    def _until_alone(self, parsed: list[tuple[int, CheckedSample]], verdicts: list,
                     arrival_s: float) -> None:
        """Before the first stream, or in a conflict: every sample rejected, until a run of
        samples, each continuing the one before, has lasted as long as :meth:`_hold_back` set;
        then its newest is a new stream."""
        reason = self._held_reason
        assert reason is not None
        for k, c in parsed:  # in the order they came
            continues = False
            if self._run_last is not None:
                try:
                    self._against(self._run_last, c)
                    continues = True
                except _Reject:
                    pass
            if continues:
                self._run_n += 1
            else:
                self._run_start_s, self._run_n = arrival_s, 1
            self._run_last = c
            verdicts[k] = (None, reason, "two streams from one sender: no sample accepted"
                           if self.in_conflict else "a new stream, not yet alone for "
                           f"{self._held_alone_s:g} s", False)
        if (parsed and self._run_n >= self._held_n
                and arrival_s - self._run_start_s >= self._held_alone_s):
            k, c = parsed[-1]
            detail = ""
            if self.in_conflict:
                self.resyncs += 1
                detail = (f"one stream alone for {arrival_s - self._run_start_s:.3g} s "
                          f"({self._run_n} samples) after conflicting streams")
                self._events.append(("conflict_end", detail))
            self._held_reason = None
            self._accept(c, arrival_s)
            verdicts[k] = (c, None, detail, True)

    def _new_stream(self, c: CheckedSample, arrival_s: float
                    ) -> tuple[CheckedSample | None, str | None, str, bool]:
        """A sample that does not continue the current stream."""
        assert self._last is not None
        try:
            self._against(self._last, c)
        except _Reject as rej:
            if rej.reason not in ("out_of_order", "attitude_jump"):
                return None, rej.reason, rej.detail, False
            if self._pending is not None:
                try:
                    self._against(self._pending, c)
                    self._pending_n += 1
                except _Reject:
                    self._pending_n = 1
            else:
                self._pending_n = 1
            self._pending = c
            silent_s = arrival_s - self._last_arrival_s
            if self._pending_n >= self.resync_after and silent_s >= self.resync_silence_s:
                self.resyncs += 1
                self._accept(c, arrival_s)
                return c, None, (f"resync after {self._pending_n} consistent samples and "
                                 f"{silent_s:.3g} s without the last stream"), True
            return None, rej.reason, rej.detail, False
        self._accept(c, arrival_s)  # pragma: no cover - check_poll chose continuing ones
        return c, None, "", False

    def _accept(self, c: CheckedSample, arrival_s: float) -> None:
        self._last = c
        self._last_arrival_s = float(arrival_s)
        self._pending = None
        self._pending_n = 0
        self._foreign_since_accept = False
        self.accepted += 1
