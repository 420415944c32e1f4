"""The plane of the two cue-quality ratios, one panel per flight: where each cueing mode lands
against the goals, a cockpit that never moves and, where it was computed, the bound of what any
cueing could reach (``benchmarks/cue_quality.py``, ``benchmarks/cue_bound.py``).

Each panel has the rotation ratio across and the force-direction ratio up
(:mod:`spheresim.perception.metrics`: 0 perfect, 1 a still cockpit). The goal region is
``rotation <= c``, ``force <= c`` and ``(rotation + force) / 2 <= m`` (the cueing issue:
``c = 0.9``, ``m = 0.6``); the caller gives ``c`` and ``m``. A point beyond the axes (attitude
mode's ratios reach 15 on the steep turns) is drawn on the edge as a triangle with its value.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from .thesis_figures import save_figure

__all__ = ["RATIO_AXIS_MAX", "goal_polygon", "ratio_plane_figure", "ratio_planes"]

#: The panels' axes end here: a ratio beyond it is drawn on the edge with its value.
RATIO_AXIS_MAX = 1.6
_MARKERS = ("o", "D", "^", "v", "P", "X", "h")  # (the square is the still cockpit's)


def goal_polygon(goal_mean: float, goal_channel: float) -> np.ndarray:
    """Vertices (K, 2) of the goal region in the (rotation, force) ratio plane: both ratios at
    most ``goal_channel`` and their mean at most ``goal_mean`` (a convex polygon,
    counter-clockwise from the origin)."""
    c, m2 = float(goal_channel), 2.0 * float(goal_mean)
    if m2 - c >= c:  # the mean's limit does not cut the square
        return np.array([[0.0, 0.0], [c, 0.0], [c, c], [0.0, c]])
    if m2 <= c:  # the mean's limit cuts both axes inside the square: a triangle
        return np.array([[0.0, 0.0], [m2, 0.0], [0.0, m2]])
    return np.array([[0.0, 0.0], [c, 0.0], [c, m2 - c], [m2 - c, c], [0.0, c]])


def ratio_planes(flights: dict[str, dict], path: Path, *, goal_mean: float,
                 goal_channel: float, default_mode: str | None = None,
                 cols: int = 4) -> Path:
    """Write :func:`ratio_plane_figure` as PNG to ``path``; returns ``path``."""
    return save_figure(ratio_plane_figure(flights, goal_mean=goal_mean,
                                          goal_channel=goal_channel,
                                          default_mode=default_mode, cols=cols), Path(path))


def ratio_plane_figure(flights: dict[str, dict], *, goal_mean: float, goal_channel: float,
                       default_mode: str | None = None, cols: int = 4) -> Figure:
    """The panels of the ratio plane, one per flight and one for the legend, in this order.

    Parameters
    ----------
    flights : dict
        Flight name -> ``{"modes": {mode: (rotation_ratio, force_ratio)}, "frontier":
        [(rotation_ratio, force_ratio), ...] or None, "title": str (optional)}``. A ratio of
        None (a channel the flight has no data for) leaves that mode out of the panel.
    goal_mean, goal_channel : float
        The goals (module docstring).
    default_mode : str, optional
        The mode drawn as a large star (the default cueing).
    cols : int
        Panels per row.
    """
    modes: list[str] = []
    for f in flights.values():
        modes += [m for m in f["modes"] if m not in modes]
    style = {m: ("*", 12) if m == default_mode else (_MARKERS[i % len(_MARKERS)], 6)
             for i, m in enumerate(modes)}
    n = len(flights)
    rows = max(1, (n + cols) // cols)  # one panel more than the flights: the legend's
    fig = Figure(figsize=(3.2 * cols, 3.0 * rows))
    poly = goal_polygon(goal_mean, goal_channel)
    top = RATIO_AXIS_MAX
    any_frontier = False
    for k, (name, f) in enumerate(flights.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        ax.fill(poly[:, 0], poly[:, 1], color="tab:green", alpha=0.2)
        if f.get("frontier"):
            any_frontier = True
            r, s = np.asarray(f["frontier"], dtype=float).T
            ax.plot(r, s, "-", color="0.4", lw=1.2)
        ax.plot(1, 1, "ks", ms=5, mfc="none")
        for i, (mode, (r, s)) in enumerate(f["modes"].items()):
            if r is None or s is None:
                continue
            marker, size = style[mode]
            color = f"C{modes.index(mode)}"
            if r <= top and s <= top:
                ax.plot(r, s, marker, ms=size, color=color)
            else:  # on the edge, pointing the way it lies, with its value
                rc, sc = min(r, top), min(s, top)
                ax.plot(rc, sc, ">" if s <= top else "^", ms=7, color=color, clip_on=False)
                right = rc < 0.5 * top  # the value on the side with room for it
                ax.annotate(f"{r:.1f} / {s:.1f}", (rc, sc), fontsize=6, color=color,
                            xytext=(5 if right else -5, -9 - 7 * i),
                            textcoords="offset points", ha="left" if right else "right")
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_title(f.get("title", name), fontsize=8)
        ax.set_xlabel("rotation ratio", fontsize=8)
        ax.set_ylabel("force-direction ratio", fontsize=8)
        ax.tick_params(labelsize=7)
    # The legend in a panel of its own, where it hides no point.
    handles: list[Artist] = [Patch(color="tab:green", alpha=0.2, label="goals")]
    if any_frontier:
        handles.append(Line2D([], [], color="0.4", lw=1.2, label="bound: best any cueing"))
    handles.append(Line2D([], [], ls="", marker="s", mfc="none", color="k",
                          label="cockpit that never moves"))
    handles += [Line2D([], [], ls="", marker=style[m][0], ms=style[m][1], color=f"C{i}",
                       label=m + (" (default)" if m == default_mode else ""))
                for i, m in enumerate(modes)]
    spare = fig.add_subplot(rows, cols, n + 1)
    spare.axis("off")
    spare.legend(handles=handles, fontsize=8, loc="center")
    return fig
