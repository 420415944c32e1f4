"""The CANopen drive (CiA 402 servo drives in cyclic synchronous torque mode) over the real
protocol stack (python-can, canopen) against emulated drives: set-up checks, the feedback it
carries, the real-time loop flying and parking through it, and the hazards: a drive that
faults, stops by itself, falls silent, a host that dies, a forger on the bus."""

import dataclasses
import itertools
import math
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("canopen")

from test_runtime_io import trace  # noqa: E402

from spheresim.errors import InputError  # noqa: E402
from spheresim.model.machine import load_machine  # noqa: E402
from spheresim.runtime import (  # noqa: E402
    FakeClock,
    PacedTraceSource,
    RealTimeLoop,
    SupervisorConfig,
    cia402,  # noqa: E402
)
from spheresim.runtime.canopen_device import ENCODER_INCREMENTS, EmulatedServoDrives  # noqa: E402
from spheresim.runtime.canopen_drive import CanopenDrive, parse_canopen_spec  # noqa: E402
from spheresim.runtime.drives import DriveError, SimDrive  # noqa: E402

_channels = itertools.count()
CFG = SupervisorConfig(soft_start_s=0.3, home_rate_fraction=1.0, home_accel_fraction=0.5)


@pytest.fixture(scope="module")
def servo():
    return load_machine("as-built-bldc")


@pytest.fixture
def channel():
    return f"spheresim-test-{next(_channels)}"


def lockstep(servo, channel, **kw):
    """Emulated drives advancing 2 ms per SYNC, and the host drive for them."""
    dev = EmulatedServoDrives(servo, channel=channel, lockstep_dt_s=2e-3, **kw)
    drv = CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=500.0, wait_s=0.5,
                       timeout_s=1.0)
    return dev, drv


# --------------------------------------------------------------------------------------------
# arithmetic and the spec
# --------------------------------------------------------------------------------------------
def test_bus_load_is_the_worst_case_can_frame_length():
    # Worst-case CAN 2.0A frame with s data bytes, stuff bits and interframe space included:
    # 55 + 10 s bits (Davis, Burns, Bril & Lukkien 2007, "Controller Area Network (CAN)
    # schedulability analysis refuted, revisited and revised", eq. (1) with g = 34).
    frame = {s: 55 + 10 * s for s in (0, 4, 8)}
    per_tick = 3 * (frame[4] + frame[8] + frame[8]) + frame[0]  # RPDO1, TPDO1, TPDO2; SYNC
    assert per_tick == 1150 == cia402.bus_bits_per_cycle()
    assert cia402.max_rate_hz(1_000_000) == pytest.approx(0.8e6 / 1150)
    assert 500 < cia402.max_rate_hz(1_000_000) < 1000  # 1 kHz does not fit on one 1 Mbit/s bus


def test_gear_ratio_fraction_and_state_names():
    assert cia402.gear_fraction(58.0) == (58, 1)
    assert cia402.gear_fraction(57.9) == (579, 10)
    assert cia402.state_name(0x0237) == "OPERATION ENABLED"
    assert cia402.state_name(0x0217) == "QUICK STOP ACTIVE"
    assert cia402.state_name(0x0008) == "FAULT"
    assert cia402.state_name(0x0040) == "SWITCH ON DISABLED"


def test_spec_parses_and_bad_specs_name_the_part():
    assert parse_canopen_spec("canopen://socketcan/can0") == {"interface": "socketcan",
                                                              "channel": "can0"}
    assert parse_canopen_spec("canopen://pcan/PCAN_USBBUS1?nodes=4,5,6&bitrate=500000") == {
        "interface": "pcan", "channel": "PCAN_USBBUS1", "node_ids": (4, 5, 6), "bitrate": 500000}
    for spec, part in (("canopen://socketcan", "expected canopen://"),
                       ("canopen:socketcan:can0", "expected canopen://"),
                       ("canopen://nosuch/can0", "interface 'nosuch'"),
                       ("canopen://socketcan/can0?nodes=1,2", "nodes='1,2'"),
                       ("canopen://socketcan/can0?nodes=1,1,2", "three different"),
                       ("canopen://socketcan/can0?nodes=1,2,200", "1..127"),
                       ("canopen://socketcan/can0?bitrate=2000000", "bitrate='2000000'"),
                       ("canopen://socketcan/can0?speed=1", "unknown option 'speed'")):
        with pytest.raises(InputError, match=part):
            parse_canopen_spec(spec)


