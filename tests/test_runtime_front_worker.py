"""The front half (runtime/front_half.py) in its worker process (runtime/front_worker.py) and
the record ring between it and the loop (runtime/front_ring.py): the worker's records equal the
in-process ones to 1e-12 (the same FrontHalf on the same samples), a record with a wrong
sequence number, a torn one or one of a wrong epoch is never played, and a worker killed
mid-flight leads to a park. No assertion depends on wall-clock speed (waits have generous
deadlines and only bound how long a broken worker may hang the test)."""

import time

import numpy as np
import pytest

from spheresim.control.shaping import AxisLimits
from spheresim.model.machine import load_machine
from spheresim.runtime import front_ring as fr
from spheresim.runtime import rtcore
from spheresim.runtime.front_half import FrontHalf
from spheresim.runtime.front_worker import FrontWorker
from spheresim.runtime.live_chain import LiveChain
from spheresim.sources import JSBSimSource, collect


@pytest.fixture(scope="module")
def trace():
    return collect(JSBSimSource("aileron-roll", duration_s=3.0))


@pytest.fixture(scope="module")
def limits():
    return AxisLimits.from_machine(load_machine("as-built"))


class ListSource:
    """Every sample of a trace, one per poll, whatever the time (picklable)."""

    def __init__(self, trace, n=200):
        self.samples = [trace.sample(k) for k in range(min(n, len(trace.t_s)))]
        self.k = 0

    def poll(self, now_s):
        if self.k >= len(self.samples):
            return None
        s = self.samples[self.k]
        self.k += 1
        return s


def _records(ring, n):
    """The ring's first ``n`` records (seq 1..n), as written."""
    return np.array([ring.rows[k % ring.rows.shape[0]].copy() for k in range(1, n + 1)])


def _play(records, limits):
    """The records through a LiveChain at 100 Hz arrival, the reference at 1 kHz."""
    chain = LiveChain(limits)
    refs = []
    for k, rec in enumerate(records):
        row = chain.ring.rows[(k + 1) % chain.ring.rows.shape[0]]
        row[:] = rec
        row[fr.R_SEQ] = row[fr.R_TAIL] = k + 1
        w = chain.ring.words[(k + 1) % chain.ring.rows.shape[0]]
        w[fr.R_CHECK] = fr.record_checksum(w, float(k + 1))
        chain.ingest(np.zeros(3))
        for m in range(10):
            refs.append(np.concatenate(chain.reference(0.01 * k + 1e-3 * m)))
    return np.array(refs)


@pytest.mark.parametrize("cueing", ["attitude", "perceptual"])
def test_the_worker_gives_the_same_records_and_reference_as_the_loop_process(trace, limits,
                                                                            cueing):
    n = 200  # fewer than the worker's ring holds
    ring = fr.FrontRing(rows=512)
    # (no gap resync: the first polls of the worker wait for its first calls of the laws)
    half = FrontHalf(ListSource(trace), limits, cueing=cueing, ring=ring, max_gap_s=1e9)
    for k in range(n):
        half.step(0.01 * k)  # arrival 10 ms apart: no gap, one epoch
    inline = _records(ring, n)
    worker = FrontWorker(ListSource(trace), limits, cueing=cueing, max_gap_s=1e9)
    worker.start()
    try:
        worker.start_clock(time.perf_counter())
        deadline = time.monotonic() + 60.0
        while worker.ring.rows[n % worker.ring.rows.shape[0], fr.R_SEQ] < n:
            assert time.monotonic() < deadline, "the worker did not write its records"
            time.sleep(1e-3)
        remote = _records(worker.ring, n) if worker.ring.rows.shape[0] > n else None
        stats_events = worker.stop()
    finally:
        worker.close()
    assert remote is not None
    assert inline[0, fr.R_KIND] == fr.K_RESYNC and np.all(inline[1:, fr.R_KIND] == fr.K_SAMPLE)
    # the same targets and source columns (arrival times differ: the worker's are real time)
    cols = [fr.R_KIND, fr.R_EPOCH, fr.R_DT, fr.R_NOM, *range(fr.R_Q, fr.R_CHECK)]
    np.testing.assert_allclose(remote[:, cols], inline[:, cols], rtol=0, atol=1e-12,
                               equal_nan=True)
    a, b = _play(inline, limits), _play(remote, limits)
    assert np.ptp(a[:, 0:3], axis=0).max() > 0.01  # the cockpit really moves
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    assert isinstance(stats_events, list)


