"""The runtime's I/O: the motor-controller protocol and the UDP drive against the loopback peer,
the run log (including a crash of the process), replay plots and the ``run``/``replay``
commands built on an argparse parser of our own."""

import argparse
import json
import math
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
import zlib

import numpy as np
import pytest

from spheresim.runtime import (
    COLUMNS,
    FakeClock,
    LoopbackMotorController,
    PacedTraceSource,
    RealTimeLoop,
    SimDrive,
    SupervisorConfig,
    UdpMotorDrive,
    read_log,
)
from spheresim.runtime import drives as dr
from spheresim.runtime.cli_run import add_replay_parser, add_run_parser
from spheresim.runtime.log import RunLog, events_path_for
from spheresim.sources.base import FlightTrace, euler321_to_R

FAST = SupervisorConfig(soft_start_s=0.5, resume_soft_start_s=0.3, home_rate_fraction=1.0,
                        home_accel_fraction=0.5)


def trace(duration_s=3.0, rate_hz=100.0):
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    roll = 0.5 * np.sin(0.9 * t)
    pitch = 0.2 * np.sin(0.5 * t)
    R = euler321_to_R(roll, pitch, np.zeros_like(t))
    from spheresim.sources.csv_source import body_rates_from_orientation
    return FlightTrace(t_s=t, R_nb=R, euler_rad=np.c_[roll, pitch, np.zeros_like(t)],
                       omega_body_rad_s=body_rates_from_orientation(t, R), name="test")


# --------------------------------------------------------------------------------------------
# the protocol
# --------------------------------------------------------------------------------------------
def test_protocol_sizes_and_layout_match_the_documented_spec():
    assert dr.COMMAND_SIZE == 32 and dr.FEEDBACK_SIZE == 68
    assert "32 bytes" in dr.__doc__ and "68 bytes" in dr.__doc__
    pkt = dr.encode_command(7, dr.MODE_VOLTAGE, [1.5, -2.0, 3.25], host_time_us=99)
    assert pkt[:4] == b"SPHC" and pkt[4] == 1 and pkt[5] == 0
    assert struct.unpack("<I", pkt[8:12])[0] == 7
    assert struct.unpack("<3f", pkt[16:28]) == (1.5, -2.0, 3.25)
    assert struct.unpack("<I", pkt[28:32])[0] == zlib.crc32(pkt[:28])
    seq, mode, cmd = dr.decode_command(pkt)
    assert (seq, mode) == (7, 0) and list(cmd) == [1.5, -2.0, 3.25]
    fb = dr.encode_feedback(7, dr.STATUS_ENABLED, [100.123456789, 2, 3], [4, 5, 6], [7, 8, 9])
    assert fb[:4] == b"SPHF" and len(fb) == 68
    seq, status, a, r, i = dr.decode_feedback(fb)
    assert seq == 7 and status == 1 and a[0] == 100.123456789  # float64 angles
    np.testing.assert_allclose(r, [4, 5, 6]) and np.testing.assert_allclose(i, [7, 8, 9])


