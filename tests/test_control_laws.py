"""The control laws (written once, in control/compiled.py and control/reference.py) against
independent references: python-control's closed-loop responses of the per-axis linear models,
the closed form of the LQI back-calculation, the first-principles inverse dynamics
(model/dynamics.py) and the smoothing filter as a transfer function."""

import control as ct
import numpy as np
import pytest

from spheresim.control.base import Reference
from spheresim.control.compiled import CONTROLLER_STATE
from spheresim.control.design import design_lqi, design_lqr, design_pole_placement
from spheresim.control.factory import make_controller
from spheresim.control.reference import ReferenceModel, ShapedReference
from spheresim.control.shaping import AxisLimits, ReferenceShaper
from spheresim.control.state_feedback import (
    AxisFeedforward,
    IntegralStateFeedback,
    StateFeedback,
)
from spheresim.model.dynamics import bias_torques, gravity_torques, mass_matrix
from spheresim.model.linear import axis_models
from spheresim.model.machine import AXES, load_machine
from spheresim.model.plant import Plant

DT = 1e-3
T = np.arange(3000) * DT
_Z = CONTROLLER_STATE.slice("integral")


@pytest.fixture(scope="module")
def thesis():
    return load_machine("thesis")


def _reference_signal(t):
    """A smooth reference per axis with rate and acceleration: (3, N) each (rad, rad/s, rad/s^2)."""
    w = np.array([1.5, 0.9, 2.2])[:, None]
    a = np.array([0.3, -0.2, 0.25])[:, None]
    ramp = np.array([0.2, 0.1, -0.15])[:, None]
    r = a * np.sin(w * t) + ramp * t
    return r, a * w * np.cos(w * t) + ramp, -a * w * w * np.sin(w * t)


def _ff_row(sys_):
    """The feed-forward derived here from the linear model alone, as its steady inverse
    (gravity stiffness and the inductive term left out, as the law says): ``i_ff = c1 r' +
    c2 r''`` from the rate row, ``u_ff = g1 r' + g2 r''`` from the current row at di/dt = 0."""
    a, b = sys_.A, sys_.B
    c1, c2 = -a[1, 1] / a[1, 2], 1.0 / a[1, 2]
    g1 = -(a[2, 1] + a[2, 2] * c1) / b[2, 0]
    g2 = -a[2, 2] * c2 / b[2, 0]
    return c1, c2, g1, g2


def _step_linear(ctl, machine, r, rd, rdd, n_states=3):
    """The controller block stepping the three axes' ZOH-discretised linear models."""
    sysd = {a: ct.c2d(axis_models(machine)[a], DT, method="zoh") for a in AXES}
    x9 = np.zeros(9)
    q, u_all = np.zeros((3, r.shape[1])), np.zeros((3, r.shape[1]))
    for k in range(r.shape[1]):
        q[:, k] = x9[0:3]
        u = ctl.step(k * DT, x9, Reference(r[:, k], rd[:, k], rdd[:, k]), DT)
        u_all[:, k] = u
        for j, a in enumerate(AXES):
            xj = np.array([x9[j], x9[3 + j], x9[6 + j]])
            xj = sysd[a].A @ xj + sysd[a].B[:, 0] * u[j]
            x9[j], x9[3 + j], x9[6 + j] = xj
    return q, u_all


@pytest.mark.parametrize("method", ["pole-placement", "lqr", "pole-placement digital"])
def test_state_feedback_equals_python_control_closed_loop(thesis, method):
    # u = -K x + G w with w = (r, r', r''): the reference through k1, k2 and the feed-forward
    # (derived above from the linear model); closed on python-control's ZOH discretisation.
    if method == "lqr":
        designs = design_lqr(thesis)
    else:
        designs = design_pole_placement(thesis, dt_s=DT if "digital" in method else None)
    ctl = StateFeedback(designs, feedforward=AxisFeedforward(thesis))
    r, rd, rdd = _reference_signal(T)
    q, _ = _step_linear(ctl, thesis, r, rd, rdd)
    for j, axis in enumerate(AXES):
        sysd = ct.c2d(axis_models(thesis)[axis], DT, method="zoh")
        k = designs[axis].K.reshape(1, 3)
        c1, c2, g1, g2 = _ff_row(axis_models(thesis)[axis])
        g = np.array([[k[0, 0], k[0, 1] + k[0, 2] * c1 + g1, k[0, 2] * c2 + g2]])
        cl = ct.ss(sysd.A - sysd.B @ k, sysd.B @ g, [[1.0, 0.0, 0.0]], 0, DT)
        y = ct.forced_response(cl, T, np.vstack([r[j], rd[j], rdd[j]])).outputs[0]
        np.testing.assert_allclose(q[j], y, atol=1e-9, err_msg=axis)
        # Once the start's transient has died out, the feed-forward follows the reference
        # closely (the neglected L di/dt is small).
        assert np.abs(q[j, -200:] - r[j, -200:]).max() < 0.01 * np.abs(r[j]).max()


