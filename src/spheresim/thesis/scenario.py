"""The thesis' step scenario (Section 5.3) run with every controller, with and without the
coupling torques, on the full nonlinear machine with motors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.factory import make_controller
from ..control.reference import StepScenario
from ..model.dynamics import coupling_split
from ..model.kernel import FastPlant
from ..model.machine import Machine
from ..model.plant import Plant
from ..pipeline.metrics import StepMetrics, step_metrics
from ..pipeline.simulate import SimResult, simulate_closed_loop

__all__ = ["METHODS", "MethodRun", "disturbance_torques", "run_method"]

#: results.json key -> (controller name, inertia factor of the controller's model).
METHODS: dict[str, tuple[str, float]] = {
    "pole_placement": ("pole-placement", 1.0),
    "lqr": ("lqr", 1.0),
    "lqi": ("lqi", 1.0),
    "computed_torque": ("computed-torque", 1.0),
    "computed_torque_inertia_plus_20pct": ("computed-torque", 1.2),
    "computed_torque_inertia_minus_20pct": ("computed-torque", 0.8),
}


@dataclass
class MethodRun:
    """One controller in the scenario: the coupled run, the run without coupling, metrics and
    the per-axis gains (None for the model-based controller)."""

    key: str
    coupled: SimResult
    uncoupled: SimResult
    metrics: dict[str, StepMetrics]
    gains: dict[str, list[float]] | None


def run_method(key: str, machine: Machine, scenario: StepScenario = StepScenario(), *,
               dt_s: float = 1e-3) -> MethodRun:
    """Run the controller ``key`` of :data:`METHODS` through the scenario, coupled and not."""
    name, factor = METHODS[key]
    model = machine if factor == 1.0 else machine.with_inertia_scale(factor)
    runs = {}
    gains = None
    for coupled in (True, False):
        # Without coupling in the plant, the computed-torque controller's model has none
        # either: the run is then the nominal tracking the coupled run is compared with.
        ctl, pre = make_controller(name, machine, dt_s=dt_s, model=model, model_coupled=coupled)
        if name != "computed-torque":
            from ..model.machine import AXES

            gains = {a: [float(v) for v in ctl.K[j]] for j, a in enumerate(AXES)}
        plant = FastPlant.from_machine(machine, coupled=coupled)
        runs[coupled] = simulate_closed_loop(plant, ctl, scenario.target,
                                             duration_s=scenario.duration_s, dt_s=dt_s,
                                             prefilter=pre)
    metrics = step_metrics(runs[True], runs[False], scenario.step_times_s,
                           scenario.amplitude_rad)
    return MethodRun(key, runs[True], runs[False], metrics, gains)


def disturbance_torques(machine: Machine, run: SimResult, every: int = 5) -> dict[str, np.ndarray]:
    """The disturbance torques of thesis Fig. 5.5 along a coupled run: for each ring, the torque
    the other rings' motion adds to its own equation (inertial coupling plus Coriolis and
    centrifugal), N·m, sampled every ``every`` steps. Returns ``t``, ``inertial``,
    ``velocity`` and ``total`` arrays of shape (N,) or (N, 3)."""
    plant = Plant.from_machine(machine)
    idx = np.arange(0, len(run.t), every)
    inertial, velocity = [], []
    for k in idx:
        q, qd, i = run.x[k, 0:3], run.x[k, 3:6], run.x[k, 6:9]
        qdd = plant.accelerations(q, qd, i)
        split = coupling_split(plant.rigid, q, qd, qdd)
        inertial.append(split.inertial)
        velocity.append(split.velocity)
    inertial_a, velocity_a = np.array(inertial), np.array(velocity)
    return {"t": run.t[idx], "inertial": inertial_a, "velocity": velocity_a,
            "total": inertial_a + velocity_a}
