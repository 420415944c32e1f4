"""Compiled fast path of the plant: the same equations as :mod:`spheresim.model.plant`, written as
scalar code and compiled with numba, for real time and batch simulation.

:class:`spheresim.model.plant.Plant` stays the readable reference; this module is checked against it
to round-off (``tests/test_kernel.py``). A plant is packed into one flat parameter vector
(:func:`pack`), so that a batch of different machines is one 2-D array and the batch step runs
the scenarios in parallel over the cores (``numba.prange``).

Why numba rather than numpy over a batch axis: measured on this model, a vectorised numpy step
costs ~40 µs of interpreter overhead per call however small the batch, while the compiled RK4
step is ~0.36 µs per scenario (see docs/performance.md). Plain IEEE arithmetic (no fast-math
flags: see ``_FM``), so the scalar step and the lane blocks agree bit for bit; the angles'
sines and cosines come from glibc's vector functions (:mod:`spheresim.vecmath`) in both.
:mod:`spheresim.pipeline.batch` runs whole closed loops on these functions.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..blocks import Field, Layout
from ..lanes import lane_version
from ..vecmath import cos4, sin4
from .actuators import ACTUATOR, N_ACTUATOR, current_rate, ring_torque, servo_current_demand
from .machine import AXES
from .plant import Plant

__all__ = [
    "ACTUATOR_OFFSET",
    "LANES",
    "N_PARAMS",
    "PLANT",
    "FastPlant",
    "actuator_offset",
    "axis_values",
    "damping",
    "derivatives",
    "home_inertia",
    "is_coupled",
    "pack",
    "plant_rates",
    "plant_rates_lanes",
    "rigid_terms",
    "rk4_batch",
    "rk4_inplace",
    "rk4_lanes",
    "rk4_steps",
    "stable_substeps",
    "to_lanes",
]

#: The plant's parameter row. Offsets below are derived from it at import (numba freezes them
#: as constants); other modules read them through :data:`PLANT` or the public accessors.
PLANT = Layout("plant", [
    Field("inertia_outer", 9, "kg m^2", "outer body inertia tensor, own frame, row-major"),
    Field("inertia_middle", 9, "kg m^2", "middle body inertia tensor, own frame, row-major"),
    Field("inertia_inner", 9, "kg m^2", "inner body + payload inertia tensor, row-major"),
    Field("payload_moment", 3, "kg m", "payload mass times its offset, inner frame"),
    Field("gravity", 1, "m/s^2", "gravitational acceleration", lower=0),
    Field("damping", 3, "N m s/rad", "joint viscous damping", lower=0),
    Field("actuators", 3, "", "per-axis actuator rows (outer, middle, inner)", sub=ACTUATOR),
    Field("coupled", 1, "-", "1 coupled rings, 0 each ring alone at its home inertia",
          lower=0, upper=1),
    Field("home_inertia", 3, "kg m^2", "equivalent inertia at home incl. rotor", lower=0,
          lower_open=True),
])
_JO, _JM, _JI = (PLANT.offset(f"inertia_{a}") for a in AXES)
_MR = PLANT.offset("payload_moment")
_G = PLANT.offset("gravity")
_D = PLANT.offset("damping")
_ACT = PLANT.offset("actuators")
_NA = N_ACTUATOR
_JR = _ACT + ACTUATOR.offset("reflected_inertia")   # + j * _NA for axis j
_A_KIND = ACTUATOR.offset("kind")
_A_TAU = ACTUATOR.offset("current_time_constant")
_COUPLED = PLANT.offset("coupled")
_JH = PLANT.offset("home_inertia")
N_PARAMS = len(PLANT)
#: Offset of the actuator row of axis ``j`` is ``ACTUATOR_OFFSET + j * N_ACTUATOR``.
ACTUATOR_OFFSET = _ACT


def pack(plant: Plant) -> np.ndarray:
    """The plant as a flat parameter row of length :data:`N_PARAMS` (layout :data:`PLANT`)."""
    j = plant.rigid.inertia
    return PLANT.pack(
        inertia_outer=j[0], inertia_middle=j[1], inertia_inner=j[2],
        payload_moment=plant.rigid.payload_moment, gravity=plant.rigid.gravity,
        damping=plant.rigid.damping, actuators=plant.motors.rows,
        coupled=1.0 if plant.coupled else 0.0, home_inertia=plant.home_inertia)


def axis_values(rows: np.ndarray, name: str) -> np.ndarray:
    """One actuator field (``name`` of :data:`~spheresim.model.actuators.ACTUATOR`) of the
    three axes from plant rows (..., N_PARAMS): an array (..., 3)."""
    rows = np.asarray(rows)
    acts = rows[..., PLANT.slice("actuators")].reshape(*rows.shape[:-1], 3, N_ACTUATOR)
    return acts[..., ACTUATOR.offset(name)]


@nb.njit(cache=True, inline="always")
def actuator_offset(j):
    """Offset of axis ``j``'s actuator row in a plant row (for the laws of
    :mod:`spheresim.model.actuators`)."""
    return _ACT + j * _NA


@nb.njit(cache=True, inline="always")
def damping(p, j):
    """Joint damping (N·m·s/rad) of axis ``j`` in plant row ``p``."""
    return p[_D + j]


@nb.njit(cache=True, inline="always")
def home_inertia(p, j):
    """Equivalent inertia (kg·m²) of axis ``j`` at home in plant row ``p``."""
    return p[_JH + j]


@nb.njit(cache=True, inline="always")
def is_coupled(p):
    """Whether plant row ``p`` couples the rings."""
    return p[_COUPLED] != 0.0


#: LLVM fast-math flags of the plant's arithmetic: none. (Fused multiply-adds, ``{"contract"}``,
#: were used until the lane blocks: LLVM fuses other pairs in vectorised code than in scalar code,
#: so a scenario's result depended in the last bits on whether it ran in a lane block or alone,
#: and a sweep split over Dask workers no longer equalled the local one bit for bit. Without
#: contraction every lane does exactly the scalar law's IEEE operations.)
_FM: set[str] = set()

@nb.njit(cache=True, inline="always", fastmath=_FM)
def _jv(p, off, a0, a1, a2):
    return (p[off] * a0 + p[off + 1] * a1 + p[off + 2] * a2,
            p[off + 3] * a0 + p[off + 4] * a1 + p[off + 5] * a2,
            p[off + 6] * a0 + p[off + 7] * a1 + p[off + 8] * a2)


@nb.njit(cache=True, inline="always", fastmath=_FM)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@nb.njit(cache=True, inline="always")
def has_payload_moment(p):
    """Whether plant row ``p``'s payload is off-centre (its gravity torque is not zero)."""
    return (p[_MR] != 0.0) | (p[_MR + 1] != 0.0) | (p[_MR + 2] != 0.0)  # no branch


