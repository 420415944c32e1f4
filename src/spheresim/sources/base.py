"""Flight samples, flight traces and the flight-source protocol.

A *flight source* produces the aircraft motion that drives the motion-cueing pipeline: a time
ordered stream of :class:`FlightSample`. :func:`collect` gathers a whole stream into a
:class:`FlightTrace` (arrays over the samples), which is what the cueing code consumes.

Conventions (``docs/conventions.md``): aircraft body axes x forward, y right wing, z down;
earth axes north-east-down (NED); Euler angles 3-2-1 (heading, then pitch, then roll) as JSBSim
reports them; SI units and radians throughout.

The Euler 3-2-1 helpers at the end of this module (``euler321_to_R``, ``R_to_euler321``) are
vectorised over leading axes and are used by the sources; the exponential and logarithm of
rotations are :mod:`spheresim.rotations`'.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from spheresim.errors import InputError

__all__ = ["FlightSample", "FlightSource", "FlightTrace", "R_to_euler321", "collect",
           "euler321_to_R"]

#: Largest accepted deviation of ``R_nb`` from a proper rotation (``|R^T R - I|``, ``det - 1``).
_ORTHO_TOL = 1e-6
#: Largest accepted difference between ``R_nb`` and the rotation built from ``euler_rad``.
_EULER_TOL = 1e-6


# ---------------------------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------------------------
def _fmt(value: Any) -> str:
    """Short printable form of a (possibly array) value for error messages."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        return repr(arr.item()) if arr.dtype != object else repr(value)
    with np.printoptions(precision=6, threshold=8, edgeitems=2):
        return f"array of shape {arr.shape} {np.array2string(arr.ravel()[:6])}"


def _as_float_array(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Convert ``value`` to a read-only float array of the given shape (``None`` = any size).

    Raises
    ------
    InputError
        If it is not numeric, has the wrong shape or holds NaN/inf values.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{name}: expected a numeric array of shape {_shape_str(shape)}, got {_fmt(value)}"
        ) from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise InputError(f"{name}: expected shape {_shape_str(shape)}, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(
            f"{name}: expected finite values, got {float(arr[idx])!r} at index "
            f"{idx if len(idx) > 1 else idx[0]}"
        )
    arr.setflags(write=False)
    return arr


def _shape_str(shape: tuple[int | None, ...]) -> str:
    return (
        "("
        + ", ".join("N" if s is None else str(s) for s in shape)
        + ("," if len(shape) == 1 else "")
        + ")"
    )


def _check_rotations(name: str, R: np.ndarray) -> None:
    """Raise InputError unless every ``R[..., :, :]`` is a proper rotation matrix."""
    RtR = np.swapaxes(R, -1, -2) @ R
    ortho_err = np.abs(RtR - np.eye(3)).reshape(*R.shape[:-2], 9).max(axis=-1)
    det_err = np.abs(np.linalg.det(R) - 1.0)
    err = np.maximum(ortho_err, det_err)
    if np.any(err > _ORTHO_TOL):
        i = int(np.argmax(np.atleast_1d(err)))
        where = f" at sample {i}" if R.ndim == 3 else ""
        raise InputError(
            f"{name}: expected proper rotation matrices (orthonormal, det = +1, within "
            f"{_ORTHO_TOL:g}){where}, got deviation {float(np.atleast_1d(err)[i]):.3g} "
            f"(det = {float(np.atleast_1d(np.linalg.det(R))[i]):.6g})"
        )


def _check_euler_matches(R: np.ndarray, euler: np.ndarray) -> None:
    """Raise InputError if ``euler`` (roll, pitch, heading) does not describe ``R``."""
    R_e = euler321_to_R(euler[..., 0], euler[..., 1], euler[..., 2])
    err = np.abs(R_e - R).reshape(*R.shape[:-2], 9).max(axis=-1)
    if np.any(err > _EULER_TOL):
        i = int(np.argmax(np.atleast_1d(err)))
        e = np.degrees(np.atleast_2d(euler)[i])
        where = f" at sample {i}" if R.ndim == 3 else ""
        raise InputError(
            f"euler_rad{where}: (roll, pitch, heading) = ({e[0]:.4f}, {e[1]:.4f}, {e[2]:.4f}) deg "
            f"does not describe R_nb (max element difference {float(np.atleast_1d(err)[i]):.3g}); "
            "expected Euler 3-2-1 angles of the body-to-NED rotation"
        )


