"""spheresim: model, control, motion cueing and real-time loop for spherical flight simulators.

The pipeline (see the package's modules): flight source -> motion cueing -> inverse kinematics
-> reference shaping -> controller -> drive -> machine (rings and motors), with a supervisor
around it. Everything numeric about a machine lives in its description (:mod:`.model.machine`).
"""

from pathlib import Path as _Path

from . import _numba_cache

# Before any compiled function is defined: their on-disk cache is keyed on every spheresim
# module they import, not only their own file (a stale inlined law must never run).
_numba_cache.install(_Path(__file__).parent)

from .errors import InputError, MachineError, SourceError, SpheresimError  # noqa: E402
from .model.machine import AXES, Machine, list_presets, load_machine  # noqa: E402

__all__ = [
    "AXES",
    "InputError",
    "Machine",
    "MachineError",
    "SourceError",
    "SpheresimError",
    "list_presets",
    "load_machine",
]
__version__ = "0.1.0"
