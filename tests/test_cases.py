"""Plant cases: the registry, a case registered from this file alone through all 9 stages,
the two-mass plant deployed end to end, and no plant-kind branching outside rcrid.cases."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from rcrid import cases, pipeline
from rcrid.errors import InputError, StudyError
from rcrid.study import loads_study

REPO = Path(__file__).resolve().parents[1]

SMALL = """
[study]
name = "{name}"
[plant]
kind = "{kind}"
[frf]
n_points = 300
[design]
fbw_hz = {fbw}
orders = {orders}
nx0 = {nx0}
nx1 = {nx1}
rigid_body_modes = {rigid}
[synthesis]
dk_max_iter = 2
d_order = 2
[deploy]
actuator_gain_N_per_V = 10.0
[cosim]
duration_s = 0.3
move_time_s = 0.1
[hil]
duration_s = 0.05
"""


class FlexibleMountCase(cases.PlantCase):
    """A plant the package does not ship: a 2 kg carriage on a soft mount (rigid body) with
    a 2nd mass on a 45 Hz flexure; force (N) -> carriage position (m)."""

    summary = "test case: carriage with a flexible appendage"

    def design_plant(self):
        from rcrid.plants import mechanical_ss

        m1, m2, k, d = 2.0, 0.5, 0.5 * (2 * np.pi * 45.0) ** 2, 2.0
        M = np.diag([m1, m2])
        K = np.array([[k, -k], [-k, k]])
        D = np.array([[d, -d], [-d, d]])
        return mechanical_ss(M, D, K, [[1.0], [0.0]], [[1.0, 0.0]])

    def units(self):
        return ("N",), ("m",)

    def input_gain(self):
        return float(self.study.deploy.actuator_gain_N_per_V)

    def plant_model(self):
        from rcrid.codegen.plantfmu import PlantModel

        P = self.design_plant()
        return PlantModel(name="flexmount", A=P.A, B=P.B, C=P.C, D=P.D, input_names=["F"],
                          output_names=["x1"], k_nominal=1.0, k_act=self.input_gain())


@pytest.fixture
def flexmount():
    cases.register_case("flexmount", FlexibleMountCase)
    yield "flexmount"
    cases.unregister_case("flexmount")


def _stages_ok(res):
    return {k: v["status"] for k, v in res["stages"].items()}


def test_registry_knows_the_shipped_kinds_and_names_unknown_ones():
    assert {"three_mass", "two_mass", "reticle_stage"} <= set(cases.known_kinds())
    with pytest.raises(InputError, match="unknown plant kind; known: .*three_mass"):
        cases.get_case("no_such_kind")
    with pytest.raises(StudyError, match="plant.kind"):
        loads_study(SMALL.format(name="x", kind="no_such_kind", fbw=3.5, orders=[2, 4], nx0=2,
                                 nx1=4, rigid=1))
    with pytest.raises(InputError, match="PlantCase subclass"):
        cases.register_case("bad", object)


def test_a_case_registered_from_a_test_file_runs_every_stage(flexmount, tmp_path):
    study = loads_study(SMALL.format(name="flex", kind=flexmount, fbw=5.0, orders=[2, 4],
                                     nx0=2, nx1=4, rigid=1))
    res = pipeline.run_pipeline(study, tmp_path / "run", echo=None)
    assert set(_stages_ok(res).values()) == {"ok"}, _stages_ok(res)
    # the true order of the plant is 4 (rigid body + one mode): the set reaches it
    g = {o["nx"]: o["gamma"] for o in res["orders"]}
    assert g[4] < 1e-6 < g[2]
    assert res["robust"]["stable_with_Po"] is True
    assert res["discrete"]["closed_loop_stable"] is True
    # the plant FMU of the new case is what the controller was co-simulated against
    assert res["cosim"]["max_rel_deviation_from_reference"] < 1e-9
    assert "plant_fmu_fmi2" in res["artifacts"] and "flexmount" in res["artifacts"][
        "plant_fmu_fmi2"]
    assert res["hil"] is not None


def test_two_mass_deploys_through_every_stage(tmp_path):
    """The 2x2 plant: plant FMU from the exact-ZOH builder, controller in V (forces divided
    by the actuator constant), co-simulation equal to the reference, HIL on the bus."""
    study = loads_study(SMALL.format(name="tm2", kind="two_mass", fbw=10.0, orders=[4, 6],
                                     nx0=4, nx1=6, rigid=0))
    assert study.plant.setting == "general"
    res = pipeline.run_pipeline(study, tmp_path / "run", echo=None)
    assert set(_stages_ok(res).values()) == {"ok"}, _stages_ok(res)
    assert res["selected_order"] == 6
    assert res["robust"]["stable_with_Po"] is True
    assert res["discrete"]["closed_loop_stable"] is True
    cs = res["cosim"]
    assert cs["max_rel_deviation_from_reference"] < 1e-9
    # the deployed controller divides by the 10 N/V actuator: N -> V
    from rcrid.ctrlio import load_controller

    C, doc = load_controller(tmp_path / "run" / res["artifacts"]["controller"])
    assert C.ninputs == C.noutputs == 2
    assert doc["meta"]["gain_N_per_V_removed"] == 10.0


def test_case_hooks_of_the_shipped_kinds():
    from rcrid.cases import case_for
    from rcrid.study import load_study

    tm = case_for(load_study("three_mass_3p5hz"))
    assert tm.input_gain() == 10.0 and tm.decoupling() == (None, None)
    dp = tm.deploy_plant()
    f = [1.0, 10.0]
    from rcrid.frf import freqresp

    np.testing.assert_allclose(freqresp(dp, f), 10.0 * freqresp(tm.design_plant(), f),
                               rtol=1e-12)
    rs = case_for(load_study("reticle_stage"))
    Tu, Ty = rs.decoupling()
    assert Tu.shape == (14, 6) and Ty.shape == (6, 14)
    assert rs.input_gain() == 1.0 and rs.deploy_plant().ninputs == 6
    ins, outs = rs.units()
    assert len(ins) == len(outs) == len(rs.block_index())


_KIND_LITERAL = re.compile(r"""["'](three_mass|two_mass|reticle_stage|state_space|fmu|frf)["']""")
_KIND_COMPARE = re.compile(r"\.kind\s*(==|!=|not in|in)\s")


def test_no_module_outside_the_cases_package_branches_on_the_plant_kind():
    bad = []
    for pkg in ("rcrid", "codegen", "hil"):
        for p in sorted((REPO / pkg).rglob("*.py")):
            rel = p.relative_to(REPO).as_posix()
            if rel.startswith("rcrid/cases/"):
                continue
            for i, line in enumerate(p.read_text().splitlines(), 1):
                if "plant.kind" in line and _KIND_COMPARE.search(line):
                    bad.append(f"{rel}:{i}: {line.strip()}")
                elif re.search(r"kind\s*(==|!=)\s*" + _KIND_LITERAL.pattern, line):
                    bad.append(f"{rel}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_the_cases_package_imports_no_application_module():
    app = ("rcrid.study", "rcrid.pipeline", "rcrid.stages", "rcrid.runfolder", "rcrid.report",
           "rcrid.sweep", "rcrid.cli", "rcrid.commands")
    for p in sorted((REPO / "rcrid" / "cases").glob("*.py")):
        text = p.read_text()
        for mod in app:
            assert f"import {mod}" not in text and f"from {mod} " not in text, (p.name, mod)


# ------------------------------------------------------------------------ kind = "state_space"
def _ss_study(tmp_path, plant_file, extra=""):
    p = tmp_path / "s.toml"
    p.write_text(SMALL.format(name="ss", kind="state_space", fbw=5.0, orders=[2, 4], nx0=2,
                              nx1=4, rigid=1)
                 .replace('kind = "state_space"',
                          f'kind = "state_space"\nfile = "{plant_file}"\n{extra}'))
    return p


def _two_carriages():
    """2x2: two carriages (1 kg, 2 kg) joined by a 30 Hz flexure, force -> position each."""
    m1, m2, k, d = 1.0, 2.0, 1.0 * (2 * np.pi * 30.0) ** 2 * 2 / 3, 3.0
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / m1, k / m1, -d / m1, d / m1],
                  [k / m2, -k / m2, d / m2, -d / m2]])
    B = np.array([[0, 0], [0, 0], [1 / m1, 0], [0, 1 / m2]])
    C = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    return A, B, C, np.zeros((2, 2))


