"""Attitude-mode motion cueing, the frame map aircraft -> machine, and shared cueing pieces.

Frames (docs/conventions.md): aircraft body axes map to the cockpit (inner) frame by the cyclic
permutation ``x_I = y_body, y_I = z_body, z_I = x_body``, ``v_I = P v_body``; the base frame is
the earth (NED) frame under the same map (``x_B = east, y_B = down, z_B = north``). The
aircraft's orientation in machine frames is therefore ``R_a = P R_nb P^T`` and, with Euler 3-2-1
angles, ``R_a = Ry(heading) Rx(pitch) Rz(roll)``. Gravity is ``+g`` along base y.

Attitude mode
-------------
The cockpit reproduces the aircraft's pitch and roll relative to gravity one to one and its
heading only as a transient::

    R_BI = Ry(-chi_lp) @ R_a

A rotation about the base vertical (base y) does not change the tilt relative to gravity, so the
pilot feels the aircraft's attitude exactly whatever ``chi_lp`` is; and while ``chi_lp`` is
constant the cockpit turns exactly as the aircraft does. ``chi`` is the aircraft's accumulated
rotation about the earth vertical and ``chi_lp = chi - HP(chi)`` its low-frequency part, ``HP``
a high-pass of order 1, ``s / (s + w)``, or 2 (default), ``s^2 / (s^2 + 2 zeta w s + w^2)``, with
the cut-off ``w`` of ``[attitude]`` in the parameters. The cockpit's rotation about the vertical
is then ``HP(chi)``: a heading change shows as a transient that decays with time constant
``1 / w`` (order 2: a steady turn also returns to zero), so the middle ring stays away from its
gimbal lock. At :meth:`AttitudeCueing.reset` ``chi_lp`` starts at the aircraft's heading: the
cockpit starts with the middle ring at zero.

What ``chi`` accumulates, per step:

- the increment of the nose azimuth ``h`` (``R_a = Ry(h) Rx(.) Rz(.)``) taken modulo pi, in
  [-90, 90) deg. Modulo pi because ``Ry(h + pi) Rx(pi - p) Rz(r + pi)`` is the same orientation:
  the azimuth jumps by 180 deg at the top of a loop, and its increment modulo pi does not (a
  loop becomes theta 0 -> 360 deg with psi = phi = 0); with ``sin(psi) = sin(h) cos(p)``, the
  middle ring is at zero when ``h = 0 (mod pi)``;
- where the nose is near the vertical (elevation above 60 deg, fully above 80 deg), where the
  azimuth is undefined, the increment of the integral of the earth-vertical component of the
  angular velocity instead (the vertical component of the rotation vector of
  ``R_a[k] R_a[k-1]^T``), which is smooth there.

The vertical-rate integral alone (smooth everywhere) is not a function of the attitude: a 360
deg aileron roll at 15 deg nose-up pitch returns the attitude but adds ``-2 pi sin(15 deg)`` =
-93 deg to it, which would yaw the cockpit by about 50 deg during the roll and leave it turned
after it. With the azimuth, such a roll is reproduced exactly (``chi_lp`` stays constant).
What the vertical-rate parts leave (the cockpit's azimuth modulo pi departing from the washout's
residual ``HP(chi)``) is brought back with time constant ``heading_drift_time_constant_s``,
faded out likewise near the vertical. For turns about the vertical that difference is zero, so
the heading washout keeps its exact response.

Filters are integrated exactly for a piecewise-constant input (zero-order hold, matrix
exponential), so any ``dt`` (batch, paced real time, tests) gives the same continuous response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np
from scipy.linalg import expm

from ..blocks import Field, Layout, readonly_array, time_step
from ..errors import InputError
from ..model.kinematics import rot_y
from ..rotations import angle_between, log_so3_into, minimal_rotation
from .params import AttitudeParams, CueingParams, mode_params

__all__ = [
    "ATTITUDE",
    "ATTITUDE_STATE",
    "AttitudeCueing",
    "CueTarget",
    "aircraft_orientation_BI",
    "aircraft_specific_force_direction_I",
    "attitude_step",
    "felt_force_start_orientation",
    "felt_gravity_direction_I",
    "specific_force_or_unaccelerated_I",
]

#: Body (or NED) coordinates to cockpit (or base) coordinates: ``v_I = P v_body``.
P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


# ----------------------------------------------------------------------------------------------
# frames and helpers


def aircraft_orientation_BI(R_nb: np.ndarray) -> np.ndarray:
    """The aircraft's orientation in machine frames, ``P R_nb P^T`` (3x3).

    Parameters
    ----------
    R_nb : (3, 3) array
        Aircraft attitude, body -> NED.
    """
    R = np.asarray(R_nb, dtype=float)
    if R.shape != (3, 3):
        raise InputError(f"R_nb: expected a 3x3 rotation matrix, got shape {R.shape}")
    return P @ R @ P.T


def felt_gravity_direction_I(R_BI: np.ndarray) -> np.ndarray:
    """Unit vector of the specific force the pilot feels, in cockpit axes, shape (3,).

    The machine does not translate, so the felt specific force is ``-g``: ``-R_BI^T e_y``
    (``(0, -1, 0)`` upright, the same convention as the aircraft's ``[0, 0, -9.81]`` body
    specific force in level flight).
    """
    R = np.asarray(R_BI, dtype=float)
    if R.shape != (3, 3):
        raise InputError(f"R_BI: expected a 3x3 rotation matrix, got shape {R.shape}")
    return -R[1, :].copy()


def aircraft_specific_force_direction_I(sample: Any) -> np.ndarray:
    """Unit vector of the aircraft's specific force in cockpit axes, shape (3,).

    Parameters
    ----------
    sample : FlightSample-like
        Needs ``specific_force_body_m_s2`` ((3,) array, m/s²).

    Returns
    -------
    (3,) array
        ``P f / |f|``; NaN where the specific force is zero (free fall has no direction).

    Raises
    ------
    InputError
        If the sample has no specific force.
    """
    f = specific_force_body(sample)
    n = float(np.linalg.norm(f))
    if n < 1e-9:
        return np.full(3, np.nan)
    return P @ f / n


def specific_force_or_unaccelerated_I(sample: Any, *, gravity_m_s2: float) -> np.ndarray:
    """The aircraft's specific force in cockpit axes, (3,), m/s^2: the sample's, or for a sample
    without one (attitude-only sources) that of unaccelerated flight, ``R_nb^T (0, 0, -g)``.

    Raises
    ------
    InputError
        If the sample's specific force is not 3 finite numbers.
    """
    f = getattr(sample, "specific_force_body_m_s2", None)
    if f is None:  # unaccelerated flight: the reaction to gravity, in body axes
        f = np.asarray(sample.R_nb, dtype=float).T @ np.array([0.0, 0.0, -gravity_m_s2])
    f = np.asarray(f, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise InputError(f"specific_force_body_m_s2: expected 3 finite numbers (m/s^2), "
                         f"got {f!r}")
    return P @ f


def felt_force_start_orientation(sample: Any, f_I: np.ndarray) -> np.ndarray:
    """Start orientation R_BI of the force-cueing modes on ``sample``: the aircraft's attitude
    without heading, turned (minimal rotation) so that the felt force points along ``f_I``
    (the aircraft's specific force, cockpit axes, m/s^2; ignored below 1e-3)."""
    R_a = aircraft_orientation_BI(sample.R_nb)
    T = rot_y(-_heading_of(sample, R_a)) @ R_a
    if np.linalg.norm(f_I) > 1e-3:
        d, d_star = T[1, :], -_unit(f_I)
        T = T @ minimal_rotation(d, d_star, angle_between(d, d_star)).T
    return T


def specific_force_body(sample: Any) -> np.ndarray:
    """The sample's specific force in the body frame (m/s², (3,)), checked finite; an
    :class:`InputError` saying what to do when the sample has none."""
    f = getattr(sample, "specific_force_body_m_s2", None)
    if f is None:
        raise InputError(
            "the specific-force cueing mode needs the aircraft's specific force, and this flight "
            "sample has none (a CSV flight needs the columns fx_m_s2, fy_m_s2, fz_m_s2); add "
            "them, or use --cueing attitude, which needs only the attitude"
        )
    f = np.asarray(f, dtype=float)
    if f.shape != (3,) or not np.all(np.isfinite(f)):
        raise InputError(
            f"specific_force_body_m_s2: expected 3 finite numbers (m/s^2), got {f!r}"
        )
    return f


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _heading_of(sample: Any, R_a: np.ndarray) -> float:
    """The aircraft's heading (rad): the source's own Euler heading if it has one (defined
    even at pitch +-90 deg, where the matrix alone does not fix it), else from the matrix."""
    eul = getattr(sample, "euler_rad", None)
    if eul is not None:
        return float(np.asarray(eul, dtype=float)[2])
    # R_a = Ry(h) Rx(p) Rz(r): the nose z_I is R_a[:, 2] = (sin h cos p, -sin p, cos h cos p).
    return math.atan2(R_a[0, 2], R_a[2, 2])


#: Horizontal part of the cockpit nose below which a heading correction is off, and above which
#: it is fully on (cos 80 deg, cos 60 deg): the heading is undefined with the nose vertical.
_NOSE_OFF, _NOSE_ON = math.cos(math.radians(80.0)), math.cos(math.radians(60.0))


@nb.njit(cache=True)
def residual_heading(R: np.ndarray) -> tuple[float, float]:
    """Heading of a cockpit orientation modulo pi, in [-pi/2, pi/2), and a weight in [0, 1].

    ``R = Ry(h) Rx(p) Rz(r)`` and ``Ry(h + pi) Rx(pi - p) Rz(r + pi)`` are the same orientation,
    so only ``h`` modulo pi says how far the cockpit is turned about the vertical: with
    ``sin(psi) = sin(h) cos(p)`` the middle ring is at zero when ``h = 0 (mod pi)`` (a cockpit
    upside down in the second half of a loop has ``h = pi`` and ``psi = 0``). The weight fades
    from 1 to 0 as the nose approaches the vertical, where ``h`` is undefined.
    """
    h = math.atan2(R[0, 2], R[2, 2])
    nose = math.hypot(R[0, 2], R[2, 2])
    weight = min(1.0, max(0.0, (nose - _NOSE_OFF) / (_NOSE_ON - _NOSE_OFF)))
    return _wrap_half_pi(h), weight


@nb.njit(cache=True)
def _wrap_half_pi(x: float) -> float:
    """``x`` modulo pi, in [-pi/2, pi/2)."""
    return (x + 0.5 * math.pi) % math.pi - 0.5 * math.pi


# ----------------------------------------------------------------------------------------------
# linear filters


class ZohFilter:
    """``x' = A x + B u`` with ``A`` (2, 2) and ``B`` (2,), shared by the channels of a state
    ``x`` (2, m) held in a block's state row; :meth:`discrete` gives its exact zero-order-hold
    discretisation ``x[k+1] = phi x[k] + gam u[k]`` for a step ``dt`` (:func:`zoh_step`), so
    any ``dt`` (batch, paced real time, tests) gives the same continuous response."""

    def __init__(self, A: np.ndarray, B: np.ndarray) -> None:
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float)
        self._dt: float | None = None
        self._phi = self._gam = np.empty(0)

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(phi, gam)`` for the step ``dt`` (s)."""
        # Cached: the step is almost always the same, and expm costs more than the rest. Time
        # stamps differ in their last bits (t[k] - t[k-1] of a 100 Hz trace takes several
        # values 1e-16 apart), so "the same" is to 1e-9 relative: the discretisation then
        # differs by ~1e-9 of one step's increment, far below anything the filters carry.
        if self._dt is None or abs(dt - self._dt) > 1e-9 * self._dt:
            M = np.zeros((3, 3))
            M[:2, :2] = self.A * dt
            M[:2, 2] = self.B * dt
            E = expm(M)
            self._phi, self._gam, self._dt = E[:2, :2].copy(), E[:2, 2].copy(), dt
        return self._phi, self._gam


@nb.njit(cache=True)
def zoh_step(phi, gam, x, u):
    """``x <- phi x + gam u`` for a filter state ``x`` (2, m) and input ``u`` (m,), in place."""
    for c in range(x.shape[1]):
        x0, x1 = x[0, c], x[1, c]
        x[0, c] = phi[0, 0] * x0 + phi[0, 1] * x1 + gam[0] * u[c]
        x[1, c] = phi[1, 0] * x0 + phi[1, 1] * x1 + gam[1] * u[c]


def highpass(order: int, cutoff: float, damping: float) -> ZohFilter:
    """High-pass ``y = HP(integral of u)`` of an angle whose rate ``u`` is the input; output
    ``y = x[0]``. Order 1: ``s / (s + w)`` (its second state stays zero); order 2:
    ``s^2 / (s^2 + 2 zeta w s + w^2)``.

    Order 2 uses states ``(y, v)`` with ``y' = v + u``, ``v' = -w^2 y - 2 zeta w (v + u)``,
    which is ``y'' + 2 zeta w y' + w^2 y = u'`` without differentiating the input.
    """
    w = cutoff
    if order == 1:
        return ZohFilter(np.array([[-w, 0.0], [0.0, 0.0]]), np.array([1.0, 0.0]))
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * damping * w]])
    B = np.array([1.0, -2.0 * damping * w])
    return ZohFilter(A, B)


def lowpass2(cutoff: float, damping: float) -> ZohFilter:
    """Order-2 low-pass ``w^2 / (s^2 + 2 zeta w s + w^2)``, states ``(y, y')``, output ``x[0]``."""
    w = cutoff
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * damping * w]])
    return ZohFilter(A, np.array([0.0, w * w]))


