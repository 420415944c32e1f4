"""Batch engine: many closed-loop scenarios (machines, controllers, gains, maneuvers, initial
states) in one compiled call, in parallel over the cores.

The blocks are those of the single-run path
(:func:`spheresim.pipeline.simulate.simulate_closed_loop` with the controller blocks of
:mod:`spheresim.control`): this module calls the same compiled laws
(:func:`spheresim.control.compiled.control_step`,
:func:`spheresim.control.reference.prefilter_step`, the plant's RK4) on the same packed rows;
only the loop around them is its own (``tests/test_batch.py`` holds the two loops equal).

How a batch runs
----------------
1. Python, per scenario: the controller and its reference model are built by
   :func:`spheresim.control.factory.make_controller` (the design, python-control's numerics),
   and their rows taken: the plant (:func:`spheresim.model.kernel.pack`), the controller
   block's ``row`` (gains, feed-forward, limits, the computed-torque model) and the reference
   row (step times and amplitudes, and the prefilter block's ``row``: shaper limits, the
   smoothing filter's exact discretisation).
   Designs are cached, so a batch of many initial states or maneuvers of one design designs
   once.
2. One compiled call (``numba.prange`` over the scenarios): per scenario, the reference
   (step target -> :func:`~spheresim.control.reference.prefilter_step`: rate/acceleration-
   limited shaper -> critically damped smoothing), the controller (state feedback
   with feed-forward, LQI with back-calculation anti-windup, computed torque with its inner
   current loop) and the plant (RK4, held voltages) tick by tick, with running metrics (peaks,
   tracking errors, overshoot, settling) and, optionally, the whole trajectory.

Maneuvers (the fly pipeline) run their Python front part first, cueing -> inverse kinematics ->
shaped reference at the source rate (it does not depend on the machine's response), then all
closed loops in one compiled call (:func:`simulate_maneuver_batch`), with the same results as
:func:`spheresim.pipeline.fly.fly`.

Performance: docs/performance.md (``spheresim bench``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numba as nb
import numpy as np

from ..blocks import Field, Layout
from ..control.compiled import N_CONTROLLER, N_CONTROLLER_STATE, control_step
from ..control.factory import make_controller
from ..control.reference import (
    N_PREFILTER,
    N_PREFILTER_STATE,
    PREFILTER,
    StepScenario,
    prefilter_reset,
    prefilter_step,
)
from ..control.registry import CONTROLLERS, controller_info
from ..control.shaping import N_SHAPER, segment_value
from ..cueing import DEFAULT_CUEING
from ..errors import InputError
from ..model.actuators import command_clip, shaft_torque
from ..model.kernel import LANES, N_PARAMS, actuator_offset, axis_values, pack, rk4_lanes, to_lanes
from ..model.kernel import rk4_inplace as _rk4_inplace
from ..model.machine import AXES, Machine
from ..model.plant import Plant
from .front import FrontEnd, ManeuverFront

__all__ = [
    "REFERENCE",
    "BatchResult",
    "BatchScenario",
    "CompiledLoop",
    "ManeuverScenario",
    "PackedBatch",
    "build_controller",
    "maneuver_front",
    "pack_batch",
    "pack_reference",
    "run_packed",
    "simulate_batch",
    "simulate_maneuver_batch",
    "thesis_scenario",
]

# ----------------------------------------------------------------------------------------------
# Parameter layouts (rows of float64).

#: The reference row: the prefilter and the step scenario it filters.
REFERENCE = Layout("reference", [
    Field("prefilter", 1, "", "the prefilter (shaper, smoothing filter)", sub=PREFILTER),
    Field("step_times", 3, "s", "step time per axis"),
    Field("amplitudes", 3, "rad", "step amplitude per axis"),
    Field("segment_end", 3, "s", "end of each axis' own step segment, for step metrics",
          finite=False),
])
N_REFERENCE = len(REFERENCE)
_R_PRE = REFERENCE.offset("prefilter")
_R_TS, _R_AMP = REFERENCE.offset("step_times"), REFERENCE.offset("amplitudes")
_R_SEG = REFERENCE.offset("segment_end")

# Summary columns (per axis, (B, 3) each), in the order of the kernel's ``summ`` array.
_SUMMARY = ("peak_shaft_torque_Nm", "peak_current_A", "peak_voltage_V",
            "max_tracking_error_rad", "rms_tracking_error_rad", "overshoot_pct",
            "settling_time_s")


# ----------------------------------------------------------------------------------------------
# Compiled blocks.

#: :func:`~spheresim.control.compiled.control_step` itself (its Python function), compiled
#: inline into the batch's tick: a call with eight array arguments per scenario and tick cost
#: the lane loop more than the state-feedback law.
_control_step = nb.njit(inline="always")(control_step.py_func)

#: numba options of the scenario loops compiled without reference counting (``_nrt`` is a
#: numba option its type stubs do not list).
_NO_REFCOUNT: dict[str, Any] = {"cache": True, "_nrt": False}

@nb.njit(cache=True, inline="always")
def _start(pre, x0, st, summ, last_out, seg_first, seg_last):
    """A step scenario's running state at its start (the prefilter at rest at ``x0``)."""
    prefilter_reset(pre, x0, st)
    for i in range(7):
        for j in range(3):
            summ[i, j] = 0.0
    for j in range(3):
        last_out[j] = -1
        seg_first[j] = -1
        seg_last[j] = -1


