"""Design sweeps on the batch engine: ``spheresim sweep CONFIG``.

A TOML config names a base machine and controller, the parameters to vary (a grid, or a random
sample) over the machine (gear ratios, motors from motor tables, any key of the machine file),
the controller (specifications, weights, computed-torque settings) and the motion cueing, and
the runs each design must pass (the step scenario, maneuvers of the library). Every design is
run on the batch engine (:mod:`spheresim.pipeline.batch`), checked against the goals (torque margin,
tracking, overshoot, settling), and written as a table (CSV; Parquet too when pyarrow is there)
with plots. ``[optimize]`` drives scipy's ``differential_evolution`` over the same evaluation.

Execution goes through an executor: in this process by default (the batch engine already uses
all cores), or on a Dask cluster (``--scheduler ADDRESS``, a ``dask.distributed`` client); the
work is cut into the same chunks either way and every computation is deterministic, so the
results are the same. ``benchmarks/sweep_gear_ratio.toml`` is an example.

Config keys (every section is optional; ``[base]``'s defaults: as-built, computed-torque,
1e-3 s, attitude, 16)::

    [base]       machine (preset or path), controller, dt_s, cueing (a cueing mode, default
                 'attitude'), chunk_size (designs per task)
    [grid]       "<param>" = [values...]            (Cartesian product)
    [random]     n, seed, "<param>" = [low, high]   (uniform) or {choices = [...]} or
                 {low, high, log = true}
    [motors.NAME] keys of the machine file's [motor] table (a motor a param can name)
    [scenarios]  step = true or {step_times_s, amplitude_rad, duration_s};
                 maneuvers = [names]; maneuver_duration_s; aircraft
    [goals]      min_torque_margin (fraction of the motor's peak torque left, default 0),
                 max_overshoot_pct, max_settling_time_s (step), max_tracking_error_deg,
                 max_rms_tracking_error_deg, no_capability_exceeded (maneuvers)
    [optimize]   objective (a design column, minimised), maxiter, popsize, seed, tol,
                 penalty (added per unmet goal), [optimize.bounds] "<param>" = [low, high]

Parameters: ``machine.<key path>`` (``machine.outer.gear_ratio``, ``machine.motor.resistance``,
``machine.payload.mass``; ``machine.motor`` / ``machine.<axis>.motor`` name a motor table),
``controller.name``, ``controller.<setting>`` (``overshoot_pct``, ``settling_time_s``,
``third_pole_factor`` of the pole specification; ``q_diag``, ``r``, ``lqi_q_diag``,
``lqi_q_integral``, ``digital``; computed torque ``natural_frequency_rad_s``, ``damping_ratio``,
``integral_rate_rad_s``, ``current_bandwidth_rad_s``; LQI ``tracking_time_s``),
``cueing.mode`` and ``cueing.<section>.<key>`` (keys of the cueing defaults).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, SpheresimError
from ..model.machine import AXES, Machine

__all__ = [
    "DaskExecutor",
    "LocalExecutor",
    "OptimizeResult",
    "SweepConfig",
    "SweepObjective",
    "SweepResult",
    "add_sweep_parser",
    "design_table",
    "evaluate_chunk",
    "load_sweep_config",
    "machine_variant",
    "optimize",
    "run_sweep",
    "write_outputs",
]

_SECTIONS = {"base", "grid", "random", "motors", "scenarios", "goals", "optimize"}
_BASE_KEYS = {"machine", "controller", "dt_s", "cueing", "chunk_size"}
_SCENARIO_KEYS = {"step", "maneuvers", "maneuver_duration_s", "aircraft"}
_STEP_KEYS = {"step_times_s", "amplitude_rad", "duration_s"}
_GOAL_KEYS = {"min_torque_margin", "max_overshoot_pct", "max_settling_time_s",
              "max_tracking_error_deg", "max_rms_tracking_error_deg", "no_capability_exceeded"}
_OPT_KEYS = {"objective", "maxiter", "popsize", "seed", "tol", "penalty", "bounds"}
_SPEC_KEYS = ("overshoot_pct", "settling_time_s", "third_pole_factor")
_CONTROLLER_KEYS = {"name", *_SPEC_KEYS, "q_diag", "r", "lqi_q_diag", "lqi_q_integral",
                    "digital", "natural_frequency_rad_s", "damping_ratio",
                    "integral_rate_rad_s", "current_bandwidth_rad_s", "tracking_time_s"}


@dataclass(frozen=True)
class SweepConfig:
    """A parsed sweep config (see the module docstring). Plain data, so it travels to workers.

    ``grid`` maps a parameter to its values; ``random`` to ``("uniform"|"log", low, high)`` or
    ``("choice", values)``; ``bounds`` (optimiser) to ``(low, high)``.
    """

    machine: str = "as-built"
    controller: str = "computed-torque"
    dt_s: float = 1e-3
    cueing: str = "attitude"
    chunk_size: int = 16
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)
    samples: int = 0
    seed: int = 0
    motors: dict = field(default_factory=dict)
    step: tuple | None = None            # (step_times_s, amplitude_rad, duration_s)
    maneuvers: tuple = ()
    maneuver_duration_s: float | None = None
    aircraft: str | None = None
    goals: dict = field(default_factory=dict)
    objective: str = "max_rms_tracking_error_deg"
    bounds: dict = field(default_factory=dict)
    maxiter: int = 10
    popsize: int = 8
    opt_seed: int = 0
    tol: float = 0.01
    penalty: float = 1000.0
    base_dir: str = "."

    @property
    def params(self) -> list[str]:
        """The varied parameters, in config order."""
        return list(self.grid) + list(self.random)


def _err(where: str, msg: str) -> InputError:
    return InputError(f"{where}: {msg}")


def _check_param(name: str, where: str, values: tuple = ()) -> None:
    """Refuse an unknown parameter, and a cueing parameter's value that the cueing would
    refuse (a mode that does not exist, a key of no section: both flew as "met" before)."""
    head, _, rest = name.partition(".")
    if head == "machine" and rest:
        return
    if head == "controller" and rest in _CONTROLLER_KEYS:
        return
    if head == "cueing" and rest == "mode":
        from ..cueing import CUEING_MODES

        for v in values:
            if v not in CUEING_MODES:
                raise _err(where, f"{name} = {v!r}; expected one of {', '.join(CUEING_MODES)}")
        return
    if head == "cueing" and rest.count(".") == 1:
        from ..cueing.params import check_override

        section, key = rest.split(".")
        for v in values:
            check_override(section, key, v, f"{where} {name!r}")
        return
    raise _err(where, f"parameter {name!r} is unknown; expected 'machine.<key>', "
                      f"'controller.<{'|'.join(sorted(_CONTROLLER_KEYS))}>', 'cueing.mode' or "
                      "'cueing.<section>.<key>'")


def _number(value: Any, where: str, expected: str) -> float:
    """A positive finite number from a config value, or InputError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not (math.isfinite(value) and value > 0):
        raise InputError(f"{where} = {value!r}; expected {expected}")
    return float(value)


