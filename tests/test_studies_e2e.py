"""Every shipped study through every pipeline stage, at reduced size, against its key figures.

Each study of ``rcrid study --list`` is shrunk (fewer FRF lines and model orders, fewer DK
iterations, shorter scenarios, a shorter experiment) by overriding keys of the shipped
file, then run through all 9 stages. Its key figures (``benchmarks.studies.key_figures``:
selected order, J values, bandwidth, co-simulation and HIL figures) are compared with the
values of the reduced run recorded below, under tolerances that a real regression breaks
(a 10x controller gain changes J(Po, C_RP) by far more than 3 %, and the test shows it).
The full-size runs are marked ``slow`` (``pytest -m slow``) and compared with the
expectations documented in docs/results.md, as ``make studies`` does.
``PYTHONPATH=. python tests/test_studies_e2e.py [NAME ...]`` prints the reduced figures.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks import studies as bs
from rcrid import pipeline
from rcrid.study import load_study, shipped_studies, study_from_dict
from tests._studydata import drop_none

#: the reticle study's block option: z/Rx/Ry designed, x/y/Rz closed by C_exp
RETICLE_BLOCK = {"design.block": ["z", "Rx", "Ry"], "design.pcc_indices": [],
                 "design.nx0": 6, "design.nx1": 8, "design.rigid_body_modes": 3,
                 "cosim.move_channel": 0}

#: per study: dotted keys (list items by index) replaced in the shipped file
REDUCED = {
    "three_mass_0p45hz": {"frf.n_points": 300, "design.orders": [2, 4],
                          "synthesis.dk_max_iter": 3, "cosim.duration_s": 2.0,
                          "cosim.move_time_s": 1.0, "hil.duration_s": 0.3},
    "three_mass_3p5hz": {"frf.n_points": 300, "design.orders": [2, 4, 6],
                         "synthesis.dk_max_iter": 3, "cosim.duration_s": 1.2,
                         "cosim.move_time_s": 0.3, "cosim.disturbances.0.time_s": 0.8,
                         # the hammer blow, which saturates the actuator, at 0.9 s
                         "cosim.disturbances.1.time_s": 0.9, "cosim.disturbances.2.time_s": 0.91,
                         "hil.duration_s": 0.1},
    "three_mass_345hz": {"frf.n_points": 300, "design.orders": [2, 4],
                         "synthesis.dk_max_iter": 3, "cosim.duration_s": 0.03,
                         "hil.duration_s": 0.02},
    "two_mass": {"frf.n_points": 300, "synthesis.dk_max_iter": 3, "cosim.duration_s": 0.3,
                 "hil.duration_s": 0.05},
    # the study's block option, z/Rx/Ry: the six-DOF design costs several times more (its
    # reduced run is the slow test below, its identification the cheap test after it).
    # 2 s periods: lines on a 0.5 Hz grid; 59 points keep 17 Hz among the 50 lines, so C_exp
    # crosses over on a line as in the full study (the case that made the bandwidth fail)
    "reticle_stage": {**RETICLE_BLOCK, "frf.n_points": 59, "frf.experiment.period_s": 2.0,
                      "frf.experiment.periods": 2, "design.orders": [6, 8],
                      "synthesis.dk_max_iter": 2, "cosim.duration_s": 0.08,
                      "cosim.move_time_s": 0.03, "hil.duration_s": 0.03},
}

#: tolerance of each key figure (see benchmarks.studies.within)
TOL = {
    "stages_ok": "exact", "selected_order": "exact", "gamma_selected": "rel 0.05",
    "J_exp_true": "rel 0.005", "J_exp_wc": "rel 0.01", "J_rp_true": "rel 0.03",
    "J_rp_wc": "rel 0.03", "bw_rp_hz": "rel 0.05", "order_rp": "abs 2",
    "discrete_stable": "exact", "cosim_peak_error_m": "rel 0.1",
    "cosim_peak_command_V": "rel 0.1", "cosim_saturation": "abs 2",
    "cosim_ref_deviation": "max", "hil_ticks": "exact", "hil_faults": "exact",
    "hil_peak_command_V": "rel 0.1",
}

_DEPLOYED = {"discrete_stable": 1, "cosim_ref_deviation": 1e-9, "hil_faults": 0}
#: per study, tolerances that replace those of TOL (the reason at the expected value)
STUDY_TOL = {"two_mass": {"gamma_selected": "max"}}

#: key figures of the reduced runs (measured; the tolerances are in TOL)
EXPECTED = {
    "three_mass_0p45hz": {
        "stages_ok": 9, "selected_order": 2, "gamma_selected": 0.04241, "J_exp_true": 6.662,
        "J_exp_wc": 6.703, "J_rp_true": 3.430, "J_rp_wc": 3.441, "bw_rp_hz": 0.4423,
        "order_rp": 6, "cosim_peak_error_m": 5.739e-4, "cosim_peak_command_V": 1.164e-3,
        # hil_peak_command_V: the true command peak since the actuator frames are sized
        # for it (int32); with int16 frames it was one 3.052e-4 V step
        "cosim_saturation": 0, "hil_ticks": 3000, "hil_peak_command_V": 2.953e-4,
        **_DEPLOYED},
    "three_mass_3p5hz": {
        "stages_ok": 9, "selected_order": 4, "gamma_selected": 0.2645, "J_exp_true": 8.510,
        "J_exp_wc": 8.758, "J_rp_true": 3.571, "J_rp_wc": 3.609, "bw_rp_hz": 3.392,
        # the hammer blow at 0.9 s sets the peak error and clamps the actuator
        "order_rp": 8, "cosim_peak_error_m": 0.09724, "cosim_peak_command_V": 10.0,
        "cosim_saturation": 85, "hil_ticks": 1000, "hil_peak_command_V": 0.01709,
        **_DEPLOYED},
    "three_mass_345hz": {
        "stages_ok": 9, "selected_order": 2, "gamma_selected": 0.1288, "J_exp_true": 6.663,
        "J_exp_wc": 6.791, "J_rp_true": 3.546, "J_rp_wc": 3.546, "bw_rp_hz": 335.4,
        "order_rp": 6, "cosim_peak_error_m": 4.045e-5, "cosim_peak_command_V": 10.0,
        "cosim_saturation": 15, "hil_ticks": 200, "hil_peak_command_V": 10.0,
        **_DEPLOYED},
    "two_mass": {
        # gamma(6) is the end of a minimax fit (Lawson) that stops before it converges, and
        # where it stops moves with the last bits of C_exp's realization: 0.177 .. 0.257 for
        # similarity transforms of condition 3 (0.12 .. 0.21 with 100 Lawson iterations).
        # The model set is valid for any gamma; the figure is held to a ceiling (STUDY_TOL)
        "stages_ok": 9, "selected_order": 6, "gamma_selected": 0.3, "J_exp_true": 8.223,
        "J_exp_wc": 8.478, "J_rp_true": 3.426, "J_rp_wc": 3.480, "bw_rp_hz": 1.157,
        "order_rp": 14, "cosim_peak_error_m": 3.689e-5, "cosim_peak_command_V": 0.01557,
        "cosim_saturation": 0, "hil_ticks": 500, "hil_peak_command_V": 9.461e-3,
        **_DEPLOYED},
    "reticle_stage": {
        "stages_ok": 9, "selected_order": 6, "gamma_selected": 0.2818, "J_exp_true": 6.656,
        "J_exp_wc": 6.934, "J_rp_true": 3.656, "J_rp_wc": 3.736, "bw_rp_hz": 19.09,
        "order_rp": 18, "cosim_peak_error_m": 4.739e-5, "cosim_peak_command_V": 0.07656,
        "cosim_saturation": 0, "hil_ticks": 300, "hil_peak_command_V": 0.06867,
        **_DEPLOYED},
}

NAMES = list(shipped_studies())


def _on_one_worker(name: str):
    """pytest-xdist group of the tests of one study's reduced run (the ``runs`` fixture
    makes it once per worker: all of its tests go to the same one)."""
    return pytest.mark.xdist_group(f"study_{name}")


#: the parameter ``name`` of the per-study tests, each in its study's group
STUDY_PARAMS = [pytest.param(n, marks=_on_one_worker(n)) for n in NAMES]


def reduced_study(name: str, overrides: dict):
    """The shipped study ``name`` with the dotted keys of ``overrides`` replaced (list items
    by index, e.g. ``cosim.disturbances.0.time_s``), re-validated like a study file."""
    base = load_study(name)
    data = base.to_dict()
    for dotted, value in overrides.items():
        *path, last = dotted.split(".")
        node = data
        for key in path:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if isinstance(node, dict) and last not in node:
            raise KeyError(f"{dotted}: no such key in study {name!r}")
        node[last] = value
    return study_from_dict(drop_none(data), source=base.source)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Reduced runs, made on first use: ``runs(name) -> (run folder, results.json)``."""
    done: dict[str, tuple] = {}

    def get(name):
        if name not in done:
            out = tmp_path_factory.mktemp("studies") / name
            res = pipeline.run_pipeline(reduced_study(name, REDUCED[name]), out, echo=None)
            done[name] = (out, res)
        return done[name]

    return get


