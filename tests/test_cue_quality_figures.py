"""The cue-quality ratio plane (report.cue_quality_figures) and the benchmark's use of it."""

import argparse
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.path import Path as MplPath

from spheresim.bench.cue_quality import GOAL_CHANNEL, GOAL_MEAN, _read_bound, plot_rows
from spheresim.report.cue_quality_figures import (
    RATIO_AXIS_MAX,
    goal_polygon,
    ratio_plane_figure,
)


@settings(max_examples=300, deadline=None)
@given(r=st.floats(0.0, 1.6), s=st.floats(0.0, 1.6),
       goals=st.sampled_from([(GOAL_MEAN, GOAL_CHANNEL), (0.5, 0.9), (0.4, 0.9), (0.9, 0.8),
                              (0.3, 0.9)]))
def test_the_goal_region_is_the_goals_inequalities(r, s, goals):
    """A point lies in the drawn region exactly when both ratios are at most the channel's
    goal and their mean at most the mean's (the three shapes: square, pentagon, triangle)."""
    m, c = goals
    margin = min(r, s, abs(r - c), abs(s - c), abs(0.5 * (r + s) - m))  # (the axes: edges too)
    if margin < 1e-6:  # on an edge: either answer is right
        return
    inside = MplPath(goal_polygon(m, c)).contains_point((r, s))
    assert inside == (r <= c and s <= c and 0.5 * (r + s) <= m)


def _points(ax):
    """(x, y) of every single-point line of a panel."""
    return [(float(ln.get_xdata()[0]), float(ln.get_ydata()[0])) for ln in ax.get_lines()
            if len(ln.get_xdata()) == 1]


def test_each_mode_is_drawn_where_its_ratios_are_and_beyond_the_axes_on_the_edge():
    flights = {
        "loop": {"modes": {"perceptual": (0.97, 0.69), "attitude": (0.2, 6.5)},
                 "frontier": [(0.3, 1.4), (0.7, 0.45), (1.1, 0.25)]},
        "steep": {"modes": {"perceptual": (0.94, 0.27), "attitude": (15.05, 29.9)}},
    }
    fig = ratio_plane_figure(flights, goal_mean=GOAL_MEAN, goal_channel=GOAL_CHANNEL,
                             default_mode="perceptual")
    axes = fig.get_axes()
    assert len(axes) == 3  # a panel per flight and the legend's
    loop, steep, legend = axes
    assert loop.get_title() == "loop" and steep.get_title() == "steep"
    pts = _points(loop)
    assert (1.0, 1.0) in pts  # the still cockpit
    assert (0.97, 0.69) in pts
    assert (0.2, RATIO_AXIS_MAX) in pts  # 6.5 is beyond the axes: on the top edge
    assert any("0.2 / 6.5" in t.get_text() for t in loop.texts)  # with its value
    frontier = [ln for ln in loop.get_lines() if len(ln.get_xdata()) == 3]
    assert len(frontier) == 1
    np.testing.assert_allclose(frontier[0].get_xydata(), flights["loop"]["frontier"])
    assert (RATIO_AXIS_MAX, RATIO_AXIS_MAX) in _points(steep)
    assert not [ln for ln in steep.get_lines() if len(ln.get_xdata()) > 1]  # no frontier
    labels = [t.get_text() for t in legend.get_legend().get_texts()]
    assert labels == ["goals", "bound: best any cueing", "cockpit that never moves",
                      "perceptual (default)", "attitude"]


def test_the_benchmark_plots_its_rows_with_the_bound_of_each_flight(tmp_path):
    rows = [{"flight": "jsbsim:loop", "mode": "perceptual", "angular_velocity_ratio": 0.97,
             "sf_direction_ratio": 0.69},
            {"flight": "jsbsim:loop", "mode": "mpc", "angular_velocity_ratio": 0.84,
             "sf_direction_ratio": 0.94},
            {"flight": "csv:c172x-pull-ups", "mode": "perceptual",
             "angular_velocity_ratio": 0.6, "sf_direction_ratio": 1.05}]
    bound_file = tmp_path / "cue_bound.json"
    bound_file.write_text(json.dumps({"loop": {"points": [
        {"rotation_ratio": 0.3, "sf_direction_ratio": 1.4},
        {"rotation_ratio": 0.7, "sf_direction_ratio": 0.45}]}}))
    ap = argparse.ArgumentParser()
    bound = _read_bound(ap, str(bound_file))
    assert bound == {"loop": [(0.3, 1.4), (0.7, 0.45)]}
    out = plot_rows(rows, tmp_path / "cue_quality.png", bound=bound)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("content", ["not json", json.dumps({"loop": {"no": "points"}}),
                                     json.dumps([1, 2])])
def test_a_file_that_is_not_a_bound_is_a_one_line_error(tmp_path, capsys, content):
    path = tmp_path / "b.json"
    path.write_text(content)
    with pytest.raises(SystemExit) as e:
        _read_bound(argparse.ArgumentParser(prog="cue_quality"), str(path))
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--bound" in err and str(path) in err and "cue_bound.json" in err
    with pytest.raises(SystemExit):
        _read_bound(argparse.ArgumentParser(prog="cue_quality"), str(tmp_path / "missing"))