def test_drive_refuses_what_it_cannot_drive_before_touching_the_bus(servo, channel):
    with pytest.raises(InputError, match="expected 'bldc-servo' on every axis"):
        CanopenDrive(load_machine("as-built"), interface="virtual", channel=channel)
    with pytest.raises(InputError, match=r"--rate-hz 1000: .* at most 695 Hz"):
        CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=1000.0)
    # Nobody on the bus: a one-line error naming the node and what was expected.
    with pytest.raises(DriveError, match=r"node 1 \(outer ring\): object 0x1000: No SDO "
                                         r"response .* node id 1 on this bus"):
        CanopenDrive(servo, interface="virtual", channel=channel, sdo_timeout_s=0.1)


@pytest.mark.parametrize("override, obj", [("[middle]\ngear_ratio = 60.0\n", "0x6091"),
                                           ("[motor]\ntorque_constant = 5.5\n", "0x6076")])
def test_drive_refuses_drives_that_disagree_with_the_machine_file(servo, channel, tmp_path,
                                                                  override, obj):
    # The emulated drives are configured from as-built-bldc; the host is given a machine file
    # that differs in one number: it must refuse before anything is enabled.
    path = tmp_path / "other.toml"
    path.write_text('preset = "as-built-bldc"\n' + override)
    with EmulatedServoDrives(servo, channel=channel, lockstep_dt_s=2e-3) as dev:
        with pytest.raises(DriveError, match=obj):
            CanopenDrive(load_machine(str(path)), interface="virtual", channel=channel,
                         rate_hz=500.0)
        assert all(a.state != "OPERATION ENABLED" for a in dev.axes)


@pytest.mark.parametrize("objects, message", [
    # reversed position and velocity: the controller's feedback would push the rings away
    ({(0x607E, 0): 0xC0}, r"polarity 0x607E = 0xC0 reverses the reported position and "
                          r"velocity against the torque; expected bits 6 and 7 clear"),
    ({(0x607E, 0): 0x40}, r"polarity 0x607E = 0x40 reverses the reported velocity against"),
    # CiA 402's unit codes (prefix, unit, time unit): a drive set to tenths of a degree, one
    # reporting rpm (0x00B44700, the default of drives that offer only rpm)
    ({(0x60A8, 0): 0xFF410000}, r"SI unit position 0x60A8 = 0xFF410000 \(10\^-1 degree\); "
                                r"expected 0x00B50000 \(increments\)"),
    # whole rev/min (the default of drives that offer only rpm) are too coarse to fly on
    ({(0x60A9, 0): 0x00B44700}, r"SI unit velocity 0x60A9 = 0x00B44700 \(revolution/min\): "
                                r"one unit is 0.105 rad/s, coarser than 0.002; expected "
                                r"increments/s \(0x00B50300\) or a finer unit, e\.g\. 10\^-3 "
                                r"revolution/min \(0xFDB44700\)"),
    ({(0x60A9, 0): 0x00B50000}, r"SI unit velocity 0x60A9 = 0x00B50000 \(increments\): not "
                                r"a rotation per second or minute"),
    # the older factor group: user units of 1/10 increment, velocity in another unit
    ({(0x6093, 1): 10, (0x6093, 2): 1}, r"position factor 0x6093 = 10/1; expected 1"),
    ({(0x6094, 1): 60, (0x6094, 2): 131072}, r"velocity encoder factor 0x6094 = 60/131072"),
])
def test_drive_refuses_drives_reporting_in_other_units(servo, channel, objects, message):
    # A drive reporting its position in other units gives wrong angles, and the velocity check
    # (C7) cannot see it when the velocity is wrong alike: refused before anything is enabled,
    # naming the node, the object, its value and what is expected.
    with EmulatedServoDrives(servo, channel=channel, lockstep_dt_s=2e-3,
                             objects=objects) as dev:
        with pytest.raises(DriveError, match=r"^CANopen node 1 \(outer ring\): " + message):
            CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=500.0)
        assert all(a.state != "OPERATION ENABLED" for a in dev.axes)


