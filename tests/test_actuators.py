"""Actuators as blocks: the current-controlled BLDC servo drive against closed-form responses,
energy balance and its limits, and every controller flying a machine built from it."""

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spheresim.model.actuators import ACTUATOR, MotorSet
from spheresim.model.kernel import FastPlant, derivatives
from spheresim.model.linear import axis_state_space, linearize
from spheresim.model.machine import AXES, load_machine
from spheresim.model.plant import Plant


@pytest.fixture(scope="module")
def bldc():
    return load_machine("as-built-bldc")


@pytest.fixture(scope="module")
def undamped(tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "bldc-undamped.toml"
    path.write_text('preset = "as-built-bldc"\n[outer]\ndamping = 0.0\n')
    return load_machine(path)


def test_preset_has_a_servo_on_every_axis_and_as_built_keeps_dc_motors(bldc):
    assert [s.actuator.type for s in bldc.spheres] == ["bldc-servo"] * 3
    assert bldc.outer.actuator.speed_limit == pytest.approx(900 * 2 * math.pi / 60)
    assert bldc.outer.actuator.current_time_constant == pytest.approx(0.25e-3)
    assert [s.actuator.type for s in load_machine("as-built").spheres] == ["dc-motor"] * 3


def test_single_axis_step_is_first_order_current_lag_on_a_rigid_ring(undamped):
    # Uncoupled ring at home, no damping, a constant current demand I0 well inside every limit:
    # i = I0 (1 - e^(-t/tau)), J qdd = n Kt i, so (closed form, c = n Kt I0 / J)
    # qd = c (t - tau (1 - e^(-t/tau))),  q = c (t^2/2 - tau t + tau^2 (1 - e^(-t/tau))).
    plant = FastPlant.from_machine(undamped, coupled=False)
    act = undamped.outer.actuator
    tau = act.current_time_constant
    i0 = 10.0
    n, kt = undamped.outer.gear_ratio, undamped.outer.motor.torque_constant
    jeq = plant.home_inertia[0]
    c = n * kt * i0 / jeq
    x = np.zeros(9)
    h = 1e-5
    for k in range(1, 21):  # 0.2 s in steps of 10 ms
        x = plant.step(x, np.array([i0, 0.0, 0.0]), h, 1000)
        t = 0.01 * k
        e = math.exp(-t / tau)
        assert x[6] == pytest.approx(i0 * (1 - e), rel=1e-9, abs=1e-9)
        assert x[3] == pytest.approx(c * (t - tau * (1 - e)), rel=1e-9)
        assert x[0] == pytest.approx(c * (t * t / 2 - tau * t + tau * tau * (1 - e)), rel=1e-9)
    # The other rings stayed at rest, and the response stayed inside the limits tested.
    assert np.all(x[[1, 2, 4, 5, 7, 8]] == 0.0)
    assert n * x[3] < act.speed_limit


def test_python_plant_and_compiled_plant_agree_on_a_servo_machine(bldc):
    plant = Plant.from_machine(bldc)
    fast = FastPlant.from_plant(plant)
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3),
                            rng.uniform(-40, 40, 3)])
        u = rng.uniform(-60, 60, 3)
        np.testing.assert_allclose(derivatives(x, u, fast.params), plant.derivatives(x, u),
                                   rtol=1e-12, atol=1e-9)


def test_power_balance_with_servo_drives(bldc):
    # Mechanical energy (rings, payload, rotors) changes by the motor torque's power minus the
    # damping: d/dt E = sum n Kt i qd - d qd^2 (the drive's winding is not modelled).
    plant = Plant.from_machine(bldc)
    m = plant.motors
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-1, 1, 3), rng.uniform(-30, 30, 3)])
        u = rng.uniform(-40, 40, 3)
        xd = plant.derivatives(x, u)
        h = 1e-6
        de = (plant.energy(x + h * xd) - plant.energy(x - h * xd)) / (2 * h)
        i, qd = x[6:], x[3:6]
        power = (m.gear_ratio * m.torque_constant * i) @ qd - plant.rigid.damping @ qd**2
        assert de == pytest.approx(power, rel=1e-6, abs=1e-6)


