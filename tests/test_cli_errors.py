"""Every command's user mistakes, as a user meets them: an output that cannot be written, an
output that already exists, an input file that is malformed. Each must end in exit status 2 and
exactly one line on stderr that names the flag or the file (no traceback), and nothing that
existed may be lost. The commands run in this process (``spheresim.cli.main``), except one
subprocess run that checks the real program."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from spheresim.cli import main
from spheresim.runtime.log import COLUMNS, events_path_for


def fail(capsys, argv: list[str], *must_name: str) -> str:
    """Run ``spheresim ARGV``; assert exit 2 and one stderr line naming ``must_name``."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"spheresim {argv[0]}: error: ")
    for word in must_name:
        assert word in lines[0], (word, lines[0])
    return lines[0]


@pytest.fixture
def blocker(tmp_path):
    """A plain file: any output path under it cannot be created."""
    f = tmp_path / "a_file"
    f.write_text("not a directory\n")
    return f


@pytest.fixture
def flight_csv(tmp_path):
    """A valid 1 s recorded flight (a gentle roll), 50 Hz."""
    p = tmp_path / "flight.csv"
    t = np.arange(0.0, 1.0, 0.02)
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "roll_deg", "pitch_deg", "heading_deg"])
        for tk in t:
            w.writerow([f"{tk:.3f}", f"{10 * tk:.4f}", "0", "0"])
    return p


@pytest.fixture
def bad_csv(tmp_path):
    """A flight CSV with a word where a number belongs (line 3)."""
    p = tmp_path / "bad_flight.csv"
    p.write_text("t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n0.1,zero,0,0\n")
    return p


@pytest.fixture
def bad_toml(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[motor\nresistance = 1\n")
    return p


def _log(path, n_rows: int, *, torn_tail: bool = False) -> None:
    """A tick log in the format of spheresim.runtime.log (written here by hand, not by it)."""
    with open(path, "w", newline="") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        for k in range(n_rows):
            vals = []
            for c in COLUMNS:
                if c == "t":
                    vals.append(f"{k * 0.001:.6f}")
                elif c == "state":
                    vals.append("homing")
                elif c == "mode":
                    vals.append("home")
                elif c.startswith("source_"):
                    vals.append("")
                else:
                    vals.append(f"{0.001 * k:.6g}")
            fh.write(",".join(vals) + "\n")
        if torn_tail:
            fh.write("0.123456,hom")  # the writer died mid-row


# -- one unwritable output per command ---------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["fly", "--maneuver", "aileron-roll", "--out", "{b}/out"],
    ["reproduce", "--out", "{b}/rep"],
    ["simulate", "--torques", "{tau}", "--out", "{b}/traj.csv"],
    ["pendulum", "--out", "{b}/pend"],
    ["replay", "{log}", "--out", "{b}/plots"],
    ["bench", "--quick", "--out", "{b}/bench.json"],
    ["sweep", "{sweep}", "--out", "{b}/sweep"],
    ["run", "--source", "csv:{flight}", "--log", "{b}/run.csv"],
])
def test_an_output_under_a_file_is_one_line_naming_the_flag(argv, tmp_path, blocker, capsys,
                                                            flight_csv):
    tau = tmp_path / "tau.csv"
    tau.write_text("t,tau_outer,tau_middle,tau_inner\n0,0,0,0\n1,0,0,0\n")
    log = tmp_path / "run.csv"
    _log(log, 5)
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('[base]\nmachine = "as-built"\ncontroller = "pole-placement"\n'
                     '[grid]\n"machine.outer.gear_ratio" = [50.0, 60.0]\n')
    args = [a.format(b=blocker, tau=tau, log=log, sweep=sweep, flight=flight_csv) for a in argv]
    flag = "--log" if "--log" in args else "--out"
    line = fail(capsys, args, flag, str(blocker))
    assert "a_file is a file" in line
    assert blocker.read_text() == "not a directory\n"


@pytest.mark.parametrize("argv", [
    ["fly", "--out", "{f}"], ["reproduce", "--out", "{f}"], ["pendulum", "--out", "{f}"],
    ["sweep", "{sweep}", "--out", "{f}"],
])
def test_a_file_given_as_output_directory_is_refused(argv, tmp_path, blocker, capsys):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('[base]\nmachine = "as-built"\n')
    fail(capsys, [a.format(f=blocker, sweep=sweep) for a in argv], "--out", "is a file")
    assert blocker.read_text() == "not a directory\n"


# -- nothing that exists is overwritten without --force ----------------------------------------

