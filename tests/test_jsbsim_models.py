"""Tests of spheresim.sources.jsbsim_models: the corrected F-16 flaperon mixer.

The references are properties of a symmetric aircraft, not numbers of the code: an aileron
input rolls it the same either way and does not change its lift to first order; and the
flaps' angle the model file itself schedules (``fcs/tef-pos-rad``: 0.349 rad below 250 kt).
Each of these flight checks is also run on the model as shipped, where it must fail, so that
it can fail. The other tests check which text is corrected (the shipped file's two lines, and
nothing in a file that differs) and the error when the copy cannot be written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jsbsim
import numpy as np
import pytest

from spheresim.sources import collect
from spheresim.sources.jsbsim_models import corrected_aircraft_dir, corrected_model_text
from spheresim.sources.jsbsim_source import JSBSimSource, _quiet

SHIPPED = Path(jsbsim.get_default_root_dir()) / "aircraft" / "f16" / "f16.xml"


def _aileron_step(aileron: float, *, as_shipped: bool, speed_m_s: float = 250.0,
                  seconds: float = 0.6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trim the F-16 in level flight, hold the trimmed stick, step the aileron: load factor
    (g), roll rate (rad/s) and ``fcs/flaperon-mix-rad`` at each 120-Hz step."""
    src = JSBSimSource("coordinated-turn", as_shipped=as_shipped)
    src.maneuver = dataclasses.replace(src.maneuver, airspeed_m_s=speed_m_s)
    fdm = src._start()
    elev = float(fdm["fcs/elevator-cmd-norm"])
    nz, p, mix = [], [], []
    with _quiet():
        for _ in range(int(seconds * 120)):
            fdm["fcs/aileron-cmd-norm"] = aileron
            fdm["fcs/elevator-cmd-norm"] = elev
            assert fdm.run()
            nz.append(fdm["accelerations/Nz"])
            p.append(fdm["velocities/p-rad_sec"])
            mix.append(fdm["fcs/flaperon-mix-rad"])
    return np.array(nz), np.array(p), np.array(mix)


def test_the_corrections_apply_to_the_shipped_f16_and_are_named():
    src = JSBSimSource("loop")
    assert len(src.model_corrections) == 2
    assert JSBSimSource("loop", as_shipped=True).model_corrections == ()
    assert "as_shipped=True" in repr(JSBSimSource("loop", as_shipped=True))
    path, names = corrected_aircraft_dir(jsbsim.get_default_root_dir(), "f16")
    assert path is not None and names == src.model_corrections
    text = (path / "f16" / "f16.xml").read_text(encoding="utf-8")
    assert "<input>-fcs/left-flaperon-norm</input>" in text and "<gain>0.1745329</gain>" in text
    # only the two lines differ from the shipped file
    shipped = SHIPPED.read_text(encoding="utf-8").splitlines()
    diff = [(a, b) for a, b in zip(shipped, text.splitlines(), strict=True) if a != b]
    assert len(diff) == 2
    # the rest of the aircraft's folder is copied beside it (its systems files)
    assert (path / "f16" / "Systems").is_dir()
    # other aircraft have no corrections
    assert corrected_aircraft_dir(jsbsim.get_default_root_dir(), "c172x") == (None, ())


def test_a_changed_file_is_flown_as_it_is():
    text = SHIPPED.read_text(encoding="utf-8")
    fixed, names = corrected_model_text("f16", text)
    assert names and fixed != text
    # an upstream fix of the sum (or the corrected text itself) is not corrected again
    assert corrected_model_text("f16", fixed) == (fixed, ())
    upstream = text.replace("<gain>1.4324</gain>", "<gain>0.1745329</gain>")
    assert corrected_model_text("f16", upstream) == (upstream, ())
    # if the left flaperon's definition changes, the sum may be right: leave it
    relabelled = text.replace("<input>-fcs/tef-control</input>", "<input>fcs/tef-control</input>")
    assert corrected_model_text("f16", relabelled) == (relabelled, ())
    assert corrected_model_text("c172x", text) == (text, ())


@pytest.mark.parametrize("as_shipped", [False, True])
def test_the_aileron_rolls_without_changing_the_lift(as_shipped):
    """A symmetric aircraft's aileron: no flap deflection, the load factor stays near 1 g in the
    first half-second of the roll, and the roll rate is the mirror image either way."""
    # full stick at 250 m/s (about 400 kt calibrated at the maneuver's 4500 m)
    nz_r, p_r, mix_r = _aileron_step(+1.0, as_shipped=as_shipped)
    nz_l, p_l, mix_l = _aileron_step(-1.0, as_shipped=as_shipped)
    flap_ok = np.all(np.abs(mix_r) < 1e-9) and np.all(np.abs(mix_l) < 1e-9)
    lift_ok = np.all(np.abs(nz_r - 1.0) < 0.1) and np.all(np.abs(nz_l - 1.0) < 0.1)
    mirror_ok = abs(p_r.max() + p_l.min()) < 0.02 * p_r.max()
    assert p_r.max() > np.radians(100)  # it does roll
    if as_shipped:
        # the shipped mixer deflects the flaps by -2.86 x the aileron: lift and roll skewed
        assert not flap_ok and not lift_ok and not mirror_ok
    else:
        assert flap_ok and lift_ok and mirror_ok


@pytest.mark.parametrize("as_shipped", [False, True])
def test_the_flaps_deploy_to_their_scheduled_angle_below_250_kt(as_shipped):
    # 110 m/s: about 170 kt calibrated at the maneuver's 4500 m; the flaps travel for 3 s
    _, _, mix = _aileron_step(0.0, as_shipped=as_shipped, speed_m_s=110.0, seconds=4.0)
    if as_shipped:
        assert abs(mix[-1]) < 1e-6  # the shipped sum cancels the flaps
    else:
        assert mix[-1] == pytest.approx(0.349, abs=1e-3)


def test_the_corrected_coordinated_turn_has_no_dip_at_the_roll_in():
    """The shipped model's roll-in to the right takes ~1.6 g off for a moment; the turn's load
    factor, corrected, stays between level flight's and the turn's own."""
    for as_shipped in (False, True):
        tr = collect(JSBSimSource("coordinated-turn", as_shipped=as_shipped))
        nz = -tr.specific_force_body_m_s2[:, 2] / 9.80665
        if as_shipped:
            assert nz.min() < 0.0
        else:
            assert nz.min() > 0.5


def test_an_unwritable_temporary_directory_is_a_clear_error(monkeypatch):
    import spheresim.sources.jsbsim_models as models
    from spheresim.errors import SourceError

    def refuse(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(models, "_tmp_root", None)
    monkeypatch.setattr(models, "_made", {})
    monkeypatch.setattr(models.tempfile, "mkdtemp", refuse)
    with pytest.raises(SourceError, match=r"corrected copy of JSBSim's 'f16'.*as_shipped=True"):
        JSBSimSource("loop")
    # flown as shipped, nothing is written
    assert JSBSimSource("loop", as_shipped=True).model_corrections == ()
