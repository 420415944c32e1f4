"""The whole fly pipeline: JSBSim maneuvers and CSV replay through cueing, inverse kinematics,
shaping and control on the as-built machine."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spheresim.model.kinematics import rot_x, rot_z
from spheresim.model.machine import AXES
from spheresim.pipeline.fly import fly
from spheresim.sources import JSBSimSource, collect, list_maneuvers
from spheresim.sources.csv_source import CSVSource


@pytest.fixture(scope="module")
def flown(machine):
    """Every maneuver of the library, attitude cueing, computed torque."""
    return {name: fly(collect(JSBSimSource(name)), machine, cueing="attitude")
            for name in list_maneuvers()}


@pytest.mark.parametrize("name", ["aileron-roll", "barrel-roll", "coordinated-turn", "immelmann",
                                  "knife-edge", "level-turbulence", "loop", "split-s"])
def test_every_maneuver_meets_tracking_and_cue_goals(flown, name):
    s = flown[name].summary()
    for axis in AXES:
        assert s[axis]["rms_tracking_error_deg"] < 0.5, axis
        assert s[axis]["max_tracking_error_deg"] < 2.0, axis
        assert s[axis]["peak_torque_Nm"] <= s[axis]["torque_limit_Nm"], axis
    assert s["roll_pitch_error_rms_deg"] < 1.0


def test_loop_turns_the_outer_ring_once(flown):
    s = flown["loop"].summary()
    assert abs(s["outer"]["net_rotation_deg"] - 360) < 15
    assert s["middle"]["max_abs_angle_deg"] < 10
    assert abs(s["inner"]["net_rotation_deg"]) < 15


def test_aileron_roll_turns_the_inner_ring_whole_revolutions(flown):
    net = flown["aileron-roll"].summary()["inner"]["net_rotation_deg"]
    assert abs(net) > 300 and abs(net / 360 - round(net / 360)) < 0.05


def test_attitude_cueing_reproduces_tilt_of_the_aircraft(flown):
    # The felt 'up' equals the aircraft's 'up' in cockpit axes (independent of the joint angles:
    # computed from JSBSim's attitude through the docs/conventions.md axis map).
    r = flown["barrel-roll"]
    err = np.degrees(np.arccos(np.clip(np.sum(r.felt_gravity_I() * r.aircraft_gravity_I(), 1),
                                       -1, 1)))
    assert err.max() < 2.0


def _write_csv(path, t, roll, pitch, heading):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "roll_deg", "pitch_deg", "heading_deg"])
        for row in zip(t, roll, pitch, heading):
            w.writerow(row)


def test_csv_roll_at_heading_zero_is_the_inner_ring_alone(tmp_path, machine):
    # docs/conventions.md: at heading zero R_BI = Rx(pitch) Rz(roll): a pure roll turns only
    # the inner ring.
    t = np.arange(0, 6.0, 0.01)
    roll = np.degrees(np.minimum(t, 4.0) * np.radians(90))  # 90 deg/s for 4 s: a full turn
    _write_csv(tmp_path / "roll.csv", t, roll, 0 * t + 5.0, 0 * t)
    r = fly(CSVSource(tmp_path / "roll.csv").trace, machine, cueing="attitude")
    s = r.summary()
    assert abs(s["inner"]["net_rotation_deg"] - 360) < 1
    assert s["outer"]["max_abs_angle_deg"] == pytest.approx(5.0, abs=0.5)
    assert s["middle"]["max_abs_angle_deg"] < 0.5
    np.testing.assert_allclose(r.target_R_BI[-1], rot_x(np.radians(5)) @ rot_z(0.0), atol=1e-6)


def test_specific_force_mode_needs_specific_force(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    _write_csv(tmp_path / "att.csv", t, 0 * t, 0 * t, 0 * t)
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--source",
                        f"csv:{tmp_path / 'att.csv'}", "--cueing", "specific-force", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "fx_m_s2" in r.stderr and "--cueing attitude" in r.stderr
    assert "Traceback" not in r.stderr


def test_fly_cli_writes_trace_plots_and_summary(tmp_path):
    out = tmp_path / "fly"
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--maneuver",
                        "aileron-roll", "--duration", "4", "--out", str(out), "--json",
                        "--no-animation"], capture_output=True, text=True, check=True)
    s = json.loads(r.stdout)
    for axis in AXES:
        for key in ("rms_tracking_error_deg", "max_tracking_error_deg", "net_rotation_deg",
                    "max_abs_angle_deg", "peak_torque_Nm", "torque_limit_Nm", "peak_current_A",
                    "peak_voltage_V"):
            assert key in s[axis]
    assert {"roll_pitch_error_rms_deg", "angular_velocity_error_rms_deg_s",
            "specific_force_direction_error_rms_deg", "capability_exceeded", "cue_quality",
            "cue_target_error_rms_deg"} <= set(s)
    assert s["cueing"] == "perceptual"  # the default
    cq = s["cue_quality"]
    assert cq["angular_velocity_ratio"] is not None and 0 <= cq["angular_velocity_ratio"] < 1
    with open(out / "trace.csv") as fh:
        header = next(csv.reader(fh))
    assert {"t_s", "theta_rad", "psi_rad", "phi_rad"} <= set(header)
    # Every column and every summary key is described in docs/outputs.md, and the summary
    # explains its own keys.
    doc = (Path(__file__).parents[1] / "docs" / "outputs.md").read_text()
    assert [c for c in header if f"`{c}`" not in doc] == []
    assert [k for k in s if f"`{k}`" not in doc] == []
    described = set(s["meaning"]) | {"meaning", "files", "outer", "middle", "inner"}
    assert set(s) <= described and set(s["outer"]) <= set(s["meaning"])
    for f in ("aircraft_vs_cockpit.png", "tracking.png", "effort.png", "perception.png",
              "felt_force.png"):
        assert (out / f).stat().st_size > 10_000
    # The list fly checks before the flight (no directory of the same name) is what it writes.
    from spheresim.report.fly_figures import FLY_FILES

    written = {p.name for p in out.iterdir()}
    assert written <= set(FLY_FILES) and set(FLY_FILES) - written == {"animation.gif"}


def _readable_flight(trace, machine, controller, h=1e-3):
    """The pipeline written out plainly, as a test oracle: the front blocks, the controller
    block stepped from Python (its one compiled law) and the reference plant (numpy RK4), one
    tick at a time."""
    from spheresim.control.base import Reference
    from spheresim.control.factory import make_controller
    from spheresim.control.shaping import AxisLimits, ReferenceShaper
    from spheresim.cueing import make_cueing
    from spheresim.model.inverse_kinematics import InverseKinematics, joint_angles
    from spheresim.model.plant import Plant

    cue = make_cueing("attitude")
    ctl, _ = make_controller(controller, machine, dt_s=h, digital=True)
    plant = Plant.from_machine(machine)
    t = np.asarray(trace.t_s)
    first = cue.reset(trace.sample(0))
    q0 = joint_angles(first.R_BI)
    ik, shaper = InverseKinematics(q0), ReferenceShaper(AxisLimits.for_flight(machine), q0)
    x = np.concatenate([q0, np.zeros(6)])
    xs, vs = np.zeros((len(t), 9)), np.zeros((len(t), 3))
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        q_t = q0 if k == 0 else ik.step(cue.step(trace.sample(k), t[k] - t[k - 1]).R_BI, dt)
        q_s, qd_s = shaper.q, shaper.qd
        shaper.step(q_t, dt)
        sub = max(1, int(round(dt / h)))
        xs[k] = x
        for m in range(sub):
            tau = m * dt / sub
            ref = Reference(q=q_s + qd_s * tau + 0.5 * shaper.qdd * tau**2,
                            qd=qd_s + shaper.qdd * tau, qdd=shaper.qdd)
            v = plant.motors.applied_voltage(ctl.step(t[k] + tau, x, ref, dt / sub))
            vs[k] = v if m == 0 else vs[k]
            x = plant.step(x, v, dt / sub)
    xs[-1] = x
    return xs, vs


def test_the_compiled_pipeline_flies_as_the_readable_blocks(machine):
    """fly (front blocks, then the compiled loop over controller and plant) against the same
    pipeline written plainly, tick by tick from Python, with the numpy reference plant."""
    trace = collect(JSBSimSource("barrel-roll", duration_s=2.0))
    for controller in ("computed-torque", "lqr"):
        fast = fly(trace, machine, controller=controller, cueing="attitude")
        xs, vs = _readable_flight(trace, machine, controller)
        np.testing.assert_allclose(fast.x, xs, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(fast.v[:-1], vs[:-1], rtol=1e-8, atol=1e-8)


def test_a_flight_is_shaped_within_the_pilots_envelope_as_live(machine):
    # fly shapes to the limits the live loop's supervisor flies with a person aboard: the
    # motors' capability within the machine file's [pilot] rates and accelerations. With a
    # pilot who may take only 2 rad/s^2, the aileron roll's reference stays within it (the
    # motors alone would allow 9-18 rad/s^2).
    import dataclasses

    from spheresim.control.shaping import AxisLimits
    from spheresim.runtime.supervisor import Supervisor

    gentle = dataclasses.replace(machine, pilot=dataclasses.replace(
        machine.pilot, accel_rad_s2=(2.0, 2.0, 2.0), rate_rad_s=(1.0, 1.0, 1.0)))
    cap = AxisLimits.from_machine(gentle)
    assert np.all(cap.accel_rad_s2 > 9.0) and np.all(cap.rate_rad_s > 1.4)
    live = Supervisor(gentle, period_s=1e-3).shaping_limits
    flight = AxisLimits.for_flight(gentle)
    np.testing.assert_array_equal(flight.accel_rad_s2, live.accel_rad_s2)
    np.testing.assert_array_equal(flight.rate_rad_s, live.rate_rad_s)
    res = fly(collect(JSBSimSource("aileron-roll")), gentle,
              cueing="attitude", controller="lqr")
    qd = np.asarray(res.qd_ref)
    qdd = np.diff(qd, axis=0) / np.diff(res.t)[:, None]
    assert np.abs(qd).max() <= 1.0 + 1e-9
    assert np.abs(qdd).max() <= 2.0 + 1e-6
    assert np.abs(qd[:, 2]).max() > 0.99  # the roll asks for all of it
