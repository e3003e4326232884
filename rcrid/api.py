"""The Python API of rcrid: one function per step, systems in and out as python-control objects.

The chain from data to a deployable controller is ``FRF -> identify -> synthesize ->
discretize -> generate_c / build_fmus -> cosimulate -> rehearse``; :func:`run_study` runs all
of it from a study file into a run folder. Every function is a thin wrapper over the stage
code that the ``rcrid`` command runs, so the API computes what the pipeline computes; units
and conventions (rad/s ``omega``, Hz only in ``_hz`` keywords) are in ``docs/api.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rcrid.errors import InputError
from rcrid.frf import FRF, load_frf, save_frf

__all__ = [
    "FRF",
    "load_frf",
    "save_frf",
    "frf_from_system",
    "Identification",
    "identify",
    "Synthesis",
    "synthesize",
    "Discretization",
    "discretize",
    "generate_c",
    "build_fmus",
    "cosimulate",
    "rehearse",
    "load_study",
    "run_study",
]


def frf_from_system(sys, omega) -> FRF:
    """Exact frequency response of an LTI system as an :class:`~rcrid.frf.FRF`.

    Parameters
    ----------
    sys : control.StateSpace or control.TransferFunction
        Continuous system, ``ny`` outputs, ``nu`` inputs.
    omega : array_like, shape (N,)
        Angular frequencies in rad/s, positive and strictly increasing.

    Returns
    -------
    FRF
        ``H`` of shape ``(N, ny, nu)`` on ``f_hz = omega / (2 pi)``.

    Examples
    --------
    >>> import control, numpy as np
    >>> frf = frf_from_system(control.ss(-1.0, 1.0, 1.0, 0.0), [1.0, 10.0])
    >>> [complex(h) for h in np.round(frf.H[:, 0, 0], 6)]
    [(0.5-0.5j), (0.009901-0.09901j)]
    """
    return FRF.from_system(sys, np.asarray(omega, float) / (2 * np.pi))


# --------------------------------------------------------------------------------------------
# identification
# --------------------------------------------------------------------------------------------
@dataclass
class Identification:
    """Result of :func:`identify`.

    Attributes
    ----------
    frf : FRF
        The data the model sets were fitted to.
    C_exp : control.StateSpace
        Experimental controller (the thesis' Table 7.1 at ``fbw_hz``), ``nu`` x ``ny``.
    weights : rcrid.weights.LoopWeights
        Loop-shaping weights of the control criterion.
    orders : list of int
        Model orders tried, increasing.
    gamma : ndarray, shape (len(orders),)
        Size of the model set per order (``inf`` where the fit failed).
    W : ndarray, shape (len(orders),)
        Order-selection cost ``gamma + phi * nx``.
    phi : float
        Regularization slope of the cost.
    J_o : float
        J(P_o, C_exp) on the FRF grid (from the data).
    selected_order : int
        ``argmin W``.
    model_sets : dict of int to rcrid.modelset.ModelSet
        The model set per order (orders that failed are missing; see ``errors``).
    errors : dict of int to str
    fbw_hz : float
    """

    frf: FRF
    C_exp: Any
    weights: Any
    orders: list
    gamma: np.ndarray
    W: np.ndarray
    phi: float
    J_o: float
    selected_order: int
    model_sets: dict = field(repr=False)
    errors: dict
    fbw_hz: float

    @property
    def model_set(self):
        """The model set at the selected order."""
        return self.model_sets[self.selected_order]


def identify(frf: FRF, fbw_hz: float, orders=(2, 4, 6, 8), *, alpha: float = 0.05,
             nx0: int = 2, nx1: int = 4, rigid_body: bool = True,
             reldeg2: bool = True, indices="generic", C_exp=None, weights=None,
             plant=None, progress_bar: bool = True) -> Identification:
    """Robust-control-relevant model sets P_RCR(nx) for each order and the order selection.

    Parameters
    ----------
    frf : FRF
        Plant frequency response, ``(N, ny, nu)`` in Hz (see :func:`frf_from_system`,
        :func:`load_frf`, :meth:`FRF.from_frd`).
    fbw_hz : float
        Target bandwidth in Hz: sets the experimental controller and the loop-shaping
        weights (as ``design.fbw_hz`` in a study).
    orders : sequence of int
        Model orders nx to fit.
    alpha : float
        Order-selection trade-off in [0, 1] (``design.alpha``).
    nx0, nx1 : int
        Orders that set the slope phi (``design.nx0``, ``design.nx1``); ``nx0`` must be one
        of ``orders``.
    rigid_body, reldeg2 : bool
        Model structure: rigid-body double integrator, relative degree at least 2.
    indices : "generic" or dict of int to tuple
        Pseudo-canonical structure indices per order (``design.pcc_indices``).
    C_exp, weights : optional
        Experimental controller (StateSpace, ``nu`` x ``ny``) and loop-shaping weights;
        default: designed from ``frf`` at ``fbw_hz``, as the pipeline does.
    plant : StateSpace, optional
        The known system that ``frf`` samples (a model FRF, ``frf.source = "model"`` in a
        study). Then gamma is the supremum of the uncertainty over the whole band
        ``[f_min, f_max]``, not only its maximum on the lines, so that the plant lies in
        the model set at every frequency of the band (as the pipeline computes it).
    progress_bar : bool

    Returns
    -------
    Identification
        Model set per order, gamma, W and the selected order.

    Raises
    ------
    rcrid.errors.IdentificationError
        No valid model set at ``nx0``.

    Notes
    -----
    Frequency arguments named ``omega`` are angular frequencies in rad/s, as in python-control;
    keywords that end in ``_hz`` are in Hz, only where the study file uses Hz (``fbw_hz``,
    ``fs_hz``, ``prewarp_hz``). An :class:`~rcrid.frf.FRF` stores its grid in Hz (``f_hz``)
    with ``H`` of shape ``(N, ny, nu)``; ``FRF.omega`` is the same grid in rad/s, and
    :meth:`~rcrid.frf.FRF.to_frd` / :meth:`~rcrid.frf.FRF.from_frd` convert to and from
    python-control's ``FrequencyResponseData`` (``(ny, nu, N)`` on rad/s). The three-mass plant
    is identified and controlled in force units (N -> m); dividing its controller by the
    actuator constant (N/V) gives the deployable controller in V (``C / k_act``).

    Examples
    --------
    Identify a model set of the three-mass system from its exact FRF and check it:

    >>> import numpy as np
    >>> import rcrid
    >>> from rcrid.plants import three_mass
    >>> P = three_mass()                                     # StateSpace, N -> m
    >>> frf = rcrid.FRF.from_system(P, np.logspace(-1, 3, 300))
    >>> frf.H.shape, frf.to_frd().frdata.shape
    ((300, 1, 1), (1, 1, 300))
    >>> ident = rcrid.identify(frf, fbw_hz=3.5, orders=(2, 4), progress_bar=False)
    >>> ident.selected_order in ident.model_sets, ident.gamma.shape
    (True, (2,))
    >>> bool(ident.W[ident.orders.index(ident.selected_order)] == min(ident.W))
    True
    """
    from rcrid.controllers import experimental_controller
    from rcrid.ordersel import select_order
    from rcrid.weights import loop_shaping_weights

    if not isinstance(frf, FRF):
        hint = (" (convert it with rcrid.FRF.from_frd)"
                if type(frf).__name__ == "FrequencyResponseData" else "")
        raise InputError(f"identify needs an rcrid.FRF, got {type(frf).__name__}{hint}")
    C = experimental_controller(fbw_hz, frf) if C_exp is None else C_exp
    Wt = loop_shaping_weights(fbw_hz, frf) if weights is None else weights
    sel = select_order(frf, C, Wt, orders, alpha=alpha, nx0=nx0, nx1=nx1, indices=indices,
                       rigid_body=rigid_body, reldeg2=reldeg2, progress_bar=progress_bar,
                       keep_models=True, plant=plant)
    return Identification(frf=frf, C_exp=C, weights=Wt, orders=list(sel.orders),
                          gamma=np.asarray(sel.gamma), W=np.asarray(sel.W), phi=float(sel.phi),
                          J_o=float(sel.J_o), selected_order=int(sel.selected),
                          model_sets=dict(sel.model_sets), errors=dict(sel.errors),
                          fbw_hz=float(fbw_hz))


# --------------------------------------------------------------------------------------------
# synthesis
# --------------------------------------------------------------------------------------------
@dataclass
class Synthesis:
    """Result of :func:`synthesize`.

    Attributes
    ----------
    controller : control.StateSpace
        Robust controller C_RP (unshaped, reduced unless ``reduce=False``), ``nu`` x ``ny``,
        in the model's units (N/m for the three-mass system).
    shaped : control.StateSpace
        Shaped controller ``Cs`` of the DK-iteration (before reduction).
    dk : rcrid.dk.DKResult
        Iteration history, best iteration and stop reason.
    J_worst_case : float
        Certified worst-case criterion J_WC of ``controller`` over the model set (refined
        skewed-mu peak).
    order_full, order_reduced : int
        McMillan orders before and after reduction.
    reduction : rcrid.reduction.ReductionResult or None
    figures : dict of str to Path
        PNG files written when ``figures_dir`` was given (``controller``: Bode plot of
        C_exp and C_RP).
    """

    controller: Any
    shaped: Any
    dk: Any
    J_worst_case: float
    order_full: int
    order_reduced: int
    reduction: Any = None
    figures: dict = field(default_factory=dict)


def synthesize(ident: Identification, *, order: int | None = None, omega=None,
               dk_max_iter: int = 10, tol: float = 0.01, d_order: int = 4,
               backoff: float = 1.01, reduce: bool = True, reduce_order: int = 0,
               figures_dir: str | Path | None = None) -> Synthesis:
    """Skewed-mu DK-iteration on a model set, then controller reduction.

    Parameters
    ----------
    ident : Identification
        From :func:`identify`: the model set, the weights and the grid.
    order : int, optional
        Model order whose set is used; default ``ident.selected_order``.
    omega : array_like, optional
        Synthesis grid in rad/s; default the FRF's grid.
    dk_max_iter, tol, d_order, backoff : optional
        DK-iteration limits, D-scale fit order and gamma back-off (the study's
        ``[synthesis]`` keys ``dk_max_iter``, ``dk_tol``, ``d_order``, ``gamma_backoff``).
    reduce : bool
        Reduce the controller (balanced truncation / singular perturbation, J_WC within 1 %).
    reduce_order : int
        Lowest order the reduction may reach.
    figures_dir : path, optional
        Write a Bode plot of the controller there.

    Returns
    -------
    Synthesis
        Robust controller C_RP (``nu`` x ``ny``, continuous, model units), the DK history,
        the certified J_WC and the orders before and after reduction.
    """
    from rcrid.dk import dk_iteration
    from rcrid.evaluate import worst_case
    from rcrid.genplant import from_modelset
    from rcrid.reduction import reduce_controller

    if not isinstance(ident, Identification):
        raise InputError(f"synthesize needs the result of rcrid.identify, "
                         f"got {type(ident).__name__}")
    nx = ident.selected_order if order is None else int(order)
    if nx not in ident.model_sets:
        raise InputError(f"no model set at order {nx}; have {sorted(ident.model_sets)}")
    ms = ident.model_sets[nx]
    W = ident.weights
    w = ident.frf.omega if omega is None else np.asarray(omega, float)
    f = w / (2 * np.pi)
    gp = from_modelset(ms)
    dk = dk_iteration(gp, ms.Cs, w, max_iter=dk_max_iter, tol=tol, d_order=d_order,
                      backoff=backoff)
    if reduce:
        red = reduce_controller(dk.Cs, gp, W, f, tol=0.01, min_order=reduce_order or 0)
        C, n_full, n_red, jwc = red.C, red.full_order, red.order, red.jwc_verified
    else:
        red = None
        C = W.unshape_controller(dk.Cs)
        n_full = n_red = int(C.nstates)
        jwc = float(worst_case(gp, dk.Cs, f).peak_upper)
    out = Synthesis(controller=C, shaped=dk.Cs, dk=dk, J_worst_case=float(jwc),
                    order_full=int(n_full), order_reduced=int(n_red), reduction=red)
    if figures_dir is not None:
        from rcrid import plots
        from rcrid.frf import freqresp

        d = Path(figures_dir)
        out.figures["controller"] = plots.bode_magnitudes(
            f, {"C_exp": freqresp(ident.C_exp, f), "C_RP": freqresp(C, f)},
            d / "controller.png", title="Controllers")
    return out


# --------------------------------------------------------------------------------------------
# deployment
# --------------------------------------------------------------------------------------------
@dataclass
class Discretization:
    """Result of :func:`discretize`.

    Attributes
    ----------
    sys : control.StateSpace
        Discrete controller in shift form, ``dt = 1 / fs_hz``.
    delta : rcrid.codegen.discretize.DiscreteController
        The same controller in delta-operator form (what :func:`generate_c` realizes; better
        conditioned than ``sys`` at high sample rates).
    report : dict
        Frequency-response error against the continuous controller (up to fs/4) and, with a
        plant, the closed-loop check with the computational delay.
    """

    sys: Any
    delta: Any
    report: dict


def discretize(controller, fs_hz: float, method: str = "tustin", *, prewarp: bool = True,
               prewarp_hz: float | None = None, plant=None,
               delay_samples: int = 1) -> Discretization:
    """Discretize a continuous controller for a sample rate.

    Parameters
    ----------
    controller : control.StateSpace
        Continuous controller, errors ``e = r - y`` (``ny``) -> commands (``nu``).
    fs_hz : float
        Sample rate in Hz.
    method : {"tustin", "zoh"}
    prewarp : bool
        Tustin: prewarp at ``prewarp_hz`` (``deploy.prewarp``).
    prewarp_hz : float, optional
        Tustin prewarp frequency in Hz; default with a ``plant``: the loop crossover
        (without a plant and without ``prewarp_hz``: no prewarping).
    plant : control.StateSpace, optional
        Continuous plant from the controller's outputs to its inputs; used for the prewarp
        frequency and the delayed closed-loop check in the report.
    delay_samples : int
        Computational delay in samples for the closed-loop check.

    Returns
    -------
    Discretization
        Discrete controller (``dt = 1 / fs_hz``) in shift and delta form, with the
        frequency-response error and the delayed closed-loop check.

    Examples
    --------
    >>> import control
    >>> d = discretize(control.ss([[-10.0]], [[10.0]], [[1.0]], [[0.0]]), 1000.0)
    >>> d.sys.dt, d.report["method"]
    (0.001, 'tustin')
    """
    from rcrid.codegen.discretize import discretization_report
    from rcrid.codegen.discretize import discretize as _discretize

    tustin_pw = method == "tustin" and prewarp
    dc = _discretize(controller, fs_hz, method,
                     prewarp_hz=prewarp_hz if tustin_pw else None,
                     plant=plant if tustin_pw and prewarp_hz is None else None)
    rep = discretization_report(dc, plant=plant, delay_samples=delay_samples)
    return Discretization(sys=dc.to_statespace(), delta=dc, report=rep)


def _discrete(controller):
    return controller.delta if isinstance(controller, Discretization) else controller


def generate_c(controller, name: str, outdir: str | Path, *, precision: str = "double",
               u_min: float = -10.0, u_max: float = 10.0, **kwargs):
    """Write ``NAME.h`` and ``NAME.c``: the controller as allocation-free C99.

    Parameters
    ----------
    controller : Discretization, discrete control.StateSpace or DiscreteController
        Errors ``e`` (m,) -> commands ``u`` (p,), in the units the C code sees (V out).
    name : str
        C identifier, the prefix of every symbol (``NAME_step``...).
    outdir : path
        Folder for the two files (created if needed).
    precision : {"double", "float32"}
        Arithmetic of the generated C.
    u_min, u_max : float
        Output clamp (actuator range, V).
    **kwargs
        Passed to :func:`rcrid.codegen.csource.generate_c` (anti-windup, signal names and units).

    Returns
    -------
    rcrid.codegen.csource.CSources
        ``.header`` and ``.source`` paths; unpacks as ``h, c = ...``.
    """
    from rcrid.codegen.csource import generate_c as _generate_c

    return _generate_c(_discrete(controller), name, outdir, precision=precision,
                       u_min=u_min, u_max=u_max, **kwargs)


def load_study(path):
    """Read and validate a study file (TOML).

    Parameters
    ----------
    path : str or Path
        A ``.toml`` study file, or the name of a shipped study.

    Returns
    -------
    rcrid.study.Study
        Immutable, every default filled in (keys in ``docs/study-reference.md``).

    Raises
    ------
    rcrid.errors.StudyError
        Every problem of the file, each naming its key.
    """
    from rcrid.study import load_study as _load

    return _load(path)


def _study(study):
    from rcrid.study import Study

    return study if isinstance(study, Study) else load_study(study)


def build_fmus(study, workdir: str | Path, controller=None, *, versions=(2, 3)):
    """Controller FMUs (from the generated C) and plant FMUs of a study, FMI 2.0 / 3.0 CS.

    Parameters
    ----------
    study : rcrid.study.Study or path
        Its ``[plant]`` and ``[deploy]`` tables set the plant FMU, sample rate, DAC range
        and discretization.
    workdir : path
        Where the C sources and FMUs are written.
    controller : control.StateSpace, Discretization or DiscreteController, optional
        Controller in V (to the plant inputs, or to the decoupled inputs of the reticle
        stage); a continuous one is discretized per ``[deploy]``. Default: C_exp. A
        continuous controller on the reticle's ``design.block`` is embedded in the six DOFs
        (C_exp on the others); a discrete one must already act on all six.
    versions : tuple of int
        FMI versions to build.

    Returns
    -------
    rcrid.sim.setup.CosimSetup
        ``controller_fmus`` and ``plant_fmus`` (version -> path), the loop and the
        realization; pass it to :func:`cosimulate` and :func:`rehearse`.
    """
    from rcrid.cases import setup_for_study

    return setup_for_study(_study(study), workdir, controller=_discrete(controller),
                           versions=tuple(versions))


def cosimulate(study, setup, *, engine: str = "c", fmi_version: int = 2,
               duration_s: float | None = None, workdir: str | Path | None = None,
               figures_dir: str | Path | None = None):
    """Co-simulate the controller FMU against the plant FMU on the study's ``[cosim]`` scenario.

    Parameters
    ----------
    study : rcrid.study.Study or path
    setup : rcrid.sim.setup.CosimSetup
        From :func:`build_fmus`.
    engine : {"c", "python"}
        Compiled master loop or the Python FMU master.
    fmi_version : {2, 3}
    duration_s : float, optional
        Overrides ``cosim.duration_s``.
    workdir, figures_dir : path, optional
        Write ``cosim.npz`` / ``cosim.json`` to ``workdir`` and the PNG figures to
        ``figures_dir`` (default: ``workdir``).

    Returns
    -------
    rcrid.sim.results.CosimResult
        Time series (``t`` in s, ``e`` in m, ``v`` in V...) and ``summary()``.
    """
    from rcrid.cases import scenario_from_study
    from rcrid.plots import cosim_figures
    from rcrid.sim.results import save_results

    sc = scenario_from_study(_study(study), setup, duration_s=duration_s)
    res = setup.run(sc, engine=engine, fmi_version=fmi_version)
    if workdir is not None:
        save_results(res, workdir)
        cosim_figures(res, workdir if figures_dir is None else figures_dir)
    return res


def rehearse(study, setup, workdir: str | Path, *, transport: str = "virtual",
             mode: str = "lockstep", **kwargs):
    """HIL rehearsal: the generated C controller against the plant over a CAN transport.

    Parameters
    ----------
    study : rcrid.study.Study or path
    setup : rcrid.sim.setup.CosimSetup
        From :func:`build_fmus`.
    workdir : path
        Where the C controller for the ctypes binding is built.
    transport : {"virtual", "socket", "socketcan"}
        python-can virtual bus, TCP loopback, or a (v)can interface.
    mode : {"lockstep", "wallclock"}
    **kwargs
        Passed to :func:`rcrid.hil.rehearsal.rehearse` (``duration_s``, ``rate_hz``, faults...).

    Returns
    -------
    rcrid.hil.runner.HILResult
        Time series, frame statistics and ``summary()``.
    """
    from rcrid.hil.rehearsal import rehearse as _rehearse

    return _rehearse(_study(study), setup, workdir, transport=transport, mode=mode, **kwargs)


def run_study(study, out: str | Path, *, force: bool = False, echo=None) -> dict:
    """Run every stage of a study into a run folder (what ``rcrid run`` does).

    Parameters
    ----------
    study : rcrid.study.Study or path
    out : path
        Run folder; refused when it exists and is not empty unless ``force`` (then stages
        whose inputs are unchanged are loaded from its cache).
    echo : callable, optional
        Receives one progress line per stage (e.g. ``print``).

    Returns
    -------
    dict
        The content of ``out/results.json`` (keys in docs/results.md).
    """
    from rcrid.pipeline import run_pipeline

    return run_pipeline(_study(study), out, force=force, command="api", echo=echo)
