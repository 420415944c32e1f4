"""Emulated CiA 402 servo drives on a CAN bus, with the machine behind them (for tests and for
trying ``--drive canopen://`` without hardware).

:class:`EmulatedServoDrives` puts one CANopen device per ring on a bus (python-can; by default
its in-process ``virtual`` interface) with the real protocol stack (the ``canopen`` library's
SDO server, NMT slave and PDO maps, configured by the host over SDO as any drive would be), and
simulates the machine's rings and bldc-servo actuators under the torques they are commanded
(:func:`~spheresim.runtime.rtcore.sim_advance`, as :class:`~.drives.SimDrive`).

What it does, as a CiA 402 drive in cyclic synchronous torque mode (:mod:`.cia402` has the
objects):

- the CiA 402 state machine, driven by the controlword over SDO or RPDO1;
- at each SYNC: the machine is advanced to the SYNC under the torque applied so far (zero-order
  hold), the transmit PDOs are sampled and sent as the host mapped them, then the RPDO data
  received since the last SYNC is applied (CiA 301 synchronous PDOs);
- torque: in OPERATION ENABLED with mode 10 the current demand is the target torque
  (per mille of the rated torque 0x6076) over the torque constant, within the drive's own
  max torque (0x6072); in QUICK STOP ACTIVE and in FAULT the drive brakes its ring to rest and
  holds it (:func:`~.drives.servo_brake_current` within 95 % of the current limit: quick stop
  option code 6, a fault reaction that stops; the option code 0x605A accepts 2, a drive's
  usual default, or 6, and the emulation is 6's either way: the host sets 6); otherwise no
  current;
- the command deadline: RPDO1's event timer, or NMT leaving OPERATIONAL, while enabled, is a
  communication error: quick stop (abort connection option code 3);
- encoder increments per motor turn :data:`ENCODER_INCREMENTS`, rated current half the
  machine's current limit, rated torque the torque constant times it;
- units: CiA 402's present unit objects (polarity 0x607E, SI units 0x60A8 / 0x60A9, at
  increments and increments per second); the older factor group (0x6093, 0x6094) is absent
  unless ``objects`` sets it. The polarity is honoured (a set bit 7 or 6 negates the reported
  position or velocity), and so is the velocity unit 0x60A9 (a revolution is the ring's);
  the other unit objects are only reported. The position actual
  internal value 0x6063 is the encoder's count, with an offset (it is not zeroed by homing).

Test hooks: :meth:`fault` (a drive fault, with an EMCY), :meth:`silence` / :meth:`resume`
(stop or resume sending the transmit PDOs, keep simulating), :meth:`quick_stop_input` (the
drive's own quick-stop input), ``objects`` (drives configured otherwise).
"""

from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np

from ..errors import InputError
from ..model.kernel import FastPlant
from ..model.machine import Machine
from . import cia402, rtcore
from .drives import servo_brake_current

__all__ = ["ENCODER_INCREMENTS", "EmulatedServoDrives"]

#: Encoder increments per motor revolution of the emulated drives (a 17-bit encoder).
ENCODER_INCREMENTS = 1 << 17
#: The share of its current limit an emulated drive brakes with (quick stop, fault reaction).
_BRAKE_CURRENT_FRACTION = 0.95


def _int(value: float, bits: int) -> int:
    """``value`` rounded and clipped to a signed integer of ``bits`` bits."""
    hi = (1 << (bits - 1)) - 1
    return int(max(-hi - 1, min(hi, round(value))))


