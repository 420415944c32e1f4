"""Flight source: JSBSim, embedded, flying a scripted maneuver.

:class:`JSBSimSource` runs JSBSim in-process (``jsbsim.FGFDMExec`` with the package's own data
directory), trims the aircraft at the maneuver's initial conditions and flies the maneuver with a
simple scripted pilot that closes loops on JSBSim's own outputs and moves the real stick,
pedals and throttle properties (``fcs/aileron-cmd-norm``, ``fcs/elevator-cmd-norm``,
``fcs/rudder-cmd-norm``, ``fcs/throttle-cmd-norm``).

What is read from JSBSim
------------------------
- attitude: ``attitude/phi-rad``, ``attitude/theta-rad``, ``attitude/psi-rad`` (roll, pitch,
  heading relative to the local NED frame) -> ``R_nb = Rz(psi) Ry(theta) Rx(phi)``;
- body rates: ``velocities/p-rad_sec``, ``q-rad_sec``, ``r-rad_sec`` (body relative to the
  earth, in body axes). The source switches JSBSim's attitude integrator
  (``simulation/integrator/position/rotational``) from its default rectangular rule to
  second-order Adams-Bashforth, so that the attitude and the rates agree (differentiating
  ``R_nb`` gives the reported rates to ~0.01 deg/s instead of lagging by half a step);
- specific force: ``forces/fbx-total-lbs``, ``fby``, ``fbz`` divided by ``inertia/mass-slugs``
  (ft/s^2, converted to m/s^2). These are JSBSim's total body-axis forces *without* gravity
  (aerodynamic + propulsive + ground), so their ratio to the mass is the specific force at the
  centre of gravity; JSBSim's ``accelerations/Nz`` is the same quantity in units of standard
  gravity (``Nz = -fz / g``). ``accelerations/a-pilot-*`` would add the rotational terms at the
  pilot's eye point; the cueing code gets the CG value and can add the lever arm itself.

Maneuver files
--------------
A maneuver is a TOML file; the library lives in ``spheresim/sources/maneuvers/*.toml`` (see
:func:`list_maneuvers`). Keys (SI units, angles in degrees with ``_deg`` in the name):

``description`` (str)
    One line on what the maneuver does.
``aircraft`` (str, default ``"f16"``)
    JSBSim aircraft used when :class:`JSBSimSource` gets no ``aircraft`` argument
    (the argument wins if given explicitly).
``duration_s`` (float, default: the last phase's ``t_end``)
    Flight time after trim, s.
``[initial]``
    ``altitude_m`` (above sea level), ``airspeed_m_s`` (true airspeed), ``heading_deg``
    (default 0), ``flight_path_deg`` (default 0), ``throttle`` (optional; default: the trim value).
``[turbulence]`` (optional)
    ``model`` = ``"milspec"`` or ``"tustin"`` (JSBSim's Dryden models, ``atmosphere/turb-type`` 3
    and 4), ``severity`` (0..7, JSBSim's ``atmosphere/turbulence/milspec/severity``: 3 light,
    4 moderate, 6 severe), ``windspeed_at_20ft_m_s`` (15.2 m/s = 50 ft/s for moderate).
``[pilot]`` (optional gains)
    ``roll_rate_full_deg_s`` (roll rate at full aileron, default 180, i.e. the F-16's roll-rate
    command at full stick), ``g_per_stick`` (extra load factor per unit of aft stick, default 7.5).
``[[phase]]`` (one table per phase, in order)
    ``t_end`` (s from the start of the maneuver; the phase ends then at the latest) and ``mode``,
    plus the mode's keys below; every phase may also set ``throttle`` (0..1, default: the value
    of the previous phase, initially the trim value) and ``rudder`` (a pedal offset added to
    ``fcs/rudder-cmd-norm``, -1..1; positive yaws the nose left in JSBSim). Except on the knife
    edge the pilot also centres the ball with the pedals (pedal against sideslip). The last
    phase continues to the end of the flight.

Pilot modes
    ``level``: wings level, holds the altitude of the phase start (or ``altitude_m``); with
    ``heading_deg`` it also banks (at most 30 deg) to hold that heading.
    ``roll-rate``: rolls at ``target_deg_s`` (signed, + = right); ``until_rolled_deg`` ends the
    phase after that much roll; pitch: holds load factor ``g`` if given, else keeps the flight-path
    angle of the phase start as well as a rolling aircraft can (``n = cos(bank) cos(gamma)``
    plus a correction: +1 g upright, -1 g inverted, unloaded at 90 deg).
    ``roll-by``: rolls by ``angle_deg`` (signed, relative to the phase start) at up to
    ``rate_deg_s`` (default 180) and ends when done; pitch as for ``roll-rate``.
    ``bank-hold``: holds bank ``target_deg`` (rolling at up to ``max_rate_deg_s``, default 90);
    pitch: load factor ``g`` if given, else holds the altitude of the phase start (load factor
    ``~1/cos(bank)``: a level 2 g turn at 60 deg in a coordinated aircraft).
    ``heading-hold``: turns to ``target_deg`` (absolute) or by ``turn_deg`` (relative) with at
    most ``max_bank_deg`` (default 60) of bank, holding altitude.
    ``pitch-g``: pulls (or pushes) at load factor ``target_g`` keeping the wings perpendicular to
    the vertical plane of the phase start (a loop stays in its plane through the vertical);
    ``until_turned_deg`` ends the phase once the flight path has turned that much in that plane
    (360 = a full loop back to level flight, 180 = level on the reversed heading); the pull
    is eased over the last ~10 deg so that the flight path is captured without overshoot.
    ``pitch-attitude``: wings level, captures pitch ``target_deg`` at up to ``max_rate_deg_s``
    (default 5).
    ``knife-edge``: holds bank ``bank_deg`` (default 90) with top rudder ``top_rudder`` (0..1,
    default 1: full pedal) and load factor ``target_g`` (default 0).

The pilot limits its commands like a human would: the load factor it asks for changes at most
6 g/s and the roll rate at most 240 deg/s^2.

JSBSim's F-16
-------------
The default aircraft has a fly-by-wire system: the stick commands a roll rate (full stick
180 deg/s; 130-155 deg/s reached at the library's speeds) and, in pitch, a g / pitch-rate mix
(at full aft stick the pitch rate stays near 15 deg/s, which is what makes a loop last ~22 s).
Its yaw damper has no washout and the pedals only bias it slightly, so banked turns skid by
1-1.5 deg and the fuselage side force carries part of the weight (a 60 deg level turn pulls
~1.7 g, not 2 g). As shipped, its flaperon mixer adds the aileron into the flaps' lift and drag,
so the load factor dips by up to ~2 g for a moment when a roll to the right starts (and rises
in one to the left); the source corrects that by default in a private copy of the model
(:mod:`spheresim.sources.jsbsim_models`; ``as_shipped=True`` flies the file as it is).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from spheresim.errors import InputError, SourceError
from spheresim.rotations import exp_so3, log_so3
from spheresim.sources.base import FlightSample, R_to_euler321, euler321_to_R
from spheresim.sources.jsbsim_models import corrected_aircraft_dir

__all__ = ["JSBSimSource", "list_aircraft", "list_maneuvers", "maneuver_description"]

FT = 0.3048  #: metres per foot
G0 = 9.80665  #: standard gravity, m/s^2

_MODES: dict[str, set[str]] = {
    "level": {"altitude_m", "heading_deg"},
    "roll-rate": {"target_deg_s", "until_rolled_deg", "g"},
    "roll-by": {"angle_deg", "rate_deg_s", "g"},
    "bank-hold": {"target_deg", "g", "max_rate_deg_s"},
    "heading-hold": {"target_deg", "turn_deg", "max_bank_deg"},
    "pitch-g": {"target_g", "until_turned_deg"},
    "pitch-attitude": {"target_deg", "max_rate_deg_s"},
    "knife-edge": {"bank_deg", "top_rudder", "target_g"},
}
_REQUIRED: dict[str, set[str]] = {
    "roll-rate": {"target_deg_s"},
    "roll-by": {"angle_deg"},
    "bank-hold": {"target_deg"},
    "pitch-g": {"target_g"},
    "pitch-attitude": {"target_deg"},
}
_COMMON_PHASE_KEYS = {"t_end", "mode", "throttle", "rudder"}
_TURB_MODELS = {"milspec": 3, "tustin": 4}


# ---------------------------------------------------------------------------------------------
# maneuver library
# ---------------------------------------------------------------------------------------------
def _library() -> dict[str, Any]:
    """Name -> traversable of every maneuver file shipped with the package."""
    folder = resources.files("spheresim.sources") / "maneuvers"
    return {
        p.name[: -len(".toml")]: p
        for p in folder.iterdir()
        if p.name.endswith(".toml") and p.is_file()
    }


def list_maneuvers() -> list[str]:
    """Names of the maneuvers in the package library, sorted."""
    return sorted(_library())


def maneuver_description(name: str) -> str:
    """The one-line description of a library maneuver (or of a maneuver file path).

    Raises
    ------
    SourceError
        If there is no such maneuver.
    """
    return _load_maneuver(name).description


def list_aircraft() -> list[str]:
    """Aircraft available in the JSBSim package's data directory, sorted."""
    import jsbsim

    root = Path(jsbsim.get_default_root_dir()) / "aircraft"
    return sorted(p.name for p in root.iterdir() if (p / f"{p.name}.xml").is_file())


