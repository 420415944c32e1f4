"""The real-time environment of the loop's thread: the garbage collector, CPU affinity and the
scheduling policy, set for a run and restored after it (even on an error).

- **Garbage collector**: the objects that exist are frozen (``gc.freeze``: never scanned again)
  and the collector is disabled while the clock runs, so no collection (tens of ms in a big
  process) lands in a tick; the loop's tick allocates almost nothing (its laws are compiled,
  :mod:`~.rtcore`), so nothing piles up. Re-enabled afterwards. Hazard: reference cycles
  made during the run (none on the tick's path) are freed only after it, so a run of hours
  with a cyclic leak grows; the objects are freed by reference counting otherwise.
- **CPU affinity** (``os.sched_setaffinity``, Linux): with two cores or more the loop's thread
  gets one core (the last allowed one) and its helpers (the front-end worker, the log's writer
  process and sender thread, the command-port reader, the keyboard thread) the others, so a
  helper woken by the loop (a pipe write wakes the worker) never takes the loop's core. With
  one core: unchanged, and said so.
- **Scheduling**: ``SCHED_FIFO`` (a real-time priority above every normal process) only where
  the system permits it *and* the pacing sleeps between ticks (``spin_s`` at most half a
  period): a thread that busy-waits under ``SCHED_FIFO`` meets the kernel's real-time
  throttling (``sched_rt_runtime_us``), measured here as stalls of up to 48 ms, while with
  sleeping pacing it cut the p99 lateness from 4.9 to 0.75 ms. Otherwise ``SCHED_OTHER``.
- **Idle spinner** (with ``SCHED_FIFO`` on a pinned core): a process of the lowest policy
  (``SCHED_IDLE``) pinned to the loop's core busy-waits whenever the loop sleeps, so the core
  never goes idle between ticks: on this virtual machine an idle core (its virtual CPU
  halted) made the next tick's compute slower (measured here, 8-s runs of ``spheresim run`` at
  1 kHz interleaved with and without it: in 9 of 10 pairs a lower p99, 85-202 µs against
  140-425 µs, and in 4 of 4 a lower p50, 61-78 against 85-166 µs; the classic remedy,
  ``/dev/cpu_dma_latency``, does nothing here, the guest having no cpuidle driver). The loop
  preempts it at once (a real-time thread before any normal one), the kernel's real-time
  budget is untouched (the spinner is not real-time), it is paused while the floor's empty
  loop runs (under ``SCHED_OTHER``, where it would take slices), ended with the environment,
  and killed by the kernel when the loop's process is gone (``PR_SET_PDEATHSIG``: its own
  check, every ~0.1 s of its spinning, never came on a core that other processes kept busy).
  It costs the core's idle time, as busy-waiting pacing would.

:func:`sleeping_pacing` tells the pacings apart, :class:`RealTimeEnvironment` applies and
restores; its :attr:`report` says what was used (the run report's ``realtime``).
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field

from ..errors import InputError

__all__ = ["AFFINITY_CHOICES", "SCHED_CHOICES", "RealTimeEnvironment", "default_spin_s",
           "fifo_permitted", "sleeping_pacing"]

#: The idle spinner (module docstring): pinned to ``argv[1]``'s core at SCHED_IDLE, it spins.
#: The kernel kills it when the thread that started it ends (``PR_SET_PDEATHSIG``): at
#: SCHED_IDLE on a core that others keep busy it may get a few ms of CPU a second, too little
#: to notice by itself that the loop's process died (a check every ~0.1 s of its own
#: spinning, kept as the fallback where ``prctl`` is missing).
_SPINNER = """
import ctypes, os, signal, sys
parent = int(sys.argv[2])
try:
    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
except (OSError, AttributeError):
    pass
if os.getppid() != parent:  # the parent ended before prctl took effect
    sys.exit(0)
os.sched_setaffinity(0, {int(sys.argv[1])})
os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
print("ready", flush=True)
n = 0
while True:
    n += 1
    if n >= 1000000:
        n = 0
        if os.getppid() != parent:
            break
