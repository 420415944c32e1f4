"""Tests of the LQ-optimal cueing mode: the Riccati design against independent references (the
closed loop's Lyapunov equation, a long simulation on white noise, a scalar closed form,
perturbed gains), and the block on synthetic flights and the maneuver library within the
machine's limits."""

from __future__ import annotations

import functools
import math

import cue_samples
import numpy as np
import pytest
from cue_samples import G, angle
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import linalg, signal

from spheresim.cli import _parser
from spheresim.control.shaping import AxisLimits
from spheresim.cueing import (
    CUEING_MODES,
    CueingParams,
    OptimalCueing,
    OptimalParams,
    load_cueing_params,
    make_cueing,
)
from spheresim.cueing.optimal import IA, IW, IX, axis_design, design_period, tilt_coordinates
from spheresim.errors import InputError
from spheresim.model.kinematics import orientation
from spheresim.model.machine import load_machine

DT = 0.01
flight = functools.partial(cue_samples.flight, dt=DT)
run = functools.partial(cue_samples.run, dt=DT)
LIMITS = AxisLimits.for_flight(load_machine("as-built"))


def _stage(d, K):
    """The cost per sample of the policy ``u = -K X`` as a quadratic form in ``X``."""
    return d.Q - d.N @ K - K.T @ d.N.T + K.T @ d.R @ K


def _average_cost(d, K, Acl=None):
    """Stationary mean cost per sample of ``u = -K X`` under the design's noise (Lyapunov)."""
    Acl = d.Ad - d.Bd @ K if Acl is None else Acl
    S = linalg.solve_discrete_lyapunov(Acl, d.Qn)
    return float(np.trace(_stage(d, K) @ S))


def test_mode_is_registered_and_on_the_command_line():
    assert "optimal" in CUEING_MODES
    assert isinstance(make_cueing("optimal"), OptimalCueing)
    assert _parser().parse_args(["fly", "--out", "x", "--cueing", "optimal"]).cueing == "optimal"
    with pytest.raises(SystemExit):  # offline only: run does not offer it (its design stalls)
        _parser().parse_args(["run", "--source", "csv:x.csv", "--cueing", "optimal"])


@pytest.mark.parametrize("dt, weight", [(0.01, 1.0), (1 / 60, 0.05), (0.01, 30.0)])
def test_riccati_cost_equals_lyapunov_and_a_long_simulation(dt, weight):
    d = axis_design(OptimalParams(), dt, weight)
    Acl = d.Ad - d.Bd @ d.K
    assert np.abs(np.linalg.eigvals(Acl)).max() < 1.0  # stabilising
    riccati = float(np.trace(d.P @ d.Qn))  # the optimal mean cost per sample
    lyapunov = _average_cost(d, d.K, Acl)
    assert lyapunov == pytest.approx(riccati, rel=1e-6)
    # The closed loop on white noise (the aircraft's tilt and rate as Gauss-Markov).
    rng = np.random.default_rng(1)
    n, burn = 200_000, 2_000
    L = np.linalg.cholesky(d.Qn[np.ix_([IA, IW], [IA, IW])])
    noise = rng.standard_normal((n, 2)) @ L.T
    M = _stage(d, d.K)
    X = np.zeros(len(Acl))
    cost = np.empty(n)
    for k in range(n):
        cost[k] = X @ M @ X
        X = Acl @ X
        X[IA] += noise[k, 0]
        X[IW] += noise[k, 1]
    batches = cost[burn:].reshape(99, -1).mean(axis=1)  # batch means: correlated samples
    se = batches.std(ddof=1) / math.sqrt(len(batches))
    assert abs(batches.mean() - riccati) < 4.0 * se
    assert se < 0.1 * riccati  # the test can fail: the error bar is tight


