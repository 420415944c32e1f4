"""The compiled laws of the real-time tick: the supervisor's measured checks, the reference
guard, the playback of a shaped segment, the command limiter and the log row.

Each law is written once here, as scalar numba code on preallocated float64 arrays
(``@njit(cache=True)``, no allocation inside), and called by its thin Python wrapper
(:class:`~.limits.ReferenceGuard`, :class:`~.limits.CommandLimiter`,
:class:`~.supervisor.Supervisor`, :class:`~.live_chain.LiveChain`, :class:`~.log.RunLog`): there
is no second Python copy of any of them. Why compiled: the same arithmetic in Python on
3-vectors (with numpy reductions such as ``np.all(np.isfinite(..))``) cost 300-400 µs a tick on
the project's machine, most of a 1 kHz period; a call of one of these costs about a
microsecond (docs/runtime.md has the measurements).

Parameter rows (constant for a run, built once by the wrappers from
:class:`~.limits.SafetyLimits`) are (rows, 3) arrays, one column per axis (outer, middle,
inner); their row numbers are the module constants below, derived from the field tuples, never
written out by hand twice.

Hazard (numba's cache, as docs/architecture.md says): ``axis_accel`` of
:mod:`spheresim.control.shaping` is compiled into :func:`guard_step`; after changing only that
law, touch this file (or delete its ``__pycache__/*.nbi``/``*.nbc``) or the old one keeps running.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..control.compiled import control_step
from ..control.shaping import axis_accel, segment_point, shaper_segment
from ..model.inverse_kinematics import rotation_defects
from ..model.kernel import rk4_inplace
from .states import MODES

MODE_HOLD_HOME, MODE_SOFT, MODE_LIVE, MODE_HOLD = (MODES.index("hold-home"),
                                                   MODES.index("soft-start"),
                                                   MODES.index("live"), MODES.index("hold"))

__all__ = ["CHECK_REASONS", "GUARD_FIELDS", "LIMITER_COUNTS", "LIMITER_FIELDS", "PLAYBACK_FIELDS",
           "PROGRAM_FIELDS", "TRAJ_FIELDS", "TRIP_FIELDS", "all_finite", "at_home",
           "command_limit", "euler_defect", "guard_step", "home_path_point", "measured_check",
           "pack_ruckig", "playback_advance", "playback_point", "sample_checks", "segment_point",
           "sim_advance", "smoothstep", "soft_blend", "take_feedback", "tick_core", "traj_point",
           "write_row"]

#: Rows of the reference guard's parameters: rate and acceleration limits, the angle limits
#: shrunk by the stopping distance, the pass-through tolerances on angle and rate.
GUARD_FIELDS: tuple[str, ...] = ("vmax_rad_s", "amax_rad_s2", "lo_rad", "hi_rad", "tol_q_rad",
                                 "tol_v_rad_s")
#: Rows of the command limiter's parameters: R (ohm), Ke n (V s/rad, at the ring), the winding's
#: decay over one tick exp(-h R / L), the target current (A), the voltage limit (V), the rate
#: limit (rad/s), the angle limits (rad), and 1 where the axis is a current-commanded servo
#: (its command is a current demand, A; the winding rows are then unused).
LIMITER_FIELDS: tuple[str, ...] = ("resistance", "emf_constant", "decay", "current_A",
                                   "voltage_V", "rate_rad_s", "angle_min_rad", "angle_max_rad",
                                   "servo")
#: The command limiter's counters (axis-ticks each limit bound), in order.
LIMITER_COUNTS: tuple[str, ...] = ("voltage", "current", "rate", "angle", "non_finite")
#: Rows of the measured-breach thresholds: rate (rad/s), current (A), lowest and highest
#: angle (rad), each with its tolerance.
TRIP_FIELDS: tuple[str, ...] = ("rate_rad_s", "current_A", "lo_rad", "hi_rad")
#: What :func:`measured_check` returns (index = code).
CHECK_REASONS: tuple[str, ...] = ("ok", "rate", "current", "angle", "tracking")

_G = {n: k for k, n in enumerate(GUARD_FIELDS)}
G_VMAX, G_AMAX, G_LO, G_HI = _G["vmax_rad_s"], _G["amax_rad_s2"], _G["lo_rad"], _G["hi_rad"]
G_TOLQ, G_TOLV = _G["tol_q_rad"], _G["tol_v_rad_s"]
_L = {n: k for k, n in enumerate(LIMITER_FIELDS)}
L_R, L_E, L_DECAY, L_I = _L["resistance"], _L["emf_constant"], _L["decay"], _L["current_A"]
L_V, L_VMAX, L_LO, L_HI = _L["voltage_V"], _L["rate_rad_s"], _L["angle_min_rad"], \
    _L["angle_max_rad"]
L_SERVO = _L["servo"]
_C = {n: k for k, n in enumerate(LIMITER_COUNTS)}
C_VOLTAGE, C_CURRENT, C_RATE, C_ANGLE, C_NONFINITE = (_C["voltage"], _C["current"], _C["rate"],
                                                      _C["angle"], _C["non_finite"])
_T = {n: k for k, n in enumerate(TRIP_FIELDS)}
T_RATE, T_CURRENT, T_LO, T_HI = _T["rate_rad_s"], _T["current_A"], _T["lo_rad"], _T["hi_rad"]


@nb.njit(cache=True)
def guard_step(gp: np.ndarray, gs: np.ndarray, h: float, req: np.ndarray,
               out: np.ndarray) -> int:
    """One tick of the reference guard (the law of :class:`~.limits.ReferenceGuard`).

    Parameters
    ----------
    gp : (6, 3) array
        Parameters, rows :data:`GUARD_FIELDS`.
    gs : (2, 3) array
        State: the reference angle (rad) and rate (rad/s) at this tick's start; advanced in
        place to the next tick's start.
    h : float
        Tick period (s).
    req : (3, 3) array
        The requested angle, rate and acceleration (rad, rad/s, rad/s²) at this tick's start.
    out : (4, 3) array
        Written: angle, rate, acceleration of this tick (within the limits), and 1.0 where the
        step departed from the request (0.0 where it passed exactly).

    Returns
    -------
    int
        How many axes departed from the request.
    """
    n = 0
    for j in range(3):
        x, v = gs[0, j], gs[1, j]
        vmax, amax = gp[G_VMAX, j], gp[G_AMAX, j]
        pq, pv, pa = req[0, j], req[1, j], req[2, j]
        if not (math.isfinite(pq) and math.isfinite(pv) and math.isfinite(pa)):
            pq, pv, pa = x, 0.0, 0.0  # hold: brake to rest at the current angle
        lo, hi = gp[G_LO, j], gp[G_HI, j]
        if pq < lo or pq > hi:
            pq, pv, pa = min(hi, max(lo, pq)), 0.0, 0.0
        if (abs(pq - x) <= gp[G_TOLQ, j] and abs(pv - v) <= gp[G_TOLV, j]
                and abs(pa) <= amax and abs(pv) <= vmax and abs(pv + pa * h) <= vmax):
            x, v, a = pq, pv, pa
            out[3, j] = 0.0
        else:
            # Track the request's trajectory over this step: a virtual target at its
            # end-of-step angle, moving at its end-of-step rate (exact feed-forward).
            u = min(vmax, max(-vmax, pv + pa * h))
            p1 = pq + pv * h + 0.5 * pa * h * h
            a = axis_accel(x - (p1 - u * h), v - u, v, amax, vmax, h)
            out[3, j] = 1.0
            n += 1
        out[0, j], out[1, j], out[2, j] = x, v, a
        gs[0, j] = x + v * h + 0.5 * a * h * h
        gs[1, j] = v + a * h
    return n


@nb.njit(cache=True)
def _servo_limit(i_d: float, w: float, qj: float, vmax: float, lo_q: float, hi_q: float,
                 i_max: float, counts: np.ndarray) -> float:
    """One servo axis of :func:`command_limit`: the current demand ``i_d`` (A) within
    ``+-i_max``; beyond the rate limit ``vmax`` or an angle limit, moving outwards, only a
    demand that slows the ring (pushes it back)."""
    lo, hi = -i_max, i_max
    if w > vmax or (qj > hi_q and w >= 0.0):
        hi = 0.0
        if i_d > hi:
            counts[C_RATE if w > vmax else C_ANGLE] += 1
    elif w < -vmax or (qj < lo_q and w <= 0.0):
        lo = 0.0
        if i_d < lo:
            counts[C_RATE if w < -vmax else C_ANGLE] += 1
    if i_d > hi or i_d < lo:
        counts[C_CURRENT] += 1
        i_d = min(hi, max(lo, i_d))
    return i_d


@nb.njit(cache=True)
def command_limit(cp: np.ndarray, v_cmd: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  i: np.ndarray, out: np.ndarray, counts: np.ndarray) -> None:
    """The command limiter's law (:class:`~.limits.CommandLimiter`): the voltages (V) to send.

    With ``e = exp(-h R / L)`` the end-of-tick current of ``L di/dt = V - R i - Ke n qd`` under
    a held ``V`` is ``e i + (1 - e) (V - Ke n qd) / R``, monotone over the tick; ``V`` is
    clipped so that it stays within ``+-current_A``; where a ring is beyond its rate limit (or
    an angle beyond an angle limit, moving outwards) only a current that slows it (pushes it
    back) is allowed; then the voltage limit. A non-finite command becomes zero.

    A servo axis (row ``servo`` = 1) is commanded a current (A), which its drive's current loop
    follows with a first-order lag (no overshoot): the demand is clipped to ``+-current_A``,
    and beyond the rate (angle) limit only a demand that slows the ring (pushes it back) is
    allowed; the drive's own voltage limit is its own.

    Parameters
    ----------
    cp : (9, 3) array
        Parameters, rows :data:`LIMITER_FIELDS`.
    v_cmd, q, qd, i : (3,) arrays
        The command (V), the measured angles (rad), rates (rad/s) and currents (A).
    out : (3,) array
        Written: the command to send (V).
    counts : (5,) int64 array
        Incremented per axis where a limit bound, in the order of :data:`LIMITER_COUNTS`.
    """
    for j in range(3):
        v = v_cmd[j]
        if not math.isfinite(v):
            counts[C_NONFINITE] += 1
            v = 0.0
        w, qj, vmax = qd[j], q[j], cp[L_VMAX, j]
        if cp[L_SERVO, j] != 0.0:
            out[j] = _servo_limit(v, w, qj, vmax, cp[L_LO, j], cp[L_HI, j], cp[L_I, j], counts)
            continue
        e, R = cp[L_DECAY, j], cp[L_R, j]
        emf = cp[L_E, j] * qd[j]
        ij = i[j]
        # Range of V keeping the end-of-tick current within +-I (exact ZOH response).
        k = R / (1.0 - e)
        v_lo = emf + k * (-cp[L_I, j] - e * ij)
        v_hi = emf + k * (cp[L_I, j] - e * ij)
        if w > vmax or (qj > cp[L_HI, j] and w >= 0.0):
            cap = emf - k * e * ij  # end-of-tick current <= 0
            if cap < v_hi:
                v_hi = max(v_lo, cap)
                if v > v_hi:
                    counts[C_RATE if w > vmax else C_ANGLE] += 1
        elif w < -vmax or (qj < cp[L_LO, j] and w <= 0.0):
            cap = emf - k * e * ij  # end-of-tick current >= 0
            if cap > v_lo:
                v_lo = min(v_hi, cap)
                if v < v_lo:
                    counts[C_RATE if w < -vmax else C_ANGLE] += 1
        if v > v_hi or v < v_lo:
            counts[C_CURRENT] += 1
            v = min(v_hi, max(v_lo, v))
        vl = cp[L_V, j]
        if v > vl or v < -vl:
            counts[C_VOLTAGE] += 1
            v = min(vl, max(-vl, v))
        out[j] = v


@nb.njit(cache=True)
def take_feedback(q: np.ndarray, qd: np.ndarray, i: np.ndarray, x: np.ndarray) -> bool:
    """Copy finite drive feedback into the state ``x`` (9,) = (angles, rates, currents).

    Returns False (and leaves ``x`` untouched) if any of the nine values is not finite.
    """
    for j in range(3):
        if not (math.isfinite(q[j]) and math.isfinite(qd[j]) and math.isfinite(i[j])):
            return False
    for j in range(3):
        x[j], x[3 + j], x[6 + j] = q[j], qd[j], i[j]
    return True


@nb.njit(cache=True)
def measured_check(tp: np.ndarray, x: np.ndarray, ref_q: np.ndarray, max_tracking_rad: float,
                   tracking: bool) -> int:
    """The supervisor's measured checks on the state ``x`` (9,) = (angles, rates, currents).

    In this order, the first that fails decides: a rate beyond ``tp[T_RATE]``, a current
    beyond ``tp[T_CURRENT]``, an angle outside ``[tp[T_LO], tp[T_HI]]`` and, if ``tracking``,
    an error ``|ref_q - q|`` beyond ``max_tracking_rad`` (the tracking error may equal it).

    Returns
    -------
    int
        ``code * 4 + axis``: ``code`` indexes :data:`CHECK_REASONS` (0: all passed, axis 0),
        ``axis`` the first axis that failed.
    """
    for j in range(3):
        if abs(x[3 + j]) > tp[T_RATE, j]:
            return 1 * 4 + j
    for j in range(3):
        if abs(x[6 + j]) > tp[T_CURRENT, j]:
            return 2 * 4 + j
    for j in range(3):
        if x[j] < tp[T_LO, j] or x[j] > tp[T_HI, j]:
            return 3 * 4 + j
    if tracking:
        for j in range(3):
            if not abs(ref_q[j] - x[j]) <= max_tracking_rad:
                return 4 * 4 + j
    return 0


@nb.njit(cache=True)
def at_home(x: np.ndarray, home: np.ndarray, tol_rad: float, tol_rad_s: float) -> bool:
    """Whether every angle of ``x`` (9,) is within ``tol_rad`` of ``home`` and every rate
    within ``tol_rad_s`` of rest."""
    for j in range(3):
        if not (abs(x[j] - home[j]) <= tol_rad and abs(x[3 + j]) <= tol_rad_s):
            return False
    return True


@nb.njit(cache=True)
def write_row(buf: np.ndarray, k: int, at: np.ndarray, t: float, state: float, mode: float,
              src: np.ndarray, target: np.ndarray, ref_q: np.ndarray, ref_qd: np.ndarray,
              ref_qdd: np.ndarray, x: np.ndarray, v: np.ndarray, tick_us: float,
              drive_ok: float, fault: float) -> None:
    """Write one tick's log row into row ``k`` of the ring ``buf`` (rows, width).

    ``at`` (13,) int64 holds the first column of each group in the row (from the column
    definitions, :data:`~.log.ROW_GROUPS`): t, state code, mode code, the source's
    columns (``log.SOURCE_COLUMNS``: t, roll, pitch, heading, body rates, specific force), the
    joint targets (3,), the reference angle, rate and
    acceleration (3,) each, the measured state (9,), the command (3,), tick_us, drive_ok,
    fault_latched. Every other
    column of the row is NaN (columns another block fills after this call).
    """
    row = buf[k]
    for c in range(row.shape[0]):
        row[c] = np.nan
    row[at[0]] = t
    row[at[1]] = state
    row[at[2]] = mode
    for j in range(src.shape[0]):
        row[at[3] + j] = src[j]
    for j in range(3):
        row[at[4] + j] = target[j]
        row[at[5] + j] = ref_q[j]
        row[at[6] + j] = ref_qd[j]
        row[at[7] + j] = ref_qdd[j]
        row[at[9] + j] = v[j]
    for j in range(9):
        row[at[8] + j] = x[j]
    row[at[10]] = tick_us
    row[at[11]] = drive_ok
    row[at[12]] = fault


@nb.njit(cache=True)
def all_finite(a: np.ndarray) -> bool:
    """Whether every value of the contiguous array ``a`` (any shape) is finite."""
    for v in a.ravel():
        if not math.isfinite(v):
            return False
    return True


@nb.njit(cache=True)
def euler_defect(R: np.ndarray, euler_rad: np.ndarray) -> float:
    """The largest difference between ``R`` (3, 3) and the rotation of the Euler angles
    ``(roll, pitch, heading)`` (rad) in the aerospace 3-2-1 sequence (docs/conventions.md)."""
    cf, sf = math.cos(euler_rad[0]), math.sin(euler_rad[0])
    ct, st = math.cos(euler_rad[1]), math.sin(euler_rad[1])
    cp, sp = math.cos(euler_rad[2]), math.sin(euler_rad[2])
    m = (ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
         ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
         -st, sf * ct, cf * ct)
    e = 0.0
    for k in range(9):
        e = max(e, abs(m[k] - R[k // 3, k % 3]))
    return e


# ---------------------------------------------------------------------------------------------
# jerk-limited paths (ruckig's plans, evaluated here), the soft start's blend, the playback
# queue, the simulated drive's step and the whole steady tick
# ---------------------------------------------------------------------------------------------
#: Columns of a packed single-section ruckig trajectory (one row per axis, :func:`pack_ruckig`):
#: the brake pre-trajectory (duration, its two phase times, and the start position, rate,
#: acceleration and jerk of each of its phases), the cumulative times of the seven phases, the
#: start position, rate and acceleration of each phase (and of the end, index 7), the jerks,
#: and the trajectory's duration.
TRAJ_FIELDS: tuple[tuple[str, int], ...] = (
    ("brake_duration", 1), ("brake_t", 2), ("brake_p", 2), ("brake_v", 2), ("brake_a", 2),
    ("brake_j", 2), ("t_sum", 7), ("p", 8), ("v", 8), ("a", 8), ("j", 7), ("duration", 1))
_TO: dict[str, int] = {}
_k = 0
for _name, _n in TRAJ_FIELDS:
    _TO[_name] = _k
    _k += _n
TRAJ_WIDTH = _k
TR_BD, TR_BT, TR_BP, TR_BV, TR_BA, TR_BJ = (_TO["brake_duration"], _TO["brake_t"],
                                            _TO["brake_p"], _TO["brake_v"], _TO["brake_a"],
                                            _TO["brake_j"])
TR_TS, TR_P, TR_V, TR_A, TR_J, TR_DUR = (_TO["t_sum"], _TO["p"], _TO["v"], _TO["a"], _TO["j"],
                                         _TO["duration"])


def pack_ruckig(trajectory) -> np.ndarray | None:
    """A ruckig ``Trajectory`` (3 axes, one section) as a (3, :data:`TRAJ_WIDTH`) array for
    :func:`traj_point`; None if it uses a part this evaluator does not know (more than one
    section, or an acceleration pre-trajectory), which the tests would show as a mismatch.

    Why evaluated here and not by ruckig's ``at_time``: the plan is ruckig's (time-optimal,
    jerk-limited, with its result codes); its evaluation is a cubic per phase, which compiled
    costs well under a microsecond inside the tick against ~10 µs for the binding's call and its
    Python lists. :func:`traj_point` follows ruckig's ``Trajectory::state_to_integrate_from``
    and ``integrate`` expression for expression (``tests/test_runtime_fasttick.py`` compares
    them on random plans)."""
    profiles = trajectory.profiles
    if len(profiles) != 1 or len(profiles[0]) != 3:
        return None
    rows = []
    for pr in profiles[0]:
        if pr.accel.duration != 0.0:
            return None
        b = pr.brake
        t = pr.t
        t_sum = [t[0]]
        for dt in t[1:]:  # ruckig's t_sum: the running sum, in order
            t_sum.append(t_sum[-1] + dt)
        rows.append([b.duration, *b.t, *b.p, *b.v, *b.a, *b.j, *t_sum, *pr.p, *pr.v, *pr.a,
                     *pr.j, trajectory.duration])
    out = np.array(rows, dtype=float)
    if out.shape != (3, TRAJ_WIDTH):
        return None
    return out


@nb.njit(cache=True, inline="always")
def _integrate(t, p0, v0, a0, j, out, col):
    # ruckig's integrate(): p0 + t (v0 + t (a0/2 + t j/6)), v0 + t (a0 + t j/2), a0 + t j
    out[0, col] = p0 + t * (v0 + t * (a0 / 2 + t * j / 6))
    out[1, col] = v0 + t * (a0 + t * j / 2)
    out[2, col] = a0 + t * j


@nb.njit(cache=True)
def traj_point(tr: np.ndarray, time: float, out: np.ndarray) -> None:
    """Position, rate, acceleration of the packed trajectory ``tr`` (:func:`pack_ruckig`) at
    ``time`` (s from its start) into ``out`` (3, 3) (rows: angle, rate, acceleration)."""
    for d in range(3):
        r = tr[d]
        if time >= r[TR_DUR]:  # after the end: keep the end state, constant acceleration
            td = time - (r[TR_BD] + r[TR_TS + 6])
            _integrate(td, r[TR_P + 7], r[TR_V + 7], r[TR_A + 7], 0.0, out, d)
            continue
        td = time
        if r[TR_BD] > 0.0:
            if td < r[TR_BD]:
                k = 0 if td < r[TR_BT] else 1
                if k > 0:
                    td -= r[TR_BT]
                _integrate(td, r[TR_BP + k], r[TR_BV + k], r[TR_BA + k], r[TR_BJ + k], out, d)
                continue
            td -= r[TR_BD]
        if td >= r[TR_TS + 6]:
            _integrate(td - r[TR_TS + 6], r[TR_P + 7], r[TR_V + 7], r[TR_A + 7], 0.0, out, d)
            continue
        k = 0  # upper_bound: the first phase whose cumulative time exceeds td
        while k < 7 and r[TR_TS + k] <= td:
            k += 1
        if k > 0:
            td -= r[TR_TS + k - 1]
        _integrate(td, r[TR_P + k], r[TR_V + k], r[TR_A + k], r[TR_J + k], out, d)


#: Columns of a packed :class:`~.paths.HomePath` (one row per axis, :func:`home_path_point`):
#: start time, braking and whole duration (s, the same on every row), the start angle, rate
#: and acceleration, home, then the braking and the return trajectories (:func:`pack_ruckig`).
HP_T0, HP_BRAKE, HP_DUR, HP_Q0, HP_QD0, HP_QDD0, HP_HOME = 0, 1, 2, 3, 4, 5, 6
HP_TR1 = 8
HP_TR2 = HP_TR1 + TRAJ_WIDTH
HP_WIDTH = HP_TR2 + TRAJ_WIDTH


@nb.njit(cache=True)
def home_path_point(hp: np.ndarray, t: float, out: np.ndarray) -> None:
    """The packed homing/parking path ``hp`` (3, :data:`HP_WIDTH`) at loop time ``t`` (s) into
    ``out`` (3, 3): the start state before its start, brake then return, rest at home after
    (the law of :meth:`~.paths.HomePath.evaluate`)."""
    s = t - hp[0, HP_T0]
    if s <= 0.0:
        for j in range(3):
            out[0, j], out[1, j], out[2, j] = hp[j, HP_Q0], hp[j, HP_QD0], hp[j, HP_QDD0]
    elif s < hp[0, HP_BRAKE]:
        traj_point(hp[:, HP_TR1:HP_TR2], s, out)
    elif s < hp[0, HP_DUR]:
        traj_point(hp[:, HP_TR2:HP_WIDTH], s - hp[0, HP_BRAKE], out)
    else:
        for j in range(3):
            out[0, j], out[1, j], out[2, j] = hp[j, HP_HOME], 0.0, 0.0


@nb.njit(cache=True)
def smoothstep(tau: float) -> tuple[float, float, float]:
    """Quintic smoothstep ``s(tau)`` on [0, 1] and its first two derivatives in ``tau``."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = t2 * (30.0 + tau * (-60.0 + 30.0 * tau))
    dds = tau * (60.0 + tau * (-180.0 + 120.0 * tau))
    return s, ds, dds


