"""numba's on-disk cache must not run the old code of a law after the law's module changed
(``spheresim._numba_cache``): a compiled function caches the code of what it calls from other
modules, and numba alone keys the cache on the function's own file."""

import subprocess
import sys
import textwrap

import pytest

_RUN = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    if sys.argv[2] == "closure":
        from spheresim import _numba_cache
        _numba_cache.install(sys.argv[1] + "/demo")
    from demo.user import doubled
    print(doubled(), sum(doubled.stats.cache_hits.values()))
""")


def _package(root, gain):
    pkg = root / "demo"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "law.py").write_text(textwrap.dedent(f"""
        import numba as nb

        @nb.njit(inline="always")
        def gain(x):
            return {gain!r} * x
    """))
    (pkg / "user.py").write_text(textwrap.dedent("""
        import numba as nb

        from .law import gain

        @nb.njit(cache=True)
        def doubled():
            return 2.0 * gain(1.0)
    """))


def _run(root, how):
    out = subprocess.run([sys.executable, "-c", _RUN, str(root), how], capture_output=True,
                         text=True, timeout=300, check=True).stdout.split()
    return float(out[0]), int(out[1])


@pytest.mark.parametrize("how", ["closure", "numba"])
def test_an_edited_inlined_law_is_recompiled_not_served_stale(tmp_path, how):
    _package(tmp_path, 1.5)
    assert _run(tmp_path, how) == (3.0, 0)  # compiled and cached
    assert _run(tmp_path, how) == (3.0, 1)  # served from the cache
    _package(tmp_path, 2.5)  # the law changes; the caller's file does not
    value, hits = _run(tmp_path, how)
    if how == "closure":
        assert (value, hits) == (5.0, 0)  # recompiled: the new law
        assert _run(tmp_path, how) == (5.0, 1)  # and cached again
    else:
        # numba's own key (the caller's file alone) serves the old law: the hazard the
        # closure key removes (if a numba release fixes it, this premise fails: drop it then).
        assert (value, hits) == (3.0, 1)
