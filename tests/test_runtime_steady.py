"""The steady tick's handle (runtime/steady.py), its rehearsal, the clocks' prefetch and the
simulated drive's motion between ticks.

- The handle holds its owners' own arrays (the same memory) through a whole run, from homing
  to parked: a buffer an owner replaced would leave the compiled tick flying stale data.
- The rehearsal (the clock's prefetch) writes none of the run's buffers and computes, on its
  scratch copies, the very command the real tick then computes, tick after tick.
- The prefetch runs once per deadline; one that makes the tick late counts as a missed
  deadline (the prefetch cannot hide lateness).
- The simulated machine moved in the slack (``between_ticks``) is the machine integrated at
  the next tick, on time and late.
No timing is asserted."""

import math
import time

import numba as nb
import numpy as np
from test_runtime_io import FAST, trace  # the runtime tests' fast config and test flight

from spheresim.runtime import FakeClock, PacedTraceSource, RealTimeLoop, steady
from spheresim.runtime.clock import MonotonicClock
from spheresim.runtime.drives import SimDrive
from spheresim.runtime.loop import _same


@nb.njit
def _addresses(b):
    return (b.prog.ctypes.data, b.trip.ctypes.data, b.x.ctypes.data, b.fbx.ctypes.data,
            b.gp.ctypes.data, b.gs.ctypes.data, b.req.ctypes.data, b.gout.ctypes.data,
            b.pb.ctypes.data, b.cur.ctypes.data, b.live.ctypes.data, b.crow.ctypes.data,
            b.cstate.ctypes.data, b.vraw.ctypes.data, b.cp.ctypes.data, b.counts.ctypes.data,
            b.v.ctypes.data, b.srow.ctypes.data, b.sstate.ctypes.data, b.scap.ctypes.data,
            b.qtgt.ctypes.data, b.info.ctypes.data)


@nb.njit
def _command(b):
    return b.v.copy()


def _loop(machine, duration_s=4.0):
    return RealTimeLoop(PacedTraceSource(trace(duration_s)), machine, clock=FakeClock(1e-3),
                        keyboard=False, supervisor_config=FAST)


def test_the_handle_holds_its_owners_own_arrays_through_a_run(machine):
    loop = _loop(machine)
    rep = loop.run(3.0)
    assert rep.final_state == "parked"
    assert {"homing", "engaged", "parking"} <= {tr[2] for tr in rep.transitions}
    assert loop.fast_ticks > 0.9 * rep.ticks  # the handle flew the run
    _, owners = loop._steady_buffers(_same)  # the owners' arrays now, by field
    fields = [f for f in steady.STEADY_FIELDS if f != "stol"]
    held = dict(zip(fields, _addresses(loop._steady), strict=True))
    moved = [f for f in fields if held[f] != owners[f].ctypes.data]
    assert not moved, moved


def test_the_rehearsal_writes_nothing_real_and_finds_the_real_command(machine, monkeypatch):
    loop = _loop(machine)
    checked = {"n": 0, "codes": set()}
    real_step = RealTimeLoop._fast_step

    def step(self, t):
        sup = self.supervisor
        segs, segdt = self.chain.queue_arrays
        _, owners = self._steady_buffers(_same)
        before = {k: a.copy() for k, a in owners.items()}
        q_before = (segs.copy(), segdt.copy())
        ssegs, ssegdt = self._scratch_queue
        code_r = steady.rehearse(self._steady, self._scratch, sup.home, sup.program_path,
                                 sup.program_soft, segs, segdt, ssegs, ssegdt, t)
        changed = [k for k, a in owners.items()
                   if not np.array_equal(a, before[k], equal_nan=True)]
        assert not changed, (t, changed)
        assert np.array_equal(segs, q_before[0]) and np.array_equal(segdt, q_before[1])
        code = real_step(self, t)
        assert code == code_r, t
        if code >= 0:  # the scratch's command is the real tick's, bit for bit
            assert np.array_equal(_command(self._scratch), self._vfast), t
        checked["n"] += 1
        checked["codes"].add(code)
        return code

    monkeypatch.setattr(RealTimeLoop, "_fast_step", step)
    rep = loop.run(2.5)
    assert rep.final_state == "parked"
    assert checked["n"] > 2000
    assert len(checked["codes"] - {-1}) >= 3  # homing, soft start, live, parking: modes


def test_the_prefetch_runs_once_per_deadline():
    clock = MonotonicClock(2e-3, spin_s=1e-3)
    calls = []
    clock.prefetch = lambda left_ns: calls.append((clock.tick, left_ns))
    clock.start()
    for _ in range(20):
        clock.wait_next()
    ticks = [k for k, _ in calls]
    assert len(ticks) == len(set(ticks))  # at most once per deadline, in the wait for it
    assert ticks and set(ticks) <= set(range(1, 21))
    assert all(left <= 1_000_000 for _, left in calls)  # after the sleep: in the spin window


def test_a_prefetch_that_makes_the_tick_late_is_a_missed_deadline():
    clock = MonotonicClock(1e-3, spin_s=5e-4, max_lag_s=1.0)

    def slow(_left_ns):  # three periods: every tick it runs before is late
        end = time.perf_counter_ns() + 3_000_000
        while time.perf_counter_ns() < end:
            pass

    runs = []
    clock.prefetch = lambda left_ns: (runs.append(1), slow(left_ns))
    clock.start()
    for _ in range(5):
        clock.wait_next()
    assert runs  # (a wait that starts late has no slack for a prefetch)
    assert clock.missed >= len(runs)
    assert clock.max_late_ns >= 2_000_000


