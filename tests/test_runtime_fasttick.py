"""The steady tick (runtime/rtcore.py ``tick_core``) against the Python tick it replaces in the
supervisor's steady states, and its compiled parts against independent references: ruckig's
own evaluation of its plans, the soft start's formula written out in numpy, the playback queue
as the plain deque it was. Scripted runs on the fake clock fly the same source with
``fast_tick`` on and off and must give the same log rows, bit for bit, through homing, soft
starts, live flight, watchdog holds, resynchronisations, parking, a restart, a controller
failure and e-stops; an e-stop asked for between two steady ticks is honoured on the next.
No timing is asserted."""

import math
from collections import deque

import numba as nb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from spheresim.runtime import FakeClock, PacedTraceSource, RealTimeLoop, SupervisorConfig, rtcore
from spheresim.runtime.log import RunLog, read_log
from spheresim.runtime.paths import HomePath, SoftStart
from spheresim.sources.base import FlightTrace, euler321_to_R

FAST = SupervisorConfig(soft_start_s=0.5, resume_soft_start_s=0.3, home_rate_fraction=1.0,
                        home_accel_fraction=0.5, standstill_timeout_s=2.0)


def _trace(duration_s=12.0, rate_hz=100.0):
    """A smooth made-up flight: rolling steadily, pitching sinusoidally."""
    from spheresim.sources.csv_source import body_rates_from_orientation

    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    roll = np.mod(0.4 * t + math.pi, 2 * math.pi) - math.pi
    pitch = 0.3 * np.sin(0.8 * t)
    heading = np.zeros_like(t)
    R = euler321_to_R(roll, pitch, heading)
    return FlightTrace(t_s=t, R_nb=R, euler_rad=np.c_[roll, pitch, heading],
                       omega_body_rad_s=body_rates_from_orientation(t, R), name="synthetic")


# --------------------------------------------------------------------------------------------
# ruckig's plans: the compiled evaluation against ruckig's own at_time
# --------------------------------------------------------------------------------------------
def _random_plan(rng, velocity: bool):
    inp = InputParameter(3)
    if velocity:
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
    else:
        inp.synchronization = Synchronization.Time
        inp.target_position = rng.uniform(-3, 3, 3).tolist()
        inp.target_velocity = [0.0] * 3
    inp.target_acceleration = [0.0] * 3
    if velocity:
        inp.target_velocity = [0.0] * 3
    inp.current_position = rng.uniform(-3, 3, 3).tolist()
    inp.current_velocity = rng.uniform(-2, 2, 3).tolist()
    inp.current_acceleration = rng.uniform(-5, 5, 3).tolist()
    inp.max_velocity = rng.uniform(0.5, 3, 3).tolist()
    inp.max_acceleration = rng.uniform(1, 10, 3).tolist()
    inp.max_jerk = rng.uniform(5, 100, 3).tolist()
    tr = Trajectory(3)
    return tr if Ruckig(3).calculate(inp, tr) in (Result.Working, Result.Finished) else None


@pytest.mark.parametrize("velocity", [True, False])
def test_traj_point_is_ruckigs_at_time(velocity):
    rng = np.random.default_rng(7 if velocity else 8)
    out = np.zeros((3, 3))
    n = 0
    for _ in range(120):
        tr = _random_plan(rng, velocity)
        if tr is None:
            continue
        packed = rtcore.pack_ruckig(tr)
        assert packed is not None
        braked = any(p.brake.duration > 0 for p in tr.profiles[0])
        n += braked
        for t in np.r_[rng.uniform(-0.1, 1.2 * tr.duration, 40), 0.0, tr.duration]:
            rtcore.traj_point(packed, t, out)
            np.testing.assert_allclose(out, np.array(tr.at_time(t)), rtol=0, atol=1e-12)
    if velocity:
        assert n > 10  # the brake pre-trajectory was exercised


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3),
       st.lists(st.floats(-1, 1), min_size=3, max_size=3),
       st.lists(st.floats(-6, 6), min_size=3, max_size=3))
