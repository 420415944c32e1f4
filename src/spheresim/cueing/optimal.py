"""LQ-optimal cueing (``--cueing optimal``): the "optimal" washout of Sivan, Ish-Shalom and Huang
(1982) and Telban and Cardullo (2005) on the linearised cockpit of the cue-quality bound.

The problem (per tilt axis, solved once per parameter set and sample period, cached)
    The same linearised cockpit as :mod:`spheresim.bench.cue_bound`: the felt-force direction
    ``u_s`` in cockpit axes, as tilt coordinates about upright ``(x1, x2)`` (azimuthal
    equidistant: their size is the exact angle from the seat), moves as ``x2' = omega_x`` and
    ``x1' = -omega_z`` (pitching and rolling tilt the felt force; the yaw about the felt
    vertical only turns the tilt, is free and is given 1:1, as in the perceptual mode). So the
    two tilt axes decouple into the same single-input problem (the roll axis with its sign
    flipped, ``x~ = -x1``), control ``u`` = the cockpit's rate about that axis. Its state::

        X = (z_c (3), z_o (2), i, x, a, w)

    - ``z_c``: the semicircular-canal model of :mod:`spheresim.perception.vestibular` driven by
      the rotation error ``u - w`` (the model is linear: the difference of the two pilots'
      perceived rates is the canal of the difference); its output ``e_w = C z_c + D (u - w)``.
    - ``z_o``: the (normalised) otolith model driven by the tilt error ``x - a``; output
      ``e_f``, the perceived felt-force direction error.
    - ``i``: the integral of the tilt error (a sustained force is followed without a lasting
      offset, whatever the noise model predicts of it).
    - ``x``: the cockpit's tilt, ``x' = u``.
    - ``a``, ``w``: the aircraft's force-direction tilt (from its own seat) and rate about the
      axis, each first-order Gauss-Markov (white noise through ``1 / (tau s + 1)``,
      ``sf_correlation_time_s`` and ``rate_correlation_time_s``): the aircraft's motion as
      filtered white noise, the causal prediction that what the aircraft does now fades over
      ``tau``: the force returns to the seat, the rate to zero.

    Cost per sample, ``h [(e_w / s_w)^2 + k (e_f / s_f)^2 + k (i / s_i)^2 + (u / s_u)^2 +
    (x / s_x)^2]``, the scales ``s`` the parameters ``rotation_error_scale_deg_s``,
    ``sf_direction_error_scale_deg``, ``tilt_error_integral_scale_deg_seconds``,
    ``cockpit_rate_scale_deg_s`` (effort) and ``tilt_scale_deg`` (the cockpit's tilt from
    upright; the rings turn without end, so the only reach to keep is away from the lock, which
    the limiter below handles). The vestibular models are sampled as the metric samples them
    (first-order hold, :mod:`spheresim.perception.vestibular`; the cockpit's rate ``u`` held
    over each sample period ``h``, its tilt integrating it exactly, the Gauss-Markov processes
    sampled exactly) and the discrete Riccati equation (``scipy.linalg.solve_discrete_are``,
    with the cross term of the canal's feed-through) gives ``u = -K X``.

The weight ``k`` (gain scheduling)
    The metric weighs the direction by the perceived force's size in g (near zero g the
    direction matters little) and divides each channel by a still cockpit's error on the same
    flight. ``k`` is both: the perceived size (clipped to 1) times ``(R0 / S0) (s_f / s_w)^2``,
    ``R0`` and ``S0`` the running mean squared errors a still cockpit would have had so far (the
    aircraft pilot's perceived rotation beyond the thresholds; the perceived force's angle from
    the seat beyond its threshold, weighted as the metric), starting from ``s_w^2`` and
    ``s_f^2`` worth ``normalisation_prior_s`` of flight, ``s_w^2`` also a floor of ``R0``
    (:class:`spheresim.perception.running.StillCockpitError`). The LQ cost is then the sum of
    the two channels' squared ratios. The gain is designed on a grid of ``k``
    (:data:`WEIGHT_GRID`) and interpolated in ``log k``.

What it is not
    The metric's dead zones (the perception thresholds) are not quadratic and are left out (a
    rotation's return below the threshold is free in the metric, not here), and there is no
    foresight beyond the Gauss-Markov prediction. By certainty equivalence the noises'
    intensities do not change ``K`` (only their correlation times do). docs/fly.md has the
    measurements: a tie with the perceptual mode on the mean ratio, far from the bound.

The block (:class:`OptimalCueing`)
    All of ``X`` is known: ``x`` from the cockpit's orientation, ``a`` from the aircraft's
    specific force, ``w`` its rate, ``z_c``, ``z_o`` and ``i`` the block's own filters run on
    the rates and tilts actually given. The commanded angular velocity is the rotation about
    the felt vertical ``(omega_a . u_s) u_s`` (1:1) plus the part of ``(u_x, 0, u_z)``
    perpendicular to ``u_s``; it goes through the perceptual mode's lock-aware, rate- and
    acceleration-limited joint-rate solve (:func:`~spheresim.cueing.perceptual.limited_joint_rates`)
    and the filters are advanced with the rates the rings were given.

Parameters: ``[optimal]`` in ``defaults.toml``. Hazards as the perceptual mode's: the rotation
about the vertical is unbounded by design; rates and accelerations are bounded here by the
machine's limits and again by the shaper and the supervisor. With the default correlation
time a sustained acceleration is cued slowly (a 0.3 g surge 14 deg off after 20 s): the mode is
experimental, not for flight training.

References
----------
R. Sivan, J. Ish-Shalom and J.-K. Huang, "An optimal control approach to the design of moving
flight simulators", IEEE Trans. Systems, Man, and Cybernetics 12(6), 818-827, 1982.
R. J. Telban and F. M. Cardullo, "Motion Cueing Algorithm Development: Human-Centered Linear
and Nonlinear Approaches", NASA CR-2005-213747, 2005 (ch. 4, the optimal algorithm).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

from ..blocks import readonly_array, time_step
from ..model.inverse_kinematics import joint_angles
from ..model.kinematics import orientation, velocity_jacobians
from ..perception.running import StillCockpitError
from ..perception.vestibular import (
    canal_model,
    otolith_model,
    sampled_siso,
)
from .attitude import (
    CueTarget,
    P,
    felt_force_start_orientation,
    felt_gravity_direction_I,
    specific_force_or_unaccelerated_I,
)
from .params import CueingParams, OptimalParams, mode_params
from .perceptual import limited_joint_rates

__all__ = ["AxisDesign", "OptimalCueing", "axis_design", "design_period", "gain_schedule",
           "tilt_coordinates"]

#: Index of the state's parts (module docstring).
N_CANAL, N_OTOLITH = 3, 2
II = N_CANAL + N_OTOLITH  # the integral of the tilt error
IX = II + 1  # x, the cockpit's tilt
IA, IW = IX + 1, IX + 2  # a, w: the aircraft's tilt and rate
N_STATE = IX + 3
#: Grid of the force term's weight (relative to its scale's) on which the gain is designed,
#: interpolated in its logarithm; beyond it the nearest end. Its low end: at zero the tilt
#: would be in no cost term but the small tilt one and the cockpit would drift away.
WEIGHT_GRID = np.geomspace(1e-3, 1e3, 16)


@dataclass(frozen=True)
class AxisDesign:
    """The discrete LQ problem of one tilt axis and its solution (module docstring).

    Attributes
    ----------
    Ad, Bd : (9, 9), (9, 1) arrays
        The transition and input over one sample period (module docstring; 9 states with
        the integral of the tilt error, 8 without).
    Qn : (9, 9) array
        Covariance of the process noise over one period: the white noises into ``a`` and
        ``w``, each of stationary variance 1 (the scale is immaterial to ``K``).
    Q, R, N : arrays
        Cost per sample ``X'QX + 2 X'N u + u'R u``.
    P : (9, 9) array
        Solution of the discrete algebraic Riccati equation.
    K : (1, 9) array
        The gain, ``u = -K X``.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Qn: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    P: np.ndarray
    K: np.ndarray


