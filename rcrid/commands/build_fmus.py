"""``rcrid build-fmus``: build the plant FMUs (FMI 2.0 and 3.0 co-simulation).

Default: every plant data file shipped in ``fmus/`` (three_mass, two_mass and
reticle_stage ``.toml``) -> ``fmus/build/<name>_fmi2.fmu`` and ``fmus/build/<name>_fmi3.fmu``.
The internal step defaults to the file's deployment sample time (1e-4 s). The builder is
:func:`rcrid.codegen.plantfmu.build_plant_file`.
"""

from __future__ import annotations

import logging
from pathlib import Path

from rcrid.errors import InputError

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "build-fmus",
        help="build the plant FMUs (FMI 2.0 and 3.0 co-simulation) into fmus/build",
        description="Build exact-ZOH plant FMUs from plant data files. Output: "
                    "OUT/<name>_fmi2.fmu and OUT/<name>_fmi3.fmu.",
    )
    p.add_argument("plant_files", nargs="*", metavar="PLANT_FILE",
                   help="plant data files (default: fmus/three_mass.toml, "
                        "fmus/reticle_stage.toml)")
    p.add_argument("--out", type=Path, default=None, help="output directory (default fmus/build)")
    p.add_argument("--step", type=float, default=None,
                   help="internal step h in s (default: the file's sample time, 1e-4)")
    p.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3],
                   help="FMI versions to build (default: 2 3)")
    p.set_defaults(func=run)


def run(args) -> int:
    from rcrid.codegen.plantfmu import build_plant_file
    from rcrid.plants import plant_file, shipped_plants

    files = args.plant_files or [plant_file(n) for n in shipped_plants()]
    if args.step is not None and not args.step > 0:
        raise InputError(f"--step must be positive, got {args.step}")
    for f in files:
        for v, path in build_plant_file(f, args.out, step=args.step,
                                        versions=tuple(args.fmi)).items():
            print(f"FMI {v}.0: {path}")
    return 0