def test_home_path_is_its_two_ruckig_plans(sup, v, a, q0):
    lim = sup.limits
    p = HomePath(0.5, np.array(q0), np.array(v) * lim.rate_rad_s,
                 np.array(a) * lim.accel_rad_s2, brake=sup.brake_limits, move=sup.home_limits)
    assert p.packed is not None
    for t in np.linspace(0.0, p.t_end + 0.5, 37):
        s = t - p.t0
        if s <= 0:
            want = (p.q0, p.qd0, p.qdd0)
        elif s < p.brake_s:
            want = p._brake.at_time(s)
        elif s < p.duration_s:
            want = p._return.at_time(s - p.brake_s)
        else:
            want = (p.home, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(np.array(p.evaluate(t)), np.array(want), rtol=0, atol=1e-12)


@pytest.mark.parametrize("moving", [False, True])
def test_soft_blend_is_the_documented_formula(sup, moving):
    """r = A + s (L - A), r' = s' (L - A) + s L' (+ A' (1 - s)), r'' by the product rule, with
    the quintic s = 10 tau^3 - 15 tau^4 + 6 tau^5 (docs: runtime/paths.py) and the anchor's
    braking as ruckig evaluates it."""
    rng = np.random.default_rng(3)
    v0 = np.array([0.4, -0.3, 0.2]) if moving else None
    a0 = np.array([1.0, 0.5, -2.0]) if moving else None
    soft = SoftStart(1.0, np.array([0.1, -0.2, 0.3]), np.array([1.0, 0.5, -1.0]),
                     rate_budget=sup._soft_rate, accel_budget=sup._soft_accel,
                     min_duration_s=0.5, anchor_rate=v0, anchor_accel=a0,
                     brake=sup.brake_limits)
    assert (soft.brake_s > 0) == moving
    T = soft.duration_s
    for t in np.r_[np.linspace(0.9, 1.0 + T + 0.2, 29), 1.0 + 0.5 * soft.brake_s]:
        L = rng.normal(size=(3, 3))
        tau = min(1.0, max(0.0, (t - 1.0) / T))
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T if 0 < tau < 1 else 0.0
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2 if 0 < tau < 1 else 0.0
        e = t - 1.0
        if moving and e < soft.brake_s:
            A, Ad, Add = (np.array(x) for x in soft._brake.at_time(max(e, 0.0)))
        else:
            A, Ad, Add = soft.stop, np.zeros(3), np.zeros(3)
        want = (A + s * (L[0] - A), Ad + ds * (L[0] - A) + s * (L[1] - Ad),
                Add + dds * (L[0] - A) + 2 * ds * (L[1] - Ad) + s * (L[2] - Add))
        np.testing.assert_allclose(np.array(soft.blend(t, L[0], L[1], L[2])), np.array(want),
                                   rtol=0, atol=1e-9)


# --------------------------------------------------------------------------------------------
# the playback: the ring against the plain deque of segments it replaced
# --------------------------------------------------------------------------------------------
class _DequePlayback:
    """The playback as it was written before the ring (a deque of (dt, segment) pairs)."""

    def __init__(self, cur_dt, seg):
        self.queue, self.cur, self.tau, self.t_prev, self.speed = deque(), (cur_dt, seg), 0.0, \
            None, 1.0

    def reference(self, t, hold):
        dtl = 0.0 if self.t_prev is None else max(0.0, t - self.t_prev)
        self.t_prev = t
        r = self.speed
        self.tau += r * dtl
        while self.tau >= self.cur[0] - 1e-9:
            self.tau = max(0.0, self.tau - self.cur[0])
            self.cur = self.queue.popleft() if self.queue else hold()
        q0, v0, a = self.cur[1]
        tau = self.tau
        return np.array([q0 + v0 * tau + 0.5 * a * tau * tau, r * (v0 + a * tau), r * r * a])


def _queue(ch, dt, q0, qd0, qdd):
    """Queue a segment ``(dt, q0, qd0, qdd)`` after the chain's others, as the records' intake
    does (``front_ring.ring_ingest``; the ring grows as the intake's caller grows it)."""
    pb = ch._pb
    if int(pb[rtcore.PB_COUNT]) == ch._segdt.shape[0]:
        ch._grow()
    k = (int(pb[rtcore.PB_HEAD]) + int(pb[rtcore.PB_COUNT])) % ch._segdt.shape[0]
    ch._segdt[k] = float(dt)
    ch._segs[k] = (q0, qd0, qdd)
    pb[rtcore.PB_COUNT] += 1.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(0.002, 0.03), st.integers(0, 3), st.floats(0.9, 1.1)),
                min_size=5, max_size=40), st.integers(0, 2**31 - 1))