"""

#: ``affinity`` choices: ``auto`` (pin where there are two cores or more), ``off``.
AFFINITY_CHOICES: tuple[str, ...] = ("auto", "off")
#: ``sched`` choices: ``auto`` (FIFO where permitted with sleeping pacing), ``fifo`` (required:
#: an error with busy-waiting pacing, a fallback where not permitted), ``other``.
SCHED_CHOICES: tuple[str, ...] = ("auto", "fifo", "other")
#: Real-time priority of the loop's thread under SCHED_FIFO (low: above every normal process,
#: below the kernel's own real-time threads).
FIFO_PRIORITY = 10


@dataclass
class RealTimeEnvironment:
    """Context manager applying the module docstring's settings to the calling thread.

    Parameters
    ----------
    gc_off : bool
        Freeze and disable the garbage collector.
    affinity : str
        One of :data:`AFFINITY_CHOICES`.
    sched : str
        One of :data:`SCHED_CHOICES`.
    sleeping : bool
        Whether the pacing sleeps between ticks (``spin_s`` at most half a period).
    helpers : list of int
        Process or thread ids (Linux tids) of the loop's helpers, put on the other cores.
    idle_spinner : bool
        Start the idle spinner where it applies (``SCHED_FIFO`` on a pinned core).

    Attributes
    ----------
    report : dict
        ``gc``, ``affinity`` (``loop_cpus``, ``helper_cpus`` or why not), ``sched`` (the
        policy used and why), ``idle_spinner`` (used, its pid, or why not), filled on entry.
    """

    gc_off: bool = True
    affinity: str = "auto"
    sched: str = "auto"
    sleeping: bool = False
    helpers: list = field(default_factory=list)
    idle_spinner: bool = True
    report: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.affinity not in AFFINITY_CHOICES:
            raise InputError(f"affinity {self.affinity!r}: expected one of "
                             f"{', '.join(AFFINITY_CHOICES)}")
        if self.sched not in SCHED_CHOICES:
            raise InputError(f"sched {self.sched!r}: expected one of {', '.join(SCHED_CHOICES)}")
        if self.sched == "fifo" and not self.sleeping:
            raise InputError("sched 'fifo' needs sleeping pacing (a spin of at most half a "
                             "period, e.g. --spin-us 200 at 1 kHz): busy-waiting under "
                             "SCHED_FIFO stalls for up to 48 ms in the kernel's real-time "
                             "throttling (docs/runtime.md)")
        self._gc_was: bool | None = None
        self._cpus: set | None = None
        self._helper_cpus: dict = {}
        self._policy: tuple | None = None
        self._spinner: subprocess.Popen | None = None

    def add_helper(self, ident: int | None) -> None:
        """A process id or a thread's ``native_id`` to move off the loop's core."""
        if ident:
            self.helpers.append(int(ident))

    def __enter__(self) -> RealTimeEnvironment:
        rep = self.report
        if self.gc_off:
            self._gc_was = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
            rep["gc"] = "frozen and disabled during the run"
        else:
            rep["gc"] = "on"
        rep["affinity"] = self._pin()
        rep["sched"] = self._schedule()
        rep["idle_spinner"] = self._start_spinner()
        return self

    @property
    def spinner_pid(self) -> int | None:
        """The idle spinner's process id (None: not running)."""
        return self._spinner.pid if self._spinner is not None else None

    def _start_spinner(self) -> dict:
        if not self.idle_spinner:
            return {"used": False, "why": "off (asked)"}
        if self._policy is None or self._cpus is None:
            return {"used": False, "why": "only with SCHED_FIFO on a pinned core"}
        cpu = max(self._cpus)
        try:
            proc = subprocess.Popen([sys.executable, "-c", _SPINNER, str(cpu), str(os.getpid())],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL, close_fds=True)
        except OSError as exc:
            return {"used": False, "why": f"cannot start it: {exc}"}
        assert proc.stdout is not None, "stdout=PIPE gives a pipe"
        if proc.stdout.readline().strip() != b"ready":  # its policy or affinity refused
            proc.kill()
            proc.wait()
            return {"used": False, "why": "SCHED_IDLE or the affinity not permitted"}
        self._spinner = proc
        return {"used": True, "pid": proc.pid, "cpu": cpu}

    def _stop_spinner(self) -> None:
        proc, self._spinner = self._spinner, None
        if proc is None:
            return
        proc.kill()
        proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()

    def _signal_spinner(self, sig: int) -> None:
        if self._spinner is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self._spinner.pid, sig)

    def _pin(self) -> dict:
        if self.affinity == "off":
            return {"used": False, "why": "off (asked)"}
        if not hasattr(os, "sched_setaffinity"):
            return {"used": False, "why": "not available on this system"}
        try:
            cpus = set(os.sched_getaffinity(0))
        except OSError as exc:
            return {"used": False, "why": f"cannot read the affinity: {exc}"}
        if len(cpus) < 2:
            return {"used": False, "why": f"one core allowed ({sorted(cpus)})"}
        loop_cpu = max(cpus)
        rest = cpus - {loop_cpu}
        moved, failed = 0, 0
        for ident in self.helpers:
            try:
                self._helper_cpus[ident] = set(os.sched_getaffinity(ident))
                os.sched_setaffinity(ident, rest)
                moved += 1
            except OSError:
                failed += 1
        try:
            os.sched_setaffinity(0, {loop_cpu})
        except OSError as exc:
            return {"used": False, "why": f"cannot pin the loop: {exc}", "helpers_moved": moved}
        self._cpus = cpus
        return {"used": True, "loop_cpus": [loop_cpu], "helper_cpus": sorted(rest),
                "helpers_moved": moved, "helpers_not_moved": failed}

    def _schedule(self) -> dict:
        if self.sched == "other":
            return {"policy": "SCHED_OTHER", "why": "asked"}
        if not self.sleeping:
            return {"policy": "SCHED_OTHER",
                    "why": "busy-waiting pacing: SCHED_FIFO would stall in the kernel's "
                           "real-time throttling"}
        if not hasattr(os, "sched_setscheduler"):
            return {"policy": "SCHED_OTHER", "why": "SCHED_FIFO not available on this system"}
        try:
            old = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        except OSError as exc:
            return {"policy": "SCHED_OTHER", "why": f"SCHED_FIFO not permitted ({exc})"}
        self._policy = old
        return {"policy": "SCHED_FIFO", "priority": FIFO_PRIORITY,
                "why": "permitted, sleeping pacing"}

    @contextlib.contextmanager
    def normal_policy(self):
        """Inside the environment, run a block under the thread's normal policy (the floor's
        empty loop busy-waits: never under SCHED_FIFO), the idle spinner paused."""
        if self._policy is None:
            yield
            return
        os.sched_setscheduler(0, self._policy[0], self._policy[1])
        self._signal_spinner(signal.SIGSTOP)  # it would take slices from a normal thread
        try:
            yield
        finally:
            self._signal_spinner(signal.SIGCONT)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))

    def __exit__(self, *exc) -> None:
        self._stop_spinner()
        if self._policy is not None:
            try:
                os.sched_setscheduler(0, self._policy[0], self._policy[1])
            except OSError:
                pass
            self._policy = None
        if self._cpus is not None:
            try:
                os.sched_setaffinity(0, self._cpus)
            except OSError:
                pass
            for ident, cpus in self._helper_cpus.items():
                try:
                    os.sched_setaffinity(ident, cpus)
                except OSError:  # that helper has ended
                    pass
            self._cpus = None
        if self._gc_was is not None:
            gc.unfreeze()
            if self._gc_was:
                gc.enable()
            self._gc_was = None


