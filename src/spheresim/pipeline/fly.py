"""Fly real aircraft motion: flight source -> motion cueing -> inverse kinematics -> reference
shaping -> controller -> machine with motors, offline (``spheresim fly``).

Rates: cueing, inverse kinematics and shaping run once per flight sample (the source's time
base, typically 100 Hz); the controller and the plant run at ``control_rate_hz`` (1 kHz). The
shaper holds a constant acceleration over each sample period, so between samples the reference
is its exact quadratic (angle), linear (rate) and constant (acceleration): the controller gets a
consistent continuous reference with no extra delay. The reference lags the cueing target by at
most one sample period (the shaper moves towards each new target during the period after it).

``fly`` is a batch of one: the front half is :class:`~spheresim.pipeline.front.FrontEnd`, the
closed loop the batch engine's compiled one
(:func:`spheresim.pipeline.batch.simulate_maneuver_batch`), so a flight, a batch of flights and
a sweep run the same code.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..control.shaping import AxisLimits
from ..cueing import CUEING_MODES, DEFAULT_CUEING
from ..errors import InputError
from ..model.machine import Machine
from ..sources.base import FlightTrace
from .flight_result import FlyResult
from .front import FrontEnd

__all__ = ["CUEING_MODES", "MAX_CONTROL_STEPS", "FlyResult", "check_flyable", "fly"]

#: The most control steps one :func:`fly` runs (about 2.8 h of flight at 1 kHz, some minutes of
#: compute): a bound on the work, so that a recording with a wrong time column (seconds since
#: 1970, microseconds read as seconds) is refused at once instead of running for days.
MAX_CONTROL_STEPS = 10_000_000
#: The controller's rate fly runs at by default, Hz.
CONTROL_RATE_HZ = 1000.0


def check_flyable(trace: FlightTrace, *, control_rate_hz: float = CONTROL_RATE_HZ,
                  where: str | None = None) -> None:
    """Refuse a flight of fewer than 2 samples, or whose simulation would take more than
    :data:`MAX_CONTROL_STEPS`.

    Parameters
    ----------
    trace : FlightTrace
        The flight (its ``t_s``, s).
    control_rate_hz : float
        The controller's rate (Hz).
    where : str, optional
        How to name the flight in the message (default its ``name``), e.g. the ``--source``.

    Raises
    ------
    InputError
        The message names the flight, its time span and the bound.
    """
    t = np.asarray(trace.t_s, dtype=float)
    if len(t) < 2:  # (it failed later, after trace.csv was written, naming nothing)
        raise InputError(f"{where or trace.name}: the flight has {len(t)} sample(s); expected "
                         "at least 2 (a longer --duration or recording)")
    dt = np.diff(t)
    steps = float(np.sum(np.maximum(1.0, np.round(dt * control_rate_hz)))) + 1.0
    if steps > MAX_CONTROL_STEPS:
        name = where or trace.name
        raise InputError(
            f"{name}: the flight spans t = {t[0]:g} .. {t[-1]:g} s ({t[-1] - t[0]:.3g} s, "
            f"{len(t)} samples), {steps:.3g} control steps at {control_rate_hz:g} Hz; fly "
            f"simulates at most {MAX_CONTROL_STEPS:.3g} "
            f"({MAX_CONTROL_STEPS / control_rate_hz / 3600:.2g} h of flight): check the time "
            "column's unit (s) or cut the recording")



def fly(trace: FlightTrace, machine: Machine, *, cueing: str = DEFAULT_CUEING,
        controller: str = "computed-torque", control_rate_hz: float = CONTROL_RATE_HZ,
        cueing_params=None, progress: bool = False) -> FlyResult:
    """Fly ``trace`` on ``machine`` through the whole pipeline (see the module docstring).

    Parameters
    ----------
    trace : FlightTrace
        The aircraft's motion.
    machine : Machine
        The machine flown (and the controller's model).
    cueing : str
        A mode of :data:`spheresim.cueing.CUEING_MODES`.
    controller : str
        A controller of :data:`spheresim.control.registry.CONTROLLERS` (designed digital at the
        control period).
    control_rate_hz : float
        Controller and plant rate (Hz); the front half runs on the source's time base.
    cueing_params : CueingParams, path or None
        Cueing parameters (None: the shipped defaults).
    progress : bool
        Show a progress bar over the samples.

    The machine starts at rest at the joint angles of the first cueing target.
    """
    from rich.progress import Progress

    from .batch import ManeuverScenario, simulate_maneuver_batch

    if not (isinstance(control_rate_hz, (int, float)) and math.isfinite(control_rate_hz)
            and control_rate_hz > 0):
        raise InputError(f"control_rate_hz = {control_rate_hz!r}; expected a positive number")
    check_flyable(trace, control_rate_hz=control_rate_hz)
    wall0 = time.perf_counter()
    front = FrontEnd(AxisLimits.for_flight(machine), cueing=cueing, cueing_params=cueing_params)
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task(f"flying {trace.name}", total=len(trace.t_s))
        shaped = front.run(trace, progress=lambda: bar.advance(task))
    run = ManeuverScenario(trace, machine, controller, cueing=cueing,
                           cueing_params=cueing_params)
    res = simulate_maneuver_batch([run], control_rate_hz=control_rate_hz, fronts=[shaped])[0]
    res.meta["wall_time_s"] = time.perf_counter() - wall0
    return res