#: Columns of a packed :class:`~.paths.SoftStart` (one row per axis): start time, ramp time,
#: braking time (s, the same on every row), whether the anchor brakes (1.0) or rests (0.0),
#: the anchor's stop point (rad), then its braking trajectory (:func:`pack_ruckig`).
SS_T0, SS_T, SS_BRAKE, SS_HAS_BRAKE, SS_STOP = 0, 1, 2, 3, 4
SS_TR = 8
SS_WIDTH = SS_TR + TRAJ_WIDTH


@nb.njit(cache=True)
def soft_blend(sp: np.ndarray, t: float, live: np.ndarray, out: np.ndarray) -> None:
    """The soft start ``sp`` (3, :data:`SS_WIDTH`) at loop time ``t``: the blend
    ``r = A + s (L - A)`` (rate and acceleration by the product rule) of the anchor ``A`` with
    the live reference ``live`` (3, 3), into ``out`` (3, 3) (the law of
    :meth:`~.paths.SoftStart.blend`). ``out`` may not be ``live``."""
    T = sp[0, SS_T]
    s, ds, dds = smoothstep((t - sp[0, SS_T0]) / T)
    ds /= T
    dds /= T * T
    e = t - sp[0, SS_T0]
    if sp[0, SS_HAS_BRAKE] != 0.0 and e < sp[0, SS_BRAKE]:
        traj_point(sp[:, SS_TR:SS_WIDTH], max(e, 0.0), out)  # the anchor, overwritten below
        braking = True
    else:
        braking = False
    for j in range(3):
        if braking:
            A, Ad, Add = out[0, j], out[1, j], out[2, j]
        else:
            A, Ad, Add = sp[j, SS_STOP], 0.0, 0.0
        d = live[0, j] - A
        dv = live[1, j] - Ad
        out[0, j] = A + s * d
        out[1, j] = Ad + ds * d + s * dv
        out[2, j] = Add + dds * d + 2.0 * ds * dv + s * (live[2, j] - Add)