def sleeping_pacing(*, period_s: float, spin_s: float) -> bool:
    """Whether pacing with a spin of ``spin_s`` before each deadline of a ``period_s`` clock
    counts as sleeping (SCHED_FIFO allowed): at most half the period is spun."""
    return spin_s <= 0.5 * period_s


def fifo_permitted() -> bool:
    """Whether this thread may take SCHED_FIFO (tried and undone at once)."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
    except OSError:
        return False
    os.sched_setscheduler(0, old[0], old[1])
    return True


def default_spin_s(*, period_s: float, sched: str) -> tuple[float, str]:
    """The pacing's spin before each deadline when none is asked, and why: where SCHED_FIFO is
    wanted (``sched`` not ``other``) and permitted, sleep and spin the last 40 % of the period
    under SCHED_FIFO (measured here at 1 kHz: a 0.5-ms spin gave a tick p50 of 130 µs against
    158-174 µs with 0.2 ms, the core staying warmer, with the same misses; 40 % keeps the
    thread asleep for more than half of the period after a typical tick, far from the kernel's
    95 % real-time throttling); else spin through the whole period (a sleeping thread under
    SCHED_OTHER loses its core on a virtual machine, which doubled the tick time,
    docs/runtime.md)."""
    if sched != "other" and fifo_permitted():
        return 0.4 * period_s, "sleeping pacing under SCHED_FIFO (permitted)"
    return period_s, "busy-waiting pacing (SCHED_FIFO not used or not permitted)"
