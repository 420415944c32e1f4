"""Clocks for the real-time loop: absolute-deadline pacing on the monotonic clock, and a fake.

Pacing
------
Tick ``k`` is due at the *absolute* deadline ``t0 + k * period`` (``time.perf_counter_ns``,
integer nanoseconds), never at "the previous wake-up plus a period": a late wake-up does not
shift later deadlines, so the loop does not drift however long it runs (MuJoCo's docs warn that a
``sleep(period)`` loop does). :meth:`MonotonicClock.wait_next` sleeps coarsely until
``spin_s`` (0.2 ms) before the deadline, then spins on the clock for the rest, because
``time.sleep`` on Linux wakes 50-100 µs late.

Missed deadlines
----------------
A deadline is *missed* when the loop arrives at it late, i.e. the work of the previous tick (plus
the wake-up latency) ran past it. A missed tick is then run at once (catch up), so short
hiccups cost no ticks. When the loop is more than ``max_lag_s`` behind, the clock jumps to the
present instead of running a burst of stale ticks, and counts every skipped deadline as missed
(``skipped`` too). Tick times stay on the grid ``k * period`` either way.

:class:`FakeClock` has the same interface and advances instantly: tests run the same loop as
fast as the computer allows, deterministically.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from ..errors import InputError

__all__ = ["Clock", "FakeClock", "MonotonicClock", "measure_floor"]


@runtime_checkable
class Clock(Protocol):
    """What the loop needs from a clock. Times are seconds since :meth:`start`."""

    period_s: float
    #: Deadlines missed so far.
    missed: int

    @property
    def tick(self) -> int:
        """Index ``k`` of the current tick (its time is ``k * period_s``)."""

    def start(self) -> None:
        """Set time zero (tick 0 is due now)."""

    def wait_next(self) -> float:
        """Wait for the next tick's deadline; return its scheduled time ``k * period_s``."""

    def now(self) -> float:
        """Seconds since :meth:`start` (the fake clock: the current tick's time)."""


def _check_period(period_s: float) -> float:
    try:
        p = float(period_s)
    except (TypeError, ValueError):
        raise InputError(f"period_s = {period_s!r}; expected a positive number of "
                         "seconds") from None
    if not (math.isfinite(p) and 1e-6 <= p <= 10.0):
        raise InputError(f"period_s = {period_s!r}; expected a period between 1 µs and 10 s")
    return p


#: How late a tick may start after its deadline, as a fraction of the period, and still count
#: as on time (the busy-wait reads the clock every few tenths of a microsecond here, and a
#: timer interrupt costs a few microseconds).
LATE_TOLERANCE = 0.02


