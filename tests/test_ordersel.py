"""Order selection (3.24)-(3.25), (7.3)-(7.4) and the fBW sweep with an executor."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from rcrid.controllers import experimental_controller
from rcrid.errors import InputError
from rcrid.frf import FRF, benchmark_grid
from rcrid.ordersel import phi_from_alpha, select_order, sweep_fbw
from rcrid.plants import three_mass
from rcrid.weights import loop_shaping_weights

F = benchmark_grid()[::4]


def test_phi_formula():
    J, g0 = 6.0, 0.5
    phi = phi_from_alpha(J, g0, 2, 4, 0.05)  # printed (7.4)
    assert phi == pytest.approx(0.05 * (6.0 + 1.0) / 2)
    # break-even rule: (7.3) holds with equality exactly when W(nx0) = W(nx1)
    pb = phi_from_alpha(J, g0, 2, 4, 0.05, rule="break_even")
    g1 = g0 - pb * (4 - 2)  # W(4) = W(2)
    assert (1 - 0.05) * (J + 2 * g0) == pytest.approx(J + 2 * g1)
    with pytest.raises(InputError):
        phi_from_alpha(J, g0, 4, 2)
    with pytest.raises(InputError):
        phi_from_alpha(J, g0, 2, 4, alpha=1.5)


def test_select_order_three_mass():
    P = three_mass()
    frf = FRF.from_system(P, F)
    C = experimental_controller(3.5, P)
    w = loop_shaping_weights(3.5, P)
    sel = select_order(frf, C, w, (2, 4, 6), progress_bar=False)
    assert sel.orders == [2, 4, 6]
    assert np.all(np.diff(sel.gamma) <= 0)
    np.testing.assert_allclose(sel.W, sel.gamma + sel.phi * np.array([2, 4, 6]))
    assert sel.selected == sel.orders[int(np.argmin(sel.W))]
    assert sel.phi == pytest.approx(phi_from_alpha(sel.J_o, sel.gamma[0]))
    assert set(sel.model_sets) == {2, 4, 6}
    rows = sel.table()
    assert rows[2]["bound"] == pytest.approx(sel.J_o + 2 * sel.gamma[2])
    assert "selected" in sel.format()
    with pytest.raises(InputError, match="nx0"):
        select_order(frf, C, w, (4, 6), progress_bar=False)


class CountingExecutor:
    """Minimal executor: submit() returns a future-like object (interface check)."""

    def __init__(self):
        self.calls = 0
        self._pool = ThreadPoolExecutor(max_workers=1)

    def submit(self, fn, *args, **kwargs):
        self.calls += 1
        return self._pool.submit(fn, *args, **kwargs)


def test_sweep_with_executor_matches_serial():
    P = three_mass()
    fb = [0.45, 345.0]
    serial = sweep_fbw(fb, P, (2, 4), f_hz=F)
    ex = CountingExecutor()
    par = sweep_fbw(fb, P, (2, 4), f_hz=F, executor=ex)
    assert ex.calls == 2
    for a, b in zip(serial, par, strict=True):
        assert a.fbw_hz == b.fbw_hz
        np.testing.assert_allclose(a.gamma, b.gamma, rtol=1e-10)
        assert a.selected == b.selected
        assert a.model_sets == {}


def test_sweep_on_process_pool():
    """StateSpace does not pickle: sweep_fbw ships (A, B, C, D) to the workers."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1) as ex:
        r = sweep_fbw([3.5], three_mass(), (2, 4), f_hz=F, executor=ex)
    assert r[0].fbw_hz == 3.5 and r[0].selected in (2, 4) and r[0].gamma[1] < r[0].gamma[0]


def test_true_order_fit_on_noisy_sampled_plant_reaches_the_noise_level():
    """At the true order of the sampled (ZOH) plant the optimal fit on data with noise lies
    within d_noise of the noise-free one (triangle inequality, :mod:`rcrid.clexperiment`).
    The fit warm-started from order 6 stalls at its first iterate (the order-6 model,
    gamma 4.5e-3, 30x the noise level): every iterate that fits the resonances better
    fits the noise with a pole C_exp does not stabilize. The returned model must reach
    the noise level, and the order sweep must stay monotone."""
    import control

    from rcrid.clexperiment import weighted_distance

    P = three_mass()
    C = experimental_controller(3.5, P)
    w = loop_shaping_weights(3.5, P)
    f = np.unique(np.round(np.geomspace(0.01, 1000.0, 200) / 0.01)) * 0.01
    Hz = control.frequency_response(control.sample_system(P, 1e-4, "zoh"),
                                    2 * np.pi * f).complex.reshape(-1)
    rng = np.random.default_rng(1)
    Hn = Hz * (1 + 1e-5 * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
               / np.sqrt(2))
    d_noise = float(np.max(weighted_distance(Hn, Hz, C, w, f)))
    kw = dict(progress_bar=False, keep_models=True)
    ref = select_order(FRF(f, Hz), C, w, (2, 4, 6, 8), **kw)
    exp = select_order(FRF(f, Hn), C, w, (2, 4, 6, 8), **kw)
    assert ref.gamma[-1] < 1e-8 and 1e-5 < d_noise < 1e-3  # order 8 fits the sampled plant
    assert np.all(np.diff(exp.gamma) <= 1e-8 * exp.gamma[:-1])  # monotone up to rounding
    for g_exp, g_ref in zip(exp.gamma, ref.gamma, strict=True):
        assert abs(g_exp - g_ref) <= d_noise + 1e-3 * g_ref, (exp.gamma, ref.gamma, d_noise)
    ms = exp.model_sets[8]
    assert ms.fit.accepted and ms.gamma == pytest.approx(ms.fit.gamma, rel=1e-6)
    # warm starts alone (the order sweep without the repeated default starts) stall at the
    # first iterate of order 8, the order-6 model, far above the noise level
    from rcrid.fit import FitOptions

    warm_only = select_order(FRF(f, Hn), C, w, (2, 4, 6, 8),
                             options=FitOptions(cold_start="never"), **kw)
    assert warm_only.model_sets[8].fit.start == "warm"
    assert warm_only.gamma[3] == pytest.approx(warm_only.gamma[2], rel=1e-6)
    assert warm_only.gamma[3] > 10 * d_noise
    with pytest.raises(InputError, match="cold_start"):
        select_order(FRF(f, Hn), C, w, (2, 4), options=FitOptions(cold_start="yes"), **kw)