@dataclass(frozen=True)
class _Phase:
    t_end: float
    mode: str
    params: dict[str, float]
    throttle: float | None
    rudder: float


@dataclass(frozen=True)
class _Maneuver:
    name: str
    description: str
    aircraft: str
    duration_s: float
    altitude_m: float
    airspeed_m_s: float
    heading_deg: float
    flight_path_deg: float
    throttle: float | None
    turbulence: dict[str, float] | None
    pilot: dict[str, float]
    phases: tuple[_Phase, ...] = field(default_factory=tuple)


def _num(
    where: str, key: str, value: Any, *, lo: float | None = None, hi: float | None = None
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SourceError(f"{where}: key {key!r} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = f"in [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
        raise SourceError(f"{where}: key {key!r} must be a finite number {rng}, got {value!r}")
    return v


def _unknown(where: str, table: dict[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise SourceError(
            f"{where}: unknown key(s) {', '.join(map(repr, extra))}; expected some of "
            f"{', '.join(sorted(allowed))}"
        )


def _load_maneuver(maneuver: str | Path) -> _Maneuver:
    """Find (library name or file path), parse and validate a maneuver file."""
    lib = _library()
    text: str
    if isinstance(maneuver, str) and maneuver in lib:
        name, text = maneuver, lib[maneuver].read_text(encoding="utf-8")
    else:
        path = Path(maneuver)
        if path.suffix == ".toml" and path.is_file():
            from ..inputs import read_user_text

            name, text = path.stem, read_user_text(path, what="maneuver file",
                                                   expected="a TOML maneuver description",
                                                   error=SourceError)
        else:
            raise SourceError(
                f"unknown maneuver {str(maneuver)!r}: expected one of the library "
                f"({', '.join(sorted(lib))}) or the path of an existing .toml maneuver file"
            )
    where = f"maneuver {name!r}"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SourceError(f"{where}: invalid TOML: {exc}") from exc
    _unknown(
        where,
        data,
        {"description", "aircraft", "duration_s", "initial", "turbulence", "pilot", "phase"},
    )
    ini = data.get("initial", {})
    if not isinstance(ini, dict):
        raise SourceError(f"{where}: [initial] must be a table")
    _unknown(
        f"{where} [initial]",
        ini,
        {"altitude_m", "airspeed_m_s", "heading_deg", "flight_path_deg", "throttle"},
    )
    for k in ("altitude_m", "airspeed_m_s"):
        if k not in ini:
            raise SourceError(f"{where} [initial]: missing key {k!r}")
    turb = data.get("turbulence")
    turb_out: dict[str, float] | None = None
    if turb is not None:
        tw = f"{where} [turbulence]"
        if not isinstance(turb, dict):
            raise SourceError(f"{tw}: must be a table")
        _unknown(tw, turb, {"model", "severity", "windspeed_at_20ft_m_s"})
        model = turb.get("model", "milspec")
        if model not in _TURB_MODELS:
            raise SourceError(f"{tw}: model must be one of {sorted(_TURB_MODELS)}, got {model!r}")
        turb_out = {
            "type": float(_TURB_MODELS[model]),
            "severity": _num(tw, "severity", turb.get("severity", 4), lo=0, hi=7),
            "windspeed_at_20ft_m_s": _num(
                tw, "windspeed_at_20ft_m_s", turb.get("windspeed_at_20ft_m_s", 15.24), lo=0
            ),
        }
    pilot = data.get("pilot", {})
    _unknown(f"{where} [pilot]", pilot, {"roll_rate_full_deg_s", "g_per_stick"})
    pilot_out = {
        "roll_rate_full_deg_s": _num(
            where, "roll_rate_full_deg_s", pilot.get("roll_rate_full_deg_s", 180.0), lo=1.0
        ),
        "g_per_stick": _num(where, "g_per_stick", pilot.get("g_per_stick", 7.5), lo=0.1),
    }
    raw_phases = data.get("phase", [])
    if not isinstance(raw_phases, list) or not raw_phases:
        raise SourceError(f"{where}: expected at least one [[phase]] table")
    phases: list[_Phase] = []
    t_prev = 0.0
    for i, ph in enumerate(raw_phases):
        pw = f"{where} phase {i + 1}"
        mode = ph.get("mode")
        if mode not in _MODES:
            raise SourceError(
                f"{pw}: mode must be one of {', '.join(sorted(_MODES))}, got {mode!r}"
            )
        _unknown(pw, ph, _COMMON_PHASE_KEYS | _MODES[mode])
        missing = (_REQUIRED.get(mode, set()) | {"t_end"}) - set(ph)
        if missing:
            raise SourceError(f"{pw} ({mode}): missing key(s) {', '.join(sorted(missing))}")
        if mode == "heading-hold" and ("target_deg" in ph) == ("turn_deg" in ph):
            raise SourceError(f"{pw} (heading-hold): give exactly one of target_deg, turn_deg")
        t_end = _num(pw, "t_end", ph["t_end"], lo=0.0)
        if t_end <= t_prev:
            raise SourceError(
                f"{pw}: t_end must increase from phase to phase, got {t_end} after {t_prev}"
            )
        t_prev = t_end
        params = {k: _num(pw, k, v) for k, v in ph.items() if k not in _COMMON_PHASE_KEYS}
        thr = ph.get("throttle")
        phases.append(
            _Phase(
                t_end=t_end,
                mode=mode,
                params=params,
                throttle=None if thr is None else _num(pw, "throttle", thr, lo=0.0, hi=1.0),
                rudder=_num(pw, "rudder", ph.get("rudder", 0.0), lo=-1.0, hi=1.0),
            )
        )
    aircraft = data.get("aircraft", "f16")
    if not isinstance(aircraft, str):
        raise SourceError(f"{where}: aircraft must be a string, got {aircraft!r}")
    thr0 = ini.get("throttle")
    return _Maneuver(
        name=name,
        description=str(data.get("description", "")),
        aircraft=aircraft,
        duration_s=_num(where, "duration_s", data.get("duration_s", phases[-1].t_end), lo=1e-3),
        altitude_m=_num(where, "altitude_m", ini["altitude_m"], lo=10.0),
        airspeed_m_s=_num(where, "airspeed_m_s", ini["airspeed_m_s"], lo=1.0),
        heading_deg=_num(where, "heading_deg", ini.get("heading_deg", 0.0)),
        flight_path_deg=_num(
            where, "flight_path_deg", ini.get("flight_path_deg", 0.0), lo=-90, hi=90
        ),
        throttle=None if thr0 is None else _num(where, "throttle", thr0, lo=0.0, hi=1.0),
        turbulence=turb_out,
        pilot=pilot_out,
        phases=tuple(phases),
    )


# ---------------------------------------------------------------------------------------------
# JSBSim state snapshot
# ---------------------------------------------------------------------------------------------
@dataclass
class _State:
    t: float
    euler: np.ndarray  # roll, pitch, heading (rad)
    R: np.ndarray
    omega: np.ndarray  # p, q, r (rad/s)
    sf: np.ndarray  # specific force (m/s^2)
    extras: dict[str, float]

    @property
    def n(self) -> float:
        """Normal load factor (along -z body), g."""
        return float(-self.sf[2] / G0)


_EXTRAS = {
    # name: (property, scale)
    "altitude_m": ("position/h-sl-ft", FT),
    "vertical_speed_m_s": ("velocities/h-dot-fps", FT),
    "airspeed_m_s": ("velocities/vt-fps", FT),
    "calibrated_airspeed_m_s": ("velocities/vc-fps", FT),
    "mach": ("velocities/mach", 1.0),
    "alpha_rad": ("aero/alpha-rad", 1.0),
    "beta_rad": ("aero/beta-rad", 1.0),
    "velocity_north_m_s": ("velocities/v-north-fps", FT),
    "velocity_east_m_s": ("velocities/v-east-fps", FT),
    "velocity_down_m_s": ("velocities/v-down-fps", FT),
    "north_m": ("position/distance-from-start-lat-mt", 1.0),
    "east_m": ("position/distance-from-start-lon-mt", 1.0),
    "aileron_cmd": ("fcs/aileron-cmd-norm", 1.0),
    "elevator_cmd": ("fcs/elevator-cmd-norm", 1.0),
    "rudder_cmd": ("fcs/rudder-cmd-norm", 1.0),
    "throttle_cmd": ("fcs/throttle-cmd-norm", 1.0),
}


def _read_state(fdm: Any, t: float) -> _State:
    phi, th, psi = fdm["attitude/phi-rad"], fdm["attitude/theta-rad"], fdm["attitude/psi-rad"]
    euler = np.array([phi, th, psi], dtype=float)
    omega = np.array(
        [fdm["velocities/p-rad_sec"], fdm["velocities/q-rad_sec"], fdm["velocities/r-rad_sec"]]
    )
    mass = fdm["inertia/mass-slugs"]
    sf = (
        np.array(
            [fdm["forces/fbx-total-lbs"], fdm["forces/fby-total-lbs"], fdm["forces/fbz-total-lbs"]]
        )
        / mass
        * FT
    )
    extras = {k: float(fdm[p]) * s for k, (p, s) in _EXTRAS.items()}
    values = np.concatenate([euler, omega, sf, list(extras.values())])
    if not np.all(np.isfinite(values)):
        raise SourceError(
            f"JSBSim returned a non-finite state at t = {t:.3f} s (the simulation diverged)"
        )
    return _State(
        t=t, euler=euler, R=euler321_to_R(phi, th, psi), omega=omega, sf=sf, extras=extras
    )


def _wrap(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float(math.pi - (math.pi - a) % (2.0 * math.pi))


# ---------------------------------------------------------------------------------------------
# the scripted pilot
# ---------------------------------------------------------------------------------------------
class _Pilot:
    """Outer-loop autopilot that flies a sequence of phases.

    It commands a roll rate (from a rate, bank, heading or plane target) and a load factor
    (from a g, attitude or altitude target), and turns them into stick deflections with a
    feed-forward plus a PI correction. For the F-16 the sticks are themselves roll-rate and
    g commands of its fly-by-wire system, so the loops are gentle.
    """

    K_BANK = 2.0  # roll-rate command per bank error, 1/s
    K_PLANE = 2.5  # roll-rate command per out-of-plane angle, 1/s
    K_HEADING = 3.0  # bank command per heading error
    K_ALT = 0.15  # vertical-speed command per altitude error, 1/s
    VS_MAX = 25.0  # m/s
    K_GAMMA = 0.5  # flight-path rate command per flight-path error, 1/s
    K_THETA = 1.0  # pitch-rate command per pitch error, 1/s
    KP_ROLL = 0.15  # stick per rad/s of roll-rate error
    KI_ROLL = 0.3  # stick per rad of integrated roll-rate error
    KP_BETA = 40.0  # pedal per rad of sideslip (ball-centring, proportional only)
    DN_MAX = 0.6  # largest load-factor correction of the flight-path loops, g
    KP_G = 0.03  # stick per g of load-factor error
    KI_G = 0.12  # stick per g*s of integrated load-factor error
    N_MIN, N_MAX = -3.0, 8.5
    K_CAPTURE = 1.5  # flight-path rate per remaining turn when capturing the end of a pull, 1/s
    ROLL_ACC = math.radians(240.0)  # largest change of the commanded roll rate, rad/s^2
    G_RATE = 6.0  # largest rate of change of the commanded load factor (g onset), g/s

    def __init__(
        self, m: _Maneuver, *, elevator_trim: float, throttle_trim: float, dt: float
    ) -> None:
        self.m = m
        self.dt = dt
        self.p_full = math.radians(m.pilot["roll_rate_full_deg_s"])
        self.g_per_stick = m.pilot["g_per_stick"]
        self.elev_trim = elevator_trim
        self.throttle = m.throttle if m.throttle is not None else throttle_trim
        self.i_roll = 0.0
        self.i_g = 0.0
        self.n_ref: float | None = None  # slew-limited load-factor command, g
        self.p_ref = 0.0  # slew-limited roll-rate command, rad/s
        self.k = -1  # current phase index
        self.t_phase = 0.0
        self.start: dict[str, Any] = {}
        self.rolled = 0.0
        self.turned = 0.0

    # -- phase bookkeeping ----------------------------------------------------------------------
    def _enter(self, k: int, st: _State) -> None:
        self.k = k
        self.t_phase = st.t
        self.rolled = 0.0
        self.turned = 0.0
        # the stick-to-g map of a fly-by-wire aircraft is far from linear: an integrator state
        # found for one target (e.g. 8 g) is wrong for the next one, so start each phase afresh
        self.i_g = 0.0
        self.i_roll = 0.0
        y = st.R[:, 1].copy()
        y[2] = 0.0
        ny = np.linalg.norm(y)
        nrm = (
            y / ny if ny > 1e-6 else np.array([-math.sin(st.euler[2]), math.cos(st.euler[2]), 0.0])
        )
        self.path_dir = np.cross(nrm, [0.0, 0.0, 1.0])  # horizontal direction in the vertical plane
        self.path_angle = self._path_angle(st)
        self.start = {
            "bank": float(st.euler[0]),
            "heading": float(st.euler[2]),
            "altitude": st.extras["altitude_m"],
            "gamma": math.asin(
                float(
                    np.clip(
                        st.extras["vertical_speed_m_s"] / max(st.extras["airspeed_m_s"], 1.0),
                        -1.0,
                        1.0,
                    )
                )
            ),
            "plane_normal": nrm,
        }

    def _path_angle(self, st: _State) -> float:
        """Angle of the velocity in the vertical plane of the phase start (rad, up positive)."""
        e = st.extras
        v = np.array([e["velocity_north_m_s"], e["velocity_east_m_s"], e["velocity_down_m_s"]])
        return math.atan2(-v[2], float(v @ self.path_dir))

    def _phase_done(self, ph: _Phase, st: _State) -> bool:
        p = ph.params
        if st.t >= ph.t_end - 1e-9:
            return True
        if ph.mode == "roll-rate" and "until_rolled_deg" in p:
            return abs(self.rolled) >= math.radians(abs(p["until_rolled_deg"]))
        if ph.mode == "roll-by":
            return abs(math.radians(p["angle_deg"]) - self.rolled) < math.radians(1.0) and abs(
                st.omega[0]
            ) < math.radians(20.0)
        if ph.mode == "pitch-g" and "until_turned_deg" in p:
            return abs(self.turned) >= math.radians(abs(p["until_turned_deg"]) - 1.0)
        return False

    # -- control laws -----------------------------------------------------------------------------
    def _p_for_bank(self, target: float, st: _State, max_rate: float) -> float:
        return float(np.clip(self.K_BANK * _wrap(target - st.euler[0]), -max_rate, max_rate))

    def _n_for_altitude(self, h_target: float, st: _State) -> float:
        """Load factor that holds ``h_target``: the flight path follows a vertical-speed command
        and the lift is divided by cos(bank) (so 60 deg of bank asks for 2 g); beyond 60 deg of
        bank the extra pull fades out to zero at 90 deg (no pulling while on the knife edge)."""
        V = max(st.extras["airspeed_m_s"], 1.0)
        vs_cmd = float(
            np.clip(self.K_ALT * (h_target - st.extras["altitude_m"]), -self.VS_MAX, self.VS_MAX)
        )
        gamma_cmd = math.asin(np.clip(vs_cmd / V, -0.9, 0.9))
        gamma = math.asin(np.clip(st.extras["vertical_speed_m_s"] / V, -1.0, 1.0))
        dn = float(np.clip(V * self.K_GAMMA * (gamma_cmd - gamma) / G0, -self.DN_MAX, self.DN_MAX))
        c = math.cos(st.euler[0])
        gain = 1.0 / c if abs(c) >= 0.5 else 4.0 * c  # continuous at |c| = 0.5
        return float(np.clip((math.cos(gamma) + dn) * gain, -1.6, 2.6))

    def _n_for_flight_path(self, gamma_target: float, st: _State) -> float:
        """Load factor that keeps the flight path through a roll: only the part of the lift in
        the vertical plane acts, so ``n = cos(bank) (cos(gamma) + V k (gamma_t - gamma) / g)``,
        which is +1 g upright, -1 g inverted and 0 at 90 deg of bank."""
        V = max(st.extras["airspeed_m_s"], 1.0)
        gamma = math.asin(np.clip(st.extras["vertical_speed_m_s"] / V, -1.0, 1.0))
        dn = float(
            np.clip(V * self.K_GAMMA * (gamma_target - gamma) / G0, -self.DN_MAX, self.DN_MAX)
        )
        return math.cos(st.euler[0]) * (math.cos(gamma) + dn)

    def command(self, st: _State) -> tuple[float, float, float, float]:
        """Stick, pedal and throttle commands ``(aileron, elevator, rudder, throttle)`` for
        ``st``."""
        phases = self.m.phases
        if self.k < 0:
            self._enter(0, st)
        while self.k < len(phases) - 1 and self._phase_done(phases[self.k], st):
            self._enter(self.k + 1, st)
        ph = phases[self.k]
        p = ph.params
        mode = ph.mode
        s = self.start
        coordinate = True  # centre the ball with the pedals
        rudder = ph.rudder
        n_cmd: float
        p_cmd = 0.0
        if mode == "level":
            h_t = p.get("altitude_m", s["altitude"])
            bank_t = 0.0
            if "heading_deg" in p:
                err = _wrap(math.radians(p["heading_deg"]) - st.euler[2])
                bank_t = float(np.clip(self.K_HEADING * err, -math.radians(30), math.radians(30)))
            p_cmd = self._p_for_bank(bank_t, st, math.radians(60))
            n_cmd = self._n_for_altitude(h_t, st)
        elif mode == "roll-rate":
            p_cmd = math.radians(p["target_deg_s"])
            n_cmd = p["g"] if "g" in p else self._n_for_flight_path(s["gamma"], st)
        elif mode == "roll-by":
            rate = math.radians(abs(p.get("rate_deg_s", 180.0)))
            p_cmd = float(
                np.clip(
                    self.K_BANK * 1.5 * (math.radians(p["angle_deg"]) - self.rolled), -rate, rate
                )
            )
            n_cmd = p["g"] if "g" in p else self._n_for_flight_path(s["gamma"], st)
        elif mode == "bank-hold":
            p_cmd = self._p_for_bank(
                math.radians(p["target_deg"]), st, math.radians(p.get("max_rate_deg_s", 90.0))
            )
            n_cmd = p["g"] if "g" in p else self._n_for_altitude(s["altitude"], st)
        elif mode == "heading-hold":
            psi_t = (
                math.radians(p["target_deg"])
                if "target_deg" in p
                else s["heading"] + math.radians(p["turn_deg"])
            )
            max_bank = math.radians(p.get("max_bank_deg", 60.0))
            bank_t = float(
                np.clip(self.K_HEADING * _wrap(psi_t - st.euler[2]), -max_bank, max_bank)
            )
            p_cmd = self._p_for_bank(bank_t, st, math.radians(60))
            n_cmd = self._n_for_altitude(s["altitude"], st)
        elif mode == "pitch-g":
            nrm = s["plane_normal"]
            delta = math.atan2(float(nrm @ st.R[:, 2]), float(nrm @ st.R[:, 1]))
            p_cmd = float(np.clip(self.K_PLANE * delta, -math.radians(60), math.radians(60)))
            n_cmd = p["target_g"]
            if "until_turned_deg" in p and n_cmd > 0:
                # capture the final flight path smoothly: path rate K_CAPTURE * remaining turn;
                # n = V * path_rate / g + cos(path angle) (the weight's share along the lift)
                remaining = max(math.radians(abs(p["until_turned_deg"])) - abs(self.turned), 0.0)
                V = max(st.extras["airspeed_m_s"], 1.0)
                n_cap = V * self.K_CAPTURE * remaining / G0 + math.cos(self.path_angle)
                n_cmd = min(n_cmd, n_cap)
        elif mode == "pitch-attitude":
            V = max(st.extras["airspeed_m_s"], 1.0)
            q_max = math.radians(p.get("max_rate_deg_s", 5.0))
            q_cmd = float(
                np.clip(self.K_THETA * (math.radians(p["target_deg"]) - st.euler[1]), -q_max, q_max)
            )
            p_cmd = self._p_for_bank(0.0, st, math.radians(60))
            n_cmd = math.cos(st.euler[1]) * math.cos(st.euler[0]) + V * q_cmd / G0
        elif mode == "knife-edge":
            bank = math.radians(p.get("bank_deg", 90.0))
            p_cmd = self._p_for_bank(bank, st, math.radians(90))
            n_cmd = p.get("target_g", 0.0)
            # JSBSim: positive fcs/rudder-cmd-norm yaws the nose left; "top" rudder yaws the nose
            # toward the sky, which is to the left (-y) in a right knife edge.
            top = float(np.clip(p.get("top_rudder", 1.0), 0.0, 1.0))
            rudder = float(np.clip(rudder + math.copysign(top, bank), -1.0, 1.0))
            coordinate = False
        if coordinate:
            # positive pedal yaws the nose left, i.e. increases the sideslip: pedal opposes beta
            rudder = float(np.clip(rudder - self.KP_BETA * st.extras["beta_rad"], -1.0, 1.0))
        # roll channel: feed-forward + PI on the roll-rate error (no integration while the
        # stick is saturated in the direction of the error: anti-windup)
        step = self.ROLL_ACC * self.dt
        self.p_ref = p_cmd = float(np.clip(p_cmd, self.p_ref - step, self.p_ref + step))
        e_p = p_cmd - st.omega[0]
        ail_ff = p_cmd / self.p_full + self.KP_ROLL * e_p
        i_new = float(np.clip(self.i_roll + e_p * self.dt, -1.0, 1.0))
        if abs(ail_ff + self.KI_ROLL * i_new) <= 1.0 or abs(i_new) < abs(self.i_roll):
            self.i_roll = i_new
        ail = float(np.clip(ail_ff + self.KI_ROLL * self.i_roll, -1.0, 1.0))
        # pitch channel: load-factor feed-forward + PI; negative elevator = pull
        n_cmd = float(np.clip(n_cmd, self.N_MIN, self.N_MAX))
        if self.n_ref is None:
            self.n_ref = st.n
        step = self.G_RATE * self.dt
        self.n_ref = n_cmd = float(np.clip(n_cmd, self.n_ref - step, self.n_ref + step))
        e_n = n_cmd - st.n
        elev_ff = self.elev_trim - (n_cmd - 1.0) / self.g_per_stick - self.KP_G * e_n
        # integrate only near the target (the fly-by-wire lags large steps; integrating
        # through them overshoots) and never further into stick saturation
        i_new = float(np.clip(self.i_g + e_n * self.dt, -6.0, 6.0)) if abs(e_n) < 1.5 else self.i_g
        if abs(elev_ff - self.KI_G * i_new) <= 1.0 or abs(i_new) < abs(self.i_g):
            self.i_g = i_new
        elev = float(np.clip(elev_ff - self.KI_G * self.i_g, -1.0, 1.0))
        thr = ph.throttle if ph.throttle is not None else self.throttle
        self.throttle = thr
        # the rotation flown in this phase (for the until_* conditions): roll from p, and the
        # turn of the flight path in the vertical plane of the phase start (unwrapped)
        self.rolled += float(st.omega[0]) * self.dt
        a = self._path_angle(st)
        self.turned += _wrap(a - self.path_angle)
        self.path_angle = a
        return ail, elev, rudder, thr


# ---------------------------------------------------------------------------------------------
# console silencing
# ---------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Send the process' stdout/stderr file descriptors to /dev/null (JSBSim prints from C++)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved: list[tuple[int, int]] = []
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
    except OSError:  # pragma: no cover
        yield
        return
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(devnull, fd)
            except OSError:  # pragma: no cover - no such descriptor
                pass
        yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


# ---------------------------------------------------------------------------------------------
# the source
# ---------------------------------------------------------------------------------------------
class JSBSimSource:
    """Fly a scripted maneuver in embedded JSBSim and yield the aircraft motion.

    Parameters
    ----------
    maneuver : str or pathlib.Path
        A library name (see :func:`list_maneuvers`) or the path of a maneuver ``.toml`` file.
    aircraft : str, optional
        JSBSim aircraft name (a folder of ``jsbsim.get_default_root_dir()/aircraft``). Default
        ``"f16"``; when not given the maneuver file's ``aircraft`` is used (also ``f16`` in the
        library).
    rate_hz : float, optional
        JSBSim integration rate, Hz (default 120).
    output_rate_hz : float, optional
        Rate of the yielded samples, Hz (default 100); at most ``rate_hz``. Samples are at
        ``t = k / output_rate_hz`` exactly, interpolated between JSBSim steps (orientation along
        the geodesic, everything else linearly).
    duration_s : float or None, optional
        Flight time, s; default the maneuver's ``duration_s``.
    seed : int, optional
        JSBSim random seed (turbulence), default 0. The same seed gives the same flight.
    as_shipped : bool, optional
        Fly the aircraft's model file exactly as JSBSim ships it. By default the known defects
        of :mod:`spheresim.sources.jsbsim_models` are corrected in a private copy (today: the
        F-16's flaperon mixer); ``model_corrections`` names those applied.

    Raises
    ------
    SourceError
        Unknown maneuver or aircraft, invalid maneuver file, JSBSim failing to load, trim or run.
    InputError
        Invalid rates or duration.

    Notes
    -----
    Nothing is simulated until the source is iterated; each iteration runs a fresh JSBSim
    instance, so iterating twice gives the same samples. Samples carry ``extras``:
    ``altitude_m, vertical_speed_m_s, airspeed_m_s`` (true), ``calibrated_airspeed_m_s, mach,
    alpha_rad, beta_rad, velocity_north_m_s, velocity_east_m_s, velocity_down_m_s, north_m,
    east_m`` (from the start point), the pilot's ``aileron_cmd, elevator_cmd, rudder_cmd,
    throttle_cmd`` (normalised) and ``phase`` (1-based index of the maneuver phase).
    """

    def __init__(
        self,
        maneuver: str | Path,
        *,
        aircraft: str | None = None,
        rate_hz: float = 120.0,
        output_rate_hz: float = 100.0,
        duration_s: float | None = None,
        seed: int = 0,
        as_shipped: bool = False,
    ) -> None:
        self.maneuver = _load_maneuver(maneuver)
        ac = self.maneuver.aircraft if aircraft is None else aircraft
        available = list_aircraft()
        if ac not in available:
            some = ", ".join(
                a
                for a in ("f16", "f15", "f22", "T38", "c172x", "c172p", "A4", "p51d")
                if a in available
            )
            raise SourceError(
                f"unknown JSBSim aircraft {ac!r}: expected one of the {len(available)} aircraft in "
                f"{Path(_root_dir()) / 'aircraft'}, e.g. {some}"
            )
        self.aircraft = ac
        for nm, v in (("rate_hz", rate_hz), ("output_rate_hz", output_rate_hz)):
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v <= 0
            ):
                raise InputError(f"{nm}: expected a positive number of Hz, got {v!r}")
        if output_rate_hz > rate_hz * (1 + 1e-9):
            raise InputError(
                f"output_rate_hz: expected at most rate_hz = {rate_hz:g} Hz (JSBSim's step rate), "
                f"got {output_rate_hz!r}"
            )
        self.rate_hz = float(rate_hz)
        self.output_rate_hz = float(output_rate_hz)
        if duration_s is None:
            duration_s = self.maneuver.duration_s
        if (
            isinstance(duration_s, bool)
            or not isinstance(duration_s, (int, float))
            or not math.isfinite(duration_s)
            or duration_s <= 0
        ):
            raise InputError(
                f"duration_s: expected a positive number of seconds, got {duration_s!r}"
            )
        self.duration_s = float(duration_s)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise InputError(f"seed: expected an integer, got {seed!r}")
        self.seed = int(seed)
        if not isinstance(as_shipped, bool):
            raise InputError(f"as_shipped: expected True or False, got {as_shipped!r}")
        self.as_shipped = as_shipped
        #: names of the corrections made to the shipped model (empty when flown as shipped)
        self.model_corrections: tuple[str, ...] = (
            () if as_shipped else corrected_aircraft_dir(_root_dir(), ac)[1]
        )
        self.name = f"jsbsim:{self.maneuver.name}"

    @property
    def expected_samples(self) -> int:
        """Number of samples one iteration yields."""
        return math.floor(self.duration_s * self.output_rate_hz + 1e-9) + 1

    def __repr__(self) -> str:
        return (
            f"JSBSimSource({self.maneuver.name!r}, aircraft={self.aircraft!r}, "
            f"rate_hz={self.rate_hz:g}, output_rate_hz={self.output_rate_hz:g}, "
            f"duration_s={self.duration_s:g}, seed={self.seed}"
            + (", as_shipped=True" if self.as_shipped else "")
            + ")"
        )

    # -- running JSBSim ---------------------------------------------------------------------------
    def _start(self) -> Any:
        import jsbsim

        m = self.maneuver
        with _quiet():
            fdm = jsbsim.FGFDMExec(_root_dir())
            fdm.set_debug_level(0)
            if not self.as_shipped:
                corrected, _ = corrected_aircraft_dir(_root_dir(), self.aircraft)
                if corrected is not None:
                    fdm.set_aircraft_path(str(corrected))
            if not fdm.load_model(self.aircraft):
                raise SourceError(f"JSBSim could not load aircraft {self.aircraft!r}")
            fdm.set_dt(1.0 / self.rate_hz)
            # JSBSim integrates the attitude with the rectangular rule by default, which leaves
            # the orientation half a step behind the reported body rates; its second-order
            # Adams-Bashforth rule (3) makes the two outputs consistent to second order
            fdm["simulation/integrator/position/rotational"] = 3
            fdm["simulation/randomseed"] = self.seed
            fdm["atmosphere/randomseed"] = self.seed
            fdm["ic/h-sl-ft"] = m.altitude_m / FT
            fdm["ic/vt-fps"] = m.airspeed_m_s / FT
            fdm["ic/psi-true-deg"] = m.heading_deg
            fdm["ic/gamma-deg"] = m.flight_path_deg
            if not fdm.run_ic():
                raise SourceError(f"JSBSim could not initialise {self.aircraft!r} for {m.name!r}")
            fdm["propulsion/set-running"] = -1
            if m.throttle is not None:
                fdm["fcs/throttle-cmd-norm"] = m.throttle
            try:
                fdm["simulation/do_simple_trim"] = 1
            except Exception as exc:  # jsbsim.TrimFailureError and friends
                raise SourceError(
                    f"JSBSim could not trim {self.aircraft!r} at {m.altitude_m:g} m, "
                    f"{m.airspeed_m_s:g} m/s for maneuver {m.name!r}: {exc}"
                ) from exc
            if m.turbulence is not None:
                t = m.turbulence
                fdm["atmosphere/turb-type"] = t["type"]
                fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = (
                    t["windspeed_at_20ft_m_s"] / FT
                )
                fdm["atmosphere/turbulence/milspec/severity"] = t["severity"]
        return fdm

    def __iter__(self) -> Iterator[FlightSample]:
        fdm = self._start()
        dt = 1.0 / self.rate_hz
        t0 = fdm.get_sim_time()
        prev = _read_state(fdm, 0.0)
        # the trim routine leaves its elevator solution in fcs/pitch-trim-cmd-norm (kept there);
        # the pilot moves the stick around the trimmed stick position
        pilot = _Pilot(
            self.maneuver,
            elevator_trim=float(fdm["fcs/elevator-cmd-norm"]),
            throttle_trim=float(fdm["fcs/throttle-cmd-norm"]),
            dt=dt,
        )
        n_out = self.expected_samples
        k = 0
        while k < n_out:
            t_k = k / self.output_rate_hz
            if t_k <= prev.t + 1e-9:
                yield _sample(prev, phase=max(pilot.k, 0) + 1)
                k += 1
                continue
            ail, elev, rud, thr = pilot.command(prev)
            fdm["fcs/aileron-cmd-norm"] = ail
            fdm["fcs/elevator-cmd-norm"] = elev
            fdm["fcs/rudder-cmd-norm"] = rud
            fdm["fcs/throttle-cmd-norm"] = thr
            if not fdm.run():
                raise SourceError(f"JSBSim stopped at t = {prev.t:.3f} s of {self.maneuver.name!r}")
            cur = _read_state(fdm, fdm.get_sim_time() - t0)
            if cur.extras["altitude_m"] < 0.0 or fdm["position/h-agl-ft"] < 0.0:
                raise SourceError(f"{self.name}: the aircraft hit the ground at t = {cur.t:.2f} s")
            while k < n_out and k / self.output_rate_hz <= cur.t + 1e-9:
                a = (k / self.output_rate_hz - prev.t) / (cur.t - prev.t)
                yield _interp(prev, cur, a, k / self.output_rate_hz, phase=pilot.k + 1)
                k += 1
            prev = cur


def _root_dir() -> str:
    import jsbsim

    return str(jsbsim.get_default_root_dir())


def _sample(st: _State, *, phase: int, t: float | None = None) -> FlightSample:
    return FlightSample(
        t_s=st.t if t is None else t,
        R_nb=st.R,
        euler_rad=st.euler,
        omega_body_rad_s=st.omega,
        specific_force_body_m_s2=st.sf,
        extras={**st.extras, "phase": float(phase)},
    )


def _interp(a: _State, b: _State, w: float, t: float, *, phase: int) -> FlightSample:
    """State at fraction ``w`` of the step from ``a`` to ``b`` (geodesic for the attitude)."""
    if w >= 1.0 - 1e-9:
        return _sample(b, phase=phase, t=t)
    if w <= 1e-9:
        return _sample(a, phase=phase, t=t)
    R = a.R @ exp_so3(w * log_so3(a.R.T @ b.R))
    # re-orthonormalise (guards against round-off) and report angles consistent with R
    u, _, vt = np.linalg.svd(R)
    R = u @ vt
    euler = R_to_euler321(R)
    return FlightSample(
        t_s=t,
        R_nb=R,
        euler_rad=euler,
        omega_body_rad_s=(1 - w) * a.omega + w * b.omega,
        specific_force_body_m_s2=(1 - w) * a.sf + w * b.sf,
        extras={
            **{k: (1 - w) * a.extras[k] + w * b.extras[k] for k in a.extras},
            "phase": float(phase),
        },
    )
