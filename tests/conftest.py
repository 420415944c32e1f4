"""Fixtures many test files share: the as-built machine and its supervisor at 1 kHz."""

from __future__ import annotations

import pytest

from spheresim.model.machine import load_machine
from spheresim.runtime.supervisor import Supervisor


@pytest.fixture(scope="module")
def machine():
    """The as-built machine (the default preset)."""
    return load_machine("as-built")


@pytest.fixture(scope="module")
def sup(machine):
    """A supervisor of the as-built machine at 1 kHz."""
    return Supervisor(machine, period_s=1e-3)
