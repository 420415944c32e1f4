"""The cueing modes' registry (``spheresim.cueing.CUEING_REGISTRY``): every mode builds
through ``make_cueing``, with the parameters' section it names, and is given the machine's
limits exactly when its block takes them; the command line's tables derive from it."""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import pytest

from spheresim.control.shaping import AxisLimits
from spheresim.cueing import (
    CUEING_MODES,
    CUEING_REGISTRY,
    LIVE_CUEING_MODES,
    NEEDS_FLIGHT,
    OFFLINE_ONLY,
    PARAMS_SECTION,
    CueingParams,
    make_cueing,
)
from spheresim.errors import InputError
from spheresim.model.machine import load_machine

LIMITS = AxisLimits.from_machine(load_machine("as-built"))


@pytest.mark.parametrize("mode", CUEING_MODES)
def test_each_mode_builds_with_its_section_and_the_limits_its_block_takes(mode):
    info = CUEING_REGISTRY[mode]
    module, _, name = info.block.partition(":")
    cls = getattr(importlib.import_module(module, "spheresim.cueing"), name)
    block = make_cueing(mode, limits=LIMITS)
    assert type(block) is cls
    # The limits flag says what the constructor takes (a block that keeps within the limits
    # and is not given them would leave them to the shaper alone, silently).
    assert ("limits" in inspect.signature(cls).parameters) == info.limits
    # Its section is a table of the parameters, the one the block keeps.
    fields = {f.name for f in dataclasses.fields(CueingParams)}
    assert info.params in fields and PARAMS_SECTION[mode] == info.params
    assert block.params == getattr(CueingParams(), info.params)


def test_the_command_lines_tables_derive_from_the_registry():
    assert CUEING_MODES == tuple(CUEING_REGISTRY) and CUEING_MODES[0] == "perceptual"
    assert set(OFFLINE_ONLY) == {m for m, c in CUEING_REGISTRY.items() if c.offline_only}
    assert set(NEEDS_FLIGHT) == {m for m, c in CUEING_REGISTRY.items() if c.needs_flight}
    assert set(LIVE_CUEING_MODES) == set(CUEING_MODES) - set(OFFLINE_ONLY)
    assert all(OFFLINE_ONLY.values()) and all(NEEDS_FLIGHT.values())
    with pytest.raises(InputError, match=r"cueing 'washout' is unknown; expected one of "
                                         r"perceptual, attitude"):
        make_cueing("washout")