def _discrete(par: OptimalParams, h: float, canal: Any, otolith: Any):
    """The augmented discrete system ``X+ = A X + B u + noise`` of one tilt axis and its cost
    outputs ``y = C X + D u`` (rotation error, direction error, rate, tilt), for a decision
    made at sample ``k`` with ``X = (z_c, z_o, x_{k-1}, a_k, w_k)``: the rate ``u_k`` is the
    cockpit's over ``(t_{k-1}, t_k]``, so ``x_k = x_{k-1} + h u_k``, and the pilots perceive
    ``u_k - w_k`` and ``x_k - a_k`` at ``t_k``."""
    Ac, Bc, Cc, Dc = sampled_siso(canal, h)
    Ao, Bo, Co, Do = sampled_siso(otolith, h)
    nc, no = Ac.shape[0], Ao.shape[0]
    ii = nc + no
    ix = ii + 1
    ia, iw, n = ix + 1, ix + 2, ix + 3
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:nc, :nc] = Ac
    A[:nc, iw] = -Bc[:, 0]
    B[:nc, 0] = Bc[:, 0]
    A[nc:ii, nc:ii] = Ao
    A[nc:ii, ix] = Bo[:, 0]
    A[nc:ii, ia] = -Bo[:, 0]
    B[nc:ii, 0] = h * Bo[:, 0]
    # The integral of the tilt error, sum of h (x_k - a_k): a sustained force is followed
    # without a lasting offset, whatever the Gauss-Markov model predicts of it.
    A[ii, ii], A[ii, ix], A[ii, ia] = 1.0, h, -h
    B[ii, 0] = h * h
    A[ix, ix] = 1.0
    B[ix, 0] = h
    # The aircraft's tilt and rate: first-order Gauss-Markov, sampled exactly; noise of unit
    # stationary variance (the scale is immaterial to the gain).
    pa = math.exp(-h / par.sf_correlation_time_s)
    pw = math.exp(-h / par.rate_correlation_time_s)
    A[ia, ia], A[iw, iw] = pa, pw
    Qn = np.zeros((n, n))
    Qn[ia, ia], Qn[iw, iw] = 1.0 - pa * pa, 1.0 - pw * pw
    C = np.zeros((5, n))
    D = np.zeros((5, 1))
    C[0, :nc] = Cc[0]
    C[0, iw] = -Dc[0, 0]
    D[0, 0] = Dc[0, 0]
    C[1, nc:ii] = Co[0]
    C[1, ix] = Do[0, 0]
    C[1, ia] = -Do[0, 0]
    D[1, 0] = h * Do[0, 0]
    D[2, 0] = 1.0
    C[3, ix] = 1.0
    D[3, 0] = h
    C[4, ii] = 1.0
    return A, B, Qn, C, D