@nb.njit(cache=True, inline="always")
def angle_trig(p, th, ps, ph):
    """The trigonometry the rigid terms need at the angles (rad) ``th, ps, ph``:
    ``cos th, sin th, cos ps, sin ps, cos ph, sin ph``, by one call of glibc's vector sin
    and cos (:mod:`spheresim.vecmath`; a lane block makes the same calls four scenarios at a
    time, :func:`plant_rates_lanes`, with the same results). ``p`` (the plant row) is unused:
    the signature of the law the controllers call too."""
    s = sin4((th, ps, ph, ph))
    c = cos4((th, ps, ph, ph))
    return c[0], s[0], c[1], s[1], c[2], s[2]


@nb.njit(cache=True, fastmath=_FM)
def rigid_terms(p, th, ps, ph, thd, psd, phd):
    """Mass matrix (upper triangle, reflected rotors included), bias and gravity torques of the
    packed plant ``p`` at (q, qd), shared by the plant and the compiled computed-torque
    controller (:mod:`spheresim.pipeline.batch`). Returns 12 floats
    ``m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2``."""
    cth, sth, cp, sp, cf, sf = angle_trig(p, th, ps, ph)
    return rigid_terms_trig(p, cth, sth, cp, sp, cf, sf, thd, psd, phd)


