"""Forward kinematics of the rings (spheresim.model.kinematics), against independent references:
orthonormality, the rotation product, finite differences of the orientation matrices along
smooth trajectories; and the thesis' Eq. 4.10-4.28 term by term against ours."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from spheresim.model import kinematics as kin
from spheresim.thesis import equations as te

RNG_SEED = 20240613


def _vee(a: np.ndarray) -> np.ndarray:
    """Vector of a 3x3 skew matrix (a - a.T)/2."""
    s = 0.5 * (a - a.T)
    return np.array([s[2, 1], s[0, 2], s[1, 0]])


class SmoothTrajectory:
    """q(t) = a + b sin(w t + c), with its exact derivatives."""

    def __init__(self, rng: np.random.Generator):
        self.a = rng.uniform(-np.pi, np.pi, 3)
        self.b = rng.uniform(0.3, 1.5, 3)
        self.w = rng.uniform(0.5, 3.0, 3)
        self.c = rng.uniform(0, 2 * np.pi, 3)

    def q(self, t):
        return self.a + self.b * np.sin(self.w * t + self.c)

    def qd(self, t):
        return self.b * self.w * np.cos(self.w * t + self.c)

    def qdd(self, t):
        return -self.b * self.w**2 * np.sin(self.w * t + self.c)


def _trajectories(n=4):
    rng = np.random.default_rng(RNG_SEED)
    return [SmoothTrajectory(rng) for _ in range(n)]


_IDS = [f"traj{i}" for i in range(4)]


def _own_frame_omega(rfun, t, h=1e-5):
    """vee(R^T dR/dt) by central differences: the angular velocity in the moving frame."""
    r_dot = (rfun(t + h) - rfun(t - h)) / (2 * h)
    return _vee(rfun(t).T @ r_dot)


# ----------------------------------------------------------------------------------------------
# Our kinematics


@pytest.mark.parametrize("rot", [kin.rot_x, kin.rot_y, kin.rot_z])
def test_rotation_matrices_are_proper_orthonormal(rot):
    for a in np.random.default_rng(RNG_SEED).uniform(-7, 7, 20):
        r = rot(a)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-15)
        assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-14)


def test_rotations_are_right_handed():
    ex, ey, ez = np.eye(3)
    np.testing.assert_allclose(kin.rot_x(np.pi / 2) @ ey, ez, atol=1e-15)
    np.testing.assert_allclose(kin.rot_y(np.pi / 2) @ ez, ex, atol=1e-15)
    np.testing.assert_allclose(kin.rot_z(np.pi / 2) @ ex, ey, atol=1e-15)


def test_orientation_is_the_product_and_ring_orientations_chain():
    rng = np.random.default_rng(RNG_SEED)
    for q in rng.uniform(-4, 4, (20, 3)):
        (ct, cp, cf), (st, sp, sf) = np.cos(q), np.sin(q)
        rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
        ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        rz = np.array([[cf, -sf, 0], [sf, cf, 0], [0, 0, 1]])
        np.testing.assert_allclose(kin.orientation(q), rx @ ry @ rz, atol=1e-15)
        r_bo, r_bm, r_bi = kin.ring_orientations(q)
        np.testing.assert_allclose(r_bo, rx, atol=1e-15)
        np.testing.assert_allclose(r_bm, rx @ ry, atol=1e-15)
        np.testing.assert_allclose(r_bi, rx @ ry @ rz, atol=1e-15)


def test_batched_jacobians_equal_finite_differences_of_the_orientation():
    """The batch path (leading axes) against vee(R^T dR) of the rotation product itself."""
    rng = np.random.default_rng(RNG_SEED + 1)
    q, qd = rng.uniform(-4, 4, (2, 5, 3)), rng.uniform(-2, 2, (2, 5, 3))
    s = kin.velocity_jacobians(q)
    assert s.shape == (2, 5, 3, 3, 3)
    for idx in np.ndindex(2, 5):
        def r_of(t, idx=idx):
            a = q[idx] + t * qd[idx]
            return kin.rot_x(a[0]) @ kin.rot_y(a[1]) @ kin.rot_z(a[2])
        np.testing.assert_allclose(s[idx][2] @ qd[idx], _own_frame_omega(r_of, 0.0),
                                   atol=1e-7, rtol=0)


@pytest.mark.parametrize("traj", _trajectories(), ids=_IDS)
def test_angular_velocity_equals_finite_difference_of_ring_orientations(traj):
    for t in np.linspace(0.0, 3.0, 7):
        w = kin.angular_velocities(traj.q(t), traj.qd(t))
        for k in range(3):
            w_fd = _own_frame_omega(lambda s, k=k: kin.ring_orientations(traj.q(s))[k], t)
            np.testing.assert_allclose(w[k], w_fd, atol=1e-7, rtol=0)
        np.testing.assert_allclose(
            w, np.einsum("kij,j->ki", kin.velocity_jacobians(traj.q(t)), traj.qd(t)), atol=1e-15
        )


@pytest.mark.parametrize("traj", _trajectories(), ids=_IDS)
def test_angular_acceleration_equals_finite_difference_of_angular_velocity(traj):
    h = 1e-5
    for t in np.linspace(0.0, 3.0, 7):
        a = kin.angular_accelerations(traj.q(t), traj.qd(t), traj.qdd(t))
        w_plus = kin.angular_velocities(traj.q(t + h), traj.qd(t + h))
        w_minus = kin.angular_velocities(traj.q(t - h), traj.qd(t - h))
        np.testing.assert_allclose(a, (w_plus - w_minus) / (2 * h), atol=1e-7, rtol=0)


def test_joint_axes_base():
    rng = np.random.default_rng(RNG_SEED)
    for q in rng.uniform(-4, 4, (20, 3)):
        th, ps, _ = q
        expected = np.array(
            [
                [1.0, 0.0, 0.0],  # base x, fixed
                [0.0, np.cos(th), np.sin(th)],  # Rx(theta) e_y
                [np.sin(ps), -np.sin(th) * np.cos(ps), np.cos(th) * np.cos(ps)],  # Rx Ry e_z
            ]
        )
        np.testing.assert_allclose(kin.joint_axes_base(q), expected, atol=1e-15)


@pytest.mark.parametrize("traj", _trajectories(2), ids=_IDS[:2])
def test_base_frame_angular_velocity_is_sum_of_joint_axes_times_rates(traj):
    for t in np.linspace(0.0, 2.0, 5):
        q, qd = traj.q(t), traj.qd(t)
        r = kin.orientation
        w_base_fd = _vee(((r(traj.q(t + 1e-5)) - r(traj.q(t - 1e-5))) / 2e-5) @ r(q).T)
        np.testing.assert_allclose(kin.joint_axes_base(q).T @ qd, w_base_fd, atol=1e-7)


# ----------------------------------------------------------------------------------------------
# The thesis' Eq. 4.10-4.28 against ours


def test_thesis_projection_matrices_4_10_to_4_12():
    """Eq. 4.10 is the projection of a right-hand rotation (the transpose of ours); Eq. 4.11 and
    4.12 are our rotation matrices themselves, i.e. projections of LEFT-hand rotations."""
    rng = np.random.default_rng(RNG_SEED)
    for q in rng.uniform(-3, 3, (10, 3)):
        th, ps, ph = q
        r_bo, r_om, r_mi = te.projection_matrices(q)
        np.testing.assert_allclose(r_bo, kin.rot_x(th).T, atol=1e-15)  # right-handed
        np.testing.assert_allclose(r_om, kin.rot_y(ps), atol=1e-15)  # = rot_y(-psi).T
        np.testing.assert_allclose(r_om, kin.rot_y(-ps).T, atol=1e-15)
        np.testing.assert_allclose(r_mi, kin.rot_z(ph), atol=1e-15)  # = rot_z(-phi).T
        np.testing.assert_allclose(r_mi, kin.rot_z(-ph).T, atol=1e-15)
        # Not the transposes of right-hand rotations by psi and phi (failing-if-fixed):
        assert not np.allclose(r_om, kin.rot_y(ps).T)
        assert not np.allclose(r_mi, kin.rot_z(ph).T)


#: The odd-parity sign maps: each relates the thesis' kinematics to ours (all four are
#: equivalent; with diagonal inertias the maps of even parity are symmetries of our model).
ODD_MAPS = [np.array(s, dtype=float) for s in itertools.product([1, -1], repeat=3)
            if np.prod(s) < 0]


@pytest.mark.parametrize("traj", _trajectories(), ids=_IDS)
def test_thesis_angular_velocities_4_22_to_4_24_are_ours_under_sign_map(traj):
    """Thesis Omega = ours with psi -> -psi (q and qd) and the y components negated; the same
    as minus ours with every angle reversed. With no sign map they differ."""
    s = te.SIGN_TO_OURS
    np.testing.assert_array_equal(s, [1.0, -1.0, 1.0])
    for t in np.linspace(0.0, 3.0, 7):
        q, qd = traj.q(t), traj.qd(t)
        w_t = te.angular_velocities(q, qd)
        np.testing.assert_allclose(w_t, kin.angular_velocities(s * q, s * qd) * [1, -1, 1],
                                   atol=1e-14)
        np.testing.assert_allclose(w_t, -kin.angular_velocities(-q, -qd), atol=1e-14)
        np.testing.assert_allclose(w_t, kin.angular_velocities(q * [1, 1, -1], qd * [1, 1, -1])
                                   * [1, 1, -1], atol=1e-14)
        # Every odd map matches up to component signs; the identity does not.
        for m in ODD_MAPS:
            np.testing.assert_allclose(np.abs(w_t), np.abs(kin.angular_velocities(m * q, m * qd)),
                                       atol=1e-14)
        assert not np.allclose(np.abs(w_t), np.abs(kin.angular_velocities(q, qd)), atol=1e-6)


@pytest.mark.parametrize("traj", _trajectories(), ids=_IDS)
def test_thesis_omegas_are_not_those_of_its_own_matrices(traj):
    """Inconsistency of Eq. 4.19-4.24 with Eq. 4.10-4.12 (failing-if-fixed): the angular
    velocity of the thesis' own orientation ``(R_MI R_OM R_BO)^T`` has the theta' terms of
    Eq. 4.23-4.24 but the psi' and phi' terms with the opposite sign (the matrices are left-hand
    rotations in psi and phi, the recursion adds right-hand rates)."""
    for t in np.linspace(0.0, 3.0, 7):
        q, qd = traj.q(t), traj.qd(t)

        def r_thesis(s, idx):
            r_bo, r_om, r_mi = te.projection_matrices(traj.q(s))
            return [r_bo.T, (r_om @ r_bo).T, (r_mi @ r_om @ r_bo).T][idx]

        w_t = te.angular_velocities(q, qd)
        for k in (1, 2):
            w_own = _own_frame_omega(lambda s, k=k: r_thesis(s, k), t)
            assert not np.allclose(w_t[k], w_own, atol=1e-3)  # published != own matrices
            # flipping the signs of psi' and phi' in Eq. 4.23-4.24 gives the own-matrix omega
            np.testing.assert_allclose(te.angular_velocities(q, qd * [1, -1, -1])[k], w_own,
                                       atol=1e-7)
            # and that is ours with psi and phi reversed (left-hand rotations)
            np.testing.assert_allclose(w_own, kin.angular_velocities(q * [1, -1, -1],
                                                                     qd * [1, -1, -1])[k],
                                       atol=1e-7)
        np.testing.assert_allclose(w_t[0], _own_frame_omega(lambda s: r_thesis(s, 0), t),
                                   atol=1e-7)  # the outer ring (Eq. 4.10, 4.22) is consistent


@pytest.mark.parametrize("traj", _trajectories(), ids=_IDS)
def test_thesis_angular_accelerations_4_26_to_4_28(traj):
    """Eq. 4.26-4.28 are the time derivatives of Eq. 4.22-4.24, except the z row of Eq. 4.28,
    which prints psi'' where phi'' belongs (failing-if-fixed). Mapped to ours like Omega."""
    s = te.SIGN_TO_OURS
    h = 1e-5
    for t in np.linspace(0.0, 3.0, 7):
        q, qd, qdd = traj.q(t), traj.qd(t), traj.qdd(t)
        a_t = te.angular_accelerations(q, qd, qdd)
        a_fd = (te.angular_velocities(traj.q(t + h), traj.qd(t + h))
                - te.angular_velocities(traj.q(t - h), traj.qd(t - h))) / (2 * h)
        np.testing.assert_allclose(a_t[:2], a_fd[:2], atol=1e-7)
        np.testing.assert_allclose(a_t[2, :2], a_fd[2, :2], atol=1e-7)
        assert a_t[2, 2] != pytest.approx(a_fd[2, 2], abs=1e-3)  # the typo
        assert a_t[2, 2] - a_fd[2, 2] == pytest.approx(qdd[1] - qdd[2], abs=1e-7)
        a_ours = kin.angular_accelerations(s * q, s * qd, s * qdd) * [1, -1, 1]
        np.testing.assert_allclose(a_t[:2], a_ours[:2], atol=1e-13)
        np.testing.assert_allclose(a_t[2, :2], a_ours[2, :2], atol=1e-13)
        assert a_t[2, 2] - a_ours[2, 2] == pytest.approx(qdd[1] - qdd[2], abs=1e-12)
