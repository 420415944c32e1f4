"""Specific-force motion cueing: a classical washout for three unlimited rotations, no translation.

A machine that only rotates about a fixed point can give the pilot one sustained force: gravity,
``-g`` in cockpit axes, whose direction it chooses by tilting the cockpit. The classical washout
(translational channel with tilt coordination, rotational channel with high-passed rates) is
adapted to that:

Tilt coordination (sustained cues)
    The aircraft's specific force in cockpit axes, ``f_I = P f_body``, with its acceleration part
    scaled, ``f_s = k (f - f_1g) + f_1g`` (``f_1g`` = the specific force of unaccelerated flight
    at the same attitude, ``k = acceleration_scale``), passes an order-2 low-pass
    ``w^2 / (s^2 + 2 zeta w s + w^2)``. The cockpit is tilted so that the felt gravity points
    along it: the base vertical seen from the cockpit, ``d = T^T e_y``, is turned towards
    ``-f_lp / |f_lp|`` along the great circle, at most ``tilt_rate_limit`` per second. The tilt
    rotation ``T`` is updated incrementally, ``T <- T Q^T`` with ``Q`` the (limited) minimal
    rotation, about an axis perpendicular to ``d``, i.e. horizontal: it has no singularity,
    also not for a pilot held upside down.
Yaw about the vertical
    Incremental tilting can leave a rotation about the vertical (the path of ``d`` on the
    sphere encloses an area). The heading ``alpha`` of ``T`` in ``T = Ry(alpha) Rx(.) Rz(.)``,
    modulo pi (``alpha = 0 mod pi`` puts the middle ring at zero, as in attitude mode), is
    returned to zero with time constant ``yaw_washout_time_constant_s`` by turning ``T`` about
    the base vertical, which does not change the felt gravity. The correction fades out where
    the heading is not defined (cockpit nose within 80 deg of vertical).
Onset cues (transients)
    The aircraft's angular velocity in cockpit axes, times ``onset_scale``, passes an order-2
    high-pass on its angle, ``beta = s / (s^2 + 2 zeta w s + w^2) * omega`` (a constant rate
    gives an angle that returns to zero), and ``R_BI = T exp([beta]x)``. The onset of a roll,
    pitch or yaw is felt, then washes out while tilt coordination takes over.

So in a steady coordinated turn (specific force along body -z) the cockpit ends upright; under a
sustained longitudinal acceleration ``a`` it ends pitched up by ``atan(a / g)``, reached no
faster than the tilt rate limit; in unaccelerated flight it ends at the attitude-mode target.
The target angular velocity is the mean rate over the last step, ``log(R[k-1]^T R[k]) / dt``.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np

from ..blocks import Field, Layout, readonly_array, time_step
from ..rotations import angle_between, exp_so3_into, log_so3_into, minimal_rotation_into
from .attitude import (
    CueTarget,
    felt_force_start_orientation,
    felt_gravity_direction_I,
    highpass,
    lowpass2,
    residual_heading,
    sf_direction_or_none,
    specific_force_body,
    turn_about_vertical_into,
    zoh_step,
)
from .params import CueingParams, SpecificForceParams, mode_params

__all__ = ["SPECIFIC_FORCE", "SPECIFIC_FORCE_STATE", "SpecificForceCueing",
           "specific_force_step"]

#: |f_lp| (m/s^2) below which the specific force has no usable direction (free fall): hold tilt.
_MIN_SF = 1e-3


#: The specific-force block's parameter row (``[specific_force]`` of defaults.toml).
SPECIFIC_FORCE = Layout("specific_force", [
    Field("acceleration_scale", doc="scale of the acceleration part of the specific force",
          lower=0.0),
    Field("gravity_m_s2", unit="m/s^2", doc="gravity of unaccelerated flight", lower=0.0,
          lower_open=True),
    Field("tilt_rate_limit_rad_s", unit="rad/s", doc="largest tilt-coordination rate",
          lower=0.0),
    Field("yaw_washout_time_constant_s", unit="s",
          doc="time constant returning the tilt's heading to zero", lower=0.0,
          lower_open=True),
    Field("onset_scale", doc="scale of the onset rotations", lower=0.0),
])
#: The specific-force block's state row.
SPECIFIC_FORCE_STATE = Layout("specific_force_state", [
    Field("lp_x", size=6, unit="m/s^2, m/s^3",
          doc="the force low-pass's state (2 x 3, row-major: output, its rate)"),
    Field("onset_x", size=6, unit="rad, rad/s",
          doc="the onset high-pass's state (2 x 3, row-major: angle first)"),
    Field("T", size=9, doc="the tilt rotation, row-major"),
    Field("yaw", unit="rad", doc="the tilt's residual heading (mod pi)"),
    Field("R_prev", size=9, doc="the previous target orientation, row-major"),
])
_K_ACC = SPECIFIC_FORCE.offset("acceleration_scale")
_G = SPECIFIC_FORCE.offset("gravity_m_s2")
_TILT_MAX = SPECIFIC_FORCE.offset("tilt_rate_limit_rad_s")
_TAU_YAW = SPECIFIC_FORCE.offset("yaw_washout_time_constant_s")
_ONSET = SPECIFIC_FORCE.offset("onset_scale")
_LP, _ON, _T, _YAW, _RPREV = (SPECIFIC_FORCE_STATE.offset(n)
                              for n in ("lp_x", "onset_x", "T", "yaw", "R_prev"))


@nb.njit(cache=True)
def _scaled_sf_I(par, f_body, R_nb, out):
    """The aircraft's specific force with its acceleration part scaled, cockpit axes, into
    ``out``: ``f = k (f - f_1g) + f_1g`` (body), ``f_1g = R_nb^T (0, 0, -g)``; then ``P f``."""
    k, g = par[_K_ACC], par[_G]
    f0, f1, f2 = f_body[0], f_body[1], f_body[2]
    if k != 1.0:  # f = a - g: scale the acceleration a only, keep gravity (body axes)
        f0 = k * (f0 + g * R_nb[2, 0]) - g * R_nb[2, 0]
        f1 = k * (f1 + g * R_nb[2, 1]) - g * R_nb[2, 1]
        f2 = k * (f2 + g * R_nb[2, 2]) - g * R_nb[2, 2]
    out[0], out[1], out[2] = f1, f2, f0  # P: x_I = y_b, y_I = z_b, z_I = x_b


@nb.njit(cache=True)
def specific_force_step(par, x, f_body, R_nb, omega_body, dt, phi_lp, gam_lp, phi_on,
                        gam_on, R_out, omega_out):
    """One step of the specific-force law (module docstring), in place.

    Parameters
    ----------
    par : (len(SPECIFIC_FORCE),) array
        Parameter row.
    x : (len(SPECIFIC_FORCE_STATE),) array
        State row, advanced by ``dt``.
    f_body, R_nb, omega_body : (3,), (3, 3), (3,) arrays
        The sample's specific force (body, m/s^2), attitude (body -> NED) and body rates
        (rad/s).
    dt : float
        Step, s (> 0).
    phi_lp, gam_lp, phi_on, gam_on : (2, 2), (2,) arrays
        The force low-pass and the onset high-pass discretised for ``dt`` (zero-order hold).
    R_out : (3, 3) array
        Receives the target orientation R_BI.
    omega_out : (3,) array
        Receives the target angular velocity (mean over the step), cockpit axes, rad/s.

    Returns
    -------
    bool
        Whether the tilt rate limit held the tilt back.
    """
    f_I = np.empty(3)
    _scaled_sf_I(par, f_body, R_nb, f_I)
    # Tilt coordination: low-passed specific force, direction followed at a limited rate.
    lp = x[_LP:_LP + 6].reshape(2, 3)
    zoh_step(phi_lp, gam_lp, lp, f_I)
    T = x[_T:_T + 9].reshape(3, 3)
    n = math.sqrt(lp[0, 0] ** 2 + lp[0, 1] ** 2 + lp[0, 2] ** 2)
    limited = False
    A = np.empty((3, 3))
    if n > _MIN_SF:
        d = T[1, :].copy()  # base vertical (down) in cockpit axes
        d_star = np.empty(3)
        for k in range(3):
            d_star[k] = -lp[0, k] / n
        gap = angle_between(d, d_star)
        turn = min(gap, par[_TILT_MAX] * dt)
        limited = gap > turn
        if turn > 0.0:
            minimal_rotation_into(d, d_star, turn, A)
            T[:, :] = T @ A.T
    # Yaw washout of the tilt rotation: turn about the base vertical (felt gravity unchanged).
    yaw, weight = residual_heading(T)
    if weight > 0.0:
        correction = -yaw * weight * (1.0 - math.exp(-dt / par[_TAU_YAW]))
        turn_about_vertical_into(correction, T, A)
        T[:, :] = A
        yaw += correction
    # Re-orthonormalise (one Newton step of the polar decomposition): T is a long product.
    T[:, :] = 1.5 * T - 0.5 * (T @ T.T) @ T
    x[_YAW] = yaw
    # Onset rotations on top, in cockpit axes.
    on = x[_ON:_ON + 6].reshape(2, 3)
    w_I = np.empty(3)
    w_I[0], w_I[1], w_I[2] = omega_body[1], omega_body[2], omega_body[0]  # P
    for k in range(3):
        w_I[k] *= par[_ONSET]
    zoh_step(phi_on, gam_on, on, w_I)
    exp_so3_into(on[0], A)
    R_out[:, :] = T @ A
    R_prev = x[_RPREV:_RPREV + 9].reshape(3, 3)
    log_so3_into(R_prev.T @ R_out, omega_out)
    for k in range(3):
        omega_out[k] /= dt
    R_prev[:, :] = R_out
    return limited


class SpecificForceCueing:
    """Specific-force cueing: tilt coordination plus onset rotations, yaw washout.

    Parameters
    ----------
    params : CueingParams or SpecificForceParams, optional
        Only the ``specific_force`` table is used; defaults if omitted.

    Notes
    -----
    See the module docstring for the structure. :meth:`reset` starts the block on a sample (low
    pass at steady state, onset filter at rest, the cockpit at the aircraft's attitude without
    heading, turned so that the felt gravity already points along the specific force);
    :meth:`step` advances by ``dt``. A :meth:`step` without a prior :meth:`reset` resets. The
    step is one compiled law, :func:`specific_force_step`, on the :data:`SPECIFIC_FORCE` row and
    a :data:`SPECIFIC_FORCE_STATE` row.

    Raises
    ------
    InputError
        From :meth:`reset` or :meth:`step` when a sample carries no specific force: this mode
        needs it (use the attitude mode otherwise).
    """

    mode = "specific_force"

    def __init__(self, params: CueingParams | SpecificForceParams | None = None) -> None:
        params = mode_params(params, SpecificForceParams, "specific_force")
        self.params = params
        self._lp = lowpass2(params.sf_lowpass_cutoff_rad_s, params.sf_lowpass_damping)
        self._onset = highpass(2, params.onset_cutoff_rad_s, params.onset_damping)
        self._par = SPECIFIC_FORCE.pack(
            acceleration_scale=params.acceleration_scale, gravity_m_s2=params.gravity_m_s2,
            tilt_rate_limit_rad_s=params.tilt_rate_limit_rad_s,
            yaw_washout_time_constant_s=params.yaw_washout_time_constant_s,
            onset_scale=params.onset_scale)
        self._x = np.zeros(len(SPECIFIC_FORCE_STATE))
        self._R = np.empty((3, 3))
        self._omega = np.empty(3)
        self._reset = False

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state (a sample has been seen since construction)."""
        return self._reset

    def _inputs(self, sample: Any) -> tuple[np.ndarray, np.ndarray]:
        return specific_force_body(sample), np.asarray(sample.R_nb, dtype=float)

    def reset(self, sample: Any) -> CueTarget:
        """Start on ``sample``; returns the target for it."""
        f_body, R_nb = self._inputs(sample)
        f = np.empty(3)
        _scaled_sf_I(self._par, f_body, R_nb, f)
        x = self._x
        x[:] = 0.0
        x[_LP:_LP + 3] = f  # the low-pass at steady state on it (its rate row stays zero)
        T = felt_force_start_orientation(sample, f)  # (below _MIN_SF the attitude alone)
        x[_T:_T + 9] = T.ravel()
        x[_YAW] = residual_heading(T)[0]
        x[_RPREV:_RPREV + 9] = T.ravel()
        self._R[:] = T
        self._omega[:] = 0.0
        self._reset = True
        return self._target(sample, limited=False)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        dt = time_step(dt)
        if not self._reset:
            return self.reset(sample)
        f_body, R_nb = self._inputs(sample)
        phi_lp, gam_lp = self._lp.discrete(dt)
        phi_on, gam_on = self._onset.discrete(dt)
        limited = specific_force_step(
            self._par, self._x, f_body, R_nb, np.asarray(sample.omega_body_rad_s, dtype=float),
            dt, phi_lp, gam_lp, phi_on, gam_on, self._R, self._omega)
        return self._target(sample, limited=bool(limited))

    def _target(self, sample: Any, *, limited: bool) -> CueTarget:
        R_T = self._R
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=readonly_array(R_T),
            omega_I_rad_s=readonly_array(self._omega),
            yaw_washout_rad=float(self._x[_YAW]),
            felt_gravity_I=readonly_array(felt_gravity_direction_I(R_T)),
            aircraft_sf_direction_I=sf_direction_or_none(sample),
            tilt_rate_limited=bool(limited),
            mode=self.mode,
        )
