"""After an e-stop the run watches the braking to standstill before it ends (issue 9, point 5):
the loop goes on ticking, braking and logging until every measured rate is below the
standstill threshold, or reports that standstill was not confirmed within the timeout."""

import dataclasses
import json

import numpy as np
import pytest

from spheresim.runtime import FakeClock, PacedTraceSource, RealTimeLoop, SimDrive, SupervisorConfig
from spheresim.sources import CSVSource, collect

#: The cockpit shows the roll's attitude, so the inner ring turns fast when the e-stop comes.
ATTITUDE = "attitude"


@pytest.fixture(scope="module")
def roll(tmp_path_factory):
    """A roll at rest until 1 s, then accelerating at 2.5 rad/s² (the issue's flight, sooner)."""
    t = np.arange(0.0, 5.0 + 1e-9, 0.01)
    r = np.where(t > 1.0, 0.5 * 2.5 * (t - 1.0) ** 2, 0.0)
    path = tmp_path_factory.mktemp("roll") / "roll.csv"
    with open(path, "w") as fh:
        fh.write("t,roll_deg,pitch_deg,heading_deg\n")
        fh.writelines(f"{tk:.4f},{x:.9f},0,0\n" for tk, x in zip(t, np.degrees(r)))
    return collect(CSVSource(path))


class EstopAt:
    """The flight source, with an e-stop pressed at ``t_e`` (as the operator would)."""

    def __init__(self, trace, t_e):
        self.inner = PacedTraceSource(trace)
        self.t_e = t_e
        self.loop = None

    def poll(self, now):
        if now >= self.t_e and self.loop.supervisor.state != "estop":
            self.loop.estop("operator")
        return self.inner.poll(now)


def test_an_estop_at_the_end_of_the_run_is_watched_to_standstill(machine, roll, tmp_path):
    src = EstopAt(roll, 2.6)
    log = tmp_path / "run.csv"
    loop = RealTimeLoop(src, machine, clock=FakeClock(1e-3), keyboard=False,
                        cueing=ATTITUDE, record=True,
                        log_path=log)
    src.loop = loop
    rep = loop.run(2.6)  # the run ends as the e-stop comes, the inner ring turning at ~2 rad/s
    h = loop.history()
    assert rep.final_state == "estop"
    cfg = loop.supervisor.config
    ss = rep.details["standstill"]
    t_e = next(x[0] for x in rep.transitions if x[2] == "estop")
    at_estop = np.argmin(np.abs(h["t_s"] - t_e))
    assert abs(h["phi_dot_rad_s"][at_estop]) > 1.0  # it was turning fast when the e-stop came
    assert ss["reached"] is True and ss["feedback"] == "ok"
    assert ss["start_max_rate_rad_s"] > 1.0
    # the loop kept ticking and logging after the end, until every rate was below the threshold
    assert h["t_s"][-1] > 2.6 + 0.1
    rates = np.abs(np.c_[h["theta_dot_rad_s"], h["psi_dot_rad_s"], h["phi_dot_rad_s"]])
    assert np.all(rates[-1] < cfg.standstill_rate_rad_s)
    assert np.any(rates[-2] >= cfg.standstill_rate_rad_s)  # and ended as soon as it was
    assert ss["after_s"] == pytest.approx(h["t_s"][-1] - ss["watch_start_s"], abs=1e-6)
    # motors off (braking) the whole time
    after = h["t_s"] >= t_e
    assert np.all(h["v_inner_V"][after] == 0.0)
    # the event log has the watch and its outcome
    events = [json.loads(x) for x in log.with_name("run.events.jsonl").read_text().splitlines()]
    kinds = [e.get("kind") for e in events]
    assert "standstill_watch" in kinds and "standstill" in kinds
    assert kinds.index("standstill_watch") < kinds.index("standstill")


def test_without_feedback_standstill_is_reported_not_confirmed(machine, roll):
    class Mute(SimDrive):
        """A drive whose feedback stops at 2.0 s (the machine still brakes)."""

        def read(self):
            fb = super().read()
            if self._t is not None and self._t >= 2.0:
                return dataclasses.replace(fb, ok=False)
            return fb

    cfg = SupervisorConfig(standstill_timeout_s=0.5)
    loop = RealTimeLoop(PacedTraceSource(roll), machine, clock=FakeClock(1e-3), keyboard=False,
                        cueing=ATTITUDE,
                        record=True, drive=Mute(machine), supervisor_config=cfg)
    rep = loop.run(3.0)
    assert rep.final_state == "estop" and "feedback" in rep.details["estop_reason"]
    ss = rep.details["standstill"]
    assert ss["reached"] is False and ss["feedback"] == "missing"
    assert ss["after_s"] == pytest.approx(0.5, abs=2e-3)
    assert loop.history()["t_s"][-1] == pytest.approx(3.0 + 0.5, abs=5e-3)


def test_a_parked_run_needs_no_watch(machine, roll):
    loop = RealTimeLoop(PacedTraceSource(roll), machine, clock=FakeClock(1e-3), keyboard=False,
                        cueing=ATTITUDE)
    rep = loop.run(0.5)
    assert rep.final_state == "parked" and "standstill" not in rep.details


def test_a_supervisor_failure_is_watched_to_standstill_too(machine, roll):
    loop = RealTimeLoop(PacedTraceSource(roll), machine, clock=FakeClock(1e-3), keyboard=False,
                        cueing=ATTITUDE,
                        record=True)
    orig = loop.supervisor.step

    def broken(t, *a, **kw):
        if t >= 2.5:  # the inner ring turning at ~1.9 rad/s
            raise ZeroDivisionError("bug in the supervisor")
        return orig(t, *a, **kw)

    loop.supervisor.step = broken
    rep = loop.run(10.0)
    assert rep.final_state == "estop" and "supervisor failed" in rep.details["estop_reason"]
    ss = rep.details["standstill"]
    assert ss["reached"] is True and ss["start_max_rate_rad_s"] > 1.0
    h = loop.history()
    # the drive braked (zero volts) from the failure to the end, which came at standstill
    assert np.all(h["v_inner_V"][h["t_s"] >= 2.5] == 0.0)
    assert h["t_s"][-1] == pytest.approx(2.5 + ss["after_s"], abs=2e-3)
    assert rep.details["exceptions"]["supervisor"] == len(h["t_s"][h["t_s"] >= 2.5])
