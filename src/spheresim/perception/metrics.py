"""Cue quality: the motion the simulator's pilot perceives against the aircraft pilot's.

Both pilots' head motion goes through the same vestibular model
(:mod:`spheresim.perception.vestibular`); the error between what they perceive is the cue-quality
metric, per channel:

Rotation (``angular_velocity``, deg/s)
    Perceived angular velocities in cockpit axes (docs/conventions.md: the aircraft's body
    rates under the body-to-cockpit map; the cockpit's own rates). Per sample the difference,
    each axis reduced by its perception threshold (a dead zone: a difference below threshold
    is not felt), its norm; over the flight the RMS.
Specific-force direction (``specific_force_direction``, deg)
    Perceived specific forces in cockpit axes (direction: the otolith filter of the force's
    direction; size: of the force, :func:`~.vestibular.perceived_force_direction`, which says
    why). The otoliths cannot tell tilt from acceleration:
    the pilot takes the direction of the felt force for the vertical, so the angle between the
    two pilots' perceived forces is the tilt the simulator's pilot wrongly perceives. Per sample
    that angle less the direction threshold (:func:`~.vestibular.direction_threshold_rad`,
    1.0 deg), over the flight its RMS weighted by ``w = min(|f_a|, |f_s|) / g`` clipped to
    [0, 1]: near zero g the direction of a force hardly matters (and is undefined at 0 g), and
    above 1 g a wrong direction counts as much as at 1 g. The size of the force is not judged:
    a machine that only rotates gives 1 g whatever it does (sustained g is out of its reach,
    ``docs/fly.md``), so a size error is the same for every cueing and would only hide the
    differences between them.

Each is computed for the simulator's pilot and for the pilot of a cockpit that never moves
(upright, at rest: ``omega = 0``, ``f = (0, -g, 0)``), and their ratio says how much of the
still cockpit's error the motion removes (0: perfect, 1: no better than not moving, > 1: worse).
The headline number is the mean of the two ratios.

The simulator's felt force is taken at the pilot's head, ``r`` = the machine's
``pilot.head_offset`` (inner frame) from the rings' centre, which does not translate::

    f_I = R_BI^T (0, -g, 0) + omega_dot x r + omega x (omega x r)

(``R_BI^T (0, -g, 0)``: gravity's reaction, base y down; the others: the head's acceleration in
cockpit axes, ``omega`` the cockpit angular velocity in cockpit axes, whose derivative in cockpit
axes is the inertial angular acceleration). The aircraft's specific force is the source's, at
the aircraft's centre of gravity (JSBSim ``forces/fb*`` / mass).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from .vestibular import (
    ROTATION_THRESHOLD_RAD_S,
    direction_threshold_rad,
    perceived_force_direction,
    perceived_rotation,
)

__all__ = [
    "CueQuality",
    "Perceived",
    "cockpit_specific_force_I",
    "cue_quality",
    "cue_quality_of_flight",
    "flight_signals",
    "perceive",
    "perception_traces",
    "rotation_error_rad_s",
    "sf_direction_error_rad",
    "still_cockpit",
]

#: Body axes to cockpit axes (docs/conventions.md: x_I = y_b, y_I = z_b, z_I = x_b).
_P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class Perceived:
    """What one pilot perceives over a flight (N samples), cockpit axes.

    Attributes
    ----------
    omega_I_rad_s : (N, 3) array
        Perceived angular velocity, rad/s.
    sf_I_m_s2 : (N, 3) array or None
        Perceived specific force, m/s^2 (None: the flight has no specific force).
    """

    omega_I_rad_s: np.ndarray
    sf_I_m_s2: np.ndarray | None


def perceive(t_s: np.ndarray, omega_I_rad_s: np.ndarray,
             sf_I_m_s2: np.ndarray | None) -> Perceived:
    """Run the vestibular model on one pilot's head motion (shapes (N,), (N, 3), (N, 3))."""
    w = perceived_rotation(t_s, omega_I_rad_s)
    f = None if sf_I_m_s2 is None else perceived_force_direction(t_s, sf_I_m_s2)
    return Perceived(omega_I_rad_s=w, sf_I_m_s2=f)


