"""Counting alternations between two streams that one sender mixes: the rule that the live
sources (two time lines: packets out of order alternating with packets in order) and the
sample gate (samples foreign to the stream alternating with samples continuing it) both apply,
written once. ``after`` alternations within ``window_s`` seconds are a conflict."""

from __future__ import annotations

from collections import deque

__all__ = ["Alternations"]


class Alternations:
    """The times (s) of the alternations seen within the last ``window_s`` seconds.

    Parameters
    ----------
    after : int
        Alternations within the window that make a conflict.
    window_s : float
        The window (s).
    """

    def __init__(self, after: int, window_s: float) -> None:
        self.after = int(after)
        self.window_s = float(window_s)
        self._times: deque[float] = deque()

    def add(self, t_s: float) -> bool:
        """Count an alternation at ``t_s`` (s, not before the last); whether the window now
        holds a conflict's worth."""
        times = self._times
        times.append(t_s)
        while times[0] < t_s - self.window_s:
            times.popleft()
        return len(times) >= self.after

    @property
    def last_s(self) -> float:
        """The time of the last alternation counted (s; -inf if none)."""
        return self._times[-1] if self._times else float("-inf")

    def __len__(self) -> int:
        return len(self._times)

    def clear(self) -> None:
        """Forget every alternation."""
        self._times.clear()
