"""``spheresim run`` and ``spheresim replay``: parsers and commands, for ``spheresim.cli``.

``spheresim run --source SPEC [--machine M] [--drive sim|udp://HOST:PORT] [--rate-hz 1000]
[--duration S] [--log FILE] [--json] [--allow-remote] [--allow-from ADDR,...]
[--estop-port N | --no-estop-port] [--command-token T] [--drive-jitter-ms 5]
[--drive-timeout-ms 20] [--drive-bind ADDR]``

SPEC: ``jsbsim:MANEUVER`` (embedded JSBSim, flown ahead and played back in real time),
``csv:PATH`` (a recorded flight, likewise), ``fgnative://127.0.0.1:5550`` (FlightGear native
FDM over UDP), ``xplane://HOST:PORT`` (X-Plane UDP), ``dcs://127.0.0.1:5610`` (DCS World through
spheresim's export script). The run homes the machine, engages, and at
the end of ``--duration`` (default: the recording's length; until ``q``/Ctrl-C for a live
simulator) parks. Operator commands: keyboard ``e``/``r``/``s``/``p``/``q`` when stdin is a
terminal, and the UDP command port on 127.0.0.1 (``ESTOP``, ``RESET <token>``, ``PARK``,
``START <token>``, ``STATUS``; default port 5599; the token is printed on stderr at start).
Exit status 0 when the run ends parked, 1 otherwise (e.g. in e-stop), 2 on a usage error.

``spheresim replay LOG --out DIR``: plots of a run log.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from urllib.parse import urlsplit

# The registries: the names --controller and --cueing offer.
from ..control.registry import CONTROLLERS
from ..cueing import LIVE_CUEING_MODES, OFFLINE_ONLY
from .log_flight import CUE_QUALITY_KEYS
from .rtenv import AFFINITY_CHOICES, SCHED_CHOICES

__all__ = ["DEFAULT_ESTOP_PORT", "add_replay_parser", "add_run_parser", "build_drive",
           "cmd_replay", "cmd_run"]

#: Default UDP command port (127.0.0.1).
DEFAULT_ESTOP_PORT = 5599

#: What the keys of ``run --json`` mean (docs/outputs.md has the whole report).
RUN_REPORT_MEANING: dict[str, str] = {
    "ticks": "loop ticks run (count)",
    "missed_deadlines": "ticks that started after their deadline (count)",
    "tick_us": "compute time of a tick: p50, p99, max (microseconds)",
    "packets": "source datagrams: received = accepted + sum(rejected by reason); kernel_drops "
               "the kernel dropped before they were read; lost: numbered by the sender but "
               "never arrived (null for a source without numbers) (count)",
    "transitions": "supervisor transitions [t_s, from, to, reason] (loop time, s)",
    "final_state": "supervisor state at the end (parked, or estop)",
    "duration_s": "loop time run, parking included (s)",
    "wall_time_s": "wall-clock time of the run (s)",
    "rate_hz": "loop rate (Hz)",
    "late_max_us": "largest lateness of a tick's start (microseconds)",
    "skipped_ticks": "ticks skipped after a stall (count)",
    "fault": "the latched fault, or null",
    "estop_reason": "why the run e-stopped, or null",
    "standstill": "after an e-stop: whether the rings were watched to standstill, and when",
    "limits_bound": "how often each hard limit bound the reference or the command (count)",
    "drive": "drive statistics (commands, feedback accepted and rejected by reason)",
    "model_residual": "a real drive's momentum observer: peak_nm, the largest torque per ring "
                      "(outer, middle, inner) the machine file does not explain, and limit_nm, "
                      "beyond which it e-stops (N·m; null with the simulated drive)",
    "command_port": "command-port datagrams received, accepted, rejected by reason, "
                    "kernel_drops (count)",
    "live": "live chain: epochs (resynchronisations), hold_steps (segments held for a late "
            "sample), gate_resyncs (new streams), gate_conflicts (two streams from one "
            "sender: nothing flown until one comes alone)",
    "log": "the tick log and event log written",
    "cue_quality": "perceived-motion error of the simulator's pilot against the aircraft's "
                   "(spheresim.perception, the metric of fly's summary), over the source "
                   "samples played while engaged: angular_velocity_error_deg_s and "
                   "angular_velocity_still_deg_s (rms, deg/s: the simulator's, and a cockpit "
                   "that never moves), sf_direction_error_deg and sf_direction_still_deg "
                   "(weighted rms of the felt-force direction error, deg; null when the source "
                   "gives no specific force), their ratios angular_velocity_ratio, "
                   "sf_direction_ratio and mean_ratio (no unit; 0 perfect, 1 no better than "
                   "not moving), samples (count), note (the rows used, or why it is null)",
    "realtime": "what the loop's thread ran with: gc (frozen and disabled or on), affinity "
                "(loop_cpus, helper_cpus, or why not), sched (policy and why)",
    "tick_cpu_us": "the loop thread's CPU time in a tick: p50, p99, max (microseconds; "
                   "tick_us less the time the host held the core)",
    "intake_us": "p50, p99, max of the per-tick work after the command (a steady tick's "
                 "bookkeeping, a path planned, the front-end worker's events, the simulated "
                 "machine moved to the next tick), us; tick_us is the tick up to its command",
    "steady_ticks": "ticks flown by the compiled steady tick (the others ran the supervisor's "
                    "Python step): total and by reference mode (count)",
    "floor": "an empty busy-waiting paced loop just before and after the run: ticks, missed "
             "(count), missed_fraction (both together), run_missed_fraction, run_over_floor "
             "(ratio)",
}


def _realtime_line(out: dict) -> str:
    """One line on what the loop's thread ran with."""
    rt = out.get("realtime", {})
    if "gc" not in rt:
        return f"real-time settings: none ({rt.get('why', 'not used')})"
    aff = rt["affinity"]
    aff_s = (f"loop on CPU {aff['loop_cpus']}, helpers on {aff['helper_cpus']}" if aff["used"]
             else f"no affinity ({aff['why']})")
    sch = rt["sched"]
    sp = rt.get("idle_spinner", {})
    sp_s = f"; idle spinner on CPU {sp['cpu']}" if sp.get("used") else ""
    pf_s = "; prefetch" if rt.get("prefetch") else ""
    return (f"real-time settings: gc {rt['gc']}; {aff_s}; {sch['policy']} ({sch['why']})"
            f"{sp_s}{pf_s}")