def cockpit_specific_force_I(t_s: np.ndarray, R_BI: np.ndarray, omega_I_rad_s: np.ndarray, *,
                             head_offset_m: np.ndarray, gravity_m_s2: float) -> np.ndarray:
    """Specific force felt at the pilot's head in a cockpit that only rotates, (N, 3), m/s^2.

    Parameters
    ----------
    t_s : (N,) array
        Times, s.
    R_BI : (N, 3, 3) array
        Cockpit orientations.
    omega_I_rad_s : (N, 3) array
        Cockpit angular velocity, cockpit axes, rad/s (its time derivative, by central
        differences, is the angular acceleration in cockpit axes).
    head_offset_m : (3,) array
        Head from the rings' centre, inner frame, m.
    gravity_m_s2 : float
        Gravity, m/s^2 (along base y, down).
    """
    R = np.asarray(R_BI, dtype=float)
    w = np.asarray(omega_I_rad_s, dtype=float)
    r = np.asarray(head_offset_m, dtype=float)
    if R.shape != (len(w), 3, 3) or w.shape[1:] != (3,) or r.shape != (3,):
        raise InputError(f"R_BI (N, 3, 3), omega (N, 3), head offset (3,) expected; got "
                         f"{R.shape}, {w.shape}, {r.shape}")
    f = -gravity_m_s2 * R[:, 1, :]  # R^T (0, -g, 0): minus g times the second row of R
    if np.any(r):
        wd = np.gradient(w, np.asarray(t_s, dtype=float), axis=0) if len(w) > 1 \
            else np.zeros_like(w)
        f = f + np.cross(wd, r) + np.cross(w, np.cross(w, r))
    return f


def rotation_error_rad_s(a: Perceived, b: Perceived) -> np.ndarray:
    """Per-sample perceived rotation error (rad/s, (N,)): the norm of the difference, each axis
    reduced by its threshold (dead zone). Symmetric in ``a`` and ``b``."""
    d = np.abs(a.omega_I_rad_s - b.omega_I_rad_s)
    return np.linalg.norm(np.maximum(d - ROTATION_THRESHOLD_RAD_S, 0.0), axis=1)


