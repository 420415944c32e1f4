"""Cue-quality benchmark: every cueing mode on every library maneuver and on flights of other
JSBSim aircraft replayed from CSV at 60 Hz, judged by what the pilot perceives.

Run it as ``python benchmarks/cue_quality.py [--modes perceptual,attitude] [--out DIR]``. For
each flight and mode the whole ``fly`` pipeline runs (cueing, inverse kinematics, shaping,
computed-torque control, rings with motors) and the table gives the perceived-motion error
(:mod:`spheresim.perception`) beside a still cockpit's, their ratio, the goals of the cueing
issue (mean ratio <= 0.6, no channel above 0.9), the peak torque, current and voltage against
the machine's limits and the tracking error against the cue target.

The other aircraft (``benchmarks/cue_flights/*.toml``: a Cessna 172's steep turns and pull-ups,
a T-6 Texan II's loop and aileron roll) are flown in JSBSim by the scripted pilot of
:mod:`spheresim.sources.jsbsim_source`, written to CSV at 60 Hz with the columns a game's
exporter sends (attitude, body rates, body specific force) and read back through
``--source csv:``, as a game's recording would be.

The direction channel judges the direction of the felt force, not its size: a g change along a
fixed direction is not a tilt (``spheresim.perception.vestibular.perceived_force_direction``),
so a cockpit whose felt force pointed along the aircraft's at every instant would score 0.

Each mode's cost per sample is measured apart (:func:`cueing_step_times`): the cueing block
alone stepped over the flight, the wall and CPU time of each step (for ``mpc`` the building and
solving of its QP), their median, 99th percentile and maximum in a second table; the last lines
give them over all flights, with the machine's load (on a shared machine the wall time's tail
is other processes' time). The goal of the
model-predictive mode is a p99 of at most 5 ms, the budget of a 100 Hz sample with room for the
rest of the front end.

Written to ``--out DIR``: ``cue_quality.md`` (the tables), ``cue_quality.json`` (the rows) and
``cue_quality.png`` (:func:`plot_rows`: each flight's modes in the plane of the two ratios,
against the goals and, with ``--bound`` a ``cue_bound.json``, the bound's frontier).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path

import numpy as np

__all__ = ["cueing_step_times", "main", "plot_rows", "record_csv", "run_flight"]

_P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
#: The goals of the cueing issue (docs/fly.md).
GOAL_MEAN, GOAL_CHANNEL = 0.6, 0.9


def record_csv(maneuver: Path, path: Path, *, rate_hz: float = 60.0) -> Path:
    """Fly ``maneuver`` (a maneuver TOML) in JSBSim and write it as a game's CSV at ``rate_hz``.

    Columns: ``t, roll_deg, pitch_deg, heading_deg, p_rad_s, q_rad_s, r_rad_s, fx_m_s2, fy_m_s2,
    fz_m_s2`` (:mod:`spheresim.sources.csv_source`).
    """
    from ..sources import collect
    from ..sources.jsbsim_source import JSBSimSource

    tr = collect(JSBSimSource(maneuver, output_rate_hz=rate_hz))
    assert tr.specific_force_body_m_s2 is not None, "JSBSim reports the specific force"
    eul = np.degrees(np.asarray(tr.euler_rad))
    cols = np.column_stack([tr.t_s, eul, tr.omega_body_rad_s, tr.specific_force_body_m_s2])
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "roll_deg", "pitch_deg", "heading_deg", "p_rad_s", "q_rad_s", "r_rad_s",
                    "fx_m_s2", "fy_m_s2", "fz_m_s2"])
        w.writerows(np.round(cols, 6).tolist())
    return path


def cueing_step_times(trace, machine, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Wall time and CPU time (s) of each step of the cueing block of ``mode`` over ``trace``,
    each (N-1,): the block alone, with the machine's limits, as ``fly`` builds it. The CPU time
    (the thread's, ``time.thread_time``) leaves out the time other processes of a shared
    machine took the core; the wall time is what a real-time loop would see."""
    import time

    from ..control.shaping import AxisLimits
    from ..cueing import give_flight, make_cueing

    cue = make_cueing(mode, limits=AxisLimits.for_flight(machine))
    give_flight(cue, trace)
    t = np.asarray(trace.t_s)
    cue.reset(trace.sample(0))
    wall = np.empty(len(t) - 1)
    cpu = np.empty(len(t) - 1)
    for k in range(1, len(t)):
        s = trace.sample(k)
        t0, c0 = time.perf_counter(), time.thread_time()
        cue.step(s, t[k] - t[k - 1])
        wall[k - 1], cpu[k - 1] = time.perf_counter() - t0, time.thread_time() - c0
    return wall, cpu


