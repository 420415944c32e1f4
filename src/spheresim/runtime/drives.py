"""Drives: what the loop writes motor commands to and reads the machine's sensors from.

Interface
---------
A drive has ``write(v_cmd)`` (three motor voltages, V, joint order outer, middle, inner),
``read() -> DriveFeedback`` (encoder angles, rates, motor currents, a time stamp, ``ok``),
``tick(t_s)`` (the loop's time has advanced to ``t_s``: a simulated drive integrates its machine
up to it; hardware ignores it), ``brake()`` and ``close()``. :class:`SimDrive` simulates the
nonlinear machine with its motors (:class:`~spheresim.model.kernel.FastPlant`);
:class:`UdpMotorDrive` talks to real motor controllers over UDP with the protocol below;
:class:`LoopbackMotorController` is a simulated peer for tests.

Motor-controller protocol, version 1
------------------------------------
UDP datagrams, one per message, **little-endian**, no padding. One controller endpoint serves the
three axes (outer, middle, inner). CRC32 is the IEEE 802.3 CRC (``zlib.crc32``) of every byte
before it. A receiver drops (and counts) a datagram whose size, magic, version or CRC is wrong.

Command, host -> controller (32 bytes, ``struct`` format ``<4sBBHII3fI``):

======  ====  ========================================================================
offset  size  field
======  ====  ========================================================================
0       4     magic ``b"SPHC"``
4       1     version = 1
5       1     mode: 0 = voltage (V), 1 = torque (N·m at the motor shaft), 2 = brake
              (commands ignored; the controller brakes the motors: shorted windings with
              the braking current held within its current limit, or its brake)
6       2     flags, reserved = 0
8       4     sequence number (uint32, +1 per command, wraps)
12      4     host time, µs (uint32, wraps; informational)
16      12    three float32 commands (outer, middle, inner), in the unit of the mode
28      4     CRC32 of bytes 0..27
======  ====  ========================================================================

Feedback, controller -> host, one per command received (68 bytes, ``<4sBBHII3d3f3fI``):

======  ====  ========================================================================
offset  size  field
======  ====  ========================================================================
0       4     magic ``b"SPHF"``
4       1     version = 1
5       1     reserved = 0
6       2     status flags (uint16): bit 0 enabled, 1 fault, 2 braking, 3 command watchdog
              tripped, 4 current limit active, 5 e-stop input active
8       4     sequence echo: the sequence number of the last command applied
12      4     controller time, µs (uint32, wraps)
16      24    three float64 encoder angles, rad, multi-turn (unwrapped)
40      12    three float32 rates, rad/s
52      12    three float32 motor currents, A
64      4     CRC32 of bytes 0..63
======  ====  ========================================================================

Rules: the controller applies the newest valid command and answers each with a feedback
packet, from the address and port the host sends to. It must brake by itself when no valid
command came for its *command watchdog* time (50 ms suggested), so a dead host stops the
machine.

Who may answer: the host's socket is bound to one local address (``127.0.0.1`` for a
controller on loopback, else the address of the interface towards the controller, or
``bind_host``) and *connected* to the controller's address, so the kernel delivers datagrams
from that exact address and port only (127.0.0.2 is not 127.0.0.1); the host checks the
sender again and counts others as ``wrong_sender``. A controller that is not on a loopback
address needs ``allow_remote=True`` (``--allow-remote``). The sequence echo must lie in the
window ``[last_sent - max_sequence_lag, last_sent]`` (mod 2^32; else ``sequence_window``) and
must not be older than the last echo accepted (else ``old_sequence``), so a forged packet
with a sequence number far ahead cannot lock out the genuine feedback. At most
:data:`MAX_FEEDBACK_PER_READ` datagrams are read per tick.

Timing: the host counts the feedback as fresh (``ok=True``) when a valid packet arrived within
``timeout_s`` and echoes a sequence number at most ``max_sequence_lag`` behind the last one
sent; otherwise ``read()`` returns the last values with ``ok=False``.
:func:`feedback_tolerances` derives both from a jitter tolerance (how late a controller may
answer, ``--drive-jitter-ms``). The supervisor e-stops after ``drive_timeout_s``
(``--drive-timeout-ms``) without fresh feedback, and on the e-stop-input bit; the fault bit
latches a fault (park). Angles are float64 because they are unwrapped and grow without bound
over a long session.
"""

from __future__ import annotations

