"""CANopen CiA 402 servo drives: the objects, PDO layout and arithmetic the host and the
emulated device share.

The host (:mod:`.canopen_drive`) and the emulated device (:mod:`.canopen_device`) both build
their object dictionary with :func:`axis_dictionary`, so the two sides cannot disagree on an
index, a sub-index or a type. Only standard objects are used (CiA 301 communication, CiA 402
drive profile), at their standard indices, so the host works with any CiA 402 drive that
offers cyclic synchronous torque mode and these objects.

One axis = one node. Per SYNC (the host's tick):

==========  ===========  ======================================================  =====
PDO         COB-ID       mapped objects                                          bytes
==========  ===========  ======================================================  =====
RPDO1       0x200 + id   controlword 0x6040 (u16), target torque 0x6071 (i16)    4
TPDO1       0x180 + id   statusword 0x6041 (u16), position actual 0x6064 (i32),  8
                         current actual 0x6078 (i16)
TPDO2       0x280 + id   velocity actual 0x606C (i32), position actual         8
                         internal value 0x6063 (i32, encoder increments)
==========  ===========  ======================================================  =====

All synchronous (transmission type 1): the drive applies RPDO1 at the next SYNC and sends its
TPDOs sampled at each SYNC. RPDO1's event timer is the drive's command deadline: no RPDO1 for
that long, or NMT leaving OPERATIONAL, is a communication error, and the drive reacts as its
abort-connection option code (0x6007 = 3, quick stop) says.

Units (the CiA 402 defaults, with the factor group at 1): torque in per mille of the motor's
rated torque (0x6076, mN·m), current in per mille of its rated current (0x6075, mA), position in
encoder increments (0x608F: increments per motor revolutions), velocity in increments per
second, gear ratio 0x6091 as motor revolutions per shaft (ring) revolutions.

A drive can be set to report in other units, and the objects that say so are optional, so the
host reads each one the drive has and needs (:func:`unit_problems`):

- polarity 0x607E: bits 7 (position) and 6 (velocity) clear. A set bit turns the reported
  position or velocity against the torque, and the controller's feedback would push the ring
  away from its reference;
- SI unit position 0x60A8 = :data:`SI_POSITION_INCREMENTS` (prefix, unit and time unit in
  bytes 3, 2 and 1, as CiA 402 codes them: :func:`describe_si_unit`);
- SI unit velocity 0x60A9: increments, revolutions, radians or degrees per second or minute,
  with a power-of-ten prefix (:func:`velocity_unit_rad_s`; a revolution is one of the shaft
  after the gear 0x6091, the ring's, as drives that report in revolutions count them), fine
  enough (one unit at most :data:`MAX_VELOCITY_UNIT_RAD_S`). Some drives report only in
  rev/min; a wrong reading of which shaft turns is a factor of the gear ratio, which the
  velocity check against the positions catches at the first motion;
- the older factor group's position factor 0x6093 and velocity encoder factor 0x6094 at 1
  (numerator = divisor).

A drive without one of these objects reports in the default units. What no object shows (a
vendor's own scaling) the host sees at run time: the position actual internal value 0x6063 is
the encoder's own count, whatever the units, so each SYNC's change of the position actual
value 0x6064 must equal its change.
"""

from __future__ import annotations

import math
from fractions import Fraction

from ..errors import InputError

__all__ = [
    "ABORT_CONNECTION_QUICK_STOP", "CW_ENABLE_OPERATION", "CW_FAULT_RESET", "CW_QUICK_STOP",
    "CW_SHUTDOWN", "CW_SWITCH_ON", "DEVICE_TYPE_SERVO", "MODE_CST", "POLARITY_POSITION",
    "POLARITY_VELOCITY", "QUICK_STOP_HOLD", "RPDO1_BYTES", "SI_POSITION_INCREMENTS",
    "SI_VELOCITY_INCREMENTS_PER_S", "SUPPORTED_CST", "SW_INTERNAL_LIMIT",
    "SYNC_COB_ID", "TPDO1_BYTES", "TPDO2_BYTES", "axis_dictionary", "bus_bits_per_cycle",
    "MAX_VELOCITY_UNIT_RAD_S", "describe_si_unit", "gear_fraction", "max_rate_hz", "node_ids",
    "require_servo_axes", "state_name", "unit_problems", "velocity_unit_rad_s",
]

# Controlword commands (CiA 402, 0x6040).
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080
# Statusword bit 11 (0x6041): internal limit active (the states: state_name).
SW_INTERNAL_LIMIT = 1 << 11
# Modes and options.
MODE_CST = 10                   # 0x6060: cyclic synchronous torque
SUPPORTED_CST = 1 << 9          # 0x6502 bit of CST
QUICK_STOP_HOLD = 6             # 0x605A: stop on the quick-stop ramp and stay in QUICK STOP
                                #   ACTIVE (the ring is held still, not let go)
