"""DCS World through spheresim's export script (``sources/live/dcs_export.lua``) and the live
source that reads it (``sources/live/dcs.py``), and the check of rates against attitude.

References are independent of the code under test:
- the script runs for real: Debian's Lua 5.1 (the Lua of DCS's export environment) with the real
  LuaSocket, inside a stand-in of DCS's export functions (tests/dcs_harness.lua) that gives it a
  flight of JSBSim's F-16 turned into DCS's body axes by :data:`DCS_AXES`, a matrix written here
  from DCS's axis definitions (x forward, y up, z right), not from the source's code;
- hand-built datagrams follow the protocol text of the script's header;
- the rate check is judged on rotations integrated exactly (scipy) and on JSBSim's flights.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.errors import InputError
from spheresim.sources import collect, open_source
from spheresim.sources.live import (
    MAX_BODY_RATE_RAD_S,
    DCSSource,
    MemoryTransport,
    open_live_source,
)
from spheresim.sources.live.dcs import DCS_DEFAULT_PORT, export_script
from spheresim.sources.live.rate_check import RateCheck

G0 = 9.80665
HERE = Path(__file__).parent
HARNESS = HERE / "dcs_harness.lua"
SCRIPT = Path(__file__).parents[1] / "src" / "spheresim" / "sources" / "live" / "dcs_export.lua"
#: DCS's body axes (rows: x forward, y up, z right) in the design notes' body axes (x forward,
#: y right, z down). A right-handed set: its determinant is +1 (checked below).
DCS_AXES = np.array([[1.0, 0.0, 0.0],
                     [0.0, 0.0, -1.0],
                     [0.0, 1.0, 0.0]])


def test_dcs_axes_are_a_right_handed_set():
    assert np.linalg.det(DCS_AXES) == pytest.approx(1.0)
    assert np.allclose(DCS_AXES @ DCS_AXES.T, np.eye(3))


def to_dcs(euler, omega, force):
    """What DCS's functions return for an aircraft at Euler angles (roll, pitch, heading; rad)
    with body rates ``omega`` (rad/s) and specific force ``force`` (m/s^2), our body axes:
    (heading, pitch, bank), LoGetAngularVelocity (rad/s) and LoGetAccelerationUnits (g)."""
    roll, pitch, heading = euler
    return (heading, pitch, roll), DCS_AXES @ omega, DCS_AXES @ force / G0


def datagram(seq=1, t=1.0, heading=0.5, pitch=0.1, bank=0.2, w=(0.0, 0.0, 0.0),
             n=(0.0, 1.0, 0.0), alt="1000", tas="200", aoa="0.05") -> bytes:
    """A protocol-1 datagram, built from the script header's description."""
    def g(v):
        return v if isinstance(v, str) else f"{v:.9g}"
    fields = ["SPHERESIM_DCS", "1", str(seq), g(t), g(heading), g(pitch), g(bank),
              *map(g, w), *map(g, n), g(alt), g(tas), g(aoa)]
    return " ".join(fields).encode()


def source(**kw) -> tuple[DCSSource, MemoryTransport]:
    tr = MemoryTransport()
    return DCSSource(transport=tr, **kw), tr


# ---------------------------------------------------------------------------------------------
# the datagrams
# ---------------------------------------------------------------------------------------------
def test_a_datagram_becomes_the_sample_in_our_axes():
    rng = np.random.default_rng(1)
    euler = np.array([0.7, -0.3, 4.0])  # roll, pitch, heading
    omega, force = rng.normal(size=3), rng.normal(size=3) * 20
    (hdg, pit, bank), w, n = to_dcs(euler, omega, force)
    src, tr = source(check_rates=False)
    tr.inject(datagram(seq=7, t=12.5, heading=hdg, pitch=pit, bank=bank, w=w, n=n))
    s = src.poll(100.0)
    assert s is not None
    assert np.allclose(s.euler_rad, euler, atol=1e-8)
    R = Rotation.from_euler("ZYX", [euler[2], euler[1], euler[0]]).as_matrix()
    assert np.allclose(s.R_nb, R, atol=1e-8)
    assert np.allclose(s.omega_body_rad_s, omega, rtol=1e-8, atol=1e-8)
    assert np.allclose(s.specific_force_body_m_s2, force, rtol=1e-8, atol=1e-7)
    assert s.t_s == 100.0  # arrival time by default
    assert s.extras["packet_time_s"] == 12.5 and s.extras["sequence"] == 7
    assert s.extras["altitude_m"] == 1000 and s.extras["true_airspeed_m_s"] == 200
    assert s.extras["alpha_rad"] == pytest.approx(0.05)


