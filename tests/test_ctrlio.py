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
    with pytest.raises(InputError, match="not a readable .npz"):
        load_controller(tmp_path / "junk.npz")


def _three_mass_study():
    from rcrid.study import load_study

    return load_study("three_mass_345hz")


def test_units_round_trip_and_conversion_to_volts(tmp_path, caplog):
    """One reader: outputs in V are used as stored, in N divided by the actuator gain once;
    files without a stated unit are taken in model units (N) with a warning."""
    from rcrid.ctrlio import load_for_study, output_unit

    st = _three_mass_study()
    k = st.deploy.actuator_gain_N_per_V
    C = control.ss([[-2.0]], [[1.0]], [[3.0]], [[0.5]])
    pv = save_controller(tmp_path / "v", C, output_units="V", input_units="m")
    Cv, doc = load_for_study(pv, st)
    assert output_unit(doc) == "V" and doc["input_units"] == ["m"]
    np.testing.assert_array_equal(Cv.D, C.D)
    pn = save_controller(tmp_path / "n", C, output_units=["N"])
    np.testing.assert_allclose(load_for_study(pn, st)[0].D, C.D / k, rtol=1e-15)
    pu = save_controller(tmp_path / "u", C)
    with caplog.at_level("WARNING"):
        np.testing.assert_allclose(load_for_study(pu, st)[0].D, C.D / k, rtol=1e-15)
    assert "does not state its output unit" in caplog.text
    # files written before units were part of the format: meta["units_out"]
    pl = save_controller(tmp_path / "legacy", C, {"units_out": "V"})
    np.testing.assert_array_equal(load_for_study(pl, st)[0].D, C.D)
    pa = save_controller(tmp_path / "a", C, output_units="A")
    with pytest.raises(InputError, match="'A'"):
        load_for_study(pa, st)


def test_size_mismatch_names_both_sizes(tmp_path):
    from rcrid.ctrlio import load_for_study

    C2 = control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))
    p = save_controller(tmp_path / "c2", C2, output_units="V")
    with pytest.raises(InputError, match=r"controller is 2x2.*three_mass_345hz.*1x1"):
        load_for_study(p, _three_mass_study())


@pytest.mark.parametrize("case", ["empty", "truncated", "object", "npy", "folder", "pickle",
                                  "complex", "text_json"])
def test_hostile_files_are_input_errors(tmp_path, case):
    import pickle

    C = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    good = save_controller(tmp_path / "good", C)
    p = tmp_path / "bad.npz"
    if case == "empty":
        p.write_bytes(b"")
    elif case == "truncated":
        p.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif case == "object":
        np.savez(p, A=np.array([None, 1], dtype=object), B=[[1.0]], C=[[1.0]], D=[[0.0]])
    elif case == "npy":
        np.save(tmp_path / "a.npy", np.zeros(3))
        (tmp_path / "a.npy").rename(p)
    elif case == "folder":
        p.mkdir()
    elif case == "pickle":
        p.write_bytes(pickle.dumps({"A": 1}))
    elif case == "complex":
        np.savez(p, A=np.array([[1j]]), B=[[1.0]], C=[[1.0]], D=[[0.0]])
    elif case == "text_json":
        with np.load(good) as z:
            d = dict(z)
        np.savez(p, **{**d, "meta_json": np.array("{not json")})
    with pytest.raises(InputError, match=str(p.name)) as ei:
        load_controller(p)
    assert "\n" not in str(ei.value)
