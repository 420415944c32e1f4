"""The steady tick in one compiled call on one handle: :func:`steady_tick`.

:func:`~.rtcore.tick_core` takes 29 arguments. On this project's 2-core machine numba's
dispatcher spends ~0.3 µs on each (its type and its unboxing): 9 µs a call, the law itself
under 1 µs, and the loop's Python gathering them cost as much again. Here the buffers that
stay the same arrays for a whole run are gathered once into a :class:`SteadyBuffers` handle
(a numba ``StructRef``: passing it costs one argument, and a function taking it caches to
disk, where a ``jitclass`` would not), and the few that a run may replace are passed
explicitly each tick:

- the supervisor's ``home``, packed path and packed soft start (replaced on each plan);
- the playback queue's segments and lengths (replaced when a burst grows the queue).

Every buffer in the handle is its owner's own array (no copies: the Python side writes
them in place, the compiled side sees it). The owners never replace them during a run
(``tests/test_runtime_steady.py`` checks each field's memory against its owner's array at the
end of a run from homing to parked).

:func:`steady_tick` checks the live chain's epoch against the one the program was set for
(a record of a new epoch needs the supervisor's Python step) and then runs
:func:`~.rtcore.tick_core`, the one implementation of the tick's laws.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np
from numba.core import types as nbt
from numba.experimental import structref
from numba.extending import overload

from . import front_ring as fr
from . import rtcore

#: The handle's fields, in :func:`new_buffers`' order: the supervisor's program, trip
#: thresholds and feedback state; this tick's feedback (the simulated drive's state, or the
#: loop's buffer a real drive's feedback is copied into); the reference guard's parameters,
#: state, request and output; the playback's state, current segment and point; the
#: controller's row, state and raw command; the command limiter's parameters, counts and
#: output; the live chain's shaper row, state, capability flags, last target and the front
#: ring's info block; the shaper's tolerance (rad).
STEADY_FIELDS: tuple[str, ...] = ("prog", "trip", "x", "fbx", "gp", "gs", "req", "gout", "pb",
                                  "cur", "live", "crow", "cstate", "vraw", "cp", "counts", "v",
                                  "srow", "sstate", "scap", "qtgt", "info", "stol")


@structref.register
class SteadyBuffersType(nbt.StructRef):
    """numba's type of :class:`SteadyBuffers` (its fields' array kinds)."""

    def preprocess_fields(self, fields):
        return tuple((name, nbt.unliteral(t)) for name, t in fields)


class SteadyBuffers(structref.StructRefProxy):
    """The steady tick's run-long buffers (:data:`STEADY_FIELDS`), for :func:`steady_tick`;
    made by :func:`new_buffers`."""


structref.define_boxing(SteadyBuffersType, SteadyBuffers)


def _new(prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp, counts,
         v, srow, sstate, scap, qtgt, info, stol):  # pragma: no cover - compiled calls only
    raise NotImplementedError


@overload(_new)
def _new_typed(prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp,
               counts, v, srow, sstate, scap, qtgt, info, stol):
    # The handle's type from its fields' own kinds (read-only or not, 1-D or 2-D, ...).
    # define_proxy's constructor does the same but is compiled anew in every process (1-1.5 s
    # here); this one is cached with _new_buffers.
    typ = SteadyBuffersType(list(zip(STEADY_FIELDS, (
        prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp, counts, v,
        srow, sstate, scap, qtgt, info, stol), strict=True)))

    def impl(prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp,
             counts, v, srow, sstate, scap, qtgt, info, stol):
        st = structref.new(typ)
        st.prog = prog
        st.trip = trip
        st.x = x
        st.fbx = fbx
        st.gp = gp
        st.gs = gs
        st.req = req
        st.gout = gout
        st.pb = pb
        st.cur = cur
        st.live = live
        st.crow = crow
        st.cstate = cstate
        st.vraw = vraw
        st.cp = cp
        st.counts = counts
        st.v = v
        st.srow = srow
        st.sstate = sstate
        st.scap = scap
        st.qtgt = qtgt
        st.info = info
        st.stol = stol
        return st
    return impl


@nb.njit(cache=True)
def _new_buffers(prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp,
                 counts, v, srow, sstate, scap, qtgt, info, stol):
    return _new(prog, trip, x, fbx, gp, gs, req, gout, pb, cur, live, crow, cstate, vraw, cp,
                counts, v, srow, sstate, scap, qtgt, info, stol)


def new_buffers(**fields: Any) -> SteadyBuffers:
    """The handle on the given buffers (keywords: :data:`STEADY_FIELDS`; arrays as their owners
    hold them, ``stol`` a float in rad).

    Raises
    ------
    TypeError
        A field is missing or unknown.
    """
    missing = [f for f in STEADY_FIELDS if f not in fields]
    extra = [f for f in fields if f not in STEADY_FIELDS]
    if missing or extra:
        raise TypeError(f"new_buffers: missing {missing}, unknown {extra}")
    args = [fields[f] for f in STEADY_FIELDS]
    args[-1] = float(args[-1])
    return _new_buffers(*args)


@nb.njit(cache=True)
def steady_tick(b: Any, home: np.ndarray, hp: np.ndarray, sp: np.ndarray,
                segs: np.ndarray, segdt: np.ndarray, t: float) -> int:
    """One steady tick (:func:`~.rtcore.tick_core`) on the handle ``b`` and the buffers a run
    may replace (the supervisor's home (3,), packed path and soft start; the playback queue's
    segments and lengths) at loop time ``t`` (s). Returns what ``tick_core`` returns, or
    :data:`~.rtcore.TICK_PYTHON` when the live chain's epoch is not the program's."""
    if b.info[fr.I_EPOCH] != b.prog[rtcore.PR_EPOCH]:
        return rtcore.TICK_PYTHON
    return rtcore.tick_core(b.prog, home, hp, sp, b.trip, b.fbx, b.x, b.gp, b.gs, b.req, b.gout,
                            b.pb, b.cur, segs, segdt, b.live, b.crow, b.cstate, b.vraw, b.cp,
                            b.counts, b.v, t, b.srow, b.sstate, b.stol, b.scap, b.qtgt,
                            b.info[fr.I_NOM])


@nb.njit(cache=True)
def rehearse(b: Any, s: Any, home: np.ndarray, hp: np.ndarray, sp: np.ndarray,
             segs: np.ndarray, segdt: np.ndarray, ssegs: np.ndarray, ssegdt: np.ndarray,
             t: float) -> int:
    """A dry run of :func:`steady_tick` at ``t`` (s): the state of the handle ``b`` and of the
    queue ``segs``, ``segdt`` copied into the scratch handle ``s`` and queue ``ssegs``,
    ``ssegdt`` (same kinds and shapes), then the tick on the scratch. Nothing of ``b`` or the
    queue is written; the tick's code and its buffers are in the caches afterwards (the
    clock's prefetch, :class:`~.clock.MonotonicClock`). The parameters ``trip``, ``gp`` and
    ``cp`` (read-only) are the scratch's own copies."""
    s.prog[:] = b.prog
    s.x[:] = b.x
    s.fbx[:] = b.fbx
    s.gs[:] = b.gs
    s.req[:] = b.req
    s.gout[:] = b.gout
    s.pb[:] = b.pb
    s.cur[:] = b.cur
    s.live[:] = b.live
    s.crow[:] = b.crow
    s.cstate[:] = b.cstate
    s.vraw[:] = b.vraw
    s.counts[:] = b.counts
    s.v[:] = b.v
    s.srow[:] = b.srow
    s.sstate[:] = b.sstate
    s.scap[:] = b.scap
    s.qtgt[:] = b.qtgt
    s.info[:] = b.info
    ssegs[:] = segs
    ssegdt[:] = segdt
    return steady_tick(s, home, hp, sp, ssegs, ssegdt, t)
