"""Linear models: each ring with its motor about the home position (thesis Section 5.1-5.3).

Linearised about ``q = qd = 0`` every coupling term vanishes (thesis Eq. 5.1-5.12) and each ring
obeys ``J_eq qdd = n Kt i - b qd - k q`` (Eq. 5.13-5.15 plus the motor, Eq. 5.16-5.20), with
``J_eq`` the diagonal of the mass matrix at home plus the reflected rotor inertia and ``k`` the
gravity stiffness of an off-centre payload (zero for a balanced cockpit). With the motor's
electrical equation the per-axis state space of Eq. 5.23 follows, states (angle rad, rate rad/s,
current A), input the actuator's command, output angle. For a DC motor (input voltage, V):

    A = [[0, 1, 0], [-k/J, -b/J, n Kt/J], [0, -n Ke/L, -R/L]],  B = [0, 0, 1/L]^T,  C = [1, 0, 0]

for a current-controlled servo drive (input current demand, A; inside its limits) the last row
is its current loop's lag, ``[0, 0, -1/tau_i]`` and ``B = [0, 0, 1/tau_i]^T``
(:func:`spheresim.model.actuators.linear_current_row`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import control as ct
from .actuators import linear_current_row
from .dynamics import gravity_torques
from .machine import AXES, Machine
from .plant import INPUT_NAMES, STATE_NAMES, Plant

__all__ = ["Controllability", "axis_models", "axis_state_space", "controllability", "linearize"]


def _gravity_stiffness(plant: Plant, step_rad: float = 1e-6) -> np.ndarray:
    """Diagonal of dG/dq at home (N·m/rad): central differences of the gravity torque."""
    k = np.zeros(3)
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = step_rad
        k[j] = (gravity_torques(plant.rigid, dq)[j] - gravity_torques(plant.rigid, -dq)[j]) / (
            2 * step_rad
        )
    return k


def axis_state_space(machine: Machine, axis: str) -> ct.StateSpace:
    """Per-axis motor-and-ring state space (Eq. 5.23-5.24) of ``axis`` at the home position."""
    j = AXES.index(axis)
    plant = Plant.from_machine(machine)
    m = plant.motors
    jeq = plant.home_inertia[j]
    b = plant.rigid.damping[j]
    k = _gravity_stiffness(plant)[j]
    n = m.gear_ratio[j]
    a_rate, a_current, b_u = linear_current_row(m.row(j))
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [-k / jeq, -b / jeq, n * m.torque_constant[j] / jeq],
            [0.0, a_rate, a_current],
        ]
    )
    bm = np.array([[0.0], [0.0], [b_u]])
    unit = m.command_units[j]
    import control as ct  # (where used: spheresim.control.design's docstring)

    return ct.ss(a, bm, [[1.0, 0.0, 0.0]], [[0.0]], name=f"{axis}_axis",
                 states=["angle", "rate", "current"],
                 inputs=["voltage" if unit == "V" else "current_demand"],
                 outputs=["angle"])


def axis_models(machine: Machine) -> dict[str, ct.StateSpace]:
    """Per-axis state spaces of the three axes, keyed by 'outer', 'middle', 'inner'."""
    return {axis: axis_state_space(machine, axis) for axis in AXES}


@dataclass(frozen=True)
class Controllability:
    """Controllability test of Eq. 5.25: ``matrix = [B, AB, A^2 B]`` and its rank."""

    matrix: np.ndarray
    rank: int
    n_states: int

    @property
    def controllable(self) -> bool:
        """True when the rank equals the number of states."""
        return self.rank == self.n_states


def controllability(sys: ct.StateSpace) -> Controllability:
    """Controllability matrix (python-control ``ctrb``) and its rank."""
    import control as ct

    mat = ct.ctrb(sys.A, sys.B)
    return Controllability(matrix=np.asarray(mat), rank=int(np.linalg.matrix_rank(mat)),
                           n_states=sys.nstates)


def linearize(plant: Plant, x0: np.ndarray | None = None, u0: np.ndarray | None = None,
              *, step: float = 1e-6) -> ct.StateSpace:
    """Full 9-state linearisation of the coupled plant about ``(x0, u0)`` by central
    differences (states and inputs named as in :mod:`spheresim.model.plant`)."""
    x0 = np.zeros(9) if x0 is None else np.asarray(x0, dtype=float)
    u0 = np.zeros(3) if u0 is None else np.asarray(u0, dtype=float)
    a = np.zeros((9, 9))
    b = np.zeros((9, 3))
    for k in range(9):
        dx = np.zeros(9)
        dx[k] = step
        a[:, k] = (plant.derivatives(x0 + dx, u0) - plant.derivatives(x0 - dx, u0)) / (2 * step)
    for k in range(3):
        du = np.zeros(3)
        du[k] = step
        b[:, k] = (plant.derivatives(x0, u0 + du) - plant.derivatives(x0, u0 - du)) / (2 * step)
    import control as ct

    return ct.ss(a, b, np.eye(9), np.zeros((9, 3)), states=list(STATE_NAMES),
                 inputs=list(INPUT_NAMES), outputs=list(STATE_NAMES))