def _chain_with_stream(limits):
    """A chain that has taken a resync and two samples of epoch 1 (in-process ring)."""
    chain = LiveChain(limits)
    r = chain.ring
    src = np.zeros(10)
    r.write(fr.K_RESYNC, 1, 0.0, 0.0, 0.01, np.zeros(3), src)
    r.write(fr.K_SAMPLE, 1, 0.01, 0.01, 0.01, np.full(3, 0.01), src)
    assert chain.ingest(np.zeros(3)) & fr.F_RESYNC
    return chain


def test_a_record_of_another_epoch_is_never_played(limits):
    chain = _chain_with_stream(limits)
    n0 = int(chain._pb[rtcore.PB_COUNT])
    src = np.zeros(10)
    chain.ring.write(fr.K_SAMPLE, 7, 0.02, 0.01, 0.01, np.full(3, 1.0), src)  # wrong epoch
    chain.ring.write(fr.K_RESYNC, 1, 0.03, 0.0, 0.01, np.full(3, 2.0), src)  # not a new one
    chain.ring.write(fr.K_RESYNC, 0, 0.03, 0.0, 0.01, np.full(3, 2.0), src)  # an older one
    flags = chain.ingest(np.zeros(3))
    assert flags & fr.F_STALE and not flags & fr.F_NEW
    assert chain.counts["stale"] == 3 and chain.epoch == 1
    assert int(chain._pb[rtcore.PB_COUNT]) == n0  # nothing queued
    np.testing.assert_array_equal(chain.q_target, np.full(3, 0.01))
    assert chain.last_arrival_s == 0.01  # the watchdog's "last valid sample" unchanged
    # the next good record is taken
    chain.ring.write(fr.K_SAMPLE, 1, 0.04, 0.01, 0.01, np.full(3, 0.02), src)
    assert chain.ingest(np.zeros(3)) & fr.F_NEW
    np.testing.assert_array_equal(chain.q_target, np.full(3, 0.02))


def test_a_record_with_a_wrong_sequence_or_torn_is_never_played(limits):
    chain = _chain_with_stream(limits)
    r = chain.ring
    src = np.zeros(10)
    n0 = int(chain._pb[rtcore.PB_COUNT])
    # a record whose head sequence is not the next one (an old lap's, or garbage)
    seq = r.write(fr.K_SAMPLE, 1, 0.02, 0.01, 0.01, np.full(3, 1.0), src)
    row = r.rows[seq % r.rows.shape[0]]
    row[fr.R_SEQ] = seq - r.rows.shape[0]  # as if not yet written this lap
    assert chain.ingest(np.zeros(3)) == 0 and chain.q_target[0] == 0.01
    # head right, tail of another write (torn): not played, tried again, then skipped
    row[fr.R_SEQ] = seq
    row[fr.R_TAIL] = seq + 1
    assert chain.ingest(np.zeros(3)) == 0
    assert int(chain._pb[rtcore.PB_COUNT]) == n0
    # head and tail right, the payload changed after the checksum (torn): not played
    row[fr.R_TAIL] = seq
    row[fr.R_Q] = 5.0
    assert chain.ingest(np.zeros(3)) == 0
    assert chain.counts["bad"] == 1 and chain.q_target[0] == 0.01
    assert int(chain._pb[rtcore.PB_COUNT]) == n0
    # the producer's next record is taken normally
    r.write(fr.K_SAMPLE, 1, 0.03, 0.01, 0.01, np.full(3, 0.03), src)
    assert chain.ingest(np.zeros(3)) & fr.F_NEW and chain.q_target[0] == 0.03


def test_the_checksum_sees_every_payload_word(limits):
    ring = fr.FrontRing(rows=4)
    seq = ring.write(fr.K_SAMPLE, 3, 1.0, 0.01, 0.01, np.array([0.1, 0.2, 0.3]),
                     np.arange(10.0))
    w = ring.words[seq % 4].copy()
    good = fr.record_checksum(w, float(seq))
    assert good == w[fr.R_CHECK]
    for i in range(fr.R_KIND, fr.R_CHECK):
        bad = w.copy()
        bad[i] ^= np.uint64(1)  # one bit of one field
        assert fr.record_checksum(bad, float(seq)) != good, fr.RECORD_FIELDS[i]
    assert fr.record_checksum(w, float(seq + 4)) != good  # the same payload, another lap