@nb.njit(cache=True, fastmath=_FM)
def rigid_terms_trig(p, cth, sth, cp, sp, cf, sf, thd, psd, phd):
    """:func:`rigid_terms` from the angles' cosines and sines (:func:`angle_trig`)."""
    jo, jm, ji = _JO, _JM, _JI
    # Angular velocities and velocity-product accelerations in own frames.
    wm0, wm1, wm2 = cp * thd, psd, sp * thd
    wi0 = cf * cp * thd + sf * psd
    wi1 = -sf * cp * thd + cf * psd
    wi2 = sp * thd + phd
    am0, am2 = -sp * psd * thd, cp * psd * thd
    ai0 = (-sf * phd * cp - cf * sp * psd) * thd + cf * phd * psd
    ai1 = (-cf * phd * cp + sf * sp * psd) * thd - sf * phd * psd
    ai2 = cp * psd * thd
    jw = _jv(p, jo, thd, 0.0, 0.0)
    lo0 = 0.0  # omega_O x J_O omega_O has no x component: omega_O = (th', 0, 0)
    ja = _jv(p, jm, am0, 0.0, am2)
    jw = _jv(p, jm, wm0, wm1, wm2)
    lm0 = ja[0] + wm1 * jw[2] - wm2 * jw[1]
    lm1 = ja[1] + wm2 * jw[0] - wm0 * jw[2]
    lm2 = ja[2] + wm0 * jw[1] - wm1 * jw[0]
    ja = _jv(p, ji, ai0, ai1, ai2)
    jw = _jv(p, ji, wi0, wi1, wi2)
    li0 = ja[0] + wi1 * jw[2] - wi2 * jw[1]
    li1 = ja[1] + wi2 * jw[0] - wi0 * jw[2]
    li2 = ja[2] + wi0 * jw[1] - wi1 * jw[0]
    h2 = li2
    mi0 = lm0 + cf * li0 - sf * li1
    mi1 = lm1 + sf * li0 + cf * li1
    mi2 = lm2 + li2
    h1 = mi1
    h0 = lo0 + cp * mi0 + sp * mi2
    # Gravity of the payload (skipped, with its trigonometry, for a centred payload).
    r0, r1, r2 = p[_MR], p[_MR + 1], p[_MR + 2]
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    if r0 != 0.0 or r1 != 0.0 or r2 != 0.0:
        u0 = cf * r0 - sf * r1
        u1 = sf * r0 + cf * r1
        u2 = r2
        w0 = cp * u0 + sp * u2
        w1 = u1
        w2 = -sp * u0 + cp * u2
        pb0 = w0
        pb2 = sth * w1 + cth * w2
        g = p[_G]
        wt0, wt2 = -g * pb2, g * pb0
        g0 = -wt0
        g1 = -(sth * wt2)
        g2 = -(sp * wt0 + cth * cp * wt2)
    # M = sum S^T J S: middle columns (cp, 0, sp), (0, 1, 0), 0; inner (cf cp, -sf cp, sp),
    # (sf, cf, 0), (0, 0, 1).
    cm0 = (cp, 0.0, sp)
    cm1 = (0.0, 1.0, 0.0)
    ci0 = (cf * cp, -sf * cp, sp)
    ci1 = (sf, cf, 0.0)
    ci2 = (0.0, 0.0, 1.0)
    jm0 = _jv(p, jm, cm0[0], cm0[1], cm0[2])
    jm1 = _jv(p, jm, cm1[0], cm1[1], cm1[2])
    ji0 = _jv(p, ji, ci0[0], ci0[1], ci0[2])
    ji1 = _jv(p, ji, ci1[0], ci1[1], ci1[2])
    ji2 = _jv(p, ji, ci2[0], ci2[1], ci2[2])
    m00 = p[jo] + _dot(cm0, jm0) + _dot(ci0, ji0) + p[_JR]
    m01 = _dot(cm0, jm1) + _dot(ci0, ji1)
    m02 = _dot(ci0, ji2)
    m11 = _dot(cm1, jm1) + _dot(ci1, ji1) + p[_JR + _NA]
    m12 = _dot(ci1, ji2)
    m22 = _dot(ci2, ji2) + p[_JR + 2 * _NA]
    return m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def plant_rates(x, v, p, out):
    """dx/dt (9,) of the packed plant into ``out`` for commands ``v`` (V or A per axis,
    clipped by the actuator laws to the drives' ranges): the equations of
    :mod:`spheresim.model.plant`, no allocation. (``error_model="numpy"``: see
    :func:`~spheresim.model.actuators.current_rate`.)"""
    cth, sth, cp, sp, cf, sf = plant_trig(x, p)
    plant_rates_trig(x, v, p, cth, sth, cp, sp, cf, sf, out)