def test_level_flight_feels_one_g_down():
    src, tr = source()
    tr.inject(datagram(heading=0, pitch=0, bank=0, n=(0, 1, 0)))
    s = src.poll(0.0)
    assert np.allclose(s.specific_force_body_m_s2, [0, 0, -G0])


def test_packet_time_stamps_with_timestamp_packet():
    src, tr = source(timestamp="packet")
    tr.inject(datagram(t=3.25))
    assert src.poll(50.0).t_s == 3.25


@pytest.mark.parametrize("data, reason", [
    (b"DATA\x00" + bytes(36), "bad_magic"),
    (b"SPHERESIM_DCS 2 1 1.0", "bad_magic"),  # another protocol version
    (b"SPHERESIM_DCS 1 ", "truncated"),
    (b"SPHERESIM_DCS 1 1 2.0 0.1 0.2", "truncated"),
    (datagram() + b" 7", "oversized"),
    (datagram() + b" " + b"9" * 600, "oversized"),
    (datagram(seq="x"), "unparsable"),  # type: ignore[arg-type]
    (datagram(bank="-1.#IND"), "unparsable"),  # Windows' NaN, had the script not caught it
    (datagram().replace(b"1000", "1000\u00e9".encode()), "unparsable"),
    (datagram(bank="nan"), "non_finite"),
    (datagram(t="inf"), "non_finite"),
    (datagram(w=("nan", 0, 0)), "non_finite"),
    (datagram(bank=7.0), "out_of_range"),
    (datagram(w=(25.0, 0, 0)), "out_of_range"),
    (datagram(n=(0, 31, 0)), "out_of_range"),
])
def test_a_bad_datagram_is_rejected_with_its_reason(data, reason):
    src, tr = source()
    tr.inject(data)
    assert src.poll(0.0) is None
    assert src.stats.rejected == {reason: 1}
    assert src.events[-1][1] == reason and src.events[-1][2]  # a detail for the operator
    tr.inject(datagram())  # and loses nothing: the next good one is taken
    assert src.poll(0.1) is not None


def test_missing_extras_are_left_out_not_rejected():
    src, tr = source()
    tr.inject(datagram(alt="nan", tas="nan", aoa="nan"))
    s = src.poll(0.0)
    assert s is not None
    assert not {"altitude_m", "true_airspeed_m_s", "alpha_rad"} & set(s.extras)


def test_order_and_duplicates():
    src, tr = source()
    for seq, t in [(1, 1.0), (2, 1.02), (2, 1.02), (3, 1.01), (6, 1.08)]:
        tr.inject(datagram(seq=seq, t=t))
        src.poll(t)
    assert src.stats.accepted == 3
    assert src.stats.rejected == {"duplicate": 1, "out_of_order": 1}


def test_what_waited_before_the_first_poll_is_dropped_and_the_first_sender_locked():
    """A backlog read at the loop's start: junk, then the simulator (first valid sender), then a
    flood of another sender's. None of it is flown; the simulator keeps the lock."""
    src, tr = source(allow_from=["127.0.0.1"])
    sim, other = ("127.0.0.1", 1111), ("127.0.0.1", 2222)
    tr.inject(datagram(t=0.5), ("127.0.0.2", 1111))  # not allowed: never locks
    tr.inject(b"junk", sim)
    tr.inject(datagram(seq=1, t=1.0), sim)
    for k in range(200):
        tr.inject(datagram(seq=k + 1, t=2.0 + k / 60, bank=2.5), other)
    assert src.discard_waiting(10.0) == 203
    assert src.locked_sender == sim
    assert src.stats.rejected == {"stale": 203} and src.stats.accepted == 0
    assert tr.pending == 0
    tr.inject(datagram(seq=9, t=9.0, bank=2.5), other)
    tr.inject(datagram(seq=2, t=1.02), sim)
    s = src.poll(10.1)
    assert s is not None and s.extras["sequence"] == 2
    assert src.stats.rejected == {"stale": 203, "sender_not_locked": 1}
    assert src.stats.received == src.stats.accepted + src.stats.rejected_total


