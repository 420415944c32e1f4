"""The front half's costly blocks (motion cueing and inverse kinematics) in a process of their
own, one sample ahead of the real-time loop.

Per sample the cueing and the inverse kinematics cost 0.3-3 ms of Python here, several control
periods at 1 kHz; run inside a tick they made that tick miss its deadline at every sample. The
loop's process keeps everything timing-dependent (the sample gate, the resynchronisation
decision, the reference shaper and the playback), so its reference stays continuous whatever
the worker's latency; the worker only turns samples into joint targets, in order:

- ``("reset", epoch, sample, anchor_q)``: restart the cueing and the IK on ``sample`` nearest
  ``anchor_q`` (the loop does the same reset itself, synchronously, so both agree);
- ``("step", epoch, sample, dt)``: answer ``(epoch, q_target)`` for the next sample.

Replies of an older epoch (sent before a resynchronisation) are dropped by the loop. A worker
that dies is seen as the end of its pipe; the loop then gets no more targets, its watchdog
holds and parks (and the chain reports the failure).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import select
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["FrontWorker"]


_NO_REPLIES: tuple = ()  # returned when nothing arrived: no new list a tick
_SAMPLE = struct.Struct("<19d")  # t, R_nb (9, row-major), euler (3), omega (3), force (3)


def _values(sample) -> tuple:
    """A checked sample's 19 numbers (t, R_nb row-major, euler, omega, force or NaN)."""
    f = sample.specific_force_body_m_s2
    return (sample.t_s, *sample.R_nb.ravel().tolist(), *sample.euler_rad.tolist(),
            *sample.omega_body_rad_s.tolist(), *(f.tolist() if f is not None else (math.nan,) * 3))


def _from_values(v) -> Any:
    """The :class:`~.gate.CheckedSample` of :func:`_values`' numbers."""
    from .gate import CheckedSample

    f = np.array(v[16:19])
    return CheckedSample(v[0], np.array(v[1:10]).reshape(3, 3), np.array(v[10:13]),
                         np.array(v[13:16]), None if np.isnan(f).all() else f)


def pack_sample(sample) -> bytes:
    """A checked sample as 19 little-endian doubles (NaN force: none): a pickled dataclass of
    four arrays cost the loop's tick several times more to send (measured with py-spy)."""
    return _SAMPLE.pack(*_values(sample))


def unpack_sample(data: bytes):
    """The :class:`~.gate.CheckedSample` of :func:`pack_sample`'s bytes."""
    return _from_values(_SAMPLE.unpack(data))


# The messages, fixed-size raw records on the pipe's file descriptors (a pickled tuple through
# multiprocessing's Connection cost the loop's tick ~25 µs a sample to send and receive here,
# measured with py-spy; a struct and one os.write/os.read a few µs):
# request: kind (0 reset, 1 step, 2 stop), epoch, the sample (19 doubles, pack_sample), dt (s),
# the anchor (3 doubles, rad); reply: epoch, status (0 target, 1 error, 2 ready), the target
# (3 doubles, rad), an error text (UTF-8, NUL-padded).
_REQUEST = struct.Struct("<Bxxxxxxxq19dd3d")
_REPLY = struct.Struct("<qq3d96s")
_RESET, _STEP, _STOP = 0, 1, 2
_OK, _ERROR, _READY = 0, 1, 2
_NAN3 = (math.nan,) * 3


def _request(kind: int, epoch: int, sample=None, dt: float = 0.0, anchor=_NAN3) -> bytes:
    v = _values(sample) if sample is not None else (math.nan,) * 19
    return _REQUEST.pack(kind, epoch, *v, dt, *anchor)


def _read_exact(fd: int, n: int) -> bytes:
    """``n`` bytes from the (blocking) descriptor ``fd``; fewer only at its end."""
    out = b""
    while len(out) < n:
        chunk = os.read(fd, n - len(out))
        if not chunk:
            break
        out += chunk
    return out


def _serve(conn, limits, cueing: str, cueing_params) -> None:
    """The worker process: a FrontEnd answering requests until the pipe closes."""
    from ..pipeline.front import FrontEnd

    fd = conn.fileno()
    front = FrontEnd(limits, cueing=cueing, cueing_params=cueing_params)
    front.warm_up()
    os.write(fd, _REPLY.pack(0, _READY, *_NAN3, b""))
    while True:
        try:
            data = _read_exact(fd, _REQUEST.size)
        except OSError:
            return
        if len(data) < _REQUEST.size:
            return  # the loop's end of the pipe is closed
        v = _REQUEST.unpack(data)
        kind, epoch = v[0], v[1]
        if kind == _RESET:
            front.reset(_from_values(v[2:21]), q_anchor=np.array(v[22:25]))
        elif kind == _STEP:
            try:
                _, q_t = front.target(_from_values(v[2:21]), v[21])
                q = np.asarray(q_t, dtype=float)
                msg = _REPLY.pack(epoch, _OK, float(q[0]), float(q[1]), float(q[2]), b"")
            except Exception as exc:  # a bad sample must not end the worker: say so
                text = repr(exc)[:96].encode("utf-8", "replace")
                msg = _REPLY.pack(epoch, _ERROR, *_NAN3, text)
            try:
                os.write(fd, msg)
            except OSError:
                return
        else:
            return


