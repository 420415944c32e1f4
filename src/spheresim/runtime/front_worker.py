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
import struct
from typing import Any

import numpy as np

__all__ = ["FrontWorker"]


_SAMPLE = struct.Struct("<19d")  # t, R_nb (9, row-major), euler (3), omega (3), force (3)


def pack_sample(sample) -> bytes:
    """A checked sample as 19 little-endian doubles (NaN force: none): a pickled dataclass of
    four arrays cost the loop's tick several times more to send (measured with py-spy)."""
    f = sample.specific_force_body_m_s2
    return _SAMPLE.pack(sample.t_s, *sample.R_nb.ravel().tolist(),
                        *sample.euler_rad.tolist(), *sample.omega_body_rad_s.tolist(),
                        *(f.tolist() if f is not None else (math.nan,) * 3))


def unpack_sample(data: bytes):
    """The :class:`~.live_chain.CheckedSample` of :func:`pack_sample`'s bytes."""
    from .live_chain import CheckedSample

    v = _SAMPLE.unpack(data)
    f = np.array(v[16:19])
    return CheckedSample(v[0], np.array(v[1:10]).reshape(3, 3), np.array(v[10:13]),
                         np.array(v[13:16]), None if np.isnan(f).all() else f)


def _serve(conn, limits, cueing: str, cueing_params) -> None:
    """The worker process: a FrontEnd answering requests until the pipe closes."""
    from ..pipeline.front import FrontEnd

    front = FrontEnd(limits, cueing=cueing, cueing_params=cueing_params)
    front.warm_up()
    conn.send(("ready",))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        kind = msg[0]
        if kind == "reset":
            _, epoch, sample, anchor = msg
            front.reset(unpack_sample(sample), q_anchor=anchor)
        elif kind == "step":
            _, epoch, sample, dt = msg
            try:
                _, q_t = front.target(unpack_sample(sample), dt)
                conn.send((epoch, np.asarray(q_t, dtype=float)))
            except Exception as exc:  # a bad sample must not end the worker: say so
                conn.send((epoch, repr(exc)[:200]))
        elif kind == "stop":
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
        if not parent.poll(self.start_timeout_s):
            self.close()
            raise SpheresimError(f"the front-end worker did not start within "
                                 f"{self.start_timeout_s:g} s")
        parent.recv()
        self.alive = True

    @property
    def pid(self) -> int:
        """The worker's process id (0 before :meth:`start`)."""
        return int(self._proc.pid) if self._proc is not None and self._proc.pid else 0

    def reset(self, epoch: int, sample, anchor_q: np.ndarray) -> None:
        """Ask the worker to restart on ``sample`` nearest ``anchor_q`` (rad)."""
        self._send(("reset", epoch, pack_sample(sample), np.asarray(anchor_q, dtype=float)))

    def step(self, epoch: int, sample, dt_s: float) -> None:
        """Ask for the joint target of the next ``sample``, ``dt_s`` (s) after the previous."""
        self._send(("step", epoch, pack_sample(sample), float(dt_s)))

    def replies(self) -> list[tuple[int, Any]]:
        """The answers that have arrived, in order: ``(epoch, q_target or error text)``. Never
        blocks."""
        out: list[tuple[int, Any]] = []
        if not self.alive:
            return out
        try:
            while self._conn.poll():
                out.append(self._conn.recv())
        except (EOFError, OSError):
            self.alive = False
        return out

    def _send(self, msg) -> None:
        if not self.alive:
            return
        try:
            self._conn.send(msg)
        except (BrokenPipeError, OSError):
            self.alive = False

    def close(self) -> None:
        """Stop the worker (politely, then by force) and close the pipe."""
        if self._conn is not None:
            try:
                self._conn.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
        if self._proc is not None:
            self._proc.join(timeout=2.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()
        self.alive = False