def _integer(value: Any, where: str) -> int:
    """An integer from a config value, or InputError naming it."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{where} = {value!r}; expected an integer")
    return value


def _unknown(table: dict, allowed: set, where: str) -> None:
    for k in table:
        if k not in allowed:
            raise _err(where, f"unknown key {k!r}; expected one of {', '.join(sorted(allowed))}")


def load_sweep_config(path: str | Path | None = None, *, text: str | None = None) -> SweepConfig:
    """Parse and check a sweep config file (or its ``text``).

    Raises
    ------
    InputError
        For a missing file, invalid TOML, unknown sections, keys or parameters, or values of
        the wrong kind; the message names the key.
    """
    where = str(path) if path is not None else "sweep config"
    if text is None:
        if path is None:
            raise InputError("sweep config: expected a path or the text")
        from ..inputs import read_user_text

        text = read_user_text(path, what="sweep config", expected="a TOML sweep config "
                              "(docs/sweep.md)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _err(where, f"not valid TOML ({exc})") from None
    _unknown(data, _SECTIONS, where)
    kw: dict[str, Any] = {"base_dir": str(Path(path).resolve().parent) if path else "."}
    base = data.get("base", {})
    _unknown(base, _BASE_KEYS, f"{where} [base]")
    for k in ("machine", "controller", "cueing"):
        if k in base:
            if not isinstance(base[k], str):
                raise _err(where, f"[base] {k} = {base[k]!r}; expected a string")
            kw[k] = base[k]
    if "cueing" in base:
        from ..cueing import CUEING_MODES

        if base["cueing"] not in CUEING_MODES:
            raise _err(where, f"[base] cueing = {base['cueing']!r}; expected one of "
                              f"{', '.join(CUEING_MODES)}")
    if "dt_s" in base:
        kw["dt_s"] = _number(base["dt_s"], f"{where}: [base] dt_s", "a positive number (s)")
    if "chunk_size" in base:
        if not (isinstance(base["chunk_size"], int) and base["chunk_size"] >= 1):
            raise _err(where, f"[base] chunk_size = {base['chunk_size']!r}; expected int >= 1")
        kw["chunk_size"] = base["chunk_size"]
    grid = {}
    for k, v in data.get("grid", {}).items():
        if not isinstance(v, list) or not v:
            raise _err(where, f"[grid] {k!r} = {v!r}; expected a non-empty list of values")
        _check_param(k, f"{where} [grid]", tuple(v))
        grid[k] = tuple(tuple(x) if isinstance(x, list) else x for x in v)
    kw["grid"] = grid
    rnd = dict(data.get("random", {}))
    kw["samples"] = _integer(rnd.pop("n", 0), f"{where}: [random] n")
    kw["seed"] = _integer(rnd.pop("seed", 0), f"{where}: [random] seed")
    # ("uniform"|"log", low, high) or ("choice", values)
    random: dict[str, tuple[Any, ...]] = {}
    for k, v in rnd.items():
        num = (int, float)
        if isinstance(v, list) and len(v) == 2 and all(isinstance(x, num) for x in v):
            random[k] = ("uniform", float(v[0]), float(v[1]))
        elif isinstance(v, dict) and isinstance(v.get("choices"), list) and v["choices"]:
            random[k] = ("choice", tuple(v["choices"]))
        elif isinstance(v, dict) and {"low", "high"} <= set(v) and \
                all(isinstance(v[x], num) for x in ("low", "high")):
            kind = "log" if v.get("log") else "uniform"
            random[k] = (kind, float(v["low"]), float(v["high"]))
        else:
            raise _err(where, f"[random] {k!r} = {v!r}; expected [low, high], "
                              "{choices = [...]} or {low, high, log = true}")
        spec = random[k]
        if spec[0] != "choice" and not (math.isfinite(spec[1]) and math.isfinite(spec[2])
                                        and spec[1] < spec[2]
                                        and (spec[0] == "uniform" or spec[1] > 0)):
            raise _err(where, f"[random] {k!r} = {v!r}; expected finite low < high"
                              + (" (both > 0 for log)" if spec[0] == "log" else ""))
        _check_param(k, f"{where} [random]", spec[1] if spec[0] == "choice" else spec[1:3])
    if random and kw["samples"] < 1:
        raise _err(where, "[random] n: expected the number of samples (>= 1)")
    kw["random"] = random
    motors = data.get("motors", {})
    if not isinstance(motors, dict) or not all(isinstance(v, dict) for v in motors.values()):
        raise _err(where, "[motors.NAME]: expected tables of motor keys")
    kw["motors"] = motors
    sc = data.get("scenarios", {"step": True})
    _unknown(sc, _SCENARIO_KEYS, f"{where} [scenarios]")
    step = sc.get("step", False)
    if step is True:
        from ..control.reference import StepScenario

        d = StepScenario()
        kw["step"] = (d.step_times_s, d.amplitude_rad, d.duration_s)
    elif isinstance(step, dict):
        _unknown(step, _STEP_KEYS, f"{where} [scenarios.step]")
        from ..control.reference import StepScenario

        d = StepScenario()
        kw["step"] = (tuple(step.get("step_times_s", d.step_times_s)),
                      tuple(step.get("amplitude_rad", d.amplitude_rad)),
                      float(step.get("duration_s", d.duration_s)))
    elif step is not False:
        raise _err(where, f"[scenarios] step = {step!r}; expected true, false or a table")
    man = sc.get("maneuvers", [])
    if not isinstance(man, list) or not all(isinstance(m, str) for m in man):
        raise _err(where, f"[scenarios] maneuvers = {man!r}; expected a list of names")
    kw["maneuvers"] = tuple(man)
    if "maneuver_duration_s" in sc:
        kw["maneuver_duration_s"] = float(sc["maneuver_duration_s"])
    if "aircraft" in sc:
        kw["aircraft"] = str(sc["aircraft"])
    if kw.get("step") is None and not man:
        raise _err(where, "[scenarios]: no runs (expected step = true and/or maneuvers)")
    goals = data.get("goals", {})
    _unknown(goals, _GOAL_KEYS, f"{where} [goals]")
    kw["goals"] = {"min_torque_margin": 0.0, **goals}
    opt = data.get("optimize", {})
    _unknown(opt, _OPT_KEYS, f"{where} [optimize]")
    for k, name, conv in (("objective", "objective", str), ("maxiter", "maxiter", int),
                          ("popsize", "popsize", int), ("seed", "opt_seed", int),
                          ("tol", "tol", float), ("penalty", "penalty", float)):
        if k in opt:
            kw[name] = conv(opt[k])
    bounds = {}
    for k, v in opt.get("bounds", {}).items():
        if not (isinstance(v, list) and len(v) == 2
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                and v[0] < v[1]):
            raise _err(where, f"[optimize.bounds] {k!r} = {v!r}; expected [low, high]")
        _check_param(k, f"{where} [optimize.bounds]", tuple(v))
        bounds[k] = (float(v[0]), float(v[1]))
    kw["bounds"] = bounds
    return SweepConfig(**kw)


# ----------------------------------------------------------------------------------------------
# Designs.

def design_table(config: SweepConfig) -> list[dict]:
    """The designs to run: the grid's Cartesian product, times the random sample (drawn with
    the config's seed, so every executor sees the same designs). Each row: ``design`` (index)
    and one value per parameter."""
    rows: list[dict] = []
    grid_rows = [dict(zip(config.grid, combo, strict=True))
                 for combo in itertools.product(*config.grid.values())] or [{}]
    rnd_rows: list[dict] = [{}]
    if config.random:
        rng = np.random.default_rng(config.seed)
        rnd_rows = []
        for _ in range(config.samples):
            row = {}
            for k, spec in config.random.items():
                if spec[0] == "choice":
                    row[k] = spec[1][int(rng.integers(len(spec[1])))]
                elif spec[0] == "log":
                    row[k] = float(math.exp(rng.uniform(math.log(spec[1]), math.log(spec[2]))))
                else:
                    row[k] = float(rng.uniform(spec[1], spec[2]))
            rnd_rows.append(row)
    for g in grid_rows:
        for r in rnd_rows:
            rows.append({"design": len(rows), **g, **r})
    return rows


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise InputError(f"value {v!r} cannot be written to TOML")


def _toml(data: dict, prefix: str = "") -> str:
    # None: a key the machine does not use (e.g. a DC motor's servo-only actuator keys).
    lines = [f"{k} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, dict) and v is not None]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{prefix}{k}]")
            lines.append(_toml(v, f"{prefix}{k}."))
    return "\n".join(lines)


_MACHINES: dict = {}
_BASES: dict = {}


def _base_machine(config: SweepConfig) -> Machine:
    from ..model.machine import list_presets, load_machine

    spec = config.machine
    if spec not in list_presets() and not Path(spec).is_absolute():
        spec = str(Path(config.base_dir) / spec)
    if spec not in _BASES:
        _BASES[spec] = load_machine(spec)
    return _BASES[spec]


def machine_variant(base: Machine, overrides: dict, motors: dict, *, name: str = "") -> Machine:
    """``base`` with ``overrides`` ({'outer.gear_ratio': 50, 'motor': 'NAME', ...}, keys of the
    machine file; ``motor`` / ``<axis>.motor`` name a table of ``motors``), validated by
    :func:`spheresim.model.machine.load_machine`."""
    from ..model.machine import load_machine

    key = (base, tuple(sorted((k, str(v)) for k, v in overrides.items())), name)
    if key in _MACHINES:
        return _MACHINES[key]
    data = dataclasses.asdict(base)
    for k in ("name", "description"):
        data.pop(k)
    for path, value in overrides.items():
        parts = path.split(".")
        if parts[-1] == "motor" and len(parts) <= 2:
            if value not in motors:
                raise InputError(f"machine.{path} = {value!r}: no [motors.{value}] table; "
                                 f"expected one of {', '.join(sorted(motors)) or '(none)'}")
            for axis in ([parts[0]] if len(parts) == 2 else AXES):
                if axis not in AXES:
                    raise InputError(f"machine.{path}: {axis!r} is not an axis")
                data[axis]["motor"].update(motors[value])
            continue
        if parts[0] == "motor" and len(parts) == 2:
            for axis in AXES:
                data[axis]["motor"][parts[1]] = value
            continue
        table = data
        for p in parts[:-1]:
            if not isinstance(table.get(p), dict):
                raise InputError(f"machine.{path}: {p!r} is not a table of the machine file")
            table = table[p]
        table[parts[-1]] = list(value) if isinstance(value, tuple) else value
    data["name"] = name or base.name
    from ..errors import MachineError

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "variant.toml"
        path.write_text(_toml(data), "utf-8")
        try:
            m = load_machine(path)
        except MachineError as exc:  # named by the design's parameters, not the scratch file
            given = ", ".join(f"machine.{k} = {v!r}" for k, v in overrides.items())
            raise InputError(f"the design {given}: "
                             f"{str(exc).replace(str(path) + ': ', '')}") from None
    _MACHINES[key] = m
    return m


def _cueing_params(overrides: dict):
    from ..cueing import load_cueing_params

    if not overrides:
        return load_cueing_params(None)
    tables: dict = {}
    for path, value in overrides.items():
        section, key = path.split(".")
        tables.setdefault(section, {})[key] = value
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "cueing.toml"
        p.write_text(_toml(tables), "utf-8")
        return load_cueing_params(p)


def _split(row: dict) -> tuple[dict, dict, dict]:
    m, c, q = {}, {}, {}
    for k, v in row.items():
        head, _, rest = k.partition(".")
        if head == "machine":
            m[rest] = v
        elif head == "controller":
            c[rest] = v
        elif head == "cueing":
            q[rest] = v
    return m, c, q


_TRACES: dict = {}


def _trace(name: str, duration_s: float | None, aircraft: str | None):
    from ..sources import JSBSimSource, collect

    key = (name, duration_s, aircraft)
    if key not in _TRACES:
        # None is JSBSimSource's own default for both (the maneuver's duration and aircraft)
        _TRACES[key] = collect(JSBSimSource(name, duration_s=duration_s, aircraft=aircraft))
    return _TRACES[key]


def evaluate_chunk(config: SweepConfig, rows: Sequence[dict]) -> list[dict]:
    """Run every design of ``rows`` through the config's runs on the batch engine: one
    compiled call for all step runs, one for all maneuvers. Returns one result row per
    (design, run): the design's parameters, ``run``, and per axis ``peak_torque_Nm``,
    ``torque_limit_Nm``, ``torque_margin``, tracking errors (deg), overshoot and settling
    (step) or capability exceedance (maneuvers)."""
    from ..control.design import PoleSpec
    from ..control.reference import StepScenario
    from .batch import BatchScenario, ManeuverScenario, simulate_batch, simulate_maneuver_batch

    base = _base_machine(config)
    designs = []
    for row in rows:
        mo, co, qo = _split({k: v for k, v in row.items() if k != "design"})
        machine = machine_variant(base, mo, config.motors,
                                  name=f"{base.name} design {row['design']}") if mo else base
        co = dict(co)
        name = co.pop("name", config.controller)
        spec = {k: co.pop(k) for k in _SPEC_KEYS if k in co}
        if spec:
            co["spec"] = PoleSpec(**spec)
        for k in ("q_diag", "lqi_q_diag"):
            if k in co:
                co[k] = tuple(co[k])
        mode = qo.pop("mode", config.cueing)
        designs.append((row, machine, name, co, mode, qo))
    out: list[dict] = []
    if config.step is not None:
        sc = StepScenario(*config.step)
        scen = [BatchScenario(m, name, gains={"digital": True, **co}, scenario=sc,
                              label=str(row["design"]))
                for row, m, name, co, _mode, _qo in designs]
        res = simulate_batch(scen, dt_s=config.dt_s, record=False)
        for i, (row, _m, name, *_rest) in enumerate(designs):
            r = {**row, "run": "step", "controller": name}
            for j, a in enumerate(AXES):
                r[f"peak_torque_Nm_{a}"] = float(res.peak_shaft_torque_Nm[i, j])
                r[f"torque_limit_Nm_{a}"] = float(res.torque_limit_Nm[i, j])
                r[f"torque_margin_{a}"] = float(res.torque_margin[i, j])
                r[f"max_tracking_error_deg_{a}"] = math.degrees(res.max_tracking_error_rad[i, j])
                r[f"rms_tracking_error_deg_{a}"] = math.degrees(res.rms_tracking_error_rad[i, j])
                r[f"overshoot_pct_{a}"] = float(res.overshoot_pct[i, j])
                r[f"settling_time_s_{a}"] = float(res.settling_time_s[i, j])
            r["finite"] = bool(res.finite[i])
            out.append(r)
    if config.maneuvers:
        runs = []
        for _row, m, name, co, mode, qo in designs:
            params = _cueing_params(qo)
            for man in config.maneuvers:
                tr = _trace(man, config.maneuver_duration_s, config.aircraft)
                runs.append(ManeuverScenario(tr, m, name, gains=co, cueing=mode,
                                             cueing_params=params, label=man))
        flown = simulate_maneuver_batch(runs, control_rate_hz=1.0 / config.dt_s)
        n_done = 0
        for row, _m, name, *_rest in designs:
            for man in config.maneuvers:
                s = flown[n_done].summary()
                n_done += 1
                r = {**row, "run": man, "controller": name}
                for a in AXES:
                    r[f"peak_torque_Nm_{a}"] = s[a]["peak_torque_Nm"]
                    r[f"torque_limit_Nm_{a}"] = s[a]["torque_limit_Nm"]
                    r[f"torque_margin_{a}"] = 1.0 - s[a]["peak_torque_Nm"] / s[a]["torque_limit_Nm"]
                    r[f"max_tracking_error_deg_{a}"] = s[a]["max_tracking_error_deg"]
                    r[f"rms_tracking_error_deg_{a}"] = s[a]["rms_tracking_error_deg"]
                r["capability_exceeded"] = s["capability_exceeded"] is not None
                r["roll_pitch_error_rms_deg"] = s["roll_pitch_error_rms_deg"]
                r["angular_velocity_error_rms_deg_s"] = s["angular_velocity_error_rms_deg_s"]
                r["specific_force_direction_error_rms_deg"] = \
                    s["specific_force_direction_error_rms_deg"]
                r["finite"] = bool(np.all(np.isfinite(flown[n_done - 1].x)))
                out.append(r)
    for r in out:
        _judge(r, config.goals)
    return out


def _worst(r: dict, name: str, fn=max) -> float:
    vals = [r.get(f"{name}_{a}") for a in AXES]
    vals = [v for v in vals if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return fn(vals) if vals else math.nan


def _judge(r: dict, goals: dict) -> None:
    """Aggregate a run row over the axes and check it against the goals (in place)."""
    r["min_torque_margin"] = _worst(r, "torque_margin", min)
    r["max_tracking_error_deg"] = _worst(r, "max_tracking_error_deg")
    r["max_rms_tracking_error_deg"] = _worst(r, "rms_tracking_error_deg")
    step = r["run"] == "step"
    if step:
        r["max_overshoot_pct"] = _worst(r, "overshoot_pct")
        r["max_settling_time_s"] = _worst(r, "settling_time_s")
    failed = []
    if not r["finite"]:
        failed.append("finite")
    if not r["min_torque_margin"] >= goals.get("min_torque_margin", 0.0):
        failed.append("min_torque_margin")
    checks = (("max_overshoot_pct", step), ("max_settling_time_s", step),
              ("max_tracking_error_deg", not step), ("max_rms_tracking_error_deg", not step))
    for key, applies in checks:
        if applies and key in goals and not r[key] <= goals[key]:
            failed.append(key)
    if not step and goals.get("no_capability_exceeded") and r["capability_exceeded"]:
        failed.append("no_capability_exceeded")
    r["failed_goals"] = ";".join(failed)
    r["meets_goals"] = not failed


def _designs_summary(runs: list[dict], params: list[str]) -> list[dict]:
    """One row per design: its parameters and the worst of its runs."""
    by: dict[int, list[dict]] = {}
    for r in runs:
        by.setdefault(r["design"], []).append(r)
    out = []
    for d in sorted(by):
        rs = by[d]
        row = {"design": d, **{p: rs[0].get(p) for p in params}, "controller": rs[0]["controller"]}
        for key, fn in (("min_torque_margin", min), ("max_tracking_error_deg", max),
                        ("max_rms_tracking_error_deg", max), ("max_overshoot_pct", max),
                        ("max_settling_time_s", max)):
            vals = [r[key] for r in rs if key in r and not math.isnan(r[key])]
            row[key] = fn(vals) if vals else math.nan
        row["meets_goals"] = all(r["meets_goals"] for r in rs)
        row["failed_goals"] = ";".join(sorted({g for r in rs for g in
                                               r["failed_goals"].split(";") if g}))
        row["unmet_goals"] = sum(1 for r in rs for g in r["failed_goals"].split(";") if g)
        out.append(row)
    return out


# ----------------------------------------------------------------------------------------------
# Executors.

class LocalExecutor:
    """Run the tasks in this process, in order (the batch engine uses all cores itself).

    Also a map-like callable ``executor(func, iterable)`` for scipy's ``workers``."""

    name = "local"

    def map(self, fn: Callable, items: Sequence, *, on_done: Callable | None = None) -> list:
        """``[fn(item) for item in items]``, calling ``on_done()`` after each."""
        out = []
        for item in items:
            out.append(fn(item))
            if on_done:
                on_done()
        return out

    def __call__(self, func: Callable, iterable: Iterable) -> list:
        return self.map(func, list(iterable))

    def close(self) -> None:
        """Nothing to release."""


