"""Machine description: load, validate and merge TOML files and the shipped presets.

A machine is three nested rings (outer, middle, inner), each on a revolute joint driven by a DC
motor through a gear, and a payload (cockpit and pilot) fixed in the inner ring. Every number
about the machine lives here and in ``presets/*.toml``; nothing numeric about the machine is
hard-coded elsewhere.

A file may name a ``preset`` to start from and override any key; a file that names no preset
starts from ``as-built``. Every value is a number in the SI unit of its key (see
:data:`SCHEMA`), or a string with an explicit unit, ``"0.91 mH"``, converted to SI.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MachineError

__all__ = [
    "AXES",
    "Actuator",
    "Machine",
    "Motor",
    "Payload",
    "Pilot",
    "Sphere",
    "Structure",
    "list_presets",
    "load_machine",
]

#: Joint order everywhere in code and data: base to tip.
AXES: tuple[str, str, str] = ("outer", "middle", "inner")

# Units a string value may carry, per physical dimension, as factors to SI. A deliberate small
# table instead of a units library: the machine file has a dozen dimensions, and a user mistake
# must produce a message that names the accepted units.
_UNITS: dict[str, dict[str, float]] = {
    "mass": {"kg": 1.0, "g": 1e-3, "t": 1e3},
    "length": {"m": 1.0, "mm": 1e-3, "cm": 1e-2},
    "inertia": {"kg m^2": 1.0, "kg*m^2": 1.0, "kg.m^2": 1.0, "kg m2": 1.0, "g cm^2": 1e-7},
    "damping": {"N m s/rad": 1.0, "N*m*s/rad": 1.0, "Nms/rad": 1.0},
    "resistance": {"ohm": 1.0, "Ohm": 1.0, "mohm": 1e-3, "mOhm": 1e-3},
    "inductance": {"H": 1.0, "mH": 1e-3, "uH": 1e-6},
    "torque_constant": {"N m/A": 1.0, "N*m/A": 1.0, "Nm/A": 1.0},
    "back_emf_constant": {"V s/rad": 1.0, "V/(rad/s)": 1.0, "Vs/rad": 1.0},
    "torque": {"N m": 1.0, "N*m": 1.0, "Nm": 1.0},
    "voltage": {"V": 1.0, "kV": 1e3},
    "current": {"A": 1.0, "mA": 1e-3},
    "acceleration": {"m/s^2": 1.0, "m/s2": 1.0},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "angular_velocity": {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0},
    "ratio": {"": 1.0},
    "angular_rate": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "angular_acceleration": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180.0},
    "angular_jerk": {"rad/s^3": 1.0, "deg/s^3": math.pi / 180.0},
}

# (dimension, shape, constraint) per key; shape None = scalar, n = list of n numbers.
_SPHERE_KEYS = {
    "mass": ("mass", None, "positive"),
    "diameter": ("length", None, "positive"),
    "inertia": ("inertia", 3, "positive"),
    "damping": ("damping", None, "nonnegative"),
    "gear_ratio": ("ratio", None, "positive"),
}
_MOTOR_KEYS = {
    "resistance": ("resistance", None, "positive"),
    "inductance": ("inductance", None, "positive"),
    "torque_constant": ("torque_constant", None, "positive"),
    "back_emf_constant": ("back_emf_constant", None, "positive"),
    "rotor_inertia": ("inertia", None, "nonnegative"),
    "peak_torque": ("torque", None, "positive"),
    "voltage_limit": ("voltage", None, "positive"),
    "current_limit": ("current", None, "positive"),
}
#: Actuator types (``[<axis>.actuator] type``; :mod:`spheresim.model.actuators`) and the keys
#: each takes besides ``type``. The motor constants stay in the motor table.
_ACTUATOR_KEYS: dict[str, dict[str, tuple]] = {
    "dc-motor": {},
    "bldc-servo": {
        "current_time_constant": ("time", None, "positive"),
        "speed_limit": ("angular_velocity", None, "positive"),
    },
}
_PAYLOAD_KEYS = {
    "mass": ("mass", None, "nonnegative"),
    "inertia": ("inertia", 3, "nonnegative"),
    "offset": ("length", 3, "any"),
}
# The pilot's envelope, per axis (outer, middle, inner): see the presets and docs/safety.md.
_PILOT_KEYS = {
    "rate_rad_s": ("angular_rate", 3, "positive"),
    "accel_rad_s2": ("angular_acceleration", 3, "positive"),
    "jerk_rad_s3": ("angular_jerk", 3, "positive"),
    # The pilot's head (vestibular organs) from the rings' centre, inner frame: the felt force.
    "head_offset": ("length", 3, "any"),
}
_TOP_KEYS = {"preset", "name", "description", "gravity", "motor", "actuator", "payload",
             "pilot", *AXES}

# Plausible ranges (SI, inclusive) of every value, by key without its table prefix; a value
# outside is a typo or a unit mistake (1e12 V, Kt 1e-12), and would become a hard limit of the
# supervisor. Wide on purpose: from a bench-top gimbal to a human centrifuge's drive.
_RANGES: dict[str, tuple[float, float, str]] = {
    "gravity": (0.0, 30.0, "m/s^2"),
    "mass": (0.0, 5000.0, "kg"),
    "diameter": (0.05, 20.0, "m"),
    "inertia": (0.0, 1e5, "kg m^2"),
    "damping": (0.0, 1e4, "N m s/rad"),
    "gear_ratio": (0.01, 1000.0, "-"),
    "resistance": (1e-4, 1e3, "ohm"),
    "inductance": (1e-7, 10.0, "H"),
    "torque_constant": (1e-3, 100.0, "N m/A"),
    "back_emf_constant": (1e-3, 100.0, "V s/rad"),
    "rotor_inertia": (0.0, 100.0, "kg m^2"),
    "peak_torque": (1e-3, 1e4, "N m"),
    "voltage_limit": (0.1, 1e4, "V"),
    "current_limit": (1e-3, 1e4, "A"),
    "payload.mass": (0.0, 2000.0, "kg"),
    "payload.inertia": (0.0, 1e4, "kg m^2"),
    "offset": (-5.0, 5.0, "m"),
    # A person: beyond these no literature value applies (docs/safety.md).
    "rate_rad_s": (1e-3, 2.0 * math.pi, "rad/s"),
    "accel_rad_s2": (1e-3, 50.0, "rad/s^2"),
    "jerk_rad_s3": (1e-3, 1000.0, "rad/s^3"),
    "head_offset": (-3.0, 3.0, "m"),
}
#: Largest mismatch of Kt (N m/A) and Ke (V s/rad), equal in SI for an ideal motor.
_KT_KE_RATIO = (0.5, 2.0)

#: Key -> (unit, meaning), for documentation and error messages.
SCHEMA: dict[str, tuple[str, str]] = {
    "gravity": ("m/s^2", "gravitational acceleration (base y axis points down)"),
    "<sphere>.mass": ("kg", "mass of the ring structure"),
    "<sphere>.diameter": ("m", "outer diameter of the ring"),
    "<sphere>.inertia": ("kg m^2", "principal moments [Ixx, Iyy, Izz] about the ring's own axes"),
    "<sphere>.damping": ("N m s/rad", "viscous damping of the ring's joint"),
    "<sphere>.gear_ratio": ("-", "motor turns per ring turn"),
    "motor.resistance": ("ohm", "armature resistance"),
    "motor.inductance": ("H", "armature inductance"),
    "motor.torque_constant": ("N m/A", "Kt"),
    "motor.back_emf_constant": ("V s/rad", "Ke"),
    "motor.rotor_inertia": ("kg m^2", "rotor inertia on the motor shaft"),
    "motor.peak_torque": ("N m", "peak torque on the motor shaft"),
    "motor.voltage_limit": ("V", "largest |voltage| the drive applies"),
    "motor.current_limit": ("A", "largest |current| the drive allows"),
    "actuator.type": ("-", ("'dc-motor' (default: voltage-commanded DC motor) or "
                            "'bldc-servo' (current-commanded FOC servo drive)")),
    "actuator.current_time_constant": ("s", "bldc-servo: time constant of the current loop"),
    "actuator.speed_limit": ("rad/s", "bldc-servo: largest |motor shaft speed| of the drive"),
    "payload.mass": ("kg", "cockpit, equipment and pilot"),
    "payload.inertia": ("kg m^2", "principal moments about the payload's own centre, inner frame"),
    "payload.offset": ("m", "payload centre of mass from the rings' centre, inner frame"),
    "pilot.rate_rad_s": ("rad/s", "largest |ring rate| the pilot may be put through, per axis"),
    "pilot.accel_rad_s2": ("rad/s^2", "largest |ring acceleration| for the pilot, per axis"),
    "pilot.jerk_rad_s3": ("rad/s^3", "largest |ring jerk| for the pilot, per axis"),
    "pilot.head_offset": ("m", "pilot's head (vestibular organs) from the rings' centre, inner "
                          "frame (y down: a head above the centre has y < 0)"),
}


@dataclass(frozen=True)
class Motor:
    """A DC motor (SI units: ohm, H, N·m/A, V·s/rad, kg·m², N·m, V, A)."""

    resistance: float
    inductance: float
    torque_constant: float
    back_emf_constant: float
    rotor_inertia: float
    peak_torque: float
    voltage_limit: float
    current_limit: float


@dataclass(frozen=True)
class Actuator:
    """The drive of one axis: ``type`` 'dc-motor' (voltage-commanded, the motor's winding
    dynamics) or 'bldc-servo' (current-commanded, with ``current_time_constant`` (s), the lag of
    its current loop, and ``speed_limit`` (rad/s at the motor shaft)); None where a type takes
    no such key. See :mod:`spheresim.model.actuators`."""

    type: str = "dc-motor"
    current_time_constant: float | None = None
    speed_limit: float | None = None


@dataclass(frozen=True)
class Sphere:
    """One ring: mass (kg), diameter (m), principal inertia (kg·m², own axes), joint damping
    (N·m·s/rad), and the motor driving it through ``gear_ratio`` (motor turns per ring turn)."""

    mass: float
    diameter: float
    inertia: tuple[float, float, float]
    damping: float
    gear_ratio: float
    motor: Motor
    structure: Structure | None = None  # optional [<sphere>.structure] table (see Structure)
    actuator: Actuator = Actuator()

    @property
    def inertia_tensor(self) -> np.ndarray:
        """Inertia tensor about the common centre in the ring's own frame (kg·m², 3x3)."""
        return np.diag(self.inertia).astype(float)