def test_playback_ring_plays_what_the_deque_played(machine, plan, seed):
    from spheresim.control.shaping import ReferenceShaper
    from spheresim.runtime.limits import axis_limits
    from spheresim.runtime.live_chain import LiveChain

    rng = np.random.default_rng(seed)
    ch = LiveChain(axis_limits(machine))
    seg0 = rng.normal(size=(3, 3))
    ch._cur[:] = seg0
    ch._pb[rtcore.PB_CURDT] = 0.015
    ch._pb[rtcore.PB_HAS] = 1.0
    ch._has_cur = True
    ch.q_target[:] = rng.normal(size=3)
    ref = _DequePlayback(0.015, seg0.copy())
    holds = []
    twin = ReferenceShaper(axis_limits(machine))  # the hold as the shaper's plain step makes it

    def hold():  # a starved queue: one nominal interval towards the last target
        q0, qd0 = twin.q, twin.qd
        twin.step(ch.q_target, ch.nominal_dt)
        seg = (ch.nominal_dt, np.array([q0, qd0, twin.qdd]))
        holds.append(seg)
        return seg

    t = 0.0
    for dt_seg, n_ticks, speed in plan:
        seg = rng.normal(size=(3, 3))
        _queue(ch, dt_seg, seg[0], seg[1], seg[2])
        ref.queue.append((dt_seg, seg))
        ch.speed = ref.speed = speed
        for _ in range(n_ticks):
            t += 1e-3 * rng.uniform(0.5, 3.0)
            want = ref.reference(t, hold)
            got = ch.reference_into(t)
            np.testing.assert_array_equal(got, want)
    assert ch.hold_steps == len(holds)


def test_the_ring_grows_in_order_when_a_burst_fills_it(machine):
    from spheresim.runtime.limits import axis_limits
    from spheresim.runtime.live_chain import LiveChain

    ch = LiveChain(axis_limits(machine))
    ch._pb[rtcore.PB_HEAD] = 60.0  # wrapped around the 64 slots
    ch._has_cur = True
    ch._pb[rtcore.PB_HAS] = 1.0
    ch._pb[rtcore.PB_CURDT] = 0.02
    K = ch._segdt.shape[0]
    for k in range(K + 5):
        _queue(ch, 0.01 + k * 1e-5, np.full(3, k), np.zeros(3), np.zeros(3))
    assert ch._segdt.shape[0] == 2 * K and ch._pb[rtcore.PB_COUNT] == K + 5
    head = int(ch._pb[rtcore.PB_HEAD])
    order = [ch._segs[(head + k) % (2 * K), 0, 0] for k in range(K + 5)]
    assert order == list(range(K + 5))
    assert ch.backlog() == pytest.approx(ch._pb[rtcore.PB_CURDT] + sum(
        0.01 + k * 1e-5 for k in range(K + 5)))