def test_the_spec_forms():
    src = open_live_source("dcs://127.0.0.1:0")
    try:
        assert isinstance(src, DCSSource) and src.local_address[1] > 0
    finally:
        src.close()
    assert DCS_DEFAULT_PORT == 5610
    with pytest.raises(InputError, match="dcs:// takes no query options"):
        open_live_source("dcs://127.0.0.1:0?mode=data")
    with pytest.raises(InputError, match="allow_remote"):
        open_live_source("dcs://0.0.0.0:0")
    with pytest.raises(InputError, match="dcs://HOST:PORT"):
        open_live_source("dcx://127.0.0.1:0")


def test_the_module_prints_the_packaged_script():
    out = subprocess.run([sys.executable, "-m", "spheresim.sources.live.dcs"],
                         capture_output=True, text=True, check=True).stdout
    assert out == SCRIPT.read_text(encoding="utf-8") == export_script()
    assert "SPHERESIM_DCS 1" in out
    bad = subprocess.run([sys.executable, "-m", "spheresim.sources.live.dcs", "--what"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "usage" in bad.stderr and "Traceback" not in bad.stderr


# ---------------------------------------------------------------------------------------------
# the rate check
# ---------------------------------------------------------------------------------------------
def exact(R0, omega, dt, n):
    """n attitudes of a body turning at the constant body rate ``omega`` from ``R0``."""
    step = Rotation.from_rotvec(np.asarray(omega) * dt).as_matrix()
    out, R = [], np.asarray(R0)
    for _ in range(n):
        out.append(R)
        R = R @ step
    return out


def sources_check() -> RateCheck:
    """The rate check as the live sources keep it (their range limit is the jump limit)."""
    return RateCheck(max_rate_rad_s=MAX_BODY_RATE_RAD_S)


rates = st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
           lambda q: np.linalg.norm(q) > 0.1),
       omega=rates, dt=st.floats(1 / 150, 1 / 20))
def test_property_consistent_rates_never_mismatch(q, omega, dt):
    R0 = Rotation.from_quat(q).as_matrix()
    check = sources_check()
    for k, R in enumerate(exact(R0, omega, dt, 40)):
        assert not check.update(k * dt, R, omega)
    assert check.disagreements == 0


@settings(max_examples=60, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
           lambda q: np.linalg.norm(q) > 0.1),
       omega=rates.filter(lambda w: np.linalg.norm(w) >= 0.2), axis=st.integers(0, 2),
       dt=st.floats(1 / 150, 1 / 20))
def test_property_an_axis_of_the_wrong_sign_is_caught(q, omega, axis, dt):
    """A sign wrong on an axis that carries at least 30 % of the rate: a mismatch after
    ``mismatch_after`` informative pairs, not before."""
    omega = omega.copy()
    if abs(omega[axis]) < 0.3 * np.linalg.norm(omega):
        omega[axis] = 0.3 * np.linalg.norm(omega) * (1 if omega[axis] >= 0 else -1) * 1.01
    sent = omega.copy()
    sent[axis] = -sent[axis]
    check = sources_check()
    R0 = Rotation.from_quat(q).as_matrix()
    states = [check.update(k * dt, R, sent) for k, R in enumerate(exact(R0, omega, dt, 20))]
    assert states.index(True) == check.mismatch_after  # pairs start at the second sample


