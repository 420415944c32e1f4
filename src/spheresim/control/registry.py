"""The controllers, declared once: name, description, builder, design method, batch settings.

Everything that offers a choice of controller reads this table: ``spheresim fly --controller``,
``spheresim run --controller``, ``spheresim design --method`` (the entries with a gain design),
:func:`spheresim.control.factory.make_controller`, the batch engine's checks
(:mod:`spheresim.pipeline.batch`) and the table in docs/architecture.md
(:func:`controllers_table`). This module imports no numerics, so that building the command
line's parser stays fast; builders are named as ``"module:function"`` and imported on use.

A builder is called as ``builder(machine, *, dt_s, spec, q_diag, r, lqi_q_diag, lqi_q_integral,
model, digital, model_coupled, settings)`` (``settings`` a dict of its entry's ``settings``) and
returns ``(controller block, prefilter or None)``: a
:class:`~spheresim.control.compiled.ControllerBlock` (a packed row stepped by the one compiled
law) and a prefilter of :mod:`spheresim.control.reference`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["CONTROLLERS", "CONTROLLER_REGISTRY", "ControllerInfo", "controller_info",
           "controllers_table", "design_methods"]


@dataclass(frozen=True)
class ControllerInfo:
    """One controller of the registry.

    Attributes
    ----------
    name : str
        The name users type (``--controller NAME``).
    description : str
        One line for help texts and the docs.
    builder : str
        ``"module:function"`` of its builder (see the module docstring).
    gain_design : bool
        Whether ``spheresim design --method NAME`` designs its per-axis gains.
    settings : tuple of str
        Extra keys a batch scenario's ``gains`` may carry for it, besides the builder's.
    """

    name: str
    description: str
    builder: str
    gain_design: bool = False
    settings: tuple[str, ...] = ()

    def build(self) -> Callable:
        """The builder function (imported on first use)."""
        module, _, func = self.builder.partition(":")
        return getattr(importlib.import_module(module), func)


_F = "spheresim.control.factory"

#: Every controller, in the order the command line lists them.
CONTROLLER_REGISTRY: dict[str, ControllerInfo] = {c.name: c for c in (
    ControllerInfo("computed-torque",
                   "feedback linearisation of the full nonlinear model through the actuators, "
                   "PID outer loop, inner current loop; tracks a shaped, smoothed reference",
                   f"{_F}:build_computed_torque",
                   settings=("natural_frequency_rad_s", "damping_ratio", "integral_rate_rad_s",
                             "current_bandwidth_rad_s")),
    ControllerInfo("pole-placement",
                   "per-axis state feedback (angle, rate, current) placing the poles of the "
                   "thesis' specification (Eq. 5.30-5.40), with feed-forward",
                   f"{_F}:build_pole_placement", gain_design=True),
    ControllerInfo("lqr", "per-axis LQR state feedback (thesis Eq. 5.41-5.44), with feed-forward",
                   f"{_F}:build_lqr", gain_design=True),
    ControllerInfo("lqi",
                   "per-axis LQR with integral action and back-calculation anti-windup; "
                   "tracks a shaped, smoothed reference",
                   f"{_F}:build_lqi", gain_design=True, settings=("tracking_time_s",)),
)}

#: Controller names (``--controller``), in registry order.
CONTROLLERS: tuple[str, ...] = tuple(CONTROLLER_REGISTRY)


def controller_info(name: str) -> ControllerInfo:
    """The registry entry of ``name``.

    Raises
    ------
    InputError
        For an unknown name (the message lists the known ones).
    """
    from ..errors import InputError

    if name not in CONTROLLER_REGISTRY:
        raise InputError(f"controller {name!r} is unknown; expected one of "
                         f"{', '.join(CONTROLLERS)}")
    return CONTROLLER_REGISTRY[name]


def design_methods() -> tuple[str, ...]:
    """Names of the controllers whose gains ``spheresim design --method`` designs."""
    return tuple(n for n, c in CONTROLLER_REGISTRY.items() if c.gain_design)


def controllers_table() -> str:
    """The registry as a Markdown table (name, description, design method, batch settings)."""
    lines = ["| controller | what it is | `design --method` | extra batch settings |",
             "|---|---|---|---|"]
    for c in CONTROLLER_REGISTRY.values():
        settings = ", ".join(f"`{s}`" for s in c.settings) or "-"
        lines.append(f"| `{c.name}` | {c.description} | {'yes' if c.gain_design else '-'} | "
                     f"{settings} |")
    return "\n".join(lines)