def test_every_shipped_study_has_a_reduced_size_and_expected_figures():
    assert set(NAMES) == set(REDUCED) == set(EXPECTED), (
        "a shipped study needs an entry in REDUCED and EXPECTED of this module")
    assert set(TOL) == set(bs.FIGURES)
    for name in NAMES:
        reduced_study(name, REDUCED[name])  # every override names an existing key


@pytest.mark.parametrize("name", STUDY_PARAMS)
def test_reduced_study_key_figures(name, runs):
    out, res = runs(name)
    assert res["status"] == "ok", res.get("error")
    figs = bs.key_figures(res, out)
    exp = EXPECTED[name]
    unexpected = {k: v for k, v in figs.items() if v is not None and k not in exp}
    assert not unexpected, f"{name}: figures without an expected value: {unexpected}"
    tol = {**TOL, **STUDY_TOL.get(name, {})}
    bad = {k: (figs.get(k), e, tol[k]) for k, e in exp.items()
           if not bs.within(figs.get(k), e, tol[k])}
    assert not bad, f"{name}: (value, expected, tolerance) {bad}; all figures: {figs}"
    # results.json on disk is the one returned
    assert json.loads((out / "results.json").read_text())["selected_order"] == \
        res["selected_order"]


@pytest.mark.parametrize("name", STUDY_PARAMS)
def test_reduced_study_runs_every_stage(name, runs):
    out, res = runs(name)
    status = {s.name: res["stages"].get(s.name, {}).get("status") for s in pipeline.STAGES}
    assert all(v == "ok" for v in status.values()), status
    for key in ("controller", "frf", "report", "controller_fmu_fmi2", "controller_fmu_fmi3",
                "plant_fmu_fmi2", "plant_fmu_fmi3", "cosim_npz", "hil_npz"):
        assert (out / res["artifacts"][key]).is_file(), key
    if name == "reticle_stage":  # the reduced experiment keeps C_exp's crossover on a line
        from rcrid.frf import load_frf

        assert np.any(np.isclose(load_frf(out / res["artifacts"]["frf"]).f_hz, 17.0))
        # the four-block estimate is a file next to the experiment, not data in results.json
        T = res["frf"]["experiment"]["T"]
        Tf = load_frf(out / "artifacts" / T["file"])
        assert list(Tf.H.shape) == T["shape"] == [Tf.f_hz.size, 6, 6]
        assert (out / "results.json").stat().st_size < 200_000