def test_drive_accepts_unit_objects_at_their_defaults_or_absent(servo, channel):
    from canopen.sdo.exceptions import SdoAbortedError

    # The emulated drives have no 0x6093 / 0x6094 (as drives with 0x60A8 / 0x60A9): the host
    # reads them as absent (SDO abort "object does not exist") and flies.
    dev, drv = lockstep(servo, channel)
    try:
        with pytest.raises(SdoAbortedError) as absent:
            drv.nodes[0].node.sdo.upload(0x6093, 1)
        assert absent.value.code == 0x06020000
    finally:
        drv.close()
        dev.close()
    # The older factor group present, at 1 (any numerator equal to its divisor).
    dev, drv = lockstep(servo, channel, objects={(0x6093, 1): 4096, (0x6093, 2): 4096,
                                                 (0x6094, 1): 7, (0x6094, 2): 7})
    try:
        assert [a.state for a in dev.axes] == ["SWITCHED ON"] * 3
    finally:
        drv.close()
        dev.close()


@pytest.mark.parametrize("unit, rad_s", [
    (0xFDB44700, 2 * math.pi / 60e3),   # 10^-3 rev/min (a drive that reports only in rpm)
    (0xFCB40300, 2 * math.pi / 1e4),    # 10^-4 rev/s
    (0xFD100300, 1e-3),                 # mrad/s
])
def test_a_drive_reporting_velocity_as_rotations_flies_and_parks(servo, channel, unit, rad_s):
    # CiA 402's units of a rotation per second or minute, a revolution being the ring's (the
    # shaft after the gear 0x6091): read as the ring's rate, checked against the positions.
    assert cia402.velocity_unit_rad_s(unit, 1.0) == pytest.approx(rad_s, rel=1e-12)
    _, rep, h = fly_with_event(servo, channel, objects={(0x60A9, 0): unit})
    assert rep.final_state == "parked", rep.to_json()
    assert rep.details["drive"]["rejected"] == {}
    live = h["mode"] == "live"
    # the rates flown are the ring's: the positions' change agrees within a unit's rounding
    dq = np.gradient(h["phi_rad"][live], h["t_s"][live])
    assert np.abs(h["phi_dot_rad_s"][live] - dq).max() < 0.02
    assert np.abs(h["phi_dot_rad_s"][live]).max() > 0.2


def test_a_revolution_of_the_motor_read_as_the_rings_e_stops_at_the_first_motion(servo,
                                                                                 channel):
    # A drive whose rev/min are the motor's (a gear's worth too fast for the ring): the
    # velocity against the positions (C7) stops it, and the rings stay near home.
    def motor_rpm(dev):
        dev.velocity_scale = servo.gear_ratios[2]  # (the same gear on every axis is not needed)

    dev, rep, _ = fly_with_event(servo, channel, setup=motor_rpm,
                                 objects={(0x60A9, 0): 0xFDB44700})
    assert rep.final_state == "estop", rep.to_json()
    assert np.abs(np.degrees(dev.angles)).max() < 2.0
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


def test_si_units_are_described_as_cia402_codes_them():
    # Values from drive manuals: rpm and its decimal prefixes, tenths of a degree.
    assert cia402.describe_si_unit(0x00B44700) == "revolution/min"
    assert cia402.describe_si_unit(0xFDB44700) == "10^-3 revolution/min"
    assert cia402.describe_si_unit(0xFF410000) == "10^-1 degree"
    assert cia402.describe_si_unit(cia402.SI_VELOCITY_INCREMENTS_PER_S) == "increments/s"
    assert cia402.describe_si_unit(0) == "no unit"


