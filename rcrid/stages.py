"""Typed results of the pipeline stages: one frozen dataclass per stage
(:class:`StageResult`), and the set of them of one run (:class:`StageResults`), with their
units and their stage-cache form in the Notes of :class:`StageResults`."""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from control import StateSpace

from rcrid.cachefile import CacheRefused
from rcrid.codegen.discretize import DiscreteController
from rcrid.dk import DKResult
from rcrid.evaluate import ControllerEvaluation, TheoremCheck
from rcrid.frf import FRF
from rcrid.hil.runner import HILResult
from rcrid.modelset import ModelSet
from rcrid.ordersel import OrderSelection
from rcrid.sim.results import CosimResult
from rcrid.sim.setup import CosimSetup
from rcrid.weights import LoopWeights

__all__ = [
    "StageResult",
    "FRFResult",
    "ExperimentalResult",
    "OrderTable",
    "IdentificationResult",
    "SynthesisResult",
    "DiscretizationResult",
    "ArtifactsResult",
    "CosimStageResult",
    "HILStageResult",
    "ReportResult",
    "StageResults",
    "RESULT_TYPES",
]


@dataclass(frozen=True, kw_only=True)
class StageResult:
    """Base of the stage results.

    Attributes
    ----------
    files : dict of str to Path
        Files the stage wrote, by their results.json artifact key.
    """

    #: the pipeline stage that returns this result
    stage: ClassVar[str] = ""

    files: dict[str, Path] = field(default_factory=dict)

    def to_cache_payload(self) -> dict[str, Any]:
        """The result as cache data: ``{"result": class name, "fields": {name: value}}``
        (the values are encoded by :mod:`rcrid.cachefile`)."""
        return {"result": type(self).__name__,
                "fields": {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}}

    @classmethod
    def from_cache_payload(cls, payload: Any) -> StageResult:
        """Rebuild a result from :meth:`to_cache_payload` data read from a cache file.

        Raises
        ------
        CacheRefused
            The payload is not of this class, its fields are not exactly the class's, or a
            value is not of its declared type.
        """
        if (not isinstance(payload, dict) or set(payload) != {"result", "fields"}
                or payload["result"] != cls.__name__ or not isinstance(payload["fields"], dict)):
            raise CacheRefused(f"not a cached {cls.__name__}")
        values = payload["fields"]
        names = {f.name for f in dataclasses.fields(cls)}
        if set(values) != names:
            diff = sorted(set(values) ^ names)
            raise CacheRefused(f"cached {cls.__name__} has other fields ({', '.join(diff)})")
        hints = _hints(cls)
        for name, value in values.items():
            if not _is_instance(value, hints.get(name, Any)):
                raise CacheRefused(f"cached {cls.__name__}.{name} is a "
                                   f"{type(value).__name__}, not {hints[name]}")
        return cls(**values)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The resolved field annotations of ``cls`` (``Any`` where one cannot be resolved)."""
    try:
        return typing.get_type_hints(cls)
    except NameError:  # a name only known to type checkers: those fields are not checked
        return {}


def _is_instance(value: Any, hint: Any) -> bool:
    """Whether ``value`` is of the (outer) type ``hint``: classes, ``X | None``, generic
    containers by their origin; ``Any`` and ClassVars accept everything. An int is a float."""
    if hint is Any or hint is None and value is None:
        return True
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return any(_is_instance(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    origin = typing.get_origin(hint)
    if origin is ClassVar:
        return True
    if origin is not None:
        hint = origin
    if not isinstance(hint, type):
        return True
    if hint is float:
        return isinstance(value, float | int | np.floating | np.integer) and \
            not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int | np.integer) and not isinstance(value, bool)
    return isinstance(value, hint)


# --------------------------------------------------------------------------------------------
# the stages
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FRFResult(StageResult):
    """Stage ``frf``: the plant FRF and the design plant.

    Attributes
    ----------
    frf : FRF
        The FRF identification uses: ``f_hz`` in Hz, ``H`` of shape (N, ny, nu) in the
        model's units (m/N for the three-mass plant).
    Po : StateSpace or None
        The study's design plant (the true system of the evaluation; None for a plant
        without a model, ``plant.kind = "frf"``).
    info : dict
        results.json ``frf``: ``source``, ``n_points``, ``ny``, ``nu``, ``f_min_hz``,
        ``f_max_hz`` [Hz] and, for ``frf.source = "experiment"``, ``experiment``.
    """

    stage: ClassVar[str] = "frf"

    frf: FRF
    Po: StateSpace | None
    info: dict[str, Any]


@dataclass(frozen=True)
class ExperimentalResult(StageResult):
    """Stage ``experimental``: C_exp, the loop-shaping weights and J(Po, C_exp).

    Attributes
    ----------
    C_exp : StateSpace
        The experimental controller, m -> model input units.
    weights : LoopWeights
        The loop-shaping weights W1, W2 of (7.5)-(7.6).
    J_true : float or None
        Exact J(Po, C_exp) over all frequencies (dimensionless); None without a model.
    J_true_grid : float
        J(Po, C_exp) on the FRF lines (on the measured FRF without a model).
    bandwidth_hz : ndarray
        Closed-loop bandwidth per controlled coordinate [Hz].
    controller : str
        C_exp as named in messages, results and the report.
    true_plant : str or None
        What J_true is computed on when it is not the plant model.
    """

    stage: ClassVar[str] = "experimental"

    C_exp: StateSpace
    weights: LoopWeights
    J_true: float | None
    J_true_grid: float
    bandwidth_hz: np.ndarray
    controller: str
    true_plant: str | None = None


@dataclass(frozen=True)
class OrderTable:
    """Order selection of a study (:func:`rcrid.pipeline.identification_table`).

    Attributes
    ----------
    orders : list of dict
        One results.json row per order: ``nx``, ``gamma`` and ``cost_W`` (None where the
        order has no valid model set); the identification stage adds the J figures.
    phi : float
        The order weight of (7.3)-(7.4).
    selected_order : int
        argmin W(nx).
    J_o_grid : float
        J(Po, C_exp) on the FRF lines.
    J_true : float or None
        Exact J(Po, C_exp) when the table was made from the study's model.
    nx0_used, nx1_used : int or None
        The orders phi was formed with.
    order_rule_note : str or None
        Why the fallback of the order rule was used.
    failed : dict of str to str
        Message per order without a valid model set.
    selection : OrderSelection
        The order selection itself (its model sets when made with ``keep_models``).
    """

    orders: list[dict[str, Any]]
    phi: float
    selected_order: int
    J_o_grid: float
    J_true: float | None
    nx0_used: int | None
    nx1_used: int | None
    order_rule_note: str | None
    failed: dict[str, str]
    selection: OrderSelection


@dataclass(frozen=True)
class IdentificationResult(StageResult):
    """Stage ``identification``: the model sets P_RCR(nx) and the selected order.

    Attributes
    ----------
    orders : list of dict
        results.json ``orders``: per order ``nx``, ``gamma``, ``cost_W``, J(P_hat, C_exp),
        the certified J_WC(P_RCR, C_exp), the bounds of Theorem 2 and whether they hold
        (dimensionless J; ``f_*_hz`` in Hz).
    phi : float
        The order weight of (7.3)-(7.4).
    selected_order : int
    nx0_used, nx1_used : int or None
        The orders phi was formed with.
    order_rule_note : str or None
    failed : dict of str to str
        Message per order without a valid model set.
    band : dict
        results.json ``frequency_sets``: the frequency set of every figure.
    model_sets : dict of int to ModelSet
        The model set of every order that has one.
    """

    stage: ClassVar[str] = "identification"

    orders: list[dict[str, Any]]
    phi: float
    selected_order: int
    nx0_used: int | None
    nx1_used: int | None
    order_rule_note: str | None
    failed: dict[str, str]
    band: dict[str, Any]
    model_sets: dict[int, ModelSet]

    @property
    def selected(self) -> ModelSet:
        """The model set of the selected order."""
        return self.model_sets[self.selected_order]


@dataclass(frozen=True)
class SynthesisResult(StageResult):
    """Stage ``synthesis``: the robust controller and the evaluation of both controllers.

    Attributes
    ----------
    dk : DKResult
        The skewed-mu DK-iteration (its history is results.json ``dk_history``).
    C_rp : StateSpace
        The robust controller C_RP (reduced when ``synthesis.reduce``), m -> model input
        units.
    C_deploy : StateSpace
        C_RP with the actuator constant removed: m -> V.
    true_plant : str
        What J(Po, C) and the closed-loop checks are computed on.
    P_hat : StateSpace or None
        The identified nominal model of the selected order, for a case that deploys
        against it (None otherwise).
    nx : int
        The selected order.
    order_full, order_reduced : int
        McMillan order of C_RP before and after the reduction.
    reduction : dict or None
        results.json ``robust.reduction``: ``method``, ``jwc_full``, ``jwc_reduced``,
        ``n_kept_exact``; None without a reduction.
    eval_exp, eval_rp : ControllerEvaluation
        Thesis-table figures of C_exp and C_RP.
    theorem : TheoremCheck
        The bounds (3.21) and (3.23) for C_exp.
    dk_seconds : float
        Wall time of the DK-iteration [s].
    """

    stage: ClassVar[str] = "synthesis"

    dk: DKResult
    C_rp: StateSpace
    C_deploy: StateSpace
    true_plant: str
    P_hat: StateSpace | None
    nx: int
    order_full: int
    order_reduced: int
    reduction: dict[str, Any] | None
    eval_exp: ControllerEvaluation
    eval_rp: ControllerEvaluation
    theorem: TheoremCheck
    dk_seconds: float


@dataclass(frozen=True)
class DiscretizationResult(StageResult):
    """Stage ``discretization``: the deployable controller at the sample rate.

    Attributes
    ----------
    controller : StateSpace
        The continuous controller that is deployed (the case's embedding of C_deploy),
        m -> V.
    dctrl : DiscreteController
        Its discretization at ``deploy.fs_hz``.
    report : dict
        :func:`rcrid.codegen.discretize.discretization_report` (results.json
        ``discrete``).
    P_hat : StateSpace or None
        As :attr:`SynthesisResult.P_hat` (later stages deploy against it).
    nx : int or None
        The selected order.
    verification : str
        What the deployment is verified against (results.json ``verification.against``).
    """

    stage: ClassVar[str] = "discretization"

    controller: StateSpace
    dctrl: DiscreteController
    report: dict[str, Any]
    P_hat: StateSpace | None
    nx: int | None
    verification: str | None


@dataclass(frozen=True)
class ArtifactsResult(StageResult):
    """Stage ``artifacts``: C sources, FMUs and the DBC.

    Attributes
    ----------
    setup : CosimSetup
        The co-simulation setup of the built FMUs (:meth:`rcrid.cases.base.PlantCase.setup`).
    hil_frames : tuple
        ``(HILSignals, FrameLayout)`` sized for the ``[cosim]`` scenario; the DBC is
        written from it and the ``hil`` stage rehearses with it.
    """

    stage: ClassVar[str] = "artifacts"

    setup: CosimSetup
    hil_frames: tuple


@dataclass(frozen=True)
class CosimStageResult(StageResult):
    """Stage ``cosim``: the controller FMU against the plant FMU.

    Attributes
    ----------
    summary : dict
        results.json ``cosim`` (the result's summary and
        ``max_rel_deviation_from_reference``, the largest deviation of the measured
        outputs from the Python reference loop relative to their peak).
    result : CosimResult
        The co-simulation's time signals (t in s, outputs in m or rad, commands in V).
    """

    stage: ClassVar[str] = "cosim"

    summary: dict[str, Any]
    result: CosimResult


@dataclass(frozen=True)
class HILStageResult(StageResult):
    """Stage ``hil``: the lock-step rehearsal on the virtual CAN bus.

    Attributes
    ----------
    summary : dict
        results.json ``hil``.
    result : HILResult
        The rehearsal's time signals (t in s, sensors in m or rad, commands in V).
    """

    stage: ClassVar[str] = "hil"

    summary: dict[str, Any]
    result: HILResult


@dataclass(frozen=True)
class ReportResult(StageResult):
    """Stage ``report`` (never cached).

    Attributes
    ----------
    path : str
        The report file.
    """

    stage: ClassVar[str] = "report"

    path: str


#: result class of every stage
RESULT_TYPES: dict[str, type[StageResult]] = {
    c.stage: c for c in (FRFResult, ExperimentalResult, IdentificationResult, SynthesisResult,
                         DiscretizationResult, ArtifactsResult, CosimStageResult,
                         HILStageResult, ReportResult)}


@dataclass
class StageResults:
    """The results of the stages that ran, one attribute per stage (None when the stage did
    not run or does not apply).

    A stage receives the ones it needs (``StageResults.only``), so that it cannot read a
    stage outside its cache key.

    Notes
    -----
    Each stage of :mod:`rcrid.pipeline` returns one :class:`StageResult` (``FRFResult`` ...
    ``ReportResult``); this class holds those of a run, one attribute per stage
    (``p.synthesis.C_deploy``), and is what the stages, :mod:`rcrid.verify` and
    :mod:`rcrid.report` read. A result is written to its stage cache as the mapping of its
    fields (:meth:`StageResult.to_cache_payload`) and rebuilt through the constructor
    (:meth:`StageResult.from_cache_payload`): a cache payload whose fields are not exactly
    those of the class, or whose values are not of the declared types, is refused
    (:class:`rcrid.cachefile.CacheRefused`) and the stage recomputed.

    Units follow the study: frequencies named ``*_hz`` are in Hz, ``omega`` in rad/s;
    controllers are continuous python-control ``StateSpace`` from the controlled coordinates
    (m or rad) to the model's input units (N for the three-mass plant, V for the reticle
    block), except ``C_deploy`` and the discretization's ``controller``, which output volts.
    Dictionaries that are copied into results.json as they are (``FRFResult.info``,
    ``IdentificationResult.orders``, ``DiscretizationResult.report``, the co-simulation and
    HIL ``summary``) keep their documented results.json keys (docs/results.md).
    """

    frf: FRFResult | None = None
    experimental: ExperimentalResult | None = None
    identification: IdentificationResult | None = None
    synthesis: SynthesisResult | None = None
    discretization: DiscretizationResult | None = None
    artifacts: ArtifactsResult | None = None
    cosim: CosimStageResult | None = None
    hil: HILStageResult | None = None
    report: ReportResult | None = None

    def __post_init__(self) -> None:
        for name in RESULT_TYPES:
            v = getattr(self, name)
            if v is not None and not isinstance(v, RESULT_TYPES[name]):
                raise TypeError(f"stage {name}: expected a {RESULT_TYPES[name].__name__}, "
                                f"got a {type(v).__name__}")

    def get(self, name: str) -> StageResult | None:
        """The result of stage ``name`` (None when it has none)."""
        if name not in RESULT_TYPES:
            raise KeyError(f"no stage {name!r}")
        return getattr(self, name)

    def set(self, name: str, result: StageResult) -> None:
        """Record the result of stage ``name``."""
        if not isinstance(result, RESULT_TYPES[name]):
            raise TypeError(f"stage {name}: expected a {RESULT_TYPES[name].__name__}, "
                            f"got a {type(result).__name__}")
        setattr(self, name, result)

    def __contains__(self, name: str) -> bool:
        return self.get(name) is not None

    def only(self, names) -> StageResults:
        """A copy with the results of ``names`` only."""
        return StageResults(**{n: self.get(n) for n in names})

    def names(self) -> list[str]:
        """The stages that have a result, in pipeline order."""
        return [n for n in RESULT_TYPES if getattr(self, n) is not None]
