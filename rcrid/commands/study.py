"""``rcrid study``: validate a study file and show its normalized content."""

from __future__ import annotations

import argparse
import json

from rcrid.errors import InputError
from rcrid.study import load_study, schema_reference, shipped_studies


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "study",
        help="validate a study file, list the shipped studies, show the key reference",
        description=(
            "Validate STUDY (a .toml file or the name of a shipped study) and print a "
            "summary with its content hash; --json prints every value, defaults included."
        ),
    )
    p.add_argument("study", nargs="?", metavar="STUDY", help="study file or shipped study name")
    p.add_argument("--json", action="store_true", help="print the normalized study as JSON")
    p.add_argument("--list", action="store_true", help="list the shipped studies")
    p.add_argument("--schema", action="store_true", help="print the reference of every key")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.schema:
        print(schema_reference(), end="")
        return 0
    if args.list:
        for name, path in shipped_studies().items():
            desc = load_study(path).study.description
            print(f"{name:<22} {desc}")
        return 0
    if not args.study:
        raise InputError("give a STUDY file or name, or --list / --schema")
    s = load_study(args.study)
    from rcrid.pipeline import check_study_inputs

    check_study_inputs(s)  # the data files it names: readable, consistent with the plant
    if args.json:
        print(json.dumps({"source": s.source, "hash": s.hash(), **s.to_dict()}, indent=2))
        return 0
    print(f"{s.source}: valid study {s.name!r}")
    print(f"  plant      {s.plant.kind}" + (f" ({s.plant.setting})" if s.plant.setting else ""))
    print(f"  frf        {s.frf.source}, {s.frf.n_points} points "
          f"{s.frf.f_min_hz:g}..{s.frf.f_max_hz:g} Hz")
    block = f", block {'/'.join(s.design.block)}" if s.design.block else ""
    print(f"  design     f_BW = {s.design.fbw_hz:g} Hz, orders {list(s.design.orders)}{block}")
    print(f"  deploy     {s.deploy.fs_hz:g} Hz {s.deploy.method}, "
          f"u in [{s.deploy.u_min:g}, {s.deploy.u_max:g}] V")
    print(f"  hash       {s.hash()}")
    return 0
