"""The batch engine's loops against the single-run loop (the same compiled laws on the same
rows, called from Python): the same trajectories to 1e-9."""

from dataclasses import replace

import numpy as np
import pytest

from spheresim.control.base import Reference
from spheresim.control.design import PoleSpec
from spheresim.control.factory import make_controller
from spheresim.control.reference import StepScenario
from spheresim.errors import InputError
from spheresim.model.kernel import LANES, FastPlant
from spheresim.model.machine import load_machine
from spheresim.pipeline.batch import (
    BatchScenario,
    CompiledLoop,
    ManeuverScenario,
    build_controller,
    simulate_batch,
    simulate_maneuver_batch,
)
from spheresim.pipeline.simulate import simulate_closed_loop

SCENARIO = StepScenario(step_times_s=(0.6, 0.3, 0.1), amplitude_rad=(0.8, -0.5, 1.0),
                        duration_s=1.5)


def _offset_payload(m):
    return replace(m, payload=replace(m.payload, mass=80.0, inertia=(10.0, 6.0, 7.0),
                                      offset=(0.05, -0.1, 0.2)))


@pytest.fixture(scope="module")
def machines(tmp_path_factory):
    mixed = tmp_path_factory.mktemp("m") / "mixed.toml"
    # Servo drives on the outer and inner rings, the DC motor on the middle ring.
    mixed.write_text('preset = "as-built-bldc"\n[middle.actuator]\ntype = "dc-motor"\n')
    return {"thesis": load_machine("thesis"), "as-built": load_machine("as-built"),
            "model-1 offset payload": _offset_payload(load_machine("model-1")),
            "as-built-bldc": load_machine("as-built-bldc"), "mixed": load_machine(mixed)}


def _cases(machines):
    """Every controller type on several machines, gains, initial states, coupled or not."""
    th, ab, m1 = machines["thesis"], machines["as-built"], machines["model-1 offset payload"]
    x0 = (0.1, -0.2, 0.3, 0.2, 0.0, -0.1, 1.0, 0.0, -2.0)
    return [
        BatchScenario(th, "pole-placement", scenario=SCENARIO, label="thesis pp"),
        BatchScenario(th, "pole-placement", gains={"spec": PoleSpec(10.0, 0.6, 4.0)},
                      scenario=SCENARIO, x0=x0, label="thesis pp fast"),
        BatchScenario(th, "lqr", gains={"q_diag": (3000.0, 2.0, 1.0), "r": 0.02},
                      scenario=SCENARIO, coupled=False, label="thesis lqr uncoupled"),
        BatchScenario(ab, "pole-placement", gains={"digital": True}, scenario=SCENARIO,
                      label="as-built pp digital"),
        BatchScenario(ab, "lqr", gains={"digital": True}, scenario=SCENARIO, x0=x0,
                      label="as-built lqr digital"),
        BatchScenario(ab, "lqi", gains={"digital": True}, scenario=SCENARIO,
                      label="as-built lqi"),
        BatchScenario(th, "lqi", gains={"lqi_q_integral": 5000.0}, scenario=SCENARIO, x0=x0,
                      label="thesis lqi"),
        BatchScenario(ab, "computed-torque", scenario=SCENARIO, label="as-built ct"),
        BatchScenario(m1, "computed-torque", gains={"model": m1.with_inertia_scale(1.2)},
                      scenario=SCENARIO, x0=x0, label="model-1 ct model +20%"),
        BatchScenario(m1, "lqi", gains={"digital": True}, scenario=SCENARIO,
                      label="model-1 lqi"),
        # Servo drives (current commands, RK4 sub-steps for their current lag).
        BatchScenario(machines["as-built-bldc"], "pole-placement", gains={"digital": True},
                      scenario=SCENARIO, x0=x0, label="bldc pp digital"),
        BatchScenario(machines["as-built-bldc"], "lqi", gains={"digital": True},
                      scenario=SCENARIO, label="bldc lqi"),
        BatchScenario(machines["as-built-bldc"], "computed-torque", scenario=SCENARIO, x0=x0,
                      label="bldc ct"),
        BatchScenario(machines["mixed"], "lqr", gains={"digital": True}, scenario=SCENARIO,
                      label="mixed lqr digital"),
        BatchScenario(machines["mixed"], "computed-torque", scenario=SCENARIO,
                      label="mixed ct"),
    ]


def _single(s: BatchScenario, dt_s=1e-3):
    """The readable single run of a scenario: FastPlant, the Python controller of
    make_controller, simulate_closed_loop."""
    kw = dict(s.gains)
    ctl, pre = make_controller(s.controller, s.machine, dt_s=dt_s, **kw)
    plant = FastPlant.from_machine(s.machine, coupled=s.coupled)
    x0 = None if s.x0 is None else np.array(s.x0)
    return simulate_closed_loop(plant, ctl, s.scenario.target, duration_s=s.scenario.duration_s,
                                dt_s=dt_s, x0=x0, prefilter=pre)