def test_fly_keeps_an_existing_output_directory_without_force(tmp_path, flight_csv, capsys,
                                                             monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    out = tmp_path / "fly"
    out.mkdir()
    (out / "trace.csv").write_text("yesterday's flight\n")
    fail(capsys, ["fly", "--source", f"csv:{flight_csv}", "--out", str(out), "--no-animation"],
         "--out", str(out), "--force")
    assert (out / "trace.csv").read_text() == "yesterday's flight\n"
    assert main(["fly", "--source", f"csv:{flight_csv}", "--out", str(out), "--no-animation",
                 "--force"]) == 0
    table = capsys.readouterr().out  # the human summary: whole, even at 80 columns
    for word in ("outer", "middle", "inner", "rms tracking err (deg)", "limit (N m)"):
        assert word in table
    assert "…" not in table
    with open(out / "trace.csv") as fh:
        assert "t_s" in next(csv.reader(fh))
    assert json.loads((out / "summary.json").read_text())["duration_s"] == pytest.approx(0.98)


def test_run_keeps_an_existing_log_and_its_events(tmp_path, flight_csv, capsys):
    log = tmp_path / "run.csv"
    log.write_text("last run\n")
    fail(capsys, ["run", "--source", f"csv:{flight_csv}", "--log", str(log), "--no-estop-port"],
         "--log", str(log), "--force")
    assert log.read_text() == "last run\n"
    # The event log beside it counts as well, even when the tick log itself is gone.
    log.unlink()
    ev = events_path_for(log)
    ev.write_text('{"t": 0, "kind": "run_start"}\n')
    fail(capsys, ["run", "--source", f"csv:{flight_csv}", "--log", str(log), "--no-estop-port"],
         "--log", str(ev.name), "--force")
    assert ev.read_text() == '{"t": 0, "kind": "run_start"}\n'
    assert not log.exists()


def test_simulate_keeps_an_existing_trajectory(tmp_path, capsys):
    tau = tmp_path / "tau.csv"
    tau.write_text("t,tau_outer,tau_middle,tau_inner\n0,0,0,0\n1,0,0,0\n")
    traj = tmp_path / "traj.csv"
    traj.write_text("keep me\n")
    fail(capsys, ["simulate", "--torques", str(tau), "--out", str(traj)], "--out", "--force")
    assert traj.read_text() == "keep me\n"
    assert main(["simulate", "--torques", str(tau), "--out", str(traj), "--force"]) == 0
    assert traj.read_text().startswith("t_s,theta_rad")


# -- malformed inputs --------------------------------------------------------------------------

def test_fly_on_a_malformed_csv_names_the_file_line_and_column(bad_csv, tmp_path, capsys):
    line = fail(capsys, ["fly", "--source", f"csv:{bad_csv}", "--out", str(tmp_path / "o")],
                str(bad_csv), "line 3", "roll_deg", "'zero'")
    assert "not a number" in line


def test_run_on_a_malformed_csv_names_the_file(bad_csv, tmp_path, capsys):
    fail(capsys, ["run", "--source", f"csv:{bad_csv}", "--no-estop-port", "--log",
                  str(tmp_path / "r.csv")], str(bad_csv), "line 3")
    assert not (tmp_path / "r.csv").exists()


def test_fly_refuses_a_recording_spanning_1e9_seconds(tmp_path, capsys):
    p = tmp_path / "epoch.csv"
    p.write_text("t,roll_deg,pitch_deg,heading_deg\n0,0,0,0\n1e9,1,0,0\n")
    # Without the bound this would be 1e12 control steps (days); the refusal is immediate.
    fail(capsys, ["fly", "--source", f"csv:{p}", "--out", str(tmp_path / "o")],
         f"csv:{p}", "1e+09", "s")


@pytest.mark.parametrize("argv", [
    ["design", "--machine", "{m}"], ["reproduce", "--machine", "{m}", "--out", "{o}"],
    ["fly", "--machine", "{m}", "--out", "{o}"], ["bench", "--quick", "--machine", "{m}"],
    ["simulate", "--machine", "{m}", "--torques", "{tau}", "--out", "{o}.csv"],
    ["run", "--source", "jsbsim:aileron-roll", "--machine", "{m}", "--no-estop-port"],
])
def test_a_malformed_machine_file_names_the_file(argv, bad_toml, tmp_path, capsys):
    tau = tmp_path / "tau.csv"
    tau.write_text("t,tau_outer,tau_middle,tau_inner\n0,0,0,0\n1,0,0,0\n")
    args = [a.format(m=bad_toml, o=tmp_path / "o", tau=tau) for a in argv]
    fail(capsys, args, str(bad_toml), "TOML")


def test_a_machine_file_that_is_not_text_names_the_file(tmp_path, capsys):
    p = tmp_path / "binary.toml"
    p.write_bytes(b"\xff\xfe[motor]\n")
    fail(capsys, ["design", "--machine", str(p)], str(p), "UTF-8")


def test_simulate_on_a_malformed_torque_file_names_it(tmp_path, capsys):
    tau = tmp_path / "tau.csv"
    tau.write_text("t,tau_outer,tau_middle,tau_inner\n0,0,0,zero\n")
    fail(capsys, ["simulate", "--torques", str(tau), "--out", str(tmp_path / "x.csv")],
         str(tau))


def test_sweep_on_a_malformed_config_names_it(tmp_path, capsys):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text("[base\n")
    fail(capsys, ["sweep", str(cfg), "--out", str(tmp_path / "s")], str(cfg), "TOML")
    assert not (tmp_path / "s").exists()


def test_replay_refuses_a_fly_trace_csv(tmp_path, capsys):
    p = tmp_path / "trace.csv"
    p.write_text("t,aircraft_roll_deg,aircraft_pitch_deg\n0,0,0\n0.01,1,0\n")
    fail(capsys, ["replay", str(p), "--out", str(tmp_path / "o")], str(p), "not a tick log",
         "state")
    assert not (tmp_path / "o").exists()


def test_replay_refuses_a_header_only_log(tmp_path, capsys):
    p = tmp_path / "run.csv"
    _log(p, 0)
    fail(capsys, ["replay", str(p), "--out", str(tmp_path / "o")], str(p), "no tick rows")


def test_replay_refuses_a_log_cut_inside_its_header(tmp_path, capsys):
    p = tmp_path / "run.csv"
    p.write_text(",".join(COLUMNS)[:200])
    fail(capsys, ["replay", str(p), "--out", str(tmp_path / "o")], str(p), "cut off")


def test_replay_of_a_cut_off_log_plots_what_it_has(tmp_path, capsys):
    p = tmp_path / "run.csv"
    _log(p, 40, torn_tail=True)
    assert main(["replay", str(p), "--out", str(tmp_path / "o")]) == 0
    said = capsys.readouterr().out  # the human summary says what the plots lack, as the JSON
    assert "1 torn or malformed tick row skipped" in said and "no run_end event" in said
    s = json.loads((tmp_path / "o" / "replay.json").read_text())
    assert s["ticks"] == 40 and s["skipped_rows"] == 1
    assert s["cut_off"] is True  # no run_end event: the run did not finish writing
    assert s["max_abs_rate_rad_s"]["phi"] == pytest.approx(0.039)
    for f in ("angles.png", "states.png", "drive.png", "timing.png"):
        assert (tmp_path / "o" / f).stat().st_size > 5_000


def test_bench_without_mujoco_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    fail(capsys, ["bench", "--quick"], "spheresim[bench]")


# -- wording -----------------------------------------------------------------------------------

def test_errors_name_flags_not_python_arguments(tmp_path, capsys):
    line = fail(capsys, ["run", "--source", "xplane://0.0.0.0:49005", "--allow-remote",
                         "--no-estop-port"], "--allow-remote", "--allow-from")
    assert "allow_remote" not in line and "allow_from" not in line
    line = fail(capsys, ["run", "--source", "jsbsim:aileron-roll", "--duration", "0",
                         "--no-estop-port"], "--duration")
    assert "duration_s" not in line
    fail(capsys, ["design", "--overshoot-pct", "200"], "--overshoot-pct")


def test_fly_help_shows_out_as_required():
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "fly", "--help"],
                       capture_output=True, text=True, check=True)
    usage = r.stdout.split("\n\n")[0]
    assert "--out DIR" in usage and "[--out" not in usage
    assert "--list-maneuvers" in usage


def test_pendulum_without_json_prints_a_table_not_json(capsys):
    assert main(["pendulum"]) == 0
    out = capsys.readouterr().out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)
    assert "r_max" in out and "--json" in out


def test_a_reader_that_goes_away_is_not_a_traceback():
    """``spheresim pendulum --json | head -0``: the pipe is closed before anything is written, so
    the print meets a broken pipe; no traceback, exit 0. (rich's tables handle it themselves.)"""
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "spheresim.cli", "pendulum", "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader goes away at once (the run takes seconds before printing)
    err = p.stderr.read().decode()
    p.stderr.close()
    assert p.wait(timeout=120) == 0
    assert "Traceback" not in err
