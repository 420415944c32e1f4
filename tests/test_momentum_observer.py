"""The momentum observer (runtime/momentum_observer.py) against closed forms: a torque the
model is not told of appears in the residual as a first-order response at the observer's
bandwidth; told the whole truth over the envelope, the residual stays near zero; a gap or a
bad sample never makes a residual."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spheresim.errors import InputError
from spheresim.model.kernel import FastPlant
from spheresim.model.machine import load_machine
from spheresim.runtime import SupervisorConfig
from spheresim.runtime.momentum_observer import MomentumObserver

H = 2e-3  # the loop's period (s)
SUB = 8   # RK4 steps of the machine per period


@pytest.fixture(scope="module", params=["as-built", "as-built-bldc"])
def machine(request):
    return load_machine(request.param)


def commands(machine, t, amplitude, phase):
    """Smooth commands of the machine's kind: currents (A) of a servo, voltages (V) of a DC
    motor, ``amplitude`` of their limits."""
    kind = machine.spheres[0].actuator.type
    limit = machine.motor_array("current_limit" if kind == "bldc-servo" else "voltage_limit")
    return amplitude * limit * np.sin(np.array([1.3, 2.1, 3.7]) * t + phase)


def fly(machine, x0, seconds, *, amplitude=0.3, phase=(0.0, 1.0, 2.0), untold=None,
        untold_from_s=math.inf, bandwidth=20.0):
    """The machine integrated under smooth commands, its feedback each period into an
    observer; ``untold`` (3,) A of current are left out of the currents it is told from
    ``untold_from_s`` on. Returns times and residuals (N·m)."""
    plant = FastPlant.from_machine(machine)
    obs = MomentumObserver(machine, bandwidth_rad_s=bandwidth)
    x = np.array(x0, dtype=float)
    ts, rs = [], []
    for k in range(int(round(seconds / H)) + 1):
        t = k * H
        told = x[6:9] - (untold if untold is not None and t >= untold_from_s else 0.0)
        obs.update(t, x[0:3], x[3:6], told)
        ts.append(t)
        rs.append(obs.residual_nm.copy())
        x = plant.step(x, commands(machine, t, amplitude, np.asarray(phase)), H / SUB, SUB)
    return np.array(ts), np.array(rs)


def test_an_untold_torque_appears_as_a_first_order_response(machine):
    # Leaving 10 % of the middle motor's current limit out of what the observer is told is a
    # torque n Kt di on the middle ring that the model does not know. The same flight told the
    # whole truth is the baseline (the observer's own discretisation, the test below); the
    # difference must follow r(t) = tau (1 - exp(-K (t - t0))), the observer's closed-form
    # response, on the middle ring only.
    di = np.array([0.0, 0.1 * machine.motor_array("current_limit")[1], 0.0])
    tau = machine.gear_ratios[1] * machine.motor_array("torque_constant")[1] * di[1]
    x0 = np.r_[0.3, -0.4, 1.0, 0.5, -0.3, 1.0, 0.0, 0.0, 0.0]
    t, r = fly(machine, x0, 2.0, untold=di, untold_from_s=1.0)
    _, truth = fly(machine, x0, 2.0)
    response = r - truth
    expected = np.where(t >= 1.0, tau * (1.0 - np.exp(-20.0 * (t - 1.0))), 0.0)
    assert np.abs(response[:, 1] - expected).max() < 0.03 * tau  # (a half-period lag)
    assert np.abs(response[:, [0, 2]]).max() < 1e-6 * tau


@settings(max_examples=25, deadline=None)
@given(q0=st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
       qd0=st.tuples(*[st.floats(-1.5, 1.5)] * 3),
       amplitude=st.floats(0.05, 0.6),
       phase=st.tuples(*[st.floats(0.0, 2 * math.pi)] * 3),
       kind=st.sampled_from(["as-built", "as-built-bldc"]))
def test_told_the_truth_the_residual_stays_far_below_the_threshold(q0, qd0, amplitude, phase,
                                                                     kind):
    # Anywhere in the rings' orientations (through gimbal lock), at rates up to the pilot's
    # limits (3 rad/s) and under torques up to most of the motors' limits: the model is the
    # machine, so what remains is the observer's discretisation (measured: at most 3.3 % of a
    # ring's torque limit at 500 Hz), a fifth of the default e-stop threshold (25 %) at most.
    machine = load_machine(kind)
    _, r = fly(machine, np.r_[q0, qd0, 0.0, 0.0, 0.0], 1.0, amplitude=amplitude, phase=phase)
    assert (np.abs(r) < 0.05 * machine.ring_torque_limit).all()


def test_the_residual_of_the_truth_shrinks_with_the_period(machine, monkeypatch):
    # Consistency of the discretisation with the model: a wrong term of the momentum's
    # change (a sign, a missing M' q') would leave a residual that no shorter period removes.
    import test_momentum_observer as me

    worst = {}
    for h in (2e-3, 2.5e-4):
        monkeypatch.setattr(me, "H", h)
        _, r = fly(machine, np.r_[0.3, -1.2, 0.4, 1.5, -0.5, 1.0, 0.0, 0.0, 0.0], 1.0,
                   amplitude=0.4)
        worst[h] = np.abs(r[int(0.05 / h):]).max()  # (after the first sample's start)
    assert worst[2.5e-4] < worst[2e-3] / 4


def test_the_residual_is_stable_at_the_lowest_loop_rate_and_the_highest_bandwidth():
    # 10 Hz (the loop's lowest rate) with the observer at 50 rad/s: K dt = 5, where a plain
    # Euler step of the residual's lag diverges (|1 - K dt| > 1); the exact step does not.
    machine = load_machine("as-built-bldc")
    plant = FastPlant.from_machine(machine)
    h = 0.1
    obs = MomentumObserver(machine, bandwidth_rad_s=50.0, max_gap_s=10 * h)
    x = np.r_[0.3, -0.4, 1.0, 0.5, -0.3, 1.0, 0.0, 0.0, 0.0]
    worst = 0.0
    for k in range(50):
        t = k * h
        obs.update(t, x[0:3], x[3:6], x[6:9])
        worst = max(worst, float((np.abs(obs.residual_nm) / machine.ring_torque_limit).max()))
        x = plant.step(x, commands(machine, t, 0.1, np.zeros(3)), h / 40, 40)
    assert worst < 0.05


def test_a_gap_or_a_bad_sample_starts_anew_and_never_trips():
    machine = load_machine("as-built-bldc")
    obs = MomentumObserver(machine, max_gap_s=0.01)
    q, qd, i = np.zeros(3), np.zeros(3), np.zeros(3)
    assert obs.update(0.0, q, qd, i) == 0
    # 0.1 s later the ring turns at 1 rad/s, no torque: over a gap that is no unexplained
    # momentum but a new start
    assert obs.update(0.1, q, np.array([0.0, 0.0, 1.0]), i) == 0
    assert (obs.residual_nm == 0.0).all()
    # the same jump without a gap is the momentum of a ring hit by something
    assert obs.update(0.102, q, np.array([0.0, 0.0, 3.0]), i) == 3
    before = obs.state.copy()
    assert obs.update(0.104, q, np.array([np.nan, 0.0, 1.0]), i) == 0  # left out
    assert (obs.state == before).all()
    assert "inner ring does not move as the machine file says" in obs.reason(3)


def test_the_threshold_is_a_fraction_of_the_torque_limits():
    machine = load_machine("as-built")
    obs = MomentumObserver(machine, max_residual_fraction=0.25)
    np.testing.assert_allclose(obs.limit_nm, 0.25 * np.asarray(machine.ring_torque_limit))
    with pytest.raises(InputError, match="max_model_residual_fraction = 1.5; expected a "
                                         r"fraction in \(0, 1\]"):
        SupervisorConfig(max_model_residual_fraction=1.5)
    with pytest.raises(InputError, match="model_bandwidth_rad_s = 500.0; expected at most 100"):
        SupervisorConfig(model_bandwidth_rad_s=500.0)