@pytest.mark.parametrize("suffix", [".npz", ".mat", ".toml"])
def test_state_space_files_of_every_format_give_the_same_plant(tmp_path, suffix):
    import scipy.io

    from rcrid.cases import case_for
    from rcrid.frf import freqresp
    from rcrid.study import load_study

    A, B, C, D = _two_carriages()
    f = tmp_path / f"plant{suffix}"
    if suffix == ".npz":
        np.savez(f, A=A, B=B, C=C, D=D)
    elif suffix == ".mat":
        scipy.io.savemat(f, {"A": A, "B": B, "C": C, "D": D})
    else:
        f.write_text("\n".join(f"{k} = {np.asarray(v).tolist()}" for k, v in
                               zip("ABCD", (A, B, C, D), strict=True)))
    study = load_study(_ss_study(tmp_path, f.name, 'inputs = ["F1", "F2"]\n'
                                                   'outputs = ["x1", "x2"]'))
    case = case_for(study)
    P = case.design_plant()
    assert (P.ninputs, P.noutputs) == (2, 2) and list(P.input_labels) == ["F1", "F2"]
    fr = [0.5, 30.0, 200.0]
    np.testing.assert_allclose(freqresp(P, fr), C @ np.linalg.solve(
        2j * np.pi * np.array(fr)[:, None, None] * np.eye(4) - A, B), rtol=1e-10)
    assert case.input_gain() == 10.0  # force inputs: divided by the actuator constant
    model = case.plant_model()
    assert model.input_gain == 10.0 and model.output_units == ["m", "m"]