@nb.njit(cache=True, inline="always")
def plant_trig(x, p):
    """:func:`angle_trig` of the state ``x``'s angles for :func:`plant_rates_trig` (none for
    an uncoupled plant: 1, 0, 1, 0, 1, 0)."""
    if p[_COUPLED] == 0.0:
        return 1.0, 0.0, 1.0, 0.0, 1.0, 0.0
    return angle_trig(p, x[0], x[1], x[2])


# Inlined into plant_rates: as a call of its own (ten arguments) the scalar RK4 step took
# 990 ns instead of 760 ns (one thread, CPU time, this AMD EPYC).
@nb.njit(cache=True, fastmath=_FM, error_model="numpy", inline="always")
def plant_rates_trig(x, v, p, cth, sth, cp, sp, cf, sf, out):
    """:func:`plant_rates` given the angles' cosines and sines (:func:`angle_trig` of
    ``x[0:3]``; unused by an uncoupled plant)."""
    d = _D
    t0 = ring_torque(p, _ACT, x[6]) - p[d] * x[3]
    t1 = ring_torque(p, _ACT + _NA, x[7]) - p[d + 1] * x[4]
    t2 = ring_torque(p, _ACT + 2 * _NA, x[8]) - p[d + 2] * x[5]
    if p[_COUPLED] == 0.0:
        a0, a1, a2 = t0 / p[_JH], t1 / p[_JH + 1], t2 / p[_JH + 2]
    else:
        m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = rigid_terms_trig(
            p, cth, sth, cp, sp, cf, sf, x[3], x[4], x[5])
        b0, b1, b2 = t0 - h0 - g0, t1 - h1 - g1, t2 - h2 - g2
        # Solve M a = b by the adjugate of the symmetric 3x3 matrix: one division, a short
        # dependency chain (M is symmetric positive definite and well conditioned).
        c00 = m11 * m22 - m12 * m12
        c01 = m02 * m12 - m01 * m22
        c02 = m01 * m12 - m02 * m11
        c11 = m00 * m22 - m02 * m02
        c12 = m01 * m02 - m00 * m12
        c22 = m00 * m11 - m01 * m01
        inv = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
        a0 = (c00 * b0 + c01 * b1 + c02 * b2) * inv
        a1 = (c01 * b0 + c11 * b1 + c12 * b2) * inv
        a2 = (c02 * b0 + c12 * b1 + c22 * b2) * inv
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3], out[4], out[5] = a0, a1, a2
    for k in range(3):
        out[6 + k] = current_rate(p, _ACT + k * _NA, x[6 + k], v[k], x[3 + k])