def axis_design(par: OptimalParams, dt_s: float, sf_weight: float, *,
                canal: Any = None, otolith: Any = None, integral: bool = True) -> AxisDesign:
    """Design the LQ gain of one tilt axis (module docstring).

    Parameters
    ----------
    par : OptimalParams
        Scales and correlation times.
    dt_s : float
        Sample period, s.
    sf_weight : float
        Weight ``k_g`` of the force-direction term (> 0; 1 at 1 g and above).
    canal, otolith : scipy.signal.StateSpace, optional, keyword-only
        Continuous single-input single-output models (default: those of
        :mod:`spheresim.perception.vestibular`); the tests pass simpler ones.
    integral : bool, keyword-only
        With the integral of the tilt error (the block's design); without it the state and
        its cost term are left out (the classic form, and the tests' scalar case).

    Returns
    -------
    AxisDesign
    """
    canal = canal_model() if canal is None else canal
    otolith = otolith_model() if otolith is None else otolith
    h = float(dt_s)
    Ad, Bd, Qn, C, D = _discrete(par, h, canal, otolith)
    keep_rows = [0, 1, 2, 3, 4]
    if not integral:
        ii = np.atleast_2d(np.asarray(canal.A)).shape[0] + \
            np.atleast_2d(np.asarray(otolith.A)).shape[0]
        keep = [i for i in range(len(Ad)) if i != ii]
        Ad, Bd, Qn = Ad[np.ix_(keep, keep)], Bd[keep], Qn[np.ix_(keep, keep)]
        C, D, keep_rows = C[:4][:, keep], D[:4], [0, 1, 2, 3]
    scales = np.array([math.radians(par.rotation_error_scale_deg_s),
                       math.radians(par.sf_direction_error_scale_deg),
                       math.radians(par.cockpit_rate_scale_deg_s),
                       math.radians(par.tilt_scale_deg),
                       math.radians(par.tilt_error_integral_scale_deg_seconds)])
    W = np.diag((np.array([1.0, float(sf_weight), 1.0, 1.0, float(sf_weight)])
                 / scales ** 2)[keep_rows])
    Q = h * C.T @ W @ C
    R = h * D.T @ W @ D
    N = h * C.T @ W @ D
    Pr = linalg.solve_discrete_are(Ad, Bd, Q, R, s=N)
    K = np.linalg.solve(R + Bd.T @ Pr @ Bd, Bd.T @ Pr @ Ad + N.T)
    return AxisDesign(Ad, Bd, Qn, Q, R, N, Pr, K)


