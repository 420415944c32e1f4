"""``spheresim run`` judged by what the pilot perceives: the run log records the aircraft's body
rates and specific force, ``run`` reports the cue-quality metric of fly (per channel, beside a
still cockpit's, and their ratio) and ``replay`` draws fly's perception plots.

Two short simulated runs through the command line (``--drive sim``, on the fake clock: see
``_run``): a 4-s flight with body rates and specific force, flown with the attitude
cueing (``--json``, ``--log``), and a 0.6-s one without specific force (text summary, no log).
The metric is checked against a recomputation from the log's columns by a second derivation of
the head motions, the still cockpit's figure against the input file alone, and the logged
aircraft columns against the file's rows."""

import argparse
import contextlib
import dataclasses
import io
import json
import math
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

from spheresim.model.machine import load_machine
from spheresim.perception import cue_quality, still_cockpit
from spheresim.runtime import clock
from spheresim.runtime.cli_run import add_replay_parser, add_run_parser
from spheresim.runtime.clock import FakeClock
from spheresim.runtime.gate import CheckedSample
from spheresim.runtime.log import SOURCE_COLUMNS, SourceFields, read_log
from spheresim.runtime.log_flight import CUE_QUALITY_KEYS, cue_quality_of_log, describe_cue_quality
from spheresim.sources.base import euler321_to_R
from spheresim.sources.csv_source import body_rates_from_orientation

G = 9.80665


def _parser():
    p = argparse.ArgumentParser(prog="spheresim")
    sub = p.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_replay_parser(sub)
    return p


def _flight(duration_s, *, with_force):
    """A gentle roll and pitch oscillation at 100 Hz; its specific force (when given) is the
    reaction to gravity in body axes, ``R_nb^T (0, 0, -g)``: an aircraft that only rotates."""
    t = np.arange(0.0, duration_s + 1e-9, 0.01)
    roll, pitch, heading = 0.5 * np.sin(0.9 * t), 0.2 * np.sin(0.5 * t), np.zeros_like(t)
    R = euler321_to_R(roll, pitch, heading)
    w = body_rates_from_orientation(t, R)
    f = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, -G])) if with_force else None
    return t, np.degrees(np.c_[roll, pitch, heading]), w, f


def _write_csv(path, t, eul_deg, w, f):
    cols = "t,roll_deg,pitch_deg,heading_deg,p_rad_s,q_rad_s,r_rad_s"
    cols += ",fx_m_s2,fy_m_s2,fz_m_s2" if f is not None else ""
    with open(path, "w") as fh:
        fh.write(cols + "\n")
        for k in range(len(t)):
            row = [t[k], *eul_deg[k], *w[k], *(f[k] if f is not None else ())]
            fh.write(",".join(f"{v:.12g}" for v in row) + "\n")


def _run(argv):
    """Run the ``spheresim`` command ``argv`` in this process; (exit status, stdout).

    ``run`` ticks on the fake clock instead of the monotonic one: the same loop, drive and
    log, tick by tick, deterministic and without busy-waiting. On the real clock a loaded
    shared machine misses deadlines by the thousand and the run may fault on its tracking
    check (seen at load 8 on 2 cores), which is no test of the metric; the real-clock command
    is exercised in ``test_runtime_io.py::test_run_and_replay_commands``."""
    args = _parser().parse_args(argv)
    buf = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(buf):
        mp.setattr(clock, "MonotonicClock", lambda period_s, spin_s=None: FakeClock(period_s))
        status = args.func(args)
    return status, buf.getvalue()


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("run_perception")
    t, eul, w, f = _flight(4.0, with_force=True)
    _write_csv(d / "flight.csv", t, eul, w, f)
    status, out = _run(["run", "--source", f"csv:{d / 'flight.csv'}", "--log", str(d / "run.csv"),
                        "--json", "--no-estop-port", "--controller", "lqr", "--cueing",
                        "attitude", "--rate-hz", "500", "--front-worker", "off"])
    assert status == 0, out
    return {"dir": d, "report": json.loads(out), "log": read_log(d / "run.csv"),
            "t": t, "w": w, "f": f, "machine": load_machine("as-built")}


def _engaged_sample_rows(log):
    """The rows docs/outputs.md says the metric uses: a new source sample, while engaged."""
    st = log["source_t_s"]
    new = np.r_[True, st[1:] != st[:-1]]
    return np.flatnonzero(np.isfinite(st) & (log.state == "engaged") & new)