def _floor_line(fl: dict) -> str:
    """One line: the run's misses beside the empty loop's."""
    parts = [f"{k} {fl[k]['missed']} of {fl[k]['ticks']}" for k in ("before", "after")
             if k in fl]
    ratio = fl.get("run_over_floor")
    return (f"floor (empty busy-waiting loop): {100 * fl['missed_fraction']:.3f} % missed "
            f"({', '.join(parts)}); this run {100 * fl['run_missed_fraction']:.3f} %"
            + (f", {ratio:.2f}x the floor" if ratio is not None else ""))


def _allow_from(text: str | None) -> list[str]:
    if not text:
        return []
    return [a.strip() for a in text.split(",") if a.strip()]


def build_drive(spec: str, machine, *, rate_hz: float = 1000.0, jitter_s: float = 0.005,
                allow_remote: bool = False, bind_host: str | None = None):
    """The drive for ``--drive``: ``sim``, ``udp://HOST:PORT`` or
    ``canopen://INTERFACE/CHANNEL[?nodes=1,2,3&bitrate=1000000]``.

    For a UDP or CANopen drive, ``jitter_s`` (``--drive-jitter-ms``) is how late the
    controllers may answer and still count as fresh (:func:`~.drives.feedback_tolerances` at
    the loop period ``1 / rate_hz``); ``allow_remote`` lets the UDP drive talk to a controller
    off loopback; ``bind_host`` (``--drive-bind``) is the local address it binds. The UDP
    protocol carries volts, so it drives DC-motor machines only; the CANopen drive (CiA 402
    torque mode) drives servo machines only (:mod:`.canopen_drive`).
    """
    from ..errors import InputError
    from .drives import SimDrive, UdpMotorDrive, feedback_tolerances

    if spec == "sim":
        if bind_host is not None:
            raise InputError("--drive-bind applies to --drive udp://HOST:PORT only")
        return SimDrive(machine)
    if spec.startswith("canopen:"):
        from .canopen_drive import CanopenDrive, parse_canopen_spec

        if bind_host is not None:
            raise InputError("--drive-bind applies to --drive udp://HOST:PORT only")
        kwargs = parse_canopen_spec(spec)
        timeout_s, lag = feedback_tolerances(period_s=1.0 / rate_hz, jitter_s=jitter_s)
        return CanopenDrive(machine, rate_hz=rate_hz, timeout_s=timeout_s, max_sync_lag=lag,
                            **kwargs)
    try:
        parts = urlsplit(spec)
        port = parts.port
    except ValueError:
        parts, port = None, None
    if parts is None or parts.scheme != "udp" or not parts.hostname or port is None:
        raise InputError(f"--drive {spec!r}: expected 'sim', 'udp://HOST:PORT' or "
                         "'canopen://INTERFACE/CHANNEL'")
    servo = [s.actuator.type for s in machine.spheres if s.actuator.type != "dc-motor"]
    if servo:
        raise InputError(f"--drive {spec!r}: protocol v1 sends volts, and the machine's "
                         f"actuators include {servo[0]!r} (a current command); expected a "
                         "'dc-motor' machine, or --drive canopen:// for servo drives")
    timeout_s, lag = feedback_tolerances(period_s=1.0 / rate_hz, jitter_s=jitter_s)
    return UdpMotorDrive(parts.hostname, port, timeout_s=timeout_s, max_sequence_lag=lag,
                         allow_remote=allow_remote, bind_host=bind_host)