# --------------------------------------------------------------------------------------------
# what it carries
# --------------------------------------------------------------------------------------------
def test_setup_configures_the_drives_as_documented(servo, channel):
    dev, drv = lockstep(servo, channel)
    try:
        for j, node in enumerate(dev.nodes):
            sdo = node.sdo
            assert sdo[0x6060].raw == cia402.MODE_CST
            assert sdo[0x605A].raw == 6 and sdo[0x6007].raw == 3
            # the drive's own torque limit: the machine's (Kt x its current limit; 203 N·m,
            # Table 5.1's peak torque), per mille of the rated torque, never above it
            limit_nm = sdo[0x6072].raw / 1000.0 * sdo[0x6076].raw / 1000.0
            assert 0.999 * 5.11 * 39.73 <= limit_nm <= 5.11 * 39.73
            assert sdo[0x1400][5].raw == 50  # the command deadline, ms
            assert sdo[0x1400][2].raw == 1 and sdo[0x1800][2].raw == 1  # synchronous
            assert sdo[0x1400][1].raw == 0x200 + node.id
            assert dev.axes[j].state == "SWITCHED ON"  # no torque until the loop commands
    finally:
        drv.close()
        dev.close()


def test_feedback_and_commands_match_a_simulated_machine_given_the_same_currents(servo, channel):
    # Independent reference: SimDrive (the machine integrated directly, no bus), given the
    # current each drive makes of the target torque it received (per mille of its rated
    # torque, CiA 402), with the synchronous PDOs' timing: SYNC j advances the drives' machine
    # 2 ms to (j + 1) x 2 ms, samples it, then applies command j for the next 2 ms; the host's
    # read before its write m sees SYNC m - 1's sample. The bus must carry the commands and
    # the angles, rates and currents faithfully (to the encoder's resolution).
    dev, drv = lockstep(servo, channel, q0=[0.3, -0.2, 5.0 * 2 * math.pi + 0.1])
    ref = SimDrive(servo, q0=[0.3, -0.2, 5.0 * 2 * math.pi + 0.1])
    ref.tick(0.0)
    rated_a = np.array([n.sdo[0x6075].raw / 1000.0 for n in dev.nodes])
    step = (2 * math.pi / (servo.gear_ratios * ENCODER_INCREMENTS)).max()
    rng = np.random.default_rng(3)
    try:
        prev = np.zeros(3)  # nothing acts over the first SYNC period
        for m in range(300):
            fb = drv.read()
            if m > 0:
                r = ref.read()
                assert fb.ok
                np.testing.assert_allclose(fb.angles, r.angles, rtol=0, atol=1.01 * step)
                np.testing.assert_allclose(fb.rates, r.rates, rtol=0, atol=1.01 * step)
                np.testing.assert_allclose(fb.currents, r.currents, rtol=0, atol=1e-3 * 20)
            i_cmd = rng.uniform(-8, 8, 3)
            drv.write(i_cmd)
            ref.write(prev)
            ref.tick((m + 1) * 2e-3)
            prev = np.round(i_cmd / rated_a * 1000) / 1000 * rated_a
        assert np.ptp(ref.read().angles - np.array([0.3, -0.2, 0.1])) > 0.01  # it moved
        assert all(a.state == "OPERATION ENABLED" for a in dev.axes)
        assert drv.stats["rejected"] == {}
    finally:
        drv.close()
        dev.close()
    assert all(a.state == "QUICK STOP ACTIVE" for a in dev.axes)  # close() quick-stops
    assert all(n.nmt.state == "PRE-OPERATIONAL" for n in dev.nodes)


# --------------------------------------------------------------------------------------------
# the loop through it, and the hazards
# --------------------------------------------------------------------------------------------
def run_loop(servo, dev, drv, seconds=2.0, hook=None, controller="computed-torque", config=CFG):
    class Src(PacedTraceSource):
        def poll(self, now):
            if hook is not None:
                hook(now)
            return super().poll(now)

    loop = RealTimeLoop(Src(trace(seconds)), servo, drive=drv, rate_hz=500.0,
                        clock=FakeClock(2e-3), controller=controller, cueing="attitude",
                        supervisor_config=config, keyboard=False, record=True)
    rep = loop.run(seconds)
    return rep, loop.history()