@pytest.mark.parametrize("name", STUDY_PARAMS)
def test_key_figure_tolerance_catches_a_10x_controller_gain(name, runs):
    """The J(Po, C_RP) check fails for the robust controller scaled by 10 or by 0.1."""
    from rcrid.closedloop import criterion_J
    from rcrid.ctrlio import load_controller
    from rcrid.frf import load_frf
    from rcrid.weights import loop_shaping_weights

    out, res = runs(name)
    study = reduced_study(name, REDUCED[name])
    Po = pipeline.plant_models(study).Po
    frf = load_frf(out / res["artifacts"]["frf"])
    W = loop_shaping_weights(study.design.fbw_hz, frf)
    C_V, doc = load_controller(out / res["artifacts"]["controller"])
    C = C_V * float(doc["meta"]["gain_N_per_V_removed"])  # back to the model's input units
    J = float(criterion_J(Po, C, W, np.logspace(-2, 3, 50)).exact)
    assert J == pytest.approx(res["robust"]["J_true"], rel=1e-9)  # the recorded figure
    for k in (10.0, 0.1):
        Jk = float(criterion_J(Po, C * k, W, np.logspace(-2, 3, 50)).exact)
        assert not bs.within(Jk, EXPECTED[name]["J_rp_true"], TOL["J_rp_true"]), (k, Jk)


