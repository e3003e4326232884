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

from codegen.fmu import template_dir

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