def test_a_lapped_reader_skips_what_was_overwritten(limits):
    chain = LiveChain(limits, ring=fr.FrontRing(rows=8))
    r = chain.ring
    src = np.zeros(10)
    r.write(fr.K_RESYNC, 1, 0.0, 0.0, 0.01, np.zeros(3), src)
    chain.ingest(np.zeros(3))
    for k in range(20):  # more than the ring holds before the next read
        r.write(fr.K_SAMPLE, 1, 0.01 * (k + 1), 0.01, 0.01, np.full(3, 0.001 * (k + 1)), src)
    chain.ingest(np.zeros(3))
    assert chain.counts["overruns"] > 0
    np.testing.assert_array_equal(chain.q_target, np.full(3, 0.020))  # the newest is taken


def test_the_front_half_counts_add_up_and_resyncs_are_asked_through_the_ring(trace, limits):
    ring = fr.FrontRing(rows=512)

    class Noisy(ListSource):
        def poll(self, now_s):
            s = super().poll(now_s)
            return "garbage" if self.k % 7 == 0 and s is not None else s

    half = FrontHalf(Noisy(trace), limits, cueing="attitude", ring=ring)
    chain = LiveChain(limits, ring=ring)
    for k in range(50):
        half.step(0.01 * k)
        chain.ingest(np.zeros(3))
    st = half.stats()
    assert st["received"] == 50 == st["accepted"] + sum(st["rejected"].values())
    assert st["rejected"]["gate:not_a_sample"] == 7
    rej = [e for e in half.pop_events() if e[1] == "rejected"]
    assert len(rej) == 7
    e0 = chain.epoch
    assert chain.resync(np.full(3, 2 * np.pi)) is False  # asked, not done here
    assert chain.epoch == e0
    half.step(0.5)
    chain.ingest(np.zeros(3))
    assert chain.epoch == e0 + 1
    # the new epoch starts at rest, on the solution nearest the anchor (one turn round)
    assert np.all(np.abs(chain.q_target - 2 * np.pi) < np.pi)
    ref = chain.reference(0.5)
    np.testing.assert_array_equal(ref[1], 0.0)


def test_a_worker_that_cannot_open_its_source_says_why(limits):
    from spheresim.errors import InputError
    from spheresim.runtime.front_worker import SourceFactory
    from spheresim.sources.live import open_live_source

    w = FrontWorker(SourceFactory(open_live_source, "nonsense://x"), limits, cueing="attitude")
    with pytest.raises(InputError, match="nonsense"):
        w.start()
    w.close()


