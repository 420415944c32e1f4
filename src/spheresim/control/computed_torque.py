"""Computed torque: feedback linearisation of the full nonlinear model, through the motors.

Outer loop (per axis, linear): a desired acceleration from the reference's acceleration
feed-forward and a PID on the tracking error,

    a = qdd_r + kd (qd_r - qd) + kp (q_r - q) + ki int (q_r - q) dt.

Inverse dynamics of the controller's own model (which may be wrong, e.g. inertias 20 % off)
turns it into ring torques, ``tau = (M(q) + n^2 J_rotor) a + h(q, qd) + G(q) + D qd``, the gear
and motor constant into a current demand ``i_d = tau / (n Kt)``, and an inner current loop into
the actuator's command (:func:`spheresim.model.actuators.command_for_current`): a DC motor's
voltage ``V = R i_d + Ke n qd + L (di_d/dt + kc (i_d - i))``, a servo drive's current demand
``i_c = i_d + tau_i (di_d/dt + kc (i_d - i))``. The coupling torques between
the rings are thus cancelled by the model instead of being fought by the feedback.

The law is :func:`spheresim.control.compiled.computed_torque_step`; the block here derives
the gains from the settings and packs them with the model once.
"""

from __future__ import annotations

import math

import numpy as np

from ..model.kernel import pack
from ..model.plant import Plant
from .compiled import CONTROLLER, KIND_COMPUTED_TORQUE, ControllerBlock

__all__ = ["ComputedTorque"]


class ComputedTorque(ControllerBlock):
    """Computed-torque controller with an inner current loop.

    Parameters
    ----------
    model
        The controller's model of the machine (it need not equal the simulated plant).
    natural_frequency_rad_s, damping_ratio
        Outer-loop error dynamics ``s^2 + 2 zeta wn s + wn^2`` (times the integral pole).
    integral_rate_rad_s
        Integral pole ``s + ki_rate``; 0 disables the integrator.
    current_bandwidth_rad_s
        Inner current loop gain ``kc`` (rad/s).
    """

    def __init__(self, model: Plant, *, natural_frequency_rad_s: float = 12.0,
                 damping_ratio: float = 1.0, integral_rate_rad_s: float = 3.0,
                 current_bandwidth_rad_s: float = 400.0, name: str = "computed-torque") -> None:
        self.model = model
        wn, z, p = natural_frequency_rad_s, damping_ratio, integral_rate_rad_s
        # (s^2 + 2 z wn s + wn^2)(s + p) = s^3 + kd s^2 + kp s + ki
        self.kd = 2 * z * wn + p
        self.kp = wn**2 + 2 * z * wn * p
        self.ki = wn**2 * p
        self.kc = current_bandwidth_rad_s
        row = CONTROLLER.pack(
            kind=KIND_COMPUTED_TORQUE, gains=np.zeros(12), feedforward=0.0,
            has_command_limit=0.0, command_limit=np.zeros(3), tracking_time=0.0,
            kd=self.kd, kp=self.kp, ki=self.ki, kc=self.kc, model=pack(model))
        super().__init__(row, name=name)

    @staticmethod
    def error_poles(natural_frequency_rad_s: float, damping_ratio: float,
                    integral_rate_rad_s: float) -> np.ndarray:
        """Poles of the outer loop's error dynamics for these settings."""
        wn, z = natural_frequency_rad_s, damping_ratio
        root = complex(-z * wn, wn * math.sqrt(max(0.0, 1 - z * z)))
        return np.array([root, root.conjugate(), -integral_rate_rad_s])