def _rot(axis, a):
    """Right-hand rotations about base axis ``axis`` by angles ``a`` (N,), (N, 3, 3), and their
    derivatives with respect to the angle."""
    c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    R, dR = np.zeros((len(a), 3, 3)), np.zeros((len(a), 3, 3))
    R[:, axis, axis] = 1.0
    sign = -1.0 if axis == 1 else 1.0  # about y the sine sits the other way round
    R[:, i, i], R[:, j, j], R[:, i, j], R[:, j, i] = c, c, -sign * s, sign * s
    dR[:, i, i], dR[:, j, j], dR[:, i, j], dR[:, j, i] = -s, -s, -sign * c, sign * c
    return R, dR


def test_run_reports_the_cue_quality_per_channel_with_its_meaning(flown):
    rep = flown["report"]
    cq = rep["cue_quality"]
    assert set(CUE_QUALITY_KEYS) <= set(cq)
    assert all(isinstance(cq[k], float) and math.isfinite(cq[k]) for k in CUE_QUALITY_KEYS)
    assert cq["samples"] == len(_engaged_sample_rows(flown["log"])) > 300  # of 401 samples
    assert cq["mean_ratio"] == pytest.approx(0.5 * (cq["angular_velocity_ratio"]
                                                    + cq["sf_direction_ratio"]), rel=1e-12)
    meaning = rep["meaning"]["cue_quality"]
    assert "deg/s" in meaning and "deg" in meaning and "still" in meaning
    # Attitude cueing reproduces the gravity direction, which for this flight is its whole
    # specific force: once the 2-s soft start from home is over the cockpit tilts as the
    # aircraft does, so the felt-force error is well below a cockpit that never moves (0.28
    # measured; the soft start over half of the flight keeps it from 0).
    assert cq["sf_direction_ratio"] < 0.5
    assert "log" in rep  # --log was given: the log is named