@_on_one_worker("three_mass_0p45hz")
def test_the_0p45hz_rehearsal_carries_its_commands_at_their_resolution(runs):
    """The 0.45 Hz loop commands well below 1 mV, less than one LSB of int16 frames at
    +-10 V (0.305 mV): there the rehearsal saw 0 or one step and ran almost open loop. The
    actuator frames are sized for the command peak (LSB <= peak / 1000), so the rehearsal
    reproduces the co-simulation: commands to 0.1 % of their peak (two LSB at the coarsest
    allowed resolution), positions to 0.01 % (measured: 3e-5 and 1e-7 at full size)."""
    out, res = runs("three_mass_0p45hz")
    lay = res["hil"]["frame_layout"]
    assert lay["actuator_bits"] > 16 and lay["command_steps"] >= 1000
    assert lay["actuator_lsb_v"] <= lay["command_peak_v"] / 1000
    assert lay["actuator_range_v"] == 10.0  # the DAC range is kept
    assert "int" in res["hil"]["actuator_frames"]
    hil = np.load(out / res["artifacts"]["hil_npz"])
    cos = np.load(out / res["artifacts"]["cosim_npz"])
    n = hil["v"].shape[0]
    # target DAC output at tick k = command computed at tick k-1 (one sample I/O delay)
    v_hil, v_cos = hil["v"][1:], cos["v_dac"][:n - 1]
    peak = np.abs(v_cos).max()
    assert peak == pytest.approx(lay["command_peak_v"], rel=1e-3)
    assert peak < 3.05e-4  # below one int16 LSB: the case this test is about
    assert np.abs(v_hil - v_cos).max() <= 1e-3 * peak
    y_hil, y_cos = hil["y"], cos["y"][:n]
    assert np.abs(y_hil - y_cos).max() <= 1e-4 * np.abs(y_cos).max()


@_on_one_worker("three_mass_345hz")
def test_the_345hz_move_saturates_the_actuator_briefly(runs):
    """The benchmark's anti-windup test: at least one case saturates the actuator briefly.
    The deployed robust controller of the 345 Hz study clamps on a few samples of the 1 mm
    move, in the co-simulation and in the HIL rehearsal, and still tracks."""
    out, res = runs("three_mass_345hz")
    assert 1 <= res["cosim"]["saturation_total"] <= 20
    assert 1 <= sum(res["hil"]["dac_saturation"]) <= 20
    assert res["cosim"]["peak_command"]["u1"] == pytest.approx(10.0)
    assert max(res["cosim"]["peak_error"].values()) < 0.1 * 1e-3  # < 10 % of the move


@_on_one_worker("three_mass_3p5hz")
def test_the_demo_blow_saturates_and_results_and_report_show_it(runs):
    """The demo's hammer blow clamps the actuator; results.json gives the samples at the
    limit per actuator and the recovery (the reduced run ends before the error is back in
    the +-1 um band), and the report shows them."""
    out, res = runs("three_mass_3p5hz")
    sat = res["cosim"]["saturation"]
    assert sat["count"]["u1"] == sat["total"] == res["cosim"]["saturation_total"] > 0
    assert 0.9 <= sat["first_s"] <= sat["last_s"] < 1.0  # during/after the blow at 0.9 s
    assert sat["band_m"] == 1e-6 and sat["recovered"] is False
    assert sat["recovery_time_s"] is None  # infinite: written as null
    html = (out / res["artifacts"]["report"]).read_text()
    assert "samples at the actuator limit: u1" in html
    assert "not recovered to +-1e-06 m" in html


def test_documented_expectations_cover_every_shipped_study():
    """docs/results.md lists the full-size expectations that ``make studies`` checks."""
    doc = bs.parse_expectations()
    assert set(doc) == set(NAMES)
    for name, figs in doc.items():
        assert {"stages_ok", "selected_order", "J_exp_true", "J_rp_true", "J_rp_wc"} <= set(
            figs), name
        for e in figs.values():
            assert bs.within(e["expected"], e["expected"], e["tol"])  # the tolerance text parses