import ipaddress
import math
import select
import socket
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError, SpheresimError
from ..model.kernel import FastPlant
from ..model.machine import Machine
from . import rtcore

__all__ = [
    "COMMAND_FORMAT", "COMMAND_MAGIC", "COMMAND_SIZE", "FEEDBACK_FORMAT", "FEEDBACK_MAGIC",
    "FEEDBACK_SIZE", "MODE_BRAKE", "MODE_TORQUE", "MODE_VOLTAGE", "PROTOCOL_VERSION",
    "STATUS_BRAKING", "STATUS_CURRENT_LIMIT", "STATUS_ENABLED", "STATUS_ESTOP_INPUT",
    "STATUS_FAULT", "STATUS_WATCHDOG", "Drive", "DriveError", "DriveFeedback",
    "LoopbackMotorController", "MAX_FEEDBACK_PER_READ", "SimDrive", "UdpMotorDrive",
    "SERVO_BRAKE_FULL_AT_RAD_S", "decode_command", "decode_feedback", "encode_command",
    "encode_feedback", "feedback_tolerances", "servo_brake_current",
]

PROTOCOL_VERSION = 1
COMMAND_MAGIC = b"SPHC"
FEEDBACK_MAGIC = b"SPHF"
COMMAND_FORMAT = "<4sBBHII3f"
FEEDBACK_FORMAT = "<4sBBHII3d3f3f"
COMMAND_SIZE = struct.calcsize(COMMAND_FORMAT) + 4
FEEDBACK_SIZE = struct.calcsize(FEEDBACK_FORMAT) + 4
MODE_VOLTAGE, MODE_TORQUE, MODE_BRAKE = 0, 1, 2
STATUS_ENABLED = 1 << 0
STATUS_FAULT = 1 << 1
STATUS_BRAKING = 1 << 2
STATUS_WATCHDOG = 1 << 3
STATUS_CURRENT_LIMIT = 1 << 4
STATUS_ESTOP_INPUT = 1 << 5
_U32 = 0xFFFFFFFF
#: Feedback datagrams one :meth:`UdpMotorDrive.read` takes from the socket at most.
MAX_FEEDBACK_PER_READ = 64


class DriveError(SpheresimError, RuntimeError):
    """A drive that cannot be opened or used."""


@dataclass(frozen=True)
class DriveFeedback:
    """Sensors of the machine at one instant.

    Attributes
    ----------
    angles : (3,) array
        Encoder angles, rad, unwrapped.
    rates : (3,) array
        Ring rates, rad/s.
    currents : (3,) array
        Motor currents, A.
    t_s : float
        Time of the measurement (s; the loop's time for the simulated drive, the host's
        monotonic clock for the UDP drive).
    ok : bool
        Whether the values are fresh and valid.
    status : int
        Drive status flags (``STATUS_*``), 0 if the drive has none.
    """

    angles: np.ndarray
    rates: np.ndarray
    currents: np.ndarray
    t_s: float
    ok: bool
    status: int = 0


class Drive:
    """Base class of the drives (the interface of the module docstring)."""

    def tick(self, t_s: float) -> None:
        """The loop's time is now ``t_s`` (s)."""

    def between_ticks(self, t_next_s: float) -> None:
        """After the tick's command, in the period's slack: the next tick is due at
        ``t_next_s`` (s). A real drive has nothing to do; the simulated one moves its machine
        there (what a real machine does by itself between two ticks)."""

    def write(self, v_cmd: np.ndarray) -> None:  # pragma: no cover - interface
        """Send three motor voltages (V, outer, middle, inner)."""
        raise NotImplementedError

    def read(self) -> DriveFeedback:  # pragma: no cover - interface
        """The latest sensor values."""
        raise NotImplementedError

    def brake(self) -> None:
        """Stop driving: zero voltage (a DC motor then brakes through its winding)."""
        self.write(np.zeros(3))

    def close(self) -> None:
        """Release the drive (idempotent)."""

    @property
    def stats(self) -> dict:
        """Counters for the run report."""
        return {}


#: Ring rate (rad/s) at which a servo's braking loop gives its whole braking current.
SERVO_BRAKE_FULL_AT_RAD_S = 0.2


