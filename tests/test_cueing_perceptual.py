"""Tests of the perceptual cueing mode: known answers from synthetic flights written out here
(body rates integrated exactly, specific forces given), the machine's limits, the lock."""

from __future__ import annotations

import functools
import math

import cue_samples
import numpy as np
import pytest
from cue_samples import G, angle
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.cli import _parser
from spheresim.control.shaping import AxisLimits
from spheresim.cueing import (
    CUEING_MODES,
    DEFAULT_CUEING,
    CueingParams,
    PerceptualCueing,
    PerceptualParams,
    load_cueing_params,
    make_cueing,
)
from spheresim.cueing.perceptual import limited_joint_rates
from spheresim.errors import InputError
from spheresim.model.kinematics import orientation, velocity_jacobians
from spheresim.model.machine import load_machine

DT = 0.01
flight = functools.partial(cue_samples.flight, dt=DT)
run = functools.partial(cue_samples.run, dt=DT)


def test_default_mode_and_cli_choices():
    assert DEFAULT_CUEING == "perceptual" == CUEING_MODES[0]
    args = _parser().parse_args(["fly", "--out", "x"])
    assert args.cueing == "perceptual"
    run_args = _parser().parse_args(["run", "--source", "csv:x.csv"])
    assert run_args.cueing == "perceptual"
    with pytest.raises(SystemExit):
        _parser().parse_args(["fly", "--cueing", "nope"])


def test_flat_spin_is_reproduced_one_to_one_and_not_washed_out():
    # 10 s of yaw at 150 deg/s about the body z axis (the seat axis), 1 g seat-down, then 5 s
    # of level flight: the cockpit turns 1500 deg about the vertical and stays where it is.
    n_spin, n_after = 1000, 500
    r = math.radians(150.0)
    rates = [(0.0, 0.0, r)] * n_spin + [(0.0, 0.0, 0.0)] * n_after
    forces = [(0.0, 0.0, -G)] * (n_spin + n_after)
    tg = run(PerceptualCueing(), flight(rates, forces))
    yaw = sum(t.omega_I_rad_s[1] for t in tg[1:]) * DT  # cockpit y = body z
    assert math.degrees(yaw) == pytest.approx(1500.0, rel=2e-3)
    after = [t.R_BI for t in tg[n_spin + 1:]]
    assert max(np.abs(a - after[0]).max() for a in after) < 1e-9  # no swing back
    for t in tg:  # the felt force stays seat-down throughout
        assert angle(t.felt_gravity_I, np.array([0.0, -1.0, 0.0])) < math.radians(0.1)


def test_flat_spin_within_machine_limits_keeps_the_felt_force():
    limits = AxisLimits.from_machine(load_machine("as-built"))
    r = math.radians(150.0)  # above the middle ring's rate limit
    tg = run(PerceptualCueing(limits=limits), flight([(0.0, 0.0, r)] * 600, [(0, 0, -G)] * 600))
    for t in tg:
        assert angle(t.felt_gravity_I, np.array([0.0, -1.0, 0.0])) < math.radians(0.1)
    yaw_rate = np.array([t.omega_I_rad_s[1] for t in tg[300:]])
    # Upright, a yaw is the middle ring alone: the cockpit turns at the middle ring's limit.
    np.testing.assert_allclose(yaw_rate, limits.rate_rad_s[1], rtol=1e-6)


def test_coordinated_turn_ends_upright_turning_about_the_felt_vertical():
    # Banked 60 deg, turning at w about the earth vertical: body rates w (0, sin 60, cos 60),
    # specific force 2 g along the seat axis.
    phi, w = math.radians(60.0), math.radians(10.0)
    n = 2000
    R0 = Rotation.from_euler("ZYX", [0.0, 0.0, phi]).as_matrix()
    rates = [(0.0, w * math.sin(phi), w * math.cos(phi))] * n
    # A 1 rad/s onset cut-off, so that the onset has washed out within the 20 s.
    cue = PerceptualCueing(PerceptualParams(onset_cutoff_rad_s=1.0))
    tg = run(cue, flight(rates, [(0.0, 0.0, -2.0 * G)] * n, R0=R0))
    last = tg[-1]
    assert angle(last.felt_gravity_I, np.array([0.0, -1.0, 0.0])) < math.radians(0.5)
    # Rotation about the felt vertical (cockpit y) = the aircraft's rate about its seat axis,
    # w cos 60; nothing else is left once the onset has washed out.
    np.testing.assert_allclose(last.omega_I_rad_s, [0.0, w * math.cos(phi), 0.0], atol=2e-3)