#: Fields of the playback's state (:func:`playback_advance`): the time played into the
#: current segment (s), the loop time of the last call (NaN: none yet), the playback speed, the
#: current segment's length (s), whether a current segment exists (1.0), the queue's first slot
#: and length, the loop time of the last accepted sample (NaN: none), and the hold segments
#: queued so far (:func:`playback_point`).
PLAYBACK_FIELDS: tuple[str, ...] = ("tau", "t_prev", "speed", "cur_dt", "has_cur", "head",
                                    "count", "arrival", "holds")
_PB = {n: k for k, n in enumerate(PLAYBACK_FIELDS)}
PB_TAU, PB_TPREV, PB_SPEED, PB_CURDT = _PB["tau"], _PB["t_prev"], _PB["speed"], _PB["cur_dt"]
PB_HAS, PB_HEAD, PB_COUNT, PB_ARRIVAL = _PB["has_cur"], _PB["head"], _PB["count"], \
    _PB["arrival"]
PB_HOLDS = _PB["holds"]


@nb.njit(cache=True)
def playback_advance(pb: np.ndarray, cur: np.ndarray, segs: np.ndarray, segdt: np.ndarray,
                     t: float, out: np.ndarray) -> int:
    """Advance the playback to loop time ``t`` and write its point into ``out`` (3, 3).

    ``pb`` the state (:data:`PLAYBACK_FIELDS`), ``cur`` (3, 3) the current segment, ``segs``
    (K, 3, 3) and ``segdt`` (K,) the queue (a ring: ``count`` segments from slot ``head``).
    Segments that have been played through are replaced by the next queued one.

    Returns
    -------
    int
        0: done. 1: the queue ran dry with the current segment played through (nothing written
        to ``out``): the caller queues a hold segment and calls again with the same ``t``
        (which then advances no time: the call is idempotent in ``t``).
    """
    tp = pb[PB_TPREV]
    dtl = 0.0 if math.isnan(tp) else max(0.0, t - tp)
    pb[PB_TPREV] = t
    r = pb[PB_SPEED]
    pb[PB_TAU] += r * dtl
    K = segdt.shape[0]
    while pb[PB_TAU] >= pb[PB_CURDT] - 1e-9:
        if pb[PB_COUNT] <= 0.0:
            return 1
        pb[PB_TAU] = max(0.0, pb[PB_TAU] - pb[PB_CURDT])
        k = int(pb[PB_HEAD])
        pb[PB_CURDT] = segdt[k]
        for a in range(3):
            for b in range(3):
                cur[a, b] = segs[k, a, b]
        pb[PB_HEAD] = float((k + 1) % K)
        pb[PB_COUNT] -= 1.0
    segment_point(cur, pb[PB_TAU], r, out)
    return 0


