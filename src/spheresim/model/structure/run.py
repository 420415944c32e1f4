"""``spheresim structure``: the thesis' Chapter 3 case reproduced, the third belt, natural
frequencies against the control bandwidth and (optionally) a flight's loads -> report.md,
results.json and pictures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ...errors import InputError
from ..machine import AXES, Machine, load_machine
from .analysis import (
    THESIS_TABLES,
    calibrate_belt_width,
    control_bandwidth_hz,
    flight_structure,
    modal_analysis,
    sheet_depth_from_masses,
    thesis_case,
    thesis_table_for,
    unit_solutions,
    with_structure,
)
from .frame import ring_structure

__all__ = ["cmd_structure", "read_trace", "run_structure"]

#: Parts in the thesis' order (Tables 3.2, 3.3).
PARTS = ("inner", "middle", "outer")
#: The columns of a ``spheresim fly`` trace.csv this reads (docs/outputs.md).
_TRACE_COLUMNS = ("t_s", "theta_rad", "psi_rad", "phi_rad", "theta_dot_rad_s", "psi_dot_rad_s",
                  "phi_dot_rad_s")


def read_trace(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Time (s), joint angles (rad), rates (rad/s) and accelerations (rad/s^2, differentiated
    from the rates) of a ``spheresim fly`` ``trace.csv``.

    Raises
    ------
    InputError
        Missing or unreadable file, missing column, non-numeric value, fewer than 3 samples,
        or times that do not increase.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"--trace {str(p)!r}: no such file")
    if not p.is_file():
        raise InputError(f"--trace {str(p)!r}: not a file; expected a fly trace.csv")
    try:
        with open(p, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"--trace {str(p)!r}: cannot be read ({exc})") from None
    if not rows:
        raise InputError(f"--trace {str(p)!r}: empty file; expected a spheresim fly trace.csv")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in _TRACE_COLUMNS if c not in header]
    if missing:
        raise InputError(f"--trace {str(p)!r}: column(s) {', '.join(missing)} missing; expected "
                         f"a spheresim fly trace.csv with {', '.join(_TRACE_COLUMNS)}")
    idx = [header.index(c) for c in _TRACE_COLUMNS]
    data = np.zeros((len(rows) - 1, len(idx)))
    for r, row in enumerate(rows[1:]):
        for k, i in enumerate(idx):
            try:
                data[r, k] = float(row[i])
            except (ValueError, IndexError):
                value = row[i] if i < len(row) else "<missing>"
                raise InputError(f"--trace {str(p)!r}: line {r + 2}, column "
                                 f"{_TRACE_COLUMNS[k]!r} = {value!r}; expected a number") from None
    if len(data) < 3:
        raise InputError(f"--trace {str(p)!r}: {len(data)} samples; expected at least 3")
    if not np.all(np.isfinite(data)):
        raise InputError(f"--trace {str(p)!r}: non-finite values; expected finite numbers")
    t = data[:, 0]
    if np.any(np.diff(t) <= 0):
        raise InputError(f"--trace {str(p)!r}: column 't' does not increase strictly")
    q, qd = data[:, 1:4], data[:, 4:7]
    return t, q, qd, np.gradient(qd, t, axis=0)


def _fly_maneuver(name: str, machine: Machine
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    from ...pipeline.fly import fly
    from ...sources import collect, open_source

    trace = collect(open_source(f"jsbsim:{name}"), progress=False)
    res = fly(trace, machine, progress=False)
    t, q, qd = res.t, res.q, res.x[:, 3:6]
    return t, q, qd, np.gradient(qd, t, axis=0)


def _check_out(out: Path, force: bool = False) -> None:
    from ...outputs import prepare_dir

    prepare_dir(out, flag="--out", force=force)  # an existing output is kept unless --force
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".spheresim-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or exc
        raise InputError(f"--out {str(out)!r}: cannot write there ({reason})") from None


def _case_row(case, table: str, part: str) -> dict:
    ref = THESIS_TABLES[table][part]
    return {
        "deformation_mm": round(case.deformation_mm, 4),
        "von_mises_MPa": round(case.von_mises_mpa, 3),
        "thesis_deformation_mm": ref["deformation_mm"],
        "thesis_von_mises_MPa": ref["von_mises_MPa"],
        "deformation_ratio": round(case.deformation_mm / ref["deformation_mm"], 4),
        "von_mises_ratio": round(case.von_mises_mpa / ref["von_mises_MPa"], 4),
        "load_N": round(case.load_n, 2),
        "belts": len(set(case.frame.belt_of_element.tolist())),
    }


def run_structure(machine_spec: str, out: Path, *, maneuver: str | None = None,
                  trace: str | Path | None = None, segments_per_belt: int = 48,
                  progress: bool = True, force: bool = False) -> dict:
    """Run every analysis, write ``report.md``, ``results.json`` and the PNGs into ``out``
    (an existing, non-empty ``out`` only with ``force``), and return the results (the content
    of results.json)."""
    from rich.progress import Progress

    from ...report import structure_figures as figs

    if maneuver and trace:
        raise InputError("--maneuver and --trace: give one flight, not both")
    if segments_per_belt < 8 or segments_per_belt % 4:
        raise InputError(f"--segments {segments_per_belt}: expected a multiple of 4, >= 8")
    out = Path(out)
    flight_data = read_trace(trace) if trace else None   # fail early on a bad trace
    if maneuver and maneuver != "all":
        from ...sources import list_maneuvers

        known = list_maneuvers()
        if maneuver not in known and not (maneuver.endswith(".toml") and Path(maneuver).is_file()):
            raise InputError(f"--maneuver {maneuver!r}: unknown; expected 'all', a maneuver file "
                             f"(.toml) or one of {', '.join(known)}")
    machine = load_machine(machine_spec)  # (a bad machine is refused before --out is made)
    for axis in AXES:
        if machine.sphere(axis).structure is None:
            from ...errors import MachineError
            raise MachineError(f"machine {machine_spec!r}: table '[{axis}.structure]' is missing; "
                               "expected the belts' section and material (see docs/structure.md)")
    _check_out(out, force)
    seg = segments_per_belt
    m1, m2 = load_machine("model-1"), load_machine("model-2")
    steps = 1 + 6 + 6 + 3 + 1 + 3 + (4 if (maneuver or trace) else 0)
    res: dict = {"machine": machine.name, "segments_per_belt": seg, "files": {}}
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("structure", total=steps)

        def step(label: str) -> None:
            bar.update(task, advance=1, description=label)

        # 1. the thesis' two models (Tables 3.2, 3.3) and the calibration
        step("calibrating the belt width on model-1's inner part")
        width = calibrate_belt_width(m1, target_mm=THESIS_TABLES["3.2"]["inner"]["deformation_mm"],
                                     segments_per_belt=seg)
        depth = sheet_depth_from_masses(m1, m2)
        res["calibration"] = {
            "parameter": "belt_width", "part": "inner", "model": "model-1",
            "target_deformation_mm": THESIS_TABLES["3.2"]["inner"]["deformation_mm"],
            "calibrated_belt_width_m": round(width, 5),
            "preset_belt_width_m": ring_structure(m1, "inner").belt_width,
            "belt_depth_from_sheet_mass_m": {k: round(v, 4) for k, v in depth.items()},
            "preset_belt_depth_m": ring_structure(m1, "inner").belt_depth,
        }
        models: dict[str, dict] = {}
        cases_by_model = {}
        for label, mach, table in (("model-1", m1, "3.2"), ("model-2", m2, "3.3")):
            rows = {}
            cases = {}
            for part in PARTS:
                step(f"thesis case: {label} {part}")
                cases[part] = thesis_case(mach, part, segments_per_belt=seg)
                rows[part] = _case_row(cases[part], table, part)
            models[label] = {"table": table, "parts": rows}
            cases_by_model[label] = cases
        res["thesis_models"] = models
        # 2. the third belt (mass x 1.5: three belts of the same construction instead of two)
        third = {}
        for label, mach in (("model-1", m1), ("model-2", m2)):
            three = with_structure(mach, mass_factor=1.5, belts=3)
            rows = {}
            for part in PARTS:
                step(f"third belt: {label} {part}")
                c3 = thesis_case(three, part, segments_per_belt=seg)
                c2 = cases_by_model[label][part]
                rows[part] = {
                    "two_belts_deformation_mm": round(c2.deformation_mm, 4),
                    "three_belts_deformation_mm": round(c3.deformation_mm, 4),
                    "two_belts_von_mises_MPa": round(c2.von_mises_mpa, 3),
                    "three_belts_von_mises_MPa": round(c3.von_mises_mpa, 3),
                    "deformation_factor": round(c2.deformation_mm / c3.deformation_mm, 3),
                    "von_mises_factor": round(c2.von_mises_mpa / c3.von_mises_mpa, 3),
                }
            third[label] = rows
        res["third_belt"] = third
        # 3. the machine asked for: its thesis case and its natural frequencies
        table = thesis_table_for(machine)
        own = {}
        for part in PARTS:
            step(f"thesis case: {machine.name} {part}")
            own[part] = thesis_case(machine, part, segments_per_belt=seg)
        step("control bandwidth")
        bw = control_bandwidth_hz(machine)
        modal = {}
        for part in PARTS:
            step(f"modes: {part}")
            modal[part] = modal_analysis(machine, part, segments_per_belt=seg)
        res["thesis_case"] = {}
        res["modal"] = {"control_bandwidth_hz": {k: round(v, 4) for k, v in bw.items()},
                        "parts": {}}
        for part in PARTS:
            row = _case_row(own[part], table, part)
            f = modal[part][1].frequencies_hz
            row["first_natural_frequency_hz"] = round(float(f[0]), 4)
            res["thesis_case"][part] = row
            res["modal"]["parts"][part] = {
                "frequencies_hz": [round(float(v), 4) for v in f],
                "ratio_to_position_bandwidth": round(float(f[0]) / bw["position_loop_hz"], 3),
                "below_5x_bandwidth": bool(f[0] < 5 * bw["position_loop_hz"]),
                "ratio_to_current_loop_bandwidth": round(float(f[0]) / bw["current_loop_hz"], 3),
            }
        res["thesis_case_table"] = table
        # 4. flights: one trace, one maneuver, or every maneuver of the library
        fl = None
        if maneuver or trace:
            units = unit_solutions(machine, segments_per_belt=seg, progress=step)
            from ...sources import list_maneuvers

            names = list(list_maneuvers()) if maneuver == "all" else [maneuver or str(trace)]
            bar.update(task, total=steps + len(names) - 1)
            res["flights"] = {}
            for name in names:
                step(f"flying {name}" if maneuver else "reading the trace")
                if maneuver:
                    t, q, qd, qdd = _fly_maneuver(name, machine)
                else:
                    assert flight_data is not None, "the trace was read above"
                    t, q, qd, qdd = flight_data
                this = flight_structure(machine, t, q, qd, qdd, units=units)
                res["flights"][name] = _flight_summary(machine, this, t, q, name)
                if fl is None or _lowest_sf(res["flights"][name]) < _lowest_sf(res["flight"]):
                    fl, res["flight"] = this, res["flights"][name]
            if len(names) > 1:
                res["flight_envelope"] = _envelope(res["flights"])
        # pictures
        res["files"]["thesis_case"] = figs.plot_deformed(
            own, out / "thesis_case.png",
            title=f"{machine.name}: thesis load case (payload + own weight as three forces)").name
        res["files"]["modes"] = figs.plot_modes(
            modal, out / "modes.png", bandwidth_hz=bw["position_loop_hz"]).name
        comparison = [{"label": f"{label} {part}", **models[label]["parts"][part]}
                      for label in ("model-1", "model-2") for part in PARTS]
        res["files"]["thesis_comparison"] = figs.plot_thesis_comparison(
            comparison, out / "thesis_comparison.png").name
        if fl is not None:
            res["files"]["flight"] = figs.plot_flight(
                fl, out / "flight.png", title=f"{machine.name}: {res['flight']['source']}").name
            worst = {p: _Worst(fl[p]) for p in PARTS}
            res["files"]["flight_worst"] = figs.plot_deformed(
                worst, out / "flight_worst.png",
                title=f"{machine.name}: worst instant of the flight per ring").name
    res["files"]["report"] = "report.md"
    res["files"]["results"] = "results.json"
    (out / "results.json").write_text(json.dumps(res, indent=2))
    (out / "report.md").write_text(_report(res, machine))
    return res


class _Worst:
    """Adapter: a flight's worst sample shaped like a thesis case, for the pictures."""

    def __init__(self, fs) -> None:
        from .solve import StaticResult

        self.frame = fs.frame
        self.result = StaticResult(("worst",), fs.worst_displacement[None],
                                   fs.worst_end_forces[None],
                                   np.zeros_like(fs.worst_displacement[None]))
        self.von_mises_pa = fs.frame.section.stresses(fs.worst_end_forces)[1]
        self.deformation_mm = float(np.linalg.norm(fs.worst_displacement[:, :3], axis=1).max()
                                    * 1e3)
        self.von_mises_mpa = float(self.von_mises_pa.max() / 1e6)


