"""The command line's parser needs the registries, not the blocks behind them: building it (all
that `spheresim --help` does) must not import the cueing modes' blocks and their heavy
dependencies (scipy.signal, OSQP: 1.5 s of `spheresim --help` before the cueing package's
blocks were imported lazily). Checked in a fresh interpreter, by what it imported."""

import json
import subprocess
import sys


def test_the_parser_imports_no_cueing_block():
    code = ("import json, sys; from spheresim.cli import _parser; _parser(); "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('scipy.signal', "
            "'osqp', 'spheresim.cueing.')))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    loaded = json.loads(out.strip().splitlines()[-1])
    assert loaded == ["spheresim.cueing.params"], loaded


def test_the_blocks_load_on_first_use():
    code = ("import spheresim.cueing as c; p = c.PerceptualCueing; import sys; "
            "print(p.__module__, 'spheresim.cueing.perceptual' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out == ["spheresim.cueing.perceptual", "True"]


def test_the_real_time_loop_imports_no_gain_design_library():
    # python-control (and the matplotlib it loads) is imported where a gain is designed, not
    # by the loop: it took 2 s of every `run` start before the first motion, with the default
    # computed-torque controller designing no gain. It is still what designs them.
    code = ("import json, sys; import spheresim.runtime.loop; "
            "print(json.dumps([m for m in ('control', 'matplotlib') if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == []
    code = ("import sys; from spheresim.control.design import design_lqr; "
            "from spheresim.model.machine import load_machine; "
            "design_lqr(load_machine('thesis')); print('control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out[-1] == "True"


def test_the_parser_imports_no_numba_and_numba_gets_the_closure_keyed_cache_when_it_comes():
    # Importing numba took ~0.8 s of every `spheresim --help` (spheresim's __init__ put the
    # cache's locators in place, and the structure command's parser sat beside the analysis);
    # the locators must still be in front of numba's before any law is compiled.
    code = ("import sys; from spheresim.cli import _parser; _parser(); "
            "print('numba' in sys.modules); from spheresim.model import kernel; "
            "from numba.core.caching import CacheImpl; "
            "print(CacheImpl._locator_classes[0].__name__, "
            "type(kernel.rk4_inplace._cache._impl._locator).__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out[-3:-1] == ["False", "ClosureUserProvidedCacheLocator"]
    assert out[-1].startswith("Closure"), out  # the law's cache is keyed on its closure