def _wrap32(value: int) -> int:
    """An integer wrapped to int32 (the position counter of a ring that turns without end)."""
    return ((value + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


class _Axis:
    """The state of one emulated drive."""

    def __init__(self) -> None:
        self.state = "SWITCH ON DISABLED"
        self.controlword = 0
        self.mode = 0
        self.target_permille = 0
        self.max_permille = 1000
        self.quick_stop_option = 2
        self.abort_option = 1
        self.pending: dict[int, int] = {}  # RPDO data received since the last SYNC
        self.last_rpdo_s: float | None = None
        self.deadline_ms = 0
        self.quick_stop_input = False
        self.error_code = 0

    def command(self, cw: int) -> None:
        """Apply a controlword (CiA 402 state transitions)."""
        old, self.controlword = self.controlword, cw
        s = self.state
        if s in ("FAULT", "FAULT REACTION ACTIVE"):
            if cw & cia402.CW_FAULT_RESET and not old & cia402.CW_FAULT_RESET:
                self.state, self.error_code = "SWITCH ON DISABLED", 0
            return
        if cw & cia402.CW_FAULT_RESET:
            return
        disable_voltage = not cw & 0x02
        quick_stop = cw & 0x06 == 0x02
        if disable_voltage:
            self.state = "SWITCH ON DISABLED"
        elif s == "OPERATION ENABLED" and quick_stop:
            self.state = "QUICK STOP ACTIVE"
        elif quick_stop:
            if s != "QUICK STOP ACTIVE":
                self.state = "SWITCH ON DISABLED"
        elif cw & 0x0F == cia402.CW_ENABLE_OPERATION and s in (
                "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "QUICK STOP ACTIVE"):
            self.state = "OPERATION ENABLED" if not self.quick_stop_input else s
        elif cw & 0x0F == cia402.CW_SWITCH_ON and s in ("READY TO SWITCH ON", "SWITCHED ON",
                                                         "OPERATION ENABLED"):
            self.state = "SWITCHED ON"
        elif cw & 0x07 == cia402.CW_SHUTDOWN and s in (
                "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
            self.state = "READY TO SWITCH ON"

    def statusword(self, at_limit: bool) -> int:
        """The statusword of the present state (bit 4 voltage enabled, bit 9 remote)."""
        value = {"NOT READY TO SWITCH ON": 0x00, "SWITCH ON DISABLED": 0x40,
                 "READY TO SWITCH ON": 0x31, "SWITCHED ON": 0x33, "OPERATION ENABLED": 0x37,
                 "QUICK STOP ACTIVE": 0x17, "FAULT REACTION ACTIVE": 0x1F,
                 "FAULT": 0x08}[self.state]
        return value | 0x0200 | (cia402.SW_INTERNAL_LIMIT if at_limit else 0)


class EmulatedServoDrives:
    """Three emulated CiA 402 servo drives on one CAN bus, and the machine they drive.

    Parameters
    ----------
    machine : Machine
        Its axes must be ``bldc-servo`` actuators (current-commanded).
    interface, channel : str
        The python-can bus (default the in-process ``virtual`` bus ``"spheresim"``).
    node_ids : three ints
        The drives' node ids (outer, middle, inner), 1..127.
    q0 : (3,) array, optional
        Initial ring angles (rad).
    lockstep_dt_s : float or None
        Each SYNC advances the machine by exactly this long (deterministic, for a host on a
        fake clock); None: by the wall time since the last SYNC, and a thread checks the
        command deadline in wall time even when no SYNC comes.
    max_step_s : float
        Largest integration step (s), as :class:`~.drives.SimDrive`'s.
    objects : dict, optional
        ``{(index, subindex): value}`` the drives hold at start instead of their defaults (sub
        0 for a variable), e.g. ``{(0x607E, 0): 0xC0}`` for a reversed drive; an object of the
        older factor group (0x6093, 0x6094) named here is present.
    absent : iterable of int, optional
        Objects the drives do not have (e.g. ``(0x6063,)``).
    """

    def __init__(self, machine: Machine, *, interface: str = "virtual",
                 channel: str = "spheresim", node_ids=(1, 2, 3), q0=None,
                 lockstep_dt_s: float | None = None, max_step_s: float = 2.5e-4,
                 objects: dict | None = None, absent=()) -> None:
        import canopen

        cia402.require_servo_axes(machine, "emulated CiA 402 drives")
        self.plant = FastPlant.from_machine(machine)
        self.x = np.zeros(9)
        if q0 is not None:
            self.x[0:3] = np.asarray(q0, dtype=float).reshape(3)
        self._work = np.zeros((5, 9))
        self.max_step_s = float(max_step_s)
        self.lockstep_dt_s = lockstep_dt_s
        self.node_ids = cia402.node_ids(node_ids, f"node ids {node_ids!r}")
        self._kt = machine.motor_array("torque_constant")
        self._limit = machine.motor_array("current_limit")
        self._rated_a = self._limit / 2.0
        self._gear = machine.gear_ratios
        self._inc_per_rad = self._gear * ENCODER_INCREMENTS / (2.0 * math.pi)
        self._i_cmd = np.zeros(3)
        self.axes = [_Axis() for _ in range(3)]
        self._lock = threading.RLock()
        self._silent = False
        #: The velocity actual's unit over increments per second (a test hook: a drive left
        #: reporting rpm has 60 / ENCODER_INCREMENTS).
        self.velocity_scale = 1.0
        #: The position actual's and the velocity actual's units over increments (a test
        #: hook: a vendor's own scaling, which no unit object shows; 0x6063 stays increments).
        self.position_scale = 1.0
        # The encoder's own count (0x6063) is not zeroed by homing as 0x6064 is: an offset.
        self._internal_offset = np.array([123_456, -98_765, 4_321])
        self.syncs = 0
        self.deadline_trips = 0
        self.rpdos = 0
        self._t_sim = time.perf_counter()
        self._t_lockstep = 0.0
        self._operational = [False] * 3
        self._listening: set[int] = set()
        rtcore.sim_advance(self.x.copy(), self._i_cmd, self.plant.params, 1e-4, self.max_step_s,
                           self._work)  # compile / warm up
        self.network = canopen.Network()
        self.network.connect(interface=interface, channel=channel, receive_own_messages=False)
        self.nodes = []
        objects = dict(objects or {})
        self._polarity = int(objects.get((0x607E, 0), 0))
        # the velocity actual's unit (0x60A9), rad/s of the ring per unit
        unit = objects.get((0x60A9, 0), cia402.SI_VELOCITY_INCREMENTS_PER_S)
        self._rad_s_per_unit = np.array([cia402.velocity_unit_rad_s(unit, k) or math.nan
                                         for k in self._inc_per_rad])
        for j, nid in enumerate(self.node_ids):
            od = cia402.axis_dictionary()
            for index in (0x6093, 0x6094):
                if not any(key[0] == index for key in objects):
                    del od[index]
            for index in absent:
                del od[index]
            node = canopen.LocalNode(nid, od)
            self.network.add_node(node)
            node.add_read_callback(self._reader(j))
            node.add_write_callback(self._writer(j))
            motor_revs, shaft_revs = cia402.gear_fraction(self._gear[j])
            for index, sub, value in (
                    (0x6502, 0, cia402.SUPPORTED_CST), (0x608F, 1, ENCODER_INCREMENTS),
                    (0x608F, 2, 1), (0x6091, 1, motor_revs), (0x6091, 2, shaft_revs),
                    (0x6075, 0, round(self._rated_a[j] * 1000)),
                    (0x6076, 0, round(self._kt[j] * self._rated_a[j] * 1000)),
                    *((index, sub, value) for (index, sub), value in objects.items())):
                var = node.object_dictionary.get_variable(index, sub)
                if var is None:
                    raise InputError(f"objects: 0x{index:04X}:{sub} is not an object of the "
                                     "emulated drives (cia402.axis_dictionary)")
                node.data_store.setdefault(index, {})[sub] = var.encode_raw(value)
            node.nmt.state = "PRE-OPERATIONAL"
            self.nodes.append(node)
        self.network.subscribe(cia402.SYNC_COB_ID, self._on_sync)
        self.network.subscribe(0, self._on_nmt)  # after the nodes' own NMT handlers
        self._stop = threading.Event()
        self._thread = None
        if lockstep_dt_s is None:
            self._thread = threading.Thread(target=self._watch, name="emulated-cia402",
                                            daemon=True)
            self._thread.start()

    # -- test hooks ------------------------------------------------------------------------
    def fault(self, axis: int, error_code: int = 0x2310) -> None:
        """Put drive ``axis`` (0 outer .. 2 inner) in FAULT and send an EMCY (default error
        code 0x2310, continuous over-current)."""
        with self._lock:
            self.axes[axis].state, self.axes[axis].error_code = "FAULT", error_code
        self.nodes[axis].emcy.send(error_code, 0x01)

    def silence(self) -> None:
        """Stop sending the transmit PDOs (a drive whose feedback is lost), keep simulating."""
        self._silent = True

    def resume(self) -> None:
        """Send the transmit PDOs again."""
        self._silent = False

    def quick_stop_input(self, axis: int, active: bool = True) -> None:
        """The drive's own quick-stop input (its e-stop chain): active -> QUICK STOP ACTIVE."""
        with self._lock:
            a = self.axes[axis]
            a.quick_stop_input = bool(active)
            if active and a.state == "OPERATION ENABLED":
                a.state = "QUICK STOP ACTIVE"

    @property
    def angles(self) -> np.ndarray:
        """The rings' true angles (rad)."""
        return self.x[0:3].copy()

    @property
    def rates(self) -> np.ndarray:
        """The rings' true rates (rad/s)."""
        return self.x[3:6].copy()

    def close(self) -> None:
        """Leave the bus (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self.network.bus is not None:
            self.network.disconnect()

    def __enter__(self) -> EmulatedServoDrives:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the objects -----------------------------------------------------------------------
    def _value(self, j: int, index: int) -> int | None:
        """The present value of a process object of axis ``j`` (None: not one)."""
        x, a = self.x, self.axes[j]
        if index == 0x6041:
            return a.statusword(abs(x[6 + j]) >= 0.999 * self._limit[j])
        if index == 0x6061:
            return a.mode
        if index == 0x6064:
            sign = -1 if self._polarity & cia402.POLARITY_POSITION else 1
            return _wrap32(round(sign * x[j] * self._inc_per_rad[j] * self.position_scale))
        if index == 0x6063:
            return _wrap32(round(x[j] * self._inc_per_rad[j]) + int(self._internal_offset[j]))
        if index == 0x606C:
            sign = -1 if self._polarity & cia402.POLARITY_VELOCITY else 1
            return _int(sign * x[3 + j] / self._rad_s_per_unit[j] * self.velocity_scale
                        * self.position_scale, 32)
        if index == 0x6078:
            return _int(1000.0 * x[6 + j] / self._rated_a[j], 16)
        if index == 0x6077:
            return _int(1000.0 * x[6 + j] / self._rated_a[j], 16)  # rated torque = Kt x rated A
        if index == 0x603F:
            return a.error_code
        return None

    def _reader(self, j: int):
        def read(index: int, subindex: int, od) -> int | None:
            with self._lock:
                return self._value(j, index)
        return read

    def _writer(self, j: int):
        def write(index: int, subindex: int, od, data: bytes) -> None:
            from canopen.sdo.exceptions import SdoAbortedError

            value = od.decode_raw(data)
            with self._lock:
                a = self.axes[j]
                if index == 0x6060 and value not in (0, cia402.MODE_CST):
                    raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
                if index == 0x605A and value not in (2, cia402.QUICK_STOP_HOLD):
                    raise SdoAbortedError(0x06090030)
                self._set(a, index, value)
        return write

    @staticmethod
    def _set(a: _Axis, index: int, value: int) -> None:
        if index == 0x6040:
            a.command(value)
        elif index == 0x6060:
            a.mode = value
        elif index == 0x6071:
            a.target_permille = value
        elif index == 0x6072:
            a.max_permille = value
        elif index == 0x605A:
            a.quick_stop_option = value
        elif index == 0x6007:
            a.abort_option = value

    # -- NMT and PDOs ----------------------------------------------------------------------
    def _check_nmt(self, now: float) -> None:
        """Load the PDO configuration the host wrote when a node turns OPERATIONAL; leaving
        OPERATIONAL while enabled is a communication error."""
        for j, node in enumerate(self.nodes):
            operational = node.nmt.state == "OPERATIONAL"
            if operational and not self._operational[j]:
                node.rpdo.read()
                node.tpdo.read()
                a = self.axes[j]
                rpdo1 = node.rpdo[1]
                timer = node.object_dictionary.get_variable(0x1400, 5)
                assert timer is not None
                a.deadline_ms = int(timer.decode_raw(node.get_data(0x1400, 5))) \
                    if rpdo1.enabled else 0
                a.last_rpdo_s = now
                for m in node.rpdo.values():
                    if m.enabled and id(m) not in self._listening:
                        m.add_callback(self._on_rpdo(j))
                        self._listening.add(id(m))
            elif not operational and self._operational[j]:
                self._communication_error(j)
            self._operational[j] = operational

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._check_nmt(self._now())

    def _on_rpdo(self, j: int):
        def received(pdo_map) -> None:
            now = self._now()
            with self._lock:
                a = self.axes[j]
                for v in pdo_map:
                    a.pending[v.index] = v.raw
                a.last_rpdo_s = now
                self.rpdos += 1
        return received

    def _communication_error(self, j: int) -> None:
        a = self.axes[j]
        if a.state == "OPERATION ENABLED":
            self.deadline_trips += 1
            if a.abort_option == cia402.ABORT_CONNECTION_QUICK_STOP:
                a.state = "QUICK STOP ACTIVE"
            else:  # 1: fault; 2: disable voltage (the ring is let go)
                a.state = "FAULT" if a.abort_option == 1 else "SWITCH ON DISABLED"

    def _check_deadlines(self, now: float) -> None:
        for j, a in enumerate(self.axes):
            if a.deadline_ms and a.last_rpdo_s is not None and a.state == "OPERATION ENABLED" \
                    and now - a.last_rpdo_s > a.deadline_ms / 1000.0:
                self._communication_error(j)

    def _now(self) -> float:
        return self._t_lockstep if self.lockstep_dt_s is not None else time.perf_counter()

    def _demand(self) -> np.ndarray:
        """The current demand of the three drives (A) in their present states."""
        i = np.zeros(3)
        for j, a in enumerate(self.axes):
            if a.state == "OPERATION ENABLED" and a.mode == cia402.MODE_CST:
                permille = max(-a.max_permille, min(a.max_permille, a.target_permille))
                i[j] = permille / 1000.0 * self._rated_a[j]  # rated torque / Kt = rated A
            elif a.state in ("QUICK STOP ACTIVE", "FAULT", "FAULT REACTION ACTIVE"):
                i[j] = servo_brake_current(self.x[3 + j],
                                           _BRAKE_CURRENT_FRACTION * self._limit[j])
        return i

    def _advance(self, dt: float) -> None:
        """Integrate the machine ``dt`` s; the drives' current demand (the braking loop's)
        is renewed every integration step."""
        while dt > 1e-12:
            h = min(dt, self.max_step_s)
            self._i_cmd = self._demand()
            rtcore.sim_advance(self.x, self._i_cmd, self.plant.params, h, self.max_step_s,
                               self._work)
            dt -= h

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            if self.lockstep_dt_s is not None:
                self._t_lockstep += self.lockstep_dt_s
                self._advance(self.lockstep_dt_s)
            else:
                now = time.perf_counter()
                self._advance(now - self._t_sim)
                self._t_sim = now
            now = self._now()
            self.syncs += 1
            self._check_nmt(now)
            self._check_deadlines(now)
            frames = []
            for j, node in enumerate(self.nodes):
                if not self._operational[j] or self._silent:
                    continue
                for m in node.tpdo.values():
                    if m.enabled and m.trans_type == 1:
                        for v in m:
                            value = self._value(j, v.index)
                            v.raw = 0 if value is None else value
                        frames.append((m.cob_id, bytes(m.data)))
            for a in self.axes:  # the RPDO data received since the last SYNC takes effect
                for index, value in a.pending.items():
                    if index != 0x6040:
                        self._set(a, index, value)
                if 0x6040 in a.pending:  # the controlword after the values it enables
                    a.command(a.pending[0x6040])
                a.pending.clear()
        for cob_id, payload in frames:  # outside the lock: the bus may block
            self.network.send_message(cob_id, payload)

    def _watch(self) -> None:
        """Real-time mode: advance and check the deadlines every 1 ms even without SYNC."""
        while not self._stop.wait(1e-3):
            with self._lock:
                now = time.perf_counter()
                self._advance(now - self._t_sim)
                self._t_sim = now
                self._check_nmt(now)
                self._check_deadlines(now)


def main(argv=None) -> int:
    """``python -m spheresim.runtime.canopen_device``: serve the emulated drives on a bus until
    interrupted (try ``spheresim run --drive canopen://...`` against them without hardware;
    across processes the bus must be one that crosses them, e.g. ``udp_multicast``)."""
    import argparse

    from ..model.machine import load_machine

    p = argparse.ArgumentParser(prog="python -m spheresim.runtime.canopen_device",
                                description=main.__doc__)
    p.add_argument("--machine", default="as-built-bldc", help="preset name or TOML path")
    p.add_argument("--interface", default="udp_multicast", help="python-can interface")
    p.add_argument("--channel", default="239.74.163.2", help="python-can channel")
    p.add_argument("--nodes", default="1,2,3", help="node ids, outer, middle, inner")
    args = p.parse_args(argv)
    from ..errors import SpheresimError

    try:
        try:
            nodes = tuple(int(n) for n in args.nodes.split(","))
        except ValueError:
            raise InputError(f"--nodes {args.nodes!r}: expected three node ids such as "
                             "1,2,3") from None
        with EmulatedServoDrives(load_machine(args.machine), interface=args.interface,
                                 channel=args.channel, node_ids=nodes):
            print(f"emulated CiA 402 drives {args.nodes} on {args.interface} {args.channel}; "
                  "Ctrl-C to stop", flush=True)
            threading.Event().wait()
    except KeyboardInterrupt:
        return 0
    except ImportError:
        print("canopen_device: error: needs the canopen and python-can packages: pip install "
              "'spheresim[canopen]'", file=sys.stderr)
        return 2
    except (SpheresimError, ValueError, OSError) as exc:
        print(f"canopen_device: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
