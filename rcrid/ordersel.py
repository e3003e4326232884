"""Robust-control-relevant model order selection (thesis Section 3.4, Section 7.2).

The cost is ``W(nx) = gamma(nx) + phi * nx`` (3.24)-(3.25) with the slope of
:func:`phi_from_alpha` (the rules and why two exist are in its Notes). :func:`select_order`
runs a list of orders, each warm-started from the previous one; :func:`sweep_fbw` repeats
it over bandwidths on any ``concurrent.futures``-style executor (e.g.
``ProcessPoolExecutor`` or a ``dask.distributed.Client``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rcrid.errors import IdentificationError, InputError, StabilityError
from rcrid.lti import ss_matrices
from rcrid.modelset import identify, prepare_problem

__all__ = ["OrderSelection", "phi_from_alpha", "select_order", "sweep_fbw", "sweep_case"]


def phi_from_alpha(J_o: float, gamma_nx0: float, nx0: int = 2, nx1: int = 4,
                   alpha: float = 0.05, rule: str = "thesis") -> float:
    """Regularization slope phi of (7.4) (``rule="thesis"``) or the (7.3) break-even slope.

    Notes
    -----
    Tuning (7.3)-(7.4): increasing the order from ``nx0`` to ``nx1`` must improve the Theorem 2
    bound ``J(Po, C_exp) + 2 gamma`` by at least the fraction ``alpha``; that gives::

        phi = alpha * (J(Po, C_exp) + 2 gamma(nx0)) / (nx1 - nx0)          (7.4, rule="thesis")

    (7.3) vs (7.4): W(nx1) <= W(nx0) means ``gamma0 - gamma1 >= phi (nx1 - nx0)``, while (7.3)
    means ``2 (gamma0 - gamma1) >= alpha (J + 2 gamma0)``. The two agree only with half the
    printed phi, ``alpha (J + 2 gamma0) / (2 (nx1 - nx0))`` (``rule="break_even"``). The
    printed (7.4) is the default (it is what the thesis' order selection used); with it an
    order increase must improve the Theorem 2 bound by ``2 alpha`` rather than ``alpha``.
    ``J(Po, C_exp)`` is the grid value from the FRF.
    """
    if not 0 <= alpha <= 1:
        raise InputError(f"alpha must be in [0, 1], got {alpha}")
    if nx1 <= nx0:
        raise InputError(f"nx1={nx1} must exceed nx0={nx0}")
    if rule not in ("thesis", "break_even"):
        raise InputError(f"rule must be 'thesis' or 'break_even', got {rule!r}")
    phi = alpha * (J_o + 2 * gamma_nx0) / (nx1 - nx0)
    return float(phi if rule == "thesis" else phi / 2)


@dataclass
class OrderSelection:
    """Result of :func:`select_order`.

    Attributes
    ----------
    orders : list of int
    gamma : ndarray     gamma(nx) per order (inf where no valid model set was found)
    W : ndarray         gamma + phi * nx
    phi : float
    J_o : float         J(Po, C_exp) on the grid
    selected : int      argmin W
    model_sets : dict   nx -> ModelSet (omitted by :func:`sweep_fbw` workers)
    errors : dict       nx -> message for orders that failed
    time_s : dict       nx -> fit time in s
    nx0_used, nx1_used : int  the orders phi (7.4) was formed with (``nx0``/``nx1``, or the
                        fallback when ``nx0`` has no valid model set)
    note : str or None  why the fallback was used
    """

    orders: list
    gamma: np.ndarray
    W: np.ndarray
    phi: float
    J_o: float
    selected: int
    model_sets: dict = field(default_factory=dict, repr=False)
    errors: dict = field(default_factory=dict)
    time_s: dict = field(default_factory=dict)
    fbw_hz: float | None = None
    nx0_used: int | None = None
    nx1_used: int | None = None
    note: str | None = None

    def table(self) -> list[dict]:
        """Rows ``{nx, gamma, W, bound}`` with bound = J_o + 2 gamma (Theorem 2)."""
        return [dict(nx=n, gamma=float(g), W=float(cost), bound=float(self.J_o + 2 * g))
                for n, g, cost in zip(self.orders, self.gamma, self.W, strict=True)]

    def format(self) -> str:
        lines = [f"phi = {self.phi:.4g}, J(Po, C_exp) = {self.J_o:.4g}",
                 "  nx      gamma(nx)          W(nx)   J_o+2gamma"]
        for r in self.table():
            mark = "  <- selected" if r["nx"] == self.selected else ""
            lines.append(f"{r['nx']:4d} {r['gamma']:14.6e} {r['W']:14.6e} {r['bound']:12.6g}{mark}")
        return "\n".join(lines)

    def without_models(self) -> OrderSelection:
        return OrderSelection(self.orders, self.gamma, self.W, self.phi, self.J_o, self.selected,
                              {}, dict(self.errors), dict(self.time_s), self.fbw_hz,
                              self.nx0_used, self.nx1_used, self.note)


def select_order(frf, C_exp, weights, orders=(2, 4, 6, 8), *, alpha: float = 0.05,
                 nx0: int = 2, nx1: int = 4, indices="generic", rigid_body: bool = True,
                 reldeg2: bool = True, options=None, progress_bar: bool = True,
                 keep_models: bool = True, rule: str = "thesis", plant=None) -> OrderSelection:
    """Identify P_RCR(nx) for each order and select ``argmin W(nx)``.

    ``nx0`` must be one of ``orders`` (phi needs gamma(nx0)). Orders are run in increasing
    order; each fit starts from the previous model set. An order whose model is not
    stabilized by C_exp gets ``gamma = inf`` and its message in ``errors``. When that
    happens at ``nx0``, phi is formed with the lowest valid order instead
    (:func:`_reference_orders`; ``note`` says so).

    ``plant``: the known system the FRF samples (a model FRF); gamma is then the supremum
    over the whole band, not only the lines (:func:`rcrid.modelset.identify`), so that the
    order selection uses the same frequency set as the guarantees on the model set.

    Parameters
    ----------
    frf : FRF
        Plant data, ``H`` of shape ``(N, ny, nu)`` on ``f_hz`` in Hz.
    C_exp : control.StateSpace
        Experimental controller, ``nu x ny``, stabilizing the plant.
    weights : rcrid.weights.LoopWeights
        Loop-shaping weights of the criterion.
    orders : sequence of int
        Model orders nx, increasing.
    alpha : float
        Required relative improvement of the Theorem 2 bound per order step (7.3).
    nx0, nx1 : int
        Orders that set the slope phi (7.4).
    indices, rigid_body, reldeg2, options
        Model structure and solver settings, passed to :func:`rcrid.modelset.identify`.
    progress_bar : bool
        Show a bar over the orders.
    keep_models : bool
        Keep every :class:`~rcrid.modelset.ModelSet` in the result.
    rule : {"thesis", "break_even"}
        Slope rule of :func:`phi_from_alpha`.
    plant : control.StateSpace, optional
        The known system the FRF samples (see above).

    Returns
    -------
    OrderSelection
        gamma(nx), W(nx), phi, J(Po, C_exp) and the selected order.

    Raises
    ------
    IdentificationError
        No order has a valid model set.
    """
    orders = sorted(int(n) for n in orders)
    if nx0 not in orders:
        raise InputError(f"nx0={nx0} must be one of the orders {orders} (phi needs gamma(nx0))")
    problem = prepare_problem(frf, C_exp, weights)
    from rcrid.closedloop import criterion_J

    J_o = float(criterion_J(frf, C_exp, weights, frf.f_hz, exact=False).grid)
    gam, models, errors, times = [], {}, {}, {}
    prev = None
    it = orders
    if progress_bar:
        from rcrid.progress import progress

        it = progress(orders, desc="order selection", unit="order")
    for nx in it:
        try:
            ms = identify(frf, C_exp, weights, nx, indices=indices, rigid_body=rigid_body,
                          reldeg2=reldeg2, options=options, warm=prev, problem=problem,
                          plant=plant)
        except IdentificationError as exc:
            gam.append(np.inf)
            errors[nx] = str(exc)
            continue
        gam.append(ms.gamma)
        times[nx] = ms.fit.time_s
        if keep_models:
            models[nx] = ms
        prev = ms
    gam = np.asarray(gam, float)
    n0, n1, note = _reference_orders(orders, gam, nx0, nx1, errors)
    g0 = gam[orders.index(n0)]
    phi = phi_from_alpha(J_o, g0, n0, n1, alpha, rule)
    W = gam + phi * np.asarray(orders, float)
    sel = orders[int(np.argmin(W))]
    return OrderSelection(orders, gam, W, phi, J_o, sel, models, errors, times,
                          nx0_used=n0, nx1_used=n1, note=note)


def _reference_orders(orders, gam, nx0, nx1, errors):
    """The orders (n0, n1) that form phi (7.4), and a note when they are not (nx0, nx1).

    Rule: when ``nx0`` has no valid model set (its identified model is not stabilized by
    C_exp, so there is no dual-Youla set at that order), the reference order becomes the
    lowest order that has one, and ``n1`` keeps the step ``nx1 - nx0`` above it (the
    next valid order at or above ``n0 + (nx1 - nx0)``, else the next valid order, else
    ``n0 + (nx1 - nx0)`` itself, which only scales phi). (7.3) then asks the same of
    the first order increase that exists. Without any valid order nothing can be selected.
    """
    valid = [n for n, g in zip(orders, gam, strict=True) if np.isfinite(g)]
    if nx0 in valid:
        return nx0, nx1, None
    if not valid:
        raise IdentificationError(
            f"no valid model set at any order {orders}: {errors.get(nx0)}")
    step = nx1 - nx0
    n0 = valid[0]
    above = [n for n in valid if n >= n0 + step] or [n for n in valid if n > n0]
    n1 = above[0] if above else n0 + step
    note = (f"no valid model set at nx0 = {nx0} ({errors.get(nx0)}); phi (7.4) is formed "
            f"with the lowest valid order {n0} and {n1}")
    return n0, n1, note


def sweep_case(fbw_hz, plant, orders=(2, 4, 6, 8), f_hz=None, **kw) -> OrderSelection:
    """Order selection for one bandwidth (module-level so that it pickles for executors).

    ``plant`` is an FRF, a StateSpace or a tuple ``(A, B, C, D)`` (then evaluated on
    ``f_hz``, default the benchmark grid). The experimental controller and the weights
    follow Table 7.1 and (7.5)-(7.6).
    """
    from rcrid.controllers import experimental_controller
    from rcrid.frf import FRF, benchmark_grid
    from rcrid.weights import loop_shaping_weights

    if isinstance(plant, tuple):  # (A, B, C, D): picklable form used by sweep_fbw
        import control

        plant = control.ss(*plant)
    frf = plant if isinstance(plant, FRF) else FRF.from_system(
        plant, benchmark_grid() if f_hz is None else f_hz)
    C = experimental_controller(fbw_hz, frf)
    weights = loop_shaping_weights(fbw_hz, frf)
    kw.setdefault("progress_bar", False)
    kw.setdefault("keep_models", False)
    try:
        out = select_order(frf, C, weights, orders, **kw)
    except StabilityError as exc:
        raise StabilityError(f"fBW = {fbw_hz:.6g} Hz: {exc}") from None
    out.fbw_hz = float(fbw_hz)
    return out.without_models()


def sweep_fbw(fbw_list, plant, orders=(2, 4, 6, 8), *, executor=None, f_hz=None,
              **kw) -> list[OrderSelection]:
    """Order selection over a list of bandwidths.

    Parameters
    ----------
    fbw_list : sequence of float
        Bandwidths in Hz.
    plant : FRF or StateSpace
    orders : sequence of int
    executor : object with ``submit(fn, *args, **kwargs) -> future``, optional
        ``concurrent.futures.Executor`` or ``dask.distributed.Client``; ``None`` runs serially.
    **kw
        Passed to :func:`select_order` (``alpha``, ``indices``, ``options``, ...).

    Returns
    -------
    list of OrderSelection (without the model sets), in the order of ``fbw_list``.
    """
    fbw_list = [float(x) for x in fbw_list]
    if executor is None:
        from rcrid.progress import progress

        return [sweep_case(fb, plant, orders, f_hz, **kw)
                for fb in progress(fbw_list, desc="fBW sweep", unit="case")]
    if hasattr(plant, "A") and hasattr(plant, "B"):  # StateSpace does not pickle
        plant = tuple(ss_matrices(plant))
    futures = [executor.submit(sweep_case, fb, plant, orders, f_hz, **kw) for fb in fbw_list]
    return [fu.result() for fu in futures]


def main(argv=None) -> int:
    """``python -m rcrid.ordersel [fBW ...]``: order selection on the three-mass benchmark."""
    import argparse

    from rcrid.plants import three_mass

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("fbw", nargs="*", type=float, default=[0.45, 3.5, 345.0])
    ap.add_argument("--orders", default="2,4,6,8")
    ap.add_argument("--rule", default="thesis", choices=["thesis", "break_even"])
    a = ap.parse_args(argv)
    orders = [int(x) for x in a.orders.split(",")]
    for fb in a.fbw:
        r = sweep_case(fb, three_mass(), orders, rule=a.rule)
        print(f"three-mass, fBW = {fb:g} Hz, rule = {a.rule}")
        print(r.format())
        for nx, msg in r.errors.items():
            print(f"  nx={nx}: {msg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
