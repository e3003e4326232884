"""``rcrid cosim``: co-simulate the controller FMU against the plant FMU for a study.

``STUDY_OR_RUN`` is a study or a run folder; the controller is the run's robust controller
when there is one (read with :mod:`rcrid.ctrlio`, in volts), else the study's C_exp. The
scenario is the study's ``[cosim]`` table; ``cosim.npz``, ``cosim.csv``, the summary, plots,
C sources and FMUs go to the run folder ``--out``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from rcrid.errors import InputError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "cosim",
        help="co-simulate the controller FMU against the plant FMU",
        description=(
            "Build the controller and plant FMUs of STUDY_OR_RUN, run the study's [cosim] "
            "scenario (jerk-limited move, step disturbances, seeded sensor noise) with the "
            "study's computational delay (deploy.delay_samples), and write results and plots "
            "to --out."
        ),
    )
    p.add_argument("target", metavar="STUDY_OR_RUN", help="study file/name or run folder")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--force", action="store_true", help="write into a non-empty folder")
    p.add_argument("--engine", choices=("c", "python", "reference"), default="c",
                   help="compiled C runner (default), Python FMU master, or the pure-Python "
                        "reference loop (no FMUs)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override cosim.duration_s")
    p.add_argument("--controller", choices=("auto", "exp"), default="auto",
                   help="auto: the run's controller if present, else C_exp; exp: C_exp")
    p.add_argument("--controller-file", default=None, metavar="NPZ",
                   help="controller file (rcrid.ctrlio) to co-simulate instead")
    from rcrid.junit import add_verify_arguments

    add_verify_arguments(p)
    p.set_defaults(func=run)


def _resolve(target: str):
    """``(study, run folder or None)`` of a study file, a shipped study's name or a run
    folder. A run folder is all of one run: one whose last run did not end ``ok`` (its
    artifacts may be an earlier run's) or whose results belong to another study than its
    ``study.toml`` is refused."""
    import json

    from rcrid.study import load_study

    p = Path(target)
    if p.is_dir():
        st = p / "study.toml"
        if not st.is_file():
            raise InputError(f"{p} is a folder but not a run folder (no study.toml)")
        study = load_study(st)
        rj = p / "results.json"
        try:
            res = json.loads(rj.read_text()) if rj.is_file() else {}
        except (ValueError, UnicodeDecodeError):
            res = {}  # a damaged results.json is reported where its content is needed
        status = res.get("status") if isinstance(res, dict) else None
        if status is not None and status != "ok":
            raise InputError(
                f"{p}: its last run ended {status!r} (results.json), so its artifacts may be "
                f"an earlier run's; finish it with `rcrid run {st} --out {p} --force`, or "
                "give the study instead of the folder")
        h = res.get("study_hash") if isinstance(res, dict) else None
        if h is not None and h != study.hash():
            raise InputError(
                f"{p}: results.json belongs to another study (hash {h}) than its study.toml "
                f"({study.hash()}); rerun `rcrid run {st} --out {p} --force`")
        return study, p
    return load_study(target), None


def _run_controller(run_dir: Path | None, study=None):
    """The controller of a run folder, in V (:func:`rcrid.cases.load_controller_for_study`),
    and its path: artifact ``controller`` in results.json, else ``artifacts/controller.npz``;
    ``(None, None)`` when there is none (or no run folder)."""
    from rcrid.ctrlio import find_run_controller

    if run_dir is None:
        return None, None
    path = find_run_controller(run_dir)
    if path is None:
        return None, None
    if study is None:
        study, _ = _resolve(str(run_dir))
    return _load(path, study), str(path)


def _load(path, study):
    """A controller file for ``study``, outputs in V (see :mod:`rcrid.ctrlio`)."""
    from rcrid.cases import load_controller_for_study

    return load_controller_for_study(path, study)[0]


def run(args: argparse.Namespace) -> int:
    from rcrid.cases import scenario_from_study, setup_for_study
    from rcrid.jsonable import to_jsonable
    from rcrid.junit import check_junit_target
    from rcrid.pipeline import cosim_saturation
    from rcrid.plots import cosim_figures
    from rcrid.runfolder import RunFolder
    from rcrid.sim.results import save_results

    check_junit_target(getattr(args, "junit", None), force=args.force, inputs=[args.target])
    study, run_dir = _resolve(args.target)
    if args.controller_file:
        C, c_src = _load(args.controller_file, study), str(args.controller_file)
    elif args.controller == "exp":
        C, c_src = None, None
    else:
        C, c_src = _run_controller(run_dir, study)
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration must be > 0, got {args.duration}")
    if args.duration is not None:
        from rcrid.study import check_samples

        check_samples(args.duration, study.deploy.fs_hz, "--duration")
    with RunFolder(args.out, force=args.force, command="cosim", study=study) as rf:
        with rf.stage("build"):
            setup = setup_for_study(study, rf.artifact("fmus"), controller=C,
                                    versions=(args.fmi,), run_dir=run_dir)
        ctrl_desc = c_src or f"C_exp at f_BW = {study.design.fbw_hz:g} Hz"
        with rf.stage("cosim"):
            sc = scenario_from_study(study, setup, duration_s=args.duration)
            res = setup.run(sc, engine=args.engine, fmi_version=args.fmi)
            paths = save_results(res, rf.artifacts_dir)
            paths.update(cosim_figures(res, rf.figures_dir))
        for k, pth in paths.items():
            rf.add_artifact(f"cosim_{k}", pth)
        rf.add_artifact("controller_fmu", setup.controller_fmus[args.fmi])
        rf.add_artifact("plant_fmu", setup.plant_fmus[args.fmi])
        summ = res.summary()
        summ["controller"] = ctrl_desc
        summ["saturation"] = to_jsonable(cosim_saturation(study, res))
        rf.results["cosim"] = summ
        from rcrid import verify

        rf.results["verify"] = verify.for_command(study, "cosim", "cosim", verify.cosim_checks(
            study.verify, res, reference=lambda: setup.reference(sc), setup=setup))
    _print_summary(summ, study.name, args.out)
    from rcrid.junit import conclude

    return conclude(rf.results["verify"], args, study, rf.results)


def _unit(name: str) -> str:
    return "rad" if name.startswith(("q_R", "R")) else "m"


def _fmt(d: dict) -> str:
    return ", ".join(f"{k} {v:.3g} {_unit(k)}" for k, v in d.items())


def _print_summary(s: dict, name: str, out: str) -> None:
    print(f"cosim {name}: {s['n_steps']} steps of {s['Ts'] * 1e6:g} us "
          f"({s['sim_time_s']:g} s), engine {s['engine']}, controller {s['controller']}")
    print(f"  RMS tracking error   {_fmt(s['rms_error'])}")
    print(f"  peak tracking error  {_fmt(s['peak_error'])}")
    nz = {k: v for k, v in s["saturation_count"].items() if v}
    per = ", ".join(f"{k} {v}" for k, v in nz.items()) if nz else "none"
    print(f"  saturation count     {s['saturation_total']} samples ({per})")
    print(f"  real-time factor     {s['realtime_factor']:.1f}x (wall), "
          f"{s['realtime_factor_cpu']:.1f}x (CPU)")
    print(f"  results              {out}")
