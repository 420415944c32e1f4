"""The cue-quality bound (spheresim.bench.cue_bound): its operators are the vestibular model's,
its gradient is the derivative of its ratios, a flight a rotating cockpit can copy exactly is
copied to zero error, and the frontier is a frontier."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spheresim.bench.cue_bound import LinearOperator, _Problem, frontier
from spheresim.errors import InputError
from spheresim.perception.vestibular import perceived_rotation, perceived_specific_force

G = 9.80665
P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # body -> cockpit


@pytest.mark.parametrize("response", [perceived_rotation, perceived_specific_force])
def test_operator_is_the_vestibular_model_and_its_transpose_is_the_adjoint(response):
    rng = np.random.default_rng(1)
    n = 400
    t = np.arange(n) * 0.01
    op = LinearOperator(lambda u: response(t, u), n)
    u = rng.normal(size=n)
    U = np.zeros((n, 3))
    U[:, 0] = u
    np.testing.assert_allclose(op(u), response(t, U)[:, 0], atol=1e-9 * np.abs(u).max())
    r = rng.normal(size=n)
    assert op(u) @ r == pytest.approx(u @ op.T(r), rel=1e-9)


def _pitching_flight(n=1500, dt=0.01, amp_deg=6.0, w=0.7, yaw_rate_deg_s=0.0):
    """An aircraft pitching sinusoidally (and yawing steadily about its seat axis) in
    unaccelerated flight: its specific force is gravity's reaction, fixed in space."""
    t = np.arange(n) * dt
    th = math.radians(amp_deg) * np.sin(w * t)
    q = math.radians(amp_deg) * w * np.cos(w * t)
    omega_I = np.zeros((n, 3))
    omega_I[:, 0] = q  # body pitch rate about body y = cockpit x
    omega_I[:, 1] = math.radians(yaw_rate_deg_s)  # about the seat axis (cockpit y)
    # Force direction in cockpit axes for a pitch angle th: (0, -cos th, sin th) g (the nose
    # up tilts the felt gravity backwards along the cockpit's z, forward axis).
    f_I = np.column_stack([np.zeros(n), -G * np.cos(th), G * np.sin(th)])
    return t, omega_I, f_I


def test_a_flight_whose_ratio_is_undefined_is_refused():
    t, w, _ = _pitching_flight(n=200)
    with pytest.raises(InputError, match="ratio is undefined"):
        frontier(t, w, np.tile([0.0, -G, 0.0], (len(t), 1)))


def test_gradient_equals_central_differences():
    t, w, f = _pitching_flight(n=300, yaw_rate_deg_s=20.0)
    pb = _Problem(t, w, f, G)
    z = np.random.default_rng(2).normal(size=2 * pb.n + 2) * 0.05
    _, _, gr, gs = pb.ratios_and_grads(z)
    for i in (0, 7, 150, pb.n + 3, pb.n + 200, 2 * pb.n, 2 * pb.n + 1):
        e = np.zeros_like(z)
        e[i] = 1e-6
        r1, s1, _, _ = pb.ratios_and_grads(z + e)
        r0, s0, _, _ = pb.ratios_and_grads(z - e)
        assert (r1 - r0) / 2e-6 == pytest.approx(gr[i], rel=1e-5, abs=1e-8)
        assert (s1 - s0) / 2e-6 == pytest.approx(gs[i], rel=1e-5, abs=1e-8)


def test_a_flight_a_rotating_cockpit_can_copy_is_copied_to_zero_error():
    # Gravity's reaction turning with the aircraft's own pitch: the cockpit pitching as the
    # aircraft gives both pilots the same motion, so the best trade is (0, 0).
    t, w, f = _pitching_flight(n=600, dt=0.02)
    b = frontier(t, w, f, lams=[1.0], verify=True)
    p = b.points[0]
    assert p.rotation_ratio < 0.02 and p.sf_direction_ratio < 0.05
    assert b.goals_reachable
    # The motion found, its rotation integrated exactly and scored by the metric itself.
    assert b.verified is not None and max(b.verified) < 0.05


def test_the_frontier_trades_one_channel_for_the_other():
    # Pitching with a force that stays in the seat (a pull-up's sense): copying the rotation
    # tilts the felt force, keeping the force costs the rotation; a larger weight on the force
    # never buys a worse force ratio or a better rotation ratio.
    t, w, _ = _pitching_flight(n=500, dt=0.02, amp_deg=20.0, w=1.0)
    sway = np.radians(4.0) * np.sin(0.3 * t)  # and a slow sideways sway of the force
    f = G * np.column_stack([np.sin(sway), -np.cos(sway), np.zeros(len(t))])
    b = frontier(t, w, f, lams=[0.01, 1.0, 100.0], maxiter=150)
    r = [p.rotation_ratio for p in b.points]
    s = [p.sf_direction_ratio for p in b.points]
    assert r[0] <= r[1] + 1e-6 <= r[2] + 2e-6
    assert s[0] + 2e-6 >= s[1] + 1e-6 >= s[2]
    assert r[0] < 0.5 * r[2] and s[2] < 0.5 * s[0]  # each end favours its own channel
    # A still cockpit (tilted to the first sample) is one candidate: the best mean is no worse.
    assert b.points[1].mean_ratio <= 1.0