def run_flight(trace, machine, mode: str) -> dict:
    """Fly ``trace`` with cueing ``mode``; the benchmark's row (a dict)."""
    from ..pipeline.fly import fly

    res = fly(trace, machine, cueing=mode)
    s = res.summary()
    q = s["cue_quality"]
    lim_i = machine.motor_array("current_limit")
    lim_v = machine.motor_array("voltage_limit")
    torque = max(s[a]["peak_torque_Nm"] / s[a]["torque_limit_Nm"] for a in ("outer", "middle",
                                                                             "inner"))
    current = max(s[a]["peak_current_A"] / lim_i[j] for j, a in enumerate(("outer", "middle",
                                                                           "inner")))
    voltage = max(s[a]["peak_voltage_V"] / lim_v[j] for j, a in enumerate(("outer", "middle",
                                                                           "inner")))
    rw, rf, mean = q["angular_velocity_ratio"], q["sf_direction_ratio"], q["mean_ratio"]
    channel = max(r for r in (rw, rf) if r is not None) if mean is not None else None
    return {
        "flight": trace.name, "mode": mode, **q,
        "worst_channel_ratio": channel,
        "goal_met": bool(mean is not None and channel is not None and mean <= GOAL_MEAN
                         and channel <= GOAL_CHANNEL),
        "peak_torque_fraction": torque, "peak_current_fraction": current,
        "peak_voltage_fraction": voltage,
        "within_limits": bool(torque <= 1.0 and current <= 1.0 and voltage <= 1.0),
        "cue_target_error_rms_deg": s["cue_target_error_rms_deg"],
        "max_tracking_error_deg": max(s[a]["max_tracking_error_deg"] for a in ("outer", "middle",
                                                                               "inner")),
        "capability_exceeded": s["capability_exceeded"],
        "wall_time_s": s["wall_time_s"],
        **_step_time_fields(*(times := cueing_step_times(trace, machine, mode))),
        "_cueing_step_times_s": times,
    }


def _step_time_fields(wall: np.ndarray, cpu: np.ndarray) -> dict:
    return {"cueing_step_p50_ms": float(np.percentile(wall, 50)) * 1e3,
            "cueing_step_p99_ms": float(np.percentile(wall, 99)) * 1e3,
            "cueing_step_max_ms": float(np.max(wall)) * 1e3,
            "cueing_step_cpu_p50_ms": float(np.percentile(cpu, 50)) * 1e3,
            "cueing_step_cpu_p99_ms": float(np.percentile(cpu, 99)) * 1e3,
            "cueing_step_cpu_max_ms": float(np.max(cpu)) * 1e3}


def _fmt(x, spec=".2f") -> str:
    return "–" if x is None else format(x, spec)


def table(rows: list[dict]) -> str:
    """The markdown table of the benchmark's rows."""
    head = ("| flight | mode | rotation err / still (°/s) | ratio | sf dir err / still (°) | ratio "
            "| mean ratio | goal | peak torque / current / voltage (of limit) "
            "| cue target err rms (°) |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        lines.append(
            f"| {r['flight']} | {r['mode']} | {_fmt(r['angular_velocity_error_deg_s'], '.1f')} / "
            f"{_fmt(r['angular_velocity_still_deg_s'], '.1f')} | "
            f"{_fmt(r['angular_velocity_ratio'])} "
            f"| {_fmt(r['sf_direction_error_deg'], '.1f')} / "
            f"{_fmt(r['sf_direction_still_deg'], '.1f')} "
            f"| {_fmt(r['sf_direction_ratio'])} "
            f"| {_fmt(r['mean_ratio'])} | {'met' if r['goal_met'] else 'missed'} "
            f"| {r['peak_torque_fraction']:.2f} / {r['peak_current_fraction']:.2f} / "
            f"{r['peak_voltage_fraction']:.2f} | {r['cue_target_error_rms_deg']:.2f} |")
    return "\n".join(lines)