@nb.njit(cache=True, inline="always")
def _control_tick(p, c, r, pre, x, k, dt, rec, xs, vs, refs, tgts, summ, st, cs, tgt, rq, rqd,
                  rqdd, v, last_out, seg_first, seg_last):
    """Tick ``k`` of a step scenario before its plant step: the step target, the prefilter, the
    controller's commands into ``v`` (clipped by the drive), the recorded row (``rec``) and the
    running metrics, for the plant state ``x`` (9,) at the tick."""
    t = k * dt
    for j in range(3):
        tgt[j] = r[_R_AMP + j] if t >= r[_R_TS + j] else 0.0
    prefilter_step(pre, tgt, dt, st, rq, rqd, rqdd)
    _control_step(c, x, rq, rqd, rqdd, dt, cs, v)
    for j in range(3):
        v[j] = command_clip(p, actuator_offset(j), v[j])
    if rec:
        for i in range(9):
            xs[k, i] = x[i]
        for j in range(3):
            vs[k, j] = v[j]
            refs[k, j], refs[k, 3 + j], refs[k, 6 + j] = rq[j], rqd[j], rqdd[j]
            tgts[k, j] = tgt[j]
    for j in range(3):
        tq = abs(shaft_torque(p, actuator_offset(j), x[6 + j]))
        summ[0, j] = max(summ[0, j], tq)
        summ[1, j] = max(summ[1, j], abs(x[6 + j]))
        summ[2, j] = max(summ[2, j], abs(v[j]))
        e = rq[j] - x[j]
        summ[3, j] = max(summ[3, j], abs(e))
        summ[4, j] += e * e
        amp = r[_R_AMP + j]
        if amp != 0.0 and t >= r[_R_TS + j] and t < r[_R_SEG + j]:
            if seg_first[j] < 0:
                seg_first[j] = k
            seg_last[j] = k
            s = 1.0 if amp > 0.0 else -1.0
            summ[5, j] = max(summ[5, j], 100.0 * s * (x[j] - amp) / abs(amp))
            if abs(x[j] - amp) > 0.02 * abs(amp):
                last_out[j] = k


@nb.njit(cache=True, inline="always")
def _finish(r, x, dt, n, summ, last_out, seg_first, seg_last, xf):
    """The metrics of a finished step scenario (rms, overshoot, settling) and its final
    state ``x`` into ``xf``."""
    for j in range(3):
        summ[4, j] = math.sqrt(summ[4, j] / n)
        if r[_R_AMP + j] == 0.0 or seg_first[j] < 0:
            summ[5, j] = math.nan
            summ[6, j] = math.nan
        elif last_out[j] < 0:
            summ[6, j] = 0.0
        elif last_out[j] >= seg_last[j]:
            summ[6, j] = math.inf
        else:
            summ[6, j] = (last_out[j] + 1 - seg_first[j]) * dt
    for i in range(9):
        xf[i] = x[i]


@nb.njit(cache=True)
def _run_one(p, c, r, x0, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf):
    """One step scenario; trajectories into xs (n, 9), vs (n, 3), refs (n, 9), tgts (n, 3)
    when ``rec``; running metrics into summ (7, 3); final state into xf (9,)."""
    x = x0.copy()
    work = np.empty((5, 9))
    v = np.zeros(3)
    cs = np.zeros(N_CONTROLLER_STATE)
    st = np.zeros(N_PREFILTER_STATE)
    ref = np.zeros((4, 3))
    marks = np.empty((3, 3), np.int64)
    # (prefilter_reset allocates: here, not in the loop compiled without reference counting)
    _start(r[_R_PRE:_R_PRE + N_PREFILTER], x0, st, summ, marks[0], marks[1], marks[2])
    _one_loop(p, c, r, x0, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf, x, work, v, cs,
              st, ref, marks)


# Without reference counting, as _lanes_loop below: the inlined tick takes its ~20 arrays as
# arguments, and numba's inliner gives each a reference-count increment and decrement per tick
# (measured: +20 % per step against the same tick written out in the loop).
@nb.njit(**_NO_REFCOUNT)
def _one_loop(p, c, r, x0, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf, x, work, v, cs,
              st, ref, marks):
    pre = r[_R_PRE:_R_PRE + N_PREFILTER]
    h = dt / substeps
    for k in range(n):
        _control_tick(p, c, r, pre, x, k, dt, rec, xs, vs, refs, tgts, summ, st, cs, ref[0],
                      ref[1], ref[2], ref[3], v, marks[0], marks[1], marks[2])
        if k < n - 1:
            _rk4_inplace(x, v, p, h, substeps, work[0], work[1], work[2], work[3], work[4])
    _finish(r, x, dt, n, summ, marks[0], marks[1], marks[2], xf)