def test_scalar_case_equals_the_closed_form():
    # Static canal and otolith (gain 1, no states): the tilt alone is a scalar problem,
    # x+ = x + h u, cost h [(u/s_w)^2 + (x + h u)^2 (1/s_f^2 + 1/s_x^2) + (u/s_u)^2].
    gain = signal.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                             np.array([[1.0]]))
    par = OptimalParams(rotation_error_scale_deg_s=3.0, sf_direction_error_scale_deg=4.0,
                        cockpit_rate_scale_deg_s=30.0, tilt_scale_deg=20.0)
    h = 0.02
    d = axis_design(par, h, 1.0, canal=gain, otolith=gain, integral=False)
    qw = 1 / math.radians(3.0) ** 2 + 1 / math.radians(30.0) ** 2
    qf = 1 / math.radians(4.0) ** 2 + 1 / math.radians(20.0) ** 2
    Q, R, N = h * qf, h * (qw + qf * h * h), h * qf * h
    # The scalar DARE with A = 1, B = h: h^2 p^2 + (2 h N - Q h^2) p + N^2 - Q R = 0.
    a, b, c = h * h, 2 * h * N - Q * h * h, N * N - Q * R
    p = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    k = (h * p + N) / (R + h * h * p)
    assert d.P[0, 0] == pytest.approx(p, rel=1e-9)
    assert d.K[0, 0] == pytest.approx(k, rel=1e-9)
    assert d.K.shape == (1, 3)  # x, a, w


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9), st.floats(1e-3, 0.3))
def test_no_other_gain_does_better_in_the_linear_model(direction, size):
    # Optimality: any other stabilising gain costs more on average (Lyapunov), and so does the
    # still cockpit (u = 0: the tilt stays where it started, upright).
    d = axis_design(OptimalParams(), DT, 1.0)
    best = _average_cost(d, d.K)
    dK = np.asarray(direction)[None, :]
    if np.linalg.norm(dK) < 1e-6:
        return
    K = d.K + size * np.abs(d.K).max() * dK / np.linalg.norm(dK)
    if np.abs(np.linalg.eigvals(d.Ad - d.Bd @ K)).max() < 1.0:
        assert _average_cost(d, K) >= best * (1 - 1e-9)
    # Still: x = 0 for ever (the integral of the error then drifts without bound, so the
    # design without it is compared), the rest as it goes.
    d0 = axis_design(OptimalParams(), DT, 1.0, integral=False)
    ix = IX - 1
    keep = [i for i in range(len(d0.Ad)) if i != ix]
    sub = type(d0)(d0.Ad[np.ix_(keep, keep)], d0.Bd[keep], d0.Qn[np.ix_(keep, keep)],
                   d0.Q[np.ix_(keep, keep)], d0.R, d0.N[keep], d0.P, np.zeros((1, len(keep))))
    assert _average_cost(sub, np.zeros((1, len(keep)))) > _average_cost(d0, d0.K)


def test_tilt_coordinates_are_the_angle_from_upright():
    for ang in (0.0, 0.3, 2.0, 3.0):
        u = np.array([math.sin(ang) * 0.6, -math.cos(ang), math.sin(ang) * 0.8])
        x = tilt_coordinates(u)
        assert np.linalg.norm(x) == pytest.approx(ang, abs=1e-12)
        if ang > 0:
            np.testing.assert_allclose(x / np.linalg.norm(x), [0.6, 0.8], atol=1e-12)


def test_flat_spin_is_reproduced_one_to_one():
    # 150 deg/s about the seat axis at 1 g, no limits: nothing tilts, the yaw is 1:1.
    r = math.radians(150.0)
    tg = run(OptimalCueing(), flight([(0.0, 0.0, r)] * 500, [(0.0, 0.0, -G)] * 500))
    for t in tg[1:]:
        np.testing.assert_allclose(t.omega_I_rad_s, [0.0, r, 0.0], rtol=1e-5, atol=1e-9)
        assert angle(t.felt_gravity_I, np.array([0.0, -1.0, 0.0])) < 1e-9


def test_sustained_force_is_followed_without_a_lasting_offset():
    # A sustained forward acceleration of 3 m/s^2: the integral of the tilt error brings the
    # felt force along the aircraft's (with a weight on it ten times the default's within
    # 20 s; with the default slowly: the Gauss-Markov model takes the force for transient).
    n = 2000
    samples = flight([(0.0, 0.0, 0.0)] * n, [(3.0, 0.0, -G)] * n)
    want = np.array([0.0, -G, 3.0]) / math.hypot(G, 3.0)
    fast = OptimalCueing(OptimalParams(tilt_error_integral_scale_deg_seconds=10.0))
    assert angle(run(fast, samples)[-1].felt_gravity_I, want) < math.radians(0.5)
    samples = flight([(0.0, 0.0, 0.0)] * 3 * n, [(3.0, 0.0, -G)] * 3 * n)
    tg = run(OptimalCueing(), samples)
    err = [angle(t.felt_gravity_I, want) for t in tg]
    assert err[-1] < 0.25 * max(err)
    assert err[-1] < math.radians(5.0)


