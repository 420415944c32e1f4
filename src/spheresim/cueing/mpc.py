"""Model-predictive motion cueing: each sample, a QP chooses the rings' accelerations over a
horizon that minimise what the pilot would perceive wrongly, within the machine's limits.

Prediction (causal, ``mpc``)
    The aircraft's body rates ``omega_a`` and (low-passed, order 1) specific force ``f_a`` are
    held at the current sample's over the horizon, in body (= cockpit) axes: a steady manoeuvre
    (a turn, a loop's pull, a roll) continues as it is. (The rates can instead decay with
    ``rate_prediction_time_constant_s``; held, the default, did best on the benchmark.) The
    horizon is a first step as long as the sample interval, then ``horizon_steps`` steps of
    ``step_s`` (:func:`_horizon`; the maps are cached per sample interval): only the first
    step's acceleration is applied before the next solve, so a first step as coarse as the
    others made the cockpit reach a rate asked for now one coarse step later, at every sample,
    a lag of ``step_s`` (a 1.5-Hz oscillation of turbulence was followed with 85 % error; 3 %
    now). The decision variables are the joint accelerations ``a_k`` (rad/s², held over each
    step, ``3 N`` of them); the joint rates and angles follow exactly from the block's own state
    ``(q, qd)``.

Prediction with the flight known (``mpc-preview``)
    Given the whole flight first (:meth:`MpcCueing.know_flight`; ``fly``, the batch and the
    real-time loop's front half do so through :func:`spheresim.cueing.give_flight`), each
    horizon step takes the aircraft's own motion over it: its mean body rate over the step and
    its mean specific force over the step widened by ``preview_force_smoothing_s`` on either
    side (:class:`_FlightAhead`), each step's force weighted by its own size. The cockpit can
    then start a tilt before the force turns, and give a rotation's onset knowing when it
    stops: what the whole-flight bound (``spheresim.bench.cue_bound``) does and a causal
    cueing cannot. For recordings and scripted maneuvers replayed (shows, debriefs), offline
    or played back on the machine; a live simulator does not send its future, so ``spheresim
    run`` refuses it from one (``cueing.NEEDS_FLIGHT``). Everything else (cost, limits, solver,
    the running normalisation) is the ``mpc`` mode's; ``rate_prediction_time_constant_s`` does
    not apply (the rates are the flight's).

Cost, summed over the steps of the horizon (each term ``(error / scale)^2``, the scales in
``[mpc]``)
    - perceived angular velocity: the semicircular-canal model of
      :mod:`spheresim.perception.vestibular` (Telban and Cardullo), discretised with a
      zero-order hold at ``step_s``, run on the difference ``omega_c - omega_a`` of the
      cockpit's and the aircraft's angular velocity (cockpit axes; the model is linear, so this
      is the difference of the two pilots' perceived rates). Its state is the block's own,
      advanced each sample with the rates actually given, so the prediction starts from what the
      pilot has felt so far (the canals' washout: a sustained rate the pilot no longer feels
      costs little to withhold). As in the metric, what counts is the part of each axis' error
      beyond its perception threshold (a dead zone, made quadratic with slack variables
      ``s >= |y| - threshold``, ``s`` in the cost), plus the whole error weighted by
      ``rotation_quadratic_weight`` (small: it keeps sub-threshold motion from being free);
    - felt-force direction: the cockpit's felt gravity ``u_s = -R_BI^T e_y``, linearised about
      the predicted orientation (``u_s ~ u_nom + u_nom x (S_I(q_nom) dq)``), against the
      aircraft's specific-force direction, weighted by ``min(1, |f_a| / g)`` as the metric does
      (near 0 g the direction hardly matters). Rotation about the felt vertical does not change
      ``u_s``, so it is free here and the canal term makes it the aircraft's, 1:1 and without
      end. The otolith filter is not modelled (optional in the issue): on the force term, with
      its own error state, it gave no gain for ``mpc`` nor ``mpc-preview`` (docs/fly.md);
    - joint accelerations (``joint_accel_scale_rad_s2``): smoothness, and a unique solution at
      the gimbal lock.

    The metric divides each channel by a still cockpit's error on the same flight, so the worth
    of a degree of tilt against a degree per second of rotation differs from flight to flight.
    The force term's weight is multiplied, each sample, by ``sf_direction_ratio_weight`` times
    the ratio of a still cockpit's mean squared errors so far, rotation over force direction,
    in units of the two scales (:class:`spheresim.perception.running.StillCockpitError`, with
    the scales as a prior worth ``normalisation_prior_s``): the cost is then that weight's
    mix of the two channels' squared ratios. Where standing still has the force right (a light
    aircraft's steep turns: 1.8 deg) the force weighs more; where it has it wrong anyway (a
    roll: 70 deg) the rotation does.

Linearisation and limits
    The cockpit angular velocity is ``omega = S_I(q) qd`` (the inner ring's velocity Jacobian,
    :func:`spheresim.model.kinematics.velocity_jacobians`), linearised about the nominal
    trajectory: the previous sample's solution, shifted by the sample interval, rolled out from
    the current state (a real-time iteration of sequential quadratic programming, one QP per
    sample). The constraints are the machine's limits (``limits``, an
    :class:`~spheresim.control.shaping.AxisLimits`): ``|a_k| <= accel`` and
    ``|qd_k| <= rate`` at every step, in joint space, so the lock is handled as in the perceptual
    mode (a direction the rings cannot give near ``cos psi = 0`` is given up as a whole, in
    cockpit axes). The first acceleration is applied over the sample interval and the joint
    rates are clipped to the same limits afterwards (whatever the solver returned: a person sits
    in the machine), the joint angles integrated exactly for the constant acceleration.

Solver
    OSQP (``osqp``): the problem's sparsity pattern (a dense upper-triangular Hessian in the
    accelerations, diagonal in the slacks; constraint rows for the accelerations, the rates and
    the dead zone) is fixed at construction; each sample updates the matrices' values, the
    linear term and the bounds in place (``OSQP.update``) and warm-starts from the shifted
    previous solution; the iterations are bounded (``solver_max_iter``). A solve that ends
    without a finite solution falls back to the nominal accelerations (clipped to the limits)
    and is counted in :attr:`MpcCueing.fallbacks`. The wall time of each step (building and
    solving) is kept in :attr:`MpcCueing.solve_times_s` (the last 65536 steps).

Hazards: as the perceptual mode's: the rotation about the vertical is unbounded by design; rates
and accelerations are bounded here by the machine's limits (and again by the shaper and the
supervisor). Without ``limits`` (a caller that has no machine) the QP is unconstrained and only
the downstream shaper limits the motion.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import numba as nb
import numpy as np
import osqp
from scipy import sparse
from scipy.signal import cont2discrete

from ..blocks import readonly_array, time_step
from ..errors import InputError
from ..model.inverse_kinematics import joint_angles
from ..model.kinematics import (
    inner_jacobian_into,
    orientation,
    orientation_into,
    velocity_jacobians,
)
from ..perception.running import StillCockpitError
from ..perception.vestibular import ROTATION_THRESHOLD_RAD_S, canal_model
from ..sources.base import FlightTrace
from .attitude import (
    CueTarget,
    P,
    felt_force_start_orientation,
    felt_gravity_direction_I,
    sf_direction_or_none,
    specific_force_or_unaccelerated_I,
)
from .params import CueingParams, MpcParams, mode_params

__all__ = ["MpcCueing", "felt_gravity_directions"]

#: Steps whose solve time is kept (a ring buffer: a long live flight allocates nothing more).
_TIMES_KEPT = 65536
_GOOD = {osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
         osqp.SolverStatus.OSQP_MAX_ITER_REACHED, osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED}


class _Horizon(NamedTuple):
    """The horizon's linear maps for one set of step lengths (:func:`_horizon`)."""

    obs: np.ndarray         # (N, nx): canal state now -> canal output at the end of step k
    Hc: np.ndarray          # (N, N): rate difference over step j -> canal output, end of k
    L: np.ndarray           # (N, N): accelerations -> joint-rate change at the end of step k
    M: np.ndarray           # (N, N): accelerations -> joint-angle change at the end of step k
    t_end_s: np.ndarray     # (N,): end of each step from now, s
    rate_decay: np.ndarray  # (N,): the aircraft's predicted rate over step k, per unit now
    L3: np.ndarray          # (3N, 3N): kron(L, I3), the rate rows of the constraint matrix


