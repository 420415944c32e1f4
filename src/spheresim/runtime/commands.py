"""Operator commands from the keyboard and from a local UDP port.

UDP command protocol
--------------------
The loop binds ``127.0.0.1:PORT`` (loopback only: no other machine can reach it). A reader
*process* of its own (:mod:`~._command_reader`) drains the port completely, on the other core,
whatever the real-time loop is doing, so a flood of other datagrams cannot push an e-stop out
of the kernel's queue unless it outruns that process (a thread could not: it seldom got the
interpreter lock from the busy loop, and lost an ESTOP in a flood). The loop reads what the
reader forwards (only accepted commands, ESTOPs first) once per tick without blocking. One
command per datagram, ASCII, at most 64 bytes, case-insensitive word, surrounding white space
ignored:

==========================  ==================================================================
``ESTOP [reason]``           e-stop at once (latched until ``RESET``); the optional reason is
                             logged. Never rate-limited, never needs a token.
``RESET <token>``            leave e-stop for ``idle`` (the machine does not move), or clear a
                             latched fault once parked
``START <token>``            home and engage again after a ``RESET`` (a reset never restarts
                             by itself)
``PARK``                     park the machine (the run goes on, parked)
``STATUS``                   ask for the state (no effect)
==========================  ==================================================================

``<token>`` is the operator's token: printed on the operator's console when ``spheresim run``
starts (random, 8 hex digits, new for every run) or set with ``--command-token``. Without it
another local process can stop or park the machine but never re-arm it. (Over the keyboard no
token is needed: whoever is at the console is the operator.)

Precedence and rate limits: an ``ESTOP`` is forwarded the moment it is read and applied first in
the loop's next tick (zero volts in that tick). The other commands are limited to
:data:`COMMAND_RATE_PER_S` (burst :data:`COMMAND_BURST`); beyond that they are rejected as
``rate_limited``. The reader judges junk by its first byte (no copy, no decoding): a datagram
that cannot start a command word is ``unknown_command`` (printable) or ``not_ascii``.

Replies: every accepted command gets ``OK <COMMAND> <state>`` with the supervisor's state
*after* the command (sent by the loop once its supervisor step has taken the command). A
rejected datagram gets ``ERR <reason>``, at most :data:`ERROR_REPLY_RATE_PER_S` a second (a
flood gets no flood of replies; the rest are counted as ``replies_suppressed``). Rejection
reasons: ``not_ascii``, ``too_long``, ``empty``, ``unknown_command``, ``bad_argument``,
``token_required``, ``bad_token``, ``rate_limited``, ``not_loopback``. The kernel's drops on the
port (its receive buffer full: Linux ``SO_RXQ_OVFL`` and ``SO_MEMINFO``) are counted as
``kernel_drops``. A ``RESET`` also releases the flight source's sender lock (see
:mod:`spheresim.sources.live.base`).

Keyboard
--------
When standard input is a terminal, a thread reads lines: ``e`` or ``estop`` (e-stop), ``r`` or
``reset``, ``s`` or ``start``, ``p`` or ``park``, ``q`` or ``quit`` (park, then end the run).
"""

from __future__ import annotations

import collections
import json
import os
import secrets
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from ..errors import InputError, SpheresimError
from ._command_reader import TOKEN_COMMANDS, UDP_COMMANDS, parse_command

__all__ = ["COMMAND_BURST", "COMMAND_RATE_PER_S", "CommandPort", "CommandPortError",
           "ERROR_REPLY_RATE_PER_S",
           "KeyboardCommands", "TOKEN_COMMANDS", "UDP_COMMANDS", "check_token", "new_token",
           "parse_command"]

#: Commands other than ESTOP accepted per second (token bucket) and the burst allowed.
COMMAND_RATE_PER_S = 20.0
COMMAND_BURST = 10
#: ``ERR`` replies sent per second at most (burst the same).
ERROR_REPLY_RATE_PER_S = 100.0
#: Kernel receive buffer asked for (bytes; the kernel caps it at ``net.core.rmem_max`` and
#: doubles it for its bookkeeping).
_RCVBUF_BYTES = 4 << 20
#: Bytes of forwarded lines the loop reads per tick at most, and OK replies it sends per tick.
_READ_PER_TICK = 16384
_REPLIES_PER_TICK = 32
_PENDING_MAX = 4096
_READER = Path(__file__).with_name("_command_reader.py")

Handler = Callable[[str, str], str]
"""handler(command, reason) -> the state (a string for the reply)."""


def new_token() -> str:
    """A fresh random operator token (8 hex digits)."""
    return secrets.token_hex(4)


def check_token(token: object, *, what: str = "--command-token") -> str:
    """Validate an operator token: 4..32 printable ASCII characters without spaces.

    Raises
    ------
    InputError
        Naming ``what``, the value and what is expected.
    """
    if not isinstance(token, str) or not 4 <= len(token) <= 32 or \
            not all(33 <= ord(c) < 127 for c in token):
        raise InputError(f"{what} {token!r}: expected 4 to 32 printable ASCII characters "
                         "without spaces")
    return token


