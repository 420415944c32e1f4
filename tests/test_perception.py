"""The vestibular model against closed forms and the published transfer functions; the cue-quality
metric's zero, symmetry and thresholds; the felt force at the head offset."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spheresim.errors import InputError, MachineError
from spheresim.model.kinematics import rot_y
from spheresim.model.machine import load_machine
from spheresim.perception import (
    ROTATION_THRESHOLD_RAD_S,
    CanalParams,
    OtolithParams,
    Perceived,
    canal_model,
    cockpit_specific_force_I,
    cue_quality,
    direction_threshold_rad,
    otolith_model,
    perceived_force_direction,
    perceived_rotation,
    perceived_specific_force,
    rotation_error_rad_s,
    sf_direction_error_rad,
    still_cockpit,
)

G = 9.80665


def _step(t, t0, value):
    u = np.zeros((len(t), 3))
    u[t >= t0] = value
    return u


def test_canal_step_in_rate_is_the_closed_form_of_adaptation():
    # Step of 10 deg/s at t0. With tau_2 -> 0 the canal is (tau_L s + 1) s^2 tau_a tau_1 /
    # ((tau_a s + 1)(tau_1 s + 1)); its step response, by partial fractions of
    # s / ((s + a)(s + b)) with a = 1/tau_a, b = 1/tau_1:
    #   y = (b e^{-bt} - a e^{-at}) / (b - a),  plus tau_L y'.
    p = CanalParams()
    a, b = 1.0 / p.tau_a_s, 1.0 / p.tau_1_s
    t = np.arange(0.0, 60.0, 0.002)
    t0 = 1.0
    w0 = math.radians(10.0)
    y = perceived_rotation(t, _step(t, t0, w0))[:, 1]
    s = t - t0
    ok = s > 0.1  # tau_2 = 5 ms has died out (e^-20)
    y_ref = (b * np.exp(-b * s) - a * np.exp(-a * s)) / (b - a)
    dy_ref = (-b * b * np.exp(-b * s) + a * a * np.exp(-a * s)) / (b - a)
    ref = w0 * (y_ref + p.tau_lead_s * dy_ref)
    np.testing.assert_allclose(y[ok], ref[ok], atol=2e-3 * w0)
    # Adaptation: the perceived rate reverses (the after-sensation of a sustained turn) when
    # b e^{-bt} = a e^{-at}, t = ln(b/a) / (b - a) = 16.3 s (the lead shifts it by ~tau_L).
    t_rev = math.log(b / a) / (b - a)
    k = np.argmax((t > t0 + 1.0) & (y < 0.0))
    assert t[k] - t0 == pytest.approx(t_rev, abs=0.2)
    # Before the step nothing is perceived (the pilot starts adapted).
    assert np.all(np.abs(y[t < t0]) < 1e-12)


def _gain(ss, w):
    """|C (j w I - A)^-1 B + D| (evaluated directly: freqresp converts to a polynomial)."""
    n = ss.A.shape[0]
    return np.array([abs((ss.C @ np.linalg.solve(1j * x * np.eye(n) - ss.A, ss.B) + ss.D)[0, 0])
                     for x in w])


def test_canal_band_gain_is_one():
    # Between 1/tau_1 and 1/tau_lead the canal perceives the rate itself.
    assert _gain(canal_model(), [0.5 * 2 * math.pi])[0] == pytest.approx(1.0, abs=0.05)


def test_otolith_is_young_and_meiry():
    # Young & Meiry 1968: 1.5 (s + 0.076) / ((s + 0.19) (s + 1.5)), un-normalised.
    w = np.array([0.0, 0.01, 0.1, 0.5, 1.0, 5.0])
    h = _gain(otolith_model(OtolithParams(normalised=False)), w)
    h_ym = np.abs(1.5 * (1j * w + 0.076) / ((1j * w + 0.19) * (1j * w + 1.5)))
    np.testing.assert_allclose(h, h_ym, rtol=0.02)
    assert h[0] == pytest.approx(0.4)


def test_otolith_steady_state_gain():
    t = np.arange(0.0, 80.0, 0.01)
    f = _step(t, 1.0, [0.0, -G, 0.0]) + np.array([0.0, 0.0, 1.0])
    raw = perceived_specific_force(t, f, params=OtolithParams(normalised=False))
    norm = perceived_specific_force(t, f)
    # Steady state: gain K = 0.4 un-normalised, 1 normalised; the initial state is adapted.
    assert raw[-1, 1] == pytest.approx(0.4 * -G, rel=1e-3)
    assert norm[-1, 1] == pytest.approx(-G, rel=1e-3)
    assert norm[0, 2] == pytest.approx(1.0, rel=1e-9)
    # The lead: the onset of a force is felt stronger than its sustained value.
    assert np.min(norm[:, 1]) < 1.5 * -G


def test_thresholds_dead_zone_and_direction_threshold():
    assert direction_threshold_rad() == pytest.approx(math.atan(0.17 / G))
    assert math.degrees(direction_threshold_rad()) == pytest.approx(0.993, abs=1e-3)
    n = 5
    zero = np.zeros((n, 3))
    below = np.tile(0.99 * ROTATION_THRESHOLD_RAD_S, (n, 1))
    above = zero.copy()
    above[:, 2] = ROTATION_THRESHOLD_RAD_S[2] + math.radians(1.0)
    a = Perceived(zero, None)
    assert np.all(rotation_error_rad_s(a, Perceived(below, None)) == 0.0)
    np.testing.assert_allclose(rotation_error_rad_s(a, Perceived(above, None)),
                               math.radians(1.0))
    # Direction: 0.5 deg apart is below threshold, 10 deg apart counts 10 - 0.993 deg.
    f0 = np.tile([0.0, -G, 0.0], (n, 1))
    for deg, want in ((0.5, 0.0), (10.0, 10.0 - math.degrees(direction_threshold_rad()))):
        c = math.radians(deg)
        f1 = np.tile([G * math.sin(c), -G * math.cos(c), 0.0], (n, 1))
        ang, w = sf_direction_error_rad(Perceived(zero, f0), Perceived(zero, f1), gravity_m_s2=G)
        np.testing.assert_allclose(np.degrees(ang), want, atol=1e-9)
        np.testing.assert_allclose(w, 1.0)


def test_weight_vanishes_at_zero_g():
    n = 3
    z = np.zeros((n, 3))
    f0 = np.tile([0.0, -G, 0.0], (n, 1))
    f1 = np.tile([0.0, 0.0, -0.1 * G], (n, 1))
    _, w = sf_direction_error_rad(Perceived(z, f0), Perceived(z, f1), gravity_m_s2=G)
    np.testing.assert_allclose(w, 0.1)


def test_still_cockpit_against_itself_is_zero_and_ratio_undefined():
    t = np.arange(0.0, 5.0, 0.01)
    w0, f0 = still_cockpit(len(t), gravity_m_s2=G)
    q = cue_quality(t, aircraft_omega_I=w0, aircraft_sf_I=f0, cockpit_omega_I=w0,
                    cockpit_sf_I=f0, gravity_m_s2=G)
    assert q.angular_velocity_error_deg_s == 0.0 and q.sf_direction_error_deg == 0.0
    assert q.angular_velocity_ratio is None and q.mean_ratio is None


def test_perfect_cockpit_has_zero_error_and_still_cockpit_ratio_one():
    t = np.arange(0.0, 10.0, 0.01)
    w = np.zeros((len(t), 3))
    w[:, 2] = np.radians(30.0) * np.sin(t)  # rolling to and fro
    f = np.column_stack([G * np.sin(0.3 * np.sin(t)), -G * np.cos(0.3 * np.sin(t)), 0 * t])
    perfect = cue_quality(t, aircraft_omega_I=w, aircraft_sf_I=f, cockpit_omega_I=w,
                          cockpit_sf_I=f, gravity_m_s2=G)
    assert perfect.mean_ratio == 0.0
    w0, f0 = still_cockpit(len(t), gravity_m_s2=G)
    still = cue_quality(t, aircraft_omega_I=w, aircraft_sf_I=f, cockpit_omega_I=w0,
                        cockpit_sf_I=f0, gravity_m_s2=G)
    assert still.angular_velocity_ratio == pytest.approx(1.0)
    assert still.sf_direction_ratio == pytest.approx(1.0)
    assert still.sf_direction_error_deg > 5.0


vec = st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(vec, vec, vec, vec), min_size=2, max_size=8))
def test_errors_are_symmetric(rows):
    arr = np.array(rows, dtype=float)
    a = Perceived(arr[:, 0], arr[:, 1])
    b = Perceived(arr[:, 2], arr[:, 3])
    np.testing.assert_allclose(rotation_error_rad_s(a, b), rotation_error_rad_s(b, a))
    ab, wab = sf_direction_error_rad(a, b, gravity_m_s2=G)
    ba, wba = sf_direction_error_rad(b, a, gravity_m_s2=G)
    np.testing.assert_allclose(ab, ba, atol=1e-12)
    np.testing.assert_allclose(wab, wba)
    assert np.all(ab >= 0) and np.all(ab <= math.pi) and np.all((wab >= 0) & (wab <= 1))


def test_felt_force_at_head_centripetal_and_tangential():
    # Constant acceleration alpha about the vertical (base y), head 0.5 m to the right.
    alpha, r = 0.8, np.array([0.5, 0.0, 0.0])
    t = np.linspace(0.0, 3.0, 301)
    ang = 0.5 * alpha * t * t
    R = np.array([rot_y(a) for a in ang])
    w = np.column_stack([0 * t, alpha * t, 0 * t])  # R^T omega_B = omega_B for a y rotation
    f = cockpit_specific_force_I(t, R, w, head_offset_m=r, gravity_m_s2=G)
    # Closed form: centripetal -w^2 r_x along x, tangential alpha x r = -alpha r_x along z.
    np.testing.assert_allclose(f[:, 0], -(alpha * t) ** 2 * 0.5, atol=1e-9)
    np.testing.assert_allclose(f[:, 1], -G, atol=1e-12)
    np.testing.assert_allclose(f[:, 2], -alpha * 0.5, atol=1e-9)
    # No offset: gravity only, R^T (0, -g, 0).
    f0 = cockpit_specific_force_I(t, R, w, head_offset_m=np.zeros(3), gravity_m_s2=G)
    np.testing.assert_allclose(f0, np.einsum("nij,i->nj", R, [0.0, -G, 0.0]), atol=1e-12)


def test_machine_head_offset_key(tmp_path):
    m = load_machine("as-built")
    assert m.head_offset[1] < -0.3  # the head is above the centre (inner y is down)
    p = tmp_path / "m.toml"
    p.write_text('preset = "as-built"\n[pilot]\nhead_offset = [0.0, -0.7, 0.1]\n')
    assert load_machine(p).head_offset == (0.0, -0.7, 0.1)
    p.write_text('preset = "as-built"\n[pilot]\nhead_offset = [0.0, -0.7]\n')
    with pytest.raises(MachineError, match="pilot.head_offset"):
        load_machine(p)


def test_bad_signals_are_refused():
    with pytest.raises(InputError, match="strictly increasing"):
        perceived_rotation(np.array([0.0, 0.0]), np.zeros((2, 3)))


def test_perceived_direction_ignores_the_g_level_and_leads_a_change_of_direction():
    """The direction channel filters the force's direction (perceived_force_direction): a g
    change along a fixed direction is not a tilt; a tilt's onset is felt with the otoliths'
    lead, against the closed-form step response of Young and Meiry's lead-lag."""
    t = np.arange(0.0, 20.0, 0.01)
    z = np.zeros((len(t), 3))
    c = 0.5 * np.sin(0.3 * t)
    u = np.column_stack([np.sin(c), -np.cos(c), 0 * t])
    g_level = np.where(t > 5.0, 8.0, 1.0) * np.where(t > 12.0, 0.125, 1.0)  # 1 -> 8 -> 1 g
    q = cue_quality(t, aircraft_omega_I=z, aircraft_sf_I=G * g_level[:, None] * u,
                    cockpit_omega_I=z, cockpit_sf_I=G * u, gravity_m_s2=G)
    assert q.sf_direction_error_deg == pytest.approx(0.0, abs=1e-9)
    # A 20 deg tilt step at 1 g: the perceived direction is u0 + (u1 - u0) y(t), normalised,
    # y the step response of (ta s + 1) / ((tl s + 1)(ts s + 1)) by partial fractions.
    p = OtolithParams()
    ta, tl, ts = p.tau_a_s, p.tau_lead_s, p.tau_s_s
    a, b = -1.0 / tl, -1.0 / ts
    ra = (ta * a + 1.0) / (tl * ts * a * (a - b))
    rb = (ta * b + 1.0) / (tl * ts * b * (b - a))
    tt = t - 4.995  # lsim ramps the input over the sample before 5 s: its centre
    y = np.where(tt >= 0.0, 1.0 + ra * np.exp(a * np.maximum(tt, 0)) +
                 rb * np.exp(b * np.maximum(tt, 0)), 0.0)
    u0, u1 = np.array([0.0, -1.0, 0.0]), np.array([math.sin(0.35), -math.cos(0.35), 0.0])
    want = u0 + np.outer(y, u1 - u0)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    f = np.where((t >= 5.0)[:, None], G * u1, G * u0)
    got = perceived_force_direction(t, f)
    got /= np.linalg.norm(got, axis=1, keepdims=True)
    np.testing.assert_allclose(got[t > 5.05], want[t > 5.05], atol=1e-3)
    # The lead: soon after the step the perceived tilt overshoots the 20 deg (gain 2.5).
    tilt = np.degrees(np.arccos(np.clip(got @ u0, -1, 1)))
    assert tilt[(t > 6.0) & (t < 7.0)].max() > 30.0 and 20.05 < tilt[-1] < 25.0  # decaying to 20
    # The published filter on the whole vector would have flipped the perceived force on the
    # unload 8 g -> 1 g (the artefact the direction filter avoids): check that it does.
    lin = perceived_specific_force(t, G * g_level[:, None] * u)
    flip = np.einsum("ij,ij->i", lin, u) / np.linalg.norm(lin, axis=1)
    assert flip.min() < 0.0


@pytest.mark.parametrize("dt_s", [0.01, 1.0 / 60.0, 0.001])
def test_discrete_filters_equal_lsim_of_the_published_transfer_functions(dt_s):
    """The first-order-hold sections against scipy's continuous-time lsim, per axis, from the
    steady state of the first input (an independent integration of the same model)."""
    from scipy import signal

    from spheresim.perception.vestibular import _simulate

    rng = np.random.default_rng(7)
    n = 3000
    t = np.arange(n) * dt_s
    u = np.cumsum(rng.normal(size=(n, 3)), axis=0) * 0.1 + 3.0
    for model in (canal_model(), otolith_model()):
        got = _simulate(model, t, u)
        for k in range(3):
            x0 = -np.linalg.solve(model.A, model.B[:, 0] * u[0, k])
            ref = signal.lsim(model, u[:, k], t, X0=x0)[1]
            np.testing.assert_allclose(got[:, k], ref, atol=1e-7 * np.abs(ref).max())
