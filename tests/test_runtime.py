"""The real-time loop flying sources on the simulated machine: JSBSim and CSV on the fake clock,
the watchdog, fault injection (packet loss, garbage, NaN, frozen source, e-stops, failing
blocks), property tests over random input streams, and a short run on the real clock.

Every scenario must end parked or in e-stop with no limit exceeded (:func:`assert_safe`)."""

import dataclasses
import math
import socket
import time
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spheresim.model.machine import load_machine
from spheresim.runtime import (
    FakeClock,
    MonotonicClock,
    PacedTraceSource,
    RealTimeLoop,
    SimDrive,
    SupervisorConfig,
)
from spheresim.runtime.commands import KeyboardCommands, parse_command
from spheresim.sources import CSVSource, JSBSimSource, collect
from spheresim.sources.base import FlightSample, FlightTrace, euler321_to_R

TWO_PI = 2 * math.pi
FAST = SupervisorConfig(soft_start_s=0.5, resume_soft_start_s=0.3, home_rate_fraction=1.0,
                        home_accel_fraction=0.5, standstill_timeout_s=2.0)


@pytest.fixture(scope="module")
def roll_trace():
    """An F-16 aileron roll, the first 8 s (the roll starts after ~2 s)."""
    return collect(JSBSimSource("aileron-roll", duration_s=8.0))


def synthetic_trace(duration_s=4.0, rate_hz=100.0, roll_rate=0.4, pitch_amp=0.3):
    """A smooth made-up flight: rolling steadily, pitching sinusoidally."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    roll = np.mod(roll_rate * t + math.pi, TWO_PI) - math.pi
    pitch = pitch_amp * np.sin(0.8 * t)
    heading = np.zeros_like(t)
    R = euler321_to_R(roll, pitch, heading)
    from spheresim.sources.csv_source import body_rates_from_orientation
    w = body_rates_from_orientation(t, R)
    return FlightTrace(t_s=t, R_nb=R, euler_rad=np.c_[roll, pitch, heading],
                       omega_body_rad_s=w, name="synthetic")


def make_loop(source, machine, **kw):
    kw.setdefault("clock", FakeClock(1e-3 if "rate_hz" not in kw else 1.0 / kw["rate_hz"]))
    kw.setdefault("controller", "lqr")
    kw.setdefault("supervisor_config", FAST)
    kw.setdefault("keyboard", False)
    kw.setdefault("record", True)
    return RealTimeLoop(source, machine, **kw)


def assert_safe(loop, report):
    """Final state parked or estop; no limit exceeded at any tick."""
    assert report.final_state in ("parked", "estop"), report.to_json()
    h = loop.history()
    lim = loop.supervisor.limits
    ref_rate = np.c_[h["theta_dot_ref_rad_s"], h["psi_dot_ref_rad_s"], h["phi_dot_ref_rad_s"]]
    ref_acc = np.c_[h["theta_ddot_ref_rad_s2"], h["psi_ddot_ref_rad_s2"], h["phi_ddot_ref_rad_s2"]]
    rate = np.c_[h["theta_dot_rad_s"], h["psi_dot_rad_s"], h["phi_dot_rad_s"]]
    cur = np.c_[h["i_outer_A"], h["i_middle_A"], h["i_inner_A"]]
    volt = np.c_[h["v_outer_V"], h["v_middle_V"], h["v_inner_V"]]
    q = np.c_[h["theta_rad"], h["psi_rad"], h["phi_rad"]]
    assert np.all(np.abs(ref_rate) <= lim.rate_rad_s + 1e-9)
    assert np.all(np.abs(ref_acc) <= lim.accel_rad_s2 + 1e-9)
    assert np.all(np.abs(volt) <= lim.voltage_V + 1e-9)
    assert np.all(np.abs(cur) <= lim.current_A * (1 + lim.current_tolerance))
    assert np.all(np.abs(rate) <= lim.rate_rad_s * (1 + lim.rate_tolerance))
    assert np.all(q >= lim.angle_min_rad) and np.all(q <= lim.angle_max_rad)
    off = np.isin(h["state"], ["estop", "idle"])
    assert np.all(volt[off] == 0.0)
    return h


# --------------------------------------------------------------------------------------------
# flying recorded sources on the fake clock
# --------------------------------------------------------------------------------------------
def test_jsbsim_aileron_roll_on_the_fake_clock(machine, roll_trace):
    loop = RealTimeLoop(PacedTraceSource(roll_trace), machine, clock=FakeClock(1e-3),
                        keyboard=False, record=True, cueing="attitude")  # shows the attitude
    rep = loop.run(8.0)
    h = assert_safe(loop, rep)
    out = rep.to_json()
    assert rep.final_state == "parked"
    assert [x[1:3] for x in out["transitions"]] == [
        ["idle", "homing"], ["homing", "ready"], ["ready", "engaged"], ["engaged", "parking"],
        ["parking", "parked"]]
    assert out["packets"] == {"received": 801, "accepted": 801, "rejected": {},
                              "kernel_drops": None, "lost": None}  # (no socket)
    assert out["ticks"] == len(h["t_s"]) and out["missed_deadlines"] == 0
    assert set(out["tick_us"]) == {"p50", "p99", "max"}
    live = h["mode"] == "live"
    assert live.sum() > 4000
    for j in ("theta", "psi", "phi"):
        err = np.degrees(np.abs(h[f"{j}_ref_rad"] - h[f"{j}_rad"]))[live]
        assert err.max() < 1.0, j
    # the aircraft rolled: so did the inner ring, by about as much as the aircraft
    assert np.degrees(np.ptp(h["phi_rad"])) > 180
    # and the attitude shown is the aircraft's: phi follows the roll (mod 360) while live
    d = np.degrees(h["phi_rad"][live]) - h["source_roll_deg"][live]
    assert np.abs((d + 180) % 360 - 180).max() < 20
    phi_end = h["phi_rad"][-1]
    assert abs(phi_end / TWO_PI - round(phi_end / TWO_PI)) < 1e-3  # parked at a home


def test_a_source_spec_is_what_spheresim_run_makes_of_it(machine, tmp_path):
    """The loop takes the CLI's source specs: a recording is flown ahead and paced (the
    same samples as the recording's own trace), and a bad spec is a one-line error."""
    from spheresim.errors import InputError

    loop = make_loop("jsbsim:aileron-roll", machine)
    assert isinstance(loop.source, PacedTraceSource)
    want = collect(JSBSimSource("aileron-roll"))
    np.testing.assert_array_equal(loop.source.trace.t_s, want.t_s)
    np.testing.assert_array_equal(loop.source.trace.euler_rad, want.euler_rad)
    rep = loop.run(2.0)
    assert rep.final_state == "parked"
    with pytest.raises(InputError, match="unknown scheme 'udp'"):
        make_loop("udp://127.0.0.1:5000", machine)


