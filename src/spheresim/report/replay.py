"""Plots of a run log (``spheresim replay LOG --out DIR``).

Figures (PNG): ``angles.png`` the joint angles (reference and actual, deg) over the source's
attitude (pitch over theta, heading over psi, roll over phi, as the attitude cueing maps them
for small angles), with the supervisor's states shaded; ``states.png`` the state and the
reference mode over time, with the transitions; ``drive.png`` the currents and the commanded
voltages against their limits (when the log's events carry them); ``model.png`` (a run with a
real drive) the torque on each ring the machine file does not explain, against the e-stop
threshold of the momentum observer; ``timing.png`` the compute time per tick. ``replay.json``
summarises the log.

Where the run had a live source, the plots of ``spheresim fly`` (``aircraft_vs_cockpit.png``,
``tracking.png``, ``effort.png``, and what the pilot perceives: ``perception.png``,
``felt_force.png``) are made as well, by fly's own functions, from the log's rows at which a
new source sample was played while engaged (the source's time base, as in ``fly``:
:func:`~spheresim.runtime.log_flight.flight_of_log`), with the machine, cueing and controller
recorded in the log's ``run_start`` event and the aircraft's body rates and specific force from
the log's source columns. ``replay.json`` carries the cue-quality metric of those rows
(``cue_quality``, the figure ``spheresim run`` reports).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..runtime.log import LogData, read_log

__all__ = ["replay"]

_STATE_COLOURS = {"idle": "#dddddd", "homing": "#cfe2ff", "ready": "#d1e7dd",
                  "engaged": "#ffffff", "parking": "#fff3cd", "parked": "#e2e3e5",
                  "fault": "#f8d7da", "estop": "#f5c2c7"}


def _spans(t: np.ndarray, labels: np.ndarray):
    """(start, end, label) runs of equal labels."""
    out: list[tuple[float, float, str]] = []
    if len(t) == 0:
        return out
    k0 = 0
    for k in range(1, len(t) + 1):
        if k == len(t) or labels[k] != labels[k0]:
            out.append((float(t[k0]), float(t[min(k, len(t) - 1)]), str(labels[k0])))
            k0 = k
    return out


def _unwrap_deg(a: np.ndarray) -> np.ndarray:
    """An angle series (deg) without its +-180/360 deg wraps (NaN before the first sample)."""
    out = np.array(a, dtype=float)
    ok = np.isfinite(out)
    if ok.any():
        u = np.degrees(np.unwrap(np.radians(out[ok])))
        out[ok] = u - 360.0 * np.round(u[0] / 360.0)  # start within +-180 deg
    return out


def _nanmax_abs(a: np.ndarray) -> float | None:
    """Largest finite ``|a|``, or None when there is none."""
    a = np.abs(np.asarray(a, dtype=float))
    a = a[np.isfinite(a)]
    return float(a.max()) if len(a) else None


def replay(log: str | Path | LogData, out_dir: str | Path, *,
           log_path: str | Path | None = None) -> dict:
    """Plot a run log into ``out_dir``; returns a summary with the file names.

    Parameters
    ----------
    log : path or LogData
        The tick log (its event log beside it), or one already read by
        :func:`~spheresim.runtime.log.read_log`. A log cut off by a crash is plotted up to its
        last complete row.
    out_dir : path
        Where the figures and ``replay.json`` go (created).
    log_path : path, optional
        The log's file name for the summary, when ``log`` is a ``LogData``.

    Raises
    ------
    InputError
        The file is not a tick log, is empty or holds no complete row (see ``read_log``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(log, LogData):
        log_path = log_path if log_path is not None else "(log)"
    else:
        log_path = log
        log = read_log(log)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = log.t
    spans = _spans(t, log.state)
    files = {}

    def shade(ax):
        for a, b, s in spans:
            ax.axvspan(a, b, color=_STATE_COLOURS.get(s, "#ffffff"), alpha=0.6, lw=0)

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 8))
    pairs = (("theta", "source_pitch_deg", "pitch"), ("psi", "source_heading_deg", "heading"),
             ("phi", "source_roll_deg", "roll"))
    for ax, (j, src, name) in zip(axes, pairs):
        shade(ax)
        ax.plot(t, np.degrees(log[f"{j}_ref_rad"]), lw=1.0, label=f"{j} reference")
        ax.plot(t, np.degrees(log[f"{j}_rad"]), lw=1.0, ls="--", label=f"{j} actual")
        ax.plot(t, _unwrap_deg(log[src]), lw=0.8, alpha=0.7, label=f"aircraft {name}")
        ax.set_ylabel("deg")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("joint angles and the source's attitude (shading: supervisor state)")
    fig.tight_layout()
    fig.savefig(out / "angles.png", dpi=110)
    plt.close(fig)
    files["angles"] = "angles.png"

    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(11, 5))
    states = list(dict.fromkeys(["idle", "homing", "ready", "engaged", "parking", "parked",
                                 "fault", "estop", *[str(s) for s in log.state]]))
    y = np.array([states.index(str(s)) for s in log.state]) if len(log) else np.array([])
    a1.step(t, y, where="post")
    a1.set_yticks(range(len(states)), states)
    a1.grid(alpha=0.3)
    for tr_t, _frm, _to, _reason in log.transitions():
        a1.axvline(tr_t, color="k", lw=0.5, alpha=0.4)
    a1.set_title("supervisor state")
    modes = list(dict.fromkeys(str(m) for m in log.mode))
    ym = np.array([modes.index(str(m)) for m in log.mode]) if len(log) else np.array([])
    a2.step(t, ym, where="post", color="tab:orange")
    a2.set_yticks(range(len(modes)), modes)
    a2.grid(alpha=0.3)
    a2.set_title("reference mode")
    a2.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "states.png", dpi=110)
    plt.close(fig)
    files["states"] = "states.png"

    limits = next((e.get("limits") for e in log.events if e.get("kind") == "run_start"), None)
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(11, 6))
    for ax_name in ("outer", "middle", "inner"):
        a1.plot(t, log[f"i_{ax_name}_A"], lw=0.8, label=ax_name)
        a2.plot(t, log[f"v_{ax_name}_V"], lw=0.8, label=ax_name)
    if limits:
        for val in (limits.get("current_A") or [])[:1]:
            if val is not None:
                for s in (-1, 1):
                    a1.axhline(s * val, color="r", lw=0.6, ls=":")
        for val in (limits.get("voltage_V") or [])[:1]:
            if val is not None:
                for s in (-1, 1):
                    a2.axhline(s * val, color="r", lw=0.6, ls=":")
    a1.set_ylabel("current (A)")
    a2.set_ylabel("command (V)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "drive.png", dpi=110)
    plt.close(fig)
    files["drive"] = "drive.png"

    if any(np.isfinite(log[f"residual_{a}_Nm"]).any() for a in ("outer", "middle", "inner")):
        _model_plot(plt, log, t, shade, out / "model.png")
        files["model"] = "model.png"

    fig, ax = plt.subplots(figsize=(11, 3))
    ax.plot(t, log["tick_us"], lw=0.5)
    ax.set_ylabel("tick compute (µs)")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=110)
    plt.close(fig)
    files["timing"] = "timing.png"

    from ..runtime.log_flight import cue_quality_of_log

    cue_quality = cue_quality_of_log(log)
    try:
        fly_files, fly_note = _fly_plots(log, out)
    except Exception as exc:  # the runtime plots above stand on their own
        fly_files, fly_note = {}, f"fly plots skipped: {exc!r}"[:300]
    files.update(fly_files)

    end = next((e.get("report") for e in reversed(log.events) if e.get("kind") == "run_end"),
               None)
    summary = {
        "log": str(log_path),
        "ticks": len(log),
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "final_state": str(log.state[-1]) if len(log) else None,
        "transitions": log.transitions(),
        "rejected_packets": sum(1 for e in log.events if e.get("kind") == "rejected"),
        "max_abs_rate_rad_s": {j: _nanmax_abs(log[f"{j}_dot_rad_s"])
                               for j in ("theta", "psi", "phi")},
        "report": end,
        "cut_off": end is None,
        "missing_columns": log.missing_columns,
        "skipped_rows": log.skipped_rows,
        "fly_plots": fly_note,
        "cue_quality": cue_quality,
        "files": files,
    }
    (out / "replay.json").write_text(json.dumps(summary, indent=2, default=str))
    files["summary"] = "replay.json"
    return summary


