"""The log's writer process: formats and writes what :class:`~spheresim.runtime.log.RunLog`
sends it, on the other core, so that no CSV formatting runs in the real-time process.

Run as a script (``python _log_writer.py CSV EVENTS FSYNC_S ROW_FORMAT STRING_CODES``; no package
import, no numpy: it starts in a few tens of ms). Standard input carries frames
``<uint32 length><pickle of a list>``; each item is a block of tick rows (``bytes``: rows of
float64 values, as many per row as ``ROW_FORMAT`` has fields; the columns named in
``STRING_CODES``, a JSON object ``{column index: [names]}``, hold an index into their names) or
an event (a JSON line, already serialised). Both files are flushed after every frame (frames
come every ~10 ms) and ``fsync``\\ ed every ``FSYNC_S`` seconds (0: never). On end of input (the
run closed the log, or its process died) everything received is written, flushed and synced: a
crash of the real-time process loses only what it had not sent yet.
"""

import json
import math
import os
import pickle
import struct
import sys
import time
from array import array


def _rows(block: bytes, width: int, codes: dict, row_format: str) -> list:
    vals = array("d")
    vals.frombytes(block)
    lines = []
    for k in range(0, len(vals) - width + 1, width):
        row: list = list(vals[k:k + width])
        for c, names in codes.items():
            x = row[c]
            row[c] = names[int(x)] if math.isfinite(x) and 0 <= x < len(names) else ""
        lines.append(row_format % tuple(row))
    return lines


def main(csv_path: str, events_path: str, fsync_s: float, row_format: str,
         string_codes: str) -> None:
    """Write frames from standard input until it ends."""
    src = sys.stdin.buffer
    width = row_format.count("%")
    codes = {int(k): v for k, v in json.loads(string_codes).items()}
    last_sync = time.monotonic()
    with open(csv_path, "a", newline="", buffering=1 << 16) as fh, \
            open(events_path, "a", buffering=1 << 14) as eh:
        while True:
            head = src.read(4)
            if len(head) < 4:
                break
            (n,) = struct.unpack("<I", head)
            data = src.read(n)
            if len(data) < n:
                break
            lines, evs = [], []
            for item in pickle.loads(data):
                if isinstance(item, str):
                    evs.append(item)
                    continue
                try:
                    lines.extend(_rows(item, width, codes, row_format))
                except (TypeError, ValueError) as exc:
                    evs.append(json.dumps({"kind": "log_error", "error": repr(exc)}) + "\n")
            if lines:
                fh.write("".join(lines))
            if evs:
                eh.write("".join(evs))
            fh.flush()
            eh.flush()
            now = time.monotonic()
            if fsync_s > 0 and now - last_sync >= fsync_s:
                os.fsync(fh.fileno())
                os.fsync(eh.fileno())
                last_sync = now
        fh.flush()
        eh.flush()
        os.fsync(fh.fileno())
        os.fsync(eh.fileno())


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4], sys.argv[5])