class CommandPortError(SpheresimError, RuntimeError):
    """The command port stopped working during a run (its reader process ended)."""


class CommandPort:
    """The UDP command port (module docstring): a reader process, and the loop's side of it.

    The loop calls :meth:`poll` once per tick before its supervisor step (it applies what the
    reader forwarded: every ESTOP first, then the other commands in order) and
    :meth:`step_done` after it (it sends the ``OK`` replies with the state after the command).

    Parameters
    ----------
    port : int
        UDP port on 127.0.0.1 (0: any free one; see :attr:`address`).
    handler : callable(command, reason) -> str
        Applies a command (``"estop"``, ``"reset"``, ``"park"``, ``"start"``) and returns the
        state.
    token : str
        The operator's token that ``RESET`` and ``START`` must carry (:func:`check_token`).
    command_rate_per_s, command_burst : float
        Rate limit of the commands other than ``ESTOP``.

    Attributes
    ----------
    log : deque of (command or None, reason, sender)
        Datagrams for the event log (the loop drains it with ``popleft``); rejections are
        logged at most 50 a second (all are counted in :meth:`stats`).

    Raises
    ------
    InputError
        If the port cannot be bound or its reader cannot start (a safety input that cannot be
        opened is an error).
    """

    def __init__(self, port: int, handler: Handler, *, token: str,
                 command_rate_per_s: float = COMMAND_RATE_PER_S,
                 command_burst: float = COMMAND_BURST) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port < 65536:
            raise InputError(f"estop port = {port!r}; expected a UDP port 0..65535")
        self.token = check_token(token, what="command token")
        self.handler = handler
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            except OSError:
                pass
            self.sock.bind(("127.0.0.1", port))
        except OSError as exc:
            self.sock.close()
            raise InputError(f"cannot open the e-stop command port 127.0.0.1:{port}: {exc}") \
                from exc
        self.address = self.sock.getsockname()
        fd = self.sock.fileno()
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-I", str(_READER), str(fd), repr(float(command_rate_per_s)),
                 repr(float(command_burst)), repr(ERROR_REPLY_RATE_PER_S)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, pass_fds=(fd,), bufsize=0)
            assert self._proc.stdin is not None and self._proc.stdout is not None, \
                "stdin=PIPE and stdout=PIPE give pipes"
            self._reader_in, self._reader_out = self._proc.stdin, self._proc.stdout
            self._reader_in.write(self.token.encode() + b"\n")
        except OSError as exc:
            self.sock.close()
            raise InputError(f"cannot start the e-stop command port's reader: {exc}") from exc
        self.sock.setblocking(False)
        self._out = self._reader_out.fileno()
        os.set_blocking(self._out, False)
        # Readiness of the reader's pipe (data or its end), asked every tick without blocking:
        # a poll(2) with a zero timeout costs a quarter of a read that fails with EAGAIN (its
        # exception included; measured), and sees an ESTOP line as soon as the read would.
        self._ready = select.poll()
        self._ready.register(self._out, select.POLLIN | select.POLLHUP | select.POLLERR)
        self._partial = b""
        self._eof = False
        self.log: collections.deque[tuple[str | None, str, str]] = collections.deque(
            maxlen=1024)
        self._reader_stats: dict = {}
        self._replies: collections.deque[tuple[str, tuple]] = collections.deque()
        self.replies_sent = 0
        self.replies_dropped = 0
        self.applied = 0
        self._closed = False

    @property
    def helper_ids(self) -> list[int]:
        """The reader's process id (kept off the loop's core)."""
        return [self._proc.pid]

    # -- the loop's side -------------------------------------------------------------------------
    def poll(self) -> int:
        """Apply what the reader forwarded since the last call (never blocks; ESTOPs first).
        Returns how many commands were applied.

        Raises
        ------
        CommandPortError
            Once, if the reader process ended before :meth:`close` (the loop latches a fault
            and parks: a safety input is gone).
        """
        if self._eof or not self._ready.poll(0):
            return 0
        try:
            data = os.read(self._out, _READ_PER_TICK)
        except (BlockingIOError, InterruptedError):
            return 0
        if not data:
            self._eof = True
            if not self._closed:  # a safety input lost during the run: the loop faults, parks
                raise CommandPortError(
                    f"the e-stop command port's reader (pid {self._proc.pid}) ended: "
                    f"127.0.0.1:{self.address[1]} is no longer read")
            return 0
        data = self._partial + data
        lines = data.split(b"\n")
        self._partial = lines.pop()
        estops, others = [], []
        stats = None
        for raw in lines:
            kind, _, rest = raw.decode("ascii", "replace").partition(" ")
            if kind == "E":
                estops.append(rest)
            elif kind == "C":
                others.append(rest)
            elif kind == "R":
                reason, _, sender = rest.partition(" ")
                self.log.append((None, reason, sender.replace(" ", ":")))
            elif kind == "S":  # (cumulative counters: only the newest of a read is decoded;
                stats = rest   # the first tick's read holds all those sent before the run)
        if stats is not None:
            try:
                self._reader_stats = json.loads(stats)
            except ValueError:
                pass
        n = 0
        for i, rest in enumerate(estops):
            ip, port, reason = (rest.split(" ", 2) + ["", ""])[:3]
            sender = f"{ip}:{port}"
            if i == 0:  # one e-stop per tick; the others get their reply too
                self.handler("estop", f"udp {sender}" + (f": {reason}" if reason else ""))
            self.log.append(("ESTOP", "udp", sender))
            self._reply("ESTOP", ip, port)
            n += 1
        for rest in others:
            word, ip, port = (rest.split(" ") + ["", ""])[:3]
            sender = f"{ip}:{port}"
            self.log.append((word, "udp", sender))
            if word != "STATUS":
                self.handler(word.lower(), f"udp {sender}")
            self._reply(word, ip, port)
            n += 1
        self.applied += n
        return n

    def _reply(self, word: str, ip: str, port: str) -> None:
        if len(self._replies) >= _PENDING_MAX:
            self.replies_dropped += 1
            return
        try:
            self._replies.append((word, (ip, int(port))))
        except ValueError:
            pass

    def step_done(self, state: str) -> None:
        """The loop's supervisor step has run: answer the commands applied before it with the
        state ``state`` (at most 32 replies a tick; the rest on the next ticks)."""
        k = 0
        while self._replies and k < _REPLIES_PER_TICK:
            word, addr = self._replies.popleft()
            k += 1
            try:
                self.sock.sendto(f"OK {word} {state}".encode("ascii", "replace"), addr)
                self.replies_sent += 1
            except OSError:
                self.replies_dropped += 1

    def stats(self) -> dict:
        """Counters for the run report: the reader's (``received``, ``accepted``, ``rejected``
        by reason, ``estops``, ``kernel_drops``, ``err_replies``, ``replies_suppressed``) and
        the loop's (``applied``, ``replies_sent``, ``replies_dropped``)."""
        rs = self._reader_stats
        return {"port": self.address[1], "received": int(rs.get("received", 0)),
                "accepted": int(rs.get("accepted", 0)), "rejected": dict(rs.get("rejected", {})),
                "estops": int(rs.get("estops", 0)), "kernel_drops": rs.get("kernel_drops"),
                "err_replies": int(rs.get("err_replies", 0)),
                "replies_suppressed": int(rs.get("replies_suppressed", 0)),
                "applied": self.applied, "replies_sent": self.replies_sent,
                "replies_dropped": self.replies_dropped}

    def close(self, *, state: str | None = None) -> None:
        """Stop the reader (idempotent): its last forwarded lines and counters are read (and
        applied, then answered with ``state`` if given)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._reader_in.close()
        except OSError:
            pass
        end = time.monotonic() + 2.0
        while not self._eof and time.monotonic() < end:
            before = self._reader_stats
            self.poll()
            if not self._eof and self._reader_stats is before:
                time.sleep(0.002)
        if state is not None:
            while self._replies:
                self.step_done(state)
        try:
            self._proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._reader_out.close()
        self.sock.close()


_KEYS = {"e": "estop", "estop": "estop", "r": "reset", "reset": "reset", "s": "start",
         "start": "start", "p": "park", "park": "park", "q": "quit", "quit": "quit"}


class KeyboardCommands:
    """A thread reading operator commands from a terminal (module docstring).

    Parameters
    ----------
    handler : callable(command, reason) -> str
        Gets ``"estop"``, ``"reset"``, ``"start"``, ``"park"`` or ``"quit"``.
    stream : text stream, optional
        Default ``sys.stdin``.
    force : bool
        Start even if the stream is not a terminal (tests).

    Attributes
    ----------
    started : bool
        Whether the thread runs (only when the stream is a TTY, or ``force``).
    unknown : int
        Lines that were no command.
    """

    def __init__(self, handler: Handler, *, stream: TextIO | None = None,
                 force: bool = False) -> None:
        self.handler = handler
        self.stream = stream if stream is not None else sys.stdin
        self.unknown = 0
        self.commands: list[str] = []
        self._stop = False
        is_tty = False
        try:
            is_tty = bool(self.stream.isatty())
        except (AttributeError, ValueError):
            is_tty = False
        self.started = bool(is_tty or force)
        self._thread: threading.Thread | None = None
        if self.started:
            self._thread = threading.Thread(target=self._run, name="keyboard-commands",
                                            daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                line = self.stream.readline()
            except (OSError, ValueError):
                return
            if not line:
                return
            cmd = _KEYS.get(line.strip().lower())
            if cmd is None:
                if line.strip():
                    self.unknown += 1
                continue
            self.commands.append(cmd)
            self.handler(cmd, "keyboard")

    def join(self, timeout: float | None = None) -> None:
        """Wait for the reader thread to end."""
        if self._thread is not None:
            self._thread.join(timeout)

    def close(self) -> None:
        """Stop listening (idempotent)."""
        self._stop = True
