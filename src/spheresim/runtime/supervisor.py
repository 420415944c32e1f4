"""The supervisor: the state machine, the watchdog, the limits and the e-stop around the loop.

A person sits in the machine. Nothing the flight input, the controller or an operator does may
move the rings outside the limits, and every stop ends with the machine parked at home or in
e-stop with the motors off.

States
------
``idle``     motors off (zero voltage), nothing homed; the reference follows the measurement.
``homing``   from the measured angles to home along a jerk-limited path (brake to rest, then
             return; :class:`~spheresim.runtime.paths.HomePath`), the shortest way round on each
             ring (home is the multiple of 2 pi nearest the braking point).
``ready``    holding home, waiting for a fresh live reference.
``engaged``  following the live reference: first a *soft start* (a quintic blend from home to
             the live reference), then live; a watchdog *hold* when no valid sample came for
             ``watchdog_s``; parking after a further ``park_after_s``.
``parking``  back home along a jerk-limited path (brake, then return) from the state the
             reference (or, after a tracking fault, the machine) is in, shortest way round. A
             path that cannot be planned is an e-stop (``motion plan failed: ...``).
``parked``   holding home. The end of every normal run.
``fault``    transient: a fault latches, is recorded, and the machine parks at once
             (``fault -> parking``). A fault while parking escalates to ``estop``. ``start`` is
             refused while a fault is latched; ``reset`` (in ``parked``) clears it.
``estop``    latched until ``reset``: the drive gets zero voltage (or its brake), whatever
             else happens. ``reset`` leads to ``idle``; the machine does not move again until an
             explicit ``start`` (a reset does not restart, as ISO 13850 asks).

Allowed transitions (:data:`TRANSITIONS`; everything else is refused and logged)::

    idle     -> homing (start), parking (park), fault, estop
    homing   -> ready (home reached), parking (park), fault, estop
    ready    -> engaged (fresh live reference), parking (park, watchdog), fault, estop
    engaged  -> parking (park, watchdog, end of run), fault, estop
    parking  -> parked (home reached), estop (fault while parking, or timeout)
    parked   -> homing (start), fault, estop
    fault    -> parking (always, at once), estop
    estop    -> idle (reset)

Faults (latched): a measured rate beyond ``(1 + rate_tolerance)`` times the rate limit, a
measured current beyond ``(1 + current_tolerance)`` times the current limit (the torque limit
over ``Kt``, whichever is smaller), a measured angle beyond an angle limit by more than
``angle_tolerance_rad``, a tracking error beyond ``max_tracking_error_rad``, homing that does not
reach home in time, a drive reporting a fault, an exception in a block of the loop (reported by
the loop through :meth:`Supervisor.fault`). E-stops: the API (:meth:`Supervisor.estop`, thread
safe), keyboard and UDP commands (see :mod:`spheresim.runtime.commands`), drive feedback missing
or invalid for longer than ``drive_timeout_s``, a drive reporting its e-stop input, a fault while
parking, parking that does not finish in time, a homing or parking path that cannot be planned.

Limits: every reference goes through the :class:`~spheresim.runtime.limits.ReferenceGuard`
(angle, rate, acceleration) and every command through the
:class:`~spheresim.runtime.limits.CommandLimiter` (voltage, current, torque, rate, angle) before
the drive.

Every transition is recorded as ``[t, from, to, reason]`` in :attr:`Supervisor.transitions`, and
every transition, refusal, command and fault as an event dict in :attr:`Supervisor.events` (the
loop writes them to the event log).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from ..control.shaping import AxisLimits
from ..errors import InputError
from ..model.machine import AXES, Machine
from . import rtcore
from .drives import STATUS_ESTOP_INPUT, STATUS_FAULT
from .limits import CommandLimiter, ReferenceGuard, SafetyLimits, axis_limits
from .momentum_observer import DEFAULT_BANDWIDTH_RAD_S, DEFAULT_MAX_RESIDUAL_FRACTION
from .paths import HomePath, KinematicLimits, PlanError, SoftStart
from .states import MODES, STATES

__all__ = ["COMMANDS", "MODES", "STATES", "TRANSITIONS", "Supervisor", "SupervisorConfig",
           "SupervisorOutput", "TransitionRefused"]


#: The allowed transitions: state -> states it may go to. Anything else is refused.
TRANSITIONS: dict[str, frozenset[str]] = {
    "idle": frozenset({"homing", "parking", "fault", "estop"}),
    "homing": frozenset({"ready", "parking", "fault", "estop"}),
    "ready": frozenset({"engaged", "parking", "fault", "estop"}),
    "engaged": frozenset({"parking", "fault", "estop"}),
    "parking": frozenset({"parked", "estop"}),
    "parked": frozenset({"homing", "fault", "estop"}),
    "fault": frozenset({"parking", "estop"}),
    "estop": frozenset({"idle"}),
}

#: Operator commands (API, keyboard, UDP).
COMMANDS: tuple[str, ...] = ("start", "park", "estop", "reset")

#: States in which the controller drives the machine.
_ACTIVE = frozenset({"homing", "ready", "engaged", "parking", "parked"})


def _vec(a) -> np.ndarray:
    """A (3,) float64 array of drive feedback for the compiled check (no copy when it is one
    already; anything else is converted, and a wrong shape raises ValueError)."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (3,):
        return a
    return np.ascontiguousarray(np.asarray(a, dtype=float).reshape(3))