def test_sustained_acceleration_tilts_by_atan_a_over_g():
    a = 3.0
    n = 2000
    tg = run(PerceptualCueing(), flight([(0.0, 0.0, 0.0)] * n, [(a, 0.0, -G)] * n))
    # Felt force along the aircraft's: pitched up by atan(a/g) (the pilot pressed into the seat
    # back); the cockpit's nose (z_I) rises above the horizon by that angle.
    R = tg[-1].R_BI
    nose_up = math.asin(-R[1, 2])
    assert math.degrees(nose_up) == pytest.approx(math.degrees(math.atan(a / G)), abs=0.05)


def test_zero_g_rotates_with_the_aircraft():
    # An unloaded roll at 100 deg/s (no specific force): the cockpit rolls with the aircraft.
    p = math.radians(100.0)
    tg = run(PerceptualCueing(), flight([(p, 0.0, 0.0)] * 200, [(0.0, 0.0, 0.0)] * 200))
    for t in tg[1:]:
        np.testing.assert_allclose(t.omega_I_rad_s, [0.0, 0.0, p], rtol=1e-5, atol=1e-9)


def test_without_specific_force_the_attitude_is_shown():
    # Level, banked 30 deg, no specific force in the samples: unaccelerated flight is assumed,
    # so the felt force is the aircraft's gravity reaction R_nb^T (0, 0, -g).
    R0 = Rotation.from_euler("ZYX", [0.3, 0.0, math.radians(30.0)]).as_matrix()
    tg = run(PerceptualCueing(), flight([(0.0, 0.0, 0.0)] * 300, [None] * 300, R0=R0))
    f_body = R0.T @ np.array([0.0, 0.0, -1.0])
    want = np.array([f_body[1], f_body[2], f_body[0]])
    assert angle(tg[-1].felt_gravity_I, want) < 1e-6


@settings(max_examples=15, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-4.0, 4.0)] * 3, *[st.floats(-30.0, 30.0)] * 3),
                min_size=2, max_size=6))
def test_machine_limits_hold_for_any_flight(segments):
    # Piecewise-constant rates up to 230 deg/s and forces up to 3 g in any direction.
    limits = AxisLimits.from_machine(load_machine("as-built"))
    rates, forces = [], []
    for *w, fx, fy, fz in segments:
        rates += [tuple(w)] * 40
        forces += [(fx, fy, fz)] * 40
    cue = PerceptualCueing(limits=limits)
    cue.reset(flight(rates[:1], forces[:1])[0])
    qd_prev = np.zeros(3)
    for s in flight(rates, forces)[1:]:
        t = cue.step(s, DT)
        assert np.all(np.abs(cue.qd) <= limits.rate_rad_s * (1 + 1e-9))
        assert np.all(np.abs(cue.qd - qd_prev) <= limits.accel_rad_s2 * DT * (1 + 1e-9) + 1e-12)
        np.testing.assert_allclose(t.R_BI, orientation(cue.q), atol=1e-12)
        qd_prev = cue.qd.copy()