def _model_plot(plt, log, t, shade, path: Path) -> None:
    """The torque the machine file does not explain, per ring, against the e-stop threshold
    (the momentum observer's, from the ``run_start`` event), with the e-stop marked."""
    start: dict = next((e for e in log.events if e.get("kind") == "run_start"), {})
    limit = start.get("model_residual_limit_nm") or [None] * 3
    estop = next((tr_t for tr_t, _frm, to, _reason in log.transitions() if to == "estop"), None)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 7))
    for ax, ring, lim in zip(axes, ("outer", "middle", "inner"), limit, strict=True):
        shade(ax)
        ax.plot(t, log[f"residual_{ring}_Nm"], lw=0.9, label=f"{ring} ring")
        if lim is not None:
            for sign in (-1, 1):
                ax.axhline(sign * lim, color="r", lw=0.7, ls=":",
                           label="e-stop threshold" if sign > 0 else None)
        if estop is not None:
            ax.axvline(estop, color="k", lw=0.8, ls="--", label="e-stop")
        ax.set_ylabel("N·m")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("torque the machine file does not explain (momentum observer; shading: "
                      "supervisor state)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fly_plots(log, out: Path) -> tuple[dict, str]:
    """The ``spheresim fly`` plots of the engaged part of a log (perception ones included)."""
    from ..runtime.log_flight import flight_of_log

    res, note = flight_of_log(log)
    if res is None:
        return {}, f"fly plots skipped: {note}"
    from .fly_figures import plot_all

    return plot_all(res, out), note
