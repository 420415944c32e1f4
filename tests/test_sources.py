"""Tests of spheresim.sources: flight samples/traces, the JSBSim source and its maneuver library,
and the CSV replay source.

Reference values come from physics or from independent implementations (scipy's Rotation for
rotations and Euler angles), never from the code under test. The JSBSim flights are run once
per module (about 0.5 s each).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spheresim.errors import InputError, SourceError
from spheresim.sources import (
    SCHEMES,
    CSVSource,
    FlightSample,
    FlightSource,
    FlightTrace,
    JSBSimSource,
    body_rates_from_orientation,
    collect,
    list_aircraft,
    list_maneuvers,
    maneuver_description,
    open_source,
)
from spheresim.sources import base as sbase

G0 = 9.80665
DEG = math.pi / 180.0


# ---------------------------------------------------------------------------------------------
# helpers (independent of the code under test)
# ---------------------------------------------------------------------------------------------
def scipy_R(roll, pitch, heading):
    """Body-to-NED matrix Rz(heading) Ry(pitch) Rx(roll) via scipy (intrinsic Z-Y-X)."""
    return Rotation.from_euler("ZYX", np.stack([heading, pitch, roll], axis=-1)).as_matrix()


def scipy_euler(R):
    """(roll, pitch, heading) of body-to-NED matrices via scipy."""
    zyx = Rotation.from_matrix(R).as_euler("ZYX")
    return zyx[..., ::-1]


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> Path:
    names = list(columns)
    n = len(next(iter(columns.values())))
    lines = [",".join(names)]
    for i in range(n):
        lines.append(",".join(repr(float(columns[k][i])) for k in names))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def level_trace(n: int = 5, dt: float = 0.1) -> FlightTrace:
    t = np.arange(n) * dt
    eul = np.zeros((n, 3))
    return FlightTrace(
        t_s=t,
        R_nb=np.repeat(np.eye(3)[None], n, axis=0),
        euler_rad=eul,
        omega_body_rad_s=np.zeros((n, 3)),
        specific_force_body_m_s2=np.tile([0.0, 0.0, -G0], (n, 1)),
        extras={"altitude_m": np.full(n, 1000.0)},
        name="level",
    )


@functools.cache
def flight(name: str, **kw) -> FlightTrace:
    """Fly a JSBSim maneuver once per test session."""
    return collect(JSBSimSource(name, **kw))


def unwrapped_roll_from_p(tr: FlightTrace) -> np.ndarray:
    """Cumulative roll angle (rad) obtained by integrating p (trapezoid rule)."""
    p = tr.omega_body_rad_s[:, 0]
    return np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(tr.t_s))])


def wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


CALM_LEVEL_TOML = """
description = "calm straight and level (test)"
duration_s = 5.0
[initial]
altitude_m = 4500.0
airspeed_m_s = 230.0
heading_deg = 45.0
[[phase]]
t_end = 5.0
mode = "level"
"""


# ---------------------------------------------------------------------------------------------
# rotation helpers (private, checked against scipy)
# ---------------------------------------------------------------------------------------------
angles = st.tuples(
    st.floats(-math.pi, math.pi),
    st.floats(-math.pi / 2, math.pi / 2),
    st.floats(-3 * math.pi, 3 * math.pi),
)


@settings(max_examples=200, deadline=None)
@given(angles)
def test_euler_to_R_matches_scipy(a):
    roll, pitch, heading = a
    np.testing.assert_allclose(
        sbase.euler321_to_R(roll, pitch, heading), scipy_R(roll, pitch, heading), atol=1e-12
    )


@settings(max_examples=200, deadline=None)
@given(angles)
def test_R_to_euler_round_trip(a):
    R = scipy_R(*a)
    e = sbase.R_to_euler321(R)
    assert (
        -math.pi <= e[0] <= math.pi
        and -math.pi / 2 <= e[1] <= math.pi / 2
        and 0 <= e[2] < 2 * math.pi
    )
    np.testing.assert_allclose(sbase.euler321_to_R(*e), R, atol=1e-9)


def test_R_to_euler_at_gimbal_lock():
    for pitch in (math.pi / 2, -math.pi / 2):
        R = scipy_R(0.3, pitch, 1.1)
        e = sbase.R_to_euler321(R)
        assert e[0] == 0.0
        np.testing.assert_allclose(sbase.euler321_to_R(*e), R, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# FlightSample / FlightTrace
# ---------------------------------------------------------------------------------------------
def test_trace_sample_round_trip_and_protocol():
    tr = level_trace()
    assert len(tr) == 5 and tr.duration_s == pytest.approx(0.4)
    s = tr.sample(-1)
    assert isinstance(s, FlightSample)
    assert s.t_s == pytest.approx(0.4) and s.extras == {"altitude_m": 1000.0}
    again = FlightTrace.from_samples(list(tr), name="again")
    np.testing.assert_array_equal(again.R_nb, tr.R_nb)
    np.testing.assert_array_equal(again.specific_force_body_m_s2, tr.specific_force_body_m_s2)
    assert isinstance(tr, FlightSource)  # a trace is itself a source
    assert collect(tr).name == "level"
    with pytest.raises(ValueError):
        tr.t_s[0] = 1.0  # read-only
    with pytest.raises(IndexError):
        tr.sample(5)


def test_trace_validation_messages():
    tr = level_trace()
    kw = {
        "t_s": tr.t_s,
        "R_nb": tr.R_nb,
        "euler_rad": tr.euler_rad,
        "omega_body_rad_s": tr.omega_body_rad_s,
        "specific_force_body_m_s2": tr.specific_force_body_m_s2,
    }
    with pytest.raises(
        InputError, match=r"omega_body_rad_s: expected shape \(5, 3\), got shape \(4, 3\)"
    ):
        FlightTrace(**{**kw, "omega_body_rad_s": np.zeros((4, 3))})
    with pytest.raises(
        InputError, match=r"t_s: expected strictly increasing times, got t_s\[3\] = 0.2"
    ):
        FlightTrace(**{**kw, "t_s": np.array([0.0, 0.1, 0.2, 0.2, 0.3])})
    bad = np.array(tr.euler_rad)
    bad[2, 1] = np.nan
    with pytest.raises(
        InputError, match=r"euler_rad: expected finite values, got nan at index \(2, 1\)"
    ):
        FlightTrace(**{**kw, "euler_rad": bad})
    R = np.array(tr.R_nb)
    R[1] *= 2.0
    with pytest.raises(InputError, match=r"R_nb: expected proper rotation matrices .* at sample 1"):
        FlightTrace(**{**kw, "R_nb": R})
    eul = np.array(tr.euler_rad)
    eul[3, 0] = 0.5
    with pytest.raises(
        InputError, match=r"euler_rad at sample 3: .*28.6479.* does not describe R_nb"
    ):
        FlightTrace(**{**kw, "euler_rad": eul})
    with pytest.raises(InputError, match=r"extras\['h'\]: expected shape \(5,\)"):
        FlightTrace(**kw, extras={"h": np.zeros(3)})
    with pytest.raises(InputError, match="at least one sample"):
        FlightTrace(
            t_s=[],
            R_nb=np.zeros((0, 3, 3)),
            euler_rad=np.zeros((0, 3)),
            omega_body_rad_s=np.zeros((0, 3)),
        )
    with pytest.raises(InputError, match="expected at least one FlightSample"):
        FlightTrace.from_samples([])
    with pytest.raises(InputError, match=r"t_s: expected a finite time"):
        FlightSample(
            t_s=math.inf, R_nb=np.eye(3), euler_rad=np.zeros(3), omega_body_rad_s=np.zeros(3)
        )
    s0, s1 = tr.sample(0), tr.sample(1)
    s1_nosf = FlightSample(s1.t_s, s1.R_nb, s1.euler_rad, s1.omega_body_rad_s, None, s1.extras)
    with pytest.raises(InputError, match=r"samples\[1\].specific_force_body_m_s2"):
        FlightTrace.from_samples([s0, s1_nosf])


def test_collect_with_progress_bar(capsys):
    tr = collect(level_trace(), progress=True)
    assert len(tr) == 5


# ---------------------------------------------------------------------------------------------
# JSBSim source
# ---------------------------------------------------------------------------------------------
def test_library_lists_the_maneuvers():
    names = list_maneuvers()
    for required in (
        "aileron-roll",
        "barrel-roll",
        "loop",
        "immelmann",
        "split-s",
        "coordinated-turn",
        "knife-edge",
        "level-turbulence",
    ):
        assert required in names
        assert len(maneuver_description(required)) > 20
    assert names == sorted(names)
    assert "f16" in list_aircraft()


def test_aileron_roll_turns_a_full_360():
    tr = flight("aileron-roll")
    roll_p = unwrapped_roll_from_p(tr)
    assert roll_p.max() > 355 * DEG  # a full turn in roll (integrated p)...
    roll_euler = np.unwrap(tr.euler_rad[:, 0])  # ... and from the attitude (pitch stays small)
    assert np.abs(tr.euler_rad[:, 1]).max() < 20 * DEG
    assert roll_euler.max() - roll_euler.min() > 350 * DEG
    assert abs(roll_euler[-1] - 2 * math.pi) < 10 * DEG  # ends upright, one turn on
    assert 12.0 <= tr.duration_s <= 25.0
    # the aircraft passed through inverted: body z pointing up
    assert tr.R_nb[:, 2, 2].min() < -0.95
    # and kept roughly its heading
    assert abs(wrap_deg(np.degrees(tr.euler_rad[-1, 2] - tr.euler_rad[0, 2]))) < 20


def test_loop_goes_over_the_top_and_back():
    tr = flight("loop")
    pitch = tr.euler_rad[:, 1]
    assert pitch.max() > 80 * DEG
    # the nose passes the vertical: the body x axis points straight up at some point
    assert (-tr.R_nb[:, 2, 0]).max() > math.sin(85 * DEG)
    # inverted at the top: body z up, high above the entry altitude
    i_top = int(np.argmax(tr.extras["altitude_m"]))
    assert tr.R_nb[i_top, 2, 2] < -0.9
    assert tr.extras["altitude_m"][i_top] - tr.extras["altitude_m"][0] > 1000
    # pitch rotation integrates to a full turn
    q_turn = np.trapezoid(tr.omega_body_rad_s[:, 1], tr.t_s)
    assert abs(q_turn - 2 * math.pi) < 30 * DEG
    # back to level, heading within 20 deg of the start
    assert abs(tr.euler_rad[-1, 1]) < 10 * DEG and abs(tr.euler_rad[-1, 0]) < 10 * DEG
    assert abs(wrap_deg(np.degrees(tr.euler_rad[-1, 2] - tr.euler_rad[0, 2]))) < 20
    assert 15.0 <= tr.duration_s <= 26.0


def test_coordinated_turn_holds_60_deg_bank_level_at_about_2g():
    tr = flight("coordinated-turn")
    held = (tr.t_s > 5.0) & (tr.t_s < 17.5)
    bank = np.degrees(tr.euler_rad[held, 0])
    assert np.all(np.abs(bank - 60.0) < 5.0)
    h = tr.extras["altitude_m"][held]
    assert h.max() - h.min() < 50.0  # level
    sf = tr.specific_force_body_m_s2[held]
    # level flight: the non-gravitational force carries the weight (earth-vertical part = -g)
    sf_ned = np.einsum("nij,nj->ni", tr.R_nb[held], sf)
    assert abs(sf_ned[:, 2].mean() + G0) < 0.5
    # load factor ~ 1 / cos(60 deg) = 2 g; JSBSim's F-16 turns with ~1.4 deg of sideslip (its
    # yaw damper has no washout), so the side force carries part of the weight and the lift
    # needs less: accept 2 g within 20 %
    n_total = np.linalg.norm(sf, axis=1) / G0
    assert 1.6 < n_total.mean() < 2.4
    assert np.all((n_total > 1.5) & (n_total < 2.5))
    # the heading keeps turning right
    psi = np.unwrap(tr.euler_rad[held, 2])
    assert psi[-1] - psi[0] > 25 * DEG and np.all(np.diff(psi) > 0)


def test_level_flight_specific_force_is_minus_g(tmp_path):
    path = tmp_path / "calm-level.toml"
    path.write_text(CALM_LEVEL_TOML, encoding="utf-8")
    tr = collect(JSBSimSource(path))  # a maneuver given as a file path
    assert tr.name == "jsbsim:calm-level" and len(tr) == 501
    err = tr.specific_force_body_m_s2 - np.array([0.0, 0.0, -G0])
    assert np.abs(err).max() < 1.0
    assert np.abs(tr.omega_body_rad_s).max() < 0.01
    assert abs(np.degrees(tr.euler_rad[:, 2]).mean() - 45.0) < 1.0


@pytest.mark.parametrize("name", ["aileron-roll", "loop", "knife-edge"])
def test_body_rates_agree_with_differentiated_orientation(name):
    tr = flight(name)
    derived = body_rates_from_orientation(tr.t_s, tr.R_nb)
    err = np.abs(derived - tr.omega_body_rad_s)
    assert np.abs(tr.omega_body_rad_s).max() > 0.15  # the maneuver really rotates
    assert err.max() < 0.5 * DEG
    assert np.sqrt((err**2).mean()) < 0.05 * DEG


@pytest.mark.parametrize("name", ["aileron-roll", "loop", "split-s"])
def test_specific_force_is_acceleration_minus_gravity(name):
    """Newton: R_nb f = dv/dt - g_ned, with v the NED velocity JSBSim reports."""
    tr = flight(name)
    v = np.stack(
        [tr.extras[k] for k in ("velocity_north_m_s", "velocity_east_m_s", "velocity_down_m_s")],
        axis=1,
    )
    a = np.gradient(v, tr.t_s, axis=0)
    f_ned = np.einsum("nij,nj->ni", tr.R_nb, tr.specific_force_body_m_s2)
    g = (a - f_ned)[3:-3]
    assert np.abs(g[:, :2]).max() < 0.5
    assert np.abs(g[:, 2] - G0).max() < 0.5  # local gravity at altitude is ~9.76 m/s^2


# name: (expected heading change deg, ends higher/lower/level, checks on the flight)
END_STATES = {
    "aileron-roll": (0.0, None),
    "barrel-roll": (0.0, None),
    "loop": (0.0, None),
    "immelmann": (180.0, "higher"),
    "split-s": (180.0, "lower"),
    "knife-edge": (0.0, None),
    "level-turbulence": (0.0, None),
}


@pytest.mark.parametrize("name", sorted(END_STATES))
def test_maneuvers_end_upright_on_the_expected_heading(name):
    tr = flight(name)
    dpsi, vertical = END_STATES[name]
    assert 12.0 <= tr.duration_s <= 25.0
    assert abs(tr.euler_rad[-1, 0]) < 10 * DEG and abs(tr.euler_rad[-1, 1]) < 10 * DEG
    turned = wrap_deg(np.degrees(tr.euler_rad[-1, 2] - tr.euler_rad[0, 2]) - dpsi)
    assert abs(turned) < 20
    h = tr.extras["altitude_m"]
    if vertical == "higher":
        assert h[-1] - h[0] > 500
    elif vertical == "lower":
        assert h[0] - h[-1] > 500


def test_immelmann_and_split_s_pass_through_inverted():
    im = flight("immelmann")
    assert im.euler_rad[:, 1].max() > 80 * DEG  # up through the vertical
    assert im.R_nb[:, 2, 2].min() < -0.95  # inverted at the top
    assert abs(unwrapped_roll_from_p(im)[-1] - math.pi) < 20 * DEG  # then a half roll
    ss = flight("split-s")
    assert ss.euler_rad[:, 1].min() < -80 * DEG  # down through the vertical
    assert abs(unwrapped_roll_from_p(ss)[-1] - math.pi) < 20 * DEG  # the half roll first


def test_barrel_roll_and_knife_edge():
    br = flight("barrel-roll")
    assert unwrapped_roll_from_p(br).max() > 340 * DEG
    n = -br.specific_force_body_m_s2[:, 2] / G0
    assert n.min() > -0.5  # positive g all the way round (it is not an aileron roll)
    ke = flight("knife-edge")
    on_edge = np.abs(np.degrees(ke.euler_rad[:, 0]) - 90.0) < 10.0
    assert on_edge.sum() / 100.0 > 4.0  # at least 4 s on the knife edge
    # top rudder: sideslip and a side force toward the sky (body -y) while on the edge
    assert np.median(ke.specific_force_body_m_s2[on_edge, 1]) < -1.0


def test_turbulence_is_moderate_and_seeded():
    tr = collect(JSBSimSource("level-turbulence", duration_s=5.0, seed=1))
    n = -tr.specific_force_body_m_s2[:, 2] / G0
    assert 0.9 < n.mean() < 1.1 and 0.05 < n.std() < 0.5  # bumps of a few tenths of a g
    assert np.abs(tr.omega_body_rad_s).max() > 2 * DEG
    assert np.abs(np.degrees(tr.euler_rad[:, 0])).max() < 15  # still wings level
    same = collect(JSBSimSource("level-turbulence", duration_s=5.0, seed=1))
    other = collect(JSBSimSource("level-turbulence", duration_s=5.0, seed=2))
    np.testing.assert_array_equal(same.specific_force_body_m_s2, tr.specific_force_body_m_s2)
    assert np.abs(other.specific_force_body_m_s2 - tr.specific_force_body_m_s2).max() > 0.5


def test_output_times_rates_and_names():
    src = JSBSimSource("loop", duration_s=1.0, rate_hz=120.0, output_rate_hz=50.0)
    tr = collect(src)
    assert len(tr) == src.expected_samples == 51
    np.testing.assert_allclose(tr.t_s, np.arange(51) / 50.0, atol=1e-12)
    assert tr.name == "jsbsim:loop"
    for key in ("altitude_m", "airspeed_m_s", "alpha_rad", "beta_rad", "mach", "phase"):
        assert key in tr.extras
    assert tr.extras["altitude_m"][0] == pytest.approx(1500.0, abs=1.0)
    assert tr.extras["airspeed_m_s"][0] == pytest.approx(260.0, abs=0.5)


def test_heading_hold_mode(tmp_path):
    path = tmp_path / "turn30.toml"
    path.write_text(
        CALM_LEVEL_TOML.replace("duration_s = 5.0", "duration_s = 25.0")
        + '[[phase]]\nt_end = 25.0\nmode = "heading-hold"\nturn_deg = 30.0\nmax_bank_deg = 45.0\n',
        encoding="utf-8",
    )
    tr = collect(JSBSimSource(path))
    assert np.degrees(np.abs(tr.euler_rad[:, 0])).max() < 50
    assert abs(wrap_deg(np.degrees(tr.euler_rad[-1, 2]) - 75.0)) < 5.0


def test_jsbsim_is_silent(capfd):
    collect(JSBSimSource("loop", duration_s=0.5))
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_jsbsim_errors(tmp_path):
    with pytest.raises(SourceError, match=r"unknown JSBSim aircraft 'f17'.*f16.*c172x"):
        JSBSimSource("loop", aircraft="f17")
    with pytest.raises(SourceError, match=r"unknown maneuver 'looop'.*aileron-roll.*loop.*split-s"):
        JSBSimSource("looop")
    with pytest.raises(InputError, match=r"output_rate_hz: expected at most rate_hz = 120 Hz"):
        JSBSimSource("loop", output_rate_hz=200.0)
    with pytest.raises(
        InputError, match=r"duration_s: expected a positive number of seconds, got -1"
    ):
        JSBSimSource("loop", duration_s=-1)
    bad = tmp_path / "bad.toml"
    bad.write_text(CALM_LEVEL_TOML.replace('mode = "level"', 'mode = "levle"'), encoding="utf-8")
    with pytest.raises(
        SourceError, match=r"maneuver 'bad' phase 1: mode must be one of .*level.*got 'levle'"
    ):
        JSBSimSource(bad)
    bad.write_text(
        CALM_LEVEL_TOML.replace('mode = "level"', 'mode = "level"\ntarget_g = 3'), encoding="utf-8"
    )
    with pytest.raises(SourceError, match=r"phase 1: unknown key\(s\) 'target_g'"):
        JSBSimSource(bad)
    bad.write_text(CALM_LEVEL_TOML.replace("airspeed_m_s = 230.0\n", ""), encoding="utf-8")
    with pytest.raises(SourceError, match=r"\[initial\]: missing key 'airspeed_m_s'"):
        JSBSimSource(bad)
    slow = tmp_path / "slow.toml"
    slow.write_text(
        CALM_LEVEL_TOML.replace("230.0", "400.0").replace("4500.0", "100.0"), encoding="utf-8"
    )
    with pytest.raises(SourceError, match=r"could not trim 'c172x'"):
        list(JSBSimSource(slow, aircraft="c172x", duration_s=0.1))


# ---------------------------------------------------------------------------------------------
# CSV source
# ---------------------------------------------------------------------------------------------
def constant_rate_orientations(t, omega_body, R0):
    """R(t) = R0 exp(omega t) for a constant body rate, via scipy."""
    return (Rotation.from_matrix(R0) * Rotation.from_rotvec(np.outer(t, omega_body))).as_matrix()


def euler_columns(R):
    e = np.degrees(scipy_euler(R))
    return {"roll_deg": e[:, 0], "pitch_deg": e[:, 1], "heading_deg": e[:, 2]}


def test_csv_constant_rate_roll(tmp_path):
    t = np.arange(0.0, 4.0, 0.02)
    omega = np.array([math.radians(90.0), 0.0, 0.0])  # a steady 90 deg/s roll
    R0 = scipy_R(0.0, 0.2, 1.0)
    R = constant_rate_orientations(t, omega, R0)
    src = CSVSource(write_csv(tmp_path / "roll.csv", {"t": t, **euler_columns(R)}))
    assert src.rates_derived and src.name == "csv:roll"
    tr = collect(src)
    np.testing.assert_allclose(tr.R_nb, R, atol=1e-12)
    np.testing.assert_allclose(tr.omega_body_rad_s, np.tile(omega, (len(t), 1)), atol=1e-9)
    assert tr.specific_force_body_m_s2 is None


def test_csv_loop_no_spike_at_the_pitch_flip(tmp_path):
    t = np.arange(0.0, 25.0, 0.01)
    q = 0.3  # rad/s: a full loop in 21 s, pitch passes +90 and -90
    R = constant_rate_orientations(
        t, np.array([0.0, q, 0.0]), scipy_R(0.0, 0.0, math.radians(30.0))
    )
    cols = euler_columns(R)
    # the Euler angles really jump: heading and roll flip by 180 deg where pitch passes +-90
    jumps = np.abs(np.diff(cols["heading_deg"]))
    assert jumps.max() > 170 and np.abs(np.diff(cols["roll_deg"])).max() > 170
    naive = np.radians(np.diff(cols["roll_deg"])) / np.diff(t)  # what Euler differencing gives
    assert np.abs(naive).max() > 100.0
    tr = collect(CSVSource(write_csv(tmp_path / "loop.csv", {"t": t, **cols})))
    np.testing.assert_allclose(tr.R_nb, R, atol=1e-12)
    err = np.abs(tr.omega_body_rad_s - [0.0, q, 0.0])
    assert err.max() < 1e-8  # no spike anywhere, in particular at the flips
    flips = np.nonzero(jumps > 170)[0]
    assert len(flips) >= 2
    assert np.abs(tr.omega_body_rad_s[flips[0] - 2 : flips[0] + 3] - [0.0, q, 0.0]).max() < 1e-8


def test_csv_varying_rates_are_second_order_accurate(tmp_path):
    # truth: integrate omega(t) = (sin t, 0.4, 0.2 cos 2t) finely with scipy, sample every 20 ms
    # on an uneven grid, then compare the derived rates with omega at the sample times
    def omega(t):
        return np.array([math.sin(t), 0.4, 0.2 * math.cos(2 * t)])

    fine_dt = 1e-4
    t_fine = np.arange(0.0, 6.0 + fine_dt / 2, fine_dt)
    rot = Rotation.from_euler("ZYX", [0.5, -0.3, 0.1])
    Rs = [rot.as_matrix()]
    for tk in t_fine[:-1]:
        rot = rot * Rotation.from_rotvec(omega(tk + fine_dt / 2) * fine_dt)
        Rs.append(rot.as_matrix())
    Rs = np.array(Rs)
    rng = np.random.default_rng(0)
    idx = np.unique(np.concatenate([[0], np.cumsum(rng.integers(150, 250, 40))]))
    idx = idx[idx < len(t_fine)]
    t = t_fine[idx]
    R = Rs[idx]
    tr = collect(CSVSource(write_csv(tmp_path / "vary.csv", {"t": t, **euler_columns(R)})))
    truth = np.array([omega(tk) for tk in t])
    err = np.abs(tr.omega_body_rad_s - truth)
    assert err[1:-1].max() < 2e-3  # ~ dt^2 * |omega''| for dt ~ 20 ms
    assert err.max() < 5e-3  # ends: linear extrapolation


def test_csv_given_rates_force_and_extras(tmp_path):
    t = np.array([0.0, 0.1, 0.2])
    cols = {
        "t": t,
        "roll_deg": [0, 1, 2],
        "pitch_deg": [0, 0, 0],
        "heading_deg": [10, 10, 10],
        "p_rad_s": [0.1, 0.2, 0.3],
        "q_rad_s": [0, 0, 0],
        "r_rad_s": [0, 0, 0],
        "fx_m_s2": [0, 0, 0],
        "fy_m_s2": [0, 0, 0],
        "fz_m_s2": [-9.8, -9.8, -9.8],
        "altitude_m": [100, 101, 102],
    }
    src = open_source(f"csv:{write_csv(tmp_path / 'given.csv', cols)}")
    assert isinstance(src, CSVSource) and not src.rates_derived
    tr = collect(src)
    np.testing.assert_allclose(tr.omega_body_rad_s[:, 0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(tr.specific_force_body_m_s2[:, 2], -9.8)
    np.testing.assert_allclose(tr.extras["altitude_m"], [100, 101, 102])
    np.testing.assert_allclose(np.degrees(tr.euler_rad[:, 2]), 10.0)


def test_csv_comments_blank_lines_and_whitespace(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text(
        "# recorded by hand\n t , roll_deg , pitch_deg , heading_deg \n\n0, 0, 0, 0\n 0.5 ,0,0,0\n",
        encoding="utf-8",
    )
    tr = CSVSource(p).trace
    assert len(tr) == 2
    np.testing.assert_allclose(tr.omega_body_rad_s, 0.0, atol=1e-15)


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,roll_deg,pitch_deg\n0,0,0\n", r"missing required column\(s\) heading_deg"),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,abc,0,0\n",
            r"line 3, column 'roll_deg': 'abc' is not a number",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,0,,0\n",
            r"line 3, column 'pitch_deg': '' is not a number",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,0,nan,0\n",
            r"line 3, column 'pitch_deg': 'nan' is not a finite number",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,0,0,0\n0.1,0,0,0\n",
            r"line 4, column 't': time 0.1 s does not increase",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n-1,0,0,0\n",
            r"line 3, column 't': time -1 s does not increase",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg,p_rad_s,q_rad_s\n0,0,0,0,0,0\n",
            r"p_rad_s, q_rad_s, r_rad_s must be given together; "
            r"found p_rad_s, q_rad_s but not r_rad_s",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg,fz_m_s2\n0,0,0,0,0\n",
            r"fx_m_s2, fy_m_s2, fz_m_s2 must be given together",
        ),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,0,0\n",
            r"line 3: expected 4 cells .*got 3",
        ),
        ("t,roll_deg,t,heading_deg\n", r"column 't' appears twice"),
        ("t,roll_deg,pitch_deg,heading_deg\n", r"has a header but no data rows"),
        ("", r"the file is empty"),
        ("t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n", r"cannot derive body rates from 1 sample"),
        (
            "t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,170,0,0\n",
            r"orientation changes by 170.0 deg between samples 0 and 1",
        ),
    ],
)
def test_csv_errors(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=message):
        CSVSource(p)


def test_csv_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such CSV file"):
        CSVSource(tmp_path / "nope.csv")


# ---------------------------------------------------------------------------------------------
# open_source
# ---------------------------------------------------------------------------------------------
def test_open_source_specs():
    assert SCHEMES == ("csv", "jsbsim")
    a = open_source("jsbsim:loop", duration_s=2.0)
    b = open_source("loop", duration_s=2.0)
    assert isinstance(a, JSBSimSource) and isinstance(b, JSBSimSource)
    assert a.name == b.name == "jsbsim:loop" and a.duration_s == 2.0
    with pytest.raises(InputError, match=r"unknown scheme 'udp'; expected one of csv:, jsbsim:"):
        open_source("udp:5500")
    with pytest.raises(InputError, match=r"expected something after 'csv:'"):
        open_source("csv:")
    with pytest.raises(InputError, match="invalid option for JSBSimSource"):
        open_source("loop", speed=3)
    with pytest.raises(SourceError, match="unknown maneuver 'nosuch'"):
        open_source("nosuch")


def test_trace_samples_are_the_validated_samples():
    from spheresim.sources.base import FlightSample

    tr = collect(JSBSimSource("aileron-roll", duration_s=1.0))
    for i in (0, 37, -1):
        s = tr.sample(i)
        ref = FlightSample(t_s=float(tr.t_s[i]), R_nb=tr.R_nb[i], euler_rad=tr.euler_rad[i],
                           omega_body_rad_s=tr.omega_body_rad_s[i],
                           specific_force_body_m_s2=tr.specific_force_body_m_s2[i],
                           extras={k: float(v[i]) for k, v in tr.extras.items()})
        assert s.t_s == ref.t_s and s.extras == ref.extras
        for f in ("R_nb", "euler_rad", "omega_body_rad_s", "specific_force_body_m_s2"):
            np.testing.assert_array_equal(getattr(s, f), getattr(ref, f))
            assert not getattr(s, f).flags.writeable  # views of the checked, read-only arrays