def test_a_second_run_finds_the_drives_holding_and_flies_from_there(servo, channel):
    # A run ends with the drives quick-stopped, holding their rings. The next run's set-up
    # must accept that (shutdown is no CiA 402 transition from QUICK STOP ACTIVE: the second
    # run was refused) and never let a ring go before its loop drives it.
    dev = EmulatedServoDrives(servo, channel=channel, lockstep_dt_s=2e-3)
    try:
        for found in ("SWITCHED ON", "QUICK STOP ACTIVE"):  # fresh drives, then held ones
            drv = CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=500.0,
                               wait_s=0.5, timeout_s=1.0)
            try:
                assert [a.state for a in dev.axes] == [found] * 3
                rep, _ = run_loop(servo, dev, drv, seconds=1.0)
            finally:
                drv.close()
            assert rep.final_state == "parked", rep.to_json()
            assert [a.state for a in dev.axes] == ["QUICK STOP ACTIVE"] * 3
    finally:
        dev.close()


def fly_with_event(servo, channel, event=None, setup=None, config=CFG, **kw):
    """Fly the trace for 2 s through lock-stepped emulated drives (``kw``: theirs); ``event(dev)``
    once at t = 1 s, ``setup(dev)`` before. Returns the drives (closed), the report and the
    history."""
    dev, drv = lockstep(servo, channel, **kw)
    if setup is not None:
        setup(dev)

    def hook(now):
        if event is not None and abs(now - 1.0) < 1e-9:
            event(dev)

    try:
        rep, h = run_loop(servo, dev, drv, hook=hook, config=config)
    finally:
        drv.close()
        dev.close()
    return dev, rep, h


def test_loop_flies_and_parks_through_the_canopen_drive(servo, channel):
    dev, drv = lockstep(servo, channel)
    try:
        rep, h = run_loop(servo, dev, drv)
    finally:
        drv.close()
        dev.close()
    assert rep.final_state == "parked", rep.to_json()
    live = h["mode"] == "live"
    assert live.sum() > 300
    for ring in ("theta", "psi", "phi"):
        assert np.abs(h[f"{ring}_rad"] - h[f"{ring}_ref_rad"])[live].max() < 0.01
    assert rep.details["drive"]["kind"] == "canopen"
    assert rep.details["drive"]["rejected"] == {}
    from spheresim.runtime.cli_run import drive_line

    line = drive_line(rep.details["drive"])  # the run summary's line
    assert line.startswith(f"drive canopen: {rep.details['drive']['syncs']} SYNCs, ")
    assert "rejected none" in line
    # The machine is its file: the momentum observer's residual stays far below its threshold
    # (the observer's own discretisation and the drives' current resolution).
    peak, limit = (np.array(rep.details["model_residual"][k]) for k in ("peak_nm", "limit_nm"))
    assert (peak < 0.2 * limit).all()
    np.testing.assert_allclose(limit, 0.25 * np.asarray(servo.ring_torque_limit), rtol=1e-3)
    from spheresim.runtime.cli_run import model_line

    assert model_line(rep.details["model_residual"]).startswith(
        f"model: largest torque the machine file does not explain outer {peak[0]:.0f}, middle "
        f"{peak[1]:.0f}, inner {peak[2]:.0f} N·m (e-stop beyond {limit[0]:.0f}, ")
    assert h["drive_ok"][10:].all()
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


def test_a_drive_fault_stops_the_machine(servo, channel):
    dev, rep, _ = fly_with_event(servo, channel, lambda dev: dev.fault(1))
    # A faulted drive no longer drives its ring (it stops and holds it), so parking is not
    # possible: it is an e-stop at once, and all three rings are braked.
    assert rep.final_state == "estop", rep.to_json()
    assert [x[0] for x in rep.transitions if x[2] == "estop"][0] <= 1.02
    assert rep.details["drive"]["emcy"] == {"2": "0x2310"}
    assert [a.state for a in dev.axes] == ["QUICK STOP ACTIVE", "FAULT", "QUICK STOP ACTIVE"]
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)  # the rings are at rest