def time_table(rows: list[dict]) -> str:
    """The markdown table of the cueing blocks' step times (ms) per flight and mode."""
    lines = ["| flight | mode | cueing step wall p50 / p99 / max (ms) "
             "| CPU p50 / p99 / max (ms) |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['flight']} | {r['mode']} | {r['cueing_step_p50_ms']:.2f} / "
                     f"{r['cueing_step_p99_ms']:.2f} / {r['cueing_step_max_ms']:.1f} "
                     f"| {r['cueing_step_cpu_p50_ms']:.2f} / {r['cueing_step_cpu_p99_ms']:.2f} / "
                     f"{r['cueing_step_cpu_max_ms']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line of the benchmark (module docstring)."""
    from rich.progress import Progress

    from ..cueing import CUEING_MODES, DEFAULT_CUEING
    from ..model.machine import load_machine
    from ..sources import collect, list_maneuvers, open_source

    here = Path(__file__).resolve()
    flights_dir = here.parents[3] / "benchmarks" / "cue_flights"
    ap = argparse.ArgumentParser(prog="cue_quality", description=__doc__.split("\n")[0])
    ap.add_argument("--modes", default=DEFAULT_CUEING,
                    help=f"comma-separated cueing modes (of {', '.join(CUEING_MODES)})")
    ap.add_argument("--machine", default="as-built")
    ap.add_argument("--flights", default=str(flights_dir),
                    help="folder of other aircraft's maneuver TOML files")
    ap.add_argument("--only", help="comma-separated flight names to run (default all)")
    ap.add_argument("--out", default="cue_quality_out", help="folder for CSVs and results")
    ap.add_argument("--bound", help="a cue_bound.json (benchmarks/cue_bound.py --out) whose "
                    "frontiers the ratio plot draws beside the modes")
    args = ap.parse_args(argv)
    bound = _read_bound(ap, args.bound)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for m in modes:
        if m not in CUEING_MODES:
            ap.error(f"--modes: {m!r} is not one of {', '.join(CUEING_MODES)}")
    if not Path(args.flights).is_dir():
        ap.error(f"--flights: {args.flights!r} is not a folder of maneuver TOML files (the "
                 "source checkout's benchmarks/cue_flights)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = load_machine(args.machine)
    specs: list[tuple[str, str | Path]] = [(name, f"jsbsim:{name}") for name in list_maneuvers()]
    for toml in sorted(Path(args.flights).glob("*.toml")):
        specs.append((toml.stem, toml))
    if args.only:
        keep = set(args.only.split(","))
        specs = [s for s in specs if s[0] in keep]
    rows = []
    with Progress() as bar:
        task = bar.add_task("cue quality", total=len(specs) * (len(modes) + 1))
        for name, spec in specs:
            if isinstance(spec, Path):  # another aircraft: a game's CSV at 60 Hz
                path = record_csv(spec, out / f"{name}.csv")
                trace = collect(open_source(f"csv:{path}"))
            else:
                trace = collect(open_source(spec))
            bar.advance(task)
            for mode in modes:
                rows.append(run_flight(trace, machine, mode))
                bar.advance(task)
    md = table(rows) + "\n\n" + time_table(rows)
    print(md)
    # Per mode run (the default, when it is among them, marked as such).
    met = ", ".join(
        f"{m}{' (the default)' if m == DEFAULT_CUEING else ''} "
        f"{sum(r['goal_met'] for r in rows if r['mode'] == m)}" for m in modes)
    print(f"\ngoals met, of {len(rows) // max(1, len(modes))} flights: {met}; within "
          f"torque/current/voltage limits on {sum(r['within_limits'] for r in rows)} of "
          f"{len(rows)} runs")
    for mode in modes:
        mine = [r.pop("_cueing_step_times_s") for r in rows if r["mode"] == mode]
        wall = np.concatenate([m[0] for m in mine])
        cpu = np.concatenate([m[1] for m in mine])
        f = _step_time_fields(wall, cpu)
        line = (f"{mode}: cueing step over all {len(wall)} samples, wall p50 / p99 / max "
                f"{f['cueing_step_p50_ms']:.2f} / {f['cueing_step_p99_ms']:.2f} / "
                f"{f['cueing_step_max_ms']:.1f} ms, CPU {f['cueing_step_cpu_p50_ms']:.2f} / "
                f"{f['cueing_step_cpu_p99_ms']:.2f} / {f['cueing_step_cpu_max_ms']:.1f} ms "
                f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
        print(line)
        md += "\n\n" + line
    (out / "cue_quality.md").write_text(md + "\n")
    (out / "cue_quality.json").write_text(json.dumps({"rows": rows},
                                                     indent=2))
    plot_rows(rows, out / "cue_quality.png", bound=bound)
    print(f"wrote {out / 'cue_quality.md'}, {out / 'cue_quality.json'} and "
          f"{out / 'cue_quality.png'}")
    return 0


def _read_bound(ap: argparse.ArgumentParser, path: str | None) -> dict | None:
    """The frontiers of a ``cue_bound.json`` (flight -> its points), or None; a file that is
    not one is the parser's one-line error."""
    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text())
        return {name: [(p["rotation_ratio"], p["sf_direction_ratio"]) for p in b["points"]]
                for name, b in data.items()}
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as e:
        ap.error(f"--bound: {path!r} is not a cue_bound.json of benchmarks/cue_bound.py "
                 f"({type(e).__name__}: {e})")


def plot_rows(rows: list[dict], path: Path, *, bound: dict | None = None) -> Path:
    """The ratio plane (:func:`spheresim.report.cue_quality_figures.ratio_planes`) of the
    benchmark's rows, one panel per flight, with the bound's frontier where ``bound`` (flight
    name without its source prefix -> points) has the flight."""
    from ..cueing import DEFAULT_CUEING
    from ..report.cue_quality_figures import ratio_planes

    flights: dict[str, dict] = {}
    for r in rows:
        name = r["flight"].split(":", 1)[-1]
        f = flights.setdefault(name, {"modes": {}, "frontier": (bound or {}).get(name)})
        f["modes"][r["mode"]] = (r["angular_velocity_ratio"], r["sf_direction_ratio"])
    return ratio_planes(flights, path, goal_mean=GOAL_MEAN, goal_channel=GOAL_CHANNEL,
                        default_mode=DEFAULT_CUEING)
