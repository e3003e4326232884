"""The one-command pipeline: FRF -> model set -> robust controller -> artifacts -> verification.

:func:`run_pipeline` runs the stages of a study in order (``frf``, ``experimental``,
``identification``, ``synthesis``, ``discretization``, ``artifacts``, ``cosim``, ``hil``,
``report``), each a function of the study and of the results of the stages it depends on
(frozen dataclasses of :mod:`rcrid.stages`), and each but the report cached under a hash of
its inputs (:func:`stage_keys`). What each stage computes, the cache rule, and which stages
use the true plant model are in ``docs/architecture.md`` and ``docs/results.md``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from rcrid import __version__
from rcrid.cases import case_for
from rcrid.cases.reticle_stage import reticle_block_plant  # noqa: F401  (re-exported)
from rcrid.errors import RcridError
from rcrid.jsonable import to_jsonable
from rcrid.lti import plain_ss
from rcrid.runfolder import RunFolder
from rcrid.stages import (
    RESULT_TYPES,
    ArtifactsResult,
    CosimStageResult,
    DiscretizationResult,
    ExperimentalResult,
    FRFResult,
    HILStageResult,
    IdentificationResult,
    OrderTable,
    ReportResult,
    StageResult,
    StageResults,
    SynthesisResult,
)
from rcrid.study import Study

__all__ = [
    "STAGES",
    "StageDef",
    "PipelineError",
    "run_pipeline",
    "stage_keys",
    "identification_table",
    "plant_models",
    "PlantModels",
    "check_study_inputs",
    "code_fingerprint",
]

log = logging.getLogger(__name__)

class PipelineError(RcridError, RuntimeError):
    """A pipeline stage failed; finished stages are kept in the run folder."""

    def __init__(self, stage: str, cause: BaseException):
        self.stage = stage
        self.cause = cause
        super().__init__(f"stage {stage!r} failed: {type(cause).__name__}: {cause}")


class NotApplicable(Exception):
    """Raised by a stage that does not apply to the study (e.g. no plant FMU for two_mass)."""


@dataclass(frozen=True)
class StageDef:
    """One pipeline stage.

    Attributes
    ----------
    name : str
    what : str
        One line for progress output and the report.
    sections : tuple of str
        Study tables the stage reads (part of its cache key).
    needs : tuple of str
        Stages whose results it uses (their keys are part of its cache key).
    func : callable
        ``func(ctx, results) -> StageResult``: ``results`` holds the result of each needed
        stage (:class:`rcrid.stages.StageResults`).
    cached : bool
        Whether the result is cached on disk.
    """

    name: str
    what: str
    sections: tuple[str, ...]
    needs: tuple[str, ...]
    func: Callable[[Context, StageResults], StageResult]
    cached: bool = True


@dataclass
class Context:
    study: Study
    run: RunFolder


# --------------------------------------------------------------------------------------------
# keys
# --------------------------------------------------------------------------------------------
@cache
def code_fingerprint() -> str:
    """SHA-256 over rcrid's own source files and templates (invalidates caches on upgrade)."""
    h = hashlib.sha256(__version__.encode())
    for pkg in ("rcrid", "rcrid.codegen", "rcrid.hil", "rcrid.templates"):
        root = resources.files(pkg)
        files = sorted(_walk(root), key=lambda p: str(p))
        for p in files:
            name = str(p)
            if name.endswith((".py", ".j2", ".c", ".h", ".html")) and "__pycache__" not in name:
                h.update(name.rsplit(pkg.split(".")[-1], 1)[-1].encode())
                h.update(p.read_bytes())
    return h.hexdigest()


def _walk(root):
    for p in root.iterdir():
        if p.is_dir():
            yield from _walk(p)
        else:
            yield p


def stage_keys(study: Study, stages: list[StageDef] | None = None) -> dict[str, str]:
    """Cache key of every stage for ``study``.

    A key covers the stage's study tables, the content of every input file those tables
    name (:meth:`Study.input_files`, hashed by content, so an edit in place changes it), the
    keys of the stages it needs and :func:`code_fingerprint`.
    """
    stages = STAGES if stages is None else stages
    keys: dict[str, str] = {}
    data = study.to_dict()
    fp = code_fingerprint()
    hashes = {k: _file_hash(p) for k, p in study.input_files().items()}
    for st in stages:
        files = {k: h for k, h in hashes.items() if k.split(".")[0] in st.sections}
        doc = {"stage": st.name, "code": fp,
               "study": {s: _section_value(data, s) for s in st.sections},
               "input_files": files,
               "needs": {n: keys[n] for n in st.needs}}
        keys[st.name] = hashlib.sha256(
            json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()
    return keys


def _section_value(data: dict, name: str):
    """A study table (``"deploy"``) or one key of it (``"cosim.move_m"``) for a stage key."""
    table, _, key = name.partition(".")
    return (data.get(table) or {}).get(key) if key else data.get(table)


def _file_hash(p: Path) -> str | None:
    """SHA-256 of a file's content, or None when it is not a readable regular file."""
    from rcrid.runfolder import file_sha256

    try:
        return file_sha256(p) if p.is_file() else None
    except OSError:
        return None


# --------------------------------------------------------------------------------------------
# plant and grid
# --------------------------------------------------------------------------------------------
def _grid(study: Study) -> np.ndarray:
    f = study.frf
    return np.logspace(np.log10(f.f_min_hz), np.log10(f.f_max_hz), f.n_points)


@dataclass(frozen=True)
class PlantModels:
    """The study's design plant and what goes with it (:func:`plant_models`).

    Attributes
    ----------
    Po : StateSpace or None
        The design plant (the system identified and controlled) in the case's model units,
        e.g. three-mass N -> m, reticle block of Ty P Tu in V -> m/rad; None when the case
        has no model.
    definition : object or None
        The plant file definition.
    block : object or None
        Indices of the designed coordinates.
    """

    Po: Any
    definition: Any
    block: Any


def plant_models(study: Study) -> PlantModels:
    """The study's design plant ``Po`` (the system identified and controlled) and extras."""
    case = case_for(study)
    return PlantModels(Po=case.design_plant(), definition=case.definition(),
                       block=case.block_index())


# --------------------------------------------------------------------------------------------
# stages
# --------------------------------------------------------------------------------------------
def _load_study_frf(s: Study, Po=None):
    """The study's FRF file, checked for the design plant's size (names ``frf.file``)."""
    from rcrid.frf import load_frf_for

    ny, nu = case_for(s).frf_dims()
    return load_frf_for(s.resolve(s.frf.file), ny, nu, key="frf.file",
                        plant=f"the {s.plant.kind} plant of study {s.name!r}")


def check_study_inputs(study: Study) -> None:
    """Read the study's data files (plant file, FRF file) and check them against each other,
    so that a bad file is refused before anything is written (raises an InputError)."""
    Po = plant_models(study).Po
    if study.frf.source == "file":
        _load_study_frf(study, Po)


def _stage_frf(ctx: Context, _: StageResults) -> FRFResult:
    from rcrid.frf import FRF, save_frf

    s = ctx.study
    pm = plant_models(s)
    info: dict[str, Any] = {"source": s.frf.source}
    if s.frf.source == "file":
        frf = _load_study_frf(s, pm.Po)
    elif s.frf.source == "experiment":
        frf, exp_info = case_for(s).frf_experiment(ctx.run.artifact("experiment"))
        info["experiment"] = to_jsonable(exp_info)
    else:
        frf = FRF.from_system(pm.Po, _grid(s))
    frf.validate()
    path = save_frf(frf, ctx.run.artifact("frf.npz"))
    info.update(n_points=int(frf.f_hz.size), ny=int(frf.ny), nu=int(frf.nu),
                f_min_hz=float(frf.f_hz[0]), f_max_hz=float(frf.f_hz[-1]))
    return FRFResult(frf=frf, Po=pm.Po, info=info, files={"frf": path})


def _stage_experimental(ctx: Context, p: StageResults) -> ExperimentalResult:
    from rcrid.closedloop import bandwidth, criterion_J
    from rcrid.weights import loop_shaping_weights

    s = ctx.study
    frf, Po = p.frf.frf, p.frf.Po
    fbw = s.design.fbw_hz
    # C_exp (Table 7.1 unless [controller] gives one) and the weights are set from the
    # data (the FRF), as on the real stage
    case = case_for(s)
    C = case.experimental_controller(frf)
    W = loop_shaping_weights(fbw, frf)
    if Po is None:
        # no model of the machine (kind = "frf"): J and the bandwidth on the measured FRF;
        # no exact norm and no closed-loop poles (checked later against the identified model)
        J = criterion_J(frf, C, W, frf.f_hz, exact=False)
        bw = np.atleast_1d(bandwidth(frf, C, frf.f_hz))
        return ExperimentalResult(C_exp=C, weights=W, J_true=None, J_true_grid=float(J.grid),
                                  bandwidth_hz=bw, controller=case.controller_name(),
                                  true_plant="measured FRF (grid values)")
    case.check_experimental_controller(Po, C)
    J = criterion_J(Po, C, W, frf.f_hz)
    bw = np.atleast_1d(bandwidth(Po, C, frf.f_hz))
    return ExperimentalResult(C_exp=C, weights=W, J_true=float(J.exact),
                              J_true_grid=float(J.grid), bandwidth_hz=bw,
                              controller=case.controller_name())


def identification_table(study: Study, frf=None, C_exp=None, weights=None,
                         keep_models: bool = False, progress_bar: bool = False,
                         plant=None) -> OrderTable:
    """Order selection for a study: gamma(nx), W(nx), phi and the selected order.

    Without ``frf``/``C_exp``/``weights`` they are computed from the study's exact model FRF
    (used by the bandwidth sweep, where each point changes ``design.fbw_hz``); gamma is
    then the supremum over the band of the known plant. ``plant``: the known system a given
    ``frf`` samples (``frf.source = "model"``), with the same effect.
    """
    from rcrid.closedloop import criterion_J
    from rcrid.frf import FRF
    from rcrid.ordersel import select_order
    from rcrid.weights import loop_shaping_weights

    d = study.design
    Po = None
    if frf is None:
        Po = plant_models(study).Po
        if Po is None:  # no model: the study's measured FRF
            from rcrid.frf import load_frf

            frf = load_frf(study.resolve(study.frf.file))
        else:
            frf = FRF.from_system(Po, _grid(study))
            plant = Po
    if C_exp is None:
        C_exp = case_for(study).experimental_controller(frf)
    if weights is None:
        weights = loop_shaping_weights(d.fbw_hz, frf)
    rigid = d.rigid_body_modes > 0
    # design.pcc_indices: explicit index sets replace the generic ones of their order
    indices = {sum(mu): tuple(mu) for mu in d.pcc_indices} if d.pcc_indices else "generic"
    sel = select_order(frf, C_exp, weights, d.orders, alpha=d.alpha, nx0=d.nx0, nx1=d.nx1,
                       indices=indices, rigid_body=rigid, reldeg2=d.min_relative_degree >= 2,
                       progress_bar=progress_bar, keep_models=keep_models, plant=plant)
    J_true = float(criterion_J(Po, C_exp, weights, frf.f_hz).exact) if Po is not None else None
    rows = [{"nx": int(n), "gamma": _num(g), "cost_W": _num(cost)}
            for n, g, cost in zip(sel.orders, sel.gamma, sel.W, strict=True)]
    return OrderTable(orders=rows, phi=float(sel.phi), selected_order=int(sel.selected),
                      J_o_grid=float(sel.J_o), J_true=J_true, nx0_used=sel.nx0_used,
                      nx1_used=sel.nx1_used, order_rule_note=sel.note,
                      failed={str(k): v for k, v in sel.errors.items()}, selection=sel)


def _num(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _stage_identification(ctx: Context, p: StageResults) -> IdentificationResult:
    from rcrid.closedloop import criterion_J
    from rcrid.evaluate import lines_peak, worst_case
    from rcrid.genplant import from_modelset

    frf = p.frf.frf
    C, W = p.experimental.C_exp, p.experimental.weights
    known = p.frf.Po if ctx.study.frf.source == "model" else None
    tab = identification_table(ctx.study, frf, C, W, keep_models=True, progress_bar=True,
                               plant=known)
    sel = tab.selection
    # (3.23) on the set where gamma is measured: J(Po, C_exp) from the data at the lines
    J_o = float(criterion_J(frf, C, W, frf.f_hz, exact=False).grid)
    rows = []
    for r in tab.orders:
        nx = r["nx"]
        ms = sel.model_sets.get(nx)
        row = dict(r, J_nominal=None, J_worst_case=None, J_worst_case_lower=None,
                   J_wc_bound=None, J_nominal_bound=None, bounds_hold=None)
        if ms is not None:
            Jn = float(criterion_J(ms.P_hat, C, W, frf.f_hz).exact)
            pk = worst_case(from_modelset(ms), ms.Cs, frf.f_hz)
            cert, cb = pk.certificate, pk.certificate_band
            if cert is None or cb is None:  # a valid model set is stabilized by C_exp
                raise RcridError(f"nx = {nx}: C_exp does not stabilize the nominal model "
                                 "of a model set that was accepted (a defect)")
            J_lines = lines_peak(pk, frf.f_hz)
            row.update(J_nominal=Jn, J_worst_case=float(pk.bound),
                       J_worst_case_peak=float(cert.peak),
                       J_worst_case_lower=float(cert.lower),
                       f_peak_hz=float(cert.w_peak / (2 * np.pi)),
                       J_worst_case_band=float(cb.bound), J_worst_case_lines=J_lines,
                       J_o_lines=J_o, J_wc_bound=J_o + 2 * ms.gamma,
                       J_nominal_bound=Jn + ms.gamma, gamma_lines=ms.gamma_lines,
                       gamma_set=ms.gamma_set, f_gamma_hz=ms.f_gamma_hz,
                       certificate=cert.as_dict())
            tol = 1e-9
            h321 = cert.peak <= row["J_nominal_bound"] * (1 + tol)
            h323 = J_lines <= row["J_wc_bound"] * (1 + tol)
            row["bounds_hold"] = bool(h321 and h323)
            if not row["bounds_hold"]:
                raise RcridError(
                    f"theorem check failed at nx = {nx} (a defect, not a property of the "
                    f"data): J_WC = {cert.peak:.10g} vs J(P^, C_exp) + gamma = "
                    f"{row['J_nominal_bound']:.10g} (3.21, all frequencies); J_WC on the "
                    f"lines = {J_lines:.10g} vs J(Po, C_exp) + 2 gamma = "
                    f"{row['J_wc_bound']:.10g} (3.23, data lines)")
        rows.append(row)
    if sel.model_sets.get(tab.selected_order) is None:
        raise RcridError(f"no model set at the selected order {tab.selected_order}")
    return IdentificationResult(
        orders=rows, phi=tab.phi, selected_order=tab.selected_order,
        nx0_used=tab.nx0_used, nx1_used=tab.nx1_used, order_rule_note=tab.order_rule_note,
        failed=tab.failed, band=_band_info(ctx.study, frf, known is not None),
        model_sets=dict(sel.model_sets))


def _band_info(study: Study, frf, known: bool) -> dict:
    """The frequency sets of the guarantees, and the model set's structure off the band."""
    d = study.design
    f0, f1 = float(frf.f_hz[0]), float(frf.f_hz[-1])
    below = ("constrained by the rigid-body structure: every model keeps "
             f"{d.rigid_body_modes} rigid-body mode(s) per input (double pole at s = 0, "
             "-40 dB/decade); its gain there is fitted to the lowest lines, so the limit of "
             "J towards DC can differ from the plant's" if d.rigid_body_modes > 0 else
             "unconstrained: nothing ties the models to the plant below the band")
    above = ("constrained by the relative degree: every model rolls off at least "
             f"{20 * d.min_relative_degree} dB/decade" if d.min_relative_degree >= 1 else
             "unconstrained: nothing ties the models to the plant above the band")
    gset = (f"the band {f0:g}-{f1:g} Hz (the known plant between the lines too)" if known
            else f"the {frf.f_hz.size} data lines {f0:g}-{f1:g} Hz")
    return {
        "f_min_hz": f0, "f_max_hz": f1, "n_lines": int(frf.f_hz.size),
        "gamma": gset,
        "theorem_321": "all frequencies (holds at every frequency for C_exp by the "
                       "structure of the set)",
        "theorem_323": f"the {frf.f_hz.size} data lines {f0:g}-{f1:g} Hz (Po is in the set "
                       "where gamma is measured)",
        "J_true": "all frequencies (exact H-infinity norm of the known plant's loop, "
                  "SLICOT AB13DD)",
        "J_nominal": "all frequencies (exact H-infinity norm, SLICOT AB13DD)",
        "J_worst_case": "all frequencies (certified bound of the model set's worst case)",
        "J_worst_case_band": f"the band {f0:g}-{f1:g} Hz (certified bound)",
        "order_selection": "gamma on the same set as the guarantees (above)",
        "synthesis": f"skewed-mu DK-iteration on the {frf.f_hz.size} lines of the band",
        "below_band": below, "above_band": above,
    }


def _stage_synthesis(ctx: Context, p: StageResults) -> SynthesisResult:
    from rcrid.closedloop import criterion_J
    from rcrid.dk import dk_iteration
    from rcrid.evaluate import evaluate_controller, theorem_checks
    from rcrid.genplant import from_modelset
    from rcrid.reduction import reduce_controller

    s = ctx.study
    syn = s.synthesis
    frf, Po = p.frf.frf, p.frf.Po
    C_exp, W = p.experimental.C_exp, p.experimental.weights
    ms = p.identification.selected
    case = case_for(s)
    true_plant = "plant model"
    if Po is None:
        # no model of the machine: the evaluation and the verification run against the
        # identified nominal model of the selected order
        Po = plain_ss(ms.P_hat)
        true_plant = f"identified nominal model P_hat (n_x = {ms.nx})"
    f = frf.f_hz
    gp = from_modelset(ms)
    t0 = time.perf_counter()
    dk = dk_iteration(gp, ms.Cs, 2 * np.pi * f, max_iter=syn.dk_max_iter, tol=syn.dk_tol,
                      d_order=syn.d_order, backoff=syn.gamma_backoff)
    t_dk = time.perf_counter() - t0
    if syn.reduce:
        red = reduce_controller(dk.Cs, gp, W, f, tol=0.01, min_order=syn.reduce_order or 0)
        C_rp, order_full, order_red = red.C, red.full_order, red.order
        red_info = {"method": red.method, "jwc_full": red.jwc_full_verified,
                    "jwc_reduced": red.jwc_verified, "n_kept_exact": red.n_kept_exact}
    else:
        C_rp = W.unshape_controller(dk.Cs)
        order_full = order_red = int(C_rp.nstates)
        red_info = None
    ev_exp = evaluate_controller(C_exp, Po, ms.P_hat, gp, W, f, name="C_exp")
    ev_rp = evaluate_controller(C_rp, Po, ms.P_hat, gp, W, f, name="C_RP")
    J_o = float(criterion_J(frf, C_exp, W, f, exact=False).grid)
    th = theorem_checks(ev_exp, ms.gamma, J_o=J_o,
                        lines=f"the {f.size} data lines {f[0]:g}-{f[-1]:g} Hz")
    if not (th.holds_321 and th.holds_323):
        raise RcridError(
            f"theorem check failed for C_exp (a defect, not a property of the data): "
            f"J_WC = {th.J_WC:.10g} vs {th.bound_321:.10g} (3.21, {th.set_321}); "
            f"{th.J_WC_lines:.10g} vs {th.bound_323:.10g} (3.23, {th.set_323})")
    from rcrid.ctrlio import save_controller

    k = _deploy_gain(s)
    C_deploy = C_rp * (1.0 / k) if k != 1.0 else C_rp
    meta = {"study": s.name, "study_hash": s.hash(), "units_in": "m", "units_out": "V",
            "order": int(C_deploy.nstates), "J_WC": ev_rp.J_WC, "nx": ms.nx,
            "gain_N_per_V_removed": k}
    path = save_controller(ctx.run.artifact("controller.npz"), C_deploy, meta,
                           output_units="V")
    # the identified nominal model of the selected order, for `rcrid cosim/hil RUN` of plants
    # without a model (and for the user)
    mpath = ctx.run.artifact("identified_model.npz")
    np.savez(mpath, A=np.asarray(ms.P_hat.A), B=np.asarray(ms.P_hat.B),
             C=np.asarray(ms.P_hat.C), D=np.asarray(ms.P_hat.D), nx=int(ms.nx))
    return SynthesisResult(
        files={"controller": path, "identified_model": mpath}, dk=dk, C_rp=C_rp,
        C_deploy=C_deploy, true_plant=true_plant,
        P_hat=plain_ss(ms.P_hat) if case.needs_identified_model else None,
        nx=int(ms.nx), order_full=int(order_full), order_reduced=int(order_red),
        reduction=red_info, eval_exp=ev_exp, eval_rp=ev_rp, theorem=th, dk_seconds=t_dk)


def _codegen_options(s: Study, dctrl) -> dict:
    """Everything ``rcrid codegen`` needs to regenerate the deployed C sources byte for byte
    (stored as meta ``deploy`` of ``artifacts/deploy/controller.npz``): the discretization
    with the prewarp frequency actually used, the limits, the fault policy, name, study hash."""
    dep = s.deploy
    prewarp = dctrl.prewarp_hz
    # the controller core's own limits, as rcrid.sim.setup.make_setup sets them: the DAC range
    # for a SISO plant; +-1e3 for the decoupled reticle commands (Tu maps them to the DAC)
    lo, hi = ((-1e3, 1e3) if case_for(s).decoupling()[0] is not None
              else (float(dep.u_min), float(dep.u_max)))
    return {"fs_hz": float(dep.fs_hz), "method": dep.method,
            "prewarp_hz": None if dep.method != "tustin" or prewarp is None else float(prewarp),
            "precision": dep.precision, "u_min": lo, "u_max": hi,
            "input_names": None, "output_names": None, "input_units": None,
            "max_error": s.deploy_max_error(), "fault_hold_samples": int(dep.fault_hold_samples),
            "name": dep.name, "study_hash": s.hash()}


def _case(s: Study, p: StageResults | None = None):
    """The study's plant case; a case without a model of the machine gets the identified
    model P_hat of the selected order (from the synthesis or discretization result)."""
    case = case_for(s)
    if case.needs_identified_model and p is not None:
        for res in (p.synthesis, p.discretization):
            if res is not None and res.P_hat is not None:
                case.use_identified_model(res.P_hat, res.nx)
                break
    return case


def _deploy_gain(s: Study) -> float:
    """Model input units per volt (the actuator constant for force-input plants)."""
    return case_for(s).input_gain()


def _require_deployable(s: Study) -> None:
    if not case_for(s).deployable:
        raise NotApplicable(f"no plant FMU for plant kind {s.plant.kind!r}")


def _deploy_controller(s: Study, p: StageResults):
    """The controller that is deployed (the case embeds it, e.g. a reticle block controller
    in the 6 DOFs with C_exp on the other DOFs)."""
    return _case(s, p).embed_controller(p.synthesis.C_deploy)


def _stage_discretization(ctx: Context, p: StageResults) -> DiscretizationResult:
    from rcrid.codegen.discretize import discretization_report, discretize

    s = ctx.study
    _require_deployable(s)
    C = _deploy_controller(s, p)
    case = _case(s, p)
    design_plant = case.deploy_plant()
    dep = s.deploy
    prewarp = (dep.prewarp_hz if dep.prewarp_hz else None) if dep.prewarp else None
    dctrl = discretize(C, dep.fs_hz, dep.method,
                       prewarp_hz=prewarp if dep.method == "tustin" else None,
                       plant=design_plant if (dep.method == "tustin" and dep.prewarp
                                              and prewarp is None) else None)
    rep = discretization_report(dctrl, plant=design_plant, delay_samples=dep.delay_samples)
    return DiscretizationResult(controller=C, dctrl=dctrl, report=rep, P_hat=p.synthesis.P_hat,
                                nx=p.synthesis.nx, verification=case.verification_note())


def _deploy_plant(s: Study, p: StageResults | None = None):
    """Continuous plant from the controller outputs (V) to the controlled coordinates."""
    return _case(s, p).deploy_plant()


def _stage_artifacts(ctx: Context, p: StageResults) -> ArtifactsResult:
    from rcrid.ctrlio import save_controller
    from rcrid.hil.rehearsal import study_signals

    s = ctx.study
    _require_deployable(s)
    dctrl = p.discretization.dctrl
    # the deployed (continuous) controller with the options that regenerate its C sources
    opts = _codegen_options(s, dctrl)
    ctrl_file = save_controller(ctx.run.artifact("deploy/controller.npz"),
                                p.discretization.controller,
                                {"study": s.name, "study_hash": s.hash(), "units_in": "m",
                                 "units_out": "V", "deploy": opts}, output_units="V")
    setup = _case(s, p).setup(ctx.run.artifact("deploy"), dctrl, controller_file=ctrl_file)
    from rcrid.hil.dbc import write_dbc

    # frames sized for the [cosim] scenario; the hil stage rehearses with this very layout
    hil_frames = study_signals(s, setup)
    dbc = write_dbc(hil_frames[0], ctx.run.artifact("deploy/can.dbc"))
    arts = {"dbc": dbc, "deploy_controller": ctrl_file}
    for v, path in setup.controller_fmus.items():
        arts[f"controller_fmu_fmi{v}"] = path
    for v, path in setup.plant_fmus.items():
        arts[f"plant_fmu_fmi{v}"] = path
    src = Path(setup.controller_fmus[min(setup.controller_fmus)]).parent
    for c in sorted(src.glob("*.[ch]")):
        arts[f"c_{c.suffix[1:]}_{c.stem}"] = c
    return ArtifactsResult(setup=setup, hil_frames=hil_frames, files=arts)


def _stage_cosim(ctx: Context, p: StageResults) -> CosimStageResult:
    from rcrid.cases import scenario_from_study
    from rcrid.plots import cosim_figures
    from rcrid.sim.results import save_results

    s = ctx.study
    _require_deployable(s)
    setup = p.artifacts.setup
    sc = scenario_from_study(s, setup)
    res = setup.run(sc, engine="c", fmi_version=2)
    ref = setup.reference(sc)
    from rcrid.verify import quantization_flips, reference_deviation

    dev = reference_deviation(res.m, ref.m, quant=sc.quant, Ty=setup.loop.Ty)
    flips = quantization_flips(res.m, ref.m, quant=sc.quant, Ty=setup.loop.Ty)
    paths = save_results(res, ctx.run.artifact("cosim"))
    paths.update(cosim_figures(res, ctx.run.figures_dir))
    summ = res.summary()
    summ["max_rel_deviation_from_reference"] = dev
    summ["reference_quantization_flips"] = flips
    return CosimStageResult(summary=summ, result=res,
                            files={f"cosim_{k}": pth for k, pth in paths.items()})


def _stage_hil(ctx: Context, p: StageResults) -> HILStageResult:
    from rcrid.hil.rehearsal import rehearse

    s = ctx.study
    _require_deployable(s)
    setup = p.artifacts.setup
    # lock-step on the virtual bus: plant FMU, generated C controller through ctypes
    res = rehearse(s, setup, ctx.run.artifact("hil/c"), transport="virtual", mode="lockstep",
                   signals=p.artifacts.hil_frames)
    from rcrid.hil.record import save_result

    paths = save_result(res, ctx.run.artifact("hil"), log_format="blf")
    return HILStageResult(summary=res.summary(), result=res,
                          files={f"hil_{k}": pth for k, pth in paths.items()})


def _stage_report(ctx: Context, p: StageResults) -> ReportResult:
    from rcrid.report import build_report

    path = build_report(ctx.study, ctx.run, p)
    return ReportResult(path=str(path), files={"report": path})


STAGES: list[StageDef] = [
    StageDef("frf", "plant FRF (model, file or closed-loop experiment)",
             ("plant", "frf", "deploy", "controller"), (), _stage_frf),
    StageDef("experimental", "experimental controller C_exp and loop-shaping weights",
             ("design", "controller"), ("frf",), _stage_experimental),
    StageDef("identification", "model sets P_RCR(nx) and order selection",
             ("design",), ("frf", "experimental"), _stage_identification),
    StageDef("synthesis", "skewed-mu DK-iteration and controller reduction",
             ("synthesis", "deploy"), ("frf", "experimental", "identification"),
             _stage_synthesis),
    StageDef("discretization", "discrete controller at the target sample rate",
             ("deploy",), ("synthesis",), _stage_discretization),
    StageDef("artifacts", "C sources, controller FMUs, plant FMUs, DBC",
             ("deploy", "hil", "cosim"), ("discretization",), _stage_artifacts),
    StageDef("cosim", "co-simulation of the controller FMU against the plant FMU",
             ("cosim",), ("artifacts",), _stage_cosim),
    StageDef("hil", "lock-step HIL rehearsal on the virtual CAN bus",
             ("cosim", "hil"), ("artifacts",), _stage_hil),
    StageDef("report", "self-contained HTML report", ("study",),
             ("frf", "experimental", "identification", "synthesis", "discretization",
              "artifacts", "cosim", "hil"), _stage_report, cached=False),
]


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------
def _load_cache(path: Path, key: str, root: Path, refused: list[str] | None = None,
                stage: str | None = None) -> StageResult | None:
    """The cached result of a stage, or None (missing, other key, or refused).

    ``stage`` (default: the file's name) selects the result class the payload is rebuilt
    as (:meth:`rcrid.stages.StageResult.from_cache_payload`). A refusal is a warning the
    first time in a run (``refused`` collects them); the others go to the log file only.
    """
    from rcrid.cachefile import CacheRefused, read_cache
    from rcrid.logsetup import FILE_ONLY

    if not path.is_file():
        return None
    try:
        payload = read_cache(path, key, root)
        if payload is None:
            return None
        return RESULT_TYPES[stage or path.stem].from_cache_payload(payload)
    except CacheRefused as exc:  # never trusted: recomputed
        first = not refused
        if refused is not None:
            refused.append(path.stem)
        log.warning("cache %s refused (%s): recomputing", path.name, exc,
                    extra=None if first else FILE_ONLY)
        return None


def _store_cache(path: Path, key: str, result: StageResult, root: Path) -> None:
    from rcrid.cachefile import CacheEncodeError, CacheKeyError, write_cache

    try:
        write_cache(path, key, result.to_cache_payload(), root)
    except (CacheEncodeError, CacheKeyError) as exc:
        log.warning("stage %s is not cached: %s", path.stem, exc)
        path.unlink(missing_ok=True)


def run_pipeline(study: Study, out: str | Path, *, force: bool = False,
                 command: str = "run", echo: Callable[[str], None] | None = print) -> dict:
    """Run every stage of ``study`` into the run folder ``out``.

    Parameters
    ----------
    study : Study
    out : str or Path
        Run folder. Refused when it exists and is not empty, unless ``force``; with ``force``
        the stages whose cache key is unchanged are loaded instead of recomputed.
    command : str
        Recorded in results.json/manifest.json.
    echo : callable or None
        Receives one line per stage (start, cached, done, not applicable); not called when
        progress output is off (``--quiet``, :func:`rcrid.progress.set_quiet`).

    Returns
    -------
    dict
        results.json content.

    Raises
    ------
    PipelineError
        A stage failed; results.json names it and every finished stage's artifacts stay.
    """
    from rcrid.progress import is_quiet

    say = echo if echo is not None and not is_quiet() else (lambda _m: None)
    check_study_inputs(study)
    keys = stage_keys(study)
    done = StageResults()
    skipped: dict[str, str] = {}
    refused: list[str] = []
    with RunFolder(out, force=force, command=command, study=study) as run:
        ctx = Context(study, run)
        run.results["fbw_hz"] = study.design.fbw_hz
        run.results["fs_hz"] = study.deploy.fs_hz
        cache_dir = run.path / "cache"
        n = len(STAGES)
        for i, st in enumerate(STAGES, 1):
            # the report shows whatever exists; every other stage needs all its inputs
            blocked = [d for d in st.needs if d in skipped] if st.name != "report" else []
            if blocked:
                skipped[st.name] = f"needs {', '.join(blocked)}"
                run.results["stages"][st.name] = {"status": "not applicable",
                                                  "reason": skipped[st.name]}
                say(f"[{i}/{n}] {st.name}: not applicable ({skipped[st.name]})")
                continue
            if st.name == "report":  # the [verify] gates, before the report that shows them
                from rcrid.verify import verify_pipeline

                run.results["verify"] = verify_pipeline(study, done, run.results)
            inputs = done.only(st.needs)
            cpath = cache_dir / f"{st.name}.npz"
            result = (_load_cache(cpath, keys[st.name], run.path, refused, st.name)
                      if st.cached else None)
            if result is not None:
                done.set(st.name, result)
                run.results["stages"][st.name] = {"status": "cached", "key": keys[st.name]}
                _record(run, st.name, result)
                say(f"[{i}/{n}] {st.name}: cached")
                continue
            say(f"[{i}/{n}] {st.name}: {st.what} ...")
            t0 = time.perf_counter()
            try:
                with run.stage(st.name) as entry:
                    try:
                        result = st.func(ctx, inputs)
                    except NotApplicable as exc:
                        entry["reason"] = str(exc)
                        result = None
                    entry["key"] = keys[st.name]
            except KeyboardInterrupt:
                run.results["interrupted_stage"] = st.name
                raise
            except Exception as exc:
                run.results["failed_stage"] = st.name
                raise PipelineError(st.name, exc) from exc
            if result is None:
                skipped[st.name] = run.results["stages"][st.name]["reason"]
                run.results["stages"][st.name]["status"] = "not applicable"
                say(f"[{i}/{n}] {st.name}: not applicable ({skipped[st.name]})")
                continue
            done.set(st.name, result)
            if st.cached:
                _store_cache(cpath, keys[st.name], result, run.path)
            _record(run, st.name, result)
            run.write_results()
            say(f"[{i}/{n}] {st.name}: done in {time.perf_counter() - t0:.1f} s")
        return run.results


# --------------------------------------------------------------------------------------------
# results.json
# --------------------------------------------------------------------------------------------
def _eval_row(ev, order: int | None = None) -> dict:
    bw = [float(b) for b in np.atleast_1d(ev.bandwidth_hz)]
    return {"bandwidth_hz": bw[0] if len(bw) == 1 else bw, "J_true": ev.J_Po,
            "J_nominal": ev.J_Phat, "J_worst_case": ev.J_WC,
            "J_worst_case_lower": ev.J_WC_lower, "f_peak_hz": ev.f_peak_hz,
            "J_worst_case_peak": ev.J_WC_peak, "J_worst_case_band": ev.J_WC_band,
            "f_peak_band_hz": ev.f_peak_band_hz, "J_worst_case_lines": ev.J_WC_lines,
            "off_band_excess": ev.off_band_excess, "certificate": ev.certificate,
            "certificate_band": ev.certificate_band,
            "order": int(ev.order if order is None else order),
            "stable_with_Po": bool(ev.stable_Po),
            "max_closed_loop_pole_real": float(np.max(np.real(ev.poles_Po)))}


def cosim_saturation(study: Study, res) -> dict:
    """Saturated samples per actuator and the recovery time of a co-simulation result
    (:func:`rcrid.verify.saturation_recovery`: band ``verify.settle_band_m``, errors of the
    translational coordinates)."""
    from rcrid.verify import saturation_recovery, translational_errors

    _, e = translational_errors(res)
    return saturation_recovery(res.t, res.sat, e, study.verify.settle_band_m,
                               names=res.input_names)


def _record(run: RunFolder, name: str, result: StageResult) -> None:
    """Copy a stage's files and figures into results.json (the keys of docs/results.md).

    Called for computed and for cached stages alike, so that a rerun lists every file.
    """
    for key, path in result.files.items():
        if Path(path).is_file():
            run.add_artifact(key, path)
    r = run.results
    if isinstance(result, FRFResult):
        r["frf"] = result.info
    elif isinstance(result, ExperimentalResult):
        bw = [float(b) for b in result.bandwidth_hz]
        r["experimental"] = {"bandwidth_hz": bw[0] if len(bw) == 1 else bw,
                             "J_true": result.J_true, "J_true_grid": result.J_true_grid,
                             "J_nominal": None, "J_worst_case": None,
                             "order": int(result.C_exp.nstates),
                             "controller": result.controller}
    elif isinstance(result, IdentificationResult):
        r["orders"] = result.orders
        r["phi"] = result.phi
        r["selected_order"] = result.selected_order
        r["identification_failures"] = result.failed
        r["frequency_sets"] = result.band
        r["order_rule"] = {"nx0": result.nx0_used, "nx1": result.nx1_used,
                           "note": result.order_rule_note}
        sel = next(o for o in result.orders if o["nx"] == result.selected_order)
        r.setdefault("experimental", {}).update(J_nominal=sel["J_nominal"],
                                                J_worst_case=sel["J_worst_case"])
        r["gamma_selected"] = sel["gamma"]
    elif isinstance(result, SynthesisResult):
        ex = _eval_row(result.eval_exp)
        r["experimental"] = {**r.get("experimental", {}), **ex}
        rob = _eval_row(result.eval_rp)
        rob.update(order_full=result.order_full, order_reduced=result.order_reduced,
                   dk_iterations=len(result.dk.history) - 1,
                   dk_best_iteration=result.dk.best_iteration,
                   dk_stop_reason=result.dk.stop_reason,
                   dk_seconds=round(result.dk_seconds, 3), reduction=result.reduction)
        r["robust"] = rob
        r["true_plant"] = result.true_plant
        r["theorem_checks"] = to_jsonable(result.theorem.__dict__)
        r["dk_history"] = [to_jsonable(h.__dict__) for h in result.dk.history]
    elif isinstance(result, DiscretizationResult):
        r["verification"] = {"against": result.verification}
        rep = result.report
        r["discrete"] = {"max_rel_response_error": rep.get("freqresp_max_rel_err"),
                         "closed_loop_stable": rep.get("closed_loop_stable"),
                         **to_jsonable(rep)}
    elif isinstance(result, CosimStageResult | HILStageResult):
        r[name] = to_jsonable(result.summary)
        if isinstance(result, CosimStageResult):
            # computed here, not in the (cached) stage: the band is a [verify] key
            r[name]["saturation"] = to_jsonable(cosim_saturation(run.study, result.result))