ABORT_CONNECTION_QUICK_STOP = 3  # 0x6007: communication error -> quick stop
DEVICE_TYPE_SERVO = 0x00020192  # 0x1000: CiA 402, servo drive
# Units (0x60A8 / 0x60A9: prefix, unit, time unit, 0 in bytes 3..0; CiA 402's unit codes).
SI_POSITION_INCREMENTS = 0x00B50000        # encoder increments
SI_VELOCITY_INCREMENTS_PER_S = 0x00B50300  # encoder increments per second
POLARITY_POSITION, POLARITY_VELOCITY = 0x80, 0x40  # 0x607E bits
#: The coarsest velocity unit the host flies on (rad/s per unit): 0.01 rev/min passes, 0.1
#: rev/min (0.0105 rad/s, the C7 check's own tolerance a tenth of it) does not.
MAX_VELOCITY_UNIT_RAD_S = 2e-3
_SI_UNITS = {0x00: "", 0x01: "m", 0x03: "s", 0x10: "rad", 0x41: "degree", 0x46: "h",
             0x47: "min", 0xB4: "revolution", 0xB5: "increments", 0xAC: "step"}
SYNC_COB_ID = 0x80
RPDO1_BYTES, TPDO1_BYTES, TPDO2_BYTES = 4, 8, 8

# The states of the CiA 402 state machine: (mask, value) of the statusword.
_STATES = (
    ("NOT READY TO SWITCH ON", 0x4F, 0x00), ("SWITCH ON DISABLED", 0x4F, 0x40),
    ("READY TO SWITCH ON", 0x6F, 0x21), ("SWITCHED ON", 0x6F, 0x23),
    ("OPERATION ENABLED", 0x6F, 0x27), ("QUICK STOP ACTIVE", 0x6F, 0x07),
    ("FAULT REACTION ACTIVE", 0x4F, 0x0F), ("FAULT", 0x4F, 0x08),
)


def node_ids(value, what: str) -> tuple[int, int, int]:
    """``value`` as three different CANopen node ids 1..127 (outer, middle, inner drives).

    Raises
    ------
    InputError
        ``what`` and the value, and what was expected.
    """
    try:
        ids = tuple(value)
        ok = len(ids) == 3 and len(set(ids)) == 3 and all(
            isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 127 for n in ids)
    except TypeError:
        ok = False
    if not ok:
        raise InputError(f"{what}: expected three different node ids 1..127 (outer, middle, "
                         "inner)")
    return ids


def require_servo_axes(machine, what: str) -> None:
    """Raise InputError unless every axis of ``machine`` is a current-commanded bldc-servo
    (what a CiA 402 drive in torque mode is)."""
    kinds = [s.actuator.type for s in machine.spheres]
    if any(k != "bldc-servo" for k in kinds):
        raise InputError(
            f"{what}: the machine's actuators are {', '.join(kinds)} (outer, middle, inner); a "
            "CiA 402 drive in cyclic synchronous torque mode is a current-commanded servo: "
            "expected 'bldc-servo' on every axis (e.g. --machine as-built-bldc)")


def state_name(statusword: int) -> str:
    """The CiA 402 state a statusword reports (``'UNKNOWN'`` for none)."""
    for name, mask, value in _STATES:
        if statusword & mask == value:
            return name
    return "UNKNOWN"


def gear_fraction(ratio: float) -> tuple[int, int]:
    """A gear ratio (motor turns per ring turn) as 0x6091's two u32 (motor revolutions,
    shaft revolutions), the nearest fraction with a denominator up to 1000."""
    f = Fraction(float(ratio)).limit_denominator(1000)
    return f.numerator, f.denominator


def describe_si_unit(value: int) -> str:
    """A CiA 402 SI unit (0x60A8, 0x60A9) in words, e.g. ``0xFFB44700`` -> ``"10^-1
    revolution/min"``."""
    prefix = (value >> 24) & 0xFF
    prefix = prefix - 256 if prefix > 127 else prefix
    unit, per = (value >> 16) & 0xFF, (value >> 8) & 0xFF
    text = _SI_UNITS.get(unit, f"unit 0x{unit:02X}") or "no unit"
    if per:
        text += "/" + _SI_UNITS.get(per, f"unit 0x{per:02X}")
    return (f"10^{prefix} " if prefix else "") + text


