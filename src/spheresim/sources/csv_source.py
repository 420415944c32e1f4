"""Flight source: replay of a recorded flight from a CSV file.

File format
-----------
A header line with column names, then one row per sample (comma separated; blank lines and
lines starting with ``#`` are ignored).

Required columns
    ``t`` (time, s, strictly increasing), ``roll_deg``, ``pitch_deg``, ``heading_deg`` (Euler
    3-2-1 angles of the body-to-NED rotation, degrees; any branch: the orientation is what
    counts, so a recorder that flips heading and roll by 180 deg when pitch passes +-90 deg is
    fine).
Optional groups (all three columns of a group, or none)
    ``p_rad_s, q_rad_s, r_rad_s``: body rates, rad/s;
    ``fx_m_s2, fy_m_s2, fz_m_s2``: body-axis specific force, m/s^2.
Any other column
    Kept as a per-sample extra (it must be numeric), e.g. ``altitude_m``.

When the rates are missing they are derived from the *orientation*, never by differentiating
Euler angles: with ``R_k`` the body-to-NED matrix of row ``k``, the body rate over each interval
is ``log(R_k^T R_{k+1}) / (t_{k+1} - t_k)`` (the rotation vector of the relative rotation,
expressed in body axes), and the value at a row is the time-weighted average of the two
adjacent intervals (a centred, second-order difference; linear extrapolation at both ends).
This is exact for a constant body rate and has no spike where Euler angles jump.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from spheresim.errors import InputError
from spheresim.inputs import read_user_text
from spheresim.rotations import log_so3
from spheresim.sources.base import FlightSample, FlightTrace, euler321_to_R

__all__ = ["CSVSource", "body_rates_from_orientation"]

_REQUIRED = ("t", "roll_deg", "pitch_deg", "heading_deg")
_RATES = ("p_rad_s", "q_rad_s", "r_rad_s")
_FORCE = ("fx_m_s2", "fy_m_s2", "fz_m_s2")
#: Largest rotation between two rows for which rates are derived (beyond it the sampling is too
#: coarse to tell which way the body turned).
_MAX_STEP_RAD = math.radians(90.0)
#: Smallest time step between rows, s: no recording is sampled faster than 1 MHz.
_MIN_STEP_S = 1e-6


def body_rates_from_orientation(t_s: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
    """Body angular rates from a sequence of orientations.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (N,)
        Strictly increasing times, s (N >= 2).
    R_nb : numpy.ndarray, shape (N, 3, 3)
        Body-to-NED rotation matrices.

    Returns
    -------
    numpy.ndarray, shape (N, 3)
        ``(p, q, r)`` in body axes, rad/s: ``log(R_k^T R_{k+1}) / dt_k`` on each interval,
        interpolated to the samples (centred), linearly extrapolated at the ends.

    Raises
    ------
    InputError
        Fewer than 2 samples, or an interval over which the body turns more than 90 deg.
    """
    t = np.asarray(t_s, dtype=float)
    R = np.asarray(R_nb, dtype=float)
    n = t.shape[0]
    if n < 2:
        raise InputError(
            f"cannot derive body rates from {n} sample(s): expected at least 2 rows (or give "
            "the p_rad_s, q_rad_s, r_rad_s columns)"
        )
    dt = np.diff(t)
    rel = np.swapaxes(R[:-1], -1, -2) @ R[1:]
    w = log_so3(rel)  # (N-1, 3) rotation vectors, body axes of the earlier sample
    ang = np.linalg.norm(w, axis=-1)
    if np.any(ang > _MAX_STEP_RAD):
        i = int(np.argmax(ang))
        raise InputError(
            f"the orientation changes by {math.degrees(ang[i]):.1f} deg between samples {i} and "
            f"{i + 1} (t = {t[i]:g} s to {t[i + 1]:g} s); expected at most "
            f"{math.degrees(_MAX_STEP_RAD):.0f} deg to derive body rates: sample faster or give "
            "the rate columns"
        )
    mid = w / dt[:, None]  # rates at the interval midpoints
    if n == 2:
        return np.repeat(mid, 2, axis=0)
    out = np.empty((n, 3))
    # interior: linear interpolation between the two adjacent midpoints
    a = dt[:-1] / (dt[:-1] + dt[1:])  # weight of the later midpoint
    out[1:-1] = (1.0 - a)[:, None] * mid[:-1] + a[:, None] * mid[1:]
    # ends: linear extrapolation from the first / last two midpoints
    s0 = (dt[0] / 2.0) / ((dt[0] + dt[1]) / 2.0)
    out[0] = mid[0] - s0 * (mid[1] - mid[0])
    s1 = (dt[-1] / 2.0) / ((dt[-1] + dt[-2]) / 2.0)
    out[-1] = mid[-1] + s1 * (mid[-1] - mid[-2])
    return out


class CSVSource:
    """Replay a flight recorded in a CSV file (see the module docstring for the format).

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file.

    Attributes
    ----------
    name : str
        ``"csv:<file stem>"``.
    trace : FlightTrace
        The whole flight, read and validated when the source is created.
    rates_derived : bool
        True if the body rates were derived from the orientation (no rate columns).

    Raises
    ------
    InputError
        Missing file, missing required column, incomplete optional group, duplicate column,
        non-numeric, NaN or infinite cell (the message names the line, the column and the
        value), non-increasing time, or too coarse sampling to derive rates.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = f"csv:{self.path.stem}"
        self.trace, self.rates_derived = self._read()

    def __iter__(self) -> Iterator[FlightSample]:
        return iter(self.trace)

    def __len__(self) -> int:
        return len(self.trace)

    @property
    def expected_samples(self) -> int:
        """Number of samples one iteration yields."""
        return len(self.trace)

    def __repr__(self) -> str:
        return f"CSVSource({str(self.path)!r})"

    # -- parsing --------------------------------------------------------------------------------
    def _read(self) -> tuple[FlightTrace, bool]:
        where = str(self.path)
        if not self.path.exists():
            raise InputError(f"{where}: no such CSV file")
        text = read_user_text(self.path, what="flight recording",
                              expected="a CSV file with columns t, roll_deg, pitch_deg, "
                                       "heading_deg (docs/outputs.md)")
        lines = [
            (no, line)
            for no, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")
        ]
        if not lines:
            raise InputError(
                f"{where}: the file is empty; expected a header line with columns "
                f"{', '.join(_REQUIRED)}"
            )
        rows = list(csv.reader([ln for _, ln in lines]))
        header = [h.strip() for h in rows[0]]
        header_line = lines[0][0]
        seen: set[str] = set()
        for h in header:
            if not h:
                raise InputError(
                    f"{where} line {header_line}: empty column name in the header {header!r}"
                )
            if h in seen:
                raise InputError(
                    f"{where} line {header_line}: column {h!r} appears twice in the header"
                )
            seen.add(h)
        missing = [c for c in _REQUIRED if c not in seen]
        if missing:
            raise InputError(
                f"{where}: missing required column(s) {', '.join(missing)}; the header has "
                f"{', '.join(header)}; expected {', '.join(_REQUIRED)} (and optionally "
                f"{', '.join(_RATES)} and {', '.join(_FORCE)})"
            )
        for group in (_RATES, _FORCE):
            present = [c for c in group if c in seen]
            if present and len(present) != 3:
                absent = [c for c in group if c not in seen]
                raise InputError(
                    f"{where}: columns {', '.join(group)} must be given together; found "
                    f"{', '.join(present)} but not {', '.join(absent)}"
                )
        data_rows = rows[1:]
        if not data_rows:
            raise InputError(f"{where}: the file has a header but no data rows")
        ncol = len(header)
        values = np.empty((len(data_rows), ncol))
        for r, (row, (line_no, _)) in enumerate(zip(data_rows, lines[1:])):
            if len(row) != ncol:
                raise InputError(
                    f"{where} line {line_no}: expected {ncol} cells (one per column of the "
                    f"header), got {len(row)}"
                )
            for c, cell in enumerate(row):
                txt = cell.strip()
                try:
                    v = float(txt)
                except ValueError:
                    raise InputError(
                        f"{where} line {line_no}, column {header[c]!r}: {cell!r} is not a number"
                    ) from None
                if not math.isfinite(v):
                    raise InputError(
                        f"{where} line {line_no}, column {header[c]!r}: {cell!r} is not a finite "
                        "number (NaN and infinity are not allowed)"
                    )
                values[r, c] = v
        col = {h: values[:, i] for i, h in enumerate(header)}
        t = col["t"]
        dt = np.diff(t)
        if np.any(dt <= 0):
            i = int(np.argmax(dt <= 0))
            raise InputError(
                f"{where} line {lines[i + 2][0]}, column 't': time {t[i + 1]:g} s does not "
                f"increase (previous row has t = {t[i]:g} s); expected strictly increasing times"
            )
        if np.any(dt < _MIN_STEP_S):  # (steps of 1e-300 s divided by zero in the shaping)
            i = int(np.argmax(dt < _MIN_STEP_S))
            raise InputError(
                f"{where} line {lines[i + 2][0]}, column 't': time {float(t[i + 1])!r} s is "
                f"{dt[i]:.3g} s after the previous row's; expected steps of at least "
                f"{_MIN_STEP_S:g} s (a recording sampled at most at 1 MHz)"
            )
        euler = np.radians(
            np.stack([col["roll_deg"], col["pitch_deg"], col["heading_deg"]], axis=1)
        )
        R = euler321_to_R(euler[:, 0], euler[:, 1], euler[:, 2])
        if all(c in seen for c in _RATES):
            omega = np.stack([col[c] for c in _RATES], axis=1)
            derived = False
        else:
            try:
                omega = body_rates_from_orientation(t, R)
            except InputError as exc:
                raise InputError(f"{where}: {exc}") from None
            derived = True
        force = (
            np.stack([col[c] for c in _FORCE], axis=1) if all(c in seen for c in _FORCE) else None
        )
        known = set(_REQUIRED) | set(_RATES) | set(_FORCE)
        extras = {h: col[h] for h in header if h not in known}
        trace = FlightTrace(
            t_s=t,
            R_nb=R,
            euler_rad=euler,
            omega_body_rad_s=omega,
            specific_force_body_m_s2=force,
            extras=extras,
            name=self.name,
        )
        return trace, derived