def test_checker_verdicts():
    assert bs.within(3, 3, "exact") and not bs.within(3, 4, "exact")
    assert bs.within(1.04, 1.0, "rel 0.05") and not bs.within(1.06, 1.0, "rel 0.05")
    assert bs.within(0.5, 0.0, "abs 0.5") and not bs.within(0.6, 0.0, "abs 0.5")
    assert bs.within(1e-12, 1e-9, "max") and not bs.within(2e-9, 1e-9, "max")
    assert not bs.within(None, 1.0, "rel 0.1") and not bs.within(float("inf"), 1.0, "max")
    assert bs.within(None, None, "exact")
    with pytest.raises(ValueError):
        bs.within(1.0, 1.0, "approx")
    exp = {"a": {"expected": 1.0, "tol": "rel 0.1", "xfail": False, "note": ""},
           "b": {"expected": 9, "tol": "exact", "xfail": True, "note": "xfail: pending"}}
    rows = {r["figure"]: r["verdict"] for r in bs.check("s", {"a": 1.5, "b": 5}, exp)}
    assert rows == {"a": "FAIL", "b": "xfail"}
    rows = {r["figure"]: r["verdict"] for r in bs.check("s", {"a": 1.0, "b": 9}, exp)}
    assert rows == {"a": "ok", "b": "XPASS"}


@_on_one_worker("three_mass_345hz")
def test_studies_script_checks_run_folders(runs, capsys, tmp_path):
    """``python -m benchmarks.studies --check`` on a reduced run: the table shows every
    documented figure, and the exit status is 1 since a reduced run differs from the
    full-size expectations (fewer HIL ticks, for one); an unknown study exits 2."""
    out, _ = runs("three_mass_345hz")
    js = tmp_path / "rows.json"
    rc = bs.main(["--check", "--out", str(out.parent), "--only", "three_mass_345hz",
                  "--json", str(js)])
    text = capsys.readouterr().out
    assert rc == 1
    rows = {r["figure"]: r for r in json.loads(js.read_text())["rows"]}
    assert set(rows) == set(bs.parse_expectations()["three_mass_345hz"])
    assert rows["hil_ticks"]["verdict"] == "FAIL" and rows["hil_ticks"]["value"] == 200
    assert rows["selected_order"]["verdict"] == "ok"
    assert "three_mass_345hz.hil_ticks" in text
    assert bs.main(["--check", "--only", "no_such_study"]) == 2


#: the shipped (six-DOF) reticle study at reduced size: the first two order sets
RETICLE_SIX = {"frf.n_points": 59, "frf.experiment.period_s": 2.0,
               "frf.experiment.periods": 2, "design.orders": [12, 14],
               "design.pcc_indices": [[2, 2, 2, 2, 2, 2], [2, 2, 4, 2, 2, 2]],
               "synthesis.dk_max_iter": 2, "cosim.duration_s": 0.08,
               "cosim.move_time_s": 0.03, "hil.duration_s": 0.03}

#: key figures of that run (measured; tolerances in TOL; 72 s CPU against some 20 s for
#: the reduced z/Rx/Ry run)
EXPECTED_SIX = {
    "stages_ok": 9, "selected_order": 12, "gamma_selected": 0.2818, "J_exp_true": 6.659,
    "J_exp_wc": 6.938, "J_rp_true": 3.652, "J_rp_wc": 3.732, "bw_rp_hz": 19.10,
    "order_rp": 36, "cosim_peak_error_m": 4.733e-5, "cosim_peak_command_V": 0.07648,
    "cosim_saturation": 0, "hil_ticks": 300, "hil_peak_command_V": 0.06858, **_DEPLOYED}


@pytest.mark.slow
def test_reduced_six_dof_reticle_study_key_figures(tmp_path):
    """The default reticle design (all six DOFs, a 6x6 model set and controller, deployed to
    the 14 actuators) through every stage at reduced size."""
    out = tmp_path / "reticle_six"
    res = pipeline.run_pipeline(reduced_study("reticle_stage", RETICLE_SIX), out, echo=None)
    assert res["status"] == "ok", res.get("error")
    figs = bs.key_figures(res, out)
    bad = {k: (figs.get(k), e, TOL[k]) for k, e in EXPECTED_SIX.items()
           if not bs.within(figs.get(k), e, TOL[k])}
    assert not bad, f"(value, expected, tolerance) {bad}; all figures: {figs}"
    assert res["robust"]["J_worst_case"] < res["experimental"]["J_worst_case"]


