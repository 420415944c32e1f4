"""Tuning of a cueing mode's parameters on the cue-quality flights, fast: the cueing block alone.

``python benchmarks/cue_tuning.py --grid '{"onset_scale": [0.3, 1.0], ...}' [--mode perceptual]``
runs the cueing block over every flight of the cue-quality benchmark
(:mod:`spheresim.bench.cue_quality`: the library maneuvers and the other aircraft's 60 Hz CSV
flights) for every point of the grid, takes the cue target one sample late as the cockpit's
motion (the rings follow it to 0.05-0.6 deg, one sample behind: ``--delay-samples``, default 1;
so scored, the 11 flights' ratios are the pipeline's to 0.01 with the defaults, docs/fly.md)
and scores it with the cue-quality metric
(:mod:`spheresim.perception.metrics`). It prints, best first, each point's mean ratio over the
flights, its worst flight's and the goals met, and writes them to ``DIR/cue_tuning.json``.
This is how the ``[perceptual]`` defaults were chosen (``defaults.toml`` says on which grid);
the whole pipeline's figures, with the rings and motors, are the cue-quality benchmark's.
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .cue_quality import GOAL_CHANNEL, GOAL_MEAN

__all__ = ["cue_target_quality", "flights", "main", "tune"]

_P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def flights(out: Path, *, flights_dir: Path) -> dict[str, Any]:
    """The cue-quality benchmark's flights as traces, by name (the CSV ones recorded in ``out``)."""
    from ..sources import collect, list_maneuvers, open_source
    from .cue_quality import record_csv

    traces = {name: collect(open_source(f"jsbsim:{name}")) for name in list_maneuvers()}
    for toml in sorted(flights_dir.glob("*.toml")):
        path = record_csv(toml, out / f"{toml.stem}.csv")
        traces[toml.stem] = collect(open_source(f"csv:{path}"))
    return traces


def cue_target_quality(trace: Any, machine: Any, block: Any, *, delay_samples: int = 1):
    """The cue-quality metric of ``block``'s cue targets over ``trace`` (a ``CueQuality``):
    the cockpit taken to be where the cueing asks, at the angular velocity it asks,
    ``delay_samples`` samples later (at the first sample's target before that).

    The default, one sample, is the pipeline's own delay: the shaper lands on a sample's target
    at the next sample (``spheresim.pipeline.front``), so the rings are one sample behind the
    cue target. On turbulence that delay alone costs the rotation channel 0.18 -> 0.56 (the
    pipeline: 0.57), on the other flights at most 0.04; so scored, the 11 flights' ratios are
    the pipeline's to 0.01 (docs/fly.md). 0: the cue target itself."""
    from ..cueing import give_flight
    from ..perception.metrics import cockpit_specific_force_I, cue_quality

    t = np.asarray(trace.t_s, dtype=float)
    if not (isinstance(delay_samples, int) and 0 <= delay_samples < max(1, len(t))):
        raise InputError(f"delay_samples = {delay_samples!r}; expected an integer from 0 to "
                         f"{max(0, len(t) - 1)} (samples)")
    R = np.empty((len(t), 3, 3))
    w = np.empty((len(t), 3))
    give_flight(block, trace)
    for i, s in enumerate(trace):
        tg = block.reset(s) if i == 0 else block.step(s, float(t[i] - t[i - 1]))
        R[i], w[i] = tg.R_BI, tg.omega_I_rad_s
    if delay_samples:
        d = delay_samples
        R = np.concatenate([np.repeat(R[:1], d, 0), R[:-d]])
        w = np.concatenate([np.repeat(w[:1], d, 0), w[:-d]])
    f_c = cockpit_specific_force_I(t, R, w, head_offset_m=np.array(machine.head_offset, float),
                                   gravity_m_s2=machine.gravity)
    f_a = trace.specific_force_body_m_s2
    return cue_quality(t, aircraft_omega_I=np.asarray(trace.omega_body_rad_s) @ _P.T,
                       aircraft_sf_I=None if f_a is None else np.asarray(f_a) @ _P.T,
                       cockpit_omega_I=w, cockpit_sf_I=f_c, gravity_m_s2=machine.gravity)


