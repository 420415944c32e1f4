"""Perceptual motion cueing (the default for flight training): the felt force's direction, the
rotation about it 1:1, onsets of the rest, within what the rings can do.

A machine that only rotates about a fixed point gives its pilot one sustained force, gravity,
whose direction in the cockpit it chooses by tilting; and any rotation about the felt vertical,
which changes nothing the otoliths sense, without end. The pilot is judged by
:mod:`spheresim.perception`: perceived rotation and perceived specific-force direction. This mode
commands the cockpit's angular velocity (cockpit axes) as the sum of

rotation about the felt vertical, 1:1
    ``(omega_a . u_s) u_s``: the aircraft's rate about the cockpit's felt-force direction
    ``u_s = -R_BI^T e_y`` (``felt_gravity_direction_I``). It leaves the felt force unchanged, so
    it is reproduced one to one and never washed out (a 10 s spin turns the cockpit 10 s worth).
onset of the other rotations
    the rest of the aircraft's rate, ``omega_perp``, high-passed (order 1, ``onset_cutoff``) and
    scaled (``onset_scale``): the pilot feels a roll or pitch start; it tilts the felt force away
    from the aircraft's, which the next term brings back.
the trade (``onset_trade_s``, ``trade_time_constant_s``)
    the onset's scale is ``onset_scale`` times the share ``rho / (rho + onset_trade_s)``, where
    ``rho`` (s) is the running RMS (memory ``trade_time_constant_s``) of what a cockpit that
    never moves would get wrong in the felt force's direction (the aircraft's force from its
    seat axis, beyond 1 deg, weighted as below) over what it would get wrong in rotation (the
    aircraft's rate high-passed at the canals' 5.73 s, beyond 3 deg/s). The cue-quality metric
    (:mod:`spheresim.perception.metrics`) divides each channel by a still cockpit's error, so
    a degree of tilt is worth more where standing still has the force right (a coordinated
    turn: the force stays in the seat) and less where it has it wrong anyway (a roll, a
    knife-edge): there the rotations are given, here they are held back. 0 turns it off.
the onset's angle (``onset_angle_deg``)
    a rotation's tilt cost is the angle it turns, and the onset high-pass's state ``h`` is
    exactly the angle the whole onset has turned (``dh/dt`` = the onset). What the trade
    withholds is given back by ``1 / (1 + |h|^2 / onset_angle^2)``: the share becomes
    ``s + (1 - s) / (1 + |h|^2 / onset_angle^2)``. Small rotations, turbulence's few degrees,
    are given whole (they cost little force and are most of what a still cockpit gets wrong
    in rotation there); a roll into a turn is given as the trade says once it has turned a
    few degrees (the extra angle is at most ``pi/2 onset_angle``). 0 turns it off.
tilt coordination
    a rotation about ``u_a x u_s`` that turns the felt force ``u_s`` towards the aircraft's
    specific-force direction ``u_a``: ``tilt_gain`` times the angle between them, at most
    ``tilt_rate_limit``. Together with the onset term this is a complementary filter: the felt
    force follows the aircraft's at low frequencies, the aircraft's rotation passes at high ones.
    The limit is the rotation threshold, so that the tilt is not felt as a rotation; but where
    the aircraft itself turns about the tilt axis faster than the cockpit, as the canals see it
    (its rate less its low-pass at the canals' 5.73 s), a faster tilt is no false rotation: it
    gives part of the rotation the cockpit withholds. There the limit grows by that excess, by
    at most ``tilt_along_rotation`` (a roll whose force turns in the seat with it, a roll
    stopping, whose after-effect the canals feel the other way). 0 turns it off.
weight of the force
    With ``w = min(1, |f_a| / (sf_weight_full_g g))`` the onset and tilt terms are weighted by
    ``w`` and the aircraft's own perpendicular rate by ``1 - w``: near zero g the force's
    direction matters little (and is undefined at 0 g), so the cockpit rotates with the aircraft
    (an unloaded aileron roll is reproduced as a roll) instead of chasing a direction that flips.

Lock-aware limiting (``limits``, the machine's :class:`~spheresim.control.shaping.AxisLimits`)
    The commanded angular velocity ``omega`` becomes joint rates through the inner ring's
    velocity Jacobian, ``omega = S_I(q) qd``
    (:func:`spheresim.model.kinematics.velocity_jacobians`).
    Each step the joint rates are the bounded least-squares solution of ``S_I(q) qd = omega``
    within ``|qd| <= rate`` and ``|qd - qd_prev| <= accel dt``, with a small pull towards
    ``qd_prev`` (damping ``1e-6``: unique near the lock). It is solved exactly by enumerating
    the 27 active sets of the three bounds (:func:`_bounded_rates`): the problem is strictly
    convex, so its minimiser is the best feasible candidate; a deliberate choice over
    ``scipy.optimize.lsq_linear`` (BVLS, the test's reference), which cannot run inside the
    compiled step and costs ~0.5 ms a call. So the cockpit gets
    the angular velocity nearest the one asked for that the rings can give at the current
    configuration: near the gimbal lock (``cos psi -> 0``), where ``S_I`` loses a direction,
    that direction is given up, not the orientation as a whole, and the ring rates stay within
    the machine's limits instead of being clipped one by one downstream. The block integrates
    its own joint angles (``q += qd dt``, exact for the piecewise-constant rates) and every
    later step starts from where the cockpit really is, so the tilt loop corrects what the
    limits withheld. Without ``limits`` (a caller that has no machine) the joint rates are the
    exact solution; the reference shaper still enforces the machine's limits downstream.

Without a specific force in the sample (a source that sends attitude only) the specific force of
unaccelerated flight, ``R_nb^T (0, 0, -g)``, is used: the felt force is then pulled towards the
aircraft's attitude at the tilt-coordination rate (``--cueing attitude`` shows an
attitude-only flight's attitude one to one).

The whole step is one compiled function, :func:`perceptual_step`, on a parameter row
(:data:`PERCEPTUAL`, a :class:`~spheresim.blocks.Layout`) and an explicit state row
(:data:`STATE`: joint angles, joint rates, the high-pass and low-pass states, the trade's
running errors);
:class:`PerceptualCueing` packs the row once and calls it per sample.

Parameters: ``[perceptual]`` in ``defaults.toml``. Hazard: the rotation about the vertical is
unbounded by design (the rings turn without end); the rates and accelerations are bounded by the
machine's limits here and again by the shaper and the supervisor. The tilt coordination may
turn the cockpit faster than the rotation threshold only along a rotation the aircraft's pilot
feels too, by at most ``tilt_along_rotation`` (30 deg/s) more, within the same limits: a
faster tilt is never a rotation the aircraft does not make.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from ..blocks import Field, Layout, readonly_array, time_step
from ..errors import InputError
from ..model.inverse_kinematics import joint_angles
from ..model.kinematics import inner_jacobian_into, orientation, orientation_into
from ..perception.vestibular import ROTATION_THRESHOLD_RAD_S, CanalParams, direction_threshold_rad
from .attitude import (
    CueTarget,
    P,
    felt_force_start_orientation,
    felt_gravity_direction_I,
    specific_force_or_unaccelerated_I,
)
from .params import CueingParams, PerceptualParams, mode_params

__all__ = ["PERCEPTUAL", "STATE", "PerceptualCueing", "limited_joint_rates", "perceptual_step"]

#: Damping of the least-squares joint-rate solution towards the previous rates (rad^2/s^2 scale):
#: makes it unique at the lock, negligible elsewhere (relative error ~1e-6 / sigma_min^2).
_DAMPING = 1e-6

#: The perceptual block's parameter row (``[perceptual]`` of defaults.toml and the machine's
#: joint limits; an infinite limit: unlimited).
PERCEPTUAL = Layout("perceptual", [
    Field("onset_scale", unit="-", doc="scale of the rotations not about the felt vertical",
          lower=0.0),
    Field("onset_cutoff_rad_s", unit="rad/s", doc="cut-off of their order-1 high-pass",
          lower=0.0, lower_open=True),
    Field("tilt_gain_rad_s", unit="1/s", doc="tilt rate per rad of felt-force error", lower=0.0),
    Field("tilt_rate_limit_rad_s", unit="rad/s", doc="largest tilt-coordination rate",
          lower=0.0),
    Field("sf_weight_full_m_s2", unit="m/s^2",
          doc="specific force from which its direction counts fully", lower=0.0,
          lower_open=True),
    Field("sf_lowpass_cutoff_rad_s", unit="rad/s", doc="order-1 low-pass of the specific force",
          lower=0.0, lower_open=True),
    Field("onset_trade_s", unit="s",
          doc="still cockpit's force error per rotation error at which the onset is half "
              "onset_scale (0: the onset is onset_scale)", lower=0.0),
    Field("trade_time_constant_s", unit="s",
          doc="memory of the running still-cockpit errors", lower=0.0, lower_open=True),
    Field("onset_angle_rad", unit="rad",
          doc="onset's angle at which the part the trade withholds is given at half "
              "(0: off)", lower=0.0),
    Field("tilt_along_rotation_rad_s", unit="rad/s",
          doc="largest extra tilt rate along the aircraft's rotation as the canals see it, "
              "beyond the cockpit's (0: off)", lower=0.0),
    Field("rate_limit_rad_s", size=3, unit="rad/s", doc="joint rate limits (inf: none)",
          lower=0.0, lower_open=True, finite=False),
    Field("accel_limit_rad_s2", size=3, unit="rad/s^2",
          doc="joint acceleration limits (inf: none)", lower=0.0, lower_open=True,
          finite=False),
])
#: The perceptual block's state row.
STATE = Layout("perceptual_state", [
    Field("q", size=3, unit="rad", doc="joint angles (theta, psi, phi)"),
    Field("qd", size=3, unit="rad/s", doc="joint rates"),
    Field("hp_x", size=3, unit="rad", doc="state of the onset high-pass"),
    Field("f_lp", size=3, unit="m/s^2", doc="low-passed aircraft specific force, cockpit axes"),
    Field("w_slow", size=3, unit="rad/s",
          doc="the aircraft's rate low-passed at the canals' time constant (cockpit axes)"),
    Field("m_still", size=2, unit="rad^2/s^2, rad^2",
          doc="running mean squares of a still cockpit's rotation and force-direction errors"),
])
_ONSET, _ONSET_C = PERCEPTUAL.offset("onset_scale"), PERCEPTUAL.offset("onset_cutoff_rad_s")
_TILT_K = PERCEPTUAL.offset("tilt_gain_rad_s")
_TILT_MAX = PERCEPTUAL.offset("tilt_rate_limit_rad_s")
_W_FULL = PERCEPTUAL.offset("sf_weight_full_m_s2")
_LP_C = PERCEPTUAL.offset("sf_lowpass_cutoff_rad_s")
_RATE, _ACC = PERCEPTUAL.offset("rate_limit_rad_s"), PERCEPTUAL.offset("accel_limit_rad_s2")
_TRADE, _TRADE_T = PERCEPTUAL.offset("onset_trade_s"), PERCEPTUAL.offset("trade_time_constant_s")
_ONSET_ANG = PERCEPTUAL.offset("onset_angle_rad")
_TILT_ALONG = PERCEPTUAL.offset("tilt_along_rotation_rad_s")
_Q, _QD, _HP, _FLP = (STATE.offset(n) for n in ("q", "qd", "hp_x", "f_lp"))
_WS, _MS = STATE.offset("w_slow"), STATE.offset("m_still")
#: The perception model's canal time constant (s) and thresholds of the running still-cockpit
#: errors (:mod:`spheresim.perception.vestibular`): the roll threshold (3.0 deg/s) for the norm
#: of the rate, the metric's direction threshold (1.0 deg) for the force.
_CANAL_TAU_S = CanalParams().tau_1_s
_ROT_THRESHOLD = float(ROTATION_THRESHOLD_RAD_S[2])
_DIR_THRESHOLD = direction_threshold_rad()


@nb.njit(cache=True)
def _solve_sub(H, g, x, mask):
    """Solve the normal equations of the free variables (``mask``) with the others fixed at
    ``x``, in place; Gaussian elimination with partial pivoting on at most 3 unknowns (``H``
    is symmetric positive definite: the damping makes every principal submatrix so)."""
    idx = np.empty(3, dtype=np.int64)
    n = 0
    for i in range(3):
        if mask[i]:
            idx[n] = i
            n += 1
    A = np.zeros((3, 4))
    for a in range(n):
        i = idx[a]
        r = g[i]
        for j in range(3):
            if not mask[j]:
                r -= H[i, j] * x[j]
        for e in range(n):
            A[a, e] = H[i, idx[e]]
        A[a, 3] = r
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if piv != c:
            for e in range(4):
                A[c, e], A[piv, e] = A[piv, e], A[c, e]
        for r in range(c + 1, n):
            f = A[r, c] / A[c, c]
            for e in range(c, 4):
                A[r, e] -= f * A[c, e]
    for c in range(n - 1, -1, -1):
        v = A[c, 3]
        for e in range(c + 1, n):
            v -= A[c, e] * x[idx[e]]
        x[idx[c]] = v / A[c, c]


@nb.njit(cache=True)
def _bounded_rates(S, omega, qd_prev, lo, hi, qd):
    """Minimise ``|S x - omega|^2 + d |x - qd_prev|^2`` over ``lo <= x <= hi`` into ``qd``;
    returns whether a bound is active. Exact: the unconstrained minimiser if it is within the
    box, else the least-cost feasible candidate among the 26 other active sets of the three
    bounds, each with its reduced normal equations (the problem is strictly convex, so its
    minimiser is one of them: module docstring)."""
    H = S.T @ S
    g = S.T @ omega
    for i in range(3):
        H[i, i] += _DAMPING
        g[i] += _DAMPING * qd_prev[i]
    x = np.zeros(3)
    mask = np.ones(3, dtype=np.bool_)
    _solve_sub(H, g, x, mask)
    inside = True
    for i in range(3):
        if x[i] < lo[i] or x[i] > hi[i]:
            inside = False
    if inside:
        qd[:] = x
        return False
    best = np.inf
    for code in range(1, 27):
        c = code
        feasible = True
        for i in range(3):  # 0 free, 1 at lo, 2 at hi
            k = c % 3
            c //= 3
            mask[i] = k == 0
            if k == 1:
                x[i] = lo[i]
            elif k == 2:
                x[i] = hi[i]
            if not math.isfinite(x[i]) and k != 0:
                feasible = False
        if not feasible:
            continue
        _solve_sub(H, g, x, mask)
        for i in range(3):
            if mask[i] and (x[i] < lo[i] - 1e-12 or x[i] > hi[i] + 1e-12):
                feasible = False
        if not feasible:
            continue
        cost = 0.5 * (x @ (H @ x)) - g @ x
        if cost < best:
            best = cost
            qd[:] = x
    for i in range(3):
        qd[i] = min(max(qd[i], lo[i]), hi[i])
    return True


@nb.njit(cache=True)
def _rates_within(S, omega, qd_prev, dt, rate, accel, qd):
    """Joint rates nearest ``omega`` within the rate and acceleration limits into ``qd``;
    returns whether the limits changed the solution (:func:`limited_joint_rates`)."""
    lo = np.empty(3)
    hi = np.empty(3)
    for i in range(3):
        a, b = max(-rate[i], qd_prev[i] - accel[i] * dt), min(rate[i], qd_prev[i] + accel[i] * dt)
        lo[i], hi[i] = (a, b) if a <= b else (b, a)  # beyond a limit: brake as hard as allowed
    return _bounded_rates(S, omega, qd_prev, lo, hi, qd)


def limited_joint_rates(q: np.ndarray, omega_I: np.ndarray, qd_prev: np.ndarray, dt: float, *,
                        rate_rad_s: np.ndarray | None, accel_rad_s2: np.ndarray | None
                        ) -> tuple[np.ndarray, bool]:
    """Joint rates giving the inner ring the angular velocity nearest ``omega_I`` within limits.

    Parameters
    ----------
    q : (3,) array
        Joint angles, rad.
    omega_I : (3,) array
        Requested cockpit angular velocity, cockpit axes, rad/s.
    qd_prev : (3,) array
        Joint rates of the previous step, rad/s (the acceleration limit is relative to them).
    dt : float
        Step, s.
    rate_rad_s, accel_rad_s2 : (3,) arrays or None
        Joint rate and acceleration limits; None: unlimited.

    Returns
    -------
    qd : (3,) array
        Joint rates, rad/s.
    limited : bool
        Whether the limits changed the solution.
    """
    S = np.empty((3, 3))
    q = np.asarray(q, dtype=float)
    inner_jacobian_into(q, S)
    inf = np.full(3, np.inf)
    rate = inf if rate_rad_s is None or accel_rad_s2 is None else \
        np.asarray(rate_rad_s, dtype=float)
    acc = inf if rate_rad_s is None or accel_rad_s2 is None else \
        np.asarray(accel_rad_s2, dtype=float)
    qd = np.empty(3)
    limited = _rates_within(S, np.asarray(omega_I, dtype=float),
                            np.asarray(qd_prev, dtype=float), float(dt), rate, acc, qd)
    return qd, bool(limited)


@nb.njit(cache=True)
def _trade(par, x, w_a, f_lp, n_a, w, dt):
    """The onset's share, ``rho / (rho + onset_trade_s)``: ``rho`` (s) is the running RMS of a
    still cockpit's force-direction error over that of its rotation error, so the cockpit
    gives rotation onsets where standing still gets the force wrong anyway (rolls,
    knife-edge) and keeps the force where standing still has it right (coordinated turns)."""
    ws = x[_WS:_WS + 3]  # advanced by the caller
    m = x[_MS:_MS + 2]
    r2 = 0.0
    for i in range(3):
        r2 += (w_a[i] - ws[i]) ** 2  # the canals' view of the aircraft's rotation
    e_r = max(0.0, math.sqrt(r2) - _ROT_THRESHOLD)
    e_f = 0.0
    if n_a > 1e-3:  # the felt force of a cockpit upright at rest: (0, -1, 0)
        ang = math.acos(min(1.0, max(-1.0, -f_lp[1] / n_a)))
        e_f = w * max(0.0, ang - _DIR_THRESHOLD)
    k = 1.0 - math.exp(-dt / par[_TRADE_T])
    m[0] += k * (e_r * e_r - m[0])
    m[1] += k * (e_f * e_f - m[1])
    rho = math.sqrt(m[1] + _DIR_THRESHOLD ** 2) / math.sqrt(m[0] + _ROT_THRESHOLD ** 2)
    return rho / (rho + par[_TRADE])


@nb.njit(cache=True)
def perceptual_step(par, x, f_I, w_a, dt, R_out, omega_out):
    """One step of the perceptual law (module docstring), in place.

    Parameters
    ----------
    par : (len(PERCEPTUAL),) array
        Parameter row.
    x : (len(STATE),) array
        State row, advanced by ``dt``.
    f_I : (3,) array
        The aircraft's specific force, cockpit axes, m/s^2.
    w_a : (3,) array
        The aircraft's angular velocity, cockpit axes, rad/s.
    dt : float
        Step, s (> 0).
    R_out : (3, 3) array
        Receives the target orientation R_BI.
    omega_out : (3,) array
        Receives the target angular velocity, cockpit axes, rad/s.

    Returns
    -------
    bool
        Whether the joint limits changed the commanded rates.
    """
    q = x[_Q:_Q + 3]
    qd = x[_QD:_QD + 3]
    hp = x[_HP:_HP + 3]
    f_lp = x[_FLP:_FLP + 3]
    orientation_into(q, R_out)
    u_s = -R_out[1, :]  # felt force direction, cockpit axes
    k = 1.0 - math.exp(-par[_LP_C] * dt)
    for i in range(3):
        f_lp[i] += k * (f_I[i] - f_lp[i])
    n_a = math.sqrt(f_lp @ f_lp)
    w = min(1.0, n_a / par[_W_FULL])
    w_par = (w_a @ u_s) * u_s
    w_perp = w_a - w_par
    ws = x[_WS:_WS + 3]
    ec = math.exp(-dt / _CANAL_TAU_S)
    for i in range(3):
        ws[i] = ec * ws[i] + (1.0 - ec) * w_a[i]
    share = 1.0
    if par[_TRADE] > 0.0:
        share = _trade(par, x, w_a, f_lp, n_a, w, dt)
    if par[_ONSET_ANG] > 0.0:
        # hp is the angle the whole onset has turned (d hp/dt = the onset): while it is small
        # the tilt it costs is small too, so what the trade withholds is given back
        small = 1.0 / (1.0 + (hp @ hp) / par[_ONSET_ANG] ** 2)
        share += small * (1.0 - share)
    onset_k = par[_ONSET] * share
    c = par[_ONSET_C]
    e = math.exp(-c * dt)
    omega = np.empty(3)
    for i in range(3):
        hp[i] = e * hp[i] + (1.0 - e) / c * w_perp[i]
        onset = w_perp[i] - c * hp[i]  # HP(w_perp) = s / (s + c) w_perp
        omega[i] = w_par[i] + (1.0 - w) * w_perp[i] + w * onset_k * onset
    if n_a > 1e-3:
        u_a = f_lp / n_a
        axis = np.cross(u_a, u_s)
        s = math.sqrt(axis @ axis)
        ang = math.atan2(s, u_a @ u_s)
        if ang > 1e-9:
            if s < 1e-9:  # opposite: any axis perpendicular to u_s
                axis = np.cross(u_s, np.array([1.0, 0.0, 0.0]))
                if math.sqrt(axis @ axis) < 0.5:
                    axis = np.cross(u_s, np.array([0.0, 0.0, 1.0]))
                s = math.sqrt(axis @ axis)
            # Along the aircraft's own rotation (as the canals see it: less its slow part)
            # where the cockpit turns less than it, a faster tilt is no false rotation: it
            # makes up part of the rotation the cockpit withholds
            behind = 0.0
            for i in range(3):
                behind += (w_a[i] - ws[i] - omega[i]) * axis[i] / s
            limit = par[_TILT_MAX] + min(max(0.0, behind), par[_TILT_ALONG])
            rate = min(par[_TILT_K] * ang, limit, ang / dt)
            for i in range(3):
                omega[i] += w * rate * axis[i] / s
    S = np.empty((3, 3))
    inner_jacobian_into(q, S)
    qd_new = np.empty(3)
    limited = _rates_within(S, omega, qd.copy(), dt, par[_RATE:_RATE + 3],
                            par[_ACC:_ACC + 3], qd_new)
    for i in range(3):
        q[i] += qd_new[i] * dt
        qd[i] = qd_new[i]
    orientation_into(q, R_out)
    inner_jacobian_into(q, S)
    omega_out[:] = S @ qd
    return limited


class PerceptualCueing:
    """Perceptual cueing: felt-force tilt coordination, 1:1 rotation about the felt vertical,
    onset cues, lock-aware joint-rate limiting (module docstring).

    Parameters
    ----------
    params : CueingParams or PerceptualParams, optional
        Only the ``perceptual`` table is used; defaults if omitted.
    limits : AxisLimits, optional, keyword-only
        The machine's joint rate and acceleration limits
        (:meth:`~spheresim.control.shaping.AxisLimits.from_machine`); None: unlimited.

    Notes
    -----
    :meth:`reset` starts on a sample: the cockpit at the aircraft's attitude without heading,
    turned so that the felt force points along the aircraft's specific force, at rest;
    :meth:`step` advances by ``dt``. ``q`` and ``qd`` are the block's own joint angles and
    rates (the inverse kinematics, nearest the previous solution, finds the same angles).
    """

    mode = "perceptual"
    #: Its start may be any orientation (:meth:`reset`'s ``q_start``): the tilt coordination
    #: brings the felt force in from there.
    starts_anywhere = True

    def __init__(self, params: CueingParams | PerceptualParams | None = None, *,
                 limits: Any = None) -> None:
        params = mode_params(params, PerceptualParams, "perceptual")
        self.params = params
        inf = np.full(3, np.inf)
        self._par = PERCEPTUAL.pack(
            onset_scale=params.onset_scale, onset_cutoff_rad_s=params.onset_cutoff_rad_s,
            tilt_gain_rad_s=params.tilt_gain_rad_s,
            tilt_rate_limit_rad_s=math.radians(params.tilt_rate_limit_deg_s),
            sf_weight_full_m_s2=params.sf_weight_full_g * params.gravity_m_s2,
            sf_lowpass_cutoff_rad_s=params.sf_lowpass_cutoff_rad_s,
            onset_trade_s=params.onset_trade_s,
            trade_time_constant_s=params.trade_time_constant_s,
            onset_angle_rad=math.radians(params.onset_angle_deg),
            tilt_along_rotation_rad_s=math.radians(params.tilt_along_rotation_deg_s),
            rate_limit_rad_s=inf if limits is None else limits.rate_rad_s,
            accel_limit_rad_s2=inf if limits is None else limits.accel_rad_s2)
        self._x = np.zeros(len(STATE))
        self._R = np.empty((3, 3))
        self._omega = np.empty(3)
        self._reset = False

    @property
    def q(self) -> np.ndarray | None:
        """The block's joint angles, rad (None before :meth:`reset`)."""
        return self._x[_Q:_Q + 3].copy() if self._reset else None

    @property
    def qd(self) -> np.ndarray:
        """The block's joint rates, rad/s."""
        return self._x[_QD:_QD + 3].copy()

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state (a sample has been seen since construction)."""
        return self._reset

    def _sf_I(self, sample: Any) -> np.ndarray:
        return specific_force_or_unaccelerated_I(sample, gravity_m_s2=self.params.gravity_m_s2)

    def reset(self, sample: Any, *, q_start: np.ndarray | None = None) -> CueTarget:
        """Start on ``sample``; returns the target for it. The cockpit starts at rest turned so
        that the felt force points along the sample's specific force, or at the joint angles
        ``q_start`` (rad) if given (where the machine is, for a live start)."""
        f = self._sf_I(sample)
        self._x[:] = 0.0
        if q_start is None:
            self._x[_Q:_Q + 3] = joint_angles(felt_force_start_orientation(sample, f))
        else:
            q0 = np.asarray(q_start, dtype=float)
            if q0.shape != (3,) or not np.all(np.isfinite(q0)):
                raise InputError(f"q_start = {q_start!r}; expected 3 finite joint angles (rad)")
            self._x[_Q:_Q + 3] = q0
        self._x[_FLP:_FLP + 3] = f
        self._x[_WS:_WS + 3] = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        self._reset = True
        self._R[:] = orientation(self._x[_Q:_Q + 3])
        self._omega[:] = 0.0
        return self._target(sample, limited=False)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        dt = time_step(dt)
        if not self._reset:
            return self.reset(sample)
        w_a = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        f_I = self._sf_I(sample)
        limited = perceptual_step(self._par, self._x, f_I, w_a, dt, self._R, self._omega)
        return self._target(sample, limited=bool(limited), f_I=f_I)

    def _target(self, sample: Any, *, limited: bool, f_I: np.ndarray | None = None
                ) -> CueTarget:
        R_T = self._R.copy()
        omega = self._omega.copy()
        sf_dir = None  # the aircraft's force direction, from the force already validated
        if getattr(sample, "specific_force_body_m_s2", None) is not None:
            f = self._sf_I(sample) if f_I is None else f_I
            n = math.sqrt(float(f @ f))
            sf_dir = readonly_array(f / n if n >= 1e-9 else np.full(3, np.nan))
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=readonly_array(R_T),
            omega_I_rad_s=readonly_array(omega),
            yaw_washout_rad=0.0,
            felt_gravity_I=readonly_array(felt_gravity_direction_I(R_T)),
            aircraft_sf_direction_I=sf_dir,
            tilt_rate_limited=bool(limited),
            mode=self.mode,
        )
