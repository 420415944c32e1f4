"""Reference generators: the thesis' step scenario and the prefilter that turns a step into a
trajectory the machine can follow, with rates and accelerations for feed-forward.

The prefilter is one compiled law, :func:`prefilter_step` (shaper, then smoothing filter), on
its row (:data:`PREFILTER`) and state (:data:`PREFILTER_STATE`). :class:`ReferenceModel` (the
smoothing filter alone) and :class:`ShapedReference` (shaper + optional smoothing) design and
pack the row once and call it per period; the batch engine runs the same function on the same
row."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.linalg import expm

from ..blocks import Field, Layout
from ..errors import InputError
from .base import Reference
from .shaping import (
    N_SHAPER,
    SHAPER,
    SHAPER_STATE,
    AxisLimits,
    shaper_reset,
    shaper_step,
)

__all__ = ["N_PREFILTER", "N_PREFILTER_STATE", "PREFILTER", "PREFILTER_STATE",
           "ReferenceModel", "ShapedReference", "StepScenario", "prefilter_reset",
           "prefilter_step"]


@dataclass(frozen=True)
class StepScenario:
    """Steps of ``amplitude_rad`` on each axis at ``step_times_s`` (joint order).

    The thesis scenario (Section 5.3): the inner sphere at 1 s, the middle at 3 s, the outer at
    5 s, unit (1 rad) steps, 10 s in all.
    """

    step_times_s: tuple[float, float, float] = (5.0, 3.0, 1.0)
    amplitude_rad: tuple[float, float, float] = (1.0, 1.0, 1.0)
    duration_s: float = 10.0

    def target(self, t: float) -> np.ndarray:
        """Raw step targets (rad) at time ``t`` (s), (3,)."""
        return np.where(t >= np.asarray(self.step_times_s), np.asarray(self.amplitude_rad), 0.0)


#: The prefilter's constant parameters: which stages run, the shaper's limits, the smoothing
#: filter's exact discretisation.
PREFILTER = Layout("prefilter", [
    Field("mode", unit="-", doc="bit 1: shaper, bit 2: smoothing filter", lower=0, upper=3),
    Field("shaper", 1, "", "the shaper's limits (zeros without shaper)", sub=SHAPER),
    Field("smoothing_ad", 27, "-", "smoothing filter: exact discretisation Ad (3 x 3 x 3)"),
    Field("smoothing_bd", 9, "-", "smoothing filter: Bd (3 x 3)"),
])
N_PREFILTER = len(PREFILTER)

#: The prefilter's state, changed in place by :func:`prefilter_step`.
PREFILTER_STATE = Layout("prefilter_state", [
    Field("shaper", 1, "", "the shaper's state", sub=SHAPER_STATE),
    Field("smoothing", 9, "rad, rad/s, rad/s^2",
          "smoothing filter state per axis (3 x angle, rate, acceleration)"),
])
N_PREFILTER_STATE = len(PREFILTER_STATE)
_P_MODE = PREFILTER.offset("mode")
_P_SHAPER, _P_AD, _P_BD = (PREFILTER.offset(n) for n in ("shaper", "smoothing_ad",
                                                          "smoothing_bd"))
_PS_SHAPER, _PS_SM = PREFILTER_STATE.offset("shaper"), PREFILTER_STATE.offset("smoothing")
_SQ, _SQD = SHAPER_STATE.offset("q"), SHAPER_STATE.offset("qd")
_SQDD = SHAPER_STATE.offset("qdd")


@nb.njit(cache=True)
def prefilter_reset(r, q0, st):
    """The prefilter state ``st`` (:data:`PREFILTER_STATE`) at rest at ``q0`` (3,, rad)."""
    for i in range(st.shape[0]):
        st[i] = 0.0
    shaper_reset(st, _PS_SHAPER, q0, np.zeros(3))
    for j in range(3):
        st[_PS_SM + 3 * j] = q0[j]


@nb.njit(cache=True, inline="always")
def prefilter_step(r, tgt, dt, st, rq, rqd, rqdd):
    """One period ``dt`` (s) of the prefilter row ``r`` (:data:`PREFILTER`) towards ``tgt``
    (3,, rad): the reference at the period's start into ``rq``, ``rqd`` and the acceleration
    held over the period into ``rqdd``; the state ``st`` (:data:`PREFILTER_STATE`) advanced.

    Without stages the reference is the target (no rate, no acceleration). The shaper
    (:func:`~spheresim.control.shaping.shaper_step`) comes first; the smoothing filter follows
    its angle and is advanced exactly (zero-order hold: ``s <- Ad s + Bd u`` per axis)."""
    mode = int(r[_P_MODE])
    if mode == 0:
        for j in range(3):
            rq[j], rqd[j], rqdd[j] = tgt[j], 0.0, 0.0
        return
    u0, u1, u2 = tgt[0], tgt[1], tgt[2]
    if mode & 1:
        for j in range(3):
            rq[j], rqd[j] = st[_PS_SHAPER + _SQ + j], st[_PS_SHAPER + _SQD + j]
        shaper_step(r, _P_SHAPER, tgt, dt, st, _PS_SHAPER)
        if not (mode & 2):
            for j in range(3):
                rqdd[j] = st[_PS_SHAPER + _SQDD + j]
            return
        u0, u1, u2 = (st[_PS_SHAPER + _SQ], st[_PS_SHAPER + _SQ + 1],
                      st[_PS_SHAPER + _SQ + 2])
    for j in range(3):
        o = _PS_SM + 3 * j
        s0, s1, s2 = st[o], st[o + 1], st[o + 2]
        rq[j], rqd[j], rqdd[j] = s0, s1, s2
        u = u0 if j == 0 else (u1 if j == 1 else u2)
        for k in range(3):
            a = _P_AD + 9 * j + 3 * k
            st[o + k] = r[a] * s0 + r[a + 1] * s1 + r[a + 2] * s2 + r[_P_BD + 3 * j + k] * u


class _Prefilter:
    """A prefilter block: its row (:data:`PREFILTER`, constant), its state
    (:data:`PREFILTER_STATE`) and :func:`prefilter_step` at the period ``dt_s`` (s)."""

    def __init__(self, row: np.ndarray, dt_s: float) -> None:
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
            raise InputError(f"dt_s = {dt_s!r}; expected a positive period (s)")
        self.row = row
        self.dt_s = float(dt_s)
        self.state = np.zeros(N_PREFILTER_STATE)

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Start at rest at ``q0`` (rad; zeros if omitted)."""
        q = np.zeros(3) if q0 is None else np.ascontiguousarray(q0, dtype=float)
        prefilter_reset(self.row, q, self.state)

    def step(self, target: np.ndarray) -> Reference:
        """Advance one period towards ``target`` (rad); the reference at the period's start,
        with the acceleration held over the period."""
        q, qd, qdd = np.empty(3), np.empty(3), np.empty(3)
        prefilter_step(self.row, np.ascontiguousarray(target, dtype=float), self.dt_s,
                       self.state, q, qd, qdd)
        return Reference(q=q, qd=qd, qdd=qdd)


