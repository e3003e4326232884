"""Anti-windup of the generated C core on saturating moves: no wrong-way excursion beyond 1 %
of the move, and settling within 1.5x the unsaturated settling time plus the time the
actuator spends at its limit (three-mass plant, +-10 V, 10 N/V, one sample of delay)."""

import shutil
import sys
from pathlib import Path

import control
import numpy as np
import pytest
from rcrid.codegen.cbinding import CController
from rcrid.codegen.csource import generate_c
from rcrid.codegen.discretize import discretize
from rcrid.codegen.realization import AW_CORNER_BELOW_CROSSOVER, realize

from rcrid.controllers import experimental_controller
from rcrid.ctrlio import load_controller

sys.path.insert(0, str(Path(__file__).parent))
from test_cfault import plant_volts  # noqa: E402

FS = 1e4
TS = 1 / FS
DATA = Path(__file__).parent / "data"
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")


def _move(step, N, amp, T):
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


def _settling_time(Y, amp, tol=0.02):
    out = np.flatnonzero(np.abs(Y - amp) > tol * abs(amp))
    return (out[-1] + 1) * TS if out.size else 0.0


CASES = {
    # the controller synthesized by the shipped demo study (8 states), 0.2 m in 10 ms:
    # with the corner at crossover it first ran 75 mm the wrong way
    "demo_crp_0.2m": (lambda P: load_controller(DATA / "three_mass_3p5hz_crp.npz")[0],
                      0.2, 0.01, 30000),
    # C_exp at 345 Hz, 1 mm in 7 ms (about twice the +-10 V range)
    "cexp345_1mm": (lambda P: experimental_controller(345.0, P), 1e-3, 0.007, 3000),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_saturating_move_no_wrong_way_and_settles(tmp_path, case):
    make, amp, T, N = CASES[case]
    P = plant_volts()
    d = discretize(make(P), FS, plant=P)
    lin = realize(d, u_min=-1e9, u_max=1e9, antiwindup="none", max_error=10.0).stepper()
    Yl, Ul = _move(lambda r, y: lin.step(r, y)[0], N, amp, T)
    assert np.max(np.abs(Ul)) > 10  # the move really needs more than the actuator range
    aw = CController(generate_c(d, "aw", tmp_path / "aw", max_error=10.0))
    clamp = CController(generate_c(d, "clamp", tmp_path / "cl", antiwindup="none",
                                   max_error=10.0))
    Ya, Ua = _move(lambda r, y: aw.step(r, y)[0], N, amp, T)
    Yc, Uc = _move(lambda r, y: clamp.step(r, y)[0], N, amp, T)
    t_lin = _settling_time(Yl, amp)
    t_limit = np.count_nonzero(np.abs(Ua) >= 10.0) * TS
    t_aw = _settling_time(Ya, amp)
    wrong = max(0.0, -float(np.min(Ya))) / amp
    print(f"{case}: wrong-way {100 * wrong:.2f} %, settling {t_aw:.4f} s (bound "
          f"{1.5 * t_lin + t_limit:.4f} s = 1.5 x {t_lin:.4f} + {t_limit:.4f}), plain clamp "
          f"{_settling_time(Yc, amp):.4f} s")
    assert t_limit > 0
    assert wrong <= 0.01
    assert t_aw <= 1.5 * t_lin + t_limit
    assert t_aw <= _settling_time(Yc, amp)  # at least as good as a plain clamp


def test_default_corner_is_below_crossover():
    P = plant_volts()
    d = discretize(experimental_controller(3.5, P), FS, plant=P)
    r = realize(d)
    assert r.info["aw_hz"] == pytest.approx(d.prewarp_hz / AW_CORNER_BELOW_CROSSOVER)
