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
