"""Generated C core: warnings, API/header, back-to-back vs Python, faults, anti-windup, ASan."""

import dataclasses
import os
import re
import shutil
import subprocess

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from rcrid.codegen.cbinding import CController, compile_shared
from rcrid.codegen.csource import GCC_FLAGS, generate_c
from rcrid.codegen.discretize import discretize
from rcrid.codegen.realization import realize, roundoff_error_bound

from rcrid import __version__
from rcrid.controllers import experimental_controller
from rcrid.errors import InputError
from rcrid.plants import three_mass

FS = 1e4
TS = 1 / FS
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


def plant_volts():
    P = three_mass()
    return control.ss(P.A, 10.0 * P.B, P.C, P.D)  # 10 N/V


def mimo_controller(seed=5, n=6, m=2, p=3):
    rng = np.random.default_rng(seed)
    A = -np.diag(rng.uniform(5, 3000, n)) + 20 * rng.standard_normal((n, n))
    A[0, :] = 0.0  # one integrator
    return control.ss(A, rng.standard_normal((n, m)), 0.5 * rng.standard_normal((p, n)),
                      0.1 * rng.standard_normal((p, m)))


@pytest.fixture(scope="module")
def d045():
    P = plant_volts()
    return discretize(experimental_controller(0.45, P), FS, plant=P)


@pytest.fixture(scope="module")
def d345():
    P = plant_volts()
    return discretize(experimental_controller(345.0, P), FS, plant=P)


@pytest.fixture(scope="module")
def siso(tmp_path_factory, d045):
    out = tmp_path_factory.mktemp("siso")
    # a wide plausibility limit: these tests drive the linear path with large errors
    src = generate_c(d045, "cexp", out, study_hash="abc123", input_names=["x1"],
                     output_names=["F_cmd"], max_error=1e4)
    return src, CController(src)


@pytest.fixture(scope="module")
def mimo(tmp_path_factory):
    out = tmp_path_factory.mktemp("mimo")
    d = discretize(mimo_controller(), FS, prewarp_hz=100.0)
    src = generate_c(d, "mimo", out, u_min=[-10, -5, -1], u_max=[10, 5, 2], max_error=1e4)
    return src, CController(src)


def _gcc(args, **kw):
    return subprocess.run(["gcc", *args], capture_output=True, text=True, **kw)


@pytest.mark.parametrize("precision", ["double", "float32"])
def test_compiles_with_strict_flags(tmp_path, d045, precision):
    for name, dc in (("a", d045), ("b", discretize(mimo_controller(), FS, prewarp_hz=100.0)),
                     ("g", discretize(control.ss([], [], [], [[2.0, -1.0]]), FS))):
        src = generate_c(dc, name, tmp_path, precision=precision)
        res = _gcc([*GCC_FLAGS, "-c", str(src.source), "-o", str(tmp_path / f"{name}.o")])
        assert res.returncode == 0, res.stderr
        assert res.stderr == ""
        # the header alone is valid C99 too (and C++-safe guards exist)
        hdr = tmp_path / f"{name}_hdr.c"
        hdr.write_text(f'#include "{name}.h"\nint main(void) {{ {name}_t c; {name}_init(&c);'
                       " return 0; }\n")
        res = _gcc([*GCC_FLAGS, "-fsyntax-only", "-I", str(tmp_path), str(hdr)])
        assert res.returncode == 0, res.stderr