def test_the_fake_clock_calls_its_prefetch_once_per_tick():
    clock = FakeClock(1e-3)
    seen = []
    clock.prefetch = lambda left_ns: seen.append((clock.tick, left_ns))
    clock.start()
    for _ in range(4):
        clock.wait_next()
    assert seen == [(k, 1_000_000) for k in (1, 2, 3, 4)]


def test_the_machine_moved_between_ticks_is_the_machine_integrated_at_the_tick(machine):
    h = 1e-3
    a, b = SimDrive(machine), SimDrive(machine)
    rng = np.random.default_rng(3)
    a.tick(0.0)
    b.tick(0.0)
    k = 0
    for step in range(40):
        v = rng.uniform(-20, 20, 3)
        a.write(v)
        b.write(v)
        late = 1 + (step % 7 == 3) * 3  # now and then a late tick: 4 periods
        k += late
        b.between_ticks((k - late + 1) * h)  # the slack moves it to the tick that was due
        a.tick(k * h)
        b.tick(k * h)
        assert np.allclose(a.x, b.x, rtol=0, atol=1e-12), step
    assert math.isfinite(float(a.x.sum())) and np.abs(a.x[3:6]).max() > 1e-3  # it moved


def test_a_tick_started_late_by_an_overslept_wait_is_a_missed_deadline(monkeypatch):
    # The loop came in time (nothing between the waits), but the sleep overshot the deadline
    # by 3 ms (a stalled host): the tick starts late, which is a miss, as much as a tick the
    # loop arrives at late (which the clock counted before already).
    from spheresim.runtime import clock as clock_module

    real_sleep = time.sleep
    monkeypatch.setattr(clock_module.time, "sleep", lambda s: real_sleep(s + 0.003))
    clock = MonotonicClock(2e-3, spin_s=5e-4, max_lag_s=1.0)
    clock.start()
    n = 5
    for _ in range(n):
        clock.wait_next()
    monkeypatch.undo()
    assert clock.missed >= n - 1  # (the first wait may begin late: no sleep, counted too)
    assert clock.max_late_ns >= 2_000_000


def test_the_prefetch_can_be_turned_off_and_the_ticks_then_take_their_own_records(machine):
    on = RealTimeLoop(PacedTraceSource(trace(1.0)), machine, clock=FakeClock(1e-3),
                      keyboard=False, supervisor_config=FAST)
    off = RealTimeLoop(PacedTraceSource(trace(1.0)), machine, clock=FakeClock(1e-3),
                       keyboard=False, supervisor_config=FAST, prefetch=False)
    for loop in (on, off):
        assert loop.run(0.5).final_state == "parked"
    assert on._inputs_at > 0.5  # the prefetch took the records, up to the run's end
    assert math.isnan(off._inputs_at) and off._scratch is None  # every tick took its own
    assert on.clock.prefetch is None  # (and the clock keeps no bound method of the run)


def test_run_offers_the_prefetch_switch():
    import argparse

    from spheresim.runtime.cli_run import add_run_parser

    p = argparse.ArgumentParser()
    add_run_parser(p.add_subparsers())
    assert p.parse_args(["run", "--source", "jsbsim:loop"]).prefetch == "on"
    assert p.parse_args(["run", "--source", "jsbsim:loop", "--prefetch", "off"]).prefetch == "off"


def test_the_rewarm_before_the_clock_changes_nothing_of_the_run(machine, monkeypatch):
    """The throwaway supervisor, the controller's steps and the log row of the rewarm leave
    the run bit for bit the run without them (every log column but the measured tick time)."""
    from spheresim.runtime.log import COLUMNS

    real, calls, rows = RealTimeLoop._rewarm, [], []

    def counted(self):
        calls.append(self.supervisor.state)
        real(self)

    for rewarm in (counted, lambda self: None):
        monkeypatch.setattr(RealTimeLoop, "_rewarm", rewarm)
        loop = RealTimeLoop(PacedTraceSource(trace(2.0)), machine, clock=FakeClock(1e-3),
                            keyboard=False, supervisor_config=FAST, record=True,
                            controller="lqi")  # (a controller with a state: its integrators)
        rep = loop.run(1.5)
        assert rep.final_state == "parked"
        rows.append(np.array(loop._rows))
    assert calls == ["idle"]  # once, before the run's first tick
    keep = [k for k, c in enumerate(COLUMNS) if c != "tick_us"]
    assert rows[0].shape == rows[1].shape and rows[0].shape[0] > 2000
    assert np.array_equal(rows[0][:, keep], rows[1][:, keep], equal_nan=True)
    assert {"engaged", "parking"} <= {tr[2] for tr in rep.transitions}


def test_the_report_tells_a_ticks_cpu_time_from_a_stall_that_held_it(machine, monkeypatch):
    """A tick held 40 ms without running (here a sleep inside it, as a host holding the core
    would) counts 40 ms of wall time and almost no CPU time."""
    real = RealTimeLoop._commands
    held = []

    def commands(self, t):
        if not held and t >= 0.1:
            held.append(t)
            time.sleep(0.04)
        real(self, t)

    monkeypatch.setattr(RealTimeLoop, "_commands", commands)
    loop = RealTimeLoop(PacedTraceSource(trace(1.0)), machine, keyboard=False,
                        supervisor_config=FAST, realtime_tweaks=False, front_worker=False,
                        prefetch=False)  # (the prefetch polls the commands too, outside ticks)
    out = loop.run(0.3).to_json()
    wall, cpu = out["tick_us"], out["tick_cpu_us"]
    assert held and wall["max"] >= 40_000
    assert cpu["max"] < 20_000  # (a cold tick's CPU time is a few ms at worst)
    assert cpu["p50"] <= wall["p50"] + 1  # (1-µs bins)