def test_a_drive_that_stops_by_itself_e_stops_the_whole_machine(servo, channel):
    # One drive's own quick-stop input (its e-stop chain) holds its ring; the host must not
    # fly the other two on: the e-stop-input bit makes the supervisor brake all three.
    dev, rep, _ = fly_with_event(servo, channel, lambda dev: dev.quick_stop_input(2))
    assert rep.final_state == "estop", rep.to_json()
    assert rep.details["estop_reason"] == "drive reports its e-stop input"
    t_e = [x[0] for x in rep.transitions if x[2] == "estop"][0]
    assert 1.0 <= t_e < 1.1  # at once: it stopped while the host asked it to drive
    assert all(a.state == "QUICK STOP ACTIVE" for a in dev.axes)
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


@pytest.mark.parametrize("observer", ["default", "loosest"])
def test_a_drive_reporting_velocity_in_another_unit_e_stops_the_machine(servo, channel,
                                                                        observer):
    # A drive left reporting its velocity in rpm (a common default) instead of increments per
    # second, without saying so in 0x60A9, gives rates 2000 times too small. Two checks see
    # it: the momentum observer (rings that turn with no momentum: a torque the model does not
    # explain) and, behind it, the drive's own comparison with the positions (25 SYNCs of
    # disagreement make the feedback untrusted for the run). Either way the supervisor
    # e-stops (the drives then stop on their own encoders), rather than parking on blind rates.
    def rpm(dev):
        dev.velocity_scale = 60.0 / ENCODER_INCREMENTS

    config = CFG if observer == "default" else dataclasses.replace(
        CFG, max_model_residual_fraction=1.0)
    dev, rep, _ = fly_with_event(servo, channel, setup=rpm, config=config)
    assert rep.final_state == "estop", rep.to_json()
    assert [x[0] for x in rep.transitions if x[2] == "estop"][0] < 0.3
    if observer == "default":
        assert "does not move as the machine file says" in rep.details["estop_reason"]
    else:
        assert "feedback missing or invalid" in rep.details["estop_reason"]
        assert rep.details["drive"]["rejected"].get("velocity_unit", 0) >= 1
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


@pytest.mark.parametrize("scale", [2.0, 0.1, -1.0])
def test_a_scaling_no_unit_object_shows_makes_the_feedback_untrusted(servo, channel, scale):
    # A vendor's own scaling of the position and velocity (twice, a tenth, reversed), with the
    # CiA 402 unit objects at their defaults: the start-up check passes, and the velocity check
    # cannot see it (the velocity is scaled alike). The position's change against the encoder's
    # own count (0x6063) does: the feedback is untrusted from the third SYNC of motion on and
    # the supervisor e-stops; the rings stop near home.
    def scaled(dev):
        dev.position_scale = scale

    dev, rep, _ = fly_with_event(servo, channel, setup=scaled)
    assert rep.final_state == "estop", rep.to_json()
    assert "feedback missing or invalid" in rep.details["estop_reason"]
    assert rep.details["drive"]["rejected"].get("position_unit", 0) >= 1
    engaged = [x[0] for x in rep.transitions if x[2] == "engaged"]
    t_estop = [x[0] for x in rep.transitions if x[2] == "estop"][0]
    assert t_estop - (engaged[0] if engaged else 0.0) < 0.1
    assert np.abs(np.degrees(dev.angles)).max() < 2.0
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


def test_a_drive_without_the_encoders_own_count_is_refused(servo, channel):
    with EmulatedServoDrives(servo, channel=channel, lockstep_dt_s=2e-3, absent=(0x6063,)):
        with pytest.raises(DriveError, match=r"node 1 \(outer ring\): has no position actual "
                                             r"internal value 0x6063"):
            CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=500.0)


