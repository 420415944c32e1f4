"""The real-time loop: pacing, supervisor, drives, logging, replay (``spheresim run``).

The same pipeline blocks as the offline ``spheresim fly`` (cueing, inverse kinematics,
reference shaping, controller, machine with motors), run tick by tick against a live flight
source, inside a supervisor that enforces the limits, the watchdog, homing, parking and the
e-stop. See :mod:`spheresim.runtime.supervisor` for the state machine and
:mod:`spheresim.runtime.drives` for the motor-controller protocol.
"""

# The names below are imported on first use (PEP 562), so that ``spheresim --help`` and the
# command-line parsers do not pay for numpy, scipy and the controllers at start-up.
_WHERE = {
    "Clock": "clock", "FakeClock": "clock", "MonotonicClock": "clock",
    "Drive": "drives", "DriveError": "drives", "DriveFeedback": "drives",
    "LoopbackMotorController": "drives", "SimDrive": "drives", "UdpMotorDrive": "drives",
    "CommandLimiter": "limits", "ReferenceGuard": "limits", "SafetyLimits": "limits",
    "LiveChain": "live_chain", "SampleGate": "gate",
    "COLUMNS": "log", "LogData": "log", "RunLog": "log", "read_log": "log",
    "RealTimeLoop": "loop", "RunReport": "loop",
    "PacedTraceSource": "paced",
    "STATES": "supervisor", "TRANSITIONS": "supervisor", "Supervisor": "supervisor",
    "SupervisorConfig": "supervisor", "TransitionRefused": "supervisor",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
