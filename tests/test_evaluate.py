"""Evaluation figures and the Theorem 1-2 bounds (3.21), (3.23) on the three-mass cases."""

from __future__ import annotations

import numpy as np
import pytest
from _synthesis_cases import CASES, case, identified_case

from rcrid.evaluate import evaluate_controller, theorem_checks


@pytest.mark.parametrize("source", ["identified", "exact-model"])
@pytest.mark.parametrize("fbw", CASES)
def test_theorem_bounds_hold_for_cexp(fbw, source):
    c = identified_case(fbw) if source == "identified" else case(fbw)
    ev = evaluate_controller(c["C"], c["Po"], c["Ph"], c["gp"], c["W"], c["f"], name="C_exp")
    assert ev.stable_Po and np.all(ev.poles_Po.real < 0)
    assert ev.rel_gap <= 1e-4
    # J_WC >= J(P_hat) on the grid (Delta = 0 is in the set) and >= J(Po, C) (Po in the set)
    assert ev.J_WC >= ev.J_Phat_grid * (1 - 1e-9)
    assert ev.J_WC >= ev.J_Po_grid * (1 - 1e-9)
    th = theorem_checks(ev, c["ms"].gamma)
    assert th.holds_321 and th.holds_323
    assert 0 < th.tight_321 <= 1 + 1e-9 and 0 < th.tight_323 <= 1 + 1e-9
    # bandwidth of C_exp on Po: crossover at 0.85 fBW by construction
    np.testing.assert_allclose(ev.bandwidth_hz[0], 0.85 * fbw, rtol=2e-2)