def servo_brake_current(qd_rad_s: np.ndarray, full_a: np.ndarray) -> np.ndarray:
    """The current demand (A) of a servo drive braking its ring to rest and holding it there
    (a speed loop onto zero, CiA 402 quick stop): opposite to the rate, proportional to it,
    at most ``full_a``; full at :data:`SERVO_BRAKE_FULL_AT_RAD_S`. (A zero current would let a
    servo's ring coast, where a DC motor's shorted winding brakes.)"""
    return -np.clip(np.asarray(qd_rad_s) / SERVO_BRAKE_FULL_AT_RAD_S * full_a, -full_a, full_a)


def _vec3_or_raise(name: str, v) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise InputError(f"{name}: expected 3 values (outer, middle, inner), got shape {a.shape}")
    return a


# ---------------------------------------------------------------------------------------------
# the simulated drive
# ---------------------------------------------------------------------------------------------
class SimDrive(Drive):
    """The nonlinear machine with its motors, simulated (compiled RK4 of the full plant).

    Parameters
    ----------
    machine : Machine
    q0, qd0 : (3,) arrays, optional
        Initial angles (rad, unwrapped) and rates (rad/s); at rest at home by default.
    max_step_s : float
        Largest integration step (s). 0.25 ms (four RK4 steps per 1 kHz tick) keeps the motor's
        ideal current limiter within 4 % (the as-built motors' electrical time constant ``L/R``
        is 1.1 ms).

    Notes
    -----
    ``tick(t)`` integrates from the previous tick's time to ``t`` under the voltage written
    last (the drive's zero-order hold), so skipped ticks of a late loop are simulated too. The
    sensors are ideal.

    ``brake()`` is the drive's braking mode: zero volts, except where a shorted winding of a
    turning motor would carry more than the safety current limit (the torque limit over
    ``Kt``); there the drive's current loop holds the braking current at that limit (at every
    integration step, with the exact response of the winding). Plain zero volts stopped a ring
    with 6 % more than the torque limit in the tests. A servo axis (``bldc-servo``) brakes with
    :func:`servo_brake_current` within the limiter's current (a zero current would let it
    coast).
    """

    def __init__(self, machine: Machine, *, q0=None, qd0=None, max_step_s: float = 2.5e-4,
                 coupled: bool = True) -> None:
        self.plant = FastPlant.from_machine(machine, coupled=coupled)
        self.x = np.zeros(9)
        if q0 is not None:
            self.x[0:3] = _vec3_or_raise("q0", q0)
        if qd0 is not None:
            self.x[3:6] = _vec3_or_raise("qd0", qd0)
        self.max_step_s = float(max_step_s)
        self._v = np.zeros(3)
        self._t: float | None = None
        self.writes = 0
        self.brakes = 0
        self._braking = False
        from .limits import SafetyLimits

        self._brake_limits = SafetyLimits.from_machine(machine)
        self._brake_limiters: dict = {}
        self._work = np.zeros((5, 9))  # the compiled RK4's work arrays
        self.plant.step(self.x, self._v, 1e-4, 1)  # compile / warm up
        rtcore.sim_advance(self.x.copy(), self._v, self.plant.params, 1e-4, self.max_step_s,
                           self._work)

    def tick(self, t_s: float) -> None:
        """The loop's time has advanced to ``t_s`` (s)."""
        if self._t is None:
            self._t = float(t_s)
            return
        dt = float(t_s) - self._t
        if dt <= 0:
            return
        if not self._braking:  # compiled, in place (the state array stays the same object)
            rtcore.sim_advance(self.x, self._v, self.plant.params, dt, self.max_step_s,
                               self._work)
        else:
            n = max(1, int(math.ceil(dt / self.max_step_s - 1e-9)))
            h = dt / n
            lim = self._brake_limiter(h)
            servo = self._brake_limits.servo
            full = self._brake_limits.current_A * self._brake_limits.current_margin
            for _ in range(n):
                x = self.x
                self._v = lim.limit((0.0, 0.0, 0.0), x[0:3], x[3:6], x[6:9])
                if servo.any():
                    self._v[servo] = servo_brake_current(x[3:6], full)[servo]
                x[:] = self.plant.step(x, self._v, h, 1)
        self._t = float(t_s)

    def between_ticks(self, t_next_s: float) -> None:
        """Move the machine to the next tick's time ``t_next_s`` (s) under the command just
        written, in the loop's slack: the next :meth:`tick` then has only what a late tick
        adds to integrate (nothing, on time). The motion is the same as :meth:`tick`'s at the
        next tick, integrated earlier: the feedback at ``t_next_s`` is the machine's state
        there under the zero-order hold of this tick's command (a brake asked for meanwhile
        acts from the next tick on, as a real drive's would)."""
        self.tick(t_next_s)

    def _brake_limiter(self, h: float):
        from .limits import CommandLimiter

        key = round(h, 12)
        lim = self._brake_limiters.get(key)
        if lim is None:
            lim = self._brake_limiters[key] = CommandLimiter(self._brake_limits, h)
        return lim

    def write(self, v_cmd) -> None:
        """Send three motor voltages (V, outer, middle, inner)."""
        if type(v_cmd) is np.ndarray and v_cmd.shape == (3,) and v_cmd.dtype == np.float64:
            v = v_cmd.copy()  # our own copy (the loop's case: np.array + reshape cost 3x more)
        else:
            v = np.array(v_cmd, dtype=float).reshape(3)
        if not rtcore.all_finite(v):
            v[~np.isfinite(v)] = 0.0  # (np.where on every tick cost more than the rest here)
        self._v = v
        self._braking = False
        self.writes += 1

    def write_limited(self, v: np.ndarray) -> None:
        """:meth:`write` for the loop's own command: a finite (3,) float64 array straight
        from the command limiter (copied; no conversion, no check)."""
        self._v = v.copy()
        self._braking = False
        self.writes += 1

    def brake(self) -> None:
        """Braking mode (class docstring): zero volts within the safety current limit."""
        self._v = np.zeros(3)
        self._braking = True
        self.brakes += 1

    def read(self) -> DriveFeedback:
        """The latest sensor values."""
        x = self.x
        return DriveFeedback(x[0:3].copy(), x[3:6].copy(), x[6:9].copy(),
                             0.0 if self._t is None else self._t, True)

    @property
    def applied_voltage(self) -> np.ndarray:
        """The voltages the motors get (V), after the drive's own clip."""
        return self.plant.motors.applied_voltage(self._v)

    @property
    def stats(self) -> dict:
        """Counters for the run report."""
        return {"kind": "sim", "writes": self.writes, "brakes": self.brakes}


