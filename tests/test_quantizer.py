"""The one quantizer: ``q * floor(x / q + 1/2)``, the same bits on scalars and arrays."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rcrid.quantizer import quantize

values = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
steps = st.sampled_from([1e-9, 2.5e-9, 1e-6, 0.1, 1.0, 3.0])


@given(values, steps)
def test_nearest_multiple_halves_up(x, q):
    y = quantize(x, q)
    k = y / q
    assert abs(k - round(k)) < 1e-6 * max(1.0, abs(k))  # a multiple of q
    assert abs(y - x) <= 0.5 * q * (1 + 1e-9) + 1e-12 * abs(x)  # the nearest one
    assert y == q * math.floor(x / q + 0.5)


@given(st.lists(values, min_size=1, max_size=20), steps)
def test_scalar_and_array_paths_agree_bit_for_bit(xs, q):
    arr = quantize(np.array(xs), q)
    assert isinstance(arr, np.ndarray)
    assert [quantize(x, q) for x in xs] == arr.tolist()


def test_halves_round_up_and_zero_step_is_off():
    assert quantize(0.5, 1.0) == 1.0 and quantize(-0.5, 1.0) == 0.0
    assert quantize(1.5, 1.0) == 2.0 and quantize(-1.5, 1.0) == -1.0
    assert quantize(0.123, 0.0) == 0.123
    a = np.array([0.3, -0.7])
    assert quantize(a, 0) is a


def test_non_finite_values_propagate():
    assert quantize(math.inf, 1e-9) == math.inf and quantize(-math.inf, 1e-9) == -math.inf
    assert math.isnan(quantize(math.nan, 1e-9))
    out = quantize(np.array([np.inf, np.nan, 1.2]), 1.0)
    assert out[0] == np.inf and np.isnan(out[1]) and out[2] == 1.0


@given(st.floats(allow_nan=True, allow_infinity=True, width=64),
       st.sampled_from([1e-9, 1e-10, 2.5e-9, 1e-6]))
def test_scalar_path_equals_the_numpy_form_for_every_double(x, q):
    """The HIL target quantizes Python floats, the reference loop numpy arrays: the same
    bits for every double, inf and NaN included."""
    with np.errstate(over="ignore", invalid="ignore"):
        ref = q * np.floor(np.float64(x) / q + 0.5)
    got = quantize(x, q)
    assert type(got) is float
    assert (np.isnan(ref) and np.isnan(got)) or got == ref
