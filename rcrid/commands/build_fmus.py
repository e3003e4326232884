"""``rcrid build-fmus``: build the plant FMUs (FMI 2.0 and 3.0 co-simulation).

Default: every plant data file shipped in ``fmus/`` (three_mass, two_mass and
reticle_stage ``.toml``) -> ``fmus/build/<name>_fmi2.fmu`` and ``fmus/build/<name>_fmi3.fmu``.
The internal step defaults to the file's deployment sample time (1e-4 s).
"""

from __future__ import annotations

import logging
from pathlib import Path

from rcrid.errors import InputError

log = logging.getLogger(__name__)



def default_plants() -> tuple[str, ...]:
    """Names of the plant data files shipped in ``fmus/`` (built by default)."""
    from rcrid.codegen.plantfmu import _fmus_dir

    return tuple(sorted(p.stem for p in _fmus_dir().glob("*.toml")))


def default_build_dir() -> Path:
    """``fmus/build`` next to the shipped plant data files."""
    from rcrid.codegen.plantfmu import _fmus_dir

    return _fmus_dir() / "build"


def plant_file(name: str) -> Path:
    """Path of the shipped data file ``fmus/<name>.toml``."""
    from rcrid.codegen.plantfmu import _fmus_dir

    p = _fmus_dir() / f"{name}.toml"
    if not p.is_file():
        raise InputError(f"no plant data file {p}; available: "
                         + ", ".join(sorted(q.stem for q in p.parent.glob('*.toml'))))
    return p


def load_plant_model(path):
    """Read and validate a plant data file into a :class:`rcrid.codegen.plantfmu.PlantModel`.

    Validation (missing or inconsistent fields, named in the error) is done by
    :func:`rcrid.plants.load_plant_file`; a file that fails it is refused here, before
    anything is generated.
    """
    from rcrid.codegen.plantfmu import plant_model_from_definition
    from rcrid.plants import load_plant_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"plant data file not found: {path}")
    return plant_model_from_definition(load_plant_file(path))


def plant_step(model, default: float = 1e-4) -> float:
    """Internal step h: the model's deployment sample time, else ``default``."""
    ts = getattr(model, "ts", None)
    return float(ts) if ts else default


def build_plant_file(path, out_dir=None, *, step: float | None = None,
                     versions=(2, 3)) -> dict[int, Path]:
    """Build the plant FMUs of one data file; returns FMI version -> ``.fmu`` path."""
    from rcrid.codegen.plantfmu import build_plant_fmus

    model = load_plant_model(path)
    out = Path(out_dir) if out_dir is not None else default_build_dir()
    return build_plant_fmus(model, out, step=step or plant_step(model), versions=versions)


def build_default_plant_fmus(out_dir=None, versions=(2, 3)) -> dict[tuple[str, int], Path]:
    """Build every shipped plant FMU; returns ``(name, version) -> path``."""
    paths = {}
    for name in default_plants():
        for v, p in build_plant_file(plant_file(name), out_dir, versions=versions).items():
            paths[(name, v)] = p
    return paths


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
    files = args.plant_files or [plant_file(n) for n in default_plants()]
    if args.step is not None and not args.step > 0:
        raise InputError(f"--step must be positive, got {args.step}")
    for f in files:
        for v, path in build_plant_file(f, args.out, step=args.step,
                                        versions=tuple(args.fmi)).items():
            print(f"FMI {v}.0: {path}")
    return 0