@nb.njit(cache=True)
def _run_lanes(ps, cs, rs, x0s, lo, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf):
    """Scenarios ``lo .. lo + LANES`` (those that exist) as :func:`_run_one` does them, with
    the plant of all of them stepped as one lane block (:func:`~spheresim.model.kernel.rk4_lanes`,
    vectorised across the scenarios); the controller, prefilter, recording and metrics of each
    scenario run per lane on its own rows, the same blocks as :func:`_run_one`."""
    y = np.empty(9 * LANES)
    vl = np.zeros(3 * LANES)
    pl = np.empty(N_PARAMS * LANES)
    to_lanes(x0s, lo, y)
    to_lanes(ps, lo, pl)
    work = np.empty((6, 9 * LANES))
    x = np.empty((LANES, 9))
    v = np.zeros((LANES, 3))
    cst = np.zeros((LANES, N_CONTROLLER_STATE))
    st = np.zeros((LANES, N_PREFILTER_STATE))
    ref = np.zeros((LANES, 4, 3))
    marks = np.empty((LANES, 3, 3), np.int64)
    # (prefilter_reset allocates: here, not in the loop compiled without reference counting)
    for lane in range(min(LANES, ps.shape[0] - lo)):
        b = lo + lane
        _start(rs[b, _R_PRE:_R_PRE + N_PREFILTER], x0s[b], st[lane], summ[b], marks[lane, 0],
               marks[lane, 1], marks[lane, 2])
    _lanes_loop(ps, cs, rs, x0s, lo, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf, y, vl,
                pl, work, x, v, cst, st, ref, marks)


# Without reference counting (``_nrt=False``): the loop takes a dozen row views per scenario
# and tick, and their reference counts (atomic increments and decrements, not removed by numba's
# pruning here) cost more than the controller itself. The views never outlive the call; every
# array is allocated by the caller, and nothing called from here may allocate (numba compiles
# the callees without reference counting too).
@nb.njit(**_NO_REFCOUNT)
def _lanes_loop(ps, cs, rs, x0s, lo, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf, y, vl,
                pl, work, x, v, cst, st, ref, marks):
    nl = min(LANES, ps.shape[0] - lo)
    h = dt / substeps
    for k in range(n):
        for lane in range(nl):
            b = lo + lane
            xb = x[lane]
            for i in range(9):
                xb[i] = y[i * LANES + lane]
            r = rs[b]
            rf = ref[lane]
            mk = marks[lane]
            _control_tick(ps[b], cs[b], r, r[_R_PRE:_R_PRE + N_PREFILTER], xb, k, dt, rec,
                          xs[b], vs[b], refs[b], tgts[b], summ[b], st[lane], cst[lane],
                          rf[0], rf[1], rf[2], rf[3], v[lane], mk[0], mk[1], mk[2])
            for j in range(3):
                vl[j * LANES + lane] = v[lane, j]
        if k < n - 1:
            rk4_lanes(y, vl, pl, h, substeps, work[0], work[1], work[2], work[3], work[4],
                      work[5])
    for lane in range(nl):
        b = lo + lane
        for i in range(9):
            x[lane, i] = y[i * LANES + lane]
        mk = marks[lane]
        _finish(rs[b], x[lane], dt, n, summ[b], mk[0], mk[1], mk[2], xf[b])