def _lowest_sf(summary: dict) -> float:
    return min(min(r["fatigue_safety_factor"], r["yield_safety_factor"])
               for r in summary["parts"].values())


def _envelope(flights: dict) -> dict:
    """Per ring, the worst of every flight and the flight it comes from."""
    out = {}
    for part in PARTS:
        rows = {name: f["parts"][part] for name, f in flights.items()}
        env = {}
        for key, worst_is_max in (("max_von_mises_MPa", True), ("max_deflection_mm", True),
                                  ("stress_range_MPa", True), ("max_bearing_force_N", True),
                                  ("yield_safety_factor", False),
                                  ("fatigue_safety_factor", False)):
            def value(n: str, k: str = key) -> float:
                return rows[n][k]

            name = max(rows, key=value) if worst_is_max else min(rows, key=value)
            env[key] = rows[name][key]
            env[f"{key}_from"] = name
        out[part] = env
    return out


def _flight_summary(machine: Machine, fl: dict, t: np.ndarray, q: np.ndarray,
                    source: str) -> dict:
    from ..kinematics import ring_orientations

    parts = {}
    for part in PARTS:
        fs = fl[part]
        f = fs.reactions[:, :3]
        m = fs.reactions[:, 3:]
        a = fs.frame.axis
        parts[part] = {
            "max_von_mises_MPa": round(float(fs.max_von_mises_pa.max() / 1e6), 3),
            "worst_time_s": round(float(fs.t_s[fs.worst_sample]), 3),
            "max_deflection_mm": round(float(fs.max_deflection_m.max() * 1e3), 4),
            "stress_range_MPa": round(fs.stress_range_pa / 1e6, 3),
            "yield_safety_factor": round(fs.yield_safety_factor, 3),
            "fatigue_safety_factor": round(fs.fatigue_safety_factor, 3),
            "max_bearing_force_N": round(float(np.linalg.norm(f, axis=1).max()), 1),
            "max_bearing_moment_across_axis_Nm": round(float(np.linalg.norm(
                m - np.outer(m @ a, a), axis=1).max()), 1),
            "max_torque_about_axis_Nm": round(float(np.abs(m @ a).max()), 1),
        }
    # The pilot's position: the child's mounts move with each ring's deflection; summed along
    # the chain in base axes (small displacements).
    n = len(t)
    shift = np.zeros((n, 3))
    turn = np.zeros((n, 3))
    for k in range(n):
        rot = ring_orientations(q[k])
        for j, axis in enumerate(AXES):
            shift[k] += rot[j] @ fl[axis].mount_translation_m[k]
            turn[k] += rot[j] @ fl[axis].mount_rotation_rad[k]
    return {
        "source": source, "samples": n, "duration_s": round(float(t[-1] - t[0]), 3),
        "parts": parts,
        "pilot": {
            "max_position_error_mm": round(float(np.linalg.norm(shift, axis=1).max() * 1e3), 4),
            "max_attitude_error_deg": round(float(np.degrees(np.linalg.norm(turn, axis=1).max())),
                                            5),
        },
    }


