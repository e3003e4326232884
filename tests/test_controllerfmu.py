"""Controller FMUs: FMI 2.0/3.0 co-simulation FMUs of the
generated C core, built with the fixed FMI layer."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile

import fmpy
import numpy as np
import pytest
from _fmu_driver import FMICallException, Slave
from fmpy.validation import validate_fmu
from rcrid.codegen.cbinding import CController
from rcrid.codegen.controllerfmu import build_controller_fmus
from rcrid.codegen.csource import generate_c
from rcrid.codegen.discretize import discretize
from test_fmi_layer import run_misuse

from rcrid import plants
from rcrid.controllers import experimental_controller

FS = 1e4
TS = 1.0 / FS


@pytest.fixture(scope="module")
def ctrl(fmus_build_dir):
    """SISO C_exp for the three-mass plant (20 Hz) and a 2x2 one for the two-mass plant.

    Built into ``fmus/build/test_controllers`` so that unchanged FMUs are reused (the FMU
    builder compares content hashes)."""
    out = fmus_build_dir / "test_controllers"
    P1 = plants.three_mass()
    C1 = experimental_controller(20.0, P1)
    siso = generate_c(discretize(C1, FS, plant=P1), "cexp", out)
    P2 = plants.two_mass()
    C2 = experimental_controller([15.0, 25.0], P2)
    mimo = generate_c(discretize(C2, FS, plant=P2), "cmimo", out)
    return {
        "siso": (siso, build_controller_fmus(siso, out)),
        "mimo": (mimo, build_controller_fmus(mimo, out)),
    }


@pytest.fixture(scope="module")
def cores(ctrl):
    """ctypes bindings of the two C cores (compiled once; ``.spawn()`` gives fresh ones)."""
    return {k: CController(v[0]) for k, v in ctrl.items()}


KINDS = ["siso", "mimo"]
VERSIONS = [2, 3]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", KINDS)
def test_validate_fmu_reports_no_problems(ctrl, kind, version):
    assert validate_fmu(str(ctrl[kind][1][version])) == []


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", KINDS)
def test_simulate_fmu_runs_with_the_default_experiment(ctrl, kind, version):
    res = fmpy.simulate_fmu(str(ctrl[kind][1][version]), start_values={"r1": 1e-4})
    assert len(res) == 1001
    np.testing.assert_allclose(np.diff(res["time"]), TS, rtol=1e-9)
    assert np.all(np.isfinite(res["u1"])) and np.max(np.abs(res["u1"])) > 0
    assert np.max(np.abs(res["u1"])) <= 10.0


@pytest.mark.parametrize("version", VERSIONS)
def test_model_description_and_archive_layout(ctrl, version):
    csrc, fmus = ctrl["mimo"]
    with zipfile.ZipFile(fmus[version]) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("modelDescription.xml"))
    plat = "linux64" if version == 2 else "x86_64-linux"
    assert f"binaries/{plat}/cmimo.so" in names
    assert {"sources/cmimo.c", "sources/cmimo.h", "sources/model.c", "sources/config.h",
            f"sources/fmi{version}Functions.c", "sources/fmiCommon.c"} <= names
    assert ("sources/buildDescription.xml" in names) == (version == 3)
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUstate" if version == 2 else "canGetAndSetFMUState") == "true"
    assert cs.get("canHandleVariableCommunicationStepSize") == "false"
    if version == 3:
        assert float(cs.get("fixedInternalStepSize")) == TS
    assert float(root.find("DefaultExperiment").get("stepSize")) == TS
    units = {u.get("name") for u in root.find("UnitDefinitions")}
    assert {"V", "m"} <= units
    if version == 2:
        var = {v.get("name"): (v, v[0]) for v in root.find("ModelVariables")}
        attrs = {n: {**v.attrib, **t.attrib} for n, (v, t) in var.items()}
    else:
        attrs = {v.get("name"): dict(v.attrib) for v in root.find("ModelVariables")}
    for n in ("r1", "r2", "y1", "y2"):
        assert attrs[n]["causality"] == "input" and attrs[n]["unit"] == "m"
        assert float(attrs[n]["start"]) == 0.0
    for n in ("u1", "u2"):
        a = attrs[n]
        assert (a["causality"], a["variability"], a["initial"], a["unit"]) == \
            ("output", "discrete", "calculated", "V")
    assert attrs["fault"]["causality"] == "output"
    # value references follow the signal list
    vrs = [int(attrs[n]["valueReference"]) for n in ("r1", "r2", "y1", "y2", "u1", "u2")]
    assert vrs == [1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("version", VERSIONS)
def test_communication_step_other_than_ts_is_an_error(ctrl, version):
    s = Slave(ctrl["siso"][1][version]).init()
    try:
        for bad in (2 * TS, 0.5 * TS, 10 * TS):
            with pytest.raises(FMICallException):
                s.step(0.0, bad)
        assert sum("must equal the fixed step" in m or "integer multiple" in m
                   for m in s.errors()) == 3
        s.step(0.0, TS)
        s.step(TS, TS)
    finally:
        s.close()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", KINDS)
def test_invalid_calls_return_errors_never_crash(ctrl, kind, version):
    out = run_misuse(ctrl[kind][1][version])
    cases = out["cases"]
    assert sum(v == 3 for v in cases.values()) >= 15
    bad = {k: v for k, v in cases.items() if v not in (3, "null")}
    assert not bad, bad
    assert out["healthy_after_reset"]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", KINDS)
def test_sampling_semantics_match_the_c_core_bit_for_bit(ctrl, cores, kind, version):
    """u after doStep(t_k) = NAME_step(r_k, y_k): inputs sampled at the start of doStep,
    output available after it (one sample of computational delay in a coupled loop)."""
    csrc, fmus = ctrl[kind]
    cc = cores[kind].spawn()
    m, p = cc.nmeas, cc.nact
    rng = np.random.default_rng(version)
    N = 2000
    r = rng.normal(0, 1e-4, (N, m))
    y = rng.normal(0, 1e-4, (N, m))
    y[500:520] = 5e-2  # drives the output into saturation
    rn, yn = [f"r{i + 1}" for i in range(m)], [f"y{i + 1}" for i in range(m)]
    un, sn = [f"u{j + 1}" for j in range(p)], [f"sat{j + 1}" for j in range(p)]
    s = Slave(fmus[version]).init()
    try:
        assert s.get(un) == [0.0] * p  # before the first step: clamp(0)
        sat_seen = False
        for k in range(N):
            s.set(rn + yn, np.concatenate([r[k], y[k]]))
            s.step(k * TS, TS)
            s.set(rn + yn, np.zeros(2 * m))  # changing inputs after the step changes nothing
            u_ref, st = cc.step(r[k], y[k])
            assert s.get(un) == list(u_ref), k
            assert s.get_int(sn) == [int(b) for b in st.saturated]
            assert s.get_int(["fault"]) == [st.fault]
            sat_seen |= bool(st.saturated.any())
        assert sat_seen
    finally:
        s.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_controller_state_roundtrip(ctrl, version):
    s = Slave(ctrl["siso"][1][version]).init()
    try:
        rng = np.random.default_rng(1)
        e = rng.normal(0, 1e-4, 400)
        for k in range(200):
            s.set(["y1"], [e[k]])
            s.step(k * TS, TS)
        blob = s.serialize(st := s.get_state())

        def run():
            out = []
            for k in range(200, 400):
                s.set(["y1"], [e[k]])
                s.step(k * TS, TS)
                out.append(s.get(["u1"])[0])
            return out

        a = run()
        s.set_state(s.deserialize(blob))
        assert run() == a
        s.free_state(st)
    finally:
        s.close()


def test_codegen_command_from_controller_file(tmp_path, capsys):
    from rcrid.cli import main
    from rcrid.ctrlio import save_controller

    P = plants.three_mass()
    path = save_controller(tmp_path / "c_exp.npz", experimental_controller(10.0, P),
                           meta={"prewarp_hz": 8.5})
    out = tmp_path / "out"
    assert main(["codegen", str(path), "--out", str(out), "--name", "c10"]) == 0
    for f in ("c10.h", "c10.c", "c10_fmi2.fmu", "c10_fmi3.fmu", "c10_report.json"):
        assert (out / f).is_file(), f
    assert validate_fmu(str(out / "c10_fmi3.fmu")) == []
    assert "c10_fmi2.fmu" in capsys.readouterr().out


def test_codegen_command_plain_npz_and_bad_files(tmp_path, capsys):
    from rcrid.cli import main

    d = control_discrete()
    np.savez(tmp_path / "kd.npz", A=d.A, B=d.B, C=d.C, D=d.D, Ts=TS)
    assert main(["codegen", str(tmp_path / "kd.npz"), "--out", str(tmp_path / "o"),
                 "--fmi", "2"]) == 0
    assert (tmp_path / "o" / "kd_fmi2.fmu").is_file()
    assert not (tmp_path / "o" / "kd_fmi3.fmu").exists()
    np.savez(tmp_path / "bad.npz", A=d.A, B=d.B)
    assert main(["codegen", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "o2")]) != 0
    assert "lacks array(s) C, D" in capsys.readouterr().err


def control_discrete():
    import control

    return control.c2d(control.ss(control.tf([50.0, 500.0], [1.0, 200.0])), TS, "tustin")


def test_units_of_rotational_coordinates_are_rad(tmp_path):
    import control
    from rcrid.codegen.artifacts import generate_controller_artifacts

    k = control.c2d(control.ss(np.diag([-50.0, -80.0]), np.eye(2), np.diag([30.0, 40.0]),
                               np.zeros((2, 2))), TS, "tustin")
    np.savez(tmp_path / "k2.npz", A=k.A, B=k.B, C=k.C, D=k.D, Ts=TS)
    res = generate_controller_artifacts(tmp_path / "k2.npz", tmp_path, input_units=("m", "rad"),
                                        versions=(3,))
    with zipfile.ZipFile(res["fmus"][3]) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    units = {v.get("name"): v.get("unit") for v in root.find("ModelVariables")}
    assert (units["r1"], units["y1"], units["r2"], units["y2"], units["u2"]) == \
        ("m", "m", "rad", "rad", "V")
    assert "rad" in {u.get("name") for u in root.find("UnitDefinitions")}
    assert validate_fmu(str(res["fmus"][3])) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_coupled_with_plant_fmu_gives_exactly_one_sample_delay(ctrl, cores, plant_fmus,
                                                              version):
    """Controller FMU + three-mass plant FMU under a plain master reproduce the loop
    u_k = K(r_k - y_k), plant input over [t_k, t_k+1) = u_{k-1} (one sample delay)."""
    from rcrid.codegen.plantfmu import load_plant_model

    from rcrid.lti import zoh
    from rcrid.plants import plant_file

    csrc, fmus = ctrl["siso"]
    model = load_plant_model(plant_file("three_mass"))
    Ad, Bd = zoh(model.A, model.B * model.input_gain, TS)
    N = 2000
    r = np.where(np.arange(N) >= 10, 1e-5, 0.0)
    # reference loop with the C core through ctypes
    cc = cores["siso"].spawn()
    x = np.zeros(Ad.shape[0])
    v = 0.0
    y_ref = np.empty(N)
    for k in range(N):
        y_ref[k] = (model.C @ x)[0]
        u_k = cc.step([r[k]], [y_ref[k]])[0][0]
        x = Ad @ x + Bd[:, 0] * v
        v = u_k
    # FMU master: exchange at t_k, then step both
    c = Slave(fmus[version]).init()
    p = Slave(plant_fmus[("three_mass", version)]).init()
    y = np.empty(N)
    try:
        for k in range(N):
            y[k] = p.get(["y1"])[0]
            c.set(["r1", "y1"], [r[k], y[k]])
            p.set(["u1"], c.get(["u1"]))
            c.step(k * TS, TS)
            p.step(k * TS, TS)
    finally:
        c.close()
        p.close()
    assert np.max(np.abs(y_ref)) > 5e-6
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12 * np.max(np.abs(y_ref)))


@pytest.mark.parametrize("version", VERSIONS)
def test_any_input_gives_finite_bounded_output_or_a_rejection(ctrl, version):
    """Property: for arbitrary doubles (NaN, +-Inf, 1e300, subnormals) the FMU either
    rejects the set call (non-finite) or, after doStep, outputs finite u within +-10 V."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    csrc, fmus = ctrl["mimo"]
    s = Slave(fmus[version]).init()
    names = ["r1", "r2", "y1", "y2"]
    k = [0]
    vals = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.sampled_from([1e300, -1e300, 5e-324, 1e-3, 0.0]))

    @settings(max_examples=150, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(vals, min_size=4, max_size=4))
    def check(v):
        finite = all(np.isfinite(v))
        try:
            s.set(names, v)
            assert finite
        except FMICallException as exc:
            assert exc.status == 3 and not finite
        s.step(k[0] * TS, TS)
        k[0] += 1
        u = np.array(s.get(["u1", "u2"]))
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 10.0)

    try:
        check()
    finally:
        s.close()