def test_reversed_feedback_the_drives_checks_missed_is_e_stopped_by_the_observer(
        servo, channel, monkeypatch):
    # A drive reversing its position and velocity, with the drive's own checks bypassed (the
    # start-up unit check and the per-SYNC count check: a drive whose count is reversed too).
    # The controller's feedback then pushes the rings away from their references; measured
    # without the observer, a tracking fault came at 0.21 s, the e-stop at 0.46 s, with the
    # rings at rest up to 70 deg from home (docs/safety.md C10). The observer sees the torque
    # that moves the rings the wrong way.
    monkeypatch.setattr(cia402, "unit_problems", lambda read, inc_per_rad: [])
    monkeypatch.setattr(CanopenDrive, "_check_position_unit", lambda self, n, sync, v: None)
    dev, rep, _ = fly_with_event(servo, channel, objects={(0x607E, 0): 0xC0})
    assert rep.final_state == "estop", rep.to_json()
    assert "does not move as the machine file says" in rep.details["estop_reason"]
    engaged = [x[0] for x in rep.transitions if x[2] == "engaged"][0]
    t_estop = [x[0] for x in rep.transitions if x[2] == "estop"][0]
    assert t_estop - engaged < 0.1
    assert np.abs(np.degrees(dev.angles)).max() < 2.0  # the reference stays near home
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)


def test_silent_drives_e_stop_the_machine(servo, channel):
    dev, rep, _ = fly_with_event(servo, channel, lambda dev: dev.silence())
    assert rep.final_state == "estop", rep.to_json()
    assert "feedback" in rep.details["estop_reason"]
    np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)  # braked by the host's quick stop


def test_a_forger_on_the_bus_makes_the_feedback_untrusted(servo, channel):
    # From t = 1 s a second sender of node 2's TPDO1 answers every SYNC with a forged
    # position half the 32-bit counter away. The host cannot tell the frames apart; it must
    # not trust either, and the supervisor e-stops.
    import canopen

    dev, drv = lockstep(servo, channel)
    forger = canopen.Network()
    forger.connect(interface="virtual", channel=channel, receive_own_messages=False)
    armed = {"on": False}

    def forge(can_id, data, timestamp):
        if armed["on"]:
            raw = drv.nodes[1].raw_position + (1 << 31)
            forger.send_message(0x182, struct.pack("<Hih", 0x0237, cia402_wrap(raw), 0))

    forger.subscribe(cia402.SYNC_COB_ID, forge)

    def hook(now):
        if abs(now - 1.0) < 1e-9:
            armed["on"] = True

    try:
        rep, h = run_loop(servo, dev, drv, hook=hook)
    finally:
        forger.disconnect()
        drv.close()
        dev.close()
    assert rep.final_state == "estop", rep.to_json()
    assert "feedback" in rep.details["estop_reason"]
    rejected = rep.details["drive"]["rejected"]
    assert rejected.get("duplicate", 0) + rejected.get("position_jump", 0) > 5
    # The forged position never reached the controller: the middle ring's measured angle
    # stayed within 3 degrees of its reference until the e-stop.
    before = h["t_s"] < 1.2
    assert np.abs(h["psi_rad"] - h["psi_ref_rad"])[before].max() < 0.05


