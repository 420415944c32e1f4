"""How good can any cueing be? The best trade between the two cue-quality channels on a flight,
from a whole-flight optimisation of a linearised cockpit.

``python benchmarks/cue_bound.py [--flights DIR] [--out DIR]`` prints, per flight of the
cue-quality benchmark, the lowest mean ratio any cockpit motion reaches (and the lowest
worst-channel ratio), whether the issue's goals (mean <= 0.6, each channel <= 0.9) are
reachable at all, and plots the frontier of the two ratios beside the perceptual mode's cue
target; ``DIR/cue_bound.json`` and ``DIR/cue_bound.png``.

The problem (:func:`frontier`)
    The metric of :mod:`spheresim.perception.metrics` is a function of the cockpit's motion
    alone. A cockpit that only rotates feels gravity; its felt-force direction ``u`` moves in
    cockpit axes as ``u' = u x omega`` (``omega`` its angular velocity, cockpit axes).
    Linearised about upright (``u = (0, -1, 0) + (x1, 0, x2)``, small ``x``) this is ``x1' =
    -omega_z - omega_y x2``, ``x2' = omega_x + omega_y x1``: rolling (about z) and pitching
    (about x) tilt the felt force, yawing (about the felt vertical y) only turns the tilt about
    the vertical. ``omega_y`` is the aircraft's (its error zero), so the cockpit is given by the
    two rate signals ``omega_x``, ``omega_z`` and the start tilt, and the tilt is linear in
    them. The cockpit's first rate is the aircraft's: both vestibular models start adapted to
    their first sample, and a different first rate would be a rotation the model never
    perceives, not a cue. Both pilots' perceptions are the metric's vestibular model, which is
    linear (:mod:`spheresim.perception.vestibular`): the cockpit's perceived rotation is ``C
    omega`` and the direction of its perceived force ``(O x1, -1, O x2)``, with ``C``, ``O`` the
    canal and otolith operators over the flight (built from the model's own functions, so they
    include its adaptation to the first sample). The aircraft's perceived force direction enters
    through its azimuthal-equidistant coordinates about upright (exact distance from upright),
    the angle between the two perceived forces is taken as the distance of their coordinates
    (exact to second order), and each channel keeps the metric's thresholds (dead zones) and
    weights. Each channel's ratio ``r`` (rotation), ``s`` (force direction) is then a norm of
    convex functions of the unknowns, hence convex, and the set of reachable ``(r, s)`` is
    convex: minimising ``r^2 + lam s^2`` (smooth, where the norms have a kink at zero) over
    ``lam`` traces its lower-left frontier; the lowest mean ratio is read off the traced points
    (so it is reached at least that well). The cockpit motion found is checked by integrating
    its rotation exactly and scoring it with the metric itself (docs/fly.md).
What it is
    A bound for the linearised cockpit with *no* machine limits (rates, accelerations, the
    gimbal lock) and with the whole flight known in advance: a real cueing does worse. It is
    an estimate, not a proof, where the aircraft's force leaves the seat by more than ~25 deg
    (the aerobatic flights): there the linearisation no longer holds, and the flights report
    how far their force strays (``sf_from_seat_p90_deg``). On the flights where it holds (the
    turns, the loop, level turbulence) a frontier that misses the goal region shows the goal
    cannot be met there by any cueing of a rotating cockpit judged by this metric.

The optimisation: L-BFGS (scipy) on the exact gradient; the operators are lower-triangular
Toeplitz matrices on an even time base, applied by FFT (``scipy.linalg.matmul_toeplitz``).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.linalg import matmul_toeplitz
from scipy.optimize import minimize

from ..errors import InputError
from ..perception.vestibular import (
    ROTATION_THRESHOLD_RAD_S,
    direction_threshold_rad,
    perceived_force_direction,
    perceived_rotation,
    perceived_specific_force,
)
from .cue_quality import GOAL_CHANNEL, GOAL_MEAN

__all__ = ["BoundPoint", "FlightBound", "LinearOperator", "frontier", "main"]

_P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # body -> cockpit


class LinearOperator:
    """A vestibular filter over one channel of an evenly sampled flight as the affine-free
    linear map ``y = M u`` (N,) -> (N,), with its transpose: ``M`` is lower-triangular
    Toeplitz but for its first column (the response to the first sample, to which the model
    starts adapted).

    Parameters
    ----------
    response : callable
        ``response(u)`` for ``u`` (N, 3) -> (N, 3): the model's own function.
    n : int
        Number of samples.
    """

    def __init__(self, response: Any, n: int) -> None:
        e0 = np.zeros((n, 3))
        e0[0, 0] = 1.0
        e1 = np.zeros((n, 3))
        if n > 1:
            e1[1, 0] = 1.0
        self.first = response(e0)[:, 0]  # column 0
        h1 = response(e1)[:, 0]
        self.h = np.concatenate([h1[1:], [0.0]])  # column j >= 1 is h shifted down by j
        self._zero_row = np.zeros(n)
        self._zero_row[0] = self.h[0]

    def __call__(self, u: np.ndarray) -> np.ndarray:
        v = u.copy()
        v[0] = 0.0
        return matmul_toeplitz((self.h, self._zero_row), v) + u[0] * self.first

    def T(self, r: np.ndarray) -> np.ndarray:
        """``M^T r``."""
        out = matmul_toeplitz((self._zero_row, self.h), r)
        out[0] = self.first @ r
        return out


def _hinge(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0)


@dataclass(frozen=True)
class BoundPoint:
    """One point of the frontier: the weight and the two channels' ratios reached."""

    lam: float
    rotation_ratio: float
    sf_direction_ratio: float

    @property
    def mean_ratio(self) -> float:
        """Mean of the two ratios (the metric's headline)."""
        return 0.5 * (self.rotation_ratio + self.sf_direction_ratio)