def velocity_unit_rad_s(value: int | None, inc_per_rad: float) -> float | None:
    """The ring's rate (rad/s) one unit of the velocity actual value stands for, from SI unit
    velocity 0x60A9 (None: the drive has none, increments per second); None for a unit the
    host does not read (not a rotation per second or minute)."""
    if value is None:
        return 1.0 / inc_per_rad
    prefix = (value >> 24) & 0xFF
    prefix = prefix - 256 if prefix > 127 else prefix
    unit, per, low = (value >> 16) & 0xFF, (value >> 8) & 0xFF, value & 0xFF
    angle = {0xB5: 1.0 / inc_per_rad, 0xB4: 2.0 * math.pi, 0x10: 1.0,
             0x41: math.pi / 180.0}.get(unit)
    per_s = {0x03: 1.0, 0x47: 60.0}.get(per)
    if angle is None or per_s is None or low != 0 or not -9 <= prefix <= 9:
        return None
    return angle * 10.0 ** prefix / per_s


def unit_problems(read, inc_per_rad: float) -> list[str]:
    """What makes a drive report in units other than the host's (module docstring), each as
    ``"object 0x....: value; expected ..."``; empty when none.

    ``read(index, subindex=None)`` returns the drive's value of an object (a variable, or a
    record's sub-index), or None for an object the drive does not have; ``inc_per_rad`` is
    the drive's increments per ring radian (0x608F and 0x6091).
    """
    problems = []
    polarity = read(0x607E)
    if polarity is not None and polarity & (POLARITY_POSITION | POLARITY_VELOCITY):
        reversed_ = " and ".join(what for bit, what in ((POLARITY_POSITION, "position"),
                                                          (POLARITY_VELOCITY, "velocity"))
                                 if polarity & bit)
        problems.append(
            f"polarity 0x607E = 0x{polarity:02X} reverses the reported {reversed_} against "
            "the torque; "
            "expected bits 6 and 7 clear (a motor's direction is the drive's motor setting, "
            "which turns torque and position together)")
    value = read(0x60A8)
    if value is not None and value != SI_POSITION_INCREMENTS:
        problems.append(f"SI unit position 0x60A8 = 0x{value:08X} ({describe_si_unit(value)}); "
                        f"expected 0x{SI_POSITION_INCREMENTS:08X} "
                        f"({describe_si_unit(SI_POSITION_INCREMENTS)})")
    value = read(0x60A9)
    scale = velocity_unit_rad_s(value, inc_per_rad)
    if value is not None and (scale is None or abs(scale) > MAX_VELOCITY_UNIT_RAD_S):
        why = ("not a rotation per second or minute" if scale is None else
               f"one unit is {abs(scale):.3g} rad/s, coarser than {MAX_VELOCITY_UNIT_RAD_S:g}")
        problems.append(f"SI unit velocity 0x60A9 = 0x{value:08X} ({describe_si_unit(value)}): "
                        f"{why}; expected increments/s (0x{SI_VELOCITY_INCREMENTS_PER_S:08X}) "
                        "or a finer unit, e.g. 10^-3 revolution/min (0xFDB44700)")
    for index, what in ((0x6093, "position factor"), (0x6094, "velocity encoder factor")):
        numerator = read(index, 1)
        divisor = read(index, 2) if numerator is not None else None
        if divisor is not None and numerator != divisor:
            problems.append(f"{what} 0x{index:04X} = {numerator}/{divisor}; expected 1 "
                            "(numerator = divisor: increments, not user units)")
    return problems


def _frame_bits(data_bytes: int) -> int:
    """Bits of a CAN 2.0A data frame with ``data_bytes`` bytes, worst-case bit stuffing
    (47 fixed bits; one stuff bit per 4 of the 34 + 8 n stuffable ones) and the 3-bit
    interframe space."""
    stuffable = 34 + 8 * data_bytes
    return 8 * data_bytes + 47 + (stuffable - 1) // 4


def bus_bits_per_cycle(n_axes: int = 3) -> int:
    """Bus bits one host tick takes: per axis RPDO1, TPDO1 and TPDO2, plus one SYNC."""
    per_axis = _frame_bits(RPDO1_BYTES) + _frame_bits(TPDO1_BYTES) + _frame_bits(TPDO2_BYTES)
    return n_axes * per_axis + _frame_bits(0)


def max_rate_hz(bitrate: int, *, n_axes: int = 3, max_load: float = 0.8) -> float:
    """The highest tick rate (Hz) at which the cyclic frames fill at most ``max_load`` of a
    bus of ``bitrate`` bit/s (the rest is room for SDO, EMCY and NMT traffic)."""
    return max_load * bitrate / bus_bits_per_cycle(n_axes)


