"""Build a named controller (and the reference model it tracks) for a machine."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.optimize import brentq

from ..errors import InputError
from ..model.machine import Machine
from ..model.plant import Plant
from .computed_torque import ComputedTorque
from .design import PoleSpec, design_lqi, design_lqr, design_pole_placement
from .reference import ReferenceModel, ShapedReference
from .registry import CONTROLLERS, controller_info
from .shaping import AxisLimits
from .state_feedback import AxisFeedforward, IntegralStateFeedback, StateFeedback

__all__ = ["CONTROLLERS", "build_computed_torque", "build_lqi", "build_lqr",
           "build_pole_placement", "make_controller", "triple_pole_for_settling"]


def triple_pole_for_settling(settling_time_s: float, threshold: float = 0.02) -> float:
    """Pole ``p`` (rad/s) of the critically damped reference ``p^3 / (s + p)^3`` whose step
    response enters and stays within ``threshold`` of its final value at ``settling_time_s``.
    (Monotonic, so the first entry into the band is the settling time.)"""
    # 1 - r(x) = e^-x (1 + x + x^2/2) with x = p t; solve for x at the band edge.
    x = brentq(lambda x: math.exp(-x) * (1 + x + x * x / 2) - threshold, 1e-6, 50.0)
    return x / settling_time_s


def _move_time_s(limits: AxisLimits, distance_rad: float = 1.0) -> np.ndarray:
    """Per axis, the time-optimal duration (s) of a rest-to-rest move of ``distance_rad`` under
    the rate and acceleration limits (triangle or trapezoid velocity profile)."""
    v, a = limits.rate_rad_s, limits.accel_rad_s2
    return np.where(v * v / a >= distance_rad, 2 * np.sqrt(distance_rad / a),
                    distance_rad / v + v / a)


def _smooth_reference(machine: Machine, spec: PoleSpec, dt_s: float) -> ShapedReference:
    """Shaping to what the machine can do, then, per axis, the critically damped third-order
    smoothing that lets a unit step settle within the spec's settling time with no overshoot
    (the smoothing gets what the axis' time-optimal move leaves of the settling time)."""
    limits = AxisLimits.from_machine(machine)
    budget = np.maximum(spec.settling_time_s - _move_time_s(limits), 0.3 * spec.settling_time_s)
    poles = np.array([[-triple_pole_for_settling(b)] * 3 for b in budget])
    return ShapedReference(limits, dt_s, ReferenceModel(poles, dt_s))


def make_controller(name: str, machine: Machine, *, dt_s: float,
                    spec: PoleSpec = PoleSpec(), q_diag=(1000.0, 1.0, 1.0), r: float = 0.01,
                    lqi_q_diag=(10000.0, 1.0, 1.0), lqi_q_integral: float = 20000.0,
                    model: Machine | None = None, digital: bool = False,
                    model_coupled: bool = True, settings: Mapping[str, Any] | None = None):
    """The controller ``name`` (one of :data:`CONTROLLERS`, the registry
    :mod:`spheresim.control.registry`) designed for ``machine`` and its reference model (or
    None).

    ``model`` is the machine the model-based controller believes in (default: ``machine``),
    to study model error. ``digital`` designs the state feedback for the sampled plant at the
    period ``dt_s`` (the thesis designs in continuous time). ``model_coupled`` False gives the
    computed-torque controller a model without coupling (each ring alone at home).
    ``settings`` holds the controller's extra settings (its registry entry's ``settings``:
    computed torque's ``natural_frequency_rad_s``, ``damping_ratio``, ``integral_rate_rad_s``,
    ``current_bandwidth_rad_s``; LQI's ``tracking_time_s``). Returns ``(controller,
    prefilter)``.

    Raises
    ------
    InputError
        For an unknown controller name (the message lists the registry's) or a setting the
        controller does not have.
    """
    info = controller_info(name)
    settings = dict(settings or {})
    for key in settings:
        if key not in info.settings:
            raise InputError(f"setting {key!r} is unknown for controller {name}; expected "
                             f"one of {', '.join(info.settings) or '(none)'}")
    return info.build()(machine, dt_s=dt_s, spec=spec, q_diag=q_diag, r=r,
                        lqi_q_diag=lqi_q_diag, lqi_q_integral=lqi_q_integral, model=model,
                        digital=digital, model_coupled=model_coupled, settings=settings)


# Builders of the registry's controllers (same keyword-only signature, see the registry).

def build_pole_placement(machine: Machine, *, dt_s: float, spec: PoleSpec, model=None,
                         digital: bool = False, **_):
    """Pole-placement state feedback with feed-forward; no prefilter."""
    return StateFeedback(design_pole_placement(machine, spec, dt_s=dt_s if digital else None),
                         name="pole-placement", feedforward=AxisFeedforward(model or machine)), None


def build_lqr(machine: Machine, *, dt_s: float, q_diag, r: float, model=None,
              digital: bool = False, **_):
    """LQR state feedback with feed-forward; no prefilter."""
    return StateFeedback(design_lqr(machine, q_diag=q_diag, r=r, dt_s=dt_s if digital else None),
                         name="lqr", feedforward=AxisFeedforward(model or machine)), None


def build_lqi(machine: Machine, *, dt_s: float, spec: PoleSpec, r: float, lqi_q_diag,
              lqi_q_integral: float, model=None, digital: bool = False, settings=None, **_):
    """LQI with anti-windup at the drives' command limits, tracking the smooth reference."""
    # LQI tracks the same smooth reference as the model-based controller: a bare step into
    # an integrator winds it up during the rise (38 % overshoot on the thesis machine).
    limit = Plant.from_machine(machine).motors.command_limit
    ctl = IntegralStateFeedback(
        design_lqi(machine, q_diag=lqi_q_diag, q_integral=lqi_q_integral, r=r,
                   dt_s=dt_s if digital else None),
        voltage_limit=limit, name="lqi", feedforward=AxisFeedforward(model or machine),
        **dict(settings or {}))
    return ctl, _smooth_reference(machine, spec, dt_s)


def build_computed_torque(machine: Machine, *, dt_s: float, spec: PoleSpec, model=None,
                          model_coupled: bool = True, settings=None, **_):
    """Computed torque on the model (default: the machine), tracking the smooth reference."""
    ctl = ComputedTorque(Plant.from_machine(model or machine, coupled=model_coupled),
                         name="computed-torque", **dict(settings or {}))
    return ctl, _smooth_reference(machine, spec, dt_s)