# ---------------------------------------------------------------------------------------------
# data classes
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FlightSample:
    """The aircraft state at one instant.

    Parameters
    ----------
    t_s : float
        Time, s.
    R_nb : numpy.ndarray, shape (3, 3)
        Attitude: maps body-frame coordinates (x forward, y right, z down) to NED earth
        coordinates, ``v_ned = R_nb @ v_body``.
    euler_rad : numpy.ndarray, shape (3,)
        Euler 3-2-1 angles ``(roll, pitch, heading)``, rad, as the source reports them (not
        re-normalised); ``R_nb = Rz(heading) @ Ry(pitch) @ Rx(roll)``.
    omega_body_rad_s : numpy.ndarray, shape (3,)
        Angular velocity of the body relative to the earth frame, in body axes ``(p, q, r)``,
        rad/s.
    specific_force_body_m_s2 : numpy.ndarray, shape (3,), or None
        Body-axis specific force (non-gravitational force / mass), m/s^2; about ``[0, 0, -9.81]``
        in level flight (z is down). ``None`` when the source does not provide it.
    extras : dict[str, float]
        Further source-specific scalars (``altitude_m``, ``airspeed_m_s``, ...), SI units with the
        unit in the name.

    Raises
    ------
    InputError
        On wrong shapes, non-finite values, a matrix that is not a rotation, or Euler angles
        that do not describe ``R_nb``.
    """

    t_s: float
    R_nb: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    specific_force_body_m_s2: np.ndarray | None = None
    extras: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            t = float(self.t_s)
        except (TypeError, ValueError) as exc:
            raise InputError(f"t_s: expected a number (s), got {self.t_s!r}") from exc
        if not math.isfinite(t):
            raise InputError(f"t_s: expected a finite time (s), got {t!r}")
        object.__setattr__(self, "t_s", t)
        R = _as_float_array("R_nb", self.R_nb, (3, 3))
        _check_rotations("R_nb", R)
        object.__setattr__(self, "R_nb", R)
        eul = _as_float_array("euler_rad", self.euler_rad, (3,))
        _check_euler_matches(R, eul)
        object.__setattr__(self, "euler_rad", eul)
        object.__setattr__(
            self,
            "omega_body_rad_s",
            _as_float_array("omega_body_rad_s", self.omega_body_rad_s, (3,)),
        )
        if self.specific_force_body_m_s2 is not None:
            object.__setattr__(
                self,
                "specific_force_body_m_s2",
                _as_float_array("specific_force_body_m_s2", self.specific_force_body_m_s2, (3,)),
            )
        object.__setattr__(self, "extras", _check_extras_scalar(self.extras))


def _check_extras_scalar(extras: Mapping[str, Any]) -> dict[str, float]:
    if not isinstance(extras, Mapping):
        raise InputError(f"extras: expected a mapping name -> float, got {type(extras).__name__}")
    out: dict[str, float] = {}
    for k, v in extras.items():
        if not isinstance(k, str):
            raise InputError(f"extras: expected string keys, got {k!r}")
        try:
            fv = float(v)
        except (TypeError, ValueError) as exc:
            raise InputError(f"extras[{k!r}]: expected a number, got {v!r}") from exc
        if not math.isfinite(fv):
            raise InputError(f"extras[{k!r}]: expected a finite number, got {fv!r}")
        out[k] = fv
    return out


