"""Actuators of the three axes: what turns a command into torque at a ring.

Each axis has one actuator, chosen per axis in the machine file (``[<axis>.actuator] type``):

``dc-motor`` (default; thesis Section 5.2, Table 5.1)
    A DC motor with a gear, voltage-commanded: ``L di/dt = V - R i - Ke n qd`` (``n`` the gear
    ratio, motor turns per ring turn). The drive clips the voltage to ``+-voltage_limit`` and its
    current loop stops the current from growing past ``+-current_limit``. Command: volts.
``bldc-servo``
    A current-controlled (field-oriented) BLDC servo drive: the command is a current (torque)
    demand, the drive's current loop follows it with a first-order lag,
    ``tau_i di/dt = i_c - i``. The demand the loop can follow, ``i_c``, is the command clipped
    to ``+-current_limit``; cut to zero in the direction that would drive the motor beyond
    ``+-speed_limit`` (the drive's speed limiter); and clipped to the currents the bus voltage
    can hold at the present speed, ``|R i_c + Ke n qd| <= voltage_limit`` (the inverter's
    voltage limit; the lag replaces the winding's ``L di/dt``). Command: amperes.

Both put ``n Kt i`` on the ring (current clipped at the limit) and reflect ``n^2 J_rotor``.
Units: V, A, ohm, H, N·m/A, V·s/rad, s, rad/s (motor shaft), N·m.

The laws are written once, as numba functions of one axis' row of :data:`ACTUATOR` (a flat
float64 array ``a`` and the row's offset ``o``; in the compiled plant the rows sit inside the
plant's row). The compiled plant (:mod:`spheresim.model.kernel`), the compiled controllers
(:mod:`spheresim.control.compiled`) and the Python blocks (:class:`MotorSet`, the controllers,
the linear models, the reference limits) all call them:

- :func:`current_rate`: the state rate ``di/dt`` for a command;
- :func:`ring_torque`, :func:`shaft_torque`;
- :func:`command_clip`: the command range of the drive (V or A);
- :func:`command_for_current`: the inverse the controllers need, the command that makes the
  current follow a desired current ``i_d`` (rate ``di_d``) with a current-error gain ``kc``;
- :func:`current_for_ring_torque`;
- :func:`linear_current_row` (Python): the current equation of the per-axis linear model;
- :func:`rate_limit` (Python): the ring rate up to which the axis can still push a current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from ..blocks import Field, Layout
from .machine import Machine

__all__ = ["ACTUATOR", "ACTUATOR_KINDS", "BLDC_SERVO", "DC_MOTOR", "N_ACTUATOR", "MotorSet",
           "command_clip", "command_for_current", "current_for_ring_torque", "current_limit",
           "current_rate", "linear_current_row", "rate_limit", "ring_torque", "shaft_torque"]

#: Actuator kinds: machine-file name -> (code in the row, description).
ACTUATOR_KINDS: dict[str, tuple[int, str]] = {
    "dc-motor": (0, "DC motor with gear, voltage command (V), winding L di/dt"),
    "bldc-servo": (1, ("current-controlled (FOC) BLDC servo drive, current command (A), "
                       "first-order current-loop lag, current, speed and voltage limits")),
}
DC_MOTOR = float(ACTUATOR_KINDS["dc-motor"][0])
BLDC_SERVO = float(ACTUATOR_KINDS["bldc-servo"][0])

#: One axis' actuator row.
ACTUATOR = Layout("actuator", [
    Field("kind", unit="-", doc="0 dc-motor, 1 bldc-servo", lower=0, upper=1),
    Field("resistance", unit="ohm", doc="winding resistance R", lower=0, lower_open=True),
    Field("inductance", unit="H", doc="winding inductance L (dc-motor)", lower=0,
          lower_open=True),
    Field("torque_constant", unit="N m/A", doc="Kt", lower=0, lower_open=True),
    Field("back_emf_constant", unit="V s/rad", doc="Ke", lower=0, lower_open=True),
    Field("gear_ratio", unit="-", doc="n, motor turns per ring turn", lower=0, lower_open=True),
    Field("reflected_inertia", unit="kg m^2", doc="n^2 J_rotor", lower=0),
    Field("voltage_limit", unit="V", doc="largest |voltage| of the drive", lower=0,
          lower_open=True),
    Field("current_limit", unit="A", doc="largest |current| of the drive", lower=0,
          lower_open=True),
    Field("current_time_constant", unit="s", doc="current-loop lag tau_i (bldc-servo; 0: none)",
          lower=0),
    Field("speed_limit", unit="rad/s", doc="largest |motor speed| (bldc-servo; inf: none)",
          lower=0, lower_open=True, finite=False),
])
N_ACTUATOR = len(ACTUATOR)
_KIND = ACTUATOR.offset("kind")
_R = ACTUATOR.offset("resistance")
_L = ACTUATOR.offset("inductance")
_KT = ACTUATOR.offset("torque_constant")
_KE = ACTUATOR.offset("back_emf_constant")
_N = ACTUATOR.offset("gear_ratio")
_JR = ACTUATOR.offset("reflected_inertia")
_VL = ACTUATOR.offset("voltage_limit")
_IL = ACTUATOR.offset("current_limit")
_TAU = ACTUATOR.offset("current_time_constant")
_SPD = ACTUATOR.offset("speed_limit")


# ----------------------------------------------------------------------------------------------
# The laws, one axis (row at offset ``o`` of the flat array ``a``).

@nb.njit(cache=True, inline="always")
def clip(u, lim):
    """``u`` clipped to ``[-lim, lim]`` (NaN stays NaN). Written as two selects rather than
    ``min(max(u, -lim), lim)``: numba's ``min``/``max`` keep LLVM from vectorising a loop over
    scenarios that calls the law (the plant's lanes, :mod:`spheresim.model.kernel`)."""
    return -lim if u < -lim else (lim if u > lim else u)


@nb.njit(cache=True, inline="always")
def command_clip(a, o, u):
    """The command ``u`` clipped to the drive's range: +-voltage limit (V) for a DC motor,
    +-current limit (A) for a servo drive."""
    lim = a[o + _VL] if a[o + _KIND] == 0.0 else a[o + _IL]
    return clip(u, lim)


@nb.njit(cache=True, inline="always")
def servo_current_demand(a, o, u, qd):
    """The current a servo drive's loop follows for command ``u`` (A) at ring rate ``qd``
    (rad/s): current limit, speed limiter, then the currents the bus voltage can hold."""
    il = a[o + _IL]
    ic = clip(u, il)
    w = a[o + _N] * qd
    lim_w = a[o + _SPD]
    if (w >= lim_w and ic > 0.0) or (w <= -lim_w and ic < 0.0):
        ic = 0.0
    emf = a[o + _KE] * w
    vl, r = a[o + _VL], a[o + _R]
    lo, hi = (-vl - emf) / r, (vl - emf) / r
    ic = lo if ic < lo else (hi if ic > hi else ic)
    return clip(ic, il)


@nb.njit(cache=True, inline="always")
def current_rate(a, o, i, u, qd):
    """``di/dt`` (A/s) of the axis at current ``i`` (A) and ring rate ``qd`` (rad/s) for the
    command ``u`` (V or A; clipped here to the drive's range).

    Both kinds' rates are evaluated and one is selected (no branch on the kind), so that a loop
    over scenarios can be vectorised; a DC motor's unused servo rate divides by its zero
    ``current_time_constant``, so callers compile with ``error_model="numpy"`` (an inf/NaN
    that is discarded, instead of Python's ZeroDivisionError)."""
    il = a[o + _IL]
    v = clip(u, a[o + _VL])
    di = (v - a[o + _R] * i - a[o + _KE] * a[o + _N] * qd) / a[o + _L]
    # At the current limit the drive's current loop holds the current: it may fall back
    # but not grow further (an ideal current limiter).
    if (i >= il and di > 0.0) or (i <= -il and di < 0.0):
        di = 0.0
    servo = (servo_current_demand(a, o, u, qd) - i) / a[o + _TAU]
    return di if a[o + _KIND] == 0.0 else servo


@nb.njit(cache=True, inline="always")
def shaft_torque(a, o, i):
    """Motor shaft torque (N·m), ``Kt i`` with the current clipped at the limit."""
    return a[o + _KT] * clip(i, a[o + _IL])


@nb.njit(cache=True, inline="always")
def ring_torque(a, o, i):
    """Torque on the ring through the gear (N·m), ``n Kt i`` with the current clipped."""
    return a[o + _N] * a[o + _KT] * clip(i, a[o + _IL])


@nb.njit(cache=True, inline="always")
def current_for_ring_torque(a, o, tau):
    """The current (A) that puts ``tau`` (N·m) on the ring, clipped to the current limit."""
    return clip(tau / (a[o + _N] * a[o + _KT]), a[o + _IL])


@nb.njit(cache=True, inline="always")
def command_for_current(a, o, i_d, di_d, i, qd, kc):
    """The command (V or A) that makes the current follow ``i_d`` (A) at rate ``di_d`` (A/s)
    with error dynamics ``kc`` (rad/s), at current ``i`` and ring rate ``qd`` (the inverse of
    :func:`current_rate`, limits left out):

    - DC motor: ``V = R i_d + Ke n qd + L (di_d + kc (i_d - i))``;
    - servo drive: ``i_c = i_d + tau_i (di_d + kc (i_d - i))`` (the lag compensated).

    With ``di_d = 0``, ``i = i_d`` and ``kc = 0`` it is the static feed-forward."""
    if a[o + _KIND] == 0.0:
        return (a[o + _R] * i_d + a[o + _KE] * a[o + _N] * qd
                + a[o + _L] * (di_d + kc * (i_d - i)))
    return i_d + a[o + _TAU] * (di_d + kc * (i_d - i))


# Three axes at once, for the Python blocks (one compiled call instead of three).

@nb.njit(cache=True)
def _clip3(a, u, out):
    for j in range(3):
        out[j] = command_clip(a, j * N_ACTUATOR, u[j])


@nb.njit(cache=True, error_model="numpy")
def _rate3(a, i, u, qd, out):
    for j in range(3):
        out[j] = current_rate(a, j * N_ACTUATOR, i[j], u[j], qd[j])


@nb.njit(cache=True)
def _command3(a, i_d, di_d, i, qd, kc, out):
    for j in range(3):
        out[j] = command_for_current(a, j * N_ACTUATOR, i_d[j], di_d[j], i[j], qd[j], kc)


# ----------------------------------------------------------------------------------------------
# Linear model and limits (Python: design time).

def linear_current_row(row: np.ndarray) -> tuple[float, float, float]:
    """The current equation of one axis linearised, ``di/dt = a_rate qd + a_current i + b u``:
    returns ``(a_rate, a_current, b)`` (rows of thesis Eq. 5.23 for the DC motor; the
    servo drive's lag ``-1/tau_i, 1/tau_i`` inside its limits)."""
    r = {k: float(v) for k, v in ACTUATOR.unpack(row).items()}
    if r["kind"] == DC_MOTOR:
        inv_l = 1.0 / r["inductance"]
        return -r["gear_ratio"] * r["back_emf_constant"] * inv_l, -r["resistance"] * inv_l, inv_l
    tau = r["current_time_constant"]
    return 0.0, -1.0 / tau, 1.0 / tau


def rate_limit(row: np.ndarray, i_peak: float) -> float:
    """Largest ring rate (rad/s) at which the axis can still push ``i_peak`` (A): where the
    back-EMF leaves the drive ``R i_peak`` of its voltage, ``(V - R i_peak) / (Ke n)``; for
    a servo drive also at most its speed limit over the gear ratio. May be <= 0 (the drive
    cannot push the current even at standstill)."""
    r = {k: float(v) for k, v in ACTUATOR.unpack(row).items()}
    n = r["gear_ratio"]
    rate = (r["voltage_limit"] - r["resistance"] * i_peak) / (r["back_emf_constant"] * n)
    if r["kind"] == BLDC_SERVO:
        rate = min(rate, r["speed_limit"] / n)
    return rate


# ----------------------------------------------------------------------------------------------
# The three actuators of a machine.

@dataclass(frozen=True)
class MotorSet:
    """The three actuators (motors with gears and drives), arrays in joint order (outer,
    middle, inner). :attr:`rows` is their packed :data:`ACTUATOR` rows, on which every method
    runs the compiled laws."""

    resistance: np.ndarray
    inductance: np.ndarray
    torque_constant: np.ndarray
    back_emf_constant: np.ndarray
    gear_ratio: np.ndarray
    reflected_inertia: np.ndarray
    voltage_limit: np.ndarray
    current_limit: np.ndarray
    peak_torque: np.ndarray
    kind: tuple[str, str, str] = ("dc-motor", "dc-motor", "dc-motor")
    current_time_constant: np.ndarray = field(default_factory=lambda: np.zeros(3))
    speed_limit: np.ndarray = field(default_factory=lambda: np.full(3, math.inf))
    # Derived from the fields above in __post_init__ (not an argument, not compared or shown).
    _rows: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        rows = np.concatenate([ACTUATOR.pack(
            kind=ACTUATOR_KINDS[self.kind[j]][0], resistance=self.resistance[j],
            inductance=self.inductance[j], torque_constant=self.torque_constant[j],
            back_emf_constant=self.back_emf_constant[j], gear_ratio=self.gear_ratio[j],
            reflected_inertia=self.reflected_inertia[j], voltage_limit=self.voltage_limit[j],
            current_limit=self.current_limit[j],
            current_time_constant=self.current_time_constant[j],
            speed_limit=self.speed_limit[j]) for j in range(3)])
        rows.setflags(write=False)
        object.__setattr__(self, "_rows", rows)

    @classmethod
    def from_machine(cls, machine: Machine) -> MotorSet:
        """Motor, gear and drive arrays of a machine description."""
        acts = [s.actuator for s in machine.spheres]
        return cls(
            resistance=machine.motor_array("resistance"),
            inductance=machine.motor_array("inductance"),
            torque_constant=machine.motor_array("torque_constant"),
            back_emf_constant=machine.motor_array("back_emf_constant"),
            gear_ratio=machine.gear_ratios,
            reflected_inertia=machine.reflected_rotor_inertia,
            voltage_limit=machine.motor_array("voltage_limit"),
            current_limit=machine.motor_array("current_limit"),
            peak_torque=machine.motor_array("peak_torque"),
            kind=(acts[0].type, acts[1].type, acts[2].type),
            current_time_constant=np.array([a.current_time_constant or 0.0 for a in acts]),
            speed_limit=np.array([a.speed_limit or math.inf for a in acts]),
        )

    @property
    def rows(self) -> np.ndarray:
        """The three :data:`ACTUATOR` rows, flat (3 * N_ACTUATOR,), read-only."""
        return self._rows

    def row(self, j: int) -> np.ndarray:
        """Axis ``j``'s :data:`ACTUATOR` row."""
        return self.rows[j * N_ACTUATOR:(j + 1) * N_ACTUATOR]

    @property
    def command_limit(self) -> np.ndarray:
        """Largest |command| per axis: V for a DC motor, A for a servo drive, (3,)."""
        return np.where([k == "dc-motor" for k in self.kind], self.voltage_limit,
                        self.current_limit)

    @property
    def command_units(self) -> tuple[str, str, str]:
        """Unit of each axis' command ('V' or 'A')."""
        u = ["V" if k == "dc-motor" else "A" for k in self.kind]
        return (u[0], u[1], u[2])

    def applied_command(self, u: np.ndarray) -> np.ndarray:
        """The command the drives accept (V or A per axis): clipped to their range, (3,)."""
        out = np.empty(3)
        _clip3(self.rows, np.ascontiguousarray(u, dtype=float), out)
        return out

    def stable_substeps(self, h: float) -> int:
        """RK4 sub-steps per step of ``h`` (s): ``ceil(h / tau_i)`` for the shortest servo
        current lag, 1 for DC motors (same rule as
        :func:`spheresim.model.kernel.stable_substeps`)."""
        taus = [self.current_time_constant[j] for j in range(3) if self.kind[j] != "dc-motor"]
        return max([1, *(math.ceil(h / t) for t in taus)])

    #: Former name of :meth:`applied_command` (all-DC machines: voltages).
    applied_voltage = applied_command

    def current_rate(self, i: np.ndarray, u: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """``di/dt`` (A/s) for commands ``u`` (V or A) at ring rates ``qd`` (rad/s), (3,)."""
        out = np.empty(3)
        _rate3(self.rows, np.ascontiguousarray(i, dtype=float),
               np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(qd, dtype=float), out)
        return out

    def command_for_current(self, i_d: np.ndarray, di_d: np.ndarray, i: np.ndarray,
                            qd: np.ndarray, kc: float) -> np.ndarray:
        """Per axis, :func:`command_for_current` (V or A), (3,)."""
        out = np.empty(3)
        f = np.ascontiguousarray
        _command3(self.rows, f(i_d, dtype=float), f(di_d, dtype=float), f(i, dtype=float),
                  f(qd, dtype=float), float(kc), out)
        return out

    def shaft_torque(self, i: np.ndarray) -> np.ndarray:
        """Motor shaft torque (N·m), ``Kt i`` with the current clipped at the limit; ``i``
        (..., 3). (:func:`shaft_torque` over arrays: the law is the same for every kind.)"""
        return self.torque_constant * np.clip(i, -self.current_limit, self.current_limit)

    def ring_torque(self, i: np.ndarray) -> np.ndarray:
        """Torque on the rings through the gears (N·m), ``n Kt i``, current clipped; (..., 3)."""
        return self.gear_ratio * self.torque_constant * np.clip(
            i, -self.current_limit, self.current_limit)


@nb.njit(cache=True, inline="always")
def current_limit(a, o):
    """The drive's current limit (A) of the axis row at ``o``."""
    return a[o + _IL]
