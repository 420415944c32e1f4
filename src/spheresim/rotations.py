"""Rotations in 3-D: the exponential and logarithm maps of SO(3), the minimal rotation that turns
one direction towards another, and the angle between two vectors.

Each law is written once, as a compiled function that fills a given buffer (``*_into``, no
allocation: the cueing steps call them per sample); :func:`exp_so3` and :func:`log_so3` apply
the same laws over any leading axes (a flight's samples at once) for the sources. Matrices map
the rotated frame's coordinates to the fixed frame's (``v_fixed = R v_rotated``); a rotation
vector ``w`` (rad) is the axis times the angle, right-handed.

Why not :class:`scipy.spatial.transform.Rotation`: it is the tests' reference, but a call costs
~10 us of Python, more than the whole compiled cueing step that needs several of these.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = [
    "angle_between",
    "exp_so3",
    "exp_so3_into",
    "log_so3",
    "log_so3_into",
    "minimal_rotation",
    "minimal_rotation_into",
]

#: Below this angle (rad) the maps use their Taylor series (the closed forms lose digits).
_SMALL = 1e-4
#: Within this of pi (rad) the logarithm takes the axis from the symmetric part of R (the
#: antisymmetric part, sin(angle) times the axis, vanishes there).
_NEAR_PI = 1e-3


@nb.njit(cache=True)
def exp_so3_into(w, R):
    """Rotation matrix of the rotation vector ``w`` (3,) (rad) into ``R`` (3, 3), Rodrigues'
    formula ``I + a W + b W^2`` (``W`` the cross-product matrix of ``w``)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < _SMALL:  # sin(th)/th and (1 - cos th)/th^2 to O(th^6)
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    x, y, z = w[0], w[1], w[2]
    # W^2 = w w^T - th^2 I
    R[0, 0] = 1.0 + b * (x * x - th2)
    R[1, 1] = 1.0 + b * (y * y - th2)
    R[2, 2] = 1.0 + b * (z * z - th2)
    R[0, 1] = -a * z + b * x * y
    R[1, 0] = a * z + b * x * y
    R[0, 2] = a * y + b * x * z
    R[2, 0] = -a * y + b * x * z
    R[1, 2] = -a * x + b * y * z
    R[2, 1] = a * x + b * y * z


@nb.njit(cache=True)
def log_so3_into(R, w):
    """Rotation vector (rad, angle in [0, pi]) of the rotation matrix ``R`` (3, 3) into ``w``
    (3,); accurate near 0 and near pi."""
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    v0 = 0.5 * (R[2, 1] - R[1, 2])
    v1 = 0.5 * (R[0, 2] - R[2, 0])
    v2 = 0.5 * (R[1, 0] - R[0, 1])  # sin(angle) times the axis
    s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    th = math.atan2(s, c)
    if th < _SMALL:
        k = 1.0 + th * th / 6.0
    elif th < math.pi - _NEAR_PI:
        k = th / s
    else:
        # (R + R^T)/2 - cos(th) I = (1 - cos th) a a^T: its largest diagonal entry's row is
        # the best-conditioned multiple of the axis a; the antisymmetric part gives its sign.
        best, i = -1.0, 0
        for j in range(3):
            if R[j, j] - c > best:
                best, i = R[j, j] - c, j
        a0 = 0.5 * (R[i, 0] + R[0, i]) - (c if i == 0 else 0.0)
        a1 = 0.5 * (R[i, 1] + R[1, i]) - (c if i == 1 else 0.0)
        a2 = 0.5 * (R[i, 2] + R[2, i]) - (c if i == 2 else 0.0)
        n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if a0 * v0 + a1 * v1 + a2 * v2 < 0.0:
            n = -n
        w[0], w[1], w[2] = a0 / n * th, a1 / n * th, a2 / n * th
        return
    w[0], w[1], w[2] = v0 * k, v1 * k, v2 * k


@nb.njit(cache=True)
def angle_between(a, b):
    """Angle (rad, [0, pi]) between the 3-vectors ``a`` and ``b``; accurate near 0 and pi."""
    c0 = a[1] * b[2] - a[2] * b[1]
    c1 = a[2] * b[0] - a[0] * b[2]
    c2 = a[0] * b[1] - a[1] * b[0]
    return math.atan2(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2),
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


@nb.njit(cache=True)
def minimal_rotation_into(a, b, angle, R):
    """Rotation by ``angle`` (rad) about the axis ``a x b`` (``a``, ``b`` unit 3-vectors) into
    ``R`` (3, 3): it turns ``a`` towards ``b`` along their great circle. For (anti)parallel
    vectors any axis perpendicular to ``a`` serves."""
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:  # a x e_x, or a x e_z if a is near e_x
        x, y, z = 0.0, a[2], -a[1]
        n = math.sqrt(y * y + z * z)
        if n < 0.5:
            x, y, z = a[1], -a[0], 0.0
            n = math.sqrt(x * x + y * y)
    w = np.empty(3)
    w[0], w[1], w[2] = x / n * angle, y / n * angle, z / n * angle
    exp_so3_into(w, R)


@nb.njit(cache=True)
def _exp_rows(w, R):
    for k in range(w.shape[0]):
        exp_so3_into(w[k], R[k])


@nb.njit(cache=True)
def _log_rows(R, w):
    for k in range(R.shape[0]):
        log_so3_into(R[k], w[k])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors ``w`` (rad), shape ``S + (3,)`` -> ``S + (3, 3)``."""
    w = np.asarray(w, dtype=float)
    flat = np.ascontiguousarray(w.reshape(-1, 3))
    R = np.empty((flat.shape[0], 3, 3))
    _exp_rows(flat, R)
    return R.reshape(w.shape[:-1] + (3, 3))


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (rad, angle in [0, pi]) of rotation matrices ``R``, shape
    ``S + (3, 3)`` -> ``S + (3,)``."""
    R = np.asarray(R, dtype=float)
    flat = np.ascontiguousarray(R.reshape(-1, 3, 3))
    w = np.empty((flat.shape[0], 3))
    _log_rows(flat, w)
    return w.reshape(R.shape[:-2] + (3,))


def minimal_rotation(a: np.ndarray, b: np.ndarray, angle: float) -> np.ndarray:
    """The rotation matrix of :func:`minimal_rotation_into`, a new (3, 3) array."""
    R = np.empty((3, 3))
    minimal_rotation_into(np.asarray(a, dtype=float), np.asarray(b, dtype=float), float(angle),
                          R)
    return R
