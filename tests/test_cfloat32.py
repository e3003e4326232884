"""Real single precision: one name ("float32") everywhere, float-only arithmetic on a
single-precision FPU (cross-compiled for a Cortex-M4F), and an integrator that keeps its
rate in float32 thanks to the compensated state sum."""

import importlib.util
import shutil
import subprocess
import sys

import numpy as np
import pytest
from rcrid.codegen.cbinding import CController, compile_shared
from rcrid.codegen.csource import generate_c
from rcrid.codegen.discretize import discretize

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from test_cfault import _loop, plant_volts  # noqa: E402

FS = 1e4
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")
M4F = ["-target", "thumb-freestanding-eabihf", "-mcpu=cortex_m4+vfp4d16sp", "-mfloat-abi=hard",
       "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wdouble-promotion", "-Werror", "-O2",
       "-fno-unwind-tables", "-fno-asynchronous-unwind-tables"]


@pytest.fixture(scope="module")
def d20():
    P = plant_volts()
    return discretize(experimental_controller(20.0, P), FS, plant=P)


def _undefined(obj):
    res = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    return {line.split()[-1] for line in res.stdout.splitlines() if line.strip()}


@pytest.mark.skipif(importlib.util.find_spec("ziglang") is None,
                    reason="the ziglang wheel (clang cross-compiler) is not installed")
@pytest.mark.skipif(shutil.which("nm") is None, reason="nm (binutils) not available")
def test_float32_core_uses_only_the_single_precision_fpu(tmp_path, d20):
    """Cross-built for a Cortex-M4F with -Wdouble-promotion -Werror: the float32 core calls
    no function at all (every operation is a single-precision FPU instruction), while the
    double build of the same controller needs the software-double routines."""
    objs = {}
    for prec in ("float32", "double"):
        src = generate_c(d20, f"m4_{prec}", tmp_path / prec, precision=prec)
        obj = tmp_path / f"{prec}.o"
        flags = M4F if prec == "float32" else [f for f in M4F if f != "-Wdouble-promotion"]
        res = subprocess.run([sys.executable, "-m", "ziglang", "cc", *flags, "-c",
                              str(src.source), "-o", str(obj)], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        objs[prec] = _undefined(obj)
    assert objs["float32"] == set(), objs["float32"]
    assert any(s.startswith("__aeabi_d") for s in objs["double"]), objs["double"]


def _uncompensated(src, outdir):
    """The same controller with the error feedback of the state sum removed (the control
    experiment: what the integrator does without compensation)."""
    core = src.core.read_text()
    patched = core.replace("d = (rc_ts * xn[i]) + c->xc[i];", "d = rc_ts * xn[i];")
    assert patched != core
    outdir.mkdir()
    for p in (src.header, src.source):
        shutil.copy(p, outdir / p.name)
    (outdir / src.core.name).write_text(patched)
    return CController(compile_shared(outdir / src.source.name, outdir=outdir))


def _integration_rate(cc, e):
    """Wind the integrator up to >= 3 V, let the fast modes settle, then feed a constant
    error ``e``: the output slope in V/s over the second half of 2 s."""
    cc.reset()
    u = 0.0
    while abs(u) < 3:
        u = cc.run(np.full((1000, 1), 1e-3), np.zeros((1000, 1)))[0][-1, 0]
    cc.run(np.zeros((20000, 1)), np.zeros((20000, 1)))
    U = cc.run(np.full((20000, 1), e), np.zeros((20000, 1)))[0][:, 0]
    return U[-1] - U[10000]


@pytest.mark.parametrize("e", [1e-9, 1e-6])
def test_float32_integrator_keeps_its_rate(tmp_path, d20, e):
    ref = CController(generate_c(d20, "rd", tmp_path / "d", precision="double"))
    src = generate_c(d20, "rf", tmp_path / "f", precision="float32")
    rate64 = _integration_rate(ref, e)
    rate32 = _integration_rate(CController(src), e)
    rate_nc = _integration_rate(_uncompensated(src, tmp_path / "nc"), e)
    print(f"e = {e:g}: rate float32 / double = {rate32 / rate64:.4f}, "
          f"without compensation {rate_nc / rate64:.4f}")
    assert abs(rate32 / rate64 - 1) < 0.1
    if e == 1e-9:  # the uncompensated sum stalls: the test can tell the two apart
        assert abs(rate_nc / rate64) < 0.5


def test_float32_disturbance_rejection_within_2x_of_double(tmp_path, d20):
    """Closed loop, 10 N step disturbance at the plant input: the final error of the float32
    controller is within 2x that of the double one."""
    fin = {}
    for prec in ("double", "float32"):
        cc = CController(generate_c(d20, f"dist_{prec}", tmp_path / prec, precision=prec))
        Y, U, F = _loop(cc, N=30000, amp=0.0, d_N=10.0)
        assert not F.any()
        fin[prec] = float(np.mean(np.abs(Y[-1000:])))
    print(f"final |error| double {fin['double']:.3g} m, float32 {fin['float32']:.3g} m")
    assert fin["float32"] <= 2 * fin["double"]


def test_precision_has_one_name(tmp_path, d20):
    with pytest.raises(InputError, match="float32"):
        generate_c(d20, "x", tmp_path, precision="single")
    src = generate_c(d20, "x", tmp_path, precision="float32")
    h = src.header.read_text()
    assert "typedef float x_real_t;" in h and "Arithmetic     : float32" in h
    assert "f," in src.source.read_text()  # float literals


def test_codegen_cli_precision_option(tmp_path):
    from rcrid.ctrlio import save_controller

    P = plant_volts()
    path = save_controller(tmp_path / "c.npz", experimental_controller(20.0, P))
    for prec, typ in (("float32", "float"), ("double", "double")):
        res = subprocess.run([sys.executable, "-m", "rcrid", "codegen", str(path), "--out",
                              str(tmp_path / prec), "--fmi", "2", "--precision", prec,
                              "--prewarp", "20"], capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        assert f"typedef {typ} c_real_t;" in (tmp_path / prec / "c.h").read_text()
    res = subprocess.run([sys.executable, "-m", "rcrid", "codegen", str(path), "--out",
                          str(tmp_path / "s"), "--precision", "single"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "float32" in res.stderr


def test_study_precision_reaches_the_generated_code(tmp_path):
    from rcrid.cases import setup_for_study
    from rcrid.study import loads_study

    s = loads_study('[plant]\nkind = "three_mass"\n[design]\nfbw_hz = 20.0\n'
                    '[deploy]\nprecision = "float32"\n')
    setup = setup_for_study(s, tmp_path, versions=(2,))
    assert setup.realization.precision == "float32"
    h = (tmp_path / "controller" / "ctrl.h").read_text()
    assert "_real_t;" in h and "typedef float " in h
    assert f"Study hash      : {s.hash()}" in h
