"""Tests of the model-predictive cueing mode (``mpc``): its QP against a second derivation (finite
differences of the nonlinear cost, simulated with scipy and the kinematics), known answers from
synthetic flights written out here, the machine's limits over the whole envelope, parameters."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import cue_samples
import numpy as np
import pytest
from cue_samples import G, angle
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import cont2discrete
from scipy.spatial.transform import Rotation

from spheresim.cli import _parser
from spheresim.control.shaping import AxisLimits
from spheresim.cueing import (
    CUEING_MODES,
    CueingParams,
    MpcCueing,
    MpcParams,
    load_cueing_params,
    make_cueing,
)
from spheresim.cueing.mpc import felt_gravity_directions
from spheresim.errors import InputError
from spheresim.model.kinematics import orientation, velocity_jacobians
from spheresim.model.machine import load_machine
from spheresim.perception.vestibular import ROTATION_THRESHOLD_RAD_S, canal_model

DT = 0.01
flight = functools.partial(cue_samples.flight, dt=DT)
run = functools.partial(cue_samples.run, dt=DT)
# body -> cockpit (docs/conventions.md)
P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
LIMITS = AxisLimits.from_machine(load_machine("as-built"))


def test_mode_is_registered_for_fly_and_run():
    assert "mpc" in CUEING_MODES
    assert isinstance(make_cueing("mpc"), MpcCueing)
    assert _parser().parse_args(["fly", "--out", "x", "--cueing", "mpc"]).cueing == "mpc"
    assert _parser().parse_args(["run", "--source", "csv:x.csv", "--cueing", "mpc"]).cueing \
        == "mpc"


def test_felt_gravity_directions_match_the_forward_kinematics():
    q = np.random.default_rng(3).uniform(-4.0, 4.0, size=(50, 3))
    ref = np.array([-orientation(x).T @ np.array([0.0, 1.0, 0.0]) for x in q])
    np.testing.assert_allclose(felt_gravity_directions(q), ref, atol=1e-14)


@pytest.mark.parametrize("dt", [0.01, 1 / 60, 0.0166661, 0.25])
def test_canal_state_advances_as_scipys_zero_order_hold(dt):
    cue = MpcCueing()
    rng = np.random.default_rng(7)
    x0 = rng.normal(size=cue._xe.shape)
    e = rng.normal(size=3)
    cue._xe = x0.copy()
    cue._advance_canal(e, dt)
    sys = canal_model()
    Ad, Bd, _, _, _ = cont2discrete((sys.A, sys.B, sys.C, sys.D), dt, method="zoh")
    np.testing.assert_allclose(cue._xe, Ad @ x0 + np.outer(Bd[:, 0], e), rtol=1e-9, atol=1e-12)


def _nonlinear_cost(cue: MpcCueing, a: np.ndarray, w_a, u_a, weight_f, steps) -> float:
    """The QP's cost evaluated without linearising, over horizon steps of lengths ``steps``
    (s): joint motion integrated exactly for the accelerations ``a`` (N, 3), the cockpit rate
    from the kinematics' Jacobian, the canal simulated step by step (scipy's ZOH discretisation
    of the vestibular model, per step length), the felt gravity from the forward kinematics;
    the aircraft's rate decays with the prediction's time constant (taken at the end of each
    step)."""
    p = cue.params
    sys = canal_model()
    x = cue._xe.copy()
    q, qd = cue.q.copy(), cue.qd.copy()
    cost = 0.0
    t = 0.0
    for k, h in enumerate(steps):
        Ad, Bd, Cd, Dd, _ = cont2discrete((sys.A, sys.B, sys.C, sys.D), h, method="zoh")
        t += h
        q = q + qd * h + 0.5 * a[k] * h * h
        qd = qd + a[k] * h
        e = velocity_jacobians(q)[2] @ qd - w_a * math.exp(-t / p.rate_prediction_time_constant_s)
        x = Ad @ x + np.outer(Bd[:, 0], e)
        y = Cd[0] @ x + Dd[0, 0] * e
        u_s = -orientation(q)[1, :]
        cost += float(y @ y) / math.radians(p.rotation_error_scale_deg_s) ** 2
        cost += weight_f * float((u_s - u_a) @ (u_s - u_a)) \
            / math.radians(p.sf_direction_error_scale_deg) ** 2
        cost += float(a[k] @ a[k]) / p.joint_accel_scale_rad_s2 ** 2
    return cost


@pytest.mark.parametrize("psi_deg", [0.0, 35.0, 89.0, -90.0])
def test_qp_is_the_first_order_model_of_the_nonlinear_cost(psi_deg):
    # At the nominal accelerations the QP's gradient (H a + g, of 1/2 a'Ha + g'a) is half the
    # gradient of the cost itself (the QP is its Gauss-Newton model), computed here by central
    # differences of the cost simulated without any linearisation; also at the gimbal lock.
    # The horizon: a first step of the sample interval (13 ms here), then 5 of 80 ms.
    rng = np.random.default_rng(int(psi_deg) + 100)
    cue = MpcCueing(CueingParams(mpc=MpcParams(horizon_steps=5, step_s=0.08,
                                               rate_prediction_time_constant_s=0.4)))
    cue._hz = cue._horizon_for(0.013)
    steps = [0.013] + [0.08] * 5
    cue.q = np.array([0.4, math.radians(psi_deg), -1.1])
    cue.qd = rng.uniform(-1.0, 1.0, 3)
    cue._xe = rng.normal(scale=0.05, size=cue._xe.shape)
    w_a = rng.uniform(-1.0, 1.0, 3)
    u_a = rng.normal(size=3)
    u_a /= np.linalg.norm(u_a)
    a_nom = rng.uniform(-3.0, 3.0, (6, 3))
    H, g = cue._quadratic_model(w_a, u_a, 0.7, a_nom)[:2]
    grad_qp = H @ a_nom.ravel() + g
    eps = 1e-6
    grad = np.zeros(18)
    for i in range(18):
        d = np.zeros(18)
        d[i] = eps
        up = _nonlinear_cost(cue, a_nom + d.reshape(6, 3), w_a, u_a, 0.7, steps)
        down = _nonlinear_cost(cue, a_nom - d.reshape(6, 3), w_a, u_a, 0.7, steps)
        grad[i] = (up - down) / (2 * eps)
    np.testing.assert_allclose(grad_qp, 0.5 * grad, rtol=1e-5, atol=1e-6 * np.abs(grad).max())
    assert np.all(np.linalg.eigvalsh(H) > 0)  # strictly convex: one solution, also at the lock


@pytest.mark.parametrize("f_body", [[0.0, 0.0, -G], [0.0, 4.0, -15.0]])
def test_rotation_about_the_felt_vertical_is_reproduced_one_to_one(f_body):
    # The aircraft, after 0.2 s at rest, turns at 1 rad/s about its specific force (a flat
    # spin; a banked one with a side force), which stays fixed in body axes. Without limits,
    # with cheap accelerations and the whole rotation error in the cost (no dead zone), the QP
    # gives the cockpit the aircraft's rate, 1:1, and the felt force stays on the aircraft's.
    # (1:1 to 0.5 %: the rate is reached within a horizon step, here 0.02 s, and the canals'
    # after-effect of that short lag, which the QP minimises too, is worth a rate 0.2 % lower
    # for seconds; 3 % with the default 0.1-s step, below the threshold.)
    f = np.asarray(f_body)
    axis = -f / np.linalg.norm(f)  # body axes
    rates = [np.zeros(3)] * 20 + [1.0 * axis] * 280
    samples = flight(rates, [f] * len(rates))
    w_a = P @ axis
    cue = MpcCueing(CueingParams(mpc=MpcParams(
        joint_accel_scale_rad_s2=1e3, rotation_quadratic_weight=1.0, horizon_steps=20,
        step_s=0.02)))
    out = run(cue, samples)
    for tgt in out[40:]:  # after 0.2 s of rotation
        assert np.linalg.norm(tgt.omega_I_rad_s - w_a) < 0.005
        assert math.degrees(angle(tgt.felt_gravity_I, P @ f)) < 0.5
    # from then on the cockpit turns as the aircraft does (2.59 rad in 2.59 s), not washed out
    turned = Rotation.from_matrix(out[-1].R_BI @ out[40].R_BI.T).magnitude()
    assert abs(turned / 2.59 - 1.0) < 0.005
    # With the defaults and the machine's limits: the same within the perception thresholds
    # (the dead zone leaves what is not felt free) after the rings have spun up.
    out = run(make_cueing("mpc", limits=LIMITS), samples)
    for tgt in out[120:]:
        assert np.all(np.abs(tgt.omega_I_rad_s - w_a) < ROTATION_THRESHOLD_RAD_S)
        assert math.degrees(angle(tgt.felt_gravity_I, P @ f)) < 2.0


def _assert_within(out, qd_prev, limits):
    rate, acc = limits.rate_rad_s, limits.accel_rad_s2
    for qd in out:
        assert np.all(np.abs(qd) <= rate * (1 + 1e-9) + 1e-12)
        assert np.all(np.abs(qd - qd_prev) <= acc * DT * (1 + 1e-9) + 1e-12)
        qd_prev = qd


@settings(max_examples=40, deadline=None)
@given(
    q=st.tuples(st.floats(-math.pi, math.pi), st.one_of(
        st.floats(-math.pi / 2, math.pi / 2),
        st.floats(math.pi / 2 - 0.02, math.pi / 2 + 0.02),  # at the gimbal lock
        st.floats(-math.pi / 2 - 0.02, -math.pi / 2 + 0.02)), st.floats(-math.pi, math.pi)),
    qd_frac=st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    rates=st.lists(st.tuples(*[st.floats(-4.0, 4.0)] * 3), min_size=1, max_size=6),
    forces=st.lists(st.tuples(*[st.floats(-50.0, 50.0)] * 3), min_size=1, max_size=6),
)
def test_joint_rates_and_accelerations_never_exceed_the_limits(q, qd_frac, rates, forces):
    cue = make_cueing("mpc", limits=LIMITS)
    n = min(len(rates), len(forces))
    samples = flight([np.array(r) for r in rates[:n]] + [np.zeros(3)],
                     [np.array(f) for f in forces[:n]] + [np.array([0.0, 0.0, -G])])
    cue.reset(samples[0])
    cue.q = np.array(q, float)
    cue.qd = np.array(qd_frac) * LIMITS.rate_rad_s  # anywhere within the rate limit
    qd_prev = cue.qd.copy()
    out = []
    for s in samples[1:] + samples[:n]:
        tgt = cue.step(s, DT)
        out.append(cue.qd.copy())
        # the target's rate is the cockpit's, through the Jacobian at its angles
        np.testing.assert_allclose(tgt.omega_I_rad_s, velocity_jacobians(cue.q)[2] @ cue.qd,
                                   atol=1e-12)
    _assert_within(out, qd_prev, LIMITS)


def test_perceived_error_is_below_a_still_cockpits_in_a_flat_skidding_turn():
    # 0.5 s level; in 0.5 s into a flat turn on the rudder: yaw at 15 deg/s about the seat axis
    # with a side force of 3 m/s^2 (the pilot pushed sideways, 17 deg off the seat), held 5.5 s;
    # out again in 0.5 s. A still cockpit feels neither. The cockpit should yaw with the
    # aircraft and tilt its felt force to the side: below a still cockpit's error on both
    # channels, within the cueing issue's goals (mean <= 0.6, each channel <= 0.9, here 0.75).
    rates, forces = [], []
    for k in range(800):
        t = k * DT
        x = min(1.0, max(0.0, (t - 0.5) / 0.5)) if t <= 6.5 else max(0.0, 1.0 - (t - 6.5) / 0.5)
        rates.append(np.array([0.0, 0.0, math.radians(15.0) * x]))
        forces.append(np.array([0.0, 3.0 * x, -G]))
    samples = flight(rates, forces)
    out = run(make_cueing("mpc", limits=LIMITS), samples)
    q = cue_samples.quality(samples, out)
    assert q.angular_velocity_ratio < 0.75
    assert q.sf_direction_ratio < 0.75
    assert q.mean_ratio < 0.6


@pytest.mark.parametrize("dt", [0.01, 1 / 60])
def test_a_fast_rotation_is_followed_without_the_lag_of_a_coarse_step(dt):
    # At 0 g the force's direction does not count, so the cockpit should turn as the aircraft
    # does. A roll oscillating at 1.5 Hz (turbulence's band) at 20 deg/s: after the first
    # second the cockpit's rate is within 10 % RMS of the aircraft's. (With the horizon's first
    # step as long as the others, 0.2 s, each replanned first step lagged: 85 %.)
    n = int(4.0 / dt)
    rates = [np.array([0.0, 0.0, math.radians(20.0) * math.sin(2 * math.pi * 1.5 * k * dt)])
             for k in range(n)]
    samples = cue_samples.flight(rates, [np.zeros(3)] * n, dt=dt)
    out = cue_samples.run(make_cueing("mpc", limits=LIMITS), samples, dt=dt)
    w_a = np.array([P @ s.omega_body_rad_s for s in samples])[int(1.0 / dt):]
    w_c = np.array([o.omega_I_rad_s for o in out])[int(1.0 / dt):]
    assert np.sqrt(np.mean(np.sum((w_c - w_a) ** 2, axis=1))) \
        < 0.1 * np.sqrt(np.mean(np.sum(w_a ** 2, axis=1)))


def test_a_live_start_begins_where_the_machine_is():
    # Pressed 36 deg off the seat from the first sample on (7 m/s^2 forward): restarted at the
    # machine's joint angles (the live chain's restarts, FrontEnd.reset(start_at_anchor=True)),
    # the cockpit starts there, upright, and the force term turns the felt force to the
    # aircraft's within the machine's limits: within 6 deg after 10 s, 3 deg after 20 s.
    from spheresim.pipeline.front import FrontEnd

    a = 7.0
    samples = flight([(0.0, 0.0, 0.0)] * 2000, [(a, 0.0, -G)] * 2000)
    want = math.atan(a / G)
    fe = FrontEnd(LIMITS, cueing="mpc")
    step = fe.reset(samples[0], q_anchor=np.zeros(3), start_at_anchor=True)
    up = np.array([0.0, -1.0, 0.0])
    assert np.array_equal(step.q_target, np.zeros(3))
    assert angle(step.target.felt_gravity_I, up) == 0.0
    tilts = []
    for s in samples[1:]:
        target, _ = fe.target(s, DT)
        tilts.append(angle(target.felt_gravity_I, up))
    assert abs(tilts[999] - want) < math.radians(6.0)
    assert abs(tilts[-1] - want) < math.radians(3.0)
    with pytest.raises(InputError, match="q_start"):
        MpcCueing().reset(samples[0], q_start=np.array([0.0, np.inf, 0.0]))


def test_a_jittered_source_keeps_the_horizons_cache_bounded_and_the_limits():
    # A live source's sample intervals vary; the horizon's maps are cached per interval
    # (rounded to 0.1 ms) and the cache is bounded. The rates stay within the limits.
    rng = np.random.default_rng(5)
    n = 400
    rates = [np.array([0.5 * math.sin(0.05 * k), 0.2, 0.8 * math.cos(0.03 * k)]) for k in range(n)]
    samples = flight(rates, [np.array([2.0, 1.0, -G])] * n)
    cue = make_cueing("mpc", limits=LIMITS)
    cue.reset(samples[0])
    for s in samples[1:]:
        cue.step(s, float(rng.uniform(0.005, 0.025)))
        assert len(cue._horizons) <= 64
        assert np.all(np.abs(cue.qd) <= LIMITS.rate_rad_s * (1 + 1e-9))
    assert cue.fallbacks == 0


def test_shipped_defaults_are_the_dataclass_defaults():
    assert load_cueing_params().mpc == MpcParams()
    assert CueingParams().mpc == MpcParams()


@pytest.mark.parametrize("key, value, expected", [
    ("horizon_steps", 0, "an integer from 1 to 200"),
    ("horizon_steps", 2.5, "an integer from 1 to 200"),
    ("horizon_steps", 500, "an integer from 1 to 200"),
    ("step_s", -0.1, "a positive number (s)"),
    ("rotation_error_scale_deg_s", 0, "a positive number (deg/s)"),
    ("sf_direction_error_scale_deg", "3", "a positive number (deg)"),
    ("joint_accel_scale_rad_s2", float("nan"), "a positive number (rad/s^2)"),
    ("solver_max_iter", True, "an integer from 1 to 100000"),
])
def test_bad_parameters_name_the_key_the_value_and_what_was_expected(tmp_path, key, value,
                                                                     expected):
    p = tmp_path / "cue.toml"
    text = repr(value).lower() if isinstance(value, bool) else (
        "nan" if isinstance(value, float) and math.isnan(value) else
        f'"{value}"' if isinstance(value, str) else repr(value))
    p.write_text(f"[mpc]\n{key} = {text}\n")
    with pytest.raises(InputError) as info:
        load_cueing_params(p)
    msg = str(info.value)
    assert f"mpc.{key}" in msg and expected in msg and str(p) in msg


def test_unknown_key_is_refused_with_the_known_ones(tmp_path):
    p = tmp_path / "cue.toml"
    p.write_text("[mpc]\nhorizon = 10\n")
    with pytest.raises(InputError, match=r"unknown key 'mpc.horizon'.*horizon_steps"):
        load_cueing_params(p)


def test_a_user_file_changes_the_horizon(tmp_path):
    p = tmp_path / "cue.toml"
    p.write_text("[mpc]\nhorizon_steps = 7\nstep_s = 0.02\n")
    cue = make_cueing("mpc", p)
    assert (cue.params.horizon_steps, cue.params.step_s) == (7, 0.02)
    assert cue._n == 24  # 3 joints x (the sample interval + 7 steps)


def test_bad_params_object_is_refused():
    with pytest.raises(InputError, match="CueingParams or MpcParams"):
        MpcCueing(object())  # type: ignore[arg-type]


@pytest.mark.slow  # a whole fly process (~15 s); the mode's blocks are tested above
def test_fly_cli_flies_with_mpc_cueing_within_the_limits(tmp_path):
    out = tmp_path / "fly"
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--maneuver",
                        "aileron-roll", "--duration", "4", "--cueing", "mpc", "--out", str(out),
                        "--json", "--no-animation"], capture_output=True, text=True, check=True)
    s = json.loads(r.stdout)
    assert s["cueing"] == "mpc"
    for axis in ("outer", "middle", "inner"):
        assert s[axis]["peak_torque_Nm"] < s[axis]["torque_limit_Nm"]
    assert 0 <= s["cue_quality"]["angular_velocity_ratio"] < 1


def test_fly_cli_refuses_a_bad_mpc_parameter_in_one_line(tmp_path):
    cfg = tmp_path / "cue.toml"
    cfg.write_text("[mpc]\nstep_s = 0\n")
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--maneuver",
                        "aileron-roll", "--cueing", "mpc", "--cueing-config", str(cfg), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "mpc.step_s" in r.stderr and "a positive number (s)" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
