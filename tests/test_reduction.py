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


def test_unshaped_6x6_controller_reshapes_without_integrator_modes():
    """The reduced controller C = W1 Cs W2 is fed back through Cs = W1^-1 C W2^-1 when it
    is evaluated; the integrators of W1 must cancel again. A 6x6 reduced DK controller of the
    reticle stage (shaped order 30, stored data): after a similarity transformation of the
    series realization (control.minreal without removing a state) the re-shaped controller
    kept poles at s = 0 and its worst case was reported as infinite."""
    from pathlib import Path

    from rcrid.frf import freqresp
    from rcrid.plants import reticle_stage
    from rcrid.reduction import _unshape
    from rcrid.weights import loop_shaping_weights

    d = np.load(Path(__file__).parent / "data" / "reticle6_cs_reduced.npz")
    Cs = control.ss(d["A"], d["B"], d["C"], d["D"])
    W = loop_shaping_weights([20.0] * 6, reticle_stage().decoupled())
    C = _unshape(Cs, W)
    Cs2 = W.shaped_controller(C)
    assert np.max(np.linalg.eigvals(np.asarray(Cs2.A)).real) < -1e-3
    f = np.geomspace(0.1, 1000.0, 60)
    H, H2 = freqresp(Cs, f), freqresp(Cs2, f)
    assert np.max(np.abs(H2 - H)) < 1e-7 * np.max(np.abs(H))
