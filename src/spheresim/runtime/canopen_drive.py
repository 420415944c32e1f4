"""The CANopen drive: three CiA 402 servo drives (one per ring) in cyclic synchronous torque
mode, over python-can and the ``canopen`` library (``--drive canopen://INTERFACE/CHANNEL``).

Set-up (at open, over SDO, every answer checked; any mismatch is a :class:`~.drives.DriveError`
naming the node, the object and the values):

1. NMT pre-operational; device type 0x1000 must be a CiA 402 drive, 0x6502 must offer cyclic
   synchronous torque;
2. the drive's gear ratio 0x6091 must be the machine file's, and its rated torque over rated
   current (0x6076 / 0x6075) the machine's torque constant within 2 %: the machine description
   is what the controller was designed on, and a drive that disagrees with it would be driven
   wrong; its position must be reported in increments and its velocity in increments per
   second or a fine rotation per second or minute (e.g. 10^-3 rev/min), neither reversed
   (polarity 0x607E, SI units 0x60A8 / 0x60A9, the older factors 0x6093 /
   0x6094, each if the drive has it: :func:`~.cia402.unit_problems`), and it must have the
   position actual internal value 0x6063 (the encoder's own count, checked each SYNC below);
3. the drive's own torque limit 0x6072 is set to the machine's current limit (a second limit
   behind the host's command limiter); quick stop option code 0x605A = 6 (stop and hold);
   abort connection option code 0x6007 = 3 (a communication error is a quick stop); mode 0x6060
   = 10 (cyclic synchronous torque), each read back;
4. the PDOs of :mod:`.cia402` (RPDO1's event timer = ``command_deadline_ms``, the drive's own
   watchdog); a fault is reset once (starting a run is the operator's act), then the drive is
   switched on (SWITCHED ON: no torque yet, no deadline running while the loop starts); a
   drive found holding its ring in QUICK STOP ACTIVE (the last run's end) stays so, and one
   found enabled is quick-stopped, so no ring is let go before the loop drives it; NMT
   operational.

Each tick :meth:`write` sends RPDO1 to every drive (controlword *enable operation*, or
*shutdown* first from SWITCH ON DISABLED; target torque = the command, A, times the torque
constant, in per mille of the rated torque), then one SYNC; :meth:`brake` sends *quick stop*
instead. The drives answer each SYNC with TPDO1 and TPDO2, which the bus' listener thread
decodes into one snapshot per node.

Feedback is fresh (``ok``) when every node's two TPDOs came within ``timeout_s`` and answer a
SYNC at most ``max_sync_lag`` behind the last one sent (CAN keeps the order, so the k-th frame
of a COB-ID answers the k-th SYNC), and no COB-ID of ours came more often than SYNCs were sent
in the last ``max_sync_lag + 1`` cycles. CAN frames carry no sender: a frame more than SYNCs
sent is a second sender of that COB-ID (a forger, or a node with a clashing id), and the
feedback is not trusted until the bus is clean again (the supervisor e-stops after
``--drive-timeout-ms``). A position that jumps more than a quarter of a ring turn between two
frames is rejected (``position_jump``), so the unwrapped angle cannot be shifted by a forged
wrap of the 32-bit counter. A velocity that disagrees with the positions for
:data:`VELOCITY_MISMATCH_CYCLES` SYNCs (a drive reporting another unit than its 0x60A9 says,
or a revolution of the motor where the ring's was read) makes the feedback untrusted for the
rest of the run (``velocity_unit``), and so does a change of the position actual value that
differs from the encoder's own count (0x6063, in TPDO2) for :data:`POSITION_MISMATCH_CYCLES`
SYNCs (``position_unit``: a drive that scales or reverses its positions by a setting no unit
object shows, usually its velocity alike, which the velocity check cannot see).

Status (:data:`~.drives.STATUS_FAULT` etc.) from the statusword: fault or fault reaction ->
fault; operation enabled -> enabled; quick stop active -> braking; internal limit -> current
limit; and a drive that is not in OPERATION ENABLED although the host has asked for it for
``2 max_sync_lag + 4`` cycles stopped by itself (its quick-stop input, its deadline, its STO):
the e-stop-input bit, so the supervisor e-stops the whole machine.

The bus is a closed segment: anything on it can send any COB-ID. Rate: the cyclic frames of
three axes take :func:`~.cia402.bus_bits_per_cycle` bits per tick (about 1.1 ms at 1 Mbit/s), so
the loop rate is refused above :func:`~.cia402.max_rate_hz` (80 % bus load; 695 Hz at 1 Mbit/s).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from typing import NoReturn, cast
from urllib.parse import parse_qs, urlsplit

import numpy as np

from ..errors import InputError
from ..model.machine import Machine
from . import cia402
from .drives import (
    STATUS_BRAKING,
    STATUS_CURRENT_LIMIT,
    STATUS_ENABLED,
    STATUS_ESTOP_INPUT,
    STATUS_FAULT,
    Drive,
    DriveError,
    DriveFeedback,
)

__all__ = ["CanopenDrive", "parse_canopen_spec"]

# The drive reports what fails in its own errors; the library's log records are left to an
# application that configures logging (no last-resort printing of them on stderr).
logging.getLogger("canopen").addHandler(logging.NullHandler())

#: python-can interfaces the drive accepts (a real adapter, or the emulator's buses).
INTERFACES = ("socketcan", "pcan", "kvaser", "ixxat", "vector", "slcan", "virtual",
              "udp_multicast")
_QUARTER_TURN = 0.25
# SDO abort codes of an object the drive does not have (CiA 301): object, sub-index.
_NO_SUCH_OBJECT = (0x06020000, 0x06090011)
#: Consecutive SYNCs whose reported velocity disagrees with the positions (by more than
#: 0.1 rad/s + 20 %) that make a ``velocity_unit`` fault.
VELOCITY_MISMATCH_CYCLES = 25
#: Consecutive SYNCs whose change of the position actual value differs from the encoder's own
#: count (0x6063) that make a ``position_unit`` fault.
POSITION_MISMATCH_CYCLES = 3
# The PDO layouts this drive maps (cia402's table), little-endian as CANopen's.
_RPDO1 = struct.Struct("<Hh")   # controlword, target torque
_TPDO1 = struct.Struct("<Hih")  # statusword, position actual, current actual
_TPDO2 = struct.Struct("<ii")   # velocity actual, position actual internal value


def parse_canopen_spec(spec: str) -> dict:
    """``canopen://INTERFACE/CHANNEL[?nodes=1,2,3&bitrate=1000000]`` -> keyword arguments of
    :class:`CanopenDrive` (``interface``, ``channel``, ``node_ids``, ``bitrate``).

    Raises
    ------
    InputError
        Naming the part that is wrong and what was expected.
    """
    expected = ("expected canopen://INTERFACE/CHANNEL[?nodes=1,2,3&bitrate=1000000], e.g. "
                "canopen://socketcan/can0")
    parts = urlsplit(spec)
    channel = parts.path.lstrip("/")
    if parts.scheme != "canopen" or not parts.netloc or not channel:
        raise InputError(f"--drive {spec!r}: {expected}")
    if parts.netloc not in INTERFACES:
        raise InputError(f"--drive {spec!r}: interface {parts.netloc!r}; expected one of "
                         f"{', '.join(INTERFACES)}")
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - {"nodes", "bitrate"})
    if unknown:
        raise InputError(f"--drive {spec!r}: unknown option {unknown[0]!r}; expected nodes, "
                         "bitrate")
    out: dict = {"interface": parts.netloc, "channel": channel}
    if "nodes" in query:
        text = query["nodes"][-1]
        try:
            ids = tuple(int(n) for n in text.split(","))
        except ValueError:
            ids = ()
        out["node_ids"] = cia402.node_ids(ids, f"--drive {spec!r}: nodes={text!r}")
    if "bitrate" in query:
        text = query["bitrate"][-1]
        if not text.isdigit() or not 10_000 <= int(text) <= 1_000_000:
            raise InputError(f"--drive {spec!r}: bitrate={text!r}; expected 10000..1000000 "
                             "bit/s (CAN 2.0)")
        out["bitrate"] = int(text)
    return out


class _Node:
    """What the host knows of one drive."""

    def __init__(self, node, axis: int) -> None:
        self.node, self.axis = node, axis
        self.inc_per_rad = 1.0
        self.rad_s_per_velocity_unit = 1.0  # (0x60A9: increments/s, or a rotation per s or min)
        self.rated_torque_nm = 1.0
        self.rated_current_a = 1.0
        self.max_permille = 1000
        # the listener's snapshot: (host time, SYNC index, unwrapped position, statusword,
        # current permille) and (host time, SYNC index, velocity, encoder count 0x6063)
        self.tpdo1: tuple | None = None
        self.tpdo2: tuple | None = None
        self.raw_position: int | None = None
        self.position = 0
        self.seen: dict[int, int] = {}  # COB-ID -> the SYNC its last frame answered
        self.emcy_code = 0
        self.previous_position: tuple[int, int] = (-1, 0)  # (SYNC, position) before tpdo1's
        self.velocity_mismatches = 0  # consecutive; at VELOCITY_MISMATCH_CYCLES a fault
        self.internal: tuple[int, int] | None = None  # (SYNC, 0x6063) of the last TPDO2
        self.position_mismatches = 0  # consecutive; at POSITION_MISMATCH_CYCLES a fault


class CanopenDrive(Drive):
    """Three CiA 402 servo drives over CANopen (module docstring).

    Parameters
    ----------
    machine : Machine
        Its axes must be ``bldc-servo`` (the command is a current, A).
    interface, channel : str
        The python-can bus (:data:`INTERFACES`), e.g. ``"socketcan"``, ``"can0"``.
    node_ids : three ints
        Node ids of the outer, middle and inner drives.
    bitrate : int
        Bus bit rate (bit/s), for the adapter and the bus-load check.
    rate_hz : float
        The loop rate (one SYNC per tick); refused above :func:`~.cia402.max_rate_hz`.
    timeout_s, max_sync_lag : float, int
        Freshness of the feedback (:func:`~.drives.feedback_tolerances`).
    command_deadline_ms : int
        RPDO1's event timer: the drives quick-stop when no command came for this long.
    wait_s : float
        How long :meth:`read` may wait for the answers to the last SYNC (0: never block; a
        lock-step peer in tests uses a few ms).
    sdo_timeout_s : float
        How long one set-up request may wait for the drive's answer.

    Raises
    ------
    InputError
        A machine with other actuators, a bad node id or a rate the bus cannot carry.
    DriveError
        The bus cannot be opened, a drive does not answer or disagrees with the machine.
    """

    def __init__(self, machine: Machine, *, interface: str, channel: str,
                 node_ids=(1, 2, 3), bitrate: int = 1_000_000, rate_hz: float = 500.0,
                 timeout_s: float = 0.007, max_sync_lag: int = 3,
                 command_deadline_ms: int = 50, wait_s: float = 0.0,
                 sdo_timeout_s: float = 0.5) -> None:
        cia402.require_servo_axes(machine, f"--drive canopen://{interface}/{channel}")
        limit = cia402.max_rate_hz(bitrate)
        if not 0 < rate_hz <= limit:
            raise InputError(
                f"--rate-hz {rate_hz:g}: the CANopen drive's cyclic frames (three axes, "
                f"{cia402.bus_bits_per_cycle()} bits a tick) need "
                f"{100 * rate_hz / limit * 0.8:.0f} % of a {bitrate / 1e6:g} Mbit/s bus; "
                f"expected at most {math.floor(limit)} Hz (80 % load), e.g. --rate-hz 500")
        ids = cia402.node_ids(node_ids, f"node ids {node_ids!r}")
        if not 1 <= int(command_deadline_ms) <= 65535:
            raise InputError(f"command deadline {command_deadline_ms!r} ms; expected 1..65535")
        try:
            import canopen
        except ImportError:
            raise InputError("--drive canopen:// needs the canopen and python-can packages: "
                             "pip install 'spheresim[canopen]'") from None
        self.machine = machine
        self.timeout_s, self.max_sync_lag, self.wait_s = float(timeout_s), int(max_sync_lag), \
            float(wait_s)
        self.period_s = 1.0 / rate_hz  # the SYNC period (the positions' velocity check)
        self._kt = machine.motor_array("torque_constant")
        self._sync = 0
        self._enable_since: int | None = None
        self._lock = threading.Lock()
        self._answers = threading.Condition(self._lock)
        self._duplicate_at = -(1 << 30)
        self._answering = True
        self._t0 = time.perf_counter()
        self._last = DriveFeedback(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, False)
        self._closed = False
        self.counts = {"syncs": 0, "rpdo_sent": 0, "tpdo_received": 0, "send_errors": 0,
                       "stale_reads": 0}
        self.rejected: dict[str, int] = {}
        self.network = canopen.Network()
        try:
            self.network.connect(interface=interface, channel=channel, bitrate=bitrate,
                                 receive_own_messages=False)
        except Exception as exc:  # python-can raises per backend: CanError, OSError, ...
            raise DriveError(f"--drive canopen://{interface}/{channel}: cannot open the bus: "
                             f"{exc}") from exc
        # Only our nodes' frames reach this process: their SDO answers, TPDO1 and TPDO2,
        # EMCY and NMT error control (a SocketCAN adapter filters in the kernel, so a
        # babbling node elsewhere on the bus costs the loop's process nothing).
        bus = self.network.bus
        assert bus is not None  # (connected above)
        bus.set_filters([
            {"can_id": base + nid, "can_mask": 0x7FF, "extended": False}
            for nid in ids for base in (0x580, 0x180, 0x280, 0x80, 0x700)])
        self.nodes: list[_Node] = []
        self._rpdo: list = []  # each node's RPDO1 map, in node order
        try:
            for axis, nid in enumerate(ids):
                node = canopen.BaseNode402(int(nid), cia402.axis_dictionary())
                node.sdo.RESPONSE_TIMEOUT = float(sdo_timeout_s)
                node.sdo.MAX_RETRIES = 1  # one attempt (the library counts attempts)
                self.network.add_node(node)
                self.nodes.append(_Node(node, axis))
            for n in self.nodes:
                self._set_up(n, command_deadline_ms)
            for n in self.nodes:  # each of ours (a broadcast would start any node on the bus)
                n.node.nmt.state = "OPERATIONAL"
        except BaseException:
            self.network.disconnect()
            raise

    # -- set-up ----------------------------------------------------------------------------
    def _sdo(self, n: _Node, index: int, sub: int | None = None, value: int | None = None):
        """Read (``value`` None) or write-and-read-back one object of node ``n``."""
        from canopen.sdo.exceptions import SdoCommunicationError, SdoError

        obj = n.node.sdo[index] if sub is None else n.node.sdo[index][sub]
        name = f"0x{index:04X}" + ("" if sub is None else f":{sub}")
        try:
            if value is not None:
                obj.raw = value
            got = obj.raw
        except SdoCommunicationError as exc:
            raise DriveError(f"CANopen node {n.node.id} ({self._axis_name(n)} ring): object "
                             f"{name}: {exc} (expected a drive with node id {n.node.id} on "
                             "this bus, powered, at the bus' bit rate)") from exc
        except SdoError as exc:
            raise DriveError(f"CANopen node {n.node.id} ({self._axis_name(n)} ring): object "
                             f"{name}: {exc}") from exc
        if value is not None and got != value:
            raise DriveError(f"CANopen node {n.node.id}: object {name} reads back {got}, "
                             f"written {value}")
        return got

    def _sdo_optional(self, n: _Node, index: int, sub: int | None = None) -> int | None:
        """Read an optional object of node ``n``: None when the drive does not have it."""
        from canopen.sdo.exceptions import SdoAbortedError

        try:
            return self._sdo(n, index, sub)
        except DriveError as exc:
            cause = exc.__cause__
            if isinstance(cause, SdoAbortedError) and cause.code in _NO_SUCH_OBJECT:
                return None
            raise

    @staticmethod
    def _axis_name(n: _Node) -> str:
        return ("outer", "middle", "inner")[n.axis]

    def _refuse(self, n: _Node, what: str) -> NoReturn:
        raise DriveError(f"CANopen node {n.node.id} ({self._axis_name(n)} ring): {what}")

    def _set_up(self, n: _Node, deadline_ms: int) -> None:
        node, j, m = n.node, n.axis, self.machine
        node.nmt.state = "PRE-OPERATIONAL"
        device = self._sdo(n, 0x1000)
        if device & 0xFFFF != cia402.DEVICE_TYPE_SERVO & 0xFFFF:
            self._refuse(n, f"device type 0x{device:08X} is not a CiA 402 drive (0x....0192)")
        if not self._sdo(n, 0x6502) & cia402.SUPPORTED_CST:
            self._refuse(n, "does not offer cyclic synchronous torque mode (0x6502 bit 9)")
        motor_revs, shaft_revs = self._sdo(n, 0x6091, 1), self._sdo(n, 0x6091, 2)
        gear = m.gear_ratios[j]
        if shaft_revs == 0 or abs(motor_revs / shaft_revs - gear) > 1e-6 * gear:
            self._refuse(n, f"gear ratio 0x6091 = {motor_revs}/{shaft_revs}; the machine file's "
                            f"is {gear:g} motor turns per ring turn")
        increments, revs = self._sdo(n, 0x608F, 1), self._sdo(n, 0x608F, 2)
        if increments == 0 or revs == 0:
            self._refuse(n, f"encoder resolution 0x608F = {increments}/{revs}")
        n.inc_per_rad = increments / revs * gear / (2 * math.pi)
        # The positions are taken in increments and the velocities in the unit 0x60A9 names:
        # a drive set otherwise (or reversed) would be flown on wrong angles, and the velocity
        # check (C7) cannot see a position and velocity that are wrong alike.
        problems = cia402.unit_problems(lambda *obj: self._sdo_optional(n, *obj),
                                        n.inc_per_rad)
        if problems:
            self._refuse(n, "; ".join(problems))
        unit = self._sdo_optional(n, 0x60A9)
        scale = cia402.velocity_unit_rad_s(unit, n.inc_per_rad)
        if scale is None:  # (unit_problems refuses it first)
            self._refuse(n, f"SI unit velocity 0x60A9 = {unit!r} cannot be read")
        n.rad_s_per_velocity_unit = float(scale)
        if self._sdo_optional(n, 0x6063) is None:
            self._refuse(n, "has no position actual internal value 0x6063; expected a CiA 402 "
                            "drive with it (the encoder's own count: the host compares the "
                            "position's change with it each SYNC, to see a scaling no unit "
                            "object shows)")
        rated_ma, rated_mnm = self._sdo(n, 0x6075), self._sdo(n, 0x6076)
        kt = self._kt[j]
        if rated_ma == 0 or abs(rated_mnm / rated_ma - kt) > 0.02 * kt:
            self._refuse(n, f"rated torque / rated current (0x6076 / 0x6075) = {rated_mnm} "
                            f"mN·m / {rated_ma} mA; "
                            f"the machine file's torque constant is {kt:g} N·m/A (within 2 %)")
        n.rated_torque_nm, n.rated_current_a = rated_mnm / 1000.0, rated_ma / 1000.0
        limit_nm = m.ring_torque_limit[j] / m.gear_ratios[j]  # at the motor shaft
        # (within int16: the target torque 0x6071 is one)
        n.max_permille = min(32767, int(1000.0 * limit_nm / n.rated_torque_nm))
        self._sdo(n, 0x6072, value=n.max_permille)
        self._sdo(n, 0x605A, value=cia402.QUICK_STOP_HOLD)
        self._sdo(n, 0x6007, value=cia402.ABORT_CONNECTION_QUICK_STOP)
        self._sdo(n, 0x6071, value=0)
        self._sdo(n, 0x6060, value=cia402.MODE_CST)
        if self._sdo(n, 0x6061) != cia402.MODE_CST:
            self._refuse(n, "mode of operation display 0x6061 is not 10 (cyclic synchronous "
                            "torque)")
        from canopen.sdo.exceptions import SdoError

        try:
            self._map_pdos(n, deadline_ms)
        except SdoError as exc:
            self._refuse(n, f"PDO configuration refused: {exc}")
        state = cia402.state_name(self._sdo(n, 0x6041))
        if state == "OPERATION ENABLED":  # driven by something else until now: stop it
            self._sdo_controlword(n, cia402.CW_QUICK_STOP)
            state = cia402.state_name(self._sdo(n, 0x6041))
        if state == "QUICK STOP ACTIVE":
            # Holding its ring still (the last run's end, a lost host): it stays so, and the
            # first command enables it from there (CiA 402 transition 16), so the ring is
            # never let go in between. (Shutdown is no transition from here.)
            return
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            self._sdo_controlword(n, 0)
            self._sdo_controlword(n, cia402.CW_FAULT_RESET)
        # Switched on, not enabled: the first command enables (no torque, and no command
        # deadline running, until the loop drives).
        for cw, want in ((cia402.CW_SHUTDOWN, "READY TO SWITCH ON"),
                         (cia402.CW_SWITCH_ON, "SWITCHED ON")):
            self._sdo_controlword(n, cw)
            state = cia402.state_name(self._sdo(n, 0x6041))
            if state != want:
                code = self._sdo(n, 0x603F)
                self._refuse(n, f"controlword 0x{cw:04X} left the drive in {state} (expected "
                                f"{want}; error code 0x603F = 0x{code:04X})")

    def _sdo_controlword(self, n: _Node, cw: int) -> None:
        from canopen.sdo.exceptions import SdoError

        try:
            n.node.sdo[0x6040].raw = cw
        except SdoError as exc:
            self._refuse(n, f"controlword 0x6040 = 0x{cw:04X}: {exc}")

    def _map_pdos(self, n: _Node, deadline_ms: int) -> None:
        node, nid = n.node, n.node.id
        node.rpdo.read()
        node.tpdo.read()
        layout = ((node.rpdo[1], 0x200, (0x6040, 0x6071), deadline_ms),
                  (node.tpdo[1], 0x180, (0x6041, 0x6064, 0x6078), None),
                  (node.tpdo[2], 0x280, (0x606C, 0x6063), None))
        for pdo_map in list(node.rpdo.values()) + list(node.tpdo.values()):
            if all(pdo_map is not used for used, *_ in layout):
                pdo_map.enabled = False
                pdo_map.save()
        for pdo_map, base, objects, event_timer in layout:
            pdo_map.clear()
            for index in objects:
                pdo_map.add_variable(index)
            pdo_map.cob_id, pdo_map.trans_type, pdo_map.enabled = base + nid, 1, True
            pdo_map.event_timer = event_timer
            pdo_map.save()
        node.tpdo[1].add_callback(lambda m, n=n: self._on_tpdo1(n, m))
        node.tpdo[2].add_callback(lambda m, n=n: self._on_tpdo2(n, m))
        node.emcy.add_callback(lambda e, n=n: self._on_emcy(n, e))
        self._rpdo.append(node.rpdo[1])

    # -- the listener thread ---------------------------------------------------------------
    def _count(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _frame(self, n: _Node, pdo_map, size: int) -> int | None:
        """Common checks of a TPDO: its size, and no more frames of its COB-ID than SYNCs
        sent. Returns the SYNC it answers (CAN keeps the order: the k-th frame answers the
        k-th SYNC; answers more than ``max_sync_lag + 1`` SYNCs overdue are written off), or
        None for a rejected frame."""
        self.counts["tpdo_received"] += 1
        if len(pdo_map.data) != size:
            self._count("size")
            return None
        cob = pdo_map.cob_id
        answered = max(n.seen.get(cob, 0), self._sync - self.max_sync_lag - 1)
        if answered >= self._sync:
            # One frame more than SYNCs sent: a second sender of this COB-ID.
            self._count("duplicate")
            self._duplicate_at = self._sync
            return None
        n.seen[cob] = answered + 1
        return answered + 1

    def _on_tpdo1(self, n: _Node, pdo_map) -> None:
        with self._lock:
            sync = self._frame(n, pdo_map, cia402.TPDO1_BYTES)
            if sync is None:
                return
            status, raw, current = _TPDO1.unpack_from(pdo_map.data)
            if n.raw_position is not None:
                delta = ((raw - n.raw_position + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
                if abs(delta) > _QUARTER_TURN * 2 * math.pi * n.inc_per_rad:
                    self._count("position_jump")
                    return
                n.position += delta
            else:
                n.position = raw
            n.raw_position = raw
            if n.tpdo1 is not None:
                n.previous_position = (n.tpdo1[1], n.tpdo1[2])
            n.tpdo1 = (time.perf_counter(), sync, n.position, status, current)
            self._answers.notify_all()

    def _on_tpdo2(self, n: _Node, pdo_map) -> None:
        with self._lock:
            sync = self._frame(n, pdo_map, cia402.TPDO2_BYTES)
            if sync is None:
                return
            velocity, internal = _TPDO2.unpack_from(pdo_map.data)
            n.tpdo2 = (time.perf_counter(), sync, velocity, internal)
            self._check_velocity(n, sync, velocity)
            self._check_position_unit(n, sync, internal)
            self._answers.notify_all()

    def _check_position_unit(self, n: _Node, sync: int, internal: int) -> None:
        """The position actual value's change over the last SYNC against the encoder's own
        count (0x6063, in increments whatever units or polarity the drive reports in): a
        drive scaling its positions by a setting no unit object shows makes the feedback
        untrusted for the rest of the run (``position_unit``; the supervisor e-stops) after
        :data:`POSITION_MISMATCH_CYCLES` consecutive mismatches."""
        last, n.internal = n.internal, (sync, internal)
        if n.position_mismatches >= POSITION_MISMATCH_CYCLES:
            return  # latched: the drive's set-up must change, and the run restart
        if (last is None or last[0] != sync - 1 or n.tpdo1 is None or n.tpdo1[1] != sync
                or n.previous_position[0] != sync - 1):
            return
        counted = ((internal - last[1] + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        reported = n.tpdo1[2] - n.previous_position[1]
        if abs(reported - counted) > 1:  # (one increment: a user unit's rounding)
            n.position_mismatches += 1
            if n.position_mismatches == POSITION_MISMATCH_CYCLES:
                self._count("position_unit")
        else:
            n.position_mismatches = 0

    def _check_velocity(self, n: _Node, sync: int, velocity: int) -> None:
        """The reported velocity against the positions of this SYNC and the one before
        (over the nominal period): a velocity in another unit than the one assumed
        (increments per second) makes the feedback untrusted for the rest of the run
        (``velocity_unit``; the supervisor e-stops), after :data:`VELOCITY_MISMATCH_CYCLES`
        consecutive mismatches (one late tick is none)."""
        if n.velocity_mismatches >= VELOCITY_MISMATCH_CYCLES:
            return  # latched: the drive's set-up must change, and the run restart
        if n.tpdo1 is None or n.tpdo1[1] != sync or n.previous_position[0] != sync - 1:
            return
        from_positions = (n.tpdo1[2] - n.previous_position[1]) / self.period_s / n.inc_per_rad
        reported = velocity * n.rad_s_per_velocity_unit
        if abs(reported - from_positions) > 0.1 + 0.2 * abs(from_positions):
            n.velocity_mismatches += 1
            if n.velocity_mismatches == VELOCITY_MISMATCH_CYCLES:
                self._count("velocity_unit")
        else:
            n.velocity_mismatches = 0

    def _on_emcy(self, n: _Node, emcy) -> None:
        with self._lock:
            n.emcy_code = int(emcy.code)

    # -- the loop's side -------------------------------------------------------------------
    def _send(self, cw: int, torque_nm) -> None:
        for n, pdo_map in zip(self.nodes, self._rpdo, strict=True):
            c = cw
            if cw == cia402.CW_ENABLE_OPERATION and n.tpdo1 is not None and \
                    cia402.state_name(n.tpdo1[3]) == "SWITCH ON DISABLED":
                c = cia402.CW_SHUTDOWN  # enabling from there goes through READY TO SWITCH ON
            permille = 0.0 if c != cia402.CW_ENABLE_OPERATION else \
                1000.0 * torque_nm[n.axis] / n.rated_torque_nm
            tq = int(max(-n.max_permille, min(n.max_permille, round(permille))))
            try:
                # Packed here, not through the map's variables: the layout is the one this
                # drive mapped (cia402), and the library's per-variable encoding took 40 % of
                # a write (measured on the virtual bus).
                self.network.send_message(pdo_map.cob_id, _RPDO1.pack(c, tq))
                self.counts["rpdo_sent"] += 1
            except Exception:  # a full transmit queue, a bus-off adapter: counted, and the
                self.counts["send_errors"] += 1  # feedback goes stale -> the supervisor acts
        with self._lock:
            self._sync += 1
            if cw != cia402.CW_ENABLE_OPERATION:
                self._enable_since = None
            elif self._enable_since is None:
                self._enable_since = self._sync
        try:
            self.network.sync.transmit()
            self.counts["syncs"] += 1
        except Exception:
            self.counts["send_errors"] += 1

    def write(self, v_cmd) -> None:
        """Send three current demands (A, outer, middle, inner; the servo machine's command)
        as target torques, then SYNC."""
        i = np.asarray(v_cmd, dtype=float).reshape(3)
        self._send(cia402.CW_ENABLE_OPERATION, np.where(np.isfinite(i), i, 0.0) * self._kt)

    def brake(self) -> None:
        """Quick stop on every drive (each stops its ring within its limits and holds it)."""
        self._send(cia402.CW_QUICK_STOP, np.zeros(3))

    def _complete(self, oldest: int) -> bool:
        return all(n.tpdo1 is not None and n.tpdo2 is not None and n.tpdo1[1] >= oldest
                   and n.tpdo2[1] >= oldest for n in self.nodes)

    def read(self) -> DriveFeedback:
        """The latest sensor values (module docstring: when they are fresh)."""
        with self._lock:
            if self.wait_s > 0 and self._sync > 0:
                if self._answering:
                    end = time.perf_counter() + self.wait_s
                    while not self._complete(self._sync):
                        left = end - time.perf_counter()
                        if left <= 0 or not self._answers.wait(left):
                            break
                # After a wait in vain, wait again only once a read finds the answers there
                # (a silent bus would make every read wait the whole wait_s).
                self._answering = self._complete(self._sync)
            now = time.perf_counter()
            oldest = self._sync - self.max_sync_lag
            fresh = False
            if self._complete(-(1 << 30)):  # every node has answered at least once
                rows = [(n, cast(tuple, n.tpdo1), cast(tuple, n.tpdo2)) for n in self.nodes]
                fresh = (self._complete(oldest)
                         and self._sync - self._duplicate_at > self.max_sync_lag
                         # rates in an unknown unit: the controller would be blind (parking
                         # on them ran 2.5 s before a tracking error stopped it)
                         and all(n.velocity_mismatches < VELOCITY_MISMATCH_CYCLES
                                 and n.position_mismatches < POSITION_MISMATCH_CYCLES
                                 for n in self.nodes)
                         and all(now - t1[0] <= self.timeout_s and now - t2[0] <= self.timeout_s
                                 for _, t1, t2 in rows))
                self._last = self._snapshot(rows)
            status = self._status()
        if not fresh:
            self.counts["stale_reads"] += 1
        last = self._last
        return DriveFeedback(last.angles, last.rates, last.currents, last.t_s, bool(fresh),
                             status)

    def _snapshot(self, rows) -> DriveFeedback:
        """Each node's latest TPDOs in SI units: angles (rad, unwrapped), rates (rad/s),
        currents (A)."""
        angles = np.array([t1[2] / n.inc_per_rad for n, t1, _ in rows])
        rates = np.array([t2[2] * n.rad_s_per_velocity_unit for n, _, t2 in rows])
        currents = np.array([t1[4] / 1000.0 * n.rated_current_a for n, t1, _ in rows])
        t = max(t1[0] for _, t1, _ in rows) - self._t0
        return DriveFeedback(angles, rates, currents, t, True)

    def _status(self) -> int:
        status = 0
        for n in self.nodes:
            if n.tpdo1 is None:
                continue
            sw, sync = n.tpdo1[3], n.tpdo1[1]
            state = cia402.state_name(sw)
            if state in ("FAULT", "FAULT REACTION ACTIVE"):
                status |= STATUS_FAULT
            elif state == "OPERATION ENABLED":
                status |= STATUS_ENABLED
            elif state == "QUICK STOP ACTIVE":
                status |= STATUS_BRAKING
            if sw & cia402.SW_INTERNAL_LIMIT:
                status |= STATUS_CURRENT_LIMIT
            if (state != "OPERATION ENABLED" and self._enable_since is not None
                    and sync >= self._enable_since + 2 * self.max_sync_lag + 4):
                status |= STATUS_ESTOP_INPUT  # it stopped by itself while asked to drive
        return status

    def close(self) -> None:
        """Quick stop, NMT pre-operational, leave the bus (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.brake()
            for n in self.nodes:
                n.node.nmt.state = "PRE-OPERATIONAL"
        finally:
            self.network.disconnect()

    @property
    def stats(self) -> dict:
        """Counters for the run report."""
        with self._lock:
            return {"kind": "canopen", **self.counts, "rejected": dict(self.rejected),
                    "emcy": {str(n.node.id): f"0x{n.emcy_code:04X}" for n in self.nodes
                             if n.emcy_code}}