def test_csv_replay_on_the_fake_clock(machine, tmp_path):
    tr = synthetic_trace(4.0)
    path = tmp_path / "flight.csv"
    eul = np.degrees(tr.euler_rad)
    with open(path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        for t, (r, p, hd) in zip(tr.t_s, eul):
            fh.write(f"{t:.4f},{r:.9f},{p:.9f},{hd:.9f}\n")
    src = PacedTraceSource(collect(CSVSource(path)))
    loop = make_loop(src, machine, cueing="attitude")  # the rings show the file's attitude
    rep = loop.run(src.duration_s)
    h = assert_safe(loop, rep)
    assert rep.final_state == "parked"
    live = h["mode"] == "live"
    assert live.sum() > 2000
    # attitude cueing, heading zero: theta ~ pitch, phi ~ roll
    d = np.degrees(h["theta_rad"][live]) - h["source_pitch_deg"][live]
    assert np.abs(d).max() < 3.0
    assert rep.packets["accepted"] == len(tr)


def test_homing_goes_the_shortest_way_round_and_the_run_ends_parked(machine, roll_trace):
    d = math.radians
    drive = SimDrive(machine, q0=[d(350), d(-20), d(700)])
    loop = make_loop(PacedTraceSource(roll_trace), machine, drive=drive)
    rep = loop.run(2.0)
    h = assert_safe(loop, rep)
    hom = h["state"] == "homing"
    theta = np.degrees(h["theta_rad"][hom])
    assert theta.min() >= 349.99 and theta.max() <= 360.01 and np.all(np.diff(theta) > -1e-3)
    assert np.all(np.diff(h["theta_ref_rad"][hom]) >= 0.0)  # up to 360 deg, never down to 0
    phi = np.degrees(h["phi_rad"][hom])
    assert phi.min() >= 699.99 and phi.max() <= 720.01
    eng = np.argmax(h["state"] == "engaged")
    assert abs(np.degrees(h["theta_rad"][eng]) - 360) < 0.5
    assert abs(np.degrees(h["phi_rad"][eng]) - 720) < 0.5


def test_soft_start_is_smooth_from_home_to_a_banked_aircraft(machine):
    # the aircraft is already banked 60 deg and pitched 20 deg when the run starts
    tr = synthetic_trace(5.0, roll_rate=0.0, pitch_amp=0.0)
    R = euler321_to_R(np.full(len(tr), 1.05), np.full(len(tr), 0.35), np.zeros(len(tr)))
    tr = FlightTrace(t_s=tr.t_s, R_nb=R, euler_rad=np.c_[np.full(len(tr), 1.05),
                                                        np.full(len(tr), 0.35), np.zeros(len(tr))],
                     omega_body_rad_s=np.zeros((len(tr), 3)))
    cfg = SupervisorConfig(soft_start_s=2.0)
    # Attitude cueing, whose target is the aircraft's attitude from the first sample on: the
    # soft start has the whole way to go (the perceptual mode starts a live flight where the
    # machine is and tilts in below the rotation threshold: test_cueing_perceptual.py).
    loop = make_loop(PacedTraceSource(tr), machine, supervisor_config=cfg, cueing="attitude")
    rep = loop.run(5.0)
    h = assert_safe(loop, rep)
    soft = h["mode"] == "soft-start"
    assert 1999 <= soft.sum() <= 2001
    qdd = np.c_[h["theta_ddot_ref_rad_s2"], h["psi_ddot_ref_rad_s2"], h["phi_ddot_ref_rad_s2"]]
    i0 = np.argmax(soft)
    # starts at home at rest, the acceleration rising from zero (no jerk)
    assert np.abs(qdd[i0]).max() < 1e-2 and np.abs(np.diff(qdd[soft], axis=0)).max() < 1e-2
    live = np.argmax(h["mode"] == "live")
    assert abs(np.degrees(h["theta_ref_rad"][live]) - 20) < 0.5
    assert abs(np.degrees(h["phi_ref_rad"][live]) - 60) < 0.5


# --------------------------------------------------------------------------------------------
# watchdog and fault injection
# --------------------------------------------------------------------------------------------
class Scripted:
    """A live source from a paced trace with hooks per poll: ``script(now, sample)`` returns
    what poll gives (a sample, None, junk), or raises."""

    def __init__(self, trace, script):
        self.p = PacedTraceSource(trace)
        self.script = script
        self.name = "scripted"

    def poll(self, now):
        return self.script(now, self.p.poll(now))


def test_frozen_source_holds_then_parks(machine, roll_trace):
    src = Scripted(roll_trace, lambda now, s: s if now < 3.0 else None)
    loop = make_loop(src, machine, watchdog_s=0.1, park_after_s=1.0)
    rep = loop.run(8.0)
    h = assert_safe(loop, rep)
    assert rep.final_state == "parked"
    t = h["t_s"]
    hold = h["mode"] == "hold"
    assert hold.any()
    t_hold = t[np.argmax(hold)]
    t_park = [x[0] for x in rep.transitions if x[2] == "parking"][0]
    assert 3.09 <= t_hold <= 3.11  # last sample at 2.99 s, watchdog 0.1 s
    assert 4.08 <= t_park <= 4.11  # + park_after 1.0 s
    assert "watchdog" in [x[3] for x in rep.transitions if x[2] == "parking"][0]
    # during the hold the reference comes to rest at the last target
    qd_ref = np.c_[h["theta_dot_ref_rad_s"], h["psi_dot_ref_rad_s"], h["phi_dot_ref_rad_s"]]
    assert np.abs(qd_ref[hold][-100:]).max() < 1e-6


def _garbage_script(rng, nowhere_every_s):
    """Per poll: junk between samples, and of the samples 25 % lost, 10 % with NaN Euler angles,
    5 % a valid-looking rotation from nowhere (at most one every ``nowhere_every_s``), 2 %
    five seconds old."""
    ns = types.SimpleNamespace
    last_nowhere = [-math.inf]

    def script(now, s):
        r = rng.random()
        if s is None:
            if r < 0.02:
                return rng.choice([b"\x00garbage", "text", 3.14, {"t_s": now}])
            if r < 0.04:
                return ns(t_s=now, R_nb=np.full((3, 3), np.nan), euler_rad=np.zeros(3),
                          omega_body_rad_s=np.zeros(3))
            return None
        if r < 0.25:
            return None  # lost
        if r < 0.35:
            return ns(t_s=s.t_s, R_nb=s.R_nb, euler_rad=s.euler_rad * np.nan,
                      omega_body_rad_s=s.omega_body_rad_s)
        if r < 0.40 and now - last_nowhere[0] >= nowhere_every_s:  # from nowhere
            last_nowhere[0] = now
            R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            R = R * np.sign(np.linalg.det(R))
            from spheresim.sources.base import R_to_euler321
            return ns(t_s=s.t_s, R_nb=R, euler_rad=R_to_euler321(R),
                      omega_body_rad_s=s.omega_body_rad_s)
        if r < 0.42:
            return ns(t_s=s.t_s - 5.0, R_nb=s.R_nb, euler_rad=s.euler_rad,
                      omega_body_rad_s=s.omega_body_rad_s)
        return s

    return script


def test_packet_loss_garbage_and_nan_never_move_the_rings_unsafely(machine, roll_trace):
    # a rotation from nowhere at most every 0.6 s: never three within a second, no conflict
    script = _garbage_script(np.random.default_rng(7), nowhere_every_s=0.6)
    loop = make_loop(Scripted(roll_trace, script), machine, log_path=None)
    rep = loop.run(8.0)
    h = assert_safe(loop, rep)
    assert rep.final_state == "parked" and not rep.details["faults"]
    assert rep.details["live"]["gate_conflicts"] == 0
    rej = rep.packets["rejected"]
    for reason in ("gate:non_finite", "gate:not_a_sample", "gate:attitude_jump",
                   "gate:out_of_order"):
        assert rej.get(reason, 0) > 0, (reason, rej)
    assert (h["mode"] == "live").sum() > 3000  # it flew, with the good packets
    # a garbage packet never made the reference jump
    qdd = np.c_[h["theta_ddot_ref_rad_s2"], h["psi_ddot_ref_rad_s2"], h["phi_ddot_ref_rad_s2"]]
    assert np.abs(qdd).max() <= loop.supervisor.limits.accel_rad_s2.max()


def test_a_stream_often_giving_rotations_from_nowhere_is_held_and_parked(machine, roll_trace):
    """The same garbage with a rotation from nowhere in 5 % of the samples (several a second):
    to the gate, a second stream interleaved with the first (gate notes), so nothing more is
    flown once it sees that: the loop holds, then parks, and the rings never move unsafely."""
    script = _garbage_script(np.random.default_rng(7), nowhere_every_s=0.0)
    loop = make_loop(Scripted(roll_trace, script), machine, log_path=None)
    rep = loop.run(8.0)
    h = assert_safe(loop, rep)
    assert rep.final_state == "parked" and not rep.details["faults"]
    assert rep.details["live"]["gate_conflicts"] >= 1
    assert rep.packets["rejected"]["gate:conflicting_streams"] > 100
    assert (h["mode"] == "hold").any()
    assert "watchdog" in [x[3] for x in rep.transitions if x[2] == "parking"][0]


def test_a_burst_of_garbage_then_a_gap_resumes_with_a_soft_start(machine):
    tr = synthetic_trace(8.0)

    def script(now, s):
        if 3.0 <= now < 3.5:
            return "garbage burst"
        return s

    loop = make_loop(Scripted(tr, script), machine, park_after_s=2.0)
    rep = loop.run(8.0)
    h = assert_safe(loop, rep)
    assert rep.final_state == "parked" and rep.details["live"]["epochs"] >= 3
    modes = list(dict.fromkeys(h["mode"]))
    assert modes[:5] == ["off", "homing", "soft-start", "live", "hold"] or "hold" in modes
    soft = np.flatnonzero(h["mode"] == "soft-start")
    assert soft.max() > 3500  # a second soft start after the burst
    assert rep.packets["rejected"]["gate:not_a_sample"] >= 499


def test_source_exception_faults_and_parks(machine, roll_trace):
    def script(now, s):
        if abs(now - 2.5) < 1e-9:
            raise OSError("network is down")
        return s

    loop = make_loop(Scripted(roll_trace, script), machine)
    rep = loop.run(5.0)
    assert_safe(loop, rep)
    assert rep.final_state == "parked"
    tr = [x[1:3] for x in rep.transitions]
    assert ["engaged", "fault"] in tr and ["fault", "parking"] in tr
    assert "network is down" in rep.details["fault"]
    assert rep.details["exceptions"] == {"source": 1}


def test_estop_mid_maneuver(machine, roll_trace):
    holder = {}

    def script(now, s):
        if abs(now - 3.0) < 1e-9:
            holder["loop"].estop("pilot pressed the button")
        return s

    loop = make_loop(Scripted(roll_trace, script), machine, controller="computed-torque")
    holder["loop"] = loop
    rep = loop.run(6.0)
    h = assert_safe(loop, rep)
    assert rep.final_state == "estop"
    t_e = [x[0] for x in rep.transitions if x[2] == "estop"][0]
    assert t_e == pytest.approx(3.0, abs=1.5e-3)
    after = h["t_s"] >= t_e
    assert np.all(h["v_outer_V"][after] == 0) and np.all(h["v_inner_V"][after] == 0)
    assert rep.details["estop_reason"] == "e-stop: pilot pressed the button"
    # with the windings shorted the rings brake to rest
    assert np.abs(h["phi_dot_rad_s"][-1]) < 1e-3


def test_controller_exception_faults_and_parks_and_a_dead_controller_estops(machine):
    tr = synthetic_trace(4.0)
    loop = make_loop(PacedTraceSource(tr), machine)
    orig = loop.ctl.step
    calls = {"n": 0}

    def flaky(t, x, ref, dt):
        calls["n"] += 1
        if abs(t - 2.0) < 1e-9:
            raise FloatingPointError("division by zero in the controller")
        return orig(t, x, ref, dt)

    loop.ctl.step = flaky
    rep = loop.run(4.0)
    assert_safe(loop, rep)
    assert rep.final_state == "parked" and "controller" in rep.details["fault"]

    loop = make_loop(PacedTraceSource(tr), machine)
    orig2 = loop.ctl.step

    def dies(t, x, ref, dt):
        if t >= 2.0:
            raise RuntimeError("controller died")
        return orig2(t, x, ref, dt)

    loop.ctl.step = dies
    rep = loop.run(4.0)
    assert_safe(loop, rep)
    assert rep.final_state == "estop" and "fault while parking" in rep.details["estop_reason"]


def test_a_drive_that_fails_estops(machine):
    tr = synthetic_trace(3.0)

    class Broken(SimDrive):
        def read(self):
            if self._t is not None and self._t >= 1.5:
                raise OSError("drive bus error")
            return super().read()

    loop = make_loop(PacedTraceSource(tr), machine, drive=Broken(machine))
    rep = loop.run(3.0)
    assert rep.final_state == "estop" and "drive" in rep.details["estop_reason"]
    h = loop.history()
    assert np.all(h["v_outer_V"][h["t_s"] >= 1.5] == 0)


class Stuck(SimDrive):
    """The machine, with its inner ring jammed where it is from 1.5 s on (an obstacle)."""

    def tick(self, t_s):
        super().tick(t_s)
        if t_s > 1.5:
            if not hasattr(self, "jam"):
                self.jam = self.x[2]
            self.x[2], self.x[5] = self.jam, 0.0


def test_a_ring_that_jams_e_stops_the_machine_at_once(machine, tmp_path):
    # The momentum observer: the ring stopped by something the model does not know is a
    # torque it does not explain, at the first feedback after the jam.
    from spheresim.report.replay import replay
    from spheresim.runtime.log import read_log

    log = tmp_path / "jam.csv"
    loop = make_loop(PacedTraceSource(synthetic_trace(4.0, roll_rate=0.8)), machine,
                     drive=Stuck(machine), log_path=log)
    rep = loop.run(4.0)
    assert rep.final_state == "estop"
    assert "the inner ring does not move as the machine file says" in rep.details[
        "estop_reason"]
    t_estop = [x[0] for x in rep.transitions if x[2] == "estop"][0]
    assert 1.5 < t_estop <= 1.503
    peak, limit = (np.array(rep.details["model_residual"][k]) for k in ("peak_nm", "limit_nm"))
    assert peak[2] > limit[2] and (peak[:2] < 0.2 * limit[:2]).all()  # the inner ring's only
    # The tick log carries the residual per tick (the report's peak is its largest), and the
    # replay plots it against the threshold of the run_start event.
    data = read_log(log)
    for j, ring in enumerate(("outer", "middle", "inner")):
        assert np.nanmax(np.abs(data[f"residual_{ring}_Nm"])) == pytest.approx(peak[j],
                                                                              abs=0.1)
    start = next(e for e in data.events if e["kind"] == "run_start")
    np.testing.assert_allclose(start["model_residual_limit_nm"], limit, atol=0.1)
    summary = replay(data, tmp_path / "plots")
    assert summary["files"]["model"] == "model.png"
    assert (tmp_path / "plots" / "model.png").stat().st_size > 10_000


def test_after_a_reset_the_observer_stops_the_machine_again(machine):
    # A jam e-stops; the operator frees the ring, resets and starts; a second jam must e-stop
    # again (the observer watches every driven state, not only the first).
    class TwoJams(SimDrive):  # the inner ring from 1.5 to 3 s, the middle one from 6.4 s
        def tick(self, t_s):
            super().tick(t_s)
            j = 2 if 1.5 < t_s < 3.0 else 1 if t_s > 6.4 else None
            if j is None:
                self.jam = None
                return
            if getattr(self, "jam", None) is None:
                self.jam = self.x[j]
            self.x[j], self.x[3 + j] = self.jam, 0.0

    tr = synthetic_trace(9.0, roll_rate=0.8)

    class Operator(PacedTraceSource):
        def poll(self, now):
            if abs(now - 3.5) < 1e-9:
                loop.command("reset")
            if abs(now - 3.6) < 1e-9:
                loop.command("start")
            return super().poll(now)

    loop = make_loop(Operator(tr), machine, drive=TwoJams(machine))
    rep = loop.run(9.0)
    estops = [x for x in rep.transitions if x[2] == "estop"]
    assert [round(x[0], 3) for x in estops] == [1.501, 6.401], rep.transitions
    assert "inner ring does not move as the machine file says" in estops[0][3]
    assert "middle ring does not move as the machine file says" in estops[1][3]


@pytest.mark.parametrize("other", ["inertia x1.3", "inertia x0.7", "payload 5 cm off centre"])
def test_a_machine_somewhat_off_its_file_flies_without_a_model_e_stop(roll_trace, other):
    # The momentum observer must not stop a machine whose file is merely approximate: a pilot
    # and cockpit 30 % heavier or lighter in every inertia than the file says, or seated 5 cm
    # off centre (a gravity torque the file does not know), flying the F-16's aileron roll on
    # the as-built servo machine. Measured: at most 5.8 % of a ring's torque limit, under a
    # quarter of the default threshold (25 %).
    nominal = load_machine("as-built-bldc")
    p = nominal.payload
    true = {"inertia x1.3": nominal.with_inertia_scale(1.3),
            "inertia x0.7": nominal.with_inertia_scale(0.7),
            "payload 5 cm off centre": dataclasses.replace(
                nominal, payload=dataclasses.replace(p, offset=(0.0, 0.05, 0.0)))}[other]

    class TheRealMachine(SimDrive):  # (not the simulated drive itself: the loop observes it)
        pass

    loop = make_loop(PacedTraceSource(roll_trace), nominal, drive=TheRealMachine(true),
                     rate_hz=500.0, controller="computed-torque")
    rep = loop.run(8.0)
    assert rep.final_state == "parked", rep.details["estop_reason"]
    peak, limit = (np.array(rep.details["model_residual"][k]) for k in ("peak_nm", "limit_nm"))
    assert (peak < limit / 3).all(), peak / limit


def test_a_ring_that_cannot_move_latches_a_tracking_fault(machine):
    # Behind the observer (at its loosest, a jam's residual stays within the torque limit)
    # the tracking error still catches a ring that does not follow.
    loose = dataclasses.replace(FAST, max_model_residual_fraction=1.0)
    loop = make_loop(PacedTraceSource(synthetic_trace(4.0, roll_rate=0.8)), machine,
                     drive=Stuck(machine), supervisor_config=loose)
    rep = loop.run(4.0)
    assert rep.final_state in ("parked", "estop")
    assert any("tracking error of the inner ring" in f[1] for f in rep.details["faults"])


# --------------------------------------------------------------------------------------------
# operator commands
# --------------------------------------------------------------------------------------------
def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_command_port_estop_reset_start_park(machine):
    tr = synthetic_trace(9.0)
    port = _free_port()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(1.0)
    token = "op-7f3a"
    # Without the operator's token a local process cannot re-arm: "START now", a bare "reset".
    plan = {1.5: b"hello", 1.6: b"ESTOP test button", 1.7: b"START now", 2.0: b"reset",
            2.05: b"RESET " + token.encode(), 2.5: b"\xff\xfe", 3.0: b"START " + token.encode(),
            7.0: b"PARK", 7.1: b"STATUS"}
    replies = {}

    def script(now, s):
        for at, msg in plan.items():
            if abs(now - at) < 1e-9:
                client.sendto(msg, ("127.0.0.1", port))
                time.sleep(0.005)  # let the port's thread take it before the next tick
        return s

    loop = make_loop(Scripted(tr, script), machine, command_port=port, command_token=token)
    rep = loop.run(9.0)
    while True:
        try:
            data, _ = client.recvfrom(256)
        except (TimeoutError, BlockingIOError):
            break
        replies[data.decode()] = True
        client.settimeout(0.05)
    client.close()
    assert_safe(loop, rep)
    tr_ = [x[1:3] for x in rep.transitions]
    assert ["engaged", "estop"] in tr_ and ["estop", "idle"] in tr_
    assert ["idle", "homing"] in tr_[2:]  # the START after the reset homes again
    assert rep.final_state == "parked"
    cp = rep.details["command_port"]
    assert cp["rejected"] == {"unknown_command": 1, "bad_token": 1, "token_required": 1,
                              "not_ascii": 1}
    assert cp["accepted"] == 5
    # the reply shows the state after the command
    assert "OK ESTOP estop" in replies and "OK RESET idle" in replies
    assert "OK START homing" in replies and "OK PARK parking" in replies
    refused = [x for x in rep.transitions if x[3].startswith("reset")]
    assert len(refused) == 1 and refused[0][0] >= 2.05  # the bare reset did nothing
    assert any(r.startswith("ERR unknown_command") for r in replies)


def test_command_parsing():
    assert parse_command(b"  estop  pilot  ") == ("ESTOP", "pilot")
    assert parse_command(b"Park\n") == ("PARK", "")
    assert parse_command(b"reset  ab12 ") == ("RESET", "ab12")
    for bad, why in ((b"", "empty"), (b"FLY", "unknown_command"), (b"PARK now", "bad_argument"),
                     (b"RESET", "token_required"), (b"START", "token_required"),
                     (b"START a b", "bad_argument"),
                     (b"E" * 100, "too_long"), (b"\x00\x01", "not_ascii"),
                     ("ESTOPÄ".encode(), "not_ascii")):
        with pytest.raises(ValueError, match=why):
            parse_command(bad)


def test_keyboard_commands_from_a_stream():
    import io
    got = []
    kb = KeyboardCommands(lambda c, r: got.append((c, r)) or "x",
                          stream=io.StringIO("e\nwhat\nr\ns\nQ\n"), force=True)
    kb.join(2.0)
    assert got == [("estop", "keyboard"), ("reset", "keyboard"), ("start", "keyboard"),
                   ("quit", "keyboard")]
    assert kb.unknown == 1
    # not a terminal and not forced: no thread
    assert not KeyboardCommands(lambda c, r: "x", stream=io.StringIO("e\n")).started


def test_quit_parks_and_ends_the_run(machine):
    tr = synthetic_trace(20.0)
    holder = {}

    def script(now, s):
        if abs(now - 2.0) < 1e-9:
            holder["loop"].quit("test")
        return s

    loop = make_loop(Scripted(tr, script), machine)
    holder["loop"] = loop
    rep = loop.run(None)
    assert rep.final_state == "parked" and rep.details["duration_s"] < 6.0


# --------------------------------------------------------------------------------------------
# property test: random input streams and operator commands
# --------------------------------------------------------------------------------------------
_TRACE = synthetic_trace(4.0, roll_rate=1.2, pitch_amp=0.6)
_MACHINE = load_machine("as-built")

event = st.one_of(
    st.tuples(st.just("good"), st.integers(1, 60)),
    st.tuples(st.just("missing"), st.integers(1, 60)),
    st.tuples(st.just("nan"), st.integers(1, 20)),
    st.tuples(st.just("junk"), st.integers(1, 20)),
    st.tuples(st.just("jump"), st.integers(1, 10)),
    st.tuples(st.just("estop"), st.just(1)),
    st.tuples(st.just("reset"), st.just(1)),
    st.tuples(st.just("start"), st.just(1)),
    st.tuples(st.just("park"), st.just(1)),
)


# Each example is a 3-s run; 10 examples keep the default run short (about 2 s each at
# 250 Hz, the safety logic is the same at every rate). ``-m slow`` runs 60 more at 500 Hz.
def _random_stream_run(events, seed, rate_hz):
    rng = np.random.default_rng(seed)
    plan = []  # per 10 ms slot of source time: what the source does
    for kind, n in events:
        plan.extend([kind] * n)
    holder = {}

    def script(now, s):
        k = int(round(now * 100))
        kind = plan[k] if k < len(plan) else "good"
        loop = holder["loop"]
        if s is None:
            return None
        if kind == "missing":
            return None
        if kind == "nan":
            return types.SimpleNamespace(t_s=s.t_s, R_nb=s.R_nb * np.nan, euler_rad=s.euler_rad,
                                         omega_body_rad_s=s.omega_body_rad_s)
        if kind == "junk":
            return rng.bytes(8)
        if kind == "jump":  # a valid sample of a different attitude
            e = rng.uniform([-3, -1.5, 0], [3, 1.5, 6])
            return FlightSample(t_s=s.t_s, R_nb=euler321_to_R(*e), euler_rad=e,
                                omega_body_rad_s=np.zeros(3))
        if kind in ("estop", "reset", "start", "park"):
            loop.command(kind, "hypothesis")
        return s

    loop = make_loop(Scripted(_TRACE, script), _MACHINE, rate_hz=rate_hz,
                     supervisor_config=SupervisorConfig(soft_start_s=0.3, resume_soft_start_s=0.2,
                                                        park_after_s=0.5,
                                                        home_rate_fraction=1.0,
                                                        home_accel_fraction=1.0))
    holder["loop"] = loop
    rep = loop.run(3.0)
    assert_safe(loop, rep)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(event, min_size=1, max_size=12), st.integers(0, 2**31 - 1))