# --------------------------------------------------------------------------------------------
# the steady tick: nothing allocated, and every check hands the tick back
# --------------------------------------------------------------------------------------------
def _core_args(loop, kind, path=None, soft=None, t=0.0):
    sup, g, lim, ch, ctl = loop.supervisor, loop.supervisor.guard, \
        loop.supervisor.command_limiter, loop.chain, loop.ctl
    prog = sup.program.copy()
    prog[rtcore.PR_KIND] = kind
    if soft is not None:
        prog[rtcore.PR_SOFT] = 1.0
    pb = ch._pb.copy()
    pb[rtcore.PB_HAS] = 1.0
    pb[rtcore.PB_CURDT] = 0.02
    pb[rtcore.PB_ARRIVAL] = t
    return [prog, np.zeros(3), path.packed if path is not None else sup._no_path,
            soft.packed if soft is not None else sup._no_soft, sup.trip, np.full(9, 0.01),
            np.zeros(9), g.params, np.zeros((2, 3)), np.zeros((3, 3)), np.zeros((4, 3)), pb,
            np.full((3, 3), 0.05), np.zeros_like(ch._segs), np.zeros_like(ch._segdt),
            np.zeros((3, 3)), ctl.row, np.zeros_like(ctl.state), np.zeros(3), lim.params,
            np.zeros_like(lim._counts), np.zeros(3), t, ch.shaper.row, ch.shaper.state.copy(),
            ch.shaper.tolerance_rad, np.zeros(3, dtype=bool), np.full(3, 0.05), 0.01]


@nb.njit
def _core_n(n, a):
    code = 0
    for k in range(n):
        code = rtcore.tick_core(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9],
                                a[10], a[11], a[12], a[13], a[14], a[15], a[16], a[17], a[18],
                                a[19], a[20], a[21], a[22] + 1e-6 * k, a[23], a[24], a[25],
                                a[26], a[27], a[28])
    return code


@pytest.fixture(scope="module")
def loop(machine):
    return RealTimeLoop(PacedTraceSource(_trace(1.0)), machine, clock=FakeClock(1e-3),
                        keyboard=False, supervisor_config=FAST)


def test_the_steady_tick_allocates_nothing(loop, sup):
    from numba.core.runtime import _nrt_python, rtsys

    path = HomePath(0.0, np.full(3, 0.2), np.full(3, 0.1), np.zeros(3), brake=sup.brake_limits,
                    move=sup.home_limits)
    soft = SoftStart(0.0, np.zeros(3), np.full(3, 0.3), rate_budget=sup._soft_rate,
                     accel_budget=sup._soft_accel, anchor_rate=np.full(3, 0.1),
                     brake=sup.brake_limits)
    for kind, p, s in ((rtcore.K_PATH, path, None), (rtcore.K_ENGAGED, None, soft)):
        args = tuple(_core_args(loop, kind, p, s))
        assert _core_n(1, args) >= 0  # compiled, and a steady tick
        was = _nrt_python.memsys_stats_enabled()
        _nrt_python.memsys_enable_stats()  # numba's own counters of its allocations
        try:
            counts = []
            for n in (1, 1001):
                before = rtsys.get_allocation_stats()
                _core_n(n, args)
                after = rtsys.get_allocation_stats()
                counts.append((after.alloc - before.alloc, after.mi_alloc - before.mi_alloc))
        finally:
            if not was:
                _nrt_python.memsys_disable_stats()
        assert counts[0] == counts[1]


def _changed(before, after):
    return [k for k, (a, b) in enumerate(zip(before, after, strict=True))
            if isinstance(a, np.ndarray) and not np.array_equal(a, b, equal_nan=True)]


