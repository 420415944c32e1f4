"""Inverse kinematics of the three nested rings: cockpit orientation to continuous joint angles.

The cockpit orientation is ``R_BI = Rx(theta) @ Ry(psi) @ Rz(phi)`` (docs/conventions.md).
Writing out the product gives

    R[0, 2] = sin(psi)
    R[0, 0] =  cos(psi) cos(phi),   R[0, 1] = -cos(psi) sin(phi)
    R[1, 2] = -sin(theta) cos(psi), R[2, 2] =  cos(theta) cos(psi)

and, with ``s = sign(sin psi)`` and ``sigma = theta + s phi``,

    R[1, 0] + R[2, 1] = (1 + sin psi) sin(theta + phi)
    R[1, 1] - R[2, 0] = (1 + sin psi) cos(theta + phi)
    R[2, 1] - R[1, 0] = (1 - sin psi) sin(theta - phi)
    R[1, 1] + R[2, 0] = (1 - sin psi) cos(theta - phi)

Solutions
---------
Away from the gimbal lock there are exactly two solutions modulo 2 pi in each angle: the branch
``(theta, psi, phi)`` with ``cos psi > 0`` and the branch ``(theta + pi, pi - psi, phi + pi)``.
The angles are never folded into +-180 deg: every angle of both branches is shifted by the
multiple of 2 pi nearest the previous solution, and the branch nearer the previous solution
(Euclidean distance in joint space) is taken. A loop therefore turns theta by a full 2 pi, an
aileron roll turns phi by 2 pi, and a full turn about the middle axis turns psi by 2 pi.

Numerics near the lock: ``psi`` comes from ``atan2(R[0,2], cos psi)`` with ``cos psi`` taken from
the first row and the last column (accurate to machine precision in absolute terms), ``sigma`` from
the pair of entries above whose amplitude ``1 + |sin psi|`` is at least 1 (always well
conditioned), and the individual ``theta``, ``phi`` from the entries scaled by ``cos psi``; the
individual angles are then corrected so that they reproduce ``sigma`` exactly. The indeterminate
combination is only as accurate as ``eps / cos psi``, but the orientation depends on it only
through terms scaled by ``cos psi``: the round trip ``orientation(joint_angles(R)) == R`` holds to
machine precision everywhere, including within 1e-6 deg of the lock.

Gimbal lock strategy
--------------------
At ``psi = +-90 deg`` the outer axis (base x) and the inner axis (middle z) are aligned: only
``sigma = theta + s phi`` is determined, the *split* ``d = theta - s phi`` is free, and an
orientation path that passes *near* (not through) the lock asks for split rates of order
``|omega| / cos psi``. The strategy has two parts:

1. ``joint_angles`` (pure): when ``cos psi`` is numerically zero (below ``1e-13``, where
   holding the split moves the orientation by at most ``pi cos psi`` = 3e-13) the split of
   the previous solution is held (this is also the nearest solution to the previous one). A path
   that passes *exactly* through the lock is then followed with joint steps bounded by a
   constant times the orientation step.
2. :class:`InverseKinematics` (stateful) bounds every joint rate by ``max_rate_rad_s``. When
   the exact nearest solution would need a larger step, the excess is taken out of the split
   ``d`` first, keeping ``psi`` and ``sigma`` exact: near the lock this changes the orientation
   only by about ``cos(psi) * (withheld split) / 2``, i.e. little exactly where the exact
   solution is wild. ``psi`` and ``sigma`` are limited too only if they alone exceed the
   limit (an orientation moving faster than ``max_rate_rad_s``). The state is re-solved at every
   step, so the split catches up at ``max_rate_rad_s`` as soon as the orientation leaves the lock
   region (often on the other branch, which near the lock is close: psi turns back instead of
   theta and phi swinging). ``rate_limited`` and ``orientation_error_rad`` report when and how
   much the command departs from the requested orientation. Measured: a path passing ``eps``
   from the lock while turning at 2 rad/s about the axis the lock leaves out, with the default
   limit, departs by at most about ``3 eps`` during the pass and by nothing after it.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..blocks import time_step
from ..errors import InputError
from .kinematics import orientation

__all__ = ["InverseKinematics", "joint_angles", "orientation_error"]

_TWO_PI = 2.0 * math.pi
#: |cos psi| below which the split theta - s phi is treated as undetermined (held).
_LOCK_TOL = 1e-13
#: Largest accepted deviation of the input from a rotation matrix.
_ORTHO_TOL = 1e-6


@nb.njit(cache=True)
def rotation_defects(R):
    """``max |R^T R - I|`` and ``det R`` of a 3x3 matrix (compiled: this check runs on every
    sample of every flight)."""
    dev = 0.0
    for i in range(3):
        for j in range(3):
            d = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j] - (1.0 if i == j else 0.0)
            dev = max(dev, abs(d))
    det = (R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
           - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
           + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))
    return dev, det


def _check_rotation(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise InputError(f"R_BI: expected a 3x3 rotation matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError("R_BI: expected finite values, got NaN or inf")
    dev, det = rotation_defects(R)
    if dev > _ORTHO_TOL or abs(det - 1.0) > _ORTHO_TOL:
        raise InputError(
            f"R_BI: expected a proper rotation matrix (orthonormal, det = +1, within "
            f"{_ORTHO_TOL:g}), got deviation {dev:.3g} and det {det:.6g}"
        )
    return R


@nb.njit(cache=True)
def _near(x: float, ref: float) -> float:
    """``x`` shifted by the multiple of 2 pi that brings it nearest to ``ref``."""
    return x + _TWO_PI * np.rint((ref - x) / _TWO_PI)


@nb.njit(cache=True)
def _wrap(x: float) -> float:
    """``x`` folded into [-pi, pi) (for small differences only, never for joint angles)."""
    return (x + math.pi) % _TWO_PI - math.pi


def orientation_error(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation between two orientations, ``|log(R_a^T R_b)|``.

    Computed as ``2 asin(|R_a - R_b|_F / sqrt(8))``, which, unlike ``acos((tr - 1) / 2)``, keeps
    full precision for small angles.
    """
    n = float(np.linalg.norm(np.asarray(R_a) - np.asarray(R_b)))
    return 2.0 * math.asin(min(1.0, n / math.sqrt(8.0)))


