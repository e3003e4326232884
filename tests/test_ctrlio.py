"""Controller save/load round trip and malformed-file errors."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid.ctrlio import load_controller, save_controller
from rcrid.errors import InputError


@settings(max_examples=20, deadline=None)
@given(n=st.integers(0, 6), ny=st.integers(1, 3), nu=st.integers(1, 3),
       seed=st.integers(0, 2**31 - 1))
def test_round_trip(tmp_path_factory, n, ny, nu, seed):
    rng = np.random.default_rng(seed)
    C = control.ss(rng.standard_normal((n, n)), rng.standard_normal((n, ny)),
                   rng.standard_normal((nu, n)), rng.standard_normal((nu, ny)))
    meta = {"fbw_hz": 3.5, "orders": np.array([14, 8]), "jwc": np.float64(3.7),
            "history": [1.0, np.inf], "name": "C_RP"}
    p = save_controller(tmp_path_factory.mktemp("c") / "ctrl", C, meta)
    assert p.suffix == ".npz"
    C2, doc = load_controller(p)
    for k in "ABCD":
        np.testing.assert_array_equal(np.asarray(getattr(C2, k)).reshape(
            np.asarray(getattr(C, k)).shape), np.asarray(getattr(C, k)))
    assert C2.isctime()
    assert doc["meta"]["orders"] == [14, 8] and doc["meta"]["history"][1] == "inf"
    assert doc["input_names"] == [f"e{i}" for i in range(ny)]


def test_errors(tmp_path):
    C = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(InputError, match="continuous"):
        save_controller(tmp_path / "d", control.ss(-0.5, 1.0, 1.0, 0.0, 0.001))
    with pytest.raises(InputError, match="does not exist"):
        load_controller(tmp_path / "missing.npz")
    np.savez(tmp_path / "x.npz", A=np.zeros((1, 1)))
    with pytest.raises(InputError, match="missing"):
        load_controller(tmp_path / "x.npz")
    p = save_controller(tmp_path / "ok", C)
    with np.load(p) as z:
        d = dict(z)
    doc = json.loads(str(d["meta_json"]))
    doc["version"] = 99
    np.savez(tmp_path / "v.npz", **{**d, "meta_json": np.array(json.dumps(doc))})
    with pytest.raises(InputError, match="version"):
        load_controller(tmp_path / "v.npz")
    np.savez(tmp_path / "s.npz", **{**d, "B": np.zeros((2, 1))})
    with pytest.raises(InputError, match="inconsistent shapes"):
        load_controller(tmp_path / "s.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read"):
        load_controller(tmp_path / "junk.npz")