@nb.njit(cache=True)
def playback_point(pb: np.ndarray, cur: np.ndarray, segs: np.ndarray, segdt: np.ndarray,
                   srow: np.ndarray, sstate: np.ndarray, tol: float, cap: np.ndarray,
                   q_target: np.ndarray, hold_dt: float, t: float, out: np.ndarray) -> bool:
    """:func:`playback_advance` to loop time ``t``, its point into ``out`` (3, 3); a queue run
    dry is refilled with hold segments of ``hold_dt`` (s) towards the last target ``q_target``
    (rad): the shaper (row ``srow``, state ``sstate``, :func:`~spheresim.control.shaping.
    shaper_segment` with tolerance ``tol`` and flags ``cap``) brakes onto it within the shaping
    limits, as it would for a sample that repeats the last one. Each counts in
    ``pb[PB_HOLDS]``.

    The one law of the hold, for the steady tick and the Python tick alike: before, only the
    Python tick could hold, so every nominal interval after a source ended (a parking, a
    watchdog's hold) fell back from the steady tick to the Python one.

    Returns
    -------
    bool
        False if the queue ran dry and the hold cannot be made (``q_target`` or ``hold_dt`` not
        finite, ``hold_dt <= 0``): nothing is written to ``out``, and the call stays
        idempotent in ``t``.
    """
    while playback_advance(pb, cur, segs, segdt, t, out) != 0:
        if not (math.isfinite(hold_dt) and hold_dt > 0.0):
            return False
        k = int(pb[PB_HEAD])  # the queue is empty: its next slot is its head
        if not shaper_segment(srow, sstate, q_target, hold_dt, tol, segs[k], cap):
            return False
        segdt[k] = hold_dt
        pb[PB_COUNT] = 1.0
        pb[PB_HOLDS] += 1.0
    return True


