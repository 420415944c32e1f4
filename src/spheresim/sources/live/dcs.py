"""DCS World: the datagrams of spheresim's own export script, and the live source that reads them.

DCS World sends nothing by itself: a Lua script in ``Saved Games\\DCS\\Scripts\\Export.lua`` reads
the player's aircraft through DCS's export functions (``LoGet*``) once a frame and sends what it
reads. spheresim's script is :data:`EXPORT_SCRIPT` (``dcs_export.lua`` beside this module;
``python -m spheresim.sources.live.dcs`` prints it, docs/dcs.md installs it). It chains the
export functions of other tools instead of replacing them.

Protocol 1
----------
One datagram per sent frame, ASCII, :data:`N_FIELDS` fields split by single spaces::

    SPHERESIM_DCS 1 seq t heading pitch bank wx wy wz nx ny nz alt tas aoa

- ``seq``: datagrams sent since the mission started, from 1 (the samples' ``sequence`` extra;
  not used by the checks);
- ``t``: ``LoGetModelTime()``, s, the simulation's clock (the packet time: pauses stop it,
  DCS's time acceleration speeds it up);
- ``heading``, ``pitch``, ``bank``: ``LoGetSelfData()``, rad (true heading from north,
  clockwise; nose up; right wing down, positive);
- ``wx``, ``wy``, ``wz``: ``LoGetAngularVelocity()``, rad/s, and ``nx``, ``ny``, ``nz``:
  ``LoGetAccelerationUnits()``, g (``ny = 1`` in level flight): both in DCS's body axes,
  x forward, y up, z right (a right-handed set, DCS's world axes being x north, y up, z east);
- ``alt``: ``LoGetAltitudeAboveSeaLevel()``, m; ``tas``: ``LoGetTrueAirSpeed()``, m/s;
  ``aoa``: ``LoGetAngleOfAttack()``, rad: extras, ``nan`` when DCS gave none.

Conversion to the aircraft's body axes of the design notes (x forward, y right, z down): x stays,
DCS's z is our y, DCS's y is our -z. So ``p = wx``, ``q = wz``, ``r = -wy`` and the specific force
is ``g0 (nx, nz, -ny)``; roll, pitch, heading are bank, pitch, heading.

These conventions are those of DCS's export functions as other tools read them (their axis
names: x longitudinal, y vertical, z lateral; ``ny`` the normal load factor); DCS documents the
axes but not every sign. The source therefore does not take the rates on trust: a
:class:`~spheresim.sources.live.rate_check.RateCheck` compares them, packet by packet, with the
change of the attitude, and a stream that disagrees (a sign or an axis wrong) is rejected as
``rate_mismatch`` until the operator's RESET: the machine holds and parks instead of rotating the
pilot the wrong way. The sign of the lateral force cannot be checked that way; docs/dcs.md says
how to check it in DCS.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable
from importlib import resources
from typing import Unpack

import numpy as np

from spheresim.sources.base import FlightSample, euler321_to_R
from spheresim.sources.live.base import (
    DEFAULT_EVENT_LOG_SIZE,
    DEFAULT_MAX_DATAGRAMS_PER_POLL,
    G0,
    DatagramTransport,
    LiveLimits,
    LiveSource,
    PacketRejected,
    UDPTransport,
    check_attitude_rates_force,
    check_endpoint,
    check_timestamp,
)

__all__ = ["DCS_DEFAULT_PORT", "DCSSource", "EXPORT_SCRIPT", "MAGIC", "N_FIELDS", "export_script"]

#: The port the export script sends to and the source listens on by default.
DCS_DEFAULT_PORT = 5610
#: The first two fields of every datagram (the protocol's name and version).
MAGIC = b"SPHERESIM_DCS 1 "
#: Fields in a datagram, the magic's two included.
N_FIELDS = 16
#: Longest datagram accepted, bytes (16 fields of "%.9g" take at most ~260).
MAX_DATAGRAM_BYTES = 512
#: The export script's file name in the package (and the name docs/dcs.md installs it under).
EXPORT_SCRIPT = "dcs_export.lua"

_MOTION = ("heading", "pitch", "bank", "wx", "wy", "wz", "nx", "ny", "nz")
_EXTRAS = (("alt", "altitude_m"), ("tas", "true_airspeed_m_s"), ("aoa", "alpha_rad"))


def export_script() -> str:
    """The text of spheresim's DCS export script (Lua 5.1, as DCS runs it)."""
    return resources.files(__package__).joinpath(EXPORT_SCRIPT).read_text(encoding="utf-8")