def test_shipped_reticle_study_identifies_all_six_dofs():
    """The shipped reticle study designs the 6x6 decoupled plant with nested Kronecker index
    sets (nx = 12..18, one plate mode more per step). Its lowest and highest order on 150
    lines of the exact model FRF: both model sets valid, gamma three decades lower with the
    three plate modes of z/Rx/Ry, and the order rule selects the rigid-body order 12 (the
    six states more must lower gamma by alpha (J(Po, C_exp) + 2 gamma(12)) = 0.36, more
    than gamma(12))."""
    from rcrid.frf import FRF
    from rcrid.plants import DOF_NAMES

    shipped = load_study("reticle_stage")
    d = shipped.design
    assert tuple(d.block) == DOF_NAMES and list(d.orders) == [12, 14, 16, 18]
    mus = [tuple(m) for m in d.pcc_indices]
    assert [sum(m) for m in mus] == list(d.orders)
    assert all(np.all(np.array(b) >= np.array(a)) for a, b in zip(mus, mus[1:], strict=False))
    study = reduced_study("reticle_stage", {
        "frf.source": "model", "design.orders": [12, 18], "design.nx1": 18,
        "design.pcc_indices": [list(mus[0]), list(mus[-1])]})
    Po = pipeline.plant_models(study).Po
    assert (Po.ninputs, Po.noutputs) == (6, 6)
    frf = FRF.from_system(Po, np.geomspace(study.frf.f_min_hz, study.frf.f_max_hz, 150))
    tab = pipeline.identification_table(study, frf=frf)  # gamma on the lines
    assert tab.failed == {}
    g12, g18 = (r["gamma"] for r in tab.orders)
    assert 0.1 < g12 < 0.5 and g18 < 1e-2 * g12, (g12, g18)
    assert tab.selected_order == 12
    # W(18) - W(12) = alpha (J(Po, C_exp) + 2 gamma(12)) - (gamma(12) - gamma(18)) > 0
    assert 6 * tab.phi > g12 - g18
    assert tab.orders[1]["cost_W"] > tab.orders[0]["cost_W"]


#: the reduced study whose whole results.json is recorded (tests/data, see ``--record``)
RECORDED = "three_mass_3p5hz"
RECORDED_FILE = Path(__file__).parent / "data" / f"results_reduced_{RECORDED}.json"
#: results.json keys that vary from run to run (timings, and the stage keys that hash
#: rcrid's own source) or with the installed packages
VOLATILE = frozenset({"seconds", "dk_seconds", "wall_time_s", "wall_s", "cpu_time_s", "cpu_s",
                      "realtime_factor", "realtime_factor_cpu", "ticks_per_s",
                      "ticks_per_cpu_s", "key", "versions"})


def stable_results(res):
    """results.json without :data:`VOLATILE` keys (at any depth), as JSON reads it back."""
    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items() if k not in VOLATILE}
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    return strip(json.loads(json.dumps(res, allow_nan=True)))


#: (pattern on the path with list indices removed, rel, abs, what the figure is): the first
#: pattern that matches gives a recorded float its tolerance, from how it is computed
FLOAT_TOLERANCES = [
    # the place of a maximum: near a smooth peak g(f) = g* (1 - k (df/f)^2), a value known
    # to d fixes f only to sqrt(d / k); a peak on a flat band edge moves further (seen: a
    # peak at 1e-5 Hz, the grid start, found at 1.0000115e-5 Hz on another BLAS)
    (r"/(f_peak[^/]*|f_gamma_hz|freqresp_f_at_max_hz)$", 1e-4, 0.0, "argmax"),
    # residuals of the D-scale fits, an iterative least squares: a diagnostic of the fit
    (r"^/dk_history\[\]/fit_[^/]*$", 1e-4, 0.0, "fit residual"),
    # bound - lower of a certificate that stops at rel_gap <= 1e-6: any value in that range
    (r"/gap$", 0.0, 2e-5, "certificate gap"),
    (r"/rel_gap$", 0.0, 1e-6, "certificate gap"),
    # a discretization error at one frequency is rounding-level: only its smallness counts
    (r"/freqresp_rel_err_at_prewarp$", 0.0, 1e-12, "rounding-level error"),
    # norms and bounds: certified to 1e-6 relative; gamma of an exact order is rounding-level
    (r"/(J_[^/]*|gamma[^/]*|bound[^/]*|peak|lower|mu|mu_lower|cost_W|phi|jwc_[^/]*|"
     r"tight_[^/]*|margin|measured|fastest_pole)$", 1e-6, 1e-9, "norm or bound"),
    # crossings and band edges: roots located to 1e-10 relative
    (r"/(bandwidth_hz|f_lo_hz|f_hi_hz)$", 1e-8, 0.0, "crossing"),
    # time responses of the deployed loop: simulations of a controller known to 1e-6
    (r"^/cosim/(peak_error|rms_error|peak_command)/", 1e-6, 1e-15, "simulation"),
]
#: every other float: rounding only
DEFAULT_TOLERANCE = (1e-9, 1e-12)
#: key -> (sibling, level): the place of the maximum of a function whose maximum (the
#: sibling) is below the level is the place of rounding noise, so only its type is compared
#: (gamma of an order that fits the data exactly is about 1e-13)
NOISE_PLACES = {"f_gamma_hz": ("gamma", 1e-9)}


