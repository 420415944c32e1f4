"""No compiled law is compiled inside the real-time loop's ticks: the loop's warm-up calls
each with the very kinds of arrays the run passes (numba compiles a function again for each
new kind, e.g. a read-only array where the warm-up gave a writable one: 1.8 s inside the first
run's tick, once). The run's ticks, from the clock's start to the end, must add no compiled
signature to any of spheresim's compiled functions."""

import sys

import numba
import numpy as np

from spheresim.runtime import FakeClock, RealTimeLoop, SupervisorConfig
from spheresim.runtime.paced import PacedTraceSource
from spheresim.sources.base import FlightTrace, euler321_to_R


def _signatures() -> dict[str, int]:
    out = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("spheresim"):
            continue
        for attr, f in list(vars(mod).items()):
            if isinstance(f, numba.core.registry.CPUDispatcher):
                out[f"{name}.{attr}"] = len(f.signatures)
    return out


class SnapshotClock(FakeClock):
    """The fake clock, noting every compiled function's signatures when the run starts."""

    def start(self) -> None:
        self.at_start = _signatures()
        super().start()


def test_the_run_compiles_nothing_after_its_clock_starts(machine):
    t = np.arange(0.0, 6.0, 0.01)
    roll = 0.6 * np.sin(1.3 * t)
    pitch = 0.3 * np.sin(0.7 * t)
    R = euler321_to_R(roll, pitch, 0 * t)
    tr = FlightTrace(t_s=t, R_nb=R, euler_rad=np.c_[roll, pitch, 0 * t],
                     omega_body_rad_s=np.zeros((len(t), 3)),
                     specific_force_body_m_s2=np.tile([0.0, 0.0, -9.80665], (len(t), 1)))
    clock = SnapshotClock(1e-3)
    loop = RealTimeLoop(PacedTraceSource(tr), machine, clock=clock, cueing="perceptual",
                        keyboard=False, supervisor_config=SupervisorConfig(soft_start_s=0.5))
    rep = loop.run(5.0)
    assert rep.final_state == "parked"
    states = [tr[2] for tr in rep.transitions]
    assert "engaged" in states  # homing, soft start, live, parking: every kind of tick ran
    after = _signatures()
    grown = {k: (clock.at_start.get(k, 0), n) for k, n in after.items()
             if n > clock.at_start.get(k, 0)}
    assert not grown, grown
