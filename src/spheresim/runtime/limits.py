"""The supervisor's hard limits, enforced on every axis before the drive whatever the controller
or the flight input asks.

Two blocks, both stepped once per tick:

:class:`ReferenceGuard` (angle, rate, acceleration, on the reference)
    The last stage of every reference (homing, soft start, live, hold, parking). A reference that
    is within the limits and continues the guard's own previous output (to a quarter of one
    tick's worth of the acceleration limit) passes through exactly. Anything else (a jump, a
    switch of reference, an infeasible request) is tracked by a time-optimal law under the
    limits: a two-step dead-beat landing on the requested trajectory when it is within the
    limits, otherwise the largest acceleration towards it that keeps the state inside the
    discrete-safe braking curve ``w^2 / (2 a) + w h / 2 <= distance``
    (:func:`spheresim.control.shaping.axis_accel`, with the requested rate as exact
    feed-forward). The output always has
    ``|qd| <= rate`` and ``|qdd| <= accel``. With angle limits, requested angles are clamped to
    the limits shrunk by the worst stopping distance ``rate^2 / (2 accel) + rate h``, so the
    reference never leaves the limits even when it arrives at full rate.

:class:`CommandLimiter` (voltage, current, torque, rate, angle, on the command)
    Clips the commanded voltages so that, over the next tick, the motor current stays within
    ``current_margin * min(current_limit, peak_torque / Kt)`` (the exact zero-order-hold response
    of ``L di/dt = V - R i - Ke n qd`` at the measured current and rate: with
    ``e = exp(-h R / L)``, ``i(h) = e i + (1 - e) (V - Ke n qd) / R``, monotone over the tick),
    so the torque ``Kt i`` stays within the peak torque; where a measured rate is beyond the rate
    limit (or an angle beyond an angle limit), only a current that slows the ring down (pushes
    it back) is allowed; finally the voltage limit. Non-finite commands become zero. A
    current-commanded servo axis (``bldc-servo``) gets its current demand clipped to the same
    current, and the same rule beyond the rate and angle limits.

:class:`SafetyLimits` holds the numbers, from the machine description with optional
overrides (which may only lower them), and the tolerances beyond which a *measured* breach
latches a fault. Its rate and acceleration limits are the smaller of the motors' capability and
the pilot's envelope (``[pilot]`` of the machine file, docs/safety.md); its jerk limit, the
pilot's, bounds the supervisor's own motions (homing, parking).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..control.shaping import AxisLimits
from ..errors import InputError, MachineError
from ..model.machine import AXES, Machine
from . import rtcore

__all__ = ["CommandLimiter", "ReferenceGuard", "SafetyLimits", "axis_limits"]


@functools.lru_cache(maxsize=32)
def axis_limits(machine: Machine, margin: float = 0.8) -> AxisLimits:
    """:meth:`AxisLimits.from_machine`, cached per machine description (it searches a grid of
    5000 orientations, ~80 ms; machines are immutable and hashable)."""
    return AxisLimits.from_machine(machine, margin=margin)


def _vec3(name: str, value, *, positive: bool = True) -> np.ndarray:
    try:
        a = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}; expected 3 numbers (outer, middle, inner)") from None
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.shape != (3,) or np.any(np.isnan(a)):
        raise InputError(f"{name} = {value!r}; expected 3 numbers (outer, middle, inner)")
    if positive and not np.all((a > 0) & np.isfinite(a)):
        raise InputError(f"{name} = {value!r}; expected 3 positive finite numbers")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SafetyLimits:
    """Per-axis hard limits (joint order outer, middle, inner) and breach tolerances.

    Attributes
    ----------
    rate_rad_s, accel_rad_s2 : (3,) arrays
        Largest |reference rate| (rad/s) and |reference acceleration| (rad/s²): the smaller of
        the motors' capability and the pilot's envelope (``machine.pilot``).
    jerk_rad_s3 : (3,) array
        Largest |jerk| (rad/s³) of the supervisor's own motions (homing, parking): the pilot's.
    angle_min_rad, angle_max_rad : (3,) arrays
        Angle limits (rad); ``-inf``/``+inf`` where an axis has none (the default: every ring
        turns without end).
    voltage_V, current_A, torque_Nm : (3,) arrays
        Largest |command voltage| (V), |motor current| (A) and |motor shaft torque| (N·m).
    resistance, inductance, torque_constant, back_emf_constant, gear_ratio : (3,) arrays
        Motor data for the current prediction (ohm, H, N·m/A, V·s/rad, -).
    rate_tolerance, current_tolerance : float
        Relative excess of a *measured* rate or current (torque) over its limit that latches a
        fault (0.1 = 10 %).
    angle_tolerance_rad : float
        Excess of a measured angle beyond an angle limit that latches a fault (rad).
    current_margin : float
        Fraction of the current limit the command limiter aims at (room for the rate changing
        within the tick).
    servo : (3,) bool array
        Per axis, whether it is a current-commanded servo (``bldc-servo``: its command is a
        current demand, A) rather than a voltage-commanded DC motor.
    """

    rate_rad_s: np.ndarray
    accel_rad_s2: np.ndarray
    jerk_rad_s3: np.ndarray
    angle_min_rad: np.ndarray
    angle_max_rad: np.ndarray
    voltage_V: np.ndarray
    current_A: np.ndarray
    torque_Nm: np.ndarray
    resistance: np.ndarray
    inductance: np.ndarray
    torque_constant: np.ndarray
    back_emf_constant: np.ndarray
    gear_ratio: np.ndarray
    rate_tolerance: float = 0.10
    current_tolerance: float = 0.05
    angle_tolerance_rad: float = math.radians(2.0)
    current_margin: float = 0.95
    servo: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=bool))
    notes: dict = field(default_factory=dict, compare=False)

    @classmethod
    def from_machine(cls, machine: Machine, *, rate_rad_s=None, accel_rad_s2=None,
                     jerk_rad_s3=None, angle_min_rad=None, angle_max_rad=None, voltage_V=None,
                     current_A=None,
                     torque_Nm=None, rate_tolerance: float = 0.10,
                     current_tolerance: float = 0.05,
                     angle_tolerance_rad: float = math.radians(2.0),
                     current_margin: float = 0.95) -> SafetyLimits:
        """Limits from the machine: rate and acceleration the smaller of
        :meth:`AxisLimits.from_machine` with margin 1 (the whole capability of the motors) and
        the pilot's envelope (``machine.pilot``), the pilot's jerk, voltage and current limits
        of the drives, peak torque of the motors, no angle limits. Each can be overridden (a
        number for all axes or three); rate, acceleration, jerk, voltage, current and torque
        may only be lowered.

        Raises
        ------
        InputError
            On a non-positive limit, a limit above the machine's (or the pilot's), angle limits
            that are not ordered, or tolerances out of range.
        MachineError
            For an axis whose actuator type the command limiter does not know.
        """
        for axis, sphere in zip(AXES, machine.spheres, strict=True):
            if sphere.actuator.type not in ("dc-motor", "bldc-servo"):
                raise MachineError(
                    f"{machine.name}: {axis}.actuator.type = {sphere.actuator.type!r}; the "
                    "real-time runtime's limits take 'dc-motor' and 'bldc-servo' actuators")
        servo = np.array([s.actuator.type == "bldc-servo" for s in machine.spheres])
        servo.setflags(write=False)
        cap = axis_limits(machine, 1.0)
        pilot = machine.pilot
        rate_m = np.minimum(cap.rate_rad_s, np.asarray(pilot.rate_rad_s, float))
        accel_m = np.minimum(cap.accel_rad_s2, np.asarray(pilot.accel_rad_s2, float))
        jerk_m = np.asarray(pilot.jerk_rad_s3, float)
        kt = machine.motor_array("torque_constant")
        v_m = machine.motor_array("voltage_limit")
        i_m = machine.motor_array("current_limit")
        tau_m = machine.motor_array("peak_torque")
        rate = rate_m if rate_rad_s is None else _vec3("rate_rad_s", rate_rad_s)
        accel = accel_m if accel_rad_s2 is None else _vec3("accel_rad_s2", accel_rad_s2)
        jerk = jerk_m if jerk_rad_s3 is None else _vec3("jerk_rad_s3", jerk_rad_s3)
        volt = v_m if voltage_V is None else _vec3("voltage_V", voltage_V)
        cur = i_m if current_A is None else _vec3("current_A", current_A)
        tau = tau_m if torque_Nm is None else _vec3("torque_Nm", torque_Nm)
        for name, a, m in (("rate_rad_s", rate, rate_m), ("accel_rad_s2", accel, accel_m),
                           ("jerk_rad_s3", jerk, jerk_m), ("voltage_V", volt, v_m),
                           ("current_A", cur, i_m), ("torque_Nm", tau, tau_m)):
            if np.any(a > m * (1 + 1e-12)):
                j = int(np.argmax(a - m))
                raise InputError(f"{name}[{AXES[j]}] = {a[j]:g} is above the machine's "
                                 f"{m[j]:g} (motors and pilot); the supervisor may only lower it")
        lo = np.full(3, -np.inf) if angle_min_rad is None else _vec3("angle_min_rad",
                                                                    angle_min_rad, positive=False)
        hi = np.full(3, np.inf) if angle_max_rad is None else _vec3("angle_max_rad",
                                                                   angle_max_rad, positive=False)
        if np.any(lo >= hi):
            j = int(np.argmax(lo >= hi))
            raise InputError(f"angle limits of the {AXES[j]} ring: min {lo[j]:g} rad is not below "
                             f"max {hi[j]:g} rad")
        for name, v, lo_v, hi_v in (("rate_tolerance", rate_tolerance, 0.0, 1.0),
                                    ("current_tolerance", current_tolerance, 0.0, 1.0),
                                    ("angle_tolerance_rad", angle_tolerance_rad, 0.0, 1.0),
                                    ("current_margin", current_margin, 0.5, 1.0)):
            if not (isinstance(v, (int, float)) and lo_v <= v <= hi_v):
                raise InputError(f"{name} = {v!r}; expected a number in [{lo_v}, {hi_v}]")
        lo.setflags(write=False)
        hi.setflags(write=False)
        jerk = np.array(jerk, dtype=float)
        jerk.setflags(write=False)
        return cls(rate_rad_s=rate, accel_rad_s2=accel, jerk_rad_s3=jerk, angle_min_rad=lo,
                   angle_max_rad=hi,
                   voltage_V=volt, current_A=np.minimum(cur, tau / kt), torque_Nm=tau,
                   resistance=machine.motor_array("resistance"),
                   inductance=machine.motor_array("inductance"), torque_constant=kt,
                   back_emf_constant=machine.motor_array("back_emf_constant"),
                   gear_ratio=machine.gear_ratios, rate_tolerance=float(rate_tolerance),
                   current_tolerance=float(current_tolerance),
                   angle_tolerance_rad=float(angle_tolerance_rad),
                   current_margin=float(current_margin), servo=servo)

    @property
    def has_angle_limits(self) -> bool:
        """Whether any axis has a finite angle limit."""
        return bool(np.any(np.isfinite(self.angle_min_rad) | np.isfinite(self.angle_max_rad)))

    def as_axis_limits(self) -> AxisLimits:
        """Rate and acceleration as :class:`AxisLimits`."""
        return AxisLimits(rate_rad_s=self.rate_rad_s, accel_rad_s2=self.accel_rad_s2)

    def to_json(self) -> dict:
        """The limits as a JSON-serialisable dict."""
        def arr(a):
            return [float(x) if math.isfinite(x) else None for x in a]
        return {"rate_rad_s": arr(self.rate_rad_s), "accel_rad_s2": arr(self.accel_rad_s2),
                "jerk_rad_s3": arr(self.jerk_rad_s3),
                "angle_min_rad": arr(self.angle_min_rad), "angle_max_rad": arr(self.angle_max_rad),
                "voltage_V": arr(self.voltage_V), "current_A": arr(self.current_A),
                "torque_Nm": arr(self.torque_Nm), "rate_tolerance": self.rate_tolerance,
                "current_tolerance": self.current_tolerance,
                "angle_tolerance_rad": self.angle_tolerance_rad}


class ReferenceGuard:
    """Rate, acceleration and angle limits on the reference (module docstring); a thin wrapper
    over the compiled law :func:`~.rtcore.guard_step`.

    Parameters
    ----------
    limits : SafetyLimits
    period_s : float
        Tick period ``h`` (s).

    Attributes
    ----------
    q, qd : (3,) arrays
        The guard's state: the reference at the start of the next tick.
    limited : (3,) bool array
        Per axis, whether the last step had to depart from the request.
    """

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        self.limits = limits
        self.h = float(period_s)
        vmax = np.array(limits.rate_rad_s, dtype=float)
        amax = np.array(limits.accel_rad_s2, dtype=float)
        stop = vmax * vmax / (2.0 * amax) + vmax * self.h
        lo = np.where(np.isfinite(limits.angle_min_rad), limits.angle_min_rad + stop, -np.inf)
        hi = np.where(np.isfinite(limits.angle_max_rad), limits.angle_max_rad - stop, np.inf)
        for j in range(3):
            if lo[j] > hi[j]:
                raise InputError(
                    f"angle limits of the {AXES[j]} ring are narrower than twice the stopping "
                    f"distance at the rate limit ({stop[j]:.3g} rad): lower the rate limit")
        row = {"vmax_rad_s": vmax, "amax_rad_s2": amax, "lo_rad": lo, "hi_rad": hi,
               # Pass-through tolerances: a quarter of one tick of the acceleration limit.
               "tol_q_rad": 0.25 * amax * self.h * self.h + 1e-12,
               "tol_v_rad_s": 0.25 * amax * self.h}
        #: The compiled law's parameters, rows :data:`~.rtcore.GUARD_FIELDS`.
        self.params = np.ascontiguousarray([row[f] for f in rtcore.GUARD_FIELDS], dtype=float)
        self.params.setflags(write=False)
        self._state = np.zeros((2, 3))
        self._req = np.zeros((3, 3))
        self._out = np.zeros((4, 3))
        self.reset(np.zeros(3))

    def reset(self, q, qd=None) -> None:
        """Put the reference at ``q`` (rad) with rate ``qd`` (rad/s, clipped to the limit)."""
        x = np.array(q, dtype=float).reshape(3)
        vmax = self.params[rtcore.G_VMAX]
        v = np.zeros(3) if qd is None else np.clip(np.array(qd, dtype=float).reshape(3),
                                                   -vmax, vmax)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            raise ValueError(f"ReferenceGuard.reset: non-finite state {x}, {v}")
        self._state[0] = x
        self._state[1] = v
        self._out[:] = 0.0
        self._out[0] = x
        self._out[1] = v

    @property
    def last(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The last step's output ``(q, qd, qdd)`` (copies; after a reset: the reset state at
        rest)."""
        o = self._out
        return o[0].copy(), o[1].copy(), o[2].copy()

    @property
    def state_buffer(self) -> np.ndarray:
        """The guard's (2, 3) state (angle, rate at the next tick's start) itself, no copy: for
        the tick, read-only."""
        return self._state

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The compiled law's own arrays ``(params, state, request, output)`` (no copies: for
        the steady tick, :func:`~.rtcore.tick_core`, which steps them in place)."""
        return self.params, self._state, self._req, self._out

    @property
    def limited(self) -> np.ndarray:
        """Per axis, whether the last step had to depart from the request."""
        return self._out[3] != 0.0

    @property
    def q(self) -> np.ndarray:
        """The reference angle at the next tick's start (rad)."""
        return self._state[0].copy()

    @property
    def qd(self) -> np.ndarray:
        """The reference rate at the next tick's start (rad/s)."""
        return self._state[1].copy()

    def step_into(self, q_d, qd_d, qdd_d) -> np.ndarray:
        """:meth:`step` without copies, for the tick: returns the guard's own (4, 3) output
        buffer (angle, rate, acceleration, limited), valid until the next step."""
        req = self._req
        req[0] = q_d
        req[1] = qd_d
        req[2] = qdd_d
        rtcore.guard_step(self.params, self._state, self.h, req, self._out)
        return self._out

    def step(self, q_d, qd_d, qdd_d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference for this tick from the requested ``(q, qd, qdd)`` at its start.

        Returns ``(q, qd, qdd)``: angle and rate at the start of the tick, acceleration held
        over it; within the limits by construction. A non-finite request holds the reference
        (braking to rest at its current angle).
        """
        self.step_into(q_d, qd_d, qdd_d)
        return self.last


class CommandLimiter:
    """Voltage, current, torque, rate and angle limits on the motor command (module docstring);
    a thin wrapper over the compiled law :func:`~.rtcore.command_limit`.

    Parameters
    ----------
    limits : SafetyLimits
    period_s : float
        Tick period (s): the command is held for that long.

    Attributes
    ----------
    counts : dict[str, int]
        How many axis-ticks each limit bound: ``voltage``, ``current``, ``rate``, ``angle``,
        ``non_finite``.
    """

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        self.limits = limits
        h = float(period_s)
        row = {"resistance": limits.resistance,
               "emf_constant": limits.back_emf_constant * limits.gear_ratio,
               "decay": np.exp(-h * limits.resistance / limits.inductance),
               "current_A": limits.current_A * limits.current_margin,
               "voltage_V": limits.voltage_V, "rate_rad_s": limits.rate_rad_s,
               "angle_min_rad": limits.angle_min_rad, "angle_max_rad": limits.angle_max_rad,
               "servo": np.asarray(limits.servo, dtype=float)}
        #: The compiled law's parameters, rows :data:`~.rtcore.LIMITER_FIELDS`.
        self.params = np.ascontiguousarray([row[f] for f in rtcore.LIMITER_FIELDS],
                                           dtype=float)
        self.params.setflags(write=False)
        self._counts = np.zeros(len(rtcore.LIMITER_COUNTS), dtype=np.int64)
        self._v = np.zeros(3)
        self._q = np.zeros(3)
        self._qd = np.zeros(3)
        self._i = np.zeros(3)
        self._out = np.zeros(3)

    @property
    def counts(self) -> dict[str, int]:
        """How many axis-ticks each limit bound (a snapshot)."""
        return {k: int(n) for k, n in zip(rtcore.LIMITER_COUNTS, self._counts, strict=True)}

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The compiled law's parameters and counters ``(params, counts)`` (no copies: for the
        steady tick, :func:`~.rtcore.tick_core`)."""
        return self.params, self._counts

    def reset_counts(self) -> None:
        """Set every counter to zero."""
        self._counts[:] = 0

    def limit_into(self, v_cmd, q, qd, i) -> np.ndarray:
        """:meth:`limit` into the limiter's own (3,) buffer (valid until the next call)."""
        self._v[:] = v_cmd
        self._q[:] = q
        self._qd[:] = qd
        self._i[:] = i
        rtcore.command_limit(self.params, self._v, self._q, self._qd, self._i, self._out,
                             self._counts)
        return self._out

    def limit(self, v_cmd, q, qd, i) -> np.ndarray:
        """The command (V, (3,)) within the limits for measured angles ``q``, rates ``qd`` and
        currents ``i``."""
        return self.limit_into(v_cmd, q, qd, i).copy()