def test_protocol_rejects_corrupt_packets():
    pkt = dr.encode_command(1, dr.MODE_TORQUE, [0, 0, 0])
    cases = {"size": pkt[:-1], "magic": b"XXXX" + pkt[4:],
             "crc": pkt[:-1] + bytes([pkt[-1] ^ 1]),
             "version": dr.encode_command(1, 0, [0, 0, 0], version=2),
             "non_finite": dr.encode_command(1, 0, [math.nan, 0, 0])}
    body = struct.pack(dr.COMMAND_FORMAT, b"SPHC", 1, 9, 0, 1, 0, 0.0, 0.0, 0.0)
    cases["mode"] = body + struct.pack("<I", zlib.crc32(body))
    for why, data in cases.items():
        with pytest.raises(ValueError, match=why):
            dr.decode_command(data)
    fb = dr.encode_feedback(1, 0, [0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="crc"):
        dr.decode_feedback(fb[:10] + bytes([fb[10] ^ 4]) + fb[11:])
    with pytest.raises(ValueError, match="version"):
        dr.decode_feedback(dr.encode_feedback(1, 0, [0] * 3, [0] * 3, [0] * 3, version=3))


# --------------------------------------------------------------------------------------------
# the UDP drive and the loopback peer
# --------------------------------------------------------------------------------------------
def test_commands_go_out_and_encoder_angles_come_back(machine):
    with LoopbackMotorController(machine, q0=[0.1, 0.2, 0.3], lockstep_dt_s=1e-3) as peer:
        drv = UdpMotorDrive(*peer.address, wait_s=0.02, timeout_s=0.5)
        try:
            drv.write(np.zeros(3))
            fb = drv.read()
            assert fb.ok and fb.status & dr.STATUS_ENABLED
            np.testing.assert_allclose(fb.angles, [0.1, 0.2, 0.3], atol=1e-9)
            for _ in range(200):  # 0.2 s of +100 V on the inner motor
                drv.write([0.0, 0.0, 100.0])
                fb = drv.read()
            assert fb.ok and fb.angles[2] > 0.3 + 0.05 and fb.rates[2] > 0.3
            assert abs(fb.angles[0] - 0.1) < 1e-3
            drv.brake()
            fb = drv.read()
            assert fb.status & dr.STATUS_BRAKING
            assert peer.commands == 202 and drv.stats["accepted"] == 202
        finally:
            drv.close()


def test_corrupt_and_missing_feedback_is_detected(machine):
    with LoopbackMotorController(machine, lockstep_dt_s=1e-3) as peer:
        drv = UdpMotorDrive(*peer.address, wait_s=0.01, timeout_s=0.5, max_sequence_lag=3)
        try:
            drv.write(np.zeros(3))
            assert drv.read().ok
            peer.corrupt(2)
            for _ in range(2):
                drv.write(np.zeros(3))
                drv.read()
            assert drv.stats["rejected"] == {"crc": 2}
            peer.silence()
            oks = []
            for _ in range(6):
                drv.write(np.zeros(3))
                oks.append(drv.read().ok)
            assert oks[-1] is False  # stale after max_sequence_lag unanswered commands
            peer.resume()
            drv.write(np.zeros(3))
            assert drv.read().ok
        finally:
            drv.close()


def test_a_peer_that_stops_answering_estops_within_a_bounded_time(machine):
    # A silent peer: after the e-stop the loop watches for standstill without feedback, each
    # read waiting wait_s for an answer that never comes; 0.2 s of that is enough here.
    cfg = SupervisorConfig(soft_start_s=0.3, drive_timeout_s=0.02, standstill_timeout_s=0.2)
    with LoopbackMotorController(machine, lockstep_dt_s=1e-3) as peer:
        drv = UdpMotorDrive(*peer.address, wait_s=0.003, timeout_s=1.0)

        class Src(PacedTraceSource):
            def poll(self, now):
                if abs(now - 1.0) < 1e-9:
                    peer.silence()
                return super().poll(now)

        loop = RealTimeLoop(Src(trace()), machine, drive=drv, clock=FakeClock(1e-3),
                            controller="lqr", supervisor_config=cfg, keyboard=False)
        rep = loop.run(1.2)
        drv.close()
    out = rep.to_json()
    assert rep.final_state == "estop"
    assert [x[1:3] for x in out["transitions"]][:3] == [["idle", "homing"], ["homing", "ready"],
                                                       ["ready", "engaged"]]
    t_e, frm, to, reason = out["transitions"][-1]
    assert (frm, to) == ("engaged", "estop") and "drive feedback" in reason
    # bound: the sequence-lag allowance (5 commands) plus the drive timeout, plus a tick
    assert 1.0 < t_e <= 1.0 + 0.005 + 0.02 + 0.002


def test_a_peer_reporting_a_fault_makes_the_machine_park(machine):
    cfg = SupervisorConfig(soft_start_s=0.3)
    with LoopbackMotorController(machine, lockstep_dt_s=1e-3) as peer:
        drv = UdpMotorDrive(*peer.address, wait_s=0.01, timeout_s=1.0)

        class Src(PacedTraceSource):
            def poll(self, now):
                if abs(now - 1.0) < 1e-9:
                    peer.set_status(dr.STATUS_FAULT)
                return super().poll(now)

        loop = RealTimeLoop(Src(trace()), machine, drive=drv, clock=FakeClock(1e-3),
                            controller="lqr", supervisor_config=cfg, keyboard=False)
        rep = loop.run(3.0)
        drv.close()
    assert rep.final_state == "parked"
    assert rep.details["fault"] == "drive reports a fault"


def test_udp_drive_flies_and_parks(machine):
    # The whole run over the real UDP protocol, independent of this computer's speed: the peer
    # integrates one loop period per command (lock-step) and the loop runs on a fake clock, so
    # a loaded machine changes only how long the test takes. wait_s bounds the wall time a read
    # waits for the peer's echo (it returns as soon as the echo is there).
    cfg = SupervisorConfig(soft_start_s=0.3, home_rate_fraction=1.0, home_accel_fraction=0.5)
    with LoopbackMotorController(machine, lockstep_dt_s=2e-3) as peer:
        drv = UdpMotorDrive(*peer.address, wait_s=0.5, timeout_s=1.0)
        loop = RealTimeLoop(PacedTraceSource(trace(1.0)), machine, drive=drv, rate_hz=500.0,
                            clock=FakeClock(2e-3), controller="lqr", supervisor_config=cfg,
                            keyboard=False, record=True)
        rep = loop.run(1.0)
        drv.close()
    assert rep.final_state == "parked", rep.to_json()
    h = loop.history()
    assert (h["mode"] == "soft-start").sum() > 100
    assert rep.details["drive"]["accepted"] > 0.9 * rep.ticks
    # The peer is the machine file (integrated in its own 0.25 ms steps, DC motors with their
    # windings): the momentum observer's residual stays far below its e-stop threshold.
    res = rep.details["model_residual"]
    assert (np.array(res["peak_nm"]) < 0.2 * np.array(res["limit_nm"])).all(), res


@pytest.mark.slow  # real time: on a loaded shared host the loop ran >100 ms late (load ~13)
def test_udp_drive_in_real_time_flies_and_parks(machine):
    # Tolerances for a shared, loaded host (ticks here run up to 100 ms late at times): a
    # controller may answer 30 ms late, and feedback may be missing 150 ms before an e-stop.
    cfg = SupervisorConfig(soft_start_s=0.3, home_rate_fraction=1.0, home_accel_fraction=0.5,
                           drive_timeout_s=0.15)
    timeout_s, lag = dr.feedback_tolerances(period_s=1 / 500.0, jitter_s=0.03)
    with LoopbackMotorController(machine) as peer:
        drv = UdpMotorDrive(*peer.address, timeout_s=timeout_s, max_sequence_lag=lag)
        loop = RealTimeLoop(PacedTraceSource(trace(1.0)), machine, drive=drv, rate_hz=500.0,
                            controller="lqr", supervisor_config=cfg, keyboard=False,
                            record=True)
        rep = loop.run(1.0)
        drv.close()
    assert rep.final_state == "parked", (rep.details["estop_reason"], rep.to_json())
    h = loop.history()
    assert (h["mode"] == "soft-start").sum() > 100
    assert rep.details["drive"]["accepted"] > 0.9 * rep.ticks


def test_sim_drive_brakes_a_turning_machine_within_the_current_limit(machine):
    from spheresim.runtime.limits import SafetyLimits

    lim = SafetyLimits.from_machine(machine)
    qd0 = 0.9 * lim.rate_rad_s

    def brake_run(plain_zero_volts):
        drv = SimDrive(machine, qd0=qd0)
        drv.x[6:9] = 0.0
        drv.tick(0.0)
        peak = np.zeros(3)
        for k in range(1, 2001):
            drv.write(np.zeros(3)) if plain_zero_volts else drv.brake()
            drv.tick(k * 1e-3)
            peak = np.maximum(peak, np.abs(drv.read().currents))
        return peak, np.abs(drv.read().rates)

    # Shorting the windings of a ring near its rate limit draws more than the torque limit...
    peak_zero, _ = brake_run(True)
    assert np.any(peak_zero > lim.current_A * (1 + lim.current_tolerance))
    # ... the drive's braking mode holds the current within it, and still stops the rings.
    peak, rates = brake_run(False)
    assert np.all(peak <= lim.current_A * (1 + 1e-9))
    assert np.all(rates < 0.1 * qd0)


def test_sim_drive_integrates_skipped_ticks(machine):
    d = SimDrive(machine)
    d.tick(0.0)
    d.write([0.0, 0.0, 200.0])
    d.tick(0.010)  # ten periods at once (a late loop)
    x10 = d.x.copy()
    d2 = SimDrive(machine)
    d2.tick(0.0)
    d2.write([0.0, 0.0, 200.0])
    for k in range(1, 11):
        d2.tick(k * 1e-3)
    np.testing.assert_allclose(x10, d2.x, rtol=1e-9, atol=1e-12)
    assert d.read().ok and d.read().t_s == pytest.approx(0.010)


# --------------------------------------------------------------------------------------------
# the log
# --------------------------------------------------------------------------------------------
def test_run_log_round_trip_with_events(machine, tmp_path):
    path = tmp_path / "run.csv"
    loop = RealTimeLoop(PacedTraceSource(trace(2.0)), machine, clock=FakeClock(1e-3),
                        controller="lqr", supervisor_config=FAST, keyboard=False, log_path=path,
                        record=True)
    rep = loop.run(2.0)
    log = read_log(path)
    h = loop.history()
    assert list(log.columns) == [c for c in COLUMNS if c not in ("state", "mode")]
    assert len(log) == rep.ticks == len(h["t_s"])
    np.testing.assert_allclose(log["theta_rad"], h["theta_rad"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(log["source_roll_deg"][10:], h["source_roll_deg"][10:],
                               rtol=1e-9)
    assert list(log.state) == list(h["state"])
    assert log.transitions() == [list(x) for x in rep.transitions]
    kinds = {e["kind"] for e in log.events}
    assert {"run_start", "transition", "soft_start", "run_end"} <= kinds
    start = next(e for e in log.events if e["kind"] == "run_start")
    assert start["limits"]["rate_rad_s"][0] > 0 and start["clock_t0_ns"] is not None
    assert events_path_for(path) == tmp_path / "run.events.jsonl"


def test_rejected_packets_are_logged_with_their_reason(machine, tmp_path):
    tr = trace(2.0)

    class Src(PacedTraceSource):
        def poll(self, now):
            s = super().poll(now)
            if s is not None and 1.0 <= now < 1.05:
                return "junk"
            return s

    path = tmp_path / "run.csv"
    loop = RealTimeLoop(Src(tr), machine, clock=FakeClock(1e-3), controller="lqr",
                        supervisor_config=FAST, keyboard=False, log_path=path)
    rep = loop.run(2.0)
    rej = [e for e in read_log(path).events if e["kind"] == "rejected"]
    assert len(rej) == rep.packets["rejected"]["gate:not_a_sample"] == 5
    assert all(e["reason"] == "not_a_sample" and e["origin"] == "gate" for e in rej)


def test_log_writer_does_not_block_and_counts_drops(tmp_path):
    log = RunLog(tmp_path / "x.csv", max_queue=10)
    row = (0.0, "idle", "off", *([0.0] * (len(COLUMNS) - 3)))
    for _ in range(10000):
        log.row(row)
    log.close()
    # A full queue drops (and counts) instead of waiting for the writer: a blocking log would
    # have written all 10000 rows and dropped none.
    assert log.rows + log.dropped == 10000 and log.dropped > 0


_CRASH_CHILD = textwrap.dedent("""
    import sys, numpy as np
    from spheresim.runtime import RealTimeLoop, PacedTraceSource, SupervisorConfig
    from spheresim.sources.base import FlightTrace, euler321_to_R
    t = np.arange(0.0, 60.0, 0.01)
    roll = 0.5 * np.sin(0.9 * t)
    R = euler321_to_R(roll, 0 * t, 0 * t)
    tr = FlightTrace(t_s=t, R_nb=R, euler_rad=np.c_[roll, 0 * t, 0 * t],
                     omega_body_rad_s=np.zeros((len(t), 3)))
    loop = RealTimeLoop(PacedTraceSource(tr), "as-built", controller="lqr", keyboard=False,
                        log_path=sys.argv[1], supervisor_config=SupervisorConfig(soft_start_s=0.3))
    loop.run(60.0)
""")


def test_a_crash_loses_at_most_the_last_100_ms_of_log(tmp_path):
    path = tmp_path / "crash.csv"
    err = tmp_path / "child.err"
    with open(err, "wb") as fh:
        child = subprocess.Popen([sys.executable, "-c", _CRASH_CHILD, str(path)],
                                 stdout=subprocess.DEVNULL, stderr=fh)
    try:
        events = events_path_for(path)
        t0_ns = None
        deadline = time.monotonic() + 60
        while t0_ns is None and time.monotonic() < deadline:
            time.sleep(0.05)
            if events.exists():
                for line in events.read_text().splitlines():
                    e = json.loads(line)
                    if e["kind"] == "run_start":
                        t0_ns = e["clock_t0_ns"]
            assert child.poll() is None, err.read_text()
        assert t0_ns is not None, "the child never started its loop"
        # Kill it once it has logged a second of ticks (not after a fixed wall time: on a
        # loaded machine the child may take longer to get there).
        while time.monotonic() < deadline and (
                not path.exists() or path.read_bytes().count(b"\n") < 1000):
            time.sleep(0.05)
            assert child.poll() is None, err.read_text()
        kill_ns = time.perf_counter_ns()  # the same CLOCK_MONOTONIC as the child's clock
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
        # The log's writer process outlives the crash: it writes what it was sent, then ends.
        size, stable_since = -1, time.monotonic()
        while time.monotonic() - stable_since < 0.3 and time.monotonic() < deadline + 10:
            time.sleep(0.05)
            if path.stat().st_size != size:
                size, stable_since = path.stat().st_size, time.monotonic()
    finally:
        if child.poll() is None:
            child.kill()
    crash_t = (kill_ns - t0_ns) * 1e-9
    log = read_log(path)
    assert len(log) > 500
    lost = crash_t - log.t[-1]
    print(f"\n[crash] killed at loop time {crash_t:.3f} s; last logged tick {log.t[-1]:.3f} s; "
          f"lost {1000 * lost:.0f} ms")
    assert lost <= 0.100
    assert np.all(np.diff(log.t) > 0)


# --------------------------------------------------------------------------------------------
# replay and the command line
# --------------------------------------------------------------------------------------------
def _parser():
    p = argparse.ArgumentParser(prog="spheresim")
    sub = p.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_replay_parser(sub)
    return p


def test_run_and_replay_commands(tmp_path, capsys):
    csv_path = tmp_path / "flight.csv"
    tr = trace(0.6)
    with open(csv_path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        for t, (r, p, h) in zip(tr.t_s, np.degrees(tr.euler_rad)):
            fh.write(f"{t},{r},{p},{h}\n")
    log = tmp_path / "run.csv"
    args = _parser().parse_args(["run", "--source", f"csv:{csv_path}", "--log", str(log),
                                 "--json", "--no-estop-port", "--controller", "lqr"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    # Every sample is delivered; on the real clock a late tick may take two due samples at
    # once (the newer is flown, the older is "superseded"): every one has its fate counted.
    pk = out["packets"]
    assert out["final_state"] == "parked" and pk["received"] == len(tr)
    assert len(tr) // 2 <= pk["accepted"] <= len(tr)
    assert pk["received"] == pk["accepted"] + sum(pk["rejected"].values())
    assert set(pk["rejected"]) <= {"superseded"}
    assert {"ticks", "missed_deadlines", "tick_us", "packets", "transitions"} <= set(out)
    # self-describing: every key the meaning block names is in the report, and the core ones
    # are described
    assert set(out["meaning"]) <= set(out)
    assert {"ticks", "missed_deadlines", "tick_us", "packets", "final_state"} <= set(out["meaning"])
    args = _parser().parse_args(["replay", str(log), "--out", str(tmp_path / "plots"),
                                 "--json"])
    assert args.func(args) == 0
    summary = json.loads(capsys.readouterr().out)
    for f in ("angles.png", "states.png", "drive.png", "timing.png", "replay.json",
              "aircraft_vs_cockpit.png", "tracking.png", "effort.png", "perception.png",
              "felt_force.png"):
        assert (tmp_path / "plots" / f).stat().st_size > 1000, f
    assert summary["final_state"] == "parked"
    # the simulated drive's machine is its file: no observer, no residual to plot
    assert "model" not in summary["files"] and out["model_residual"] is None
    # the cue-quality metric of the run, the source (attitude only) giving no specific force
    cq = out["cue_quality"]
    assert cq["angular_velocity_error_deg_s"] is not None and cq["sf_direction_error_deg"] is None
    assert summary["cue_quality"]["angular_velocity_still_deg_s"] == \
        pytest.approx(cq["angular_velocity_still_deg_s"], rel=1e-12)


def test_run_reports_its_realtime_settings_and_the_floor_beside_its_misses(tmp_path, capsys):
    csv_path = tmp_path / "flight.csv"
    tr = trace(4.0)  # longer than the run and its floors: the source could go on sending
    with open(csv_path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        for t, (r, p, h) in zip(tr.t_s, np.degrees(tr.euler_rad)):
            fh.write(f"{t},{r},{p},{h}\n")
    base = ["run", "--source", f"csv:{csv_path}", "--no-estop-port", "--controller", "lqr",
            "--duration", "0.5", "--floor", "on", "--sched", "other"]
    args = _parser().parse_args([*base, "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    # The source's samples are those of the run's own time (100 Hz over its loop time,
    # parking included), none of the floor measured after it: the front half stops with the
    # run, and the empty loop runs alone.
    assert out["packets"]["received"] <= 100.0 * out["duration_s"] + 2
    fl = out["floor"]
    # As long as the run (0.5 s at 1 kHz), before and after it.
    assert fl["before"]["ticks"] == fl["after"]["ticks"] == 500
    n = fl["before"]["ticks"] + fl["after"]["ticks"]
    assert fl["missed_fraction"] == (fl["before"]["missed"] + fl["after"]["missed"]) / n
    assert fl["run_missed_fraction"] == out["missed_deadlines"] / out["ticks"]
    rt = out["realtime"]
    assert rt["sched"]["policy"] == "SCHED_OTHER" and rt["sched"]["why"] == "asked"
    assert rt["gc"].startswith("frozen")
    assert rt["affinity"]["used"] == (len(os.sched_getaffinity(0)) >= 2)
    assert {"floor", "realtime"} <= set(out["meaning"])
    # The text summary says both on a line of their own.
    args = _parser().parse_args(base)
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "real-time settings: gc frozen and disabled during the run" in text
    assert "SCHED_OTHER (asked)" in text
    assert "floor (empty busy-waiting loop):" in text and "this run" in text


def test_run_prints_the_operators_token_on_the_console(tmp_path, capsys):
    csv_path = tmp_path / "flight.csv"
    tr = trace(0.3)
    with open(csv_path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        for t, (r, p, h) in zip(tr.t_s, np.degrees(tr.euler_rad)):
            fh.write(f"{t},{r},{p},{h}\n")
    args = _parser().parse_args(["run", "--source", f"csv:{csv_path}", "--json",
                                 "--estop-port", "0", "--command-token", "op-9876",
                                 "--rate-hz", "250", "--controller", "lqr"])
    assert args.func(args) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)  # stdout stays pure JSON
    port = out["command_port"]["port"]
    assert f"command port 127.0.0.1:{port}" in cap.err
    assert "'RESET op-9876'" in cap.err and "'START op-9876'" in cap.err


def test_run_command_rejects_bad_specs():
    from spheresim.errors import InputError
    p = _parser()
    for argv, match in ((["run", "--source", "csv:x.csv", "--drive", "tcp://a:1"], "--drive"),
                        (["run", "--source", "jsbsim:loop", "--allow-remote"], "allow-remote"),
                        (["run", "--source", "nope://x"], "unknown scheme"),
                        (["run", "--source", "loop", "--rate-hz", "5"], "rate-hz"),
                        (["run", "--source", "loop", "--drive-jitter-ms", "-1"],
                         "--drive-jitter-ms -1"),
                        (["run", "--source", "loop", "--drive-jitter-ms", "30"],
                         r"--drive-timeout-ms 20: expected more than .* \(31 ms\)"),
                        (["run", "--source", "loop", "--command-token", "ab"],
                         "--command-token 'ab'"),
                        (["run", "--source", "loop", "--drive", "udp://192.0.2.7:6000"],
                         "--allow-remote"),
                        (["run", "--source", "loop", "--drive-bind", "127.0.0.1"],
                         "--drive-bind"),
                        (["run", "--source", "loop", "--sched", "fifo", "--spin-us", "1000"],
                         "--sched fifo with --spin-us 1000"),
                        (["run", "--source", "loop", "--max-model-residual", "150"],
                         r"--max-model-residual 150: expected a percentage of the rings' "
                         r"torque limits in \(0, 100\]"),
                        (["run", "--source", "loop", "--max-model-residual", "0"],
                         "--max-model-residual 0")):
        args = p.parse_args(argv)
        with pytest.raises(InputError, match=match):
            args.func(args)
    with pytest.raises(SystemExit):
        p.parse_args(["run", "--source", "x", "--estop-port", "1", "--no-estop-port"])


def test_run_refuses_an_offline_only_cueing_in_one_line_with_its_reason(capsys):
    from spheresim.cli import _parser as cli_parser

    with pytest.raises(SystemExit) as e:
        cli_parser().parse_args(["run", "--source", "csv:x.csv", "--cueing", "optimal"])
    assert e.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines  # (argparse's usage block above it is not printed)
    err = lines[0]
    assert "'optimal' is offline only" in err and "stall a live flight" in err
    assert "spheresim fly" in err and "expected one of perceptual" in err


def test_run_refuses_mpc_preview_from_a_live_simulator_in_one_line(capsys):
    # A live simulator does not send its future: refused before anything moves, one line,
    # exit 2 (a recording or a maneuver played back is flown: test_cueing_mpc_preview.py).
    from spheresim.cli import main

    code = main(["run", "--source", "fgnative://127.0.0.1:0", "--cueing", "mpc-preview",
                 "--duration", "1", "--no-estop-port", "--front-worker", "off"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'mpc-preview' cannot fly this source live" in err[0]
    assert "a live simulator (fgnative://, xplane://, dcs://) does not send" in err[0]


def test_run_parser_offers_every_controller_and_cueing_mode():
    # The choices of `run` (and `fly`) are the registries', and every registered controller
    # builds through make_controller.
    from spheresim.cli import _parser as cli_parser
    from spheresim.control.registry import CONTROLLER_REGISTRY
    from spheresim.cueing import CUEING_MODES, LIVE_CUEING_MODES, OFFLINE_ONLY

    p = cli_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    for command, modes in (("run", LIVE_CUEING_MODES), ("fly", CUEING_MODES)):
        acts = {a.dest: a for a in sub.choices[command]._actions}
        assert list(acts["controller"].choices) == list(CONTROLLER_REGISTRY), command
        assert list(acts["cueing"].choices) == list(modes), command
    assert set(LIVE_CUEING_MODES) | set(OFFLINE_ONLY) == set(CUEING_MODES)
    assert "perceptual" in LIVE_CUEING_MODES and "optimal" in OFFLINE_ONLY


def test_an_offline_only_cueing_is_refused_by_the_real_time_loop_with_its_reason(machine):
    from spheresim.errors import InputError

    with pytest.raises(InputError, match=r"cueing 'optimal' is offline only .*stall a live "
                                         r"flight.*expected one of perceptual"):
        RealTimeLoop(PacedTraceSource(trace()), machine, clock=FakeClock(1e-3),
                     cueing="optimal", keyboard=False)


def test_a_cueing_that_needs_the_flight_is_refused_by_a_source_that_cannot_know_it(machine):
    # Samples stamped with the loop's times, as a live simulator's arrive: the source has no
    # flight to give, so mpc-preview is refused; the same recording with its own times is not.
    from spheresim.errors import InputError

    with pytest.raises(InputError, match=r"cueing 'mpc-preview' cannot fly this source live: "
                                         r"it needs the flight's future"):
        RealTimeLoop(PacedTraceSource(trace(), rebase_time=True), machine,
                     clock=FakeClock(1e-3), cueing="mpc-preview", keyboard=False)
    assert PacedTraceSource(trace()).known_flight is not None
