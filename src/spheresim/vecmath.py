"""sin and cos of four doubles at once, for the compiled plant: glibc's vector math library.

The plant needs the sines and cosines of the ring angles at every RK4 stage. numba lowers
``math.sin``/``math.cos`` to scalar libm calls, also inside a loop it vectorises (its wheels
have no SVML, and LLVM's vector-library mapping does not reach numba's pipeline), and they were
about 40 % of a lane block's RK4 step (docs/performance.md). glibc ships the vectorised
versions of the same functions, ``libmvec`` (``_ZGVdN4v_sin``/``_ZGVdN4v_cos``: AVX2, four
doubles, at most 4 ulp from the correctly rounded result; measured here 11 ns per sin + cos
pair of four against 30 ns per pair of scalar calls). :func:`sin4`/:func:`cos4` call them from
compiled code through a numba intrinsic, instead of a hand-written polynomial.

Every result element depends on its own argument only (the functions are element-wise), so
the plant's scalar path (which packs its three angles into one call) and its lane blocks (four
scenarios per call) compute bit-identical values, and a scenario's result does not depend on
the block it ran in (``tests/test_kernel.py``). They differ from ``math.sin`` by up to 3 ulp.

Where libmvec is missing (not glibc, or an old one) or the CPU has no AVX2, both functions
fall back to four scalar ``math.sin``/``math.cos`` calls (the same results in both paths again;
only slower). :data:`HAVE_LIBMVEC` says which one this process uses. NaN and inf arguments give
NaN, as the scalar functions do.

Hazard (numba's cache): the choice is made when a caller is compiled and kept in its cached
machine code, keyed by the CPU (numba's cache index includes the CPU's name and features). A
cache made with libmvec and then loaded by a process on the same CPU without it would not
find the symbol: delete ``__pycache__/*.nbi``/``*.nbc`` under ``src/spheresim`` after such a
change of the C library.
"""

from __future__ import annotations

import platform

import llvmlite.binding as llvm
import numba as nb
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

__all__ = ["HAVE_LIBMVEC", "cos4", "sin4"]

#: Symbols of glibc's AVX2 four-double variants (the x86-64 vector function ABI's names:
#: ``d`` = AVX2, ``N4`` = four lanes, ``v`` = one vector argument).
_SYMBOLS = {"sin": "_ZGVdN4v_sin", "cos": "_ZGVdN4v_cos"}


def _find_libmvec() -> bool:
    # The vector argument travels in one AVX register only when numba compiles for the host
    # CPU; a chosen target (NUMBA_CPU_NAME=generic for portable caches) may lack AVX, and the
    # call would then pass it in two SSE registers, which libmvec does not read.
    if getattr(nb.config, "CPU_NAME", None) or getattr(nb.config, "CPU_FEATURES", None):
        return False
    if platform.machine() not in ("x86_64", "AMD64") or not llvm.get_host_cpu_features().get(
            "avx2", False):
        return False
    try:
        llvm.load_library_permanently("libmvec.so.1")
    except RuntimeError:
        return False
    return all(llvm.address_of_symbol(s) for s in _SYMBOLS.values())


#: Whether :func:`sin4`/:func:`cos4` call glibc's libmvec (else scalar libm, the same per
#: element in every compiled path).
HAVE_LIBMVEC: bool = _find_libmvec()

_V4 = types.UniTuple(types.float64, 4)


def _vector_function(name: str):
    @intrinsic
    def vf(typingctx, a):
        if a != _V4:
            return None
        sig = _V4(_V4)

        def codegen(context, builder, signature, args):
            dbl, i32 = ir.DoubleType(), ir.IntType(32)
            parts = [builder.extract_value(args[0], i) for i in range(4)]
            if HAVE_LIBMVEC:
                vty = ir.VectorType(dbl, 4)
                vec = ir.Constant(vty, ir.Undefined)
                for i, x in enumerate(parts):
                    vec = builder.insert_element(vec, x, ir.Constant(i32, i))
                fn = cgutils.get_or_insert_function(
                    builder.module, ir.FunctionType(vty, [vty]), _SYMBOLS[name])
                r = builder.call(fn, [vec])
                outs = [builder.extract_element(r, ir.Constant(i32, i)) for i in range(4)]
            else:
                # what numba emits for math.sin/math.cos
                fn = builder.module.declare_intrinsic(f"llvm.{name}", [dbl])
                outs = [builder.call(fn, [x]) for x in parts]
            return context.make_tuple(builder, signature.return_type, outs)

        return sig, codegen

    return vf


_sin4 = _vector_function("sin")
_cos4 = _vector_function("cos")


@nb.njit(cache=True, inline="always")
def sin4(a):
    """``(sin a0, sin a1, sin a2, sin a3)`` of a tuple of four floats (rad)."""
    return _sin4(a)


@nb.njit(cache=True, inline="always")
def cos4(a):
    """``(cos a0, cos a1, cos a2, cos a3)`` of a tuple of four floats (rad)."""
    return _cos4(a)