def test_header_documents_api(siso):
    src, _ = siso
    h = src.header.read_text()
    for s in ("Ts = 0.0001 s", "fs = 10000 Hz", "Study hash      : abc123",
              f"rcrid {__version__}", "e[i] = r[i] - y[i]", "r[0], y[0] : x1 [m]",
              "u[0]       : F_cmd [V], limits [-10.0, 10.0], safe value 0.0",
              "Tustin, prewarped at 0.3825", "typedef struct cexp_s cexp_t;",
              "cexp_NUM_REF 1u", "cexp_NUM_MEAS 1u", "#include <stdint.h>",
              "cexp_NUM_ACT 1u", "cexp_NUM_STATES 3u", "#define cexp_TS (0.0001)",
              "extern const cexp_real_t cexp_U_MIN[cexp_NUM_ACT];", "uint8_t saturated[",
              "uint32_t fault;", "uint32_t latched;", "void cexp_init(cexp_t *c);",
              "void cexp_reset(cexp_t *c);", "cexp_FAULT_HOLD 10u",
              "typedef double cexp_real_t;"):
        assert s in h, s
    assert re.search(r"void cexp_step\(cexp_t \*c, const cexp_real_t r\[cexp_NUM_REF\],\s*"
                     r"const cexp_real_t y\[cexp_NUM_MEAS\], cexp_real_t u\[cexp_NUM_ACT\],"
                     r"\s*cexp_status_t \*st\);", h)
    # no platform-dependent integer widths anywhere in the generated code
    for text in (h, src.source.read_text(), src.core.read_text()):
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        assert not re.search(r"\b(long|short|int|unsigned|signed|char)\b", code), code
    c = src.source.read_text()
    assert "static const rc_real_t rc_AT[RC_NX_DIM][RC_NX_DIM]" in c
    assert '#include "rcrid_ctrl_core.h"' in c
    assert "malloc" not in c and "#include <math.h>" not in c


def test_purity_no_mutable_globals_no_calls(tmp_path, d045):
    src = generate_c(d045, "pure", tmp_path)
    obj = tmp_path / "pure.o"
    assert _gcc([*GCC_FLAGS, "-c", str(src.source), "-o", str(obj)]).returncode == 0
    nm = subprocess.run(["nm", str(obj)], capture_output=True, text=True).stdout
    kinds = {line.split()[-2] for line in nm.splitlines() if len(line.split()) >= 2}
    assert not kinds & set("BbDdCGgSs"), nm  # no writable data / bss / common symbols
    und = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True).stdout
    assert und.strip() == "", und  # no heap, no libm, no external calls at all
    if shutil.which("objdump"):
        dis = subprocess.run(["objdump", "-d", str(obj)], capture_output=True, text=True).stdout
        calls = re.findall(r"\scall\s+\w+\s+<([^>]+)>", dis)
        assert set(calls) <= {"pure_reset"}, calls  # no recursion: step calls nothing


def test_back_to_back_1e5_steps_double(siso, d045):
    src, cc = siso
    ref = src.realization.stepper()
    rng = np.random.default_rng(11)
    N = 100_000
    # errors of a few mm with slow drift: the controller (k_c ~ 0.7 V/m) saturates sometimes
    r = np.cumsum(rng.standard_normal((N, 1)), axis=0) * 0.2 + rng.standard_normal((N, 1))
    y = rng.standard_normal((N, 1)) * 0.5
    cc.reset()
    U, S, Fc = cc.run(r, y)
    U2, S2, F2 = ref.simulate(r, y)
    assert np.all(Fc == 0) and np.all(F2 == 0)
    assert 0 < S.mean() < 0.9  # the anti-windup path is exercised
    rel = np.max(np.abs(U - U2)) / np.max(np.abs(U2))
    assert rel <= 1e-12, rel
    print(f"back-to-back 1e5 steps: max rel diff {rel:.3g}, "
          f"bitwise equal steps {np.mean(U == U2):.4f}, saturated {S.mean():.3f}")
    np.testing.assert_array_equal(S, S2)


def notch_controller():
    """C_exp (3.5 Hz) times a notch at 12 Hz: complex poles -> a 2x2 Schur block."""
    P = plant_volts()
    w = 2 * np.pi * 12.0
    s = control.tf("s")
    notch = (s**2 + 2 * 0.02 * w * s + w**2) / (s**2 + 2 * 0.3 * w * s + w**2)
    return control.series(experimental_controller(3.5, P), control.ss(notch))


@pytest.mark.parametrize("precision", ["double", "float32"])
def test_back_to_back_complex_poles(tmp_path, precision):
    d = discretize(notch_controller(), FS, prewarp_hz=3.0)
    src = generate_c(d, "notch", tmp_path, precision=precision, u_min=-0.05, u_max=0.05)
    real = src.realization
    assert np.any(real.row_start < np.arange(real.nstates))  # has a 2x2 block
    cc = CController(src)
    rng = np.random.default_rng(17)
    r = np.cumsum(rng.standard_normal((20_000, 1)), axis=0) * 1e-4
    U, S, Fc = cc.run(r, np.zeros_like(r))
    U2, S2, F2 = real.stepper().simulate(r, np.zeros_like(r))
    assert S.any() and not Fc.any()
    if precision == "double":
        assert np.max(np.abs(U - U2)) <= 1e-12 * np.max(np.abs(U2))
    else:  # float32 arithmetic vs the exact reference, saturating: loose agreement
        assert np.max(np.abs(U - U2)) <= 1e-3 * np.max(np.abs(U2))