def test_each_check_hands_the_tick_back_untouched(loop, sup):
    path = HomePath(0.0, np.full(3, 0.2), np.zeros(3), np.zeros(3), brake=sup.brake_limits,
                    move=sup.home_limits)
    soft = SoftStart(0.0, np.zeros(3), np.full(3, 0.3), rate_budget=sup._soft_rate,
                     accel_budget=sup._soft_accel)
    c = loop.config
    cases = {
        "feedback not finite": (rtcore.K_ENGAGED, None, None, 0.5,
                                lambda a: a[5].__setitem__(4, np.nan)),
        "measured rate beyond its trip": (rtcore.K_ENGAGED, None, None, 0.5,
                                          lambda a: a[5].__setitem__(3, 1e3)),
        "tracking error": (rtcore.K_ENGAGED, None, None, 0.5,
                           lambda a: a[8].__setitem__((0, 1), 1.0)),
        "watchdog: hold starts": (rtcore.K_ENGAGED, None, None, 0.5,
                                  lambda a: a[11].__setitem__(rtcore.PB_ARRIVAL,
                                                              0.5 - c.watchdog_s - 1e-3)),
        "watchdog: hold ends": (rtcore.K_ENGAGED, None, None, 0.5,
                                lambda a: a[0].__setitem__(rtcore.PR_HOLDING, 1.0)),
        "soft start over": (rtcore.K_ENGAGED, None, soft, soft.duration_s, None),
        "no live target": (rtcore.K_ENGAGED, None, None, 0.5,
                           lambda a: a[11].__setitem__(rtcore.PB_HAS, 0.0)),
        "queue ran dry, no target to hold": (
            rtcore.K_ENGAGED, None, None, 0.5,
            lambda a: (a[11].__setitem__(rtcore.PB_TAU, 0.05), a[27].__setitem__(1, np.nan))),
        "queue ran dry, no hold interval": (
            rtcore.K_ENGAGED, None, None, 0.5,
            lambda a: (a[11].__setitem__(rtcore.PB_TAU, 0.05), a.__setitem__(28, 0.0))),
        "ready: a live reference": (rtcore.K_READY, None, None, 0.5, None),
        "ready: park after the watchdog": (rtcore.K_READY, None, None, 5.0,
                                           lambda a: a[11].__setitem__(rtcore.PB_ARRIVAL,
                                                                       np.nan)),
        "path: home reached": (rtcore.K_PATH, path, None, path.t_end,
                               lambda a: a[1].__setitem__(slice(None), 0.0)),
        "path: settle timeout": (rtcore.K_PATH, path, None, path.t_end + c.settle_timeout_s
                                 + 1e-3, lambda a: a[5].__setitem__(0, 0.1)),
        "no program": (rtcore.K_NONE, None, None, 0.5, None),
    }
    for name, (kind, p, s, t, tweak) in cases.items():
        a = _core_args(loop, kind, p, s, t=0.5 if kind != rtcore.K_READY else t - 0.05)
        a[22] = t
        a[11][rtcore.PB_TPREV] = t  # the playback's clock at this tick: advancing is a no-op
        if kind == rtcore.K_PATH and name == "path: home reached":
            a[5][:] = 0.0  # at home, at rest
        if tweak is not None:
            tweak(a)
        before = [x.copy() if isinstance(x, np.ndarray) else x for x in a]
        code = rtcore.tick_core(*a)
        assert code == rtcore.TICK_PYTHON, name
        moved = set(_changed(before, a)) - {6}  # x (6) takes the feedback, as the step's does
        assert not moved, (name, moved)
    # and the steady case itself flies (the cases above differ from it in one thing each)
    a = _core_args(loop, rtcore.K_ENGAGED, None, None, t=0.5)
    a[22] = 0.5
    assert rtcore.tick_core(*a) == rtcore.MODE_LIVE


def test_a_dry_queue_is_held_in_the_steady_tick_as_the_shaper_steps(loop):
    """A queue run dry (a late or ended source, a parking after it) is refilled inside the
    steady tick with the hold the shaper's plain step makes: one nominal interval towards
    the last target, braking onto it; the reference is that hold's start."""
    import copy

    a = _core_args(loop, rtcore.K_ENGAGED, None, None, t=0.5)
    a[22] = 0.5
    pb = a[11]
    pb[rtcore.PB_TPREV] = 0.5
    pb[rtcore.PB_TAU] = 0.02  # the current segment (0.02 s) played through, nothing queued
    twin = copy.deepcopy(loop.chain.shaper)  # the shaper the tick's row is (its limits)
    twin.state[:] = a[24]
    q0, qd0 = twin.q, twin.qd
    twin.step(a[27], a[28])
    assert rtcore.tick_core(*a) == rtcore.MODE_LIVE
    assert pb[rtcore.PB_HOLDS] == 1.0 and pb[rtcore.PB_COUNT] == 0.0
    assert pb[rtcore.PB_CURDT] == a[28]
    np.testing.assert_array_equal(a[12], np.array([q0, qd0, twin.qdd]))  # the held segment
    np.testing.assert_array_equal(a[24], twin.state)  # the shaper stepped once, as the twin
    np.testing.assert_array_equal(a[15], np.array([q0, qd0, twin.qdd]))  # its start, speed 1
    # a target that cannot be held: the tick is handed back, nothing queued
    b = _core_args(loop, rtcore.K_ENGAGED, None, None, t=0.5)
    b[22], b[11][rtcore.PB_TPREV], b[11][rtcore.PB_TAU] = 0.5, 0.5, 0.02
    b[27][:] = np.nan
    assert rtcore.tick_core(*b) == rtcore.TICK_PYTHON
    assert b[11][rtcore.PB_HOLDS] == 0.0 and b[11][rtcore.PB_COUNT] == 0.0