def float_tolerance(path: str) -> tuple[float, float]:
    """``(rel, abs)`` of the recorded figure at ``path`` (:data:`FLOAT_TOLERANCES`)."""
    import re

    key = re.sub(r"\[\d+\]", "[]", path)
    for pattern, rel, abs_, _ in FLOAT_TOLERANCES:
        if re.search(pattern, key):
            return rel, abs_
    return DEFAULT_TOLERANCE


def _differences(got, want, path="", out=None):
    """Where two results.json documents differ: keys and their order, types, list lengths,
    strings, booleans and integers exactly, floats within the tolerance of what they are
    (:func:`float_tolerance`)."""
    out = [] if out is None else out
    if isinstance(want, dict) and isinstance(got, dict):
        if list(got) != list(want):
            out.append(f"{path or '/'}: keys {list(got)} != {list(want)}")
        for k in want:
            if k not in got:
                continue
            sib = NOISE_PLACES.get(k)
            if (sib and isinstance(want.get(sib[0]), float) and abs(want[sib[0]]) < sib[1]
                    and isinstance(got[k], float) and isinstance(want[k], float)):
                continue
            _differences(got[k], want[k], f"{path}/{k}", out)
    elif isinstance(want, list) and isinstance(got, list):
        if len(got) != len(want):
            out.append(f"{path}: {len(got)} items != {len(want)}")
        for i, (g, w) in enumerate(zip(got, want, strict=False)):
            _differences(g, w, f"{path}[{i}]", out)
    elif type(got) is not type(want):
        out.append(f"{path}: {type(got).__name__} {got!r} != {type(want).__name__} {want!r}")
    elif isinstance(want, float):
        rel, abs_ = float_tolerance(path)
        if not (got == pytest.approx(want, rel=rel, abs=abs_, nan_ok=True)):
            out.append(f"{path}: {got!r} != {want!r}")
    elif got != want:
        out.append(f"{path}: {got!r} != {want!r}")
    return out


def test_results_json_is_the_recorded_one(runs):
    """The whole results.json of the reduced run of RECORDED (timings aside) is the one
    recorded in tests/data: a change of any key, of its place or of any value shows here.
    An intended change of results.json is recorded anew with
    ``PYTHONPATH=. python tests/test_studies_e2e.py --record``."""
    out, res = runs(RECORDED)
    want = json.loads(RECORDED_FILE.read_text())
    got = stable_results(json.loads((out / "results.json").read_text()))
    bad = _differences(got, want)
    assert not bad, "\n".join(bad[:20])