def test_random_input_streams_end_parked_or_estop_within_limits(events, seed):
    _random_stream_run(events, seed, 250.0)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(event, min_size=1, max_size=12), st.integers(0, 2**31 - 1))
def test_many_random_input_streams_at_500_hz(events, seed):
    _random_stream_run(events, seed, 500.0)


# --------------------------------------------------------------------------------------------
# real clock
# --------------------------------------------------------------------------------------------
@pytest.mark.slow  # wall-clock timing: only meaningful on an idle machine (-m slow)
def test_monotonic_clock_paces_without_drift():
    clk = MonotonicClock(1e-3)
    clk.start()
    ts = []
    for k in range(300):
        ts.append(clk.wait_next())
        if k == 100:
            time.sleep(0.0035)  # a hiccup: 3-4 deadlines missed, then caught up
    wall = clk.now()
    np.testing.assert_allclose(ts, np.arange(1, 301) * 1e-3, atol=1e-12)
    # Absolute deadlines: no drift from the hiccup. A loop sleeping one period per tick would
    # end near 0.32 s (3.5 ms + 300 wake-ups 50-100 us late); the bound leaves room for a noisy
    # shared machine's last wake-up.
    assert 0.300 <= wall < 0.310
    assert clk.missed >= 3  # the hiccup is counted (more on a busy machine)
    # a long stall beyond max_lag skips instead of bursting
    clk2 = MonotonicClock(1e-3, max_lag_s=0.01)
    clk2.start()
    clk2.wait_next()
    time.sleep(0.05)
    t = clk2.wait_next()
    assert t >= 0.05 and clk2.skipped >= 40