def design_period(dt_s: float) -> float:
    """The sample period the gains are designed for: ``dt_s`` on a logarithmic grid of 4 %
    steps (``10^(k/60)`` s), so that a live source's jitter needs a few designs, not one per
    sample (each costs about 0.5 s on this shared 2-core machine, :func:`gain_schedule`);
    within 2 % of ``dt_s``."""
    return 10.0 ** (round(60.0 * math.log10(float(dt_s))) / 60.0)


@functools.lru_cache(maxsize=32)
def gain_schedule(par: OptimalParams, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The gains on :data:`WEIGHT_GRID` (``(len(grid), 9)``) and the transition ``(Ad, Bd)``
    for the sample period ``dt_s`` (cached: one design per parameter set and period)."""
    Ks = np.empty((len(WEIGHT_GRID), N_STATE))
    d = None
    for i, wg in enumerate(WEIGHT_GRID):
        d = axis_design(par, dt_s, float(wg))
        Ks[i] = d.K[0]
    assert d is not None
    return Ks, d.Ad, d.Bd


def tilt_coordinates(u: np.ndarray) -> np.ndarray:
    """Tilt coordinates ``(x1, x2)`` of a unit direction ``u`` (cockpit axes) about upright
    ``(0, -1, 0)``: azimuthal equidistant (their norm is the angle from upright, rad), as in
    :mod:`spheresim.bench.cue_bound`."""
    lateral = math.hypot(u[0], u[2])
    theta = math.atan2(lateral, -u[1])
    k = theta / lateral if lateral > 1e-12 else 1.0
    return np.array([u[0] * k, u[2] * k])


class OptimalCueing:
    """LQ-optimal cueing (module docstring).

    Parameters
    ----------
    params : CueingParams or OptimalParams, optional
        Only the ``optimal`` table is used; defaults if omitted.
    limits : AxisLimits, optional, keyword-only
        The machine's joint rate and acceleration limits; None: unlimited.
    """

    mode = "optimal"

    def __init__(self, params: CueingParams | OptimalParams | None = None, *,
                 limits: Any = None) -> None:
        self.params = mode_params(params, OptimalParams, "optimal")
        self._rate = None if limits is None else np.asarray(limits.rate_rad_s, float)
        self._acc = None if limits is None else np.asarray(limits.accel_rad_s2, float)
        self._q = np.zeros(3)
        self._qd = np.zeros(3)
        self._z = np.zeros((2, IX))  # filter states of the pitch (x) and roll (z) axes
        self._R = np.eye(3)
        self._omega = np.zeros(3)
        self._pending: np.ndarray | None = None
        self._reset = False

    @property
    def q(self) -> np.ndarray | None:
        """The block's joint angles, rad (None before :meth:`reset`)."""
        return self._q.copy() if self._reset else None

    @property
    def qd(self) -> np.ndarray:
        """The block's joint rates, rad/s."""
        return self._qd.copy()

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state."""
        return self._reset

    def _sf_I(self, sample: Any) -> np.ndarray:
        return specific_force_or_unaccelerated_I(sample, gravity_m_s2=self.params.gravity_m_s2)

    def _axes_state(self, u_s: np.ndarray, f_I: np.ndarray, w_a: np.ndarray) -> np.ndarray:
        """``X`` of both axes, (2, 8): pitch (about x, tilt x2) and roll (about z, tilt -x1)."""
        x = tilt_coordinates(u_s)
        n = float(np.linalg.norm(f_I))
        a = tilt_coordinates(f_I / n) if n > 1e-9 else x.copy()  # free fall: no direction
        X = np.empty((2, N_STATE))
        X[:, :IX] = self._z
        X[0, IX:] = (x[1], a[1], w_a[0])
        X[1, IX:] = (-x[0], -a[0], w_a[2])
        return X

    def reset(self, sample: Any) -> CueTarget:
        """Start on ``sample`` (at rest, the felt force along the aircraft's, both pilots
        adapted: the filters at the steady state of the first sample); returns its target."""
        f = self._sf_I(sample)
        T = felt_force_start_orientation(sample, f)
        self._q = joint_angles(T)
        self._qd = np.zeros(3)
        self._R = orientation(self._q)
        self._omega = np.zeros(3)
        w_a = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        # Adapted start: the filters at the steady state of the first sample's errors, set on
        # the first step, when the sample period (the filters' discretisation) is known.
        self._pending = self._axes_state(felt_gravity_direction_I(self._R), f, w_a)
        self._still = StillCockpitError.from_params(self.params)
        self._z[:] = 0.0
        self._reset = True
        return self._target(sample, f, limited=False)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        dt = time_step(dt)
        if not self._reset:
            return self.reset(sample)
        par = self.params
        h = design_period(dt)
        Ks, Ad, Bd = gain_schedule(par, h)
        if self._pending is not None:  # adapted start (reset): X = A X + B 0 in the filters
            X0 = self._pending
            M = np.eye(II) - Ad[:II, :II]  # the filters (the integral starts at zero)
            for i in range(2):
                self._z[i, :II] = np.linalg.solve(M, Ad[:II, IX:] @ X0[i, IX:])
                self._z[i, II] = 0.0
            self._pending = None
        f = self._sf_I(sample)
        w_a = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        u_s = felt_gravity_direction_I(self._R)
        X = self._axes_state(u_s, f, w_a)
        ratio = self._still.update(h, w_a, f) * (par.sf_direction_error_scale_deg
                                                 / par.rotation_error_scale_deg_s) ** 2
        kg = self._still.weight  # the metric's weight: the perceived force's size, in g
        weight = math.log(max(kg * ratio, 1e-300))
        lg = np.log(WEIGHT_GRID)
        K = np.array([np.interp(weight, lg, Ks[:, j]) for j in range(N_STATE)])
        u = -(X @ K)  # (pitch rate about x, roll rate about z)
        v = np.array([u[0], 0.0, u[1]])
        omega = (w_a @ u_s) * u_s + v - (v @ u_s) * u_s
        qd, limited = limited_joint_rates(self._q, omega, self._qd, dt, rate_rad_s=self._rate,
                                          accel_rad_s2=self._acc)
        self._q = self._q + qd * dt
        self._qd = qd
        self._R = orientation(self._q)
        self._omega = velocity_jacobians(self._q)[2] @ qd
        # The filters advance with the rates the rings were given.
        given = (self._omega[0], self._omega[2])
        for i in range(2):
            self._z[i] = (Ad @ X[i] + Bd[:, 0] * given[i])[:IX]
        return self._target(sample, f, limited=limited)

    def _target(self, sample: Any, f_I: np.ndarray, *, limited: bool) -> CueTarget:
        sf_dir = None
        if getattr(sample, "specific_force_body_m_s2", None) is not None:
            n = float(np.linalg.norm(f_I))
            sf_dir = readonly_array(f_I / n if n >= 1e-9 else np.full(3, np.nan))
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=readonly_array(self._R),
            omega_I_rad_s=readonly_array(self._omega),
            yaw_washout_rad=0.0,
            felt_gravity_I=readonly_array(felt_gravity_direction_I(self._R)),
            aircraft_sf_direction_I=sf_dir,
            tilt_rate_limited=bool(limited),
            mode=self.mode,
        )