class DaskExecutor:
    """Run the tasks on a Dask cluster through a ``dask.distributed.Client`` (an address such
    as ``tcp://host:8786``, or an existing client); results come back in task order."""

    name = "dask"

    def __init__(self, scheduler: str | Any) -> None:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler needs dask.distributed (pip install "
                             "'dask[distributed]', the 'sweep' extra)") from None
        if isinstance(scheduler, str):
            try:
                self.client = Client(scheduler, timeout="10s")
            except OSError as exc:
                raise InputError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from None
            self._own = True
        else:
            self.client, self._own = scheduler, False

    def map(self, fn: Callable, items: Sequence, *, on_done: Callable | None = None) -> list:
        """Submit ``fn(item)`` for every item; gather in order."""
        from dask.distributed import as_completed

        futures = self.client.map(fn, list(items), pure=False)
        for _ in as_completed(futures):
            if on_done:
                on_done()
        return self.client.gather(futures)

    def __call__(self, func: Callable, iterable: Iterable) -> list:
        return self.map(func, list(iterable))

    def close(self) -> None:
        """Close the client if this executor opened it."""
        if self._own:
            self.client.close()


@dataclass(frozen=True)
class _ChunkTask:
    """``evaluate_chunk(config, rows)`` as a picklable one-argument callable."""

    config: SweepConfig

    def __call__(self, rows: list[dict]) -> list[dict]:
        return evaluate_chunk(self.config, rows)