@dataclass(frozen=True)
class FlightBound:
    """The frontier of one flight, and what it says about the goals."""

    points: tuple[BoundPoint, ...]
    best_mean_ratio: float
    best_worst_channel: float
    goals_reachable: bool
    sf_from_seat_p90_deg: float
    #: the best-mean point's cockpit motion, its rotation integrated exactly (no linearisation)
    #: and scored by the metric itself: (rotation ratio, force-direction ratio)
    verified: tuple[float, float] | None = None

    def as_dict(self) -> dict:
        """For JSON."""
        d = asdict(self)
        d["points"] = [asdict(p) | {"mean_ratio": p.mean_ratio} for p in self.points]
        return d


class _Problem:
    """The convex problem of the module docstring on one flight."""

    def __init__(self, t_s: np.ndarray, omega_a: np.ndarray, f_a: np.ndarray,
                 gravity_m_s2: float) -> None:
        t = np.asarray(t_s, dtype=float)
        dt = np.diff(t)
        if len(t) < 10 or np.any(dt <= 0):
            raise InputError("the bound needs at least 10 strictly increasing sample times")
        n = len(t)
        tt = np.linspace(t[0], t[-1], n)  # an even time base (a CSV flight has jitter)
        omega_a = np.column_stack([np.interp(tt, t, omega_a[:, k]) for k in range(3)])
        f_a = np.column_stack([np.interp(tt, t, f_a[:, k]) for k in range(3)])
        self.n, self.h = n, float(tt[1] - tt[0])
        self.tt, self.omega_a, self.f_a, self.g = tt, omega_a, f_a, gravity_m_s2
        # The cockpit yaws as the aircraft (about its own y, error zero); the phase of that
        # yaw turns the tilt: rot[k] = exp(i h sum_{j<k} wy[j]).
        self.rot = np.exp(1j * self.h * np.concatenate([[0.0], np.cumsum(omega_a[:-1, 1])]))
        self.C = LinearOperator(lambda u: perceived_rotation(tt, u), n)
        self.O = LinearOperator(lambda u: perceived_specific_force(tt, u), n)
        self.A = perceived_rotation(tt, omega_a)  # the aircraft pilot's perceived rotation
        self.w0 = omega_a[0].copy()
        p = perceived_force_direction(tt, f_a)
        size = np.linalg.norm(p, axis=1)
        u = p / np.maximum(size, 1e-12)[:, None]
        theta = np.arctan2(np.hypot(u[:, 0], u[:, 2]), -u[:, 1])  # from upright
        lateral = np.hypot(u[:, 0], u[:, 2])
        k = np.where(lateral > 1e-12, theta / np.maximum(lateral, 1e-12), 1.0)
        self.a = np.column_stack([u[:, 0] * k, u[:, 2] * k])  # azimuthal equidistant
        self.theta_deg = np.degrees(theta)
        # Weights as the metric's: min(|f_a|, |f_s|) / g with |f_s| = g.
        self.w = np.clip(size / gravity_m_s2, 0.0, 1.0)
        self.thr_w = np.asarray(ROTATION_THRESHOLD_RAD_S, dtype=float)
        self.thr_f = direction_threshold_rad(gravity_m_s2=gravity_m_s2)
        # The still cockpit's errors: the ratios' denominators (the metric's own definitions).
        self.rot_still2 = float(np.mean(np.sum(_hinge(np.abs(self.A) - self.thr_w) ** 2,
                                               axis=1)))
        self.sf_still2 = float(np.sum(self.w * _hinge(theta - self.thr_f) ** 2)
                               / np.sum(self.w))
        if self.rot_still2 <= 0.0 or self.sf_still2 <= 0.0:
            raise InputError("a still cockpit already has this flight's perceived rotation or "
                             "force direction within the thresholds: its ratio is undefined")

    def split(self, z: np.ndarray):
        n = self.n
        return z[:n], z[n:2 * n], z[2 * n], z[2 * n + 1]

    def tilts(self, wx, wz, x10, x20):
        """Felt-force tilt coordinates ``(x1, x2)`` for rates held over each step: as the
        complex ``z = x1 + i x2``, ``z[k+1] = exp(i wy h) z[k] + h (-wz + i wx)`` (the yaw
        ``wy``, the aircraft's, turns the tilt about the vertical), summed in closed form."""
        c = -wz + 1j * wx
        z = self.rot * (x10 + 1j * x20 + self.h * np.concatenate(
            [[0.0], np.cumsum(c[:-1] / self.rot[1:])]))
        return z.real, z.imag

    def ratios_and_grads(self, z: np.ndarray):
        """``(r, s, dr/dz, ds/dz)``."""
        wx, wz, x10, x20 = self.split(z)
        # Rotation channel (axes x, z; y reproduced exactly).
        dx = self.C(wx) - self.A[:, 0]
        dz = self.C(wz) - self.A[:, 2]
        ex = _hinge(np.abs(dx) - self.thr_w[0])
        ez = _hinge(np.abs(dz) - self.thr_w[2])
        rot2 = float(np.mean(ex * ex + ez * ez))
        r = math.sqrt(rot2 / self.rot_still2)
        # d r / d(rot2) = 1 / (2 r rot_still2); d rot2 / d dx = 2 ex sign(dx) / n
        c = 1.0 / (max(r, 1e-12) * self.rot_still2 * self.n)
        g_wx = self.C.T(c * ex * np.sign(dx))
        g_wz = self.C.T(c * ez * np.sign(dz))
        # Force-direction channel.
        x1, x2 = self.tilts(wx, wz, x10, x20)
        q1 = self.O(x1) - self.a[:, 0]
        q2 = self.O(x2) - self.a[:, 1]
        nq = np.hypot(q1, q2)
        e = _hinge(nq - self.thr_f)
        W = float(np.sum(self.w))
        sf2 = float(np.sum(self.w * e * e)) / W
        s = math.sqrt(sf2 / self.sf_still2)
        cs = 1.0 / (max(s, 1e-12) * self.sf_still2 * W)
        gq = cs * self.w * e / np.maximum(nq, 1e-15)
        g_x1 = self.O.T(gq * q1)
        g_x2 = self.O.T(gq * q2)
        # Through the tilts (the adjoint of tilts()): with G = g_x1 + i g_x2, dL = Re(sum
        # conj(G) dz); K[j] = h conj(rot[j+1]) sum_{k>j} conj(G[k]) rot[k].
        H = np.conj(g_x1 + 1j * g_x2) * self.rot
        later = np.concatenate([np.cumsum(H[::-1])[::-1][1:], [0.0]])
        K = self.h * later / np.concatenate([self.rot[1:], [1.0]])
        gr = np.concatenate([g_wx, g_wz, [0.0, 0.0]])
        gs = np.concatenate([-K.imag, -K.real, [H.sum().real, -H.sum().imag]])
        return r, s, gr, gs

    def metric_of(self, z: np.ndarray) -> tuple[float, float]:
        """The cue-quality metric itself of the cockpit motion ``z``: its rates ``(omega_x,
        omega_a_y, omega_z)`` held over each step, the rotation integrated exactly from the
        start tilt (no linearisation), the felt force at the rotation centre."""
        from ..perception.metrics import cockpit_specific_force_I, cue_quality
        from ..rotations import exp_so3, minimal_rotation

        wx, wz, x10, x20 = self.split(z)
        W = np.column_stack([wx, self.omega_a[:, 1], wz])
        u0 = np.array([x10, -1.0, x20]) / math.sqrt(1.0 + x10 * x10 + x20 * x20)
        up = np.array([0.0, -1.0, 0.0])
        # R^T e_y = -u0 (felt force u0): R = M^T with M turning upright's felt force to u0.
        R = minimal_rotation(up, u0, math.acos(max(-1.0, min(1.0, float(-u0[1]))))).T
        steps = exp_so3(W * self.h)
        Rs = np.empty((self.n, 3, 3))
        for k in range(self.n):
            Rs[k] = R
            R = R @ steps[k]
        f_c = cockpit_specific_force_I(self.tt, Rs, W, head_offset_m=np.zeros(3),
                                       gravity_m_s2=self.g)
        q = cue_quality(self.tt, aircraft_omega_I=self.omega_a, aircraft_sf_I=self.f_a,
                        cockpit_omega_I=W, cockpit_sf_I=f_c, gravity_m_s2=self.g)
        return float(q.angular_velocity_ratio or 0.0), float(q.sf_direction_ratio or 0.0)

    def solve(self, lam: float, z0: np.ndarray, maxiter: int) -> np.ndarray:
        def f(z):  # the squares: smooth (a ratio is a norm, with a kink at zero)
            r, s, gr, gs = self.ratios_and_grads(z)
            return r * r + lam * s * s, 2.0 * r * gr + 2.0 * lam * s * gs
        # The cockpit's first rate is the aircraft's: both pilots' canals start adapted to
        # their first sample, so a free first rate would be a rotation the model never
        # perceives (the optimiser found that: a loop flown with the cockpit still).
        bounds = [(None, None)] * len(z0)
        bounds[0] = (self.w0[0], self.w0[0])
        bounds[self.n] = (self.w0[2], self.w0[2])
        z0 = z0.copy()
        z0[0], z0[self.n] = self.w0[0], self.w0[2]
        res = minimize(f, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": maxiter, "maxcor": 30, "ftol": 1e-10,
                                "gtol": 1e-9})
        return res.x