def _interval_key(dt_s: float) -> float:
    """A sample interval rounded to 0.1 ms (at least 0.1 ms), s: the key of the cached maps
    and filters, which a jittered source's intervals would otherwise fill one per sample."""
    return max(round(dt_s, 4), 1e-4)


def _horizon(canal: tuple, steps_s: np.ndarray, rate_tau_s: float) -> _Horizon:
    """The maps of a horizon of steps ``steps_s`` (s): the canal model (``(A, B, C, D)``, one
    axis) discretised with a zero-order hold per step, ``x_{k+1} = Ad_k x_k + Bd_k e_k``,
    ``y_k = C x_{k+1} + D e_k``; the accelerations ``a_j`` held over step ``j`` give
    ``qd_k = qd_0 + sum_j h_j a_j`` and ``q_k = q_0 + t_k qd_0 + sum_j h_j (t_k - t_j + h_j / 2)
    a_j`` (``t_k`` the end of step ``k``, ``j <= k``)."""
    steps = np.asarray(steps_s, dtype=float)
    N = len(steps)
    disc = {h: cont2discrete(canal, h, method="zoh") for h in set(steps.tolist())}
    Ad = [disc[h][0] for h in steps.tolist()]
    Bd = [disc[h][1][:, 0] for h in steps.tolist()]
    c, d = canal[2][0], float(canal[3][0, 0])
    obs = np.empty((N, len(c)))
    Phi = np.eye(len(c))
    for k in range(N):
        Phi = Ad[k] @ Phi
        obs[k] = c @ Phi
    Hc = np.zeros((N, N))
    for j in range(N):
        v = Bd[j]
        for k in range(j, N):
            if k > j:
                v = Ad[k] @ v
            Hc[k, j] = c @ v + (d if k == j else 0.0)
    t_end = np.cumsum(steps)
    low = np.tril(np.ones((N, N)))
    L = steps[None, :] * low
    M = steps[None, :] * (t_end[:, None] - t_end[None, :] + 0.5 * steps[None, :]) * low
    return _Horizon(obs, Hc, L, M, t_end, np.exp(-t_end / rate_tau_s), np.kron(L, np.eye(3)))