@nb.njit(cache=True)
def turn_about_vertical_into(angle, R, out):
    """``out = Ry(angle) @ R`` (3, 3): ``R`` turned by ``angle`` (rad) about the base vertical."""
    c, s = math.cos(angle), math.sin(angle)
    for j in range(3):
        r0, r2 = R[0, j], R[2, j]
        out[0, j] = c * r0 + s * r2
        out[1, j] = R[1, j]
        out[2, j] = -s * r0 + c * r2


# ----------------------------------------------------------------------------------------------
# the cue target


@dataclass(frozen=True)
class CueTarget:
    """What the motion cueing asks of the machine at one instant.

    Attributes
    ----------
    t_s : float
        Time of the flight sample, s.
    R_BI : (3, 3) array
        Target cockpit orientation (inner -> base).
    omega_I_rad_s : (3,) array
        Target cockpit angular velocity relative to the base, cockpit axes, rad/s.
    yaw_washout_rad : float
        Rotation about the base vertical the washout has not yet removed, rad (attitude mode:
        the high-passed accumulated vertical rotation; specific-force mode: the heading, modulo
        pi, of the tilt rotation, returning to zero).
    felt_gravity_I : (3,) array
        Unit direction of the specific force the pilot feels, cockpit axes
        (:func:`felt_gravity_direction_I` of ``R_BI``).
    aircraft_sf_direction_I : (3,) array or None
        Unit direction of the aircraft's specific force in cockpit axes, or None if the sample
        has none.
    tilt_rate_limited : bool
        Whether the tilt rate limit bound during this step (specific-force mode only).
    mode : str
        ``"attitude"`` or ``"specific_force"``.
    """

    t_s: float
    R_BI: np.ndarray
    omega_I_rad_s: np.ndarray
    yaw_washout_rad: float
    felt_gravity_I: np.ndarray
    aircraft_sf_direction_I: np.ndarray | None
    tilt_rate_limited: bool
    mode: str


