"""Corrections to aircraft models as JSBSim ships them, applied to a private copy.

JSBSim's F-16 (``aircraft/f16/f16.xml``, checked against jsbsim 1.3.3) mixes its flaperons as

    left-flaperon-norm  = -tef-control - aileron-speed-compensated
    right-flaperon-norm = +tef-control - aileron-speed-compensated
    flaperon-summer     = left + right                       (= -2 x aileron)
    flaperon-mix-rad    = 1.4324 x flaperon-summer

and ``flaperon-mix-rad`` is the deflection of the trailing-edge flaps that the lift and drag
coefficients ``CLDflaps`` (0.35 /rad) and ``CDDflaps`` (0.08 /rad) take. The left flaperon's
sign is mirrored (positive is trailing edge up, so that the aileron moves both flaperons' norms
the same way), so the sum cancels the flaps and adds the aileron: the flaps never act, and every
aileron input acts as a symmetric flap of up to -164 deg, a roll to the right taking lift off
the wing and one to the left adding it, which no symmetric aircraft does. The gain converts
the wrong way as well: the flaps' norm is their angle times 2.864789 (``fcs/tef-pos-norm``), so
the mean of the two norms is turned back into radians by 0.5 / 2.864789 = 0.1745329, not by
0.5 x 2.864789 = 1.4324.

:func:`corrected_aircraft_dir` writes a copy of the aircraft's folder with the difference
(``-left + right`` = 2 x tef-control, the flaperons' symmetric part) and the gain 0.1745329, so
that ``flaperon-mix-rad`` is the flaps' angle (0.349 rad = 20 deg below 250 kt, 0 above), and the
aileron is a pure roll control. It is keyed on the defect's text: a file in which either piece
is not found exactly as above (an upstream fix, another version) is flown as shipped.
docs/fly.md ("The F-16's flaperon mixer") measures what the correction changes.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import re
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from spheresim.errors import SourceError

__all__ = ["CORRECTIONS", "PRECONDITIONS", "Correction", "corrected_aircraft_dir",
           "corrected_model_text"]


@dataclass(frozen=True)
class Correction:
    """One textual correction of a shipped model file: found exactly once, or not applied."""

    aircraft: str
    name: str
    pattern: re.Pattern[str]
    replacement: str


CORRECTIONS: tuple[Correction, ...] = (
    Correction(
        "f16",
        "flaperon-summer takes the flaperons' difference (the flaps), not their sum (the aileron)",
        re.compile(
            r'(<summer name="fcs/flaperon-summer">\s*<input>)(fcs/left-flaperon-norm)(</input>'
            r"\s*<input>fcs/right-flaperon-norm</input>)"
        ),
        r"\1-\2\3",
    ),
    Correction(
        "f16",
        "flaperon-mix-rad converts the flaperons' mean norm to radians (0.5 / 2.864789)",
        re.compile(
            r'(<pure_gain name="fcs/flaperon-mix-rad">\s*<input>fcs/flaperon-summer</input>'
            r"\s*<gain>)1\.4324(</gain>)"
        ),
        r"\g<1>0.1745329\2",
    ),
)

#: Per aircraft, text its corrections assume, each found exactly once or none is applied. The
#: F-16's: the left flaperon's definition that makes the sum wrong (if it changes, so may the
#: meaning of the sum).
PRECONDITIONS: dict[str, tuple[re.Pattern[str], ...]] = {
    "f16": (re.compile(
        r'<summer name="fcs/left-flaperon-norm">\s*<input>-fcs/tef-control</input>\s*'
        r"<input>-fcs/aileron-speed-compensated</input>"
    ),),
}

_made: dict[tuple[str, str], Path] = {}
_tmp_root: Path | None = None
# a source made in one thread may start JSBSim in another (the live loop's front end)
_lock = threading.Lock()


def corrected_model_text(aircraft: str, text: str) -> tuple[str, tuple[str, ...]]:
    """The model file's text with the known corrections, and the names of those applied.

    All of an aircraft's corrections are applied together or none is: when any of them is not
    found exactly once, or any of its :data:`PRECONDITIONS` is not (the F-16's left flaperon
    defined as above), the text is returned as it is with no names.
    """
    mine = [c for c in CORRECTIONS if c.aircraft == aircraft]
    if not mine:
        return text, ()
    if any(len(p.findall(text)) != 1 for p in PRECONDITIONS.get(aircraft, ())):
        return text, ()
    out = text
    for c in mine:
        out, n = c.pattern.subn(c.replacement, out)
        if n != 1:
            return text, ()
    return out, tuple(c.name for c in mine)


def _private_root() -> Path:
    """A directory only this user can write, removed when the process that made it exits."""
    global _tmp_root
    if _tmp_root is None or not _tmp_root.is_dir():
        _tmp_root = Path(tempfile.mkdtemp(prefix="spheresim-jsbsim-"))
        _made.clear()
        root, owner = _tmp_root, os.getpid()

        def _remove() -> None:
            # only the process that made it removes it (a forked worker inherits the handler)
            if os.getpid() == owner:
                shutil.rmtree(root, ignore_errors=True)

        atexit.register(_remove)
    return _tmp_root


def corrected_aircraft_dir(
    jsbsim_root: str | Path, aircraft: str
) -> tuple[Path | None, tuple[str, ...]]:
    """An aircraft path holding a corrected copy of ``aircraft``, or ``None`` if none applies.

    Parameters
    ----------
    jsbsim_root : str or pathlib.Path
        JSBSim's data directory (the one with ``aircraft/``).
    aircraft : str
        The aircraft's folder name.

    Returns
    -------
    path, names
        A directory to give ``FGFDMExec.set_aircraft_path`` (it holds only this aircraft's
        folder, copied with the corrected model file) and the names of the corrections applied;
        ``(None, ())`` when the shipped file needs none or is not the text they were made for.
    """
    src = Path(jsbsim_root) / "aircraft" / aircraft
    model = src / f"{aircraft}.xml"
    if not any(c.aircraft == aircraft for c in CORRECTIONS) or not model.is_file():
        return None, ()
    try:
        text = model.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return None, ()  # not the text the corrections were made for
    fixed, names = corrected_model_text(aircraft, text)
    if not names:
        return None, ()
    key = (aircraft, hashlib.sha256(fixed.encode()).hexdigest())
    with _lock:
        try:
            root = _private_root()
            have = _made.get(key)
            if have is not None and (have / aircraft / f"{aircraft}.xml").is_file():
                return have, names
            dest = root / key[1][:16]
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(src, dest / aircraft)
            (dest / aircraft / f"{aircraft}.xml").write_text(fixed, encoding="utf-8")
        except OSError as exc:
            # flying the defect silently would be wrong: say what failed and how to go on
            raise SourceError(
                f"could not write the corrected copy of JSBSim's {aircraft!r} to a temporary "
                f"directory ({exc}); free the temporary directory (TMPDIR) or fly the model "
                "as shipped (JSBSimSource(..., as_shipped=True))"
            ) from exc
        _made[key] = dest
    return dest, names
