"""``rcrid codegen CONTROLLER --out DIR``: C sources and controller FMUs of a controller.

Writes ``DIR/NAME.h``, ``DIR/NAME.c`` (controller C core, :func:`codegen.csource.generate_c`),
``DIR/NAME_fmi2.fmu``, ``DIR/NAME_fmi3.fmu`` (:mod:`codegen.controllerfmu`) and
``DIR/NAME_report.json`` (discretization report).

``CONTROLLER`` is a controller file written by :func:`rcrid.ctrlio.save_controller`
(continuous time, discretized here), or a plain ``.npz`` with arrays ``A, B, C, D`` and
optionally ``Ts`` (> 0: already discrete, shift form; absent or 0: continuous).
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from rcrid.errors import InputError

log = logging.getLogger(__name__)


def load_controller_any(path):
    """Read a controller file.

    Returns
    -------
    sys : control.StateSpace
        Continuous (``dt == 0``) or discrete (``dt = Ts``).
    meta : dict
        Metadata of an rcrid controller file (empty for a plain ``.npz``).
    names : tuple
        ``(input_names, output_names)`` or ``(None, None)``.
    """
    import control
    import numpy as np

    p = Path(path)
    if not p.is_file():
        raise InputError(f"controller file {p} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            plain = {k: np.asarray(z[k]) for k in files if k in ("A", "B", "C", "D", "Ts")}
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot read controller file ({exc})") from None
    if "meta_json" in files:
        from rcrid.ctrlio import load_controller

        sys, doc = load_controller(p)
        return sys, dict(doc.get("meta", {})), (doc.get("input_names"), doc.get("output_names"))
    missing = [k for k in ("A", "B", "C", "D") if k not in plain]
    if missing:
        raise InputError(f"{p}: controller .npz lacks array(s) {', '.join(missing)}")
    A, B, C, D = (np.atleast_2d(np.asarray(plain[k], dtype=float)) for k in "ABCD")
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or C.shape[1] != n or \
            D.shape != (C.shape[0], B.shape[1]):
        raise InputError(f"{p}: inconsistent shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}")
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise InputError(f"{p}: non-finite matrix entries")
    ts = float(plain["Ts"]) if "Ts" in plain else 0.0
    if not np.isfinite(ts) or ts < 0:
        raise InputError(f"{p}: Ts must be >= 0 (0: continuous), got {ts}")
    sys = control.ss(A, B, C, D, ts) if ts > 0 else control.ss(A, B, C, D)
    return sys, {}, (None, None)


def _c_name(stem: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", stem)
    if not name or not name[0].isalpha():
        name = "ctrl_" + name
    return name[:41]


def generate_controller_artifacts(controller_path, out_dir, *, name: str | None = None,
                                  fs: float | None = None, method: str = "tustin",
                                  prewarp_hz: float | None = None, plant=None,
                                  u_max: float = 10.0, input_units=None,
                                  versions=(2, 3)) -> dict:
    """Discretize (if continuous), generate the C core and build the controller FMUs.

    Parameters
    ----------
    controller_path : path
        See the module docstring.
    out_dir : path
    name : str, optional
        C identifier (default: from the file name).
    fs : float, optional
        Sample rate in Hz for a continuous controller (default: ``meta["fs_hz"]`` or 10 kHz).
    method : {"tustin", "zoh"}
    prewarp_hz : float, optional
        Tustin prewarp frequency (default: ``meta["prewarp_hz"]`` or ``meta["crossover_hz"]``,
        else the crossover with ``plant``, else none).
    plant : control.StateSpace, optional
        Continuous plant, for the crossover and the delayed closed-loop check.
    u_max : float
        Actuator limits +-u_max in V.
    input_units : sequence of str, optional
        Units of the controller inputs (measurements/references), e.g. ``("m", "rad")``;
        they become the units of ``r_i``/``y_i`` in the FMUs.
    versions : tuple of int

    Returns
    -------
    dict
        ``header``, ``source``, ``fmus`` (version -> path), ``report`` (dict), ``report_path``.
    """
    from codegen.controllerfmu import build_controller_fmus
    from codegen.csource import generate_c
    from codegen.discretize import DiscreteController, discretization_report, discretize

    sys, meta, (in_names, out_names) = load_controller_any(controller_path)
    name = name or _c_name(Path(controller_path).stem)
    out = Path(out_dir)
    if sys.isdtime(strict=True):
        dctrl = DiscreteController.from_statespace(sys)
    else:
        fs = float(fs or meta.get("fs_hz") or 10000.0)
        if prewarp_hz is None:
            prewarp_hz = meta.get("prewarp_hz") or meta.get("crossover_hz")
        if prewarp_hz is None and plant is None and method == "tustin":
            log.warning("no prewarp frequency and no plant given: plain Tustin")
        dctrl = discretize(sys, fs, method=method, prewarp_hz=prewarp_hz, plant=plant)
    csrc = generate_c(dctrl, name, out, u_min=-u_max, u_max=u_max,
                      input_names=in_names, output_names=out_names,
                      input_units=tuple(input_units) if input_units else None)
    fmus = build_controller_fmus(csrc, out, versions=versions)
    report = discretization_report(dctrl, plant=plant)
    report_path = out / f"{name}_report.json"
    report_path.write_text(json.dumps(report, indent=2, default=float) + "\n")
    return {"header": csrc.header, "source": csrc.source, "fmus": fmus, "report": report,
            "report_path": report_path}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "codegen",
        help="generate the controller C core (.c/.h) and its FMI 2.0/3.0 FMUs",
        description="Discretize a controller (if continuous), write NAME.h and NAME.c, "
                    "build NAME_fmi2.fmu and NAME_fmi3.fmu, and a discretization report.",
    )
    p.add_argument("controller", type=Path, metavar="CONTROLLER",
                   help="controller file (rcrid.ctrlio .npz, or .npz with A, B, C, D[, Ts])")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--name", default=None, help="C identifier (default: from the file name)")
    p.add_argument("--fs", type=float, default=None, help="sample rate in Hz (default 10000)")
    p.add_argument("--method", choices=("tustin", "zoh"), default="tustin")
    p.add_argument("--prewarp", type=float, default=None, help="Tustin prewarp frequency, Hz")
    p.add_argument("--plant", type=Path, default=None,
                   help="plant data file (fmus/*.toml) for the crossover and the closed-loop check")
    p.add_argument("--u-max", type=float, default=10.0, help="actuator limit in V (default 10)")
    p.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3])
    p.set_defaults(func=run)


def run(args) -> int:
    plant, units = None, None
    if args.plant is not None:
        from rcrid.plants import load_plant_file

        defn = load_plant_file(args.plant)
        if hasattr(defn, "decoupled"):  # reticle stage: control in decoupled coordinates
            plant, units = defn.decoupled(), getattr(defn, "dof_units", None)
        else:
            plant, units = defn.ss, defn.output_units
    if not (args.u_max > 0):
        raise InputError(f"--u-max must be positive, got {args.u_max}")
    res = generate_controller_artifacts(
        args.controller, args.out, name=args.name, fs=args.fs, method=args.method,
        prewarp_hz=args.prewarp, plant=plant, u_max=args.u_max, input_units=units,
        versions=tuple(args.fmi))
    print(f"C header : {res['header']}")
    print(f"C source : {res['source']}")
    for v, path in res["fmus"].items():
        print(f"FMI {v}.0  : {path}")
    print(f"report   : {res['report_path']}")
    return 0