def test_a_forged_wrap_of_the_position_counter_cannot_shift_the_angle(servo, channel):
    # The drives miss one SYNC (silenced) and a forger answers it in their place: node 1's
    # position half a counter away (2^31 increments: 283 ring turns, no multiple of a turn).
    # One frame per SYNC, so only the jump check can catch it; the unwrapped angle must not
    # move when the genuine frames resume.
    import canopen

    dev, drv = lockstep(servo, channel)
    drv.wait_s = 0.05
    forger = canopen.Network()
    forger.connect(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        for _ in range(20):
            drv.read()
            drv.write([3.0, 3.0, 3.0])
        dev.silence()
        raw = drv.nodes[0].raw_position + (1 << 31)
        drv.write([3.0, 3.0, 3.0])
        forger.send_message(0x181, struct.pack("<Hih", 0x0237, cia402_wrap(raw), 0))
        time.sleep(0.05)
        dev.resume()
        for _ in range(5):
            drv.write([0.0, 0.0, 0.0])
            fb = drv.read()
        assert drv.stats["rejected"] == {"position_jump": 1}
        # (the feedback is one SYNC older than the drives' machine: a few mrad at these rates)
        np.testing.assert_allclose(fb.angles, dev.angles, rtol=0, atol=0.01)
    finally:
        forger.disconnect()
        drv.close()
        dev.close()


def test_only_our_nodes_frames_reach_the_host(servo, channel):
    # Another node babbling on the bus (any id but ours) never reaches the host's listeners:
    # the bus filter admits our nodes' SDO answers, TPDOs, EMCY and NMT error control only.
    import canopen

    dev, drv = lockstep(servo, channel)
    seen = []
    for cob in (0x123, 0x184, 0x201, 0x581 + 10, 0x182):
        drv.network.subscribe(cob, lambda can_id, data, ts: seen.append(can_id))
    other = canopen.Network()
    other.connect(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        for cob in (0x123, 0x184, 0x201, 0x58B):
            other.send_message(cob, b"\x00" * 8)
        drv.write([0.0, 0.0, 0.0])  # and one SYNC: node 2's TPDO1 (0x182) is ours
        drv.read()
        time.sleep(0.05)
    finally:
        other.disconnect()
        drv.close()
        dev.close()
    assert seen == [0x182]


def cia402_wrap(value: int) -> int:
    return ((value + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def test_a_dead_host_makes_the_drives_stop_their_rings_by_themselves(servo, channel):
    # Real time: the host drives the rings for a moment, then stops sending (a crashed
    # process). The drives' own deadline (RPDO1's event timer, 50 ms) must quick-stop them.
    dev = EmulatedServoDrives(servo, channel=channel)
    drv = CanopenDrive(servo, interface="virtual", channel=channel, rate_hz=500.0)
    try:
        end = time.perf_counter() + 0.3
        while time.perf_counter() < end:
            drv.write([6.0, -6.0, 6.0])
            time.sleep(2e-3)
        assert all(a.state == "OPERATION ENABLED" for a in dev.axes)
        assert np.abs(dev.rates).min() > 0.005  # turning
        time.sleep(1.0)  # nothing sent: 20 times the deadline
        assert dev.deadline_trips == 3
        assert all(a.state == "QUICK STOP ACTIVE" for a in dev.axes)
        np.testing.assert_allclose(dev.rates, 0.0, atol=1e-3)
    finally:
        drv._closed = True  # (the dead host does not close)
        drv.network.disconnect()
        dev.close()


def test_run_command_reports_a_missing_drive_in_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "spheresim.cli", "run", "--source",
                        "jsbsim:barrel-roll", "--machine", "as-built-bldc", "--drive",
                        "canopen://virtual/nobody", "--rate-hz", "500", "--duration", "1"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "spheresim run: error: CANopen node 1 (outer ring): object 0x1000: No SDO response "
        "received (expected a drive with node id 1 on this bus, powered, at the bus' bit rate)"]


@pytest.mark.slow  # real time across two processes (~15 s)
def test_run_command_flies_emulated_drives_in_another_process(tmp_path):
    # The whole path a user takes without hardware: the emulated drives in one process, `spheresim
    # run --drive canopen://` in another, over python-can's udp_multicast bus.
    group = "239.74.163.9"
    emu = subprocess.Popen([sys.executable, "-m", "spheresim.runtime.canopen_device",
                            "--channel", group], stdout=subprocess.PIPE, text=True)
    try:
        assert "emulated CiA 402 drives" in emu.stdout.readline()
        r = subprocess.run([sys.executable, "-m", "spheresim.cli", "run", "--source",
                            "jsbsim:barrel-roll", "--machine", "as-built-bldc", "--drive",
                            f"canopen://udp_multicast/{group}", "--rate-hz", "200",
                            "--duration", "4", "--json"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    finally:
        emu.terminate()
        emu.wait(timeout=10)
        emu.stdout.close()
    import json

    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["final_state"] == "parked", rep
    assert rep["drive"]["kind"] == "canopen" and rep["drive"]["syncs"] > 800