# ----------------------------------------------------------------------------------------------
# Sweeps.

@dataclass
class SweepResult:
    """``runs``: one row per (design, run); ``designs``: one row per design (worst over its
    runs, ``meets_goals``); ``params`` the varied parameters; ``wall_s``."""

    config: SweepConfig
    params: list[str]
    runs: list[dict]
    designs: list[dict]
    wall_s: float
    executor: str


def check_machines(config: SweepConfig, rows: Sequence[dict], *,
                   on_done: Callable | None = None) -> None:
    """Build the machine of every design in ``rows`` (as :func:`evaluate_chunk` names it, so
    that a local sweep reuses it; ~15 ms each), calling ``on_done()`` after each: a value the
    machine file refuses is an InputError before the first run, not minutes into the sweep
    (or on a Dask worker)."""
    base = _base_machine(config)
    for row in rows:
        mo, _, _ = _split({k: v for k, v in row.items() if k != "design"})
        if mo:
            machine_variant(base, mo, config.motors, name=f"{base.name} design {row['design']}")
        if on_done:
            on_done()


def run_sweep(config: SweepConfig, *, executor=None, progress: bool = False) -> SweepResult:
    """Run every design of :func:`design_table` in chunks of ``config.chunk_size`` through
    ``executor`` (default :class:`LocalExecutor`), with a rich progress bar if asked."""
    from rich.progress import Progress

    executor = executor or LocalExecutor()
    rows = design_table(config)
    chunks = [rows[i:i + config.chunk_size] for i in range(0, len(rows), config.chunk_size)]
    t0 = time.perf_counter()
    with Progress(disable=not progress, transient=True) as bar:
        check = bar.add_task(f"sweep: the machines of {len(rows)} designs", total=len(rows))
        check_machines(config, rows, on_done=lambda: bar.advance(check))
        task = bar.add_task(f"sweep: {len(rows)} designs ({executor.name})", total=len(chunks))
        parts = executor.map(_ChunkTask(config), chunks,
                             on_done=lambda: bar.advance(task))
    runs = [r for part in parts for r in part]
    return SweepResult(config, config.params, runs, _designs_summary(runs, config.params),
                       time.perf_counter() - t0, executor.name)


