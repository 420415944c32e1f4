"""The flight a run log holds, as ``spheresim fly``'s result, and its cue-quality metric.

``spheresim run`` reports, and ``spheresim replay`` plots, what the pilot perceives with fly's
own functions: this module turns the engaged part of a tick log into a
:class:`~spheresim.pipeline.flight_result.FlyResult`, and the metric is
:func:`spheresim.perception.cue_quality_of_flight` of it (``perception.metrics.cue_quality``,
the one implementation fly uses too).

Which rows
    The ticks that played a newly accepted source sample (``source_t_s`` changed) while the
    supervisor was ``engaged`` (soft start, live; a hold brings no new sample): homing, ready
    and parking are not flying the source. One row per sample is the source's own time base,
    as in ``fly``; on each, the cockpit is what the drive measured on that tick and the time
    is the loop time. So the live chain's latency (the reference reaches a sample's target one
    sample interval plus the 5 ms jitter margin after its arrival) counts in the metric, as
    the pilot feels it; so does the soft start that blends from home onto the flight.
The aircraft
    Body rates and body-axis specific force from the log's source columns
    (:data:`~spheresim.runtime.log.SOURCE_COLUMNS`), the sample's own values. A log written
    before they were logged gets rates derived from its attitude
    (:func:`~spheresim.sources.csv_source.body_rates_from_orientation`); the specific-force
    channel is ``None`` unless every selected row has a finite specific force (the source gave
    none, as ``fly`` says for such a source).
The cockpit
    Its angular velocity from the logged joint angles and rates through the velocity Jacobian
    (:func:`~spheresim.model.kinematics.velocity_jacobians`); its felt force at the pilot's
    head from :func:`~spheresim.perception.cockpit_specific_force_I` with the machine's
    ``pilot.head_offset`` (both inside ``FlyResult``/``flight_signals``, as for ``fly``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .log import LogData

if TYPE_CHECKING:
    from ..model.machine import Machine
    from ..pipeline.flight_result import FlyResult

__all__ = ["CUE_QUALITY_KEYS", "cue_quality_of_log", "describe_cue_quality", "flight_of_log",
           "read_engaged_samples"]

#: The keys of the metric (``perception.CueQuality``), as in fly's summary.
CUE_QUALITY_KEYS = ("angular_velocity_error_deg_s", "angular_velocity_still_deg_s",
                    "angular_velocity_ratio", "sf_direction_error_deg", "sf_direction_still_deg",
                    "sf_direction_ratio", "mean_ratio")

#: Fewest samples the metric is computed on (the vestibular filters and the angular
#: acceleration by central differences need a few).
_MIN_SAMPLES = 3


def read_engaged_samples(path: str | Path) -> LogData:
    """The rows of a tick log the metric uses (module docstring), and its events.

    ``spheresim run`` reads its log with this after the run instead of
    :func:`~spheresim.runtime.log.read_log`: one pass over the file that keeps only the rows
    that played a new source sample while engaged (a few per cent of the ticks: the source's
    rate over the loop's), so an hours-long session at 1 kHz is read in bounded memory
    (``read_log`` holds every row as text first). Torn or short rows are skipped, as there.

    Raises
    ------
    InputError
        The file cannot be read or is not a tick log (no ``t_s``, ``state``, ``mode``,
        ``source_t_s`` columns); the message names the file.
    """
    import csv
    import json

    from ..errors import InputError
    from .log import COLUMNS, events_path_for

    path = Path(path)
    kept: list[list[str]] = []
    skipped = 0
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, None) or []]
            need = [c for c in ("t_s", "state", "mode", "source_t_s") if c not in header]
            if need:
                raise InputError(f"{path}: not a tick log of spheresim run --log: no column(s) "
                                 f"{', '.join(need)}")
            n = len(header)
            k_state, k_src = header.index("state"), header.index("source_t_s")
            prev = math.nan
            for row in reader:
                if len(row) != n:
                    skipped += 1
                    continue
                try:
                    st = float(row[k_src]) if row[k_src] else math.nan
                except ValueError:
                    skipped += 1
                    continue
                if row[k_state] == "engaged" and math.isfinite(st) and st != prev:
                    kept.append(row)
                prev = st
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: cannot read the run log ({exc})") from None
    cols: dict[str, np.ndarray] = {}
    for k, name in enumerate(header):
        if name in ("state", "mode"):
            continue
        vals = []
        for r in kept:
            try:
                vals.append(float(r[k]) if r[k] != "" else math.nan)
            except ValueError:
                vals.append(math.nan)
        cols[name] = np.array(vals, dtype=float)
    missing = [c for c in COLUMNS if c not in header]
    for name in missing:
        if name not in ("state", "mode"):
            cols[name] = np.full(len(kept), math.nan)
    events: list[dict] = []
    ep = events_path_for(path)
    if ep.exists():
        with open(ep, encoding="utf-8", errors="replace") as eh:
            for line in eh:
                try:
                    events.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    return LogData(columns=cols,
                   state=np.array([r[header.index("state")] for r in kept], dtype=object),
                   mode=np.array([r[header.index("mode")] for r in kept], dtype=object),
                   events=events, missing_columns=missing, skipped_rows=skipped)


def _engaged_sample_rows(log: LogData) -> np.ndarray:
    """Indices of the rows that played a new source sample while engaged."""
    st = log["source_t_s"]
    ok = np.isfinite(st) & np.isin(log.state, ["engaged"])
    return np.flatnonzero(ok & np.r_[True, st[1:] != st[:-1]])


def flight_of_log(log: LogData, *, machine: Machine | None = None
                  ) -> tuple[FlyResult | None, str]:
    """The engaged part of a run log as a ``FlyResult`` (module docstring), and a note.

    Parameters
    ----------
    log : LogData
        A tick log read by :func:`~spheresim.runtime.log.read_log`.
    machine : Machine, optional
        The machine flown; default the one the log's ``run_start`` event names.

    Returns
    -------
    (FlyResult or None, str)
        None (and why) when the log holds fewer than 3 source samples while engaged or names
        no machine; else the result and a note (how many samples; how the rates were got).
    """
    from ..model.kinematics import orientation
    from ..model.machine import load_machine
    from ..model.plant import Plant
    from ..pipeline.flight_result import FlyResult
    from ..sources.base import FlightTrace, euler321_to_R
    from ..sources.csv_source import body_rates_from_orientation

    start = next((e for e in log.events if e.get("kind") == "run_start"), {})
    new = _engaged_sample_rows(log)
    if len(new) < _MIN_SAMPLES:
        return None, f"fewer than {_MIN_SAMPLES} source samples while engaged ({len(new)})"
    if machine is None:
        name = start.get("machine")
        if not name:
            return None, "the log names no machine (no run_start event)"
        machine = load_machine(name)

    def cols(*names):
        return np.c_[tuple(log[n][new] for n in names)]

    t = log.t[new]
    eul = np.radians(cols("source_roll_deg", "source_pitch_deg", "source_heading_deg"))
    R_nb = euler321_to_R(eul[:, 0], eul[:, 1], eul[:, 2])
    w = cols("source_p_rad_s", "source_q_rad_s", "source_r_rad_s")
    note = f"{len(new)} source samples while engaged"
    if not np.all(np.isfinite(w)):
        # On the source's own time stamps, not the tick times at which they were played (the
        # pacing jitter of a tick or two would be 10-20 % of a 100-Hz interval), unless a
        # restarted simulator sent its time backwards.
        ts = log["source_t_s"][new]
        w = body_rates_from_orientation(ts if np.all(np.diff(ts) > 0) else t, R_nb)
        note += "; body rates derived from the logged attitude (the log has no source rates)"
    f = cols("source_fx_m_s2", "source_fy_m_s2", "source_fz_m_s2")
    if not np.all(np.isfinite(f)):
        f = None
        note += "; the source gives no specific force"
    trace = FlightTrace(t_s=t, R_nb=R_nb, euler_rad=eul, omega_body_rad_s=w,
                        specific_force_body_m_s2=f, name=str(start.get("source", "run log")))
    q_target = cols("theta_target_rad", "psi_target_rad", "phi_target_rad")
    x = cols("theta_rad", "psi_rad", "phi_rad", "theta_dot_rad_s", "psi_dot_rad_s",
             "phi_dot_rad_s", "i_outer_A", "i_middle_A", "i_inner_A")
    plant = Plant.from_machine(machine)
    res = FlyResult(trace=trace, machine=machine, cueing=str(start.get("cueing", "?")),
                    controller=str(start.get("controller", "?")),
                    target_R_BI=np.array([orientation(q) for q in q_target]),
                    q_target=q_target, q_ref=cols("theta_ref_rad", "psi_ref_rad", "phi_ref_rad"),
                    qd_ref=cols("theta_dot_ref_rad_s", "psi_dot_ref_rad_s", "phi_dot_ref_rad_s"),
                    x=x, v=cols("v_outer_V", "v_middle_V", "v_inner_V"),
                    shaft_torque=plant.motors.shaft_torque(x[:, 6:9]),
                    capability_exceeded=np.zeros((len(new), 3), dtype=bool))
    return res, note


def cue_quality_of_log(log: LogData, *, machine: Machine | None = None) -> dict:
    """The cue-quality metric of a run log, as ``run --json`` and ``replay.json`` report it.

    Returns
    -------
    dict
        The keys of fly's ``cue_quality`` (:data:`CUE_QUALITY_KEYS`: deg/s, deg, ratios
        without unit; the specific-force ones None when the source gives no specific force),
        ``samples`` (source samples it is computed on) and ``note`` (the rows it is computed
        on, or why it is not: then every metric key is None). Never raises for a log that
        cannot give it: the run's report must not be lost to its metric.
    """
    from ..errors import SpheresimError
    from ..perception import cue_quality_of_flight

    out: dict = dict.fromkeys(CUE_QUALITY_KEYS)
    try:
        res, note = flight_of_log(log, machine=machine)
        if res is not None:
            out.update(cue_quality_of_flight(res).as_dict())
            out["samples"] = len(res.t)
        else:
            out["samples"] = 0
            note = f"not computed: {note}"
    except (SpheresimError, ValueError, np.linalg.LinAlgError) as exc:
        out["samples"] = 0
        note = f"not computed: {exc}"[:300]
    out["note"] = note
    for k in CUE_QUALITY_KEYS:  # JSON has no NaN
        v = out[k]
        if v is not None and not math.isfinite(v):
            out[k] = None
    return out


def describe_cue_quality(cq: dict) -> str:
    """One line for a text summary: the simulator's error / the still cockpit's (ratio) per
    channel, and the mean ratio."""
    if cq.get("angular_velocity_error_deg_s") is None:
        return f"perceived error vs a still cockpit: {cq.get('note', 'not computed')}"

    def r(x, fmt=".2f"):
        return "-" if x is None else format(x, fmt)

    sf = (f"felt-force direction {r(cq['sf_direction_error_deg'], '.1f')} / "
          f"{r(cq['sf_direction_still_deg'], '.1f')} deg (ratio {r(cq['sf_direction_ratio'])})"
          if cq.get("sf_direction_error_deg") is not None
          else "felt-force direction - (the source gives no specific force)")
    return (f"perceived error vs a still cockpit: rotation "
            f"{cq['angular_velocity_error_deg_s']:.1f} / "
            f"{cq['angular_velocity_still_deg_s']:.1f} deg/s (ratio "
            f"{r(cq['angular_velocity_ratio'])}), {sf}; mean ratio {r(cq['mean_ratio'])} "
            f"({cq.get('samples', 0)} source samples while engaged)")
