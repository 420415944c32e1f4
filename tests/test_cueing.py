"""Tests of the motion cueing (attitude mode, specific-force washout, parameters).

Known answers from synthetic motions written out here: the frame map of docs/conventions.md
(``R_BI = Rx(pitch) Rz(roll)`` at heading zero), closed-form filter responses, the tilt
``atan(a / g)`` of a sustained acceleration, an upright cockpit in a coordinated turn. The
samples are plain objects with the attributes of a FlightSample (the sources are not needed).
"""

from __future__ import annotations

import functools
import math

import cue_samples
import numpy as np
import pytest
from cue_samples import G, Sample, angle
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.control.shaping import AxisLimits, ReferenceShaper
from spheresim.cueing import (
    AttitudeCueing,
    AttitudeParams,
    CueingParams,
    CueTarget,
    SpecificForceCueing,
    SpecificForceParams,
    aircraft_orientation_BI,
    aircraft_specific_force_direction_I,
    felt_gravity_direction_I,
    load_cueing_params,
)
from spheresim.errors import InputError
from spheresim.model.inverse_kinematics import InverseKinematics, joint_angles
from spheresim.model.kinematics import rot_x, rot_y, rot_z
from spheresim.model.machine import load_machine

DT = 0.02
run = functools.partial(cue_samples.run, dt=DT)
DOWN_I = np.array([0.0, 1.0, 0.0])  # cockpit y = body z = down


def r_nb(roll: float, pitch: float, heading: float) -> np.ndarray:
    """Body -> NED, Euler 3-2-1."""
    return rot_z(heading) @ rot_y(pitch) @ rot_x(roll)