def sf_direction_error_rad(a: Perceived, b: Perceived, *,
                           gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample perceived specific-force direction error and its weight, each (N,).

    Returns
    -------
    angle_rad : (N,) array
        Angle between the two perceived forces less the direction threshold, >= 0, rad.
    weight : (N,) array
        ``min(|f_a|, |f_b|) / g`` clipped to [0, 1] (module docstring).
    """
    if a.sf_I_m_s2 is None or b.sf_I_m_s2 is None:
        raise InputError("the specific-force channel needs both pilots' specific force")
    fa, fb = a.sf_I_m_s2, b.sf_I_m_s2
    cross = np.linalg.norm(np.cross(fa, fb), axis=1)
    ang = np.arctan2(cross, np.sum(fa * fb, axis=1))  # accurate for small and large angles
    ang = np.maximum(ang - direction_threshold_rad(gravity_m_s2=gravity_m_s2), 0.0)
    na, nb = np.linalg.norm(fa, axis=1), np.linalg.norm(fb, axis=1)
    weight = np.clip(np.minimum(na, nb) / gravity_m_s2, 0.0, 1.0)
    return ang, weight


@dataclass(frozen=True)
class CueQuality:
    """The cue-quality metric of a flight (module docstring). ``None`` where undefined.

    Attributes
    ----------
    angular_velocity_error_deg_s, angular_velocity_still_deg_s : float
        RMS perceived rotation error of the simulator's pilot and of a still cockpit's, deg/s.
    angular_velocity_ratio : float or None
        Their ratio (None if the still cockpit's error is 0).
    sf_direction_error_deg, sf_direction_still_deg : float or None
        Weighted RMS perceived specific-force direction error, deg (None without a specific
        force).
    sf_direction_ratio : float or None
        Their ratio.
    mean_ratio : float or None
        Mean of the defined ratios.
    """

    angular_velocity_error_deg_s: float
    angular_velocity_still_deg_s: float
    angular_velocity_ratio: float | None
    sf_direction_error_deg: float | None
    sf_direction_still_deg: float | None
    sf_direction_ratio: float | None
    mean_ratio: float | None

    def as_dict(self) -> dict[str, float | None]:
        """The fields as a dict (for JSON summaries)."""
        return asdict(self)


def _ratio(err: float | None, still: float | None) -> float | None:
    if err is None or still is None or still <= 0.0:
        return None
    return err / still


def _rms(x: np.ndarray, w: np.ndarray | None = None) -> float:
    if w is None:
        return float(np.sqrt(np.mean(x * x)))
    s = float(np.sum(w))
    return float(np.sqrt(np.sum(w * x * x) / s)) if s > 0 else 0.0


def still_cockpit(n: int, *, gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular velocity and specific force of an upright cockpit at rest, each (n, 3)."""
    f = np.zeros((n, 3))
    f[:, 1] = -gravity_m_s2
    return np.zeros((n, 3)), f


def cue_quality(t_s: np.ndarray, *, aircraft_omega_I: np.ndarray,
                aircraft_sf_I: np.ndarray | None, cockpit_omega_I: np.ndarray,
                cockpit_sf_I: np.ndarray, gravity_m_s2: float) -> CueQuality:
    """The cue-quality metric (module docstring).

    Parameters
    ----------
    t_s : (N,) array
        Times, s.
    aircraft_omega_I, cockpit_omega_I : (N, 3) arrays
        Angular velocities of the aircraft (body rates mapped to cockpit axes) and of the
        cockpit, rad/s.
    aircraft_sf_I : (N, 3) array or None
        The aircraft's specific force in cockpit axes, m/s^2 (level flight ``(0, -g, 0)``).
    cockpit_sf_I : (N, 3) array
        The specific force at the simulator pilot's head (:func:`cockpit_specific_force_I`).
    gravity_m_s2 : float
        Gravity, m/s^2.
    """
    t = np.asarray(t_s, dtype=float)
    w0, f0 = still_cockpit(len(t), gravity_m_s2=gravity_m_s2)
    air = perceive(t, aircraft_omega_I, aircraft_sf_I)
    sim = perceive(t, cockpit_omega_I, None if aircraft_sf_I is None else cockpit_sf_I)
    still = perceive(t, w0, None if aircraft_sf_I is None else f0)
    w_err = math.degrees(_rms(rotation_error_rad_s(air, sim)))
    w_still = math.degrees(_rms(rotation_error_rad_s(air, still)))
    f_err = f_still = None
    if aircraft_sf_I is not None:
        a, wt = sf_direction_error_rad(air, sim, gravity_m_s2=gravity_m_s2)
        f_err = math.degrees(_rms(a, wt))
        a, wt = sf_direction_error_rad(air, still, gravity_m_s2=gravity_m_s2)
        f_still = math.degrees(_rms(a, wt))
    rw, rf = _ratio(w_err, w_still), _ratio(f_err, f_still)
    ratios = [r for r in (rw, rf) if r is not None]
    return CueQuality(
        angular_velocity_error_deg_s=w_err, angular_velocity_still_deg_s=w_still,
        angular_velocity_ratio=rw, sf_direction_error_deg=f_err, sf_direction_still_deg=f_still,
        sf_direction_ratio=rf, mean_ratio=float(np.mean(ratios)) if ratios else None)


def flight_signals(res: Any) -> dict[str, Any]:
    """The head motions of a :class:`~spheresim.pipeline.flight_result.FlyResult`: times,
    aircraft and cockpit angular velocity and specific force in cockpit axes (None: no force)."""
    t = res.t
    m = res.machine
    w_c = res.cockpit_omega_I()
    f_c = cockpit_specific_force_I(t, res.cockpit_R_BI(), w_c, head_offset_m=np.array(
        m.head_offset, dtype=float), gravity_m_s2=m.gravity)
    f = res.trace.specific_force_body_m_s2
    return {"t_s": t, "aircraft_omega_I": res.aircraft_omega_I(),
            "aircraft_sf_I": None if f is None else np.asarray(f) @ _P.T,
            "cockpit_omega_I": w_c, "cockpit_sf_I": f_c, "gravity_m_s2": m.gravity}


def perception_traces(res: Any) -> dict[str, Any]:
    """Per-sample perception of a ``FlyResult`` for plots: ``t_s``; ``aircraft``, ``cockpit``,
    ``still`` (:class:`Perceived`); ``rotation_error_rad_s`` and ``sf_direction_error_rad``
    ((N,) arrays or None) for ``cockpit`` and ``still`` (dicts keyed by those names); the
    specific forces themselves (``aircraft_sf_I``, ``cockpit_sf_I``, m/s^2)."""
    s = flight_signals(res)
    t, g = s["t_s"], s["gravity_m_s2"]
    has_f = s["aircraft_sf_I"] is not None
    w0, f0 = still_cockpit(len(t), gravity_m_s2=g)
    pil = {"aircraft": perceive(t, s["aircraft_omega_I"], s["aircraft_sf_I"]),
           "cockpit": perceive(t, s["cockpit_omega_I"], s["cockpit_sf_I"] if has_f else None),
           "still": perceive(t, w0, f0 if has_f else None)}
    rot = {k: rotation_error_rad_s(pil["aircraft"], pil[k]) for k in ("cockpit", "still")}
    sf = {k: sf_direction_error_rad(pil["aircraft"], pil[k], gravity_m_s2=g)[0] if has_f
          else None for k in ("cockpit", "still")}
    return {"t_s": t, **pil, "rotation_error_rad_s": rot, "sf_direction_error_rad": sf,
            "aircraft_sf_I": s["aircraft_sf_I"], "cockpit_sf_I": s["cockpit_sf_I"]}


def cue_quality_of_flight(res: Any) -> CueQuality:
    """:func:`cue_quality` of a flown maneuver (a ``FlyResult``)."""
    s = flight_signals(res)
    return cue_quality(s.pop("t_s"), **s)