@nb.njit(cache=True, inline="always")
def stable_substeps(p, h):
    """RK4 sub-steps per step of ``h`` (s) the actuators need: a servo drive's current loop is
    a lag ``tau_i`` (often shorter than a control period), and RK4 follows ``exp(-h/tau_i)``
    to 2 % for ``h <= tau_i`` (it is unstable beyond ``h = 2.79 tau_i``). 1 for DC motors (their
    ``L/R`` is left to the caller's step, as always)."""
    m = 1
    for j in range(3):
        o = _ACT + j * _NA
        if p[o + _A_KIND] != 0.0:
            m = max(m, math.ceil(h / p[o + _A_TAU]))
    return m


@nb.njit(cache=True)
def rk4_inplace(y, v, p, h, n, k1, k2, k3, k4, tmp):
    """``n`` classical RK4 steps of ``h`` (s) on the state ``y`` in place, commands held
    (each split into :func:`stable_substeps` equal steps); ``k1..k4, tmp`` are work arrays of
    length 9."""
    m = stable_substeps(p, h)
    if m > 1:
        h = h / m
        n = n * m
    for _ in range(n):
        plant_rates(y, v, p, k1)
        for i in range(9):
            tmp[i] = y[i] + 0.5 * h * k1[i]
        plant_rates(tmp, v, p, k2)
        for i in range(9):
            tmp[i] = y[i] + 0.5 * h * k2[i]
        plant_rates(tmp, v, p, k3)
        for i in range(9):
            tmp[i] = y[i] + h * k3[i]
        plant_rates(tmp, v, p, k4)
        for i in range(9):
            y[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@nb.njit(cache=True)
def rk4_steps(x, v, p, h, n):
    """``n`` RK4 steps of length ``h`` (s) from state ``x`` (9,) under held voltages ``v``
    (3,), parameters ``p``; returns the new state."""
    y = x.copy()
    k1, k2, k3, k4, tmp = np.empty(9), np.empty(9), np.empty(9), np.empty(9), np.empty(9)
    rk4_inplace(y, v, p, h, n, k1, k2, k3, k4, tmp)
    return y


# ----------------------------------------------------------------------------------------------
# Lanes: the same plant over a structure-of-arrays block of LANES scenarios (element i of lane l
# at i * LANES + l), so that LLVM vectorises across scenarios (docs/performance.md). The lane
# forms are written from the scalar laws above by :func:`spheresim.lanes.lane_version`.

#: Scenarios per lane block. LLVM does not vectorise a loop of fewer than 16 iterations that
#: needs run-time overlap checks of its arrays, so 16 is the smallest block it vectorises
#: (four AVX2 registers of doubles, two AVX-512 ones); 32 measured no faster.
LANES = 16
if 9 * LANES < max(N_PARAMS, 45) or LANES % 4:
    raise ImportError("kernel.LANES: too small for rk4_lanes' work arrays or not a "
                      "multiple of 4 (vecmath's width)")

_jv_lanes = lane_version(_jv, "p", width=LANES, fastmath=_FM)
_rigid_terms_lanes = lane_version(rigid_terms_trig, "p", width=LANES,
                                  calls={"_jv": _jv_lanes}, fastmath=_FM)
_has_payload_lanes = lane_version(has_payload_moment, "p", width=LANES)
_servo_lanes = lane_version(servo_current_demand, "a", width=LANES, fastmath=_FM)
_current_rate_lanes = lane_version(current_rate, "a", width=LANES, fastmath=_FM,
                                   calls={"servo_current_demand": _servo_lanes})
_ring_torque_lanes = lane_version(ring_torque, "a", width=LANES, fastmath=_FM)
_plant_rates_lanes = lane_version(
    plant_rates_trig, ("x", "v", "p", "out"), width=LANES, fastmath=_FM,
    calls={"rigid_terms_trig": _rigid_terms_lanes, "ring_torque": _ring_torque_lanes,
           "current_rate": _current_rate_lanes})
_stable_substeps_lanes = lane_version(stable_substeps, "p", width=LANES)


@nb.njit(cache=True, fastmath=_FM, error_model="numpy")
def plant_rates_lanes(x, v, p, out, trig):
    """:func:`plant_rates` of a lane block: states ``x`` (9 * LANES,), commands ``v``
    (3 * LANES,), parameters ``p`` (N_PARAMS * LANES,) -> ``out`` (9 * LANES,); element ``i``
    of lane ``l`` at ``i * LANES + l``; ``trig`` (6 * LANES,) work array.

    First the angles' sines and cosines, four lanes per call of glibc's vector functions
    (:func:`angle_trig` per lane: the same values; the pitch angle's only when a lane has an
    off-centre payload, the only use of them), into ``trig``; then the rest of the plant in a
    loop over the lanes without calls, which LLVM vectorises. (Scalar libm calls inside that
    loop cost 40 % of the step: each spilled the loop's live vector registers, all of them
    caller-saved. Measured on this 2-core AMD EPYC, one thread, CPU time: the lane RK4 step
    per scenario 430-500 ns before, 300-310 ns now; docs/performance.md.)"""
    # (an integer OR over the lanes: a loop without branches, vectorised)
    nonzero = 0
    for lane in range(LANES):
        nonzero |= _has_payload_lanes(p, lane)
    payload = nonzero != 0
    if not payload:
        for lane in range(LANES):
            trig[lane], trig[LANES + lane] = 1.0, 0.0
    for g in range(0, LANES, 4):
        for a in range(3):
            if a == 0 and not payload:
                continue
            q = (x[a * LANES + g], x[a * LANES + g + 1], x[a * LANES + g + 2],
                 x[a * LANES + g + 3])
            s = sin4(q)
            c = cos4(q)
            for i in range(4):
                trig[2 * a * LANES + g + i] = c[i]
                trig[(2 * a + 1) * LANES + g + i] = s[i]
    for lane in range(LANES):
        _plant_rates_lanes(x, v, p, trig[lane], trig[LANES + lane], trig[2 * LANES + lane],
                           trig[3 * LANES + lane], trig[4 * LANES + lane],
                           trig[5 * LANES + lane], out, lane)


@nb.njit(cache=True)
def rk4_lanes(y, v, p, h, n, k1, k2, k3, k4, tmp, trig):
    """:func:`rk4_inplace` of a lane block (layout of :func:`plant_rates_lanes`): ``y``
    (9 * LANES,) in place under commands ``v``, parameters ``p``; ``k1..k4, tmp`` work arrays
    (9 * LANES,), ``trig`` one of (6 * LANES,). The same arithmetic per lane as
    :func:`rk4_inplace`. Blocks whose lanes need different numbers of sub-steps
    (:func:`stable_substeps`) are stepped lane by lane."""
    m = _stable_substeps_lanes(p, h, 0)
    same = True
    for lane in range(1, LANES):
        same = same and _stable_substeps_lanes(p, h, lane) == m
    if not same:
        # Lane by lane through the scalar step, in the work arrays (no allocation: the batch
        # engine calls this from code compiled without reference counting).
        x1, v1, p1, w = k1[0:9], k1[9:12], k2[0:N_PARAMS], k3
        for lane in range(LANES):
            for i in range(9):
                x1[i] = y[i * LANES + lane]
            for i in range(3):
                v1[i] = v[i * LANES + lane]
            for i in range(N_PARAMS):
                p1[i] = p[i * LANES + lane]
            rk4_inplace(x1, v1, p1, h, n, w[0:9], w[9:18], w[18:27], w[27:36], w[36:45])
            for i in range(9):
                y[i * LANES + lane] = x1[i]
        return
    if m > 1:
        h = h / m
        n = n * m
    nn = 9 * LANES
    for _ in range(n):
        plant_rates_lanes(y, v, p, k1, trig)
        for i in range(nn):
            tmp[i] = y[i] + 0.5 * h * k1[i]
        plant_rates_lanes(tmp, v, p, k2, trig)
        for i in range(nn):
            tmp[i] = y[i] + 0.5 * h * k2[i]
        plant_rates_lanes(tmp, v, p, k3, trig)
        for i in range(nn):
            tmp[i] = y[i] + h * k3[i]
        plant_rates_lanes(tmp, v, p, k4, trig)
        for i in range(nn):
            y[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@nb.njit(cache=True)
def to_lanes(rows, lo, out):
    """Rows ``lo .. lo + LANES`` of ``rows`` (B, K) into the lane block ``out`` (K * LANES,);
    lanes past the last row repeat row ``lo`` (valid numbers, results ignored)."""
    k = rows.shape[1]
    for lane in range(LANES):
        b = lo + lane if lo + lane < rows.shape[0] else lo
        for i in range(k):
            out[i * LANES + lane] = rows[b, i]


@nb.njit(cache=True, parallel=True)
def rk4_batch(xs, vs, ps, h, n):
    """:func:`rk4_steps` for a batch: states (B, 9), voltages (B, 3), parameters (B, P) or
    (1, P) shared; in parallel over blocks of :data:`LANES` scenarios (:func:`rk4_lanes`)."""
    out = np.empty_like(xs)
    nb_ = xs.shape[0]
    for g in nb.prange((nb_ + LANES - 1) // LANES):
        lo = g * LANES
        y, v, p = np.empty(9 * LANES), np.empty(3 * LANES), np.empty(ps.shape[1] * LANES)
        to_lanes(xs, lo, y)
        to_lanes(vs, lo, v)
        if ps.shape[0] == 1:
            for lane in range(LANES):
                for i in range(ps.shape[1]):
                    p[i * LANES + lane] = ps[0, i]
        else:
            to_lanes(ps, lo, p)
        k1, k2, k3, k4, tmp = (np.empty(9 * LANES), np.empty(9 * LANES), np.empty(9 * LANES),
                               np.empty(9 * LANES), np.empty(9 * LANES))
        rk4_lanes(y, v, p, h, n, k1, k2, k3, k4, tmp, np.empty(6 * LANES))
        for lane in range(min(LANES, nb_ - lo)):
            for i in range(9):
                out[lo + lane, i] = y[i * LANES + lane]
    return out


@nb.njit(cache=True)
def derivatives(x, v, p):
    """dx/dt (9,) of the compiled plant for commands ``v`` (for tests against the
    reference)."""
    out = np.empty(9)
    plant_rates(x, v, p, out)
    return out


class FastPlant(Plant):
    """A :class:`~spheresim.model.plant.Plant` whose integration step runs compiled."""

    # Not a dataclass field (this subclass is not re-decorated): the packed parameters, set
    # once by from_plant() (through object.__setattr__, the plant being frozen).
    _params: np.ndarray

    @classmethod
    def from_plant(cls, plant: Plant) -> FastPlant:
        """The same plant with the compiled step."""
        fast = cls(plant.rigid, plant.motors, plant.coupled)
        object.__setattr__(fast, "_params", pack(plant))
        return fast

    @classmethod
    def from_machine(cls, machine, *, coupled: bool = True) -> FastPlant:
        """The compiled plant of a machine description."""
        return cls.from_plant(Plant.from_machine(machine, coupled=coupled))

    @property
    def params(self) -> np.ndarray:
        """Flat parameter vector (see :func:`pack`)."""
        return self._params

    def step(self, x: np.ndarray, v: np.ndarray, h: float, n: int = 1) -> np.ndarray:
        """``n`` compiled RK4 steps of ``h`` seconds under held voltages ``v``."""
        return rk4_steps(np.asarray(x, dtype=float), np.asarray(v, dtype=float),
                         self._params, h, n)