def sf_direction_or_none(sample: Any) -> np.ndarray | None:
    """The aircraft's specific-force direction in the inertial frame (unit, read-only), or
    None when the sample has no specific force (a cue target's ``aircraft_sf_direction_I``)."""
    if getattr(sample, "specific_force_body_m_s2", None) is None:
        return None
    return readonly_array(aircraft_specific_force_direction_I(sample))


# ----------------------------------------------------------------------------------------------
# attitude mode


#: The attitude block's parameter row (``[attitude]`` of defaults.toml): the heading high-pass
#: as a continuous model (its exact discretisation for each step is made by the Python block).
ATTITUDE = Layout("attitude", [
    Field("yaw_washout_A", size=4, unit="1/s, 1/s^2",
          doc="the heading high-pass's state matrix (2 x 2, row-major; order 1: a still 2nd "
              "state)"),
    Field("yaw_washout_B", size=2, unit="-, 1/s", doc="its input vector"),
    Field("heading_drift_time_constant_s", unit="s",
          doc="time constant of the heading drift correction", lower=0.0, lower_open=True),
])
#: The attitude block's state row.
ATTITUDE_STATE = Layout("attitude_state", [
    Field("chi_lp", unit="rad", doc="low-passed rotation about the vertical, mod 2 pi"),
    Field("yaw_x", size=2, unit="rad, rad/s", doc="the heading high-pass's state (output first)"),
    Field("R_a_prev", size=9, doc="the previous sample's aircraft orientation, row-major"),
    Field("h_prev", unit="rad", doc="its residual heading (mod pi)"),
    Field("w_prev", doc="that heading's weight"),
])
_A_YAW, _B_YAW = ATTITUDE.offset("yaw_washout_A"), ATTITUDE.offset("yaw_washout_B")
_TAU_DRIFT = ATTITUDE.offset("heading_drift_time_constant_s")
_CHI, _YAW_X, _RA_PREV, _H_PREV, _W_PREV = (
    ATTITUDE_STATE.offset(n) for n in ("chi_lp", "yaw_x", "R_a_prev", "h_prev", "w_prev"))