def frontier(t_s: np.ndarray, omega_a_I: np.ndarray, sf_a_I: np.ndarray, *,
             gravity_m_s2: float = 9.80665, lams: Any = None,
             maxiter: int = 400, verify: bool = False) -> FlightBound:
    """The frontier of the two ratios on one flight (module docstring).

    Parameters
    ----------
    t_s : (N,) array
        Sample times, s.
    omega_a_I, sf_a_I : (N, 3) arrays
        The aircraft's angular velocity (rad/s) and specific force (m/s^2), cockpit axes.
    gravity_m_s2 : float
        Gravity.
    lams : sequence of float, optional
        Weights of the force channel's square against the rotation channel's (default: 13 from
        0.05 to 20).
    maxiter : int
        L-BFGS iterations per weight.
    verify : bool
        Also score the best-mean point's cockpit motion with the metric itself
        (:attr:`FlightBound.verified`).
    """
    pb = _Problem(t_s, np.asarray(omega_a_I, float), np.asarray(sf_a_I, float), gravity_m_s2)
    lams = np.geomspace(0.05, 20.0, 13) if lams is None else np.asarray(lams, dtype=float)
    # Start from the still cockpit tilted to the aircraft's first force (ratios <= 1).
    z = np.zeros(2 * pb.n + 2)
    z[2 * pb.n:] = pb.a[0]
    points, best_z, best = [], z, math.inf
    for lam in sorted(lams, key=lambda v: abs(math.log(v))):  # from lam = 1 outwards
        z = pb.solve(float(lam), z, maxiter)  # warm start from the neighbouring weight
        r, s, _, _ = pb.ratios_and_grads(z)
        points.append(BoundPoint(float(lam), r, s))
        if r + s < best:
            best, best_z = r + s, z
    points.sort(key=lambda p: p.lam)
    means = [p.mean_ratio for p in points]
    worst = [max(p.rotation_ratio, p.sf_direction_ratio) for p in points]
    reachable = any(p.mean_ratio <= GOAL_MEAN and max(p.rotation_ratio, p.sf_direction_ratio)
                    <= GOAL_CHANNEL for p in points)
    return FlightBound(tuple(points), float(min(means)), float(min(worst)), bool(reachable),
                       float(np.percentile(pb.theta_deg, 90)),
                       pb.metric_of(best_z) if verify else None)


