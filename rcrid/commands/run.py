"""``rcrid run STUDY --out DIR``: the whole pipeline for one study (see :mod:`rcrid.pipeline`).

Exit status 3 when a ``[verify]`` criterion fails (:mod:`rcrid.verify`); ``--no-verify``
reports without failing, ``--junit FILE`` writes the checks as JUnit XML.
"""

from __future__ import annotations

import argparse
import sys

from rcrid.study import load_study


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``--out``, ``--force`` and the verification options to a run-like subparser."""
    p.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--force", action="store_true",
                   help="write into an existing run folder; stages whose inputs are unchanged "
                        "are loaded from its cache")
    from rcrid.junit import add_verify_arguments

    add_verify_arguments(p)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="FRF -> model set -> robust controller -> C/FMUs -> co-simulation -> HIL -> report",
        description="Run every stage of a study into a run folder. Stages are cached by a "
                    "hash of their inputs: rerunning with --force recomputes only what a "
                    "change affects.",
    )
    p.add_argument("study", metavar="STUDY", help="study file or shipped study name")
    add_run_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return run_study(load_study(args.study), args)


def run_study(study, args: argparse.Namespace, command: str = "run") -> int:
    """Run ``study`` through every stage into ``args.out``; return the exit status."""
    from rcrid.junit import check_junit_target
    from rcrid.pipeline import PipelineError, run_pipeline

    check_junit_target(getattr(args, "junit", None), force=args.force,
                       inputs=[getattr(study, "source", None)])
    try:
        res = run_pipeline(study, args.out, force=args.force, command=command,
                           echo=lambda m: print(m, file=sys.stderr))
    except PipelineError as exc:  # a CI job still gets its JUnit file: the failed stage
        if getattr(args, "junit", None):
            from rcrid.junit import write_junit
            from rcrid.verify import failed_stage_section

            write_junit(args.junit, failed_stage_section(study, exc.stage, str(exc), command),
                        study)
        raise
    print_summary(res, args.out)
    from rcrid.junit import conclude

    return conclude(res.get("verify"), args, study, res)


def _f(x, digits=4):
    if x is None:
        return "-"
    if isinstance(x, list):
        return ", ".join(_f(v, digits) for v in x)
    return f"{x:.{digits}g}" if isinstance(x, float) else str(x)


def print_summary(res: dict, out) -> None:
    """Print the key figures of a run (the content of its results.json) to stdout."""
    print(f"rcrid {res.get('command')}: study {res.get('study')} -> {out}")
    print(f"  fBW {_f(res.get('fbw_hz'))} Hz, fs {_f(res.get('fs_hz'))} Hz, selected order "
          f"{_f(res.get('selected_order'))}, phi {_f(res.get('phi'))}")
    if res.get("orders"):
        print("    nx       gamma     J_nominal  J_worst_case  J_wc_bound      cost_W")
        for o in res["orders"]:
            print(f"  {o['nx']:4d} {_f(o['gamma']):>11} {_f(o['J_nominal']):>13} "
                  f"{_f(o['J_worst_case']):>13} {_f(o['J_wc_bound']):>11} {_f(o['cost_W']):>11}")
    for key in ("experimental", "robust"):
        e = res.get(key)
        if e:
            print(f"  {key:12s} bandwidth {_f(e.get('bandwidth_hz'))} Hz, J(Po,C) "
                  f"{_f(e.get('J_true'))}, J(P^,C) {_f(e.get('J_nominal'))}, J_WC "
                  f"{_f(e.get('J_worst_case'))}, order {_f(e.get('order'))}")
    d = res.get("discrete")
    if d:
        print(f"  discrete     max rel. response error {_f(d.get('max_rel_response_error'))}, "
              f"closed loop stable {d.get('closed_loop_stable')}")
    c = res.get("cosim")
    if c:
        print(f"  cosim        peak error {_f(list(c.get('peak_error', {}).values()))} m, "
              f"saturation {c.get('saturation_total')}, real-time factor "
              f"{_f(c.get('realtime_factor'))}x")
    h = res.get("hil")
    if h:
        print(f"  hil          {h.get('ticks')} ticks, state {h.get('final_state')}, "
              f"{_f(h.get('ticks_per_s'))} ticks/s")
    for name, st in res.get("stages", {}).items():
        if st.get("status") == "not applicable":
            print(f"  {name}: not applicable ({st.get('reason')})")
    if res.get("artifacts", {}).get("report"):
        print(f"  report       {out}/{res['artifacts']['report']}")
