"""Parameter layouts: offsets derived from the field declarations, validated packing, and the
layouts of the compiled blocks agreeing with the Python blocks they pack."""

import math

import numpy as np
import pytest

from spheresim.blocks import Field, Layout
from spheresim.errors import InputError


def _demo():
    return Layout("demo", [
        Field("a", 3, "m", "three lengths", lower=0),
        Field("b", 1, "s", "a period", lower=0, lower_open=True),
        Field("c", 2, "-", "free"),
        Field("d", 1, "rad/s", "a limit or none", lower=0, finite=False),
    ])


def test_offsets_follow_the_declaration():
    lay = _demo()
    assert [lay.offset(n) for n in "abcd"] == [0, 3, 4, 6]
    assert len(lay) == 7
    assert lay.slice("c") == slice(4, 6)
    nested = Layout("outer", [Field("x"), Field("rows", 2, sub=lay), Field("y")])
    assert nested.offset("y") == 1 + 2 * 7 and len(nested) == 16


def test_pack_unpack_round_trip():
    lay = _demo()
    row = lay.pack(a=[1, 2, 3], b=0.5, c=(-1, 4), d=math.inf)
    assert row.tolist() == [1, 2, 3, 0.5, -1, 4, math.inf]
    back = lay.unpack(row)
    assert back["b"] == 0.5 and back["d"] == math.inf
    np.testing.assert_array_equal(back["a"], [1, 2, 3])


@pytest.mark.parametrize("change, match", [
    ({"b": 0.0}, r"demo\.b = 0\.0; expected a finite number > 0 \(s\)"),
    ({"a": [1, -2, 3]}, r"demo\.a = \[1, -2, 3\]; expected 3 finite numbers >= 0 \(m\)"),
    ({"a": [1, 2]}, r"demo\.a = \[1, 2\] has 2 numbers; expected 3"),
    ({"c": [math.nan, 1]}, r"demo\.c = \[nan, 1\]"),
    ({"b": math.inf}, r"demo\.b = inf; expected a finite number"),
    ({"e": 1.0}, r"demo: unknown field 'e'"),
    ({"b": "fast"}, r"demo\.b = 'fast'; expected a finite number > 0"),
])
def test_pack_names_field_value_and_expectation(change, match):
    good = {"a": [1, 2, 3], "b": 0.5, "c": (0, 0), "d": 1.0}
    with pytest.raises(InputError, match=match):
        _demo().pack({**good, **change})


def test_missing_field_is_named():
    with pytest.raises(InputError, match=r"demo\.d is missing"):
        _demo().pack(a=[1, 2, 3], b=0.5, c=(0, 0))


def test_plant_row_holds_the_machine_by_name():
    # The packed plant read back by field name equals the machine description's numbers
    # (the offsets the compiled code uses are the same derived ones).
    from spheresim.model.actuators import ACTUATOR
    from spheresim.model.kernel import PLANT, axis_values, pack
    from spheresim.model.machine import load_machine
    from spheresim.model.plant import Plant

    m = load_machine("as-built-bldc")
    row = pack(Plant.from_machine(m))
    vals = PLANT.unpack(row)
    np.testing.assert_array_equal(vals["damping"], m.damping)
    assert vals["gravity"] == m.gravity
    acts = vals["actuators"]
    assert acts.shape == (3, len(ACTUATOR))
    for j, s in enumerate(m.spheres):
        a = ACTUATOR.unpack(acts[j])
        assert a["kind"] == 1.0 and a["gear_ratio"] == s.gear_ratio
        assert a["resistance"] == s.motor.resistance
        assert a["current_time_constant"] == s.actuator.current_time_constant
        assert a["speed_limit"] == s.actuator.speed_limit
    np.testing.assert_array_equal(axis_values(row[None, :], "current_limit")[0],
                                  m.motor_array("current_limit"))