def joint_angles(R_BI: np.ndarray, q_prev: np.ndarray | None = None) -> np.ndarray:
    """Joint angles ``(theta, psi, phi)`` (rad) with ``orientation(q) == R_BI``, nearest ``q_prev``.

    Parameters
    ----------
    R_BI : (3, 3) array
        Cockpit orientation (maps inner-frame coordinates to base coordinates).
    q_prev : (3,) array, optional
        Previous joint angles (rad), unwrapped; zeros if omitted. Among the two branches and all
        multiples of 2 pi of each angle the solution nearest ``q_prev`` is returned, so
        successive calls along a path give continuous, unwrapped angles.

    Returns
    -------
    (3,) array
        ``q = (theta, psi, phi)``, rad, not folded into any range. At the gimbal lock
        (``cos psi`` numerically zero) the split ``theta - sign(sin psi) phi`` of ``q_prev`` is
        kept (see the module docstring).

    Raises
    ------
    InputError
        If ``R_BI`` is not a 3x3 rotation matrix or ``q_prev`` is not 3 finite numbers.
    """
    R = _check_rotation(R_BI)
    if q_prev is None:
        tp = pp = fp = 0.0
    else:
        qp = np.asarray(q_prev, dtype=float)
        if qp.shape != (3,) or not np.all(np.isfinite(qp)):
            raise InputError(f"q_prev: expected 3 finite joint angles (rad), got {q_prev!r}")
        tp, pp, fp = (float(v) for v in qp)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    return np.array(_solve(r00, r01, r02, r10, r11, r12, r20, r21, r22, tp, pp, fp))


@nb.njit(cache=True)
def _solve(r00, r01, r02, r10, r11, r12, r20, r21, r22, tp, pp, fp):
    """The solution nearest ``(tp, pp, fp)`` of the rotation with entries ``rij`` (compiled
    core of :func:`joint_angles`; the module docstring explains each step)."""
    s_psi = min(1.0, max(-1.0, r02))
    # |cos psi| from both rows that carry it: each is accurate to ~eps in absolute terms.
    c_psi = 0.5 * (math.hypot(r00, r01) + math.hypot(r12, r22))
    psi1 = math.atan2(s_psi, c_psi)
    s = 1.0 if s_psi >= 0.0 else -1.0
    # The combination the lock determines, from entries of amplitude 1 + |sin psi| >= 1.
    if s > 0.0:
        sigma = math.atan2(r10 + r21, r11 - r20)  # theta + phi
    else:
        sigma = math.atan2(r21 - r10, r11 + r20)  # theta - phi

    if c_psi <= _LOCK_TOL:
        # Lock: only sigma is known. Keep the previous split d = theta - s phi; take the sigma
        # (mod 2 pi) nearest the previous one: together, the nearest solution to q_prev.
        d_prev = tp - s * fp
        sig = _near(sigma, tp + s * fp)
        psi_a, psi_b = _near(psi1, pp), _near(math.pi - psi1, pp)
        psi = psi_a if abs(psi_a - pp) <= abs(psi_b - pp) else psi_b
        return (sig + d_prev) / 2.0, psi, s * (sig - d_prev) / 2.0

    th_a = math.atan2(-r12, r22)
    ph_a = math.atan2(-r01, r00)
    # Put the (accurate) sigma into the individual angles, half each: near the lock these are
    # only good to eps / cos(psi) each, but their combination sigma is good to eps.
    err = _wrap(sigma - (th_a + s * ph_a))
    th1 = th_a + err / 2.0
    ph1 = ph_a + s * err / 2.0
    # The two branches, each angle shifted by the multiple of 2 pi nearest the previous one;
    # the branch nearer the previous solution wins (the first on a tie).
    a0, a1, a2 = _near(th1, tp), _near(psi1, pp), _near(ph1, fp)
    b0, b1, b2 = _near(th1 + math.pi, tp), _near(math.pi - psi1, pp), _near(ph1 + math.pi, fp)
    da = (a0 - tp) ** 2 + (a1 - pp) ** 2 + (a2 - fp) ** 2
    db = (b0 - tp) ** 2 + (b1 - pp) ** 2 + (b2 - fp) ** 2
    if db < da:
        return b0, b1, b2
    return a0, a1, a2