def test_state_space_example_runs_every_stage(tmp_path):
    from rcrid.study import load_study

    study = load_study(REPO / "examples" / "state_space_study.toml")
    study = study.replace({"frf.n_points": 300, "synthesis.dk_max_iter": 2,
                           "cosim.duration_s": 0.3, "cosim.move_time_s": 0.1,
                           "hil.duration_s": 0.05})
    res = pipeline.run_pipeline(study, tmp_path / "run", echo=None)
    assert set(_stages_ok(res).values()) == {"ok"}, _stages_ok(res)
    g = {o["nx"]: o["gamma"] for o in res["orders"]}
    assert res["selected_order"] == 4 and g[4] < 1e-8  # the true order: exact fit
    assert res["experimental"]["bandwidth_hz"] == pytest.approx(0.85 * 20.0, rel=1e-3)
    assert res["robust"]["stable_with_Po"] and res["discrete"]["closed_loop_stable"]
    assert res["cosim"]["max_rel_deviation_from_reference"] < 1e-9


@pytest.mark.parametrize("what, mats, extra, key, fix", [
    ("non-square", dict(A=[[-1.0]], B=[[1.0, 1.0]], C=[[1.0]], D=[[0.0, 0.0]]), "",
     "plant.file", "square"),
    ("names", dict(A=[[-1.0]], B=[[1.0]], C=[[1.0]]), 'inputs = ["a", "b"]', "plant.inputs",
     "give 1"),
    ("shapes", dict(A=[[-1.0, 0.0]], B=[[1.0]], C=[[1.0]]), "", "plant.file",
     "inconsistent shapes"),
    ("no C", dict(A=[[-1.0]], B=[[1.0]]), "", "plant.file", "no matrix 'C'"),
    ("units", dict(A=[[-1.0]], B=[[1.0]], C=[[1.0]]), 'output_units = ["deg"]',
     "plant.output_units", '"m" or "rad"'),
])
def test_state_space_bad_input_is_one_line_naming_the_key(tmp_path, capsys, what, mats, extra,
                                                          key, fix):
    from rcrid.cli import main

    np.savez(tmp_path / "p.npz", **{k: np.array(v) for k, v in mats.items()})
    study = _ss_study(tmp_path, "p.npz", extra)
    out = tmp_path / "run"
    assert main(["run", str(study), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and fix in err, err
    assert not out.exists()
    assert main(["study", str(study)]) == 2
    assert key in capsys.readouterr().err


# ------------------------------------------------------------------------ [controller]
PID = """
[controller]
kind = "pid"
kp = 280.0
ki = 530.0
kd = 45.0
tau = 0.005
"""


@pytest.mark.parametrize("kp, ki, kd, tau", [(2.0, 0.0, 0.0, 1e-3), (1.0, 3.0, 0.0, 0.1),
                                             (0.0, 0.0, 0.5, 0.01), (280.0, 530.0, 45.0, 5e-3)])
def test_pid_controller_matches_its_transfer_function(kp, ki, kd, tau):
    from rcrid.controllers import pid_controller
    from rcrid.frf import freqresp

    f = np.array([0.01, 1.0, 30.0, 3000.0])
    s = 2j * np.pi * f
    ref = (kp + ki / s + kd * s / (tau * s + 1)) / (tau * s + 1)
    C = pid_controller(kp, ki, kd, tau, n=2)
    H = freqresp(C, f)
    np.testing.assert_allclose(H[:, 0, 0], ref, rtol=1e-12)
    np.testing.assert_allclose(H[:, 1, 1], ref, rtol=1e-12)
    assert np.all(H[:, 0, 1] == 0) and C.nstates == 2 * (1 + (ki != 0) + (kd != 0))
    assert np.all(np.asarray(C.D) == 0)  # strictly proper, as the method needs


def _run_two_stages(study, out, monkeypatch):
    monkeypatch.setattr(pipeline, "STAGES", pipeline.STAGES[:3])
    return pipeline.run_pipeline(study, out, echo=None)


def test_a_pid_from_the_study_is_c_exp(tmp_path, monkeypatch):
    """The PID drives J(Po, C_exp), the coprime factorization (identification) and the
    baseline row; J is checked against an independent evaluation of the PID."""
    from rcrid.closedloop import criterion_J
    from rcrid.controllers import pid_controller
    from rcrid.plants import three_mass
    from rcrid.weights import loop_shaping_weights

    base = SMALL.format(name="pid", kind="three_mass", fbw=3.5, orders=[2, 4], nx0=2, nx1=4,
                        rigid=1)
    res = _run_two_stages(loads_study(base + PID), tmp_path / "pid", monkeypatch)
    ex = res["experimental"]
    assert ex["controller"] == "the PID of [controller]" and ex["order"] == 3
    P = three_mass()
    f = np.logspace(-2, 3, 300)
    from rcrid.frf import FRF

    W = loop_shaping_weights(3.5, FRF.from_system(P, f))  # weights from the data, as run
    J = criterion_J(P, pid_controller(280.0, 530.0, 45.0, 5e-3), W, f)
    assert ex["J_true"] == pytest.approx(float(J.exact), rel=1e-6)
    default = _run_two_stages(loads_study(base), tmp_path / "t71", monkeypatch)
    assert default["experimental"]["order"] == 3 and default["experimental"]["J_true"] != \
        pytest.approx(ex["J_true"], rel=1e-3)
    # the model set is built around the PID: other gamma than around Table 7.1
    assert res["orders"][0]["gamma"] != pytest.approx(default["orders"][0]["gamma"], rel=1e-3)


@pytest.mark.parametrize("fmt", ["npz", "mat", "numden"])
def test_a_controller_file_is_c_exp(tmp_path, monkeypatch, fmt):
    import scipy.io

    from rcrid.controllers import pid_controller

    C = pid_controller(280.0, 530.0, 45.0, 5e-3)
    path = tmp_path / ("cexp.mat" if fmt == "mat" else "cexp.npz")
    if fmt == "npz":
        np.savez(path, A=C.A, B=C.B, C=C.C, D=C.D)
    elif fmt == "mat":
        scipy.io.savemat(path, {"A": C.A, "B": C.B, "C": C.C, "D": C.D})
    else:  # (kd/tau + kp) ... as one rational function num/den
        import control

        tf = control.ss2tf(C)
        np.savez(path, num=np.ravel(tf.num[0][0]), den=np.ravel(tf.den[0][0]))
    base = SMALL.format(name="cf", kind="three_mass", fbw=3.5, orders=[2, 4], nx0=2, nx1=4,
                        rigid=1)
    (tmp_path / "s.toml").write_text(base + f'\n[controller]\nfile = "{path.name}"\n')
    from rcrid.study import load_study

    res = _run_two_stages(load_study(tmp_path / "s.toml"), tmp_path / "run", monkeypatch)
    pid = _run_two_stages(loads_study(base + PID), tmp_path / "pid", monkeypatch)
    assert res["experimental"]["controller"] == f"controller.file = {path.name!r}"
    assert res["experimental"]["J_true"] == pytest.approx(pid["experimental"]["J_true"],
                                                          rel=1e-8)


@pytest.mark.parametrize("kind, table, key, fix", [
    ("three_mass", PID.replace("kp = 280.0", "kp = -280.0").replace("kd = 45.0", "kd = -45.0"),
     "[controller]", "does not stabilize"),
    ("two_mass", PID.replace("kp = 280.0", "kp = [280.0, 1.0, 2.0]"), "controller.kp",
     "or 2 (one per channel)"),
    ("three_mass", PID.replace("tau = 0.005", "tau = -0.005"), "controller.tau", "> 0"),
    ("three_mass", PID.replace("tau = 0.005", "tau = 0.0"), "controller.tau", "> 0"),
    ("three_mass", "[controller]\nfile = \"c2.npz\"\n", "controller.file", "1 plant outputs"),
    ("three_mass", "[controller]\nfile = \"c1.npz\"\n", "controller.file", "strictly proper"),
])
def test_bad_controller_is_one_line_naming_the_key(tmp_path, capsys, kind, table, key, fix):
    from rcrid.cli import main

    np.savez(tmp_path / "c2.npz", A=-np.eye(1), B=np.ones((1, 2)), C=np.ones((2, 1)),
             D=np.zeros((2, 2)))
    np.savez(tmp_path / "c1.npz", A=-np.eye(1), B=np.ones((1, 1)), C=np.ones((1, 1)),
             D=np.ones((1, 1)))
    orders = "[4, 6]" if kind == "two_mass" else "[2, 4]"
    nx = (4, 6) if kind == "two_mass" else (2, 4)
    p = tmp_path / "s.toml"
    p.write_text(SMALL.format(name="bad", kind=kind, fbw=10.0 if kind == "two_mass" else 3.5,
                              orders=orders, nx0=nx[0], nx1=nx[1],
                              rigid=0 if kind == "two_mass" else 1) + table)
    code = main(["study", str(p)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert key in err and fix in err, err
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out)]) == 2
    assert not out.exists()


# ------------------------------------------------------------------------ kind = "frf"
def _frf_study(tmp_path, extra_plant="", frf_table=None, name="your_stage_frf.csv"):
    import shutil

    shutil.copy(REPO / "examples" / "your_stage_frf.csv", tmp_path / "your_stage_frf.csv")
    text = (REPO / "examples" / "your_stage.toml").read_text()
    text = text.replace('kind = "frf"', 'kind = "frf"\n' + extra_plant)
    if frf_table is not None:
        text = text.replace('source = "file"\nfile = "your_stage_frf.csv"', frf_table)
    text = text.replace('file = "your_stage_frf.csv"', f'file = "{name}"')
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_frf_kind_verifies_against_the_identified_model_and_says_so(tmp_path):
    from rcrid.study import load_study

    study = load_study(_frf_study(tmp_path)).replace(
        {"design.orders": [2, 4], "synthesis.dk_max_iter": 2, "cosim.duration_s": 0.2,
         "hil.duration_s": 0.05})
    res = pipeline.run_pipeline(study, tmp_path / "run", echo=None)
    assert set(_stages_ok(res).values()) == {"ok"}, _stages_ok(res)
    nx = res["selected_order"]
    assert res["true_plant"] == f"identified nominal model P_hat (n_x = {nx})"
    assert "not against the machine" in res["verification"]["against"]
    assert res["experimental"]["controller"] == "the PID of [controller]"
    # the plant FMU integrates P_hat: co-simulation equals the reference loop on P_hat
    assert res["cosim"]["max_rel_deviation_from_reference"] < 1e-9
    assert "phat" in res["artifacts"]["plant_fmu_fmi2"]
    html = (tmp_path / "run" / "report.html").read_text()
    assert "not against the machine" in html
    # the identified model is what the loop was checked against: stable, and its FRF
    # reproduces the data within the model-set radius
    assert res["robust"]["stable_with_Po"] is True


def test_frf_kind_identification_stage_theorem_check_holds_at_all_frequencies(tmp_path):
    """(3.21) for a measured FRF with a PID C_exp: J_WC <= J(P^, C_exp) + gamma over all
    frequencies, J(P^, C_exp) the true H-infinity norm. The nominal loop peaks at the
    478.6 Hz mode of P^ (69.706); an exact norm that missed it (67.276, the limit at high
    frequency) made the certified J_WC = 73.217 look like a violation."""
    from rcrid.closedloop import criterion_J, four_block_ss
    from rcrid.frf import freqresp
    from rcrid.runfolder import RunFolder
    from rcrid.study import load_study

    study = load_study(_frf_study(tmp_path)).replace({"design.orders": [2, 4]})
    from rcrid.stages import StageResults

    payloads = StageResults()
    with RunFolder(tmp_path / "run", command="test", study=study) as run:
        ctx = pipeline.Context(study, run)
        for st in pipeline.STAGES:
            if st.name in ("frf", "experimental", "identification"):
                payloads.set(st.name, st.func(ctx, payloads.only(st.needs)))
    rows = {r["nx"]: r for r in payloads.identification.orders}
    assert all(r["bounds_hold"] is True for r in rows.values())
    row = rows[4]
    assert row["J_worst_case_peak"] <= row["J_nominal_bound"] * (1 + 1e-9)
    # J(P^, C_exp) is a supremum: at least the response sampled densely around the mode
    ms = payloads.identification.model_sets[4]
    W, C = ms.weights, ms.C_exp
    f = np.unique(np.concatenate([np.geomspace(1e-2, 1e5, 3000), np.linspace(470, 490, 801)]))
    T = four_block_ss(W.shaped_plant(ms.P_hat), W.shaped_controller(C))
    sig = np.linalg.norm(freqresp(T, f), ord=2, axis=(1, 2))
    assert row["J_nominal"] >= sig.max() * (1 - 1e-12)
    assert sig.max() == pytest.approx(criterion_J(ms.P_hat, C, W, f).grid, rel=1e-12)
    # ... and attained: the grid peak refined between its neighbours reaches it
    from scipy.optimize import minimize_scalar

    k = int(np.argmax(sig))
    lo, hi = np.log(f[max(k - 1, 0)]), np.log(f[min(k + 1, f.size - 1)])
    peak = minimize_scalar(
        lambda x: -np.linalg.norm(freqresp(T, np.array([np.exp(x)]))[0], ord=2),
        bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    assert row["J_nominal"] >= -peak.fun * (1 - 1e-12)
    assert row["J_nominal"] == pytest.approx(-peak.fun, rel=1e-8)
    # M11 = 0 and unit-norm factors: the certified peak is J(P^, C_exp) + gamma up to the
    # mixing of the two performance channels (tight to 1e-5 here)
    assert row["J_worst_case_peak"] >= row["J_nominal_bound"] * (1 - 1e-4)


@pytest.mark.parametrize("extra, frf_table, key, fix", [
    ('input_units = ["N"]\n', None, "plant.input_units", "'V'"),
    ("", 'source = "model"', "frf.source", 'expected "file"'),
    ("", None, "frf.file", "no such file"),
])
def test_frf_kind_bad_input_is_one_line(tmp_path, capsys, extra, frf_table, key, fix):
    from rcrid.cli import main

    p = _frf_study(tmp_path, extra.replace('input_units = ["N"]\n', ""), frf_table,
                   name="missing.csv" if key == "frf.file" else "your_stage_frf.csv")
    if extra:  # contradicting units: the study says N, the file says V
        p.write_text(p.read_text().replace('input_units = ["V"]', 'input_units = ["N"]'))
    assert main(["study", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and fix in err, err
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out)]) == 2 and not out.exists()


# ------------------------------------------------------------------------ kind = "fmu"
def _foreign_fmu(tmp_path, *, fmi=2, model_exchange=True, cs=True, platform_dir=None,
                 encoder_unit=None):
    """A plant FMU as another tool would export it: variable names of its own
    (``motor_cmd`` V, ``encoder`` m), canHandleVariableCommunicationStepSize = false, a
    default step of 1 ms and an internal step of 50 us (not Ts), a second input
    (``disturbance``) that the study leaves at its start value, and (FMI 2) a Model Exchange
    element next to the co-simulation one. The plant: the carriage of
    examples/carriage_ss.toml behind a 5 N/V amplifier."""
    import zipfile

    from rcrid.codegen.plantfmu import PlantModel, build_plant_fmus

    m1, m2, k, d = 1.5, 0.3, 50000.0, 5.0
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / m1, k / m1, -d / m1, d / m1],
                  [k / m2, -k / m2, d / m2, -d / m2]])
    pm = PlantModel(name="vendor_stage", A=A, B=np.array([[0], [0], [1 / m1], [0]]),
                    C=np.array([[1.0, 0, 0, 0]]), D=np.zeros((1, 1)), input_names=["F"],
                    output_names=["x"], k_nominal=1.0, k_act=5.0)
    src = build_plant_fmus(pm, tmp_path / "build", step=5e-5, versions=(fmi,))[fmi]
    zin = zipfile.ZipFile(src)
    xml = zin.read("modelDescription.xml").decode()
    xml = xml.replace('name="u1"', 'name="motor_cmd"').replace('name="y1"', 'name="encoder"')
    if encoder_unit is not None:  # the encoder declared in another unit (defined, as FMI asks)
        xml = re.sub(r'(name="encoder".*?unit=")m(")', rf"\g<1>{encoder_unit}\2", xml,
                     count=1, flags=re.S)
        xml = xml.replace("<UnitDefinitions>", f'<UnitDefinitions>\n    <Unit name='
                          f'"{encoder_unit}"><BaseUnit m="1" factor="0.001"/></Unit>', 1)
    xml = xml.replace('canHandleVariableCommunicationStepSize="true"',
                      'canHandleVariableCommunicationStepSize="false"')
    xml = re.sub(r'stepSize="[^"]*"', 'stepSize="0.001"', xml)
    # an extra input: the noise parameter re-declared as an input, left at its start value
    xml = re.sub(r'name="noise_std" valueReference="(\d+)" causality="parameter" '
                 r'variability="fixed" initial="exact"',
                 r'name="disturbance" valueReference="\1" causality="input" '
                 r'variability="continuous"', xml)
    if fmi == 2 and model_exchange:
        xml = xml.replace("  <CoSimulation", '  <ModelExchange modelIdentifier="vendor_stage"/>'
                          "\n  <CoSimulation", 1)
    if not cs:
        xml = re.sub(r"<CoSimulation.*?</CoSimulation>",
                     '<ModelExchange modelIdentifier="vendor_stage"/>', xml, flags=re.S)
    out = tmp_path / f"vendor_stage_fmi{fmi}.fmu"
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "modelDescription.xml":
                data = xml.encode()
            elif platform_dir and item.startswith("binaries/"):
                item = "binaries/" + platform_dir + "/" + item.split("/", 2)[2]
            zout.writestr(item, data)
    return out