class FrontWorker:
    """The cueing and IK of one :class:`~spheresim.pipeline.front.FrontEnd` in a worker process.

    Parameters
    ----------
    limits, cueing, cueing_params
        As for :class:`~spheresim.pipeline.front.FrontEnd`.
    start_timeout_s : float
        How long :meth:`start` waits for the worker to be ready (imports, compiled laws).
    """

    def __init__(self, limits, *, cueing: str, cueing_params=None,
                 start_timeout_s: float = 60.0) -> None:
        self._args = (limits, cueing, cueing_params)
        self.start_timeout_s = float(start_timeout_s)
        self._proc: Any = None
        self._conn: Any = None
        self._ready: Any = None
        self._fd = -1  # the pipe's descriptor once started
        self._partial = b""
        self.alive = False

    def start(self) -> None:
        """Start the process and wait until it is ready (before the loop's clock starts)."""
        from ..errors import SpheresimError

        ctx = mp.get_context("spawn")  # no fork of a process with threads and open sockets
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, *self._args), daemon=True,
                                 name="spheresim-front")
        self._proc.start()
        child.close()
        self._conn = parent
        fd = parent.fileno()
        ready = select.poll()
        ready.register(fd, select.POLLIN | select.POLLHUP | select.POLLERR)
        if not ready.poll(self.start_timeout_s * 1000.0):
            self.close()
            raise SpheresimError(f"the front-end worker did not start within "
                                 f"{self.start_timeout_s:g} s")
        first = _read_exact(fd, _REPLY.size)
        if len(first) < _REPLY.size or _REPLY.unpack(first)[1] != _READY:
            self.close()
            raise SpheresimError("the front-end worker ended before it was ready")
        # From here on the loop's end never blocks: a worker that stops reading makes a send
        # fail (the worker is then given up: the watchdog holds and parks), and replies are
        # read as they come. Readiness is asked with poll(2) and a zero timeout (the
        # connection's own poll() went through multiprocessing's selector: ~14 µs a tick here
        # against ~1 µs, measured).
        os.set_blocking(fd, False)
        self._fd = fd
        self._ready = ready
        self._partial = b""
        self.alive = True

    @property
    def pid(self) -> int:
        """The worker's process id (0 before :meth:`start`)."""
        return int(self._proc.pid) if self._proc is not None and self._proc.pid else 0

    def reset(self, epoch: int, sample, anchor_q: np.ndarray) -> None:
        """Ask the worker to restart on ``sample`` nearest ``anchor_q`` (rad)."""
        a = np.asarray(anchor_q, dtype=float).reshape(3)
        self._send(_request(_RESET, epoch, sample, 0.0,
                            (float(a[0]), float(a[1]), float(a[2]))))

    def step(self, epoch: int, sample, dt_s: float) -> None:
        """Ask for the joint target of the next ``sample``, ``dt_s`` (s) after the previous."""
        self._send(_request(_STEP, epoch, sample, float(dt_s)))

    def replies(self) -> Sequence[tuple[int, Any]]:
        """The answers that have arrived, in order: ``(epoch, q_target or error text)``. Never
        blocks."""
        if not self.alive or not self._ready.poll(0):
            return _NO_REPLIES
        try:
            data = os.read(self._fd, 1 << 16)
        except (BlockingIOError, InterruptedError):
            return _NO_REPLIES
        except OSError:
            data = b""
        if not data:  # the worker's end is closed: it is gone
            self.alive = False
            return _NO_REPLIES
        data = self._partial + data
        n = len(data) // _REPLY.size * _REPLY.size
        self._partial = data[n:]
        out: list[tuple[int, Any]] = []
        for k in range(0, n, _REPLY.size):
            epoch, status, q0, q1, q2, text = _REPLY.unpack_from(data, k)
            if status == _OK:
                out.append((epoch, np.array((q0, q1, q2))))
            else:
                out.append((epoch, text.rstrip(b"\0").decode("utf-8", "replace")))
        return out

    def _send(self, msg: bytes) -> None:
        if not self.alive:
            return
        try:
            if os.write(self._fd, msg) != len(msg):  # a partial record: the stream is lost
                self.alive = False
        except OSError:  # BrokenPipeError, or BlockingIOError from a worker that stopped
            self.alive = False

    def close(self) -> None:
        """Stop the worker (politely, then by force) and close the pipe."""
        if self._conn is not None and self._fd >= 0:
            try:
                os.write(self._fd, _request(_STOP, 0, None))
            except OSError:
                pass
        if self._proc is not None:
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
        self.alive = False