def test_at_the_lock_the_reachable_part_of_the_rotation_is_kept():
    # psi = 90 deg: the inner ring's Jacobian loses a direction. Within the limits the rates
    # give the projection of the request onto what the rings can do (the pseudo-inverse's).
    q = np.array([0.3, math.pi / 2, -0.4])
    S = velocity_jacobians(q)[2]
    omega = np.array([0.2, -0.1, 0.3])
    qd, _ = limited_joint_rates(q, omega, np.zeros(3), 0.01, rate_rad_s=None, accel_rad_s2=None)
    np.testing.assert_allclose(S @ qd, S @ np.linalg.pinv(S) @ omega, atol=1e-5)
    # With limits that bind, the result is within them and no farther from the request than
    # the uniformly scaled (coherent) alternative.
    rate, acc = np.full(3, 0.05), np.full(3, 100.0)
    qd, limited = limited_joint_rates(q, omega, np.zeros(3), 0.01, rate_rad_s=rate,
                                      accel_rad_s2=acc)
    assert limited and np.all(np.abs(qd) <= rate + 1e-12)
    qd_pinv = np.linalg.pinv(S) @ omega
    scaled = qd_pinv * min(1.0, float(np.min(rate / np.abs(qd_pinv))))
    assert np.linalg.norm(S @ qd - omega) <= np.linalg.norm(S @ scaled - omega) + 1e-9


def test_params_are_validated_and_loaded(tmp_path):
    assert load_cueing_params().perceptual == PerceptualParams()
    p = tmp_path / "c.toml"
    p.write_text("[perceptual]\ntilt_gain_rad_s = 2.0\n")
    assert load_cueing_params(p).perceptual.tilt_gain_rad_s == 2.0
    p.write_text("[perceptual]\ntilt_gain_rad_s = -1\n")
    with pytest.raises(InputError, match="perceptual.tilt_gain_rad_s"):
        load_cueing_params(p)
    assert isinstance(make_cueing("perceptual", CueingParams()), PerceptualCueing)


@settings(max_examples=150, deadline=None)
@given(q=st.tuples(st.floats(-3.2, 3.2), st.floats(-1.6, 1.6), st.floats(-3.2, 3.2)),
       omega=st.tuples(*[st.floats(-3.0, 3.0)] * 3), prev=st.tuples(*[st.floats(-2.0, 2.0)] * 3),
       rate=st.tuples(*[st.floats(0.05, 2.5)] * 3), acc=st.tuples(*[st.floats(0.5, 50.0)] * 3))
def test_bounded_joint_rates_equal_scipy_bvls(q, omega, prev, rate, acc):
    """The compiled active-set solution against scipy's BVLS (lsq_linear) on the same damped
    least-squares problem, anywhere in the envelope, the gimbal lock (psi -> +-90 deg)
    included; previous rates beyond a limit brake as hard as allowed."""
    from scipy.optimize import lsq_linear

    from spheresim.cueing.perceptual import _DAMPING

    q, omega, prev = np.array(q), np.array(omega), np.array(prev)
    rate, acc, dt = np.array(rate), np.array(acc), 0.01
    qd, limited = limited_joint_rates(q, omega, prev, dt, rate_rad_s=rate, accel_rad_s2=acc)
    S = velocity_jacobians(q)[2]
    lam = math.sqrt(_DAMPING)
    A = np.vstack([S, lam * np.eye(3)])
    b = np.concatenate([omega, lam * prev])
    lo = np.maximum(-rate, prev - acc * dt)
    hi = np.minimum(rate, prev + acc * dt)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    assert np.all(qd >= lo - 1e-12) and np.all(qd <= hi + 1e-12)
    ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-14).x
    cost = lambda x: float(np.sum((A @ x - b) ** 2))  # noqa: E731
    assert cost(qd) <= cost(np.clip(ref, lo, hi)) + 1e-10 * (1.0 + cost(ref))
    free = np.linalg.lstsq(A, b, rcond=None)[0]
    if np.all(free >= lo + 1e-9) and np.all(free <= hi - 1e-9):
        assert not limited  # (on a bound to rounding either answer is right)
    elif np.any(free < lo - 1e-9) or np.any(free > hi + 1e-9):
        assert limited