# ---------------------------------------------------------------------------------------------
# the protocol
# ---------------------------------------------------------------------------------------------
def encode_command(seq: int, mode: int, cmd, *, host_time_us: int = 0,
                   version: int = PROTOCOL_VERSION) -> bytes:
    """A command datagram (module docstring)."""
    c = [float(x) for x in cmd]
    body = struct.pack(COMMAND_FORMAT, COMMAND_MAGIC, version, mode, 0, seq & _U32,
                       host_time_us & _U32, *c)
    return body + struct.pack("<I", zlib.crc32(body) & _U32)


def decode_command(data: bytes) -> tuple[int, int, np.ndarray]:
    """``(seq, mode, commands)`` of a command datagram.

    Raises
    ------
    ValueError
        With the reason (``size``, ``magic``, ``version``, ``crc``, ``mode``, ``non_finite``) as
        the message.
    """
    if len(data) != COMMAND_SIZE:
        raise ValueError("size")
    body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
    magic, version, mode, _flags, seq, _t, c0, c1, c2 = struct.unpack(COMMAND_FORMAT, body)
    if magic != COMMAND_MAGIC:
        raise ValueError("magic")
    if version != PROTOCOL_VERSION:
        raise ValueError("version")
    if zlib.crc32(body) & _U32 != crc:
        raise ValueError("crc")
    if mode not in (MODE_VOLTAGE, MODE_TORQUE, MODE_BRAKE):
        raise ValueError("mode")
    cmd = np.array([c0, c1, c2])
    if not np.all(np.isfinite(cmd)):
        raise ValueError("non_finite")
    return seq, mode, cmd


def encode_feedback(seq_echo: int, status: int, angles, rates, currents, *,
                    peer_time_us: int = 0, version: int = PROTOCOL_VERSION) -> bytes:
    """A feedback datagram (module docstring)."""
    body = struct.pack(FEEDBACK_FORMAT, FEEDBACK_MAGIC, version, 0, status & 0xFFFF,
                       seq_echo & _U32, peer_time_us & _U32, *[float(a) for a in angles],
                       *[float(r) for r in rates], *[float(i) for i in currents])
    return body + struct.pack("<I", zlib.crc32(body) & _U32)


