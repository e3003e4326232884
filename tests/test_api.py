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

# the chain compares with the session's small_run (shared with test_pipeline): one worker
pytestmark = pytest.mark.xdist_group("small_run")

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
from rcrid.sim.results import CosimResult, save_results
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
paths.update(plots.cosim_figures(res, r"{tmp_path}", prefix="t"))
assert all(p.stat().st_size > 1000 for k, p in paths.items() if k.startswith("plot")), paths
print(matplotlib.get_backend())
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "svg"
    assert (tmp_path / "bode.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "t_tracking_error.png").read_bytes()[:4] == b"\x89PNG"


# --------------------------------------------------------------------------------------------
# the chain end to end, against the pipeline on the same study
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chain(tmp_path_factory, small_run):
    """The verbs one by one on the study that ``small_run`` ran with ``rcrid.run_study``."""
    from rcrid.plants import three_mass

    d = tmp_path_factory.mktemp("api")
    study, _, results = small_run
    Po = three_mass()
    s = study.frf
    f = np.logspace(np.log10(s.f_min_hz), np.log10(s.f_max_hz), s.n_points)
    frf = rcrid.FRF.from_system(Po, f)
    ident = rcrid.identify(frf, fbw_hz=study.design.fbw_hz, orders=study.design.orders,
                           plant=Po, progress_bar=False)
    syn = rcrid.synthesize(ident, dk_max_iter=study.synthesis.dk_max_iter,
                           d_order=study.synthesis.d_order, figures_dir=d / "fig")
    k = study.deploy.actuator_gain_N_per_V
    disc = rcrid.discretize(syn.controller * (1.0 / k), study.deploy.fs_hz, plant=Po * k)
    src = rcrid.generate_c(disc, "api_ctrl", d / "c")
    setup = rcrid.build_fmus(study, d / "fmu", controller=disc, versions=(2,))
    cos = rcrid.cosimulate(study, setup, workdir=d / "cosim")
    return dict(study=study, results=results, Po=Po, f=f, ident=ident, syn=syn, disc=disc,
                src=src, setup=setup, cos=cos, d=d)


def test_identify_matches_the_pipeline(chain):
    ident, res = chain["ident"], chain["results"]
    assert ident.selected_order == res["selected_order"]
    assert ident.orders == [o["nx"] for o in res["orders"]]
    assert np.allclose(ident.gamma, [o["gamma"] for o in res["orders"]], rtol=1e-9)
    assert np.allclose(ident.W, [o["cost_W"] for o in res["orders"]], rtol=1e-9)
    assert ident.phi == pytest.approx(res["phi"], rel=1e-9)
    assert ident.model_set.nx == ident.selected_order
    # gamma is a certified bound: the model set contains the data's coprime factors
    assert np.all(ident.gamma[np.isfinite(ident.gamma)] > 0)


def test_synthesized_controller_stabilizes_the_true_plant_and_J_matches(chain):
    from rcrid.closedloop import criterion_J

    syn, Po, res, ident = chain["syn"], chain["Po"], chain["results"], chain["ident"]
    C = syn.controller
    assert isinstance(C, control.StateSpace)
    assert (C.ninputs, C.noutputs) == (Po.noutputs, Po.ninputs)
    assert C.nstates == syn.order_reduced == res["robust"]["order_reduced"]
    # independent check of internal stability: python-control's feedback interconnection
    poles = control.feedback(Po, C).poles()
    assert np.max(poles.real) < 0
    J = criterion_J(Po, C, ident.weights, chain["f"]).exact
    assert J == pytest.approx(res["robust"]["J_true"], rel=1e-6)
    # the worst case over the set bounds the true plant's J (Po is in the model set)
    assert J <= syn.J_worst_case * (1 + 1e-6)
    assert syn.J_worst_case == pytest.approx(res["robust"]["J_worst_case"], rel=1e-3)
    assert syn.figures["controller"].read_bytes()[:4] == b"\x89PNG"


def test_discretized_controller_and_c_match_the_pipeline(chain):
    disc, res = chain["disc"], chain["results"]
    assert disc.sys.dt == pytest.approx(1 / chain["study"].deploy.fs_hz)
    assert disc.report["closed_loop_stable"] is True
    assert disc.report["freqresp_max_rel_err"] == pytest.approx(
        res["discrete"]["max_rel_response_error"], rel=1e-6)
    h, c = chain["src"]
    assert "api_ctrl_step" in h.read_text()
    out = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", str(c),
                          "-o", str(chain["d"] / "api_ctrl.o")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_cosimulation_matches_the_pipeline(chain):
    cos, res = chain["cos"], chain["results"]
    summ = cos.summary()
    assert summ["n_steps"] == res["cosim"]["n_steps"]
    for name, v in res["cosim"]["rms_error"].items():
        assert summ["rms_error"][name] == pytest.approx(v, rel=1e-9)
    assert np.max(np.abs(cos.e)) < 10 * max(res["cosim"]["peak_error"].values()) + 1e-12
    assert (chain["d"] / "cosim" / "cosim.npz").is_file()


def test_rehearse_runs_the_hil_loop_on_the_virtual_bus(chain):
    hil = rcrid.rehearse(chain["study"], chain["setup"], chain["d"] / "hil")
    s = hil.summary()
    ref = chain["results"]["hil"]
    assert (s["mode"], s["transport"]) == ("lockstep", "virtual")
    assert s["ticks"] == ref["ticks"] > 0
    # every command arrived and was applied (one sample of delay), as in the pipeline's
    assert s["applied"] == ref["applied"] == s["ticks"] - 1
    for k in ("missed", "late", "crc_errors", "wd_trips"):
        assert s[k] == ref[k] == 0, k


# --------------------------------------------------------------------------------------------
# the examples in README.md and docs/api.md
# --------------------------------------------------------------------------------------------
ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _pycon_blocks(text: str) -> str:
    """The ```pycon fenced blocks of a Markdown file, as one doctest text."""
    import re

    return "\n\n".join(re.findall(r"^```pycon\n(.*?)^```", text, flags=re.S | re.M))


@pytest.mark.parametrize("doc", ["README.md", "docs/api.md"])
def test_markdown_examples_run(doc):
    text = _pycon_blocks((ROOT / doc).read_text())
    assert text.count(">>>") >= 8
    test = doctest.DocTestParser().get_doctest(text, {}, doc, doc, 0)
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    res = runner.summarize(verbose=False)
    assert res.failed == 0 and res.attempted == len(test.examples)


def test_bad_arguments_get_clear_errors(chain):
    from rcrid.errors import InputError

    with pytest.raises(InputError, match="FRF.from_frd"):
        rcrid.identify(chain["ident"].frf.to_frd(), fbw_hz=3.5)
    with pytest.raises(InputError, match="result of rcrid.identify"):
        rcrid.synthesize(chain["ident"].model_set)
    with pytest.raises(InputError, match="no model set at order 6"):
        rcrid.synthesize(chain["ident"], order=6)
    with pytest.raises(InputError, match="discrete"):
        rcrid.generate_c(chain["syn"].controller, "c1", chain["d"] / "bad")
    assert not (chain["d"] / "bad").exists()


def test_discretize_options_follow_the_deploy_table(chain):
    C, Po = chain["syn"].controller / 10.0, chain["Po"] * 10.0
    pw = rcrid.discretize(C, 10_000.0, plant=Po)
    nopw = rcrid.discretize(C, 10_000.0, plant=Po, prewarp=False)
    zoh = rcrid.discretize(C, 10_000.0, "zoh", plant=Po)
    assert pw.report["prewarp_hz"] > 0 and pw.report["freqresp_rel_err_at_prewarp"] < 1e-9
    assert nopw.report["prewarp_hz"] is None and zoh.report["method"] == "zoh"
    # all three are the same controller to within their discretization error at low frequency
    f = np.array([0.1, 1.0])
    ref = rcrid.FRF.from_system(C, f).H
    for d in (pw, nopw, zoh):
        assert np.allclose(d.delta.freqresp(f), ref, rtol=1e-2)
