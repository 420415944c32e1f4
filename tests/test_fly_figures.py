"""The attitude shown in aircraft_vs_cockpit.png: continuous through the vertical, the same
orientation as the recorder's Euler angles, and the recorder's sign."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.report.fly_figures import NEAR_VERTICAL_DEG, continuous_euler_deg
from spheresim.sources.base import euler321_to_R


def recorded(R_nb: np.ndarray) -> np.ndarray:
    """Euler (roll, pitch, heading) as a recorder gives them: |pitch| <= 90, wrapped to 180.
    scipy's ZYX, an implementation independent of ours."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock at the exact vertical
        return Rotation.from_matrix(R_nb).as_euler("ZYX")[:, ::-1]


def test_a_loop_climbs_to_360_deg_pitch_with_no_roll_or_heading_jump():
    theta = np.linspace(0.0, 2 * np.pi, 721)  # includes the exact vertical, +90 and -90 deg
    R = Rotation.from_euler("y", theta[:, None]).as_matrix()  # pitch about body y
    rec = recorded(R)
    assert np.ptp(np.degrees(rec[:, 1])) <= 180.0  # the recorder's pitch draws a triangle
    c = continuous_euler_deg(rec)
    np.testing.assert_allclose(c[:, 1], np.degrees(theta), atol=1e-6)
    np.testing.assert_allclose(c[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(c[:, 2], 0.0, atol=1e-6)


def test_a_barrel_roll_to_the_right_rolls_positive_to_360():
    phi = np.linspace(0.0, 2 * np.pi, 361)
    R = euler321_to_R(phi, np.full_like(phi, np.radians(20)), np.zeros_like(phi))
    rec = recorded(R)
    c = continuous_euler_deg(rec)
    np.testing.assert_allclose(c[:, 0], np.degrees(phi), atol=1e-6)
    np.testing.assert_allclose(c[:, 1], 20.0, atol=1e-6)
    # the same sign as the recorder's column while it is unwrapped
    assert np.all(np.sign(c[1:90, 0]) == np.sign(np.degrees(rec[1:90, 0])))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-3.0, 3.0)] * 3), min_size=2, max_size=8),
       st.tuples(*[st.floats(-np.pi, np.pi)] * 3))
def test_the_continuous_angles_are_the_same_orientation(rates, start):
    # A smooth random path (piecewise constant body rates, 10 ms samples) from a random start.
    R0 = euler321_to_R(*start)
    mats = [R0]
    for w in rates:
        step = Rotation.from_rotvec(np.array(w) * 0.01).as_matrix()
        for _ in range(25):
            mats.append(mats[-1] @ step)
    R = np.array(mats)
    c = np.radians(continuous_euler_deg(recorded(R)))
    back = euler321_to_R(c[:, 0], c[:, 1], c[:, 2])
    err = Rotation.from_matrix(np.swapaxes(back, 1, 2) @ R).magnitude()
    near = np.abs(np.cos(c[:, 1])) < np.sin(np.radians(NEAR_VERTICAL_DEG)) + 1e-12
    assert np.all(err[~near] < 1e-6)  # the same orientation ...
    assert np.all(err[near] <= np.pi * np.radians(NEAR_VERTICAL_DEG) + 1e-9)  # ... or near it
    # continuous: pitch, the nose's elevation, never steps more than the nose moved (the
    # angle between successive body x axes, from the matrices), away from the vertical ...
    nose = R[:, :, 0]
    moved = np.arctan2(np.linalg.norm(np.cross(nose[1:], nose[:-1]), axis=1),
                       np.sum(nose[1:] * nose[:-1], axis=1))
    step = np.abs(np.diff(c[:, 1]))
    far = np.abs(np.degrees(recorded(R)[:, 1])) < 85.0
    assert np.all(step[far[1:] & far[:-1]] <= moved[far[1:] & far[:-1]] + 1e-9)
    # ... and near it by no more than the near-vertical allowance: over the top (pitch beyond
    # 90 deg, a loop's) only where the nose passed within about the allowance of the vertical,
    # and a held sample's pitch off by at most the distance that makes it held
    assert np.all(step <= moved + np.radians(NEAR_VERTICAL_DEG) + 1e-9)
    assert np.all(step <= max(np.linalg.norm(w) for w in rates) * 0.01
                  + np.radians(NEAR_VERTICAL_DEG) + 1e-9)


def test_the_cockpit_curve_starts_on_the_aircraft_branch_without_a_jump():
    # An aircraft at 370 deg of roll (one turn done) and a cockpit a little behind it: the
    # cockpit's first sample is its own orientation, on the aircraft's turn count.
    phi = np.radians(np.linspace(365.0, 370.0, 6))
    R = euler321_to_R(phi - np.radians(3.0), np.zeros(6), np.zeros(6))
    c = continuous_euler_deg(recorded(R), start_near_rad=np.array([phi[0], 0.0, 0.0]))
    np.testing.assert_allclose(c[:, 0], np.degrees(phi) - 3.0, atol=1e-6)
