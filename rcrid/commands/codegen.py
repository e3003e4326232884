"""``rcrid codegen CONTROLLER --out DIR``: C sources and controller FMUs of a controller.

Writes ``DIR/NAME.h``, ``DIR/NAME.c`` (:func:`rcrid.codegen.csource.generate_c`), the FMI 2
and 3 controller FMUs (:mod:`rcrid.codegen.controllerfmu`) and ``DIR/NAME_report.json``
(discretization report). ``CONTROLLER`` is a controller file of :mod:`rcrid.ctrlio`
(continuous, discretized here) or a plain ``.npz`` of ``A, B, C, D`` and optionally ``Ts``
(> 0: already discrete, shift form). The work is
:func:`rcrid.codegen.artifacts.generate_controller_artifacts`.
"""

from __future__ import annotations

import logging
from pathlib import Path

from rcrid.errors import InputError

log = logging.getLogger(__name__)


def check_output_folder(out, force: bool) -> Path:
    """Refuse ``out`` before any work: a file, a non-empty folder without ``force``, or a
    location that cannot be created or written."""
    import os

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise InputError(f"--out {out} is not empty; use --force to write into it (files of "
                         "the same name are replaced)")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"--out {out}: {probe} is not a writable folder")
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "codegen",
        help="generate the controller C core (.c/.h) and its FMI 2.0/3.0 FMUs",
        description="Discretize a controller (if continuous), write NAME.h and NAME.c, "
                    "build NAME_fmi2.fmu and NAME_fmi3.fmu, and a discretization report. "
                    "A controller with unstable poles is refused unless --allow-unstable. "
                    "Nothing is written unless all of it succeeds.",
    )
    p.add_argument("controller", type=Path, metavar="CONTROLLER",
                   help="controller file (rcrid.ctrlio .npz, or .npz with A, B, C, D[, Ts])")
    p.add_argument("--out", type=Path, required=True,
                   help="output directory (new or empty, unless --force)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty output directory (replacing files of the "
                        "same name)")
    p.add_argument("--name", default=None, help="C identifier (default: from the file name)")
    p.add_argument("--fs", type=float, default=None, help="sample rate in Hz (default 10000)")
    p.add_argument("--method", choices=("tustin", "zoh"), default="tustin")
    p.add_argument("--prewarp", type=float, default=None, help="Tustin prewarp frequency, Hz")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant data file (fmus/*.toml) for the crossover, the closed-loop check "
                        "and the actuator constant (a controller in N is converted to V)")
    p.add_argument("--u-max", type=float, default=10.0, help="actuator limit in V (default 10)")
    p.add_argument("--precision", choices=("double", "float32"), default=None,
                   help="arithmetic of the generated C (default: the controller file's "
                        "deploy.precision, else double)")
    p.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3])
    p.add_argument("--antiwindup", choices=("observer", "none"), default="observer",
                   help="observer: back-calculation anti-windup (default); none: plain output "
                        "clamp (for controllers whose slow modes are not observable)")
    p.add_argument("--aw-hz", type=float, default=None, metavar="HZ",
                   help="anti-windup corner frequency (default: the prewarp frequency / 6)")
    p.add_argument("--allow-unstable", action="store_true",
                   help="generate a controller with unstable poles (reported as a warning)")
    p.set_defaults(func=run)


def run(args) -> int:
    import math

    check_output_folder(args.out, args.force)
    for opt, val in (("--u-max", args.u_max), ("--fs", args.fs), ("--prewarp", args.prewarp),
                     ("--aw-hz", args.aw_hz)):
        if val is not None and not (math.isfinite(val) and val > 0):
            raise InputError(f"{opt} must be positive and finite, got {val}")
    from rcrid.codegen.artifacts import codegen_plant, generate_controller_artifacts

    plant, units, model_unit, gain = codegen_plant(args.plant)
    res = generate_controller_artifacts(
        args.controller, args.out, name=args.name, fs=args.fs, method=args.method,
        prewarp_hz=args.prewarp, plant=plant, u_max=args.u_max, input_units=units,
        versions=tuple(args.fmi), allow_unstable=args.allow_unstable, model_unit=model_unit,
        actuator_gain=gain, antiwindup=args.antiwindup, aw_hz=args.aw_hz,
        precision=args.precision)
    print(f"C header : {res['header']}")
    print(f"C source : {res['source']}")
    for v, path in res["fmus"].items():
        print(f"FMI {v}.0  : {path}")
    print(f"report   : {res['report_path']}")
    return 0
