"""Strict FMI behaviour of the generated FMUs: stopTime enforced, step-size capability flags
that match what doStep accepts, declared output dependencies, and only the fmi2*/fmi3*
entry points exported (two FMUs in one process with RTLD_GLOBAL give their solo results)."""

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from rcrid.codegen.controllerfmu import build_controller_fmus
from rcrid.codegen.csource import generate_c
from rcrid.codegen.discretize import discretize
from rcrid.codegen.plantfmu import build_plant_fmus, three_mass_model

from rcrid.controllers import experimental_controller

sys.path.insert(0, str(Path(__file__).parent))
from test_cfault import plant_volts  # noqa: E402

TS = 1e-4
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("strict")
    P = plant_volts()
    res = {}
    for name, fbw in (("ca", 20.0), ("cb", 5.0)):
        src = generate_c(discretize(experimental_controller(fbw, P), 1e4, plant=P), name,
                         out / name)
        res[name] = build_controller_fmus(src, out / name)
    res["plant"] = build_plant_fmus(three_mass_model(), out / "plant", step=TS)
    return res


def _md(fmu):
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def _slave(fmu, version):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(fmu)
    cls = FMU2Slave if version == 2 else FMU3Slave
    s = cls(guid=md.guid if version == 2 else md.instantiationToken,
            unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="i")
    s.instantiate()
    return s


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("which", ["ca", "plant"])
def test_dostep_past_stop_time_is_an_error(fmus, version, which):
    from fmpy.fmi1 import FMICallException

    s = _slave(fmus[which][version], version)
    stop = 10 * TS
    if version == 2:
        s.setupExperiment(startTime=0.0, stopTime=stop)
        s.enterInitializationMode()
    else:
        s.enterInitializationMode(startTime=0.0, stopTime=stop)
    s.exitInitializationMode()
    t = 0.0
    for _ in range(10):
        s.doStep(currentCommunicationPoint=t, communicationStepSize=TS)
        t += TS
    with pytest.raises(FMICallException):
        s.doStep(currentCommunicationPoint=t, communicationStepSize=TS)
    s.freeInstance()


@pytest.mark.parametrize("version", [2, 3])
def test_step_size_flag_matches_what_dostep_accepts(fmus, version):
    from fmpy.fmi1 import FMICallException

    for which in ("ca", "plant"):
        md = _md(fmus[which][version])
        cs = md.find("CoSimulation")
        # doStep accepts only integer multiples of the internal step: not variable steps
        assert cs.get("canHandleVariableCommunicationStepSize") == "false"
        s = _slave(fmus[which][version], version)
        if version == 2:
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        else:
            s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        with pytest.raises(FMICallException):
            s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5 * TS)
        s.freeInstance()


def test_output_dependencies_are_declared(fmus):
    for which in ("ca", "plant"):
        md2 = _md(fmus[which][2])
        outs = md2.find("ModelStructure").find("Outputs").findall("Unknown")
        assert outs and all(u.get("dependencies") is not None for u in outs)
        md3 = _md(fmus[which][3])
        outs3 = md3.find("ModelStructure").findall("Output")
        assert outs3 and all(o.get("dependencies") is not None for o in outs3)
        # controller: one sample of delay; three-mass plant: D = 0 -> no direct feedthrough
        assert all(u.get("dependencies") == "" for u in outs)
    # a plant with direct feedthrough lists its inputs
    from rcrid.codegen.plantfmu import PlantModel, plant_fmu_spec

    m = PlantModel(name="ff", A=-np.eye(1), B=np.ones((1, 2)), C=np.ones((2, 1)),
                   D=np.array([[0.0, 0.5], [0.0, 0.0]]), input_names=["a", "b"],
                   output_names=["p", "q"])
    spec = plant_fmu_spec(m, TS)
    y1 = next(v for v in spec.all_variables if v.name == "y1")
    u2 = next(v for v in spec.all_variables if v.name == "u2")
    assert y1.dep_index == str(u2.index) and y1.dep_vr == str(u2.vr)


def _binary(fmu, version):
    with zipfile.ZipFile(fmu) as z:
        name = next(n for n in z.namelist() if n.endswith(".so"))
        return z, name


@pytest.mark.skipif(shutil.which("nm") is None, reason="nm (binutils) not available")
def test_only_fmi_entry_points_are_exported(fmus, tmp_path):
    for which in ("ca", "plant"):
        for v in (2, 3):
            with zipfile.ZipFile(fmus[which][v]) as z:
                name = next(n for n in z.namelist() if n.endswith(".so"))
                lib = tmp_path / f"{which}{v}.so"
                lib.write_bytes(z.read(name))
            res = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True,
                                 text=True, check=True)
            syms = [ln.split()[-1] for ln in res.stdout.splitlines() if ln.strip()]
            assert syms and all(s.startswith(f"fmi{v}") for s in syms), syms


_DRIVER = r"""
import ctypes, json, sys, zipfile, tempfile, os
import numpy as np
from fmpy import simulate_fmu
preload, target = sys.argv[1].split(",") if sys.argv[1] else [], sys.argv[2]
keep = []
for f in preload:
    d = tempfile.mkdtemp()
    with zipfile.ZipFile(f) as z:
        so = next(n for n in z.namelist() if n.endswith(".so"))
        z.extract(so, d)
    keep.append(ctypes.CDLL(os.path.join(d, so), mode=ctypes.RTLD_GLOBAL))
res = simulate_fmu(target, stop_time=0.05, step_size=1e-4, output_interval=1e-4,
                   start_values={"r1": 1e-3}, output=["u1"])
print(json.dumps(np.asarray(res["u1"]).tolist()))
"""


def test_two_fmus_with_rtld_global_give_their_solo_results(fmus, tmp_path):
    drv = tmp_path / "drv.py"
    drv.write_text(_DRIVER)

    def run(preload, target):
        res = subprocess.run([sys.executable, str(drv), ",".join(map(str, preload)),
                              str(target)], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        return np.array(json.loads(res.stdout.strip().splitlines()[-1]))

    for v in (2, 3):
        a, b = fmus["ca"][v], fmus["cb"][v]
        solo_a, solo_b = run([], a), run([], b)
        assert np.max(np.abs(solo_a - solo_b)) > 1e-6  # the two controllers differ
        # both loaded into the global symbol scope first, then each simulated
        np.testing.assert_array_equal(run([a, b, fmus["plant"][v]], b), solo_b)
        np.testing.assert_array_equal(run([b, a, fmus["plant"][v]], a), solo_a)