def _fmt(x, nd=2):
    return "-" if x is None else (f"{x:.{nd}f}" if isinstance(x, float) else str(x))


def _report(res: dict, machine: Machine) -> str:
    s = ring_structure(machine, "inner")
    cal = res["calibration"]
    lines = [
        f"# Structure of the rings: {machine.name}",
        "",
        ("Each ring is a 3D frame of great-circle belts (straight beam elements, "
        f"{res['segments_per_belt']} per belt) solved with PyNiteFEA; bearing mounts fixed. "
        "See docs/structure.md for the model and its limits."),
        "",
        (f"Machine `{machine.name}`: {s.belts} belts per ring, box section "
        f"{s.belt_width * 1e3:.1f} x {s.belt_depth * 1e3:.1f} x {s.belt_wall * 1e3:.1f} mm "
        f"(width x depth x wall), sheet {s.sheet_thickness * 1e3:.1f} mm, "
        f"E = {s.youngs_modulus / 1e9:.0f} GPa, yield {s.yield_strength / 1e6:.0f} MPa, "
        f"fatigue limit (range) {s.fatigue_limit / 1e6:.0f} MPa."),
        "",
        "## Calibration (one parameter, one part)",
        "",
        f"The belt sections are not published. One parameter, the belt **width** (the box's size "
        f"normal to the belt plane), is fitted on one number, the model-1 **inner** part's "
        f"deformation ({cal['target_deformation_mm']} mm, Table 3.2): "
        f"**{cal['calibrated_belt_width_m'] * 1e3:.1f} mm** at this mesh (the presets hold "
        f"{cal['preset_belt_width_m'] * 1e3:.1f} mm). The wall (1.2 mm) is the thesis' hollow "
        "section's; the depth is not fitted: the 1 mm sheet of model 2 on both flat faces of the "
        "belts weighs what Table 3.1 adds (model 2 - model 1) if the belts are "
        + ", ".join(f"{k} {v * 1e3:.0f} mm" for k, v in cal["belt_depth_from_sheet_mass_m"].items())
        + f" deep; the presets take {cal['preset_belt_depth_m'] * 1e3:.0f} mm.",
        "",
        "## The thesis' case beside Tables 3.2 and 3.3",
        "",
        ("Load: (250 kg payload + the part's own mass) x g as three equal forces at the lowest "
        "point of belt A and the two ends of belt B's equator diameter; fixed at the two bearing "
        "mounts. Five deformations and all six stresses are predictions."),
        "",
        ("| model | part | deformation (mm) | thesis (mm) | ratio | von Mises (MPa) | thesis (MPa) "
        "| ratio |"),
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, mod in res["thesis_models"].items():
        for part, r in mod["parts"].items():
            mark = " (calibrated)" if (label, part) == ("model-1", "inner") else ""
            lines.append(
                f"| {label} (Table {mod['table']}) | {part}{mark} | {r['deformation_mm']:.2f} | "
                f"{r['thesis_deformation_mm']} | {r['deformation_ratio']:.2f} | "
                f"{r['von_mises_MPa']:.0f} | {r['thesis_von_mises_MPa']:.0f} | "
                f"{r['von_mises_ratio']:.2f} |")
    tm = res["thesis_models"]
    d1 = [tm["model-1"]["parts"][p]["deformation_mm"] for p in PARTS]
    d2 = [tm["model-2"]["parts"][p]["deformation_mm"] for p in PARTS]
    t1 = [THESIS_TABLES["3.2"][p]["deformation_mm"] for p in PARTS]
    t2 = [THESIS_TABLES["3.3"][p]["deformation_mm"] for p in PARTS]
    sr = [r["von_mises_ratio"] for mod in tm.values() for r in mod["parts"].values()]
    sv = [r["thesis_von_mises_MPa"] for mod in tm.values() for r in mod["parts"].values()]
    lines += [
        "",
        ("Trends: the beam model grows from inner to outer part by "
        f"{d1[1] / d1[0]:.2f} and {d1[2] / d1[0]:.2f} (thesis {t1[1] / t1[0]:.2f} and "
        f"{t1[2] / t1[0]:.2f}); model 2 deforms {np.mean(np.array(d2) / np.array(d1)):.2f} x "
        f"model 1 (thesis {np.mean(np.array(t2) / np.array(t1)):.2f})."),
        "",
        ("**What differs.** The deformations agree within tens of percent once one section "
        "parameter is fitted; the stresses do not: the beam model gives the nominal stress of "
        "bending, torsion and axial force in a smooth box section, "
        f"{1 / max(sr):.1f}-{1 / min(sr):.1f}x below the thesis' {min(sv):.0f}-{max(sv):.0f} "
        "MPa. Those are peaks of a solid mesh at point forces and at fixed faces, where "
        "the elastic solution is singular (the stress grows as the mesh is refined) and at "
        "welded corners of 1.2 mm walls; they exceed St-52's 355 MPa yield, which a part "
        "deforming 3.7 mm elastically would not do in its bulk. A beam model has no stress "
        "concentration; a notch factor for the mounts and welds must be applied to its stresses "
        "(fatigue: the detail category of the fatigue limit does that)."),
        "",
        "## The third belt",
        "",
        ("Same section, a third great circle (the equator, through the child's and the load's "
        "mounts), ring mass x 1.5."),
        "",
        ("| model | part | 2 belts (mm) | 3 belts (mm) | stiffer by | 2 belts (MPa) | "
        "3 belts (MPa) | stress down by |"),
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, rows in res["third_belt"].items():
        for part, r in rows.items():
            lines.append(
                f"| {label} | {part} | {r['two_belts_deformation_mm']:.2f} | "
                f"{r['three_belts_deformation_mm']:.2f} | {r['deformation_factor']:.1f}x | "
                f"{r['two_belts_von_mises_MPa']:.0f} | {r['three_belts_von_mises_MPa']:.0f} | "
                f"{r['von_mises_factor']:.1f}x |")
    lines += [
        "",
        ("The third belt ties the load and child mounts (mid-spans of the first two belts, "
        "where they bend and twist out of their planes) directly to each other: the thesis' "
        "conclusion to add it is borne out."),
        "",
        f"## {machine.name}: thesis case and natural frequencies",
        "",
        (f"Compared with Table {res['thesis_case_table']}. Control bandwidth of the `fly` "
        f"controller: position loop {res['modal']['control_bandwidth_hz']['position_loop_hz']:.2f}"
        f" Hz, current (torque) loop "
        f"{res['modal']['control_bandwidth_hz'].get('current_loop_hz', float('nan')):.1f} Hz."),
        "",
        "| part | deformation (mm) | von Mises (MPa) | first modes (Hz) | f1 / bandwidth | flag |",
        "|---|---|---|---|---|---|",
    ]
    for part in PARTS:
        r = res["thesis_case"][part]
        mo = res["modal"]["parts"][part]
        flag = "**below 5x bandwidth**" if mo["below_5x_bandwidth"] else "ok"
        lines.append(f"| {part} | {r['deformation_mm']:.2f} | {r['von_mises_MPa']:.0f} | "
                     + ", ".join(f"{f:.1f}" for f in mo["frequencies_hz"][:4])
                     + f" | {mo['ratio_to_position_bandwidth']:.1f} | {flag} |")
    lines += [
        "",
        ("A structural mode below 5x the position bandwidth can be excited by the controller "
        "and couples into the measured angle (the encoders sit on the flexible rings): keep the "
        "loop bandwidth below f1/5 or add a notch, and stiffen the ring. The current loop is "
        "much faster than every mode: torque steps excite them; shape the references."),
        "",
        "![thesis case](thesis_case.png)",
        "",
        "![modes](modes.png)",
        "",
        "![comparison](thesis_comparison.png)",
    ]
    fl = res.get("flight")
    if fl:
        lines += [
            "",
            f"## Flight: {fl['source']} ({fl['samples']} samples, {fl['duration_s']} s)",
            "",
            ("Gravity, inertial (d'Alembert) and motor-reaction loads from the rigid-body "
            "dynamics, each ring fixed at its bearings."),
            "",
            ("| part | max von Mises (MPa) | at (s) | max deflection (mm) | stress range (MPa) | "
            "SF yield | SF fatigue | bearing force (N) | motor torque (N m) |"),
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for part, r in fl["parts"].items():
            lines.append(
                f"| {part} | {r['max_von_mises_MPa']:.1f} | {r['worst_time_s']:.2f} | "
                f"{r['max_deflection_mm']:.2f} | {r['stress_range_MPa']:.1f} | "
                f"{r['yield_safety_factor']:.2f} | {r['fatigue_safety_factor']:.2f} | "
                f"{r['max_bearing_force_N']:.0f} | {r['max_torque_about_axis_Nm']:.0f} |")
        if len(res.get("flights", {})) > 1:
            lines += ["", (f"The flight above is the worst of {len(res['flights'])} (lowest "
                      "safety factor). Every flight:"), "",
                      ("| flight | ring | max von Mises (MPa) | range (MPa) | SF yield | "
                      "SF fatigue |"), "|---|---|---|---|---|---|"]
            for name, f in res["flights"].items():
                for part, r in f["parts"].items():
                    lines.append(f"| {name} | {part} | {r['max_von_mises_MPa']:.1f} | "
                                 f"{r['stress_range_MPa']:.1f} | {r['yield_safety_factor']:.2f}"
                                 f" | {r['fatigue_safety_factor']:.2f} |")
        pilot = fl["pilot"]
        low = [f"{p} ({r['fatigue_safety_factor']:.2f})" for p, r in fl["parts"].items()
               if r["fatigue_safety_factor"] < 1.0]
        if low:
            lines += ["", "**Fatigue safety factor below 1**: " + ", ".join(low) + "."]
        lines += [
            "",
            (f"Pilot: the deflections move the cockpit's centre by up to "
            f"{_fmt(pilot['max_position_error_mm'])} mm and turn it by up to "
            f"{_fmt(pilot['max_attitude_error_deg'], 3)} deg (sum along the chain of the child "
            "mounts' rigid motion): small against cueing errors, but the encoders on the "
            "joints do not see it."),
            "",
            ("**Hazard.** A fatigue safety factor below 1 means the flight's stress range exceeds "
            "the welded detail's constant-amplitude fatigue limit: repeated, the ring will crack "
            "at its welds. A yield factor below 1.5 (nominal, no notch factor) leaves no margin. "
            "Mitigation: the third belt, deeper sections, smaller accelerations (reference "
            "shaping limits), and inspection of the welds at the mounts."),
            "",
            "![flight](flight.png)",
            "",
            "![worst](flight_worst.png)",
        ]
    return "\n".join(lines) + "\n"


def cmd_structure(args) -> int:
    """Run ``spheresim structure`` from parsed arguments (its parser is in spheresim.cli)."""
    res = run_structure(args.machine, Path(args.out), maneuver=args.maneuver, trace=args.trace,
                        segments_per_belt=args.segments, progress=not args.json,
                        force=args.force)
    if args.json:
        print(json.dumps(res))
    else:
        tc = res["thesis_case"]
        parts = ", ".join(f"{p} {tc[p]['deformation_mm']:.2f} mm / {tc[p]['von_mises_MPa']:.0f} MPa"
                          f" / {tc[p]['first_natural_frequency_hz']:.1f} Hz" for p in PARTS)
        print(f"wrote {Path(args.out) / 'report.md'}, results.json and pictures; thesis case: "
              f"{parts}")
        if "flight" in res:
            worst = min(res["flight"]["parts"].values(), key=lambda r: r["fatigue_safety_factor"])
            print(f"flight {res['flight']['source']}: lowest fatigue safety factor "
                  f"{worst['fatigue_safety_factor']:.2f}")
    return 0