def test_a_non_finite_command_is_handed_back_as_such(loop):
    a = _core_args(loop, rtcore.K_ENGAGED, t=0.5)
    a[22] = 0.5
    a[16] = a[16].copy()
    a[16][:] = np.nan  # a controller row of NaN: its command is NaN
    assert rtcore.tick_core(*a) == rtcore.TICK_BAD_COMMAND
    assert np.all(a[21] == 0.0)  # nothing was limited into the command to send


# --------------------------------------------------------------------------------------------
# scripted runs: the steady tick and the Python tick give the same rows
# --------------------------------------------------------------------------------------------
class _Script:
    """A paced trace with gaps and operator actions at given loop times (the fake clock)."""

    def __init__(self, trace, *, gaps=(), actions=()):
        self.inner = PacedTraceSource(trace)
        self.gaps, self.actions = gaps, dict(actions)
        self.loop = None
        self.name = "scripted"

    def poll(self, now):
        for key in [k for k in self.actions if abs(now - k) < 1e-9]:
            act = self.actions.pop(key)
            if callable(act):
                act(self.loop)
            else:
                self.loop.command(*act)
        s = self.inner.poll(now)
        if s is not None and any(a <= now < b for a, b in self.gaps):
            return None
        return s


def _run(machine, fast, *, gaps=(), actions=(), duration=9.0, controller="computed-torque",
         tmp_path=None, between=None, **kw):
    src = _Script(_trace(duration + 2.0), gaps=gaps, actions=actions)
    clock = FakeClock(1e-3)
    loop = RealTimeLoop(src, machine, clock=clock, keyboard=False, record=True,
                        supervisor_config=FAST, controller=controller, fast_tick=fast,
                        log_path=None if tmp_path is None else tmp_path / f"run{int(fast)}.csv",
                        **kw)
    src.loop = loop
    if between is not None:  # called between ticks, from the clock's wait
        wait = clock.wait_next

        def wait_next():
            t = wait()
            between(loop, t)
            return t

        clock.wait_next = wait_next
    rep = loop.run(duration)
    return loop, rep


def _same_runs(a, b):
    (la, ra), (lb, rb) = a, b
    ha, hb = la.history(), lb.history()
    assert len(ha["t_s"]) == len(hb["t_s"])
    for col in ha:
        if col == "tick_us":
            continue
        x, y = ha[col], hb[col]
        if x.dtype == object:
            assert np.array_equal(x, y), col
        else:
            np.testing.assert_array_equal(x, y, err_msg=col)
    assert ra.transitions == rb.transitions
    assert ra.details["limits_bound"] == rb.details["limits_bound"]
    assert ra.details["faults"] == rb.details["faults"]
    assert ra.details["estop_reason"] == rb.details["estop_reason"]
    assert ra.details["live"] == rb.details["live"]
    return ha