@nb.njit(cache=True)
def attitude_step(par, x, R_a, w_a, dt, phi, gam, R_out, omega_out):
    """One step of the attitude law (module docstring), in place.

    Parameters
    ----------
    par : (len(ATTITUDE),) array
        Parameter row.
    x : (len(ATTITUDE_STATE),) array
        State row, advanced by ``dt``.
    R_a : (3, 3) array
        The aircraft's orientation in machine frames (:func:`aircraft_orientation_BI`).
    w_a : (3,) array
        The aircraft's angular velocity, cockpit axes, rad/s.
    dt : float
        Step, s (> 0).
    phi, gam : (2, 2), (2,) arrays
        The heading high-pass discretised for ``dt`` (zero-order hold).
    R_out : (3, 3) array
        Receives the target orientation R_BI.
    omega_out : (3,) array
        Receives the target angular velocity, cockpit axes, rad/s.

    Returns
    -------
    float
        The heading washout's output HP(chi), rad.
    """
    R_prev = x[_RA_PREV:_RA_PREV + 9].reshape(3, 3)
    # Increment of the rotation about the vertical: of the nose azimuth (mod pi) where it is
    # defined, of the vertical-rate integral near the vertical (see the module docstring).
    h, w_h = residual_heading(R_a)
    weight = min(w_h, x[_W_PREV])
    dchi = 0.0
    if weight > 0.0:
        dchi += weight * _wrap_half_pi(h - x[_H_PREV])
    if weight < 1.0:
        v = np.empty(3)
        log_so3_into(R_a @ R_prev.T, v)
        dchi += (1.0 - weight) * v[1]
    u = np.empty(1)
    u[0] = dchi / dt
    yx = x[_YAW_X:_YAW_X + 2].reshape(2, 1)
    y_old = yx[0, 0]
    zoh_step(phi, gam, yx, u)
    y_new = yx[0, 0]
    # chi_lp = chi - HP(chi): advance it by the increment of chi minus that of HP(chi); its
    # rate is u minus HP(chi)' at the new state.
    chi_lp = x[_CHI] + dchi - (y_new - y_old)
    chi_lp_rate = u[0] - (par[_A_YAW] * yx[0, 0] + par[_A_YAW + 1] * yx[1, 0]
                          + par[_B_YAW] * u[0])
    # Drift correction: the cockpit's azimuth (mod pi) should equal the washout's residual;
    # only the vertical-rate parts of chi can make it differ.
    turn_about_vertical_into(-chi_lp, R_a, R_out)
    h_T, w_T = residual_heading(R_out)
    if w_T > 0.0:
        delta = w_T * _wrap_half_pi(h_T - y_new) * (1.0 - math.exp(-dt / par[_TAU_DRIFT]))
        chi_lp += delta
        chi_lp_rate += delta / dt
    # Kept modulo 2 pi so a long flight of turns loses no precision.
    x[_CHI] = chi_lp % (2.0 * math.pi)
    R_prev[:, :] = R_a
    x[_H_PREV], x[_W_PREV] = h, w_h
    turn_about_vertical_into(-x[_CHI], R_a, R_out)
    # omega_T (base) = Ry(-chi_lp) omega_a (base) - chi_lp' e_y; in cockpit axes this is the
    # aircraft's own rate minus chi_lp' times the vertical seen from the aircraft.
    for k in range(3):
        omega_out[k] = w_a[k] - chi_lp_rate * R_a[1, k]
    return y_new


