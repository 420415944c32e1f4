"""Live flight input for the real-time loop: the source interface, packet statistics, transports.

A *live source* listens for the UDP packets a flight simulator sends (FlightGear's native FDM,
X-Plane's ``DATA``/``RREF`` output) and turns the valid ones into :class:`FlightSample`. The
real-time loop calls :meth:`LiveSource.poll` once per tick (1 kHz); packets arrive at 30-120 Hz.

Contract of :meth:`LiveSource.poll`
-----------------------------------
- It never blocks: it reads at most ``max_datagrams_per_poll`` datagrams that are already
  waiting and returns at once. Its work is bounded whatever arrives: each datagram first gets
  the cheap checks (sender, size, header, the rate guard of Floods) and of those that pass, at
  most ``max_parsed_per_poll`` are parsed, the oldest and the newest; the others are
  ``superseded``. (The oldest too: a forger who sent a burst right after each genuine packet
  would otherwise push it out of the newest.)
- It never raises, whatever arrives (garbage, truncated or hostile packets, socket errors): every
  datagram is either *accepted* (it becomes a sample) or *rejected* with a reason. Rejections are
  counted in :attr:`LiveSource.stats` and logged, with a short detail, in the bounded
  :attr:`LiveSource.events` deque.
- It returns the newest sample accepted in this call, or ``None`` if nothing new was accepted;
  any other packet of the call that was valid counts as ``superseded``, so ``stats.accepted``
  is the number of samples returned. :meth:`LiveSource.poll_all` returns every valid sample of
  the call instead, oldest first (the live loop's gate chooses among them, see
  :meth:`~spheresim.runtime.gate.SampleGate.check_poll`).
- Invariant: ``stats.received == stats.accepted + stats.rejected_total``. Datagrams the kernel
  dropped because the socket's buffer was full never reach ``received``; they are counted in
  ``stats.kernel_drops`` (Linux ``SO_RXQ_OVFL``; None where the system cannot count them).
  Datagrams lost on the way (a network between the simulator and the machine) never arrive at
  all: a source whose datagrams are numbered counts the gaps in the locked sender's numbers in
  ``stats.lost`` (None for the others; :meth:`LiveSource._sequence_number`).

A rejected packet never changes the source's state (its last time stamp, its duplicate check),
so a burst of bad packets cannot make later good packets look out of order. (One exception: an
X-Plane RREF packet that is valid but carries only some of the datarefs is counted as
``incomplete`` and its values are kept for the next packets; see
:mod:`spheresim.sources.live.xplane`.)

Rejection reasons (:data:`REJECT_REASONS`)
------------------------------------------
``sender_not_allowed`` (sender IP not in ``allow_from``), ``sender_not_locked`` (another
sender than the one the source is locked onto, see Security), ``stale`` (waiting before the
loop started polling, see Before the first poll), ``superseded`` (a newer packet came in the
same poll), ``truncated`` / ``oversized`` (size
does not match the protocol), ``bad_magic`` (wrong header), ``bad_version`` (FlightGear protocol
version not accepted), ``non_finite`` (NaN/inf in a field that is used), ``out_of_range``
(beyond the physical limits below), ``out_of_order`` (packet time older than the last accepted
one), ``duplicate`` (same payload as the last accepted packet, or the same packet time),
``time_leap`` (packet time further ahead of the last accepted one than the simulation clock can
have run, see below), ``flood`` (the sender sends faster than any simulator, see Floods),
``incomplete`` (a needed quantity is missing from the packet), ``no_usable_data`` (nothing in
the packet that the source knows), ``rate_mismatch`` (the body rates disagree with the
attitude's change, see :mod:`~spheresim.sources.live.rate_check`),
``unparsable`` (anything else, including an unexpected exception while decoding; the exception
text is in the event detail).

Physical limits (named, used by the parsers)
--------------------------------------------
:data:`MAX_ROLL_HEADING_RAD` (``2 pi`` plus float rounding), :data:`MAX_PITCH_RAD`
(``pi/2`` plus float rounding), :data:`MAX_BODY_RATE_RAD_S` (20 rad/s, ~1150 deg/s: beyond
anything an aircraft does; an F-16 rolls at ~4 rad/s), :data:`MAX_SPECIFIC_FORCE_M_S2` (30 g per
axis: beyond structural limits of any aircraft; a simulator crash can exceed it, and then the
packet is rejected, which is what we want). They reject corrupt packets; they are no substitute
for the supervisor's limits on what the machine is asked to do.

Before the first poll
---------------------
A source is opened (its socket bound) seconds before the loop polls it: the loop's start-up
compiles and warms its laws first. A simulator already sending fills the socket's buffer
meanwhile (256 datagrams here), and that backlog, read at once, looked like a flood: measured
through ``spheresim run`` with DCS's export script sending at 60 Hz, the flood guard rejected
the stream for 2 s and the watchdog parked the machine. What waited before the run is no
motion to fly anyway: :meth:`LiveSource.discard_waiting`, called by the loop as it starts,
drops it, counted as ``stale``. The sender lock still goes to the first sender: the oldest
datagrams are parsed until one is valid, and its sender is locked (dropping the backlog
unparsed gave the lock to whoever sent next after it, measured: a flooder that started after
the simulator took the stream).

Restart of the simulator
------------------------
When the simulator restarts, its clock starts again from zero and every packet looks out of
order. A packet time (a simulation clock: X-Plane's, FlightGear's with ``time_resolution_s``)
that leaps ahead of the last accepted one by more than :data:`MAX_SIM_SPEED` (16) times the
loop time since then plus :data:`TIME_LEAP_SLACK_S` (1 s) is a ``time_leap``: without that
check, one forged packet with a time of 3e38 s made the next genuine ones out of order. The
:data:`RESYNC_AFTER_PACKETS`-th consecutive packet off the time line (out of order or leaping
ahead, otherwise valid) is accepted as the start of a new time line (counted in
``stats.resyncs`` and logged as a ``resync`` event), so a restart costs a few rejected packets
instead of silencing the source for good. The attitude may jump then, as it may when the
simulator repositions the aircraft: whether the loop follows a jump is the sample gate's
decision (:mod:`spheresim.runtime.gate`), limiting what the machine does with it the reference
shaping's and the supervisor's.

Security
--------
Sources bind to ``127.0.0.1`` by default (only processes on this machine can send to it).
Binding any other address (another interface, or ``0.0.0.0``) requires ``allow_remote=True``
*and* a non-empty ``allow_from`` list of sender IP addresses; packets from any other sender are
dropped and counted as ``sender_not_allowed``. On loopback, if ``allow_from`` is given, it is
enforced too. UDP source addresses can be forged on a network, so the allow-list is a filter
against mistakes and stray traffic, not authentication: use a dedicated network for the machine.

The source *locks onto one sender*: the address and port of the first packet it accepts. Packets
from any other sender (another local process, a second simulator, a forger on 127.0.0.2) are
rejected as ``sender_not_locked`` without being parsed. The lock is released by
:meth:`LiveSource.reset_sender_lock` (the operator's RESET), and by default by nothing else: a
stream that pauses must not be taken over by whoever sends next (measured: with a 1 s release, a
forger on another port of an allowed address took the stream 1 s after the genuine one ended).
A simulator that restarts sends from a new port; the loop's watchdog holds and parks the
machine, and the operator's RESET lets the new stream in. ``relock_after_s`` (default infinite)
releases the lock after that long a silence, for set-ups that want it.

Floods
------
A forger who can send from the locked sender's address and port (on a network, UDP source
addresses can be forged) could send more packets than the source parses and push the genuine
ones out. So the source measures the rate of the packets that pass the cheap checks (a leaky
bucket: a level that each packet raises by one and that drains at ``max_rate_hz``, default
:data:`DEFAULT_MAX_RATE_HZ`): above ``max_rate_hz`` packets in a second the sender is
*flooding*, and every packet is rejected as ``flood`` until the level is back to half (logged as
``flood_start`` / ``flood_end`` events). Then no sample arrives: the loop holds and parks, the
safe answer to a stream that cannot be told from a flood. Below the rate, every packet of a poll
fits its parse budget for streams of 30 Hz or more, and the sample gate keeps the genuine stream
against forged ones interleaved with it.

Two time lines
--------------
Forged packets from the locked sender with times a little ahead of the genuine ones (0.5 s,
within the time-leap bound) made every genuine packet after them ``out_of_order``: the gate
never saw the genuine stream and took the forged one as a new stream (measured through the live
loop: a 179 degree roll flown, stop 24). A single stream is out of order only when it restarts
(a run of packets, then a resync) or when the network swaps two packets; packets out of order
that keep alternating with packets in order are two time lines. After :data:`TIME_LINES_AFTER`
such alternations within :data:`TIME_LINES_WINDOW_S` the source uses nothing of the sender
(``conflicting_streams``; events ``conflict_start`` / ``conflict_end``) until as long has passed
without one: the loop holds and parks, as for a flood.

The socket is bound exclusively (no ``SO_REUSEADDR``): a second program, or a second run, cannot
bind the same port and take the stream; it gets a :class:`~spheresim.errors.SourceError` naming
the port.

Transports
----------
The socket is behind :class:`DatagramTransport` (like httpx's transports): :class:`UDPTransport`
is the real, non-blocking UDP socket (bound exclusively); :class:`MemoryTransport` is
an in-memory fake for tests (``inject()`` datagrams, inspect ``sent``).
"""