@pytest.fixture(scope="module")
def batch_and_singles(machines):
    cases = _cases(machines)
    res = simulate_batch(cases)
    return cases, res, [_single(s) for s in cases]


def test_batch_equals_single_runs_for_every_controller(batch_and_singles):
    cases, res, singles = batch_and_singles
    assert {s.controller for s in cases} == {"pole-placement", "lqr", "lqi", "computed-torque"}
    for b, (s, ref) in enumerate(zip(cases, singles, strict=True)):
        run = res.run(b)
        assert np.abs(ref.x).max() > 0.1, s.label  # the rings really moved
        for name in ("x", "v", "q_ref", "qd_ref", "qdd_ref", "target", "shaft_torque",
                     "ring_torque"):
            np.testing.assert_allclose(getattr(run, name), getattr(ref, name), rtol=1e-9,
                                       atol=1e-9, err_msg=f"{s.label}: {name}")


def test_lane_blocks_of_dc_machines_equal_single_runs(batch_and_singles):
    # The DC-motor cases (all controllers, coupled or not, offset payload) twice over: more than
    # one lane block, the last one partial, each block's plant stepped vectorised (the mixed
    # batch above has servo drives in its block and is stepped lane by lane).
    cases, _, singles = batch_and_singles
    dc = [i for i, s in enumerate(cases) if "bldc" not in s.label and "mixed" not in s.label]
    order = dc * (LANES // len(dc) + 2)
    assert len(order) > LANES and len(order) % LANES != 0
    res = simulate_batch([cases[i] for i in order])
    alone = simulate_batch([cases[dc[0]]])  # a batch of one: the scalar loop
    np.testing.assert_array_equal(res.x[0], alone.x[0])  # bit for bit, as a Dask sweep needs
    for k, i in enumerate(order):
        run, ref = res.run(k), singles[i]
        for name in ("x", "v", "q_ref", "qd_ref"):
            np.testing.assert_allclose(getattr(run, name), getattr(ref, name), rtol=1e-9,
                                       atol=1e-9, err_msg=f"{cases[i].label}: {name}")


def test_metrics_summarise_the_trajectories(batch_and_singles):
    cases, res, singles = batch_and_singles
    for b, ref in enumerate(singles):
        np.testing.assert_allclose(res.peak_shaft_torque_Nm[b],
                                   np.abs(ref.shaft_torque).max(axis=0), rtol=1e-9)
        err = ref.q_ref - ref.q
        np.testing.assert_allclose(res.max_tracking_error_rad[b], np.abs(err).max(axis=0),
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(res.rms_tracking_error_rad[b],
                                   np.sqrt(np.mean(err**2, axis=0)), rtol=1e-9, atol=1e-12)
    metrics_only = simulate_batch(cases, record=False)
    assert metrics_only.x is None
    np.testing.assert_array_equal(metrics_only.peak_shaft_torque_Nm, res.peak_shaft_torque_Nm)
    np.testing.assert_array_equal(metrics_only.x_final, res.x[:, -1])
    assert res.finite.all()
    summary = res.summary()
    assert summary["torque_margin_outer"].shape == (len(cases),)


def test_step_metrics_agree_with_metrics_module(machines):
    from spheresim.pipeline.metrics import step_metrics

    s = BatchScenario(machines["thesis"], "pole-placement")  # the thesis scenario
    res = simulate_batch([s])
    m = step_metrics(res.run(0), None, s.scenario.step_times_s, s.scenario.amplitude_rad)
    for j, axis in enumerate(("outer", "middle", "inner")):
        assert res.overshoot_pct[0, j] == pytest.approx(m[axis].overshoot_pct, abs=1e-6)
        assert res.settling_time_s[0, j] == pytest.approx(m[axis].settling_time_s, abs=1.5e-3)


def test_batch_of_one_equals_single_run(machines):
    for name in ("pole-placement", "computed-torque"):
        s = BatchScenario(machines["as-built"], name, gains={"digital": True},
                          scenario=SCENARIO, x0=(0.2, 0, 0, 0, 0, 0, 0, 0, 0))
        run = simulate_batch([s]).run(0)
        ref = _single(s)
        np.testing.assert_allclose(run.x, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(run.v, ref.v, rtol=1e-9, atol=1e-9)


def test_substeps(machines):
    s = BatchScenario(machines["thesis"], "lqr", scenario=SCENARIO)
    ctl, _ = make_controller("lqr", s.machine, dt_s=2e-3)
    ref = simulate_closed_loop(FastPlant.from_machine(s.machine), ctl, SCENARIO.target,
                               duration_s=SCENARIO.duration_s, dt_s=2e-3, substeps=4)
    run = simulate_batch([s, s], dt_s=2e-3, substeps=4).run(1)
    np.testing.assert_allclose(run.x, ref.x, rtol=1e-9, atol=1e-9)


def test_compiled_tick_equals_the_blocks_stepped_apart(machines):
    # CompiledLoop's plumbing (controller state, drive clip, one RK4 step) against the
    # controller block and the compiled plant stepped one after the other from Python.
    m = machines["model-1 offset payload"]
    plant = FastPlant.from_machine(m)
    rng = np.random.default_rng(4)
    for name in ("lqi", "computed-torque", "pole-placement"):
        ctl, _ = build_controller(m, name, {"digital": True}, dt_s=1e-3)
        loop = CompiledLoop(plant, ctl)
        ctl.reset()
        x = np.array([0.1, 0.2, -0.1, 0, 0, 0, 0, 0, 0.0])
        xc = x.copy()
        for k in range(200):
            q = 0.3 * np.sin(np.array([1.0, 1.3, 0.7]) * k * 1e-3) + rng.normal(0, 1e-4, 3)
            qd, qdd = np.full(3, 0.3), np.zeros(3)
            v = plant.motors.applied_voltage(ctl.step(0.0, x, Reference(q, qd, qdd), 1e-3))
            x = plant.step(x, v, 1e-3)
            xn, vc = loop.tick(xc, q, qd, qdd, 1e-3)
            xc = xn.copy()
            np.testing.assert_allclose(vc, v, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(xc, x, rtol=1e-9, atol=1e-9)


def test_compiled_play_flies_the_segment_quadratic_as_the_blocks(machines):
    # CompiledLoop.play (the playback of a shaped segment, controller, clip and plant in one
    # call, in place) against the blocks fed the segment's quadratic written out here.
    m = machines["model-1 offset payload"]
    plant = FastPlant.from_machine(m)
    rng = np.random.default_rng(5)
    for name in ("lqr", "computed-torque"):
        ctl, _ = build_controller(m, name, {"digital": True}, dt_s=1e-3)
        loop = CompiledLoop(plant, ctl)
        ctl.reset()
        x = np.array([0.1, 0.2, -0.1, 0, 0, 0, 0, 0, 0.0])
        xc = x.copy()
        for _ in range(20):
            seg = np.array([x[:3] + rng.normal(0, 0.01, 3), rng.normal(0, 0.3, 3),
                            rng.normal(0, 2.0, 3)])
            for m_ in range(10):
                tau = m_ * 1e-3
                ref = Reference(seg[0] + seg[1] * tau + 0.5 * seg[2] * tau**2,
                                seg[1] + seg[2] * tau, seg[2])
                v = plant.motors.applied_voltage(ctl.step(0.0, x, ref, 1e-3))
                x = plant.step(x, v, 1e-3)
                vc = loop.play(xc, seg, tau, 1e-3)
                np.testing.assert_allclose(vc, v, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(xc, x, rtol=1e-9, atol=1e-9)


def test_maneuver_batch_equals_fly():
    from spheresim.pipeline.fly import fly
    from spheresim.sources import JSBSimSource, collect

    trace = collect(JSBSimSource("barrel-roll", duration_s=2.5))
    m = load_machine("as-built")
    ref = fly(trace, m, controller="computed-torque")
    ref_lqr = fly(trace, m, controller="lqr")
    runs = [ManeuverScenario(trace, m, "computed-torque"), ManeuverScenario(trace, m, "lqr")]
    for got, want in zip(simulate_maneuver_batch(runs), (ref, ref_lqr), strict=True):
        for name in ("x", "v", "q_ref", "qd_ref", "q_target", "shaft_torque"):
            np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-9,
                                       atol=1e-9, err_msg=name)
        np.testing.assert_array_equal(got.capability_exceeded, want.capability_exceeded)
        a, b = got.summary(), want.summary()
        assert a["outer"] == pytest.approx(b["outer"], rel=1e-9)


def test_bad_scenarios_are_rejected(machines):
    m = machines["thesis"]
    with pytest.raises(InputError, match="controller 'pid' is unknown"):
        simulate_batch([BatchScenario(m, "pid")])
    with pytest.raises(InputError, match="gains key 'kp' is unknown"):
        simulate_batch([BatchScenario(m, "lqr", gains={"kp": 1.0})])
    with pytest.raises(InputError, match="x0 ="):
        simulate_batch([BatchScenario(m, "lqr", x0=(0.0, 1.0))])
    with pytest.raises(InputError, match="at least one"):
        simulate_batch([], duration_s=1.0)