@dataclass(frozen=True, eq=False)
class FlightTrace:
    """A whole flight: the fields of :class:`FlightSample` stacked over N samples.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing times, s.
    R_nb : numpy.ndarray, shape (N, 3, 3)
        Body-to-NED rotation matrices.
    euler_rad : numpy.ndarray, shape (N, 3)
        ``(roll, pitch, heading)`` per sample, rad, as reported by the source.
    omega_body_rad_s : numpy.ndarray, shape (N, 3)
        Body angular rates ``(p, q, r)``, rad/s.
    specific_force_body_m_s2 : numpy.ndarray, shape (N, 3), or None
        Body-axis specific force, m/s^2, or ``None`` if the source has none.
    extras : dict[str, numpy.ndarray]
        Further per-sample scalars, each of shape (N,).
    name : str
        A label for the flight (e.g. ``"jsbsim:loop"``).

    Raises
    ------
    InputError
        On inconsistent lengths, wrong shapes, non-finite values, non-increasing time, matrices
        that are not rotations or Euler angles that do not describe them. The message names the
        field, the offending value and what was expected.

    Notes
    -----
    The arrays are stored read-only. A trace is itself iterable over its samples and has a
    ``name``, so it is also a :class:`FlightSource`. Equality is identity (comparing arrays
    element-wise has no single truth value).
    """

    t_s: np.ndarray
    R_nb: np.ndarray
    euler_rad: np.ndarray
    omega_body_rad_s: np.ndarray
    specific_force_body_m_s2: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    name: str = "trace"

    def __post_init__(self) -> None:
        t = _as_float_array("t_s", self.t_s, (None,))
        n = t.shape[0]
        if n == 0:
            raise InputError("t_s: expected at least one sample, got an empty array")
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise InputError(
                f"t_s: expected strictly increasing times, got t_s[{i + 1}] = {float(t[i + 1])!r} "
                f"after t_s[{i}] = {float(t[i])!r}"
            )
        object.__setattr__(self, "t_s", t)
        R = _as_float_array("R_nb", self.R_nb, (n, 3, 3))
        _check_rotations("R_nb", R)
        object.__setattr__(self, "R_nb", R)
        eul = _as_float_array("euler_rad", self.euler_rad, (n, 3))
        _check_euler_matches(R, eul)
        object.__setattr__(self, "euler_rad", eul)
        object.__setattr__(
            self,
            "omega_body_rad_s",
            _as_float_array("omega_body_rad_s", self.omega_body_rad_s, (n, 3)),
        )
        if self.specific_force_body_m_s2 is not None:
            object.__setattr__(
                self,
                "specific_force_body_m_s2",
                _as_float_array("specific_force_body_m_s2", self.specific_force_body_m_s2, (n, 3)),
            )
        if not isinstance(self.extras, Mapping):
            raise InputError(
                f"extras: expected a mapping name -> array of shape (N,), got "
                f"{type(self.extras).__name__}"
            )
        extras: dict[str, np.ndarray] = {}
        for k, v in self.extras.items():
            if not isinstance(k, str):
                raise InputError(f"extras: expected string keys, got {k!r}")
            extras[k] = _as_float_array(f"extras[{k!r}]", v, (n,))
        object.__setattr__(self, "extras", extras)
        if not isinstance(self.name, str):
            raise InputError(f"name: expected a string, got {self.name!r}")

    # -- access ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def __iter__(self) -> Iterator[FlightSample]:
        for i in range(len(self)):
            yield self.sample(i)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t_s[-1] - self.t_s[0])

    def sample(self, i: int) -> FlightSample:
        """Return sample ``i`` (negative indices count from the end).

        Raises
        ------
        IndexError
            If ``i`` is out of range.
        """
        n = len(self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"sample index must be an integer, got {i!r}")
        if not -n <= i < n:
            raise IndexError(f"sample index {i} out of range for a trace of {n} samples")
        sf = self.specific_force_body_m_s2
        # The trace's (read-only) arrays were checked as a whole in __post_init__; checking
        # each sample again cost ~0.3 ms a sample here, a third of a 1 kHz tick.
        s = object.__new__(FlightSample)
        for name, value in (("t_s", float(self.t_s[i])), ("R_nb", self.R_nb[i]),
                            ("euler_rad", self.euler_rad[i]),
                            ("omega_body_rad_s", self.omega_body_rad_s[i]),
                            ("specific_force_body_m_s2", None if sf is None else sf[i]),
                            ("extras", {k: float(v[i]) for k, v in self.extras.items()})):
            object.__setattr__(s, name, value)
        return s

    @classmethod
    def from_samples(cls, samples: Sequence[FlightSample], *, name: str = "trace") -> FlightTrace:
        """Stack a sequence of samples into a trace.

        Parameters
        ----------
        samples : sequence of FlightSample
            In time order. Either all or none carry a specific force, and all carry the same
            ``extras`` keys.
        name : str, optional
            Label of the trace.

        Raises
        ------
        InputError
            If ``samples`` is empty, holds something else than FlightSample, mixes samples with
            and without specific force, or has differing ``extras`` keys.
        """
        samples = list(samples)
        if not samples:
            raise InputError("samples: expected at least one FlightSample, got none")
        for i, s in enumerate(samples):
            if not isinstance(s, FlightSample):
                raise InputError(f"samples[{i}]: expected a FlightSample, got {type(s).__name__}")
        has_sf = [s.specific_force_body_m_s2 is not None for s in samples]
        if any(has_sf) and not all(has_sf):
            i = has_sf.index(not has_sf[0])
            raise InputError(
                f"samples[{i}].specific_force_body_m_s2: expected "
                f"{'an array' if has_sf[0] else 'None'} like samples[0], got "
                f"{'None' if has_sf[0] else 'an array'}"
            )
        keys = set(samples[0].extras)
        for i, s in enumerate(samples):
            if set(s.extras) != keys:
                raise InputError(
                    f"samples[{i}].extras: expected the keys {sorted(keys)} of samples[0], got "
                    f"{sorted(s.extras)}"
                )
        # all the samples have a specific force or none (checked above)
        forces = [s.specific_force_body_m_s2 for s in samples
                  if s.specific_force_body_m_s2 is not None]
        return cls(
            t_s=np.array([s.t_s for s in samples]),
            R_nb=np.stack([s.R_nb for s in samples]),
            euler_rad=np.stack([s.euler_rad for s in samples]),
            omega_body_rad_s=np.stack([s.omega_body_rad_s for s in samples]),
            specific_force_body_m_s2=np.stack(forces) if forces else None,
            extras={k: np.array([s.extras[k] for s in samples]) for k in sorted(keys)},
            name=name,
        )