def euler_of(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, heading) of a body -> NED matrix (as a source would report it)."""
    return np.array([math.atan2(R[2, 1], R[2, 2]), -math.asin(np.clip(R[2, 0], -1, 1)),
                     math.atan2(R[1, 0], R[0, 0]) % (2 * math.pi)])


# ---------------------------------------------------------------------------------------------
# parameters


def test_defaults_file_equals_dataclass_defaults():
    assert load_cueing_params() == CueingParams()


def test_user_file_overrides_a_subset(tmp_path):
    p = tmp_path / "cue.toml"
    p.write_text("[attitude]\nyaw_washout_order = 1\n[specific_force]\ntilt_rate_limit_deg_s = 4\n")
    params = load_cueing_params(p)
    assert params.attitude.yaw_washout_order == 1
    assert params.attitude.yaw_washout_cutoff_rad_s == AttitudeParams().yaw_washout_cutoff_rad_s
    assert params.specific_force.tilt_rate_limit_rad_s == pytest.approx(math.radians(4.0))


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[attitude]\nyaw_washout_cutof_rad_s = 1.0\n", ["attitude.yaw_washout_cutof_rad_s",
                                                         "unknown", "yaw_washout_cutoff_rad_s"]),
        ("[washout]\nx = 1\n", ["[washout]", "unknown", "specific_force"]),
        ("[attitude]\nyaw_washout_order = 3\n", ["attitude.yaw_washout_order", "3", "1 or 2"]),
        ("[specific_force]\ntilt_rate_limit_deg_s = -1.0\n",
         ["specific_force.tilt_rate_limit_deg_s", "-1.0", "positive", "deg/s"]),
        ("[specific_force]\nonset_scale = 'big'\n", ["specific_force.onset_scale", "'big'"]),
        ("[specific_force]\nonset_damping = true\n", ["specific_force.onset_damping", "True"]),
        ("[attitude\n", ["not valid TOML"]),
    ],
)
def test_bad_config_names_key_value_and_expectation(tmp_path, text, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as info:
        load_cueing_params(p)
    for w in words:
        assert w in str(info.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_cueing_params(tmp_path / "nope.toml")


# ---------------------------------------------------------------------------------------------
# helpers


def test_frame_map_and_felt_gravity_helpers():
    np.testing.assert_allclose(felt_gravity_direction_I(np.eye(3)), [0.0, -1.0, 0.0])
    level = Sample(0.0, np.eye(3), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, -9.81]))
    np.testing.assert_allclose(aircraft_specific_force_direction_I(level), [0.0, -1.0, 0.0])
    # docs/conventions.md: heading zero maps exactly to Rx(pitch) Rz(roll).
    np.testing.assert_allclose(aircraft_orientation_BI(r_nb(0.3, -0.2, 0.0)),
                               rot_x(-0.2) @ rot_z(0.3), atol=1e-15)
    with pytest.raises(InputError, match="--cueing attitude"):
        aircraft_specific_force_direction_I(Sample(0.0, np.eye(3), np.zeros(3), np.zeros(3)))


@settings(max_examples=50, deadline=None)
@given(roll=st.floats(-3.1, 3.1), pitch=st.floats(-1.5, 1.5), heading=st.floats(0, 6.28))
def test_attitude_mode_felt_gravity_equals_unaccelerated_specific_force(roll, pitch, heading):
    """In unaccelerated flight the specific force is -g: the attitude cue makes the pilot feel
    exactly the aircraft's specific-force direction, whatever the heading."""
    R = r_nb(roll, pitch, heading)
    f = R.T @ np.array([0.0, 0.0, -G])
    c = AttitudeCueing().reset(Sample(0.0, R, np.array([roll, pitch, heading]), np.zeros(3), f))
    np.testing.assert_allclose(c.felt_gravity_I, c.aircraft_sf_direction_I, atol=1e-12)
    np.testing.assert_allclose(c.felt_gravity_I, aircraft_specific_force_direction_I(
        Sample(0.0, R, np.zeros(3), np.zeros(3), f)), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# attitude mode


@settings(max_examples=60, deadline=None)
@given(roll=st.floats(-math.pi + 1e-3, math.pi - 1e-3), pitch=st.floats(-1.55, 1.55))
def test_attitude_mode_reproduces_pitch_and_roll_exactly(roll, pitch):
    R = r_nb(roll, pitch, 0.0)
    s = [Sample(k * DT, R, np.array([roll, pitch, 0.0]), np.zeros(3)) for k in range(6)]
    for c in run(AttitudeCueing(), s):
        np.testing.assert_allclose(c.R_BI, rot_x(pitch) @ rot_z(roll), atol=1e-14)
        np.testing.assert_allclose(joint_angles(c.R_BI), [pitch, 0.0, roll], atol=1e-12)
        assert c.yaw_washout_rad == 0.0
        np.testing.assert_allclose(c.omega_I_rad_s, 0.0, atol=1e-15)


@pytest.mark.parametrize("order", [1, 2])
def test_attitude_mode_washes_a_heading_change_out(order):
    # Level flight; the heading changes by h0 within the first step (a ramp of one step), then
    # stays. Continuous high-pass: unit-step responses g1 = exp(-w t), g2 = (1 - w t) exp(-w t)
    # (damping 1); the response to that ramp is h0 / dt times the integral of g over the last dt.
    w, h0 = 0.5, 0.6
    params = AttitudeParams(yaw_washout_order=order, yaw_washout_cutoff_rad_s=w)
    cue = AttitudeCueing(params)
    steps = int(15.0 / DT)
    samples = [Sample(0.0, np.eye(3), np.zeros(3), np.zeros(3))]
    samples += [Sample(k * DT, r_nb(0.0, 0.0, h0), np.array([0.0, 0.0, h0]), np.zeros(3))
                for k in range(1, steps)]
    out = run(cue, samples)
    t = np.arange(steps) * DT
    if order == 1:
        prim = lambda x: -np.exp(-w * x) / w  # noqa: E731
    else:
        prim = lambda x: x * np.exp(-w * x)  # noqa: E731
    expected = h0 / DT * (prim(t[1:]) - prim(t[1:] - DT))
    yaw = np.array([c.yaw_washout_rad for c in out[1:]])
    np.testing.assert_allclose(yaw, expected, atol=1e-10)
    # In the machine it is the middle ring: the cockpit is Ry(residual yaw).
    psi = np.array([joint_angles(c.R_BI)[1] for c in out[1:]])
    np.testing.assert_allclose(psi, expected, atol=1e-10)
    # Washed out: after 1/w the residual is h0/e (order 1) or zero (order 2, crossing).
    k = int(round(1.0 / w / DT))
    assert yaw[k - 1] == pytest.approx(h0 * math.exp(-1.0) if order == 1 else 0.0, abs=0.02)
    assert abs(yaw[-1]) < 0.01 * h0


def _turn_samples(bank: float, duration: float, *, roll_in: float = 3.0, v: float = 150.0):
    """Level coordinated turn: level for 1 s, roll in over roll_in s, then steady. Specific
    force along body -z, g / cos(bank); turn rate g tan(bank) / v."""
    samples, h = [], 0.3
    for k in range(int(duration / DT)):
        t = k * DT
        frac = min(1.0, max(0.0, (t - 1.0) / roll_in))
        phi = bank * frac
        phid = bank / roll_in if 0.0 < frac < 1.0 else 0.0
        hd = G * math.tan(phi) / v
        if k:
            h += hd * DT
        R = r_nb(phi, 0.0, h)
        w_body = np.array([phid, hd * math.sin(phi), hd * math.cos(phi)])
        samples.append(Sample(t, R, euler_of(R), w_body, np.array([0.0, 0.0, -G / math.cos(phi)])))
    return samples


def test_attitude_mode_steady_turn_keeps_bank_and_returns_middle_ring_to_zero():
    bank = math.radians(60.0)
    out = run(AttitudeCueing(), _turn_samples(bank, 30.0))
    ik = InverseKinematics()
    qs = np.array([ik.step(c.R_BI, DT) for c in out])
    # Order 2 washout: a steady turn (ramp of heading) leaves no residual yaw.
    assert abs(out[-1].yaw_washout_rad) < math.radians(0.5)
    np.testing.assert_allclose(qs[-1], [0.0, 0.0, bank], atol=math.radians(0.5))
    assert np.abs(qs[:, 1]).max() < math.radians(20.0)  # far from the lock at 90 deg


def _loop_samples(heading: float, period: float = 12.0):
    q_rate = 2 * math.pi / period
    samples = []
    for k in range(int(period / DT) + 1):
        R = rot_z(heading) @ rot_y(q_rate * k * DT)
        samples.append(Sample(k * DT, R, euler_of(R), np.array([0.0, q_rate, 0.0]),
                              R.T @ np.array([0.0, 0.0, -G])))
    return samples


@pytest.mark.parametrize("heading", [0.0, 2.2])
def test_attitude_mode_loop_is_a_full_turn_of_the_outer_ring(heading):
    samples = _loop_samples(heading)
    # The Euler heading jumps by 180 deg at the top of the loop ...
    assert np.ptp([s.euler_rad[2] for s in samples]) > 3.0
    out = run(AttitudeCueing(), samples)
    ik = InverseKinematics()
    qs = np.array([ik.step(c.R_BI, DT) for c in out])
    # ... but the cue is a 360 deg rotation about base x, nothing about the vertical.
    assert qs[-1, 0] - qs[0, 0] == pytest.approx(2 * math.pi, abs=1e-9)
    np.testing.assert_allclose(qs[:, 1:], 0.0, atol=1e-9)
    assert max(abs(c.yaw_washout_rad) for c in out) < 1e-12
    for c, s in zip(out, samples):
        np.testing.assert_allclose(c.R_BI, rot_x(s.t_s * 2 * math.pi / 12.0), atol=1e-9)


def test_attitude_mode_roll_about_a_nose_up_axis_leaves_no_lasting_yaw():
    # A 360 deg aileron roll at 15 deg nose-up pitch returns the attitude, but the integral of
    # the earth-vertical rate changes by -2 pi sin(15 deg) = -93 deg. The cockpit must still end
    # with the middle ring at zero, and the tilt must be exact throughout.
    pitch, heading, p = math.radians(15.0), 0.5, 2 * math.pi / 4.0
    samples = []
    for k in range(int(40.0 / DT)):
        t = k * DT
        roll = p * min(max(t - 1.0, 0.0), 4.0)
        R = r_nb(roll, pitch, heading)
        w = np.array([p if 1.0 < t < 5.0 else 0.0, 0.0, 0.0])
        samples.append(Sample(t, R, np.array([roll, pitch, heading]), w,
                              R.T @ np.array([0.0, 0.0, -G])))
    out = run(AttitudeCueing(), samples)
    for c in out:
        np.testing.assert_allclose(c.felt_gravity_I, c.aircraft_sf_direction_I, atol=1e-9)
    ik = InverseKinematics()
    qs = np.array([ik.step(c.R_BI, DT) for c in out])
    assert np.abs(qs[:, 1]).max() < 1e-9  # reproduced exactly: no yaw at all
    np.testing.assert_allclose(qs[-1] - [0.0, 0.0, 2 * math.pi], [pitch, 0.0, 0.0],
                               atol=math.radians(0.5))


def test_specific_force_mode_with_gravity_only_flies_a_loop_without_yaw():
    # acceleration_scale = 0 leaves gravity only: the tilt follows the aircraft's attitude,
    # through the vertical and upside down, with no turn about the vertical.
    params = SpecificForceParams(acceleration_scale=0.0, tilt_rate_limit_deg_s=90.0)
    samples = _loop_samples(0.0, period=20.0)
    last = samples[-1]
    samples += [Sample(last.t_s + k * DT, last.R_nb, last.euler_rad, np.zeros(3),
                       last.specific_force_body_m_s2) for k in range(1, 250)]  # then level
    out = run(SpecificForceCueing(params), samples)
    ik = InverseKinematics()
    qs = np.array([ik.step(c.R_BI, DT) for c in out])
    assert qs[-1, 0] - qs[0, 0] == pytest.approx(2 * math.pi, abs=math.radians(2.0))
    assert np.abs(qs[:, 1]).max() < math.radians(2.0)


def test_attitude_mode_target_rate_matches_the_target_orientation():
    # Turning, rolling and pitching at once: the reported angular velocity equals the rate of
    # the target orientation (central difference of successive targets). Body rates from the
    # Euler 3-2-1 kinematics of the analytic angles.
    smp = []
    for k in range(400):
        t = k * DT
        roll, pitch, heading = 0.8 * math.sin(0.7 * t), 0.3 * math.sin(0.4 * t), 0.5 * t
        rd, pd, hd = 0.56 * math.cos(0.7 * t), 0.12 * math.cos(0.4 * t), 0.5
        w = np.array([rd - hd * math.sin(pitch),
                      pd * math.cos(roll) + hd * math.sin(roll) * math.cos(pitch),
                      -pd * math.sin(roll) + hd * math.cos(roll) * math.cos(pitch)])
        smp.append(Sample(t, r_nb(roll, pitch, heading), np.array([roll, pitch, heading]), w))
    out = run(AttitudeCueing(), smp)
    assert max(abs(c.yaw_washout_rad) for c in out) > 0.1  # the washout is active
    for k in range(1, 399):
        fd = Rotation.from_matrix(out[k - 1].R_BI.T @ out[k + 1].R_BI).as_rotvec() / (2 * DT)
        np.testing.assert_allclose(out[k].omega_I_rad_s, fd, atol=2e-4)


# ---------------------------------------------------------------------------------------------
# specific-force mode


def test_specific_force_mode_needs_specific_force():
    s = Sample(0.0, np.eye(3), np.zeros(3), np.zeros(3))
    for call in (lambda c: c.reset(s), lambda c: c.step(s, DT)):
        with pytest.raises(InputError) as info:
            call(SpecificForceCueing())
        msg = str(info.value)
        assert "specific force" in msg and "fx_m_s2" in msg and "--cueing attitude" in msg


def test_coordinated_turn_keeps_the_cockpit_upright():
    out = run(SpecificForceCueing(), _turn_samples(math.radians(60.0), 40.0))
    ik = InverseKinematics()
    qs = np.array([ik.step(c.R_BI, DT) for c in out])
    tilt = np.array([angle(c.felt_gravity_I, -DOWN_I) for c in out])
    assert tilt.max() > math.radians(2.0)  # the onset of the roll-in is felt ...
    late = np.array([c.t_s for c in out]) > 20.0
    assert tilt[late].max() < math.radians(1.0)  # ... then upright (2 g straight down)
    np.testing.assert_allclose(qs[-1], 0.0, atol=math.radians(1.0))
    assert np.abs(qs[:, 1]).max() < math.radians(30.0)  # yaw only as a transient
    # The aircraft's specific force (body -z) is what the pilot feels.
    assert angle(out[-1].felt_gravity_I, out[-1].aircraft_sf_direction_I) < math.radians(1.0)


def test_sustained_acceleration_tilts_by_atan_a_over_g_at_the_rate_limit():
    params = SpecificForceParams()
    rate = params.tilt_rate_limit_rad_s
    samples = [Sample(k * DT, np.eye(3), np.zeros(3), np.zeros(3),
                      np.array([0.3 * G if k * DT >= 1.0 else 0.0, 0.0, -G]))
               for k in range(int(20.0 / DT))]
    out = run(SpecificForceCueing(params), samples)
    g_dir = np.array([c.felt_gravity_I for c in out])
    rates = np.array([angle(a, b) for a, b in zip(g_dir[:-1], g_dir[1:])]) / DT
    assert rates.max() <= rate * (1 + 1e-9)
    assert any(c.tilt_rate_limited for c in out)
    target = math.atan(0.3)
    tilt = np.array([joint_angles(c.R_BI)[0] for c in out])  # pitch (outer ring)
    t = np.array([c.t_s for c in out])
    # Approached no faster than the limit: not there before atan(0.3) / rate after the onset.
    assert tilt[t < 1.0 + target / rate - 0.1].max() < target - math.radians(0.2)
    final = joint_angles(out[-1].R_BI)
    assert final[0] == pytest.approx(target, abs=math.radians(1.0))  # pitch up
    np.testing.assert_allclose(final[1:], 0.0, atol=math.radians(1.0))
    assert angle(out[-1].felt_gravity_I, out[-1].aircraft_sf_direction_I) < math.radians(1.0)


def test_unaccelerated_flight_ends_at_the_attitude_cue():
    R = r_nb(0.4, 0.2, 1.0)
    f = R.T @ np.array([0.0, 0.0, -G])
    samples = [Sample(k * DT, R, np.array([0.4, 0.2, 1.0]), np.zeros(3), f) for k in range(500)]
    sf = run(SpecificForceCueing(), samples)[-1]
    att = run(AttitudeCueing(), samples)[-1]
    np.testing.assert_allclose(sf.R_BI, att.R_BI, atol=1e-6)


def test_zero_acceleration_scale_shows_the_bank_of_a_turn():
    params = SpecificForceParams(acceleration_scale=0.0)
    out = run(SpecificForceCueing(params), _turn_samples(math.radians(30.0), 40.0))
    # Only gravity is left: the felt force ends tilted by the bank angle.
    assert angle(out[-1].felt_gravity_I, -DOWN_I) == pytest.approx(math.radians(30.0), abs=0.02)


def test_cue_target_is_frozen_and_read_only():
    c = AttitudeCueing().reset(Sample(0.0, np.eye(3), np.zeros(3), np.zeros(3)))
    assert isinstance(c, CueTarget) and c.mode == "attitude" and c.aircraft_sf_direction_I is None
    with pytest.raises(ValueError):
        c.R_BI[0, 0] = 2.0
    with pytest.raises(AttributeError):
        c.t_s = 1.0  # type: ignore[misc]


def test_pipeline_cue_to_shaped_reference_on_a_loop():
    """The blocks compose: attitude cue -> inverse kinematics -> shaper, stepped together."""
    samples = _loop_samples(0.4, period=12.0)
    cue, ik = AttitudeCueing(), InverseKinematics()
    shaper = ReferenceShaper(AxisLimits.from_machine(load_machine("as-built")))
    for k, s in enumerate(samples):
        c = cue.reset(s) if k == 0 else cue.step(s, DT)
        q = ik.step(c.R_BI, DT)
        q_ref, _, _ = shaper.step(q, DT)
        if k * DT > 1.0:  # after the start-up from rest (the loop starts at 0.52 rad/s)
            assert not shaper.capability_exceeded.any()
    assert q_ref[0] == pytest.approx(2 * math.pi, abs=1e-3)
