"""Jerk-limited joint motions of the supervisor: homing, parking and the soft start.

Home
----
Every ring turns without end, so *home* on an axis is any multiple of 2 pi: :func:`nearest_home`
picks, per axis, the multiple nearest the point where the ring comes to rest when it brakes now,
so the machine goes home the shortest way round (a ring at 350 deg parks at 360 deg, not at 0).
With angle limits, only multiples inside the limits count.

Stop, then return (:class:`HomePath`)
-------------------------------------
A homing or parking motion starts from whatever state the reference is in: any angle, a rate up
to the hard limit, an acceleration up to the hard limit, possibly *away* from home. It is planned
once, when the motion starts, in two phases with the online trajectory generator `ruckig`
(time-optimal, jerk-limited, from an arbitrary start state to a target state; Berscheid & Kröger,
"Jerk-limited real-time trajectory generation with arbitrary target states", RSS 2021):

1. **brake**: every axis to rest as fast as its braking limits allow (ruckig's velocity
   interface, target rate and acceleration zero, each axis on its own). An acceleration away
   from home is first brought to zero at the jerk limit, so the rate grows by at most
   ``a0^2 / (2 j)`` before it falls; an acceleration beyond the braking limit is brought
   within it. Where that growth would pass the hard rate limit (a start at nearly full rate,
   still accelerating: no path within the jerk limit can then stay within the rate), the axis
   brakes at the least jerk that keeps the rate within it (:func:`braking_jerk`).
2. **return**: from rest at the stop point to the home nearest it (``|home - stop| <= pi`` per
   axis without angle limits), all axes arriving together (ruckig's position interface, time
   synchronisation) within the homing rate, acceleration and jerk budget.

So the path can never run away: phase 1 only brakes, phase 2 starts at rest and never leaves the
homing budget, and the durations have closed-form bounds (:meth:`HomePath.duration_bound`): per
axis ``|a0|/j + v1/a_b + a_b/j`` for the stop (``v1 = |v0| + a0^2/(2j)``, ``j`` the braking
jerk; the time of the
feasible profile "acceleration to zero, ramp to ``-a_b``, hold, ramp out", which the
time-optimal one cannot exceed), and ``d/V + 2 V/A + 4 A/J`` for the return over ``d`` at
``(V, A, J)`` (the time-optimal rest-to-rest S-curve takes ``d/V + V/A + A/J`` when it reaches
``V``; ``2 v_p/A + 2 A/J`` with a peak rate ``v_p < V`` when it reaches only ``A``; ``4 tau``
with ``tau <= A/J`` when it reaches neither; ``d/V + 2 sqrt(V/J)`` when ``V < A^2/J``: each
within the bound). A plan ruckig reports as failed, or
that does not end at rest at home, raises :class:`PlanError`; the supervisor e-stops on it
(never a silent fallback).

Why ruckig and not a hand-written planner: the quintic this replaced searched its duration and
gave up silently when the start state accelerated away (issue 9: 12.9 turns at the hard rate
limit). Time-optimal jerk-limited planning from arbitrary states is exactly what ruckig solves
in closed form, with a result code for every failure. Cost (``spheresim bench``, section
``planning``; the project's loaded 2-core VM): a ruckig calculation ~1-2 µs, a whole
:class:`HomePath` (two plans and their trajectory objects, whose allocation dominates) ~0.2 ms
median, once per motion; its trajectories are evaluated by the compiled
:func:`~.rtcore.traj_point` (ruckig's own expressions, well under a microsecond inside the tick).

Soft start
----------
:class:`SoftStart` blends from an anchor (home, or where a hold left the reference; a moving
one first brakes to rest along a jerk-limited ruckig plan) to a moving live reference ``L(t)``:
``r = a + s(tau) (L - a)`` with the quintic smoothstep
``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` over the ramp time, whose first and second derivatives
vanish at both ends, so the reference leaves the anchor and joins the live reference without a
jump in rate or acceleration. Rate ``r' = s' (L - a) + s L'``, acceleration
``r'' = s'' (L - a) + 2 s' L' + s L''``. The ramp time is chosen from the initial distance so
that the blend's own part stays within a rate/acceleration budget; the supervisor's reference
guard enforces the hard limits on the sum whatever happens. Why not ruckig here: its target is
a fixed state, and a chase of a target moving at the limits with the same limits never catches
it; the convex blend reaches the live reference at a fixed time by construction, and its own
part (``s'''`` times the distance) is jerk-limited.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import (  # compiled, no stubs: Any (see [tool.mypy] in pyproject.toml)
    ControlInterface,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from . import rtcore

__all__ = ["JERK_CAP_RAD_S3", "HomePath", "KinematicLimits", "PlanError", "SoftStart",
           "braking_jerk", "nearest_home", "smoothstep"]

_TWO_PI = 2.0 * math.pi


class PlanError(RuntimeError):
    """A motion could not be planned (ruckig reported an error, or the plan is not what was
    asked for). The supervisor e-stops on it."""


def _vec(name: str, value, *, positive: bool) -> np.ndarray:
    a = np.array(value, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or (positive and not np.all(a > 0)):
        want = "3 positive finite numbers" if positive else "3 finite numbers"
        raise PlanError(f"{name} = {value!r}; expected {want}")
    return a


@dataclass(frozen=True)
class KinematicLimits:
    """Per-axis limits of a planned motion (joint order outer, middle, inner).

    Attributes
    ----------
    rate_rad_s, accel_rad_s2, jerk_rad_s3 : (3,) arrays
        Largest |rate| (rad/s), |acceleration| (rad/s²) and |jerk| (rad/s³).
    """

    rate_rad_s: np.ndarray
    accel_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray

    def __post_init__(self) -> None:
        for name in ("rate_rad_s", "accel_rad_s2", "jerk_rad_s3"):
            object.__setattr__(self, name, _vec(name, getattr(self, name), positive=True))

    def scaled(self, rate: float = 1.0, accel: float = 1.0, jerk: float = 1.0) -> KinematicLimits:
        """A copy with each limit multiplied by a factor."""
        return KinematicLimits(self.rate_rad_s * rate, self.accel_rad_s2 * accel,
                               self.jerk_rad_s3 * jerk)


def nearest_home(q: np.ndarray, qd: np.ndarray | None = None, *,
                 accel_rad_s2: np.ndarray | None = None,
                 angle_min_rad: np.ndarray | None = None,
                 angle_max_rad: np.ndarray | None = None) -> np.ndarray:
    """Per axis, the multiple of 2 pi nearest the braking point of ``(q, qd)`` (rad).

    Parameters
    ----------
    q, qd : (3,) arrays
        Joint angles (rad, unwrapped) and rates (rad/s; zero if omitted).
    accel_rad_s2 : (3,) array, optional
        Deceleration used for the braking point (rad/s²); without it the braking point is ``q``.
    angle_min_rad, angle_max_rad : (3,) arrays, optional
        Angle limits; the home is chosen among the multiples of 2 pi inside them.

    Raises
    ------
    ValueError
        If an axis' limits contain no multiple of 2 pi.
    """
    q = np.asarray(q, dtype=float)
    stop = q.copy()
    if qd is not None and accel_rad_s2 is not None:
        qd = np.asarray(qd, dtype=float)
        stop = q + qd * np.abs(qd) / (2.0 * np.asarray(accel_rad_s2, dtype=float))
    home = _TWO_PI * np.round(stop / _TWO_PI)
    if angle_min_rad is not None or angle_max_rad is not None:
        lo = np.full(3, -np.inf) if angle_min_rad is None else np.asarray(angle_min_rad, float)
        hi = np.full(3, np.inf) if angle_max_rad is None else np.asarray(angle_max_rad, float)
        for j in range(3):
            k_lo = math.ceil(lo[j] / _TWO_PI) if math.isfinite(lo[j]) else -math.inf
            k_hi = math.floor(hi[j] / _TWO_PI) if math.isfinite(hi[j]) else math.inf
            if k_lo > k_hi:
                raise ValueError(f"axis {j}: the angle limits [{lo[j]}, {hi[j]}] rad contain no "
                                 "multiple of 2 pi (no home position)")
            k = min(max(round(stop[j] / _TWO_PI), k_lo), k_hi)
            home[j] = _TWO_PI * k
    return home + 0.0  # no negative zeros


#: The quintic smoothstep and its derivatives (compiled; the soft start's law).
smoothstep = rtcore.smoothstep


# Ruckig's result codes that mean "a trajectory was calculated".
_OK = (Result.Working, Result.Finished)


def _plan(inp: InputParameter, what: str) -> Trajectory:
    tr = Trajectory(3)
    try:
        res = Ruckig(3).calculate(inp, tr)
    except (RuckigError, RuntimeError, ValueError) as exc:  # ruckig raises on some inputs
        raise PlanError(f"{what}: ruckig failed ({exc})") from None
    if res not in _OK:
        raise PlanError(f"{what}: ruckig returned {res.name}")
    if not (math.isfinite(tr.duration) and tr.duration >= 0.0):
        raise PlanError(f"{what}: ruckig returned a duration of {tr.duration} s")
    return tr


#: Largest braking jerk (rad/s³) :func:`braking_jerk` may ask for: an acceleration of 10 rad/s²
#: removed in 0.1 ms, i.e. the step the reference guard would otherwise make.
JERK_CAP_RAD_S3 = 1e5


def braking_jerk(qd0, qdd0, brake: KinematicLimits) -> np.ndarray:
    """Per axis, the jerk (rad/s³) the braking phase uses: the limit, or, where bringing the
    start acceleration to zero at the limit would carry the rate beyond ``brake.rate_rad_s``
    (``s v0 + a0^2 / (2 j) > V`` with ``s = sign(a0)``), the least jerk that keeps it within:
    ``a0^2 / (2 (V - s v0))`` (capped at :data:`JERK_CAP_RAD_S3`). Such a start state (rate
    near the limit and still accelerating, which the reference guard allows as it is not
    jerk-limited) cannot be stopped within both the rate and the jerk limit; the rate limit is
    the one kept."""
    v0 = np.asarray(qd0, dtype=float)
    a0 = np.asarray(qdd0, dtype=float)
    J, V = brake.jerk_rad_s3, brake.rate_rad_s
    room = V - np.sign(a0) * v0  # rate left before the limit, in the direction of a0
    need = np.divide(a0 * a0, 2.0 * room, out=np.full(3, np.inf), where=room > 0)
    # Within the rate at the limit jerk, judged as the docstring states it (at the rate limit
    # with an acceleration of 1e-16 the overshoot a0^2 / (2 J) is below the rate's last bit,
    # where room = 0 would otherwise ask for the cap).
    fits = np.sign(a0) * v0 + a0 * a0 / (2.0 * J) <= V
    need = np.where((a0 == 0.0) | fits, 0.0, need)
    return np.maximum(J, np.minimum(need * (1.0 + 1e-9), JERK_CAP_RAD_S3))


def _brake_plan(q0: np.ndarray, qd0: np.ndarray, qdd0: np.ndarray, brake: KinematicLimits
                ) -> tuple[Trajectory, float, np.ndarray]:
    """Every axis from ``(q0, qd0, qdd0)`` to rest on its own, time-optimally (ruckig's velocity
    interface) at :func:`braking_jerk`; returns the trajectory, its duration (s) and the stop
    point (rad)."""
    inp = InputParameter(3)
    inp.control_interface = ControlInterface.Velocity
    inp.synchronization = Synchronization.No
    inp.current_position = q0.tolist()
    inp.current_velocity = qd0.tolist()
    inp.current_acceleration = qdd0.tolist()
    inp.target_velocity = [0.0] * 3
    inp.target_acceleration = [0.0] * 3
    inp.max_velocity = brake.rate_rad_s.tolist()
    inp.max_acceleration = brake.accel_rad_s2.tolist()
    inp.max_jerk = braking_jerk(qd0, qdd0, brake).tolist()
    tr = _plan(inp, "braking")
    dur = float(tr.duration)
    stop, v, a = tr.at_time(dur)
    if not (np.all(np.abs(v) <= 1e-9 * (1.0 + np.abs(qd0)))
            and np.all(np.abs(a) <= 1e-9 * (1.0 + np.abs(qdd0)))):
        raise PlanError(f"braking: the plan ends at rate {v} rad/s, acceleration {a} rad/s², "
                        "not at rest")
    return tr, dur, np.array(stop, dtype=float)


class HomePath:
    """Brake to rest, then return home (see the module docstring).

    Parameters
    ----------
    t0 : float
        Start time (s).
    q0, qd0, qdd0 : (3,) arrays
        Start angle (rad), rate (rad/s) and acceleration (rad/s²): any finite state.
    brake : KinematicLimits
        Limits of phase 1 (braking): its acceleration and jerk, and the hard rate limit it keeps
        to (:func:`braking_jerk`).
    move : KinematicLimits
        Limits of phase 2 (from rest to home): the homing budget.
    angle_min_rad, angle_max_rad : (3,) arrays, optional
        Angle limits: the home is chosen among the multiples of 2 pi inside them.

    Attributes
    ----------
    stop : (3,) array
        Where phase 1 comes to rest (rad).
    home : (3,) array
        The goal: per axis the multiple of 2 pi nearest ``stop`` (rad).
    brake_s, return_s, duration_s : float
        Durations of phase 1, phase 2 and both (s).

    Raises
    ------
    PlanError
        On a non-finite start state or limits, or a plan ruckig reports as failed, or one that
        does not end at rest at home.
    """

    def __init__(self, t0: float, q0, qd0, qdd0, *, brake: KinematicLimits,
                 move: KinematicLimits, angle_min_rad=None, angle_max_rad=None) -> None:
        self.t0 = float(t0)
        self.q0 = _vec("q0", q0, positive=False)
        self.qd0 = _vec("qd0", qd0, positive=False)
        self.qdd0 = _vec("qdd0", qdd0, positive=False)
        self.brake_limits, self.move_limits = brake, move
        # Phase 1: every axis to rest on its own, as fast as it can.
        self._brake, self.brake_s, self.stop = _brake_plan(self.q0, self.qd0, self.qdd0, brake)
        try:
            self.home = nearest_home(self.stop, angle_min_rad=angle_min_rad,
                                     angle_max_rad=angle_max_rad)
        except ValueError as exc:
            raise PlanError(str(exc)) from None
        # Phase 2: from rest at the stop point to home, all axes together (position interface).
        inp = InputParameter(3)
        inp.synchronization = Synchronization.Time
        inp.current_position = self.stop.tolist()
        inp.current_velocity = [0.0] * 3
        inp.current_acceleration = [0.0] * 3
        inp.target_position = self.home.tolist()
        inp.target_velocity = [0.0] * 3
        inp.target_acceleration = [0.0] * 3
        inp.max_velocity = move.rate_rad_s.tolist()
        inp.max_acceleration = move.accel_rad_s2.tolist()
        inp.max_jerk = move.jerk_rad_s3.tolist()
        self._return = _plan(inp, "return home")
        self.return_s = float(self._return.duration)
        end = np.array(self._return.at_time(self.return_s)[0])
        if not np.all(np.abs(end - self.home) <= 1e-9 * (1.0 + np.abs(self.home))):
            raise PlanError(f"return home: the plan ends at {end} rad, not at home {self.home}")
        self.duration_s = self.brake_s + self.return_s
        #: The path packed for the compiled evaluation (:func:`~.rtcore.home_path_point`).
        self.packed = self._pack()

    @staticmethod
    def duration_bound(qd0, qdd0, distance_rad, *, brake: KinematicLimits,
                       move: KinematicLimits) -> float:
        """Upper bound (s) of :attr:`duration_s` from closed forms (module docstring).

        Parameters
        ----------
        qd0, qdd0 : (3,) arrays
            Start rate (rad/s) and acceleration (rad/s²).
        distance_rad : (3,) array
            ``|home - stop|`` per axis (at most pi without angle limits).
        """
        jb, ab = braking_jerk(qd0, qdd0, brake), brake.accel_rad_s2
        v0, a0 = np.abs(np.asarray(qd0, float)), np.abs(np.asarray(qdd0, float))
        v1 = v0 + a0 * a0 / (2.0 * jb)
        # An acceleration beyond the braking limit is first brought within it (jerk-limited).
        t_brake = a0 / jb + v1 / ab + ab / jb
        d = np.abs(np.asarray(distance_rad, float))
        V, A, J = move.rate_rad_s, move.accel_rad_s2, move.jerk_rad_s3
        t_ret = np.where(d > 0, d / V + 2.0 * V / A + 4.0 * A / J, 0.0)
        return float(np.max(t_brake) + np.max(t_ret))

    @property
    def t_end(self) -> float:
        """Time (s) the path reaches home."""
        return self.t0 + self.duration_s

    def done(self, t: float) -> bool:
        """Whether the path has ended at time ``t``."""
        return t >= self.t_end

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angle (rad), rate (rad/s) and acceleration (rad/s²) at time ``t`` (s); the start
        state before ``t0``, rest at home after the end (the compiled
        :func:`~.rtcore.home_path_point` on :attr:`packed`, the law the steady tick flies)."""
        if self.packed is None:  # a plan the packer does not know (never seen): ruckig's own
            s = t - self.t0
            if s <= 0.0:
                return self.q0.copy(), self.qd0.copy(), self.qdd0.copy()
            if s < self.brake_s:
                q, v, a = self._brake.at_time(s)
            elif s < self.duration_s:
                q, v, a = self._return.at_time(s - self.brake_s)
            else:
                return self.home.copy(), np.zeros(3), np.zeros(3)
            return np.array(q), np.array(v), np.array(a)
        out = np.empty((3, 3))
        rtcore.home_path_point(self.packed, float(t), out)
        return out[0], out[1], out[2]

    def _pack(self) -> np.ndarray | None:
        """The path as the compiled law's (3, HP_WIDTH) row (None if ruckig's trajectory has
        parts :func:`~.rtcore.pack_ruckig` does not know)."""
        b, r = rtcore.pack_ruckig(self._brake), rtcore.pack_ruckig(self._return)
        if b is None or r is None:
            return None
        hp = np.zeros((3, rtcore.HP_WIDTH))
        hp[:, rtcore.HP_T0] = self.t0
        hp[:, rtcore.HP_BRAKE] = self.brake_s
        hp[:, rtcore.HP_DUR] = self.duration_s
        hp[:, rtcore.HP_Q0] = self.q0
        hp[:, rtcore.HP_QD0] = self.qd0
        hp[:, rtcore.HP_QDD0] = self.qdd0
        hp[:, rtcore.HP_HOME] = self.home
        hp[:, rtcore.HP_TR1:rtcore.HP_TR2] = b
        hp[:, rtcore.HP_TR2:rtcore.HP_WIDTH] = r
        return hp


