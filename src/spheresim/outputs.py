"""Checks on a command's outputs, made *before* the long work: an output directory or file must
be writable, and an existing one is never overwritten unless the user says ``--force``.

Every command with ``--out`` or ``--log`` calls :func:`prepare_dir` or :func:`prepare_file`
first. They raise :class:`~spheresim.errors.OutputError` (one line: the flag, the path, why and
what to do), which the CLI prints without a traceback. Nothing that exists is touched here: a
new directory is created (empty) and probed with a temporary file that is removed again; a file
is not created, only its directory, so a run that then fails to start leaves old files intact.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from .errors import OutputError

__all__ = ["prepare_dir", "prepare_file"]


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _writable_dir(d: Path, *, flag: str, shown: Path) -> None:
    """Create ``d`` (and parents) if needed and probe it with a temporary file."""
    for parent in (d, *d.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{flag} {shown}: {parent} is a file, not a directory; "
                              "choose another path")
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".spheresim-probe-", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{flag} {shown}: cannot write in {d} ({_why(exc)}); "
                          "choose a writable path") from None


def prepare_dir(path: str | os.PathLike, *, flag: str = "--out", force: bool = False,
                files: Iterable[str] = ()) -> Path:
    """Make sure the output directory ``path`` can be written, before any long work.

    Parameters
    ----------
    path : path
        The directory the command will write into (created if missing).
    flag : str
        The command-line flag that named it, for the message.
    force : bool
        Allow writing into an existing, non-empty directory (its files of the same names are
        replaced; others are left alone).
    files : names
        Files the command will write there: none may be a directory already (with ``force``,
        ``--out`` kept a folder named ``trace.csv``, and the write failed after the flight).

    Returns
    -------
    pathlib.Path
        ``path``, which now exists and is writable.

    Raises
    ------
    OutputError
        ``path`` is a file, lies under a file, is not writable, or is a non-empty directory and
        ``force`` is false, or holds a directory named as one of ``files``.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{flag} {p}: is a file, expected a directory; choose another path")
    if p.is_dir() and not force:
        try:
            non_empty = any(p.iterdir())
        except OSError as exc:
            raise OutputError(f"{flag} {p}: cannot read the directory ({_why(exc)})") from None
        if non_empty:
            raise OutputError(f"{flag} {p}: the directory exists and is not empty; give a new "
                              "directory, or add --force to overwrite its files")
    for name in files:
        if (p / name).is_dir():
            raise OutputError(f"{flag} {p}: {name} there is a directory, where the command "
                              "writes a file; move it or give another directory")
    _writable_dir(p, flag=flag, shown=p)
    return p


def prepare_file(path: str | os.PathLike, *, flag: str, force: bool = False,
                 companions: Iterable[str | os.PathLike] = ()) -> Path:
    """Make sure the output file ``path`` (and its ``companions``, e.g. a run log's event log)
    can be written without losing an existing file, before any long work.

    The file itself is not created; its directory is (if missing) and is probed.

    Parameters
    ----------
    path : path
        The file the command will write.
    flag : str
        The command-line flag that named it, for the message.
    force : bool
        Allow replacing existing files.
    companions : paths
        Files written beside ``path`` under the same rule.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    OutputError
        ``path`` is a directory, its directory is a file or not writable, or it (or a
        companion) exists and ``force`` is false.
    """
    p = Path(path)
    if str(path) == "" or p.name == "":
        raise OutputError(f"{flag} {str(path)!r}: expected a file name")
    for f in (p, *map(Path, companions)):
        if f.is_dir():
            raise OutputError(f"{flag} {p}: {f} is a directory, expected a file; "
                              "choose another path")
        if f.exists() and not force:
            raise OutputError(f"{flag} {p}: {f} exists; give a new name, or add --force to "
                              "overwrite it")
    _writable_dir(p.parent if str(p.parent) else Path("."), flag=flag, shown=p)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputError(f"{flag} {p}: the file is not writable; choose another path")
    return p
