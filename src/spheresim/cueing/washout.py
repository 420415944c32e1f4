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

import numpy as np

from ..model.kinematics import rot_y
from ..rotations import angle_between, exp_so3, log_so3, minimal_rotation
from .attitude import (
    CueTarget,
    P,
    _check_dt,
    _highpass,
    _lowpass2,
    _readonly,
    _residual_heading,
    _sf_direction_or_none,
    _specific_force,
    _unit,
    felt_force_start_orientation,
    felt_gravity_direction_I,
)
from .params import CueingParams, SpecificForceParams, mode_params

__all__ = ["SpecificForceCueing"]

#: |f_lp| (m/s^2) below which the specific force has no usable direction (free fall): hold tilt.
_MIN_SF = 1e-3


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
    :meth:`step` advances by ``dt``. A :meth:`step` without a prior :meth:`reset` resets.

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
        self._lp = _lowpass2(params.sf_lowpass_cutoff_rad_s, params.sf_lowpass_damping, 3)
        self._onset = _highpass(2, params.onset_cutoff_rad_s, params.onset_damping, 3)
        self._T: np.ndarray | None = None
        self._R_prev = np.eye(3)
        self._yaw = 0.0

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state (a sample has been seen since construction)."""
        return self._T is not None

    def _scaled_sf_I(self, sample: Any) -> np.ndarray:
        f = _specific_force(sample)
        k = self.params.acceleration_scale
        if k != 1.0:
            # f = a - g: scale the acceleration a only, keep gravity (body axes).
            R_nb = np.asarray(sample.R_nb, dtype=float)
            f_1g = R_nb.T @ np.array([0.0, 0.0, -self.params.gravity_m_s2])
            f = k * (f - f_1g) + f_1g
        return P @ f

    def reset(self, sample: Any) -> CueTarget:
        """Start on ``sample``; returns the target for it."""
        f = self._scaled_sf_I(sample)
        self._lp.x[:] = 0.0
        self._lp.x[0] = f
        self._onset.x[:] = 0.0
        T = felt_force_start_orientation(sample, f)  # (below _MIN_SF the attitude alone)
        self._T = T
        self._yaw = _residual_heading(T)[0]
        self._R_prev = T.copy()
        return self._target(sample, T, np.zeros(3), limited=False)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        dt = _check_dt(dt)
        if self._T is None:
            return self.reset(sample)
        p = self.params
        # Tilt coordination: low-passed specific force, direction followed at a limited rate.
        f_lp = self._lp.step(self._scaled_sf_I(sample), dt)[0]
        T = self._T
        d = T[1, :]  # base vertical (down) in cockpit axes
        limited = False
        if np.linalg.norm(f_lp) > _MIN_SF:
            d_star = -_unit(f_lp)
            gap = angle_between(d, d_star)
            turn = min(gap, p.tilt_rate_limit_rad_s * dt)
            limited = gap > turn
            if turn > 0.0:
                T = T @ minimal_rotation(d, d_star, turn).T
        # Yaw washout of the tilt rotation: turn about the base vertical (felt gravity unchanged).
        yaw, weight = _residual_heading(T)
        if weight > 0.0:
            correction = -yaw * weight * (1.0 - math.exp(-dt / p.yaw_washout_time_constant_s))
            T = rot_y(correction) @ T
            yaw += correction
        # Re-orthonormalise (one Newton step of the polar decomposition): T is a long product.
        T = 1.5 * T - 0.5 * T @ T.T @ T
        self._T, self._yaw = T, yaw
        # Onset rotations on top, in cockpit axes.
        w_I = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        beta = self._onset.step(p.onset_scale * w_I, dt)[0]
        R_T = T @ exp_so3(beta)
        omega = log_so3(self._R_prev.T @ R_T) / dt
        self._R_prev = R_T
        return self._target(sample, R_T, omega, limited)

    def _target(self, sample: Any, R_T: np.ndarray, omega: np.ndarray, limited: bool) -> CueTarget:
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=_readonly(R_T),
            omega_I_rad_s=_readonly(omega),
            yaw_washout_rad=float(self._yaw),
            felt_gravity_I=_readonly(felt_gravity_direction_I(R_T)),
            aircraft_sf_direction_I=_sf_direction_or_none(sample),
            tilt_rate_limited=bool(limited),
            mode=self.mode,
        )