class SoftStart:
    """Blend from an anchor to a live reference over ``duration_s`` (module docstring).

    The anchor is where the reference is when the soft start begins. At rest (home) it stays
    there; moving (after a hold, or a new stream) it brakes to rest along a jerk-limited ruckig
    plan ``A(t)`` (as phase 1 of :class:`HomePath`), and the blend
    ``r = A + s (L - A)`` starts exactly in the reference's state: ``r(t0) = q0``,
    ``r'(t0) = qd0``, ``r''(t0) = qdd0``.

    Parameters
    ----------
    t0 : float
        Start time (s).
    anchor : (3,) array
        Where the reference starts (rad).
    live_q : (3,) array
        The live reference at ``t0`` (rad): with the anchor's stop point it sets the ramp time.
    rate_budget, accel_budget : (3,) arrays
        Rate (rad/s) and acceleration (rad/s²) the blend's own part may use.
    min_duration_s : float
        Shortest ramp (s).
    anchor_rate, anchor_accel : (3,) arrays, optional
        The reference's rate (rad/s) and acceleration (rad/s²) at ``t0`` (zero if omitted).
    brake : KinematicLimits, optional
        Braking limits of a moving anchor (needed when it moves).

    Raises
    ------
    PlanError
        If the anchor's braking cannot be planned (or moves with no ``brake`` limits).
    """

    def __init__(self, t0: float, anchor, live_q, *, rate_budget, accel_budget,
                 min_duration_s: float = 2.0, anchor_rate=None, anchor_accel=None,
                 brake: KinematicLimits | None = None) -> None:
        self.t0 = float(t0)
        self.anchor = _vec("anchor", anchor, positive=False)
        v0 = np.zeros(3) if anchor_rate is None else _vec("anchor_rate", anchor_rate,
                                                           positive=False)
        a0 = np.zeros(3) if anchor_accel is None else _vec("anchor_accel", anchor_accel,
                                                            positive=False)
        self._brake: Trajectory | None = None
        self.brake_s = 0.0
        self.stop = self.anchor.copy()
        if np.any(v0 != 0.0) or np.any(a0 != 0.0):
            if brake is None:
                raise PlanError("SoftStart: a moving anchor needs braking limits")
            self._brake, self.brake_s, self.stop = _brake_plan(self.anchor, v0, a0, brake)
        d = np.abs(np.asarray(live_q, dtype=float) - self.stop)
        self.duration_s = max(float(min_duration_s), self.brake_s,
                              float(np.max(1.875 * d / np.asarray(rate_budget, float))),
                              float(np.max(np.sqrt(5.7735 * d / np.asarray(accel_budget, float)))))
        #: The soft start packed for the compiled blend (:func:`~.rtcore.soft_blend`).
        self.packed = self._pack()

    def done(self, t: float) -> bool:
        """Whether the path has ended at ``t`` (s)."""
        return t >= self.t0 + self.duration_s

    def _pack(self) -> np.ndarray | None:
        sp = np.zeros((3, rtcore.SS_WIDTH))
        sp[:, rtcore.SS_T0] = self.t0
        sp[:, rtcore.SS_T] = self.duration_s
        sp[:, rtcore.SS_BRAKE] = self.brake_s
        sp[:, rtcore.SS_STOP] = self.stop
        if self._brake is not None:
            b = rtcore.pack_ruckig(self._brake)
            if b is None:
                return None
            sp[:, rtcore.SS_HAS_BRAKE] = 1.0
            sp[:, rtcore.SS_TR:rtcore.SS_WIDTH] = b
        return sp

    def _anchor(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = t - self.t0
        if self._brake is None or s >= self.brake_s:
            return self.stop, np.zeros(3), np.zeros(3)
        q, v, a = self._brake.at_time(max(s, 0.0))
        return np.array(q), np.array(v), np.array(a)

    def blend(self, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The blended reference at ``t`` given the live reference ``(q, qd, qdd)`` then (the
        compiled :func:`~.rtcore.soft_blend` on :attr:`packed`, the law the steady tick
        flies)."""
        if self.packed is not None:
            live = np.empty((3, 3))
            live[0], live[1], live[2] = q, qd, qdd
            out = np.empty((3, 3))
            rtcore.soft_blend(self.packed, float(t), live, out)
            return out[0], out[1], out[2]
        T = self.duration_s  # a braking plan the packer does not know (never seen): ruckig's
        s, ds, dds = smoothstep((t - self.t0) / T)
        ds /= T
        dds /= T * T
        A, Ad, Add = self._anchor(t)
        d = q - A
        dv = qd - Ad
        return (A + s * d, Ad + ds * d + s * dv,
                Add + dds * d + 2.0 * ds * dv + s * (qdd - Add))