def axis_dictionary():
    """The object dictionary of one axis: the CiA 301 and CiA 402 objects of the module
    docstring (a :class:`canopen.ObjectDictionary`)."""
    import canopen
    from canopen.objectdictionary import ODRecord, ODVariable
    from canopen.objectdictionary import datatypes as dt

    od = canopen.ObjectDictionary()

    def var(name, index, subindex, data_type, access, default=None):
        v = ODVariable(name, index, subindex)
        v.data_type, v.access_type, v.default = data_type, access, default
        return v

    def record(name, index, members, count=None):
        r = ODRecord(name, index)
        r.add_member(var("Highest sub-index supported", index, 0, dt.UNSIGNED8,
                         "ro" if count is None else "rw",
                         max(m[1] for m in members) if count is None else count))
        for sub_name, sub, data_type, access, default in members:
            r.add_member(var(sub_name, index, sub, data_type, access, default))
        od.add_object(r)

    for index, name, data_type, access, default in (
            (0x1000, "Device type", dt.UNSIGNED32, "ro", DEVICE_TYPE_SERVO),
            (0x1001, "Error register", dt.UNSIGNED8, "ro", 0),
            (0x1017, "Producer heartbeat time", dt.UNSIGNED16, "rw", 0),
            (0x6007, "Abort connection option code", dt.INTEGER16, "rw", 1),
            (0x603F, "Error code", dt.UNSIGNED16, "ro", 0),
            (0x6040, "Controlword", dt.UNSIGNED16, "rw", 0),
            (0x6041, "Statusword", dt.UNSIGNED16, "ro", 0),
            (0x605A, "Quick stop option code", dt.INTEGER16, "rw", 2),
            (0x6060, "Modes of operation", dt.INTEGER8, "rw", 0),
            (0x6061, "Modes of operation display", dt.INTEGER8, "ro", 0),
            (0x6063, "Position actual internal value", dt.INTEGER32, "ro", 0),
            (0x6064, "Position actual value", dt.INTEGER32, "ro", 0),
            (0x606C, "Velocity actual value", dt.INTEGER32, "ro", 0),
            (0x6071, "Target torque", dt.INTEGER16, "rw", 0),
            (0x6072, "Max torque", dt.UNSIGNED16, "rw", 1000),
            (0x6075, "Motor rated current", dt.UNSIGNED32, "rw", 0),
            (0x6076, "Motor rated torque", dt.UNSIGNED32, "rw", 0),
            (0x6077, "Torque actual value", dt.INTEGER16, "ro", 0),
            (0x6078, "Current actual value", dt.INTEGER16, "ro", 0),
            (0x607E, "Polarity", dt.UNSIGNED8, "rw", 0),
            (0x60A8, "SI unit position", dt.UNSIGNED32, "rw", SI_POSITION_INCREMENTS),
            (0x60A9, "SI unit velocity", dt.UNSIGNED32, "rw", SI_VELOCITY_INCREMENTS_PER_S),
            (0x6502, "Supported drive modes", dt.UNSIGNED32, "ro", 0)):
        od.add_object(var(name, index, 0, data_type, access, default))
    record("Position encoder resolution", 0x608F, [
        ("Encoder increments", 1, dt.UNSIGNED32, "rw", 1),
        ("Motor revolutions", 2, dt.UNSIGNED32, "rw", 1)])
    record("Gear ratio", 0x6091, [
        ("Motor revolutions", 1, dt.UNSIGNED32, "rw", 1),
        ("Shaft revolutions", 2, dt.UNSIGNED32, "rw", 1)])
    # (the older factor group: optional, and absent from drives that have 0x60A8 / 0x60A9)
    record("Position factor", 0x6093, [
        ("Numerator", 1, dt.UNSIGNED32, "rw", 1), ("Divisor", 2, dt.UNSIGNED32, "rw", 1)])
    record("Velocity encoder factor", 0x6094, [
        ("Numerator", 1, dt.UNSIGNED32, "rw", 1), ("Divisor", 2, dt.UNSIGNED32, "rw", 1)])
    for n in range(2):  # two receive and two transmit PDOs, CiA 301 layout
        for com, mapping, kind in ((0x1400 + n, 0x1600 + n, "RPDO"),
                                   (0x1800 + n, 0x1A00 + n, "TPDO")):
            record(f"{kind}{n + 1} communication parameter", com, [
                ("COB-ID", 1, dt.UNSIGNED32, "rw", 0x80000000),
                ("Transmission type", 2, dt.UNSIGNED8, "rw", 255),
                ("Inhibit time", 3, dt.UNSIGNED16, "rw", 0),
                ("Event timer", 5, dt.UNSIGNED16, "rw", 0)])
            record(f"{kind}{n + 1} mapping parameter", mapping,
                   [(f"Mapped object {k}", k, dt.UNSIGNED32, "rw", 0) for k in range(1, 9)],
                   count=0)  # sub-index 0 of a mapping: the number of mapped objects
    return od
