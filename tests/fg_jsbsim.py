"""An F-16 in JSBSim, trimmed at 10,000 ft and 600 ft/s, whose own FLIGHTGEAR (FGNetFDM v24)
output writer sends 60 Hz UDP datagrams to 127.0.0.1:``port`` (the model runs at 120 Hz): the
sender of the FlightGear tests (``test_runtime_flightgear*.py``)."""

import jsbsim


def f16_with_flightgear_output(port: int, tmp_path) -> jsbsim.FGFDMExec:
    """The FDM, initialised (``run_ic`` done: its writer has sent one frame at the initial
    condition) but not yet trimmed: set ``simulation/do_simple_trim`` to trim it."""
    directive = tmp_path / "fg_out.xml"
    directive.write_text(
        '<?xml version="1.0"?>\n'
        f'<output type="FLIGHTGEAR" name="127.0.0.1" port="{port}" protocol="UDP" '
        'rate="60"/>\n', encoding="utf-8")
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