def test_steady_and_python_ticks_fly_the_same_scripted_run(machine, tmp_path):
    """Homing, soft start, live, a watchdog hold with a resync (gap 0.25 s), a watchdog park
    (gap 2.3 s) and a restart, an operator park and start, an e-stop at the end."""
    script = dict(gaps=((2.0, 2.25), (4.0, 6.3)),
                  actions=((7.0, ("park", "test")), (7.9, ("reset", "test")),
                           (8.0, ("start", "test")), (8.8, ("estop", "test"))))
    python = _run(machine, False, tmp_path=tmp_path, **script)
    steady = _run(machine, True, **script)
    h = _same_runs(python, steady)
    rep = steady[1]
    modes = set(h["mode"])
    assert {"homing", "hold-home", "soft-start", "live", "hold", "parking", "off"} <= modes
    assert python[1].details["steady_ticks"] == {"total": 0}
    flown = rep.details["steady_ticks"]
    assert {"soft-start", "live", "hold", "parking", "hold-home"} <= set(flown)
    assert flown["total"] > 0.8 * rep.ticks
    tr = [x[1:3] for x in rep.transitions]
    assert ["engaged", "parking"] in tr and ["parked", "homing"] in tr
    assert tr[-1][1] == "estop" and rep.final_state == "estop"
    assert rep.details["live"]["epochs"] >= 3  # resynchronised after the gaps
    # the log file of the Python run holds the steady run's rows (to the CSV's 10 digits)
    log = read_log(tmp_path / "run0.csv")
    assert list(log["mode"]) == list(h["mode"])
    np.testing.assert_allclose(log["v_inner_V"], h["v_inner_V"], rtol=1e-9, atol=1e-12)


def test_a_source_that_ends_is_held_and_parked_in_the_steady_tick(machine):
    """The source ends (a gap to the end of the run): the watchdog's hold and the parking play
    a queue that runs dry every nominal interval. The steady tick holds it itself (the
    playback's one hold law), so it flies every tick but the state changes' own, and the rows
    equal the Python tick's."""
    script = dict(gaps=((3.0, 99.0),), duration=7.0)
    python = _run(machine, False, **script)
    steady = _run(machine, True, **script)
    h = _same_runs(python, steady)
    rep = steady[1]
    assert {"hold", "parking"} <= set(h["mode"])
    assert rep.details["live"]["hold_steps"] > 100  # 10 ms each: the hold and the parking
    python_ticks = rep.ticks - rep.details["steady_ticks"]["total"]
    assert python_ticks <= 2 * len(rep.transitions), (python_ticks, rep.transitions)


def test_paths_are_planned_after_the_tick_that_asks_for_them(machine, monkeypatch):
    """Homing and parking paths (ruckig, 0.3-0.7 ms) are planned after the command of the
    tick that asks for them, in the period's slack, never inside a tick; that tick's reference
    is the path's start, and the path is planned from that tick's time."""
    from spheresim.runtime import supervisor as supmod

    inside, running, planned = [False], [False], []
    real = supmod.HomePath

    def spy(t0, *a, **kw):
        path = real(t0, *a, **kw)
        if running[0]:  # (not the rewarm's throwaway supervisor, before the clock starts)
            planned.append((t0, inside[0], path))
        return path

    monkeypatch.setattr(supmod, "HomePath", spy)
    src = _Script(_trace(6.0))
    loop = RealTimeLoop(src, machine, clock=FakeClock(1e-3), keyboard=False, record=True,
                        supervisor_config=FAST)
    src.loop = loop
    tick = loop._tick

    def flagged(t):
        inside[0] = running[0] = True
        try:
            tick(t)
        finally:
            inside[0] = False

    loop._tick = flagged
    rep = loop.run(3.0)
    assert rep.final_state == "parked"
    asked = [tr[0] for tr in rep.transitions if tr[2] in ("homing", "parking")]
    assert [p[0] for p in planned] == asked and len(asked) == 2
    assert not any(p[1] for p in planned)
    h = loop.history()
    k = int(np.flatnonzero(h["state"] == "parking")[0])  # the tick that asked for parking
    assert h["t_s"][k] == planned[1][0]
    # its reference: the planned path's own point at its start (what the old tick flew)
    want = planned[1][2].evaluate(planned[1][0])
    got = [np.array([h[f"{ax}_{c}"][k] for ax in ("theta", "psi", "phi")])
           for c in ("ref_rad", "dot_ref_rad_s", "ddot_ref_rad_s2")]
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12)