def test_back_to_back_mimo(mimo):
    src, cc = mimo
    ref = src.realization.stepper()
    rng = np.random.default_rng(12)
    N = 20_000
    r = rng.standard_normal((N, 2)) * 3
    y = rng.standard_normal((N, 2))
    cc.reset()
    U, S, Fc = cc.run(r, y)
    U2, S2, F2 = ref.simulate(r, y)
    np.testing.assert_array_equal(Fc, F2)
    assert S.any()
    assert np.max(np.abs(U - U2)) <= 1e-12 * np.max(np.abs(U2))


def test_instances_coexist(mimo):
    _, cc = mimo
    a, b = cc.spawn(), cc.spawn()
    rng = np.random.default_rng(13)
    ra, rb = rng.standard_normal((500, 2)), 5 * rng.standard_normal((500, 2))
    z = np.zeros(2)
    ua = np.array([a.step(ra[k], z)[0] for k in range(500)])
    # interleave b with a fresh a: must not disturb each other
    a.reset()
    ua2, ub = [], []
    for k in range(500):
        ua2.append(a.step(ra[k], z)[0])
        ub.append(b.step(rb[k], z)[0])
    np.testing.assert_array_equal(np.array(ua2), ua)
    c = cc.spawn()
    ub_alone = c.run(rb, np.zeros_like(rb))[0]
    np.testing.assert_array_equal(np.array(ub), ub_alone)


SPECIAL = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e308, -1e308, 0.0, 1e-300]
ELEM = st.one_of(
    st.sampled_from(SPECIAL),
    st.floats(-0.05, 0.05),
    st.floats(-20.0, 20.0),
    st.floats(allow_nan=True, allow_infinity=True),
)
BATCH = 200
N_EXAMPLES = 60  # 60 * 200 = 12 000 input vectors per controller