class InverseKinematics:
    """Stateful inverse kinematics: continuous, unwrapped, rate-bounded joint angles.

    Parameters
    ----------
    q0 : (3,) array, optional
        Initial joint angles (rad); zeros if omitted. The first solution is the one nearest
        ``q0``.
    max_rate_rad_s : float, keyword-only
        Largest joint rate (rad/s) the solver commands on any axis. It should exceed what the
        cue asks for away from the lock (default one turn per second, above what the rings of
        the shipped machines can do), so that it binds only where the exact solution asks for
        rates of order ``|omega| / cos psi`` near the gimbal lock.

    Attributes
    ----------
    q : (3,) array
        Current joint angles (rad).
    rate_limited : bool
        Whether the last step was limited (the command then differs from the exact solution).
    orientation_error_rad : float
        Angle (rad) between ``orientation(q)`` and the last requested orientation.

    Notes
    -----
    See the module docstring for the gimbal-lock strategy.
    """

    def __init__(self, q0: np.ndarray | None = None, *, max_rate_rad_s: float = _TWO_PI) -> None:
        if not (isinstance(max_rate_rad_s, (int, float)) and math.isfinite(max_rate_rad_s)
                and max_rate_rad_s > 0):
            raise InputError(
                f"max_rate_rad_s = {max_rate_rad_s!r}; expected a positive number (rad/s)"
            )
        self.max_rate_rad_s = float(max_rate_rad_s)
        self.reset(q0)

    def reset(self, q0: np.ndarray | None = None) -> None:
        """Restart from joint angles ``q0`` (rad; zeros if omitted)."""
        q = np.zeros(3) if q0 is None else np.array(q0, dtype=float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            raise InputError(f"q0: expected 3 finite joint angles (rad), got {q0!r}")
        self.q = q
        self.rate_limited = False
        self.orientation_error_rad = 0.0

    def step(self, R_BI: np.ndarray, dt: float) -> np.ndarray:
        """Advance by ``dt`` (s) towards orientation ``R_BI``; return the new joint angles (rad).

        The returned array is a copy, shape (3,).
        """
        dt = time_step(dt)
        q_ex = joint_angles(R_BI, self.q)
        delta = q_ex - self.q
        lim = self.max_rate_rad_s * dt
        if float(np.abs(delta).max()) <= lim:
            self.q = q_ex
            self.rate_limited = False
            self.orientation_error_rad = 0.0
            return self.q.copy()
        # Too fast: withhold the split d = theta - s phi first (the combination the lock leaves
        # free), so psi and sigma = theta + s phi, which fix the orientation near the lock, stay
        # exact as long as they alone respect the limit.
        s = 1.0 if math.sin(q_ex[1]) >= 0.0 else -1.0
        d_sig = delta[0] + s * delta[2]
        d_split = delta[0] - s * delta[2]
        room = 2.0 * lim - abs(d_sig)
        if room >= 0.0:
            d_split = min(room, max(-room, d_split))
        else:
            d_sig = min(2.0 * lim, max(-2.0 * lim, d_sig))
            d_split = 0.0
        d_psi = min(lim, max(-lim, delta[1]))
        self.q = self.q + np.array([(d_sig + d_split) / 2.0, d_psi, s * (d_sig - d_split) / 2.0])
        self.rate_limited = True
        self.orientation_error_rad = orientation_error(orientation(self.q), R_BI)
        return self.q.copy()
