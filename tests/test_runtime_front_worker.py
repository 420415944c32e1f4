"""The front half in a worker process (runtime/front_worker.py): the same reference as in the
loop's own process, by construction (the worker runs the same FrontEnd blocks on the same
samples), and a dead worker is seen."""

import time

import numpy as np
import pytest

from spheresim.control.shaping import AxisLimits
from spheresim.model.machine import load_machine
from spheresim.runtime.front_worker import FrontWorker
from spheresim.runtime.gate import SampleGate
from spheresim.runtime.live_chain import LiveChain
from spheresim.sources import JSBSimSource, collect


@pytest.fixture(scope="module")
def samples():
    trace = collect(JSBSimSource("aileron-roll", duration_s=3.0))
    gate = SampleGate()
    out = []
    for k in range(len(trace.t_s)):
        checked, reason, _, new = gate.check(trace.sample(k))
        assert checked is not None, reason
        out.append((checked, new))
    return out


def _play(chain, samples, *, wait_for_worker):
    """Feed the samples at 100 Hz arrival times and play the reference at 1 kHz."""
    refs = []
    t = 0.0
    for k, (s, new) in enumerate(samples):
        t_arr = 0.01 * k
        chain.accept(s, t_arr, np.zeros(3), new_stream=new)
        if wait_for_worker and chain.worker is not None and k > 0:
            deadline = time.monotonic() + 30.0
            while chain.collect() == 0:  # the answer to this sample, before playing on
                assert time.monotonic() < deadline, "the worker did not answer"
                time.sleep(1e-4)
        for m in range(10):
            t = t_arr + 1e-3 * m
            refs.append(np.concatenate(chain.reference(t)))
    return np.array(refs)


@pytest.mark.parametrize("cueing", ["attitude", "perceptual"])
def test_the_worker_gives_the_same_reference_as_the_loop_process(samples, cueing):
    limits = AxisLimits.from_machine(load_machine("as-built"))
    inline = _play(LiveChain(limits, cueing=cueing), samples, wait_for_worker=False)
    chain = LiveChain(limits, cueing=cueing)
    worker = FrontWorker(limits, cueing=cueing)
    worker.start()
    try:
        chain.worker = worker
        remote = _play(chain, samples, wait_for_worker=True)
    finally:
        worker.close()
    assert remote.shape == inline.shape
    assert np.ptp(inline[:, 0:3], axis=0).max() > 0.02  # the cockpit really moves
    np.testing.assert_allclose(remote, inline, rtol=0, atol=1e-12)


def test_a_dead_worker_is_reported_once_and_gives_no_more_targets(samples):
    limits = AxisLimits.from_machine(load_machine("as-built"))
    chain = LiveChain(limits, cueing="attitude")
    worker = FrontWorker(limits, cueing="attitude")
    worker.start()
    chain.worker = worker
    try:
        chain.accept(samples[0][0], 0.0, np.zeros(3), new_stream=True)
        worker._proc.kill()
        worker._proc.join(5.0)
        chain.accept(samples[1][0], 0.01, np.zeros(3))
        deadline = time.monotonic() + 10.0
        with pytest.raises(RuntimeError, match="worker process is gone"):
            while time.monotonic() < deadline:
                chain.collect()
                time.sleep(1e-3)
        assert chain.collect() == 0  # said once; the watchdog takes it from there
    finally:
        worker.close()