def decode_feedback(data: bytes) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray]:
    """``(seq_echo, status, angles, rates, currents)`` of a feedback datagram.

    Raises
    ------
    ValueError
        With the reason (``size``, ``magic``, ``version``, ``crc``, ``non_finite``).
    """
    if len(data) != FEEDBACK_SIZE:
        raise ValueError("size")
    body, (crc,) = data[:-4], struct.unpack("<I", data[-4:])
    vals = struct.unpack(FEEDBACK_FORMAT, body)
    magic, version, _r, status, seq, _t = vals[:6]
    if magic != FEEDBACK_MAGIC:
        raise ValueError("magic")
    if version != PROTOCOL_VERSION:
        raise ValueError("version")
    if zlib.crc32(body) & _U32 != crc:
        raise ValueError("crc")
    a = np.array(vals[6:9])
    r = np.array(vals[9:12])
    i = np.array(vals[12:15])
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(r)) and np.all(np.isfinite(i))):
        raise ValueError("non_finite")
    return seq, status, a, r, i


def _seq_behind(sent: int, echo: int) -> int:
    """How many commands ``echo`` lags behind ``sent`` (mod 2^32)."""
    return (sent - echo) & _U32


# ---------------------------------------------------------------------------------------------
# the UDP hardware drive
# ---------------------------------------------------------------------------------------------
@dataclass
class UdpDriveStats:
    """Counters of a UDP drive: datagrams sent, received, accepted, rejected by reason."""
    sent: int = 0
    received: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    stale_reads: int = 0
    send_errors: int = 0

    def to_json(self) -> dict:
        """The counters as a JSON-serialisable dict."""
        return {"kind": "udp", "sent": self.sent, "received": self.received,
                "accepted": self.accepted, "rejected": dict(self.rejected),
                "stale_reads": self.stale_reads, "send_errors": self.send_errors}


def feedback_tolerances(*, period_s: float, jitter_s: float) -> tuple[float, int]:
    """``(timeout_s, max_sequence_lag)`` of a :class:`UdpMotorDrive` for a controller that may
    answer up to ``jitter_s`` late, with one command per loop period ``period_s`` (s).

    Feedback stays fresh while its packet is at most ``jitter_s + period_s`` old and echoes a
    command at most ``ceil(jitter_s / period_s) + 1`` behind the last one sent (the command of
    this tick is answered, at the earliest, for the next tick's read).

    Raises
    ------
    InputError
        For a period not in (0, 1] s or a jitter not in [0, 1] s.
    """
    if not (isinstance(period_s, (int, float)) and 0 < period_s <= 1.0):
        raise InputError(f"period_s = {period_s!r}; expected 0 < period <= 1 s")
    if not (isinstance(jitter_s, (int, float)) and 0 <= jitter_s <= 1.0):
        raise InputError(f"drive jitter tolerance {jitter_s!r} s; expected 0 .. 1 s "
                         "(--drive-jitter-ms 0 .. 1000)")
    return float(jitter_s + period_s), int(math.ceil(jitter_s / period_s - 1e-9)) + 1


def _ipv4(what: str, host: object) -> str:
    text = host.strip() if isinstance(host, str) else host
    if text == "localhost":
        text = "127.0.0.1"
    try:
        ip = ipaddress.IPv4Address(text)
    except (ipaddress.AddressValueError, ValueError, TypeError):
        raise InputError(f"{what} {host!r}: expected an IPv4 address such as 127.0.0.1 (host "
                         "names other than 'localhost' are not resolved)") from None
    return str(ip)


