"""Whether the machine moves as its model says: a generalized-momentum observer on the drive's
feedback (De Luca & Mattone, "Sensorless robot collision detection and hybrid force/motion
control", ICRA 2005; Haddadin, De Luca & Albu-Schäffer, "Robot collisions: a survey on
detection, isolation, and identification", IEEE T-RO 33(6), 2017).

The machine's model (the machine file, the plant of :mod:`spheresim.model.kernel`) is
``M(q) q'' + h(q, q') + g(q) = tau(i) - D q'``, with ``tau(i)`` the motors' torque through the
gears from the *measured* currents. Its generalized momentum ``p = M(q) q'`` changes as
``p' = tau - D q' - h - g + M' q'``, so from the measured angles, rates and currents alone the
observer keeps an estimate ``p^`` of it and the residual

    r = K (p - p^),   p^' = tau - D q' - h - g + M' q' + r,

which answers any torque the model does not know with a first-order lag: ``r' = K (tau_ext -
r)`` (N·m at the ring, bandwidth ``K`` rad/s). No acceleration is differentiated. Discretised
per feedback sample: the torque terms by the trapezoid rule, ``M' q'`` as the change of ``M``
times the mean rate, and the lag exactly for a torque constant over the sample (so the
residual is stable at any loop rate and after any gap).

What makes the residual large, and why it stops the machine (docs/safety.md M21):

- feedback that does not fit the torque: a drive reporting its position and velocity reversed
  (the controller's feedback then pushes the rings away), or its velocity alone in another
  unit (a position and velocity scaled alike mostly fit, and are not caught: docs/safety.md);
- a collision or a jam: something caught in a ring, a ring against an obstacle;
- a machine that is not its file: a broken coupling, a payload far from the file's.

A model of a real machine is never exact (friction, a pilot heavier than the file's), so the
threshold is a fraction of each ring's torque limit (``SupervisorConfig``). The observer
starts anew (``p^ = p``, ``r = 0``) at its first sample and after a gap in the feedback.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..model.actuators import ring_torque
from ..model.kernel import (
    FastPlant,
    actuator_offset,
    damping,
    home_inertia,
    is_coupled,
    rigid_terms,
)
from ..model.machine import AXES, Machine

__all__ = ["DEFAULT_BANDWIDTH_RAD_S", "DEFAULT_MAX_RESIDUAL_FRACTION", "MomentumObserver",
           "observe", "observer_step"]

#: The residual's bandwidth (rad/s: a 50 ms lag) and the e-stop threshold (a fraction of each
#: ring's torque limit) unless set otherwise (``SupervisorConfig`` takes them from here).
DEFAULT_BANDWIDTH_RAD_S = 20.0
DEFAULT_MAX_RESIDUAL_FRACTION = 0.25

# The observer's state row: the momentum estimate, the residual, the last sample's mass matrix
# (upper triangle), rates and net model torque, its time, and whether it is set.
_P, _R, _M, _QD, _F, _T, _SET = 0, 3, 6, 12, 15, 18, 19
STATE_SIZE = 20


@nb.njit(cache=True, inline="always")
def _terms(p, q, qd, i):
    """Mass matrix (upper triangle), and the net model torque ``tau(i) - D q' - h - g``."""
    t0 = ring_torque(p, actuator_offset(0), i[0]) - damping(p, 0) * qd[0]
    t1 = ring_torque(p, actuator_offset(1), i[1]) - damping(p, 1) * qd[1]
    t2 = ring_torque(p, actuator_offset(2), i[2]) - damping(p, 2) * qd[2]
    if not is_coupled(p):
        return (home_inertia(p, 0), 0.0, 0.0, home_inertia(p, 1), 0.0, home_inertia(p, 2),
                t0, t1, t2)
    m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = rigid_terms(
        p, q[0], q[1], q[2], qd[0], qd[1], qd[2])
    return m00, m01, m02, m11, m12, m22, t0 - h0 - g0, t1 - h1 - g1, t2 - h2 - g2


