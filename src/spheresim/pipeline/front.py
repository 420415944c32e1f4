"""The front half of the one pipeline: motion cueing -> inverse kinematics -> reference shaping,
once per flight sample.

The same :class:`FrontEnd` serves the offline ``fly`` and the batch engine (over a whole trace,
:meth:`FrontEnd.run`) and the real-time loop (per arriving sample,
:class:`~spheresim.runtime.live_chain.LiveChain`), so every path turns a flight sample into a
reference the same way.

Per sample ``k`` the cueing block gives a target orientation, the inverse kinematics the
continuous joint angles ``q_target`` nearest the previous ones, and the shaper moves towards
them over the next interval ``dt_shape`` with one constant acceleration: a *segment*
``(dt_shape, q0, qd0, qdd)`` whose motion over the interval is the exact quadratic
``q0 + qd0 tau + qdd tau^2 / 2``. Offline the next interval is known (the trace's next time
stamp); live it is not, and the interval since the previous sample stands in for it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..control.shaping import (
    N_SHAPER,
    N_SHAPER_STATE,
    AxisLimits,
    ReferenceShaper,
    shaper_segment,
    shaper_step,
)
from ..cueing import CueTarget, give_flight, make_cueing
from ..model.inverse_kinematics import InverseKinematics, joint_angles

__all__ = ["FrontEnd", "FrontStep", "ManeuverFront"]


@dataclass(frozen=True)
class FrontStep:
    """What the front end made of one sample.

    Attributes
    ----------
    target : CueTarget
        The cueing block's target (orientation, angular velocity, felt gravity).
    q_target : (3,) array
        Joint angles of the target (rad, unwrapped).
    q0, qd0 : (3,) arrays
        The shaped reference at the start of the segment (rad, rad/s).
    qdd : (3,) array
        Its constant acceleration over the segment (rad/s²).
    dt : float
        The segment's length (s).
    capability_exceeded : (3,) bool array
        Per axis: at the segment's end the reference departs from the target (the target asks
        more than the machine can do).
    """

    target: CueTarget
    q_target: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    qdd: np.ndarray
    dt: float
    capability_exceeded: np.ndarray


@dataclass
class ManeuverFront:
    """The front part of a flown maneuver on the source's time base (N samples): cueing target
    orientations (N, 3, 3), IK targets, the shaped reference and its acceleration (N, 3 each, rad,
    rad/s, rad/s²) and where the shaping had to depart from the target (N, 3 bool)."""

    target_R_BI: np.ndarray
    q_target: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    capability_exceeded: np.ndarray


class FrontEnd:
    """Cueing, inverse kinematics and shaping as one block, stepped once per flight sample.

    Parameters
    ----------
    limits : AxisLimits
        Shaping limits (``AxisLimits.for_flight(machine)``: the motors' within the pilot's).
    cueing : str
        A cueing mode of :data:`spheresim.cueing.CUEING_MODES`.
    cueing_params : path, optional
        TOML file of cueing parameters (None: the shipped defaults).
    """

    def __init__(self, limits: AxisLimits, *, cueing: str,
                 cueing_params: str | Path | None = None) -> None:
        self.cueing = cueing
        # The machine's limits also reach the cueing: the perceptual mode keeps the cockpit's
        # motion within what the rings can do (lock-aware), instead of leaving it to the shaper.
        self.cue = make_cueing(cueing, cueing_params, limits=limits)
        self.ik = InverseKinematics()
        self.shaper = ReferenceShaper(limits)
        self.q_target = np.full(3, np.nan)

    @staticmethod
    def warm_up() -> None:
        """Call the compiled laws of the front half once (numba compiles, or loads from its
        cache, on the first call), so that a real-time loop does not pay for it in a tick."""
        joint_angles(np.eye(3), np.zeros(3))
        shaper_step(np.ones(N_SHAPER), 0, np.zeros(3), 1e-3, np.zeros(N_SHAPER_STATE), 0)
        shaper_segment(np.ones(N_SHAPER), np.zeros(N_SHAPER_STATE), np.zeros(3), 1e-3, 1e-3,
                       np.zeros((3, 3)), np.zeros(3, dtype=bool))

    def reset(self, sample: Any, *, q_anchor: np.ndarray | None = None,
              start_at_anchor: bool = False) -> FrontStep:
        """Start on ``sample`` at rest: the cueing restarts, the joint angles are the solution
        nearest ``q_anchor`` (rad; zeros if omitted) and the shaper holds them. Returns the
        sample's step (a zero-length segment at rest).

        ``start_at_anchor``: a cueing whose start is free (``starts_anywhere``: the perceptual
        and model-predictive modes) starts with the cockpit at ``q_anchor`` itself, where the
        machine is, instead of at the orientation the sample's force asks for; its tilt
        coordination (the perceptual mode's below the rotation threshold) then brings the felt
        force in. The live chain's restarts use it: a
        restart on one sample would otherwise take that sample's force, a transient as often
        as not, as the cockpit's start (runtime.md)."""
        anchor = None if q_anchor is None else np.asarray(q_anchor, float)
        if start_at_anchor and anchor is not None and getattr(self.cue, "starts_anywhere",
                                                              False):
            target = self.cue.reset(sample, q_start=anchor)
        else:
            target = self.cue.reset(sample)
        q = joint_angles(target.R_BI, anchor)
        self.ik.reset(q)
        self.shaper.reset(q)
        self.q_target = q
        zero = np.zeros(3)
        return FrontStep(target, q, q.copy(), zero, zero.copy(), 0.0, np.zeros(3, dtype=bool))

    def step(self, sample: Any, dt_s: float, *, dt_shape_s: float | None = None) -> FrontStep:
        """Advance to ``sample``, ``dt_s`` (s) after the previous one, and shape towards its
        target over ``dt_shape_s`` (s; default ``dt_s``)."""
        target, q_t = self.target(sample, dt_s)
        return self._shape(target, q_t, dt_s if dt_shape_s is None else dt_shape_s)

    def target(self, sample: Any, dt_s: float) -> tuple[CueTarget, np.ndarray]:
        """The first two blocks alone: the cue target of ``sample`` (``dt_s`` s after the
        previous one) and its joint angles (rad). With :meth:`shape` this is :meth:`step`, split
        so that the costly part can run in another process (the real-time loop's worker)."""
        target = self.cue.step(sample, dt_s)
        return target, self.ik.step(target.R_BI, dt_s)

    def shape(self, q_target: np.ndarray, dt_s: float) -> tuple[float, np.ndarray, np.ndarray,
                                                                np.ndarray]:
        """The shaper alone: a segment of ``dt_s`` (s) towards ``q_target`` (rad). Returns
        ``(dt, q0, qd0, qdd)``."""
        q0, qd0 = self.shaper.q, self.shaper.qd
        self.shaper.step(np.asarray(q_target, dtype=float), dt_s)
        self.q_target = np.asarray(q_target, dtype=float)
        return dt_s, q0, qd0, self.shaper.qdd

    def shape_into(self, q_target: np.ndarray, dt_s: float, seg: np.ndarray) -> None:
        """:meth:`shape` written into ``seg`` (3, 3): ``q0``, ``qd0``, ``qdd`` of the segment
        (no arrays made; the live chain's per-sample call)."""
        self.shaper.step_segment(q_target, dt_s, seg)
        self.q_target = np.asarray(q_target, dtype=float)

    def hold(self, dt_s: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """A segment of ``dt_s`` (s) towards the last target, held (no new sample: the
        reference brakes onto it within the shaping limits). Returns ``(dt, q0, qd0, qdd)``."""
        q0, qd0 = self.shaper.q, self.shaper.qd
        self.shaper.step(self.q_target, dt_s)
        return dt_s, q0, qd0, self.shaper.qdd

    def _shape(self, target: CueTarget, q_t: np.ndarray, dt: float) -> FrontStep:
        q0, qd0 = self.shaper.q, self.shaper.qd
        self.shaper.step(q_t, dt)
        self.q_target = q_t
        return FrontStep(target, q_t, q0, qd0, self.shaper.qdd, dt,
                         self.shaper.capability_exceeded.copy())

    def run(self, trace: Any, *, progress: Callable[[], None] | None = None) -> ManeuverFront:
        """The front part of a whole trace (a :class:`~spheresim.sources.FlightTrace`): at each
        sample the reference before its segment, the segment's acceleration over the interval
        to the next sample, the target. The machine starts at rest at the first target.
        ``progress`` is called once per sample. A cueing that uses the flight's future
        (``mpc-preview``) is given the whole trace first."""
        give_flight(self.cue, trace)
        t = np.asarray(trace.t_s)
        n = len(t)
        arr = {k: np.zeros((n, 3)) for k in ("q_target", "q_ref", "qd_ref", "qdd_ref")}
        targets = np.zeros((n, 3, 3))
        cap = np.zeros((n, 3), dtype=bool)
        for k in range(n):
            # The last sample's segment has no successor: it gets the previous interval.
            dt_next = (t[k + 1] - t[k]) if k < n - 1 else (t[k] - t[k - 1] if n > 1 else 1e-3)
            if k == 0:
                first = self.reset(trace.sample(0))
                s = self._shape(first.target, first.q_target, dt_next)
            else:
                s = self.step(trace.sample(k), t[k] - t[k - 1], dt_shape_s=dt_next)
            targets[k] = s.target.R_BI
            arr["q_target"][k], arr["q_ref"][k], arr["qd_ref"][k] = s.q_target, s.q0, s.qd0
            arr["qdd_ref"][k] = s.qdd
            cap[k] = s.capability_exceeded
            if progress is not None:
                progress()
        return ManeuverFront(targets, arr["q_target"], arr["q_ref"], arr["qd_ref"],
                             arr["qdd_ref"], cap)
