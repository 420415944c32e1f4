"""The control laws, written once: state feedback with feed-forward (pole placement, LQR), LQI
with back-calculation anti-windup, computed torque with its inner current loop.

Each law is a numba function on explicit arrays: the controller's constant parameters (one row
of :data:`CONTROLLER`, validated by :meth:`~spheresim.blocks.Layout.pack` when the block is
built), its state (a row of :data:`CONTROLLER_STATE`, changed in place) and one controller
period. :func:`control_step` dispatches on the row's ``kind``, so that the batch engine can run
a batch of different controllers in one compiled loop. The laws are inlined into it
(``inline="always"``): a function call per law and tick cost the single-threaded batch loop
5-9 % (measured against the earlier monolithic step on this 2-core machine).

The Python blocks (:class:`~spheresim.control.state_feedback.StateFeedback`,
:class:`~spheresim.control.state_feedback.IntegralStateFeedback`,
:class:`~spheresim.control.computed_torque.ComputedTorque`) are thin :class:`ControllerBlock`
s: they design and pack their row once at construction and call :func:`control_step` per
``step``; the batch engine (:mod:`spheresim.pipeline.batch`), ``fly`` and the real-time loop
call the same function on the same row.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..blocks import Field, Layout
from ..model.actuators import (
    ACTUATOR,
    command_clip,
    command_for_current,
    current_for_ring_torque,
    current_limit,
)
from ..model.kernel import (
    N_PARAMS,
    PLANT,
    actuator_offset,
    damping,
    home_inertia,
    is_coupled,
    rigid_terms,
)

__all__ = ["CONTROLLER", "CONTROLLER_STATE", "KIND_COMPUTED_TORQUE", "KIND_LQI",
           "KIND_STATE_FEEDBACK", "N_CONTROLLER", "N_CONTROLLER_STATE", "CompiledController",
           "ControllerBlock", "clip", "computed_torque_step", "control_step", "feedforward",
           "lqi_step", "state_feedback_step"]

#: Kinds of control law (the ``kind`` field).
KIND_STATE_FEEDBACK, KIND_LQI, KIND_COMPUTED_TORQUE = 0, 1, 2

#: The controller row. The feed-forward and the computed-torque law run on the controller's
#: model of the machine, a packed plant row (:data:`spheresim.model.kernel.PLANT`) inside it.
CONTROLLER = Layout("controller", [
    Field("kind", unit="-", doc="0 state feedback (PP, LQR), 1 LQI, 2 computed torque",
          lower=0, upper=2),
    Field("gains", 12, "-", "state-feedback gains per axis (3 x 4, row-major: angle, rate, "
          "current, integral); command units per rad, rad/s, A, rad s"),
    Field("feedforward", unit="-", doc="1: feed-forward of the reference through the model",
          lower=0, upper=1),
    Field("has_command_limit", unit="-", doc="1: the controller clips its own command",
          lower=0, upper=1),
    Field("command_limit", 3, "V or A", "its command limit per axis", lower=0),
    Field("tracking_time", unit="s", doc="LQI back-calculation tracking time", lower=0),
    Field("kd", unit="1/s", doc="computed torque: rate-error gain"),
    Field("kp", unit="1/s^2", doc="computed torque: angle-error gain"),
    Field("ki", unit="1/s^3", doc="computed torque: integral gain"),
    Field("kc", unit="rad/s", doc="computed torque: current-loop gain"),
    Field("model", 1, "", "the controller's model of the machine", sub=PLANT),
])
N_CONTROLLER = len(CONTROLLER)

#: The controller's state, changed in place by each step (zeros: a fresh controller).
CONTROLLER_STATE = Layout("controller_state", [
    Field("integral", 3, "rad s", "integral of the angle error (LQI: of q - r, with the "
          "back-calculation; computed torque: of r - q while the drive is not saturated)"),
    Field("current_demand", 3, "A", "computed torque: the previous period's current demand"),
    Field("has_previous", unit="-", doc="computed torque: 1 once a current demand exists",
          lower=0, upper=1),
])
N_CONTROLLER_STATE = len(CONTROLLER_STATE)

_C_KIND = CONTROLLER.offset("kind")
_C_K = CONTROLLER.offset("gains")
_C_FF = CONTROLLER.offset("feedforward")
_C_HAS_VL = CONTROLLER.offset("has_command_limit")
_C_VL = CONTROLLER.offset("command_limit")
_C_TT = CONTROLLER.offset("tracking_time")
_C_KD, _C_KP = CONTROLLER.offset("kd"), CONTROLLER.offset("kp")
_C_KI, _C_KC = CONTROLLER.offset("ki"), CONTROLLER.offset("kc")
_C_MODEL = CONTROLLER.offset("model")
_S_Z = CONTROLLER_STATE.offset("integral")
_S_ID = CONTROLLER_STATE.offset("current_demand")
_S_HAS = CONTROLLER_STATE.offset("has_previous")
_A_N, _A_KT = ACTUATOR.offset("gear_ratio"), ACTUATOR.offset("torque_constant")


@nb.njit(cache=True, inline="always")
def clip(u, lim):
    """``u`` clipped to ``[-lim, lim]``."""
    return min(max(u, -lim), lim)


@nb.njit(cache=True, inline="always")
def feedforward(m, j, qd_r, qdd_r):
    """Inverse of axis ``j``'s linear model (thesis Eq. 5.23) in the model row ``m``
    (:data:`~spheresim.model.kernel.PLANT`): the current (A) that makes the axis follow a
    reference rate ``qd_r`` (rad/s) and acceleration ``qdd_r`` (rad/s²),
    ``i_ff = (J_eq qdd_r + b qd_r) / (n Kt)``, and the actuator's static command for it (V or
    A; the inductive/lag term neglected: a DC motor's ``R i_ff + n Ke qd_r``, a servo drive's
    ``i_ff``). Returns ``(i_ff, u_ff)``; zero for a bare step."""
    ao = actuator_offset(j)
    i_ff = (home_inertia(m, j) * qdd_r + damping(m, j) * qd_r) / (m[ao + _A_N] * m[ao + _A_KT])
    return i_ff, command_for_current(m, ao, i_ff, 0.0, i_ff, qd_r, 0.0)


@nb.njit(cache=True, inline="always")
def state_feedback_step(c, x, rq, rqd, rqdd, v):
    """State feedback (thesis Fig. 5.3) into ``v`` (3,): per axis
    ``u = k1 (r - q) + k2 (r' - q') + k3 (i_ff - i) + u_ff``, clipped to the command limit if
    the row has one. Stateless."""
    m = c[_C_MODEL:_C_MODEL + N_PARAMS]
    for j in range(3):
        i_ff, u_ff = feedforward(m, j, rqd[j], rqdd[j]) if c[_C_FF] != 0.0 else (0.0, 0.0)
        k = _C_K + 4 * j
        u = (c[k] * (rq[j] - x[j]) + c[k + 1] * (rqd[j] - x[3 + j])
             + c[k + 2] * (i_ff - x[6 + j]) + u_ff)
        v[j] = clip(u, c[_C_VL + j]) if c[_C_HAS_VL] != 0.0 else u


@nb.njit(cache=True, inline="always")
def lqi_step(c, x, rq, rqd, rqdd, dt, s, v):
    """LQI into ``v`` (3,): per axis ``u = u_ff - K [q - r, q' - r', i - i_ff, z]``, clipped to
    the command limit; the integrator ``z`` (state ``integral``) advances by forward Euler,
    ``z += dt (e + (u - u_sat) / (k4 T_t))`` with ``e = q - r``: back-calculation, which drives
    ``z`` back while the drive saturates so that ``u`` settles ``k4 T_t |e|`` beyond the limit
    instead of winding up (``T_t`` the tracking time)."""
    m = c[_C_MODEL:_C_MODEL + N_PARAMS]
    for j in range(3):
        i_ff, u_ff = feedforward(m, j, rqd[j], rqdd[j]) if c[_C_FF] != 0.0 else (0.0, 0.0)
        k = _C_K + 4 * j
        e = x[j] - rq[j]
        u = u_ff - (c[k] * e + c[k + 1] * (x[3 + j] - rqd[j]) + c[k + 2] * (x[6 + j] - i_ff)
                    + c[k + 3] * s[_S_Z + j])
        u_sat = clip(u, c[_C_VL + j])
        s[_S_Z + j] += dt * (e + (u - u_sat) / (c[k + 3] * c[_C_TT]))
        v[j] = u_sat


@nb.njit(cache=True, inline="always")
def computed_torque_step(c, x, rq, rqd, rqdd, dt, s, v):
    """Computed torque into ``v`` (3,) (see :mod:`spheresim.control.computed_torque`): the
    outer PID's acceleration ``a``, the model's inverse dynamics ``tau = (M + n^2 J_r) a + h +
    G + D q'`` (each ring alone at its home inertia when the model is uncoupled), the current
    demand ``i_d`` (clipped to the current limit) and the inner current loop's command, clipped
    by the drive. The integral of ``r - q`` advances only while neither the command nor the
    current demand is at its limit (conditional integration)."""
    m = c[_C_MODEL:_C_MODEL + N_PARAMS]
    kd, kp, ki, kc = c[_C_KD], c[_C_KP], c[_C_KI], c[_C_KC]
    a0 = rqdd[0] + kd * (rqd[0] - x[3]) + kp * (rq[0] - x[0]) + ki * s[_S_Z]
    a1 = rqdd[1] + kd * (rqd[1] - x[4]) + kp * (rq[1] - x[1]) + ki * s[_S_Z + 1]
    a2 = rqdd[2] + kd * (rqd[2] - x[5]) + kp * (rq[2] - x[2]) + ki * s[_S_Z + 2]
    if is_coupled(m):
        m00, m01, m02, m11, m12, m22, h0, h1, h2, g0, g1, g2 = rigid_terms(
            m, x[0], x[1], x[2], x[3], x[4], x[5])
        tau0 = m00 * a0 + m01 * a1 + m02 * a2 + h0 + g0
        tau1 = m01 * a0 + m11 * a1 + m12 * a2 + h1 + g1
        tau2 = m02 * a0 + m12 * a1 + m22 * a2 + h2 + g2
    else:
        tau0, tau1, tau2 = home_inertia(m, 0) * a0, home_inertia(m, 1) * a1, home_inertia(m, 2) * a2
    first = s[_S_HAS] == 0.0
    for j in range(3):
        tau = (tau0 if j == 0 else (tau1 if j == 1 else tau2)) + damping(m, j) * x[3 + j]
        ao = actuator_offset(j)
        i_d = current_for_ring_torque(m, ao, tau)
        di_d = 0.0 if first else (i_d - s[_S_ID + j]) / dt
        s[_S_ID + j] = i_d
        u = command_for_current(m, ao, i_d, di_d, x[6 + j], x[3 + j], kc)
        u_sat = command_clip(m, ao, u)
        if u_sat == u and abs(i_d) < current_limit(m, ao):
            s[_S_Z + j] += dt * (rq[j] - x[j])
        v[j] = u_sat
    s[_S_HAS] = 1.0


@nb.njit(cache=True)
def control_step(c, x, rq, rqd, rqdd, dt, s, v):
    """One controller period of the row ``c`` (:data:`CONTROLLER`): the actuators' commands (V
    or A per axis) into ``v`` (3,) for the plant state ``x`` (9,: angles rad, rates rad/s,
    currents A) and the reference ``rq``, ``rqd``, ``rqdd`` (3,: rad, rad/s, rad/s²) held over
    the period ``dt`` (s); ``s`` the controller's state (:data:`CONTROLLER_STATE`)."""
    kind = c[_C_KIND]
    if kind == KIND_STATE_FEEDBACK:
        state_feedback_step(c, x, rq, rqd, rqdd, v)
    elif kind == KIND_LQI:
        lqi_step(c, x, rq, rqd, rqdd, dt, s, v)
    else:
        computed_torque_step(c, x, rq, rqd, rqdd, dt, s, v)


