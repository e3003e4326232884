"""Controller reduction: exact integrators, J_WC within 1 %, verified with refined skewed-mu."""

from __future__ import annotations

import control
import numpy as np
import pytest
from _synthesis_cases import dk_identified, identified_case

from rcrid.closedloop import check_closed_loop_stable
from rcrid.errors import InputError
from rcrid.reduction import balanced_truncation, reduce_controller


def test_balanced_truncation_keeps_unstable_part_exactly():
    # integrator + unstable pole + stable modes of very different Hankel singular values
    G = control.ss(control.zpk([-3.0, -40.0], [0.0, 0.5, -1.0, -10.0, -200.0], 50.0))
    Gr = balanced_truncation(G, 3)
    ev = np.sort_complex(np.linalg.eigvals(Gr.A))
    assert Gr.nstates == 3
    assert np.min(np.abs(ev - 0.0)) < 1e-10
    assert np.min(np.abs(ev - 0.5)) < 1e-10
    # the H-infinity error bound of balanced truncation: 2 * sum of discarded HSVs of the
    # stable part; here only check the error is small where the kept stable mode dominates
    w = np.array([0.5, 1.0, 2.0])
    e = np.abs(G(1j * w) - Gr(1j * w)) / np.abs(G(1j * w))
    assert np.all(np.asarray(e).ravel() < 0.2)
    with pytest.raises(InputError):
        balanced_truncation(G, 2, method="nope")


def test_reduce_dk_controller_three_mass():
    c = identified_case(3.5)
    res = dk_identified(3.5)
    red = reduce_controller(res.Cs, c["gp"], c["W"], c["f"])
    assert red.order < red.full_order
    assert red.cs_order < red.cs_full_order
    # J_WC within 1 % of full order, on the grid and verified with the refined peak
    assert red.jwc <= red.jwc_full * 1.01
    assert red.jwc_verified <= red.jwc_full_verified * 1.01
    # the integrator of W1 is kept exactly and the reduced controller stabilizes Po
    ev = np.linalg.eigvals(red.C.A)
    assert np.min(np.abs(ev)) < 1e-9
    check_closed_loop_stable(c["Po"], red.C)
    # lower orders were tried and rejected (lowest admissible order is chosen)
    lower = [j for (o, _, j) in red.table if o < red.cs_order]
    assert all(j > red.jwc_full * 1.01 for j in lower)