def test_controller_row_and_reference_row_by_name():
    from spheresim.control.compiled import CONTROLLER
    from spheresim.control.factory import make_controller
    from spheresim.control.reference import PREFILTER, StepScenario
    from spheresim.control.shaping import SHAPER, AxisLimits
    from spheresim.model.machine import load_machine
    from spheresim.pipeline.batch import REFERENCE, pack_reference

    m = load_machine("thesis")
    ctl, pre = make_controller("lqi", m, dt_s=1e-3, settings={"tracking_time_s": 0.08})
    c = CONTROLLER.unpack(ctl.row)
    assert c["kind"] == 1.0 and c["tracking_time"] == 0.08
    np.testing.assert_array_equal(c["gains"].reshape(3, 4), ctl.K)
    np.testing.assert_array_equal(c["command_limit"], m.motor_array("voltage_limit"))
    r = REFERENCE.unpack(pack_reference(pre, StepScenario()))
    p = PREFILTER.unpack(r["prefilter"][0])
    assert p["mode"] == 3.0
    np.testing.assert_array_equal(p["smoothing_ad"].reshape(3, 3, 3), pre.smoothing.ad)
    lim = SHAPER.unpack(p["shaper"][0])
    np.testing.assert_array_equal(lim["rate_limit"], AxisLimits.from_machine(m).rate_rad_s)
    assert r["segment_end"].tolist() == [math.inf, 5.0, 3.0]
    # The row is packed once: changing a design attribute afterwards is refused.
    with pytest.raises(AttributeError, match="tracking_time_s is fixed"):
        ctl.tracking_time_s = 1.0
    with pytest.raises(InputError, match="setting 'kp' is unknown for controller lqi"):
        make_controller("lqi", m, dt_s=1e-3, settings={"kp": 1.0})


def test_architecture_doc_tables_are_the_registries_and_layouts():
    # docs/architecture.md shows the registry and the layouts as generated here.
    from pathlib import Path

    from spheresim.control.compiled import CONTROLLER, CONTROLLER_STATE
    from spheresim.control.reference import PREFILTER, PREFILTER_STATE
    from spheresim.control.registry import CONTROLLERS, controllers_table
    from spheresim.control.shaping import SHAPER, SHAPER_STATE
    from spheresim.cueing.attitude import ATTITUDE, ATTITUDE_STATE
    from spheresim.cueing.perceptual import PERCEPTUAL
    from spheresim.cueing.perceptual import STATE as PERCEPTUAL_STATE
    from spheresim.cueing.washout import SPECIFIC_FORCE, SPECIFIC_FORCE_STATE
    from spheresim.model.actuators import ACTUATOR
    from spheresim.model.kernel import PLANT
    from spheresim.pipeline.batch import REFERENCE

    text = (Path(__file__).parents[1] / "docs" / "architecture.md").read_text("utf-8")
    assert controllers_table() in text
    assert all(f"| `{name}` |" in text for name in CONTROLLERS)
    for layout in (ACTUATOR, PLANT, CONTROLLER, CONTROLLER_STATE, SHAPER, SHAPER_STATE,
                   PREFILTER, PREFILTER_STATE, REFERENCE, PERCEPTUAL, PERCEPTUAL_STATE,
                   ATTITUDE, ATTITUDE_STATE, SPECIFIC_FORCE, SPECIFIC_FORCE_STATE):
        assert layout.table() in text, layout.name


def test_no_module_imports_another_modules_private_names():
    """The contract's rule (docs/architecture.md): a module reaches another only through its
    public names. ruff's SLF001 catches ``other._name``; this catches ``from x import _name``,
    which it does not. A package may import its own private modules (``from . import _m``)."""
    import ast
    from pathlib import Path

    import spheresim

    root = Path(spheresim.__file__).parent
    offenders = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        pkg = rel.parent.parts
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or node.module == "__future__":
                continue
            own_package = node.level == 1 and node.module is None  # from . import x
            for alias in node.names:
                if alias.name.startswith("_") and not own_package:
                    offenders.append(f"{'/'.join(pkg)}/{path.name}: from "
                                     f"{'.' * node.level}{node.module or ''} import {alias.name}")
    assert not offenders, offenders
