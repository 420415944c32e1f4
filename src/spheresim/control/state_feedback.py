"""Per-axis state feedback on (angle, rate, current): the thesis' controllers (Fig. 5.3), and
the same with integral action and anti-windup (LQI).

The blocks here design nothing and compute nothing per step: they take the gains
(:mod:`spheresim.control.design`), validate and pack them once into a controller row, and step
the one compiled law (:func:`spheresim.control.compiled.state_feedback_step`,
:func:`~spheresim.control.compiled.lqi_step`).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..model.kernel import N_PARAMS, pack
from .compiled import (
    CONTROLLER,
    KIND_LQI,
    KIND_STATE_FEEDBACK,
    ControllerBlock,
)
from .design import AxisDesign

__all__ = ["AxisFeedforward", "IntegralStateFeedback", "StateFeedback"]


class AxisFeedforward:
    """The model a controller's feed-forward believes in: the inverse of the per-axis linear
    model (Eq. 5.23), ``i_ff = (J_eq qdd_r + b qd_r) / (n Kt)`` and the actuator's static
    command for it (a DC motor's ``V_ff = R i_ff + n Ke qd_r``, a servo drive's ``i_ff``);
    the law is :func:`spheresim.control.compiled.feedforward`. Zero for a bare step, so the
    thesis' controllers are unchanged in its scenario.

    ``plant`` is the :class:`~spheresim.model.plant.Plant` of ``machine``; ``row`` its packed
    plant row (:data:`spheresim.model.kernel.PLANT`), which the controller rows carry."""

    def __init__(self, machine) -> None:
        from ..model.plant import Plant

        self.plant = Plant.from_machine(machine)
        self.row = pack(self.plant)


def _gain_matrix(designs: dict[str, AxisDesign], n: int) -> np.ndarray:
    from ..model.machine import AXES

    k = np.array([designs[a].K for a in AXES], dtype=float)
    if k.shape != (3, n):
        raise ValueError(f"gains have shape {k.shape}; expected (3, {n})")
    return k


def _row(kind: int, gains: np.ndarray, *, command_limit, feedforward: AxisFeedforward | None,
         tracking_time_s: float = 0.0) -> np.ndarray:
    k = np.zeros((3, 4))
    k[:, :gains.shape[1]] = gains
    return CONTROLLER.pack(
        kind=kind, gains=k.ravel(), feedforward=0.0 if feedforward is None else 1.0,
        has_command_limit=0.0 if command_limit is None else 1.0,
        command_limit=np.zeros(3) if command_limit is None else command_limit,
        tracking_time=tracking_time_s, kd=0.0, kp=0.0, ki=0.0, kc=0.0,
        model=np.zeros(N_PARAMS) if feedforward is None else feedforward.row)


class StateFeedback(ControllerBlock):
    """``u_j = k1 (r_j - q_j) + k2 (r'_j - q'_j) + k3 (i_ff,j - i_j) + V_ff,j`` per axis
    (thesis Fig. 5.3: the reference enters through ``k1``, which gives zero steady-state error
    on this type-1 plant). With a ``feedforward`` the reference's rate and acceleration are
    followed without lag; for a bare step (zero rate and acceleration) it adds nothing.

    ``voltage_limit`` is the command limit per axis (V for a DC motor, A for a servo drive);
    None: the controller does not clip (the drive does).
    """

    def __init__(self, designs: dict[str, AxisDesign], *, name: str = "state-feedback",
                 voltage_limit: np.ndarray | None = None,
                 feedforward: AxisFeedforward | None = None) -> None:
        self.K = _gain_matrix(designs, 3)
        self.voltage_limit = voltage_limit
        self.feedforward = feedforward
        super().__init__(_row(KIND_STATE_FEEDBACK, self.K, command_limit=voltage_limit,
                              feedforward=feedforward), name=name)


class IntegralStateFeedback(ControllerBlock):
    """LQI: state feedback plus the integral of the angle error, ``u = -K [x - x_ref, z]`` with
    ``z' = q - r``. Anti-windup by back-calculation with tracking time ``tracking_time_s``
    (s): while the command exceeds the limit ``voltage_limit`` (V or A per axis), the
    integrator is driven back so that the unsaturated command returns towards the limit
    instead of winding up."""

    def __init__(self, designs: dict[str, AxisDesign], *, voltage_limit: np.ndarray,
                 name: str = "lqi", tracking_time_s: float = 0.05,
                 feedforward: AxisFeedforward | None = None) -> None:
        if not (isinstance(tracking_time_s, (int, float)) and tracking_time_s > 0):
            raise InputError(f"tracking_time_s = {tracking_time_s!r}; expected a positive "
                             "time (s)")
        self.K = _gain_matrix(designs, 4)
        if np.any(self.K[:, 3] == 0):
            raise InputError(f"LQI integral gains {self.K[:, 3].tolist()}; expected non-zero")
        self.voltage_limit = np.asarray(voltage_limit, dtype=float)
        self.tracking_time_s = float(tracking_time_s)
        self.feedforward = feedforward
        super().__init__(_row(KIND_LQI, self.K, command_limit=self.voltage_limit,
                              feedforward=feedforward, tracking_time_s=tracking_time_s),
                         name=name)
