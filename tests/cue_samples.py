"""Synthetic aircraft samples for the cueing tests: a sample with the fields a source gives, an
aircraft flying given body rates and forces with its attitude integrated exactly, and helpers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

G = 9.80665  # m/s^2, standard gravity


@dataclass
class Sample:
    """The fields of :class:`spheresim.sources.base.FlightSample` the cueing reads."""

    t_s: float
    R_nb: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    specific_force_body_m_s2: np.ndarray | None = None
    extras: dict = field(default_factory=dict)


def flight(rates, forces, *, dt: float, R0=None) -> list[Sample]:
    """Samples every ``dt`` s of an aircraft flying body rates ``rates[k]`` (rad/s) with specific
    forces ``forces[k]`` (body, m/s^2; None: none), attitude integrated exactly (rates held
    over each step)."""
    R = np.eye(3) if R0 is None else R0
    out = []
    for k, (w, f) in enumerate(zip(rates, forces)):
        eul = Rotation.from_matrix(R).as_euler("ZYX")  # heading, pitch, roll
        out.append(Sample(k * dt, R.copy(), np.array([eul[2], eul[1], eul[0]]),
                          np.asarray(w, float), None if f is None else np.asarray(f, float)))
        R = R @ Rotation.from_rotvec(np.asarray(w) * dt).as_matrix()
    return out


def run(cue, samples, dt: float) -> list:
    """A cueing block's targets for ``samples`` (reset on the first, then steps of ``dt`` s)."""
    return [cue.reset(samples[0])] + [cue.step(s, dt) for s in samples[1:]]


def angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors, rad (accurate near 0 and pi)."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


def quality(samples, out, *, head=None):
    """The cue-quality metric of a block's targets ``out`` over ``samples`` (the cockpit where
    the targets ask, on time; the pilot's head ``head`` m from the centre, inner frame; None:
    the as-built machine's)."""
    from spheresim.model.machine import load_machine
    from spheresim.perception.metrics import cockpit_specific_force_I, cue_quality

    if head is None:
        head = load_machine("as-built").head_offset

    P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # body -> cockpit
    t = np.array([s.t_s for s in samples])
    R = np.array([o.R_BI for o in out])
    w = np.array([o.omega_I_rad_s for o in out])
    f_c = cockpit_specific_force_I(t, R, w, head_offset_m=np.array(head), gravity_m_s2=G)
    return cue_quality(t, aircraft_omega_I=np.array([P @ s.omega_body_rad_s for s in samples]),
                       aircraft_sf_I=np.array([P @ s.specific_force_body_m_s2 for s in samples]),
                       cockpit_omega_I=w, cockpit_sf_I=f_c, gravity_m_s2=G)
