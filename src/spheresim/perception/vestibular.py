"""Vestibular model: semicircular canals (rotation) and otoliths (specific force), with thresholds.

The model is the one of Telban and Cardullo [1], chapter 3 ("Human motion perception"), used by
them to design and judge motion-cueing algorithms; its otolith part is Young and Meiry's [2].
Inputs and outputs are in the pilot's head axes; the pilot's head is fixed in the cockpit, so
these are the cockpit (inner-frame) axes of docs/conventions.md: x right (pitch axis), y down
(yaw axis), z forward (roll axis).

Semicircular canals (angular velocity -> perceived angular velocity), per axis::

    w_hat / w = (tau_L s + 1) tau_a tau_1 s^2 / ((tau_a s + 1) (tau_1 s + 1) (tau_2 s + 1))

- ``tau_1 = 5.73 s``: long time constant of the cupula-endolymph torsion pendulum (the
  exponential decay of the perceived rate after a step in rate) [1, ch. 3];
- ``tau_2 = 0.005 s``: its short time constant (makes the model proper; negligible below 30 Hz)
  [1, ch. 3];
- ``tau_a = 80 s``: adaptation (the slow reversal after a sustained rotation) [1, ch. 3];
- ``tau_L = 0.06 s``: the neural rate-sensitivity lead [1, ch. 3].

Between ``1 / tau_1`` and ``1 / tau_L`` (0.03-2.6 Hz, where aircraft manoeuvres live) the gain is
1: the pilot perceives the angular velocity itself. A sustained rate fades with time constant
``tau_1`` (a 150 deg/s spin is felt to stop after ~15 s).

Otoliths (specific force -> perceived specific force), per axis::

    f_hat / f = K (tau_a s + 1) / ((tau_L s + 1) (tau_s s + 1))

with ``K = 0.4``, ``tau_a = 13.2 s``, ``tau_L = 5.33 s``, ``tau_s = 0.66 s`` [1, ch. 3], which
is Young and Meiry's ``1.5 (s + 0.076) / ((s + 0.19) (s + 1.5))`` [2] written with time
constants. ``K`` is the afferent firing-rate gain at steady state; this module divides it
out (:attr:`OtolithParams.normalised`, default) so that a sustained specific force is perceived
at its own size (m/s^2) and the model is a lead-lag on it (gain 1 at DC, ``tau_a / tau_L`` = 2.5
above 0.25 Hz: the onset of a force is felt more strongly than its sustained part). The same
filter on all three axes (the otoliths sense the gravito-inertial force vector; they cannot
tell tilt from acceleration), so the *direction* of the perceived force is that of a linear
filter of the force vector; :func:`perceived_force_direction` applies the filter to the
force's direction (its unit vector) rather than to the vector itself, for the reason given
there.

Thresholds [1, ch. 3], on the perceived signals:

- rotation: 3.0 deg/s about the roll axis, 3.6 deg/s pitch, 2.6 deg/s yaw (Telban and Cardullo
  take these from Zaichik et al. for a pilot in a simulator; Heerspink et al. report 2-3 deg/s);
- specific force: 0.17 m/s^2 along surge and sway (body x, y: cockpit z, x), 0.28 m/s^2 heave
  (body z: cockpit y). At 1 g a 0.17 m/s^2 lateral change is a tilt of the felt vertical by
  ``atan(0.17 / 9.81)`` = 1.0 deg: :func:`direction_threshold_rad`.

Why this model: it is published with every parameter, is linear (so it runs as one state-space
simulation over a whole trace: the exact first-order-hold discretisation, run as a compiled
state-space recursion on all three axes),
and it is the model motion-cueing work (Telban and Cardullo's own optimal and nonlinear
algorithms; Reid and Nahon's evaluations) is judged by. The values were transcribed from [1]
and [2] as cited in the cueing literature; the report of NASA CR-2005-213747 itself was not at
hand to re-check the table layout. Merfeld's observer would add the brain's tilt/translation
resolution; it has more free parameters and is not needed to compare two cockpits driven from
the same aircraft.

References
----------
[1] R. J. Telban and F. M. Cardullo, "Motion Cueing Algorithm Development: Human-Centered
    Linear and Nonlinear Approaches", NASA CR-2005-213747, May 2005.
[2] L. R. Young and J. L. Meiry, "A revised dynamic otolith model", Aerospace Medicine 39,
    606-608, 1968.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from scipy import signal

from ..errors import InputError

__all__ = [
    "ROTATION_THRESHOLD_RAD_S",
    "SPECIFIC_FORCE_THRESHOLD_M_S2",
    "CanalParams",
    "OtolithParams",
    "canal_model",
    "direction_threshold_rad",
    "otolith_model",
    "perceived_force_direction",
    "perceived_rotation",
    "perceived_specific_force",
    "sampled_siso",
]

#: Rotation perception thresholds (rad/s) about the cockpit axes (x pitch, y yaw, z roll) [1].
ROTATION_THRESHOLD_RAD_S = np.radians([3.6, 2.6, 3.0])
ROTATION_THRESHOLD_RAD_S.setflags(write=False)
#: Specific-force thresholds (m/s^2) along the cockpit axes (x sway, y heave, z surge) [1].
SPECIFIC_FORCE_THRESHOLD_M_S2 = np.array([0.17, 0.28, 0.17])
SPECIFIC_FORCE_THRESHOLD_M_S2.setflags(write=False)


@dataclass(frozen=True)
class CanalParams:
    """Semicircular-canal time constants, s (Telban and Cardullo 2005, ch. 3).

    Attributes
    ----------
    tau_1_s : float
        Long time constant of the torsion pendulum (decay after a step in rate).
    tau_2_s : float
        Its short time constant.
    tau_a_s : float
        Adaptation time constant.
    tau_lead_s : float
        Neural lead.
    """

    tau_1_s: float = 5.73
    tau_2_s: float = 0.005
    tau_a_s: float = 80.0
    tau_lead_s: float = 0.06


@dataclass(frozen=True)
class OtolithParams:
    """Otolith lead-lag (Telban and Cardullo 2005, ch. 3; Young and Meiry 1968).

    Attributes
    ----------
    gain : float
        Steady-state gain ``K``, -.
    tau_a_s, tau_lead_s, tau_s_s : float
        Numerator and the two denominator time constants, s.
    normalised : bool
        Divide ``K`` out (steady-state gain 1: a sustained force is perceived at its size).
    """

    gain: float = 0.4
    tau_a_s: float = 13.2
    tau_lead_s: float = 5.33
    tau_s_s: float = 0.66
    normalised: bool = True


def canal_model(params: CanalParams = CanalParams()) -> signal.StateSpace:
    """The semicircular-canal transfer function of one axis as a state-space system (s-domain).

    Returns
    -------
    scipy.signal.StateSpace
        Input angular velocity (rad/s), output perceived angular velocity (rad/s).
    """
    p = params
    num = np.polymul([p.tau_lead_s, 1.0], [p.tau_a_s * p.tau_1_s, 0.0, 0.0])
    den = np.polymul(np.polymul([p.tau_a_s, 1.0], [p.tau_1_s, 1.0]), [p.tau_2_s, 1.0])
    return signal.TransferFunction(num, den).to_ss()


def otolith_model(params: OtolithParams = OtolithParams()) -> signal.StateSpace:
    """The otolith transfer function of one axis as a state-space system (s-domain).

    Returns
    -------
    scipy.signal.StateSpace
        Input specific force (m/s^2), output perceived specific force (m/s^2 if normalised,
        else afferent units of gain ``K``).
    """
    p = params
    k = 1.0 if p.normalised else p.gain
    num = [k * p.tau_a_s, k]
    den = np.polymul([p.tau_lead_s, 1.0], [p.tau_s_s, 1.0])
    return signal.TransferFunction(num, den).to_ss()


def direction_threshold_rad(*, gravity_m_s2: float = 9.80665) -> float:
    """Smallest perceptible tilt of the felt vertical at 1 g, rad: ``atan(0.17 / g)``.

    The lateral otolith threshold (0.17 m/s^2, the smaller of surge and sway) seen as a change
    of direction of a 1-g specific force.
    """
    return math.atan2(float(SPECIFIC_FORCE_THRESHOLD_M_S2[0]), gravity_m_s2)


def sampled_siso(model: Any, h: float):
    """``(Ad, Bd, Cd, Dd)`` of a SISO model sampled every ``h`` s with a first-order hold (the
    input linear between samples), as :func:`perceived_rotation` and
    :func:`perceived_force_direction` run it on a trace (the causal estimates of
    :mod:`~.running` and the LQ-optimal mode sample it the same way, so their pilot perceives
    as the metric's). A model without states is a gain."""
    A = np.atleast_2d(np.asarray(model.A, float))
    if A.size == 0:
        return (np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                np.atleast_2d(np.asarray(model.D, float)))
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, model.B, model.C, model.D), h, method="foh")
    return Ad, Bd, Cd, np.atleast_2d(Dd)


