"""Motion-cueing parameters: defaults in ``defaults.toml``, user overrides, validation.

:func:`load_cueing_params` reads the shipped defaults and merges a user TOML file over them; an
unknown section or key, or a value of the wrong type or out of range, raises
:class:`~spheresim.errors.InputError` naming the key, the value and what was expected.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from ..errors import InputError

__all__ = ["AttitudeParams", "CueingParams", "MpcParams", "OptimalParams", "PerceptualParams",
           "SpecificForceParams", "check_override", "load_cueing_params"]


@dataclass(frozen=True)
class AttitudeParams:
    """Attitude mode (see ``defaults.toml`` for the meaning of each field).

    Attributes
    ----------
    yaw_washout_order : int
        1 or 2, order of the high-pass on the accumulated earth-vertical rotation.
    yaw_washout_cutoff_rad_s : float
        Its cut-off frequency, rad/s.
    yaw_washout_damping : float
        Damping ratio of the order-2 high-pass, -.
    heading_drift_time_constant_s : float
        Time constant (s) with which the drift of the vertical-rate integral from the cockpit's
        heading is brought back.
    """

    yaw_washout_order: int = 2
    yaw_washout_cutoff_rad_s: float = 0.5
    yaw_washout_damping: float = 1.0
    heading_drift_time_constant_s: float = 5.0


@dataclass(frozen=True)
class SpecificForceParams:
    """Specific-force mode (see ``defaults.toml`` for the meaning of each field).

    Attributes
    ----------
    acceleration_scale : float
        Scale of the aircraft acceleration ``a = f + g`` before tilt coordination, -.
    gravity_m_s2 : float
        Gravity used for that split, m/s².
    sf_lowpass_cutoff_rad_s, sf_lowpass_damping : float
        Order-2 low-pass of the specific force: cut-off (rad/s) and damping ratio.
    tilt_rate_limit_deg_s : float
        Largest tilt-coordination rate, deg/s (``tilt_rate_limit_rad_s`` gives rad/s).
    onset_scale : float
        Scale of the onset rotations, -.
    onset_cutoff_rad_s, onset_damping : float
        Order-2 high-pass of the angular rates: cut-off (rad/s) and damping ratio.
    yaw_washout_time_constant_s : float
        Time constant (s) of the return of the tilt rotation's yaw to zero.
    """

    acceleration_scale: float = 1.0
    gravity_m_s2: float = 9.80665
    sf_lowpass_cutoff_rad_s: float = 2.0
    sf_lowpass_damping: float = 1.0
    tilt_rate_limit_deg_s: float = 3.0
    onset_scale: float = 1.0
    onset_cutoff_rad_s: float = 1.0
    onset_damping: float = 1.0
    yaw_washout_time_constant_s: float = 5.0

    @property
    def tilt_rate_limit_rad_s(self) -> float:
        """The tilt rate limit in rad/s."""
        return math.radians(self.tilt_rate_limit_deg_s)


@dataclass(frozen=True)
class PerceptualParams:
    """Perceptual mode (see ``defaults.toml`` and :mod:`spheresim.cueing.perceptual`).

    Attributes
    ----------
    onset_scale : float
        Scale of the onset of rotations not about the felt vertical, -.
    onset_cutoff_rad_s : float
        Cut-off of their order-1 high-pass, rad/s.
    tilt_gain_rad_s : float
        Tilt-coordination rate per radian of felt-force direction error, 1/s.
    tilt_rate_limit_deg_s : float
        Largest tilt-coordination rate, deg/s.
    sf_weight_full_g : float
        Specific force (in g) from which its direction counts fully, -.
    sf_lowpass_cutoff_rad_s : float
        Cut-off of the order-1 low-pass of the aircraft's specific force, rad/s.
    onset_trade_s : float
        Ratio of a still cockpit's running force-direction error (rad) to its rotation error
        (rad/s) at which the onset is half ``onset_scale``, s; 0: always ``onset_scale``.
    trade_time_constant_s : float
        Memory of those running errors, s.
    onset_angle_deg : float
        Angle the onset has turned (its high-pass state) at which the part of it the trade
        withholds is given at half, deg; 0: off (the trade's share alone).
    tilt_along_rotation_deg_s : float
        Largest extra tilt-coordination rate, deg/s, along the aircraft's rotation as the canals
        see it where the cockpit turns less than the aircraft that way; 0: off.
    gravity_m_s2 : float
        Gravity for the specific force of a sample that has none, m/s².
    """

    onset_scale: float = 1.0
    onset_cutoff_rad_s: float = 0.5
    tilt_gain_rad_s: float = 2.0
    tilt_rate_limit_deg_s: float = 3.0
    sf_weight_full_g: float = 0.5
    sf_lowpass_cutoff_rad_s: float = 2.0
    onset_trade_s: float = 1.5
    trade_time_constant_s: float = 5.0
    onset_angle_deg: float = 3.0
    tilt_along_rotation_deg_s: float = 30.0
    gravity_m_s2: float = 9.80665


@dataclass(frozen=True)
class MpcParams:
    """Model-predictive mode (see ``defaults.toml`` and :mod:`spheresim.cueing.mpc`).

    Attributes
    ----------
    horizon_steps : int
        Steps of ``step_s`` in the prediction horizon after its first step (the sample
        interval), -.
    step_s : float
        Length of those horizon steps, s.
    rotation_error_scale_deg_s : float
        Perceived rotation error beyond the threshold (deg/s) of unit cost.
    rotation_quadratic_weight : float
        Weight, 0-1, of the whole perceived rotation error (below the threshold too) beside its
        part beyond the threshold, -.
    sf_direction_error_scale_deg : float
        Felt-force direction error (deg, at 1 g or more) of unit cost, before the
        normalisation below.
    sf_direction_ratio_weight : float
        Weight of the force-direction channel's squared ratio (its error over a still
        cockpit's) against the rotation channel's, -.
    normalisation_prior_s : float
        Weight, in seconds of flight, of the two scales as the prior of the causal estimate of
        a still cockpit's errors (the metric's denominators) that weigh the two terms; very
        long: fixed weights, s.
    joint_accel_scale_rad_s2 : float
        Joint acceleration (rad/s²) of unit cost (smoothness).
    sf_lowpass_cutoff_rad_s : float
        Cut-off of the order-1 low-pass of the aircraft's specific force, rad/s.
    rate_prediction_time_constant_s : float
        Time constant (s) with which the aircraft's rate is predicted to decay over the
        horizon (long: held).
    gravity_m_s2 : float
        Gravity, m/s² (weight of the force; the specific force of a sample that has none).
    solver_max_iter : int
        Largest number of OSQP iterations per sample, -.
    preview_force_smoothing_s : float
        ``mpc-preview`` only: each horizon step's aircraft force is the mean of the known
        flight's samples over the step widened by this much on either side, s.
    """

    horizon_steps: int = 10
    step_s: float = 0.2
    rotation_error_scale_deg_s: float = 3.0
    rotation_quadratic_weight: float = 0.1
    sf_direction_error_scale_deg: float = 2.0
    sf_direction_ratio_weight: float = 15.0
    normalisation_prior_s: float = 2.0
    joint_accel_scale_rad_s2: float = 20.0
    sf_lowpass_cutoff_rad_s: float = 2.0
    rate_prediction_time_constant_s: float = 1e6
    gravity_m_s2: float = 9.80665
    solver_max_iter: int = 60
    preview_force_smoothing_s: float = 0.75


@dataclass(frozen=True)
class OptimalParams:
    """LQ-optimal mode (see ``defaults.toml`` and :mod:`spheresim.cueing.optimal`).

    Attributes
    ----------
    rotation_error_scale_deg_s : float
        Perceived angular-velocity error (deg/s) of unit cost.
    sf_direction_error_scale_deg : float
        Perceived felt-force direction error (deg, at 1 g or more) of unit cost.
    cockpit_rate_scale_deg_s : float
        Cockpit rate about a tilt axis (deg/s) of unit cost (effort).
    tilt_scale_deg : float
        Cockpit tilt from upright (deg) of unit cost (its return).
    tilt_error_integral_scale_deg_seconds : float
        Integral of the felt-force tilt error (deg s) of unit cost (no lasting offset).
    rate_correlation_time_s : float
        Correlation time of the aircraft's rates, modelled as first-order Gauss-Markov, s.
    sf_correlation_time_s : float
        Correlation time of the aircraft's force-direction tilt, likewise, s.
    normalisation_prior_s : float
        Weight, in seconds of flight, of the scales as the prior of the causal estimate of a
        still cockpit's errors (the metric's denominators); very long: fixed weights, s.
    gravity_m_s2 : float
        Gravity, m/s² (weight of the force; the specific force of a sample that has none).
    """

    rotation_error_scale_deg_s: float = 3.0
    sf_direction_error_scale_deg: float = 5.0
    cockpit_rate_scale_deg_s: float = 1000.0
    tilt_scale_deg: float = 1000.0
    tilt_error_integral_scale_deg_seconds: float = 100.0
    rate_correlation_time_s: float = 1.0
    sf_correlation_time_s: float = 0.3
    normalisation_prior_s: float = 2.0
    gravity_m_s2: float = 9.80665


@dataclass(frozen=True)
class CueingParams:
    """All motion-cueing parameters: one table per mode."""

    attitude: AttitudeParams = AttitudeParams()
    specific_force: SpecificForceParams = SpecificForceParams()
    perceptual: PerceptualParams = PerceptualParams()
    mpc: MpcParams = MpcParams()
    optimal: OptimalParams = OptimalParams()


_T = TypeVar("_T")


def mode_params(params: Any, cls: type[_T], table: str) -> _T:
    """The parameter table ``table`` (of class ``cls``) a cueing block was given: ``params``
    itself, the table of a :class:`CueingParams`, or the defaults for None; anything else is an
    :class:`~spheresim.errors.InputError` naming what was expected."""
    if params is None:
        return cls()
    if isinstance(params, CueingParams):
        params = getattr(params, table)
    if not isinstance(params, cls):
        raise InputError(f"params: expected CueingParams or {cls.__name__}, got "
                         f"{type(params).__name__}")
    return params



# key -> (kind, constraint, what to say when it is violated)
_RULES: dict[str, dict[str, tuple[str, str]]] = {
    "attitude": {
        "yaw_washout_order": ("order", "1 or 2"),
        "yaw_washout_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "yaw_washout_damping": ("positive", "a positive number (damping ratio)"),
        "heading_drift_time_constant_s": ("positive", "a positive number (s)"),
    },
    "specific_force": {
        "acceleration_scale": ("nonnegative", "a number >= 0"),
        "gravity_m_s2": ("positive", "a positive number (m/s^2)"),
        "sf_lowpass_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "sf_lowpass_damping": ("positive", "a positive number (damping ratio)"),
        "tilt_rate_limit_deg_s": ("positive", "a positive number (deg/s)"),
        "onset_scale": ("nonnegative", "a number >= 0"),
        "onset_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "onset_damping": ("positive", "a positive number (damping ratio)"),
        "yaw_washout_time_constant_s": ("positive", "a positive number (s)"),
    },
    "perceptual": {
        "onset_scale": ("nonnegative", "a number >= 0"),
        "onset_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "tilt_gain_rad_s": ("nonnegative", "a number >= 0 (1/s)"),
        "tilt_rate_limit_deg_s": ("positive", "a positive number (deg/s)"),
        "sf_weight_full_g": ("positive", "a positive number (g)"),
        "sf_lowpass_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "onset_trade_s": ("nonnegative", "a number >= 0 (s)"),
        "trade_time_constant_s": ("positive", "a positive number (s)"),
        "onset_angle_deg": ("nonnegative", "a number >= 0 (deg)"),
        "tilt_along_rotation_deg_s": ("nonnegative", "a number >= 0 (deg/s)"),
        "gravity_m_s2": ("positive", "a positive number (m/s^2)"),
    },
    "mpc": {
        "horizon_steps": ("count", "an integer from 1 to 200"),
        "step_s": ("horizon_step", "a positive number (s), at most 10"),
        "rotation_error_scale_deg_s": ("positive", "a positive number (deg/s)"),
        "rotation_quadratic_weight": ("fraction", "a number from 0 to 1"),
        "sf_direction_error_scale_deg": ("positive", "a positive number (deg)"),
        "sf_direction_ratio_weight": ("nonnegative", "a number >= 0"),
        "normalisation_prior_s": ("positive", "a positive number (s)"),
        "joint_accel_scale_rad_s2": ("positive", "a positive number (rad/s^2)"),
        "sf_lowpass_cutoff_rad_s": ("positive", "a positive number (rad/s)"),
        "rate_prediction_time_constant_s": ("positive", "a positive number (s)"),
        "gravity_m_s2": ("positive", "a positive number (m/s^2)"),
        "solver_max_iter": ("iterations", "an integer from 1 to 100000"),
        "preview_force_smoothing_s": ("nonnegative", "a number >= 0 (s)"),
    },
    "optimal": {
        "rotation_error_scale_deg_s": ("positive", "a positive number (deg/s)"),
        "sf_direction_error_scale_deg": ("positive", "a positive number (deg)"),
        "cockpit_rate_scale_deg_s": ("positive", "a positive number (deg/s)"),
        "tilt_scale_deg": ("positive", "a positive number (deg)"),
        "tilt_error_integral_scale_deg_seconds": ("positive", "a positive number (deg s)"),
        "rate_correlation_time_s": ("positive", "a positive number (s)"),
        "sf_correlation_time_s": ("positive", "a positive number (s)"),
        "normalisation_prior_s": ("positive", "a positive number (s)"),
        "gravity_m_s2": ("positive", "a positive number (m/s^2)"),
    },
}
_CLASSES = {"attitude": AttitudeParams, "specific_force": SpecificForceParams,
            "perceptual": PerceptualParams, "mpc": MpcParams, "optimal": OptimalParams}
#: Ranges of the integer kinds (a horizon beyond 200 steps could not be solved in real time).
_INT_RANGES = {"count": (1, 200), "iterations": (1, 100_000)}

# The rules and the dataclasses must name the same keys (and tests check that the dataclass
# defaults equal defaults.toml, so that CueingParams() in code means the shipped file).
assert all(
    set(_RULES[s]) == {f.name for f in fields(c)} for s, c in _CLASSES.items()
), "params rules and dataclasses disagree"


def _read(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: not valid TOML ({exc})") from None


def _check(section: str, key: str, value: Any, where: str) -> float | int:
    kind, expected = _RULES[section][key]
    full = f"{section}.{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: key '{full}' = {value!r}; expected {expected}")
    if kind == "order":
        if value not in (1, 2):
            raise InputError(f"{where}: key '{full}' = {value!r}; expected {expected}")
        return int(value)
    if kind in _INT_RANGES:
        lo, hi = _INT_RANGES[kind]
        if not isinstance(value, int) or not lo <= value <= hi:
            raise InputError(f"{where}: key '{full}' = {value!r}; expected {expected}")
        return int(value)
    x = float(value)
    ok = math.isfinite(x) and (x > 0 if kind in ("positive", "horizon_step") else x >= 0)
    if kind == "fraction":
        ok = ok and x <= 1.0
    if kind == "horizon_step":  # (1e300 s passed, and the solver failed on its numbers)
        ok = ok and x <= 10.0
    if not ok:
        raise InputError(f"{where}: key '{full}' = {value!r}; expected {expected}")
    return x


def _merge_checked(base: dict[str, dict[str, Any]], over: dict[str, Any], where: str) -> None:
    for section, table in over.items():
        if section not in _RULES and not isinstance(table, dict):
            raise InputError(
                f"{where}: key '{section}' is outside any section; expected it under one of "
                f"{', '.join(f'[{s}]' for s in sorted(_RULES))}")
        if section not in _RULES:
            raise InputError(
                f"{where}: unknown section '[{section}]'; expected one of "
                f"{', '.join(sorted(_RULES))}"
            )
        if not isinstance(table, dict):
            raise InputError(f"{where}: key '{section}' = {table!r}; expected a table")
        for key, value in table.items():
            if key not in _RULES[section]:
                raise InputError(
                    f"{where}: unknown key '{section}.{key}'; expected one of "
                    f"{', '.join(sorted(_RULES[section]))}"
                )
            base[section][key] = _check(section, key, value, where)


def check_override(section: str, key: str, value: Any, where: str) -> None:
    """Raise InputError (naming ``where``, the key, the value and what was expected) unless
    ``[section] key = value`` is a cueing parameter a user file may set."""
    _merge_checked({s: {} for s in _RULES}, {section: {key: value}}, where)


def load_cueing_params(path: str | Path | None = None) -> CueingParams:
    """Load the cueing parameters: the shipped defaults, overridden by ``path`` if given.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file with any subset of the sections and keys of ``defaults.toml``.

    Returns
    -------
    CueingParams

    Raises
    ------
    InputError
        For a missing or unreadable file, invalid TOML, an unknown section or key, or a value
        of the wrong type or range; the message names the key, the value and what was expected.
    """
    text = (resources.files("spheresim") / "cueing" / "defaults.toml").read_text("utf-8")
    values: dict[str, dict[str, Any]] = {s: {} for s in _RULES}
    _merge_checked(values, _read(text, "cueing defaults"), "cueing defaults")
    if path is not None:
        p = Path(path)
        from ..inputs import read_user_text

        user = read_user_text(p, what="cueing config",
                              expected="a TOML file of cueing parameters (defaults.toml's keys)")
        _merge_checked(values, _read(user, str(p)), str(p))
    return CueingParams(**{s: _CLASSES[s](**values[s]) for s in _RULES})
