"""Tests of the model-predictive cueing with the flight known in advance (``mpc-preview``): its
windows against a direct computation, the same motion as ``mpc`` where the future is what
``mpc`` predicts (a steady flight), a tilt started before the force turns where ``mpc`` cannot,
the machine's limits over random flights, and that it flies only where the flight is known:
offline, or live from a recording played back, never from a live simulator."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import cue_samples
import numpy as np
import pytest
from cue_samples import G, angle
from hypothesis import given, settings
from hypothesis import strategies as st

from spheresim.cli import _parser
from spheresim.control.shaping import AxisLimits
from spheresim.cueing import (
    CUEING_MODES,
    LIVE_CUEING_MODES,
    NEEDS_FLIGHT,
    OFFLINE_ONLY,
    MpcCueing,
    give_flight,
    make_cueing,
)
from spheresim.cueing.mpc import _FlightAhead, felt_gravity_directions
from spheresim.errors import InputError
from spheresim.model.machine import load_machine
from spheresim.runtime import front_ring as fr
from spheresim.runtime.front_half import FrontHalf
from spheresim.runtime.paced import PacedTraceSource
from spheresim.sources.base import FlightSample, FlightTrace

DT = 0.01
flight = functools.partial(cue_samples.flight, dt=DT)
# body -> cockpit (docs/conventions.md)
P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
MACHINE = load_machine("as-built")
LIMITS = AxisLimits.from_machine(MACHINE)


def _run(mode, samples):
    cue = make_cueing(mode, limits=LIMITS)
    give_flight(cue, samples)
    return cue, cue_samples.run(cue, samples, dt=DT)


def test_mode_needs_the_flight():
    assert "mpc-preview" in CUEING_MODES and "mpc-preview" in NEEDS_FLIGHT
    # live from a source that knows its flight (the loop refuses the others: test_runtime_io)
    assert "mpc-preview" in LIVE_CUEING_MODES and "mpc-preview" not in OFFLINE_ONLY
    cue = make_cueing("mpc-preview")
    assert isinstance(cue, MpcCueing) and cue.mode == "mpc-preview" and cue.needs_flight
    assert make_cueing("mpc").mode == "mpc" and not make_cueing("mpc").needs_flight
    for command in ("fly", "run"):
        args = ["--out", "x"] if command == "fly" else ["--source", "csv:x.csv"]
        assert _parser().parse_args([command, *args, "--cueing", "mpc-preview"]).cueing \
            == "mpc-preview"
    with pytest.raises(InputError, match="'mpc-preview': it needs the flight's future"):
        give_flight(make_cueing("mpc-preview"), None)


def test_it_refuses_to_start_without_the_flight():
    s = flight([np.zeros(3)] * 3, [np.array([0.0, 0.0, -G])] * 3)
    with pytest.raises(InputError, match="mpc-preview needs the whole flight"):
        make_cueing("mpc-preview").reset(s[0])
    with pytest.raises(InputError, match="increasing"):
        make_cueing("mpc-preview").know_flight([s[1], s[0]])
    with pytest.raises(InputError, match="no samples"):
        make_cueing("mpc-preview").know_flight([])


def _window_mean(t, x, lo, hi):
    """The mean of the samples with lo <= t < hi; at least the first at or after lo; past the
    end the last sample (written out sample by sample, as the docstring says)."""
    inside = [i for i in range(len(t)) if lo <= t[i] < hi]
    if not inside:
        after = [i for i in range(len(t)) if t[i] >= lo]
        inside = [after[0] if after else len(t) - 1]
    return np.mean(x[inside], axis=0)


@settings(max_examples=40, deadline=None)
@given(gaps=st.lists(st.floats(0.003, 0.05), min_size=2, max_size=80),
       t_frac=st.floats(0.0, 1.2), smoothing=st.sampled_from([0.0, 0.07, 0.25]),
       seed=st.integers(0, 2**31))
def test_each_steps_means_are_the_samples_over_its_window(gaps, t_frac, smoothing, seed):
    # Uneven sample times (a recording's jitter), any time of the flight and past its end.
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    w, f = rng.normal(size=(len(t), 3)), rng.normal(size=(len(t), 3))
    ahead = _FlightAhead(t, w, f, smoothing_s=smoothing)
    t0 = float(t[min(int(t_frac * len(t)), len(t) - 1)]) + (0.01 if t_frac > 1 else 0.0)
    ends = np.concatenate([[0.01], 0.01 + 0.2 * np.arange(1, 6)])
    w_k, f_k = ahead.over(t0, ends)
    starts = np.concatenate([[0.0], ends[:-1]])
    for k in range(len(ends)):
        np.testing.assert_allclose(w_k[k], _window_mean(t, w, t0 + starts[k], t0 + ends[k]),
                                   atol=1e-12)
        np.testing.assert_allclose(f_k[k], _window_mean(t, f, t0 + starts[k] - smoothing,
                                                        t0 + ends[k] + smoothing), atol=1e-12)


def test_a_steady_flight_is_cued_as_by_mpc():
    # Where the future is the present (a steady turn: rates and force held), what mpc predicts
    # is the flight itself, so the two modes make the same motion.
    w = np.array([0.0, 0.05, 0.12])
    f = np.array([0.0, 1.5, -12.0])
    samples = flight([w] * 300, [f] * 300)
    _, a = _run("mpc", samples)
    _, b = _run("mpc-preview", samples)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(y.R_BI, x.R_BI, atol=1e-6)
        np.testing.assert_allclose(y.omega_I_rad_s, x.omega_I_rad_s, atol=1e-5)


def _surge(t_turn_s=3.0, tilt_deg=25.0, n=700):
    # Level at 1 g, then within 0.2 s the force turns tilt_deg forward (a thrust surge; the
    # aircraft does not rotate) and stays.
    forces = []
    for k in range(n):
        x = min(1.0, max(0.0, (k * DT - t_turn_s) / 0.2))
        a = math.radians(tilt_deg) * x
        forces.append(np.array([G * math.sin(a), 0.0, -G * math.cos(a)]))
    return flight([np.zeros(3)] * n, forces)


def test_the_tilt_starts_before_the_force_turns_and_is_felt_less():
    samples = _surge()
    up = np.array([0.0, -1.0, 0.0])
    ahead = P @ samples[-1].specific_force_body_m_s2 / G
    _, causal = _run("mpc", samples)
    _, seen = _run("mpc-preview", samples)
    k = int(2.9 / DT)  # 0.1 s before the force starts to turn
    # mpc cannot know: the felt force is still upright
    assert math.degrees(angle(causal[k].felt_gravity_I, up)) < 0.1
    # mpc-preview has begun to turn it, towards where the force will be
    tilt = math.degrees(angle(seen[k].felt_gravity_I, up))
    assert tilt > 1.0
    assert angle(seen[k].felt_gravity_I, ahead) < angle(up, ahead)
    # and the pilot perceives the force's direction better over the flight (the one channel
    # the metric defines here: the aircraft does not rotate, so a still cockpit has no
    # rotation error to divide by)
    qa, qb = cue_samples.quality(samples, causal), cue_samples.quality(samples, seen)
    assert qb.sf_direction_error_deg < 0.5 * qa.sf_direction_error_deg


@pytest.mark.parametrize("with_force", [True, False])
def test_a_trace_is_read_from_its_arrays_as_from_its_samples(with_force):
    # A FlightTrace (a live run's recording: maybe an hour of it) is read from its arrays, not
    # one sample object per row; the windows are those of the samples read one by one
    # (FlightTrace's own iteration), with and without a specific force (unaccelerated flight
    # from the attitude).
    rng = np.random.default_rng(5)
    n = 240
    rates = rng.uniform(-0.5, 0.5, (n, 3))
    forces = [np.array([0.0, 0.0, -G]) + rng.uniform(-3.0, 3.0, 3) for _ in range(n)]
    s = flight(rates, forces if with_force else [None] * n)
    tr = FlightTrace(t_s=np.array([x.t_s for x in s]), R_nb=np.array([x.R_nb for x in s]),
                     euler_rad=np.array([x.euler_rad for x in s]),
                     omega_body_rad_s=rates,
                     specific_force_body_m_s2=np.array(forces) if with_force else None)
    fast, slow = make_cueing("mpc-preview"), make_cueing("mpc-preview")
    fast.know_flight(tr)
    slow.know_flight(list(tr))
    ends = np.array([0.01, 0.21, 0.41, 1.5, 3.0])
    for t in (0.0, 0.37, 1.2, 2.39):
        for a, b in zip(fast._ahead.over(t, ends), slow._ahead.over(t, ends)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_a_recording_played_back_live_is_cued_with_its_future():
    # The real-time loop's front half (as in its worker), polled on the loop's clock, flies a
    # paced recording of the surge: it gives the block the recording, so the tilt starts
    # before the force turns, as offline; with mpc the felt force is still upright then.
    samples = [FlightSample(t_s=s.t_s, R_nb=s.R_nb, euler_rad=s.euler_rad,
                            omega_body_rad_s=s.omega_body_rad_s,
                            specific_force_body_m_s2=s.specific_force_body_m_s2)
               for s in _surge()]
    k = int(2.9 / DT)
    tilts = {}
    for mode in ("mpc", "mpc-preview"):
        ring = fr.FrontRing(rows=1024)
        half = FrontHalf(PacedTraceSource(samples), LIMITS, cueing=mode, ring=ring,
                         max_gap_s=1e9)
        for i in range(k + 1):
            half.step(DT * i)
        rows = np.array([ring.rows[j % ring.rows.shape[0]].copy() for j in range(1, k + 2)])
        assert rows[0, fr.R_KIND] == fr.K_RESYNC and np.all(rows[1:, fr.R_KIND] == fr.K_SAMPLE)
        u = felt_gravity_directions(rows[-1, fr.R_Q:fr.R_Q + 3])
        tilts[mode] = math.degrees(angle(u, np.array([0.0, -1.0, 0.0])))
    assert tilts["mpc"] < 0.1 and tilts["mpc-preview"] > 1.0


def test_the_real_time_loop_flies_a_recording_with_its_future():
    # The whole loop (fake clock, simulated machine, its warm-ups and worker-free front half):
    # the paced recording of the surge ends parked with every sample flown, and the machine
    # itself, not only the cue target, has tilted towards the surge before it comes (source
    # time 2.9 s) with mpc-preview, and not with mpc.
    from spheresim.runtime import FakeClock, RealTimeLoop

    samples = _surge(n=320)
    tr = FlightTrace(t_s=np.array([x.t_s for x in samples]),
                     R_nb=np.array([x.R_nb for x in samples]),
                     euler_rad=np.array([x.euler_rad for x in samples]),
                     omega_body_rad_s=np.array([x.omega_body_rad_s for x in samples]),
                     specific_force_body_m_s2=np.array([x.specific_force_body_m_s2
                                                        for x in samples]))
    tilt = {}
    for mode in ("mpc", "mpc-preview"):
        loop = RealTimeLoop(PacedTraceSource(tr), MACHINE, clock=FakeClock(1e-3), cueing=mode,
                            keyboard=False, record=True)
        rep = loop.run(3.2)
        assert rep.final_state == "parked"
        assert rep.packets["accepted"] >= 300
        h = loop.history()
        k = int(np.argmin(np.abs(h["source_t_s"] - 2.9)))
        q = np.array([h["theta_rad"][k], h["psi_rad"][k], h["phi_rad"][k]])
        tilt[mode] = math.degrees(angle(felt_gravity_directions(q), np.array([0.0, -1.0, 0.0])))
    assert tilt["mpc"] < 0.2 and tilt["mpc-preview"] > 1.0, tilt


@settings(max_examples=25, deadline=None)
@given(rates=st.lists(st.tuples(*[st.floats(-4.0, 4.0)] * 3), min_size=1, max_size=6),
       forces=st.lists(st.tuples(*[st.floats(-50.0, 50.0)] * 3), min_size=1, max_size=6),
       hold=st.integers(1, 40))
def test_joint_rates_and_accelerations_never_exceed_the_limits(rates, forces, hold):
    # Random flights whose future the horizon sees (each value held `hold` samples), with a
    # return to level: the rates within the machine's and their steps within its
    # accelerations, every sample.
    n = min(len(rates), len(forces))
    w = [np.array(r) for r in rates[:n] for _ in range(hold)] + [np.zeros(3)] * 50
    f = [np.array(x) for x in forces[:n] for _ in range(hold)] + [np.array([0.0, 0.0, -G])] * 50
    cue = make_cueing("mpc-preview", limits=LIMITS)
    samples = flight(w, f)
    give_flight(cue, samples)
    cue.reset(samples[0])
    qd_prev = cue.qd.copy()
    for s in samples[1:]:
        cue.step(s, DT)
        assert np.all(np.abs(cue.qd) <= LIMITS.rate_rad_s * (1 + 1e-9) + 1e-12)
        assert np.all(np.abs(cue.qd - qd_prev) <= LIMITS.accel_rad_s2 * DT * (1 + 1e-9) + 1e-12)
        qd_prev = cue.qd.copy()


@pytest.mark.slow  # a whole fly process (~16 s); the live loop's flight of it stays default
def test_fly_cli_flies_a_maneuver_with_the_flight_known(tmp_path):
    # The coordinated turn's first 4 s (its roll-in at 2 s), through the whole pipeline.
    out = tmp_path / "fly"
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--maneuver",
                        "coordinated-turn", "--duration", "4", "--cueing", "mpc-preview",
                        "--out", str(out), "--json", "--no-animation"], capture_output=True,
                       text=True, check=True)
    s = json.loads(r.stdout)
    assert s["cueing"] == "mpc-preview"
    for axis in ("outer", "middle", "inner"):
        assert s[axis]["peak_torque_Nm"] < s[axis]["torque_limit_Nm"]
    q = s["cue_quality"]
    assert 0 <= q["angular_velocity_ratio"] < 1 and 0 <= q["sf_direction_ratio"] < 1
