"""The compiled laws of the real-time tick (runtime/rtcore.py) against independent references:
the limit definitions of docs/safety.md and docs/runtime.md written out here in numpy,
hand-computed cases, and hypothesis properties across (and beyond) the envelope; the log row
against the column definitions; the real-time environment's settings and their restoration.
No timing is asserted."""

import gc
import math
import os
import time

import numba as nb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spheresim.errors import InputError
from spheresim.model.machine import AXES
from spheresim.runtime import rtcore
from spheresim.runtime.clock import measure_floor
from spheresim.runtime.limits import CommandLimiter, ReferenceGuard, SafetyLimits
from spheresim.runtime.log import (
    COLUMNS,
    ROW_GROUPS,
    ROW_WIDTH,
    STRING_COLUMNS,
    decode_rows,
    encode_row,
)
from spheresim.runtime.rtenv import RealTimeEnvironment, sleeping_pacing
from spheresim.runtime.supervisor import Supervisor, SupervisorConfig


# --------------------------------------------------------------------------------------------
# measured checks: the definitions of docs/runtime.md ("a measured breach (rate +10 %,
# current +5 %, angle, tracking error > 15 deg)") written independently
# --------------------------------------------------------------------------------------------
def _expected_reason(lim: SafetyLimits, cfg: SupervisorConfig, q, qd, i, ref_q, tracking):
    """The first failed check and its axis, from the documented definitions."""
    for name, bad in (
            ("rate", np.abs(qd) > lim.rate_rad_s * (1 + cfg.rate_tolerance)),
            ("current", np.abs(i) > lim.current_A * (1 + cfg.current_tolerance)),
            ("angle", (q < lim.angle_min_rad - cfg.angle_tolerance_rad)
             | (q > lim.angle_max_rad + cfg.angle_tolerance_rad)),
            ("tracking", (~(np.abs(ref_q - q) <= cfg.max_tracking_error_rad)) if tracking
             else np.zeros(3, dtype=bool))):
        if bad.any():
            return name, int(np.flatnonzero(bad)[0])
    return "ok", 0


_val = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(scale=st.lists(st.floats(0.0, 1.4), min_size=9, max_size=9),
       sign=st.lists(st.sampled_from([-1.0, 1.0]), min_size=9, max_size=9),
       err=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3), tracking=st.booleans())
