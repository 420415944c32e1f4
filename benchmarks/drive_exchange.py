"""The host's side of one tick's drive exchange (``write`` then ``read``, as the real-time loop
calls them) for each drive, against the simulated drive measured in the same run:
``python benchmarks/drive_exchange.py [--ticks 2000]``.

Drives: ``sim`` (the machine integrated in the host: the baseline), ``udp`` (protocol v1 to the
loopback peer, a thread of this process answering each command) and ``canopen`` (the CiA 402
drive on python-can's virtual bus, the emulated drives answering each SYNC in this process);
``udp+observer`` is the UDP drive's exchange with the loop's momentum observer on each
feedback (what a real drive's tick adds, runtime/momentum_observer.py).
The peers run in this process and compete with the host for the interpreter lock, as a real
drive's do not: the wall time includes that, the host thread's CPU time does not. What is
measured is the host's cost of a tick's exchange at 500 Hz, not a bus's latency. Prints p50 /
p99 in µs and each drive's CPU p50 over the baseline's.
"""

import argparse
import time

import numpy as np


def _measure(write, read, tick, ticks: int, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Per tick, the wall time and the host thread's CPU time of ``read`` + ``write`` (s),
    paced at ``period_s`` (the peers have the rest of the period to answer). The CPU time
    leaves out what the peers' threads take of the interpreter lock meanwhile."""
    wall, cpu = np.empty(ticks), np.empty(ticks)
    t_next = time.perf_counter()
    for k in range(ticks):
        tick(k * period_s)
        a, c = time.perf_counter(), time.thread_time()
        read()
        write(np.array([1.0, -1.0, 0.5]))
        wall[k], cpu[k] = time.perf_counter() - a, time.thread_time() - c
        t_next += period_s
        while time.perf_counter() < t_next:
            pass
    return wall, cpu


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=2000)
    a = p.parse_args(argv)
    from spheresim.model.machine import load_machine
    from spheresim.runtime.canopen_device import EmulatedServoDrives
    from spheresim.runtime.canopen_drive import CanopenDrive
    from spheresim.runtime.drives import LoopbackMotorController, SimDrive, UdpMotorDrive
    from spheresim.runtime.momentum_observer import MomentumObserver

    dc, servo = load_machine("as-built"), load_machine("as-built-bldc")
    period = 2e-3
    rows = {}
    sim = SimDrive(dc)
    rows["sim"] = _measure(sim.write, sim.read, sim.tick, a.ticks, period)
    with LoopbackMotorController(dc) as peer:
        udp = UdpMotorDrive(*peer.address)
        rows["udp"] = _measure(udp.write, udp.read, lambda t: None, a.ticks, period)
        obs = MomentumObserver(dc)

        def observed_read():
            fb = udp.read()
            obs.update(fb.t_s, fb.angles, fb.rates, fb.currents)

        rows["udp+observer"] = _measure(udp.write, observed_read, lambda t: None, a.ticks,
                                        period)
        udp.close()
    with EmulatedServoDrives(servo, channel="drive-exchange-bench"):
        can = CanopenDrive(servo, interface="virtual", channel="drive-exchange-bench",
                           rate_hz=1 / period)
        rows["canopen"] = _measure(can.write, can.read, lambda t: None, a.ticks, period)
        can.close()
    base = float(np.percentile(rows["sim"][1], 50))
    print(f"drive exchange per tick (read + write), {a.ticks} ticks at {1 / period:g} Hz")
    print(f"{'drive':<13} {'wall p50 µs':>12} {'wall p99 µs':>12} {'CPU p50 µs':>11} "
          f"{'CPU p99 µs':>11} {'CPU p50 / sim':>14}")
    for name, (wall, cpu) in rows.items():
        w50, w99, c50, c99 = (np.percentile(x, q) * 1e6 for x in (wall, cpu)
                              for q in (50, 99))
        print(f"{name:<13} {w50:12.1f} {w99:12.1f} {c50:11.1f} {c99:11.1f} "
              f"{c50 / (base * 1e6):14.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
