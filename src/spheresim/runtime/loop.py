"""The paced real-time loop: flight source -> cueing -> inverse kinematics -> shaping ->
supervisor -> controller -> limits -> drive, one tick per period (1 kHz by default).

Each tick, in this order:

1. the drive: ``tick(t)`` then ``read()`` (angles, rates, currents);
2. operator commands waiting on the UDP command port; the front half's new records, shaped
   into the playback by one compiled call (:meth:`~.live_chain.LiveChain.ingest`; with a real
   clock taken just before the deadline, in the clock's prefetch, with the commands and a dry
   run of the steady tick that brings its code and data back into the caches): the source's
   poll, the :class:`~.gate.SampleGate`, the cueing and the inverse kinematics
   (:class:`~.front_half.FrontHalf`) run in the front-end worker's process with a real clock
   (:mod:`~.front_worker`), in this tick just before with the fake clock; between samples the
   last target is held; the chain's playback gives this tick's live reference;
3. the supervisor picks the reference (homing, hold-home, soft start, live, hold, parking),
   passes it through the reference guard, and runs its checks;
4. the controller (:func:`~spheresim.control.factory.make_controller`, designed for the
   sampled plant at the tick period) gives voltages, the command limiter clips them, and the
   drive gets them (or its brake when the supervisor is not driving, e.g. in e-stop) — steps
   3-4 in the supervisor's steady states as one compiled call (:func:`~.steady.steady_tick`);
   ``tick_us`` ends here;
5. the intake (``intake_us``, outside ``tick_us``): after a steady tick its bookkeeping (the
   supervisor's time and mode, the replies to the commands, what the log row shows: nothing
   the command needs), a homing or parking path the tick asked for
   (:meth:`~.supervisor.Supervisor.plan_pending`, most of a tick's time), every 10 ticks the
   front-end worker's events and statistics (a pipe) and whether it is alive, and
   the drive's :meth:`~.drives.Drive.between_ticks` (the simulated machine moves to the next
   tick's time under this tick's command: a real machine does that by itself);
6. the log row is written into the log's preallocated ring (:func:`~.rtcore.write_row`) and
   sent with the events every 10 ms.

The numeric laws of steps 2-6 (the records' intake, the playback, the measured checks, the
reference guard, the command limiter, the log row) are compiled (:mod:`~.rtcore`). With a real
clock the run freezes and disables the garbage collector, pins the loop and its helpers to
cores and takes SCHED_FIFO where permitted with sleeping pacing, with an idle spinner on the
loop's core (:mod:`~.rtenv`), and can
measure the floor, an empty paced loop, before and after (``floor_s``).

Errors never end the run by surprise: an exception in the source, the live chain, the
controller or the log latches a fault and parks (while already parking, only a controller
failure escalates, to an e-stop); an exception of the drive is an e-stop (the drive gets its
brake, or at least zero voltage). A sample that fails the gate is rejected, counted and
logged.

The run starts by homing (the operator's start is launching it), engages when a fresh live
reference exists, and ends, when ``duration_s`` is reached or on ``quit``, by parking: it returns
once the machine is ``parked``, with a :class:`RunReport`. In ``estop`` (or after a supervisor
failure) the rings may still be turning while the drive brakes them: the loop goes on ticking,
braking and logging until every measured rate is below ``standstill_rate_rad_s`` or
``standstill_timeout_s`` has passed, and reports it (``standstill`` in the report's details).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..control.base import Reference
from ..control.compiled import CompiledController, ControllerBlock
from ..control.factory import CONTROLLERS, make_controller
from ..cueing import (
    DEFAULT_CUEING,
    LIVE_CUEING_MODES,
    NEEDS_FLIGHT,
    OFFLINE_ONLY,
    known_flight,
)
from ..errors import InputError
from ..model.machine import AXES, Machine, load_machine
from . import front_ring as fr
from . import rtcore, steady
from ._blas import blas_single_thread
from .clock import FakeClock, MonotonicClock, measure_floor
from .commands import CommandPort, KeyboardCommands, check_token, new_token
from .drives import Drive, DriveFeedback, SimDrive
from .front_half import FrontHalf
from .live_chain import LiveChain
from .log import COLUMN_INDEX, COLUMNS, ROW_GROUPS, ROW_WIDTH, RunLog, decode_rows
from .momentum_observer import MomentumObserver
from .paths import HomePath, SoftStart
from .rtenv import RealTimeEnvironment, sleeping_pacing
from .states import MODES, STATES
from .supervisor import Supervisor, SupervisorConfig, SupervisorOutput

if TYPE_CHECKING:  # imported where it is started (only a real-time run needs its process)
    from .front_worker import FrontWorker

__all__ = ["RealTimeLoop", "RunReport"]

_HIST_BINS = 50_000  # 1 µs bins of the tick compute time; the last bin holds the rest
_MAX_EXCEPTION_EVENTS = 20
#: The time left before a deadline (ns) the clock's prefetch needs to take the coming tick's
#: records (p99 ~100 µs cold here, with a sample to shape) and then to rehearse the tick
#: (~50 µs cold); with less, the tick takes the records itself.
_PREFETCH_RECORDS_NS = 200_000
_PREFETCH_REHEARSAL_NS = 100_000
#: Steps of the throwaway supervisor in :meth:`RealTimeLoop._rewarm` (more than the 8 calls
#: after which Python 3.11 specialises a function's bytecode).
_REWARM_STEPS = 12
_PUMP_EVERY = 10  # ticks between two reads of the front-end worker's events (outside tick_us)
_STATE_CODE = {name: float(k) for k, name in enumerate(STATES)}
_MODE_CODE = {name: float(k) for k, name in enumerate(MODES)}
#: The log row's first column of the momentum observer's residual (outer, middle, inner follow).
_RESIDUAL_COLUMN = COLUMN_INDEX["residual_outer_Nm"]
if [COLUMN_INDEX[f"residual_{a}_Nm"] for a in ("middle", "inner")] != [
        _RESIDUAL_COLUMN + 1, _RESIDUAL_COLUMN + 2]:
    raise RuntimeError("log columns: the residual's three columns do not follow each other")
#: Runs at least this long measure the floor (an empty paced loop) before and after by default.
FLOOR_MIN_RUN_S = 10.0
#: Longest floor measured, s: a floor as long as an hour's run would wait an hour before and
#: after it (a minute of empty loop gives its missed fraction to well under 0.01 %).
FLOOR_MAX_S = 60.0


@dataclass
class RunReport:
    """The summary of a run.

    Attributes
    ----------
    ticks : int
    missed_deadlines : int
    tick_us : dict
        ``{"p50", "p99", "max"}`` of the per-tick compute time, µs.
    packets : dict
        ``{"received", "accepted", "rejected": {reason: count}, "kernel_drops", "lost"}``:
        source and gate rejections (gate reasons are prefixed ``gate:``), with ``received ==
        accepted + sum(rejected)``; ``kernel_drops`` are datagrams the kernel dropped before
        the source could read them (None where not counted); ``lost`` the ones the sender
        numbered that never came (None for a source whose datagrams carry no number).
    transitions : list of [t, from, to, reason]
    final_state : str
    details : dict
        More: duration, rate, faults, e-stop reason, drive and command-port statistics, limit
        activity, log files.
    """

    ticks: int
    missed_deadlines: int
    tick_us: dict
    packets: dict
    transitions: list
    final_state: str
    details: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """The report as a JSON-serialisable dict."""
        out = {"ticks": self.ticks, "missed_deadlines": self.missed_deadlines,
               "tick_us": dict(self.tick_us), "packets": self.packets,
               "transitions": [list(t) for t in self.transitions],
               "final_state": self.final_state}
        out.update(self.details)
        return out


def _same(a: np.ndarray) -> np.ndarray:
    """``a`` itself (the steady tick's handle on the run's own buffers)."""
    return a


def _copy_as(a: np.ndarray) -> np.ndarray:
    """A copy of ``a`` that is read-only where ``a`` is: numba compiles a function once per
    kind of array, so a warm-up on writable copies of read-only buffers leaves the run's own
    kind to be compiled inside a tick."""
    c = a.copy()
    c.flags.writeable = a.flags.writeable
    return c


def _floor_summary(floor: dict, missed: int, ticks: int) -> dict:
    """The floor measurements beside the run's own miss fraction."""
    runs = [floor[k] for k in ("before", "after") if k in floor]
    n = sum(f["ticks"] for f in runs)
    frac = sum(f["missed"] for f in runs) / n if n else 0.0
    run_frac = missed / ticks if ticks else 0.0
    out = dict(floor)
    out["missed_fraction"] = frac
    out["run_missed_fraction"] = run_frac
    # The goal of issue 11 on a shared machine: at most 1.5x the floor's misses.
    out["run_over_floor"] = round(run_frac / frac, 3) if frac > 0 else None
    return out