def test_the_logged_specific_force_is_what_attitude_cueing_reproduces(flown):
    """A frame check through physics, not through the code's own map: while live, attitude
    cueing turns the cockpit so that gravity's reaction in it, ``R_BI^T (0, -1, 0)``, is the
    aircraft's, which for this flight is the logged specific force under the body-to-cockpit
    map. The cockpit trails by the live chain's latency (a 10-ms interval, the 5-ms margin,
    the tracking): at 0.45 rad/s at most ~0.05 s, 1.3 deg. A wrong axis map would be tens of
    degrees off."""
    log = flown["log"]
    live = np.flatnonzero(log.mode == "live")
    assert len(live) > 500  # the 2 s after the soft start, at 500 Hz
    q = np.c_[log["theta_rad"], log["psi_rad"], log["phi_rad"]][live]
    R = np.stack([_rot(a, q[:, a])[0] for a in range(3)])
    R_BI = R[0] @ R[1] @ R[2]
    up = -R_BI[:, 1, :]
    f = np.c_[log["source_fy_m_s2"], log["source_fz_m_s2"], log["source_fx_m_s2"]][live]
    cos = np.sum(up * f, axis=1) / np.linalg.norm(f, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max() < 1.5


def test_the_log_records_the_aircrafts_body_rates_and_specific_force(flown):
    log, t = flown["log"], flown["t"]
    assert {"source_p_rad_s", "source_q_rad_s", "source_r_rad_s", "source_fx_m_s2",
            "source_fy_m_s2", "source_fz_m_s2"} <= set(SOURCE_COLUMNS) <= set(log.columns)
    st = log["source_t_s"]
    rows = np.flatnonzero(np.isfinite(st))
    k = np.searchsorted(t, st[rows] - 1e-9)  # the file's row of each logged sample
    np.testing.assert_allclose(t[k], st[rows], atol=1e-9)
    got_w = np.c_[log["source_p_rad_s"], log["source_q_rad_s"], log["source_r_rad_s"]][rows]
    got_f = np.c_[log["source_fx_m_s2"], log["source_fy_m_s2"], log["source_fz_m_s2"]][rows]
    np.testing.assert_allclose(got_w, flown["w"][k], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(got_f, flown["f"][k], rtol=1e-8, atol=1e-9)
    assert np.all(np.isnan(log["source_p_rad_s"][~np.isfinite(st)]))  # none before the first


def test_the_metric_agrees_with_a_recomputation_from_the_log_columns(flown):
    """The head motions derived a second way from the raw columns: the cockpit's angular
    velocity as ``vee(R^T dR/dt)`` of ``R_BI = Rx(theta) Ry(psi) Rz(phi)`` (not the velocity
    Jacobian), the aircraft's by the body-to-cockpit permutation written out."""
    log, m = flown["log"], flown["machine"]
    k = _engaged_sample_rows(log)
    t = log.t[k]
    q = np.c_[log["theta_rad"], log["psi_rad"], log["phi_rad"]][k]
    qd = np.c_[log["theta_dot_rad_s"], log["psi_dot_rad_s"], log["phi_dot_rad_s"]][k]
    (Rx, dRx), (Ry, dRy), (Rz, dRz) = (_rot(a, q[:, a]) for a in range(3))
    R = Rx @ Ry @ Rz
    Rdot = (dRx * qd[:, 0, None, None]) @ Ry @ Rz + Rx @ (dRy * qd[:, 1, None, None]) @ Rz \
        + Rx @ Ry @ (dRz * qd[:, 2, None, None])
    W = np.swapaxes(R, 1, 2) @ Rdot
    np.testing.assert_allclose(W + np.swapaxes(W, 1, 2), 0.0, atol=1e-9)  # skew: a rotation
    w_c = np.c_[W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]]
    r = np.array(m.head_offset)
    alpha = np.gradient(w_c, t, axis=0)
    f_c = -m.gravity * R[:, 1, :] + np.cross(alpha, r) + np.cross(w_c, np.cross(w_c, r))
    # cockpit x = body y (q), y = body z (r), z = body x (p)
    w_a = np.c_[log["source_q_rad_s"], log["source_r_rad_s"], log["source_p_rad_s"]][k]
    f_a = np.c_[log["source_fy_m_s2"], log["source_fz_m_s2"], log["source_fx_m_s2"]][k]
    want = cue_quality(t, aircraft_omega_I=w_a, aircraft_sf_I=f_a, cockpit_omega_I=w_c,
                       cockpit_sf_I=f_c, gravity_m_s2=m.gravity).as_dict()
    got = flown["report"]["cue_quality"]
    for key in CUE_QUALITY_KEYS:
        assert got[key] == pytest.approx(want[key], rel=1e-7), key


def test_the_still_cockpits_figure_is_the_aircrafts_alone(flown):
    got = flown["report"]["cue_quality"]
    log, m = flown["log"], flown["machine"]
    k = _engaged_sample_rows(log)
    w_a = np.c_[log["source_q_rad_s"], log["source_r_rad_s"], log["source_p_rad_s"]][k]
    f_a = np.c_[log["source_fy_m_s2"], log["source_fz_m_s2"], log["source_fx_m_s2"]][k]
    w0, f0 = still_cockpit(len(k), gravity_m_s2=m.gravity)
    # any cockpit: the still figure must not depend on it
    ref = cue_quality(log.t[k], aircraft_omega_I=w_a, aircraft_sf_I=f_a, cockpit_omega_I=w0,
                      cockpit_sf_I=f0, gravity_m_s2=m.gravity)
    assert got["angular_velocity_still_deg_s"] == pytest.approx(
        ref.angular_velocity_still_deg_s, rel=1e-9)
    assert got["sf_direction_still_deg"] == pytest.approx(ref.sf_direction_still_deg, rel=1e-9)
    # ...and it is the input file's own: the file's rows of the samples the run played while
    # engaged, on the source's clock instead of the tick times at which the run played them
    # (paced to within a tick or two, 2-4 ms of the 10-ms interval): within 1 %. (The same
    # rows: the metric's pilots are adapted to the first sample, so where it starts matters.)
    idx = np.searchsorted(flown["t"], log["source_t_s"][k] - 1e-9)
    t, w, f = flown["t"][idx], flown["w"][idx], flown["f"][idx]
    P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    file_cq = cue_quality(t, aircraft_omega_I=w @ P.T, aircraft_sf_I=f @ P.T,
                          cockpit_omega_I=w0, cockpit_sf_I=f0, gravity_m_s2=m.gravity)
    assert got["angular_velocity_still_deg_s"] == pytest.approx(
        file_cq.angular_velocity_still_deg_s, rel=0.01)
    assert got["sf_direction_still_deg"] == pytest.approx(file_cq.sf_direction_still_deg,
                                                          rel=0.01)


def test_replay_draws_the_perception_plots_and_reports_the_same_metric(flown):
    d = flown["dir"]
    status, out = _run(["replay", str(d / "run.csv"), "--out", str(d / "plots"), "--json"])
    assert status == 0
    summary = json.loads(out)
    for name in ("perception.png", "felt_force.png"):
        assert (d / "plots" / name).stat().st_size > 1000, name
    assert {"perception", "felt_force"} <= set(summary["files"])
    got, want = summary["cue_quality"], flown["report"]["cue_quality"]
    assert got["note"] == want["note"] and got["samples"] == want["samples"]
    for key in CUE_QUALITY_KEYS:
        assert got[key] == pytest.approx(want[key], rel=1e-12), key


def test_run_without_specific_force_or_log_says_so_in_its_text_summary(tmp_path, monkeypatch):
    t, eul, w, _ = _flight(0.6, with_force=False)
    _write_csv(tmp_path / "flight.csv", t, eul, w, None)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # where the temporary log goes
    status, out = _run(["run", "--source", f"csv:{tmp_path / 'flight.csv'}", "--no-estop-port",
                        "--controller", "lqr", "--rate-hz", "500", "--front-worker", "off"])
    assert status == 0
    line = next(x for x in out.splitlines() if x.startswith("perceived error vs a still"))
    assert "rotation" in line and "deg/s (ratio" in line
    assert "felt-force direction - (the source gives no specific force)" in line
    assert list(tmp.iterdir()) == []  # the temporary log is removed
    # the same line from a report without specific force, as run --json gives it
    cq = {**dict.fromkeys(CUE_QUALITY_KEYS), "angular_velocity_error_deg_s": 1.0,
          "angular_velocity_still_deg_s": 4.0, "angular_velocity_ratio": 0.25,
          "mean_ratio": 0.25, "samples": 10}
    assert "ratio 0.25), felt-force direction - (the source gives no" in describe_cue_quality(cq)


def test_a_log_without_the_source_rate_columns_gets_rates_from_its_attitude(flown):
    # A log written before the source rates and forces were logged: read as NaN columns.
    log = flown["log"]
    old = dataclasses.replace(log, columns=dict(log.columns))
    for c in ("source_p_rad_s", "source_q_rad_s", "source_r_rad_s", "source_fx_m_s2",
              "source_fy_m_s2", "source_fz_m_s2"):
        old.columns[c] = np.full(len(log), np.nan)
    cq = cue_quality_of_log(old, machine=flown["machine"])
    assert "derived from the logged attitude" in cq["note"]
    assert "no specific force" in cq["note"] and cq["sf_direction_error_deg"] is None
    # the rates from the attitude (centred differences on the source's time stamps, 100 Hz,
    # a 0.45 rad/s roll: second-order error ~(0.9 rad/s * 0.01 s)^2 / 6, 1e-5 relative) give
    # the rotation channel of the logged rates
    want = flown["report"]["cue_quality"]
    assert cq["angular_velocity_still_deg_s"] == pytest.approx(
        want["angular_velocity_still_deg_s"], rel=1e-3)
    assert cq["angular_velocity_error_deg_s"] == pytest.approx(
        want["angular_velocity_error_deg_s"], rel=1e-3)


_finite = hst.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
_vector = hst.lists(_finite, min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(samples=hst.lists(hst.tuples(_finite, _vector, _vector, hst.one_of(hst.none(), _vector)),
                         min_size=1, max_size=6))
def test_a_tick_row_carries_the_played_samples_own_values(samples):
    """Whatever the sample (any finite values, with or without a specific force), the row's
    source columns are its own: time, attitude in degrees, body rates, force (NaN without),
    and a new sample is never shown with the previous one's cached values."""
    fields = SourceFields()
    assert all(math.isnan(v) for v in fields(None))
    for t_s, eul, w, f in samples:
        s = CheckedSample(t_s=t_s, R_nb=np.eye(3), euler_rad=np.array(eul),
                          omega_body_rad_s=np.array(w),
                          specific_force_body_m_s2=None if f is None else np.array(f))
        for _ in range(2):  # the same sample on the next tick too
            row = dict(zip(SOURCE_COLUMNS, fields(s)))
            assert row["source_t_s"] == t_s
            assert [row[f"source_{a}_deg"] for a in ("roll", "pitch", "heading")] == \
                pytest.approx([e * 180.0 / math.pi for e in eul], rel=1e-12, abs=1e-300)
            assert [row[f"source_{a}_rad_s"] for a in "pqr"] == w
            got_f = [row[f"source_{a}_m_s2"] for a in ("fx", "fy", "fz")]
            assert got_f == f if f is not None else all(math.isnan(v) for v in got_f)


def test_a_run_without_engaged_samples_reports_why_and_no_numbers(flown, tmp_path):
    from spheresim.runtime.cli_run import _cue_quality

    log = flown["log"]
    never = dataclasses.replace(log, state=np.full(len(log), "parking", dtype=object))
    cq = cue_quality_of_log(never, machine=flown["machine"])
    assert all(cq[k] is None for k in CUE_QUALITY_KEYS) and cq["samples"] == 0
    assert cq["note"] == "not computed: fewer than 3 source samples while engaged (0)"
    assert describe_cue_quality(cq).endswith(cq["note"])
    # a log that is not there (the disk was full, ...): the report keeps a reason, no traceback
    cq = _cue_quality(tmp_path / "nothing.csv", flown["machine"])
    assert all(cq[k] is None for k in CUE_QUALITY_KEYS)
    assert cq["note"].startswith("not computed: ") and "nothing.csv" in cq["note"]