class UdpMotorDrive(Drive):
    """Motor controllers over UDP, protocol version 1 (module docstring).

    Parameters
    ----------
    host, port : str, int
        The controller's endpoint (an IPv4 address or ``localhost``).
    mode : str
        ``"voltage"`` (default; :meth:`write` sends volts) or ``"torque"`` (:meth:`write_torque`).
    timeout_s : float
        Feedback older than this is not fresh (``ok=False``).
    wait_s : float
        How long :meth:`read` may wait for a feedback packet answering a command sent since
        the last read (0: never block; a lock-step peer in tests uses a few ms).
    max_sequence_lag : int
        Feedback echoing a command more than this many behind the last one sent is rejected
        (``sequence_window``), and the feedback is stale.
    bind_host : str, optional
        Local address to bind. Default ``127.0.0.1`` for a controller on a loopback address,
        else the address of the interface the kernel routes to the controller (never
        ``0.0.0.0``).
    allow_remote : bool
        Allow a controller that is not on a loopback address.

    Raises
    ------
    InputError
        A bad address or port, or a remote controller without ``allow_remote``.
    DriveError
        If the socket cannot be bound or connected.
    """

    def __init__(self, host: str, port: int, *, mode: str = "voltage", timeout_s: float = 0.005,
                 wait_s: float = 0.0, max_sequence_lag: int = 5,
                 bind_host: str | None = None, allow_remote: bool = False) -> None:
        if mode not in ("voltage", "torque"):
            raise InputError(f"mode = {mode!r}; expected 'voltage' or 'torque'")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise InputError(f"port = {port!r}; expected a UDP port 1..65535")
        if isinstance(max_sequence_lag, bool) or not isinstance(max_sequence_lag, int) or \
                not 0 <= max_sequence_lag < 1 << 16:
            raise InputError(f"max_sequence_lag = {max_sequence_lag!r}; expected 0 .. 65535 "
                             "commands")
        ip = _ipv4("--drive udp:// host", host)
        loopback = ipaddress.IPv4Address(ip).is_loopback
        if not loopback and not allow_remote:
            raise InputError(f"--drive udp://{host}:{port}: the controller is not on a loopback "
                             "address; pass --allow-remote (allow_remote=True) to drive it over "
                             "the network")
        self.address = (ip, int(port))
        self.mode = MODE_VOLTAGE if mode == "voltage" else MODE_TORQUE
        self.timeout_s = float(timeout_s)
        self.wait_s = float(wait_s)
        self.max_sequence_lag = int(max_sequence_lag)
        if bind_host is not None:
            bind_host = _ipv4("drive bind host", bind_host)
        elif loopback:
            bind_host = "127.0.0.1"
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise DriveError(f"UDP drive: cannot open a socket: {exc}") from exc
        try:
            if bind_host is not None:
                self.sock.bind((bind_host, 0))
            # Connected: the kernel delivers datagrams from the controller's exact address and
            # port only (and binds the routed interface's address when bind_host is None).
            self.sock.connect(self.address)
            self.sock.setblocking(False)
        except OSError as exc:
            self.sock.close()
            raise DriveError(f"UDP drive: cannot bind {bind_host or 'the interface'} and connect "
                             f"to the controller {ip}:{port}: {exc}") from exc
        self.local_address = self.sock.getsockname()[:2]
        self._seq = 0
        self._t0 = time.perf_counter()
        self._last = DriveFeedback(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, False)
        self._last_rx: float | None = None
        self._last_echo: int | None = None
        self._answered = True
        self.stats_ = UdpDriveStats()
        self._closed = False

    @property
    def stats(self) -> dict:
        """Counters for the run report."""
        return self.stats_.to_json()

    def _send(self, mode: int, cmd) -> None:
        self._seq = (self._seq + 1) & _U32
        self._answered = False
        t_us = int((time.perf_counter() - self._t0) * 1e6)
        try:
            self.sock.send(encode_command(self._seq, mode, cmd, host_time_us=t_us))
            self.stats_.sent += 1
        except OSError:
            self.stats_.send_errors += 1

    def write(self, v_cmd) -> None:
        """Send three motor voltages (V, outer, middle, inner)."""
        v = np.asarray(v_cmd, dtype=float).reshape(3)
        if self.mode != MODE_VOLTAGE:
            raise DriveError("write() sends volts; this drive is in torque mode (write_torque)")
        self._send(MODE_VOLTAGE, np.where(np.isfinite(v), v, 0.0))

    def write_torque(self, tau) -> None:
        """Send shaft torques (N·m) in torque mode."""
        tau = np.asarray(tau, dtype=float).reshape(3)
        self._send(MODE_TORQUE, np.where(np.isfinite(tau), tau, 0.0))

    def brake(self) -> None:
        """Send the brake command."""
        self._send(MODE_BRAKE, (0.0, 0.0, 0.0))

    def _count(self, reason: str) -> None:
        rej = self.stats_.rejected
        rej[reason] = rej.get(reason, 0) + 1

    def _drain(self) -> None:
        st = self.stats_
        for _ in range(MAX_FEEDBACK_PER_READ):
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                self._count("socket_error")
                return
            st.received += 1
            if (addr[0], addr[1]) != self.address:  # the kernel filters; checked again
                self._count("wrong_sender")
                continue
            try:
                seq, status, a, r, i = decode_feedback(data)
            except (ValueError, struct.error) as exc:
                reason = str(exc) if str(exc) in ("size", "magic", "version", "crc",
                                                  "non_finite") else "unparsable"
                self._count(reason)
                continue
            behind = _seq_behind(self._seq, seq)
            if behind > self.max_sequence_lag:
                self._count("sequence_window")
                continue
            if self._last_echo is not None and behind > _seq_behind(self._seq, self._last_echo):
                self._count("old_sequence")
                continue
            st.accepted += 1
            now = time.perf_counter()
            self._last_rx, self._last_echo = now, seq
            self._answered = True
            self._last = DriveFeedback(a, r, i, now - self._t0, True, status)

    def read(self) -> DriveFeedback:
        """The latest sensor values."""
        self._drain()
        if self.wait_s > 0 and not self._answered:
            end = time.perf_counter() + self.wait_s
            while not self._answered:
                left = end - time.perf_counter()
                if left <= 0:
                    break
                select.select([self.sock], [], [], left)
                self._drain()
        now = time.perf_counter()
        fresh = (self._last_rx is not None and now - self._last_rx <= self.timeout_s
                 and self._last_echo is not None
                 and _seq_behind(self._seq, self._last_echo) <= self.max_sequence_lag)
        if not fresh:
            self.stats_.stale_reads += 1
        last = self._last
        return DriveFeedback(last.angles, last.rates, last.currents, last.t_s, bool(fresh),
                             last.status)

    def close(self) -> None:
        """Release the socket (idempotent)."""
        if self._closed:
            return
        try:
            self.brake()
        finally:
            self._closed = True
            self.sock.close()