@nb.njit(cache=True)
def sim_advance(x: np.ndarray, v: np.ndarray, p: np.ndarray, dt: float, max_step: float,
                work: np.ndarray) -> None:
    """The simulated drive's plant over ``dt`` (s) under the held command ``v`` (3,), in place
    on ``x`` (9,): ``n = ceil(dt / max_step)`` equal RK4 steps (the compiled plant's
    :func:`~spheresim.model.kernel.rk4_inplace`, parameters ``p``; ``work`` (5, 9))."""
    n = max(1, int(math.ceil(dt / max_step - 1e-9)))
    rk4_inplace(x, v, p, dt / n, n, work[0], work[1], work[2], work[3], work[4])


#: The steady tick's reference programs (:func:`tick_core`): none (the Python supervisor
#: ticks), a homing/parking path, holding home in ``ready`` or in ``parked``, engaged.
K_NONE, K_PATH, K_READY, K_PARKED, K_ENGAGED = 0, 1, 2, 3, 4
#: Fields of the steady tick's program (:func:`tick_core`), set by the supervisor: the program
#: kind, the mode code it flies (``states.MODES``; for a path), the tick period (s), the
#: watchdog and park-after times (s), the settle timeout (s), the tracking-error limit (rad),
#: the at-home tolerances (rad, rad/s), the time the state began (s), whether the watchdog
#: holds (1.0), whether a soft start runs (1.0), the live chain's epoch the program was set
#: for (a record of another epoch needs the Python step: :func:`~.steady.steady_tick`).
PROGRAM_FIELDS: tuple[str, ...] = ("kind", "mode", "h", "watchdog_s", "park_after_s",
                                   "settle_s", "track_rad", "home_tol_rad", "home_tol_rad_s",
                                   "since", "holding", "soft", "epoch")