def tune(mode: str, grid: dict[str, list[float]], traces: dict[str, Any], machine: Any,
         *, progress: Any = None, delay_samples: int = 1) -> list[dict[str, Any]]:
    """Score every point of ``grid`` (keys of the mode's parameter table, lists of values) by
    :func:`cue_target_quality` (``delay_samples`` late); returns one dict per point:
    ``params``, ``mean_ratio`` (over the flights), ``worst_flight`` (its largest mean ratio),
    ``goals_met`` and per-flight ``ratios`` (rotation, force)."""
    from ..control.shaping import AxisLimits
    from ..cueing import PARAMS_SECTION, load_cueing_params, make_cueing

    base = load_cueing_params()
    table = PARAMS_SECTION[mode]
    limits = AxisLimits.for_flight(machine)
    keys = list(grid)
    rows = []
    for values in itertools.product(*(grid[k] for k in keys)):
        point = dict(zip(keys, values, strict=True))
        params = replace(base, **{table: replace(getattr(base, table), **point)})
        per = {}
        for name, trace in traces.items():
            q = cue_target_quality(trace, machine, make_cueing(mode, params, limits=limits),
                                   delay_samples=delay_samples)
            per[name] = (q.angular_velocity_ratio, q.sf_direction_ratio, q.mean_ratio)
            if progress is not None:
                progress()
        means = [m for _, _, m in per.values() if m is not None]
        met = sum(m is not None and m <= GOAL_MEAN and max(r for r in (a, b) if r is not None)
                  <= GOAL_CHANNEL for a, b, m in per.values())
        rows.append({"params": point, "mean_ratio": float(np.mean(means)),
                     "worst_flight": float(np.max(means)), "goals_met": met, "ratios": per})
    rows.sort(key=lambda r: r["mean_ratio"])
    return rows


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from ..cueing import CUEING_MODES, DEFAULT_CUEING
    from ..model.machine import load_machine

    here = Path(__file__).resolve()
    ap = argparse.ArgumentParser(prog="cue_tuning", description=__doc__.split("\n")[0])
    ap.add_argument("--mode", default=DEFAULT_CUEING, choices=CUEING_MODES)
    ap.add_argument("--grid", required=True,
                    help='JSON object: parameter key -> list of values, e.g. '
                         '\'{"onset_scale": [0.3, 1.0]}\'')
    ap.add_argument("--machine", default="as-built")
    ap.add_argument("--flights", default=str(here.parents[3] / "benchmarks" / "cue_flights"))
    ap.add_argument("--out", default="cue_tuning_out")
    ap.add_argument("--delay-samples", type=int, default=1,
                    help="score the cue targets this many samples late (1: as the rings fly "
                         "them; 0: the cue targets themselves)")
    args = ap.parse_args(argv)
    if args.delay_samples < 0:
        ap.error(f"--delay-samples: {args.delay_samples} is negative; expected 0 or more "
                 "samples")
    try:
        grid = json.loads(args.grid)
        ok = isinstance(grid, dict) and all(isinstance(v, list) and v for v in grid.values())
    except json.JSONDecodeError:
        ok = False
    if not ok:
        ap.error(f"--grid: {args.grid!r} is not a JSON object of non-empty lists")
    if not Path(args.flights).is_dir():
        ap.error(f"--flights: {args.flights!r} is not a folder of maneuver TOML files")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = load_machine(args.machine)
    traces = flights(out, flights_dir=Path(args.flights))
    n = len(traces) * int(np.prod([len(v) for v in grid.values()]))
    try:
        with Progress() as bar:
            task = bar.add_task("cue tuning", total=n)
            rows = tune(args.mode, grid, traces, machine,
                        progress=lambda: bar.advance(task), delay_samples=args.delay_samples)
    except TypeError as e:  # an unknown key of the mode's table
        ap.error(f"--grid: {e}")
    tab = Table(title=f"{args.mode}: mean ratio over {len(traces)} flights (best first)")
    for col in ("params", "mean ratio", "worst flight", "goals met"):
        tab.add_column(col)
    for r in rows:
        tab.add_row(json.dumps(r["params"]), f"{r['mean_ratio']:.3f}",
                    f"{r['worst_flight']:.2f}", f"{r['goals_met']} / {len(traces)}")
    Console().print(tab)
    (out / "cue_tuning.json").write_text(json.dumps(rows, indent=2))
    return 0
