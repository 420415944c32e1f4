"""Causal, running estimates of the cue-quality metric, for cueing laws that weigh their terms
as the metric does.

The metric (:mod:`spheresim.perception.metrics`) divides each channel's error by a still
cockpit's error on the same flight, so the worth of a degree of tilt against a degree per second
of rotation differs from flight to flight (1.8 deg of a still cockpit's force error in a light
aircraft's steep turns, 70 deg in an aileron roll). A cueing that minimises the sum of the two
channels' squared ratios needs those denominators while it flies: :class:`StillCockpitError`
estimates them from the aircraft's motion alone (the still cockpit's error is the aircraft
pilot's perception against nothing), sample by sample, with the metric's own models sampled as
the metric runs them (:func:`~.vestibular.sampled_siso`). Used by the model-predictive and
LQ-optimal modes (:mod:`spheresim.cueing.mpc`, :mod:`spheresim.cueing.optimal`).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from .vestibular import (
    ROTATION_THRESHOLD_RAD_S,
    canal_model,
    direction_threshold_rad,
    otolith_model,
    sampled_siso,
)

__all__ = ["StillCockpitError"]


@functools.lru_cache(maxsize=256)
def _aircraft_filters(dt_s: float):
    """The canal and otolith models sampled every ``dt_s`` (first-order hold, as the metric).
    Cached: a live source's jittered intervals, rounded to 0.1 ms by the callers, take a few
    dozen entries, each small."""
    return sampled_siso(canal_model(), dt_s), sampled_siso(otolith_model(), dt_s)


class StillCockpitError:
    """Running estimate of the metric's denominators: the mean squared perceived errors of a
    still cockpit so far, from the first sample on.

    Rotation: the aircraft pilot's perceived angular velocity (canals), each axis beyond its
    threshold, rad²/s². Force direction: the angle of the aircraft pilot's perceived force
    direction (otoliths on the direction) from upright, beyond the direction threshold,
    weighted by the perceived force's size in g clipped to 1 (the metric's weight), rad². Each
    starts from a prior worth ``prior_s`` seconds of flight at ``rotation_scale_rad_s`` and
    ``direction_scale_rad``; the rotation scale is also a floor of the rotation's estimate (on
    a flight that has not rotated, a take-off roll, it would go to zero).

    Parameters
    ----------
    prior_s : float, keyword-only
        Weight of the prior, s of flight (> 0; large: the prior, fixed).
    rotation_scale_rad_s, direction_scale_rad : float, keyword-only
        The prior's (and the rotation floor's) RMS errors, rad/s and rad.
    gravity_m_s2 : float, keyword-only
        g, m/s² (the weight's unit and the direction threshold's).

    Attributes
    ----------
    weight : float
        The metric's weight of the direction at the last sample (the perceived size in g,
        at most 1).
    """

    def __init__(self, *, prior_s: float, rotation_scale_rad_s: float,
                 direction_scale_rad: float, gravity_m_s2: float) -> None:
        self.prior_s = float(prior_s)
        self.rotation_scale_rad_s = float(rotation_scale_rad_s)
        self.direction_scale_rad = float(direction_scale_rad)
        self.gravity_m_s2 = float(gravity_m_s2)
        self.started = False
        self.zc = self.zo = np.zeros((0, 3))  # canal, otolith states (per axis in columns)
        self.u_last = np.array([0.0, -1.0, 0.0])  # upright until a force is seen
        self.n_rot = self.n_sf = self.sum_rot = self.sum_sf = 0.0
        self.weight = 1.0

    @classmethod
    def from_params(cls, par: Any) -> StillCockpitError:
        """From a cueing mode's parameters: ``normalisation_prior_s`` (s), the scales
        ``rotation_error_scale_deg_s`` (deg/s) and ``sf_direction_error_scale_deg`` (deg),
        ``gravity_m_s2``."""
        return cls(prior_s=par.normalisation_prior_s,
                   rotation_scale_rad_s=math.radians(par.rotation_error_scale_deg_s),
                   direction_scale_rad=math.radians(par.sf_direction_error_scale_deg),
                   gravity_m_s2=par.gravity_m_s2)

    def update(self, h: float, w_a: np.ndarray, f_a: np.ndarray) -> float:
        """Advance by one sample of period ``h`` (s) with the aircraft's angular velocity
        ``w_a`` (rad/s) and specific force ``f_a`` (m/s²), cockpit axes; returns ``R0 / S0``,
        1/s²: the still cockpit's mean squared rotation error over its force-direction error,
        the factor on a force term's weight (per rad²) against a rotation term's (per
        rad²/s²) that makes their sum the sum of the two channels' squared ratios."""
        (Ac, Bc, Cc, Dc), (Ao, Bo, Co, Do) = _aircraft_filters(h)
        n = float(np.linalg.norm(f_a))
        u = f_a / n if n > 1e-9 else self.u_last  # free fall: the last direction (as the metric)
        v = np.stack([w_a, u, f_a])  # (3 signals, 3 axes)
        if not self.started:  # adapted to the first sample
            self.zc = np.linalg.solve(np.eye(len(Ac)) - Ac, Bc[:, :1] @ v[None, 0])
            self.zo = np.linalg.solve(np.eye(len(Ao)) - Ao, Bo[:, :1] @ v[1:].reshape(1, 6))
            self.started = True
            prior = self.prior_s / h
            self.n_rot, self.n_sf = prior, prior
            self.sum_rot = prior * self.rotation_scale_rad_s ** 2
            self.sum_sf = prior * self.direction_scale_rad ** 2
        self.u_last = u
        p_w = Cc @ self.zc + Dc * v[0]
        po = (Co @ self.zo + Do * v[1:].reshape(1, 6)).reshape(2, 3)
        self.zc = Ac @ self.zc + Bc @ v[None, 0]
        self.zo = Ao @ self.zo + Bo @ v[1:].reshape(1, 6)
        e = np.maximum(np.abs(p_w[0]) - ROTATION_THRESHOLD_RAD_S, 0.0)
        self.sum_rot += float(e @ e)
        self.n_rot += 1.0
        d = po[0]
        theta = math.atan2(math.hypot(d[0], d[2]), -d[1])
        k = min(1.0, float(np.linalg.norm(po[1])) / self.gravity_m_s2)
        es = max(theta - direction_threshold_rad(gravity_m_s2=self.gravity_m_s2), 0.0)
        self.sum_sf += k * es * es
        self.n_sf += k
        self.weight = k
        r0 = max(self.sum_rot / self.n_rot, self.rotation_scale_rad_s ** 2)
        s0 = self.sum_sf / self.n_sf
        return r0 / max(s0, 1e-30)
