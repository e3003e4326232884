"""The public API: doctests, FRD conversion, backend neutrality, and the chain end to end."""

from __future__ import annotations

import doctest
import subprocess
import sys

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import rcrid
import rcrid.api
from rcrid.errors import FRFError
from rcrid.frf import FRF

# --------------------------------------------------------------------------------------------
# exports and doctests
# --------------------------------------------------------------------------------------------
VERBS = ("FRF", "load_frf", "save_frf", "frf_from_system", "identify", "synthesize",
         "discretize", "generate_c", "build_fmus", "cosimulate", "rehearse", "run_study")


def test_package_exports_the_verbs_of_the_api_module():
    for name in VERBS:
        assert name in rcrid.__all__
        assert getattr(rcrid, name) is getattr(rcrid.api, name)
        assert getattr(rcrid.api, name).__doc__, name
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        rcrid.nonexistent  # noqa: B018


def test_import_rcrid_loads_no_numerics():
    code = ("import sys, rcrid; heavy = [m for m in ('numpy', 'scipy', 'control', "
            "'matplotlib', 'rcrid.api') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def test_api_doctests_pass():
    res = doctest.testmod(rcrid.api, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted >= 10
    assert res.failed == 0


# --------------------------------------------------------------------------------------------
# FRF <-> control.FrequencyResponseData
# --------------------------------------------------------------------------------------------
@st.composite
def frfs(draw):
    n = draw(st.integers(1, 12))
    ny = draw(st.integers(1, 3))
    nu = draw(st.integers(1, 3))
    steps = draw(hnp.arrays(float, n, elements=st.floats(0.01, 3.0)))
    f = draw(st.floats(1e-3, 1e3)) * np.exp(np.cumsum(steps) - steps[0])
    fin = st.floats(-1e6, 1e6, allow_nan=False)
    re = draw(hnp.arrays(float, (n, ny, nu), elements=fin))
    im = draw(hnp.arrays(float, (n, ny, nu), elements=fin))
    return FRF(f, re + 1j * im)


@settings(max_examples=40, deadline=None)
@given(frfs())
def test_frd_round_trip(frf):
    frd = frf.to_frd()
    assert isinstance(frd, control.FrequencyResponseData)
    assert frd.frdata.shape == (frf.ny, frf.nu, frf.n_lines)
    assert np.allclose(frd.omega, 2 * np.pi * frf.f_hz, rtol=1e-15, atol=0)
    # FRD layout (ny, nu, N): entry [i, j, k] is FRF.H[k, i, j]
    k, i, j = frf.n_lines - 1, frf.ny - 1, frf.nu - 1
    assert frd.frdata[i, j, k] == frf.H[k, i, j]
    back = FRF.from_frd(frd)
    assert back.H.shape == frf.H.shape
    assert np.array_equal(back.H, frf.H)
    assert np.allclose(back.f_hz, frf.f_hz, rtol=1e-14, atol=0)
    assert back.input_names == frf.input_names and back.output_names == frf.output_names


def test_from_frd_matches_control_evaluation_of_a_known_system():
    # two-input two-output system with a resonance: python-control evaluates it, we convert
    P = control.ss([[0, 1], [-(2 * np.pi * 5) ** 2, -2 * 0.02 * 2 * np.pi * 5]],
                   [[0, 1], [1, 0.5]], [[1, 0], [0.3, 1]], [[0, 0], [0, 0.1]],
                   inputs=["F1", "F2"], outputs=["x", "v"])
    omega = np.logspace(0, 3, 80)
    frd = control.frd(P, omega)
    frf = FRF.from_frd(frd, input_units=("N", "N"), output_units=("m", "m/s"))
    assert frf.H.shape == (80, 2, 2)
    assert np.allclose(frf.f_hz, omega / (2 * np.pi))
    assert frf.input_names == ("F1", "F2") and frf.output_names == ("x", "v")
    assert frf.input_units == ("N", "N")
    # independent: python-control's own evaluation, entry by entry
    ref = np.array([P(1j * w) for w in omega])
    assert np.max(np.abs(frf.H - ref)) <= 1e-10 * np.max(np.abs(ref))
    # and our exact evaluation on the same grid in Hz
    ours = FRF.from_system(P, omega / (2 * np.pi))
    assert np.max(np.abs(ours.H - frf.H)) <= 1e-10 * np.max(np.abs(ref))
    assert np.allclose(ours.to_frd().frdata, frd.frdata, rtol=1e-10, atol=0)


def test_from_frd_refuses_bad_input():
    with pytest.raises(FRFError, match="FrequencyResponseData"):
        FRF.from_frd(np.ones(3))
    with pytest.raises(FRFError):
        FRF.from_frd(control.frd([1.0, 2.0], [0.0, 1.0]))  # omega = 0 has no place in an FRF


# --------------------------------------------------------------------------------------------
# matplotlib: the user's backend is left alone
# --------------------------------------------------------------------------------------------
def test_plotting_keeps_the_users_backend(tmp_path):
    code = f"""
import matplotlib
matplotlib.use("svg")
import numpy as np
import rcrid
from rcrid import plots
from rcrid.cosim import CosimResult, save_results
f = np.logspace(0, 2, 20)
plots.bode_magnitudes(f, {{"a": 1 / (1j * f)}}, r"{tmp_path}/bode.png")
n = 50
res = CosimResult(t=np.arange(n) * 1e-3, r=np.zeros((n, 1)), y=np.zeros((n, 1)),
                  m=np.zeros((n, 1)), u=np.zeros((n, 1)), v=np.sin(np.arange(n))[:, None],
                  v_dac=np.zeros((n, 1)), sat=np.zeros((n, 1), bool),
                  u_plant=np.zeros((n, 1)), y_dof=np.zeros((n, 1)), e=np.zeros((n, 1)),
                  Ts=1e-3, engine="c", wall_time=1.0, cpu_time=1.0, ref_names=["x3"],
                  input_names=["u"], output_names=["x3"],
                  meta={{"u_min": [-10.0], "u_max": [10.0]}})
paths = save_results(res, r"{tmp_path}", prefix="t")
assert all(p.stat().st_size > 1000 for k, p in paths.items() if k.startswith("plot")), paths
print(matplotlib.get_backend())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "svg"
    assert (tmp_path / "bode.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "t_tracking_error.png").read_bytes()[:4] == b"\x89PNG"