from __future__ import annotations

import collections
import errno
import ipaddress
import math
import socket
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Protocol, TypedDict, runtime_checkable

from spheresim.errors import InputError
from spheresim.sources.base import FlightSample
from spheresim.sources.live.alternations import Alternations
from spheresim.sources.live.rate_check import RateCheck

__all__ = [
    "DEFAULT_EVENT_LOG_SIZE",
    "DEFAULT_MAX_DATAGRAMS_PER_POLL",
    "DEFAULT_MAX_RATE_HZ",
    "DatagramTransport",
    "LiveSource",
    "MAX_BODY_RATE_RAD_S",
    "MAX_PITCH_RAD",
    "MAX_ROLL_HEADING_RAD",
    "MAX_SPECIFIC_FORCE_M_S2",
    "MemoryTransport",
    "PacketRejected",
    "PacketStats",
    "REJECT_REASONS",
    "MAX_SIM_SPEED",
    "RESYNC_AFTER_PACKETS",
    "TIME_LEAP_SLACK_S",
    "UDPTransport",
    "euler_rates_to_body_rates",
]

G0 = 9.80665  #: standard gravity, m/s^2
FT = 0.3048  #: metres per foot
KT = 1852.0 / 3600.0  #: metres per second per knot

#: Float32 rounding allowance on the angle limits (a float32 of pi/2 is 4.4e-8 above pi/2).
_ANGLE_TOL = 1e-3
#: Largest accepted |roll| and |heading|, rad (sources report (-pi, pi] or [0, 2 pi)).
MAX_ROLL_HEADING_RAD = 2.0 * math.pi + _ANGLE_TOL
#: Largest accepted |pitch|, rad (an Euler 3-2-1 pitch is in [-pi/2, pi/2]).
MAX_PITCH_RAD = 0.5 * math.pi + _ANGLE_TOL
#: Largest accepted |p|, |q|, |r| (body rates), rad/s.
MAX_BODY_RATE_RAD_S = 20.0
#: Largest accepted magnitude of each specific-force component, m/s^2 (30 g).
MAX_SPECIFIC_FORCE_M_S2 = 30.0 * G0
#: The this-many-th consecutive packet off the time line (out of order, or leaping ahead) starts
#: a new time line (a simulator restart).
RESYNC_AFTER_PACKETS = 5
#: Two time lines (module notes): this many alternations between packets out of order and
#: packets in order within TIME_LINES_WINDOW_S; the conflict ends after as long without one.
TIME_LINES_AFTER = 3
TIME_LINES_WINDOW_S = 1.0
#: Fastest simulation clock followed, relative to the loop's (X-Plane's ``sim_speed``; a
#: simulation clock that runs faster is no flight for a pilot to feel).
MAX_SIM_SPEED = 16.0
#: Allowance on top of MAX_SIM_SPEED times the loop time between packets, s.
TIME_LEAP_SLACK_S = 1.0
#: Default cap on the datagrams one poll() reads (a flood cannot stall the 1 kHz loop).
DEFAULT_MAX_DATAGRAMS_PER_POLL = 64
#: Default cap on the datagrams one poll() parses (the oldest and the newest that pass the
#: cheap checks; a parse costs 0.1-0.4 ms, 64 parsed in one poll took 7 ms). It is above what
#: DEFAULT_MAX_RATE_HZ lets a forger add to each genuine packet of a 30 Hz stream, in one poll.
DEFAULT_MAX_PARSED_PER_POLL = 8
#: Default cap on the rate of the packets a source parses, Hz (simulators send at most ~120 Hz):
#: above it the sender is flooding (see Floods) and nothing from it is used.
DEFAULT_MAX_RATE_HZ = 200.0
#: The locked sender silent for this long (loop time, s) -> the next valid sender is locked.
DEFAULT_RELOCK_AFTER_S = math.inf
#: Default length of the event log (oldest entries drop out).
DEFAULT_EVENT_LOG_SIZE = 256
#: A sequence number at most this far behind the last is a late datagram (it fills a gap);
#: further behind, the sender has started counting anew.
_REORDER_WINDOW = 64
#: Largest UDP payload (IPv4), bytes; the receive buffer holds any datagram whole.
_MAX_UDP_PAYLOAD = 65507