def test_a_jump_is_no_rotation():
    """A roll flown right, with a packet upside down (another stream, a forger, a simulator
    repositioning) after each genuine one: those pairs turn faster than any aircraft (20 rad/s)
    and tell nothing about the rates; only the genuine pairs' rates are checked (here: none
    consecutive, so none at all)."""
    omega, dt = np.array([1.0, 0.0, 0.0]), 1 / 60
    flipped = Rotation.from_euler("x", 179, degrees=True).as_matrix()
    check = sources_check()
    t = 0.0
    for R in exact(np.eye(3), omega, dt, 60):
        assert not check.update(t, R, omega)
        assert not check.update(t + 1e-3, flipped, np.zeros(3))
        t += dt
    assert check.pairs == 0


def test_a_coarse_clock_is_no_evidence():
    """X-Plane's time is a float32: 167 h into a session its steps are 62.5 ms, three times a
    50 Hz stream's interval, and the intervals measured from it are 0 or 3 times too long.
    Without its resolution the check took a consistent stream for a mismatch; with it, such a
    clock tells nothing (a pair counts only when the clock's step is at most 10 % of its
    interval)."""
    omega, dt = np.array([1.0, 0.3, 0.0]), 0.02
    Rs = exact(np.eye(3), omega, dt, 60)
    times = [float(np.float32(6e5 + k * dt)) for k in range(60)]
    blind = sources_check()
    assert any(blind.update(t, R, omega) for t, R in zip(times, Rs))
    check = sources_check()
    for t, R in zip(times, Rs):
        assert not check.update(t, R, omega, t_resolution_s=float(np.spacing(np.float32(t))))
    assert check.pairs == 0


def test_rates_in_the_wrong_unit_or_axes_are_caught():
    R0, omega, dt = np.eye(3), np.array([0.8, 0.3, -0.1]), 1 / 60
    for sent in (np.degrees(omega), omega[[1, 0, 2]], np.radians(omega) * 0):
        check = sources_check()
        assert any(check.update(k * dt, R, sent) for k, R in enumerate(exact(R0, omega, dt, 20)))


def test_jsbsims_flights_pass_the_rate_check():
    """The F-16's own attitude and rates over every library maneuver, at 60 and 30 Hz (every
    other sample)."""
    names = ["aileron-roll", "barrel-roll", "coordinated-turn", "immelmann", "knife-edge",
             "level-turbulence", "loop", "split-s"]
    for name in names:
        tr = collect(open_source(f"jsbsim:{name}", output_rate_hz=60))
        for every in (1, 2):
            check = sources_check()
            for t, R, w in zip(tr.t_s[::every], tr.R_nb[::every],
                               tr.omega_body_rad_s[::every]):
                assert not check.update(t, R, w), (name, every, check.describe())
            assert check.pairs > 50, name


def flight_datagrams(trace, *, flip_roll_rate=False, t0=100.0):
    """The datagrams the script would send for a flight (a FlightTrace)."""
    out = []
    for k, (t, eul, w, f) in enumerate(zip(trace.t_s, trace.euler_rad, trace.omega_body_rad_s,
                                            trace.specific_force_body_m_s2)):
        (hdg, pit, bank), wd, nd = to_dcs(eul, w, f)
        if flip_roll_rate:
            wd = wd * np.array([-1.0, 1.0, 1.0])
        out.append((t0 + t, datagram(seq=k + 1, t=t0 + t, heading=hdg, pitch=pit, bank=bank,
                                     w=wd, n=nd)))
    return out


def test_a_rate_mismatch_is_rejected_until_reset():
    tr_ = collect(open_source("jsbsim:aileron-roll", output_rate_hz=60))
    src, tr = source(event_log_size=4096)
    verdicts = []
    for t, data in flight_datagrams(tr_, flip_roll_rate=True):
        tr.inject(data)
        verdicts.append(src.poll(t) is not None)
    first_bad = verdicts.index(False)
    assert first_bad > 60  # the level start tells nothing: taken
    assert not any(verdicts[first_bad:])  # latched through the level end
    assert src.stats.rejected["rate_mismatch"] == len(verdicts) - first_bad
    assert any(e[1] == "rate_mismatch_start" for e in src.events)
    src.reset_sender_lock()  # the operator's RESET: the same roll, the right way round
    for t, data in flight_datagrams(tr_, t0=500.0):
        tr.inject(data)
        assert src.poll(t + 400.0) is not None