def _columns(rows: list[dict]) -> dict[str, list]:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    return {k: [_plain(r.get(k)) for r in rows] for k in keys}


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return " ".join(str(x) for x in v)
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_outputs(result: SweepResult, out_dir: str | Path) -> dict[str, str]:
    """Write ``runs.csv``, ``designs.csv`` (and ``.parquet`` with pyarrow) and the plots;
    returns the file names written."""
    import csv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    for name, rows in (("runs", result.runs), ("designs", result.designs)):
        cols = _columns(rows)
        with open(out / f"{name}.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            w.writerows(zip(*cols.values(), strict=True))
        files[name] = f"{name}.csv"
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            continue
        pq.write_table(pa.table(cols), out / f"{name}.parquet")
        files[f"{name}_parquet"] = f"{name}.parquet"
    files.update(_plots(result, out))
    return files


def _plots(result: SweepResult, out: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = result.designs
    ok = np.array([r["meets_goals"] for r in d])
    margin = np.array([r["min_torque_margin"] for r in d], dtype=float)
    track = np.array([r["max_rms_tracking_error_deg"] for r in d], dtype=float)
    settle = np.array([r["max_settling_time_s"] for r in d], dtype=float)
    files = {}
    numeric = [p for p in result.params
               if all(isinstance(r.get(p), (int, float)) and not isinstance(r.get(p), bool)
                      for r in d)]
    other = [p for p in result.params if p not in numeric]
    n = max(1, len(numeric) + len(other))
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 7), squeeze=False)
    for i, p in enumerate(numeric + other):
        xs = np.array([r[p] if p in numeric else str(r[p]) for r in d], dtype=object)
        if p in other:
            labels = sorted(set(xs))
            xs = np.array([labels.index(x) for x in xs], dtype=float)
            for ax in axes[:, i]:
                ax.set_xticks(range(len(labels)), labels, rotation=20)
        else:
            xs = xs.astype(float)
        for ax, y, lab in ((axes[0, i], margin, "torque margin (1 - peak / limit)"),
                           (axes[1, i], track if np.isfinite(track).any() else settle,
                            "worst rms tracking error (deg)" if np.isfinite(track).any()
                            else "worst settling time (s)")):
            ax.scatter(xs[ok], y[ok], c="tab:green", label="meets goals", s=18)
            ax.scatter(xs[~ok], y[~ok], c="tab:red", marker="x", label="fails", s=18)
            ax.set_xlabel(p)
            ax.set_ylabel(lab)
            ax.grid(alpha=0.3)
        axes[0, i].axhline(result.config.goals.get("min_torque_margin", 0.0), color="k", lw=0.8)
    if not result.params:
        axes[0, 0].bar(["design 0"], margin)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"sweep: {len(d)} designs, {int(ok.sum())} meet the goals")
    fig.tight_layout()
    fig.savefig(out / "sweep_parameters.png", dpi=110)
    plt.close(fig)
    files["plot_parameters"] = "sweep_parameters.png"
    fig, ax = plt.subplots(figsize=(6, 4.5))
    y = track if np.isfinite(track).any() else settle
    ax.scatter(margin[ok], y[ok], c="tab:green", label="meets goals", s=18)
    ax.scatter(margin[~ok], y[~ok], c="tab:red", marker="x", label="fails", s=18)
    ax.axvline(result.config.goals.get("min_torque_margin", 0.0), color="k", lw=0.8)
    ax.set_xlabel("worst torque margin (1 - peak / limit)")
    ax.set_ylabel("worst rms tracking error (deg)" if np.isfinite(track).any()
                  else "worst settling time (s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "sweep_margins.png", dpi=110)
    plt.close(fig)
    files["plot_margins"] = "sweep_margins.png"
    return files


# ----------------------------------------------------------------------------------------------
# Optimiser.

@dataclass(frozen=True)
class SweepObjective:
    """The optimiser's cost of one candidate ``x`` (values of ``config.bounds`` in order): the
    design column ``config.objective`` (worst over the runs) plus ``config.penalty`` per unmet
    goal; NaN costs count as the penalty times ten. Picklable, for any executor."""

    config: SweepConfig

    def __call__(self, x: np.ndarray) -> float:
        row = {"design": 0, **{k: float(v) for k, v in zip(self.config.bounds, x, strict=True)}}
        runs = evaluate_chunk(self.config, [row])
        d = _designs_summary(runs, list(self.config.bounds))[0]
        value = d.get(self.config.objective)
        if value is None:
            raise InputError(f"[optimize] objective {self.config.objective!r} is not a design "
                             "column; expected one of " + ", ".join(sorted(d)))
        value = float(value)
        if not math.isfinite(value):
            value = 10.0 * self.config.penalty
        return value + self.config.penalty * d["unmet_goals"]


@dataclass
class OptimizeResult:
    """Best parameters found, their cost and design row, and scipy's result."""

    x: dict[str, float]
    cost: float
    design: dict
    nfev: int
    wall_s: float
    scipy_result: Any = None


def optimize(config: SweepConfig, *, executor=None) -> OptimizeResult:
    """scipy ``differential_evolution`` over ``config.bounds`` minimising
    :class:`SweepObjective`, its population evaluated through ``executor`` (``workers``)."""
    from scipy.optimize import differential_evolution

    if not config.bounds:
        raise InputError("[optimize.bounds]: expected at least one parameter to optimise")
    executor = executor or LocalExecutor()
    # The bounds' two corners: a machine value the machine file refuses at either end is said
    # before the first generation.
    check_machines(config, [{"design": 0, **{k: b[i] for k, b in config.bounds.items()}}
                            for i in (0, 1)])
    obj = SweepObjective(config)
    t0 = time.perf_counter()
    res = differential_evolution(obj, list(config.bounds.values()), maxiter=config.maxiter,
                                 popsize=config.popsize, seed=config.opt_seed, tol=config.tol,
                                 polish=False, updating="deferred", workers=executor)
    x = {k: float(v) for k, v in zip(config.bounds, res.x, strict=True)}
    runs = evaluate_chunk(config, [{"design": 0, **x}])
    return OptimizeResult(x=x, cost=float(res.fun),
                          design=_designs_summary(runs, list(config.bounds))[0],
                          nfev=int(res.nfev), wall_s=time.perf_counter() - t0,
                          scipy_result=res)


# ----------------------------------------------------------------------------------------------
# Command line. Both subcommands' parsers live here, in a module that imports nothing heavy
# (no numba, no python-control), so that building the CLI's parser stays fast.

def add_sweep_parser(subparsers) -> None:
    """Add ``spheresim sweep CONFIG [--out DIR] [--scheduler ADDRESS] [--optimize] [--json]``
    to an argparse subparsers object."""
    s = subparsers.add_parser("sweep", help="design sweep (grid/random) or optimiser on the "
                                            "batch engine: tables and plots")
    s.add_argument("config", help="sweep config (TOML), e.g. benchmarks/sweep_gear_ratio.toml")
    s.add_argument("--out", default="sweep-out", help="output directory (default sweep-out)")
    s.add_argument("--force", action="store_true",
                   help="write into an existing, non-empty --out directory")
    s.add_argument("--scheduler", help="Dask scheduler address (default: run locally)")
    s.add_argument("--optimize", action="store_true",
                   help="run the [optimize] differential evolution instead of the sweep")
    s.add_argument("--json", action="store_true", help="print a JSON summary")
    s.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args) -> int:
    import json

    from ..outputs import prepare_dir

    config = load_sweep_config(args.config)
    prepare_dir(args.out, flag="--out", force=args.force)  # before the sweep's minutes of work
    executor = DaskExecutor(args.scheduler) if args.scheduler else LocalExecutor()
    try:
        if args.optimize:
            res = optimize(config, executor=executor)
            summary = {"x": res.x, "cost": res.cost, "nfev": res.nfev, "wall_s": res.wall_s,
                       "design": {k: _plain(v) for k, v in res.design.items()}}
            (Path(args.out) / "optimize.json").write_text(json.dumps(summary, indent=2))
            print(json.dumps(summary, indent=None if args.json else 2))
            return 0
        result = run_sweep(config, executor=executor, progress=not args.json)
    except SpheresimError:
        raise
    finally:
        executor.close()
    files = write_outputs(result, args.out)
    ok = [d for d in result.designs if d["meets_goals"]]
    summary = {"designs": len(result.designs), "runs": len(result.runs),
               "meet_goals": len(ok), "wall_s": result.wall_s, "executor": result.executor,
               "out": str(args.out), "files": files,
               "parquet": "written" if "designs_parquet" in files else _NO_PARQUET}
    if args.json:
        print(json.dumps(summary))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sweep {args.config}: {len(ok)} of {len(result.designs)} designs meet "
                        f"the goals ({result.wall_s:.1f} s, {result.executor})")
    # Headers are never cut ("machi…"): each column is at least as wide as its header, and the
    # console is made as wide as the table needs (a narrow terminal wraps lines, it does not
    # truncate them); the full table is designs.csv.
    for col in ("design", *result.params, "torque margin", "rms err (deg)", "settling (s)",
                "goals"):
        table.add_column(col, no_wrap=True, min_width=len(col))
    best = sorted(result.designs, key=lambda d: (not d["meets_goals"], -d["min_torque_margin"]))
    for d in best[:20]:
        table.add_row(str(d["design"]), *[str(_plain(d[p])) for p in result.params],
                      f"{d['min_torque_margin']:.3f}", f"{d['max_rms_tracking_error_deg']:.3f}",
                      f"{d['max_settling_time_s']:.3f}",
                      "met" if d["meets_goals"] else d["failed_goals"])
    console = Console()
    width = Console(width=10_000).measure(table).maximum
    Console(width=max(console.width, width), soft_wrap=True).print(table)
    print(f"wrote {args.out}/ ({', '.join(files.values())})")
    if "designs_parquet" not in files:
        print(f"note: {_NO_PARQUET}")
    return 0


_NO_PARQUET = ("no .parquet written: pyarrow is not installed (pip install 'spheresim[sweep]' "
               "or pip install pyarrow); the .csv files hold the same tables")
