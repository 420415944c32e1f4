"""The compiled fast path against the readable reference plant."""

from dataclasses import replace

import numba as nb
import numpy as np
import pytest

from spheresim.lanes import lane_version
from spheresim.model.kernel import (
    LANES,
    N_PARAMS,
    FastPlant,
    derivatives,
    plant_rates_lanes,
    rk4_batch,
    to_lanes,
)
from spheresim.model.machine import load_machine
from spheresim.model.plant import Plant


@pytest.mark.parametrize("coupled", [True, False])
@pytest.mark.parametrize("preset", ["as-built", "thesis"])
def test_derivatives_match_reference(preset, coupled):
    m = load_machine(preset)
    # An off-centre payload exercises gravity and the full inertia tensor of the inner body.
    m = replace(m, payload=replace(m.payload, mass=80.0, inertia=(10.0, 6.0, 7.0),
                                   offset=(0.05, -0.1, 0.2)))
    ref = Plant.from_machine(m, coupled=coupled)
    fast = FastPlant.from_plant(ref)
    rng = np.random.default_rng(7)
    for _ in range(100):
        x = np.concatenate([rng.uniform(-7, 7, 3), rng.uniform(-3, 3, 3),
                            rng.uniform(-60, 60, 3)])
        v = rng.uniform(-800, 800, 3)
        a, b = ref.derivatives(x, v), derivatives(x, v, fast.params)
        np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-9)


def test_steps_and_batch_match_reference():
    m = load_machine("model-2")
    ref = Plant.from_machine(m)
    fast = FastPlant.from_plant(ref)
    rng = np.random.default_rng(2)
    xs = np.column_stack([rng.uniform(-1, 1, (8, 6)), np.zeros((8, 3))])
    vs = rng.uniform(-30, 30, (8, 3))
    batch = rk4_batch(xs, vs, fast.params[None, :], 1e-3, 50)
    for b in range(8):
        want = ref.step(xs[b], vs[b], 1e-3, 50)
        np.testing.assert_allclose(fast.step(xs[b], vs[b], 1e-3, 50), want, rtol=1e-10,
                                   atol=1e-10)
        np.testing.assert_allclose(batch[b], want, rtol=1e-10, atol=1e-10)


def test_batch_of_different_machines():
    plants = [FastPlant.from_machine(load_machine(p)) for p in ("as-built", "model-1", "thesis")]
    ps = np.array([p.params for p in plants])
    xs = np.tile(np.array([0.2, 0.1, -0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), (3, 1))
    vs = np.full((3, 3), 12.0)
    out = rk4_batch(xs, vs, ps, 1e-3, 100)
    for b, p in enumerate(plants):
        np.testing.assert_allclose(out[b], Plant.step(p, xs[b], vs[b], 1e-3, 100), rtol=1e-10,
                                   atol=1e-10)


# ----------------------------------------------------------------------------------------------
# Lane blocks: the plant generated for structure-of-arrays batches (spheresim.lanes).

def _mixed_plants():
    """Plants a lane block may mix: coupled and not, DC motors and servo drives, an off-centre
    payload (gravity) and a centred one."""
    off = load_machine("as-built")
    off = replace(off, payload=replace(off.payload, mass=80.0, inertia=(10.0, 6.0, 7.0),
                                       offset=(0.05, -0.1, 0.2)))
    return [Plant.from_machine(load_machine("as-built")), Plant.from_machine(off),
            Plant.from_machine(off, coupled=False), Plant.from_machine(load_machine("thesis")),
            Plant.from_machine(load_machine("as-built-bldc"))]


def test_lane_rates_equal_the_reference_plant():
    plants = _mixed_plants()
    rng = np.random.default_rng(11)
    rows, xs, vs = [], [], []
    for b in range(LANES):
        ref = plants[b % len(plants)]
        rows.append(FastPlant.from_plant(ref).params)
        xs.append(np.concatenate([rng.uniform(-7, 7, 3), rng.uniform(-3, 3, 3),
                                  rng.uniform(-60, 60, 3)]))
        vs.append(rng.uniform(-800, 800, 3))
    xl, vl, pl, out = (np.empty(9 * LANES), np.empty(3 * LANES), np.empty(N_PARAMS * LANES),
                       np.empty(9 * LANES))
    to_lanes(np.array(xs), 0, xl)
    to_lanes(np.array(vs), 0, vl)
    to_lanes(np.array(rows), 0, pl)
    plant_rates_lanes(xl, vl, pl, out, np.empty(6 * LANES))
    for b in range(LANES):
        got = out[b::LANES]
        want = plants[b % len(plants)].derivatives(xs[b], vs[b])
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9, err_msg=f"lane {b}")
        # and the compiled scalar plant bit for bit (the same IEEE operations, vectorised)
        np.testing.assert_array_equal(got, derivatives(xs[b], vs[b], rows[b]),
                                      err_msg=f"lane {b}")


def test_rk4_batch_of_mixed_plants_and_partial_blocks_matches_reference():
    # 2 full blocks and a partial one; servo drives need more sub-steps than DC motors, so
    # blocks that mix them step lane by lane.
    plants = _mixed_plants()
    b_total = 2 * LANES + 3
    rng = np.random.default_rng(5)
    which = rng.integers(0, len(plants), b_total)
    which[:LANES] = 0  # one block of a single machine, vectorised
    ps = np.array([FastPlant.from_plant(plants[i]).params for i in which])
    xs = np.column_stack([rng.uniform(-1, 1, (b_total, 6)), rng.uniform(-2, 2, (b_total, 3))])
    vs = rng.uniform(-30, 30, (b_total, 3))
    out = rk4_batch(xs, vs, ps, 1e-3, 20)
    for b in range(b_total):
        want = plants[which[b]].step(xs[b], vs[b], 1e-3, 20)
        np.testing.assert_allclose(out[b], want, rtol=1e-10, atol=1e-10, err_msg=f"row {b}")
        # a scenario's result does not depend on the block it ran in
        np.testing.assert_array_equal(out[b], FastPlant.from_plant(plants[which[b]]).step(
            xs[b], vs[b], 1e-3, 20), err_msg=f"row {b}")


def test_lane_version_adds_the_lane_index_and_rejects_slices():
    def law(a, o, u):
        return a[o + 1] * u + a[o]

    lane = lane_version(law, "a", width=4, source="def law(a, o, u):\n"
                        "    return a[o + 1] * u + a[o]\n")
    a = np.arange(12.0)  # rows 0..2 of 4 lanes: element i of lane l at 4 i + l

    @nb.njit
    def call(a, lane_index):
        return lane(a, 1, 10.0, lane_index)

    for lane_index in range(4):
        assert call(a, lane_index) == a[8 + lane_index] * 10.0 + a[4 + lane_index]
    with pytest.raises(ValueError, match="not a scalar element"):
        lane_version(law, "a", width=4, source="def law(a, o, u):\n    return a[o:o + 2]\n")
