"""The ``spheresim`` command line. Heavy modules are imported inside each command so that the
program starts fast; every user mistake ends in a one-line message and exit status 2."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import NoReturn

from .errors import SpheresimError

__all__ = ["main"]


def _floats(text: str, name: str, n: int) -> list[float]:
    from .errors import InputError

    parts = [p for p in str(text).replace(" ", "").split(",") if p]
    want = "a finite number" if n == 1 else f"{n} comma-separated finite numbers"
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InputError(f"{name} = {text!r}; expected {want}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{name} = {text!r}; expected {want}")
    return vals


def _print_table(table) -> None:
    """Print a rich table at its full width: a narrow terminal wraps the lines instead of
    squeezing or cutting the columns (rich's default)."""
    from rich.console import Console

    width = Console(width=10_000).measure(table).maximum
    Console(width=max(Console().width, width)).print(table)


def _cmd_reproduce(args) -> int:
    from .model.machine import load_machine
    from .outputs import prepare_dir
    from .thesis.reproduce import reproduce

    load_machine(args.machine)  # a bad machine is refused before --out is made
    prepare_dir(args.out, flag="--out", force=args.force)
    res = reproduce(Path(args.out), machine=args.machine, progress=not args.json)
    if args.json:
        print(json.dumps(res))
    else:
        c = res["counts"]
        print(f"wrote {Path(args.out) / 'report.md'} and results.json: of "
              f"{c['reproductions']} thesis numbers computed independently {c['reproduced']} "
              f"are reproduced and {c['differ']} differ (explained in the report)"
              + (f"; {c['consistent']} of {c['consistency']} consistency checks of the "
                 "identified machine agree" if c["consistency"] else ""))
    return 0


#: The design command's method flags: flag, default, what it is.
_DESIGN_FLAGS = (("--overshoot-pct", 5.0, "overshoot of the dominant poles, %"),
                 ("--settling-time-s", 1.0, "2 % settling time, s"),
                 ("--third-pole-factor", 5.0, "third pole as a multiple of the dominant ones"),
                 ("--q", "1000,1,1", "diagonal of Q (angle, rate, current)"),
                 ("--q-integral", 20000.0, "LQI weight of the integral"),
                 ("--r", 0.01, "R (voltage weight)"))
_DESIGN_FLAG_METHODS = {"--overshoot-pct": ("pole-placement",),
                        "--settling-time-s": ("pole-placement",),
                        "--third-pole-factor": ("pole-placement",),
                        "--q": ("lqr", "lqi"), "--q-integral": ("lqi",), "--r": ("lqr", "lqi")}


def _cmd_design(args) -> int:
    from .control.design import (
        PoleSpec,
        design_lqi,
        design_lqr,
        design_pole_placement,
        designs_to_json,
    )
    from .errors import InputError
    from .model.machine import load_machine

    machine = load_machine(args.machine)
    # Each method's own flags: one given to another method was ignored (stop 22's hunt).
    for flag, default, _ in _DESIGN_FLAGS:
        dest = flag[2:].replace("-", "_")
        value = getattr(args, dest)
        methods = _DESIGN_FLAG_METHODS[flag]
        if value is not None and args.method not in methods:
            raise InputError(f"{flag} {value}: applies to --method {' or '.join(methods)}, "
                             f"not to {args.method}")
        if value is None:
            value = default
        elif flag != "--q":
            value = _floats(value, flag, 1)[0]
        setattr(args, dest, value)
    q = _floats(args.q, "--q", 3)
    if args.method != "pole-placement":
        if min(q) < 0 or max(q) <= 0:
            raise InputError(f"--q {args.q}: expected 3 weights >= 0, not all zero (all zero: "
                             "no feedback, zero gains)")
        if not args.r > 0:
            raise InputError(f"--r {args.r:g}: expected a voltage weight > 0")
        if args.method == "lqi" and not args.q_integral >= 0:
            raise InputError(f"--q-integral {args.q_integral:g}: expected a weight >= 0")
    if args.method == "pole-placement":
        spec = PoleSpec(overshoot_pct=args.overshoot_pct, settling_time_s=args.settling_time_s,
                        third_pole_factor=args.third_pole_factor)
        designs = design_pole_placement(machine, spec)
    elif args.method == "lqr":
        designs = design_lqr(machine, q_diag=q, r=args.r)
    else:
        designs = design_lqi(machine, q_diag=q, q_integral=args.q_integral, r=args.r)
    out = designs_to_json(designs, machine=machine.name, method=args.method)
    if args.json:
        print(json.dumps(out))
    else:
        from rich.table import Table

        from .model.machine import AXES

        table = Table(title=f"{args.method} gains, machine {machine.name} (u = -K x, V)")
        table.add_column("sphere")
        names = list(out["outer"]["gains"])
        headers = {"k_angle_V_per_rad": "k angle (V/rad)", "k_rate_V_s_per_rad":
                   "k rate (V s/rad)", "k_current_V_per_A": "k current (V/A)",
                   "k_integral_V_per_rad_s": "k integral (V/(rad s))"}
        for n in names:
            table.add_column(headers.get(n, n), justify="right", no_wrap=True)
        table.add_column("closed-loop poles (1/s)", no_wrap=True)
        for axis in AXES:
            d = out[axis]
            table.add_row(axis, *(f"{d['gains'][n]:.6g}" for n in names),
                          "\n".join(f"{p['re']:.4g} {p['im']:+.4g}j" for p in d["poles_1_s"]))
        _print_table(table)
    return 0


def _cmd_simulate(args) -> int:
    from .outputs import prepare_file
    from .pipeline.openloop import simulate_torque_file

    q0 = _floats(args.q0, "--q0", 3)
    qd0 = _floats(args.qd0, "--qd0", 3)
    prepare_file(args.out, flag="--out", force=args.force)
    n = simulate_torque_file(args.machine, Path(args.torques), Path(args.out), q0=q0, qd0=qd0)
    print(f"wrote {args.out}: {n} samples")
    return 0


def _cmd_pendulum(args) -> int:
    from .thesis.pendulum import extrema, plot_pendulum, simulate_pendulum

    if args.out:
        from .outputs import prepare_dir

        prepare_dir(args.out, flag="--out", force=args.force)
    res = simulate_pendulum()
    ext = extrema(res)
    if args.out:
        plot_pendulum(res, Path(args.out))
    if args.json:
        print(json.dumps(ext))
        return 0
    from rich.console import Console
    from rich.table import Table

    duration_s = float(res.t_s[-1] - res.t_s[0])
    table = Table(title=f"elastic pendulum (thesis Section 4.2.1): extrema of the "
                        f"{duration_s:g} s run")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key, val in ext.items():
        table.add_row(key, f"{val:.4g}")
    Console().print(table)
    if args.out:
        print(f"wrote the four pendulum plots (Figs. 4.8-4.11) to {args.out}")
    else:
        print("add --out DIR for the plots of Figs. 4.8-4.11, --json for these numbers as JSON")
    return 0


def _cmd_fly(args) -> int:
    from .errors import InputError
    from .sources import list_maneuvers, maneuver_description

    if args.list_maneuvers:
        for name in list_maneuvers():
            print(f"{name:18s} {maneuver_description(name)}")
        return 0
    if not args.out:
        raise InputError("--out DIR is required (unless --list-maneuvers)")
    from .model.machine import load_machine
    from .outputs import prepare_dir
    from .pipeline.fly import check_flyable, fly
    from .report.fly_figures import animate, plot_all
    from .sources import collect, open_source

    if args.source and args.maneuver:
        raise InputError(f"--maneuver {args.maneuver!r} and --source {args.source!r}: give "
                         "one of them (--source jsbsim:NAME flies a maneuver too)")
    spec = args.source or f"jsbsim:{args.maneuver or 'barrel-roll'}"
    kw = {}
    if spec.lower().startswith("jsbsim:") or ":" not in spec:
        kw = {"aircraft": args.aircraft, "duration_s": args.duration}
    if args.duration is not None and not (args.duration > 0):
        raise InputError(f"--duration {args.duration}: expected a positive number of seconds")
    from .pipeline.fly import CONTROL_RATE_HZ, MAX_CONTROL_STEPS

    if args.duration is not None and args.duration * CONTROL_RATE_HZ > MAX_CONTROL_STEPS:
        # (refused before JSBSim flies it, which took minutes before the same refusal)
        raise InputError(f"--duration {args.duration:g}: fly simulates at most "
                         f"{MAX_CONTROL_STEPS / CONTROL_RATE_HZ:g} s of flight (at "
                         f"{CONTROL_RATE_HZ:g} Hz)")
    if args.duration is not None and not kw:
        raise InputError("--duration applies to JSBSim maneuvers (--maneuver, --source "
                         "jsbsim:NAME), not to a recording; cut the CSV instead")
    if args.aircraft is not None and not kw:
        raise InputError(f"--aircraft applies to JSBSim maneuvers (--maneuver, --source "
                         f"jsbsim:NAME), not to {spec!r}, whose aircraft is the recording's")
    source = open_source(spec, **{k: v for k, v in kw.items() if v is not None})
    machine = load_machine(args.machine)
    # The cueing file is checked before the source is flown (a bad key is refused at once).
    from .cueing.params import load_cueing_params

    cueing_params = load_cueing_params(args.cueing_config)
    from .report.fly_figures import FLY_FILES

    out = prepare_dir(args.out, flag="--out", force=args.force,  # before the flight is run
                      files=FLY_FILES)
    trace = collect(source, progress=not args.json)
    check_flyable(trace, where=spec)
    res = fly(trace, machine, cueing=args.cueing, controller=args.controller,
              cueing_params=cueing_params, progress=not args.json)
    summary = res.summary()  # (before any file: a flight it refuses leaves --out as it was)
    res.to_csv(out / "trace.csv")
    summary["files"] = {"trace": "trace.csv", **plot_all(res, out)}
    if not args.no_animation:
        summary["files"]["animation"] = animate(res, out / "animation.gif").name
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.json:
        print(json.dumps(summary))
    else:
        from rich.table import Table

        table = Table(title=f"{trace.name} on {machine.name}: {args.cueing} cueing, "
                            f"{args.controller}")
        for col in ("ring", "rms tracking err (deg)", "max tracking err (deg)",
                    "net rotation (deg)", "peak torque (N m)", "limit (N m)"):
            table.add_column(col, no_wrap=True)
        for axis in ("outer", "middle", "inner"):
            a = summary[axis]
            table.add_row(axis, f"{a['rms_tracking_error_deg']:.3f}",
                          f"{a['max_tracking_error_deg']:.3f}", f"{a['net_rotation_deg']:.1f}",
                          f"{a['peak_torque_Nm']:.1f}", f"{a['torque_limit_Nm']:.0f}")
        _print_table(table)
        cq = summary["cue_quality"]

        def _r(x):
            return "-" if x is None else f"{x:.2f}"
        print(f"perceived error vs a still cockpit: rotation "
              f"{cq['angular_velocity_error_deg_s']:.1f} / "
              f"{cq['angular_velocity_still_deg_s']:.1f} deg/s (ratio "
              f"{_r(cq['angular_velocity_ratio'])}), felt-force direction "
              f"{_r(cq['sf_direction_error_deg'])} / {_r(cq['sf_direction_still_deg'])} deg "
              f"(ratio {_r(cq['sf_direction_ratio'])}); mean ratio {_r(cq['mean_ratio'])}; "
              f"cue target error rms {summary['cue_target_error_rms_deg']:.2f} deg")
        rp = summary["roll_pitch_error_rms_deg"]
        print("cue error (felt vs aircraft gravity direction) rms "
              + (f"{rp:.2f} deg" if rp is not None else "n/a")
              + f"; wrote {out}/ (trace.csv, plots, summary.json"
              f"{', animation.gif' if not args.no_animation else ''}; columns and keys: "
              "docs/outputs.md)")
        if summary["capability_exceeded"]:
            c = summary["capability_exceeded"]
            print(f"the {c['axis']} ring could not follow the cueing target from t = "
                  f"{c['t_s']:.2f} s (rate or acceleration limit): the cue lags there")
    return 0


_FORCE_HELP = "write into an existing, non-empty --out directory (its files are replaced)"


def _cmd_structure(args) -> int:
    # (the parser is here, not beside the analysis: that imports numba and PyNite, ~1 s of
    # every `spheresim --help`)
    from .model.structure.run import cmd_structure

    return cmd_structure(args)


class _Parser(argparse.ArgumentParser):
    """argparse's parser with one-line errors, as every other mistake gets: argparse prints
    its whole usage block (20 lines for ``run``) above the line that names the mistake."""

    def error(self, message: str) -> NoReturn:
        """Print ``PROG: error: MESSAGE`` and where the flags are listed; exit 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    # The choices come from the registries (controllers: no numerics imported; cueing modes:
    # the cueing package's CUEING_MODES).
    from .control.registry import CONTROLLERS, design_methods
    from .cueing import CUEING_MODES

    p = _Parser(
        prog="spheresim",
        description="Spherical flight simulators: model, controllers, motion cueing, real-time "
                    "loop.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reproduce", help="reproduce the thesis' results: report.md, results.json")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--machine", default="thesis", help="preset name or TOML path")
    r.add_argument("--json", action="store_true", help="print results.json to stdout")
    r.add_argument("--force", action="store_true", help=_FORCE_HELP)
    r.set_defaults(func=_cmd_reproduce)

    d = sub.add_parser("design", help="controller gains per axis")
    d.add_argument("--machine", default="as-built",
                   help="preset name or TOML path (default as-built, as for fly and run; "
                        "--machine thesis gives the thesis' Tables 5.2-5.3)")
    d.add_argument("--method", choices=list(design_methods()), default="pole-placement",
                   help="gain design (controllers of the registry with per-axis gains)")
    for flag, default, what in _DESIGN_FLAGS:
        d.add_argument(flag, help=f"{what} (default {default})")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=_cmd_design)

    s = sub.add_parser("simulate", help="open-loop run of the rings under measured torques")
    s.add_argument("--machine", default="as-built")
    s.add_argument("--torques", required=True,
                   help="CSV with columns t,tau_outer,tau_middle,tau_inner (s, N m)")
    s.add_argument("--out", required=True, help="trajectory CSV to write")
    s.add_argument("--q0", default="0,0,0", help="initial angles theta,psi,phi (rad)")
    s.add_argument("--qd0", default="0,0,0", help="initial rates (rad/s)")
    s.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    s.set_defaults(func=_cmd_simulate)

    f = sub.add_parser(
        "fly", help="fly an aircraft maneuver on the machine: plots, animation",
        usage="spheresim fly [--maneuver NAME | --source SPEC] --out DIR [options]\n"
              "       spheresim fly --list-maneuvers")
    f.add_argument("--maneuver", help="maneuver of the library (default barrel-roll)")
    f.add_argument("--source", help="flight source: jsbsim:MANEUVER or csv:PATH")
    f.add_argument("--aircraft", help="JSBSim aircraft (default: the maneuver's, the F-16)")
    f.add_argument("--duration", type=float, help="JSBSim run length (s)")
    from .cueing import DEFAULT_CUEING

    f.add_argument("--cueing", choices=list(CUEING_MODES), default=DEFAULT_CUEING,
                   help=f"motion cueing (default {DEFAULT_CUEING}; attitude: a demonstrator of "
                        "attitude, not a force cue; docs/fly.md)")
    f.add_argument("--cueing-config", help="TOML file of cueing parameters")
    f.add_argument("--controller", default="computed-torque", choices=list(CONTROLLERS))
    f.add_argument("--machine", default="as-built", help="preset name or TOML path")
    f.add_argument("--out", metavar="DIR",
                   help="output directory (required, unless --list-maneuvers)")
    f.add_argument("--force", action="store_true", help=_FORCE_HELP)
    f.add_argument("--json", action="store_true", help="print the summary as JSON")
    f.add_argument("--no-animation", action="store_true", help="skip the GIF")
    f.add_argument("--list-maneuvers", action="store_true", help="list the maneuver library")
    f.set_defaults(func=_cmd_fly)

    from .bench import add_bench_parser
    from .pipeline.sweep import add_sweep_parser

    add_bench_parser(sub)
    add_sweep_parser(sub)

    from .runtime.cli_run import add_replay_parser, add_run_parser

    add_run_parser(sub)
    add_replay_parser(sub)
    s = sub.add_parser("structure", help="the rings' structure: thesis Chapter 3 case, third "
                                         "belt, modes, loads of a flight")
    s.add_argument("--machine", default="as-built", help="preset name or TOML path")
    s.add_argument("--maneuver", help="fly this library maneuver (or 'all' of them) and load "
                                      "the rings with it")
    s.add_argument("--trace", help="trace.csv of a spheresim fly run to load the rings with")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--segments", type=int, default=48,
                   help="beam elements per great-circle belt (multiple of 4)")
    s.add_argument("--json", action="store_true", help="print results.json to stdout")
    s.add_argument("--force", action="store_true",
                   help="write into an existing, non-empty --out directory (its files are "
                        "replaced)")
    s.set_defaults(func=_cmd_structure)

    e = sub.add_parser("pendulum", help="the thesis' elastic pendulum example (Section 4.2.1)")
    e.add_argument("--json", action="store_true", help="print the extrema as JSON")
    e.add_argument("--out", help="directory for the plots of Figs. 4.8-4.11")
    e.add_argument("--force", action="store_true", help=_FORCE_HELP)
    e.set_defaults(func=_cmd_pendulum)
    p.set_defaults(commands=sub.choices)  # (main names a command's own flags' mistakes)
    return p


#: Python argument names that library errors use, and the flag each is given by, per command:
#: a message from deep inside names what the user typed (``--duration``, not ``duration_s``).
_FLAGS: dict[str, tuple[tuple[str, str], ...]] = {
    "fly": (("duration_s", "--duration"), ("aircraft", "--aircraft")),
    "run": (("allow_remote=True", "--allow-remote"), ("allow_remote", "--allow-remote"),
            ("allow_from", "--allow-from"), ("duration_s", "--duration"),
            ("rate_hz", "--rate-hz"), ("watchdog_s", "--watchdog-s"),
            ("park_after_s", "--park-after-s")),
    "design": (("overshoot_pct", "--overshoot-pct"), ("settling_time_s", "--settling-time-s"),
               ("third_pole_factor", "--third-pole-factor"), ("q_diag", "--q"),
               ("q_integral", "--q-integral")),
}


def _cli_words(command: str, message: str) -> str:
    """``message`` with the Python argument names of :data:`_FLAGS` replaced by their flags.

    Where the message gives an argument's value (``name = value``, also ``Class.name =``)
    always; a bare ``snake_case`` name too, unless the message is about a file's keys (a
    maneuver file's ``duration_s`` is its key, not ``--duration``); never inside a path or
    quotes (``.../jsbsim/aircraft``)."""

    about_keys = re.search(r"\bkeys?\b", message) is not None
    for name, flag in _FLAGS.get(command, ()):
        guard = r"(?<![\w./'\"-])"
        if "=" in name:  # a whole phrase (``allow_remote=True``), replaced as it is
            message = re.sub(rf"{guard}{re.escape(name)}(?![\w])", flag, message)
            continue
        message = re.sub(rf"{guard}(?:[A-Z]\w*\.)?{re.escape(name)}(?=\s*=[^=])", flag,
                         message)
        if "_" in name and not about_keys:
            message = re.sub(rf"{guard}{re.escape(name)}(?![\w'\"])", flag, message)
    return message


# A value list that begins with a negative number (``--q0 -1,0,0``): argparse takes it for a
# flag, since only a single number passes its negative-number test. No flag of ours begins with
# a digit or a point, so such a word is always a value.
_NEGATIVE_LIST = re.compile(r"^-\.?\d[^,]*(,[^,]*)+$")


def _join_negative_lists(argv: list[str]) -> list[str]:
    """``[..., "--q0", "-1,0,0", ...]`` → ``[..., "--q0=-1,0,0", ...]``, which argparse reads."""
    out: list[str] = []
    for word in argv:
        if (out and _NEGATIVE_LIST.match(word) and out[-1].startswith("--")
                and len(out[-1]) > 2 and "=" not in out[-1]):  # (not after a bare "--")
            out[-1] = f"{out[-1]}={word}"
        else:
            out.append(word)
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``spheresim`` program."""
    parser = _parser()
    args, extra = parser.parse_known_args(
        _join_negative_lists(sys.argv[1:] if argv is None else argv))
    if extra:  # said by the command's parser, whose --help lists its flags
        args.commands[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return args.func(args)
    except SpheresimError as exc:
        text = " ".join(_cli_words(args.command, str(exc)).split())  # one line
        print(f"spheresim {args.command}: error: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``spheresim ... | head``): not an error of ours. Point stdout
        # at /dev/null so the interpreter's final flush does not raise again.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