def test_a_controller_failure_in_a_steady_tick_is_handled_as_in_the_python_tick(machine):
    def poison(loop):  # the controller's row (its gains) NaN from now on
        loop.ctl.row[:] = np.nan

    script = dict(actions=((3.0, poison),), duration=5.0)
    python = _run(machine, False, **script)
    steady = _run(machine, True, **script)
    _same_runs(python, steady)
    rep = steady[1]
    assert "controller" in rep.details["exceptions"]
    assert rep.final_state in ("parked", "estop")


@pytest.mark.parametrize("controller", ["lqr", "lqi"])
def test_the_other_controllers_fly_the_same_rows_too(machine, controller):
    script = dict(gaps=((2.0, 2.3),), duration=4.0, controller=controller)
    _same_runs(_run(machine, False, **script), _run(machine, True, **script))


def test_an_estop_between_two_steady_ticks_stops_the_next(machine):
    """The e-stop is asked for from outside the tick (here: while the clock waits), after a
    steady tick; the very next tick is in e-stop, commands zero volts and brakes."""
    seen = {}

    def between(loop, t):
        if abs(t - 3.0) < 1e-9:
            seen["steady_before"] = loop.fast_ticks
            seen["brakes"] = loop.drive.brakes
            loop.estop("operator, between ticks")

    loop, rep = _run(machine, True, duration=4.0, between=between)
    h = loop.history()
    k = int(np.flatnonzero(np.isclose(h["t_s"], 3.0))[0])
    assert h["mode"][k - 1] == "live"  # flown by the steady tick just before
    assert seen["steady_before"] > 2000
    assert h["state"][k] == "estop" and h["mode"][k] == "off"
    assert h["v_outer_V"][k] == h["v_middle_V"][k] == h["v_inner_V"][k] == 0.0
    assert loop.drive.brakes > seen["brakes"]
    assert rep.final_state == "estop"
    assert rep.transitions[-1][0] == pytest.approx(3.0)
    assert rep.details["estop_reason"] == "e-stop: operator, between ticks"
    # the Python tick does the same
    loop_py, _ = _run(machine, False, duration=4.0, between=between)
    _same_runs((loop_py, _), (loop, rep))


def test_a_replaced_block_turns_the_steady_tick_off_for_it(machine):
    """A block replaced on the instance (a test's wrapper, a debugging hook) must be called:
    the steady tick steps aside while it is there."""
    calls = {"n": 0}

    def script_action(loop):
        orig = loop.ctl.step

        def counting(t, x, ref, dt):
            calls["n"] += 1
            return orig(t, x, ref, dt)

        loop.ctl.step = counting

    loop, rep = _run(machine, True, actions=((2.0, script_action),), duration=3.0)
    engaged_after = np.sum((loop.history()["t_s"] >= 2.0)
                           & (loop.history()["state"] != "idle"))
    assert calls["n"] >= engaged_after - 2  # every active tick from then on called it


def test_the_loop_pumps_its_own_log(tmp_path):
    log = RunLog(tmp_path / "x.csv", sender="caller", send_interval_s=0.0)
    from spheresim.runtime.log import COLUMNS, encode_row

    rows = []
    for k in range(300):
        vals = [float(k)] + ["engaged", "live"] + [float(k)] * (len(COLUMNS) - 3)
        log.put(encode_row(vals))
        rows.append(k)
        if k % 50 == 0:
            log.event(k * 1e-3, "mark", k=k)
        log.pump()
    log.close()
    assert log.error is None and log.dropped == 0 and log.rows == 300
    d = read_log(tmp_path / "x.csv")
    np.testing.assert_array_equal(d["t_s"], np.arange(300.0))
    assert [e["k"] for e in d.events if e["kind"] == "mark"] == list(range(0, 300, 50))
