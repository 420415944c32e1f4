"""Between packets: hold the last sample, or extrapolate its orientation for a short while.

Packets arrive at 30-120 Hz, the loop runs at 1 kHz, so for most ticks there is no new sample.
:class:`HoldOrExtrapolate` answers "what is the aircraft doing now?" from the last accepted one.

``mode="hold"`` (the default)
    Return the last sample unchanged. The reference is a staircase at the packet rate; the
    reference shaping downstream (rate and acceleration limits the motors can do) smooths it.
    Chosen as the default because it never moves the pilot in a way the simulator did not
    report: when packets stop, the machine is asked to stay where it was (and the supervisor,
    seeing :meth:`HoldOrExtrapolate.is_stale`, decides what happens next). The price is an
    average extra lag of half a packet interval (4-17 ms at 120-30 Hz).

``mode="extrapolate"``
    Rotate the last orientation with the last body rates, ``R(t) = R_k exp(hat(omega_k) dt)``
    (rates in body axes, so the increment multiplies on the right), for at most
    ``max_extrapolation_s`` (default 50 ms) after the packet's arrival; after that the pose is
    held at ``dt = max_extrapolation_s``. This removes most of the lag during steady rotation,
    but it overshoots when the rate changes, and when the next packet arrives the reference
    steps back by the prediction error (``|omega error| * dt``: at most 0.05 rad for a 1 rad/s
    error at the cap). Rates and specific force are held, not extrapolated.

Cost per :meth:`HoldOrExtrapolate.at` call: nothing in hold mode; about 0.1 ms in extrapolate
mode (a new validated :class:`FlightSample` per call), i.e. ~10 % of a 1 kHz tick.

Neither mode invents data after a loss: :meth:`age_s` and :meth:`is_stale` (older than
``stale_after_s``, default 0.25 s) tell the loop and the supervisor that the input is old.
"""

from __future__ import annotations

import math

import numpy as np

from spheresim.errors import InputError
from spheresim.rotations import exp_so3
from spheresim.sources.base import FlightSample, R_to_euler321

__all__ = [
    "DEFAULT_MAX_EXTRAPOLATION_S",
    "DEFAULT_STALE_AFTER_S",
    "HoldOrExtrapolate",
]

#: Longest extrapolation past the last packet's arrival, s.
DEFAULT_MAX_EXTRAPOLATION_S = 0.05
#: Age after which the input is reported stale, s.
DEFAULT_STALE_AFTER_S = 0.25


def _positive(name: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise InputError(f"{name}: expected a positive number of seconds, got {v!r}")
    return float(v)


class HoldOrExtrapolate:
    """Zero-order hold (default) or bounded orientation extrapolation of live samples.

    Parameters
    ----------
    mode : {"hold", "extrapolate"}, optional
        See the module notes.
    max_extrapolation_s : float, optional
        Cap on the extrapolation interval, s (default 0.05).
    stale_after_s : float, optional
        Age at which :meth:`is_stale` becomes true, s (default 0.25).

    Usage::

        hx = HoldOrExtrapolate()
        s = source.poll(now)
        if s is not None:
            hx.push(s, now)
        cur = hx.at(now)          # None until the first sample
    """

    def __init__(
        self,
        mode: str = "hold",
        *,
        max_extrapolation_s: float = DEFAULT_MAX_EXTRAPOLATION_S,
        stale_after_s: float = DEFAULT_STALE_AFTER_S,
    ) -> None:
        if mode not in ("hold", "extrapolate"):
            raise InputError(f"mode: expected 'hold' or 'extrapolate', got {mode!r}")
        self.mode = mode
        self.max_extrapolation_s = _positive("max_extrapolation_s", max_extrapolation_s)
        self.stale_after_s = _positive("stale_after_s", stale_after_s)
        self._last: FlightSample | None = None
        self._arrival: float = math.nan

    @property
    def last(self) -> FlightSample | None:
        """The last sample pushed (None before the first)."""
        return self._last

    def push(self, sample: FlightSample, arrival_s: float) -> None:
        """Record a new sample that arrived at loop time ``arrival_s``.

        Raises
        ------
        InputError
            If ``sample`` is not a FlightSample or ``arrival_s`` is not finite.
        """
        if not isinstance(sample, FlightSample):
            raise InputError(f"sample: expected a FlightSample, got {type(sample).__name__}")
        try:
            t = float(arrival_s)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            raise InputError(f"arrival_s: expected a finite time, got {arrival_s!r}")
        self._last = sample
        self._arrival = t

    def reset(self) -> None:
        """Forget the last sample."""
        self._last = None
        self._arrival = math.nan

    def age_s(self, now_s: float) -> float:
        """Time since the last sample arrived, s (inf before the first)."""
        if self._last is None:
            return math.inf
        return float(now_s) - self._arrival

    def is_stale(self, now_s: float) -> bool:
        """True before the first sample and once the last one is older than ``stale_after_s``."""
        return not self.age_s(now_s) <= self.stale_after_s

    def at(self, now_s: float) -> FlightSample | None:
        """The sample to use at loop time ``now_s`` (None before the first push).

        In hold mode this is the last sample itself. In extrapolate mode it is a copy whose
        orientation is advanced by ``clip(now_s - arrival, 0, max_extrapolation_s)`` at the
        last body rates, with ``t_s`` advanced by the same amount.
        """
        s = self._last
        if s is None or self.mode == "hold":
            return s
        dt = min(max(float(now_s) - self._arrival, 0.0), self.max_extrapolation_s)
        if not dt > 0.0:  # also NaN now_s
            return s
        # a product of two rotations: orthonormal to round-off, no re-orthonormalisation needed
        R = s.R_nb @ exp_so3(np.asarray(s.omega_body_rad_s) * dt)
        return FlightSample(
            t_s=s.t_s + dt,
            R_nb=R,
            euler_rad=R_to_euler321(R),
            omega_body_rad_s=s.omega_body_rad_s,
            specific_force_body_m_s2=s.specific_force_body_m_s2,
            extras=s.extras,
        )
