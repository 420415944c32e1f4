"""The sample gate: the checks every live sample passes before it reaches the cueing.

:class:`SampleGate` accepts anything with the attributes of a
:class:`~spheresim.sources.FlightSample` (a live source is trusted for nothing): finite time,
finite 3x3 proper rotation ``R_nb`` (to 1e-3), Euler angles that describe it (to 1e-3), finite
body rates within ``max_rate_rad_s``, a finite specific force if the cueing needs one; time
strictly after the last accepted sample; and an attitude within
``max_jump_rad + max_rate_rad_s * dt`` of the last accepted one (a single corrupt packet cannot
swing the target). A run of ``resync_after`` consecutive samples rejected only for their time
(earlier than the last accepted: a simulator restart) or their jump (the simulator moved the
aircraft), and consistent among themselves, is accepted as a *new stream*. Each rejection has a
reason (:data:`GATE_REASONS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..model.inverse_kinematics import rotation_defects
from . import rtcore
from .rtcore import all_finite, euler_defect

__all__ = ["GATE_REASONS", "CheckedSample", "SampleGate"]


#: Reasons the gate rejects a sample for.
GATE_REASONS = ("not_a_sample", "non_finite", "bad_shape", "bad_rotation", "euler_mismatch",
                "out_of_range", "incomplete", "out_of_order", "duplicate", "attitude_jump")


@dataclass(frozen=True)
class CheckedSample:
    """A sample that passed the gate (the fields the cueing uses, as clean arrays)."""

    t_s: float
    R_nb: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    specific_force_body_m_s2: np.ndarray | None


class _Reject(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(reason)
        self.reason, self.detail = reason, detail


def _array(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise _Reject("not_a_sample", f"{name} is not numeric: {type(value).__name__}") from None
    if a.shape != shape:
        raise _Reject("bad_shape", f"{name} has shape {a.shape}, expected {shape}")
    if not all_finite(a):
        raise _Reject("non_finite", f"{name} holds NaN/inf")
    return a


class SampleGate:
    """Checks every sample before it reaches the cueing (module docstring).

    Parameters
    ----------
    need_specific_force : bool, keyword-only
        Reject samples without a finite specific force (the specific-force cueing needs it).
    max_rate_rad_s : float, keyword-only
        Largest accepted |body rate| per axis, and the rate used for the jump allowance.
    max_jump_rad : float, keyword-only
        Attitude change allowed between samples on top of ``max_rate_rad_s * dt``.
    resync_after : int, keyword-only
        Consecutive consistent out-of-order/jump samples accepted as a new stream.

    Attributes
    ----------
    accepted : int
    rejected : dict[str, int]
    resyncs : int
    """

    def __init__(self, *, need_specific_force: bool = False, max_rate_rad_s: float = 20.0,
                 max_jump_rad: float = 0.35, resync_after: int = 5) -> None:
        self.need_specific_force = bool(need_specific_force)
        self.max_rate_rad_s = float(max_rate_rad_s)
        self.max_jump_rad = float(max_jump_rad)
        self.resync_after = int(resync_after)
        self.accepted = 0
        self.rejected: dict[str, int] = {}
        self.resyncs = 0
        self._last: CheckedSample | None = None
        self._pending: CheckedSample | None = None
        self._pending_n = 0

    def reset(self) -> None:
        """Forget the last accepted sample (the next valid one starts a new stream)."""
        self._last = None
        self._pending = None
        self._pending_n = 0

    def _parse(self, s: Any) -> CheckedSample:
        try:
            t_raw, R_raw = s.t_s, s.R_nb
            e_raw, w_raw = s.euler_rad, s.omega_body_rad_s
            f_raw = getattr(s, "specific_force_body_m_s2", None)
        except Exception as exc:  # anything without the attributes, or raising properties
            raise _Reject("not_a_sample", f"{type(s).__name__}: {exc!r}"[:200]) from None
        try:
            t = float(t_raw)
        except (TypeError, ValueError):
            raise _Reject("not_a_sample", f"t_s = {t_raw!r}"[:200]) from None
        if not math.isfinite(t):
            raise _Reject("non_finite", f"t_s = {t}")
        good = self._parse_good(R_raw, e_raw, w_raw)
        if good is not None:  # (a sample that fails is checked again, step by step, below)
            R, eul, w = good
        else:
            R, eul, w = self._parse_steps(R_raw, e_raw, w_raw)
        f = None
        if f_raw is not None:
            try:
                f = _array("specific_force_body_m_s2", f_raw, (3,))
            except _Reject:
                if self.need_specific_force:
                    raise
                f = None
        if f is None and self.need_specific_force:
            raise _Reject("incomplete", "no specific force (the specific-force cueing needs it)")
        return CheckedSample(t, R, eul, w, f)

    def _parse_good(self, R_raw, e_raw, w_raw):
        """``(R, euler, omega)`` as arrays if they pass every numeric check at once (the
        compiled :func:`~.rtcore.sample_checks`: one call for the six checks below), else
        None."""
        try:
            R = np.array(R_raw, dtype=float)
            eul = np.array(e_raw, dtype=float)
            w = np.array(w_raw, dtype=float)
        except (TypeError, ValueError):
            return None
        if R.shape != (3, 3) or eul.shape != (3,) or w.shape != (3,):
            return None
        if not rtcore.sample_checks(R, eul, w, self.max_rate_rad_s):
            return None
        return R, eul, w

    def _parse_steps(self, R_raw, e_raw, w_raw):
        """The checks of :meth:`_parse_good` one by one, raising the first that fails."""
        R = _array("R_nb", R_raw, (3, 3))
        dev, det = rotation_defects(R)  # the inverse kinematics' own check, compiled
        if dev > 1e-3 or det < 0.0:
            raise _Reject("bad_rotation", "R_nb is not a proper rotation")
        eul = _array("euler_rad", e_raw, (3,))
        if euler_defect(R, eul) > 1e-3:
            raise _Reject("euler_mismatch", "euler_rad does not describe R_nb")
        w = _array("omega_body_rad_s", w_raw, (3,))
        w_max = rtcore.abs_max(w)
        if w_max > self.max_rate_rad_s:
            raise _Reject("out_of_range", f"body rate {w_max:.3g} rad/s")
        return R, eul, w

    def _against(self, ref: CheckedSample, c: CheckedSample) -> None:
        if c.t_s <= ref.t_s:
            raise _Reject("duplicate" if c.t_s == ref.t_s else "out_of_order",
                          f"t_s = {c.t_s:.6g} after {ref.t_s:.6g}")
        ang = rtcore.rotation_angle(ref.R_nb, c.R_nb)
        allow = self.max_jump_rad + self.max_rate_rad_s * (c.t_s - ref.t_s)
        if ang > allow:
            raise _Reject("attitude_jump", f"{math.degrees(ang):.1f} deg in "
                          f"{c.t_s - ref.t_s:.4g} s (allowed {math.degrees(allow):.1f} deg)")

    def check(self, sample: Any) -> tuple[CheckedSample | None, str | None, str, bool]:
        """Check one sample.

        Returns
        -------
        (checked, reason, detail, new_stream)
            ``checked`` is None when rejected (then ``reason`` and ``detail`` say why);
            ``new_stream`` is True when this sample starts a new stream (first one, or a resync).
        """
        try:
            c = self._parse(sample)
            if self._last is None:
                self._accept(c)
                return c, None, "", True
            try:
                self._against(self._last, c)
            except _Reject as rej:
                if rej.reason in ("out_of_order", "attitude_jump"):
                    if self._pending is not None:
                        try:
                            self._against(self._pending, c)
                            self._pending_n += 1
                        except _Reject:
                            self._pending_n = 1
                    else:
                        self._pending_n = 1
                    self._pending = c
                    if self._pending_n >= self.resync_after:
                        self.resyncs += 1
                        self._accept(c)
                        return c, None, f"resync after {self.resync_after} samples", True
                raise
            self._accept(c)
            return c, None, "", False
        except _Reject as rej:
            self.rejected[rej.reason] = self.rejected.get(rej.reason, 0) + 1
            return None, rej.reason, rej.detail, False

    def _accept(self, c: CheckedSample) -> None:
        self._last = c
        self._pending = None
        self._pending_n = 0
        self.accepted += 1