def test_feedforward_tracks_a_ramp_without_error(thesis):
    # Closed form: for r'' = 0 the feed-forward is the exact steady inverse, so the ramp
    # error decays to zero; without it the type-1 loop keeps a constant lag.
    designs = design_pole_placement(thesis)
    t = np.arange(8000) * DT
    r = np.tile(0.4 * t, (3, 1))
    rd, rdd = np.full_like(r, 0.4), np.zeros_like(r)
    with_ff, _ = _step_linear(StateFeedback(designs, feedforward=AxisFeedforward(thesis)),
                              thesis, r, rd, rdd)
    without, _ = _step_linear(StateFeedback(designs), thesis, r, rd, rdd)
    assert np.abs(with_ff[:, -1] - r[:, -1]).max() < 1e-6
    assert np.abs(without[:, -1] - r[:, -1]).min() > 1e-4


def test_lqi_equals_python_control_closed_loop_while_unsaturated(thesis):
    designs = design_lqi(thesis, dt_s=DT)
    limit = Plant.from_machine(thesis).motors.command_limit
    ctl = IntegralStateFeedback(designs, voltage_limit=limit,
                                feedforward=AxisFeedforward(thesis))
    r, rd, rdd = _reference_signal(T)
    q, u = _step_linear(ctl, thesis, r, rd, rdd)
    assert np.all(np.abs(u) < limit[:, None])  # linear: the anti-windup never acts
    for j, axis in enumerate(AXES):
        s = axis_models(thesis)[axis]
        sysd = ct.c2d(s, DT, method="zoh")
        k = designs[axis].K.reshape(1, 4)
        c1, c2, g1, g2 = _ff_row(s)
        g = np.array([[k[0, 0], k[0, 1] + k[0, 2] * c1 + g1, k[0, 2] * c2 + g2]])
        # States (angle, rate, current, z), z[k+1] = z[k] + dt (q[k] - r[k]).
        a = np.zeros((4, 4))
        a[:3, :3] = sysd.A - sysd.B @ k[:, :3]
        a[:3, 3:] = -sysd.B * k[0, 3]
        a[3, 0], a[3, 3] = DT, 1.0
        b = np.zeros((4, 3))
        b[:3] = sysd.B @ g
        b[3, 0] = -DT
        cl = ct.ss(a, b, [[1.0, 0.0, 0.0, 0.0]], 0, DT)
        y = ct.forced_response(cl, T, np.vstack([r[j], rd[j], rdd[j]])).outputs[0]
        np.testing.assert_allclose(q[j], y, atol=1e-9, err_msg=axis)


def test_lqi_back_calculation_follows_its_closed_form():
    # Held at a large error the command saturates; then z' = e + (u - u_sat) / (k4 T_t) with
    # u = c - k4 z is linear: z -> z* = T_t e + (c - u_sat) / k4 geometrically, factor
    # (1 - dt / T_t), and the unsaturated command settles k4 T_t |e| beyond the limit.
    m = load_machine("as-built")  # its drives saturate at 560 V
    designs = design_lqi(m)
    limit = Plant.from_machine(m).motors.command_limit
    tt = 0.05
    ctl = IntegralStateFeedback(designs, voltage_limit=limit, tracking_time_s=tt)
    k = ctl.K
    x = np.zeros(9)
    r = np.array([2.0, -1.5, 3.0])
    e = x[0:3] - r
    c = -k[:, 0] * e                         # the command without the integral
    u_sat = np.clip(c, -limit, limit)
    assert np.all(np.abs(c) > limit)
    z_star = tt * e + (c - u_sat) / k[:, 3]
    for n in range(1, 400):
        u = ctl.step(0.0, x, Reference(r), DT)
        np.testing.assert_array_equal(u, u_sat)
        z = ctl.state[_Z]
        np.testing.assert_allclose(z, z_star * (1 - (1 - DT / tt) ** n), rtol=1e-9, atol=1e-12)
        assert np.all(np.abs(c - k[:, 3] * z) > limit)  # still saturated: the form holds
    np.testing.assert_allclose(c - k[:, 3] * z, u_sat - k[:, 3] * tt * e, rtol=1e-3)
    ctl.reset()
    assert np.all(ctl.state == 0.0)


