"""Forward kinematics of the three nested rings (thesis Section 4.1; docs/conventions.md).

Joint angles ``q = (theta, psi, phi)`` (rad): the outer ring turns about base x, the middle about
outer y, the inner about middle z; positive angles are right-hand rotations. Matrices map child
coordinates to parent coordinates: ``R_BO = Rx(theta)``, ``R_OM = Ry(psi)``, ``R_MI = Rz(phi)``,
and the cockpit orientation is ``R_BI = Rx(theta) @ Ry(psi) @ Rz(phi)``. (The thesis'
"projection" matrices map the other way and are the transposes of these.)

Angular velocities and accelerations are those of each ring relative to the base, expressed in
the ring's own frame.

The two laws that run per step inside compiled code (the cockpit orientation and the inner
ring's velocity Jacobian) are written once, as compiled functions that fill a given buffer
(:func:`orientation_into`, :func:`inner_jacobian_into`); :func:`orientation` and
:func:`velocity_jacobians` of one configuration call them, and the compiled cueing laws call
them directly. The tests check them against the product of the elementary rotations and
against the sympy derivation. The inverse problem (orientation to continuous joint angles) lives in
:mod:`spheresim.model.inverse_kinematics`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = [
    "angular_accelerations",
    "angular_velocities",
    "inner_jacobian_into",
    "joint_axes_base",
    "orientation",
    "orientation_into",
    "ring_orientations",
    "rot_x",
    "rot_y",
    "rot_z",
    "velocity_jacobians",
]


def rot_x(a: float) -> np.ndarray:
    """Right-hand rotation by ``a`` (rad) about x, as a 3x3 matrix (child to parent)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Right-hand rotation by ``a`` (rad) about y, as a 3x3 matrix (child to parent)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Right-hand rotation by ``a`` (rad) about z, as a 3x3 matrix (child to parent)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@nb.njit(cache=True)
def orientation_into(q, R):
    """Cockpit orientation ``R_BI = Rx(theta) Ry(psi) Rz(phi)`` for joint angles ``q`` (3,)
    (rad) into ``R`` (3, 3), expanded (compiled; no allocation)."""
    ct, st = math.cos(q[0]), math.sin(q[0])
    cp, sp = math.cos(q[1]), math.sin(q[1])
    cf, sf = math.cos(q[2]), math.sin(q[2])
    R[0, 0], R[0, 1], R[0, 2] = cp * cf, -cp * sf, sp
    R[1, 0] = ct * sf + st * sp * cf
    R[1, 1] = ct * cf - st * sp * sf
    R[1, 2] = -st * cp
    R[2, 0] = st * sf - ct * sp * cf
    R[2, 1] = st * cf + ct * sp * sf
    R[2, 2] = ct * cp


@nb.njit(cache=True)
def inner_jacobian_into(q, S):
    """The inner ring's velocity Jacobian ``S_I(q)`` (``omega_I = S_I qd``, own frame) for joint
    angles ``q`` (3,) (rad) into ``S`` (3, 3) (compiled; no allocation; depends on psi, phi)."""
    cp, sp = math.cos(q[1]), math.sin(q[1])
    cf, sf = math.cos(q[2]), math.sin(q[2])
    S[0, 0], S[0, 1], S[0, 2] = cf * cp, sf, 0.0
    S[1, 0], S[1, 1], S[1, 2] = -sf * cp, cf, 0.0
    S[2, 0], S[2, 1], S[2, 2] = sp, 0.0, 1.0


def orientation(q: np.ndarray) -> np.ndarray:
    """Cockpit orientation ``R_BI = Rx(theta) Ry(psi) Rz(phi)`` for joint angles ``q`` (rad),
    a new (3, 3) array."""
    R = np.empty((3, 3))
    orientation_into(np.asarray(q, dtype=float), R)
    return R


def ring_orientations(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orientations ``(R_BO, R_BM, R_BI)`` of the outer, middle and inner ring in the base."""
    r_bo = rot_x(q[0])
    r_bm = r_bo @ rot_y(q[1])
    return r_bo, r_bm, r_bm @ rot_z(q[2])


def joint_axes_base(q: np.ndarray) -> np.ndarray:
    """Unit joint axes in base coordinates, rows (outer x, middle y, inner z), shape (3, 3)."""
    r_bo, r_bm, _ = ring_orientations(q)
    return np.array([r_bo[:, 0], r_bo[:, 1], r_bm[:, 2]])


def velocity_jacobians(q: np.ndarray) -> np.ndarray:
    """Matrices ``S_k(q)`` with ``omega_k = S_k @ qd`` (own-frame angular velocity), (3, 3, 3).

    ``S[0]`` is the outer ring's, ``S[1]`` the middle's, ``S[2]`` the inner's. ``q`` may carry
    leading batch axes, ``(..., 3)``, giving ``(..., 3, 3, 3)``.
    """
    q = np.asarray(q, dtype=float)
    s = np.zeros((*q.shape[:-1], 3, 3, 3))
    s[..., 0, 0, 0] = 1.0  # the outer ring: theta' about its own x
    cp, sp = np.cos(q[..., 1]), np.sin(q[..., 1])
    s[..., 1, 0, 0], s[..., 1, 1, 1], s[..., 1, 2, 0] = cp, 1.0, sp
    if q.ndim == 1:  # one configuration: the compiled law
        inner_jacobian_into(q, s[2])
        return s
    flat = s.reshape(-1, 3, 3, 3)  # a batch: the same law per configuration, compiled loop
    _inner_jacobians(np.ascontiguousarray(q.reshape(-1, 3)), flat)
    return flat.reshape(s.shape)


@nb.njit(cache=True)
def _inner_jacobians(q, s):
    for k in range(q.shape[0]):
        inner_jacobian_into(q[k], s[k, 2])


def angular_velocities(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Angular velocity (rad/s) of each ring in its own frame, rows (outer, middle, inner).

    Built by the recursion ``omega_child = R_parent_child^T omega_parent + qd_j e_j``:
    ``omega_O = (th', 0, 0)``, ``omega_M = (cos(psi) th', psi', sin(psi) th')``,
    ``omega_I = (cos(phi)cos(psi) th' + sin(phi) psi', -sin(phi)cos(psi) th' + cos(phi) psi',
    sin(psi) th' + phi')``.
    """
    return velocity_jacobians(q) @ np.asarray(qd, dtype=float)


def angular_accelerations(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Angular acceleration (rad/s²) of each ring in its own frame, rows (outer, middle, inner).

    The derivative of the own-frame components of omega equals the own-frame components of the
    inertial angular acceleration (the omega x omega term vanishes), so this is ``S qdd + S' qd``.
    """
    _, psi, phi = q
    thd, psd, phd = qd
    cp, sp = np.cos(psi), np.sin(psi)
    cf, sf = np.cos(phi), np.sin(phi)
    # Time derivatives of the Jacobian entries that depend on q.
    ds_m = np.array([[-sp * psd, 0, 0], [0, 0, 0], [cp * psd, 0, 0]])
    ds_i = np.array(
        [
            [-sf * phd * cp - cf * sp * psd, cf * phd, 0],
            [-cf * phd * cp + sf * sp * psd, -sf * phd, 0],
            [cp * psd, 0, 0],
        ]
    )
    qd = np.asarray(qd, dtype=float)
    base = velocity_jacobians(q) @ np.asarray(qdd, dtype=float)
    base[1] += ds_m @ qd
    base[2] += ds_i @ qd
    return base