#: Every reason a packet can be rejected for.
REJECT_REASONS: tuple[str, ...] = (
    "bad_magic",
    "bad_version",
    "conflicting_streams",
    "duplicate",
    "flood",
    "incomplete",
    "no_usable_data",
    "non_finite",
    "out_of_order",
    "out_of_range",
    "oversized",
    "rate_mismatch",
    "sender_not_allowed",
    "sender_not_locked",
    "stale",
    "superseded",
    "time_leap",
    "truncated",
    "unparsable",
)

Address = tuple[str, int]


class PacketRejected(Exception):
    """Raised by a parser for a packet that must not be used (caught inside ``poll``)."""

    def __init__(self, reason: str, detail: str) -> None:
        if reason not in REJECT_REASONS:  # pragma: no cover - programming error
            raise ValueError(f"unknown rejection reason {reason!r}")
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass
class PacketStats:
    """Counters of a live source.

    Attributes
    ----------
    received : int
        Datagrams read from the transport.
    accepted : int
        Datagrams that became a sample.
    rejected : dict[str, int]
        Rejected datagrams by reason (see :data:`REJECT_REASONS`); only reasons that occurred
        appear.
    transport_errors : int
        Errors reported by the socket (not packets; also logged as ``transport_error`` events).
    resyncs : int
        Times a new time line was accepted after a run of out-of-order packets.
    bad_clock : int
        poll() calls with a non-finite ``now_s`` (nothing was read then).
    last_accepted_s : float or None
        Loop time (``now_s``) of the last accepted packet.
    kernel_drops : int or None
        Datagrams the kernel dropped on the socket (its buffer full), not in ``received``;
        None where they cannot be counted (the in-memory transport, other systems).
    locked_sender : (ip, port) or None
        The sender the source is locked onto.
    relocks : int
        Times the lock moved to a new sender (after a silence or a reset).
    lost : int or None
        Datagrams the locked sender numbered that never arrived (gaps in its sequence numbers,
        less those that came late), not in ``received``; None for a source whose datagrams
        carry no number.
    """

    received: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    transport_errors: int = 0
    resyncs: int = 0
    bad_clock: int = 0
    last_accepted_s: float | None = None
    kernel_drops: int | None = None
    locked_sender: Address | None = None
    relocks: int = 0
    lost: int | None = None

    @property
    def rejected_total(self) -> int:
        """Sum of all rejections."""
        return sum(self.rejected.values())

    def copy(self) -> PacketStats:
        """An independent snapshot."""
        return replace(self, rejected=dict(self.rejected))


@runtime_checkable
class DatagramTransport(Protocol):
    """A datagram endpoint: what a live source needs from a socket."""

    @property
    def local_address(self) -> Address:
        """``(host, port)`` actually bound (the port is known even when 0 was asked for)."""
        ...

    def recv_nowait(self, max_datagrams: int) -> list[tuple[bytes, Address]]:
        """Up to ``max_datagrams`` waiting datagrams with their sender, without blocking.

        Raises
        ------
        OSError
            On a socket error (the live source counts it and carries on).
        """
        ...

    def send(self, data: bytes, address: Address) -> None:
        """Send one datagram from the bound socket (replies come back to it)."""
        ...

    def close(self) -> None:
        """Release the endpoint (idempotent)."""
        ...


# ---------------------------------------------------------------------------------------------
# address checks
# ---------------------------------------------------------------------------------------------
def parse_ipv4(what: str, host: object) -> ipaddress.IPv4Address:
    """``host`` (an IPv4 address, or ``localhost``) as an address; an :class:`InputError`
    naming ``what`` and the value for anything else (host names are not resolved)."""
    if not isinstance(host, str) or not host.strip():
        raise InputError(f"{what}: expected an IPv4 address such as '127.0.0.1', got {host!r}")
    text = host.strip()
    if text.lower() == "localhost":
        text = "127.0.0.1"
    try:
        ip = ipaddress.ip_address(text)
    except ValueError:
        raise InputError(
            f"{what}: expected an IPv4 address such as '127.0.0.1' (host names other than "
            f"'localhost' are not resolved), got {host!r}"
        ) from None
    if not isinstance(ip, ipaddress.IPv4Address):
        raise InputError(f"{what}: IPv6 is not supported, expected an IPv4 address, got {host!r}")
    return ip


