"""An F-16 in JSBSim, trimmed at 10,000 ft and 600 ft/s, whose own FLIGHTGEAR (FGNetFDM v24)
output writer sends 60 Hz UDP datagrams to 127.0.0.1:``port`` (the model runs at 120 Hz): the
sender of the FlightGear tests (``test_runtime_flightgear*.py``), and their felt-up criterion."""

import jsbsim
import numpy as np

from spheresim.cueing.attitude import aircraft_orientation_BI, felt_gravity_direction_I
from spheresim.model.kinematics import orientation
from spheresim.sources.base import euler321_to_R


def f16_with_flightgear_output(port: int, tmp_path, *,
                               time_resolution_s: float | None = None) -> jsbsim.FGFDMExec:
    """The FDM, initialised (``run_ic`` done: its writer has sent one frame at the initial
    condition) but not yet trimmed: set ``simulation/do_simple_trim`` to trim it.
    ``time_resolution_s``: the datagrams carry the simulation time at that resolution (s; the
    directive's ``<time>`` element), else none."""
    time_el = "" if time_resolution_s is None else \
        f'  <time type="simulation" resolution="{time_resolution_s:g}"/>\n'
    directive = tmp_path / f"fg_out_{port}.xml"
    directive.write_text(
        '<?xml version="1.0"?>\n'
        f'<output type="FLIGHTGEAR" name="127.0.0.1" port="{port}" protocol="UDP" '
        f'rate="60">\n{time_el}</output>\n', encoding="utf-8")
    fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
    fdm.set_debug_level(0)
    assert fdm.set_output_directive(str(directive))
    assert fdm.load_model("f16")
    fdm.set_dt(1.0 / 120.0)
    fdm["ic/h-sl-ft"] = 10000.0
    fdm["ic/vt-fps"] = 600.0
    assert fdm.run_ic()
    fdm["propulsion/set-running"] = -1
    return fdm


def felt_up_while_live(loop) -> tuple[np.ndarray, np.ndarray]:
    """At every tick the loop flew live: the pilot's felt "up" (unit vector, cockpit axes) in
    the cockpit, from the measured joint angles, and in the aircraft, from the logged source
    attitude (the attitude-cueing criterion: the two agree, up to the chain's lag)."""
    h = loop.history()
    live = np.flatnonzero(h["mode"] == "live")
    q = np.c_[h["theta_rad"], h["psi_rad"], h["phi_rad"]][live]
    eul = np.radians(np.c_[h["source_roll_deg"], h["source_pitch_deg"],
                           h["source_heading_deg"]])[live]
    R_nb = euler321_to_R(eul[:, 0], eul[:, 1], eul[:, 2])
    up_cockpit = np.array([felt_gravity_direction_I(orientation(x)) for x in q])
    up_aircraft = np.array([felt_gravity_direction_I(aircraft_orientation_BI(r)) for r in R_nb])
    return up_cockpit, up_aircraft