def _fly_and_break(trace, how):
    """A real-clock run (worker on) whose worker is killed or stopped once the loop flies
    live; returns the report. The outcome, not the timing, is asserted."""
    import os
    import signal
    import threading

    from spheresim.runtime.clock import MonotonicClock
    from spheresim.runtime.loop import RealTimeLoop
    from spheresim.runtime.paced import PacedTraceSource

    loop = RealTimeLoop(PacedTraceSource(trace), "as-built", controller="lqr", rate_hz=500.0,
                        clock=MonotonicClock(2e-3, spin_s=2e-3), keyboard=False,
                        realtime_tweaks=False, front_worker=True, park_after_s=0.3)
    done = threading.Event()
    broke = []

    def breaker():
        deadline = time.monotonic() + 120.0
        while not done.is_set() and time.monotonic() < deadline:
            if loop.mode == "live" and loop._worker is not None:
                pid = loop._worker.pid
                os.kill(pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
                broke.append((pid, loop.supervisor.state))
                break
            time.sleep(1e-3)
        while not done.is_set() and time.monotonic() < deadline:  # the run ends once parked
            if loop.supervisor.state == "parked":
                break
            time.sleep(1e-2)
        loop.quit("test")

    th = threading.Thread(target=breaker, daemon=True)
    th.start()
    try:
        report = loop.run(None, max_end_s=60.0)
    finally:
        done.set()
        if how == "stop" and broke:
            try:
                os.kill(broke[0][0], signal.SIGCONT)
            except ProcessLookupError:
                pass
    th.join(5.0)
    assert broke and broke[0][1] == "engaged", "the loop never flew live"
    return report


@pytest.fixture(scope="module")
def long_trace():
    return collect(JSBSimSource("aileron-roll", duration_s=20.0))


def test_a_worker_killed_mid_flight_leads_to_a_park(long_trace):
    report = _fly_and_break(long_trace, "kill")
    assert report.final_state == "parked"
    # engaged until the worker was gone, then parked at once (a latched fault), before the
    # flight's end
    reasons = [tr[3] for tr in report.transitions if tr[1] == "engaged"]
    assert reasons and "front-end worker process is gone" in reasons[0]
    assert report.details["front_half"] == "worker"


def test_a_stalled_worker_leads_to_a_hold_then_the_watchdogs_park(long_trace):
    report = _fly_and_break(long_trace, "stop")
    assert report.final_state == "parked"
    reasons = [tr[3] for tr in report.transitions if tr[1] == "engaged"]
    assert reasons and reasons[0].startswith("watchdog: no valid sample")
    assert report.details["live"]["hold_steps"] > 0  # it held the last target first


def _send_flightgear(port: int, directory: str, seconds: float, go) -> None:
    """(A process of its own: no interpreter lock shared with the loop.) JSBSim's F-16 with
    its real FLIGHTGEAR output to 127.0.0.1:``port``, trimmed, then stepped at about real time
    (120 Hz, its writer sending 60 Hz) for ``seconds`` once ``go`` is set."""
    from pathlib import Path

    from fg_jsbsim import f16_with_flightgear_output

    fdm = f16_with_flightgear_output(port, Path(directory))
    fdm["simulation/do_simple_trim"] = 1
    go.wait(120.0)
    t0, k = time.monotonic(), 0
    while k < 120 * seconds:
        if k / 120.0 <= time.monotonic() - t0:
            fdm.run()
            k += 1
        else:
            time.sleep(1e-3)


def test_a_udp_source_of_the_cli_is_bound_and_flown_in_the_worker(tmp_path):
    """The CLI's path for a UDP source, given to the loop as its spec (``source_from_spec``: the
    spec checked by opening it here, then a SourceFactory that binds the socket in the worker's
    process): JSBSim's real
    FLIGHTGEAR datagrams reach the worker's socket, the loop engages on them, flies them live
    and parks. Real clock; the outcome, not the timing, is asserted."""
    import multiprocessing as mp
    import socket

    from spheresim.runtime import SupervisorConfig
    from spheresim.runtime.clock import MonotonicClock
    from spheresim.runtime.front_worker import SourceFactory, source_from_spec
    from spheresim.runtime.loop import RealTimeLoop

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port, then let go
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = f"fgnative://127.0.0.1:{port}"
    src, duration = source_from_spec(spec)  # what the loop makes of the spec, as the CLI
    assert isinstance(src, SourceFactory) and duration is None
    ctx = mp.get_context("spawn")
    go = ctx.Event()
    sender = ctx.Process(target=_send_flightgear, args=(port, str(tmp_path), 6.0, go),
                         daemon=True)
    sender.start()
    cfg = SupervisorConfig(soft_start_s=0.5, home_rate_fraction=1.0, home_accel_fraction=0.5)
    loop = RealTimeLoop(spec, "as-built", rate_hz=250.0, clock=MonotonicClock(4e-3, spin_s=4e-3),
                        keyboard=False, realtime_tweaks=False, front_worker=True,
                        supervisor_config=cfg, record=True)
    try:
        go.set()
        report = loop.run(3.0, max_end_s=60.0)
    finally:
        sender.join(30.0)
        if sender.is_alive():
            sender.kill()
    assert report.details["front_half"] == "worker"
    # Received: JSBSim's datagrams reached the worker's socket. Accepted: how many depends on
    # how often the worker got the CPU to poll (of the datagrams queued since its last poll
    # the gate keeps the newest, the others are 'superseded': 23 of 191 once in CI with both
    # cores busy), so no count is asserted, only that the accepted ones were flown.
    assert report.packets["received"] > 30 and report.packets["accepted"] > 0
    states = [tr[2] for tr in report.transitions]
    assert "engaged" in states and report.final_state == "parked"
    # Engaged on the live chain: the soft start onto it, then its reference flown ("live") or
    # held for a late sample ("hold": what a worker starved of the CPU gives, once in CI with
    # both cores busy, which is the chain's behaviour, not the test's subject).
    modes = set(loop.history()["mode"])
    assert "soft-start" in modes and modes & {"live", "hold"}
