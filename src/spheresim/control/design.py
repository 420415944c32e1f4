"""Gain design per axis: pole placement from specifications (thesis Eq. 5.30-5.40), LQR
(Eq. 5.41-5.44) and LQR with integral action (LQI). python-control does the numerics
(``place``, ``lqr``); these functions turn specifications into its arguments. It is imported
where a gain is designed, not with the module: with the matplotlib it loads it took 2 s of
every ``run`` and ``fly`` start (measured), most of which design none (computed torque).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..model.linear import axis_models
from ..model.machine import AXES, Machine

__all__ = [
    "GAIN_NAMES",
    "AxisDesign",
    "PoleSpec",
    "design_lqi",
    "design_lqr",
    "design_pole_placement",
    "designs_to_json",
    "spec_poles",
]


@dataclass(frozen=True)
class PoleSpec:
    """Step-response specification: overshoot (%), 2 %-settling time (s) by ``t_s = 4/(zeta
    omega_n)`` (Eq. 5.30) and how many times further from the imaginary axis the third pole is."""

    overshoot_pct: float = 5.0
    settling_time_s: float = 1.0
    third_pole_factor: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.overshoot_pct < 100:
            raise InputError(f"overshoot_pct = {self.overshoot_pct}; expected 0 < value < 100")
        if not (self.settling_time_s > 0 and math.isfinite(self.settling_time_s)):
            # (infinite: all poles at the origin, repeated, which no placement gives)
            raise InputError(f"settling_time_s = {self.settling_time_s}; expected a finite "
                             "value > 0")
        if not (self.third_pole_factor >= 1 and math.isfinite(self.third_pole_factor)):
            raise InputError(
                f"third_pole_factor = {self.third_pole_factor}; expected a finite value >= 1"
            )

    @property
    def damping_ratio(self) -> float:
        """zeta from the overshoot, inverting ``M_p = exp(-zeta pi / sqrt(1 - zeta^2))`` (5.31)."""
        ln_mp = math.log(self.overshoot_pct / 100.0)
        return -ln_mp / math.sqrt(math.pi**2 + ln_mp**2)

    @property
    def natural_frequency(self) -> float:
        """omega_n (rad/s) from ``t_s = 4 / (zeta omega_n)`` (Eq. 5.30)."""
        return 4.0 / (self.damping_ratio * self.settling_time_s)


def spec_poles(spec: PoleSpec) -> np.ndarray:
    """Closed-loop poles for a specification: the dominant pair ``-zeta wn +- j wn sqrt(1 -
    zeta^2)`` (Eq. 5.36-5.37) and a real third pole ``factor`` times further out (Eq. 5.38)."""
    zeta, wn = spec.damping_ratio, spec.natural_frequency
    sigma = zeta * wn
    wd = wn * math.sqrt(1.0 - zeta**2)
    return np.array([complex(-sigma, wd), complex(-sigma, -wd), -spec.third_pole_factor * sigma])


@dataclass(frozen=True)
class AxisDesign:
    """Gains of one axis: ``K`` for ``u = -K x`` (x = angle, rate, current[, integral]) and
    the closed-loop poles they give."""

    K: np.ndarray
    poles: np.ndarray

    def to_json(self) -> dict:
        """Plain-JSON form: ``K`` in state order, the same gains named by the state each
        multiplies (with units), and the closed-loop poles as ``{"re", "im"}`` (1/s)."""
        names = GAIN_NAMES[: len(self.K)]
        return {
            "K": [float(k) for k in self.K],
            "gains": {n: float(k) for n, k in zip(names, self.K, strict=True)},
            "poles_1_s": [{"re": float(p.real), "im": float(p.imag)}
                          for p in np.sort_complex(self.poles)],
        }


def _closed_loop_poles(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    return np.linalg.eigvals(a - b @ k.reshape(1, -1))


def _axis_matrices(machine: Machine, dt_s: float | None):
    """Per-axis (A, B) in continuous time, or their exact zero-order-hold discretisation at the
    controller period ``dt_s`` (s) for a digital design."""
    import control as ct  # (where used: module docstring)

    for axis, sys in axis_models(machine).items():
        if dt_s is None:
            yield axis, sys.A, sys.B
        else:
            d = ct.c2d(sys, dt_s, method="zoh")
            yield axis, d.A, d.B


def design_pole_placement(machine: Machine, spec: PoleSpec = PoleSpec(), *,
                          dt_s: float | None = None) -> dict[str, AxisDesign]:
    """Pole-placement gains per axis (python-control ``place``) for a step specification.

    With ``dt_s`` the design is digital: the poles ``s_i`` are placed at ``exp(s_i dt)`` on the
    zero-order-hold model (a continuous design sampled at 1 kHz goes unstable on machines
    whose electrical time constant ``L/R`` is near the period, such as the as-built one).
    ``poles`` are then the continuous equivalents ``log(z) / dt``.
    """
    import control as ct

    poles = spec_poles(spec)
    if dt_s is not None:
        poles = np.exp(poles * dt_s)
    out = {}
    for axis, a, b in _axis_matrices(machine, dt_s):
        k = np.asarray(ct.place(a, b, poles)).ravel()
        out[axis] = AxisDesign(K=k, poles=_continuous(_closed_loop_poles(a, b, k), dt_s))
    return out


def _continuous(poles: np.ndarray, dt_s: float | None) -> np.ndarray:
    return poles if dt_s is None else np.log(poles.astype(complex)) / dt_s


def _weights(q_diag, r: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    qd = np.asarray(q_diag, dtype=float)
    if qd.shape != (n,) or np.any(qd < 0) or not np.all(np.isfinite(qd)):
        raise InputError(f"Q diagonal = {list(np.atleast_1d(qd))}; expected {n} numbers >= 0")
    if not (math.isfinite(r) and r > 0):
        raise InputError(f"R = {r}; expected a number > 0")
    return np.diag(qd), np.array([[r]])


def _lqr(a, b, q, rr, dt_s):
    """Continuous LQR, or discrete LQR of the sampled cost (weights times the period)."""
    import control as ct

    if dt_s is None:
        k, _, e = ct.lqr(a, b, q, rr)
        return np.asarray(k).ravel(), np.asarray(e)
    k, _, e = ct.dlqr(a, b, q * dt_s, rr * dt_s)
    return np.asarray(k).ravel(), _continuous(np.asarray(e), dt_s)


def design_lqr(machine: Machine, *, q_diag=(1000.0, 1.0, 1.0), r: float = 0.01,
               dt_s: float | None = None) -> dict[str, AxisDesign]:
    """LQR gains per axis (python-control ``lqr``, or ``dlqr`` with ``dt_s``) for
    ``J = int x'Qx + u'Ru dt`` (Eq. 5.41)."""
    q, rr = _weights(q_diag, r, 3)
    return {axis: AxisDesign(*_lqr(a, b, q, rr, dt_s))
            for axis, a, b in _axis_matrices(machine, dt_s)}


def design_lqi(machine: Machine, *, q_diag=(1000.0, 1.0, 1.0), q_integral: float = 20000.0,
               r: float = 0.01, dt_s: float | None = None) -> dict[str, AxisDesign]:
    """LQR with integral action per axis. The state is augmented with ``z = int (angle -
    reference) dt``; ``K = [k_angle, k_rate, k_current, k_integral]`` for ``u = -K [x, z]``.
    With ``dt_s`` the design is digital (``z[k+1] = z[k] + dt angle[k]``)."""
    q, rr = _weights((*q_diag, q_integral), r, 4)
    out = {}
    for axis, a3, b3 in _axis_matrices(machine, dt_s):
        a = np.zeros((4, 4))
        a[:3, :3] = a3
        b = np.vstack([b3, [[0.0]]])
        if dt_s is None:
            a[3, 0] = 1.0  # z' = angle (minus reference, which does not affect the gains)
        else:
            a[3, 3], a[3, 0] = 1.0, dt_s
        out[axis] = AxisDesign(*_lqr(a, b, q, rr, dt_s))
    return out


#: Names of the gains in ``K`` (state order) with their units: the voltage is
#: ``u = -K x`` with ``x = (angle, rate, current[, integral of the angle])`` about the
#: reference.
GAIN_NAMES = ("k_angle_V_per_rad", "k_rate_V_s_per_rad", "k_current_V_per_A",
              "k_integral_V_per_rad_s")


def designs_to_json(designs: dict[str, AxisDesign], *, machine: str | None = None,
                    method: str | None = None) -> dict:
    """The ``design --json`` document: ``machine``, ``method``, ``law`` (what the gains mean)
    and per axis in joint order ``{"K": [...], "gains": {name: value}, "poles_1_s":
    [{"re", "im"}, ...]}``."""
    out: dict = {}
    if machine is not None:
        out["machine"] = machine
    if method is not None:
        out["method"] = method
    out["law"] = ("per axis, motor voltage u = -K x (V), x = (angle - reference (rad), rate "
                  "(rad/s), current (A)[, integral of angle - reference (rad s)]); poles of "
                  "the closed loop in 1/s")
    out.update({axis: designs[axis].to_json() for axis in AXES})
    return out
