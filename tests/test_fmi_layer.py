"""The fixed FMI 2/3 layer (templates/fmi): call-sequence state machine, time base,
FMU state, logging. Exercised through the three-mass plant FMU (both FMI versions)."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _fmu_driver import FMICallException, Slave
from rcrid.codegen.fmu import template_dir

HERE = Path(__file__).resolve().parent
H = 1e-4


def run_misuse(path) -> dict:
    """Run the misuse script in a subprocess (a crash must not take the test run down)."""
    proc = subprocess.run([sys.executable, str(HERE / "_fmi_misuse.py"), str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"FMU crashed or script failed:\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("version", [2, 3])
def test_wrong_call_sequences_return_errors_never_crash(plant_fmus, version):
    out = run_misuse(plant_fmus[("three_mass", version)])
    cases = out["cases"]
    assert len(cases) >= 30
    bad = {k: v for k, v in cases.items() if v not in (3, "null")}
    assert not bad, f"calls that did not return fmiError / NULL: {bad}"
    # every rejected call logged a message, and the instance survived
    assert out["errors_logged"] >= len(cases) - 2
    assert out["healthy_after_reset"]


@pytest.mark.parametrize("version", [2, 3])
def test_rejected_calls_change_nothing(plant_fmus, version):
    """A rejected doStep/set leaves time, state and inputs untouched."""
    ref = Slave(plant_fmus[("three_mass", version)]).init()
    s = Slave(plant_fmus[("three_mass", version)]).init()
    try:
        for inst in (ref, s):
            inst.set(["u1"], [0.7])
            inst.step(0.0, 3 * H)
        for bad in [(3 * H, 1.5 * H), (0.0, H), (3 * H, -H)]:
            with pytest.raises(FMICallException):
                s.step(*bad)
        with pytest.raises(FMICallException):
            s.set(["u1"], [float("nan")])
        with pytest.raises(FMICallException):
            s.set(["u1", "y1"], [5.0, 0.0])  # second one illegal: first must not be applied
        for inst in (ref, s):
            inst.step(3 * H, 2 * H)
        assert s.get(["y1"]) == ref.get(["y1"])
        assert any("not settable" in m for m in s.errors())
        assert any("NaN" in m for m in s.errors())
        assert any("integer multiple" in m for m in s.errors())
        assert any("does not match the FMU time" in m for m in s.errors())
    finally:
        ref.close()
        s.close()


@pytest.mark.parametrize("version", [2, 3])
def test_time_is_step_count_times_h_without_drift(plant_fmus, version):
    s = Slave(plant_fmus[("three_mass", version)]).init(t0=0.5)
    try:
        n = 0
        for _ in range(200):
            s.step(0.5 + n * H, 500 * H)
            n += 500
        assert s.get(["time"])[0] == 0.5 + n * H  # exactly, no accumulation
        # an importer that accumulates t += dt drifts; the FMU tolerates 1e-6 h only
        with pytest.raises(FMICallException):
            s.step(0.5 + n * H + 1e-3 * H, H)
        s.step(0.5 + n * H + 1e-9 * H, H)
    finally:
        s.close()


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_get_set_serialize_roundtrip(plant_fmus, version):
    s = Slave(plant_fmus[("three_mass", version)])
    try:
        s.set_start({"noise_std": 1e-6, "noise_seed": 11})
        s.init()
        rng = np.random.default_rng(0)
        u = rng.uniform(-1, 1, 300)
        for k in range(100):
            s.set(["u1"], [u[k]])
            s.step(k * H, H)
        st = s.get_state()
        blob = s.serialize(st)

        def run():
            ys = []
            for k in range(100, 300):
                s.set(["u1"], [u[k]])
                s.step(k * H, H)
                ys.append(s.get(["y1"])[0])
            return np.array(ys)

        y1 = run()
        s.set_state(st)
        y2 = run()
        st2 = s.deserialize(blob)
        s.set_state(st2)
        y3 = run()
        assert np.array_equal(y1, y2) and np.array_equal(y1, y3)
        assert np.std(y1) > 0
        s.free_state(st)
        s.free_state(st2)
    finally:
        s.close()


@pytest.mark.parametrize("version", [2, 3])
def test_reset_restores_start_values(plant_fmus, version):
    s = Slave(plant_fmus[("three_mass", version)])
    try:
        s.set_start({"k_act": 3.0})
        s.init()
        s.set(["u1"], [1.0])
        s.step(0.0, 10 * H)
        s.fmu.reset()
        s.init()
        assert s.get(["k_act", "u1", "y1", "time"]) == [10.0, 0.0, 0.0, 0.0]
    finally:
        s.close()


def test_logging_on_reports_and_off_stays_quiet(plant_fmus):
    quiet = Slave(plant_fmus[("three_mass", 2)], logging_on=False).init()
    try:
        quiet.step(0.0, H)
        assert quiet.messages == []
        with pytest.raises(FMICallException):
            quiet.step(0.0, H)  # wrong time: errors are always logged
        assert len(quiet.errors()) == 1
        assert "fmi2DoStep" in quiet.errors()[0]
    finally:
        quiet.close()


def test_fixed_layer_is_one_copy(plant_fmus):
    """Every FMU ships the unmodified fixed layer from templates/fmi."""
    tdir = template_dir()
    for (name, version), path in plant_fmus.items():
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            layer = f"fmi{version}Functions.c"
            for f in (layer, "fmiCommon.c", "model.h"):
                assert z.read(f"sources/{f}").decode() == (tdir / f).read_text(), (name, f)
            assert f"binaries/{'linux64' if version == 2 else 'x86_64-linux'}/{name}.so" in names
            assert ("sources/buildDescription.xml" in names) == (version == 3)


@pytest.mark.parametrize("version", [2, 3])
def test_sources_in_the_archive_rebuild_the_binary(plant_fmus, tmp_path, version):
    """sources/ is complete: compiling only it (with the FMI headers of fmpy and the
    flags of codegen.fmu) gives a binary that behaves identically."""
    from rcrid.codegen.fmu import compile_shared

    path = plant_fmus[("three_mass", version)]
    with zipfile.ZipFile(path) as z:
        files = {n[len("sources/"):]: z.read(n).decode() for n in z.namelist()
                 if n.startswith("sources/") and not n.endswith(".xml")}
        entries = {n: z.read(n) for n in z.namelist()}
    if version == 3:
        import xml.etree.ElementTree as ET

        bd = ET.fromstring(entries["sources/buildDescription.xml"])
        listed = {f.get("name") for f in bd.iter("SourceFile")}
        assert listed == {n for n in files if n.endswith(".c")}
    so = tmp_path / "three_mass.so"
    compile_shared(files, so)
    plat = "linux64" if version == 2 else "x86_64-linux"
    entries[f"binaries/{plat}/three_mass.so"] = so.read_bytes()
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for n, data in entries.items():
            z.writestr(n, data)
    outs = []
    for p in (path, rebuilt):
        s = Slave(p).init()
        try:
            ys = []
            for k in range(50):
                s.set(["u1"], [np.sin(k / 7.0)])
                s.step(k * H, H)
                ys.append(s.get(["y1"])[0])
            outs.append(ys)
        finally:
            s.close()
    assert outs[0] == outs[1] and max(map(abs, outs[0])) > 0


# --- model-based property test of the state machine -------------------------------------

OPS = ["setup", "enter_init", "exit_init", "step", "bad_step", "set_input", "set_param",
       "get_output", "terminate", "reset", "state_roundtrip"]

# (op -> states in which the standard allows it); I=Instantiated, N=Initialization, S=Step,
# T=Terminated. "bad_step" (non-multiple step) is rejected in every state.
ALLOWED = {
    "setup": {"I"}, "enter_init": {"I"}, "exit_init": {"N"}, "step": {"S"}, "bad_step": set(),
    "set_input": {"I", "N", "S"}, "set_param": {"I", "N"}, "get_output": {"N", "S", "T"},
    "terminate": {"S"}, "reset": {"I", "N", "S", "T"}, "state_roundtrip": {"I", "N", "S", "T"},
}
NEXT = {"enter_init": "N", "exit_init": "S", "terminate": "T", "reset": "I"}


@pytest.fixture(scope="module")
def slaves(plant_fmus):
    ss = {v: Slave(plant_fmus[("three_mass", v)]) for v in (2, 3)}
    yield ss
    for s in ss.values():
        s.close()


@pytest.mark.parametrize("version", [2, 3])
def test_state_machine_matches_the_standard_for_random_call_sequences(slaves, version):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    s = slaves[version]
    f = s.fmu

    def call(op, state, nsteps):
        t = nsteps * H
        if op == "setup":
            if version == 3:  # FMI 3 has no setupExperiment: start time comes with enter
                return None
            f.setupExperiment(startTime=0.0)
        elif op == "enter_init":
            f.enterInitializationMode() if version == 2 else f.enterInitializationMode(
                startTime=0.0)
        elif op == "exit_init":
            f.exitInitializationMode()
        elif op == "step":
            s.step(t, H)
        elif op == "bad_step":
            s.step(t, 0.5 * H)
        elif op == "set_input":
            s.set(["u1"], [0.25])
        elif op == "set_param":
            s.set(["k_act"], [10.0])
        elif op == "get_output":
            assert np.isfinite(s.get(["y1"])[0])
        elif op == "terminate":
            f.terminate()
        elif op == "reset":
            f.reset()
        elif op == "state_roundtrip":
            stt = s.get_state()
            s.set_state(s.deserialize(s.serialize(stt)))
            s.free_state(stt)
        return True

    @settings(max_examples=40, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(st.lists(st.sampled_from(OPS), min_size=1, max_size=14))
    def check(ops):
        f.reset()
        state, nsteps = "I", 0
        for op in ops:
            allowed = state in ALLOWED[op]
            try:
                done = call(op, state, nsteps)
                ok = True
            except FMICallException as exc:
                assert exc.status == 3
                ok, done = False, True
            if done is None:
                continue
            assert ok == allowed, (ops, op, state)
            if ok:
                state = NEXT.get(op, state)
                if op == "step":
                    nsteps += 1
                if op == "reset":
                    nsteps = 0
        # whatever happened, the instance can be reset and used
        f.reset()

    check()


SANITIZER_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "config.h"
#if FMI_VERSION == 2
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c,
                   fmi2String m, ...) { (void)e; (void)n; (void)s; (void)c; (void)m; }
#else
#include "fmi3Functions.h"
static void logger(fmi3InstanceEnvironment e, fmi3Status s, fmi3String c, fmi3String m)
{ (void)e; (void)s; (void)c; (void)m; }
#endif

int main(void)
{
    unsigned int vr[3] = {1u, 2u, 999999u};
    double v[3] = {0.5, 0.0, 0.0}, out[8];
    int bad = 0, k;
    size_t size = 0;
    unsigned char *buf;
#if FMI_VERSION == 2
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2FMUstate st = NULL, st2 = NULL;
    fmi2Component c = fmi2Instantiate("asan", fmi2CoSimulation, INSTANTIATION_TOKEN, "", &cb,
                                      fmi2False, fmi2True);
    if (!c) return 10;
    bad += fmi2DoStep(c, 0.0, FIXED_STEP, fmi2True) != fmi2Error;
    bad += fmi2GetReal(c, NULL, 3, NULL) != fmi2Error;
    bad += fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK;
    bad += fmi2EnterInitializationMode(c) != fmi2OK;
    bad += fmi2ExitInitializationMode(c) != fmi2OK;
    bad += fmi2SetReal(c, vr, 3, v) != fmi2Error;       /* unknown vr in the list */
    bad += fmi2SetReal(c, vr, 1, v) != fmi2OK;
    for (k = 0; k < 100; k++) bad += fmi2DoStep(c, k * FIXED_STEP, FIXED_STEP, fmi2True) > 1;
    bad += fmi2GetReal(c, vr, 2, out) > 1;
    bad += fmi2GetFMUstate(c, &st) != fmi2OK;
    bad += fmi2SerializedFMUstateSize(c, st, &size) != fmi2OK;
    buf = (unsigned char *)malloc(size);
    bad += fmi2SerializeFMUstate(c, st, (fmi2Byte *)buf, size) != fmi2OK;
    bad += fmi2SerializeFMUstate(c, st, (fmi2Byte *)buf, size - 1) != fmi2Error;
    bad += fmi2DeSerializeFMUstate(c, (fmi2Byte *)buf, size - 1, &st2) != fmi2Error;
    bad += fmi2DeSerializeFMUstate(c, (fmi2Byte *)buf, size, &st2) != fmi2OK;
    memset(buf, 0xAB, size);
    bad += fmi2DeSerializeFMUstate(c, (fmi2Byte *)buf, size, &st2) != fmi2Error;
    bad += fmi2SetFMUstate(c, st2) != fmi2OK;
    bad += fmi2DoStep(c, 100 * FIXED_STEP, 2 * FIXED_STEP, fmi2True) > 1;
    bad += fmi2FreeFMUstate(c, &st) != fmi2OK;
    bad += fmi2FreeFMUstate(c, &st2) != fmi2OK;
    bad += fmi2Terminate(c) != fmi2OK;
    bad += fmi2Terminate(c) != fmi2Error;
    bad += fmi2Reset(c) != fmi2OK;
    free(buf);
    fmi2FreeInstance(c);
#else
    fmi3FMUState st = NULL, st2 = NULL;
    fmi3Boolean a, b, e;
    fmi3Float64 last;
    fmi3Instance c = fmi3InstantiateCoSimulation("asan", INSTANTIATION_TOKEN, "", fmi3False,
                                                 fmi3True, fmi3False, fmi3False, NULL, 0, NULL,
                                                 logger, NULL);
    if (!c) return 10;
    bad += fmi3DoStep(c, 0.0, FIXED_STEP, fmi3True, &a, &b, &e, &last) != fmi3Error;
    bad += fmi3GetFloat64(c, NULL, 3, NULL, 3) != fmi3Error;
    bad += fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3OK;
    bad += fmi3ExitInitializationMode(c) != fmi3OK;
    bad += fmi3SetFloat64(c, vr, 3, v, 3) != fmi3Error;
    bad += fmi3SetFloat64(c, vr, 1, v, 2) != fmi3Error;
    bad += fmi3SetFloat64(c, vr, 1, v, 1) != fmi3OK;
    bad += fmi3DoStep(c, 0.0, FIXED_STEP, fmi3True, NULL, NULL, NULL, NULL) != fmi3Error;
    for (k = 0; k < 100; k++)
        bad += fmi3DoStep(c, k * FIXED_STEP, FIXED_STEP, fmi3True, &a, &b, &e, &last) > 1;
    bad += fmi3GetFloat64(c, vr, 2, out, 2) > 1;
    bad += fmi3GetFMUState(c, &st) != fmi3OK;
    bad += fmi3SerializedFMUStateSize(c, st, &size) != fmi3OK;
    buf = (unsigned char *)malloc(size);
    bad += fmi3SerializeFMUState(c, st, buf, size) != fmi3OK;
    bad += fmi3SerializeFMUState(c, st, buf, size - 1) != fmi3Error;
    bad += fmi3DeserializeFMUState(c, buf, size - 1, &st2) != fmi3Error;
    bad += fmi3DeserializeFMUState(c, buf, size, &st2) != fmi3OK;
    memset(buf, 0xAB, size);
    bad += fmi3DeserializeFMUState(c, buf, size, &st2) != fmi3Error;
    bad += fmi3SetFMUState(c, st2) != fmi3OK;
    bad += fmi3EnterEventMode(c) != fmi3Error;
    bad += fmi3UpdateDiscreteStates(c, NULL, NULL, NULL, NULL, NULL, NULL) != fmi3Error;
    bad += fmi3FreeFMUState(c, &st) != fmi3OK;
    bad += fmi3FreeFMUState(c, &st2) != fmi3OK;
    bad += fmi3Terminate(c) != fmi3OK;
    bad += fmi3Terminate(c) != fmi3Error;
    bad += fmi3Reset(c) != fmi3OK;
    free(buf);
    fmi3FreeInstance(c);
#endif
    printf("bad=%d\n", bad);
    return bad != 0;
}
"""


