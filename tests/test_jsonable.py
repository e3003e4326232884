"""The one JSON encoder: strict JSON out of results, summaries and metadata."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rcrid.jsonable import to_jsonable

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**62, 2**62), st.text(max_size=5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True).map(np.float64),
    st.integers(-2**31, 2**31 - 1).map(np.int32),
    st.complex_numbers(allow_nan=False, allow_infinity=False, max_magnitude=1e10),
)
data = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=4), st.tuples(kids, kids),
                           st.dictionaries(st.text(max_size=3), kids, max_size=4)),
    max_leaves=20,
)


def _finite_equal(a, b) -> bool:
    """``b`` is ``a`` with non-finite floats as None, complex as {re, im}, tuples as lists."""
    if isinstance(a, complex):
        return b == {"re": a.real, "im": a.imag}
    if isinstance(a, float | np.floating):
        return b is None if not math.isfinite(a) else (type(b) in (float, int) and b == a)
    if isinstance(a, np.integer):
        return type(b) is int and b == int(a)
    if isinstance(a, list | tuple):
        return isinstance(b, list) and len(a) == len(b) and all(
            _finite_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(
            _finite_equal(a[k], b[k]) for k in a)
    return a == b and type(a) is type(b)


@given(data)
def test_output_is_strict_json_and_keeps_every_value(obj):
    out = to_jsonable(obj)
    text = json.dumps(out, allow_nan=False)  # strict JSON: raises on NaN/inf
    assert _finite_equal(obj, out)
    assert json.loads(text) == out


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_nonfinite_as_strings(x):
    out = to_jsonable({"x": x, "a": np.array([x])}, nonfinite="string")
    if math.isfinite(x):
        assert out == {"x": x, "a": [x]}
    else:
        assert out["x"] == repr(x) and out["a"] == [repr(x)] and out["x"] in ("nan", "inf", "-inf")
    json.dumps(out, allow_nan=False)


def test_numpy_paths_and_dataclasses():
    @dataclasses.dataclass
    class Row:
        name: str
        value: np.ndarray

    data = {"a": np.float64(1.5), "b": np.arange(3), "c": float("nan"), "d": np.int32(7),
            "e": 1 + 2j, "f": Path("x/y"), "g": (1, np.inf), 3: {np.bool_(True)},
            "h": np.array([[1 + 1j]]), "i": Row("r", np.ones(2))}
    out = to_jsonable(data)
    assert out == {"a": 1.5, "b": [0, 1, 2], "c": None, "d": 7, "e": {"re": 1.0, "im": 2.0},
                   "f": "x/y", "g": [1, None], "3": [True], "h": [[{"re": 1.0, "im": 1.0}]],
                   "i": {"name": "r", "value": [1.0, 1.0]}}
    assert type(out["a"]) is float and type(out["d"]) is int
    with pytest.raises(TypeError, match="cannot write object"):
        to_jsonable({"x": object()})
    with pytest.raises(ValueError, match="nonfinite"):
        to_jsonable(1.0, nonfinite="nan")