class DCSSource(LiveSource):
    """Live source: the datagrams of spheresim's DCS export script (protocol 1) on a UDP port.

    Parameters
    ----------
    host : str, optional
        IPv4 address to listen on (default ``"127.0.0.1"``: DCS on this computer).
    port : int, optional
        UDP port (default :data:`DCS_DEFAULT_PORT`; 0 = any free port).
    allow_remote : bool, optional
        Permit a non-loopback ``host`` (requires ``allow_from``).
    allow_from : iterable of str, optional
        Sender IPv4 addresses to accept; empty = any (loopback only).
    timestamp : {"arrival", "packet"}, optional
        What ``FlightSample.t_s`` is: the loop time of reception (default) or DCS's model time.
    check_rates : bool, optional
        Check the rates against the attitude (module notes; default True, the check's settings
        are :attr:`rate_check`'s). False only for tests of other behaviour.
    transport : DatagramTransport, optional
        Use this endpoint instead of binding a UDP socket (tests).
    max_datagrams_per_poll, event_log_size : int, optional
        See :class:`~spheresim.sources.live.base.LiveSource`.
    **limits
        ``max_parsed_per_poll``, ``relock_after_s``, ``max_rate_hz``: see
        :class:`~spheresim.sources.live.base.LiveSource`.

    Notes
    -----
    Samples carry ``extras``: ``arrival_time_s``, ``packet_time_s`` (DCS's model time),
    ``sequence``, ``n_x``, ``n_y``, ``n_z`` (the load factors as sent, g) and, when DCS gave them,
    ``altitude_m``, ``true_airspeed_m_s``, ``alpha_rad``.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DCS_DEFAULT_PORT,
        *,
        allow_remote: bool = False,
        allow_from: Iterable[str] = (),
        timestamp: str = "arrival",
        check_rates: bool = True,
        transport: DatagramTransport | None = None,
        max_datagrams_per_poll: int = DEFAULT_MAX_DATAGRAMS_PER_POLL,
        event_log_size: int = DEFAULT_EVENT_LOG_SIZE,
        **limits: Unpack[LiveLimits],
    ) -> None:
        h, p, allowed = check_endpoint(host, port, allow_remote=allow_remote, allow_from=allow_from)
        timestamp = check_timestamp(timestamp)
        self.timestamp = timestamp
        tr = transport if transport is not None else UDPTransport(h, p)
        super().__init__(
            tr,
            allowed_senders=allowed,
            name=f"dcs://{h}:{tr.local_address[1]}",
            max_datagrams_per_poll=max_datagrams_per_poll,
            event_log_size=event_log_size,
            check_rates=check_rates,
            **limits,
        )

    NUMBERED = True

    def _sequence_number(self, data: bytes) -> int | None:
        parts = bytes(data[:64]).split(b" ", 3)
        return int(parts[2]) if len(parts) > 3 and parts[2].isdigit() else None

    def _prefilter(self, data: bytes) -> None:
        n = len(data)
        if n > MAX_DATAGRAM_BYTES:
            raise PacketRejected("oversized", f"{n} bytes, at most {MAX_DATAGRAM_BYTES} expected")
        if not data.startswith(MAGIC):
            if MAGIC.startswith(bytes(data)):
                raise PacketRejected("truncated", f"{n} bytes, only the header")
            raise PacketRejected("bad_magic", f"starts {bytes(data[:16])!r}, expected {MAGIC!r} "
                                              "(spheresim's DCS export, protocol 1)")

    def _decode(self, data: bytes, now_s: float) -> FlightSample:
        try:
            fields = bytes(data).decode("ascii").split(" ")
        except UnicodeDecodeError:
            raise PacketRejected("unparsable", "not ASCII text") from None
        if len(fields) != N_FIELDS:
            reason = "truncated" if len(fields) < N_FIELDS else "oversized"
            raise PacketRejected(reason, f"{len(fields)} fields, expected {N_FIELDS}")
        if not fields[2].isdigit():
            raise PacketRejected("unparsable", f"seq {fields[2][:20]!r}: expected a positive "
                                               "integer")
        seq = int(fields[2])
        values: dict[str, float] = {}
        for name, text in zip(("t", *_MOTION, *(k for k, _ in _EXTRAS)), fields[3:]):
            try:
                values[name] = float(text)
            except ValueError:
                raise PacketRejected("unparsable", f"{name} = {text[:20]!r}: expected a "
                                                   "number") from None
        for name in ("t", *_MOTION):
            if not math.isfinite(values[name]):
                raise PacketRejected("non_finite", f"{name} = {values[name]!r}")
        t = values["t"]
        euler = (values["bank"], values["pitch"], values["heading"])
        omega = (values["wx"], values["wz"], -values["wy"])
        force = (G0 * values["nx"], G0 * values["nz"], -G0 * values["ny"])
        check_attitude_rates_force(euler, omega, force)
        payload = bytes(data)
        resync = self._check_order(t, payload, now_s, key_is_frame_time=True)
        R = euler321_to_R(*euler)
        extras = {
            "arrival_time_s": now_s,
            "packet_time_s": t,
            "sequence": float(seq),
            "n_x": values["nx"],
            "n_y": values["ny"],
            "n_z": values["nz"],
        }
        for key, name in _EXTRAS:
            if math.isfinite(values[key]):
                extras[name] = values[key]
        sample = FlightSample(
            t_s=t if self.timestamp == "packet" else now_s,
            R_nb=R,
            euler_rad=np.array(euler),
            omega_body_rad_s=np.array(omega),
            specific_force_body_m_s2=np.array(force),
            extras=extras,
        )
        self._commit_order(t, payload, now_s, resync)
        self._check_rates(t, R, sample.omega_body_rad_s, now_s)
        return sample


def main(argv: list[str] | None = None) -> int:
    """``python -m spheresim.sources.live.dcs``: print the export script (docs/dcs.md)."""
    args = sys.argv[1:] if argv is None else argv
    if args:
        print("usage: python -m spheresim.sources.live.dcs > spheresim_export.lua  (prints the "
              "DCS export script; docs/dcs.md installs it)", file=sys.stderr)
        return 2
    sys.stdout.write(export_script())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
