"""Reference shaping: joint targets to references the motors can follow.

:class:`AxisLimits` derives per-axis rate and acceleration limits from the machine description;
:class:`ReferenceShaper` turns a stream of joint targets (from the inverse kinematics) into a
reference ``(q, qd, qdd)`` that never exceeds them, follows a feasible target exactly and says
when it cannot.

Limits (per axis j, from :class:`~spheresim.model.machine.Machine`)
---------------------------------------------------------------
Acceleration::

    qdd_max,j = margin * tau_max,j / max_q (M_jj(q) + n_j^2 J_rotor,j)

with ``tau_max,j = machine.ring_torque_limit[j]`` (N·m at the ring: gear ratio times the
smaller of the motor's peak torque and ``Kt`` times its current limit), ``M_jj(q)`` the diagonal
of :func:`spheresim.model.dynamics.mass_matrix` (the ring's own equivalent inertia with the rings
inside it) and ``n_j^2 J_rotor,j = machine.reflected_rotor_inertia[j]``. ``M`` does not depend
on ``theta``; its maximum is taken over a grid of ``psi`` and ``phi`` covering a full turn
(default step 5 deg, which contains the 0/90/180/270 deg orientations where diagonal inertias
put the extremes). Gravity, damping and the coupling torques of the other rings are left out:
the margin is there for them.

Rate: the ring speed at which the back-EMF still leaves the drive enough voltage to push the
peak current::

    qd_max,j = margin * (V_limit - R I_peak) / (Ke n_j),   I_peak = tau_max,j / (n_j Kt)

(``V_limit`` the drive's voltage limit, ``R`` the armature resistance, ``Ke`` the back-EMF
constant; ``(V - R I) / Ke`` is the motor speed, divided by the gear ratio ``n_j``); for a
servo drive also at most its speed limit over ``n_j``
(:func:`spheresim.model.actuators.rate_limit`).

Shaping
-------
Per axis, a discrete time-optimal tracking law for the double integrator ``qdd = a`` with
``|a| <= qdd_max`` and ``|qd| <= qd_max``, integrated exactly (``a`` constant over a step), in
coordinates relative to a *virtual target* that moves at the target rate estimated from
successive targets (``(r[k] - r[k-1]) / dt``, clipped to the rate limit) and is at ``r[k]`` at the
end of the step: the feed-forward of the target rate. Each step:

1. If a two-step dead-beat landing on the virtual target is within the limits and does not cross
   the target, take its first acceleration: a feasible target is followed exactly, with zero lag
   for a constant-rate target.
2. Otherwise bang-bang: the largest acceleration towards the target that keeps the state inside
   the braking curve ``w^2 / (2 a_max) + w dt / 2 <= distance`` (``w`` the speed relative to
   the target; the ``w dt / 2`` term makes the continuous braking parabola safe in discrete
   time), or full braking when outside it. This accelerates, cruises at the rate limit and
   brakes onto the target without overshoot, then hands over to 1.
3. The acceleration is clipped to the rate limit's reach, then to the acceleration limit (which
   wins if they conflict), so neither limit is ever exceeded.

``capability_exceeded[j]`` is true on a step where the reference departs from the target by more
than ``tolerance_rad``: the target asks more than the machine can do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from ..blocks import Field, Layout, time_step
from ..errors import InputError, MachineError
from ..model.actuators import MotorSet, rate_limit
from ..model.dynamics import RigidModel, mass_matrix
from ..model.machine import Machine

__all__ = ["N_SHAPER", "N_SHAPER_STATE", "SHAPER", "SHAPER_STATE", "AxisLimits",
           "ReferenceShaper", "axis_accel", "shaper_reset", "shaper_step"]


def _positive3(name: str, value: object) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.all(a > 0):
        raise InputError(f"{name} = {value!r}; expected 3 positive finite numbers")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class AxisLimits:
    """Per-axis limits of the shaped reference, joint order (outer, middle, inner).

    Attributes
    ----------
    rate_rad_s : (3,) array
        Largest |joint rate|, rad/s.
    accel_rad_s2 : (3,) array
        Largest |joint acceleration|, rad/s².
    """

    rate_rad_s: np.ndarray
    accel_rad_s2: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_rad_s", _positive3("rate_rad_s", self.rate_rad_s))
        object.__setattr__(self, "accel_rad_s2", _positive3("accel_rad_s2", self.accel_rad_s2))

    @classmethod
    def from_machine(
        cls, machine: Machine, *, margin: float = 0.8, grid_step_deg: float = 5.0
    ) -> AxisLimits:
        """Limits from a machine description (formulas in the module docstring).

        Parameters
        ----------
        machine : Machine
            The machine description.
        margin : float, keyword-only
            Fraction (0, 1] of the motor's capability given to the reference; the rest is left
            for gravity, friction, coupling torques and the feedback controller.
        grid_step_deg : float, keyword-only
            Step (deg) of the grid of ``psi`` and ``phi`` over which the worst-case equivalent
            inertia is sought.

        Raises
        ------
        InputError
            For a margin outside (0, 1] or a bad grid step.
        MachineError
            If a drive cannot push its peak current even at standstill (``V_limit <= R I_peak``).
        """
        if not (isinstance(margin, (int, float)) and 0.0 < margin <= 1.0):
            raise InputError(f"margin = {margin!r}; expected a number in (0, 1]")
        if not (isinstance(grid_step_deg, (int, float)) and 0.0 < grid_step_deg <= 90.0):
            raise InputError(f"grid_step_deg = {grid_step_deg!r}; expected a number in (0, 90]")
        model = RigidModel.from_machine(machine)
        n_grid = max(4, int(math.ceil(360.0 / grid_step_deg)))
        angles = np.arange(n_grid) * (2.0 * math.pi / n_grid)
        psi, phi = np.meshgrid(angles, angles, indexing="ij")  # M does not depend on theta
        grid = np.stack([np.zeros_like(psi), psi, phi], axis=-1).reshape(-1, 3)
        worst = np.diagonal(mass_matrix(model, grid), axis1=-2, axis2=-1).max(axis=0)
        j_eq = worst + machine.reflected_rotor_inertia
        tau = machine.ring_torque_limit
        accel = margin * tau / j_eq

        motors = MotorSet.from_machine(machine)
        n = machine.gear_ratios
        kt = motors.torque_constant
        r = motors.resistance
        v_lim = motors.voltage_limit
        i_peak = tau / (n * kt)
        # Per axis, the ring rate at which the drive can still push the peak current.
        rate_max = np.array([rate_limit(motors.row(j), i_peak[j]) for j in range(3)])
        if np.any(rate_max <= 0):
            j = int(np.argmin(rate_max))
            raise MachineError(
                f"{machine.name}: axis {j}: voltage limit {v_lim[j]:g} V <= R I_peak = "
                f"{r[j] * i_peak[j]:g} V; the drive cannot push the peak current"
            )
        rate = margin * rate_max
        return cls(rate_rad_s=rate, accel_rad_s2=accel)

    @classmethod
    def for_flight(cls, machine: Machine, *, margin: float = 0.8) -> AxisLimits:
        """The limits a flight is shaped to with a person aboard: the motors' capability
        (:meth:`from_machine` with ``margin``) within the pilot's envelope (``[pilot]`` of the
        machine file: rate and acceleration per ring). ``fly``, the batch engine's flights,
        the benchmarks and the live loop (whose supervisor also takes the smaller of its
        shaping limits and the pilot's) all shape to these, so a flight offline is the flight
        live."""
        cap = cls.from_machine(machine, margin=margin)
        return cls(rate_rad_s=np.minimum(cap.rate_rad_s, machine.pilot.rate_rad_s),
                   accel_rad_s2=np.minimum(cap.accel_rad_s2, machine.pilot.accel_rad_s2))


#: The shaper's constant parameters: the per-axis limits (:class:`AxisLimits`).
SHAPER = Layout("shaper", [
    Field("rate_limit", 3, "rad/s", "largest |rate| of the reference", lower=0,
          lower_open=True),
    Field("accel_limit", 3, "rad/s^2", "largest |acceleration| of the reference", lower=0,
          lower_open=True),
])
N_SHAPER = len(SHAPER)

#: The shaper's state, changed in place by :func:`shaper_step`.
SHAPER_STATE = Layout("shaper_state", [
    Field("q", 3, "rad", "reference angle at the end of the last step"),
    Field("qd", 3, "rad/s", "reference rate at the end of the last step"),
    Field("qdd", 3, "rad/s^2", "acceleration over the last step"),
    Field("previous_target", 3, "rad", "the last step's target (for the target rate)"),
    Field("has_previous", unit="-", doc="1 once a target has been seen", lower=0, upper=1),
])
N_SHAPER_STATE = len(SHAPER_STATE)
_S_VMAX, _S_AMAX = SHAPER.offset("rate_limit"), SHAPER.offset("accel_limit")
_X_Q, _X_QD, _X_QDD = (SHAPER_STATE.offset(n) for n in ("q", "qd", "qdd"))
_X_PREV, _X_HAS = SHAPER_STATE.offset("previous_target"), SHAPER_STATE.offset("has_previous")


@nb.njit(cache=True)
def shaper_reset(st, xo, q0, qd0):
    """The shaper state at offset ``xo`` of ``st`` (:data:`SHAPER_STATE`) at ``q0`` (rad)
    with rate ``qd0`` (rad/s), no target seen."""
    for i in range(N_SHAPER_STATE):
        st[xo + i] = 0.0
    for j in range(3):
        st[xo + _X_Q + j] = q0[j]
        st[xo + _X_QD + j] = qd0[j]


@nb.njit(cache=True, inline="always")
def shaper_step(s, so, tgt, dt, st, xo):
    """One shaping step (the module docstring's algorithm) of ``dt`` (s) towards ``tgt`` (3,,
    rad, the target at the end of the step): the shaper row at offset ``so`` of ``s``
    (:data:`SHAPER`), its state at offset ``xo`` of ``st`` (:data:`SHAPER_STATE`) advanced in
    place. (Offsets rather than slices, as the actuator laws take theirs: the prefilter keeps
    both inside its own row and state. Inlined into its callers, like the control laws.)"""
    has_prev = st[xo + _X_HAS] != 0.0
    for j in range(3):
        vmax, amax = s[so + _S_VMAX + j], s[so + _S_AMAX + j]
        rk = tgt[j]
        rp = st[xo + _X_PREV + j] if has_prev else rk
        rd = min(vmax, max(-vmax, (rk - rp) / dt))  # the virtual target's rate
        x, v = st[xo + _X_Q + j], st[xo + _X_QD + j]
        a = axis_accel(x - (rk - rd * dt), v - rd, v, amax, vmax, dt)
        st[xo + _X_Q + j] = x + v * dt + 0.5 * a * dt * dt
        st[xo + _X_QD + j] = v + a * dt
        st[xo + _X_QDD + j] = a
        st[xo + _X_PREV + j] = rk
    st[xo + _X_HAS] = 1.0


class ReferenceShaper:
    """Rate- and acceleration-limited second-order tracking of joint targets, per axis: the
    compiled :func:`shaper_step` on its row (:data:`SHAPER`, packed once) and state.

    Parameters
    ----------
    limits : AxisLimits
        The per-axis limits.
    q0 : (3,) array, optional
        Initial reference (rad), at rest; zeros if omitted.
    tolerance_rad : float, keyword-only
        Departure from the target (rad) above which ``capability_exceeded`` is set.

    Attributes
    ----------
    q, qd, qdd : (3,) arrays
        The reference after the last step: angle (rad) and rate (rad/s) at the end of the step,
        and the (constant) acceleration over that step (rad/s²).
    capability_exceeded : (3,) bool array
        Per axis, whether at the end of the last step the reference departed from the target by
        more than ``tolerance_rad``.

    Notes
    -----
    The algorithm is in the module docstring. ``q`` is the exact integral of ``qd`` and ``qdd``
    (piecewise-constant acceleration), so a controller may use all three consistently.
    """

    def __init__(
        self,
        limits: AxisLimits,
        q0: np.ndarray | None = None,
        *,
        tolerance_rad: float = math.radians(0.5),
    ) -> None:
        if not isinstance(limits, AxisLimits):
            raise InputError(f"limits: expected AxisLimits, got {type(limits).__name__}")
        if not (isinstance(tolerance_rad, (int, float)) and tolerance_rad > 0):
            raise InputError(f"tolerance_rad = {tolerance_rad!r}; expected a positive number")
        self.limits = limits
        self.tolerance_rad = float(tolerance_rad)
        self.row = SHAPER.pack(rate_limit=limits.rate_rad_s, accel_limit=limits.accel_rad_s2)
        self.state = np.zeros(N_SHAPER_STATE)
        self.reset(q0)

    def reset(self, q0: np.ndarray | None = None, qd0: np.ndarray | None = None) -> None:
        """Restart at ``q0`` (rad) with rate ``qd0`` (rad/s; zero if omitted)."""
        q = np.zeros(3) if q0 is None else np.array(q0, dtype=float)
        qd = np.zeros(3) if qd0 is None else np.array(qd0, dtype=float)
        for name, a in (("q0", q), ("qd0", qd)):
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise InputError(f"{name}: expected 3 finite numbers, got {a!r}")
        shaper_reset(self.state, 0, q, qd)
        self.capability_exceeded = np.zeros(3, dtype=bool)

    @property
    def q(self) -> np.ndarray:
        return self.state[_X_Q:_X_Q + 3].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.state[_X_QD:_X_QD + 3].copy()

    @property
    def qdd(self) -> np.ndarray:
        return self.state[_X_QDD:_X_QDD + 3].copy()

    def step(self, q_target: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance by ``dt`` (s) towards ``q_target`` (rad, the target at the end of the step).

        Returns
        -------
        q_ref, qd_ref, qdd_ref : (3,) arrays
            Angle (rad) and rate (rad/s) at the end of the step; acceleration (rad/s²) over it.
        """
        dt = time_step(dt)
        r = np.ascontiguousarray(q_target, dtype=float)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise InputError(f"q_target: expected 3 finite joint angles (rad), got {q_target!r}")
        shaper_step(self.row, 0, r, dt, self.state, 0)
        self.capability_exceeded = np.abs(self.state[_X_Q:_X_Q + 3] - r) > self.tolerance_rad
        return self.q, self.qd, self.qdd

    def step_segment(self, q_target: np.ndarray, dt: float, seg: np.ndarray) -> None:
        """:meth:`step`, written as a playback segment into ``seg`` (3, 3): the angle (rad) and
        rate (rad/s) before the step and the acceleration (rad/s²) over it; no arrays made
        (:func:`shaper_segment`; the live chain's per-sample call)."""
        dt = time_step(dt)
        r = np.ascontiguousarray(q_target, dtype=float)
        if r.shape != (3,):
            raise InputError(f"q_target: expected 3 finite joint angles (rad), got {q_target!r}")
        cap = self.capability_exceeded
        if cap.shape != (3,) or cap.dtype != np.bool_:
            cap = self.capability_exceeded = np.zeros(3, dtype=bool)
        if not shaper_segment(self.row, self.state, r, dt, self.tolerance_rad, seg, cap):
            raise InputError(f"q_target: expected 3 finite joint angles (rad), got {q_target!r}")


@nb.njit(cache=True)
def shaper_segment(s, st, tgt, dt, tol, seg, cap) -> bool:
    """:func:`shaper_step` (row ``s``, state ``st`` at offset 0) as a playback segment: ``seg``
    (3, 3) gets the angle and rate before the step (rad, rad/s) and its acceleration (rad/s²),
    ``cap`` (3,) bool whether the end of the step departs from ``tgt`` (rad) by more than
    ``tol`` (rad). Returns False, changing nothing, if ``tgt`` is not finite."""
    for j in range(3):
        if not math.isfinite(tgt[j]):
            return False
    for j in range(3):
        seg[0, j] = st[_X_Q + j]
        seg[1, j] = st[_X_QD + j]
    shaper_step(s, 0, tgt, dt, st, 0)
    for j in range(3):
        seg[2, j] = st[_X_QDD + j]
        cap[j] = abs(st[_X_Q + j] - tgt[j]) > tol
    return True


@nb.njit(cache=True, inline="always")
def segment_value(q0: float, v0: float, a: float, tau: float, r: float) -> tuple:
    """The playback of one axis of a shaped segment (start angle ``q0`` rad, start rate ``v0``
    rad/s, constant acceleration ``a`` rad/s², in the segment's own time) at ``tau`` s into it,
    played at speed ``r``: angle, rate and acceleration in loop time, ``q0 + v0 tau + a tau²/2``,
    ``r (v0 + a tau)``, ``r² a``. The one copy of this law: the real-time playback
    (:func:`segment_point`), the batch engine's loop and the benchmark's tick call it."""
    return q0 + v0 * tau + 0.5 * a * tau * tau, r * (v0 + a * tau), (r * r) * a


@nb.njit(cache=True)
def segment_point(seg: np.ndarray, tau: float, r: float, out: np.ndarray) -> None:
    """A shaped segment ``seg`` (3, 3: start angles, start rates, accelerations, as
    :func:`shaper_segment` writes it) played at ``tau`` s into it at speed ``r``: ``out`` (3, 3)
    gets the angles (rad), rates (rad/s) and accelerations (rad/s²) of :func:`segment_value`."""
    for j in range(3):
        out[0, j], out[1, j], out[2, j] = segment_value(seg[0, j], seg[1, j], seg[2, j], tau, r)


@nb.njit(cache=True)
def axis_accel(e: float, w: float, v: float, amax: float, vmax: float, h: float) -> float:
    """Acceleration for one step of one axis (compiled; :func:`shaper_step` and the runtime's
    reference guard call this one law).

    ``e``, ``w``: position and velocity relative to the virtual target at the start of the
    step; ``v``: absolute velocity; limits ``amax``, ``vmax``; step ``h``.
    """
    # 1. Two-step dead-beat landing (e = w = 0 after two steps), if feasible and monotone.
    a1 = -e / (h * h) - 1.5 * w / h
    a2 = e / (h * h) + 0.5 * w / h
    e1 = e + w * h + 0.5 * a1 * h * h
    if abs(a1) <= amax and abs(a2) <= amax and abs(v + a1 * h) <= vmax and e * e1 >= 0.0:
        return a1
    # 2. Bang-bang inside the discrete-safe braking curve, in the frame where the target is
    #    ahead (distance dist >= 0, speed towards it ww).
    s = -1.0 if e > 0.0 or (e == 0.0 and w > 0.0) else 1.0
    dist, ww = -s * e, s * w
    arg = amax * amax * h * h + 2.0 * amax * (dist - 0.5 * ww * h)
    if arg >= 0.0:
        a_rel = (-amax * h + math.sqrt(arg) - ww) / h
    else:
        a_rel = -amax
    a = s * min(amax, max(-amax, a_rel))
    # 3. Rate limit within reach of this step, then the acceleration limit (which wins).
    a = min((vmax - v) / h, max((-vmax - v) / h, a))
    return min(amax, max(-amax, a))