FMU_STUDY = """
[study]
name = "vendor"
[plant]
kind = "fmu"
fmu = "{fmu}"
inputs = ["motor_cmd"]
outputs = ["encoder"]
input_units = ["V"]
output_units = ["m"]
[frf]
source = "experiment"
f_min_hz = 2.0
f_max_hz = 2000.0
n_points = 120
[frf.experiment]
periods = 2
transient_periods = 1
amplitude = 0.2
amplitude_r2 = 1e-6
[design]
fbw_hz = 20.0
orders = [2, 4]
nx0 = 2
nx1 = 4
rigid_body_modes = 1
[controller]
kind = "pid"
kp = 2100.0
ki = 26000.0
kd = 42.0
tau = 4e-4
output_unit = "V"
[synthesis]
dk_max_iter = 2
d_order = 2
[cosim]
duration_s = 0.3
move_m = 1e-4
move_time_s = 0.1
[hil]
duration_s = 0.05
"""


@pytest.mark.parametrize("fmi", [2, 3])
def test_an_fmu_rcrid_did_not_build_runs_every_stage(tmp_path, fmi):
    """FRF from the closed-loop experiment through the foreign FMU, model set, robust
    controller, and co-simulation and HIL against that FMU."""
    fmu = _foreign_fmu(tmp_path, fmi=fmi)
    p = tmp_path / "s.toml"
    p.write_text(FMU_STUDY.format(fmu=fmu.name))
    from rcrid.study import load_study

    res = pipeline.run_pipeline(load_study(p), tmp_path / "run", echo=None)
    assert set(_stages_ok(res).values()) == {"ok"}, _stages_ok(res)
    assert res["frf"]["source"] == "experiment"
    g = {o["nx"]: o["gamma"] for o in res["orders"]}
    assert g[4] < 0.1 * g[2]  # the resonance is in the data: order 4 captures it
    # the FRF measured through the FMU is the sampled carriage (V -> m, 5 N/V)
    import control

    from rcrid.frf import freqresp, load_frf

    frf = load_frf(tmp_path / "run" / res["artifacts"]["frf"])
    m1, m2, k, d = 1.5, 0.3, 50000.0, 5.0
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / m1, k / m1, -d / m1, d / m1],
                  [k / m2, -k / m2, d / m2, -d / m2]])
    P = control.ss(A, [[0], [0], [5.0 / m1], [0]], [[1.0, 0, 0, 0]], [[0.0]])
    Hz = freqresp(control.sample_system(P, 1e-4, "zoh"), frf.f_hz)
    assert np.median(np.abs(frf.H - Hz) / np.abs(Hz)) < 1e-3
    assert res["robust"]["stable_with_Po"] and res["discrete"]["closed_loop_stable"]
    assert f"vendor_stage_fmi{fmi}.fmu" in res["verification"]["against"]
    assert res["artifacts"][f"plant_fmu_fmi{fmi}"].endswith(f"vendor_stage_fmi{fmi}.fmu")
    # the reference loop on P_hat follows the FMU loop closely (P_hat fits the FMU)
    assert res["cosim"]["max_rel_deviation_from_reference"] < 0.05
    assert res["hil"] is not None