def check_port(what: str, port: object) -> int:
    """``port`` as a UDP port number (0..65535, 0 = any free port); an :class:`InputError`
    naming ``what`` and the value for anything else."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise InputError(
            f"{what}: expected an integer UDP port in 0..65535 (0 = any free port), got {port!r}"
        )
    return int(port)


def check_endpoint(
    host: object, port: object, *, allow_remote: bool, allow_from: Iterable[str]
) -> tuple[str, int, frozenset[str]]:
    """Validate a listen address and the sender allow-list.

    Returns
    -------
    (host, port, allowed_senders)
        Normalised IPv4 host, port, and the allow-list as a frozenset of IPv4 strings (empty =
        any sender, only possible on loopback).

    Raises
    ------
    InputError
        Bad host/port, bad allow-list entry, or a non-loopback bind without
        ``allow_remote=True`` and a non-empty ``allow_from``.
    """
    ip = parse_ipv4("listen host", host)
    p = check_port("listen port", port)
    if isinstance(allow_from, (str, bytes)):
        raise InputError(
            f"allow_from: expected a list of IPv4 addresses, got the single string {allow_from!r} "
            f"(write allow_from=[{allow_from!r}])"
        )
    try:
        entries = list(allow_from)
    except TypeError:
        raise InputError(
            f"allow_from: expected a list of IPv4 addresses, got {allow_from!r}"
        ) from None
    allowed = frozenset(str(parse_ipv4(f"allow_from[{i}]", a)) for i, a in enumerate(entries))
    if not isinstance(allow_remote, bool):
        raise InputError(f"allow_remote: expected True or False, got {allow_remote!r}")
    if not ip.is_loopback:
        if not allow_remote:
            raise InputError(
                f"listen host {host!r} is not a loopback address: binding it would accept packets "
                "from the network. Pass allow_remote=True and allow_from=[sender IPs] to do so, "
                "or listen on 127.0.0.1"
            )
        if not allowed:
            raise InputError(
                f"listen host {host!r} with allow_remote=True: expected a non-empty allow_from "
                "list of the sender IP addresses (e.g. allow_from=['192.168.1.20'])"
            )
    return str(ip), p, allowed


# ---------------------------------------------------------------------------------------------
# kernel drop counter (Linux SO_RXQ_OVFL)
# ---------------------------------------------------------------------------------------------
#: ``SO_RXQ_OVFL`` (Linux ``asm-generic/socket.h``; Python's ``socket`` module does not name it).
SO_RXQ_OVFL: int | None = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux")
                                  else None)
#: Ancillary buffer size for one ``SO_RXQ_OVFL`` counter (a uint32).
DROP_COUNT_ANCBUFSIZE = socket.CMSG_SPACE(4) if hasattr(socket, "CMSG_SPACE") else 0


def enable_kernel_drop_count(sock: socket.socket) -> bool:
    """Ask the kernel to attach its drop counter to received datagrams (Linux ``SO_RXQ_OVFL``).

    With it, every datagram read with ``recvmsg`` carries (as ancillary data) the number of
    datagrams the kernel dropped on this socket so far because its receive buffer was full
    (:class:`KernelDropCounter` reads it). Returns whether the option is set (False where the
    system has no such option: the drops are then not counted, and reported as ``None``).
    """
    if SO_RXQ_OVFL is None or not DROP_COUNT_ANCBUFSIZE:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
    except OSError:
        return False
    return True


class KernelDropCounter:
    """The kernel's count of datagrams dropped on a socket (``SO_RXQ_OVFL`` ancillary data).

    The kernel stamps each queued datagram with the socket's cumulative drop count (only when
    it is not zero), so the largest value seen is the number dropped up to the newest datagram
    read; drops after it show with the next one.

    Attributes
    ----------
    enabled : bool
        The option is set (else :attr:`drops` stays 0 and :meth:`report` gives None).
    drops : int
        Datagrams the kernel dropped (receive buffer full), as far as known.
    """

    def __init__(self, sock: socket.socket) -> None:
        self.enabled = enable_kernel_drop_count(sock)
        self.drops = 0

    def update(self, ancdata) -> None:
        """Take the ancillary data of one ``recvmsg`` call."""
        for level, kind, data in ancdata:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(data) >= 4:
                n = int.from_bytes(data[:4], sys.byteorder)
                if n > self.drops:
                    self.drops = n

    def report(self) -> int | None:
        """The drops for a run report (None where they cannot be counted)."""
        return self.drops if self.enabled else None


# ---------------------------------------------------------------------------------------------
# transports
# ---------------------------------------------------------------------------------------------
class UDPTransport:
    """A non-blocking IPv4 UDP socket, bound exclusively.

    Parameters
    ----------
    host : str
        IPv4 address to bind (already checked by :func:`check_endpoint` in the sources).
    port : int
        UDP port; 0 picks a free one (see :attr:`local_address`).
    recv_buffer_bytes : int or None, optional
        ``SO_RCVBUF`` to ask for (default: the system's).

    Notes
    -----
    No ``SO_REUSEADDR`` (nor ``SO_REUSEPORT``): on Linux another socket could then bind the same
    port and take the stream. A restarted run binds again at once anyway (UDP has no
    ``TIME_WAIT``). The kernel's drops on the socket are counted (:attr:`kernel_drops`).

    Raises
    ------
    SourceError
        If the socket cannot be bound (port in use: the message names it; address not on this
        machine).
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        recv_buffer_bytes: int | None = None,
    ) -> None:
        from spheresim.errors import SourceError

        self._buf = bytearray(_MAX_UDP_PAYLOAD + 1)
        self._bufs = [self._buf]
        self._view = memoryview(self._buf)
        self._pending_error: OSError | None = None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if recv_buffer_bytes is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(recv_buffer_bytes))
            sock.bind((host, port))
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise SourceError(
                    f"cannot listen on UDP {host}:{port}: the port is in use (another spheresim "
                    "run or another program listens there; the source binds exclusively so that "
                    f"no one else can take its stream). Stop the other one or choose another "
                    f"port: {exc}"
                ) from exc
            raise SourceError(f"cannot listen on UDP {host}:{port}: {exc}") from exc
        self._sock: socket.socket | None = sock
        self._local: Address = sock.getsockname()[:2]
        self._drops = KernelDropCounter(sock)
        self._anc = DROP_COUNT_ANCBUFSIZE if self._drops.enabled else 0

    @property
    def local_address(self) -> Address:
        return self._local

    @property
    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped on this socket (None where not counted)."""
        return self._drops.report()

    def recv_nowait(self, max_datagrams: int) -> list[tuple[bytes, Address]]:
        sock = self._sock
        if sock is None:
            return []
        if self._pending_error is not None:
            err, self._pending_error = self._pending_error, None
            raise err
        out: list[tuple[bytes, Address]] = []
        recv, bufs, anc, view = sock.recvmsg_into, self._bufs, self._anc, self._view
        while len(out) < max_datagrams:
            try:
                n, ancdata, _flags, addr = recv(bufs, anc)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if not out:
                    raise
                self._pending_error = exc  # report it on the next call, keep what we have
                break
            if ancdata:
                self._drops.update(ancdata)
            out.append((bytes(view[:n]), (str(addr[0]), int(addr[1]))))
        return out

    def send(self, data: bytes, address: Address) -> None:
        if self._sock is None:
            raise OSError(errno.EBADF, "transport is closed")
        self._sock.sendto(bytes(data), address)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __repr__(self) -> str:
        state = "closed" if self._sock is None else "open"
        return f"UDPTransport({self._local[0]}:{self._local[1]}, {state})"


class MemoryTransport:
    """In-memory datagram transport for tests (nothing touches the network).

    ``inject(data, sender)`` queues a datagram as if it had arrived from ``sender``;
    ``sent`` lists ``(data, address)`` of everything sent; ``fail_next(exc)`` makes the next
    ``recv_nowait`` raise ``exc``.
    """

    def __init__(self, local_address: Address = ("127.0.0.1", 0)) -> None:
        self._local = (str(local_address[0]), int(local_address[1]))
        self._queue: collections.deque[tuple[bytes, Address]] = collections.deque()
        self.sent: list[tuple[bytes, Address]] = []
        self._fail: OSError | None = None
        self.closed = False

    @property
    def local_address(self) -> Address:
        return self._local

    def inject(self, data: bytes, sender: Address = ("127.0.0.1", 40000)) -> None:
        self._queue.append((bytes(data), (str(sender[0]), int(sender[1]))))

    def fail_next(self, exc: OSError) -> None:
        self._fail = exc

    @property
    def pending(self) -> int:
        """Datagrams queued and not yet received."""
        return len(self._queue)

    def recv_nowait(self, max_datagrams: int) -> list[tuple[bytes, Address]]:
        if self.closed:
            return []
        if self._fail is not None:
            exc, self._fail = self._fail, None
            raise exc
        out: list[tuple[bytes, Address]] = []
        while self._queue and len(out) < max_datagrams:
            out.append(self._queue.popleft())
        return out

    def send(self, data: bytes, address: Address) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "transport is closed")
        self.sent.append((bytes(data), (str(address[0]), int(address[1]))))

    def close(self) -> None:
        self.closed = True


# ---------------------------------------------------------------------------------------------
# kinematics and validation helpers for the parsers
# ---------------------------------------------------------------------------------------------
def euler_rates_to_body_rates(
    roll: float, pitch: float, roll_dot: float, pitch_dot: float, heading_dot: float
) -> tuple[float, float, float]:
    """Body rates ``(p, q, r)`` from Euler 3-2-1 angle rates (rad, rad/s).

    ``p = roll_dot - heading_dot sin(pitch)``,
    ``q = pitch_dot cos(roll) + heading_dot sin(roll) cos(pitch)``,
    ``r = -pitch_dot sin(roll) + heading_dot cos(roll) cos(pitch)``
    (the kinematics of ``R = Rz(heading) Ry(pitch) Rx(roll)``; valid at any attitude, including
    pitch = +-90 deg where the inverse map is singular).
    """
    sf, cf = math.sin(roll), math.cos(roll)
    st, ct = math.sin(pitch), math.cos(pitch)
    p = roll_dot - heading_dot * st
    q = pitch_dot * cf + heading_dot * sf * ct
    r = -pitch_dot * sf + heading_dot * cf * ct
    return p, q, r


def require_finite(fields: dict[str, float]) -> None:
    """Raise PacketRejected('non_finite') naming the first NaN/inf field."""
    for name, v in fields.items():
        if not math.isfinite(v):
            raise PacketRejected("non_finite", f"{name} = {v!r}")


def require_within(name: str, value: float, limit: float, unit: str) -> None:
    """Raise PacketRejected('out_of_range') unless ``|value| <= limit``."""
    if not abs(value) <= limit:  # also catches NaN
        raise PacketRejected(
            "out_of_range", f"|{name}| = {abs(value):.6g} {unit} > {limit:.6g} {unit}"
        )


def check_timestamp(timestamp: object) -> str:
    """The sources' ``timestamp`` option: ``"arrival"`` or ``"packet"``, else an InputError."""
    if timestamp not in ("arrival", "packet"):
        raise InputError(f"timestamp: expected 'arrival' or 'packet', got {timestamp!r}")
    return str(timestamp)