def _live_cueing(mode: str) -> str:
    """``--cueing`` of ``run``: an offline-only mode is refused with its reason (the parser's
    choices then refuse an unknown one)."""
    if mode in OFFLINE_ONLY:
        raise argparse.ArgumentTypeError(
            f"{mode!r} is offline only ({OFFLINE_ONLY[mode]}; spheresim fly flies it); "
            f"expected one of {', '.join(LIVE_CUEING_MODES)}")
    return mode


def floor_duration(floor: str, duration_s: float | None) -> float | None:
    """How long the floor (an empty paced loop before and after the run) is measured, s, for
    ``--floor`` ``floor`` and a run of ``duration_s`` (None: until quit); None: no floor. As
    long as the run, at most :data:`~.loop.FLOOR_MAX_S` (a floor of an hour's run waited an
    hour before it; over 3600 s the loop refused the run)."""
    from .loop import FLOOR_MAX_S, FLOOR_MIN_RUN_S

    if floor == "off" or (floor == "auto" and (duration_s is None
                                               or duration_s < FLOOR_MIN_RUN_S)):
        return None
    return min(float(duration_s), FLOOR_MAX_S) if duration_s else FLOOR_MIN_RUN_S


def add_run_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``run`` to an ``argparse`` sub-parser set; returns its parser."""
    p = subparsers.add_parser(
        "run", help="fly a source on the machine in real time, supervised",
        description="Real-time run: home, soft start, fly the source live, park. Keyboard (on a "
                    "terminal): e = e-stop, r = reset, s = start, p = park, q = quit.")
    p.add_argument("--source", required=True,
                   help="jsbsim:MANEUVER, csv:PATH, fgnative://127.0.0.1:5550, "
                        "xplane://HOST:PORT or dcs://127.0.0.1:5610")
    p.add_argument("--machine", default="as-built", help="preset name or TOML path")
    p.add_argument("--drive", default="sim",
                   help="sim (simulated machine), udp://HOST:PORT (motor controllers, protocol "
                        "v1) or canopen://INTERFACE/CHANNEL[?nodes=1,2,3&bitrate=1000000] "
                        "(CiA 402 servo drives, e.g. canopen://socketcan/can0; servo "
                        "machines, --rate-hz 695 at most at 1 Mbit/s)")
    p.add_argument("--rate-hz", type=float, default=1000.0, help="loop rate (Hz)")
    p.add_argument("--duration", type=float,
                   help="run length (s); default the recording's length, or until quit")
    p.add_argument("--log", help="tick log CSV (the event log goes beside it); an existing "
                                 "log is kept unless --force")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing --log (and its .events.jsonl)")
    p.add_argument("--json", action="store_true", help="print the run report as JSON")
    p.add_argument("--front-worker", choices=["on", "off"], default="on",
                   help="run the front half (the source, the sample gate, cueing and inverse "
                        "kinematics) in a worker process that hands the loop its records "
                        "through shared memory (default on; off runs it in the loop's ticks; "
                        "docs/runtime.md)")
    p.add_argument("--allow-remote", action="store_true",
                   help="let a UDP source listen on a non-loopback address, or the UDP drive "
                        "talk to a controller off loopback")
    p.add_argument("--allow-from", help="comma-separated sender addresses a UDP source accepts "
                                        "(default: the first sender, until it falls silent)")
    p.add_argument("--drive-bind", help="local address the UDP drive binds (default 127.0.0.1 "
                                        "for a controller on loopback, else the interface's)")
    p.add_argument("--drive-jitter-ms", type=float, default=5.0,
                   help="how late the UDP or CANopen drive's controllers may answer and "
                        "still count as fresh (ms; default 5)")
    p.add_argument("--drive-timeout-ms", type=float, default=20.0,
                   help="no fresh drive feedback for this long -> e-stop (ms; default 20; more "
                        "than the jitter tolerance plus one period)")
    p.add_argument("--max-model-residual", type=float, default=25.0, metavar="PERCENT",
                   help="a real drive's machine moving with more torque than its machine file "
                        "explains -> e-stop: the threshold, %% of each ring's torque limit "
                        "(default 25; reversed feedback, a velocity in another unit, a collision, "
                        "a jam)")
    p.add_argument("--command-token",
                   help="the operator's token for RESET/START on the command port (4-32 "
                        "printable characters; default: a random one, printed at start)")
    port = p.add_mutually_exclusive_group()
    port.add_argument("--estop-port", type=int, default=DEFAULT_ESTOP_PORT,
                      help=f"UDP command port on 127.0.0.1 (default {DEFAULT_ESTOP_PORT})")
    port.add_argument("--no-estop-port", action="store_true", help="no UDP command port")
    p.add_argument("--controller", default="computed-torque", choices=list(CONTROLLERS))
    from ..cueing import DEFAULT_CUEING

    p.add_argument("--cueing", default=DEFAULT_CUEING, choices=list(LIVE_CUEING_MODES),
                   type=_live_cueing,
                   help="motion cueing of the live flight (the offline-only modes of "
                        "spheresim fly are not offered; mpc-preview needs a recording or a "
                        "maneuver played back: csv: or jsbsim:)")
    p.add_argument("--cueing-config", help="TOML file of cueing parameters")
    p.add_argument("--aircraft", help="JSBSim aircraft (jsbsim: sources)")
    p.add_argument("--watchdog-s", type=float, default=0.1,
                   help="no valid packet for this long -> hold (s, at most 2)")
    p.add_argument("--park-after-s", type=float, default=2.0,
                   help="holding for this long more -> park (s)")
    p.add_argument("--spin-us", type=float,
                   help="busy-wait this long before each deadline instead of sleeping (µs, "
                        "0 .. one period; default: 40 %% of the period with SCHED_FIFO where "
                        "permitted (--sched auto or fifo), else one period: never sleep, which "
                        "keeps the core and its caches on a virtual machine, at the price of "
                        "one busy core)")
    p.add_argument("--affinity", choices=list(AFFINITY_CHOICES), default="auto",
                   help="auto: the loop on one core and its helper processes on the others, "
                        "where there are two cores or more (default); off: as the system "
                        "schedules")
    p.add_argument("--sched", choices=list(SCHED_CHOICES), default="auto",
                   help="scheduling policy of the loop: auto (SCHED_FIFO where permitted and "
                        "the pacing sleeps, --spin-us at most half a period; else "
                        "SCHED_OTHER), fifo (needs sleeping pacing: busy-waiting under "
                        "SCHED_FIFO stalls up to 48 ms), other")
    p.add_argument("--floor", choices=["auto", "on", "off"], default="auto",
                   help="measure an empty busy-waiting paced loop for the run's duration (at "
                        "most 60 s) just before and after it, and report its missed "
                        "deadlines beside the run's (auto: for runs of 10 s or more)")
    p.add_argument("--prefetch", choices=["on", "off"], default="on",
                   help="before each deadline, take the coming tick's records and rehearse "
                        "its tick, so that it starts with its code and data in the caches "
                        "(default on; docs/runtime.md)")
    p.set_defaults(func=cmd_run)
    return p


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``replay`` to an ``argparse`` sub-parser set; returns its parser."""
    p = subparsers.add_parser("replay", help="plots of a run log")
    p.add_argument("log", help="tick log CSV written by spheresim run --log")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--force", action="store_true",
                   help="write into an existing, non-empty --out directory")
    p.set_defaults(func=cmd_replay)
    return p