# ---------------------------------------------------------------------------------------------
# the real script in a real Lua 5.1 with the real LuaSocket
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lua():
    path = shutil.which("lua5.1")
    ok = path is not None and subprocess.run(
        [path, "-e", "require('socket')"], capture_output=True).returncode == 0
    if not ok:
        if os.environ.get("CI"):
            pytest.fail("lua5.1 with LuaSocket is missing: .ci/run installs lua5.1 and lua-socket")
        pytest.skip("needs lua5.1 and lua-socket (apt-get install lua5.1 lua-socket)")
    return path


def frames_file(path, rows):
    """The harness's frames: (t, heading, pitch, bank, w[3], n[3], alt, tas, aoa, flags)."""
    def g(v):
        return "nil" if v is None else f"{v:.12g}"
    with open(path, "w") as f:
        for r in rows:
            *nums, flags = r
            f.write(" ".join(g(v) for v in nums) + (" " + flags if flags else "") + "\n")


def fly_script(lua, tmp_path, rows, *, pace=1.0, src_kw=None):
    """Run the script in the harness over ``rows``, sending to a DCSSource polled until the
    harness ends; (all accepted samples, the source, the other tool's call counts, stderr)."""
    src = open_live_source("dcs://127.0.0.1:0", **(src_kw or {}))
    frames, counts = tmp_path / "frames.txt", tmp_path / "counts.txt"
    frames_file(frames, rows)
    env = {**os.environ, "SPHERESIM_DCS_PORT": str(src.local_address[1])}
    proc = subprocess.Popen([lua, str(HARNESS), str(SCRIPT), str(frames), str(counts),
                             str(pace)], env=env, stderr=subprocess.PIPE, text=True)
    got = []
    try:
        while proc.poll() is None:
            got += src.poll_all(time.monotonic())
            time.sleep(0.002)
        time.sleep(0.05)
        got += src.poll_all(time.monotonic())
    finally:
        src.close()
        _, stderr = proc.communicate(timeout=60)  # also closes the pipe
    assert proc.returncode == 0, stderr
    calls = dict(line.split() for line in counts.read_text().splitlines())
    return got, src, {k: int(v) for k, v in calls.items()}, stderr


def jsbsim_rows(name, t_from, t_to, *, flip_roll_rate=False):
    tr = collect(open_source(f"jsbsim:{name}", output_rate_hz=60))
    keep = (tr.t_s >= t_from) & (tr.t_s <= t_to)
    rows = []
    for t, eul, w, f in zip(tr.t_s[keep], tr.euler_rad[keep], tr.omega_body_rad_s[keep],
                            tr.specific_force_body_m_s2[keep]):
        (hdg, pit, bank), wd, nd = to_dcs(eul, w, f)
        if flip_roll_rate:
            wd = wd * np.array([-1.0, 1.0, 1.0])
        rows.append((t, hdg, pit, bank, *wd, *nd, 3000.0, 250.0, 0.04, ""))
    return tr, keep, rows


def test_a_jsbsim_flight_through_the_real_script(lua, tmp_path):
    """The aileron roll's 360 degrees (4.1-9.9 s, up to 2.3 rad/s), at half the real pace: every
    frame arrives, as JSBSim flew it, and passes the rate check; the other tool's export
    functions are still called once per call."""
    tr, keep, rows = jsbsim_rows("aileron-roll", 3.5, 10.0)
    got, src, calls, _ = fly_script(lua, tmp_path, rows, pace=0.5)
    assert src.stats.rejected == {} and len(got) == len(rows)
    assert [s.extras["sequence"] for s in got] == list(range(1, len(rows) + 1))
    assert src.stats.lost == 0
    t = np.array([s.extras["packet_time_s"] for s in got])
    assert np.allclose(t, tr.t_s[keep], atol=1e-9)
    assert np.allclose([s.R_nb for s in got], tr.R_nb[keep], atol=1e-7)
    assert np.allclose([s.omega_body_rad_s for s in got], tr.omega_body_rad_s[keep], atol=1e-7)
    assert np.allclose([s.specific_force_body_m_s2 for s in got],
                       tr.specific_force_body_m_s2[keep], atol=1e-6)
    assert src.rate_check.pairs > 100 and src.rate_check.disagreements == 0
    # the script's number format keeps the check's margin: the sent rates and the attitude's
    # change agree within 3 % (the check rejects at 50 %)
    worst = 0.0
    for a, b in zip(got, got[1:]):
        dt = b.extras["packet_time_s"] - a.extras["packet_time_s"]
        att = Rotation.from_matrix(a.R_nb.T @ b.R_nb).as_rotvec() / dt
        sent = 0.5 * (a.omega_body_rad_s + b.omega_body_rad_s)
        scale = max(np.linalg.norm(att), np.linalg.norm(sent))
        if scale >= 0.1:
            worst = max(worst, np.linalg.norm(sent - att) / scale)
    assert 0.0 < worst < 0.03
    assert calls == {"start": 1, "before": len(rows), "after": len(rows), "stop": 1,
                     "frames": len(rows)}


