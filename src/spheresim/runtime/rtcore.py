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

from ..control.shaping import axis_accel

__all__ = ["CHECK_REASONS", "GUARD_FIELDS", "LIMITER_COUNTS", "LIMITER_FIELDS", "TRIP_FIELDS",
           "all_finite", "at_home", "command_limit", "guard_step", "measured_check", "euler_defect",
           "segment_point", "take_feedback", "write_row"]

#: Rows of the reference guard's parameters: rate and acceleration limits, the angle limits
#: shrunk by the stopping distance, the pass-through tolerances on angle and rate.
GUARD_FIELDS: tuple[str, ...] = ("vmax_rad_s", "amax_rad_s2", "lo_rad", "hi_rad", "tol_q_rad",
                                 "tol_v_rad_s")
#: Rows of the command limiter's parameters: R (ohm), Ke n (V s/rad, at the ring), the winding's
#: decay over one tick exp(-h R / L), the target current (A), the voltage limit (V), the rate
#: limit (rad/s), the angle limits (rad).
LIMITER_FIELDS: tuple[str, ...] = ("resistance", "emf_constant", "decay", "current_A",
                                   "voltage_V", "rate_rad_s", "angle_min_rad", "angle_max_rad")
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
def command_limit(cp: np.ndarray, v_cmd: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  i: np.ndarray, out: np.ndarray, counts: np.ndarray) -> None:
    """The command limiter's law (:class:`~.limits.CommandLimiter`): the voltages (V) to send.

    With ``e = exp(-h R / L)`` the end-of-tick current of ``L di/dt = V - R i - Ke n qd`` under
    a held ``V`` is ``e i + (1 - e) (V - Ke n qd) / R``, monotone over the tick; ``V`` is
    clipped so that it stays within ``+-current_A``; where a ring is beyond its rate limit (or
    an angle beyond an angle limit, moving outwards) only a current that slows it (pushes it
    back) is allowed; then the voltage limit. A non-finite command becomes zero.

    Parameters
    ----------
    cp : (8, 3) array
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
        e, R = cp[L_DECAY, j], cp[L_R, j]
        emf = cp[L_E, j] * qd[j]
        ij = i[j]
        # Range of V keeping the end-of-tick current within +-I (exact ZOH response).
        k = R / (1.0 - e)
        v_lo = emf + k * (-cp[L_I, j] - e * ij)
        v_hi = emf + k * (cp[L_I, j] - e * ij)
        w, qj, vmax = qd[j], q[j], cp[L_VMAX, j]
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
def segment_point(seg: np.ndarray, tau: float, r: float, out: np.ndarray) -> None:
    """A shaped segment played at time ``tau`` into it, at speed ``r``.

    ``seg`` (3, 3): start angle (rad), start rate (rad/s), constant acceleration (rad/s²) of
    the segment, in the segment's own time. ``out`` (3, 3) is written with angle, rate and
    acceleration in loop time: ``q0 + v0 tau + a tau²/2``, ``r (v0 + a tau)``, ``r² a``.
    """
    for j in range(3):
        q0, v0, a = seg[0, j], seg[1, j], seg[2, j]
        out[0, j] = q0 + v0 * tau + 0.5 * a * tau * tau
        out[1, j] = r * (v0 + a * tau)
        out[2, j] = (r * r) * a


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
    ``(roll, pitch, heading)`` (rad) in the aerospace 3-2-1 sequence (docs/DESIGN.md)."""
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
