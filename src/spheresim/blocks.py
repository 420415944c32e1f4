"""Parameter layouts of the compiled blocks: named fields -> offsets in a flat float64 row.

Every compiled block (the plant with its actuators, the controllers, the reference prefilter)
takes its constant parameters as one flat ``float64`` row, because numba compiles functions over
arrays far better than over objects. Which number sits where is declared once, here as a
:class:`Layout` of :class:`Field` s (name, size, unit, meaning, bounds, as Drake's named
parameter vectors); the offsets follow from the declaration order when the module is imported.
A module that runs on a row binds the offsets it needs to module-level ints
(``_R = PLANT.offset("resistance")``): numba freezes such globals as compile-time constants, so a
derived offset costs nothing against a hand-written one.

:meth:`Layout.pack` validates every value (shape, finiteness, bounds) and names the field, the
value and the expectation in its :class:`~spheresim.errors.InputError`; :meth:`Layout.unpack`
gives the values back by name; :meth:`Layout.table` documents the layout (docs/architecture.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["Field", "Layout", "readonly_array", "time_step"]


@dataclass(frozen=True)
class Field:
    """One named entry of a parameter row.

    Attributes
    ----------
    name : str
        Field name (a valid Python identifier).
    size : int
        Number of float64 it takes (1 for a scalar). For a field made of rows of another
        layout (``sub``), the number of those rows.
    unit : str
        SI unit ('-' for a pure number or a flag).
    doc : str
        What it means.
    lower, upper : float
        Inclusive bounds of every element.
    lower_open : bool
        The lower bound is exclusive (``> lower``: a positive quantity).
    finite : bool
        Reject infinities (True unless an infinite value means "no limit").
    sub : Layout or None
        The field holds ``size`` packed rows of this layout (validated when they were packed).
    """

    name: str
    size: int = 1
    unit: str = "-"
    doc: str = ""
    lower: float = -math.inf
    upper: float = math.inf
    lower_open: bool = False
    finite: bool = True
    sub: Layout | None = None

    @property
    def length(self) -> int:
        """Number of float64 the field takes in the row."""
        return self.size * (len(self.sub) if self.sub is not None else 1)

    def expectation(self) -> str:
        """The accepted values, in words (for error messages and the docs table)."""
        if self.sub is not None:
            return f"{self.size} packed {self.sub.name} row(s) of {len(self.sub)} numbers"
        lo = "" if self.lower == -math.inf else f"{'>' if self.lower_open else '>='} {self.lower:g}"
        hi = "" if self.upper == math.inf else f"<= {self.upper:g}"
        bound = " and ".join(b for b in (lo, hi) if b)
        kind = "finite number" if self.finite else "number (inf allowed)"
        what = f"a {kind}" if self.size == 1 else f"{self.size} {kind}s"
        return f"{what} {bound}".strip()


class Layout:
    """An ordered set of :class:`Field` s and the offsets they take in a flat row.

    Parameters
    ----------
    name : str
        Name of the row (for messages): 'plant', 'controller', ...
    fields : sequence of Field
        In row order; names must be unique.
    """

    def __init__(self, name: str, fields: Sequence[Field]) -> None:
        self.name = name
        self.fields: tuple[Field, ...] = tuple(fields)
        self._offset: dict[str, int] = {}
        self._field: dict[str, Field] = {}
        off = 0
        for f in self.fields:
            if f.name in self._field:
                raise ValueError(f"layout {name}: field {f.name!r} declared twice")
            if not (isinstance(f.size, int) and f.size >= 1):
                raise ValueError(f"layout {name}: field {f.name!r} has size {f.size!r}")
            self._field[f.name] = f
            self._offset[f.name] = off
            off += f.length
        self.size = off

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {len(self.fields)} fields, {self.size} numbers)"

    def field(self, name: str) -> Field:
        """The field ``name`` (KeyError naming the layout's fields if unknown)."""
        try:
            return self._field[name]
        except KeyError:
            raise KeyError(f"layout {self.name} has no field {name!r}; fields: "
                           f"{', '.join(self._field)}") from None

    def offset(self, name: str) -> int:
        """Offset of the first element of field ``name`` in the row."""
        self.field(name)
        return self._offset[name]

    def slice(self, name: str) -> slice:
        """The slice of field ``name`` in the row."""
        f = self.field(name)
        o = self._offset[name]
        return slice(o, o + f.length)

    def pack(self, values: Mapping[str, object] | None = None, /, **kw: object) -> np.ndarray:
        """A new row (``len(self)`` float64) from every field's value.

        Values are given as a mapping or as keywords (scalars, or sequences of the field's
        size; bools become 0/1). Every field must be given, and no other.

        Raises
        ------
        InputError
            A missing or unknown field, a value of the wrong size, a NaN, an infinity where
            none is allowed, or a value out of bounds: the message names the layout, the
            field, the value and what was expected.
        """
        vals = {**(values or {}), **kw}
        for key in vals:
            if key not in self._field:
                raise InputError(f"{self.name}: unknown field {key!r}; expected one of "
                                 f"{', '.join(self._field)}")
        row = np.zeros(self.size)
        for f in self.fields:
            if f.name not in vals:
                raise InputError(f"{self.name}.{f.name} is missing; expected {f.expectation()}")
            raw = vals[f.name]
            try:
                arr = np.asarray(raw, dtype=float).ravel()
            except (TypeError, ValueError):
                raise InputError(f"{self.name}.{f.name} = {raw!r}; expected "
                                 f"{f.expectation()}") from None
            if arr.size != f.length:
                raise InputError(f"{self.name}.{f.name} = {raw!r} has {arr.size} numbers; "
                                 f"expected {f.expectation()}")
            if f.sub is None:
                bad = (np.isnan(arr) | (np.isinf(arr) if f.finite else False)
                       | (arr < f.lower) | (arr > f.upper)
                       | ((arr == f.lower) if f.lower_open else False))
                if np.any(bad):
                    raise InputError(f"{self.name}.{f.name} = {raw!r}; expected "
                                     f"{f.expectation()} ({f.unit})")
            o = self._offset[f.name]
            row[o:o + f.length] = arr
        return row

    def unpack(self, row: np.ndarray) -> dict[str, float | np.ndarray]:
        """The values of a row by field name (scalars as float, the others as arrays)."""
        row = np.asarray(row, dtype=float)
        if row.shape != (self.size,):
            raise InputError(f"{self.name} row has shape {row.shape}; expected ({self.size},)")
        out: dict[str, float | np.ndarray] = {}
        for f in self.fields:
            part = row[self.slice(f.name)]
            if f.sub is not None:
                out[f.name] = part.reshape(f.size, len(f.sub)).copy()
            else:
                out[f.name] = float(part[0]) if f.size == 1 else part.copy()
        return out

    def table(self) -> str:
        """The layout as a Markdown table: offset, field, size, unit, accepted values, meaning."""
        lines = [f"`{self.name}` row, {self.size} float64:", "",
                 "| offset | field | size | unit | accepted | meaning |",
                 "|---|---|---|---|---|---|"]
        for f in self.fields:
            doc = f.doc.replace("|", "\\|")  # a pipe would end the cell
            lines.append(f"| {self._offset[f.name]} | `{f.name}` | {f.length} | {f.unit} | "
                         f"{f.expectation()} | {doc} |")
        return "\n".join(lines)


def time_step(dt: object) -> float:
    """A block step's ``dt`` as a float (s), checked: finite and positive.

    Raises
    ------
    InputError
        Naming the value, for anything else.
    """
    try:
        x = float(dt)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"dt = {dt!r}; expected a positive time step (s)") from None
    if not (math.isfinite(x) and x > 0):
        raise InputError(f"dt = {dt!r}; expected a positive time step (s)")
    return x


def readonly_array(a: object) -> np.ndarray:
    """A float64 copy of ``a`` that cannot be written (a block's output, which its caller
    may keep: a later step never changes it)."""
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out