def cmd_run(args) -> int:
    """Run ``spheresim run`` from parsed arguments; returns the exit status."""
    from ..errors import InputError
    from ..model.machine import load_machine
    from ..sources.live import LIVE_FORMS
    from .clock import MonotonicClock
    from .front_worker import LIVE_SCHEMES, source_from_spec
    from .loop import RealTimeLoop

    if args.rate_hz is None or not (10.0 <= args.rate_hz <= 20000.0):
        raise InputError(f"--rate-hz {args.rate_hz}: expected 10 .. 20000")
    if not args.no_estop_port and not 0 <= args.estop_port <= 65535:
        # (checked at once: it was found after the machine, the source and the drive, ~9 s)
        raise InputError(f"--estop-port {args.estop_port}: expected a UDP port 0..65535 "
                         "(0: any free one)")
    if args.spin_us is None:
        from .rtenv import default_spin_s

        spin_s, _ = default_spin_s(period_s=1.0 / args.rate_hz, sched=args.sched)
        args.spin_us = spin_s * 1e6
    if not 0.0 <= args.spin_us <= 1e6 / args.rate_hz:
        raise InputError(f"--spin-us {args.spin_us}: expected 0 .. one period "
                         f"({1e6 / args.rate_hz:g} us)")
    from .rtenv import sleeping_pacing

    if args.sched == "fifo" and not sleeping_pacing(period_s=1.0 / args.rate_hz,
                                                    spin_s=args.spin_us * 1e-6):
        raise InputError(f"--sched fifo with --spin-us {args.spin_us:g}: SCHED_FIFO needs "
                         f"sleeping pacing, a spin of at most half a period "
                         f"({5e5 / args.rate_hz:g} us; busy-waiting under SCHED_FIFO stalls up "
                         "to 48 ms)")
    if args.duration is not None and not args.duration >= 0:
        raise InputError(f"--duration {args.duration}: expected a non-negative number of s")
    period_ms = 1e3 / args.rate_hz
    if not 0.0 <= args.drive_jitter_ms <= 1000.0:
        raise InputError(f"--drive-jitter-ms {args.drive_jitter_ms:g}: expected 0 .. 1000 ms")
    if not args.drive_jitter_ms + period_ms < args.drive_timeout_ms <= 2000.0:
        raise InputError(f"--drive-timeout-ms {args.drive_timeout_ms:g}: expected more than the "
                         f"jitter tolerance plus one period ({args.drive_jitter_ms + period_ms:g}"
                         " ms) and at most 2000 ms")
    if not 0.0 < args.max_model_residual <= 100.0:
        raise InputError(f"--max-model-residual {args.max_model_residual:g}: expected a "
                         "percentage of the rings' torque limits in (0, 100]")
    if args.allow_remote and not (args.drive.startswith("udp:") or
                                  args.source.split(":", 1)[0].lower() in LIVE_SCHEMES):
        raise InputError(f"--allow-remote applies to the UDP sources ({LIVE_FORMS}) and the UDP "
                         "drive (--drive udp://) only")
    if args.command_token is not None:
        from .commands import check_token

        check_token(args.command_token)
    from .supervisor import SupervisorConfig

    if args.log is not None:  # ("" is refused below, not taken for no log)
        # Before anything starts: an existing log is never overwritten without --force, and an
        # unwritable path is a one-line error, not a traceback after homing.
        from ..outputs import prepare_file
        from .log import events_path_for

        if not str(args.log).strip():
            raise InputError("--log '': expected the path of the CSV tick log to write")
        prepare_file(args.log, flag="--log", force=args.force,
                     companions=[events_path_for(args.log)])
    machine = load_machine(args.machine)
    drive = build_drive(args.drive, machine, rate_hz=args.rate_hz,
                        jitter_s=args.drive_jitter_ms * 1e-3, allow_remote=args.allow_remote,
                        bind_host=args.drive_bind)
    tmp_dir = None
    try:
        source, length = source_from_spec(args.source, aircraft=args.aircraft,
                                      jsbsim_duration_s=args.duration,
                                      allow_remote=args.allow_remote,
                                      allow_from=_allow_from(args.allow_from))
        if args.log:
            log_path = Path(args.log)
        else:
            # The cue-quality metric is computed from the tick log after the run: without
            # --log the log goes to a temporary directory, removed afterwards. Not an
            # in-memory buffer: a live session runs until quit, and the log's writer process
            # keeps the loop's memory bounded.
            import tempfile

            try:
                tmp_dir = tempfile.TemporaryDirectory(prefix="spheresim-run-")
                log_path = Path(tmp_dir.name) / "run.csv"
            except OSError as exc:  # no temporary space: fly all the same, without the metric
                log_path, no_log = None, f"no temporary directory for the tick log ({exc})"
        duration = args.duration if args.duration is not None else length
        floor_s = floor_duration(args.floor, duration)
        loop = RealTimeLoop(source, machine, drive=drive, cueing=args.cueing,
                            controller=args.controller, rate_hz=args.rate_hz,
                            watchdog_s=args.watchdog_s, park_after_s=args.park_after_s,
                            log_path=log_path, machine_spec=args.machine,
                            cueing_params=args.cueing_config,
                            command_port=None if args.no_estop_port else args.estop_port,
                            command_token=args.command_token,
                            front_worker=args.front_worker == "on",
                            announce=lambda msg: print(f"spheresim run: {msg}",
                                                       file=sys.stderr, flush=True),
                            supervisor_config=SupervisorConfig(
                                drive_timeout_s=args.drive_timeout_ms * 1e-3,
                                max_model_residual_fraction=args.max_model_residual / 100.0),
                            clock=MonotonicClock(1.0 / args.rate_hz,
                                                 spin_s=args.spin_us * 1e-6),
                            affinity=args.affinity, sched=args.sched, floor_s=floor_s,
                            prefetch=args.prefetch == "on")
        report = loop.run(duration)
        out = report.to_json()
        out["cue_quality"] = (_cue_quality(log_path, machine) if log_path is not None else
                              {**_NO_CUE_QUALITY, "note": f"not computed: {no_log}"})
    finally:
        drive.close()
        if tmp_dir is not None:
            tmp_dir.cleanup()
    if tmp_dir is not None:
        out.pop("log", None)  # a temporary log is not one the user has
    if args.json:
        # Self-describing, as fly's summary: what each top-level key means, with its unit.
        out["meaning"] = {k: v for k, v in RUN_REPORT_MEANING.items() if k in out}
        print(json.dumps(out))
    else:
        from rich.console import Console
        from rich.table import Table

        tab = Table(title=f"spheresim run: {args.source} on {machine.name}, {args.controller}")
        tab.add_column("t (s)")
        tab.add_column("from")
        tab.add_column("to")
        tab.add_column("reason")
        for t, frm, to, reason in out["transitions"]:
            tab.add_row(f"{t:.3f}", frm, to, reason)
        Console().print(tab)
        pk = out["packets"]
        print(f"final state {out['final_state']}; {out['ticks']} ticks at {args.rate_hz:g} Hz, "
              f"{out['missed_deadlines']} missed deadlines; tick compute p50 "
              f"{out['tick_us']['p50']:.0f} µs, p99 {out['tick_us']['p99']:.0f} µs, max "
              f"{out['tick_us']['max']:.0f} µs (CPU time p99 {out['tick_cpu_us']['p99']:.0f} µs, "
              f"max {out['tick_cpu_us']['max']:.0f} µs); packets {pk['received']} received, "
              f"{pk['accepted']} accepted, rejected {pk['rejected'] or 'none'}"
              + (f", {pk['lost']} lost on the way" if pk.get("lost") is not None else "")
              + (f"; log {args.log}" if args.log else ""))
        from .log_flight import describe_cue_quality

        print(describe_cue_quality(out["cue_quality"]))
        note = source_note(pk)
        if note:
            print(note)
        if out.get("drive", {}).get("kind") in ("udp", "canopen"):
            print(drive_line(out["drive"]))
        if out.get("model_residual"):
            print(model_line(out["model_residual"]))
        print(_realtime_line(out))
        if "floor" in out:
            print(_floor_line(out["floor"]))
    return 0 if out["final_state"] == "parked" else 1