def test_measured_check_trips_the_documented_reason_across_and_beyond_the_envelope(
        machine, scale, sign, err, tracking):
    cfg = SupervisorConfig(angle_min_rad=-3.0, angle_max_rad=3.0)
    s = Supervisor(machine, period_s=1e-3, config=cfg)
    lim = s.limits
    scale, sign = np.array(scale), np.array(sign)
    # Up to 1.4x each limit, so that states inside, at and beyond every threshold occur.
    q = sign[0:3] * scale[0:3] * (3.0 + cfg.angle_tolerance_rad)
    qd = sign[3:6] * scale[3:6] * lim.rate_rad_s * (1 + cfg.rate_tolerance)
    i = sign[6:9] * scale[6:9] * lim.current_A * (1 + cfg.current_tolerance)
    ref_q = q + np.array(err)
    x = np.concatenate([q, qd, i])
    code = rtcore.measured_check(s.trip, x, ref_q, cfg.max_tracking_error_rad, tracking)
    got = (rtcore.CHECK_REASONS[code // 4], code % 4)
    assert got == _expected_reason(lim, cfg, q, qd, i, ref_q, tracking)


def test_measured_check_hand_cases(sup):
    lim, cfg = sup.limits, sup.config
    x = np.zeros(9)
    ref = np.zeros(3)
    assert rtcore.measured_check(sup.trip, x, ref, cfg.max_tracking_error_rad, True) == 0
    x[4] = -1.11 * lim.rate_rad_s[1]  # 11 % over on the middle ring: beyond the +10 %
    assert rtcore.measured_check(sup.trip, x, ref, 0.26, True) == 1 * 4 + 1
    x[4] = -1.09 * lim.rate_rad_s[1]  # 9 % over: within the tolerance
    assert rtcore.measured_check(sup.trip, x, ref, 0.26, True) == 0
    x[8] = 1.06 * lim.current_A[2]  # +6 % current on the inner motor
    assert rtcore.measured_check(sup.trip, x, ref, 0.26, True) == 2 * 4 + 2
    x[8] = 0.0
    ref[0] = math.radians(15.5)  # 15.5 deg tracking error on the outer ring
    assert rtcore.measured_check(sup.trip, x, ref, math.radians(15.0), True) == 4 * 4 + 0
    assert rtcore.measured_check(sup.trip, x, ref, math.radians(15.0), False) == 0
    ref[0] = np.nan  # a non-finite reference is a tracking failure, never a pass
    assert rtcore.measured_check(sup.trip, x, ref, math.radians(15.0), True) == 4 * 4 + 0


def test_take_feedback_refuses_any_non_finite_value_and_keeps_the_last():
    x = np.arange(9.0)
    good = np.array([0.1, 0.2, 0.3])
    for k in range(9):
        parts = [good.copy(), good.copy(), good.copy()]
        parts[k // 3][k % 3] = np.nan if k % 2 else np.inf
        assert not rtcore.take_feedback(*parts, x)
        assert np.array_equal(x, np.arange(9.0))
    assert rtcore.take_feedback(good, 2 * good, 3 * good, x)
    assert np.array_equal(x, np.concatenate([good, 2 * good, 3 * good]))


# --------------------------------------------------------------------------------------------
# the reference guard: hand-computed steps (the guard is a double integrator under limits)
# --------------------------------------------------------------------------------------------
def test_guard_hand_computed_steps(sup):
    h = 1e-3
    g = ReferenceGuard(sup.limits, h)
    amax, vmax = sup.limits.accel_rad_s2, sup.limits.rate_rad_s
    # A feasible continuation passes exactly: q, qd, qdd as asked, state advanced by
    # q + qd h + qdd h^2 / 2.
    g.reset([0.1, 0.2, 0.3], [0.0, 0.0, 0.0])
    q, qd, qdd = g.step([0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [1.0, -1.0, 0.5])
    assert np.array_equal(q, [0.1, 0.2, 0.3]) and np.array_equal(qdd, [1.0, -1.0, 0.5])
    assert np.allclose(g.q, np.array([0.1, 0.2, 0.3]) + 0.5 * np.array([1.0, -1.0, 0.5]) * h * h,
                       rtol=0, atol=1e-15)
    assert np.allclose(g.qd, np.array([1.0, -1.0, 0.5]) * h, rtol=0, atol=1e-15)
    assert not g.limited.any()
    # A jump of 1 rad from rest: the guard accelerates at the limit towards it (bang-bang),
    # so after n steps from rest the rate is n * amax * h, below the rate limit.
    g.reset(np.zeros(3))
    for n in range(1, 11):
        q, qd, qdd = g.step(np.ones(3), np.zeros(3), np.zeros(3))
        assert np.allclose(qdd, amax, rtol=1e-12) and g.limited.all()
        assert np.allclose(g.qd, n * amax * h, rtol=1e-9)
    # Far away at the rate limit, the guard holds the rate limit (never beyond).
    g.reset(np.zeros(3), vmax)
    for _ in range(20):
        q, qd, qdd = g.step(np.full(3, 100.0), np.zeros(3), np.zeros(3))
        assert np.all(np.abs(qd) <= vmax * (1 + 1e-12))
    assert np.allclose(g.qd, vmax, rtol=1e-12)


def test_guard_step_into_and_step_agree_and_step_returns_copies(sup):
    a, b = ReferenceGuard(sup.limits, 1e-3), ReferenceGuard(sup.limits, 1e-3)
    rng = np.random.default_rng(3)
    kept = []
    for _ in range(200):
        req = rng.normal(size=(3, 3))
        q, qd, qdd = a.step(*req)
        kept.append(q)
        buf = b.step_into(*req)
        assert np.array_equal(buf[0], q) and np.array_equal(buf[1], qd) and \
            np.array_equal(buf[2], qdd)
    # step's results are the caller's: later steps did not change them
    assert not all(np.array_equal(kept[0], k) for k in kept[1:])


# --------------------------------------------------------------------------------------------
# the command limiter: hand-computed with the winding's exact response
# --------------------------------------------------------------------------------------------
def test_command_limiter_hand_computed(machine):
    lim = SafetyLimits.from_machine(machine)
    h = 1e-3
    cl = CommandLimiter(lim, h)
    j = 0
    R, L = lim.resistance[j], lim.inductance[j]
    ke_n = lim.back_emf_constant[j] * lim.gear_ratio[j]
    e = math.exp(-h * R / L)
    i_max = lim.current_A[j] * lim.current_margin
    # At rest with no current, the largest voltage is the one whose end-of-tick current is
    # exactly the target: (1 - e) V / R = i_max.
    v_edge = i_max * R / (1 - e)
    out = cl.limit(np.full(3, 1e4), np.zeros(3), np.zeros(3), np.zeros(3))
    assert out[j] == pytest.approx(min(v_edge, lim.voltage_V[j]), rel=1e-12)
    # A small command passes untouched and nothing is counted.
    cl.reset_counts()
    out = cl.limit(np.full(3, 0.01), np.zeros(3), np.zeros(3), np.zeros(3))
    assert np.array_equal(out, np.full(3, 0.01)) and sum(cl.counts.values()) == 0
    # A ring beyond its rate limit may only be slowed: with current i0 = 0 and rate w the
    # largest voltage is the back-EMF (end-of-tick current <= 0), whatever is asked.
    w = 1.05 * lim.rate_rad_s  # every ring 5 % beyond its own rate limit
    out = cl.limit(np.full(3, 1e4), np.zeros(3), w, np.zeros(3))
    assert out[j] == pytest.approx(min(ke_n * w[j], lim.voltage_V[j]), rel=1e-12)
    assert cl.counts["rate"] == 3


@nb.njit
def _every_law(n, gp, cp, tp, x, req, gs, out4, v, o3, counts, ring, at, seg, ref):
    """Each compiled law n times inside compiled code: what the laws themselves allocate
    (the arrays passed in from Python get a small wrapper each at the boundary, once)."""
    for _ in range(n):
        rtcore.guard_step(gp, gs, 1e-3, req, out4)
        rtcore.command_limit(cp, v, x[0:3], x[3:6], x[6:9], o3, counts)
        rtcore.take_feedback(x[0:3], x[3:6], x[6:9], x)
        rtcore.measured_check(tp, x, x[0:3], 0.2, True)
        rtcore.at_home(x, x[0:3], 0.1, 0.1)
        rtcore.segment_point(seg, 0.5, 1.0, ref)
        rtcore.write_row(ring, 1, at, 0.0, 1.0, 2.0, x[0:4], x[0:3], x[0:3], x[0:3], x[0:3],
                         x, v, 1.0, 1.0, 0.0)


def test_the_compiled_laws_allocate_nothing(sup):
    from numba.core.runtime import _nrt_python, rtsys

    args = (sup.guard.params, sup.command_limiter.params, sup.trip, np.zeros(9),
            np.ones((3, 3)), np.zeros((2, 3)), np.zeros((4, 3)), np.ones(3), np.zeros(3),
            np.zeros(5, dtype=np.int64), np.zeros((4, ROW_WIDTH)), ROW_GROUPS,
            np.ones((3, 3)), np.zeros((3, 3)))
    _every_law(1, *args)  # compile
    was = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()  # numba's own counters of its allocations
    try:
        counts = []
        for n in (1, 1001):
            before = rtsys.get_allocation_stats()
            _every_law(n, *args)
            after = rtsys.get_allocation_stats()
            counts.append((after.alloc - before.alloc, after.mi_alloc - before.mi_alloc))
    finally:
        if not was:
            _nrt_python.memsys_disable_stats()
    # A thousand more runs of every law allocate nothing more than one run.
    assert counts[0] == counts[1]


# --------------------------------------------------------------------------------------------
# playback and the log row
# --------------------------------------------------------------------------------------------
def test_segment_point_is_the_quadratic_played_at_speed():
    seg = np.array([[1.0, 2.0, 3.0], [0.5, -0.5, 0.0], [2.0, 4.0, -6.0]])
    out = np.zeros((3, 3))
    rtcore.segment_point(seg, 0.1, 1.1, out)
    # q0 + v0 tau + a tau^2 / 2; r (v0 + a tau); r^2 a, by hand
    assert np.allclose(out[0], [1.0 + 0.05 + 0.01, 2.0 - 0.05 + 0.02, 3.0 - 0.03], atol=1e-15)
    assert np.allclose(out[1], [1.1 * 0.7, 1.1 * -0.1, 1.1 * -0.6], atol=1e-15)
    assert np.allclose(out[2], [1.21 * 2.0, 1.21 * 4.0, 1.21 * -6.0], atol=1e-15)


def test_write_row_puts_each_value_under_its_column_name():
    ring = np.zeros((3, ROW_WIDTH))
    src = np.array([12.5, 10.0, -20.0, 30.0])
    target = np.array([0.1, 0.2, 0.3])
    rq, rqd, rqdd = np.array([1.0, 2, 3]), np.array([4.0, 5, 6]), np.array([7.0, 8, 9])
    x = np.arange(10.0, 19.0)
    v = np.array([-1.0, -2, -3])
    rtcore.write_row(ring, 2, ROW_GROUPS, 1.25, 3.0, 4.0, src, target, rq, rqd, rqdd, x, v,
                     321.0, 1.0, 0.0)
    row = dict(zip(COLUMNS, ring[2], strict=True))
    assert row["t_s"] == 1.25 and row["tick_us"] == 321.0 and row["drive_ok"] == 1.0
    assert row["fault_latched"] == 0.0
    assert (row["source_t_s"], row["source_roll_deg"], row["source_pitch_deg"],
            row["source_heading_deg"]) == (12.5, 10.0, -20.0, 30.0)
    for k, a in enumerate(("theta", "psi", "phi")):
        assert row[f"{a}_target_rad"] == target[k]
        assert row[f"{a}_ref_rad"] == rq[k] and row[f"{a}_dot_ref_rad_s"] == rqd[k]
        assert row[f"{a}_ddot_ref_rad_s2"] == rqdd[k]
        assert row[f"{a}_rad"] == x[k] and row[f"{a}_dot_rad_s"] == x[3 + k]
    for k, axis in enumerate(AXES):
        assert row[f"i_{axis}_A"] == x[6 + k] and row[f"v_{axis}_V"] == v[k]
    decoded = decode_rows(ring[2:3])
    assert decoded["state"][0] == STRING_COLUMNS["state"][3]
    assert decoded["mode"][0] == STRING_COLUMNS["mode"][4]
    assert np.all(ring[0:2] == 0.0)  # other rows untouched


def test_log_row_width_comes_from_the_column_definitions():
    assert ROW_WIDTH == len(COLUMNS)
    values = [0.5 if c not in STRING_COLUMNS else STRING_COLUMNS[c][-1] for c in COLUMNS]
    row = encode_row(values)
    back = decode_rows(row[None, :])
    assert [back[c][0] for c in COLUMNS] == values
    with pytest.raises(ValueError, match=str(ROW_WIDTH)):
        encode_row(values[:-1])


# --------------------------------------------------------------------------------------------
# the real-time environment and the floor
# --------------------------------------------------------------------------------------------
def test_realtime_environment_restores_gc_and_affinity_and_says_what_it_used():
    was = gc.isenabled()
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    env = RealTimeEnvironment(sched="other")
    with env:
        assert not gc.isenabled()
        if cpus is not None and len(cpus) >= 2:
            assert env.report["affinity"]["used"]
            assert os.sched_getaffinity(0) == set(env.report["affinity"]["loop_cpus"])
        else:
            assert not env.report["affinity"]["used"] and env.report["affinity"]["why"]
        assert env.report["sched"]["policy"] == "SCHED_OTHER"
    assert gc.isenabled() == was
    if cpus is not None:
        assert os.sched_getaffinity(0) == cpus


def test_realtime_environment_restores_even_on_error():
    was = gc.isenabled()
    with pytest.raises(RuntimeError, match="boom"), RealTimeEnvironment(sched="other"):
        raise RuntimeError("boom")
    assert gc.isenabled() == was


def test_fifo_only_with_sleeping_pacing():
    assert sleeping_pacing(period_s=1e-3, spin_s=2e-4)
    assert not sleeping_pacing(period_s=1e-3, spin_s=1e-3)
    with pytest.raises(InputError, match="sleeping pacing"):
        RealTimeEnvironment(sched="fifo", sleeping=False)
    # auto with busy-waiting never takes SCHED_FIFO, and says why
    env = RealTimeEnvironment(sched="auto", sleeping=False, affinity="off", gc_off=False)
    with env:
        assert env.report["sched"]["policy"] == "SCHED_OTHER"
        assert "busy-waiting" in env.report["sched"]["why"]
        if hasattr(os, "sched_getscheduler"):
            assert os.sched_getscheduler(0) == os.SCHED_OTHER
    with pytest.raises(InputError, match="affinity"):
        RealTimeEnvironment(affinity="sometimes")


def test_fifo_where_permitted_is_restored_after():
    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no scheduling policies on this system")
    old = os.sched_getscheduler(0)
    env = RealTimeEnvironment(sched="auto", sleeping=True, affinity="off", gc_off=False)
    with env:
        pol = env.report["sched"]["policy"]
        assert os.sched_getscheduler(0) == (os.SCHED_FIFO if pol == "SCHED_FIFO"
                                            else os.SCHED_OTHER)
        if pol != "SCHED_FIFO":
            assert "not permitted" in env.report["sched"]["why"]
    assert os.sched_getscheduler(0) == old


def test_floor_counts_its_ticks():
    f = measure_floor(0.02, 1e-3)
    assert f["ticks"] == 20 and 0 <= f["missed"] <= f["ticks"]
    assert f["missed_fraction"] == f["missed"] / f["ticks"]


@settings(max_examples=200, deadline=None)
@given(roll=st.floats(-math.pi, math.pi), pitch=st.floats(-1.5, 1.5),
       heading=st.floats(-math.pi, math.pi))
def test_euler_defect_against_scipy_3_2_1(roll, pitch, heading):
    from scipy.spatial.transform import Rotation

    # Body to navigation frame, heading-pitch-roll about z, y', x'' (docs/conventions.md).
    R = Rotation.from_euler("ZYX", [heading, pitch, roll]).as_matrix()
    eul = np.array([roll, pitch, heading])
    assert rtcore.euler_defect(R, eul) < 1e-12
    off = eul + np.array([0.01, 0.0, 0.0])  # 0.01 rad of roll: a defect of that order
    assert 0.005 < rtcore.euler_defect(R, off) < 0.02


def test_all_finite_any_shape():
    assert rtcore.all_finite(np.zeros(3)) and rtcore.all_finite(np.eye(3))
    for bad in (np.nan, np.inf, -np.inf):
        a = np.eye(3)
        a[2, 1] = bad
        assert not rtcore.all_finite(a)


def test_the_loop_gets_the_samples_fields_through_the_ring_bit_for_bit(machine):
    """A record's source columns and target, written by the front half and read by the
    loop's compiled intake, are the very numbers (the log's source columns in degrees as
    log.SourceFields gives them; the target as given)."""
    from scipy.spatial.transform import Rotation

    from spheresim.runtime import front_ring as fr
    from spheresim.runtime.gate import CheckedSample
    from spheresim.runtime.limits import axis_limits
    from spheresim.runtime.live_chain import LiveChain
    from spheresim.runtime.log import SourceFields

    R = Rotation.from_euler("ZYX", [0.3, -0.2, 1.1]).as_matrix()
    chain = LiveChain(axis_limits(machine))
    for k, f in enumerate((np.array([0.1, -9.81, 1e-300]), None)):
        s = CheckedSample(12.345678901234 + k, R, np.array([1.1, -0.2, 0.3]),
                          np.array([1e-9, 2.5, -3.0]), f)
        q = np.array([0.1234567890123, -2.0 / 3.0, np.pi])
        want = np.array(SourceFields()(s))
        chain.ring.write(fr.K_RESYNC, k + 1, 0.5, 0.0, 0.01, q, want)
        assert chain.ingest(np.zeros(3)) & fr.F_RESYNC
        np.testing.assert_array_equal(chain.source_fields, want)
        np.testing.assert_array_equal(chain.q_target, q)
        assert np.isnan(chain.source_fields[-1]) == (f is None)


@pytest.mark.parametrize("controller", ["computed-torque", "lqi"])
def test_python_and_compiled_controllers_fly_the_same_loop(machine, controller):
    # The reference the loop hands the controller is the guard's own buffer; the Python blocks
    # get copies (they may keep a previous reference). Both must fly the same run: the laws
    # are equal to 1e-9 (docs/architecture.md), so any aliasing would show as a difference.
    from spheresim.runtime import PacedTraceSource, RealTimeLoop
    from spheresim.runtime.clock import FakeClock
    from spheresim.sources.base import FlightTrace, euler321_to_R

    t = np.arange(0.0, 2.5, 0.01)
    roll = 0.6 * np.sin(1.3 * t)
    tr = FlightTrace(t_s=t, R_nb=euler321_to_R(roll, 0 * t, 0 * t),
                     euler_rad=np.c_[roll, 0 * t, 0 * t], omega_body_rad_s=np.zeros((len(t), 3)))
    runs = []
    for compiled in (True, False):
        loop = RealTimeLoop(PacedTraceSource(tr), machine, controller=controller,
                            rate_hz=500.0, clock=FakeClock(2e-3), keyboard=False, record=True,
                            compiled_controller=compiled,
                            supervisor_config=SupervisorConfig(soft_start_s=0.3))
        rep = loop.run(2.5)
        assert rep.final_state == "parked"
        runs.append(loop.history())
    a, b = runs
    assert len(a["t_s"]) == len(b["t_s"]) and "live" in set(a["mode"])
    for c in ("v_outer_V", "v_middle_V", "v_inner_V", "theta_rad", "phi_rad"):
        assert np.max(np.abs(a[c] - b[c])) < 1e-6, c


def _proc_state(pid: int) -> str | None:
    """The state letter of process ``pid`` (R, S, T, ...; None if gone or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            st = fh.read().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return None
    return None if st in ("Z", "X") else st


def _wait_state(pid: int, ok, timeout_s: float = 10.0) -> str | None:
    """The process's state once ``ok(state)`` (signals arrive asynchronously), or at the
    timeout."""
    deadline = time.monotonic() + timeout_s
    st = _proc_state(pid)
    while not ok(st) and time.monotonic() < deadline:
        time.sleep(1e-3)
        st = _proc_state(pid)
    return st


def _fifo_env():
    """An environment with SCHED_FIFO on a pinned core, or a skip where that is not possible."""
    if not (hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2):
        pytest.skip("the idle spinner needs two cores")
    env = RealTimeEnvironment(sched="auto", sleeping=True, gc_off=False)
    env.__enter__()
    if env.report["sched"]["policy"] != "SCHED_FIFO":
        env.__exit__(None, None, None)
        pytest.skip("SCHED_FIFO not permitted here")
    return env


def test_the_idle_spinner_runs_on_the_loops_core_at_the_lowest_policy_and_ends_with_it():
    env = _fifo_env()
    try:
        rep = env.report["idle_spinner"]
        assert rep["used"], rep
        pid = env.spinner_pid
        assert pid == rep["pid"] and _proc_state(pid) in ("R", "S")
        assert os.sched_getaffinity(pid) == set(env.report["affinity"]["loop_cpus"]) \
            == {rep["cpu"]}
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        with env.normal_policy():  # the floor's empty loop: the spinner is paused
            assert _wait_state(pid, lambda st: st == "T") == "T"
        assert _wait_state(pid, lambda st: st != "T") in ("R", "S")
    finally:
        env.__exit__(None, None, None)
    assert _proc_state(pid) is None


def test_no_idle_spinner_without_fifo_or_when_asked_off():
    env = RealTimeEnvironment(sched="other", gc_off=False)
    with env:
        assert env.report["idle_spinner"]["used"] is False and env.spinner_pid is None
        assert "SCHED_FIFO" in env.report["idle_spinner"]["why"]
    env = RealTimeEnvironment(sched="auto", sleeping=True, gc_off=False, idle_spinner=False)
    with env:
        assert env.report["idle_spinner"] == {"used": False, "why": "off (asked)"}


def test_the_idle_spinner_ends_itself_when_the_loops_process_dies(tmp_path):
    """The loop's process killed without its clean-up: the spinner must not outlive it."""
    import subprocess
    import sys

    code = ("import os, sys; from spheresim.runtime.rtenv import RealTimeEnvironment; "
            "env = RealTimeEnvironment(sched='auto', sleeping=True, gc_off=False); "
            "env.__enter__(); print(env.spinner_pid, flush=True); os._exit(0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    if not out or out[-1] == "None":
        pytest.skip("no idle spinner here (SCHED_FIFO or two cores not available)")
    pid = int(out[-1])
    deadline = time.monotonic() + 30.0  # it checks every ~0.1 s of spinning
    while _proc_state(pid) is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _proc_state(pid) is None
