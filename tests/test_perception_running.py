"""The running estimate of a still cockpit's errors (spheresim.perception.running) against the
cue-quality metric computed over the whole trace (spheresim.perception.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spheresim.perception.metrics import cue_quality, still_cockpit
from spheresim.perception.running import StillCockpitError

G = 9.80665


def _manoeuvre(dt: float, n: int, seed: int):
    """A rolling, pitching flight with the force leaving the seat and passing near 0 g."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    w = np.stack([0.4 * np.sin(1.3 * t + rng.uniform(0, 6)),
                  0.2 * np.sin(0.7 * t),
                  1.5 * np.sin(0.9 * t) * (t > 2.0)], axis=1)
    f = np.stack([4.0 * np.sin(0.5 * t), -G * (1.0 + 1.2 * np.sin(0.8 * t)),
                  2.0 * np.cos(1.1 * t)], axis=1)
    return t, w, f


@pytest.mark.parametrize("dt, seed", [(0.01, 1), (1 / 60, 2)])
def test_at_the_end_of_a_flight_it_is_the_metrics_still_cockpit(dt, seed):
    # With a negligible prior, the running mean squares after the last sample are the squares
    # of the metric's still-cockpit errors over the whole trace, and so their ratio.
    t, w, f = _manoeuvre(dt, 2000, seed)
    est = StillCockpitError(prior_s=1e-9, rotation_scale_rad_s=1e-6, direction_scale_rad=1.0,
                            gravity_m_s2=G)
    for k in range(len(t)):
        ratio = est.update(dt, w[k], f[k])
    w0, f0 = still_cockpit(len(t), gravity_m_s2=G)
    q = cue_quality(t, aircraft_omega_I=w, aircraft_sf_I=f, cockpit_omega_I=w0,
                    cockpit_sf_I=f0, gravity_m_s2=G)
    assert q.angular_velocity_ratio == pytest.approx(1.0)  # the cockpit is the still one
    r0 = math.radians(q.angular_velocity_still_deg_s) ** 2
    s0 = math.radians(q.sf_direction_still_deg) ** 2
    assert est.sum_rot / est.n_rot == pytest.approx(r0, rel=1e-3)
    assert est.sum_sf / est.n_sf == pytest.approx(s0, rel=1e-3)
    assert ratio == pytest.approx(r0 / s0, rel=2e-3)


def test_the_prior_holds_the_estimate_until_the_flight_outweighs_it():
    # A flight that neither rotates nor tilts: the estimate stays the prior's (the rotation
    # floored at its scale), whatever the number of samples.
    est = StillCockpitError(prior_s=2.0, rotation_scale_rad_s=math.radians(3.0),
                            direction_scale_rad=math.radians(2.0), gravity_m_s2=G)
    first = est.update(0.01, np.zeros(3), np.array([0.0, -G, 0.0]))
    assert first == pytest.approx((3.0 / 2.0) ** 2 * (2.0 + 0.01) / 2.0, rel=1e-6)
    for _ in range(5000):
        last = est.update(0.01, np.zeros(3), np.array([0.0, -G, 0.0]))
    # The force's mean square decays as the prior's share does; the rotation's is floored.
    assert last == pytest.approx((3.0 / 2.0) ** 2 * (2.0 + 50.01) / 2.0, rel=1e-6)