def _vec3(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


class ControllerBlock:
    """A controller block: its packed row (:data:`CONTROLLER`, constant), its state
    (:data:`CONTROLLER_STATE`) and :func:`control_step`.

    ``step(t, x, ref, dt) -> commands`` and ``reset()`` are the interface the single-run
    simulation, ``fly``'s readable oracle and the real-time loop use; ``row`` is what the batch
    engine packs. Subclasses design the gains and pack the row once, at construction (their
    attributes are then fixed).
    """

    def __init__(self, row: np.ndarray, *, name: str) -> None:
        if np.shape(row) != (N_CONTROLLER,):
            raise ValueError(f"controller row has shape {np.shape(row)}; "
                             f"expected ({N_CONTROLLER},)")
        self.name = name
        self.row = np.ascontiguousarray(row, dtype=float)
        self.state = np.zeros(N_CONTROLLER_STATE)
        self._sealed = True

    def __setattr__(self, key: str, value) -> None:
        # The row is packed once: a design attribute changed afterwards (gains, model, limits)
        # would silently not reach the law. Build a new block instead. (New attributes, e.g. a
        # test's wrapper around ``step``, stay allowed.)
        if getattr(self, "_sealed", False) and key in self.__dict__ and key != "name":
            raise AttributeError(f"{type(self).__name__}.{key} is fixed when the controller is "
                                 "built (its packed row would not follow); build a new one")
        object.__setattr__(self, key, value)

    def reset(self) -> None:
        """Clear the controller's state (integrators, current-demand history)."""
        self.state[:] = 0.0

    def step(self, t: float, x: np.ndarray, ref, dt: float) -> np.ndarray:
        """The actuators' commands (3,: V for DC motors, A for servo drives) for the plant
        state ``x`` (9,) and ``ref`` (``q``, ``qd``, ``qdd``: rad, rad/s, rad/s²), ``dt`` (s)
        the controller period. ``t`` (s) is not used by these laws (time-invariant)."""
        v = np.empty(3)
        control_step(self.row, _vec3(x), _vec3(ref.q), _vec3(ref.qd), _vec3(ref.qdd),
                     float(dt), self.state, v)
        return v


class CompiledController(ControllerBlock):
    """A second instance of a controller block, with its own state and the same row (every
    controller block is compiled; the real-time loop keeps its own copy this way)."""

    def __init__(self, controller: ControllerBlock) -> None:
        super().__init__(controller.row, name=controller.name)
