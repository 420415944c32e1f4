"""The result of a flown maneuver (:func:`spheresim.pipeline.fly.fly` and the batch engine's
maneuver runs): the aircraft, the cueing target, the references and the machine's response on
the source's time base, with its summary and its ``trace.csv``."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cueing import aircraft_orientation_BI, felt_gravity_direction_I
from ..model.kinematics import angular_velocities, orientation
from ..model.machine import AXES, Machine
from ..sources.base import FlightTrace

__all__ = ["SUMMARY_MEANING", "FlyResult"]

#: What each key of :meth:`FlyResult.summary` means (also written into it as ``meaning``, so
#: that ``summary.json`` and ``fly --json`` describe themselves; docs/outputs.md says more).
SUMMARY_MEANING: dict[str, str] = {
    "maneuver": "the flight source's name",
    "cueing": "motion cueing mode: 'attitude' reproduces the aircraft's attitude (the "
              "direction of gravity); 'specific-force' tilts the cockpit so that the felt "
              "force points as the aircraft's specific force did",
    "controller": "the ring controller",
    "machine": "the machine description",
    "duration_s": "flight length (s)",
    "rms_tracking_error_deg": "per ring: rms of shaped reference minus actual joint angle "
                              "(deg): how well the controller follows its reference",
    "max_tracking_error_deg": "per ring: largest |reference - actual| (deg)",
    "net_rotation_deg": "per ring: last minus first joint angle (deg; 360 = one full turn)",
    "max_abs_angle_deg": "per ring: largest |joint angle| (deg, unwrapped)",
    "peak_torque_Nm": "per ring: largest |motor shaft torque| (N m)",
    "torque_limit_Nm": "per ring: the motor's peak torque from the machine file (N m)",
    "peak_current_A": "per ring: largest |motor current| (A)",
    "peak_voltage_V": "per ring: largest |applied motor voltage| (V)",
    "peak_current_demand_A": "per ring with a servo drive (instead of peak_voltage_V): largest "
                             "|current demand| sent to the drive (A)",
    "roll_pitch_error_rms_deg": "cue error: rms angle between the gravity direction the "
                                "pilot feels in the cockpit and the one in the aircraft "
                                "(deg); attitude cueing: only over the samples where the "
                                "machine could follow (capability not exceeded)",
    "angular_velocity_error_rms_deg_s": "cue error: rms |cockpit angular velocity - aircraft "
                                        "body rates| in cockpit axes (deg/s)",
    "specific_force_direction_error_rms_deg": "cue error: rms angle between the felt force "
                                              "direction in the cockpit and the aircraft's "
                                              "specific force (deg); large in attitude mode, "
                                              "which reproduces gravity, not the load factor; "
                                              "null without specific force in the source",
    "capability_exceeded": "first {t_s, axis} where the reference shaping had to depart "
                           "from the cueing target (rate or acceleration limit); null: never",
    "cue_quality": "perceived-motion error (spheresim.perception: vestibular model of both "
                   "pilots) of the simulator's pilot against the aircraft's, beside a still "
                   "cockpit's, and their ratios (0 perfect, 1 no better than not moving); "
                   "keys angular_velocity_error_deg_s, angular_velocity_still_deg_s, "
                   "angular_velocity_ratio, sf_direction_error_deg, sf_direction_still_deg, "
                   "sf_direction_ratio, mean_ratio (the headline)",
    "cue_target_error_rms_deg": "rms rotation angle between the cockpit and the cueing "
                                "target orientation (deg): cueing target vs machine, not the "
                                "shaped reference",
    "wall_time_s": "computer time the flight took (s)",
}

_AXIS_KEYS = ("rms_tracking_error_deg", "max_tracking_error_deg", "net_rotation_deg",
              "max_abs_angle_deg", "peak_torque_Nm", "torque_limit_Nm", "peak_current_A",
              "peak_voltage_V", "peak_current_demand_A")


# Permutation of docs/conventions.md: cockpit axes from aircraft body axes
# (x_I = y_b, y_I = z_b, z_I = x_b).
_P = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


@dataclass
class FlyResult:
    """A flown maneuver on the source's time base (N samples). Angles rad, rates rad/s."""

    trace: FlightTrace
    machine: Machine
    cueing: str
    controller: str
    target_R_BI: np.ndarray          # (N, 3, 3) cockpit orientation asked by the cueing
    q_target: np.ndarray             # (N, 3) joint angles of the cueing target (IK)
    q_ref: np.ndarray                # (N, 3) shaped joint reference
    qd_ref: np.ndarray               # (N, 3)
    x: np.ndarray                    # (N, 9) actual angles, rates, currents
    v: np.ndarray                    # (N, 3) applied commands (V; A for a servo drive)
    shaft_torque: np.ndarray         # (N, 3) motor torque (N m)
    capability_exceeded: np.ndarray  # (N, 3) bool: the shaped reference departed from the target
    meta: dict = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        """Sample times (s)."""
        return np.asarray(self.trace.t_s)

    @property
    def q(self) -> np.ndarray:
        """Actual joint angles (rad), unwrapped."""
        return self.x[:, 0:3]

    def cockpit_R_BI(self) -> np.ndarray:
        """Actual cockpit orientations (N, 3, 3)."""
        return np.array([orientation(q) for q in self.q])

    def aircraft_R_BI(self) -> np.ndarray:
        """The aircraft's orientation mapped to the machine's frames (N, 3, 3)."""
        return np.array([aircraft_orientation_BI(r) for r in self.trace.R_nb])

    def cockpit_omega_I(self) -> np.ndarray:
        """Actual cockpit angular velocity in cockpit axes (N, 3), rad/s."""
        return np.array([angular_velocities(x[0:3], x[3:6])[2] for x in self.x])

    def aircraft_omega_I(self) -> np.ndarray:
        """Aircraft body rates in cockpit axes (N, 3), rad/s."""
        return np.asarray(self.trace.omega_body_rad_s) @ _P.T

    def felt_gravity_I(self) -> np.ndarray:
        """Direction of the specific force the pilot feels, cockpit axes (N, 3)."""
        return np.array([felt_gravity_direction_I(r) for r in self.cockpit_R_BI()])

    def aircraft_gravity_I(self) -> np.ndarray:
        """Direction 'up' (against gravity) of the aircraft, in cockpit axes (N, 3): what the
        cockpit must show in attitude mode."""
        return np.array([felt_gravity_direction_I(r) for r in self.aircraft_R_BI()])

    def aircraft_sf_direction_I(self) -> np.ndarray | None:
        """Unit specific-force direction of the aircraft in cockpit axes (N, 3), or None."""
        f = self.trace.specific_force_body_m_s2
        if f is None:
            return None
        f = np.asarray(f) @ _P.T  # level flight: f = (0, -g, 0), "up" as felt in the cockpit
        n = np.linalg.norm(f, axis=1, keepdims=True)
        return np.where(n > 1e-6, f / np.maximum(n, 1e-12), np.nan)

    def first_capability_exceeded(self) -> dict | None:
        """First time and axis where the shaped reference had to depart from the target."""
        hits = np.argwhere(self.capability_exceeded)
        if len(hits) == 0:
            return None
        k, j = hits[0]
        return {"t_s": float(self.t[k]), "axis": AXES[j]}

    def summary(self) -> dict:
        """The ``--json`` summary: per-axis tracking and effort, and cue quality."""
        err = np.degrees(self.q_ref - self.q)
        lim = self.machine.motor_array("peak_torque")
        out: dict = {"maneuver": self.trace.name, "cueing": self.cueing,
                     "controller": self.controller, "machine": self.machine.name,
                     "duration_s": float(self.t[-1] - self.t[0])}
        for j, axis in enumerate(AXES):
            out[axis] = {
                "rms_tracking_error_deg": float(np.sqrt(np.mean(err[:, j] ** 2))),
                "max_tracking_error_deg": float(np.max(np.abs(err[:, j]))),
                "net_rotation_deg": float(np.degrees(self.q[-1, j] - self.q[0, j])),
                "max_abs_angle_deg": float(np.degrees(np.max(np.abs(self.q[:, j])))),
                "peak_torque_Nm": float(np.max(np.abs(self.shaft_torque[:, j]))),
                "torque_limit_Nm": float(lim[j]),
                "peak_current_A": float(np.max(np.abs(self.x[:, 6 + j]))),
                # The command: a DC motor's voltage, a servo drive's current demand.
                ("peak_voltage_V" if self.machine.sphere(axis).actuator.type == "dc-motor"
                 else "peak_current_demand_A"): float(np.max(np.abs(self.v[:, j]))),
            }
        felt = self.felt_gravity_I()
        ok = ~self.capability_exceeded.any(axis=1)
        tilt_err = _angles_deg(felt, self.aircraft_gravity_I())
        out["roll_pitch_error_rms_deg"] = _rms(tilt_err[ok]) if self.cueing == "attitude" \
            else _rms(tilt_err)
        w_err = np.degrees(np.linalg.norm(self.cockpit_omega_I() - self.aircraft_omega_I(),
                                          axis=1))
        out["angular_velocity_error_rms_deg_s"] = _rms(w_err)
        sf = self.aircraft_sf_direction_I()
        out["specific_force_direction_error_rms_deg"] = (
            None if sf is None else _rms(_angles_deg(felt, sf)[np.all(np.isfinite(sf), 1)]))
        out["capability_exceeded"] = self.first_capability_exceeded()
        # Cue quality (spheresim.perception): perceived-motion error vs a still cockpit's, and
        # tracking of the cue target itself (not of the shaped reference).
        from ..model.inverse_kinematics import orientation_error
        from ..perception import cue_quality_of_flight
        out["cue_quality"] = cue_quality_of_flight(self).as_dict()
        track = [orientation_error(a, b) for a, b in zip(self.target_R_BI, self.cockpit_R_BI())]
        out["cue_target_error_rms_deg"] = float(np.degrees(np.sqrt(np.mean(np.square(track)))))
        out["wall_time_s"] = self.meta.get("wall_time_s")
        out["meaning"] = {k: SUMMARY_MEANING[k] for k in (*out, *_AXIS_KEYS)
                          if k in SUMMARY_MEANING}
        return out

    def to_csv(self, path: Path) -> None:
        """Write ``trace.csv``: aircraft, cueing target, references and the machine's signals.
        Every column name carries its unit; docs/outputs.md describes each."""
        tr = self.trace
        cols: dict[str, np.ndarray] = {"t_s": self.t}
        eul = np.degrees(np.asarray(tr.euler_rad))
        for k, name in enumerate(("roll", "pitch", "heading")):
            cols[f"aircraft_{name}_deg"] = eul[:, k]
        for k, name in enumerate(("p", "q", "r")):
            cols[f"{name}_rad_s"] = np.asarray(tr.omega_body_rad_s)[:, k]
        if tr.specific_force_body_m_s2 is not None:
            for k, name in enumerate(("fx", "fy", "fz")):
                cols[f"{name}_m_s2"] = np.asarray(tr.specific_force_body_m_s2)[:, k]
        names = ("theta", "psi", "phi")
        for j, n in enumerate(names):
            cols[f"{n}_target_rad"] = self.q_target[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_ref_rad"] = self.q_ref[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_rad"] = self.q[:, j]
        for j, n in enumerate(names):
            cols[f"{n}_dot_rad_s"] = self.x[:, 3 + j]
        for j, a in enumerate(AXES):
            cols[f"i_{a}_A"] = self.x[:, 6 + j]
            dc = self.machine.sphere(a).actuator.type == "dc-motor"
            cols[f"v_{a}_V" if dc else f"i_demand_{a}_A"] = self.v[:, j]
            cols[f"torque_{a}_Nm"] = self.shaft_torque[:, j]
        felt = self.felt_gravity_I()
        # components (no unit) of the unit vector "up" as felt, cockpit axes x right, y down,
        # z forward: (0, -1, 0) upright
        for k, c in enumerate(("x_right", "y_down", "z_forward")):
            cols[f"felt_up_{c}"] = felt[:, k]
        for j, a in enumerate(AXES):
            cols[f"capability_exceeded_{a}"] = self.capability_exceeded[:, j].astype(int)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            w.writerows(np.column_stack(list(cols.values())).tolist())


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    dot = np.clip(np.sum(a * b, axis=1), -1.0, 1.0)
    return np.degrees(np.arccos(dot))


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x**2))) if len(x) else None