def test_tuning_scores_a_flat_spin_as_reproduced():
    """The tuning's score (the cue targets through the metric): a 1-g flat spin about the seat
    axis is rotation about the felt vertical, reproduced 1:1 (ratio ~0, both channels); a grid
    point equal to the defaults scores as the default block does."""
    from types import SimpleNamespace

    from spheresim.bench.cue_tuning import cue_target_quality, tune

    # (level first: both pilots start adapted to their first sample)
    spin = flight([(0.0, 0.0, 0.0)] * 100 + [(0.0, 0.0, math.radians(60.0))] * 300 +
                  [(0.0, 0.0, 0.0)] * 300, [(0.0, 0.0, -G)] * 700)

    class Trace(SimpleNamespace):
        def __iter__(self):
            return iter(spin)

    trace = Trace(t_s=np.array([s.t_s for s in spin]),
                  omega_body_rad_s=np.array([s.omega_body_rad_s for s in spin]),
                  specific_force_body_m_s2=np.array([s.specific_force_body_m_s2 for s in spin]))
    m = load_machine("as-built")
    # Unlimited, the rate steps at once; scored on time (one sample late, the step's sample
    # would be an error of 60 deg/s, which the canal model's lead makes a large one).
    q = cue_target_quality(trace, m, PerceptualCueing(), delay_samples=0)
    assert q.angular_velocity_still_deg_s > 10.0
    assert q.angular_velocity_ratio < 0.05 and q.sf_direction_error_deg == pytest.approx(0, abs=0.5)
    q = cue_target_quality(trace, m, PerceptualCueing(limits=AxisLimits.for_flight(m)))
    rows = tune("perceptual", {"onset_scale": [PerceptualParams().onset_scale]},
                {"spin": trace}, m)
    assert rows[0]["ratios"]["spin"][2] == pytest.approx(q.mean_ratio, rel=1e-9)


def test_the_tunings_score_is_the_pipelines_one_sample_late():
    """The tuning scores the cue targets one sample late, as the rings fly them (the shaper
    lands on a sample's target at the next). On the library's turbulence, where that delay
    costs most (its rate has content up to 50 Hz), the score equals the whole pipeline's
    (``fly``: shaper, controller, rings and motors) to 0.04 in each channel, while the cue
    targets scored on time have the rotation more than 0.3 better than the rings can."""
    from spheresim.bench.cue_tuning import cue_target_quality
    from spheresim.pipeline.fly import fly
    from spheresim.sources import collect, open_source

    trace = collect(open_source("jsbsim:level-turbulence"))
    m = load_machine("as-built")
    block = functools.partial(PerceptualCueing, limits=AxisLimits.for_flight(m))
    late = cue_target_quality(trace, m, block())
    on_time = cue_target_quality(trace, m, block(), delay_samples=0)
    rings = fly(trace, m).summary()["cue_quality"]
    assert late.angular_velocity_ratio == pytest.approx(rings["angular_velocity_ratio"], abs=0.04)
    assert late.sf_direction_ratio == pytest.approx(rings["sf_direction_ratio"], abs=0.04)
    assert on_time.angular_velocity_ratio < rings["angular_velocity_ratio"] - 0.3
    with pytest.raises(InputError, match="delay_samples"):
        cue_target_quality(trace, m, block(), delay_samples=-1)


def _tilt_from_aircraft_force(tg):
    """Largest angle (deg) between the cockpit's felt force and the aircraft's force."""
    return max(math.degrees(angle(t.felt_gravity_I, t.aircraft_sf_direction_I)) for t in tg)


def _turn_entry():
    """A coordinated 60-deg turn entered from level flight at 30 deg/s of roll, 15 s at
    10 deg/s of turn, the aircraft's force in its seat throughout."""
    phi, w, p = math.radians(60.0), math.radians(10.0), math.radians(30.0)
    n_in = int(round(phi / p / DT))
    rates = [(p, 0.0, 0.0)] * n_in + [(0.0, w * math.sin(phi), w * math.cos(phi))] * 1500
    forces = [(0.0, 0.0, -G / math.cos(min(phi, p * k * DT))) for k in range(n_in)] \
        + [(0.0, 0.0, -2.0 * G)] * 1500
    return flight(rates, forces)