def test_the_real_script_with_a_wrong_roll_rate_sign_is_stopped(lua, tmp_path):
    """The same roll with LoGetAngularVelocity's x taken the wrong way round: nothing of it is
    used from a fifth of a second into the roll (its rate above 0.1 rad/s) on."""
    tr, keep, rows = jsbsim_rows("aileron-roll", 3.0, 7.0, flip_roll_rate=True)
    got, src, _, _ = fly_script(lua, tmp_path, rows, pace=0.5)
    roll_from = tr.t_s[np.argmax(np.abs(tr.omega_body_rad_s[:, 0]) >= 0.1)]
    assert src.stats.rejected.get("rate_mismatch", 0) > 100
    assert max(s.extras["packet_time_s"] for s in got) < roll_from + 0.2


def test_the_script_sends_only_what_it_should_and_never_breaks_the_other_tools(lua, tmp_path):
    """What DCS can do to the script: no aircraft, export forbidden, a LoGet* function that
    raises, a pause (model time stands still), 300 frames a second. Only frames whose model
    time advanced by 8 ms or more are sent; a raising function gives a datagram without rates
    (rejected), said once on the log; the other tool's functions are called at every frame."""
    base = (0.3, 0.05, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1000.0, 150.0, None)
    rows, t = [], 0.0
    plan = ([("", 1 / 60)] * 10 + [("noself", 1 / 60)] * 5 + [("noexport", 1 / 60)] * 5
            + [("raise", 1 / 60)] * 3 + [("", 0.0)] * 20 + [("", 1 / 300)] * 60
            + [("", 1 / 60)] * 5)
    for flags, dt in plan:
        t += dt
        rows.append((t, *base, flags))
    got, src, calls, stderr = fly_script(lua, tmp_path, rows, pace=1.0)
    sent_t = [s.extras["packet_time_s"] for s in got]
    # the frames a DCS user would want sent, worked out from the plan here
    expected, last = [], None
    for (flags, _), row in zip(plan, rows):
        if flags in ("noself", "noexport"):
            continue
        if last is not None and row[0] - last < 0.008:
            continue
        last = row[0]
        if flags != "raise":
            expected.append(row[0])
    assert np.allclose(sent_t, expected, atol=1e-9)
    assert src.stats.rejected == {"non_finite": 3}
    # the raising frames were sent (their sequence numbers are the accepted ones' gaps)
    seqs = [int(s.extras["sequence"]) for s in got]
    assert seqs[-1] == len(seqs) + 3
    assert stderr.count("spheresim export") == 1 and "no data" in stderr
    assert calls["after"] == calls["before"] == calls["frames"] == len(rows)
    assert calls["start"] == calls["stop"] == 1