def source_note(packets: dict) -> str | None:
    """A line for the operator when the source's packets say something is set up wrong (the
    run report's ``packets``), else None."""
    n = packets.get("rejected", {}).get("rate_mismatch", 0)
    if not n:
        return None
    return (f"note: {n} packets rejected because their rates disagree with their attitude "
            "(rate_mismatch): the simulator's rate conventions are not the ones assumed (a "
            "sign, an axis, a unit: docs/dcs.md, docs/xplane.md); the stream is not flown "
            "until RESET")


def drive_line(stats: dict) -> str:
    """One line of a hardware drive's counters for the run's summary (``stats``: the run
    report's ``drive``)."""
    rejected = stats.get("rejected") or "none"
    if stats["kind"] == "canopen":
        emcy = f", EMCY {stats['emcy']}" if stats.get("emcy") else ""
        return (f"drive canopen: {stats['syncs']} SYNCs, {stats['tpdo_received']} feedback "
                f"frames, {stats['stale_reads']} stale reads, rejected {rejected}, send errors "
                f"{stats['send_errors']}{emcy}")
    return (f"drive udp: {stats['sent']} commands, {stats['accepted']} of {stats['received']} "
            f"feedback packets accepted, {stats['stale_reads']} stale reads, rejected "
            f"{rejected}, send errors {stats['send_errors']}")