def test_the_trade_keeps_the_force_where_a_still_cockpit_has_it_right():
    # A coordinated 60-deg turn entered from level flight at 30 deg/s of roll: the aircraft's
    # force stays in its seat throughout (a still cockpit feels it right); the roll-in's and
    # the turn's rotations are what tilting would cost. With the trade the onset share falls
    # with the still cockpit's small force error, and the felt force stays nearer the seat.
    samples = _turn_entry()
    plain = run(PerceptualCueing(PerceptualParams(onset_scale=1.0, onset_trade_s=0.0)), samples)
    traded = run(PerceptualCueing(PerceptualParams(onset_scale=1.0, onset_trade_s=1.0,
                                                   trade_time_constant_s=10.0)), samples)
    assert _tilt_from_aircraft_force(traded) < 0.5 * _tilt_from_aircraft_force(plain)


def test_the_trade_gives_the_onset_where_a_still_cockpit_has_the_force_wrong():
    # 20 s pressed 60 deg off the seat (a still cockpit gets the force 59 deg wrong beyond the
    # threshold, its rotation nothing), then a roll at 30 deg/s for 0.3 s: the running ratio
    # of the two errors is ~18 s, so with a trade of 1 s the onset share is ~0.95 and the
    # cockpit rolls nearly as it does without the trade.
    a = math.radians(60.0)
    f = (G * math.sin(a), 0.0, -G * math.cos(a))
    n0, n1, p = 2000, 30, math.radians(30.0)
    samples = flight([(0.0, 0.0, 0.0)] * n0 + [(p, 0.0, 0.0)] * n1, [f] * (n0 + n1))
    params = {"onset_scale": 1.0, "trade_time_constant_s": 10.0}
    plain = run(PerceptualCueing(PerceptualParams(**params, onset_trade_s=0.0)), samples)
    traded = run(PerceptualCueing(PerceptualParams(**params, onset_trade_s=1.0)), samples)
    roll = [sum(t.omega_I_rad_s @ np.array([0.0, 0.0, 1.0]) for t in tg[n0:]) for tg in
            (plain, traded)]
    assert roll[0] > 0.5 * p * n1  # the roll was given
    assert 0.95 * roll[0] < roll[1] <= roll[0] * (1 + 1e-9)


def _roll_rate_error(tg, rates):
    """RMS of the cockpit's roll rate less the aircraft's over the second half, over the
    aircraft's RMS roll rate (cockpit z = body x)."""
    n = len(rates) // 2
    c = np.array([t.omega_I_rad_s[2] for t in tg[n:]])
    a = np.array([r[0] for r in rates[n:]])
    return float(np.sqrt(np.mean((c - a) ** 2)) / np.sqrt(np.mean(a ** 2)))


def test_the_onsets_angle_gives_small_rotations_whole_where_the_trade_withholds_them():
    # Turbulence's kind of motion: a 1.5-Hz roll of 1 deg amplitude with the force in the
    # seat. A still cockpit has the force right and the rotation (9.4 deg/s peaks) wrong, so
    # the trade's share is ~0.1 (rho ~0.19 s against 1.5 s) and the cockpit barely rolls;
    # the onset turns ~1 deg, far below onset_angle (3 deg), so with it the roll is given
    # nearly whole.
    amp, om = math.radians(1.0), 2.0 * math.pi * 1.5
    n = 2000
    rates = [(amp * om * math.cos(om * k * DT), 0.0, 0.0) for k in range(n)]
    samples = flight(rates, [(0.0, 0.0, -G)] * n)
    with_angle = run(PerceptualCueing(PerceptualParams()), samples)
    without = run(PerceptualCueing(PerceptualParams(onset_angle_deg=0.0)), samples)
    assert PerceptualParams().onset_angle_deg == 3.0 and PerceptualParams().onset_trade_s > 0
    assert _roll_rate_error(without, rates) > 0.7
    assert _roll_rate_error(with_angle, rates) < 0.3


def test_the_onsets_angle_adds_at_most_pi_over_2_of_it_to_a_large_rotation():
    # The roll into a 60-deg coordinated turn (the trade's test above): the onset turns one
    # way, so what the onset's angle gives back is at most the integral of
    # 1 / (1 + h^2 / a^2) dh = a atan(H / a) < a pi / 2 (a = 3 deg) of extra tilt.
    samples = _turn_entry()
    a = 3.0
    tilts = [_tilt_from_aircraft_force(run(PerceptualCueing(PerceptualParams(
        onset_angle_deg=x)), samples)) for x in (0.0, a)]
    assert tilts[0] < tilts[1] <= tilts[0] + a * math.pi / 2