@nb.njit(cache=True)
def observer_step(p: np.ndarray, s: np.ndarray, q: np.ndarray, qd: np.ndarray, i: np.ndarray,
                  t: float, gain: float, max_gap_s: float) -> None:
    """One feedback sample (angles ``q`` rad, rates ``qd`` rad/s, currents ``i`` A at time
    ``t`` s) into the observer state ``s`` (:data:`STATE_SIZE`) of the packed plant ``p``;
    the residual (N·m per ring) is ``s[3:6]``. A first sample, or one more than ``max_gap_s``
    after the last, starts the observer anew."""
    m00, m01, m02, m11, m12, m22, f0, f1, f2 = _terms(p, q, qd, i)
    p0 = m00 * qd[0] + m01 * qd[1] + m02 * qd[2]
    p1 = m01 * qd[0] + m11 * qd[1] + m12 * qd[2]
    p2 = m02 * qd[0] + m12 * qd[1] + m22 * qd[2]
    dt = t - s[_T]
    if s[_SET] == 0.0 or not 0.0 < dt <= max_gap_s:
        s[_P], s[_P + 1], s[_P + 2] = p0, p1, p2
        s[_R], s[_R + 1], s[_R + 2] = 0.0, 0.0, 0.0
    else:
        # (M_k - M_k-1) times the mean rate: the integral of M' q' over the sample
        d00, d01, d02 = m00 - s[_M], m01 - s[_M + 1], m02 - s[_M + 2]
        d11, d12, d22 = m11 - s[_M + 3], m12 - s[_M + 4], m22 - s[_M + 5]
        w0 = 0.5 * (qd[0] + s[_QD])
        w1 = 0.5 * (qd[1] + s[_QD + 1])
        w2 = 0.5 * (qd[2] + s[_QD + 2])
        # The momentum the model explains over the sample, and what it leaves (e_pred): with
        # e = p - p^ from the last sample, e_pred - e = dt tau_ext. The residual's lag
        # r' = K (tau_ext - r) is then stepped exactly for a torque constant over the sample
        # (stable for any K dt, so for any loop rate and gap).
        a = math.exp(-gain * dt)
        b = (1.0 - a) / (gain * dt)
        for j, pj, dmw in ((0, p0, d00 * w0 + d01 * w1 + d02 * w2),
                           (1, p1, d01 * w0 + d11 * w1 + d12 * w2),
                           (2, p2, d02 * w0 + d12 * w1 + d22 * w2)):
            f = (f0, f1, f2)[j]
            e_pred = pj - (s[_P + j] + dt * 0.5 * (f + s[_F + j]) + dmw)
            e_last = s[_R + j] / gain
            e = a * e_last + b * (e_pred - e_last)
            s[_P + j] = pj - e
            s[_R + j] = gain * e
    s[_M], s[_M + 1], s[_M + 2], s[_M + 3], s[_M + 4], s[_M + 5] = m00, m01, m02, m11, m12, m22
    s[_QD], s[_QD + 1], s[_QD + 2] = qd[0], qd[1], qd[2]
    s[_F], s[_F + 1], s[_F + 2] = f0, f1, f2
    s[_T], s[_SET] = t, 1.0


@nb.njit(cache=True)
def observe(p: np.ndarray, s: np.ndarray, peak: np.ndarray, limit: np.ndarray, q: np.ndarray,
            qd: np.ndarray, i: np.ndarray, t: float, gain: float, max_gap_s: float) -> int:
    """:func:`observer_step` on a finite sample (any other is left out), the peaks ``peak``
    (3,) of the residual's size kept; returns the first ring (1..3) whose residual is beyond
    ``limit`` (3,) N·m, 0 if none."""
    for j in range(3):
        if not (math.isfinite(q[j]) and math.isfinite(qd[j]) and math.isfinite(i[j])):
            return 0
    observer_step(p, s, q, qd, i, t, gain, max_gap_s)
    ring = 0
    for j in range(3):
        r = abs(s[_R + j])
        peak[j] = max(peak[j], r)
        if ring == 0 and not r <= limit[j]:
            ring = j + 1
    return ring


def _vec(a) -> np.ndarray:
    """``a`` as a float (3,) array (a drive's own arrays as they are)."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (3,):
        return a
    return np.asarray(a, dtype=float).reshape(3)


class MomentumObserver:
    """The residual torque of the machine against its model (module docstring).

    Parameters
    ----------
    machine : Machine
        The machine file the controller flies (its plant, torque limits).
    bandwidth_rad_s : float
        ``K``: the residual follows an unmodelled torque with time constant ``1 / K``.
    max_residual_fraction : float
        Residual, as a fraction of each ring's torque limit, beyond which :meth:`update`
        reports the ring.
    max_gap_s : float
        A sample further than this after the last one starts the observer anew.
    """

    def __init__(self, machine: Machine, *, bandwidth_rad_s: float = DEFAULT_BANDWIDTH_RAD_S,
                 max_residual_fraction: float = DEFAULT_MAX_RESIDUAL_FRACTION,
                 max_gap_s: float = 0.05) -> None:
        self.params = FastPlant.from_machine(machine).params
        self.gain = float(bandwidth_rad_s)
        self.max_gap_s = float(max_gap_s)
        self.fraction = float(max_residual_fraction)
        self.limit_nm = np.asarray(machine.ring_torque_limit, dtype=float) * self.fraction
        self.state = np.zeros(STATE_SIZE)
        #: The largest |residual| per ring since the start (N·m), for the run report.
        self.peak_nm = np.zeros(3)

    @property
    def residual_nm(self) -> np.ndarray:
        """The present residual torque per ring (N·m; a view)."""
        return self.state[_R:_R + 3]

    def update(self, t: float, angles, rates, currents) -> int:
        """Take one fresh feedback sample at ``t`` (s). Returns the first ring (1 outer .. 3
        inner) whose residual is beyond its threshold, 0 if none. A sample with a value that
        is not finite is left out (the supervisor's own checks take it)."""
        return observe(self.params, self.state, self.peak_nm, self.limit_nm, _vec(angles),
                       _vec(rates), _vec(currents), float(t), self.gain, self.max_gap_s)

    def reason(self, ring: int) -> str:
        """What :meth:`update`'s ``ring`` (1..3) means, for the e-stop's reason."""
        j = ring - 1
        return (f"the {AXES[j]} ring does not move as the machine file says: "
                f"{abs(self.state[_R + j]):.0f} N·m it does not explain, beyond "
                f"{self.limit_nm[j]:.0f} N·m ({self.fraction:.0%} of its torque limit): "
                "feedback reversed or in another unit, a collision or a jam, or a machine "
                "that is not its file")
