"""The supervisor's states and reference modes, by name: the one table the supervisor, the log
row (which stores them as their index here, :mod:`~.log`) and the log's writer share."""

from __future__ import annotations

__all__ = ["MODES", "STATES"]

#: Supervisor states (docs/runtime.md has the transition table).
STATES: tuple[str, ...] = ("idle", "homing", "ready", "engaged", "parking", "parked", "fault",
                           "estop")

#: Reference modes of a tick (what the supervisor fed the controller).
MODES: tuple[str, ...] = ("off", "homing", "hold-home", "soft-start", "live", "hold", "parking")