def test_the_tilt_along_the_aircrafts_rotation_follows_a_force_that_turns_with_it():
    # A 60-deg roll at 30 deg/s at 1 g whose force stays earth-vertical (it turns in the seat
    # as the aircraft rolls), after 10 s of level flight: the trade sees a still cockpit with
    # the force right and holds the onset back, so the cockpit rolled 14 deg with the tilt
    # limited to 3 deg/s. Tilting up to 30 deg/s more along the roll the canals feel, the
    # cockpit rolls more than twice as far and ends nearer the aircraft's force by over 15 deg,
    # and never turns faster than the aircraft plus the 3-deg/s threshold.
    p = math.radians(30.0)
    n0, n1, n2 = 1000, 200, 300
    rates = [(0.0, 0.0, 0.0)] * n0 + [(p, 0.0, 0.0)] * n1 + [(0.0, 0.0, 0.0)] * n2
    phis = [p * DT * min(max(k - n0, 0), n1) for k in range(n0 + n1 + n2)]
    samples = flight(rates, [(0.0, -G * math.sin(f), -G * math.cos(f)) for f in phis])
    end, rolled = [], []
    for along in (0.0, 30.0):
        tg = run(PerceptualCueing(PerceptualParams(tilt_along_rotation_deg_s=along)), samples)
        end.append(math.degrees(angle(tg[n0 + n1].felt_gravity_I,
                                      tg[n0 + n1].aircraft_sf_direction_I)))
        roll_rates = [t.omega_I_rad_s[2] for t in tg[n0:n0 + n1]]  # cockpit z = body x
        rolled.append(math.degrees(sum(roll_rates) * DT))
        assert max(roll_rates) <= p + math.radians(3.0) + 1e-9
    assert rolled[1] > 2.0 * rolled[0] and end[1] < end[0] - 15.0


def test_a_live_start_begins_where_the_machine_is_and_tilts_in_unfelt():
    # Pressed 36 deg off the seat from the first sample on (7 m/s^2 forward): restarted at the
    # machine's joint angles (the live chain's restarts), the cockpit starts there, upright,
    # and its felt force turns to the aircraft's at no more than the tilt limit (3 deg/s, the
    # rotation threshold); restarted as fly does, it starts on the force at once.
    from spheresim.pipeline.front import FrontEnd

    limits = AxisLimits.from_machine(load_machine("as-built"))
    a = 7.0
    samples = flight([(0.0, 0.0, 0.0)] * 2000, [(a, 0.0, -G)] * 2000)
    want = math.atan(a / G)
    for at_anchor in (True, False):
        fe = FrontEnd(limits, cueing="perceptual")
        step = fe.reset(samples[0], q_anchor=np.zeros(3), start_at_anchor=at_anchor)
        tilts = [angle(step.target.felt_gravity_I, np.array([0.0, -1.0, 0.0]))]
        if at_anchor:
            assert np.array_equal(step.q_target, np.zeros(3))
        for s in samples[1:]:
            target, _ = fe.target(s, DT)
            tilts.append(angle(target.felt_gravity_I, np.array([0.0, -1.0, 0.0])))
        if at_anchor:
            assert tilts[0] == 0.0
            assert max(np.diff(tilts)) <= math.radians(3.0) * DT * (1 + 1e-6)
        else:
            assert tilts[0] == pytest.approx(want, abs=1e-9)
        assert tilts[-1] == pytest.approx(want, abs=math.radians(0.5))


def test_a_start_outside_the_joint_angles_is_refused():
    with pytest.raises(InputError, match="q_start"):
        PerceptualCueing().reset(flight([(0.0, 0.0, 0.0)], [(0.0, 0.0, -G)])[0],
                                 q_start=np.array([0.0, np.nan, 0.0]))
