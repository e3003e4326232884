"""``rcrid demo --out DIR``: the whole pipeline on the shipped study ``three_mass_3p5hz``.

``rcrid demo`` is ``rcrid run three_mass_3p5hz`` (:mod:`rcrid.commands.run`): FRF, C_exp and
weights, identification and order selection, DK synthesis and reduction, discretization,
C sources and FMUs, co-simulation, lock-step HIL rehearsal and the report, with progress
per stage. ``--study`` runs another shipped study or a study file the same way.
"""

from __future__ import annotations

import argparse

DEFAULT_STUDY = "three_mass_3p5hz"


def register(subparsers) -> None:
    from rcrid.commands.run import add_run_arguments

    p = subparsers.add_parser(
        "demo",
        help=f"the whole pipeline on the shipped study {DEFAULT_STUDY}",
        description=(
            f"Run every stage of the shipped study {DEFAULT_STUDY!r} (or --study) into a run "
            "folder: the same as 'rcrid run'."
        ),
    )
    add_run_arguments(p)
    p.add_argument("--study", default=DEFAULT_STUDY, metavar="STUDY",
                   help=f"study file or shipped study name (default {DEFAULT_STUDY})")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rcrid.commands.run import run_study
    from rcrid.study import load_study

    return run_study(load_study(args.study), args, command="demo")