@nb.njit(cache=True, parallel=True)
def _run_batch(ps, cs, rs, x0s, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf):
    for g in nb.prange((ps.shape[0] + LANES - 1) // LANES):
        _run_lanes(ps, cs, rs, x0s, g * LANES, dt, n, substeps, rec, xs, vs, refs, tgts, summ,
                   xf)


@nb.njit(cache=True)
def _run_serial(ps, cs, rs, x0s, dt, n, substeps, rec, xs, vs, refs, tgts, summ, xf):
    """:func:`_run_batch` on the calling thread (a batch of one: no thread team to wake)."""
    for b in range(ps.shape[0]):
        _run_one(ps[b], cs[b], rs[b], x0s[b], dt, n, substeps, rec, xs[b], vs[b], refs[b],
                 tgts[b], summ[b], xf[b])


@nb.njit(cache=True)
def _fly_one(p, c, smp, h, xs, vs):
    """:func:`spheresim.pipeline.fly.fly`'s control loop for one maneuver: samples ``smp`` (N, 10) =
    t, q_s, qd_s, qdd_s at the source rate; the reference between samples is the shaper's exact
    quadratic. States at the samples into xs (N, 9), first voltage of each sample into vs."""
    nsmp = smp.shape[0]
    x = xs[0].copy()
    k1 = np.empty(9)
    k2 = np.empty(9)
    k3 = np.empty(9)
    k4 = np.empty(9)
    tmp = np.empty(9)
    v = np.zeros(3)
    cs = np.zeros(N_CONTROLLER_STATE)
    rq = np.zeros(3)
    rqd = np.zeros(3)
    rqdd = np.zeros(3)
    for k in range(nsmp):
        for i in range(9):
            xs[k, i] = x[i]
        if k == nsmp - 1:
            for j in range(3):
                vs[k, j] = vs[k - 1, j] if k > 0 else 0.0
            break
        dt_src = smp[k + 1, 0] - smp[k, 0]
        sub = max(1, int(np.rint(dt_src / h)))
        hh = dt_src / sub
        for m in range(sub):
            tau = m * hh
            for j in range(3):
                rq[j], rqd[j], rqdd[j] = segment_value(smp[k, 1 + j], smp[k, 4 + j],
                                                       smp[k, 7 + j], tau, 1.0)
            control_step(c, x, rq, rqd, rqdd, hh, cs, v)
            for j in range(3):
                v[j] = command_clip(p, actuator_offset(j), v[j])
                if m == 0:
                    vs[k, j] = v[j]
            _rk4_inplace(x, v, p, hh, 1, k1, k2, k3, k4, tmp)


@nb.njit(cache=True, parallel=True)
def _fly_batch(ps, cs, smp, offsets, h, xs, vs):
    for b in nb.prange(ps.shape[0]):
        lo, hi = offsets[b], offsets[b + 1]
        _fly_one(ps[b], cs[b], smp[lo:hi], h, xs[lo:hi], vs[lo:hi])


@nb.njit(cache=True)
def _tick(p, c, x, rq, rqd, rqdd, dt, cs, out_x, out_v):
    """One real-time tick: controller, drive clip, one RK4 step of the plant."""
    k1 = np.empty(9)
    k2 = np.empty(9)
    k3 = np.empty(9)
    k4 = np.empty(9)
    tmp = np.empty(9)
    control_step(c, x, rq, rqd, rqdd, dt, cs, out_v)
    for j in range(3):
        out_v[j] = command_clip(p, actuator_offset(j), out_v[j])
    for i in range(9):
        out_x[i] = x[i]
    _rk4_inplace(out_x, out_v, p, dt, 1, k1, k2, k3, k4, tmp)


@nb.njit(cache=True)
def _play_tick(p, c, x, seg, tau, dt, cs, ref, v, work):
    """One real-time tick from a shaped segment, in place and allocation-free: the segment's
    playback at ``tau`` s into it (into ``ref`` (3, 3)), the controller, the drive clip and one
    RK4 step of ``dt`` s of the plant state ``x`` (9,); ``work`` (5, 9) is the RK4's scratch."""
    for j in range(3):
        ref[0, j], ref[1, j], ref[2, j] = segment_value(seg[0, j], seg[1, j], seg[2, j], tau,
                                                        1.0)
    control_step(c, x, ref[0], ref[1], ref[2], dt, cs, v)
    for j in range(3):
        v[j] = command_clip(p, actuator_offset(j), v[j])
    _rk4_inplace(x, v, p, dt, 1, work[0], work[1], work[2], work[3], work[4])


# ----------------------------------------------------------------------------------------------
# Scenarios and packing.

#: Keys of ``BatchScenario.gains`` passed to :func:`make_controller`.
_FACTORY_KEYS = ("spec", "q_diag", "r", "lqi_q_diag", "lqi_q_integral", "model", "digital")


@dataclass(frozen=True)
class BatchScenario:
    """One closed-loop run of a batch.

    Attributes
    ----------
    machine : Machine
        The simulated machine.
    controller : str
        One of :data:`spheresim.control.registry.CONTROLLERS`.
    gains : mapping
        Design settings: keyword arguments of :func:`make_controller` (``spec``, ``q_diag``,
        ``r``, ``lqi_q_diag``, ``lqi_q_integral``, ``model``, ``digital``), and for the
        computed-torque controller ``natural_frequency_rad_s``, ``damping_ratio``,
        ``integral_rate_rad_s``, ``current_bandwidth_rad_s``; for LQI ``tracking_time_s``.
    scenario : StepScenario
        Step targets (rad) and their times (s).
    x0 : (9,) sequence, optional
        Initial state (angles rad, rates rad/s, currents A); zeros if omitted.
    coupled : bool
        Simulate the coupled rings (True) or each ring alone at its home inertia.
    model_coupled : bool
        Whether the computed-torque controller's model includes the coupling.
    label : str
        Free text carried into the result.
    """

    machine: Machine
    controller: str = "pole-placement"
    gains: Mapping[str, Any] = field(default_factory=dict)
    scenario: StepScenario = StepScenario()
    x0: tuple[float, ...] | None = None
    coupled: bool = True
    model_coupled: bool = True
    label: str = ""


def _check_scenario(s: BatchScenario, where: str) -> None:
    if not isinstance(s, BatchScenario):
        raise InputError(f"{where}: expected a BatchScenario, got {type(s).__name__}")
    if s.controller not in CONTROLLERS:
        raise InputError(f"{where}: controller {s.controller!r} is unknown; expected one of "
                         f"{', '.join(CONTROLLERS)}")
    allowed = set(_FACTORY_KEYS) | set(controller_info(s.controller).settings)
    for key in s.gains:
        if key not in allowed:
            raise InputError(f"{where}: gains key {key!r} is unknown for {s.controller}; "
                             f"expected one of {', '.join(sorted(allowed))}")
    if s.x0 is not None:
        x0 = np.asarray(s.x0, dtype=float)
        if x0.shape != (9,) or not np.all(np.isfinite(x0)):
            raise InputError(f"{where}: x0 = {s.x0!r}; expected 9 finite numbers")


def _freeze(value: Any) -> Any:
    """A hashable stand-in for settings (mappings, lists and arrays become tuples)."""
    if isinstance(value, Mapping):
        return tuple(sorted((k, _freeze(v)) for k, v in value.items()))
    if isinstance(value, np.ndarray):
        return (value.shape, tuple(value.ravel().tolist()))
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def build_controller(machine: Machine, controller: str, gains: Mapping[str, Any] | None = None,
                     *, dt_s: float, model_coupled: bool = True):
    """The controller block and prefilter a batch scenario stands for: what
    :func:`make_controller` builds with the scenario's design keys and the controller's extra
    settings (computed torque, LQI). Returns ``(controller, prefilter)``; the single-run path
    runs these, the batch engine their rows."""
    gains = dict(gains or {})
    fkw = {k: gains[k] for k in _FACTORY_KEYS if k in gains}
    settings = {k: gains[k] for k in controller_info(controller).settings if k in gains}
    return make_controller(controller, machine, dt_s=dt_s, model_coupled=model_coupled,
                           settings=settings, **fkw)


def pack_reference(pre, scenario: StepScenario) -> np.ndarray:
    """The reference row (:data:`REFERENCE`): the step scenario and the prefilter (None, or a
    block of :mod:`spheresim.control.reference` with its ``row``)."""
    row = (PREFILTER.pack(mode=0, shaper=np.zeros(N_SHAPER), smoothing_ad=np.zeros(27),
                          smoothing_bd=np.zeros(9)) if pre is None else getattr(pre, "row", None))
    if row is None or np.shape(row) != (N_PREFILTER,):
        raise InputError(f"prefilter {type(pre).__name__} has no compiled form; expected "
                         "None, ShapedReference or ReferenceModel")
    events = sorted(set(scenario.step_times_s)) + [math.inf]
    return REFERENCE.pack(
        prefilter=row, step_times=scenario.step_times_s, amplitudes=scenario.amplitude_rad,
        segment_end=[min(e for e in events if e > ts) for ts in scenario.step_times_s])


@dataclass
class PackedBatch:
    """A batch ready for the compiled call: one row per scenario.

    ``plant`` (B, N_PARAMS), ``controller`` (B, N_CONTROLLER), ``reference`` (B, N_REFERENCE),
    ``x0`` (B, 9); ``torque_limit`` (B, 3) the motors' peak torque (N·m); ``labels``.
    """

    plant: np.ndarray
    controller: np.ndarray
    reference: np.ndarray
    x0: np.ndarray
    torque_limit: np.ndarray
    labels: list[str]
    pack_s: float = 0.0

    def __len__(self) -> int:
        return self.plant.shape[0]


def pack_batch(scenarios: Sequence[BatchScenario], *, dt_s: float = 1e-3) -> PackedBatch:
    """Design every scenario's controller (cached per distinct design) and pack the rows."""
    t0 = time.perf_counter()
    if len(scenarios) == 0:
        raise InputError("scenarios: expected at least one BatchScenario")
    b = len(scenarios)
    ps = np.empty((b, N_PARAMS))
    cs = np.empty((b, N_CONTROLLER))
    rs = np.empty((b, N_REFERENCE))
    x0 = np.zeros((b, 9))
    lim = np.empty((b, 3))
    plants: dict = {}
    designs: dict = {}
    refs: dict = {}
    for i, s in enumerate(scenarios):
        _check_scenario(s, f"scenarios[{i}]")
        pkey = (s.machine, s.coupled)
        if pkey not in plants:
            plants[pkey] = (pack(Plant.from_machine(s.machine, coupled=s.coupled)),
                            s.machine.motor_array("peak_torque"))
        ps[i], lim[i] = plants[pkey]
        dkey = (s.machine, s.controller, _freeze(s.gains), s.model_coupled)
        if dkey not in designs:
            ctl, pre = build_controller(s.machine, s.controller, s.gains, dt_s=dt_s,
                                        model_coupled=s.model_coupled)
            designs[dkey] = (ctl.row, pre)
        cs[i], pre = designs[dkey]
        sc = s.scenario
        rkey = (dkey, _freeze(sc.step_times_s), _freeze(sc.amplitude_rad))
        if rkey not in refs:
            refs[rkey] = pack_reference(pre, s.scenario)
        rs[i] = refs[rkey]
        if s.x0 is not None:
            x0[i] = s.x0
    return PackedBatch(ps, cs, rs, x0, lim, [s.label for s in scenarios],
                       pack_s=time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# Results.

@dataclass
class BatchResult:
    """A batch of closed-loop runs, sampled at the controller rate (time along axis 1).

    Trajectories (None when run with ``record=False``): ``x`` (B, N, 9) angles (rad), rates
    (rad/s), currents (A); ``v`` (B, N, 3) applied voltages (V); ``q_ref``, ``qd_ref``,
    ``qdd_ref`` (B, N, 3) the reference; ``target`` (B, N, 3) the raw step target.

    Per-scenario metrics, (B, 3) per axis: ``peak_shaft_torque_Nm`` (motor shaft, current
    clipped), ``torque_limit_Nm`` (the motor's peak torque), ``peak_current_A``,
    ``peak_voltage_V``, ``max_tracking_error_rad`` and ``rms_tracking_error_rad`` (reference
    minus angle, whole run), ``overshoot_pct`` and ``settling_time_s`` (2 % band) of each axis'
    own step, read from its step time to the next step of any axis (NaN for a zero step, inf if
    it has not settled by the segment's end). ``x_final`` (B, 9).
    """

    t: np.ndarray
    labels: list[str]
    x_final: np.ndarray
    torque_limit_Nm: np.ndarray
    peak_shaft_torque_Nm: np.ndarray
    peak_current_A: np.ndarray
    peak_voltage_V: np.ndarray
    max_tracking_error_rad: np.ndarray
    rms_tracking_error_rad: np.ndarray
    overshoot_pct: np.ndarray
    settling_time_s: np.ndarray
    x: np.ndarray | None = None
    v: np.ndarray | None = None
    q_ref: np.ndarray | None = None
    qd_ref: np.ndarray | None = None
    qdd_ref: np.ndarray | None = None
    target: np.ndarray | None = None
    plant: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.x_final.shape[0]

    @property
    def torque_margin(self) -> np.ndarray:
        """``1 - peak / limit`` per scenario and axis (negative: the limit was exceeded)."""
        return 1.0 - self.peak_shaft_torque_Nm / self.torque_limit_Nm

    @property
    def finite(self) -> np.ndarray:
        """Scenarios whose final state is finite (B,)."""
        return np.all(np.isfinite(self.x_final), axis=1)

    def shaft_torque(self) -> np.ndarray:
        """Motor shaft torque (N·m), (B, N, 3), ``Kt i`` with the current clipped."""
        if self.x is None or self.plant is None:
            raise InputError("shaft_torque: the batch was run with record=False")
        kt = axis_values(self.plant, "torque_constant")[:, None, :]
        il = axis_values(self.plant, "current_limit")[:, None, :]
        return kt * np.clip(self.x[:, :, 6:9], -il, il)

    def run(self, b: int):
        """Scenario ``b`` as a :class:`~spheresim.pipeline.simulate.SimResult`."""
        from .simulate import SimResult

        x, v, plant = self.x, self.v, self.plant
        q_ref, qd_ref, qdd_ref, target = self.q_ref, self.qd_ref, self.qdd_ref, self.target
        # record=True sets all the trajectories, record=False none of them
        if (x is None or v is None or plant is None or q_ref is None or qd_ref is None
                or qdd_ref is None or target is None):
            raise InputError("run: the batch was run with record=False")
        shaft = self.shaft_torque()[b]
        n = axis_values(plant[b], "gear_ratio")
        return SimResult(t=self.t, x=x[b], v=v[b], ring_torque=n * shaft,
                         shaft_torque=shaft, q_ref=q_ref[b], qd_ref=qd_ref[b],
                         qdd_ref=qdd_ref[b], target=target[b],
                         meta={"label": self.labels[b], **self.meta})

    def summary(self) -> dict[str, np.ndarray]:
        """Flat columns per scenario (B,): ``label`` and ``<metric>_<axis>`` for every metric,
        plus ``torque_margin_<axis>`` and ``finite``."""
        out: dict[str, Any] = {"label": np.array(self.labels, dtype=object)}
        for name in (*_SUMMARY, "torque_limit_Nm"):
            arr = getattr(self, name)
            for j, a in enumerate(AXES):
                out[f"{name}_{a}"] = arr[:, j]
        margin = self.torque_margin
        for j, a in enumerate(AXES):
            out[f"torque_margin_{a}"] = margin[:, j]
        out["finite"] = self.finite
        return out


def run_packed(packed: PackedBatch, *, dt_s: float = 1e-3, duration_s: float,
               substeps: int = 1, record: bool = True) -> BatchResult:
    """Run a packed batch in one compiled, parallel call (see :func:`simulate_batch`)."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"dt_s = {dt_s!r}; expected a positive period (s)")
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise InputError(f"duration_s = {duration_s!r}; expected a duration >= 0 (s)")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise InputError(f"substeps = {substeps!r}; expected an integer >= 1")
    b = len(packed)
    n = int(round(duration_s / dt_s)) + 1
    nr = n if record else 1
    # Every recorded element is written by the run: np.empty, not np.zeros. (Measured on this
    # VM: filling fresh np.zeros arrays of 2000 x 1000 x 24 doubles took 0.8 s, np.empty ones
    # 0.08 s: calloc's lazily zeroed small pages fault one by one, numpy's own allocation of a
    # large array asks for transparent huge pages.)
    xs = np.empty((b, nr, 9))
    vs = np.empty((b, nr, 3))
    refs = np.empty((b, nr, 9))
    tgts = np.empty((b, nr, 3))
    summ = np.zeros((b, 7, 3))
    xf = np.zeros((b, 9))
    t0 = time.perf_counter()
    run = _run_serial if b == 1 else _run_batch
    run(packed.plant, packed.controller, packed.reference, packed.x0, float(dt_s), n,
               substeps, record, xs, vs, refs, tgts, summ, xf)
    wall = time.perf_counter() - t0
    res = BatchResult(
        t=np.arange(n) * dt_s, labels=list(packed.labels), x_final=xf,
        torque_limit_Nm=packed.torque_limit.copy(),
        **{name: summ[:, i, :] for i, name in enumerate(_SUMMARY)},
        plant=packed.plant,
        meta={"dt_s": dt_s, "substeps": substeps, "steps": n, "kernel_wall_s": wall,
              "pack_wall_s": packed.pack_s},
    )
    if record:
        res.x, res.v, res.target = xs, vs, tgts
        res.q_ref, res.qd_ref, res.qdd_ref = refs[:, :, 0:3], refs[:, :, 3:6], refs[:, :, 6:9]
    return res


def simulate_batch(scenarios: Sequence[BatchScenario], *, dt_s: float = 1e-3,
                   duration_s: float | None = None, substeps: int = 1,
                   record: bool = True) -> BatchResult:
    """Run every scenario's closed loop in one compiled call, in parallel over the cores.

    Each run equals :func:`spheresim.pipeline.simulate.simulate_closed_loop` of a
    :class:`~spheresim.model.kernel.FastPlant` with the controller and prefilter of
    :func:`build_controller` (i.e. :func:`make_controller`), the scenario's step targets and
    initial state.

    Parameters
    ----------
    scenarios
        The runs; they may differ in machine, controller, gains, steps and initial state.
    dt_s
        Controller period (s); the plant takes ``substeps`` RK4 steps per period.
    duration_s
        Simulated time (s), the same for all; default: the longest scenario's duration.
    record
        Keep the trajectories (B, N, ...) or only the per-scenario metrics (memory O(B)).

    Returns
    -------
    BatchResult
    """
    if duration_s is None:
        duration_s = max(s.scenario.duration_s for s in scenarios) if scenarios else 0.0
    packed = pack_batch(scenarios, dt_s=dt_s)
    return run_packed(packed, dt_s=dt_s, duration_s=float(duration_s), substeps=substeps,
                      record=record)


def thesis_scenario(machine: Machine | str = "thesis", *, controller: str = "pole-placement",
                    dt_s: float = 1e-3, record: bool = True) -> BatchResult:
    """The thesis' step scenario (Section 5.3: 10 s, the nonlinear coupled machine with motors,
    ``dt_s`` control period, the controller designed on the spot) through the batch engine."""
    from ..model.machine import load_machine

    m = load_machine(machine) if isinstance(machine, str) else machine
    return simulate_batch([BatchScenario(m, controller)], dt_s=dt_s, record=record)


# ----------------------------------------------------------------------------------------------
# Maneuvers: the fly pipeline's front part in Python, the closed loops compiled.

@dataclass(frozen=True)
class ManeuverScenario:
    """One maneuver flown on one machine (the settings of :func:`spheresim.pipeline.fly.fly`).

    ``trace`` a :class:`~spheresim.sources.FlightTrace`; ``cueing`` one of
    :data:`~spheresim.cueing.CUEING_MODES` (default the fly default); ``cueing_params`` a
    :class:`~spheresim.cueing.CueingParams` (defaults if None); ``gains`` as for
    :class:`BatchScenario` (the design is digital, as in fly).
    """

    trace: Any
    machine: Machine
    controller: str = "computed-torque"
    gains: Mapping[str, Any] = field(default_factory=dict)
    cueing: str = DEFAULT_CUEING
    cueing_params: Any = None
    label: str = ""


def maneuver_front(trace, machine: Machine, *, cueing: str = DEFAULT_CUEING,
                   cueing_params=None, progress=None) -> ManeuverFront:
    """Cueing -> inverse kinematics -> shaping of a whole trace by the pipeline's
    :class:`~spheresim.pipeline.front.FrontEnd` (they do not depend on the machine's response;
    they run on the source's time base). ``cueing_params`` is a
    :class:`~spheresim.cueing.CueingParams`, a TOML path or None."""
    from ..control.shaping import AxisLimits

    front = FrontEnd(AxisLimits.for_flight(machine), cueing=cueing, cueing_params=cueing_params)
    return front.run(trace, progress=progress)


def simulate_maneuver_batch(runs: Sequence[ManeuverScenario], *,
                            control_rate_hz: float = 1000.0,
                            fronts: Sequence[ManeuverFront] | None = None) -> list:
    """Fly every run: front parts in Python (or given in ``fronts``), then all closed loops in
    one compiled call. Returns one :class:`spheresim.pipeline.fly.FlyResult` per run, equal to
    :func:`spheresim.pipeline.fly.fly` with the same settings."""
    from .flight_result import FlyResult

    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
        raise InputError(f"control_rate_hz = {control_rate_hz}; expected a positive number")
    if len(runs) == 0:
        raise InputError("runs: expected at least one ManeuverScenario")
    wall0 = time.perf_counter()
    h = 1.0 / control_rate_hz
    if fronts is None:
        fronts = [maneuver_front(r.trace, r.machine, cueing=r.cueing,
                                 cueing_params=r.cueing_params) for r in runs]
    b = len(runs)
    lens = [len(r.trace.t_s) for r in runs]
    offsets = np.zeros(b + 1, dtype=np.int64)
    offsets[1:] = np.cumsum(lens)
    smp = np.zeros((offsets[-1], 10))
    xs = np.zeros((offsets[-1], 9))
    vs = np.zeros((offsets[-1], 3))
    ps = np.empty((b, N_PARAMS))
    cs = np.empty((b, N_CONTROLLER))
    designs: dict = {}
    for i, (r, f) in enumerate(zip(runs, fronts, strict=True)):
        lo, hi = offsets[i], offsets[i + 1]
        smp[lo:hi, 0] = r.trace.t_s
        smp[lo:hi, 1:4], smp[lo:hi, 4:7], smp[lo:hi, 7:10] = f.q_ref, f.qd_ref, f.qdd_ref
        xs[lo, 0:3] = f.q_target[0]
        ps[i] = pack(Plant.from_machine(r.machine))
        gains = {"digital": True, **dict(r.gains)}
        key = (r.machine, r.controller, _freeze(gains))
        if key not in designs:
            ctl, _ = build_controller(r.machine, r.controller, gains, dt_s=h)
            designs[key] = ctl.row
        cs[i] = designs[key]
    front_s = time.perf_counter() - wall0
    if b == 1:
        _fly_one(ps[0], cs[0], smp, h, xs, vs)
    else:
        _fly_batch(ps, cs, smp, offsets, h, xs, vs)
    wall = time.perf_counter() - wall0
    out = []
    for i, (r, f) in enumerate(zip(runs, fronts, strict=True)):
        lo, hi = offsets[i], offsets[i + 1]
        x = xs[lo:hi].copy()
        kt = axis_values(ps[i], "torque_constant")
        il = axis_values(ps[i], "current_limit")
        out.append(FlyResult(
            trace=r.trace, machine=r.machine, cueing=r.cueing, controller=r.controller,
            target_R_BI=f.target_R_BI, q_target=f.q_target, q_ref=f.q_ref, qd_ref=f.qd_ref,
            x=x, v=vs[lo:hi].copy(), shaft_torque=kt * np.clip(x[:, 6:9], -il, il),
            capability_exceeded=f.capability_exceeded,
            meta={"wall_time_s": wall / b, "batch_wall_s": wall, "front_wall_s": front_s,
                  "control_rate_hz": control_rate_hz, "label": r.label}))
    return out


# ----------------------------------------------------------------------------------------------
# The real-time tick, compiled.

class CompiledLoop:
    """Controller and plant of one machine as one compiled tick, for a paced loop: the
    controller's state lives here, the plant state is passed in and out.

    ``tick(x, q_ref, qd_ref, qdd_ref, dt) -> (x_next, v)``: the controller period, the drive's
    clip and one RK4 step of ``dt`` seconds.
    """

    def __init__(self, plant: Plant, controller) -> None:
        self._p = pack(plant)
        self._c = controller.row
        self._cs = np.zeros(N_CONTROLLER_STATE)
        self._x = np.zeros(9)
        self._v = np.zeros(3)
        self._ref = np.zeros((3, 3))
        self._work = np.zeros((5, 9))

    def reset(self) -> None:
        """Clear the controller's state."""
        self._cs[:] = 0.0

    def tick(self, x: np.ndarray, q_ref: np.ndarray, qd_ref: np.ndarray,
             qdd_ref: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One tick; returns the next state (9,) and the applied voltages (3,) (views into
        buffers reused by the next tick: copy them to keep them)."""
        _tick(self._p, self._c, x, q_ref, qd_ref, qdd_ref, dt, self._cs, self._x, self._v)
        return self._x, self._v

    def play(self, x: np.ndarray, seg: np.ndarray, tau: float, dt: float) -> np.ndarray:
        """One tick from a shaped segment ``seg`` (3, 3: start angles rad, start rates rad/s,
        accelerations rad/s²) played ``tau`` s into it, as the real-time loop runs it: the
        plant state ``x`` (9,) is advanced by ``dt`` s in place; returns the applied voltages
        (3,) (a buffer reused by the next tick). One compiled call, no array made."""
        _play_tick(self._p, self._c, x, seg, tau, dt, self._cs, self._ref, self._v, self._work)
        return self._v