def test_computed_torque_is_the_first_principles_inverse_dynamics():
    # The command from Newton-Euler (model/dynamics.py) and the motor equations written here:
    # a = r'' + kd (r' - q') + kp (r - q) + ki z, tau = (M + n^2 J_r) a + h + G + D q',
    # i_d = clip(tau / (n Kt)), V = clip(R i_d + Ke n q' + L (di_d/dt + kc (i_d - i))).
    from dataclasses import replace

    m = load_machine("model-1")
    m = replace(m, payload=replace(m.payload, mass=80.0, inertia=(10.0, 6.0, 7.0),
                                   offset=(0.05, -0.1, 0.2)))
    plant = Plant.from_machine(m)
    rig, mot = plant.rigid, plant.motors
    ctl, _ = make_controller("computed-torque", m, dt_s=DT)
    rng = np.random.default_rng(11)
    clipped = 0
    for _ in range(60):
        ctl.reset()
        x = rng.normal(0, [1, 1, 1, 0.5, 0.5, 0.5, 5, 5, 5])
        ref = Reference(rng.normal(0, 1, 3), rng.normal(0, 0.5, 3), rng.normal(0, 2, 3))
        q, qd, i = x[0:3], x[3:6], x[6:9]
        z, i_prev = np.zeros(3), None
        for _step in range(2):  # the second step: the integral and di_d/dt enter
            a = ref.qdd + ctl.kd * (ref.qd - qd) + ctl.kp * (ref.q - q) + ctl.ki * z
            mm = mass_matrix(rig, q) + np.diag(mot.reflected_inertia)
            tau = mm @ a + bias_torques(rig, q, qd) + gravity_torques(rig, q) + rig.damping * qd
            i_d = np.clip(tau / (mot.gear_ratio * mot.torque_constant), -mot.current_limit,
                          mot.current_limit)
            di_d = np.zeros(3) if i_prev is None else (i_d - i_prev) / DT
            v = (mot.resistance * i_d + mot.back_emf_constant * mot.gear_ratio * qd
                 + mot.inductance * (di_d + ctl.kc * (i_d - i)))
            v_sat = np.clip(v, -mot.voltage_limit, mot.voltage_limit)
            got = ctl.step(0.0, x, ref, DT)
            np.testing.assert_allclose(got, v_sat, rtol=1e-9, atol=1e-9)
            free = (v == v_sat) & (np.abs(i_d) < mot.current_limit)
            clipped += int((~free).sum())
            z = z + DT * np.where(free, ref.q - q, 0.0)
            np.testing.assert_allclose(ctl.state[_Z], z, rtol=1e-9, atol=1e-15)
            i_prev = i_d
    assert 0 < clipped < 360  # both branches of the conditional integration were seen


def test_reference_model_is_the_transfer_function_sampled(thesis):
    # p^3 / (s + p)^3 and its first two derivatives, python-control's ZOH discretisation.
    p = 4.0
    model = ReferenceModel([-p, -p, -p], DT)
    model.reset(np.zeros(3))
    target = np.array([1.0, -0.5, 2.0])
    refs = [model.step(target) for _ in range(2000)]
    out = np.array([[ref.q, ref.qd, ref.qdd] for ref in refs])  # (N, 3 quantities, 3 axes)
    den = np.poly([-p, -p, -p])
    t = np.arange(2000) * DT
    for n, num in enumerate(([p**3], [p**3, 0.0], [p**3, 0.0, 0.0])):
        sysd = ct.c2d(ct.tf2ss(ct.tf(num, den)), DT, method="zoh")
        y = ct.forced_response(sysd, t, np.ones_like(t)).outputs
        np.testing.assert_allclose(out[:, n, :], np.outer(y, target), atol=1e-10)


def test_shaped_reference_is_the_shaper_then_the_smoothing_filter():
    limits = AxisLimits(rate_rad_s=[1.0, 1.5, 2.0], accel_rad_s2=[4.0, 6.0, 9.0])
    p = 6.0
    pre = ShapedReference(limits, DT, ReferenceModel([-p] * 3, DT))
    shaper = ReferenceShaper(limits)
    pre.reset(np.zeros(3))
    target = np.array([1.2, -0.8, 2.5])
    n = 3000
    got = np.array([pre.step(target).q for _ in range(n)])
    shaped = np.array([shaper.step(target, DT)[0] for _ in range(n)])
    sysd = ct.c2d(ct.tf2ss(ct.tf([p**3], np.poly([-p] * 3))), DT, method="zoh")
    t = np.arange(n) * DT
    for j in range(3):
        y = ct.forced_response(sysd, t, shaped[:, j]).outputs
        np.testing.assert_allclose(got[:, j], y, atol=1e-10)
    # The shaper alone gives the reference at the period's start and the step's acceleration.
    alone = ShapedReference(limits, DT)
    alone.reset(np.zeros(3))
    sh = ReferenceShaper(limits)
    for _ in range(50):
        ref = alone.step(target)
        np.testing.assert_array_equal(ref.q, sh.q)
        sh.step(target, DT)
        np.testing.assert_array_equal(ref.qdd, sh.qdd)


def test_controller_blocks_refuse_bad_settings(thesis):
    from spheresim.errors import InputError

    designs = design_lqi(thesis)
    with pytest.raises(InputError, match="tracking_time_s = 0"):
        IntegralStateFeedback(designs, voltage_limit=np.ones(3), tracking_time_s=0)
    with pytest.raises(InputError, match="poles"):
        ReferenceModel([-1.0, 2.0, -3.0], DT)
    with pytest.raises(InputError, match="smoothing filter discretised for 0.002 s"):
        ShapedReference(AxisLimits.from_machine(thesis), DT, ReferenceModel([-4.0] * 3, 2e-3))