def _percentiles(hist: np.ndarray, n: int) -> tuple[float, float]:
    if n == 0:
        return 0.0, 0.0
    c = np.cumsum(hist)
    p50 = float(np.searchsorted(c, 0.5 * n))
    p99 = float(np.searchsorted(c, 0.99 * n))
    return p50, p99


class RealTimeLoop:
    """The real-time loop (module docstring).

    Parameters
    ----------
    source
        A spec as ``spheresim run --source`` takes (``jsbsim:MANEUVER``, ``csv:PATH``,
        ``fgnative://HOST:PORT``, ``xplane://HOST:PORT``, ``dcs://HOST:PORT``;
        :func:`~.front_worker.source_from_spec`:
        a UDP source is then bound in the front-end worker's process), a
        :class:`~.front_worker.SourceFactory`, or a live source object: ``poll(now_s) -> sample
        | None``, and optionally ``close()``, ``stats`` (``received``, ``accepted``,
        ``rejected``) and ``events`` (deque of ``(t_s, reason, detail)``);
        :class:`~.paced.PacedTraceSource` wraps recorded flights. A UDP source given as an
        object stays in this process, so its front half runs in the ticks: give its spec.
    machine : Machine or str
        The machine (or a preset name / TOML path).
    drive : Drive, optional
        Default: a :class:`~.drives.SimDrive` of the machine at rest at home.
    cueing : str
        A live cueing mode (:data:`spheresim.cueing.LIVE_CUEING_MODES`); default the project's
        default (:data:`~spheresim.cueing.DEFAULT_CUEING`, as ``spheresim run``). A mode that
        needs the flight (:data:`~spheresim.cueing.NEEDS_FLIGHT`) only from a source that
        knows it (:func:`~spheresim.cueing.known_flight`: a recording played back).
    controller : str
        One of :data:`spheresim.control.factory.CONTROLLERS`.
    rate_hz : float
        Tick rate.
    clock : Clock, optional
        Default :class:`~.clock.MonotonicClock` at ``rate_hz``, busy-waiting (never sleeping)
        between ticks; :class:`~.clock.FakeClock` runs
        as fast as possible.
    watchdog_s, park_after_s : float
        No valid sample for ``watchdog_s`` -> hold; then after ``park_after_s`` more -> park.
    log_path : path, optional
        Tick log (CSV); the event log goes beside it (see :mod:`~.log`).
    supervisor_config : SupervisorConfig, optional
        Further supervisor settings (its ``watchdog_s``/``park_after_s`` are replaced by the
        arguments above).
    cueing_params : path, optional
        TOML file of cueing parameters.
    command_port : int, optional
        UDP command port on 127.0.0.1 (see :mod:`~.commands`); None: none.
    command_token : str, optional
        The operator's token that ``RESET`` and ``START`` on the command port must carry
        (default: a random one, :attr:`command_token`).
    announce : callable(str), optional
        Told, once the command port is open, its address and the token (the CLI prints it
        on the operator's console, stderr).
    keyboard : bool or text stream or None
        Keyboard commands: None (default) when stdin is a TTY, False never, True force stdin,
        or a stream to read (tests).
    record : bool
        Keep every log row in memory (:meth:`history`), for tests.
    realtime_tweaks : bool
        While a real clock runs: freeze the garbage collector's existing objects and disable
        it, pin the loop and its helpers to cores and choose the scheduling policy
        (``affinity``, ``sched``; :mod:`~spheresim.runtime.rtenv`), and shorten the
        interpreter's thread switch interval to 0.2 ms (so the writer thread cannot hold the
        interpreter lock for the default 5 ms at a deadline). Restored afterwards.
    affinity : str
        ``auto`` (the loop on one core, its helpers on the others, where there are two) or
        ``off``.
    sched : str
        ``auto`` (SCHED_FIFO where permitted and the clock sleeps between ticks), ``fifo`` or
        ``other`` (:mod:`~spheresim.runtime.rtenv`).
    floor_s : float or None
        With a real clock, measure an empty busy-waiting paced loop for this long just before
        and just after the run (:func:`~.clock.measure_floor`; the report's ``floor``); None:
        none.
    compiled_controller : bool
        Run the controller as :class:`~spheresim.control.compiled.CompiledController` (the same law,
        compiled; default) instead of the Python block.
    fast_tick : bool
        Fly the supervisor's steady states (homing, parking, holding home, engaged: soft start,
        live, hold) with one compiled call a tick (:func:`~.steady.steady_tick`; default),
        the Python step wherever anything else happens; False: the Python step on every tick.
    prefetch : bool
        Before each deadline, take the coming tick's records and rehearse its steady tick
        (the clock's prefetch; default, with the steady tick); False: the tick does it all.
    front_worker : bool or None
        Run the front half (the source's poll, the sample gate, the cueing and the inverse
        kinematics) in a worker process (:mod:`~spheresim.runtime.front_worker`), so no tick
        carries any of it; the source must then be movable (a
        :class:`~.paced.PacedTraceSource` not yet polled, or a
        :class:`~.front_worker.SourceFactory`), else the front half runs in the ticks (the
        report's ``front_half`` says where it ran). None (default): with a real clock yes,
        with the fake clock no (tests step the front half in the loop's process).
    """

    def __init__(self, source: Any, machine: Machine | str, *, drive: Drive | None = None,
                 cueing: str = DEFAULT_CUEING, controller: str = "computed-torque",
                 rate_hz: float = 1000.0, clock=None, watchdog_s: float = 0.1,
                 park_after_s: float = 2.0, log_path: str | Path | None = None,
                 supervisor_config: SupervisorConfig | None = None,
                 cueing_params: str | Path | None = None, command_port: int | None = None,
                 keyboard=None, record: bool = False, realtime_tweaks: bool = True,
                 compiled_controller: bool = True, machine_spec: str | None = None,
                 command_token: str | None = None, announce=None,
                 front_worker: bool | None = None, affinity: str = "auto",
                 sched: str = "auto", floor_s: float | None = None,
                 fast_tick: bool = True, prefetch: bool = True) -> None:
        from .front_worker import SourceFactory, source_from_spec

        if isinstance(source, str):
            source, _ = source_from_spec(source)
        if not (hasattr(source, "poll") or hasattr(source, "poll_all")) and \
                not isinstance(source, SourceFactory):
            raise InputError(f"source: expected a live source with poll(now_s) or "
                             f"poll_all(now_s), got {type(source).__name__}")
        self.source = source
        self.machine = machine if isinstance(machine, Machine) else load_machine(machine)
        # How to load the machine again (replay): a preset name or a file's absolute path.
        if machine_spec is None:
            machine_spec = machine if isinstance(machine, str) else self.machine.name
        if isinstance(machine_spec, (str, Path)) and Path(machine_spec).suffix == ".toml":
            machine_spec = str(Path(machine_spec).resolve())
        self.machine_spec = str(machine_spec)
        if cueing in OFFLINE_ONLY:
            raise InputError(f"cueing {cueing!r} is offline only (fly, the batch): "
                             f"{OFFLINE_ONLY[cueing]}; expected one of "
                             f"{', '.join(LIVE_CUEING_MODES)}")
        if cueing not in LIVE_CUEING_MODES:
            raise InputError(f"cueing {cueing!r} is unknown; expected one of "
                             f"{', '.join(LIVE_CUEING_MODES)}")
        if cueing in NEEDS_FLIGHT and known_flight(source) is None:
            raise InputError(f"cueing {cueing!r} cannot fly this source live: "
                             f"{NEEDS_FLIGHT[cueing]}")
        if controller not in CONTROLLERS:
            raise InputError(f"controller {controller!r} is unknown; expected one of "
                             f"{', '.join(CONTROLLERS)}")
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or \
                not (math.isfinite(rate_hz) and 10.0 <= rate_hz <= 20000.0):
            raise InputError(f"rate_hz = {rate_hz!r}; expected a rate between 10 and 20000 Hz")
        self.rate_hz = float(rate_hz)
        self.h = 1.0 / self.rate_hz
        # Spinning through the whole period (never sleeping) by default: on a virtual machine a
        # sleeping thread loses its core and caches, which doubled the tick time (measured).
        self.clock = clock if clock is not None else MonotonicClock(self.h, spin_s=self.h)
        if abs(self.clock.period_s - self.h) > 1e-12:
            raise InputError(f"clock period {self.clock.period_s} s does not match rate_hz = "
                             f"{rate_hz} (period {self.h} s)")
        self.cueing = cueing
        self.controller_name = controller
        self.cueing_params = cueing_params
        cfg = supervisor_config or SupervisorConfig()
        self.config = dataclasses.replace(cfg, watchdog_s=float(watchdog_s),
                                          park_after_s=float(park_after_s))
        self._own_drive = drive is None
        self.drive = drive if drive is not None else SimDrive(self.machine)
        self.log_path = Path(log_path) if log_path is not None else None
        self.command_port_number = command_port
        self.command_token = (new_token() if command_token is None
                              else check_token(command_token, what="command_token"))
        self.announce = announce
        self.keyboard = keyboard
        self.record = bool(record)
        self.realtime_tweaks = bool(realtime_tweaks)
        spin_s = getattr(self.clock, "spin_s", 0.0)
        self._sleeping = sleeping_pacing(period_s=self.h, spin_s=spin_s)
        # Checks the choices now (a bad one is an InputError before anything starts).
        RealTimeEnvironment(affinity=affinity, sched=sched, sleeping=self._sleeping)
        self.affinity, self.sched = affinity, sched
        if floor_s is not None and not (isinstance(floor_s, (int, float)) and
                                        math.isfinite(floor_s) and 0 < floor_s <= 3600):
            raise InputError(f"floor_s = {floor_s!r}; expected a duration in (0, 3600] s or "
                             "None")
        self.floor_s = floor_s
        self._front_worker = front_worker
        self._worker: FrontWorker | None = None
        self.supervisor = Supervisor(self.machine, period_s=self.h, config=self.config)
        self.chain = LiveChain(self.supervisor.shaping_limits)
        #: The front half when it runs in this process (stepped in the tick), else None.
        self.front_half: FrontHalf | None = None
        self._front_stats: dict = {}
        self._pump_k = 0
        self._worker_reported = False
        self.ctl, _ = make_controller(controller, self.machine, dt_s=self.h, digital=True)
        if compiled_controller:
            self.ctl = CompiledController(self.ctl)
        # The reference handed to the controller is the guard's own buffer (valid for the tick);
        # a Python block may keep it (a previous reference for a derivative): give it copies.
        self._copy_ref = not compiled_controller
        self._rows: list[np.ndarray] = []
        self._quit = False
        self.port: CommandPort | None = None
        self.log: RunLog | None = None
        self._exceptions: dict[str, int] = {}
        self._fatal: str | None = None
        self.report: RunReport | None = None
        self._v_last = np.zeros(3)
        self._zeros = np.zeros(3)
        self._zeros.setflags(write=False)
        # The tick's log row, written in place by the compiled rtcore.write_row.
        self._rowbuf = np.full((1, ROW_WIDTH), np.nan)
        self._nan3 = np.full(3, np.nan)
        self._nan3.setflags(write=False)
        self._out_last: SupervisorOutput | None = None
        self._fb_last: DriveFeedback | None = None
        self._started = False
        self._standstill_report: dict | None = None
        # The steady tick (rtcore.tick_core): on unless asked off (``fast_tick=False``: the
        # Python step on every tick, the reference the tests compare it with).
        self._fast = bool(fast_tick) and isinstance(self.ctl, ControllerBlock)
        #: The drive when it is the simulated drive itself (not a subclass): advanced in place,
        #: read by the steady tick without a DriveFeedback.
        self._sim_drive = self.drive if type(self.drive) is SimDrive else None
        #: Whether a real drive's machine moves as its file says (the simulated drive's
        #: machine is its file: none there). Samples more than 10 ticks apart start it anew.
        self._observer = (None if self._sim_drive is not None else MomentumObserver(
            self.machine, bandwidth_rad_s=self.config.model_bandwidth_rad_s,
            max_residual_fraction=self.config.max_model_residual_fraction,
            max_gap_s=10 * self.h))
        #: Ticks the steady tick flew (the others ran the Python step).
        self.fast_ticks = 0
        self._fast_modes = np.zeros(len(MODES), dtype=np.int64)
        self._fast_pending: tuple | None = None  # a steady tick's bookkeeping (_fast_done)
        self._fbx = np.zeros(9)
        self._vraw = np.zeros(3)
        self._vfast = np.zeros(3)
        self._guard_arrays = self.supervisor.guard.arrays
        self._limiter_arrays = self.supervisor.command_limiter.arrays
        g = self._guard_arrays[3]
        self._fast_outs = {m: SupervisorOutput(True, g[0], g[1], g[2], m) for m in MODES}
        if self._sim_drive is not None:
            x = self._sim_drive.x  # advanced in place: these views stay the drive's state
            self._fb_sim = DriveFeedback(x[0:3], x[3:6], x[6:9], 0.0, True)
        #: The steady tick's run-long buffers in one handle (steady.SteadyBuffers): one
        #: argument for numba's dispatcher instead of 23.
        self._steady = self._steady_buffers(_same)[0] if self._fast else None
        #: The clock's prefetch rehearses the steady tick on scratch copies of its buffers
        #: (steady.rehearse): the handle, and the playback queue (regrown with the real one).
        self._scratch = (self._steady_buffers(_copy_as)[0] if self._fast and prefetch
                         else None)
        segs, segdt = self.chain.queue_arrays
        self._scratch_queue = (segs.copy(), segdt.copy())
        #: The tick time whose inputs the prefetch took (NaN: none; the tick takes its own).
        self._inputs_at = math.nan

    # -- operator commands -----------------------------------------------------------------------
    def command(self, command: str, reason: str = "api") -> str:
        """Apply an operator command from any thread: ``estop``, ``reset``, ``park``,
        ``start``, ``quit`` (park, then end the run) or ``status``; returns the state."""
        sup = self.supervisor
        if command == "estop":
            sup.estop(reason)
        elif command in ("reset", "park", "start"):
            sup.request(command, reason)
            if command == "reset":  # the operator's reset also frees the source's sender lock
                self.chain.release_sender_lock()
        elif command == "quit":
            sup.request("park", f"quit ({reason})")
            self._quit = True
        elif command != "status":
            raise InputError(f"command {command!r} is unknown")
        return sup.state

    def estop(self, reason: str = "api") -> None:
        """E-stop (any thread)."""
        self.supervisor.estop(reason)

    def quit(self, reason: str = "api") -> None:
        """Park, then end the run."""
        self.command("quit", reason)

    # -- helpers ---------------------------------------------------------------------------------
    def _event(self, t: float, kind: str, **kw) -> None:
        if self.log is not None:
            self.log.event(t, kind, **kw)

    def _block_error(self, t: float, block: str, exc: BaseException) -> None:
        n = self._exceptions.get(block, 0) + 1
        self._exceptions[block] = n
        if n <= _MAX_EXCEPTION_EVENTS:
            self._event(t, "exception", block=block, error=repr(exc)[:300],
                        state=self.supervisor.state)
        sup = self.supervisor
        if sup.state in ("estop",):
            return
        if sup.state in ("parking", "parked") and block != "controller":
            return  # the source, the chain or the log are not needed to park or stay parked
        sup.fault(t, f"exception in the {block}: {exc!r}"[:300])

    def _last_resort(self, t: float, exc: BaseException) -> None:
        """An exception escaped the tick's own guards: e-stop and brake."""
        self._exceptions["tick"] = self._exceptions.get("tick", 0) + 1
        self._event(t, "exception", block="tick", error=repr(exc)[:300])
        self.supervisor.estop(f"internal error: {exc!r}"[:200])
        self._v_last[:] = 0.0
        try:
            self.drive.brake()
        except Exception:
            pass

    def _front_events(self, t: float, events) -> None:
        """The front half's events into the event log (a failing block latches its fault)."""
        for _te, kind, kw in events:
            if kind == "block_error":
                block = kw.get("block", "live chain")
                self._block_error(t, block, RuntimeError(kw.get("error", "")))
            else:
                self._event(t, kind, **kw)

    # -- the tick --------------------------------------------------------------------------------
    def _tick(self, t: float) -> None:
        sup, drive = self.supervisor, self.drive
        fb = None
        sd = self._sim_drive  # the simulated drive itself: read only where the Python step runs
        sim = sd is not None
        exchanged = False
        try:
            drive.tick(t)
            if not sim:
                fb = drive.read()
                self._watch_model(t, fb)
            exchanged = True
        except Exception as exc:
            self._exceptions["drive"] = self._exceptions.get("drive", 0) + 1
            self._event(t, "exception", block="drive", error=repr(exc)[:300])
            sup.estop(f"drive failed: {exc!r}"[:200])
        self._commands(t)  # (every tick: an e-stop is never later than without a prefetch)
        if self._inputs_at != t:  # (else the clock's prefetch took the records just before)
            self._records(t)
        # The steady tick: one compiled call (steady.steady_tick) does what the supervisor's
        # step, the playback, the controller and the limiter would, wherever the supervisor's
        # program says its state allows and nothing is waiting for the Python step (an e-stop,
        # a command, a resync, a replaced block); it hands anything else back.
        # (The program's kind and the chain's epoch are checked inside the compiled call.)
        if (exchanged and self._fast and not sup.requests_pending
                and "step" not in sup.__dict__ and "step" not in self.ctl.__dict__):
            ready = sd is not None  # the handle's fbx is the simulated drive's state itself
            if not ready and fb is not None and fb.ok and not fb.status:
                parts = (fb.angles, fb.rates, fb.currents)
                if all(type(a) is np.ndarray and a.shape == (3,) for a in parts):
                    fbx = self._fbx  # (anything else: the step converts it, or refuses it)
                    fbx[0:3], fbx[3:6], fbx[6:9] = parts
                    ready = True
            if ready:
                code = self._fast_step(t)
                if code >= 0:
                    self._fast_send(t, code, fb)
                    return
                if code != rtcore.TICK_PYTHON:
                    self._fast_bad_command(t, code, fb)
                    return
        if sim and fb is None and exchanged:
            try:
                fb = drive.read()
            except Exception as exc:
                self._exceptions["drive"] = self._exceptions.get("drive", 0) + 1
                self._event(t, "exception", block="drive", error=repr(exc)[:300])
                sup.estop(f"drive failed: {exc!r}"[:200])
        self._control(t, fb)

    def _watch_model(self, t: float, fb) -> None:
        """The momentum observer on this tick's fresh feedback; a torque the machine file
        does not explain e-stops the machine while it is driven (docs/safety.md M21)."""
        obs = self._observer
        if obs is None or fb is None or not fb.ok:
            return
        ring = obs.update(t, fb.angles, fb.rates, fb.currents)
        sup = self.supervisor
        # (once per e-stop: after the operator's RESET and START it watches again)
        if ring and sup.state != "idle" and not sup.estop_requested:
            self._event(t, "model_mismatch", ring=AXES[ring - 1],
                        residual_nm=[round(float(r), 1) for r in obs.residual_nm])
            sup.estop(obs.reason(ring))

    def _steady_buffers(self, each) -> tuple[steady.SteadyBuffers, dict[str, np.ndarray]]:
        """The steady tick's handle on the loop's, the supervisor's, the controller's and the
        live chain's run-long buffers, each passed through ``each`` (:func:`_same` for the
        run's own; :func:`_copy_as` for the warm-up's copies of the same kinds), and the
        arrays it holds by field name."""
        sup, chain, ctl = self.supervisor, self.chain, self.ctl
        gp, gs, greq, gout = self._guard_arrays
        cp, counts = self._limiter_arrays
        pb, cur, _segs, _segdt, ref = chain.playback_arrays
        sh = chain.shaper
        fbx = self._sim_drive.x if self._sim_drive is not None else self._fbx
        arrays = dict(prog=sup.program, trip=sup.trip, x=sup.feedback_buffer, fbx=fbx, gp=gp,
                      gs=gs, req=greq, gout=gout, pb=pb, cur=cur, live=ref, crow=ctl.row,
                      cstate=ctl.state, vraw=self._vraw, cp=cp, counts=counts, v=self._vfast,
                      srow=sh.row, sstate=sh.state, scap=chain.capability, qtgt=chain.q_target,
                      info=chain.info)
        held = {k: each(a) for k, a in arrays.items()}
        return steady.new_buffers(stol=sh.tolerance_rad, **held), held

    def _fast_step(self, t: float) -> int:
        """The compiled steady tick on this tick's feedback (already in the handle's ``fbx``:
        the simulated drive's state, or :attr:`_fbx`): :func:`~.steady.steady_tick`."""
        sup = self.supervisor
        segs, segdt = self.chain.queue_arrays
        return steady.steady_tick(self._steady, sup.home, sup.program_path, sup.program_soft,
                                  segs, segdt, t)

    def _prefetch(self, slack_ns: int) -> None:
        """The clock's prefetch before each deadline (:class:`~.clock.MonotonicClock`): the
        operator's commands (the tick polls them again), the front half's records for the
        coming tick (:meth:`_records`; the tick then skips them) and a dry run of the steady
        tick at its time on scratch copies of its state (:func:`~.steady.rehearse`), so that
        the tick finds its code and buffers in the caches; each only with the time for it
        left before the deadline (``slack_ns``; the records otherwise wait for the tick, the
        dry run is left out). The dry run never raises: it is not the tick's work, and the
        tick does it again for real."""
        try:  # (it runs inside the clock's wait: nothing may escape into the loop from here)
            clock = self.clock
            t = clock.tick * clock.period_s
            self._commands(t)  # (guarded itself, as the records)
            if slack_ns < _PREFETCH_RECORDS_NS:
                return
            a = time.perf_counter_ns()
            if self._inputs_at != t:
                self._inputs_at = t
                self._records(t)
            if slack_ns - (time.perf_counter_ns() - a) < _PREFETCH_REHEARSAL_NS:
                return
            sup = self.supervisor
            segs, segdt = self.chain.queue_arrays
            ssegs, ssegdt = self._scratch_queue
            if ssegs.shape != segs.shape:  # the real queue grew after a burst
                ssegs, ssegdt = self._scratch_queue = (segs.copy(), segdt.copy())
            steady.rehearse(self._steady, self._scratch, sup.home, sup.program_path,
                            sup.program_soft, segs, segdt, ssegs, ssegdt, t)
        except Exception:  # a dry run's failure changes nothing of the run (counted)
            self._exceptions["prefetch"] = self._exceptions.get("prefetch", 0) + 1

    def _fast_out(self, t: float, mode: str) -> SupervisorOutput:
        """Bring the supervisor's bookkeeping to where its step would have left it; the
        tick's output (one per mode, made once: its arrays are the guard's own buffers)."""
        self.supervisor.steady_done(t, mode)
        return self._fast_outs[mode]

    def _fast_send(self, t: float, code: int, fb) -> None:
        """The steady tick's end: its command to the drive, unless an e-stop has been asked
        for meanwhile (then the drive brakes, as in the Python tick). The rest waits until
        after the command (:meth:`_fast_done`): nothing of it changes the command."""
        brake = self.supervisor.estop_requested
        self._drive_out(t, self._zeros if brake else self._vfast, brake=brake, limited=True)
        self._fast_pending = (code, fb, brake)

    def _fast_done(self, t: float) -> None:
        """After a steady tick's command (outside ``tick_us``; a no-op after a Python tick):
        the supervisor's bookkeeping where its step would have left it, the replies to the
        commands applied before the tick, and the command and feedback the log row shows."""
        pending = self._fast_pending
        if pending is None:
            return
        self._fast_pending = None
        code, fb, brake = pending
        out = self._fast_out(t, MODES[code])
        if self.port is not None:
            self.port.step_done(self.supervisor.state)
        self._v_last[:] = self._zeros if brake else self._vfast
        self._out_last = out
        self._fb_last = fb if fb is not None else self._fb_sim
        self.fast_ticks += 1
        self._fast_modes[code] += 1

    def _fast_bad_command(self, t: float, code: int, fb) -> None:
        """The steady tick's controller gave a non-finite command: the Python tick's handling
        of a controller failure from there on (the guard and the controller have stepped)."""
        sup = self.supervisor
        out = self._fast_out(t, self._program_mode())
        if self.port is not None:
            self.port.step_done(sup.state)
        v_raw = self._v_last.copy()
        self._block_error(t, "controller", FloatingPointError(
            f"non-finite command {self._vraw.tolist()}"))
        if fb is None:
            fb = self.drive.read()
        self._send(t, out, v_raw, fb)

    def _program_mode(self) -> str:
        """The reference mode the supervisor's program flies (the steady tick's choice)."""
        p = self.supervisor.program
        kind = int(p[rtcore.PR_KIND])
        if kind == rtcore.K_PATH:
            return MODES[int(p[rtcore.PR_MODE])]
        if kind == rtcore.K_ENGAGED:
            if p[rtcore.PR_SOFT] != 0.0:
                return "soft-start"
            return "hold" if p[rtcore.PR_HOLDING] != 0.0 else "live"
        return "hold-home"

    def _commands(self, t: float) -> None:
        """The operator's commands the command port's reader forwarded (every ESTOP first)."""
        port = self.port
        if port is not None:  # what its reader process forwarded: every ESTOP first
            try:
                port.poll()
                plog = port.log
                while plog:
                    word, why, sender = plog.popleft()
                    if word is None:
                        self._event(t, "rejected", origin="command_port", reason=why,
                                    detail=sender)
                    else:
                        self._event(t, "udp_command", command=word, sender=sender)
            except Exception as exc:
                self._block_error(t, "command port", exc)

    def _records(self, t: float) -> None:
        """The front half when it runs in this process (else in its worker, which wrote its
        records into the ring meanwhile), and its new records into the playback."""
        chain = self.chain
        half = self.front_half
        if half is not None:
            half.step(t)
            if half.events:
                self._front_events(t, half.pop_events())
        try:  # the records, shaped into the playback (one compiled call)
            if chain.ingest(self._guard_arrays[1][0]) & fr.F_RESYNC:
                self._event(t, "live_resync", epoch=chain.epoch)
        except Exception as exc:
            self._block_error(t, "live chain", exc)

    def _intake(self, t: float) -> None:
        """After the tick's command (within the period, outside ``tick_us``): a homing or
        parking path the tick asked for (:meth:`~.supervisor.Supervisor.plan_pending`, most of
        a tick's time), and every ``_PUMP_EVERY`` ticks the front-end worker's events and
        statistics, and whether it is still there (a dead one is reported once; no more
        records: the watchdog parks)."""
        self.supervisor.plan_pending()  # (returns at once when no path was asked for)
        w = self._worker
        if w is None:
            return
        self._pump_k += 1
        if self._pump_k < _PUMP_EVERY:
            return
        self._pump_k = 0
        try:
            events = w.pump()
            if w.stats:
                self._front_stats = w.stats
            if events:
                self._front_events(t, events)
        except Exception as exc:
            self._block_error(t, "front-end worker", exc)
        if not w.alive and not self._worker_reported:
            self._worker_reported = True
            why = f": {w.failure}" if w.failure else ""
            self._block_error(t, "live chain", RuntimeError(
                f"the front-end worker process is gone{why}"))

    def _control(self, t: float, fb) -> None:
        """The Python tick from the playback on: the supervisor's step, the controller, the
        limiter and the drive."""
        sup, chain = self.supervisor, self.chain
        port = self.port
        live = None
        if chain.has_target:
            try:
                ref = chain.reference_into(t)
                live = (ref[0], ref[1], ref[2])
            except Exception as exc:
                self._block_error(t, "live chain", exc)
        try:
            out = sup.step(t, fb, chain, live)
        except Exception as exc:  # a bug in the supervisor: stop driving, end the run
            n = self._exceptions["supervisor"] = self._exceptions.get("supervisor", 0) + 1
            if n <= _MAX_EXCEPTION_EVENTS:
                self._event(t, "exception", block="supervisor", error=repr(exc)[:300])
            self._fatal = f"supervisor failed: {exc!r}"
            try:
                if sup.state != "estop":  # once: it may fail on every tick of the watch
                    sup.estop_now(t, self._fatal[:200])
            except Exception:
                sup.state = "estop"
            out = None
        if port is not None:
            port.step_done(sup.state)  # replies to commands show the state after them
        v_raw = self._zeros
        if out is not None and out.active:
            try:
                if self._copy_ref:
                    ref_in = Reference(q=out.q.copy(), qd=out.qd.copy(), qdd=out.qdd.copy())
                    x_in = sup.feedback_state
                else:
                    ref_in = Reference(q=out.q, qd=out.qd, qdd=out.qdd)
                    x_in = sup.feedback_buffer
                v_raw = np.asarray(self.ctl.step(t, x_in, ref_in, self.h),
                                   dtype=float).reshape(3)
                if not (math.isfinite(v_raw[0]) and math.isfinite(v_raw[1])
                        and math.isfinite(v_raw[2])):
                    raise FloatingPointError(f"non-finite command {v_raw.tolist()}")
            except Exception as exc:
                # Hold the last command for this tick (as the drive's zero-order hold would):
                # zero volts on a moving ring would be a current (torque) jolt.
                v_raw = self._v_last.copy()
                self._block_error(t, "controller", exc)
        self._send(t, out, v_raw, fb)

    def _send(self, t: float, out: SupervisorOutput | None, v_raw: np.ndarray, fb) -> None:
        """The command through the limiter to the drive (or the brake)."""
        sup = self.supervisor
        try:
            v = sup.limit_command(v_raw, out) if out is not None else self._zeros
        except Exception as exc:
            v = self._zeros
            self._block_error(t, "command limiter", exc)
        if sup.estop_requested or sup.state in ("estop", "idle") or out is None \
                or not out.active:
            v = self._zeros
            brake = True
        else:
            brake = False
        self._drive_out(t, v, brake=brake)
        self._v_last[:] = v
        self._out_last = out
        self._fb_last = fb

    def _drive_out(self, t: float, v: np.ndarray, *, brake: bool, limited: bool = False
                   ) -> None:
        """The tick's command ``v`` (V) to the drive, or its brake; a drive that fails e-stops.
        ``limited``: ``v`` is the limiter's own array (the simulated drive takes it as is)."""
        try:
            if brake:
                self.drive.brake()
            elif limited and self._sim_drive is not None:
                self._sim_drive.write_limited(v)
            else:
                self.drive.write(v)
        except Exception as exc:
            self._exceptions["drive"] = self._exceptions.get("drive", 0) + 1
            self._event(t, "exception", block="drive", error=repr(exc)[:300])
            self.supervisor.estop(f"drive write failed: {exc!r}"[:200])

    def _row(self, t: float, tick_us: float) -> np.ndarray:
        """This tick's log row ((ROW_WIDTH,) float64 in the loop's own buffer, valid until the
        next tick; :data:`~.log.COLUMNS`, the strings as codes)."""
        sup, chain = self.supervisor, self.chain
        out = self._out_last
        if out is not None:
            q, qd, qdd, mode = out.q, out.qd, out.qdd, out.mode
        else:
            q = qd = qdd = self._nan3
            mode = "off"
        fb = self._fb_last
        rtcore.write_row(self._rowbuf, 0, ROW_GROUPS, t, _STATE_CODE[sup.state],
                         _MODE_CODE[mode], chain.source_fields, chain.q_target, q, qd, qdd,
                         sup.feedback_buffer, self._v_last, tick_us,
                         1.0 if (fb is not None and fb.ok) else 0.0,
                         0.0 if sup.fault_latched is None else 1.0)
        # Columns beyond write_row's groups (log.COLUMNS may grow) are NaN here; a block that
        # owns one writes self._rowbuf[0, log.COLUMN_INDEX[name]] at this point.
        if self._observer is not None:
            k = _RESIDUAL_COLUMN
            self._rowbuf[0, k:k + 3] = self._observer.residual_nm
        return self._rowbuf[0]

    # -- the end of an e-stop --------------------------------------------------------------------
    def _watch_start(self, t: float) -> float:
        """Start watching the braking after an e-stop (the run ends at standstill)."""
        rates = self.supervisor.feedback_state[3:6]
        self._event(t, "standstill_watch", state=self.supervisor.state,
                    max_rate_rad_s=round(float(np.max(np.abs(rates))), 6),
                    threshold_rad_s=self.config.standstill_rate_rad_s,
                    timeout_s=self.config.standstill_timeout_s)
        self._standstill_report = {"reached": False, "watch_start_s": round(t, 6),
                                   "start_max_rate_rad_s": round(float(np.max(np.abs(rates))), 6),
                                   "threshold_rad_s": self.config.standstill_rate_rad_s,
                                   "timeout_s": self.config.standstill_timeout_s}
        return t

    def _standstill(self, t: float, since: float) -> bool:
        """Whether the watch after an e-stop is over (all rates below the threshold, or the
        timeout); records the outcome."""
        c = self.config
        fb = self._fb_last  # this tick's drive feedback, as measured
        fresh = fb is not None and bool(getattr(fb, "ok", False))
        try:
            rates = (np.abs(np.asarray(fb.rates, dtype=float).reshape(3))
                     if fb is not None and fresh else None)
        except (TypeError, ValueError, AttributeError):
            rates = None
        if rates is None or not np.all(np.isfinite(rates)):
            fresh, rates = False, np.abs(self.supervisor.feedback_state[3:6])
        still = fresh and bool(np.all(rates < c.standstill_rate_rad_s))
        timeout = t - since >= c.standstill_timeout_s
        if not (still or timeout):
            return False
        rep = self._standstill_report if self._standstill_report is not None else {}
        rep.update({"reached": still, "after_s": round(t - since, 6),
                    "end_max_rate_rad_s": round(float(np.max(rates)), 6),
                    "feedback": "ok" if fresh else "missing"})
        self._standstill_report = rep
        self._event(t, "standstill" if still else "standstill_not_confirmed", **rep)
        return True

    # -- running ---------------------------------------------------------------------------------
    def _warm_up(self) -> None:
        """Run the per-tick code paths once before the clock starts (compilation, caches)."""
        # The front half's compiled laws (IK, shaping) too: with a cold numba cache their first
        # call compiles for seconds, which must not happen inside a tick.
        from ..pipeline.front import FrontEnd

        FrontEnd.warm_up()
        ch = self.chain
        warm = LiveChain(self.supervisor.shaping_limits)
        warm.ingest(np.zeros(3))
        warm.ring.write(fr.K_RESYNC, 1, 0.0, 0.0, 0.01, np.zeros(3), ch.source_fields)
        warm.ring.write(fr.K_SAMPLE, 1, 0.01, 0.01, 0.01, np.full(3, 1e-3), ch.source_fields)
        warm.ingest(np.zeros(3))
        warm.reference_into(0.05)  # (starved: a hold segment)
        x = np.zeros(9)
        ref = Reference(q=np.zeros(3))
        for _ in range(3):
            self.ctl.step(0.0, x, ref, self.h)
        self.ctl.reset()
        sup = self.supervisor
        sup.command_limiter.limit(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
        g = sup.guard
        g.step(np.zeros(3), np.zeros(3), np.zeros(3))
        g.reset(np.zeros(3))
        sup.command_limiter.reset_counts()
        x = np.zeros(9)
        rtcore.take_feedback(x[0:3], x[3:6], x[6:9], np.zeros(9))
        rtcore.measured_check(sup.trip, x, x[0:3], 1.0, True)
        rtcore.at_home(x, x[0:3], 1.0, 1.0)
        rtcore.segment_point(np.zeros((3, 3)), 0.0, 1.0, np.zeros((3, 3)))
        rtcore.all_finite(np.zeros(3))  # the sample gate's laws (1-D and 2-D arrays)
        rtcore.all_finite(np.eye(3))
        rtcore.euler_defect(np.eye(3), np.zeros(3))
        rtcore.rotation_angle(np.eye(3), np.eye(3))
        rtcore.abs_max(np.zeros(3))
        rtcore.sample_checks(np.eye(3), np.zeros(3), np.zeros(3), 1.0)
        self._row(0.0, 0.0)
        # The log row with the reference in either kind of array a tick passes (the Python
        # step's outputs are writable, the steady tick's are the guard's read-only views): numba
        # compiles a function again for each, which took 1.8 s inside the first run's tick.
        for writable in (True, False):
            ref3 = np.zeros((3, 3))
            ref3.flags.writeable = writable
            rtcore.write_row(self._rowbuf, 0, ROW_GROUPS, 0.0, 0.0, 0.0,
                             self.chain.source_fields, self.chain.q_target, ref3[0], ref3[1],
                             ref3[2], sup.feedback_buffer, self._v_last, 0.0, 0.0, 0.0)
        # The front half's reset (a resynchronisation runs it in the tick): its first call
        # took ~10 ms here (first calls of its laws); on a level, resting sample, then undone
        # by the run's own first reset.
        if self.front_half is not None:
            from .gate import CheckedSample

            level = CheckedSample(0.0, np.eye(3), np.zeros(3), np.zeros(3),
                                  np.array([0.0, 0.0, -9.80665]))
            self.front_half.front.reset(level, q_anchor=np.zeros(3))
            # and the cueing's and the IK's steps, on a throwaway front end (as the worker)
            from .front_worker import warm_cueing

            warm_cueing(self.supervisor.shaping_limits, self.cueing, self.cueing_params)
        # The paths' planners and compiled evaluations (a moving start: both phases, both
        # blends), whose first calls would otherwise load or compile inside a tick.
        q1, v1 = np.full(3, 0.1), np.full(3, 0.05)
        path = HomePath(0.0, q1, v1, np.zeros(3), brake=sup.brake_limits, move=sup.home_limits)
        for tp in (0.5 * path.brake_s, path.brake_s + 0.5 * path.return_s):
            path.evaluate(tp)
        for v0 in (np.zeros(3), v1):
            soft = SoftStart(0.0, q1, np.zeros(3), rate_budget=sup.shaping_limits.rate_rad_s,
                             accel_budget=sup.shaping_limits.accel_rad_s2, anchor_rate=v0,
                             brake=sup.brake_limits)
            soft.blend(0.5 * soft.brake_s, q1, v1, v1)
        # The steady tick, on copies (compiling it takes seconds without numba's cache), with
        # a path and a soft start as the run's will be.
        assert path.packed is not None and soft.packed is not None, "ruckig's plans pack"
        if self._steady is not None:
            b, held = self._steady_buffers(_copy_as)  # the run's kinds, on copies
            segs, segdt = (_copy_as(a) for a in self.chain.queue_arrays)
            prog = held["prog"]
            for kind, hp, sp in ((rtcore.K_PARKED, sup.program_path, sup.program_soft),
                                 (rtcore.K_PATH, path.packed, soft.packed)):
                prog[rtcore.PR_KIND] = kind
                prog[rtcore.PR_EPOCH] = held["info"][fr.I_EPOCH]
                steady.steady_tick(b, sup.home, hp, sp, segs, segdt, 0.0)
            if self._scratch is not None:  # and the clock's prefetch (self._prefetch)
                ssegs, ssegdt = self._scratch_queue
                steady.rehearse(b, self._scratch, sup.home, sup.program_path,
                                sup.program_soft, segs, segdt, ssegs, ssegdt, 0.0)

    def _rewarm(self) -> None:
        """Just before the clock starts: the Python tick's code once more, which the floor's
        busy-waiting (a minute, in a long run) or anything else run since :meth:`_warm_up`
        has evicted from the caches. The run's first ticks run the supervisor's Python step
        (homing, then ready); in a cold process they took 1.3-1.5 ms, the run's longest.
        Here a throwaway supervisor (the same class, so the same code and Python's
        specialisations of it) flies those steps at rest at home, the controller steps and
        is reset, and the log row is written into the loop's own buffer, which the first
        tick overwrites. Nothing of the run's supervisor, drive or log is touched."""
        sup = self.supervisor
        at_rest = DriveFeedback(sup.home.copy(), np.zeros(3), np.zeros(3), 0.0, True)
        x = np.zeros(9)
        x[0:3] = sup.home
        spare = Supervisor(self.machine, period_s=self.h, config=self.config)
        spare.start("warm-up")
        for k in range(_REWARM_STEPS):
            t = k * self.h
            out = spare.step(t, at_rest, None, None)
            ref = Reference(q=out.q, qd=out.qd, qdd=out.qdd)
            spare.limit_command(self.ctl.step(t, x, ref, self.h), out)
            spare.plan_pending()
        self.ctl.reset()
        self._row(0.0, 0.0)

    def run(self, duration_s: float | None = None, *, max_end_s: float = 600.0) -> RunReport:
        """Run until ``duration_s`` (s of loop time; None: until ``quit``), then park.

        Returns once the machine is parked or in e-stop (at most ``max_end_s`` after the end
        was asked for; then an e-stop ends it). The drive is left braked.
        """
        if duration_s is not None and not (isinstance(duration_s, (int, float))
                                           and math.isfinite(duration_s) and duration_s >= 0):
            raise InputError(f"duration_s = {duration_s!r}; expected a non-negative number of "
                             "seconds or None")
        if self._started:
            raise RuntimeError("RealTimeLoop.run() runs once; build a new loop for a new run")
        self._started = True
        use_worker = self._front_worker
        if use_worker is None:
            use_worker = not isinstance(self.clock, FakeClock)
        if use_worker and self._movable(self.source):
            from .front_worker import FrontWorker

            worker = FrontWorker(self.source, self.supervisor.shaping_limits,
                                 cueing=self.cueing, cueing_params=self.cueing_params,
                                 max_gap_s=self.config.watchdog_s)
            self._worker = worker
            try:
                worker.start()  # (a source that cannot open: its error, before anything moves)
                assert worker.ring is not None
                self.chain.ring = worker.ring
            except BaseException:
                worker.close()
                raise
        else:
            from .front_worker import SourceFactory

            if isinstance(self.source, SourceFactory):
                self.source = self.source()
            self.front_half = FrontHalf(self.source, self.supervisor.shaping_limits,
                                        cueing=self.cueing, cueing_params=self.cueing_params,
                                        ring=self.chain.ring, max_gap_s=self.config.watchdog_s)
        kb = None
        try:
            self._warm_up()
            if self.log_path is not None:
                self.log = RunLog(self.log_path, sender="caller")  # pumped after each tick
            if self.command_port_number is not None:
                self.port = CommandPort(self.command_port_number, self.command,
                                        token=self.command_token)
                if self.announce is not None:  # the operator's console
                    self.announce(f"command port 127.0.0.1:{self.port.address[1]}: ESTOP, PARK, "
                                  f"STATUS; re-arm with 'RESET {self.command_token}' and "
                                  f"'START {self.command_token}'")
            if self.keyboard is not False:
                if self.keyboard is None or self.keyboard is True:
                    kb = KeyboardCommands(self.command, force=self.keyboard is True)
                else:
                    kb = KeyboardCommands(self.command, stream=self.keyboard, force=True)
            with blas_single_thread():
                return self._run(duration_s, max_end_s, kb)
        finally:
            if self._worker is not None:
                self._worker.close()
            if kb is not None:
                kb.close()
            if self.port is not None:
                self.port.close(state=self.supervisor.state)
                if self.report is not None:  # the reader's final counters
                    self.report.details["command_port"] = self.port.stats()
            try:
                self.drive.brake()
            except Exception:
                pass
            if self._own_drive:
                self.drive.close()
            if self.log is not None:
                self.log.close()
            if self.front_half is not None:
                self.front_half.close()

    @staticmethod
    def _movable(source) -> bool:
        """Whether ``source`` can be handed to the worker's process (opened there, or a
        recording not yet started)."""
        from .front_worker import SourceFactory
        from .paced import PacedTraceSource

        return isinstance(source, SourceFactory) or (
            type(source) is PacedTraceSource and not source.started)

    def _run(self, duration_s: float | None, max_end_s: float, kb) -> RunReport:
        sup, clock = self.supervisor, self.clock
        real = not isinstance(clock, FakeClock)
        tweaks = real and self.realtime_tweaks
        old_switch = sys.getswitchinterval()
        hist = np.zeros(_HIST_BINS, dtype=np.int64)
        cpu_hist = np.zeros(_HIST_BINS, dtype=np.int64)
        intake_hist = np.zeros(_HIST_BINS, dtype=np.int64)
        tick_max = cpu_max = intake_max = 0.0
        cpu_ns = time.thread_time_ns
        ticks = 0
        end_at: float | None = None
        watch_since: float | None = None
        env = None
        floor: dict = {}
        if tweaks:
            env = RealTimeEnvironment(affinity=self.affinity, sched=self.sched,
                                      sleeping=self._sleeping)
            for helper in self._helpers():
                env.add_helper(helper)
            env.__enter__()  # left in the finally below, whatever happens
            sys.setswitchinterval(2e-4)
        interrupts = 0
        prefetching = False
        try:
            if real and self.floor_s is not None:
                floor["before"] = self._floor(env)
            self._rewarm()
            wall0 = time.perf_counter()  # after gc.collect(), which takes long in a big process
            prefetching = self._scratch is not None and hasattr(clock, "prefetch")
            if prefetching:
                clock.prefetch = self._prefetch
            clock.start()
            if self._worker is not None:  # the worker's source plays on the loop's clock
                t0_ns = getattr(clock, "t0_ns", None)
                self._worker.start_clock(t0_ns * 1e-9 if t0_ns is not None
                                         else time.perf_counter())
            sup.start("run start")
            self._event(0.0, "run_start", clock_t0_ns=clock.t0_ns, rate_hz=self.rate_hz,
                        machine=self.machine_spec, controller=self.controller_name,
                        cueing=self.cueing, source=str(getattr(self.source, "name",
                                                               type(self.source).__name__)),
                        limits=sup.limits.to_json(), watchdog_s=self.config.watchdog_s,
                        park_after_s=self.config.park_after_s,
                        model_residual_limit_nm=(None if self._observer is None else
                                                 self._observer.limit_nm.tolist()))
            t = 0.0
            while True:
                try:
                    # (A bug in this module stops driving and the run goes on; Ctrl-C, not an
                    # Exception, reaches the handler below.)
                    # The tick's wall time, and its thread's CPU time: the CPU time does not
                    # advance while the host holds the core (its steal time), so it tells the
                    # tick's own compute from the host's stalls (runtime.md).
                    c0 = time.perf_counter_ns()
                    u0 = cpu_ns()
                    try:
                        self._tick(t)
                    except Exception as exc:
                        self._last_resort(t, exc)
                    c1 = time.perf_counter_ns()
                    cpu_us = (cpu_ns() - u0) * 1e-3
                    tick_us = (c1 - c0) * 1e-3
                    try:
                        self._fast_done(t)
                        self._intake(t)
                        # the simulated machine moves on to the next tick in the slack, as a
                        # real one would by itself (its integration is not the tick's work)
                        self.drive.between_ticks((clock.tick + 1) * clock.period_s)
                    except Exception as exc:
                        self._last_resort(t, exc)
                    intake_us = (time.perf_counter_ns() - c1) * 1e-3
                    intake_hist[min(int(intake_us), _HIST_BINS - 1)] += 1
                    intake_max = max(intake_max, intake_us)
                    ticks += 1
                    hist[min(int(tick_us), _HIST_BINS - 1)] += 1
                    tick_max = max(tick_max, tick_us)
                    cpu_hist[min(int(cpu_us), _HIST_BINS - 1)] += 1
                    cpu_max = max(cpu_max, cpu_us)
                    try:
                        if sup.events:
                            for ev in sup.pop_events():
                                if self.log is not None:
                                    self.log.event_dict(ev)
                        row = self._row(t, tick_us)
                        if self.log is not None:
                            self.log.put(row)
                            self.log.pump()
                        if self.record:
                            self._rows.append(row.copy())
                    except Exception as exc:
                        self._block_error(t, "log", exc)
                    if watch_since is not None:
                        if self._standstill(t, watch_since):
                            break
                    elif self._fatal is not None:
                        watch_since = self._watch_start(t)
                    if end_at is None and ((duration_s is not None and t >= duration_s)
                                           or self._quit):
                        end_at = t
                        sup.request("park", "end of run" if not self._quit else "quit")
                    if end_at is not None and watch_since is None:
                        if sup.state == "parked" and t > end_at:
                            break
                        if sup.state == "estop" and t > end_at:
                            watch_since = self._watch_start(t)
                            if self._standstill(t, watch_since):
                                break
                        elif t - end_at > max_end_s:
                            sup.estop(f"end of run: not parked {max_end_s:g} s after the end")
                    t = clock.wait_next()
                except KeyboardInterrupt:
                    interrupts += 1
                    if interrupts == 1:
                        self.command("quit", "Ctrl-C")
                    else:
                        sup.estop("Ctrl-C twice")
                        if interrupts > 2:
                            break
            run_wall_s = time.perf_counter() - wall0
            # The front half ends with the run: its source's counts are the run's, and the
            # floor after it is measured without a worker still polling and cueing beside it.
            self._stop_front(t)
            if real and self.floor_s is not None:
                # The machine is parked (or in e-stop at standstill): brake the drive, as at
                # the end of every run, before the empty loop runs without commanding it.
                try:
                    self.drive.brake()
                except Exception:
                    pass
                floor["after"] = self._floor(env)
        finally:
            if prefetching:
                clock.prefetch = None  # (the clock outlives the run: no bound method left)
            if env is not None:
                sys.setswitchinterval(old_switch)
                env.__exit__(None, None, None)
        p50, p99 = _percentiles(hist, ticks)
        i50, i99 = _percentiles(intake_hist, ticks)
        u50, u99 = _percentiles(cpu_hist, ticks)
        fs = self._front_stats
        rejected = dict(fs.get("rejected", {}))
        received = int(fs.get("received", 0))
        accepted = int(fs.get("accepted", 0))
        kernel_drops = fs.get("kernel_drops")
        lost = fs.get("lost")
        details = {
            "duration_s": round(t, 6),
            "wall_time_s": round(run_wall_s, 3),
            "rate_hz": self.rate_hz,
            "clock": type(clock).__name__,
            "late_max_us": round(getattr(clock, "max_late_ns", 0) * 1e-3, 1),
            "skipped_ticks": int(getattr(clock, "skipped", 0)),
            "controller": self.controller_name,
            "cueing": self.cueing,
            "machine": self.machine.name,
            "fault": sup.fault_latched,
            "faults": list(sup.faults),
            "estop_reason": sup.estop_reason,
            "exceptions": dict(self._exceptions),
            "limits_bound": dict(sup.command_limiter.counts),
            "live": {"epochs": self.chain.epoch, "hold_steps": self.chain.hold_steps,
                     "gate_resyncs": int(fs.get("gate_resyncs", 0)),
                     "gate_conflicts": int(fs.get("gate_conflicts", 0)),
                     "records": self.chain.counts},
            "front_half": "worker" if self._worker is not None else "loop",
            "source_events_not_logged": int(fs.get("events_not_logged", 0)),
            "drive": self.drive.stats,
            "model_residual": (None if self._observer is None else {
                "peak_nm": [round(float(r), 1) for r in self._observer.peak_nm],
                "limit_nm": [round(float(r), 1) for r in self._observer.limit_nm]}),
            "tick_cpu_us": {"p50": u50, "p99": u99, "max": round(cpu_max, 1)},
            "intake_us": {"p50": i50, "p99": i99, "max": round(intake_max, 1)},
            "steady_ticks": {"total": self.fast_ticks,
                             **{m: int(n) for m, n in zip(MODES, self._fast_modes, strict=True)
                                if n}},
        }
        details["realtime"] = (dict(env.report, switch_interval_s=2e-4, prefetch=prefetching)
                               if env is not None else
                               {"used": False, "why": "fake clock" if not real else
                                "realtime_tweaks=False"})
        if floor:
            details["floor"] = _floor_summary(floor, int(clock.missed), ticks)
        if self._standstill_report is not None:
            details["standstill"] = dict(self._standstill_report)
        if self.port is not None:
            details["command_port"] = self.port.stats()
        if kb is not None:
            details["keyboard"] = {"started": kb.started, "commands": list(kb.commands)}
        if self.log is not None:
            details["log"] = {"path": str(self.log.path), "events": str(self.log.events_path),
                              "dropped": self.log.dropped, "error": self.log.error}
        self.report = RunReport(
            ticks=ticks, missed_deadlines=int(clock.missed),
            tick_us={"p50": p50, "p99": p99, "max": round(tick_max, 1)},
            packets={"received": received, "accepted": accepted,
                     "rejected": rejected, "kernel_drops": kernel_drops, "lost": lost},
            transitions=[list(x) for x in sup.transitions], final_state=sup.state,
            details=details)
        self._event(t, "run_end", report=self.report.to_json())
        return self.report

    def _stop_front(self, t: float) -> None:
        """At the run's end (loop time ``t``, s): the worker stops polling and gives its last
        events and final counts; an in-process front half's counts are taken."""
        if self._worker is not None:
            try:
                self._front_events(t, self._worker.stop())
            except Exception as exc:
                self._event(t, "exception", block="front-end worker", error=repr(exc)[:300])
            if self._worker.stats:
                self._front_stats = self._worker.stats
        elif self.front_half is not None:
            self._front_stats = self.front_half.stats()

    def _floor(self, env: RealTimeEnvironment | None) -> dict:
        """The empty busy-waiting loop, on the loop's core, never under SCHED_FIFO."""
        if env is None:
            return measure_floor(float(self.floor_s or 0.0), self.h)
        with env.normal_policy():
            return measure_floor(float(self.floor_s or 0.0), self.h)

    def _helpers(self) -> list[int]:
        """Process and thread ids of the loop's helpers (moved off its core)."""
        ids: list[int] = []
        w = self._worker
        if w is not None and getattr(w, "_proc", None) is not None:
            ids.append(w.pid)
        if self.log is not None:
            ids.extend(self.log.helper_ids)
        if self.port is not None:
            ids.extend(self.port.helper_ids)
        return [i for i in ids if i]

    # -- results ---------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        """The reference mode of the last tick (:data:`~.states.MODES`: ``"off"`` before the
        first), readable from another thread while the loop runs (a UI, a test's sender)."""
        out = self._out_last
        return "off" if out is None else out.mode

    def history(self) -> dict[str, np.ndarray]:
        """The recorded rows (``record=True``) as columns (:data:`~.log.COLUMNS`)."""
        if not self._rows:
            return {c: np.array([]) for c in COLUMNS}
        return decode_rows(np.array(self._rows))