class AttitudeCueing:
    """Attitude replication: pitch and roll one to one, heading as a washed-out transient.

    Parameters
    ----------
    params : CueingParams or AttitudeParams, optional
        Only the ``attitude`` table is used; defaults if omitted.

    Notes
    -----
    See the module docstring for the structure. The block keeps its state between calls:
    :meth:`reset` starts it on a sample, :meth:`step` advances by ``dt`` to the next sample (a
    :meth:`step` without a prior :meth:`reset` resets on that sample). Inputs are any objects
    with the attributes of a ``FlightSample`` (``t_s``, ``R_nb``, ``euler_rad``,
    ``omega_body_rad_s``, optionally ``specific_force_body_m_s2``). The step is one compiled
    law, :func:`attitude_step`, on the :data:`ATTITUDE` row and an :data:`ATTITUDE_STATE` row.
    """

    mode = "attitude"

    def __init__(self, params: CueingParams | AttitudeParams | None = None) -> None:
        params = mode_params(params, AttitudeParams, "attitude")
        self.params = params
        self._yaw = highpass(params.yaw_washout_order, params.yaw_washout_cutoff_rad_s,
                              params.yaw_washout_damping)
        self._par = ATTITUDE.pack(
            yaw_washout_A=self._yaw.A.ravel(), yaw_washout_B=self._yaw.B,
            heading_drift_time_constant_s=params.heading_drift_time_constant_s)
        self._x = np.zeros(len(ATTITUDE_STATE))
        self._R = np.empty((3, 3))
        self._omega = np.empty(3)
        self._yaw_out = 0.0
        self._reset = False

    @property
    def is_reset(self) -> bool:
        """Whether the block has a state (a sample has been seen since construction)."""
        return self._reset

    def reset(self, sample: Any) -> CueTarget:
        """Start on ``sample``: washout at rest, ``chi_lp`` = the aircraft's heading (so the
        cockpit starts with the middle ring at zero). Returns the target for that sample."""
        R_a = aircraft_orientation_BI(sample.R_nb)
        x = self._x
        x[:] = 0.0
        x[_CHI] = _heading_of(sample, R_a)
        x[_RA_PREV:_RA_PREV + 9] = R_a.ravel()
        x[_H_PREV], x[_W_PREV] = residual_heading(R_a)
        self._reset = True
        self._yaw_out = 0.0
        self._R[:] = rot_y(-x[_CHI]) @ R_a
        self._omega[:] = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        return self._target(sample)

    def step(self, sample: Any, dt: float) -> CueTarget:
        """Advance by ``dt`` (s) to ``sample`` and return the cue target for it."""
        dt = time_step(dt)
        if not self._reset:
            return self.reset(sample)
        R_a = aircraft_orientation_BI(sample.R_nb)
        w_a = P @ np.asarray(sample.omega_body_rad_s, dtype=float)
        phi, gam = self._yaw.discrete(dt)
        self._yaw_out = attitude_step(self._par, self._x, R_a, w_a, dt, phi, gam, self._R,
                                      self._omega)
        return self._target(sample)

    def _target(self, sample: Any) -> CueTarget:
        R_T = self._R
        return CueTarget(
            t_s=float(sample.t_s),
            R_BI=readonly_array(R_T),
            omega_I_rad_s=readonly_array(self._omega),
            yaw_washout_rad=float(self._yaw_out),
            felt_gravity_I=readonly_array(felt_gravity_direction_I(R_T)),
            aircraft_sf_direction_I=sf_direction_or_none(sample),
            tilt_rate_limited=False,
            mode=self.mode,
        )