class MonotonicClock:
    """Paces ticks on ``time.perf_counter_ns`` at absolute deadlines ``t0 + k * period``.

    Parameters
    ----------
    period_s : float
        Tick period, s.
    spin_s : float, keyword-only
        Busy-wait this long before each deadline (s) instead of sleeping, for a punctual wake-up.
    max_lag_s : float, keyword-only
        Lag behind the schedule (s) beyond which the clock skips to the present instead of
        catching up tick by tick.

    Attributes
    ----------
    missed : int
        Deadlines missed (including skipped ones): the loop arrived at the wait after its
        deadline, or the tick started more than :data:`LATE_TOLERANCE` of a period after it
        (the sleep overshot, the host stalled the spin, the prefetch overran).
    skipped : int
        Deadlines jumped over after a lag beyond ``max_lag_s`` (their ticks never ran).
    max_late_ns : int
        Largest lateness seen at a deadline, ns.
    t0_ns : int or None
        ``perf_counter_ns`` at :meth:`start` (the same clock in every process on Linux).
    prefetch : callable or None
        Called in the busy-wait before each deadline with the time left to it (ns; it must
        not raise), once, when the sleep ends (``spin_s`` before the deadline): the loop takes
        the coming tick's inputs and rehearses its tick, which brings the tick's code and data
        back into the caches (below). A deadline it makes the clock miss counts as missed.

    Notes
    -----
    On this project's virtual machine the caches keep nothing of a tick for a period: the
    compiled steady tick takes 5 µs called back to back, 46-62 µs after 1 ms of busy-waiting
    (the other tenants' work evicts it) and 8 µs when the wait before it is 10 µs. The
    prefetch is what makes the tick start warm.
    """

    def __init__(self, period_s: float, *, spin_s: float = 2e-4, max_lag_s: float = 0.05) -> None:
        self.period_s = _check_period(period_s)
        if not (isinstance(spin_s, (int, float)) and 0.0 <= spin_s < 1.0):
            raise InputError(f"spin_s = {spin_s!r}; expected a number of seconds in [0, 1)")
        if not (isinstance(max_lag_s, (int, float)) and max_lag_s > 0):
            raise InputError(f"max_lag_s = {max_lag_s!r}; expected a positive number of seconds")
        self._period_ns = int(round(self.period_s * 1e9))
        self._tolerance_ns = int(LATE_TOLERANCE * self._period_ns)
        self.spin_s = float(spin_s)
        self.prefetch: Callable[[int], None] | None = None
        self._spin_ns = int(spin_s * 1e9)
        self._max_lag_ns = int(max_lag_s * 1e9)
        self.t0_ns: int | None = None
        self._k = 0
        self.missed = 0
        self.skipped = 0
        self.max_late_ns = 0

    @property
    def tick(self) -> int:
        """Index of the current tick."""
        return self._k

    def start(self) -> None:
        """Set time zero (tick 0 is due now)."""
        self.t0_ns = time.perf_counter_ns()
        self._k = 0
        self.missed = self.skipped = self.max_late_ns = 0

    def now(self) -> float:
        """Seconds since :meth:`start`."""
        if self.t0_ns is None:
            raise RuntimeError("MonotonicClock.now() before start()")
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9

    def wait_next(self) -> float:
        """Wait for the next tick's deadline; return its scheduled time (s)."""
        if self.t0_ns is None:
            raise RuntimeError("MonotonicClock.wait_next() before start()")
        self._k += 1
        deadline = self.t0_ns + self._k * self._period_ns
        now = time.perf_counter_ns()
        if now > deadline:
            late = now - deadline
            self.missed += 1
            if late > self._max_lag_ns:
                # Too far behind: jump to the present (the next deadline still ahead).
                k_new = (now - self.t0_ns) // self._period_ns + 1
                skipped = int(k_new - self._k)
                self.skipped += skipped
                self.missed += skipped
                self._k = int(k_new)
                deadline = self.t0_ns + self._k * self._period_ns
            else:
                self.max_late_ns = max(self.max_late_ns, late)
                return self._k * self.period_s
        coarse = deadline - self._spin_ns - now
        if coarse > 0:
            time.sleep(coarse * 1e-9)
        pre = self.prefetch
        if pre is not None:  # (once, as soon as the sleep ends, with the time left, ns)
            pre(deadline - time.perf_counter_ns())
        while (now := time.perf_counter_ns()) < deadline:
            pass
        # A tick that starts late although the loop came in time (the sleep overshot, the
        # host stalled the spin, the prefetch overran) missed its deadline as well.
        late = now - deadline
        if late > self._tolerance_ns:
            self.missed += 1
            self.max_late_ns = max(self.max_late_ns, late)
        return self._k * self.period_s


class FakeClock:
    """A clock that advances instantly by one period per :meth:`wait_next`.

    ``now()`` is the current tick's time, so a whole run is deterministic. No deadline is ever
    missed (``missed`` stays 0). A ``prefetch`` callable, as :class:`MonotonicClock`'s, is
    called once in each :meth:`wait_next` with a whole period left (the fake-clock runs take
    the same path as the real ones).
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = _check_period(period_s)
        self._period_ns = int(round(self.period_s * 1e9))
        self.prefetch: Callable[[int], None] | None = None
        self._k = 0
        self.missed = 0
        self.skipped = 0
        self.max_late_ns = 0
        self.t0_ns: int | None = None

    @property
    def tick(self) -> int:
        """Index of the current tick."""
        return self._k

    def start(self) -> None:
        """Set time zero (tick 0 is due now)."""
        self._k = 0
        self.t0_ns = time.perf_counter_ns()

    def now(self) -> float:
        """Seconds since :meth:`start`."""
        return self._k * self.period_s

    def wait_next(self) -> float:
        """Wait for the next tick's deadline; return its scheduled time (s)."""
        self._k += 1
        if self.prefetch is not None:
            self.prefetch(self._period_ns)
        return self._k * self.period_s


def measure_floor(duration_s: float, period_s: float) -> dict:
    """The missed deadlines of an *empty* busy-waiting paced loop: the floor this machine gives
    any loop at ``period_s`` right now (other processes, the hypervisor), to read a run's own
    misses against.

    Runs ``round(duration_s / period_s)`` ticks of a :class:`MonotonicClock` spinning through
    the whole period with no work (as the loop's default pacing).

    Returns
    -------
    dict
        ``ticks``, ``missed`` (count), ``missed_fraction``, ``late_max_us``, ``skipped``.
    """
    n = max(1, int(round(float(duration_s) / float(period_s))))
    clock = MonotonicClock(period_s, spin_s=period_s)
    clock.start()
    for _ in range(n):
        clock.wait_next()
    return {"ticks": n, "missed": int(clock.missed), "missed_fraction": clock.missed / n,
            "late_max_us": round(clock.max_late_ns * 1e-3, 1), "skipped": int(clock.skipped)}