# ---------------------------------------------------------------------------------------------
# the loopback peer
# ---------------------------------------------------------------------------------------------
class LoopbackMotorController:
    """A simulated motor controller answering protocol v1 on ``127.0.0.1`` (for tests).

    A thread receives commands, advances a :class:`~spheresim.model.kernel.FastPlant` of the machine
    and answers each valid command with a feedback packet.

    Parameters
    ----------
    machine : Machine
    q0 : (3,) array, optional
        Initial angles (rad).
    lockstep_dt_s : float or None
        Each command advances the simulation by exactly this long (deterministic, for a host on
        a fake clock); None: by the wall time elapsed (real time).
    command_watchdog_s : float
        No valid command for this long (wall time) -> brake (status bit 3).
    port : int
        UDP port (0: any free one; see :attr:`address`).
    max_step_s : float
        Largest integration step (s), as :class:`SimDrive`'s: every advance, however long
        (a stalled host, a late thread), is cut into steps of at most this. With 1 ms steps
        (the as-built motors' ``L/R`` is 1.1 ms) a 40 ms stall reported 1.28x the current
        limit; :meth:`advance` is tested against the compiled plant integrated finely.

    Test hooks: :meth:`silence` (stop answering, keep simulating), :meth:`resume`,
    :meth:`set_status` (extra status bits, e.g. ``STATUS_FAULT``), :meth:`corrupt` (the next
    ``n`` answers get a bad CRC), :meth:`lag` (apply and answer each command only when the
    ``n``-th next one arrives: a controller answering late, deterministically).
    """

    def __init__(self, machine: Machine, *, q0=None, lockstep_dt_s: float | None = None,
                 command_watchdog_s: float = 0.05, port: int = 0,
                 max_step_s: float = 2.5e-4) -> None:
        self.max_step_s = float(max_step_s)
        if not 0 < self.max_step_s <= 1e-3:
            raise InputError(f"max_step_s = {max_step_s!r}; expected 0 < step <= 1e-3 s")
        self._lag = 0
        self._backlog: list = []
        self.plant = FastPlant.from_machine(machine)
        self._kt = machine.motor_array("torque_constant")
        self.x = np.zeros(9)
        if q0 is not None:
            self.x[0:3] = _vec3_or_raise("q0", q0)
        self.lockstep_dt_s = lockstep_dt_s
        self.command_watchdog_s = float(command_watchdog_s)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.01)
        self.address = self.sock.getsockname()
        self._v = np.zeros(3)
        self._mode = MODE_BRAKE
        self._seq = 0
        self._silent = False
        self._extra_status = 0
        self._corrupt = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.commands = 0
        self.rejected: dict[str, int] = {}
        self.last_command_at: float | None = None
        self.watchdog_trips = 0
        self._t_sim = time.perf_counter()
        self._t0 = time.perf_counter()
        self.plant.step(self.x, self._v, 1e-4, 1)
        self._thread = threading.Thread(target=self._run, name="loopback-motor-controller",
                                        daemon=True)
        self._thread.start()

    # -- test hooks --------------------------------------------------------------------------------
    def silence(self) -> None:
        """Stop answering (a dead controller), for tests."""
        self._silent = True

    def resume(self) -> None:
        """Answer again."""
        self._silent = False

    def set_status(self, bits: int) -> None:
        """Report these status bits in every feedback packet."""
        self._extra_status = int(bits)

    def corrupt(self, n: int) -> None:
        """Corrupt the next ``n`` feedback packets, for tests."""
        self._corrupt = int(n)

    def lag(self, n: int) -> None:
        """Apply (and answer) each command only when ``n`` more have arrived, for tests."""
        self._lag = int(n)

    def advance(self, dt_s: float) -> None:
        """Integrate the machine ``dt_s`` seconds under the present command, in steps of at
        most ``max_step_s``."""
        dt = float(dt_s)
        if not dt > 0:
            return
        n = max(1, int(math.ceil(dt / self.max_step_s - 1e-9)))
        h, lim = dt / n, self.plant.motors.current_limit
        x = self.x
        for _ in range(n):
            # The plant's ideal current limiter (di/dt = 0 at the limit) is a switch inside an
            # RK4 step, so one step carries the current past it by about (V/L) h (1.4x the
            # limit at 400 V and 0.25 ms, 5.5x at 1 ms). The drive it models holds the
            # current at the limit: so does this peer, after every step (the torque inside
            # the step is the limited one already, see MotorArray.shaft_torque).
            x = self.plant.step(x, self._voltage(), h, 1)
            np.clip(x[6:9], -lim, lim, out=x[6:9])
        self.x = x

    def close(self) -> None:
        """Release the socket (idempotent)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()

    def __enter__(self) -> LoopbackMotorController:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- simulation --------------------------------------------------------------------------------
    def _voltage(self) -> np.ndarray:
        if self._mode == MODE_BRAKE:
            return np.zeros(3)
        if self._mode == MODE_VOLTAGE:
            return self._v
        m = self.plant.motors  # torque mode: an ideal current loop onto i = tau / Kt
        i_d = np.clip(self._v / self._kt, -m.current_limit, m.current_limit)
        qd, i = self.x[3:6], self.x[6:9]
        return m.resistance * i_d + m.back_emf_constant * m.gear_ratio * qd \
            + m.inductance * 400.0 * (i_d - i)

    def _advance_real_time(self) -> None:
        now = time.perf_counter()
        dt = now - self._t_sim
        if dt <= 0:
            return
        self.advance(dt)
        self._t_sim = now

    def _status(self) -> int:
        s = self._extra_status
        if self._mode == MODE_BRAKE:
            s |= STATUS_BRAKING
        else:
            s |= STATUS_ENABLED
        if self.watchdog_trips and self._mode == MODE_BRAKE:
            s |= STATUS_WATCHDOG
        if np.any(np.abs(self.x[6:9]) >= self.plant.motors.current_limit * 0.999):
            s |= STATUS_CURRENT_LIMIT
        return s

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                data = None
            except OSError:
                if self._stop.is_set():
                    return
                continue
            now = time.perf_counter()
            with self._lock:
                if self.lockstep_dt_s is None:
                    self._advance_real_time()
                if (self.last_command_at is not None and self._mode != MODE_BRAKE
                        and now - self.last_command_at > self.command_watchdog_s):
                    self._mode = MODE_BRAKE  # the controller's own command watchdog
                    self.watchdog_trips += 1
                if data is None:
                    continue
                try:
                    seq, mode, cmd = decode_command(data)
                except (ValueError, struct.error) as exc:
                    self.rejected[str(exc)] = self.rejected.get(str(exc), 0) + 1
                    continue
                self.commands += 1
                self.last_command_at = now
                self._backlog.append((seq, mode, cmd))
                if len(self._backlog) <= self._lag:
                    continue
                seq, mode, cmd = self._backlog.pop(0)
                self._seq, self._mode, self._v = seq, mode, cmd
                if self.lockstep_dt_s is not None:
                    self.advance(self.lockstep_dt_s)
                if self._silent:
                    continue
                x = self.x
                pkt = encode_feedback(seq, self._status(), x[0:3], x[3:6], x[6:9],
                                      peer_time_us=int((now - self._t0) * 1e6))
                if self._corrupt > 0:
                    self._corrupt -= 1
                    pkt = pkt[:-1] + bytes([pkt[-1] ^ 0xFF])
            try:
                self.sock.sendto(pkt, addr)
            except OSError:
                pass