def model_line(residual: dict) -> str:
    """One line of the momentum observer's peaks for the run's summary (``residual``: the run
    report's ``model_residual``)."""
    from ..model.machine import AXES

    peaks = ", ".join(f"{a} {r:.0f}" for a, r in zip(AXES, residual["peak_nm"], strict=True))
    limits = ", ".join(f"{r:.0f}" for r in residual["limit_nm"])
    return (f"model: largest torque the machine file does not explain {peaks} N·m "
            f"(e-stop beyond {limits} N·m)")


#: The cue-quality block of a run without a tick log to compute it from.
_NO_CUE_QUALITY: dict = {**dict.fromkeys(CUE_QUALITY_KEYS), "samples": 0}


def _cue_quality(log_path: Path, machine) -> dict:
    """The cue-quality metric of the run's tick log (:func:`~.log_flight.cue_quality_of_log`);
    a log that cannot be read gives the metric's keys as None and says why in ``note``."""
    from ..errors import SpheresimError
    from .log_flight import cue_quality_of_log, read_engaged_samples

    try:
        log = read_engaged_samples(log_path)  # one pass, bounded memory (a long session)
        return cue_quality_of_log(log, machine=machine)
    except SpheresimError as exc:  # e.g. the disk was full: the run's report stands
        return {**_NO_CUE_QUALITY, "note": f"not computed: {exc}"[:300]}
    except Exception as exc:  # a bug here must not cost the operator the run's report
        return {**_NO_CUE_QUALITY, "note": f"not computed: internal error {exc!r}"[:300]}