@nb.njit(cache=True)
def _state_space_run(A, b, c, d, u, x0):
    """``y_k = c x_k + d u_k``, ``x_{k+1} = A x_k + b u_k`` for each column of ``u`` (N, 3),
    from the states ``x0`` (n, 3); returns ``y`` (N, 3)."""
    n = A.shape[0]
    out = np.empty_like(u)
    x = x0.copy()
    xn = np.empty(n)
    for k in range(u.shape[0]):
        for a in range(u.shape[1]):
            uk = u[k, a]
            y = d * uk
            for i in range(n):
                y += c[i] * x[i, a]
            out[k, a] = y
            for i in range(n):
                v = b[i] * uk
                for j in range(n):
                    v += A[i, j] * x[j, a]
                xn[i] = v
            for i in range(n):
                x[i, a] = xn[i]
    return out


def _simulate(sys: signal.StateSpace, t_s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Response of ``sys`` to each column of ``u`` (N, 3) over ``t_s`` (N,), starting at the
    steady state of the first input (the pilot is adapted to the start of the flight)."""
    t = np.asarray(t_s, dtype=float)
    u = np.asarray(u, dtype=float)
    if t.ndim != 1 or u.shape != (len(t), 3):
        raise InputError(f"expected times (N,) and signals (N, 3), got {t.shape} and {u.shape}")
    if len(t) < 2 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(u)):
        raise InputError("expected at least 2 strictly increasing times and finite signals")
    dt = np.diff(t)
    # The filters need an even time base; a recorded trace with jitter is resampled onto one
    # (its mean step) and the response interpolated back.
    even = float(np.ptp(dt)) <= 1e-6 * float(np.mean(dt))
    tt = t - t[0] if even else np.linspace(0.0, t[-1] - t[0], len(t))
    uu = u if even else np.column_stack([np.interp(tt, t - t[0], u[:, k]) for k in range(3)])
    # The input is linear between samples (as lsim takes it): the first-order-hold
    # discretisation is exact for it. It runs as a state-space recursion, not as second-order
    # sections: the canals' double zero at s = 0 maps to z = 1, which a polynomial factorisation
    # finds only to ~sqrt(eps) (1 +- 2e-7 at 1 kHz), leaving the sections a DC gain of -2e-5
    # where the model has 0 (a false rotation of 2e-5 of any sustained rate); the recursion
    # keeps the discretised matrices and their exact steady state.
    Ad, Bd, Cd, Dd = sampled_siso(sys, float(tt[1] - tt[0]))
    # adapted to the first input: the steady state of each axis's first sample
    x0 = np.linalg.solve(np.eye(len(Ad)) - Ad, Bd[:, :1] * uu[0][None, :])
    out = _state_space_run(np.ascontiguousarray(Ad), np.ascontiguousarray(Bd[:, 0]),
                           np.ascontiguousarray(Cd[0]), float(Dd[0, 0]),
                           np.ascontiguousarray(uu), x0)
    if not even:
        out = np.column_stack([np.interp(t - t[0], tt, out[:, k]) for k in range(3)])
    return out


def perceived_rotation(t_s: np.ndarray, omega_I_rad_s: np.ndarray, *,
                       params: CanalParams = CanalParams()) -> np.ndarray:
    """Angular velocity the canals perceive, cockpit axes, rad/s, shape (N, 3).

    Parameters
    ----------
    t_s : (N,) array
        Sample times, s, strictly increasing.
    omega_I_rad_s : (N, 3) array
        Head angular velocity, cockpit axes, rad/s.
    """
    return _simulate(canal_model(params), t_s, omega_I_rad_s)


def perceived_specific_force(t_s: np.ndarray, f_I_m_s2: np.ndarray, *,
                             params: OtolithParams = OtolithParams()) -> np.ndarray:
    """Specific force the otoliths perceive, cockpit axes, shape (N, 3) (m/s^2, normalised).

    Parameters
    ----------
    t_s : (N,) array
        Sample times, s, strictly increasing.
    f_I_m_s2 : (N, 3) array
        Specific force at the head, cockpit axes, m/s^2 (upright at rest ``(0, -g, 0)``).
    """
    return _simulate(otolith_model(params), t_s, f_I_m_s2)


def perceived_force_direction(t_s: np.ndarray, f_I_m_s2: np.ndarray, *,
                              params: OtolithParams = OtolithParams()) -> np.ndarray:
    """Perceived specific force whose *direction* is the otolith filter of the force's direction
    and whose *size* is that of the filtered force, cockpit axes, (N, 3), m/s^2.

    The direction is ``O(u)`` normalised, ``u = f / |f|``, ``O`` the otolith lead-lag
    (:func:`otolith_model`); the size is ``|O(f)|`` (the filtered force itself). Why not the
    direction of ``O(f)``: the model is linear and was fitted to small forces about 1 g [2];
    its lead (gain 2.5 above 0.25 Hz) applied to the whole vector turns a fast change of the
    force's *size* along a fixed direction into a change of perceived *direction*. A pull-out
    from 8.5 g to 1 g in a second (the library's loop) then gives a perceived force pointing
    178 deg from the felt one, up instead of down, a sensation no pilot reports; on the
    cue-quality benchmark such instants (under 5 % of the samples) made 70-98 % of a still
    cockpit's direction error on the loop, the turns, the barrel roll and the aerobatic
    flight, so the metric would judge the model's artefact, not the cueing. Filtering the
    direction keeps the otoliths' lead on a change of direction (a tilt's onset is felt at
    once) and leaves the size's onset to the size, which the metric uses only as a weight.
    At a force below ``1e-9`` m/s^2 (free fall) the direction is held at its last value.

    Parameters
    ----------
    t_s : (N,) array
        Sample times, s, strictly increasing.
    f_I_m_s2 : (N, 3) array
        Specific force at the head, cockpit axes, m/s^2.
    """
    f = np.asarray(f_I_m_s2, dtype=float)
    if f.ndim != 2 or f.shape[1:] != (3,):
        raise InputError(f"expected a specific force of shape (N, 3), got {f.shape}")
    n = np.linalg.norm(f, axis=1)
    u = np.zeros_like(f)
    last = np.array([0.0, -1.0, 0.0])  # upright until a force is seen
    for k in range(len(f)):  # hold the last direction through free fall (rare, short)
        if n[k] > 1e-9:
            last = f[k] / n[k]
        u[k] = last
    d = perceived_specific_force(t_s, u, params=params)  # linear: the scale of u is immaterial
    size = np.linalg.norm(perceived_specific_force(t_s, f, params=params), axis=1)
    nd = np.linalg.norm(d, axis=1)
    return d / np.maximum(nd, 1e-12)[:, None] * size[:, None]
