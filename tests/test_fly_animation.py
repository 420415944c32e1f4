"""The rings' animation of ``spheresim fly``: its fast path (the still parts drawn once, the
moving ones blitted onto them) gives the frames a full draw of the figure gives."""

import numpy as np
import pytest
from PIL import Image

from spheresim.model.machine import load_machine
from spheresim.pipeline.fly import fly
from spheresim.report.fly_figures import animate, animation_frames
from spheresim.sources import JSBSimSource, collect


@pytest.fixture(scope="module")
def flown():
    return fly(collect(JSBSimSource("barrel-roll", duration_s=4.0)), load_machine("as-built"))


def test_blitted_frames_are_the_full_draws(flown):
    fast = animation_frames(flown, max_frames=12)
    full = animation_frames(flown, max_frames=12, blit=False)
    assert len(fast) == len(full) == 12
    for a, b in zip(fast, full, strict=True):
        assert a.shape == b.shape and a.dtype == np.uint8
        # Antialiased edges may round differently where a moving line crosses the background.
        assert np.any(a != b, axis=2).mean() < 1e-3
    # And the frames show motion: the rings and the aircraft turn between the first and last.
    assert np.any(fast[0] != fast[-1], axis=2).mean() > 0.01


def test_the_gif_has_one_frame_per_tenth_of_a_second(flown, tmp_path):
    path = animate(flown, tmp_path / "a.gif", fps=10)
    with Image.open(path) as im:
        assert im.n_frames == len(np.arange(0, len(flown.t), round(
            len(flown.t) / (flown.t[-1] - flown.t[0]) / 10)))
        assert im.info["duration"] == 100