class TransitionRefused(Exception):
    """A transition the table does not allow (raised only by ``transition(..., strict=True)``)."""


#: Upper bounds of the supervisor's timeouts, s, and why: a larger value would switch the
#: safety function off in effect (a watchdog of 1e9 s never holds on a dead source). A long
#: hold (``park_after_s``) is not bounded: the machine holds still on its last target.
_SAFETY_MAXIMA: dict[str, tuple[float, str]] = {
    "watchdog_s": (2.0, "the source's silence after which the machine holds; a longer one "
                   "flies on for that long on a dead source"),
}


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of the supervisor (times s, angles rad, rates rad/s).

    Attributes
    ----------
    watchdog_s : float
        No valid sample for this long -> hold the last reference (at most 2 s).
    park_after_s : float
        Holding for this long more -> park.
    drive_timeout_s : float
        Drive feedback missing or invalid for longer -> e-stop (the machine cannot be driven
        blind). Until then the last feedback, extrapolated with its rates, is used.
    startup_timeout_s : float
        A ``start`` waits this long for the drive's first feedback, then e-stops.
    home_rate_fraction, home_accel_fraction : float
        Homing and parking rate/acceleration (the return phase) as fractions of the shaping
        limits.
    home_jerk_fraction : float
        Jerk of the return phase as a fraction of the jerk limit (the pilot's).
    brake_accel_fraction : float
        Deceleration of the braking phase of homing/parking as a fraction of the shaping
        acceleration limits (its jerk is the full jerk limit).
    soft_start_s, resume_soft_start_s : float
        Shortest soft-start ramp from home, and after a hold or a new stream.
    soft_start_rate_fraction, soft_start_accel_fraction : float
        Budget of the blend's own part, as fractions of the shaping limits (sets the ramp time
        for a far target).
    home_tolerance_rad, home_rate_tolerance_rad_s : float
        "At home": angle and rate within these after the path's end.
    settle_timeout_s : float
        Time after a homing/parking path's end to be at home (else a fault / an e-stop).
    standstill_rate_rad_s, standstill_timeout_s : float
        After an e-stop the run ends only once every measured rate is below
        ``standstill_rate_rad_s``, ticking and logging the braking meanwhile, or after
        ``standstill_timeout_s`` (reported as not confirmed).
    max_tracking_error_rad : float
        Tracking error that latches a fault.
    model_bandwidth_rad_s, max_model_residual_fraction : float
        The momentum observer on a real drive's feedback (:mod:`~.momentum_observer`): its
        bandwidth, and the torque the machine file does not explain, as a fraction of a
        ring's torque limit, that e-stops the machine.
    rate_limit_rad_s, accel_limit_rad_s2, jerk_limit_rad_s3, angle_min_rad, angle_max_rad,
    voltage_limit_V, current_limit_A, torque_limit_Nm : number, 3 numbers or None
        Overrides of the hard limits (see :meth:`SafetyLimits.from_machine`).
    rate_tolerance, current_tolerance, angle_tolerance_rad : float
        Measured breach beyond which a fault latches.
    """

    watchdog_s: float = 0.1
    park_after_s: float = 2.0
    drive_timeout_s: float = 0.02
    startup_timeout_s: float = 1.0
    home_rate_fraction: float = 0.5
    home_accel_fraction: float = 0.25
    home_jerk_fraction: float = 0.25
    brake_accel_fraction: float = 0.5
    soft_start_s: float = 2.0
    resume_soft_start_s: float = 0.5
    soft_start_rate_fraction: float = 0.4
    soft_start_accel_fraction: float = 0.2
    home_tolerance_rad: float = math.radians(0.5)
    home_rate_tolerance_rad_s: float = math.radians(2.0)
    settle_timeout_s: float = 3.0
    standstill_rate_rad_s: float = math.radians(0.5)
    standstill_timeout_s: float = 10.0
    max_tracking_error_rad: float = math.radians(15.0)
    model_bandwidth_rad_s: float = DEFAULT_BANDWIDTH_RAD_S
    max_model_residual_fraction: float = DEFAULT_MAX_RESIDUAL_FRACTION
    rate_limit_rad_s: object = None
    accel_limit_rad_s2: object = None
    jerk_limit_rad_s3: object = None
    angle_min_rad: object = None
    angle_max_rad: object = None
    voltage_limit_V: object = None
    current_limit_A: object = None
    torque_limit_Nm: object = None
    rate_tolerance: float = 0.10
    current_tolerance: float = 0.05
    angle_tolerance_rad: float = math.radians(2.0)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", float):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise InputError(f"SupervisorConfig.{f.name} = {v!r}; expected a number")
                if v < 0 or (v == 0 and f.name not in ("rate_tolerance", "current_tolerance",
                                                       "angle_tolerance_rad")):
                    raise InputError(f"SupervisorConfig.{f.name} = {v!r}; expected a positive "
                                     "number")
        for name, (most, why) in _SAFETY_MAXIMA.items():
            if getattr(self, name) > most:
                raise InputError(f"SupervisorConfig.{name} = {getattr(self, name)!r}; expected "
                                 f"at most {most:g} s ({why})")
        if self.model_bandwidth_rad_s > 100.0:
            # (a faster residual would mostly follow the feedback's noise; 100 rad/s is a
            # 10 ms lag already)
            raise InputError(f"SupervisorConfig.model_bandwidth_rad_s = "
                             f"{self.model_bandwidth_rad_s!r}; expected at most 100 rad/s")
        for name in ("home_rate_fraction", "home_accel_fraction", "home_jerk_fraction",
                     "brake_accel_fraction", "soft_start_rate_fraction",
                     "soft_start_accel_fraction", "max_model_residual_fraction"):
            if getattr(self, name) > 1.0:
                raise InputError(f"SupervisorConfig.{name} = {getattr(self, name)!r}; expected a "
                                 "fraction in (0, 1]")


class SupervisorOutput(NamedTuple):
    """What the supervisor decided for one tick (a named tuple: made every tick, and a frozen
    dataclass cost several times more to build).

    Attributes
    ----------
    active : bool
        Whether the controller drives the machine (False: zero voltage / brake).
    q, qd, qdd : (3,) arrays
        The reference (rad, rad/s, rad/s²) for the controller, within the limits; the measured
        angles (and zeros) when not active. While active they are the reference guard's own
        buffers: valid for this tick (copy them to keep them).
    mode : str
        Reference mode: ``off``, ``homing``, ``hold-home``, ``soft-start``, ``live``, ``hold``,
        ``parking``.
    """

    active: bool
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    mode: str


class Supervisor:
    """The state machine of the module docstring.

    Parameters
    ----------
    machine : Machine
    period_s : float
        Tick period (s).
    config : SupervisorConfig, optional
    shaping_limits : AxisLimits, optional
        The live shaping limits (default ``AxisLimits.from_machine(machine)``); homing, parking
        and soft-start budgets are fractions of them.

    Attributes
    ----------
    state : str
    transitions : list of [t, from, to, reason]
    events : collections.deque of dict
        Events not yet taken by the loop (``pop_events``).
    fault_latched : str or None
        The reason of the latched fault.
    estop_reason : str or None
    limits : SafetyLimits
    guard : ReferenceGuard
    command_limiter : CommandLimiter
    home : (3,) array
        The current homing/parking goal (rad).
    """

    def __init__(self, machine: Machine, *, period_s: float,
                 config: SupervisorConfig | None = None,
                 shaping_limits: AxisLimits | None = None) -> None:
        self.machine = machine
        self.config = config or SupervisorConfig()
        c = self.config
        self.h = float(period_s)
        self.limits = SafetyLimits.from_machine(
            machine, rate_rad_s=c.rate_limit_rad_s, accel_rad_s2=c.accel_limit_rad_s2,
            jerk_rad_s3=c.jerk_limit_rad_s3,
            angle_min_rad=c.angle_min_rad, angle_max_rad=c.angle_max_rad,
            voltage_V=c.voltage_limit_V, current_A=c.current_limit_A,
            torque_Nm=c.torque_limit_Nm, rate_tolerance=c.rate_tolerance,
            current_tolerance=c.current_tolerance, angle_tolerance_rad=c.angle_tolerance_rad)
        shaping = shaping_limits or axis_limits(machine)
        # The live shaping never asks more than the hard limits allow.
        self.shaping_limits = AxisLimits(
            rate_rad_s=np.minimum(shaping.rate_rad_s, self.limits.rate_rad_s),
            accel_rad_s2=np.minimum(shaping.accel_rad_s2, self.limits.accel_rad_s2))
        sl = self.shaping_limits
        self._home_rate = sl.rate_rad_s * c.home_rate_fraction
        self._home_accel = sl.accel_rad_s2 * c.home_accel_fraction
        self._soft_rate = sl.rate_rad_s * c.soft_start_rate_fraction
        self._soft_accel = sl.accel_rad_s2 * c.soft_start_accel_fraction
        jerk = self.limits.jerk_rad_s3
        #: Limits of the braking phase and of the return phase of homing and parking.
        self.brake_limits = KinematicLimits(self.limits.rate_rad_s,
                                            sl.accel_rad_s2 * c.brake_accel_fraction, jerk)
        self.home_limits = KinematicLimits(self._home_rate, self._home_accel,
                                           jerk * c.home_jerk_fraction)
        self.guard = ReferenceGuard(self.limits, self.h)
        self.command_limiter = CommandLimiter(self.limits, self.h)
        lim = self.limits
        trip = {"rate_rad_s": lim.rate_rad_s * (1.0 + lim.rate_tolerance),
                "current_A": lim.current_A * (1.0 + lim.current_tolerance),
                "lo_rad": lim.angle_min_rad - lim.angle_tolerance_rad,
                "hi_rad": lim.angle_max_rad + lim.angle_tolerance_rad}
        #: Thresholds of the measured checks (:func:`~.rtcore.measured_check`), rows
        #: :data:`~.rtcore.TRIP_FIELDS`.
        self.trip = np.ascontiguousarray([trip[f] for f in rtcore.TRIP_FIELDS], dtype=float)
        self.trip.setflags(write=False)
        # The measured state (angles, rates, currents) this tick: one buffer, written in place
        # by the compiled feedback check; _fb_q/_fb_qd/_fb_i are views of it.
        self._x = np.zeros(9)

        self.state = "idle"
        self.state_since = 0.0
        self.transitions: list[list] = []
        self.events: deque = deque()
        self.fault_latched: str | None = None
        self.estop_reason: str | None = None
        self.faults: list[list] = []
        self.mode = "off"
        self.home = np.zeros(3)
        self._commands: deque = deque()
        self._estop_flag = threading.Event()
        self._estop_pending: deque = deque()
        self._path: HomePath | None = None
        #: The path asked for and not planned yet: (t0, q, qd, qdd) (:meth:`plan_pending`).
        self._path_asked: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._program_chain = None  # the chain of the last step (for plan_pending's program)
        self._soft: SoftStart | None = None
        self._epoch = -1
        #: The chain's epoch when the engaging resynchronisation was asked for (None: not asked).
        self._engage_asked: int | None = None
        self._holding = False
        self._fb_q: np.ndarray | None = None  # None until the first good feedback
        self._fb_qd = self._x[3:6]
        self._fb_i = self._x[6:9]
        self._zeros = np.zeros(3)
        self._zeros.setflags(write=False)
        self._fb_t = 0.0
        self._fb_bad_since: float | None = None
        self._tracking_ok = True
        self._pending_start: tuple[float, str] | None = None
        self.t = 0.0
        # The steady tick's program (rtcore.tick_core): what this state flies, set at the end
        # of every step and cleared by every transition; K_NONE: the Python step must run.
        prog = {"kind": rtcore.K_NONE, "mode": 0.0, "h": self.h, "watchdog_s": c.watchdog_s,
                "park_after_s": c.park_after_s, "settle_s": c.settle_timeout_s,
                "track_rad": c.max_tracking_error_rad, "home_tol_rad": c.home_tolerance_rad,
                "home_tol_rad_s": c.home_rate_tolerance_rad_s, "since": 0.0, "holding": 0.0,
                "soft": 0.0, "epoch": -1.0}
        self.program = np.array([prog[f] for f in rtcore.PROGRAM_FIELDS], dtype=float)
        self._no_path = np.zeros((3, rtcore.HP_WIDTH))
        self._no_soft = np.zeros((3, rtcore.SS_WIDTH))
        #: The packed path and soft start the program flies (zeros when none).
        self.program_path = self._no_path
        self.program_soft = self._no_soft

    # -- thread-safe requests ------------------------------------------------------------------
    def estop(self, reason: str = "api") -> None:
        """Request an e-stop (any thread). It takes effect at the supervisor's next step, and
        the loop writes zero voltage already in the tick it sees the request."""
        self._estop_pending.append(str(reason))
        self._estop_flag.set()

    @property
    def requests_pending(self) -> bool:
        """An e-stop, a command or a start waits for the next step (the steady tick then
        leaves the tick to the step)."""
        return bool(self._estop_pending or self._commands or self._pending_start is not None)

    def steady_done(self, t: float, mode: str) -> None:
        """Bookkeeping after a steady tick (:func:`~.rtcore.tick_core`) flew ``mode`` at ``t``:
        where the step would have left it (time, feedback time, tracking within bounds)."""
        self.t = self._fb_t = t
        self._tracking_ok = True
        self.mode = mode

    @property
    def estop_requested(self) -> bool:
        """An e-stop has been requested and not yet processed (or the state is ``estop``)."""
        return self._estop_flag.is_set() or self.state == "estop"

    def request(self, command: str, reason: str = "api") -> None:
        """Queue an operator command (any thread): ``start``, ``park``, ``reset`` or ``estop``.

        Raises
        ------
        InputError
            For an unknown command.
        """
        if command not in COMMANDS:
            raise InputError(f"command {command!r} is unknown; expected one of "
                             f"{', '.join(COMMANDS)}")
        if command == "estop":
            self.estop(reason)
            return
        self._commands.append((command, str(reason)))

    # -- bookkeeping -----------------------------------------------------------------------------
    def _event(self, kind: str, **kw) -> None:
        self.events.append({"t": round(self.t, 6), "kind": kind, **kw})

    def pop_events(self) -> list[dict]:
        """Take the events recorded since the last call."""
        out = []
        while self.events:
            out.append(self.events.popleft())
        return out

    def transition(self, to: str, t: float, reason: str, *, strict: bool = False) -> bool:
        """Go to state ``to`` if the table allows it; record it. Returns whether it happened.

        A refused transition is logged as a ``refused`` event (and raises
        :class:`TransitionRefused` when ``strict``).
        """
        frm = self.state
        if to not in STATES or to not in TRANSITIONS[frm]:
            self._event("refused", frm=frm, to=to, reason=reason)
            if strict:
                raise TransitionRefused(f"{frm} -> {to} is not allowed ({reason})")
            return False
        # No steady tick until a step has set the program for the new state (a transition
        # outside the step, e.g. a fault from the loop, leaves the next tick to the step).
        self.program[rtcore.PR_KIND] = rtcore.K_NONE
        self._engage_asked = None
        self.transitions.append([round(t, 6), frm, to, reason])
        self._event("transition", frm=frm, to=to, reason=reason)
        self.state = to
        self.state_since = t
        return True

    # -- faults and e-stop -----------------------------------------------------------------------
    def fault(self, t: float, reason: str) -> None:
        """Latch a fault: park (from ``parking``, or when parking is impossible: e-stop)."""
        self.t = t
        self.faults.append([round(t, 6), reason])
        self._event("fault", reason=reason, state=self.state)
        if self.state in ("estop",):
            return
        if self.fault_latched is None:
            self.fault_latched = reason
        if self.state in ("parking", "fault"):
            self._do_estop(t, f"fault while parking: {reason}")
            return
        if not self.transition("fault", t, reason):
            self._do_estop(t, f"fault not handled in {self.state}: {reason}")
            return
        if self._fb_q is None:
            self._do_estop(t, "fault with no drive feedback: cannot park")
            return
        self._start_parking(t, f"parking after fault: {reason}", from_measured=True)

    def estop_now(self, t: float, reason: str) -> None:
        """Enter e-stop at ``t`` (s) at once, without waiting for a step: the loop's last
        resort when the step itself has failed (:meth:`estop` asks the next step)."""
        self._do_estop(t, reason)

    def _do_estop(self, t: float, reason: str) -> None:
        if self.state == "estop":
            self._event("estop_repeat", reason=reason)
            return
        self.estop_reason = reason
        self.transition("estop", t, reason)
        self._path = self._soft = None
        self._path_asked = None

    # -- commands ----------------------------------------------------------------------------------
    def _command(self, t: float, cmd: str, reason: str) -> None:
        self._event("command", command=cmd, reason=reason, state=self.state)
        if cmd == "start":
            if self.fault_latched is not None:
                self._event("refused", frm=self.state, to="homing",
                            reason=f"start refused: fault latched ({self.fault_latched}); reset "
                                   "first")
            elif self.state in ("idle", "parked"):
                if self._fb_q is not None:
                    self._start_homing(t, f"start ({reason})")
                else:  # wait for the drive's first feedback (a UDP drive answers commands)
                    self._pending_start = (t, reason)
            else:
                self._event("refused", frm=self.state, to="homing",
                            reason=f"start refused in {self.state}")
        elif cmd == "park":
            if self.state in ("idle", "homing", "ready", "engaged"):
                if self._fb_q is not None:
                    self._start_parking(t, f"park ({reason})",
                                        from_measured=self.state in ("idle", "homing"))
                else:
                    self._do_estop(t, "park requested with no drive feedback")
            elif self.state in ("parking", "parked"):
                self._event("ignored", command=cmd, reason=f"already {self.state}")
            else:
                self.transition("parking", t, f"park ({reason})")  # refused and logged
        elif cmd == "reset":
            if self.state == "estop":
                self.estop_reason = None
                self.fault_latched = None
                self.transition("idle", t, f"reset ({reason})")
            elif self.state == "parked" and self.fault_latched is not None:
                self._event("fault_cleared", reason=f"reset ({reason})", fault=self.fault_latched)
                self.fault_latched = None
            else:
                self._event("refused", frm=self.state, to=self.state,
                            reason=f"reset refused in {self.state}")

    def start(self, reason: str = "start") -> None:
        """Queue a ``start`` (taken at the next step)."""
        self.request("start", reason)

    def park(self, reason: str = "park") -> None:
        """Queue a ``park`` (taken at the next step)."""
        self.request("park", reason)

    def reset(self, reason: str = "reset") -> None:
        """Queue a ``reset`` (taken at the next step)."""
        self.request("reset", reason)

    # -- paths -----------------------------------------------------------------------------------
    def _start_homing(self, t: float, reason: str) -> None:
        if not self.transition("homing", t, reason):
            return
        q = np.array(self._fb_q, dtype=float)  # a copy (None: NaN, a failed plan: e-stop)
        qd = np.clip(self._fb_qd, -self.limits.rate_rad_s, self.limits.rate_rad_s)
        self.guard.reset(q, qd)
        self._new_path(t, q, qd, np.zeros(3))

    def _start_parking(self, t: float, reason: str, *, from_measured: bool) -> None:
        """Go to ``parking`` along a new path (or e-stop if it cannot be planned)."""
        if not self.transition("parking", t, reason):
            return
        if from_measured or not self._tracking_ok:
            q = np.array(self._fb_q, dtype=float)  # a copy (None: NaN, a failed plan: e-stop)
            qd = np.clip(self._fb_qd, -self.limits.rate_rad_s, self.limits.rate_rad_s)
            qdd = np.zeros(3)
            self.guard.reset(q, qd)
        else:
            q, qd, qdd = self.guard.last
            q, qd = self.guard.q, self.guard.qd  # the reference at this tick's start
        self._soft = None
        self._new_path(t, q, qd, qdd)

    def _new_path(self, t: float, q, qd, qdd) -> None:
        """Ask for a homing/parking path from ``(q, qd, qdd)`` at ``t`` (planned by
        :meth:`plan_pending`). Until it is planned the reference is its start state, which is
        where a path from it is at ``t``."""
        lim = self.limits
        # The start state within the hard limits (the guard's output always is; the measured
        # rate is clipped by the callers): what the path starts from is what the guard passes.
        qdd = np.clip(np.asarray(qdd, dtype=float), -lim.accel_rad_s2, lim.accel_rad_s2)
        self._path = None
        self._path_asked = (t, np.array(q, dtype=float), np.array(qd, dtype=float), qdd)

    def plan_pending(self) -> None:
        """Plan the path asked for by the last step, if any; a plan that fails is an e-stop.

        Why not in the step that asks: planning (:class:`~.paths.HomePath`, two ruckig plans
        and their packing) takes 0.3-0.7 ms here, most of a 1-kHz tick. The tick that asks
        needs only the path's start (its own reference); the real-time loop calls this after
        that tick's command has gone to the drive, in the period's slack, and the next step
        calls it first if nobody has. So the path is the one the asking tick would have
        planned, from the same state and time, and a failed plan e-stops one tick later at
        most, the drive having been sent the reference's own continuation meanwhile."""
        asked = self._path_asked
        if asked is None:
            return
        self._path_asked = None
        t, q, qd, qdd = asked
        lim = self.limits
        try:
            path = HomePath(t, q, qd, qdd, brake=self.brake_limits, move=self.home_limits,
                            angle_min_rad=lim.angle_min_rad, angle_max_rad=lim.angle_max_rad)
        except PlanError as exc:
            self._path = None
            self._event("plan_failed", frm=[float(x) for x in q], rate=[float(x) for x in qd],
                        accel=[float(x) for x in qdd], error=str(exc)[:300])
            self._do_estop(t, f"motion plan failed: {exc}"[:300])
            return
        self._path = path
        self.home = path.home
        self._event("path", frm=[float(x) for x in q], stop=[float(x) for x in path.stop],
                    to=[float(x) for x in self.home], brake_s=round(path.brake_s, 4),
                    duration_s=round(path.duration_s, 4))
        self._set_program(self._program_chain)  # the steady tick may fly it from the next tick

    def _path_point(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The homing/parking reference at ``t``: the path's, or the start of the one asked for
        (:meth:`_new_path`)."""
        if self._path_asked is not None:
            _, q, qd, qdd = self._path_asked
            return q.copy(), qd.copy(), qdd.copy()
        assert self._path is not None, "a path state with neither a path nor one asked for"
        return self._path.evaluate(t)

    def _at_home(self) -> bool:
        c = self.config
        return bool(rtcore.at_home(self._x, self.home, c.home_tolerance_rad,
                                   c.home_rate_tolerance_rad_s))

    # -- feedback and measured checks ------------------------------------------------------------
    def _feedback(self, t: float, fb) -> bool:
        """Take the drive feedback; returns whether usable feedback exists."""
        good = False
        if fb is not None and bool(getattr(fb, "ok", False)):
            try:
                good = rtcore.take_feedback(_vec(fb.angles), _vec(fb.rates), _vec(fb.currents),
                                            self._x)
            except (TypeError, ValueError, AttributeError):
                good = False
        if good:
            self._fb_q, self._fb_t = self._x[0:3], t
            if self._fb_bad_since is not None:
                self._event("drive_feedback_back", after_s=round(t - self._fb_bad_since, 6))
            self._fb_bad_since = None
            status = int(getattr(fb, "status", 0) or 0)
            if status:
                self._drive_status(t, status)
            return True
        if self._fb_bad_since is None:
            self._fb_bad_since = t
            self._event("drive_feedback_missing")
        if self._fb_q is None:
            if self.state not in ("idle", "estop"):
                self._do_estop(t, "no drive feedback")
            return False
        if t - self._fb_bad_since > self.config.drive_timeout_s:
            self._do_estop(t, f"drive feedback missing or invalid for "
                              f"{t - self._fb_bad_since:.3f} s (> {self.config.drive_timeout_s} s)")
        # Extrapolate the last good feedback meanwhile.
        dt = t - self._fb_t
        self._fb_q += self._fb_qd * dt  # in place: a view of the state buffer
        self._fb_t = t
        return True

    def _drive_status(self, t: float, status: int) -> None:
        if status & STATUS_ESTOP_INPUT and self.state != "estop":
            self._do_estop(t, "drive reports its e-stop input")
        elif status & STATUS_FAULT and self.state not in ("estop", "idle") \
                and self.fault_latched is None:
            self.fault(t, "drive reports a fault")

    def _check_measured(self, t: float) -> None:
        assert self._fb_q is not None, "called only with feedback (_feedback() returned True)"
        active = self.state in _ACTIVE
        code = rtcore.measured_check(self.trip, self._x, self.guard.state_buffer[0],
                                     self.config.max_tracking_error_rad, active)
        if active:
            self._tracking_ok = code // 4 != 4
        if code == 0:
            return
        reason, j = rtcore.CHECK_REASONS[code // 4], code % 4
        q, qd, i = self._fb_q, self._fb_qd, self._fb_i
        if reason == "rate":
            self.fault(t, f"measured rate of the {AXES[j]} ring {qd[j]:.4g} rad/s beyond the "
                          f"limit {self.limits.rate_rad_s[j]:.4g} rad/s "
                          f"(+{self.limits.rate_tolerance:.0%})")
        elif reason == "current":
            self.fault(t, f"measured current of the {AXES[j]} motor {i[j]:.4g} A beyond the "
                          f"current/torque limit {self.limits.current_A[j]:.4g} A "
                          f"(+{self.limits.current_tolerance:.0%})")
        elif reason == "angle":
            self.fault(t, f"measured angle of the {AXES[j]} ring {q[j]:.4g} rad beyond its "
                          "angle limits")
        else:
            err = abs(float(self.guard.state_buffer[0, j]) - float(q[j]))
            self.fault(t, f"tracking error of the {AXES[j]} ring {math.degrees(err):.1f} "
                          f"deg beyond {math.degrees(self.config.max_tracking_error_rad):.1f}"
                          " deg")

    # -- the tick --------------------------------------------------------------------------------
    def _off(self) -> SupervisorOutput:
        self.mode = "off"
        q = self._fb_q if self._fb_q is not None else self.guard.q
        qd = self._fb_qd if self._fb_q is not None else np.zeros(3)
        try:
            self.guard.reset(q, qd)
        except ValueError:
            pass
        return SupervisorOutput(False, np.array(q, dtype=float), np.zeros(3), np.zeros(3), "off")

    def step(self, t: float, fb, chain=None, live=None) -> SupervisorOutput:
        """One tick (:meth:`_step`), then the program of the steady tick for the next one
        (:meth:`_set_program`).

        Parameters
        ----------
        t : float
            Loop time (s).
        fb : DriveFeedback or None
            This tick's drive feedback.
        chain : LiveChain, optional
            The live chain (for its age, epoch and resynchronisation).
        live : tuple (q, qd, qdd) or None
            The live reference of this tick (``chain.reference(t)``), if any.
        """
        self.program[rtcore.PR_KIND] = rtcore.K_NONE
        self._program_chain = chain
        self.plan_pending()  # (the loop normally has, after the last tick's command)
        out = self._step(t, fb, chain, live)
        self._set_program(chain)
        return out

    def _set_program(self, chain) -> None:
        """What the steady tick (:func:`~.rtcore.tick_core`) may fly from the next tick on: the
        state's reference, while nothing but the checks of that function could change it (no
        request queued, feedback good, the path or the soft start packed)."""
        p = self.program
        p[rtcore.PR_KIND] = rtcore.K_NONE
        if (self._fb_q is None or self._fb_bad_since is not None or self._estop_pending
                or self._commands or self._pending_start is not None):
            return
        st = self.state
        kind = rtcore.K_NONE
        self.program_path, self.program_soft = self._no_path, self._no_soft
        if st in ("homing", "parking"):
            if self._path is not None and self._path.packed is not None:
                kind = rtcore.K_PATH
                p[rtcore.PR_MODE] = MODES.index(st)
                self.program_path = self._path.packed
        elif st == "ready":
            kind = rtcore.K_READY
            p[rtcore.PR_SINCE] = self.state_since
        elif st == "parked":
            kind = rtcore.K_PARKED
        elif st == "engaged" and chain is not None and chain.epoch == self._epoch:
            p[rtcore.PR_HOLDING] = 1.0 if self._holding else 0.0
            if self._soft is None:
                kind, p[rtcore.PR_SOFT] = rtcore.K_ENGAGED, 0.0
            elif self._soft.packed is not None:
                kind, p[rtcore.PR_SOFT] = rtcore.K_ENGAGED, 1.0
                self.program_soft = self._soft.packed
        # the live chain's epoch the program is set for (a resync needs the Python step)
        p[rtcore.PR_EPOCH] = chain.epoch if chain is not None else -1
        p[rtcore.PR_KIND] = kind

    def _step(self, t: float, fb, chain=None, live=None) -> SupervisorOutput:
        """One tick of the state machine (:meth:`step`)."""
        self.t = t
        # Clear the flag first: a request arriving meanwhile sets it again (and stays queued).
        if self._estop_flag.is_set():  # (clearing takes the event's lock: only when set)
            self._estop_flag.clear()
        while self._estop_pending:
            self._do_estop(t, f"e-stop: {self._estop_pending.popleft()}")
        have_fb = self._feedback(t, fb)
        while self._commands:
            cmd, why = self._commands.popleft()
            self._command(t, cmd, why)
        if self._pending_start is not None:
            t_req, why = self._pending_start
            if self.state not in ("idle", "parked"):
                self._pending_start = None
            elif self._fb_q is not None:
                self._pending_start = None
                self._start_homing(t, f"start ({why})")
            elif t - t_req > self.config.startup_timeout_s:
                self._pending_start = None
                self._do_estop(t, f"start: no drive feedback within "
                                  f"{self.config.startup_timeout_s:g} s")
        if self.state == "estop" or not have_fb:
            return self._off()
        # _feedback() returns True only once a measurement has been taken: _fb_q is set.
        assert self._fb_q is not None, "feedback reported usable without a measurement"
        self._check_measured(t)
        st = self.state
        if st in ("estop", "idle"):
            return self._off()
        c = self.config
        mode = st
        if st == "homing" or st == "parking":
            path = self._path
            if path is None and self._path_asked is None:  # pragma: no cover - a failed
                self._do_estop(t, "no path to follow")  # plan e-stops at once
                return self._off()
            desired = self._path_point(t)
            if path is None:  # asked for in this tick (a command): planned after it
                pass
            elif path.done(t) and self._at_home():
                self.transition("ready" if st == "homing" else "parked", t, "home reached")
                desired = (self.home.copy(), np.zeros(3), np.zeros(3))
                mode = "hold-home"
            elif t > path.t_end + c.settle_timeout_s:
                if st == "homing":
                    self.fault(t, "homing did not reach home in time")
                else:
                    self._do_estop(t, "parking did not reach home in time")
                if self.state == "estop":
                    return self._off()
                desired = self._path_point(t)
        elif st in ("ready", "parked"):
            desired = (self.home.copy(), np.zeros(3), np.zeros(3))
            mode = "hold-home"
            if st == "ready":
                age = chain.age(t) if chain is not None else math.inf
                engage = False
                if chain is not None and chain.has_target and age <= c.watchdog_s:
                    # A new epoch nearest home first: done at once by a chain that can
                    # (returns anything but False), else asked of the front half and read
                    # with a later tick's records (the front-end worker: a few ms; the state
                    # stays ready, holding home, meanwhile).
                    if self._engage_asked is None:
                        epoch0 = chain.epoch
                        if chain.resync(self.home) is False:
                            self._engage_asked = epoch0
                        else:
                            engage = True
                    elif chain.epoch != self._engage_asked:
                        engage = True
                if engage:
                    self._engage_asked = None
                    self._epoch = chain.epoch
                    self.transition("engaged", t, "live reference")
                    live = chain.reference(t)
                    self._soft = SoftStart(t, self.home, live[0], rate_budget=self._soft_rate,
                                           accel_budget=self._soft_accel,
                                           min_duration_s=c.soft_start_s)
                    self._event("soft_start", duration_s=round(self._soft.duration_s, 4))
                    self._holding = False
                    desired = self._soft.blend(t, *live)
                    mode = "soft-start"
                elif t - self.state_since > c.watchdog_s + c.park_after_s and \
                        age > c.watchdog_s + c.park_after_s:
                    self._start_parking(t, f"watchdog: no live reference for "
                                           f"{c.watchdog_s + c.park_after_s:g} s",
                                        from_measured=False)
                    if self.state == "estop":
                        return self._off()
                    desired = self._path_point(t)
                    mode = "parking"
        elif st == "engaged":
            age = chain.age(t) if chain is not None else math.inf
            if live is None:
                live = (self.guard.q, np.zeros(3), np.zeros(3))
            if age > c.watchdog_s + c.park_after_s:
                self._start_parking(t, f"watchdog: no valid sample for {age:.3f} s",
                                    from_measured=False)
                if self.state == "estop":
                    return self._off()
                desired = self._path_point(t)
                mode = "parking"
            else:
                if age > c.watchdog_s and not self._holding:
                    self._holding = True
                    self._event("hold", reason=f"no valid sample for {age:.3f} s")
                elif age <= c.watchdog_s and self._holding:
                    self._holding = False
                    self._event("hold_end", reason="samples again")
                if chain is not None and chain.epoch != self._epoch:
                    self._epoch = chain.epoch
                    # From the reference's full state (it may be moving: a hold brakes it).
                    try:
                        self._soft = SoftStart(t, self.guard.q, live[0],
                                               rate_budget=self._soft_rate,
                                               accel_budget=self._soft_accel,
                                               min_duration_s=c.resume_soft_start_s,
                                               anchor_rate=self.guard.qd,
                                               anchor_accel=self.guard.last[2],
                                               brake=self.brake_limits)
                    except PlanError as exc:
                        self._event("plan_failed", error=str(exc)[:300], what="soft start")
                        self._do_estop(t, f"motion plan failed: soft start: {exc}"[:300])
                        return self._off()
                    self._event("soft_start", duration_s=round(self._soft.duration_s, 4),
                                reason="new stream")
                if self._soft is not None and not self._soft.done(t):
                    desired = self._soft.blend(t, *live)
                    mode = "soft-start"
                else:
                    self._soft = None
                    desired = live
                    mode = "hold" if self._holding else "live"
        else:  # pragma: no cover - fault is transient
            return self._off()
        if self.state == "estop":
            return self._off()
        g = self.guard.step_into(*desired)
        self.mode = mode
        return SupervisorOutput(True, g[0], g[1], g[2], mode)

    def limit_command(self, v_cmd, out: SupervisorOutput | None = None) -> np.ndarray:
        """The command (V) to send: zero unless active, else within every limit."""
        if (out is not None and not out.active) or self.state in ("estop", "idle") \
                or self._fb_q is None or self._estop_flag.is_set():
            return np.zeros(3)
        return self.command_limiter.limit_into(v_cmd, self._fb_q, self._fb_qd, self._fb_i)

    @property
    def feedback_state(self) -> np.ndarray:
        """The (possibly extrapolated) measured state ``(q, qd, i)`` (9,) used this tick."""
        return self._x.copy()

    @property
    def feedback_buffer(self) -> np.ndarray:
        """The supervisor's own (9,) state buffer behind :attr:`feedback_state` (no copy: for
        the tick, read-only, valid until the next step)."""
        return self._x