def check_attitude_rates_force(
    euler: tuple[float, float, float],
    omega: tuple[float, float, float],
    force: tuple[float, float, float] | None,
) -> None:
    """Range checks shared by all parsers (SI units, radians)."""
    roll, pitch, heading = euler
    require_within("roll", roll, MAX_ROLL_HEADING_RAD, "rad")
    require_within("pitch", pitch, MAX_PITCH_RAD, "rad")
    require_within("heading", heading, MAX_ROLL_HEADING_RAD, "rad")
    for nm, v in zip(("p", "q", "r"), omega):
        require_within(nm, v, MAX_BODY_RATE_RAD_S, "rad/s")
    if force is not None:
        for nm, v in zip(("fx", "fy", "fz"), force):
            require_within(nm, v, MAX_SPECIFIC_FORCE_M_S2, "m/s^2")


# ---------------------------------------------------------------------------------------------
# the source base class
# ---------------------------------------------------------------------------------------------
class LiveLimits(TypedDict, total=False):
    """The limits a subclass passes through to :class:`LiveSource` (``**limits``)."""

    max_parsed_per_poll: int
    relock_after_s: float
    max_rate_hz: float


class LiveSource:
    """Base class of the live sources: polling, sender filter, statistics, event log, ordering.

    Subclasses implement :meth:`_decode` (bytes -> FlightSample or :class:`PacketRejected`) and
    may use :meth:`_check_order` / :meth:`_commit_order` for the time-line checks.

    Parameters
    ----------
    transport : DatagramTransport
        The endpoint (already bound).
    allowed_senders : frozenset of str
        Sender IPs to accept; empty = any.
    name : str
        Label for logs.
    max_datagrams_per_poll : int
        Cap on the datagrams one poll reads.
    event_log_size : int
        Length of :attr:`events`.
    max_parsed_per_poll : int
        Cap on the datagrams one poll parses (the newest that pass the cheap checks).
    relock_after_s : float
        The locked sender silent this long (loop time, s) -> the lock is released.
    max_rate_hz : float
        Rate of packets passing the cheap checks above which the sender is flooding (module
        notes, Floods).
    check_rates : bool
        Keep a :class:`~spheresim.sources.live.rate_check.RateCheck` (:attr:`rate_check`) for
        :meth:`_check_rates` (a subclass whose packets carry the simulator's time).
    """

    def __init__(
        self,
        transport: DatagramTransport,
        *,
        allowed_senders: frozenset[str],
        name: str,
        max_datagrams_per_poll: int = DEFAULT_MAX_DATAGRAMS_PER_POLL,
        event_log_size: int = DEFAULT_EVENT_LOG_SIZE,
        max_parsed_per_poll: int = DEFAULT_MAX_PARSED_PER_POLL,
        relock_after_s: float = DEFAULT_RELOCK_AFTER_S,
        max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
        check_rates: bool = False,
    ) -> None:
        for nm, v in (
            ("max_datagrams_per_poll", max_datagrams_per_poll),
            ("event_log_size", event_log_size),
            ("max_parsed_per_poll", max_parsed_per_poll),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise InputError(f"{nm}: expected a positive integer, got {v!r}")
        if isinstance(relock_after_s, bool) or not isinstance(relock_after_s, (int, float)) or \
                not relock_after_s > 0:  # NaN fails this too; inf: never released by silence
            raise InputError(f"relock_after_s: expected a positive number of seconds (or inf), "
                             f"got {relock_after_s!r}")
        if isinstance(max_rate_hz, bool) or not isinstance(max_rate_hz, (int, float)) or \
                not 0 < max_rate_hz < math.inf:
            raise InputError(f"max_rate_hz: expected a positive, finite number of packets a "
                             f"second, got {max_rate_hz!r}")
        self.max_rate_hz = float(max_rate_hz)
        self._flood_level = 0.0  # the leaky bucket (module notes, Floods)
        self._flood_level_t: float | None = None
        self._flooding = False
        self._transport = transport
        self._allowed = allowed_senders
        self.name = name
        self._max_per_poll = int(max_datagrams_per_poll)
        self._max_parsed = int(max_parsed_per_poll)
        self.relock_after_s = float(relock_after_s)
        self._locked: Address | None = None
        self._locked_last_s: float | None = None
        self.parsed = 0  # datagrams parsed, in all (tests bound the work per poll with it)
        self._stats = PacketStats(lost=0 if self.NUMBERED else None)
        self._seq_last: int | None = None  # the locked sender's last number (stats.lost)
        self._events: collections.deque[tuple[float, str, str]] = collections.deque(
            maxlen=int(event_log_size)
        )
        self._closed = False
        # two time lines (module notes): alternations' loop times, and whether in conflict
        self._ooo_since_ok = False
        self._alternations = Alternations(TIME_LINES_AFTER, TIME_LINES_WINDOW_S)
        self._two_lines = False
        # time-line state (committed only on acceptance)
        self._last_key: float | None = None
        # The loop time of the poll before the one that accepted _last_key: the packet arrived
        # after it (a poll reads what waited since the last one, a backlog after a stall).
        self._last_key_now_s: float | None = None
        self._poll_now_s = -math.inf  # this poll's loop time, and the one before it
        self._poll_prev_s = -math.inf
        self._last_payload: bytes | None = None
        self._ooo_run = 0
        #: The check of the rates against the attitude (see _check_rates), if kept.
        self.rate_check: RateCheck | None = \
            RateCheck(max_rate_rad_s=MAX_BODY_RATE_RAD_S) if check_rates else None

    # -- public -----------------------------------------------------------------------------
    @property
    def stats(self) -> PacketStats:
        """Live counters (use ``stats.copy()`` for a snapshot)."""
        return self._stats

    @property
    def events(self) -> collections.deque[tuple[float, str, str]]:
        """Bounded log of ``(now_s, reason, detail)``: every rejection, transport errors
        (``transport_error``), resyncs (``resync``) and bad clocks (``bad_clock``)."""
        return self._events

    @property
    def local_address(self) -> Address:
        """``(host, port)`` the source listens on."""
        return self._transport.local_address

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def allowed_senders(self) -> frozenset[str]:
        """Sender IPs accepted (empty = any; only possible on loopback)."""
        return self._allowed

    @property
    def locked_sender(self) -> Address | None:
        """``(ip, port)`` the source is locked onto (None: the next valid sender locks)."""
        return self._locked

    def fileno(self) -> int:
        """The socket's descriptor (a poller waits on it; -1 when there is none, e.g. closed
        or a transport without one)."""
        sock = getattr(self._transport, "_sock", None)
        return sock.fileno() if sock is not None else -1

    def reset_sender_lock(self) -> None:
        """Release the sender lock and forget a rate mismatch (the operator's reset): the next
        valid sender locks."""
        self._locked = None
        self._locked_last_s = None
        self._stats.locked_sender = None
        self._seq_last = None  # (a new sender counts from its own first number)
        if self.rate_check is not None:
            self.rate_check.reset()

    def discard_waiting(self, now_s: float, *, at_most: int = 100_000) -> int:
        """Drop the datagrams waiting now, counted as ``stale`` (module notes, Before the first
        poll); at most ``at_most`` of them (a flood while draining cannot hold the caller).
        The sender lock still goes to the first sender: unlocked, the oldest datagrams are
        parsed, in arrival order, until one is valid (at most ``max_parsed_per_poll``; one that
        is not counts under its own reason), and its sender is locked, its motion dropped.
        Returns how many datagrams were read. Never raises. One ``stale`` event says it for
        them all."""
        n = stale = 0
        budget = self._max_parsed
        allowed = self._allowed
        try:
            while n < at_most:
                batch = self._transport.recv_nowait(self._max_per_poll)
                n += len(batch)
                for data, sender in batch:
                    if self._locked is not None or budget <= 0 or \
                            (allowed and sender[0] not in allowed):
                        stale += 1
                        continue
                    try:
                        self._prefilter(data)
                    except PacketRejected:
                        stale += 1
                        continue
                    budget -= 1
                    parsed: list[FlightSample] = []
                    self._parse(now_s, data, sender, parsed)  # locks, or counts its rejection
                    stale += len(parsed)
                if len(batch) < self._max_per_poll:
                    break
        except OSError as exc:
            self._stats.transport_errors += 1
            self._log(now_s, "transport_error", f"{type(exc).__name__}: {exc}")
        self._stats.received += n
        if stale:
            rej = self._stats.rejected
            rej["stale"] = rej.get("stale", 0) + stale
            self._log(now_s, "stale", f"{stale} datagrams waiting before the first poll, dropped"
                      + (f"; locked onto the first sender, {self._locked[0]}:{self._locked[1]}"
                         if self._locked is not None else ""))
        return n

    def poll(self, now_s: float) -> FlightSample | None:
        """Read waiting packets, validate them, return the newest accepted sample or None.

        Never blocks, never raises (see the module notes). ``now_s`` is the loop's clock
        (seconds, any origin); it stamps events and, with ``timestamp="arrival"``, the samples.
        The poll's older valid samples count as ``superseded``.
        """
        samples = self.poll_all(now_s)
        if len(samples) > 1:
            st = self._stats
            st.accepted -= len(samples) - 1
            for _ in samples[:-1]:
                self._reject(now_s, "superseded", "a newer valid packet came in the same poll")
        return samples[-1] if samples else None

    def poll_all(self, now_s: float) -> list[FlightSample]:
        """Like :meth:`poll`, but every valid sample of the poll, oldest first (at most
        ``max_parsed_per_poll``; all count as accepted).

        The live loop's gate uses this to prefer a sample that continues the stream over a
        newer one that jumps (:meth:`~spheresim.runtime.gate.SampleGate.check_poll`): with only
        the newest, a forged packet sent right after each genuine one would hide them all.
        """
        try:
            return self._poll(now_s)
        except Exception as exc:  # pragma: no cover - defence in depth, must never happen
            self._log(float("nan"), "unparsable", f"internal error in poll: {exc!r}")
            return []

    def close(self) -> None:
        """Close the transport (idempotent); later polls return None."""
        if not self._closed:
            self._closed = True
            try:
                self._transport.close()
            except OSError:  # pragma: no cover
                pass

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        h, p = self.local_address
        return f"{type(self).__name__}({h}:{p}, {'closed' if self._closed else 'open'})"

    # -- machinery --------------------------------------------------------------------------
    def _log(self, t: float, reason: str, detail: str) -> None:
        self._events.append((t, reason, detail[:300]))

    def _reject(self, now_s: float, reason: str, detail: str) -> None:
        rej = self._stats.rejected
        rej[reason] = rej.get(reason, 0) + 1
        self._log(now_s, reason, detail)

    def _poll(self, now_s: float) -> list[FlightSample]:
        if self._closed:
            return []
        try:
            t = float(now_s)
        except (TypeError, ValueError):
            t = float("nan")
        if not math.isfinite(t):
            self._stats.bad_clock += 1
            self._log(float("nan"), "bad_clock", f"poll(now_s={now_s!r}): expected a finite time")
            return []
        self._poll_prev_s, self._poll_now_s = self._poll_now_s, t
        try:
            datagrams = self._transport.recv_nowait(self._max_per_poll)
        except OSError as exc:
            self._stats.transport_errors += 1
            self._log(t, "transport_error", f"{type(exc).__name__}: {exc}")
            return []
        finally:
            drops = getattr(self._transport, "kernel_drops", None)
            if drops is not None:
                self._stats.kernel_drops = drops
        st = self._stats
        st.received += len(datagrams)
        # The lock is released when its sender has been silent too long (a restart).
        if self._locked is not None and self._locked_last_s is not None and \
                t - self._locked_last_s > self.relock_after_s:
            self._log(t, "sender_lock_released",
                      f"{self._locked[0]}:{self._locked[1]} silent for "
                      f"{t - self._locked_last_s:.3g} s")
            self.reset_sender_lock()
        # 1. cheap checks, no parsing: sender (allow-list, lock), size and header
        allowed, locked = self._allowed, self._locked
        candidates: list[tuple[bytes, Address]] = []
        for data, sender in datagrams:
            if allowed and sender[0] not in allowed:
                self._reject(t, "sender_not_allowed",
                             f"from {sender[0]}:{sender[1]} ({len(data)} bytes)")
                continue
            if locked is not None and sender != locked:
                self._reject(t, "sender_not_locked",
                             f"from {sender[0]}:{sender[1]} ({len(data)} bytes); locked onto "
                             f"{locked[0]}:{locked[1]}")
                continue
            try:
                self._prefilter(data)
            except PacketRejected as rej:
                self._reject(t, rej.reason, rej.detail)
                continue
            if self._flood(t):
                self._reject(t, "flood", f"from {sender[0]}:{sender[1]}: more than "
                                         f"{self.max_rate_hz:g} packets a second")
                continue
            candidates.append((data, sender))
        # 2. parse at most max_parsed_per_poll. Unlocked: in arrival order until one is valid
        #    (the first sender locks, not the loudest); then only the newest of the locked
        #    sender's, in order (the order checks see them as they came).
        budget = self._max_parsed
        samples: list[FlightSample] = []
        i = 0
        while self._locked is None and i < len(candidates) and budget > 0:
            data, sender = candidates[i]
            i += 1
            budget -= 1
            self._parse(t, data, sender, samples)
        keep: list[tuple[bytes, Address]] = []
        for data, sender in candidates[i:]:
            if self._locked is not None and sender != self._locked:
                self._reject(t, "sender_not_locked",
                             f"from {sender[0]}:{sender[1]} ({len(data)} bytes); locked onto "
                             f"{self._locked[0]}:{self._locked[1]}")
            else:
                keep.append((data, sender))
        n_old = max(0, len(keep) - budget)
        if n_old:
            # the oldest and the newest budget - 1 (module notes: why the oldest), unless the
            # oldest was parsed above
            keep = keep[:1] + keep[1 + n_old:] if budget > 1 and i == 0 else keep[n_old:]
        for _ in range(n_old):
            self._reject(t, "superseded", f"not parsed: more than {self._max_parsed} packets "
                                          "in the same poll")
        for data, sender in keep:
            self._parse(t, data, sender, samples)
        if samples:
            st.accepted += len(samples)
            st.last_accepted_s = t
        if st.lost is not None and self._locked is not None:
            for data, sender in candidates:  # every one of the locked sender's that came
                if sender == self._locked:
                    self._count_sequence(data)
        return samples

    def _count_sequence(self, data: bytes) -> None:
        """The gaps in the locked sender's sequence numbers into ``stats.lost``: a number
        past the next is that many lost; one that fills a recent gap came late; one far
        behind, or a 1, is a new count (the simulator restarted it)."""
        seq = self._sequence_number(data)
        if seq is None:
            return
        st, last = self._stats, self._seq_last
        if last is None or seq == 1 or seq < last - _REORDER_WINDOW:
            self._seq_last = seq
        elif seq > last:
            st.lost = (st.lost or 0) + seq - last - 1
            self._seq_last = seq
        elif seq < last and st.lost:
            st.lost -= 1  # it was counted lost when the gap appeared

    def _flood(self, t: float) -> bool:
        """One more packet past the cheap checks at loop time ``t``: whether the sender is
        flooding (module notes, Floods)."""
        rate = self.max_rate_hz
        if self._flood_level_t is not None:
            self._flood_level = max(0.0, self._flood_level - rate * (t - self._flood_level_t))
        self._flood_level_t = t
        # capped at two seconds' worth, so that a flood's end is seen within 1.5 s
        self._flood_level = min(self._flood_level + 1.0, 2.0 * rate)
        if not self._flooding and self._flood_level > rate:
            self._flooding = True
            self._log(t, "flood_start", f"more than {rate:g} packets in a second: none used")
        elif self._flooding and self._flood_level <= 0.5 * rate:
            self._flooding = False
            self._log(t, "flood_end", f"the rate is below {rate:g} packets a second again")
        return self._flooding

    def _parse(self, t: float, data: bytes, sender: Address,
               samples: list[FlightSample]) -> None:
        """Parse one datagram; a valid one is appended to ``samples``. The first valid packet
        locks its sender."""
        self.parsed += 1
        try:
            sample = self._decode(data, t)
        except PacketRejected as rej:
            self._reject(t, rej.reason, rej.detail)
            return
        except Exception as exc:  # a parser bug or an exotic packet: never out of poll
            self._reject(t, "unparsable", f"{type(exc).__name__}: {exc}")
            return
        if self._locked is None:
            self._locked = sender
            self._stats.locked_sender = sender
            self._stats.relocks += 1
        self._locked_last_s = t
        if self._two_lines and t - self._alternations.last_s >= TIME_LINES_WINDOW_S:
            self._two_lines = False
            self._log(t, "conflict_end", f"{TIME_LINES_WINDOW_S:g} s of one time line")
        if self._two_lines:
            self._reject(t, "conflicting_streams", "two time lines from one sender: none used")
            return
        samples.append(sample)

    def _prefilter(self, data: bytes) -> None:
        """Cheap checks before parsing (size, header); raise :class:`PacketRejected`."""

    #: Whether the datagrams carry the sender's sequence number (:meth:`_sequence_number`):
    #: then ``stats.lost`` counts the ones that never came.
    NUMBERED = False

    def _sequence_number(self, data: bytes) -> int | None:
        """The sender's number of a datagram that passed the cheap checks, read without
        parsing it (None: it has none); a source with :attr:`NUMBERED` datagrams overrides
        it."""
        return None

    def _decode(self, data: bytes, now_s: float) -> FlightSample:  # pragma: no cover
        raise NotImplementedError

    def _check_order(self, key: float | None, payload: bytes, now_s: float, *,
                     key_is_frame_time: bool) -> bool:
        """Time-line checks of a packet about to be accepted at loop time ``now_s``; returns
        True for a resync.

        ``key`` is the packet's time (None: the packet has none). With ``key_is_frame_time``
        (a simulation clock) an equal key is a duplicate (the same simulation frame), and a key
        ahead of the last accepted one by more than :data:`MAX_SIM_SPEED` times the loop time
        since that one arrived (at the earliest, the poll before the one that read it: a
        backlog read in one poll spans the time it waited), plus :data:`TIME_LEAP_SLACK_S`, is
        a ``time_leap``: one forged packet with a far-future time would otherwise make every
        genuine packet after it out of order.
        Otherwise (a coarse or constant clock, e.g. FlightGear's Unix seconds, which a change
        of the time of day moves) equal keys are fine and leaps are not checked. A payload
        identical to the last accepted one is always a duplicate. Nothing is changed unless it
        raises out_of_order or time_leap, which count towards a resync.
        """
        if self._last_payload is not None and payload == self._last_payload:
            raise PacketRejected("duplicate", "same payload as the last accepted packet")
        if key is None or self._last_key is None:
            return False
        if key < self._last_key:
            reason, detail = "out_of_order", f"packet time {key!r} < last accepted " \
                                             f"{self._last_key!r}"
        elif key == self._last_key and key_is_frame_time:
            raise PacketRejected("duplicate", f"same packet time {key!r} as the last accepted")
        elif key_is_frame_time and self._last_key_now_s is not None and \
                key - self._last_key > MAX_SIM_SPEED * max(0.0, now_s - self._last_key_now_s) \
                + TIME_LEAP_SLACK_S:
            reason, detail = "time_leap", (
                f"packet time {key!r} is {key - self._last_key:.6g} s after the last accepted, "
                f"which arrived at most {now_s - self._last_key_now_s:.6g} s of loop time ago "
                f"(at most {MAX_SIM_SPEED:g}x that + {TIME_LEAP_SLACK_S:g} s)")
        else:
            return False
        if self._ooo_run + 1 >= RESYNC_AFTER_PACKETS:
            return True
        self._ooo_run += 1
        if reason == "out_of_order":
            self._ooo_since_ok = True
        raise PacketRejected(reason, detail)

    def _check_rates(self, packet_t: float | None, R_nb, omega_rad_s, now_s: float, *,
                     t_resolution_s: float = 0.0) -> None:
        """Feed :attr:`rate_check` a sample on the time line (sender's time ``packet_t`` s: a
        sample without one is not checked); raise ``rate_mismatch`` while the stream is in a
        mismatch (:mod:`~spheresim.sources.live.rate_check`; ``t_resolution_s``, the time's
        resolution: see ``RateCheck.update``). Call it after
        :meth:`_commit_order`: a rejected packet is still on the stream's time line."""
        check = self.rate_check
        if check is None or packet_t is None:
            return
        was = check.mismatch
        if check.update(packet_t, R_nb, omega_rad_s, t_resolution_s=t_resolution_s):
            if not was:
                self._log(now_s, "rate_mismatch_start", check.describe())
            raise PacketRejected("rate_mismatch", "the body rates disagree with the attitude's "
                                 "change; nothing used until RESET")

    def _commit_order(self, key: float | None, payload: bytes, now_s: float, resync: bool) -> None:
        if resync:
            self._stats.resyncs += 1
            self._log(
                now_s,
                "resync",
                f"{RESYNC_AFTER_PACKETS} consecutive packets off the time line (out of order or "
                f"leaping ahead): new time line from "
                f"{key!r} (was {self._last_key!r})",
            )
        if key is not None:
            self._last_key = key
            self._last_key_now_s = self._poll_prev_s
        self._last_payload = payload
        self._ooo_run = 0
        if self._ooo_since_ok and not resync:  # in order after out of order: an alternation
            alt = self._alternations
            if alt.add(now_s) and not self._two_lines:
                self._two_lines = True
                self._log(now_s, "conflict_start", (
                    f"{len(alt)} alternations of packets out of order and in order within "
                    f"{TIME_LINES_WINDOW_S:g} s: two time lines from one sender, none used"))
        self._ooo_since_ok = False