@dataclass(frozen=True)
class Payload:
    """The payload in the inner ring: mass (kg), principal inertia about its own centre
    (kg·m², inner frame) and the offset of its centre from the rings' centre (m, inner frame)."""

    mass: float
    inertia: tuple[float, float, float]
    offset: tuple[float, float, float]

    @property
    def inertia_about_centre(self) -> np.ndarray:
        """Payload inertia about the rings' centre, inner frame (parallel-axis theorem), kg·m²."""
        r = np.asarray(self.offset, dtype=float)
        return np.diag(self.inertia) + self.mass * (r @ r * np.eye(3) - np.outer(r, r))


@dataclass(frozen=True)
class Pilot:
    """What the person in the inner ring may be put through, per axis (outer, middle, inner):
    ring rate (rad/s), acceleration (rad/s²) and jerk (rad/s³). The supervisor enforces the
    smaller of these and the motors' limits (sources and reasons: docs/safety.md)."""

    rate_rad_s: tuple[float, float, float]
    accel_rad_s2: tuple[float, float, float]
    jerk_rad_s3: tuple[float, float, float]
    #: The pilot's head (vestibular organs) from the rings' centre, inner frame, m.
    head_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Machine:
    """A validated machine description. Build it with :func:`load_machine`."""

    name: str
    description: str
    gravity: float
    outer: Sphere
    middle: Sphere
    inner: Sphere
    payload: Payload
    pilot: Pilot

    @property
    def head_offset(self) -> tuple[float, float, float]:
        """The pilot's head from the rings' centre, inner frame (m): ``pilot.head_offset``."""
        return self.pilot.head_offset

    @property
    def spheres(self) -> tuple[Sphere, Sphere, Sphere]:
        """The rings in joint order (outer, middle, inner)."""
        return (self.outer, self.middle, self.inner)

    def sphere(self, axis: str) -> Sphere:
        """The ring of ``axis`` ('outer', 'middle' or 'inner')."""
        if axis not in AXES:
            raise MachineError(f"axis {axis!r} is unknown; expected one of {', '.join(AXES)}")
        return getattr(self, axis)

    def body_inertias(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inertia tensors (kg·m², 3x3) of the outer, middle and inner body about the common
        centre, each in its own frame; the inner body includes the payload."""
        return (
            self.outer.inertia_tensor,
            self.middle.inertia_tensor,
            self.inner.inertia_tensor + self.payload.inertia_about_centre,
        )

    def with_inertia_scale(self, factor: float) -> Machine:
        """A copy with every inertia (rings, payload, rotors) and the payload mass multiplied by
        ``factor``: a model with wrong inertias."""
        def scaled3(v: tuple[float, float, float]) -> tuple[float, float, float]:
            return (factor * v[0], factor * v[1], factor * v[2])

        def scaled(s: Sphere) -> Sphere:
            motor = replace(s.motor, rotor_inertia=factor * s.motor.rotor_inertia)
            return replace(s, inertia=scaled3(s.inertia), motor=motor)

        p = self.payload
        return replace(
            self,
            name=f"{self.name} (inertia x{factor:g})",
            outer=scaled(self.outer),
            middle=scaled(self.middle),
            inner=scaled(self.inner),
            payload=replace(p, mass=p.mass * factor, inertia=scaled3(p.inertia)),
        )

    # Per-axis arrays, joint order: convenient for the simulation code.
    @property
    def gear_ratios(self) -> np.ndarray:
        """Gear ratios (motor turns per ring turn), shape (3,)."""
        return np.array([s.gear_ratio for s in self.spheres])

    @property
    def damping(self) -> np.ndarray:
        """Joint viscous damping (N·m·s/rad), shape (3,)."""
        return np.array([s.damping for s in self.spheres])

    def motor_array(self, field: str) -> np.ndarray:
        """One motor parameter of the three axes, shape (3,), e.g. ``motor_array('resistance')``."""
        return np.array([getattr(s.motor, field) for s in self.spheres], dtype=float)

    @property
    def reflected_rotor_inertia(self) -> np.ndarray:
        """Rotor inertia seen at each ring's joint, n² J_rotor (kg·m²), shape (3,)."""
        return self.gear_ratios**2 * self.motor_array("rotor_inertia")

    @property
    def ring_torque_limit(self) -> np.ndarray:
        """Largest torque each motor can put on its ring through the gear (N·m), shape (3,):
        the smaller of the peak torque and Kt times the current limit, times the gear ratio."""
        kt = self.motor_array("torque_constant")
        shaft = np.minimum(self.motor_array("peak_torque"), kt * self.motor_array("current_limit"))
        return self.gear_ratios * shaft


# ----------------------------------------------------------------------------------------------
# Loading


def list_presets() -> list[str]:
    """Names of the machine presets shipped with the package."""
    folder = resources.files("spheresim.model") / "presets"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _preset_text(name: str) -> str:
    if name not in list_presets():
        raise MachineError(
            f"preset {name!r} is unknown; expected one of {', '.join(list_presets())}"
        )
    return (resources.files("spheresim.model") / "presets" / f"{name}.toml").read_text("utf-8")


def _parse(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MachineError(f"{where}: not valid TOML ({exc})") from None


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _resolve(data: dict[str, Any], where: str, seen: tuple[str, ...]) -> dict[str, Any]:
    """Merge ``data`` over the preset it names (presets may name presets)."""
    preset = data.get("preset")
    if preset is None:
        return data
    if not isinstance(preset, str):
        raise MachineError(f"{where}: key 'preset' = {preset!r}; expected a preset name (string)")
    if preset in seen:
        raise MachineError(f"{where}: preset {preset!r} names itself in a cycle {seen}")
    base = _resolve(_parse(_preset_text(preset), f"preset {preset}"), f"preset {preset}",
                    (*seen, preset))
    return _merge(base, {k: v for k, v in data.items() if k != "preset"})


def load_machine(spec: str | Path = "as-built") -> Machine:
    """Load a machine from a preset name or a TOML file path.

    Parameters
    ----------
    spec
        A preset name (see :func:`list_presets`) or a path to a TOML file. A file that names no
        ``preset`` starts from ``as-built``.

    Raises
    ------
    MachineError
        For an unknown preset, a missing or unreadable file, or any invalid key or value; the
        message names the key, the value and what was expected.
    """
    text_spec = str(spec)
    if not text_spec.strip():
        raise MachineError(f"machine {text_spec!r}: expected a preset "
                           f"({', '.join(list_presets())}) or the path of a TOML machine file")
    if isinstance(spec, str) and spec in list_presets():
        data = _parse(_preset_text(spec), f"preset {spec}")
        data = _resolve(data, f"preset {spec}", (spec,))
        data["name"] = spec
        return _build(data, f"preset {spec}")
    path = Path(text_spec)
    if not path.exists():
        raise MachineError(
            f"machine {text_spec!r} is neither a preset ({', '.join(list_presets())}) "
            "nor an existing file"
        )
    if not path.is_file():  # a directory, a fifo (which would block the read), a device
        raise MachineError(f"{path}: not a regular file; expected a TOML machine description")
    try:
        text = path.read_text("utf-8")
    except OSError as exc:
        raise MachineError(f"{path}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise MachineError(f"{path}: not a UTF-8 text file (byte {exc.object[exc.start]:#04x} "
                           f"at offset {exc.start}); expected a TOML machine description") from None
    data = _parse(text, str(path))
    data.setdefault("preset", "as-built")
    data.setdefault("name", path.stem)
    return _build(_resolve(data, str(path), ()), str(path))


def _number(value: Any, key: str, dim: str, where: str) -> float:
    """One value to SI: a number, or a string 'number unit' with a unit of the right dimension."""
    if isinstance(value, bool):
        raise MachineError(f"{where}: key '{key}' = {value!r}; expected a number")
    if isinstance(value, (int, float)):
        x = float(value)
    elif isinstance(value, str):
        parts = value.strip().split(maxsplit=1)
        try:
            x = float(parts[0])
        except (ValueError, IndexError):
            raise MachineError(
                f"{where}: key '{key}' = {value!r}; expected a number or 'number unit'"
            ) from None
        unit = parts[1].strip() if len(parts) > 1 else ""
        factors = _UNITS[dim]
        if unit not in factors:
            accepted = ", ".join(repr(u) for u in factors if u) or "no unit"
            raise MachineError(
                f"{where}: key '{key}' = {value!r} has unit {unit!r}; expected a {dim} in "
                f"{accepted}"
            )
        x *= factors[unit]
    else:
        raise MachineError(f"{where}: key '{key}' = {value!r}; expected a number")
    if not math.isfinite(x):
        raise MachineError(f"{where}: key '{key}' = {value!r}; expected a finite number")
    return x


def _value(table: dict[str, Any], key: str, spec: tuple, prefix: str, where: str) -> Any:
    dim, shape, constraint = spec
    full = f"{prefix}{key}"
    if key not in table:
        raise MachineError(f"{where}: key '{full}' is missing")
    raw = table[key]
    if shape is None:
        values = [_number(raw, full, dim, where)]
    else:
        if not isinstance(raw, list) or len(raw) != shape:
            raise MachineError(
                f"{where}: key '{full}' = {raw!r}; expected a list of {shape} numbers"
            )
        values = [_number(v, full, dim, where) for v in raw]
    rng = _RANGES.get(full) or _RANGES.get(key)
    for v in values:
        if constraint == "positive" and not v > 0:
            raise MachineError(f"{where}: key '{full}' = {raw!r}; expected a positive value")
        if constraint == "nonnegative" and v < 0:
            raise MachineError(f"{where}: key '{full}' = {raw!r}; expected a value >= 0")
        if rng is not None and not rng[0] <= v <= rng[1]:
            shown = f"{v:g}" if shape is None else f"{raw!r} (element {v:g})"
            raise MachineError(f"{where}: key '{full}' = {shown} is implausible; expected "
                               f"{rng[0]:g} to {rng[1]:g} {rng[2]}")
    return values[0] if shape is None else tuple(values)


def _check_keys(table: Any, allowed: set[str], prefix: str, where: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise MachineError(f"{where}: key '{prefix.rstrip('.')}' = {table!r}; expected a table")
    for key in table:
        if key not in allowed:
            expected = ", ".join(sorted(allowed))
            raise MachineError(f"{where}: unknown key '{prefix}{key}'; expected one of {expected}")
    return table


def _triangle(inertia: tuple[float, float, float], key: str, where: str) -> None:
    a, b, c = inertia
    # Tolerance: planar bodies (a ring) sit exactly on the boundary.
    tol = 1e-9 * (a + b + c)
    if a > b + c + tol or b > a + c + tol or c > a + b + tol:
        raise MachineError(
            f"{where}: key '{key}' = {list(inertia)} violates the triangle inequality of principal "
            "moments (each must be <= the sum of the other two); no rigid body has these"
        )


def _actuator(default: Any, own: Any, axis: str, where: str) -> Actuator:
    """The actuator of ``axis``: its own ``[<axis>.actuator]`` keys over the ``[actuator]``
    defaults (a per-axis table naming another type than the default's stands alone)."""
    default = _check_keys(default, {"type", *{k for v in _ACTUATOR_KEYS.values() for k in v}},
                          "actuator.", where)
    own = _check_keys(own, {"type", *{k for v in _ACTUATOR_KEYS.values() for k in v}},
                      f"{axis}.actuator.", where)
    kind = own.get("type", default.get("type", "dc-motor"))
    prefix = f"{axis}.actuator." if "type" in own else "actuator."
    if not isinstance(kind, str) or kind not in _ACTUATOR_KEYS:
        raise MachineError(f"{where}: key '{prefix}type' = {kind!r}; expected one of "
                           f"{', '.join(repr(k) for k in _ACTUATOR_KEYS)}")
    keys = _ACTUATOR_KEYS[kind]
    merged = dict(own) if "type" in own and own["type"] != default.get("type") else \
        {**default, **own}
    for key in merged:
        if key != "type" and key not in keys:
            where_key = f"{axis}.actuator.{key}" if key in own else f"actuator.{key}"
            raise MachineError(f"{where}: key '{where_key}' does not apply to a {kind!r} "
                               f"actuator; expected {', '.join(keys) or 'only type'}")
    vals = {k: _value(merged, k, spec, f"{axis}.actuator." if k in own or "type" in own
                      else "actuator.", where) for k, spec in keys.items()}
    return Actuator(type=kind, **vals)


def _build(data: dict[str, Any], where: str) -> Machine:
    _check_keys(data, _TOP_KEYS, "", where)
    if "gravity" not in data:
        raise MachineError(f"{where}: key 'gravity' is missing")
    gravity = _value(data, "gravity", ("acceleration", None, "nonnegative"), "", where)
    default_motor = _check_keys(data.get("motor", {}), set(_MOTOR_KEYS), "motor.", where)
    spheres = {}
    for axis in AXES:
        if axis not in data:
            raise MachineError(f"{where}: table '[{axis}]' is missing")
        table = _check_keys(data[axis], {*_SPHERE_KEYS, "motor", "actuator", "structure"},
                            f"{axis}.", where)
        vals = {k: _value(table, k, s, f"{axis}.", where) for k, s in _SPHERE_KEYS.items()}
        _triangle(vals["inertia"], f"{axis}.inertia", where)
        own = _check_keys(table.get("motor", {}), set(_MOTOR_KEYS), f"{axis}.motor.", where)
        motor_table = {**default_motor, **own}
        motor = Motor(**{k: _value(motor_table, k, s, f"{axis}.motor." if k in own else "motor.",
                                   where) for k, s in _MOTOR_KEYS.items()})
        ratio = motor.torque_constant / motor.back_emf_constant
        if not _KT_KE_RATIO[0] <= ratio <= _KT_KE_RATIO[1]:
            raise MachineError(
                f"{where}: the {axis} motor's torque_constant {motor.torque_constant:g} N m/A and "
                f"back_emf_constant {motor.back_emf_constant:g} V s/rad differ by a factor "
                f"{ratio:.3g}; expected {_KT_KE_RATIO[0]:g} to {_KT_KE_RATIO[1]:g} (equal in SI "
                "for an ideal DC motor)")
        actuator = _actuator(data.get("actuator", {}), table.get("actuator", {}), axis, where)
        spheres[axis] = Sphere(**vals, motor=motor, actuator=actuator,
                               structure=_structure(table.get("structure"), axis,
                                                    vals["diameter"], where))
    ptable = _check_keys(data.get("payload", {}), set(_PAYLOAD_KEYS), "payload.", where)
    ptable = {"mass": 0.0, "inertia": [0.0, 0.0, 0.0], "offset": [0.0, 0.0, 0.0], **ptable}
    pvals = {k: _value(ptable, k, s, "payload.", where) for k, s in _PAYLOAD_KEYS.items()}
    if pvals["mass"] > 0:
        _triangle(pvals["inertia"], "payload.inertia", where)
    if "pilot" not in data:
        raise MachineError(f"{where}: table '[pilot]' is missing (the pilot's envelope; the "
                           "presets have one)")
    pltable = _check_keys(data["pilot"], set(_PILOT_KEYS), "pilot.", where)
    pilot = Pilot(**{k: _value(pltable, k, s, "pilot.", where) for k, s in _PILOT_KEYS.items()})
    name = data.get("name", "unnamed")
    description = data.get("description", "")
    for key, val in (("name", name), ("description", description)):
        if not isinstance(val, str):
            raise MachineError(f"{where}: key '{key}' = {val!r}; expected a string")
    return Machine(name=name, description=description, gravity=gravity,
                   payload=Payload(**pvals), pilot=pilot, **spheres)


# ----------------------------------------------------------------------------------------------
# Structure: the optional per-sphere table [<sphere>.structure] (belts, section, material) used by
# spheresim.model.structure. Kept in one block: its units, keys, dataclass and validation.

_UNITS.update({
    "stress": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "GPa": 1e9, "N/mm^2": 1e6},
    "density": {"kg/m^3": 1.0, "kg/m3": 1.0, "g/cm^3": 1e3},
    "count": {"": 1.0},
})
_STRUCTURE_KEYS = {
    "belts": ("count", None, "positive"),
    "belt_width": ("length", None, "positive"),
    "belt_depth": ("length", None, "positive"),
    "belt_wall": ("length", None, "positive"),
    "sheet_thickness": ("length", None, "nonnegative"),
    "youngs_modulus": ("stress", None, "positive"),
    "shear_modulus": ("stress", None, "positive"),
    "density": ("density", None, "positive"),
    "yield_strength": ("stress", None, "positive"),
    "fatigue_limit": ("stress", None, "positive"),
}
SCHEMA.update({
    "<sphere>.structure.belts": ("-", ("2: two great-circle belts through the bearing axis, 90 deg "
                                 "apart; 3: plus the equator (perpendicular to the axis)")),
    "<sphere>.structure.belt_width": ("m", "belt box section, size normal to the belt's plane"),
    "<sphere>.structure.belt_depth": ("m", "belt box section, radial size"),
    "<sphere>.structure.belt_wall": ("m", "wall thickness of the belt box section"),
    "<sphere>.structure.sheet_thickness": ("m", ("covering sheet on both flat faces of each belt "
                                           "(0: none)")),
    "<sphere>.structure.youngs_modulus": ("Pa", "material E"),
    "<sphere>.structure.shear_modulus": ("Pa", "material G (E/3 <= G <= E/2)"),
    "<sphere>.structure.density": ("kg/m^3", "material density"),
    "<sphere>.structure.yield_strength": ("Pa", "material yield strength"),
    "<sphere>.structure.fatigue_limit": ("Pa", "constant-amplitude fatigue limit, a stress range"),
})


@dataclass(frozen=True)
class Structure:
    """A ring's structure: ``belts`` great circles (2 or 3) of a rectangular hollow (box)
    section ``belt_width`` x ``belt_depth`` x ``belt_wall`` (m; width normal to the belt plane,
    depth radial), optionally covered on both flat faces by a sheet ``sheet_thickness`` (m)
    thick; material ``youngs_modulus``, ``shear_modulus`` (Pa), ``density`` (kg/m^3),
    ``yield_strength`` and ``fatigue_limit`` (Pa, a stress range)."""

    belts: int
    belt_width: float
    belt_depth: float
    belt_wall: float
    sheet_thickness: float
    youngs_modulus: float
    shear_modulus: float
    density: float
    yield_strength: float
    fatigue_limit: float


def _structure(table: Any, axis: str, diameter: float, where: str) -> Structure | None:
    """Validate one ``[<axis>.structure]`` table of a ring of ``diameter`` (m); None if absent."""
    if table is None:
        return None
    prefix = f"{axis}.structure."
    table = _check_keys(table, set(_STRUCTURE_KEYS), prefix, where)
    v = {k: _value(table, k, s, prefix, where) for k, s in _STRUCTURE_KEYS.items()}

    def bad(key: str, expected: str) -> MachineError:
        return MachineError(f"{where}: key '{prefix}{key}' = {table[key]!r}; expected {expected}")

    if v["belts"] not in (2.0, 3.0):
        raise bad("belts", "2 or 3")
    if not 2 * v["belt_wall"] < min(v["belt_width"], v["belt_depth"]):
        raise bad("belt_wall", "less than half the belt's width and depth")
    if v["belt_depth"] >= diameter / 4:
        raise bad("belt_depth", f"less than a quarter of the ring's diameter ({diameter} m)")
    if not v["youngs_modulus"] / 3 <= v["shear_modulus"] <= v["youngs_modulus"] / 2:
        raise bad("shear_modulus", "between E/3 and E/2 (Poisson's ratio 0 to 0.5)")
    if v["sheet_thickness"] >= v["belt_depth"] / 2:
        raise bad("sheet_thickness", "less than half the belt depth")
    if not 1e3 <= v["density"] <= 3e4:
        raise bad("density", "a solid's density, 1000 to 30000 kg/m^3")
    for key in ("yield_strength", "fatigue_limit"):
        if v[key] >= v["youngs_modulus"]:
            raise bad(key, "a strength below Young's modulus")
    return Structure(**{**v, "belts": int(v["belts"])})
