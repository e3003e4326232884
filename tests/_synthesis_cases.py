"""Shared three-mass synthesis cases for the synthesis tests (cached per test session).

The model sets are built from known models (no identification): the nominal model is the
modal truncation of the true three-mass plant to its rigid-body mode plus the first flexible
mode (nx = 4), and gamma is the exact size of the dual-Youla perturbation of Po on the
benchmark grid (so Po is in the set).
"""

from __future__ import annotations

from functools import cache

import control
import numpy as np
import scipy.signal

from rcrid.controllers import experimental_controller
from rcrid.dk import dk_iteration
from rcrid.frf import benchmark_grid
from rcrid.genplant import exact_model_set
from rcrid.plants import three_mass
from rcrid.weights import loop_shaping_weights

CASES = (0.45, 3.5, 345.0)


def modal_truncation(P, n_flex: int) -> control.StateSpace:
    """Rigid-body mode plus the ``n_flex`` lowest flexible modes of a SISO plant."""
    tf = control.tf(P)
    r, p, _ = scipy.signal.residue(tf.num[0][0], tf.den[0][0])
    keep = np.argsort(np.abs(p))[: 2 + 2 * n_flex]
    b, a = scipy.signal.invres(r[keep], p[keep], [])
    return control.ss(control.tf(np.real(b), np.real(a)))


@cache
def case(fbw: float):
    Po = three_mass()
    Ph = modal_truncation(Po, 1)
    C = experimental_controller(fbw, Po)
    W = loop_shaping_weights(fbw, Po)
    ms = exact_model_set(Po, Ph, C, W)
    return {"Po": Po, "Ph": Ph, "C": C, "W": W, "ms": ms, "gp": ms.genplant(),
            "f": benchmark_grid()}


@cache
def dk_case(fbw: float):
    c = case(fbw)
    return dk_iteration(c["gp"], c["ms"].Cs_exp, 2 * np.pi * c["f"], show_progress=False)


@cache
def identified_case(fbw: float):
    """Model set identified from the exact FRF of Po at the order selected by (7.3)-(7.4)."""
    from rcrid.frf import FRF
    from rcrid.genplant import from_modelset
    from rcrid.ordersel import select_order

    Po = three_mass()
    f = benchmark_grid()
    frf = FRF.from_system(Po, f)
    C = experimental_controller(fbw, frf)
    W = loop_shaping_weights(fbw, frf)
    sel = select_order(frf, C, W, progress_bar=False)
    ms = sel.model_sets[sel.selected]
    return {"Po": Po, "Ph": ms.P_hat, "C": C, "W": W, "ms": ms, "gp": from_modelset(ms),
            "f": f, "nx": sel.selected, "Cs": ms.Cs}


@cache
def dk_identified(fbw: float):
    c = identified_case(fbw)
    return dk_iteration(c["gp"], c["Cs"], 2 * np.pi * c["f"], show_progress=False)