def _plot(results: dict, measured: dict, path: Path) -> None:
    from ..report.cue_quality_figures import ratio_planes

    label = "perceptual: cue target, on time"
    ratio_planes({name: {"modes": {label: measured[name]} if name in measured else {},
                         "frontier": [(p.rotation_ratio, p.sf_direction_ratio)
                                      for p in b.points],
                         "title": f"{name}\n(force p90 {b.sf_from_seat_p90_deg:.0f} deg "
                                  "from seat)"}
                  for name, b in results.items()},
                 path, goal_mean=GOAL_MEAN, goal_channel=GOAL_CHANNEL, default_mode=label)


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from ..cueing import make_cueing
    from ..model.machine import load_machine
    from .cue_tuning import cue_target_quality, flights

    here = Path(__file__).resolve()
    ap = argparse.ArgumentParser(prog="cue_bound", description=__doc__.split("\n")[0])
    ap.add_argument("--machine", default="as-built")
    ap.add_argument("--flights", default=str(here.parents[3] / "benchmarks" / "cue_flights"))
    ap.add_argument("--only", default="", help="comma-separated flight names (default: all)")
    ap.add_argument("--out", default="cue_bound_out")
    args = ap.parse_args(argv)
    if not Path(args.flights).is_dir():
        ap.error(f"--flights: {args.flights!r} is not a folder of maneuver TOML files")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = load_machine(args.machine)
    from ..control.shaping import AxisLimits

    limits = AxisLimits.for_flight(machine)
    traces = flights(out, flights_dir=Path(args.flights))
    if args.only:
        keep = set(args.only.split(","))
        unknown = keep - set(traces)
        if unknown:
            ap.error(f"--only: unknown flight(s) {sorted(unknown)}; known: {sorted(traces)}")
        traces = {k: v for k, v in traces.items() if k in keep}
    results, measured = {}, {}
    with Progress() as bar:
        task = bar.add_task("cue bound", total=len(traces))
        for name, tr in traces.items():
            t = np.asarray(tr.t_s, dtype=float)
            w = np.asarray(tr.omega_body_rad_s) @ _P.T
            f = np.asarray(tr.specific_force_body_m_s2) @ _P.T
            results[name] = frontier(t, w, f, gravity_m_s2=machine.gravity, verify=True)
            # On time, as the bound's own motions are scored (no rings, so no ring delay).
            q = cue_target_quality(tr, machine, make_cueing("perceptual", limits=limits),
                                   delay_samples=0)
            measured[name] = (q.angular_velocity_ratio, q.sf_direction_ratio)
            bar.advance(task)
    tab = Table(title="Best any cueing can do (linearised cockpit, no machine limits)")
    for col in ("flight", "force p90 from seat", "best mean (rotation / force)",
                "the same motion, exact", "best worst channel", "goals reachable",
                "perceptual (cue target)"):
        tab.add_column(col)
    for name, b in results.items():
        r, s = measured[name]
        bp = min(b.points, key=lambda p: p.mean_ratio)
        vr, vs = b.verified if b.verified else (math.nan, math.nan)
        tab.add_row(name, f"{b.sf_from_seat_p90_deg:.0f} deg",
                    f"{bp.mean_ratio:.2f} ({bp.rotation_ratio:.2f} / {bp.sf_direction_ratio:.2f})",
                    f"{0.5 * (vr + vs):.2f} ({vr:.2f} / {vs:.2f})",
                    f"{b.best_worst_channel:.2f}", "yes" if b.goals_reachable else "no",
                    f"{0.5 * (r + s):.2f} ({r:.2f} / {s:.2f})")
    Console().print(tab)
    (out / "cue_bound.json").write_text(json.dumps(
        {k: v.as_dict() | {"perceptual_cue_target": measured[k]} for k, v in results.items()},
        indent=2))
    _plot(results, measured, out / "cue_bound.png")
    print(f"wrote {out / 'cue_bound.json'} and {out / 'cue_bound.png'}")
    return 0