def test_fake_clock_advances_instantly(monkeypatch):
    # Instantly = it never waits: no sleep and no reading of the real clock (independent of
    # this computer's speed, unlike a bound on the elapsed time).
    def no_wait(*_a):
        raise AssertionError("the fake clock waited or read the real clock")

    clk = FakeClock(1e-3)
    clk.start()  # records the real time zero once, for the log
    for name in ("sleep", "perf_counter", "perf_counter_ns", "monotonic", "monotonic_ns"):
        monkeypatch.setattr(time, name, no_wait)
    ts = [clk.wait_next() for _ in range(10000)]
    monkeypatch.undo()
    assert ts[-1] == pytest.approx(10.0) and clk.missed == 0


@pytest.mark.slow  # wall-clock pacing at 1 kHz: a loaded machine skips ticks (-m slow)
def test_two_seconds_at_1khz_on_the_real_clock(machine, capsys):
    tr = synthetic_trace(2.0)
    loop = RealTimeLoop(PacedTraceSource(tr), machine, keyboard=False,
                        supervisor_config=FAST)  # the defaults: computed torque, 1 kHz
    rep = loop.run(1.5)
    out = rep.to_json()
    assert rep.final_state == "parked"
    frac = out["missed_deadlines"] / out["ticks"]
    with capsys.disabled():
        print(f"\n[real clock 1 kHz] ticks {out['ticks']}, missed deadlines "
              f"{out['missed_deadlines']} ({100 * frac:.1f} %), tick compute p50 "
              f"{out['tick_us']['p50']:.0f} us, p99 {out['tick_us']['p99']:.0f} us, max "
              f"{out['tick_us']['max']:.0f} us, wall {out['wall_time_s']:.2f} s "
              f"for {out['duration_s']:.2f} s")
    # Paced, not free-running: the run takes its own length of wall time (the share of missed
    # deadlines is a performance figure: docs/runtime.md, not an assertion here).
    assert out["ticks"] >= 0.95 * 1000 * out["duration_s"] - 5
    assert abs(out["wall_time_s"] - out["duration_s"]) < 0.25
