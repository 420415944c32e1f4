"""Homing and parking paths that cannot run away (issue 9, point 1).

:class:`~spheresim.runtime.paths.HomePath` is checked on its own from random start states over
the whole envelope (rates up to the hard limit, accelerations up to the hard limit, towards or
away from home) against limits derived independently of ruckig: the jerk-limited braking
overshoot ``a0^2 / (2 j)``, the closed-form durations of the 7-segment S-curve, the stopping
distance of a trapezoidal deceleration. Then the supervisor on the simulated machine parks from
a live reference caught in random accelerating states, where an e-stop counts as a failure, and
the issue's own case (a CSV roll accelerating at 2.5 rad/s² from t = 4 s, run ended at 4.5, 4.7
and 4.9 s) parks within the homing budget.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from spheresim.control.base import Reference
from spheresim.control.factory import make_controller
from spheresim.runtime import FakeClock, PacedTraceSource, RealTimeLoop, SimDrive
from spheresim.runtime.paths import (
    JERK_CAP_RAD_S3,
    HomePath,
    KinematicLimits,
    PlanError,
    braking_jerk,
)
from spheresim.runtime.supervisor import Supervisor, SupervisorConfig
from spheresim.sources import CSVSource, collect

TWO_PI = 2.0 * math.pi


def sample(path, n=3001):
    """The path on a fine grid: times and (q, qd, qdd), each (n, 3)."""
    t = np.linspace(path.t0, path.t_end, n)
    q, v, a = (np.array(x) for x in zip(*(path.evaluate(x) for x in t)))
    return t, q, v, a


# --------------------------------------------------------------------------------------------
# closed forms (independent of ruckig)
# --------------------------------------------------------------------------------------------
def test_braking_from_a_steady_rate_matches_the_trapezoidal_closed_form():
    # From rate v0 at zero acceleration, the time-optimal jerk-limited stop is a trapezoid of
    # deceleration: ramp to -A in A/J, hold, ramp out; its time is v0/A + A/J and, the rate
    # being point-symmetric about the middle, its distance v0 T / 2.
    A, J = 4.0, 40.0
    v0 = np.array([2.0, -1.5, 0.8])  # all >= A^2/J = 0.4: the deceleration limit is reached
    lim = KinematicLimits([3.0] * 3, [A] * 3, [J] * 3)
    p = HomePath(0.0, np.zeros(3), v0, np.zeros(3), brake=lim, move=lim.scaled(0.5, 0.5, 0.5))
    T = np.abs(v0) / A + A / J
    assert p.brake_s == pytest.approx(T.max(), rel=1e-9)
    np.testing.assert_allclose(p.stop, v0 * T / 2.0, rtol=1e-9)


def test_return_from_rest_matches_the_seven_segment_closed_form():
    # Rest to rest over d reaching V and A: T = d / V + V / A + A / J (the standard S-curve).
    V, A, J = 1.0, 2.0, 10.0
    lim = KinematicLimits([V] * 3, [A] * 3, [J] * 3)
    q0 = np.array([3.0, -2.5, 2.0])  # home is 0 for all (|q0| < pi), d >= V^2/A + V A/J
    p = HomePath(0.0, q0, np.zeros(3), np.zeros(3), brake=lim, move=lim)
    assert p.brake_s == 0.0
    np.testing.assert_allclose(p.home, 0.0)
    assert p.return_s == pytest.approx(3.0 / V + V / A + A / J, rel=1e-9)


def test_a_plan_that_cannot_be_made_raises():
    lim = KinematicLimits([1.0] * 3, [1.0] * 3, [1.0] * 3)
    with pytest.raises(PlanError, match="qd0"):
        HomePath(0.0, np.zeros(3), [math.nan, 0, 0], np.zeros(3), brake=lim, move=lim)
    with pytest.raises(PlanError, match="jerk_rad_s3"):
        KinematicLimits([1.0] * 3, [1.0] * 3, [0.0, 1.0, 1.0])
    with pytest.raises(PlanError, match="no multiple"):
        HomePath(0.0, [1.0, 0, 0], np.zeros(3), np.zeros(3), brake=lim, move=lim,
                 angle_min_rad=[0.5, -1, -1], angle_max_rad=[2.0, 1, 1])


# --------------------------------------------------------------------------------------------
# the path from any state of the envelope
# --------------------------------------------------------------------------------------------
unit3 = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)


@settings(max_examples=100, deadline=None)
@given(q0=st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3), v=unit3, a=unit3)
# near full rate and still accelerating (raised braking jerk), and at the rate limit (capped)
@example(q0=[0.0, 3.0, -3.0], v=[0.9, -0.95, 1.0], a=[1.0, -1.0, 0.5])
# accelerating back towards home at full acceleration from a crawl
@example(q0=[1.0, 1.0, 1.0], v=[0.01, -0.01, 0.0], a=[-1.0, 1.0, -1.0])
# at the rate limit with an acceleration below the rate's last bit (the limit jerk, not the cap)
@example(q0=[0.0, 0.0, 0.0], v=[1.0, -1.0, 0.5], a=[2.220446049250313e-16, -1e-300, 0.0])
def test_path_from_any_state_stops_then_returns_within_limits_and_bounded_time(sup, q0, v, a):
    lim = sup.limits
    V, A, J = lim.rate_rad_s, lim.accel_rad_s2, lim.jerk_rad_s3
    q0, v0, a0 = np.array(q0), np.array(v) * V, np.array(a) * A  # the whole envelope
    brake, move = sup.brake_limits, sup.home_limits
    p = HomePath(1.0, q0, v0, a0, brake=brake, move=move)
    t, q, qd, qdd = sample(p)
    # starts exactly at the given state, ends at rest at a multiple of 2 pi nearest the stop
    np.testing.assert_allclose(q[0], q0, atol=1e-12)
    np.testing.assert_allclose(qd[0], v0, atol=1e-12)
    np.testing.assert_allclose(qdd[0], a0, atol=1e-12)
    k = p.home / TWO_PI
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    assert np.all(np.abs(p.home - p.stop) <= math.pi + 1e-12)
    np.testing.assert_allclose(p.evaluate(p.t_end + 1.0)[0], p.home)
    np.testing.assert_allclose(q[-1], p.home, atol=1e-9)
    np.testing.assert_allclose(qd[-1], 0.0, atol=1e-9)
    # The braking jerk: the limit, unless no path within it could stay within the hard rate
    # (s v0 + a0^2 / (2 J) > V, s = sign a0: still accelerating near full rate).
    recoverable = np.sign(a0) * v0 + a0 * a0 / (2 * J) <= V
    jb = braking_jerk(v0, a0, brake)
    np.testing.assert_array_equal(jb[recoverable], J[recoverable])
    assert np.all(jb[~recoverable] > J[~recoverable])
    brk = t - p.t0 < p.brake_s
    ret = ~brk
    # jerk within those everywhere (the acceleration is piecewise linear in time)
    dt = t[1] - t[0]
    jerk = np.abs(np.diff(qdd, axis=0))
    tol = dt * (1 + 1e-9)
    assert np.all(jerk[brk[:-1] & brk[1:]] <= jb * tol + 1e-12)
    assert np.all(jerk[ret[:-1] & ret[1:]] <= move.jerk_rad_s3 * tol + 1e-12)
    assert np.all(jerk <= np.maximum(jb, move.jerk_rad_s3) * tol + 1e-12)
    # braking: the rate grows by at most a0^2 / (2 jb) (acceleration away brought to zero) and
    # never beyond the hard rate limit; the acceleration stays within the larger of the
    # start's and the braking limit
    overshoot = np.where(a0 * v0 > 0, a0 * a0 / (2 * jb), 0.0)
    vpeak = np.maximum(np.abs(v0) + overshoot, np.abs(a0) ** 2 / (2 * jb))
    assert np.all(np.abs(qd[brk]) <= vpeak * (1 + 1e-9) + 1e-12)
    slack = a0 * a0 / (2 * JERK_CAP_RAD_S3)  # only for a start at the very rate limit
    assert np.all(np.abs(qd) <= V * (1 + 1e-9) + slack)
    assert np.all(np.abs(qdd[brk]) <= np.maximum(np.abs(a0), brake.accel_rad_s2) * (1 + 1e-9))
    # where the jerk had to be raised it is the least that keeps the rate within the limit:
    # the rate touches the limit
    # the rate touches the limit when the acceleration has come to zero, at |a0| / jb
    for j in np.flatnonzero(~recoverable & (jb < JERK_CAP_RAD_S3)):
        v_peak = p.evaluate(p.t0 + abs(a0[j]) / jb[j])[1][j]
        assert abs(v_peak) == pytest.approx(V[j], rel=1e-6)
    # the return stays within the homing budget
    assert np.all(np.abs(qd[ret]) <= move.rate_rad_s * (1 + 1e-9))
    assert np.all(np.abs(qdd[ret]) <= move.accel_rad_s2 * (1 + 1e-9))
    # and it all takes no longer than the closed-form bound (module docstring of paths)
    bound = HomePath.duration_bound(v0, a0, np.abs(p.home - p.stop), brake=brake, move=move)
    assert p.duration_s <= bound * (1 + 1e-9)
    # with no distance beyond pi and the start in the envelope: a bound for the whole envelope
    worst = HomePath.duration_bound(V, A, np.full(3, math.pi), brake=brake, move=move)
    assert p.duration_s <= worst * (1 + 1e-9)


# --------------------------------------------------------------------------------------------
# the supervisor parks from wherever a live reference left the machine
# --------------------------------------------------------------------------------------------
class AcceleratingChain:
    """A live reference that accelerates at a constant rate from ``t1`` (a stand-in for the
    live chain: the supervisor only asks for its age, epoch and reference)."""

    epoch = 0
    has_target = True

    def __init__(self, t1, q1, v1, acc):
        self.t1, self.q1, self.v1, self.acc = t1, np.array(q1), np.array(v1), np.array(acc)

    def age(self, t):
        return 0.0

    def resync(self, q):
        pass

    def reference(self, t):
        s = max(0.0, t - self.t1)
        return (self.q1 + self.v1 * s + 0.5 * self.acc * s * s, self.v1 + self.acc * s,
                self.acc.copy())


def fly_then_park(machine, chain, t_park, t_max, h=1e-3):
    cfg = SupervisorConfig(park_after_s=1000.0, soft_start_s=0.3)
    sup = Supervisor(machine, period_s=h, config=cfg)
    ctl, _ = make_controller("lqr", machine, dt_s=h, digital=True)
    drive = SimDrive(machine)
    sup.start("test")
    t, rows, park_state = 0.0, [], None
    while t < t_max:
        drive.tick(t)
        fb = drive.read()
        if park_state is None and t >= t_park:
            sup.park("test")
        out = sup.step(t, fb, chain, chain.reference(t) if sup.state == "engaged" else None)
        v = np.zeros(3)
        if out.active:
            v = ctl.step(t, sup.feedback_state, Reference(out.q, out.qd, out.qdd), h)
        drive.write(sup.limit_command(v, out))
        sup.plan_pending()  # as the real-time loop does, after the tick's command
        if park_state is None and sup.state in ("parking", "parked"):
            park_state = (t, sup._path)
        rows.append((t, sup.state, out.qd.copy(), out.qdd.copy(), drive.x.copy()))
        if sup.state in ("parked", "estop"):
            break
        t += h
    return sup, rows, park_state


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(acc=unit3, v=unit3, t_acc=st.floats(0.0, 1.5))
def test_supervisor_parks_from_a_reference_accelerating_away(machine, acc, v, t_acc):
    lim = Supervisor(machine, period_s=1e-3).limits
    # Engage (homing at home is instant, soft start 0.3 s), then the live reference moves off
    # at a rate up to the hard limit and accelerates at up to the hard limit; park mid-way.
    chain = AcceleratingChain(0.5, np.zeros(3), np.array(v) * lim.rate_rad_s * 0.5,
                              np.array(acc) * lim.accel_rad_s2)
    t_park = 0.5 + t_acc
    sup, rows, park = fly_then_park(machine, chain, t_park, t_park + 60.0)
    states = [r[1] for r in rows]
    assert "engaged" in states
    # an e-stop is a failure here: parking must succeed from every such state
    assert sup.state == "parked", (sup.estop_reason, sup.faults)
    assert park is not None
    t0, path = park
    q0 = path.q0
    qd = np.array([r[2] for r in rows])
    qdd = np.array([r[3] for r in rows])
    x = np.array([r[4] for r in rows])
    assert np.all(np.abs(qd) <= lim.rate_rad_s + 1e-9)
    assert np.all(np.abs(qdd) <= lim.accel_rad_s2 + 1e-9)
    assert np.all(np.abs(x[:, 3:6]) <= lim.rate_rad_s * (1 + lim.rate_tolerance))
    # parked within the planned time plus the settling allowance; the plan within its bound
    bound = HomePath.duration_bound(lim.rate_rad_s, lim.accel_rad_s2, np.full(3, math.pi),
                                    brake=sup.brake_limits, move=sup.home_limits)
    assert path.duration_s <= bound
    t_parked = rows[-1][0]
    assert t_parked - t0 <= path.duration_s + sup.config.settle_timeout_s
    # no running away: from the start of parking each ring turns less than its stop + half a turn
    travel = np.abs(x[-1, :3] - q0)
    assert np.all(travel <= np.abs(path.stop - q0) + math.pi + math.radians(1.0))


# --------------------------------------------------------------------------------------------
# the issue's case, through the whole loop
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("end_s", [4.5, 4.7, 4.9])
def test_issue_9_csv_roll_accelerating_away_parks_within_the_homing_budget(machine, tmp_path,
                                                                           end_s):
    # A recorded roll at rest until 4 s, then accelerating at 2.5 rad/s^2 (issue 9: at 4.7 and
    # 4.9 s the quintic path ran away at the hard rate limit for 49 s, then e-stopped).
    t = np.arange(0.0, 7.0 + 1e-9, 0.01)
    roll = np.where(t > 4.0, 0.5 * 2.5 * (t - 4.0) ** 2, 0.0)
    path = tmp_path / "roll.csv"
    with open(path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        fh.writelines(f"{tk:.4f},{r:.9f},0,0\n" for tk, r in zip(t, np.degrees(roll)))
    src = PacedTraceSource(collect(CSVSource(path)))
    loop = RealTimeLoop(src, machine, clock=FakeClock(1e-3), keyboard=False, record=True)
    rep = loop.run(end_s)
    assert rep.final_state == "parked", rep.to_json()
    sup = loop.supervisor
    h = loop.history()
    parking = h["state"] == "parking"
    ts = h["t_s"][parking]
    rate = np.abs(h["phi_dot_ref_rad_s"][parking])
    ev = [e for e in sup.transitions if e[2] == "parking"]
    assert len(ev) == 1
    # the return phase (after the stop) keeps to the homing budget; the whole parking keeps to
    # the hard limit; it takes no longer than the plan's bound plus the settling allowance
    budget = sup.home_limits.rate_rad_s[2]
    t_stop = ts[0] + sup._path.brake_s if sup._path is not None else ts[0]
    assert np.all(rate[ts >= t_stop] <= budget * (1 + 1e-9))
    assert np.all(rate <= sup.limits.rate_rad_s[2] + 1e-9)
    assert ts[-1] - ts[0] <= 12.0  # was 49 s of spinning, then an e-stop
    # the inner ring goes less than a turn during the whole parking (it spun 12.9 turns)
    phi = h["phi_rad"][parking]
    assert np.ptp(phi) < TWO_PI
    assert abs(h["phi_rad"][-1] / TWO_PI - round(h["phi_rad"][-1] / TWO_PI)) < 1e-2


def test_a_failed_plan_estops_with_its_reason(machine):
    # Angle limits of the outer ring that hold no multiple of 2 pi: no home to plan for. The
    # supervisor must not move the machine along some fallback: it e-stops and says why.
    cfg = SupervisorConfig(angle_min_rad=[0.5, -100.0, -100.0],
                           angle_max_rad=[5.0, 100.0, 100.0])
    sup = Supervisor(machine, period_s=1e-3, config=cfg)
    drive = SimDrive(machine, q0=np.array([1.0, 0.0, 0.0]))
    sup.start("test")
    drive.tick(0.0)
    out = sup.step(0.0, drive.read())
    # the tick that asks for the path holds the measured state (the path's start); the plan,
    # made after its command (the loop's slack) or at the next step, fails: an e-stop
    assert sup.state == "homing" and out.active
    np.testing.assert_array_equal(out.q, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(out.qd, 0.0)
    np.testing.assert_array_equal(out.qdd, 0.0)
    drive.tick(1e-3)
    out = sup.step(1e-3, drive.read())
    assert sup.state == "estop" and not out.active
    assert sup.estop_reason.startswith("motion plan failed:")
    assert "no multiple of 2 pi" in sup.estop_reason
    kinds = [e["kind"] for e in sup.pop_events()]
    assert "plan_failed" in kinds
    np.testing.assert_array_equal(sup.limit_command(np.ones(3), out), 0.0)


@settings(max_examples=40, deadline=None)
@given(v=unit3, a=unit3, w=unit3)
# (found by hypothesis: at the rate limit, still accelerating, the braking jerk is ~5,700 rad/s³
# and the trapezoid rule's own error reached 2.3e-3 rad/s, above a fixed 2e-3)
@example(v=[0.998046875, 0.0, 0.0], a=[1.0, 0.0, 0.0], w=[0.0, 0.0, 0.0])
def test_soft_start_from_a_moving_anchor_starts_in_its_state_and_joins_the_live(sup, v, a, w):
    lim = sup.limits
    q0 = np.array([0.3, -0.2, 1.0])
    v0, a0 = np.array(v) * lim.rate_rad_s, np.array(a) * lim.accel_rad_s2
    wl = np.array(w) * 0.5

    def live(t):
        return (2.0 + wl * t, wl.copy(), np.zeros(3))

    from spheresim.runtime.paths import SoftStart
    s = SoftStart(0.0, q0, live(0.0)[0], rate_budget=np.full(3, 0.5),
                  accel_budget=np.full(3, 1.0), min_duration_s=0.5, anchor_rate=v0,
                  anchor_accel=a0, brake=sup.brake_limits)
    assert s.duration_s >= s.brake_s
    r0 = s.blend(0.0, *live(0.0))
    np.testing.assert_allclose(r0[0], q0, atol=1e-12)
    np.testing.assert_allclose(r0[1], v0, atol=1e-12)
    np.testing.assert_allclose(r0[2], a0, atol=1e-12)
    ts = np.linspace(0.0, s.duration_s + 0.2, 4001)
    out = [s.blend(t, *live(t)) for t in ts]
    q = np.array([o[0] for o in out])
    qd = np.array([o[1] for o in out])
    qdd = np.array([o[2] for o in out])
    np.testing.assert_allclose(q[-1], live(ts[-1])[0], atol=1e-12)
    dt = ts[1] - ts[0]
    # rate and acceleration are the derivatives of the angle and the rate (no jumps): the
    # angle's step against the trapezoid of the rates, to within that rule's error for the
    # path's jerk J, J dt² / 12 (Peano), J taken from the accelerations as twice their largest
    # change per sample (a mean over the sample); an angle jump of 1e-5 rad still fails it
    jerk = np.abs(np.diff(qdd, axis=0)).max() / dt
    np.testing.assert_allclose(np.diff(q, axis=0) / dt, 0.5 * (qd[1:] + qd[:-1]),
                               atol=1e-4 + 2 * jerk * dt**2 / 12)
    # (to within the acceleration's change over a sample: the braking jerk can be high when the
    # anchor starts at the rate limit, still accelerating)
    jb = braking_jerk(v0, a0, sup.brake_limits)
    np.testing.assert_allclose(np.diff(qd, axis=0) / dt, 0.5 * (qdd[1:] + qdd[:-1]),
                               atol=0.1 + jb.max() * dt)