_PR = {n: k for k, n in enumerate(PROGRAM_FIELDS)}
PR_KIND, PR_MODE, PR_H, PR_WD, PR_PARK = (_PR["kind"], _PR["mode"], _PR["h"], _PR["watchdog_s"],
                                          _PR["park_after_s"])
PR_SETTLE, PR_TRACK, PR_HTOL, PR_HRTOL = (_PR["settle_s"], _PR["track_rad"],
                                          _PR["home_tol_rad"], _PR["home_tol_rad_s"])
PR_SINCE, PR_HOLDING, PR_SOFT, PR_EPOCH = (_PR["since"], _PR["holding"], _PR["soft"],
                                         _PR["epoch"])
#: What :func:`tick_core` returns below zero: the Python tick must do this tick (nothing of
#: the tick's state was changed, but for the playback, whose advance is idempotent in ``t``),
#: or, for ``TICK_BAD_COMMAND``, finish it from the controller's failure on (the guard and the
#: controller have stepped; the command is not finite).
TICK_PYTHON, TICK_BAD_COMMAND = -1, -2


@nb.njit(cache=True)
def tick_core(prog: np.ndarray, home: np.ndarray, hp: np.ndarray, sp: np.ndarray,
              trip: np.ndarray, fbx: np.ndarray, x: np.ndarray, gp: np.ndarray,
              gs: np.ndarray, req: np.ndarray, gout: np.ndarray, pb: np.ndarray,
              cur: np.ndarray, segs: np.ndarray, segdt: np.ndarray, live: np.ndarray,
              crow: np.ndarray, cstate: np.ndarray, vraw: np.ndarray, cp: np.ndarray,
              counts: np.ndarray, v: np.ndarray, t: float, srow: np.ndarray,
              sstate: np.ndarray, stol: float, scap: np.ndarray, qtgt: np.ndarray,
              hold_dt: float) -> int:
    """One steady tick of the supervisor, the reference, the controller and the limiter.

    It does what the Python tick (:meth:`~.supervisor.Supervisor.step`, the chain's playback,
    the controller, :meth:`~.supervisor.Supervisor.limit_command`) does in a state the program
    ``prog`` (:data:`PROGRAM_FIELDS`) describes, with the same compiled laws on the same
    buffers, and hands the tick back (returns :data:`TICK_PYTHON`) wherever the supervisor
    would do anything else: feedback not finite, any measured check failing, a path's end,
    a live reference in ``ready``, the watchdog's hold or park, the end of a soft start, a
    playback queue run dry that cannot be held (:func:`playback_point`). The caller checks
    for e-stops, commands and samples before, and for an e-stop again before the command goes
    to the drive.

    Parameters
    ----------
    prog : (len(PROGRAM_FIELDS),) array
    home : (3,) array
        Home (rad) of the held program.
    hp, sp : (3, HP_WIDTH), (3, SS_WIDTH) arrays
        The packed path (:func:`home_path_point`) and soft start (:func:`soft_blend`).
    trip : (4, 3) array
        The measured checks' thresholds (:func:`measured_check`).
    fbx : (9,) array
        This tick's drive feedback (angles, rates, currents), taken into ``x`` (9,) if finite.
    gp, gs, req, gout
        The reference guard (:func:`guard_step`): parameters, state, request and output.
    pb, cur, segs, segdt, live
        The live chain's playback (:func:`playback_advance`); ``live`` gets its point.
    crow, cstate, vraw
        The controller's row and state (:func:`~spheresim.control.compiled.control_step`) and
        its command.
    cp, counts, v
        The command limiter (:func:`command_limit`) and the command to send.
    t : float
        Loop time (s).
    srow, sstate, stol, scap, qtgt, hold_dt
        The live chain's shaper (row, state, tolerance in rad, flags), its last target (rad)
        and the hold segment's length (s): the playback's hold (:func:`playback_point`).

    Returns
    -------
    int
        The mode code flown (``states.MODES``, >= 0), or :data:`TICK_PYTHON` /
        :data:`TICK_BAD_COMMAND`.
    """
    kind = int(prog[PR_KIND])
    if kind == K_NONE:
        return TICK_PYTHON
    for j in range(9):
        if not math.isfinite(fbx[j]):
            return TICK_PYTHON
    for j in range(9):
        x[j] = fbx[j]
    if measured_check(trip, x, gs[0], prog[PR_TRACK], True) != 0:
        return TICK_PYTHON
    has = pb[PB_HAS] != 0.0
    arr = pb[PB_ARRIVAL]
    age = math.inf if math.isnan(arr) else t - arr
    wd, park = prog[PR_WD], prog[PR_PARK]
    if kind == K_PATH:
        t_end = hp[0, HP_T0] + hp[0, HP_DUR]
        if t >= t_end and at_home(x, home, prog[PR_HTOL], prog[PR_HRTOL]):
            return TICK_PYTHON
        if t > t_end + prog[PR_SETTLE]:
            return TICK_PYTHON
    elif kind == K_READY:
        if has and age <= wd:
            return TICK_PYTHON
        if t - prog[PR_SINCE] > wd + park and age > wd + park:
            return TICK_PYTHON
    elif kind == K_ENGAGED:
        if not has or age > wd + park or (age > wd) != (prog[PR_HOLDING] != 0.0):
            return TICK_PYTHON
        if prog[PR_SOFT] != 0.0 and t >= sp[0, SS_T0] + sp[0, SS_T]:
            return TICK_PYTHON
    elif kind != K_PARKED:
        return TICK_PYTHON
    if has:  # the Python tick plays the chain back whenever it has a target, in every state
        if not playback_point(pb, cur, segs, segdt, srow, sstate, stol, scap, qtgt, hold_dt, t,
                              live):
            return TICK_PYTHON
    if kind == K_PATH:
        home_path_point(hp, t, req)
        mode = int(prog[PR_MODE])
    elif kind == K_ENGAGED:
        if prog[PR_SOFT] != 0.0:
            soft_blend(sp, t, live, req)
            mode = MODE_SOFT
        else:
            for a in range(3):
                for j in range(3):
                    req[a, j] = live[a, j]
            mode = MODE_HOLD if prog[PR_HOLDING] != 0.0 else MODE_LIVE
    else:
        for j in range(3):
            req[0, j], req[1, j], req[2, j] = home[j], 0.0, 0.0
        mode = MODE_HOLD_HOME
    h = prog[PR_H]
    guard_step(gp, gs, h, req, gout)
    control_step(crow, x, gout[0], gout[1], gout[2], h, cstate, vraw)
    if not (math.isfinite(vraw[0]) and math.isfinite(vraw[1]) and math.isfinite(vraw[2])):
        return TICK_BAD_COMMAND
    command_limit(cp, vraw, x[0:3], x[3:6], x[6:9], v, counts)
    return mode


