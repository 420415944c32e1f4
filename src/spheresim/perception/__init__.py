"""Motion perception: a vestibular model (semicircular canals, otoliths, thresholds) and the
cue-quality metric that judges a motion cueing by what the pilot perceives.

- :mod:`spheresim.perception.vestibular`: Telban and Cardullo's (NASA CR-2005-213747) canal and
  otolith models as state-space systems, run over whole traces (``scipy.signal.lsim``).
- :mod:`spheresim.perception.metrics`: perceived-motion error between the aircraft's pilot and
  the simulator's, per channel (angular velocity, specific-force direction), beside a still
  cockpit's, and their ratio; the felt force at the pilot's head offset.
- :mod:`spheresim.perception.running`: the metric's still-cockpit errors estimated causally,
  sample by sample, for cueing laws that weigh the two channels as the metric divides them.
"""

from .metrics import (
    CueQuality,
    Perceived,
    cockpit_specific_force_I,
    cue_quality,
    cue_quality_of_flight,
    flight_signals,
    perceive,
    perception_traces,
    rotation_error_rad_s,
    sf_direction_error_rad,
    still_cockpit,
)
from .vestibular import (
    ROTATION_THRESHOLD_RAD_S,
    SPECIFIC_FORCE_THRESHOLD_M_S2,
    CanalParams,
    OtolithParams,
    canal_model,
    direction_threshold_rad,
    otolith_model,
    perceived_force_direction,
    perceived_rotation,
    perceived_specific_force,
)

__all__ = [
    "ROTATION_THRESHOLD_RAD_S",
    "SPECIFIC_FORCE_THRESHOLD_M_S2",
    "CanalParams",
    "CueQuality",
    "OtolithParams",
    "Perceived",
    "canal_model",
    "cockpit_specific_force_I",
    "cue_quality",
    "cue_quality_of_flight",
    "direction_threshold_rad",
    "flight_signals",
    "otolith_model",
    "perceive",
    "perceived_rotation",
    "perceived_force_direction",
    "perceived_specific_force",
    "perception_traces",
    "rotation_error_rad_s",
    "sf_direction_error_rad",
    "still_cockpit",
]
