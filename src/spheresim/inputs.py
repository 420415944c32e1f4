"""Reading a user's input files (recordings, machine and parameter files, configs, logs): one
clear error for each way a path can be wrong, never a traceback and never a hang.

A fifo or a device given where a file is expected would block the reader forever (or read
without end), so only a regular file is read; a file that is not UTF-8 text is named with the
first byte that is not, instead of a ``UnicodeDecodeError``. A UTF-8 byte-order mark (what some
Windows editors and spreadsheets write first) is dropped.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .errors import InputError

__all__ = ["read_user_text"]


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a fifo (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_user_text(path: str | os.PathLike, *, what: str, expected: str,
                   error: type[Exception] = InputError, torn_ok: bool = False) -> str:
    """The text of the user's file ``path``.

    Parameters
    ----------
    path : str or path-like
        The file.
    what : str
        What the file is, for the message (``"cueing config"``, ``"flight recording"``).
    expected : str
        What it should be (``"a TOML file of cueing parameters"``).
    error : exception class
        Raised, with a one-line message naming the file, what is wrong and what was expected,
        when the path does not exist, is not a regular file, cannot be read or is not UTF-8.
    torn_ok : bool
        Bytes that are not UTF-8 become U+FFFD instead of an error: for a file a crash may
        have cut inside a character (the run's own event log), whose torn lines the reader
        skips.
    """
    p = Path(path)
    name = f"{what} {str(p)!r}"
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise error(f"{name} does not exist; expected {expected}") from None
    except OSError as exc:
        raise error(f"{name} cannot be read ({exc.strerror}); expected {expected}") from None
    if not stat.S_ISREG(mode):
        raise error(f"{name} is {_kind(mode)}; expected {expected}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise error(f"{name} cannot be read ({exc.strerror}); expected {expected}") from None
    try:
        return data.decode("utf-8-sig", errors="replace" if torn_ok else "strict")
    except UnicodeDecodeError as exc:
        raise error(f"{name} is not UTF-8 text (byte {data[exc.start]:#04x} at offset "
                    f"{exc.start}); expected {expected}") from None