def test_linear_axis_model_is_the_linearised_plant(bldc):
    # The per-axis design model (actuator rows) against central differences of the full
    # nonlinear plant at home: the current row of each axis is the servo's lag.
    lin = linearize(Plant.from_machine(bldc))
    for j, axis in enumerate(AXES):
        sys = axis_state_space(bldc, axis)
        idx = [j, 3 + j, 6 + j]
        np.testing.assert_allclose(sys.A, lin.A[np.ix_(idx, idx)], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(sys.B[:, 0], lin.B[idx, j], rtol=1e-6, atol=1e-6)
        tau = bldc.sphere(axis).actuator.current_time_constant
        assert sys.A[2, 2] == pytest.approx(-1 / tau) and sys.B[2, 0] == pytest.approx(1 / tau)


@functools.cache
def _servo_motors():
    return MotorSet.from_machine(load_machine("as-built-bldc"))


_state = st.tuples(
    st.floats(-1.0, 1.0),         # current as a fraction of the limit
    st.floats(-6.0, 6.0),         # ring rate, rad/s (beyond every speed limit of the preset)
    st.floats(-1e4, 1e4),         # command, A (far beyond the limit)
)


@settings(max_examples=300, deadline=None)
@given(axis=st.integers(0, 2), s=_state)
def test_servo_drive_limits_hold_everywhere(axis, s):
    m = _servo_motors()
    frac, qd, u = s
    il, r, v = m.current_limit[axis], m.resistance[axis], m.voltage_limit[axis]
    n, ke = m.gear_ratio[axis], m.back_emf_constant[axis]
    tau = m.current_time_constant[axis]
    i = frac * il
    ii, qq, uu = np.zeros(3), np.zeros(3), np.zeros(3)
    ii[axis], qq[axis], uu[axis] = i, qd, u
    di = m.current_rate(ii, uu, qq)[axis]
    demand = i + tau * di   # the current the drive's loop is heading for
    # Within the limit, so over any step up to tau the current stays within it too (a convex
    # combination of the present current and the demand).
    assert abs(demand) <= il * (1 + 1e-12)
    w = n * qd
    if w >= m.speed_limit[axis]:
        assert demand <= 1e-9       # no current that drives further beyond the speed limit
    if w <= -m.speed_limit[axis]:
        assert demand >= -1e-9
    if abs(ke * w) <= v + r * il:   # where the bus can hold some current of the range
        assert abs(r * demand + ke * w) <= v * (1 + 1e-12)
    if abs(ke * w) <= v - r * il and abs(w) < m.speed_limit[axis]:
        # The bus holds every current of the range and the speed is within the limit.
        assert demand == pytest.approx(float(np.clip(u, -il, il)), abs=1e-9)


def test_servo_row_is_validated_by_its_layout():
    from spheresim.errors import InputError

    good = {"kind": 1, "resistance": 0.8, "inductance": 1e-3, "torque_constant": 5.0,
            "back_emf_constant": 5.0, "gear_ratio": 50.0, "reflected_inertia": 1.0,
            "voltage_limit": 560.0, "current_limit": 40.0, "current_time_constant": 2e-4,
            "speed_limit": math.inf}
    row = ACTUATOR.pack(**good)
    assert ACTUATOR.unpack(row)["speed_limit"] == math.inf
    with pytest.raises(InputError, match=r"actuator.current_limit = -1.0; expected a finite "
                                         r"number > 0"):
        ACTUATOR.pack(**{**good, "current_limit": -1.0})


@pytest.mark.parametrize("controller", ["pole-placement", "lqr", "lqi", "computed-torque"])
def test_every_controller_flies_a_servo_machine(bldc, controller):
    from spheresim.pipeline.fly import fly
    from spheresim.sources import JSBSimSource, collect

    # The knife-edge's first 2 s: the inner (roll) ring turns 65 deg at up to 1.6 rad/s.
    trace = collect(JSBSimSource("knife-edge", duration_s=2.0))
    res = fly(trace, bldc, controller=controller, cueing="attitude")
    s = res.summary()
    limit = MotorSet.from_machine(bldc).current_limit
    for j, axis in enumerate(AXES):
        assert s[axis]["rms_tracking_error_deg"] < 0.5, axis
        assert s[axis]["max_tracking_error_deg"] < 2.0, axis
        assert s[axis]["peak_torque_Nm"] <= s[axis]["torque_limit_Nm"], axis
        # Commands are current demands within the drive's range; currents within the limit.
        assert np.all(np.abs(res.v[:, j]) <= limit[j] + 1e-12)
        assert np.all(np.abs(res.x[:, 6 + j]) <= limit[j] * (1 + 1e-9))
    assert np.ptp(res.x[:, 2]) > 1.0 and np.abs(res.x[:, 5]).max() > 1.0  # it really rolled


def test_runtime_limiter_clips_a_servo_current_demand_and_only_slows_a_ring_beyond_its_rate(bldc):
    # A servo's command is a current demand (A), which its current loop follows without
    # overshoot: the limiter clips it to the target current, and beyond the rate limit lets
    # only a demand through that slows the ring. Hand numbers from the machine file.
    from spheresim.runtime.limits import CommandLimiter, SafetyLimits

    lim = SafetyLimits.from_machine(bldc)
    assert lim.servo.tolist() == [True, True, True]
    i_max = 0.95 * min(39.73, 203.0 / 5.11)  # current margin x min(current limit, peak / Kt)
    cl = CommandLimiter(lim, 1e-3)
    zero = np.zeros(3)
    out = cl.limit([100.0, -100.0, 10.0], zero, zero, zero)
    np.testing.assert_allclose(out, [i_max, -i_max, 10.0])
    assert cl.counts["current"] == 2
    fast = lim.rate_rad_s * 1.05
    out = cl.limit([10.0, -10.0, -10.0], zero, [fast[0], -fast[1], fast[2]], zero)
    np.testing.assert_allclose(out, [0.0, 0.0, -10.0])  # pushing on is cut; braking passes
    assert cl.counts["rate"] == 2
    out = cl.limit([np.nan, np.inf, 1.0], zero, zero, zero)
    np.testing.assert_allclose(out, [0.0, 0.0, 1.0])
    dc = SafetyLimits.from_machine(load_machine("as-built"))
    assert dc.servo.tolist() == [False, False, False]


def test_sim_drive_brakes_a_turning_servo_machine_to_rest_within_the_current_limit(bldc):
    # Zero current would let a servo's ring coast: the drive's braking loop stops it within
    # the limiter's current, and holds it.
    from spheresim.runtime.drives import SimDrive

    d = SimDrive(bldc, qd0=[1.5, -1.5, 1.5])
    d.tick(0.0)
    d.brake()
    i_peak = 0.0
    for k in range(1, 1001):
        d.tick(k * 1e-3)
        i_peak = max(i_peak, float(np.abs(d.read().currents).max()))
    fb = d.read()
    assert np.abs(fb.rates).max() < 1e-6
    assert i_peak <= 0.95 * 39.73 * (1 + 1e-9)
    assert i_peak > 0.9 * 39.73 * 0.95  # it braked hard, not by friction


def test_real_time_loop_flies_a_servo_machine_on_the_sim_drive_and_parks(bldc):
    from test_runtime_io import trace

    from spheresim.runtime import FakeClock, PacedTraceSource, RealTimeLoop, SupervisorConfig

    cfg = SupervisorConfig(soft_start_s=0.3, home_rate_fraction=1.0, home_accel_fraction=0.5)
    loop = RealTimeLoop(PacedTraceSource(trace(2.0)), bldc, rate_hz=500.0, clock=FakeClock(2e-3),
                        cueing="attitude", supervisor_config=cfg, keyboard=False, record=True)
    rep = loop.run(2.0)
    assert rep.final_state == "parked", rep.to_json()
    h = loop.history()
    engaged = h["mode"] == "live"
    assert engaged.sum() > 300
    assert np.ptp(h["phi_rad"][engaged]) > 0.3  # it flew the trace's roll (0.13-0.49 rad)
    for ring in ("theta", "psi", "phi"):  # and tracked its reference on current commands
        assert np.abs(h[f"{ring}_rad"] - h[f"{ring}_ref_rad"])[engaged].max() < 0.01
    for axis in ("outer", "middle", "inner"):
        assert np.abs(h[f"i_{axis}_A"]).max() <= 39.73


def test_compiled_controllers_fly_a_servo_machine_as_the_python_blocks(bldc):
    # The servo's laws reached through fly's compiled loop and through the plain pipeline
    # (controller blocks stepped from Python, MotorSet and the numpy reference plant).
    from test_fly import _readable_flight  # the pipeline written plainly (a test oracle)

    from spheresim.pipeline.fly import fly
    from spheresim.sources import JSBSimSource, collect

    trace = collect(JSBSimSource("knife-edge", duration_s=0.5))  # (the readable path is slow)
    for controller in ("computed-torque", "lqi"):
        fast = fly(trace, bldc, controller=controller, cueing="attitude")
        xs, vs = _readable_flight(trace, bldc, controller)
        np.testing.assert_allclose(fast.x, xs, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(fast.v[:-1], vs[:-1], rtol=1e-8, atol=1e-8)