def felt_gravity_directions(q: np.ndarray) -> np.ndarray:
    """Felt-gravity direction ``-R_BI(q)^T e_y`` (cockpit axes) of joint angles ``q`` (rad),
    shape (..., 3) -> (..., 3): the second row of ``Rx(theta) Ry(psi) Rz(phi)``, negated, in
    closed form (``orientation`` takes one configuration at a time)."""
    q = np.asarray(q, dtype=float)
    st, ct = np.sin(q[..., 0]), np.cos(q[..., 0])
    sp, cp = np.sin(q[..., 1]), np.cos(q[..., 1])
    sf, cf = np.sin(q[..., 2]), np.cos(q[..., 2])
    return -np.stack([st * sp * cf + ct * sf, ct * cf - st * sp * sf, -st * cp], axis=-1)


def _jacobian_rate_derivative(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """``d(S_I(q) qd) / dq`` at ``qd`` held, shape (N, 3, 3) for ``q``, ``qd`` (N, 3).

    ``S_I qd = (cphi cpsi qd0 + sphi qd1, -sphi cpsi qd0 + cphi qd1, spsi qd0 + qd2)``: no theta
    dependence; the psi and phi columns by hand.
    """
    sp, cp = np.sin(q[:, 1]), np.cos(q[:, 1])
    sf, cf = np.sin(q[:, 2]), np.cos(q[:, 2])
    v0, v1 = qd[:, 0], qd[:, 1]
    T = np.zeros((len(q), 3, 3))
    T[:, 0, 1], T[:, 1, 1], T[:, 2, 1] = -cf * sp * v0, sf * sp * v0, cp * v0
    T[:, 0, 2], T[:, 1, 2] = -sf * cp * v0 + cf * v1, -cf * cp * v0 - sf * v1
    return T


def _skew(u: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors ``u`` (N, 3) -> (N, 3, 3)."""
    K = np.zeros((len(u), 3, 3))
    K[:, 0, 1], K[:, 0, 2] = -u[:, 2], u[:, 1]
    K[:, 1, 0], K[:, 1, 2] = u[:, 2], -u[:, 0]
    K[:, 2, 0], K[:, 2, 1] = -u[:, 1], u[:, 0]
    return K


@nb.njit(cache=True)
def _qp_terms(q, qd, a_nom, w_a, u_a, inv_w2, inv_f2, inv_a2, xe, obs, Hc, L, M, steps_h):
    """The quadratic model (``w_a``, ``u_a``: the aircraft's predicted rate and force direction
    at each step, (N, 3); ``inv_f2``: the force term's weight per step, (N,)) in the
    accelerations ``a`` ((N, 3) flattened, rad/s^2), linearised
    about the nominal ``a_nom`` (module docstring): its Hessian ``H`` (n, n) and linear term
    ``g`` (n,), and the canal output ``y = y0 + G_y a`` (rad/s, (n,) and (n, n)) and its value
    ``y_nom`` at ``a_nom``.

    Compiled: written as loops over the horizon, it costs ~1/10 of the numpy version (which
    is dominated by the overhead of many small array operations) and is the one law of the
    block. ``cost = (y0 + G_y da)' (y0 + G_y da) inv_w2 + (f0 + G_f da)' (...) inv_f2
    + a' a inv_a2`` with ``da = a - a_nom``; ``G_w = d omega / d a`` (cockpit rates at the end of
    each step), ``G_y = (Hc kron I3) G_w`` (the canal output), ``G_f = [u_nom]x S M``
    (the felt-gravity direction).
    """
    N = a_nom.shape[0]
    n = 3 * N
    qd_nom = np.empty((N, 3))
    q_nom = np.empty((N, 3))
    for r in range(N):
        for b in range(3):
            acc_l = 0.0
            acc_m = 0.0
            for j in range(r + 1):
                acc_l += L[r, j] * a_nom[j, b]
                acc_m += M[r, j] * a_nom[j, b]
            qd_nom[r, b] = qd[b] + acc_l
            q_nom[r, b] = q[b] + steps_h[r] * qd[b] + acc_m
    G_w = np.zeros((n, n))
    G_f = np.zeros((n, n))
    e_nom = np.empty((N, 3))
    u_nom = np.empty((N, 3))
    S = np.zeros((3, 3))
    T = np.zeros((3, 3))
    K = np.zeros((3, 3))
    Rn = np.zeros((3, 3))
    for r in range(N):
        ps, ph = q_nom[r, 1], q_nom[r, 2]
        sp, cp = np.sin(ps), np.cos(ps)
        sf, cf = np.sin(ph), np.cos(ph)
        # S_I(q) and T = d(S_I qd)/dq at qd_nom (its derivative, needed only here).
        inner_jacobian_into(q_nom[r], S)
        v0, v1 = qd_nom[r, 0], qd_nom[r, 1]
        T[0, 1], T[1, 1], T[2, 1] = -cf * sp * v0, sf * sp * v0, cp * v0
        T[0, 2], T[1, 2], T[2, 2] = -sf * cp * v0 + cf * v1, -cf * cp * v0 - sf * v1, 0.0
        for a in range(3):
            e_nom[r, a] = (S[a, 0] * qd_nom[r, 0] + S[a, 1] * qd_nom[r, 1]
                           + S[a, 2] * qd_nom[r, 2] - w_a[r, a])
        # Felt gravity -R^T e_y: minus the second row of R_BI.
        orientation_into(q_nom[r], Rn)
        ux, uy, uz = -Rn[1, 0], -Rn[1, 1], -Rn[1, 2]
        u_nom[r, 0], u_nom[r, 1], u_nom[r, 2] = ux, uy, uz
        # K = [u_nom]x S: d u_s / d q = u_nom x (S dq).
        for b in range(3):
            K[0, b] = -uz * S[1, b] + uy * S[2, b]
            K[1, b] = uz * S[0, b] - ux * S[2, b]
            K[2, b] = -uy * S[0, b] + ux * S[1, b]
        for j in range(r + 1):
            lj, mj = L[r, j], M[r, j]
            for a in range(3):
                for b in range(3):
                    G_w[3 * r + a, 3 * j + b] = S[a, b] * lj + T[a, b] * mj
                    G_f[3 * r + a, 3 * j + b] = K[a, b] * mj
    # Canal output: y_r = obs_r x_e + sum_j Hc[r, j] e_j, per axis.
    G_y = np.zeros((n, n))
    y0 = np.zeros(n)
    for r in range(N):
        for a in range(3):
            acc = 0.0
            for i in range(xe.shape[0]):
                acc += obs[r, i] * xe[i, a]
            for j in range(r + 1):
                acc += Hc[r, j] * e_nom[j, a]
            y0[3 * r + a] = acc
        for j in range(r + 1):
            h = Hc[r, j]
            for a in range(3):
                row = 3 * r + a
                src = 3 * j + a
                for c in range(3 * (j + 1)):
                    G_y[row, c] += h * G_w[src, c]
    # The products by loops over the block-triangular structure (G[r, c] = 0 for block(c) >
    # block(r)), not BLAS: a threaded BLAS on a loaded machine made the median step 10x slower.
    da = a_nom.ravel()
    f0 = (u_nom - u_a).ravel()
    y_nom = y0.copy()
    for r in range(n):
        top = 3 * (r // 3 + 1)
        acc_y = 0.0
        acc_f = 0.0
        for c in range(top):
            acc_y += G_y[r, c] * da[c]
            acc_f += G_f[r, c] * da[c]
        y0[r] -= acc_y
        f0[r] -= acc_f
    H = np.zeros((n, n))
    g = np.zeros(n)
    for i in range(n):
        lo_i = 3 * (i // 3)
        acc_y = 0.0
        acc_f = 0.0
        for r in range(lo_i, n):
            acc_y += G_y[r, i] * y0[r]
            acc_f += G_f[r, i] * f0[r] * inv_f2[r // 3]
        g[i] = inv_w2 * acc_y + acc_f
        for k in range(i, n):
            start = max(lo_i, 3 * (k // 3))
            acc_y = 0.0
            acc_f = 0.0
            for r in range(start, n):
                acc_y += G_y[r, i] * G_y[r, k]
                acc_f += G_f[r, i] * G_f[r, k] * inv_f2[r // 3]
            H[i, k] = inv_w2 * acc_y + acc_f
            H[k, i] = H[i, k]
        H[i, i] += inv_a2
    return H, g, G_y, y0, y_nom


class _FlightAhead:
    """The known flight of ``mpc-preview``: per horizon step, the aircraft's mean rate and
    specific force over the step (cockpit axes), from the flight's samples.

    Parameters
    ----------
    t_s : (n,) array
        The flight's sample times, s, increasing.
    omega_I_rad_s, sf_I_m_s2 : (n, 3) arrays
        Its angular velocity (rad/s) and specific force (m/s^2), cockpit axes.
    smoothing_s : float
        The force's windows are widened by this much on either side, s (a recording's jitter
        and a scripted pilot's steps are not chased; the rates, which the canals take whole,
        are not widened).
    """

    def __init__(self, t_s: np.ndarray, omega_I_rad_s: np.ndarray, sf_I_m_s2: np.ndarray, *,
                 smoothing_s: float) -> None:
        self.t = np.asarray(t_s, dtype=float)
        # Cumulative sums: any window's mean in O(1), for uneven sample times too.
        zero = np.zeros((1, 3))
        self._cw = np.concatenate([zero, np.cumsum(omega_I_rad_s, axis=0)])
        self._cf = np.concatenate([zero, np.cumsum(sf_I_m_s2, axis=0)])
        self.smoothing_s = float(smoothing_s)

    def _means(self, c: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        n = len(self.t)
        a = np.minimum(np.searchsorted(self.t, start), n - 1)
        b = np.clip(np.searchsorted(self.t, end), a + 1, n)
        # A window past the flight's end holds its last sample (the flight is taken to go on
        # as it ended).
        return (c[b] - c[a]) / (b - a)[:, None]

    def over(self, t_s: float, t_end_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean rate (rad/s) and specific force (m/s^2), each (N, 3), over the steps ending
        ``t_end_s`` (s) after ``t_s``; the first step's rate is the sample's at ``t_s``."""
        end = t_s + np.asarray(t_end_s, dtype=float)
        start = np.concatenate([[t_s], end[:-1]])
        h = self.smoothing_s
        return (self._means(self._cw, start, end),
                self._means(self._cf, start - h, end + h))


class MpcCueing:
    """Model-predictive cueing: the perceived-motion error minimised over a horizon by a QP
    (OSQP) within the machine's joint rate and acceleration limits (module docstring).

    Parameters
    ----------
    params : CueingParams or MpcParams, optional
        Only the ``mpc`` table is used; defaults if omitted.
    limits : AxisLimits, optional, keyword-only
        The machine's joint rate and acceleration limits
        (:meth:`~spheresim.control.shaping.AxisLimits.from_machine`); None: unlimited.
    preview : bool, keyword-only
        ``mpc-preview``: the aircraft's motion over the horizon is the flight's own, known in
        advance (:meth:`know_flight`, before the first sample), instead of the current
        sample's held. Offline, or live from a recording played back; a live simulator
        does not send its future (``cueing.NEEDS_FLIGHT``).

    Attributes
    ----------
    q, qd : (3,) arrays
        The block's own joint angles (rad) and rates (rad/s).
    solve_times_s : (n,) array
        Wall time of each :meth:`step` (the QP's build and solve), s, the last 65536.
    fallbacks : int
        Steps whose solve gave no finite solution (the nominal accelerations were used).
    """

    #: Its start may be any orientation (:meth:`reset`'s ``q_start``): the force term brings
    #: the felt force in from there.
    starts_anywhere = True

    def __init__(self, params: CueingParams | MpcParams | None = None, *,
                 limits: Any = None, preview: bool = False) -> None:
        params = mode_params(params, MpcParams, "mpc")
        self.params = p = params
        self.mode = "mpc-preview" if preview else "mpc"
        #: Whether the block must be given the whole flight (:meth:`know_flight`) first.
        self.needs_flight = bool(preview)
        self._ahead: _FlightAhead | None = None
        self._rate = None if limits is None else np.asarray(limits.rate_rad_s, dtype=float)
        self._accel = None if limits is None else np.asarray(limits.accel_rad_s2, dtype=float)
        h = p.step_s
        # The horizon: the sample interval (known at each step; step_s until the first), then
        # horizon_steps steps of step_s; the maps of each interval seen are cached.
        N = p.horizon_steps + 1
        self._N = N
        canal = canal_model()
        self._canal = (canal.A, canal.B, canal.C, canal.D)
        self._horizons: dict[float, _Horizon] = {}
        hz = self._horizon_for(h)
        self._hz = hz
        low = np.tril(np.ones((N, N)))  # the block lower-triangular pattern of the maps
        n = 3 * N
        self._n = n
        # Variables: the accelerations a (n), then the slacks s (n) of the canal output beyond
        # the rotation thresholds. Constraints: the accelerations; the rates (h * cumulative
        # sum) at every step; y - s <= thr and y + s >= -thr with y = y0 + G_y a, so that
        # s >= |y| - thr, and minimising s^2 makes it the part of |y| above the threshold.
        blk = np.kron(low, np.ones((3, 3)))  # block lower-triangular pattern of G_y
        eye = np.eye(n)
        pattern = np.block([[eye, 0 * eye], [np.kron(low, np.eye(3)), 0 * eye],
                            [blk, eye], [blk, eye]]) != 0
        cols, rows = np.nonzero(pattern.T)  # column by column: OSQP's CSC order
        self._A_rows, self._A_cols = rows, cols
        self._A_full = np.zeros(pattern.shape)
        self._A_full[:n, :n] = eye
        self._A_full[n:2 * n, :n] = hz.L3
        self._A_full[2 * n:3 * n, n:] = -eye
        self._A_full[3 * n:, n:] = eye
        self._A_indptr = np.concatenate([[0], np.cumsum(pattern.sum(axis=0))])
        # The Hessian: the accelerations' block is dense (its upper triangle, column by
        # column), the slacks' diagonal.
        tri_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self._P_rows = tri_rows
        self._P_cols = np.repeat(np.arange(n), np.arange(1, n + 1))
        self._P_indices = np.concatenate([tri_rows, np.arange(n, 2 * n)])
        self._P_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1)),
                                         n * (n + 1) // 2 + np.arange(1, n + 1)])
        self._thr = np.tile(ROTATION_THRESHOLD_RAD_S, N)
        self._lo = np.full(4 * n, -np.inf)
        self._hi = np.full(4 * n, np.inf)
        if self._accel is not None:
            self._lo[:n], self._hi[:n] = np.tile(-self._accel, N), np.tile(self._accel, N)
        self._solver: osqp.OSQP | None = None
        # The canal's three poles are real and distinct (-1/tau_a, -1/tau_1, -1/tau_2).
        lam, V = np.linalg.eig(canal.A)
        assert np.all(np.abs(lam.imag) == 0) and len(set(np.round(lam.real, 9))) == 3
        V_inv = np.linalg.inv(V.real)
        self._canal_modes = (V.real, V_inv @ canal.B[:, 0], V_inv, lam.real)
        self._xe = np.zeros((len(canal.B), 3))
        self._sol = np.zeros((N, 3))
        self._f_lp = np.zeros(3)
        self.q: np.ndarray | None = None
        self.qd = np.zeros(3)
        # Compile (or load from numba's cache) the QP's law now, not in the first step.
        self._qp_warm()
        self._solve_warm()
        self._times = np.zeros(_TIMES_KEPT)
        self._n_times = 0
        self.fallbacks = 0

    def _horizon_for(self, dt: float) -> _Horizon:
        """The horizon's maps for a sample interval ``dt`` (s; :func:`_interval_key`)."""
        key = _interval_key(dt)
        hz = self._horizons.get(key)
        if hz is None:
            if len(self._horizons) >= 64:
                self._horizons.clear()
            p = self.params
            steps = np.concatenate([[key], np.full(p.horizon_steps, p.step_s)])
            hz = self._horizons[key] = _horizon(self._canal, steps,
                                                p.rate_prediction_time_constant_s)
        return hz

    def _qp_warm(self) -> None:
        z = np.zeros(3)
        zn = np.zeros((self._N, 3))
        hz = self._hz
        _qp_terms(z, z, zn, zn, zn, 1.0, np.ones(self._N), 1.0, self._xe, hz.obs, hz.Hc, hz.L,
                  hz.M, hz.t_end_s)

    def _solve_warm(self) -> None:
        # Set OSQP up (its symbolic factorisation) now, not in the first step.
        self.q, self.qd = np.zeros(3), np.zeros(3)
        self._solve(np.zeros(3), np.array([0.0, -1.0, 0.0]), 1.0, np.zeros((self._N, 3)))
        self.q = None

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state (a sample has been seen since construction)."""
        return self.q is not None

    @property
    def solve_times_s(self) -> np.ndarray:
        """Wall time of each step, s (the last 65536 steps, oldest first)."""
        k = self._n_times
        if k <= _TIMES_KEPT:
            return self._times[:k].copy()
        i = k % _TIMES_KEPT
        return np.concatenate([self._times[i:], self._times[:i]])

    def _sf_I(self, sample: Any) -> np.ndarray:
        return specific_force_or_unaccelerated_I(sample, gravity_m_s2=self.params.gravity_m_s2)

    def know_flight(self, trace: Any) -> None:
        """Give ``mpc-preview`` the whole flight (a :class:`~spheresim.sources.FlightTrace`,
        read from its arrays, or any sequence of samples in time order) before its first
        sample: its horizon then sees the aircraft's motion to come. A no-op for ``mpc``."""
        if not self.needs_flight:
            return
        if isinstance(trace, FlightTrace):
            # Its arrays (checked finite and increasing by the trace), not one sample object
            # per row: a live run's recording of an hour is 360 000 of them.
            t = np.asarray(trace.t_s, dtype=float)
            w = np.asarray(trace.omega_body_rad_s, dtype=float) @ P.T
            fb = trace.specific_force_body_m_s2
            if fb is None:  # unaccelerated flight, R_nb^T (0, 0, -g) per sample
                fb = -self.params.gravity_m_s2 * np.asarray(trace.R_nb, dtype=float)[:, 2, :]
            f = np.asarray(fb, dtype=float) @ P.T
        else:
            samples = list(trace)
            if not samples:
                raise InputError("cueing mpc-preview: the flight has no samples")
            t = np.array([float(s.t_s) for s in samples])
            if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
                raise InputError("cueing mpc-preview: the flight's times (t_s) must be finite "
                                 "and increasing")
            w = np.array([self._omega_a(s) for s in samples])
            f = np.array([self._sf_I(s) for s in samples])
        self._ahead = _FlightAhead(t, w, f, smoothing_s=self.params.preview_force_smoothing_s)

    def _omega_a(self, sample: Any) -> np.ndarray:
        w = np.asarray(sample.omega_body_rad_s, dtype=float)
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            raise InputError(f"omega_body_rad_s: expected 3 finite numbers (rad/s), got {w!r}")
        return P @ w

    def reset(self, sample: Any, *, q_start: np.ndarray | None = None) -> CueTarget:
        """Start on ``sample`` (as the perceptual mode: the aircraft's attitude without heading,
        turned so that the felt force points along the aircraft's specific force, at rest; the
        pilot adapted to the aircraft's rate), or at the joint angles ``q_start`` (rad) if
        given (where the machine is, for a live start); returns the target for it."""
        if self.needs_flight and self._ahead is None:
            raise InputError("cueing mpc-preview needs the whole flight in advance "
                             "(spheresim fly, the batch, or run from a recording played back); "
                             "a live simulator cannot give it")
        f = self._sf_I(sample)
        if q_start is None:
            self.q = joint_angles(felt_force_start_orientation(sample, f))
        else:
            q0 = np.asarray(q_start, dtype=float)
            if q0.shape != (3,) or not np.all(np.isfinite(q0)):
                raise InputError(f"q_start = {q_start!r}; expected 3 finite joint angles (rad)")
            self.q = q0.copy()
        self.qd = np.zeros(3)
        self._f_lp = f.copy()
        self._still = StillCockpitError.from_params(self.params)
        self._sol = np.zeros((self._N, 3))
        # Both pilots adapted to their own (constant) rate: the error state is the steady state
        # of the canal for the difference, cockpit at rest minus aircraft.
        A, B = self._canal[0], self._canal[1][:, 0]
        e0 = -self._omega_a(sample)
        self._xe = -np.outer(np.linalg.solve(A, B), e0)
        return self._target(sample, limited=False)

    def _bounds(self) -> None:
        """The rate rows of the bounds, from the current joint rates."""
        if self._rate is None:
            return
        # The block's rates are always within the limits (clipped below); if they were not,
        # braking must stay feasible.
        n = self._n
        self._lo[n:2 * n] = np.tile(np.minimum(-self._rate - self.qd, 0.0), self._N)
        self._hi[n:2 * n] = np.tile(np.maximum(self._rate - self.qd, 0.0), self._N)

    def _quadratic_model(self, w_a: np.ndarray, u_a: np.ndarray, weight_f: Any,
                         a_nom: np.ndarray, *, rotation_weight: float = 1.0
                         ) -> tuple[np.ndarray, ...]:
        """:func:`_qp_terms` at the block's state: ``H``, ``g`` of the cost with the canal
        output's quadratic weighted by ``rotation_weight``, and ``G_y``, ``y0``, ``y_nom``.
        ``w_a``: the aircraft's current rate (3,), predicted to decay over the horizon, or its
        rate at each step (N, 3); ``u_a`` its force direction (3,), held, or per step (N, 3);
        ``weight_f`` the force term's weight, one or per step (N,)."""
        assert self.q is not None
        p = self.params
        hz = self._hz
        w_pred = np.outer(hz.rate_decay, w_a) if w_a.ndim == 1 else w_a
        u_pred = np.repeat(u_a[None, :], self._N, 0) if u_a.ndim == 1 else u_a
        wf = np.full(self._N, weight_f) if np.ndim(weight_f) == 0 else weight_f
        return _qp_terms(
            self.q, self.qd, np.ascontiguousarray(a_nom), np.ascontiguousarray(w_pred),
            np.ascontiguousarray(u_pred),
            rotation_weight / math.radians(p.rotation_error_scale_deg_s) ** 2,
            np.ascontiguousarray(wf) / math.radians(p.sf_direction_error_scale_deg) ** 2,
            1.0 / p.joint_accel_scale_rad_s2 ** 2, self._xe, hz.obs, hz.Hc, hz.L, hz.M,
            hz.t_end_s)

    def _solve(self, w_a: np.ndarray, u_a: np.ndarray, weight_f: float,
               a_nom: np.ndarray) -> np.ndarray | None:
        """Build and solve the QP; its accelerations (n,), or None if it gave none."""
        p, n = self.params, self._n
        inv_w2 = 1.0 / math.radians(p.rotation_error_scale_deg_s) ** 2
        H, g, G_y, y0, y_nom = self._quadratic_model(w_a, u_a, weight_f, a_nom,
                                              rotation_weight=p.rotation_quadratic_weight)
        self._bounds()
        lo, hi = self._lo, self._hi
        hi[2 * n:3 * n] = self._thr - y0
        lo[3 * n:] = -self._thr - y0
        A = self._A_full
        A[n:2 * n, :n] = self._hz.L3
        A[2 * n:3 * n, :n] = G_y
        A[3 * n:, :n] = G_y
        Ax = A[self._A_rows, self._A_cols]
        Px = np.concatenate([H[self._P_rows, self._P_cols], np.full(n, inv_w2)])
        q = np.concatenate([g, np.zeros(n)])
        x0 = np.concatenate([a_nom.ravel(), np.maximum(np.abs(y_nom) - self._thr, 0.0)])
        if self._solver is None:
            Pm = sparse.csc_matrix((Px, self._P_indices, self._P_indptr), shape=(2 * n, 2 * n))
            Am = sparse.csc_matrix((Ax, self._A_rows, self._A_indptr), shape=A.shape)
            self._solver = osqp.OSQP()
            self._solver.setup(Pm, q, Am, lo, hi, verbose=False, warm_starting=True,
                               polishing=False, max_iter=p.solver_max_iter,
                               eps_abs=1e-4, eps_rel=1e-4, check_termination=5)
        else:
            self._solver.update(Px=Px, Ax=Ax, q=q, l=lo, u=hi)
        self._solver.warm_start(x=x0)
        res = self._solver.solve(raise_error=False)
        x = res.x
        if res.info.status_val not in _GOOD or x is None or not np.all(np.isfinite(x)):
            return None
        return np.asarray(x[:n], dtype=float)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        t0 = time.perf_counter()
        dt = time_step(dt)
        if self.q is None:
            return self.reset(sample)
        p = self.params
        c = p.sf_lowpass_cutoff_rad_s
        f = self._sf_I(sample)
        self._f_lp = self._f_lp + (1.0 - math.exp(-c * dt)) * (f - self._f_lp)
        n_a = float(np.linalg.norm(self._f_lp))
        weight_f = min(1.0, n_a / p.gravity_m_s2)
        u_a = self._f_lp / n_a if n_a > 1e-3 else np.zeros(3)
        if n_a <= 1e-3:
            weight_f = 0.0
        w_a = self._omega_a(sample)
        # The metric's division by a still cockpit's errors (perception.running): the force
        # term's weight relative to the rotation's, as the ratio of those errors so far.
        s_w = math.radians(p.rotation_error_scale_deg_s)
        s_f = math.radians(p.sf_direction_error_scale_deg)
        norm = (p.sf_direction_ratio_weight * (s_f / s_w) ** 2
                * self._still.update(_interval_key(dt), w_a, f))
        # Nominal accelerations: the previous solution at the middle of each new step, the new
        # horizon starting dt later (held at the end).
        old = self._hz
        self._hz = hz = self._horizon_for(dt)
        mid = dt + hz.t_end_s - 0.5 * np.diff(np.concatenate([[0.0], hz.t_end_s]))
        i = np.minimum(np.searchsorted(old.t_end_s, mid), self._N - 1)
        a_nom = self._sol[i]
        n = self._n
        a_nom = np.clip(a_nom.ravel(), self._lo[:n], self._hi[:n]).reshape(self._N, 3)
        if self._ahead is None:
            x = self._solve(w_a, u_a, weight_f * norm, a_nom)
        else:
            w_k, f_k = self._ahead.over(float(sample.t_s), hz.t_end_s)
            n_k = np.linalg.norm(f_k, axis=1)
            u_k = np.where(n_k[:, None] > 1e-3, f_k / np.maximum(n_k, 1e-3)[:, None], 0.0)
            x = self._solve(w_k, u_k, np.minimum(1.0, n_k / p.gravity_m_s2) * norm, a_nom)
        if x is None:
            self.fallbacks += 1
            x = a_nom.ravel()
        self._sol = x.reshape(self._N, 3)
        qd1 = self.qd + self._sol[0] * dt
        limited = False
        if self._rate is not None and self._accel is not None:
            lo1 = np.maximum(-self._rate, self.qd - self._accel * dt)
            hi1 = np.minimum(self._rate, self.qd + self._accel * dt)
            lo1, hi1 = np.minimum(lo1, hi1), np.maximum(lo1, hi1)
            clipped = np.clip(qd1, lo1, hi1)
            # "limited": a limit binds on the first step (the QP's own bounds, or the clip).
            limited = bool(np.any(clipped != qd1)
                           or np.any(np.abs(self._sol[0]) >= (1.0 - 1e-3) * self._accel)
                           or np.any(np.abs(clipped) >= (1.0 - 1e-3) * self._rate))
            qd1 = clipped
        self.q = self.q + 0.5 * (self.qd + qd1) * dt
        self.qd = qd1
        self._advance_canal(velocity_jacobians(self.q)[2] @ qd1 - w_a, dt)
        target = self._target(sample, limited=limited)
        self._times[self._n_times % _TIMES_KEPT] = time.perf_counter() - t0
        self._n_times += 1
        return target

    def _advance_canal(self, e: np.ndarray, dt: float) -> None:
        """The canal error state over ``dt`` with the rate difference ``e`` held (ZOH), exact
        for any ``dt`` through the modal form (a recording's jittered steps would otherwise
        need a matrix exponential per sample)."""
        V, V_inv_b, V_inv, lam = self._canal_modes
        ex = np.exp(lam * dt)
        Ad = (V * ex) @ V_inv
        bd = V @ ((ex - 1.0) / lam * V_inv_b)
        self._xe = Ad @ self._xe + np.outer(bd, e)

    def _target(self, sample: Any, *, limited: bool) -> CueTarget:
        assert self.q is not None
        R_T = orientation(self.q)
        omega = velocity_jacobians(self.q)[2] @ self.qd
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=readonly_array(R_T),
            omega_I_rad_s=readonly_array(omega),
            yaw_washout_rad=0.0,
            felt_gravity_I=readonly_array(felt_gravity_direction_I(R_T)),
            aircraft_sf_direction_I=sf_direction_or_none(sample),
            tilt_rate_limited=bool(limited),
            mode=self.mode,
        )