def _smoothing_matrices(poles: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per axis, the exact ZOH discretisation (Ad (3, 3), Bd (3,)) of the all-pole filter with
    unit DC gain and these 3 poles, in the states (r, r', r'')."""
    ad, bd = np.zeros((3, 3, 3)), np.zeros((3, 3))
    for j in range(3):
        coeffs = np.real(np.poly(poles[j]))  # s^3 + a1 s^2 + a2 s + a3
        a = np.zeros((3, 3))
        a[:-1, 1:] = np.eye(2)
        a[-1, :] = -coeffs[:0:-1]
        b = np.zeros(3)
        b[-1] = coeffs[-1]
        # Exact discretisation of the ZOH system (Van Loan block exponential).
        blk = np.zeros((4, 4))
        blk[:3, :3] = a
        blk[:3, 3] = b
        e = expm(blk * dt_s)
        ad[j], bd[j] = e[:3, :3], e[:3, 3]
    return ad, bd


class ReferenceModel(_Prefilter):
    """Per-axis third-order all-pole filter with unit DC gain and the given poles (rad/s),
    stepped exactly (zero-order hold on the target). ``poles`` is (3,) for all axes or (3, 3),
    one row per axis. Its state gives the smooth reference, its rate and its acceleration; a
    reference model with the pole-placement poles reproduces the nominal pole-placement step
    response."""

    def __init__(self, poles, dt_s: float) -> None:
        p = np.atleast_2d(np.asarray(poles))
        if p.shape[0] == 1:
            p = np.repeat(p, 3, axis=0)
        if p.shape != (3, 3) or not np.all(np.isfinite(p)) or np.any(np.real(p) >= 0):
            raise InputError(f"poles = {poles!r}; expected 3 stable poles (rad/s, negative "
                             "real part), for all axes or one row of 3 per axis")
        self.poles = p
        ad, bd = _smoothing_matrices(p, float(dt_s))
        super().__init__(PREFILTER.pack(mode=2, shaper=np.zeros(N_SHAPER), smoothing_ad=ad,
                                        smoothing_bd=bd), dt_s)

    @property
    def ad(self) -> np.ndarray:
        """The exact zero-order-hold discretisation's state matrices, (3, 3, 3) one per axis
        (``state[j] <- ad[j] @ state[j] + bd[j] * target[j]``)."""
        return self.row[PREFILTER.slice("smoothing_ad")].reshape(3, 3, 3).copy()

    @property
    def bd(self) -> np.ndarray:
        """The discretisation's input vectors, (3, 3) (see :attr:`ad`)."""
        return self.row[PREFILTER.slice("smoothing_bd")].reshape(3, 3).copy()


class ShapedReference(_Prefilter):
    """A reference the machine can follow: the rate- and acceleration-limited shaper
    (:mod:`spheresim.control.shaping`, limits ``limits``), optionally followed by a smoothing
    :class:`ReferenceModel` (discretised at the same period ``dt_s``).

    Shaping comes first: the shaper turns a step into a move within the limits without
    overshoot, and a critically damped smoothing filter (non-negative impulse response of unit
    area) keeps a monotone move monotone and never raises its peak rate or acceleration. The
    other order overshoots: a shaper chasing a smoothed target extrapolates its rate.

    ``step(target)`` returns the reference at the start of the period with the acceleration held
    over it (the convention of :class:`ReferenceModel`), exactly consistent for feed-forward.
    """

    def __init__(self, limits: AxisLimits, dt_s: float,
                 smoothing: ReferenceModel | None = None) -> None:
        if not isinstance(limits, AxisLimits):
            raise InputError(f"limits: expected AxisLimits, got {type(limits).__name__}")
        if smoothing is not None and smoothing.dt_s != dt_s:
            raise InputError(f"smoothing filter discretised for {smoothing.dt_s} s; expected "
                             f"the shaper's period dt_s = {dt_s} s")
        self.limits = limits
        self.smoothing = smoothing
        sm = PREFILTER.unpack(smoothing.row) if smoothing is not None else None
        row = PREFILTER.pack(
            mode=1 if sm is None else 3,
            shaper=SHAPER.pack(rate_limit=limits.rate_rad_s, accel_limit=limits.accel_rad_s2),
            smoothing_ad=np.zeros(27) if sm is None else sm["smoothing_ad"],
            smoothing_bd=np.zeros(9) if sm is None else sm["smoothing_bd"])
        super().__init__(row, dt_s)