@nb.njit(cache=True)
def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """The angle (rad) of the rotation between ``Ra`` and ``Rb`` (3, 3):
    ``acos((trace(Ra^T Rb) - 1) / 2)``, the cosine clipped to [-1, 1] (the sample gate's jump
    check)."""
    tr = 0.0
    for a in range(3):
        for b in range(3):
            tr += Ra[a, b] * Rb[a, b]  # trace(Ra^T Rb) = sum of elementwise products
    c = 0.5 * (tr - 1.0)
    return math.acos(min(1.0, max(-1.0, c)))


@nb.njit(cache=True)
def abs_max(a: np.ndarray) -> float:
    """The largest absolute value of the 1-D array ``a`` (NaN if any value is NaN)."""
    m = 0.0
    for v in a:
        if math.isnan(v):
            return math.nan
        m = max(m, abs(v))
    return m


@nb.njit(cache=True)
def sample_checks(R: np.ndarray, eul: np.ndarray, w: np.ndarray, max_rate: float) -> bool:
    """Whether a sample's rotation ``R`` (3, 3), Euler angles ``eul`` (3,) and body rates
    ``w`` (3,) pass every numeric check of the sample gate at once: all finite, ``R`` a proper
    rotation (to 1e-3, :func:`~spheresim.model.inverse_kinematics.rotation_defects`), ``eul``
    describing it (to 1e-3, :func:`euler_defect`), every rate within ``max_rate`` (rad/s).
    (A sample that fails goes through the gate's checks one by one, which name the reason.)"""
    for a in range(3):
        if not (math.isfinite(eul[a]) and math.isfinite(w[a])):
            return False
        for b in range(3):
            if not math.isfinite(R[a, b]):
                return False
    dev, det = rotation_defects(R)
    if dev > 1e-3 or det < 0.0:
        return False
    if euler_defect(R, eul) > 1e-3:
        return False
    return abs_max(w) <= max_rate