def test_recorded_results_comparison_sees_a_changed_value_and_a_moved_key():
    want = json.loads(RECORDED_FILE.read_text())
    assert not _differences(want, want)
    changed = json.loads(RECORDED_FILE.read_text())
    changed["robust"]["J_true"] *= 1 + 1e-5
    assert _differences(changed, want) == [
        f"/robust/J_true: {changed['robust']['J_true']!r} != {want['robust']['J_true']!r}"]
    # within the tolerance of what a figure is: a norm to 1e-6, a peak frequency to 1e-4
    near = json.loads(RECORDED_FILE.read_text())
    near["robust"]["J_true"] *= 1 + 5e-7
    near["robust"]["f_peak_hz"] *= 1 + 5e-5
    near["orders"][0]["certificate"]["f_peak_hz"] *= 1 + 2e-5
    assert not _differences(near, want)
    near["robust"]["f_peak_hz"] *= 1 + 1e-3
    assert [d.split(":")[0] for d in _differences(near, want)] == ["/robust/f_peak_hz"]
    # a count, a sample time or an unlisted float is compared to rounding
    assert float_tolerance("/cosim/saturation/first_s") == DEFAULT_TOLERANCE
    assert float_tolerance("/orders[3]/certificate/f_peak_hz")[0] == 1e-4
    # the place of the maximum of a rounding-level gamma is noise; of a real one, not
    noisy = json.loads(RECORDED_FILE.read_text())
    exact = [i for i, o in enumerate(noisy["orders"]) if o["gamma"] < 1e-9]
    real = [i for i, o in enumerate(noisy["orders"]) if o["gamma"] > 1e-3]
    assert exact and real
    noisy["orders"][exact[0]]["f_gamma_hz"] *= 1.1
    assert not _differences(noisy, want)
    noisy["orders"][real[0]]["f_gamma_hz"] *= 1.1
    assert _differences(noisy, want) == [
        f"/orders[{real[0]}]/f_gamma_hz: {noisy['orders'][real[0]]['f_gamma_hz']!r} != "
        f"{want['orders'][real[0]]['f_gamma_hz']!r}"]
    moved = dict(want)
    moved["phi"] = moved.pop("phi")
    assert len(_differences(moved, want)) == 1
    renamed = {("J_nom" if k == "J_nominal" else k): v for k, v in want["robust"].items()}
    assert _differences({**want, "robust": renamed}, want)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_full_study_matches_documented_expectations(name, tmp_path):
    """The full-size shipped study (as ``make studies`` runs it) against docs/results.md."""
    res, _ = bs.run_study(name, tmp_path / name)
    rows = bs.check(name, bs.key_figures(res, tmp_path / name), bs.parse_expectations()[name])
    bad = [r for r in rows if r["verdict"] in ("FAIL", "XPASS")]
    assert not bad, bad


if __name__ == "__main__":  # print the key figures of the reduced runs (to review EXPECTED)
    import sys
    import tempfile

    if sys.argv[1:] == ["--record"]:  # record results.json of the reduced RECORDED run
        with tempfile.TemporaryDirectory() as tmp:
            pipeline.run_pipeline(reduced_study(RECORDED, REDUCED[RECORDED]),
                                  Path(tmp) / RECORDED, echo=None)
            res = json.loads((Path(tmp) / RECORDED / "results.json").read_text())
        RECORDED_FILE.write_text(json.dumps(stable_results(res), indent=1) + "\n")
        print(f"recorded {RECORDED_FILE}")
        sys.exit(0)
    with tempfile.TemporaryDirectory() as tmp:
        for name in sys.argv[1:] or NAMES:
            out = Path(tmp) / name
            res = pipeline.run_pipeline(reduced_study(name, REDUCED[name]), out, echo=None)
            figs = {k: (float(f"{v:.4g}") if isinstance(v, float) else v)
                    for k, v in bs.key_figures(res, out).items() if v is not None}
            print(f"{name!r}: {figs},")


def _results_key_owners() -> dict[str, list[str]]:
    """The table of docs/architecture.md: results.json key -> modules that compute it."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
    block = text.split("<!-- results-keys -->")[1].split("<!-- /results-keys -->")[0]
    owners = {}
    for line in block.splitlines():
        cells = line.split("|")
        if len(cells) < 4 or not cells[1].strip().startswith("`"):
            continue
        for key in re.findall(r"`([^`]+)`", cells[1]):
            owners[key] = re.findall(r"`(rcrid[\w.]*)`", cells[2])
    return owners


def test_the_results_key_table_names_real_modules():
    import importlib.util

    owners = _results_key_owners()
    assert len(owners) > 20
    for key, mods in owners.items():
        assert mods, f"{key}: no owner module in docs/architecture.md"
        for m in mods:
            assert importlib.util.find_spec(m) is not None, f"{key}: no module {m}"


@pytest.mark.parametrize("name", NAMES)
def test_every_results_key_has_an_owner_in_the_architecture(name, runs):
    """A reader finds the module behind any key of results.json in one step."""
    out, _ = runs(name)
    keys = set(json.loads((out / "results.json").read_text()))
    missing = sorted(keys - set(_results_key_owners()))
    assert not missing, (f"{name}: results.json keys missing from the table in "
                         f"docs/architecture.md: {missing}")
