"""The rotation laws (spheresim.rotations) against scipy's Rotation over the whole range of
angles, including near 0 and near pi, and against their defining properties."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.rotations import angle_between, exp_so3, log_so3, minimal_rotation

unit = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(
    lambda v: np.linalg.norm(v) > 1e-3).map(lambda v: v / np.linalg.norm(v))
#: angles over [0, pi], with the ends (where the closed forms lose digits) drawn often
angles = st.one_of(st.floats(0.0, math.pi), st.floats(0.0, 1e-3), st.floats(math.pi - 1e-3,
                                                                               math.pi))


@settings(max_examples=300, deadline=None)
@given(unit, angles)
def test_exp_equals_scipy_and_log_inverts_it(axis, ang):
    w = axis * ang
    R = exp_so3(w)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    back = log_so3(R)
    if ang < math.pi - 1e-7:  # at pi, w and -w are the same rotation
        np.testing.assert_allclose(back, w, atol=1e-9)
    else:
        np.testing.assert_allclose(exp_so3(back), R, atol=1e-12)
    assert np.linalg.norm(back) <= math.pi + 1e-12


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 1e-3))
def test_log_equals_scipy_on_random_rotations(q):
    R = Rotation.from_quat(np.array(q) / np.linalg.norm(q))
    w_ref = R.as_rotvec()
    w = log_so3(R.as_matrix())
    if np.linalg.norm(w_ref) < math.pi - 1e-6:
        np.testing.assert_allclose(w, w_ref, atol=1e-9)
    np.testing.assert_allclose(exp_so3(w), R.as_matrix(), atol=1e-12)


def test_batches_keep_their_leading_axes():
    rng = np.random.default_rng(3)
    w = rng.normal(size=(4, 5, 3))
    R = exp_so3(w)
    assert R.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(R.reshape(-1, 3, 3),
                               Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix(), atol=1e-13)
    np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(unit, unit, st.floats(0.0, 1.0))
def test_minimal_rotation_turns_a_towards_b_on_their_great_circle(a, b, frac):
    gap = angle_between(a, b)
    R = minimal_rotation(a, b, frac * gap)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    c = R @ a
    assert abs(angle_between(a, c) - frac * gap) < 1e-7
    assert abs(angle_between(c, b) - (1.0 - frac) * gap) < 1e-7
    if 1e-6 < gap < math.pi - 1e-6:  # the axis is a x b: perpendicular to both
        n = np.cross(a, b) / np.linalg.norm(np.cross(a, b))
        np.testing.assert_allclose(R @ n, n, atol=1e-9)


def test_minimal_rotation_of_opposite_vectors_uses_a_perpendicular_axis():
    for a in (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0])):
        R = minimal_rotation(a, -a, math.pi)
        np.testing.assert_allclose(R @ a, -a, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(unit, unit, st.floats(1e-3, 1e3))
def test_angle_between_is_arccos_of_the_cosine_and_ignores_length(a, b, k):
    ref = math.acos(min(1.0, max(-1.0, float(a @ b))))
    assert abs(angle_between(a, k * b) - ref) < 1e-7
    assert angle_between(a, a) == 0.0