@pytest.mark.parametrize("what, key, fix", [
    ("names", "plant.inputs", "no variable 'u1'"),
    ("me_only", "plant.fmu", "Model Exchange only"),
    ("platform", "plant.fmu", "no binary for this platform"),
    ("no_controller", "[controller]", "needs your C_exp"),
    ("units", "plant.output_units", "'mm'"),
])
def test_fmu_bad_input_is_one_line_naming_the_key(tmp_path, capsys, what, key, fix):
    from rcrid.cli import main

    fmu = _foreign_fmu(tmp_path, cs=what != "me_only",
                       platform_dir="aarch64-darwin" if what == "platform" else None,
                       encoder_unit="mm" if what == "units" else None)
    text = FMU_STUDY.format(fmu=fmu.name)
    if what == "names":
        text = text.replace('inputs = ["motor_cmd"]', 'inputs = ["u1"]')
    if what == "no_controller":
        text = text[:text.index("[controller]")] + text[text.index("[synthesis]"):]
    p = tmp_path / "s.toml"
    p.write_text(text)
    assert main(["study", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and fix in err, err
    out = tmp_path / "run"
    assert main(["run", str(p), "--out", str(out)]) == 2 and not out.exists()


def test_fmu_units_equal_to_the_studys_by_definition_are_accepted(tmp_path, capsys):
    """A unit the FMU defines as the SI unit itself (``metre``: m = 1, factor 1) is the
    study's ``m``; the same name with factor 0.001 is not."""
    import zipfile

    import fmpy

    from rcrid.cases.fmu import same_unit
    from rcrid.cli import main

    scaled = _foreign_fmu(tmp_path, encoder_unit="metre")  # BaseUnit m=1, factor 0.001
    md = fmpy.read_model_description(str(scaled))
    assert not same_unit(md, "metre", "m")
    assert same_unit(md, "V", "V") and not same_unit(md, "unknown", "m")
    alias = tmp_path / "alias.fmu"
    with zipfile.ZipFile(scaled) as zin, zipfile.ZipFile(alias, "w") as zout:
        for item in zin.namelist():
            data = zin.read(item)
            if item == "modelDescription.xml":
                data = data.replace(b'factor="0.001"', b'factor="1"')
            zout.writestr(item, data)
    md = fmpy.read_model_description(str(alias))
    assert same_unit(md, "metre", "m") and not same_unit(md, "metre", "rad")
    (tmp_path / "s.toml").write_text(FMU_STUDY.format(fmu=alias.name))
    assert main(["study", str(tmp_path / "s.toml")]) == 0, capsys.readouterr().err
    (tmp_path / "s.toml").write_text(FMU_STUDY.format(fmu=scaled.name))
    assert main(["study", str(tmp_path / "s.toml")]) == 2
    assert "plant.output_units" in capsys.readouterr().err


def test_cosim_and_hil_commands_take_the_identified_model_from_the_run(tmp_path, capsys):
    """`rcrid cosim RUN` / `rcrid hil RUN` of a plant known only by its FRF verify against
    the run's identified model; the study alone says what to give instead."""
    from rcrid.cli import main

    p = _frf_study(tmp_path)
    # an absolute FRF path: the run folder keeps a verbatim copy of the study file, whose
    # relative paths would point into the run folder
    p.write_text(p.read_text().replace('file = "your_stage_frf.csv"',
                                       f'file = "{tmp_path / "your_stage_frf.csv"}"')
                 .replace("orders = [2, 4, 6]", "orders = [2, 4]")
                 .replace("dk_max_iter = 6", "dk_max_iter = 2")
                 .replace("duration_s = 0.5", "duration_s = 0.1")
                 .replace("duration_s = 0.2", "duration_s = 0.05"))
    run = tmp_path / "run"
    assert main(["--quiet", "run", str(p), "--out", str(run)]) == 0
    assert (run / "artifacts" / "identified_model.npz").is_file()
    assert main(["--quiet", "cosim", str(run), "--out", str(tmp_path / "cs")]) == 0
    assert main(["--quiet", "hil", str(run), "--out", str(tmp_path / "hil")]) == 0
    capsys.readouterr()
    assert main(["--quiet", "cosim", str(p), "--out", str(tmp_path / "cs2")]) == 2
    assert "give the run folder" in capsys.readouterr().err
