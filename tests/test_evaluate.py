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


@pytest.mark.parametrize("fbw", CASES)
def test_worst_case_is_a_supremum_over_all_frequencies(fbw):
    """J_WC >= the exact J(P_hat, C) (Delta = 0 is in the set), also when the exact norm
    peaks below the identification grid (0.45 Hz: the plateau towards DC); the grid-only
    value misses it there. Theorem 1 (3.21) still holds with the extended grid."""
    from rcrid.evaluate import worst_case

    c = identified_case(fbw)
    ev = evaluate_controller(c["C"], c["Po"], c["Ph"], c["gp"], c["W"], c["f"], name="C_exp")
    assert ev.J_WC >= ev.J_Phat * (1 - 1e-6)
    assert ev.J_WC <= ev.J_Phat + c["ms"].gamma + 1e-9
    grid_only = worst_case(c["gp"], c["Cs"], c["f"], extend_decades=0).peak_upper
    assert grid_only <= ev.J_WC * (1 + 1e-9)
    if fbw == 0.45:
        assert grid_only < ev.J_Phat - 0.1  # 6.52 on the grid against 6.66 near DC


def test_worst_case_uses_an_accurate_closed_loop_at_low_frequency():
    """For C_exp the uncertainty-to-uncertainty block of M is 0 (dual-Youla, Q = 0). The
    state-space closed loop keeps it at rounding level four decades below the grid, where
    the frequency-domain LFT of G(jw) and Cs(jw) has lost digits (345 Hz case)."""
    from rcrid.frf import ss_freqresp
    from rcrid.genplant import ss_data

    c = identified_case(345.0)
    gp = c["gp"]
    w = 2 * np.pi * np.array([1e-6, 1e-4, 1e-2, 1.0, 100.0])
    M = ss_freqresp(*ss_data(gp.closed_loop(c["Cs"])), 1j * w)
    assert np.abs(M[:, : gp.np_, : gp.nq]).max() < 1e-12
    Mf = gp.m_frf(w[3:], ss_freqresp(*ss_data(c["Cs"]), 1j * w[3:]))
    np.testing.assert_allclose(Mf, M[3:], atol=1e-8)


def test_worst_case_rejects_a_bad_extension():
    from rcrid.errors import InputError
    from rcrid.evaluate import worst_case

    c = identified_case(3.5)
    with pytest.raises(InputError, match="extend_decades"):
        worst_case(c["gp"], c["Cs"], c["f"], extend_decades=-1)