@pytest.mark.parametrize("version", [2, 3])
def test_layer_runs_clean_under_address_and_ub_sanitizers(plant_fmus, tmp_path, version):
    """The fixed layer + plant model, driven from C through normal and invalid calls
    (NULL arrays, short buffers, corrupt serialized states), built with
    -fsanitize=address,undefined: no sanitizer report, every status as expected."""
    import shutil

    from rcrid.codegen.fmu import CFLAGS, fmi_headers_dir

    if shutil.which("gcc") is None:
        pytest.fail("gcc is required")
    with zipfile.ZipFile(plant_fmus[("reticle_stage", version)]) as z:
        for n in z.namelist():
            if n.startswith("sources/") and not n.endswith(".xml"):
                (tmp_path / n[len("sources/"):]).write_bytes(z.read(n))
    (tmp_path / "driver.c").write_text(SANITIZER_DRIVER)
    flags = [f for f in CFLAGS if f not in ("-shared", "-fPIC", "-O2")]
    exe = tmp_path / "driver"
    srcs = [str(p) for p in sorted(tmp_path.glob("*.c"))]
    cmd = ["gcc", *flags, "-O1", "-g", "-fsanitize=address,undefined",
           "-fno-sanitize-recover=all", f"-DFMI_VERSION={version}", f"-I{tmp_path}",
           f"-I{fmi_headers_dir()}", *srcs, "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                         env={"ASAN_OPTIONS": "detect_leaks=1", "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    assert "bad=0" in run.stdout
    assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr
