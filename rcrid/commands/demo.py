"""``rcrid demo``: run the pipeline stages that this installation provides, honestly.

The demo runs the study ``three_mass_3p5hz`` (or ``--study``) into a run folder. The
stages are discovered at run time: each names the modules and functions it needs, and a
stage runs only when they import. At the end the demo lists, stage by stage, what ran,
what is installed but not yet part of the demo, and what is not available yet. It never
reports a stage it did not run.
"""

from __future__ import annotations

import argparse
import importlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from rcrid.progress import progress
from rcrid.runfolder import RunFolder
from rcrid.study import Study, load_study

log = logging.getLogger(__name__)

DEFAULT_STUDY = "three_mass_3p5hz"


@dataclass
class Context:
    """What the stages share: the study, the run folder and the results of earlier stages."""

    study: Study
    run: RunFolder
    state: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Stage:
    """One pipeline stage of the demo.

    Attributes
    ----------
    name : str
        Short name, used in results.json["stages"].
    what : str
        One line saying what the stage does.
    requires : tuple of str
        ``"module"`` or ``"module:attribute"`` entries that must import.
    run : callable or None
        ``run(ctx) -> str`` (a one-line summary); ``None`` when the demo does not drive the
        stage yet even if its modules are installed.
    needs : tuple of str
        Earlier stages whose results this one uses.
    """

    name: str
    what: str
    requires: tuple[str, ...]
    run: Callable[[Context], str] | None = None
    needs: tuple[str, ...] = ()


# ----------------------------------------------------------------------------------------
# availability
# ----------------------------------------------------------------------------------------
def missing_requirements(requires: tuple[str, ...]) -> list[str]:
    """The entries of ``requires`` that do not import (with the reason)."""
    out = []
    for req in requires:
        mod_name, _, attr = req.partition(":")
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name and (mod_name == exc.name or mod_name.startswith(exc.name + ".")):
                out.append(req)
            else:  # the module exists but one of its own imports is missing
                out.append(f"{req} (import fails: {exc})")
            continue
        except Exception as exc:  # present but broken: say so
            out.append(f"{req} (import fails: {type(exc).__name__}: {exc})")
            continue
        if attr and not hasattr(mod, attr):
            out.append(req)
    return out


# ----------------------------------------------------------------------------------------
# stage implementations
# ----------------------------------------------------------------------------------------
def _plant_function(kind: str) -> str:
    return {"three_mass": "three_mass", "two_mass": "two_mass",
            "reticle_stage": "reticle_stage"}[kind]


def _grid(study: Study):
    import numpy as np

    f = study.frf
    return np.logspace(np.log10(f.f_min_hz), np.log10(f.f_max_hz), f.n_points)


def _model(study: Study):
    """The plant model of the study as a python-control StateSpace.

    The reticle stage is returned decoupled (Ty P Tu), restricted to ``design.block``.
    """
    import control
    import numpy as np

    import rcrid.plants as plants

    kind = study.plant.kind
    definition = None
    if study.plant.file:
        definition = plants.load_plant_file(
            study.resolve(study.plant.file), setting=study.plant.setting
        )
    if kind == "reticle_stage":
        stage = definition if definition is not None else plants.reticle_stage()
        P = stage.decoupled()
        if study.design.block:
            from rcrid.study import RETICLE_DOFS

            idx = [RETICLE_DOFS.index(d) for d in study.design.block]
            P = control.ss(P.A, P.B[:, idx], P.C[idx, :], P.D[np.ix_(idx, idx)])
            # the other DOFs' rigid-body modes are uncontrollable from the block: drop them
            P = control.minreal(P, verbose=False)
        return P
    if definition is not None:
        return definition.ss
    if kind == "three_mass":
        return plants.three_mass()
    return plants.two_mass(setting=study.plant.setting)


def _stage_study(ctx: Context) -> str:
    s = ctx.study
    ctx.run.results["fbw_hz"] = s.design.fbw_hz
    ctx.run.results["fs_hz"] = s.deploy.fs_hz
    return f"{s.name}: {s.plant.kind}, f_BW = {s.design.fbw_hz:g} Hz, hash {s.hash()[:12]}"


def _stage_frf(ctx: Context) -> str:
    from rcrid.frf import FRF, freqresp, load_frf, save_frf

    s = ctx.study
    if s.frf.source == "file":
        frf = load_frf(s.resolve(s.frf.file))
        P = None
    else:
        P = _model(s)
        f = _grid(s)
        H = freqresp(P, f)
        frf = FRF(f_hz=f, H=H)
        frf.validate()
    path = ctx.run.artifact("frf.npz")
    save_frf(frf, path)
    ctx.run.add_artifact("frf", path)
    ctx.state.update(frf=frf, P=P)
    ny, nu = frf.H.shape[1:]
    ctx.run.results["frf"] = {
        "source": s.frf.source, "n_points": int(frf.f_hz.size), "ny": int(ny), "nu": int(nu),
        "f_min_hz": float(frf.f_hz[0]), "f_max_hz": float(frf.f_hz[-1]),
    }
    fig = _plot_frf(frf, ctx.run.figure("frf.png"))
    if fig:
        ctx.run.add_artifact("figure_frf", fig)
    return f"{frf.f_hz.size} lines, {ny}x{nu}, {frf.f_hz[0]:g}..{frf.f_hz[-1]:g} Hz -> " \
        f"{ctx.run.relpath(path)}"


def _stage_experimental(ctx: Context) -> str:
    import numpy as np

    from rcrid.closedloop import bandwidth, check_closed_loop_stable, criterion_J
    from rcrid.controllers import experimental_controller
    from rcrid.weights import loop_shaping_weights

    s = ctx.study
    P = ctx.state["P"] if ctx.state.get("P") is not None else ctx.state["frf"]
    f = ctx.state["frf"].f_hz
    fbw = s.design.fbw_hz
    C = experimental_controller(fbw, P)
    W = loop_shaping_weights(fbw, P)
    if ctx.state.get("P") is not None:
        check_closed_loop_stable(P, C)
    bw = np.atleast_1d(bandwidth(P, C, f))
    J = criterion_J(P, C, W, f)
    J_true = float(J.exact) if J.exact is not None else float(J.grid)
    ctx.state.update(C_exp=C, weights=W)
    ctx.run.results["experimental"] = {
        "bandwidth_hz": float(bw[0]) if bw.size == 1 else [float(b) for b in bw],
        "J_true": J_true,
        "J_true_grid": float(J.grid),
        "J_nominal": None,      # needs the identified nominal model
        "J_worst_case": None,   # needs the model set and skewed-mu
        "order": int(C.nstates),
    }
    fig = _plot_loop(P, C, W, f, ctx.run.figure("loop_cexp.png"))
    if fig:
        ctx.run.add_artifact("figure_loop_cexp", fig)
    bws = ", ".join(f"{b:.4g}" for b in bw)
    return f"C_exp ({C.nstates} states): bandwidth {bws} Hz, J(Po, C_exp) = {J_true:.6g}"


def _plot_frf(frf, path):
    import numpy as np

    try:
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - matplotlib is a dependency
        return None
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax_m, ax_p = fig.subplots(2, 1, sharex=True)
    ny, nu = frf.H.shape[1:]
    for i in range(ny):
        for j in range(nu):
            h = frf.H[:, i, j]
            ax_m.loglog(frf.f_hz, np.abs(h), label=f"{i + 1},{j + 1}" if ny * nu > 1 else None)
            ax_p.semilogx(frf.f_hz, np.degrees(np.unwrap(np.angle(h))))
    ax_m.set_ylabel("magnitude")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    ax_m.set_title("plant FRF")
    if ny * nu > 1:
        ax_m.legend(fontsize="small", ncol=min(ny, 4))
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    fig.savefig(path, dpi=110)
    return path


def _plot_loop(P, C, W, f, path):
    import numpy as np
    from matplotlib.figure import Figure

    from rcrid.frf import freqresp

    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    L = freqresp(P, f) @ freqresp(C, f) if not hasattr(P, "H") else P.H @ freqresp(C, f)
    for i in range(L.shape[1]):
        ax.loglog(f, np.abs(L[:, i, i]), label=f"|P C_exp| loop {i + 1}")
    try:
        Ps = W.shaped_plant(P.H if hasattr(P, "H") else freqresp(P, f), f)
        for i in range(Ps.shape[1]):
            ax.loglog(f, np.abs(Ps[:, i, i]), "--", label=f"|W2 P W1| loop {i + 1}")
    except Exception as exc:  # the figure is a convenience; never fail the stage for it
        log.debug("shaped plant not plotted: %s", exc)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude")
    ax.set_title("open loop with C_exp")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    fig.savefig(path, dpi=110)
    return path


# ----------------------------------------------------------------------------------------
# the stage list
# ----------------------------------------------------------------------------------------
def stages_for(study: Study) -> list[Stage]:
    """The demo's stages for ``study``, in pipeline order."""
    if study.frf.source == "experiment":
        frf = Stage("frf", "FRF from the closed-loop experiment through the plant FMU",
                    ("rcrid.cosim", "rcrid.estimation", "rcrid.multisine", "codegen.plantfmu"))
    elif study.frf.source == "file":
        frf = Stage("frf", "FRF from the study's data file",
                    ("rcrid.frf:load_frf", "rcrid.frf:save_frf"), _stage_frf, ("study",))
    else:
        req = ("rcrid.frf:FRF", "rcrid.frf:freqresp", "rcrid.frf:save_frf",
               f"rcrid.plants:{_plant_function(study.plant.kind)}")
        if study.plant.file:
            req += ("rcrid.plants:load_plant_file",)
        frf = Stage("frf", "exact FRF of the plant model on the study's grid", req,
                    _stage_frf, ("study",))
    return [
        Stage("study", "load and validate the study", ("rcrid.study:load_study",),
              _stage_study),
        frf,
        Stage("experimental", "experimental controller C_exp, loop-shaping weights, "
              "bandwidth and J(Po, C_exp)",
              ("rcrid.controllers:experimental_controller", "rcrid.weights:loop_shaping_weights",
               "rcrid.closedloop:bandwidth", "rcrid.closedloop:criterion_J",
               "rcrid.closedloop:check_closed_loop_stable"),
              _stage_experimental, ("frf",)),
        Stage("identification", "coprime-factor model set for each order, order selection",
              ("rcrid.coprime", "rcrid.rmfd", "rcrid.fit", "rcrid.modelset", "rcrid.ordersel")),
        Stage("synthesis", "skewed-mu DK-iteration and controller reduction",
              ("rcrid.genplant", "rcrid.skewmu", "rcrid.hinf", "rcrid.dk", "rcrid.reduction",
               "rcrid.evaluate")),
        Stage("discretization", "discrete controller at the target sample rate",
              ("codegen.discretize", "codegen.realization")),
        Stage("c_code", "C sources of the controller, compiled and checked through ctypes",
              ("codegen.csource", "codegen.cbinding")),
        Stage("fmus", "controller FMUs (FMI 2 and 3) and the plant FMU",
              ("codegen.fmu", "codegen.plantfmu")),
        Stage("cosim", "co-simulation of the controller FMU against the plant FMU",
              ("rcrid.cosim", "rcrid.scenarios")),
        Stage("hil", "lock-step HIL rehearsal on the virtual CAN bus",
              ("hil.dbc", "hil.e2e", "hil.target", "hil.node")),
        Stage("report", "self-contained HTML report", ("rcrid.report",)),
    ]


# ----------------------------------------------------------------------------------------
# command
# ----------------------------------------------------------------------------------------
def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the available pipeline stages on a shipped study",
        description=(
            "Run the pipeline stages that this installation provides on the study "
            f"{DEFAULT_STUDY!r} (or --study) and list the stages that are not available yet."
        ),
    )
    p.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--force", action="store_true",
                   help="write into DIR even if it is not empty (nothing is deleted)")
    p.add_argument("--study", default=DEFAULT_STUDY, metavar="STUDY",
                   help=f"study file or shipped study name (default {DEFAULT_STUDY})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    study = load_study(args.study)
    stages = stages_for(study)
    rows: list[tuple[str, str, str]] = []   # (stage, status, detail)
    failed = None
    with RunFolder(args.out, force=args.force, command="demo", study=study) as folder:
        ctx = Context(study=study, run=folder)
        done: set[str] = set()
        for stage in progress(stages, desc="demo", unit="stage"):
            missing = missing_requirements(stage.requires)
            if missing:
                rows.append((stage.name, "not yet available", "missing " + ", ".join(missing)))
                continue
            if stage.run is None:
                rows.append((stage.name, "installed, not yet in the demo", stage.what))
                continue
            blocked = [n for n in stage.needs if n not in done]
            if blocked or failed:
                why = f"needs {', '.join(blocked)}" if blocked else f"after failure of {failed}"
                rows.append((stage.name, "skipped", why))
                continue
            try:
                with folder.stage(stage.name):
                    summary = stage.run(ctx)
            except Exception as exc:
                failed = stage.name
                rows.append((stage.name, "FAILED", f"{type(exc).__name__}: {exc}"))
                log.debug("stage %s failed", stage.name, exc_info=True)
                continue
            done.add(stage.name)
            rows.append((stage.name, "done", summary))
        folder.results["demo"] = {
            "study": study.name,
            "stages": [{"stage": n, "status": s, "detail": d} for n, s, d in rows],
        }
    _print_summary(study, args.out, rows)
    if failed:
        print(f"rcrid demo: stage {failed!r} failed; finished stages are kept in {args.out}")
        return 1
    return 0


def _print_summary(study: Study, out, rows) -> None:
    print(f"rcrid demo: study {study.name} -> {out}")
    width = max(len(r[0]) for r in rows)
    swidth = max(len(r[1]) for r in rows)
    for name, status, detail in rows:
        print(f"  {name:<{width}}  {status:<{swidth}}  {detail}")
    pending = [r[0] for r in rows if r[1] not in ("done",)]
    if pending:
        print("not yet available in the demo: " + ", ".join(pending))
    else:
        print("all stages ran")