def test_a_pitch_onset_is_given_and_returned_below_a_still_cockpits_error():
    # A 3-s pull at 20 deg/s with the force in the seat (a loop's entry), then level: the
    # cockpit gives part of the rotation and brings the felt force back to the seat (the
    # integral of the tilt error leaves no lasting offset).
    from spheresim.perception.metrics import cockpit_specific_force_I, cue_quality
    q = math.radians(20.0)
    rates = [(0.0, q, 0.0)] * 300 + [(0.0, 0.0, 0.0)] * 1200
    forces = [(0.0, 0.0, -3 * G)] * 300 + [(0.0, 0.0, -G)] * 1200
    samples = flight(rates, forces)
    tg = run(make_cueing("optimal", limits=LIMITS), samples)
    t = np.array([s.t_s for s in samples])
    R = np.array([x.R_BI for x in tg])
    w = np.array([x.omega_I_rad_s for x in tg])
    P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    f_c = cockpit_specific_force_I(t, R, w, head_offset_m=np.zeros(3), gravity_m_s2=G)
    cq = cue_quality(t, aircraft_omega_I=np.array(rates) @ P.T,
                     aircraft_sf_I=np.array(forces) @ P.T, cockpit_omega_I=w,
                     cockpit_sf_I=f_c, gravity_m_s2=G)
    assert cq.angular_velocity_ratio < 0.95  # some of the rotation is given
    assert cq.sf_direction_ratio is None  # a still cockpit has the force right throughout
    assert cq.sf_direction_error_deg < 10.0  # and the cockpit does not lose it by much
    assert angle(tg[-1].felt_gravity_I, np.array([0.0, -1.0, 0.0])) < math.radians(1.0)


@settings(max_examples=10, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-4.0, 4.0)] * 3, *[st.floats(-30.0, 30.0)] * 3),
                min_size=2, max_size=5))
def test_machine_limits_hold_for_any_flight(segments):
    rates, forces = [], []
    for *w, fx, fy, fz in segments:
        rates += [tuple(w)] * 40
        forces += [(fx, fy, fz)] * 40
    cue = OptimalCueing(limits=LIMITS)
    samples = flight(rates, forces)
    cue.reset(samples[0])
    qd_prev = np.zeros(3)
    for s in samples[1:]:
        t = cue.step(s, DT)
        assert np.all(np.abs(cue.qd) <= LIMITS.rate_rad_s * (1 + 1e-9))
        assert np.all(np.abs(cue.qd - qd_prev) <= LIMITS.accel_rad_s2 * DT * (1 + 1e-9) + 1e-12)
        np.testing.assert_allclose(t.R_BI, orientation(cue.q), atol=1e-12)
        qd_prev = cue.qd.copy()


@pytest.fixture(scope="module")
def library():  # JSBSim flies the 8 maneuvers: about a minute
    from spheresim.sources import JSBSimSource, collect, list_maneuvers
    return {name: collect(JSBSimSource(name)) for name in list_maneuvers()}


@pytest.mark.slow
def test_every_library_maneuver_within_the_machine_limits(library):
    assert len(library) >= 8
    for name, trace in library.items():
        cue = make_cueing("optimal", limits=LIMITS)
        t = np.asarray(trace.t_s)
        qd_prev = np.zeros(3)
        for i, s in enumerate(trace):
            tg = cue.reset(s) if i == 0 else cue.step(s, float(t[i] - t[i - 1]))
            dt = float(t[i] - t[i - 1]) if i else 1.0
            assert np.all(np.abs(cue.qd) <= LIMITS.rate_rad_s * (1 + 1e-9)), name
            assert np.all(np.abs(cue.qd - qd_prev)
                          <= LIMITS.accel_rad_s2 * dt * (1 + 1e-9) + 1e-12), name
            assert np.all(np.isfinite(tg.R_BI)), name
            qd_prev = cue.qd.copy()


def test_params_are_validated_and_loaded(tmp_path):
    assert load_cueing_params().optimal == OptimalParams() == CueingParams().optimal
    p = tmp_path / "c.toml"
    p.write_text("[optimal]\nsf_correlation_time_s = 1.5\n")
    assert load_cueing_params(p).optimal.sf_correlation_time_s == 1.5
    p.write_text("[optimal]\nsf_correlation_time_s = -1\n")
    with pytest.raises(InputError, match="optimal.sf_correlation_time_s.*positive"):
        load_cueing_params(p)
    with pytest.raises(InputError, match="CueingParams or OptimalParams"):
        OptimalCueing(object())  # type: ignore[arg-type]


def test_a_jittered_period_needs_few_designs():
    rng = np.random.default_rng(0)
    dts = 0.01 * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, 2000))  # +-20 % jitter at 100 Hz
    keys = {design_period(dt) for dt in dts}
    assert len(keys) <= 12
    for dt in dts[:200]:
        assert abs(design_period(dt) / dt - 1.0) <= 0.0193  # half a 10^(1/60) step
    assert design_period(0.01) == pytest.approx(0.01, rel=1e-12)
