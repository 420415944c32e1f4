"""The plant's vector sin/cos (glibc's libmvec, or the scalar fallback) against libm."""

import math

import numba as nb
import numpy as np

from spheresim.vecmath import HAVE_LIBMVEC, cos4, sin4


@nb.njit
def _apply(x, s, c):
    for g in range(0, x.size, 4):
        q = (x[g], x[g + 1], x[g + 2], x[g + 3])
        a, b = sin4(q), cos4(q)
        for i in range(4):
            s[g + i], c[g + i] = a[i], b[i]


@nb.njit
def _first(x, fill, s, c):
    # each value in lane 0 of a call whose other lanes hold something else
    for k in range(x.size):
        q = (x[k], fill, -fill, 2.0 * fill)
        s[k], c[k] = sin4(q)[0], cos4(q)[0]


def _run(x):
    s, c = np.empty_like(x), np.empty_like(x)
    _apply(x, s, c)
    return s, c


def test_sin_cos_within_4_ulp_of_libm_over_the_angle_range_and_beyond():
    rng = np.random.default_rng(3)
    # ring angles (a few turns), rates' products, and far arguments (argument reduction)
    x = np.concatenate([rng.uniform(-7, 7, 4000), rng.uniform(-1e3, 1e3, 2000),
                        rng.uniform(-1e8, 1e8, 2000),
                        np.array([0.0, -0.0, math.pi, -math.pi / 2, 1e-300, 5e-324, 0.5, 1.0])])
    s, c = _run(x)
    for got, want in ((s, np.array([math.sin(v) for v in x])),
                      (c, np.array([math.cos(v) for v in x]))):
        ulp = np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))
        err = np.abs(got - want) / ulp
        assert err.max() <= 4.0, (err.max(), x[np.argmax(err)])
    # and the identity they must keep to round-off
    np.testing.assert_allclose(s * s + c * c, 1.0, rtol=0, atol=1e-15)


def test_nan_and_inf_give_nan_like_libm():
    # the supervisor relies on NaN propagating through the plant
    s, c = _run(np.array([math.nan, math.inf, -math.inf, 0.25]))
    assert np.isnan(s[:3]).all() and np.isnan(c[:3]).all()
    assert s[3] == math.sin(0.25) or abs(s[3] - math.sin(0.25)) < 1e-16


def test_an_element_does_not_depend_on_its_neighbours():
    # What keeps a scenario's result independent of its lane block: the same argument gives the
    # same bits whichever position and neighbours it has in a call.
    rng = np.random.default_rng(4)
    x = rng.uniform(-7, 7, 1024)
    s, c = _run(x)
    for fill in (0.0, 1e6, math.nan):
        s1, c1 = np.empty_like(x), np.empty_like(x)
        _first(x, fill, s1, c1)
        np.testing.assert_array_equal(s1, s)
        np.testing.assert_array_equal(c1, c)
    # the same values shifted by one position
    s2, c2 = _run(np.r_[x[1:], x[:1]])
    np.testing.assert_array_equal(s2, np.r_[s[1:], s[:1]])
    np.testing.assert_array_equal(c2, np.r_[c[1:], c[:1]])


def test_libmvec_is_used_where_the_host_has_it_else_libm_itself():
    import ctypes
    import platform

    import llvmlite.binding as llvm

    try:
        ctypes.CDLL("libmvec.so.1")
        has_lib = True
    except OSError:
        has_lib = False
    expected = (has_lib and platform.machine() == "x86_64"
                and llvm.get_host_cpu_features().get("avx2", False))
    assert HAVE_LIBMVEC == expected
    if not HAVE_LIBMVEC:  # the scalar fallback is libm itself
        x = np.linspace(-7, 7, 64)
        s, c = _run(x)
        np.testing.assert_array_equal(s, [math.sin(v) for v in x])
        np.testing.assert_array_equal(c, [math.cos(v) for v in x])