def cmd_replay(args) -> int:
    """Run ``spheresim replay`` from parsed arguments."""
    from ..errors import InputError
    from ..outputs import prepare_dir
    from ..report.replay import replay
    from .log import read_log

    if not Path(args.log).exists():
        raise InputError(f"no such log {args.log!r}")
    if not Path(args.log).is_file():
        raise InputError(f"{args.log!r} is not a file; expected the CSV tick log of "
                         "spheresim run --log")
    log = read_log(args.log)  # a log that is not one is refused before --out is touched
    prepare_dir(args.out, flag="--out", force=args.force)
    summary = replay(log, args.out, log_path=args.log)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print(f"wrote {', '.join(summary['files'].values())} to {args.out}")
        # What the plots lack, said where the user reads (before, only in the JSON).
        n = summary["skipped_rows"]
        if n:
            print(f"note: {n} torn or malformed tick row{'s' if n != 1 else ''} skipped "
                  "(a crash or a full disk while the log was written?)")
        if summary["cut_off"]:
            print("note: the log has no run_end event: the run was cut off, and is plotted up "
                  "to its last complete tick")
        if summary["missing_columns"]:
            print(f"note: columns missing from the log, plotted as gaps: "
                  f"{', '.join(summary['missing_columns'])}")
    return 0
