"""Lane versions of compiled laws: the same source run over a structure-of-arrays block.

A law of this package is a numba function on flat rows (``p[o + _KT]``, ``x[3]``: one
scenario). To vectorise a batch across scenarios, a block of ``width`` scenarios is laid out as
structure of arrays, element ``i`` of lane ``l`` at ``i * width + l`` (``P[(o + _KT) * width +
l]``, ``X[3 * width + l]``), and a loop over the lanes calls the law once per lane; LLVM turns
that loop into SIMD code (4 doubles per AVX2 register, 8 per AVX-512 one) when the law has no
branch it cannot turn into a select and no call it cannot vectorise (``math.sin``/``cos`` are
vectorised as calls of the scalar libm function per element: numba's wheels have no SVML;
the plant therefore takes its sines and cosines from :mod:`spheresim.vecmath`, outside its
lane loop).

:func:`lane_version` writes that second form from the law's own source, so that there is one
hand-written law: each subscript of a named array parameter gets the lane's offset (``a[i]``
-> ``a[(i) * width + _lane]``) and each call of another law that has a lane version calls that
one with the lane index appended. The result is compiled ``inline="always"`` (it is only ever
inlined into a lane loop, whose own module is cached as usual) with ``error_model="numpy"``: a
division by zero gives inf/NaN instead of raising, because numba's Python error model puts a
branch and an exception path on every division, which stops the vectoriser. (Inlined code is
compiled with the flags of the function it is inlined into: the lane loop must use the scalar
law's fast-math flags and the numpy error model too.) ``tests/test_kernel.py`` checks the lane
plant against the reference plant and the scalar compiled one.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numba as nb

__all__ = ["lane_version"]

#: The lane index's name in generated code (a parameter appended to every lane version).
LANE = "_lane"


class _AddLane(ast.NodeTransformer):
    def __init__(self, arrays: set[str], renames: Mapping[str, str], width: int) -> None:
        self.arrays = arrays
        self.renames = renames
        self.width = width

    def visit_Subscript(self, node: ast.Subscript) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.value, ast.Name) and node.value.id in self.arrays:
            if isinstance(node.slice, (ast.Slice, ast.Tuple)):
                raise ValueError(f"lane_version: {ast.unparse(node)} is not a scalar element "
                                 "of a row; only a[i] can gain a lane index")
            # a[i] -> a[(i) * width + _lane]
            node.slice = ast.BinOp(
                ast.BinOp(node.slice, ast.Mult(), ast.Constant(self.width)), ast.Add(),
                ast.Name(LANE, ast.Load()))
        return node

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        if isinstance(node.func, ast.Name) and node.func.id in self.renames:
            node.func = ast.Name(self.renames[node.func.id], ast.Load())
            node.args.append(ast.Name(LANE, ast.Load()))
        return node


def lane_version(law: Any, arrays: Iterable[str], *, width: int,
                 calls: Mapping[str, Callable] | None = None, fastmath: Any = False,
                 source: str | None = None) -> Callable:
    """The lane form of the compiled scalar ``law`` (a numba dispatcher or a Python function).

    Parameters
    ----------
    law
        The scalar law; its source must be available (``inspect.getsource``).
    arrays
        Names of its array parameters that become lane blocks: flat arrays of ``width``
        columns, element ``i`` of lane ``l`` at ``i * width + l``.
    width
        Lanes per block (a constant: LLVM then sees every access of a block as one pointer
        plus constant offsets, and needs one overlap check per pair of arrays instead of one
        per pair of rows, which it refuses beyond a few).
    calls
        Laws it calls -> their lane versions (made by this function first).
    fastmath
        numba fast-math flags of the scalar law (the lane form must round the same way).
    source
        The law's source, when ``inspect`` cannot find it (defaults to ``law``'s own).

    Returns
    -------
    A numba function ``law_lanes(*law's parameters, _lane)``, compiled inline.
    """
    fn = getattr(law, "py_func", law)
    calls = dict(calls or {})
    renames = {name: f"__lane_{name}" for name in calls}
    tree = ast.parse(textwrap.dedent(source or inspect.getsource(fn)))
    fdef = tree.body[0]
    if not isinstance(fdef, ast.FunctionDef):
        raise ValueError(f"lane_version: {fn.__name__} is not a plain function")
    fdef.decorator_list = []
    fdef.name = f"{fn.__name__}_lanes"
    fdef.args.args.append(ast.arg(LANE))
    _AddLane({arrays} if isinstance(arrays, str) else set(arrays), renames, width).visit(fdef)
    ast.fix_missing_locations(tree)
    # The law's own module globals (offsets, constants, other laws), plus the lane versions it
    # calls under private names.
    namespace = dict(fn.__globals__)
    namespace.update({renames[name]: lane for name, lane in calls.items()})
    exec(compile(tree, f"<lanes of {fn.__module__}.{fn.__qualname__}>", "exec"), namespace)
    return nb.njit(inline="always", fastmath=fastmath, error_model="numpy")(
        namespace[fdef.name])