@settings(max_examples=N_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_hypothesis_outputs_finite_and_within_limits(siso, mimo, data):
    for src, cc in (siso, mimo):
        m = cc.nmeas
        r = data.draw(hnp.arrays(float, (BATCH, m), elements=ELEM))
        y = data.draw(hnp.arrays(float, (BATCH, m), elements=ELEM))
        cc.reset()
        U, S, Fc = cc.run(r, y)
        assert np.all(np.isfinite(U))
        assert np.all(U >= cc.u_min) and np.all(U <= cc.u_max)
        bad = ~(np.isfinite(r) & np.isfinite(y)).all(axis=1)
        assert np.all(Fc[bad] & 1)  # every non-finite input flagged
        assert not S[Fc != 0].any()
        # same semantics as the Python reference, sample by sample
        U2, S2, F2 = src.realization.stepper().simulate(r, y)
        np.testing.assert_array_equal(Fc, F2)
        np.testing.assert_array_equal(S, S2)
        np.testing.assert_allclose(U, U2, rtol=1e-12, atol=1e-12 * np.max(cc.u_max))


def test_fault_holds_output_and_state(siso):
    src, cc = siso
    rng = np.random.default_rng(14)
    r = rng.standard_normal((300, 1)) * 0.1
    y = np.zeros((300, 1))
    cc.reset()
    clean, _, _ = cc.run(r, y)
    r_bad = np.insert(r, 150, [[np.nan]], axis=0)
    y_bad = np.insert(y, 150, [[0.0]], axis=0)
    cc.reset()
    U, S, Fc = cc.run(r_bad, y_bad)
    assert Fc[150] == 1 and np.all(np.delete(Fc, 150) == 0)
    assert U[150, 0] == U[149, 0]  # held
    np.testing.assert_array_equal(np.delete(U, 150, axis=0), clean)  # state untouched
    u, stt = cc.step([0.0], [np.inf])
    assert stt.fault == 1 and np.isfinite(u).all()


def _closed_loop(step, N=1000, T=0.007, amp=1e-3):
    """Three-mass plant (ZOH, V in), one sample of computational delay, 1 mm move."""
    Pd = control.c2d(plant_volts(), TS, "zoh")
    Ad, Bd, Cd = (np.asarray(M, float) for M in (Pd.A, Pd.B, Pd.C))
    t = np.arange(N) * TS
    ref = np.where(t < T, amp * (t / T - np.sin(2 * np.pi * t / T) / (2 * np.pi)), amp)
    xp = np.zeros(6)
    ua = 0.0
    Y, U = np.empty(N), np.empty(N)
    for k in range(N):
        y = float(Cd[0] @ xp)
        u = step([ref[k]], [y])
        xp = Ad @ xp + Bd[:, 0] * ua
        ua = float(u[0])
        Y[k], U[k] = y, ua
    return Y, U


def test_antiwindup_recovers_without_naive_overshoot(tmp_path, d345):
    """345 Hz C_exp, 1 mm jerk-limited move in 7 ms: needs ~2x the +-10 V range."""
    aw = CController(generate_c(d345, "aw", tmp_path))
    naive = CController(generate_c(d345, "naive", tmp_path, antiwindup="none"))
    lin = realize(d345, u_min=-1e6, u_max=1e6).stepper()
    Yl, Ul = _closed_loop(lambda r, y: lin.step(r, y)[0])
    Ya, Ua = _closed_loop(lambda r, y: aw.step(r, y)[0])
    Yn, Un = _closed_loop(lambda r, y: naive.step(r, y)[0])
    amp = 1e-3
    assert np.max(np.abs(Ul)) > 15  # the linear loop would need more than 10 V
    ov = {k: (np.max(Y) - amp) / amp for k, Y in (("lin", Yl), ("aw", Ya), ("naive", Yn))}
    sat_a = np.mean(np.abs(Ua) >= 10 - 1e-9)
    sat_n = np.mean(np.abs(Un) >= 10 - 1e-9)
    # naive clamp: the integrator winds up, huge overshoot, stays saturated (limit cycle)
    assert ov["naive"] > 2.0 and sat_n > 0.5
    # anti-windup: saturates briefly, small overshoot, settles
    assert 0 < sat_a < 0.1
    assert ov["aw"] < 0.2 * ov["naive"]  # the settling criterion: tests/test_antiwindup.py
    assert np.max(np.abs(Ya[-200:] - amp)) < 5e-3 * amp
    # the C code and the Python reference agree in the saturating loop too
    ref = aw.spawn()
    pref = realize(d345).stepper()
    Yc, _ = _closed_loop(lambda r, y: ref.step(r, y)[0])
    Yp, _ = _closed_loop(lambda r, y: pref.step(r, y)[0])
    assert np.max(np.abs(Yc - Yp)) <= 1e-12 * amp


@pytest.mark.parametrize("case", ["d045", "mimo"])
def test_float32_error_bound_holds(tmp_path, d045, case):
    if case == "d045":
        d, m = d045, 1
        scale = 1e-3
    else:
        d, m = discretize(mimo_controller(), FS, prewarp_hz=100.0), 2
        scale = 1.0
    src = generate_c(d, "f32", tmp_path, precision="float32", u_min=-1e9, u_max=1e9,
                     max_error=1e3)
    cc = CController(src)
    rng = np.random.default_rng(15)
    N = 20_000 if case == "d045" else 8_000
    e = scale * (rng.standard_normal((N, m)) + np.sin(np.arange(N) * 2e-3)[:, None])
    U32, S, Fc = cc.run(e, np.zeros_like(e))
    assert not S.any() and not Fc.any()
    bound, Uex = roundoff_error_bound(src.realization, e)
    err = np.abs(U32 - Uex)
    assert np.all(err <= bound), np.max(err / bound)
    # the bound is informative, not vacuous
    assert np.max(bound) < 5e-3 * np.max(np.abs(Uex))
    print(f"float32 {case}: max err {np.max(err):.3g}, max bound {np.max(bound):.3g}, "
          f"max |u| {np.max(np.abs(Uex)):.3g}")
    assert np.max(err) > 0  # float32 really differs from the double reference
    # and the double build is far inside its own (much smaller) bound
    srcd = generate_c(d, "f64", tmp_path, precision="double", u_min=-1e9, u_max=1e9,
                      max_error=1e3)
    U64 = CController(srcd).run(e, np.zeros_like(e))[0]
    bd, Uexd = roundoff_error_bound(srcd.realization, e)
    assert np.all(np.abs(U64 - Uexd) <= bd)


DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include <float.h>
#include "san.h"

static san_real_t lcg(unsigned long *s)
{
    *s = *s * 6364136223846793005UL + 1442695040888963407UL;
    return (san_real_t)(((double)(*s >> 11) / 9007199254740992.0) * 2.0 - 1.0);
}

int main(void)
{
    static const san_real_t special[] = {0.0f, 1e30f, -1e30f, FLT_MAX, -FLT_MAX, 1e-40f, 5.0f};
    san_t inst[3];
    san_t garbage;
    san_status_t st;
    san_real_t r[san_NUM_REF], y[san_NUM_MEAS], u[san_NUM_ACT];
    unsigned long s = 12345UL;
    san_real_t inf = (san_real_t)(FLT_MAX * 2.0f);
    long k;
    unsigned int i, j;
    int bad = 0;
    for (j = 0; j < 3; ++j) {
        san_init(&inst[j]);
    }
    for (k = 0; k < 60000; ++k) {
        for (i = 0; i < san_NUM_MEAS; ++i) {
            r[i] = lcg(&s) * 3.0;
            y[i] = lcg(&s);
            if (k % 97 == 0) r[i] = inf - inf;           /* NaN */
            if (k % 101 == 0) y[i] = (k % 2) ? inf : -inf;
            if (k % 89 == 0) r[i] = special[k % 7];
        }
        j = (unsigned int)(k % 3);
        san_step(&inst[j], r, y, u, (k % 5 == 0) ? NULL : &st);
        for (i = 0; i < san_NUM_ACT; ++i) {
            if (!(u[i] >= san_U_MIN[i] && u[i] <= san_U_MAX[i])) bad = 1;
        }
    }
    san_step(NULL, r, y, u, &st);                       /* invalid arguments */
    if (st.fault != san_FAULT_ARG) bad = 1;
    for (i = 0; i < san_NUM_ACT; ++i) {
        if (u[i] != san_U_SAFE[i]) bad = 1;
    }
    memset(&garbage, 0x5a, sizeof(garbage));            /* never initialized */
    san_step(&garbage, r, y, u, &st);
    if (st.fault != (san_FAULT_ARG | san_FAULT_UNINIT) || !st.safe) bad = 1;
    for (i = 0; i < san_NUM_ACT; ++i) {
        if (u[i] != san_U_SAFE[i]) bad = 1;
    }
    san_step(&inst[0], NULL, y, u, &st);
    if (!(st.fault & san_FAULT_ARG)) bad = 1;
    san_step(&inst[0], r, y, NULL, &st);
    san_reset(NULL);
    san_init(NULL);
    printf("%s\n", bad ? "BAD" : "OK");
    return bad;
}
"""


def test_sanitizers_clean(tmp_path, mimo):
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    if _gcc(["-fsanitize=address,undefined", str(probe), "-o",
             str(tmp_path / "probe")]).returncode != 0:
        pytest.skip("gcc sanitizer runtime (libasan/libubsan) not available")
    d = discretize(mimo_controller(), FS, prewarp_hz=100.0)
    for prec in ("double", "float32"):
        src = generate_c(d, "san", tmp_path / prec, precision=prec, u_min=-3, u_max=[1, 2, 3])
        drv = tmp_path / prec / "driver.c"
        drv.write_text(DRIVER)
        exe = tmp_path / prec / "driver"
        res = _gcc([*GCC_FLAGS[:-1], "-O1", "-g",
                    "-fsanitize=address,undefined,float-cast-overflow",
                    "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
                    "-I", str(src.source.parent), str(src.source), str(drv), "-o", str(exe)])
        assert res.returncode == 0, res.stderr
        env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0",
                   UBSAN_OPTIONS="print_stacktrace=1")
        run = subprocess.run([str(exe)], capture_output=True, text=True, env=env, timeout=120)
        assert run.returncode == 0, run.stdout + run.stderr
        assert run.stdout.strip() == "OK"
        assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr


def test_generate_c_bad_inputs(tmp_path, d045):
    with pytest.raises(InputError, match="C identifier"):
        generate_c(d045, "2bad", tmp_path)
    with pytest.raises(InputError, match="C identifier"):
        generate_c(d045, "static", tmp_path)
    with pytest.raises(InputError, match="discretize"):
        generate_c(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), "c", tmp_path)
    with pytest.raises(InputError):
        generate_c(np.eye(2), "c", tmp_path)
    with pytest.raises(InputError):
        compile_shared(tmp_path / "missing.c")


def test_accepts_discrete_statespace_and_unpacks(tmp_path, d045):
    h, c = generate_c(d045.to_statespace(), "fromss", tmp_path)
    assert h.name == "fromss.h" and c.name == "fromss.c"
    cc = CController(c)
    ref = realize(d045).stepper()
    rng = np.random.default_rng(16)
    r = rng.standard_normal((2000, 1))
    U = cc.run(r, np.zeros_like(r))[0]
    U2 = ref.simulate(r, np.zeros_like(r))[0]
    # via (Phi - I)/Ts a few digits are lost, but the controller is the same
    assert np.max(np.abs(U - U2)) < 1e-6 * np.max(np.abs(U2))


def _block_controller(n, seed):
    """Stable SISO controller of order n with complex pole pairs where they fit (so 2x2
    Schur blocks straddle the four-state blocks of the C step) and one integrator."""
    rng = np.random.default_rng(seed)
    A = np.zeros((n, n))
    i = 1
    while i < n:
        if i + 1 < n:
            w, z = 2 * np.pi * rng.uniform(5, 500), rng.uniform(0.05, 0.7)
            A[i:i + 2, i:i + 2] = [[-z * w, w], [-w, -z * w]]
            i += 2
        else:
            A[i, i] = -2 * np.pi * rng.uniform(5, 500)
            i += 1
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return control.ss(Q @ A @ Q.T, rng.standard_normal((n, 1)) * 50,
                      rng.standard_normal((1, n)), [[0.1]])


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6, 7, 9])
def test_state_blocks_and_padding_are_bit_exact(tmp_path, n):
    # the step updates four states at a time over state arrays padded to a multiple of 4;
    # every order mod 4, 2x2 blocks across the block boundaries, saturation (L du terms)
    from rcrid.codegen.csource import state_dim

    d = discretize(_block_controller(n, seed=40 + n), FS, prewarp_hz=20.0)
    rng = np.random.default_rng(n)
    r = np.cumsum(rng.standard_normal((5000, 1)), axis=0) * 1e-2
    # limits at half the unsaturated peak: the loop saturates part of the time
    lin = realize(d, u_min=-1e6, u_max=1e6, max_error=1e4).stepper()
    lim = 0.5 * float(np.max(np.abs(lin.simulate(r, np.zeros_like(r))[0])))
    src = generate_c(d, f"blk{n}", tmp_path, u_min=-lim, u_max=lim, max_error=1e4)
    assert f"blk{n}_NUM_STATES_DIM {state_dim(n)}u" in src.header.read_text()
    assert state_dim(n) % 4 == 0 and state_dim(n) >= max(n, 4)
    cc = CController(src)
    U, S, Fc = cc.run(r, np.zeros_like(r))
    U2, S2, F2 = src.realization.stepper().simulate(r, np.zeros_like(r))
    assert 0.01 < S.mean() < 0.99 and not Fc.any(), S.mean()
    np.testing.assert_array_equal(S, S2)
    np.testing.assert_array_equal(U, U2)  # same operation order: the same bits


def test_refuses_a_realization_that_is_not_quasi_triangular(tmp_path, d045):
    # the C step skips the columns left of k - 1 in row k of A: they must be zero
    from rcrid.errors import CodegenError

    real = realize(d045)
    A = real.A.copy()
    A[-1, 0] = 1e-3
    bad = dataclasses.replace(real, A=A)
    with pytest.raises(CodegenError, match="quasi-triangular"):
        generate_c(bad, "bad", tmp_path)