def test_the_script_without_a_listener_does_not_fail(lua, tmp_path):
    """Nobody listening (spheresim not started): the sends are refused, DCS goes on."""
    frames, counts = tmp_path / "frames.txt", tmp_path / "counts.txt"
    frames_file(frames, [(k / 60, 0.3, 0.0, 0.0, 0, 0, 0, 0, 1, 0, 100, 100, 0, "")
                         for k in range(30)])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # a port nobody listens on once closed
    env = {**os.environ, "SPHERESIM_DCS_PORT": str(port)}
    proc = subprocess.run([lua, str(HARNESS), str(SCRIPT), str(frames), str(counts), "0"],
                          env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "after 30" in counts.read_text()
    assert proc.stderr == ""


# ---------------------------------------------------------------------------------------------
# through the real-time loop (fake clock)
# ---------------------------------------------------------------------------------------------
class DCSStream:
    """DCS sending the aircraft's motion at 60 Hz into a DCSSource polled by the loop: the
    aileron roll from 2 s before the roll starts (at 2 s of loop time)."""

    def __init__(self, *, flip_roll_rate):
        tr = collect(open_source("jsbsim:aileron-roll", output_rate_hz=60))
        self.datagrams = [d for d in flight_datagrams(tr, flip_roll_rate=flip_roll_rate,
                                                      t0=-2.08) if d[0] >= 0.0]
        self.transport = MemoryTransport()
        self.src = DCSSource(transport=self.transport)
        self.k = 0
        self.name = "dcs (test)"

    stats = property(lambda self: self.src.stats)
    events = property(lambda self: self.src.events)

    def poll_all(self, now):
        while self.k < len(self.datagrams) and self.datagrams[self.k][0] <= now:
            self.transport.inject(self.datagrams[self.k][1], ("127.0.0.1", 50000))
            self.k += 1
        return self.src.poll_all(now)

    def reset_sender_lock(self):
        self.src.reset_sender_lock()

    def discard_waiting(self, now):
        return self.src.discard_waiting(now)

    def close(self):
        self.src.close()


@pytest.mark.parametrize("flip, backlog", [(False, 0), (True, 0), (False, 300)],
                         ids=["right", "roll_rate_reversed", "sending_before_the_run"])
def test_the_loop_flies_dcs_and_parks_on_a_rate_mismatch(machine, tmp_path, flip, backlog):
    """The roll flown; not flown with the roll rate reversed; flown when DCS sent before the
    run started (300 datagrams waiting in the socket: read at once, they were a flood that
    parked the machine)."""
    import json

    from test_runtime_io import FAST

    from spheresim.runtime import RealTimeLoop
    from spheresim.runtime.clock import FakeClock

    stream = DCSStream(flip_roll_rate=flip)
    for k in range(backlog):  # the minute before: level flight at 60 Hz
        stream.transport.inject(datagram(seq=k + 1, t=-60.0 + k / 60), ("127.0.0.1", 50000))
    log = tmp_path / "dcs.csv"
    loop = RealTimeLoop(stream, machine, clock=FakeClock(1e-3), controller="lqr",
                        supervisor_config=FAST, keyboard=False, record=True, log_path=log)
    rep = loop.run(6.0)
    assert rep.final_state == "parked"
    assert ["ready", "engaged"] in [x[1:3] for x in rep.transitions]
    roll = np.abs(loop.history()["source_roll_deg"].astype(float))
    events = [json.loads(x) for x in log.with_suffix(".events.jsonl").read_text().splitlines()]
    started = [e for e in events if e.get("reason") == "rate_mismatch_start"]
    assert rep.packets["rejected"].get("stale", 0) == backlog
    assert rep.packets["lost"] == 0  # every number came (the backlog's are not the stream's)
    if not flip:
        assert "rate_mismatch" not in rep.packets["rejected"] and not started
        assert np.nanmax(roll) > 170  # the roll flown, half way round and more
    else:
        assert rep.packets["rejected"]["rate_mismatch"] > 100 and len(started) == 1
        assert np.nanmax(roll) < 20  # the cockpit was never rolled with the wrong cue


@pytest.mark.slow  # real time across two processes (~25 s each)
@pytest.mark.parametrize("flip", [False, True], ids=["right", "roll_rate_reversed"])
def test_spheresim_run_flies_the_real_script(lua, tmp_path, flip):
    """The whole path of a DCS user, DCS aside: `spheresim run --source dcs://` in one process,
    the export script in Lua 5.1 in another, sending JSBSim's aileron roll in real time. With
    the roll rate reversed the roll is not flown, and the summary tells the operator why."""
    import csv
    import json

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    run = subprocess.Popen([sys.executable, "-m", "spheresim.cli", "run", "--source",
                            f"dcs://127.0.0.1:{port}", "--duration", "14", "--no-estop-port",
                            "--floor", "off", "--log", str(tmp_path / "run.csv")]
                           + ([] if flip else ["--json"]),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           cwd=tmp_path)
    try:
        time.sleep(2.0)  # DCS starts sending during the loop's start-up (stale, dropped)
        _, _, rows = jsbsim_rows("aileron-roll", 0.0, 15.0, flip_roll_rate=flip)
        frames, counts = tmp_path / "frames.txt", tmp_path / "counts.txt"
        frames_file(frames, rows)
        env = {**os.environ, "SPHERESIM_DCS_PORT": str(port)}
        lua_run = subprocess.run([lua, str(HARNESS), str(SCRIPT), str(frames), str(counts), "1"],
                                 env=env, capture_output=True, text=True, timeout=120)
        assert lua_run.returncode == 0, lua_run.stderr
        out, err = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.communicate()
    assert run.returncode == 0, err  # parked
    with open(tmp_path / "run.csv") as f:
        roll = [abs(float(r["source_roll_deg"])) for r in csv.DictReader(f)
                if r["source_roll_deg"] not in ("", "nan")]
    if flip:
        assert "final state parked" in out and "rate_mismatch" in out
        assert "note: " in out and "until RESET" in out
        assert max(roll) < 20
    else:
        rep = json.loads(out)
        assert rep["final_state"] == "parked", rep
        pk = rep["packets"]
        assert pk["accepted"] > 500 and "rate_mismatch" not in pk["rejected"], pk
        assert max(roll) > 170


def test_the_run_summary_tells_the_operator_of_a_rate_mismatch():
    from spheresim.runtime.cli_run import source_note

    assert source_note({"received": 10, "accepted": 10, "rejected": {}}) is None
    assert source_note({"rejected": {"stale": 3, "gate:unconfirmed": 2}}) is None
    line = source_note({"rejected": {"rate_mismatch": 233}})
    assert line.startswith("note: 233 packets") and "RESET" in line and "docs/dcs.md" in line


# ---------------------------------------------------------------------------------------------
# datagrams lost on the way
# ---------------------------------------------------------------------------------------------
def test_numbers_that_never_came_are_counted_lost():
    # The script numbers its datagrams 1, 2, 3, ... (its header): a number past the next is a
    # gap; datagrams that came but were not flown (superseded, duplicates, another sender's)
    # are not lost; one that comes late fills its gap; a 1 is a new count (a new mission).
    src, tr = source()
    sim, other = ("127.0.0.1", 1111), ("127.0.0.1", 2222)

    def send(seqs, now, sender=sim):
        for s in seqs:
            tr.inject(datagram(seq=s, t=s / 100.0), sender)
        src.poll(now)

    send([1, 2, 3], 1.0)
    assert src.stats.lost == 0
    send([4, 7], 1.1)           # 5 and 6 never came
    assert src.stats.lost == 2
    send(list(range(8, 30)), 1.2)  # a burst: most superseded in the poll, none lost
    assert src.stats.rejected.get("superseded", 0) > 10 and src.stats.lost == 2
    send([5], 1.3)               # late: out of order for the source, but it came
    assert src.stats.lost == 1 and src.stats.rejected.get("out_of_order") == 1
    send([40], 1.4, sender=other)  # another sender's numbers are not the lock's
    assert src.stats.lost == 1
    send([1, 2, 4], 1.5)          # the count starts again: 3 is lost
    assert src.stats.lost == 2
    assert src.stats.received == src.stats.accepted + src.stats.rejected_total


def test_sources_without_numbers_report_no_count():
    from spheresim.sources.live import FGNativeSource, XPlaneSource

    assert FGNativeSource(transport=MemoryTransport()).stats.lost is None
    assert XPlaneSource(transport=MemoryTransport()).stats.lost is None
    assert source()[0].stats.lost == 0
