"""Open-loop runs of the rings and payload alone (no motors): replay measured joint torques
through the mechanical model (``spheresim simulate``)."""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import InputError, SpheresimError
from ..model.dynamics import RigidModel, forward_dynamics
from ..model.machine import load_machine

__all__ = ["TORQUE_COLUMNS", "read_torque_csv", "simulate_torques", "simulate_torque_file"]

TORQUE_COLUMNS = ("t", "tau_outer", "tau_middle", "tau_inner")
#: Longest time span of a torques file, s (an adaptive integration of 1e9 s ran without end).
MAX_SPAN_S = 3600.0
TRAJECTORY_COLUMNS = ("t_s", "theta_rad", "psi_rad", "phi_rad", "theta_dot_rad_s",
                      "psi_dot_rad_s", "phi_dot_rad_s")


def read_torque_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Times (s, (N,)) and joint torques (N·m, (N, 3)) from a CSV with columns
    ``t,tau_outer,tau_middle,tau_inner``. Raises InputError naming the row, column and value
    of anything wrong."""
    from ..inputs import read_user_text

    text = read_user_text(path, what="torques file",
                          expected=f"a CSV file with columns {','.join(TORQUE_COLUMNS)}")
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise InputError(f"{path}: empty file; expected a header {','.join(TORQUE_COLUMNS)}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in TORQUE_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                         f"{','.join(TORQUE_COLUMNS)} (got {','.join(header)})")
    idx = [header.index(c) for c in TORQUE_COLUMNS]
    data = []
    row_no = []  # each data row's line in the file (blank lines are skipped)
    for n, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        row_no.append(n)
        vals = []
        for c, i in zip(TORQUE_COLUMNS, idx):
            cell = row[i].strip() if i < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                raise InputError(f"{path}: row {n}, column {c} = {cell!r}; expected a number") \
                    from None
            if not math.isfinite(v):
                raise InputError(f"{path}: row {n}, column {c} = {cell!r}; expected a finite "
                                 "number")
            vals.append(v)
        data.append(vals)
    if len(data) < 2:
        raise InputError(f"{path}: {len(data)} data row(s); expected at least 2")
    arr = np.array(data)
    dt = np.diff(arr[:, 0])
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise InputError(f"{path}: row {row_no[k]}, column t = {arr[k, 0]}; expected times "
                         "that increase strictly")
    span = arr[-1, 0] - arr[0, 0]
    if span > MAX_SPAN_S:
        raise InputError(f"{path}: the torques span {span:g} s (rows {row_no[0]}-{row_no[-1]}); "
                         f"expected at most {MAX_SPAN_S:g} s of simulation")
    return arr[:, 0], arr[:, 1:]


def simulate_torques(model: RigidModel, t: np.ndarray, tau: np.ndarray, q0, qd0, *,
                     rtol: float = 1e-10, atol: float = 1e-12) -> np.ndarray:
    """States (N, 6: angles rad, rates rad/s) at times ``t`` under torques ``tau`` held
    constant from each sample to the next (zero-order hold, integrated exactly between them
    with an adaptive DOP853)."""
    x = np.concatenate([np.asarray(q0, float), np.asarray(qd0, float)])
    out = [x]
    for k in range(len(t) - 1):
        u = tau[k]
        with warnings.catch_warnings():  # (an overflow is reported below, as one error)
            warnings.simplefilter("ignore", RuntimeWarning)
            sol = solve_ivp(lambda _t, s: np.concatenate([s[3:], forward_dynamics(
                model, s[:3], s[3:], u)]), (t[k], t[k + 1]), x, method="DOP853", rtol=rtol,
                atol=atol)
        x = sol.y[:, -1]
        if not sol.success or not np.all(np.isfinite(x)):
            # (a torque of 1e300 N·m gave NaN states, written as a trajectory, exit 0)
            raise SpheresimError(
                f"the integration failed between t = {t[k]:g} and {t[k + 1]:g} s under the "
                f"torques {', '.join(f'{v:g}' for v in u)} N·m ({sol.message}); expected "
                "torques the model can integrate (finite states)")
        out.append(x)
    return np.array(out)


def simulate_torque_file(machine: str | Path, torques: Path, out: Path, *, q0, qd0) -> int:
    """Read a torque CSV, run the mechanical model of ``machine`` and write the trajectory CSV
    (columns ``t,theta,psi,phi,theta_dot,psi_dot,phi_dot``). Returns the number of samples."""
    model = RigidModel.from_machine(load_machine(machine))
    t, tau = read_torque_csv(torques)
    xs = simulate_torques(model, t, tau, q0, qd0)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRAJECTORY_COLUMNS)
        for tk, xk in zip(t, xs):
            w.writerow([repr(float(tk)), *(repr(float(v)) for v in xk)])
    return len(t)