# ---------------------------------------------------------------------------------------------
# the source protocol
# ---------------------------------------------------------------------------------------------
@runtime_checkable
class FlightSource(Protocol):
    """Anything with a ``name`` that iterates over :class:`FlightSample` in time order."""

    name: str

    def __iter__(self) -> Iterator[FlightSample]: ...


def collect(source: Iterable[FlightSample], *, progress: bool = False) -> FlightTrace:
    """Run a flight source to its end and return the whole flight as a trace.

    Parameters
    ----------
    source : FlightSource
        The source; its ``name`` (if any) becomes the trace name.
    progress : bool, optional
        Show a progress bar on stderr (uses ``source.expected_samples`` as the total when the
        source provides it).

    Returns
    -------
    FlightTrace

    Raises
    ------
    InputError
        If the source yields something else than FlightSample, yields nothing, or yields
        samples out of time order.
    """
    name = str(getattr(source, "name", type(source).__name__))
    samples: list[FlightSample] = []
    if progress:
        from rich.console import Console
        from rich.progress import Progress

        total = getattr(source, "expected_samples", None)
        with Progress(console=Console(file=sys.stderr), transient=True) as bar:
            task = bar.add_task(f"flying {name}", total=total)
            for s in source:
                samples.append(s)
                bar.advance(task)
    else:
        samples = list(source)
    return FlightTrace.from_samples(samples, name=name)


# ---------------------------------------------------------------------------------------------
# Euler 3-2-1 conversions (vectorised over leading axes)
# ---------------------------------------------------------------------------------------------
def euler321_to_R(roll: Any, pitch: Any, heading: Any) -> np.ndarray:
    """Body-to-NED rotation ``Rz(heading) @ Ry(pitch) @ Rx(roll)`` from Euler 3-2-1 angles (rad).

    Accepts scalars or arrays of equal shape ``S``; returns shape ``S + (3, 3)``.
    """
    phi, th, psi = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (roll, pitch, heading))
    )
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(th), np.sin(th)
    cp, sp = np.cos(psi), np.sin(psi)
    R = np.empty(phi.shape + (3, 3))
    R[..., 0, 0] = ct * cp
    R[..., 0, 1] = sf * st * cp - cf * sp
    R[..., 0, 2] = cf * st * cp + sf * sp
    R[..., 1, 0] = ct * sp
    R[..., 1, 1] = sf * st * sp + cf * cp
    R[..., 1, 2] = cf * st * sp - sf * cp
    R[..., 2, 0] = -st
    R[..., 2, 1] = sf * ct
    R[..., 2, 2] = cf * ct
    return R


def R_to_euler321(R: np.ndarray) -> np.ndarray:
    """Euler 3-2-1 angles ``(roll, pitch, heading)`` (rad) of body-to-NED rotations ``R``.

    Ranges: roll in (-pi, pi], pitch in [-pi/2, pi/2], heading in [0, 2 pi) (JSBSim's
    convention). At pitch = +-90 deg (gimbal lock) roll is set to 0 and the whole rotation about
    the vertical goes into heading. Shape ``S + (3, 3)`` -> ``S + (3,)``.
    """
    R = np.asarray(R, dtype=float)
    cos_pitch = np.hypot(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arctan2(-R[..., 2, 0], cos_pitch)  # accurate near +-90 deg, unlike arcsin
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    heading = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    lock = cos_pitch < 1e-9
    if np.any(lock):
        roll = np.where(lock, 0.0, roll)
        heading = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), heading)
    heading = np.mod(heading, 2.0 * np.pi)
    heading = np.where(heading >= 2.0 * np.pi, 0.0, heading)
    return np.stack([roll, pitch, heading], axis=-1)


