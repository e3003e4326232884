"""Controller artifacts from a controller file: the discretized controller, its C core,
its FMI 2.0 / 3.0 controller FMUs and the discretization report, written all or nothing
(:func:`generate_controller_artifacts`, behind ``rcrid codegen``)."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

from rcrid.errors import InputError
from rcrid.jsonable import to_jsonable

__all__ = ["generate_controller_artifacts", "codegen_plant", "load_controller_any",
           "unstable_poles"]

log = logging.getLogger(__name__)


def load_controller_any(path):
    """Read a controller file with :func:`rcrid.ctrlio.load_controller`.

    Returns
    -------
    sys : control.StateSpace
        Continuous (``dt == 0``) or discrete (``dt = Ts``).
    meta : dict
        Metadata of an rcrid controller file (empty for a plain ``.npz``).
    names : tuple
        ``(input_names, output_names)`` or ``(None, None)``.
    """
    from rcrid.ctrlio import load_controller

    sys, doc = load_controller(path)
    return sys, dict(doc.get("meta") or {}), (doc.get("input_names"), doc.get("output_names"))


def unstable_poles(sys):
    """Poles of a controller outside the stability region (open right half-plane for a
    continuous one, outside the unit circle for a discrete one), worst first.

    Poles on the boundary (integrators, ``z = 1``) count as stable up to a relative
    tolerance of 1e-9.
    """
    import numpy as np

    from rcrid.lti import ss_matrices

    A = ss_matrices(sys)[0]
    if A.size == 0:
        return np.zeros(0, complex)
    p = np.linalg.eigvals(A)
    scale = max(1.0, float(np.max(np.abs(p))))
    if sys.isdtime(strict=True):
        bad = p[np.abs(p) > 1.0 + 1e-9 * scale]
        return bad[np.argsort(-np.abs(bad))]
    bad = p[p.real > 1e-9 * scale]
    return bad[np.argsort(-bad.real)]


def _pole_text(poles, discrete: bool) -> str:
    def one(z):
        return f"{z.real:.4g}" if abs(z.imag) <= 1e-12 * abs(z) else \
            f"{z.real:.4g}{z.imag:+.4g}j"

    shown = [one(z) for z in poles if z.imag >= 0][:6]
    more = "" if len(poles) <= 6 else ", ..."
    where = "outside the unit circle (|z| > 1)" if discrete else "in the right half-plane (rad/s)"
    return f"{len(poles)} pole(s) {where}: {', '.join(shown)}{more}"


def _c_name(stem: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", stem)
    if not name or not name[0].isalpha():
        name = "ctrl_" + name
    return name[:41]


def generate_controller_artifacts(controller_path, out_dir, *, name: str | None = None,
                                  fs: float | None = None, method: str = "tustin",
                                  prewarp_hz: float | None = None, plant=None,
                                  u_max: float = 10.0, input_units=None,
                                  versions=(2, 3), allow_unstable: bool = False,
                                  model_unit: str | None = None,
                                  actuator_gain: float | None = None,
                                  antiwindup: str = "observer",
                                  aw_hz: float | None = None,
                                  precision: str | None = None) -> dict:
    """Discretize (if continuous), generate the C core and build the controller FMUs.

    Everything is generated in a temporary folder and moved into ``out_dir`` only when all
    of it succeeded: a failure leaves ``out_dir`` as it was.

    Parameters
    ----------
    controller_path : path
        A controller file of :mod:`rcrid.ctrlio`, or a plain ``.npz`` of ``A, B, C, D`` and
        optionally ``Ts`` (> 0: already discrete, shift form).
    out_dir : path
    name : str, optional
        C identifier (default: from the file name).
    fs : float, optional
        Sample rate in Hz for a continuous controller (default: ``meta["fs_hz"]`` or 10 kHz);
        for a discrete one it must be the file's own (``1/Ts``), or None.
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
    allow_unstable : bool
        Generate a controller with unstable poles (with a warning) instead of refusing it.
    model_unit, actuator_gain : str and float, optional
        The plant model's input unit (``"N"``) and its actuator constant (N per V): the
        controller is converted to V with :func:`rcrid.ctrlio.controller_in_volts` (a
        controller that does not state its output unit is taken in model units). Without
        them the controller is taken to output V (one stating another unit is refused).
    antiwindup, aw_hz
        Anti-windup scheme (``"observer"`` or ``"none"``) and corner frequency, see
        :func:`rcrid.codegen.realization.realize`.
    precision : {"double", "float32"}, optional
        Arithmetic of the generated C (default: meta ``deploy.precision`` or double).

    Returns
    -------
    dict
        ``header``, ``source``, ``fmus`` (version -> path), ``report`` (dict), ``report_path``,
        ``unstable_poles``.

    Notes
    -----
    A controller file whose meta holds ``deploy`` (``artifacts/deploy/controller.npz`` of a
    run) carries every option the run generated its C sources with (the prewarp frequency
    actually used, limits, fault policy, name, study hash); options not given here are taken
    from it, so the run's deployed sources are regenerated byte for byte.
    """
    import shutil
    import tempfile

    from rcrid.codegen.controllerfmu import build_controller_fmus
    from rcrid.codegen.csource import _check_name, codegen_provenance, generate_c
    from rcrid.codegen.discretize import DiscreteController, discretization_report, discretize

    from rcrid.ctrlio import controller_in_volts, load_controller, output_unit

    sys, doc = load_controller(controller_path)
    meta = dict(doc.get("meta") or {})
    dep = meta.get("deploy") if isinstance(meta.get("deploy"), dict) else {}
    in_names, out_names = doc.get("input_names"), doc.get("output_names")
    if model_unit is not None:
        sys = controller_in_volts(sys, doc, model_unit=model_unit, actuator_gain=actuator_gain)
    elif output_unit(doc) not in ("", "V"):
        raise InputError(f"{controller_path}: controller outputs are in {output_unit(doc)!r}, "
                         "the generated code outputs V; give --plant with the actuator "
                         "constant (N/V) to convert")
    bad = unstable_poles(sys)
    if bad.size:
        msg = f"{controller_path}: controller is unstable, " + \
            _pole_text(bad, sys.isdtime(strict=True))
        if not allow_unstable:
            raise InputError(msg + "; pass --allow-unstable to generate it anyway (for a "
                             "controller that the closed loop stabilizes)")
        log.warning("%s (generated because of --allow-unstable)", msg)
    if name is not None:
        try:
            _check_name(name)
        except InputError as exc:
            raise InputError(f"--name: {exc}") from None
    name = name or dep.get("name") or _c_name(Path(controller_path).stem)
    out = Path(out_dir)
    if dep:  # the run's own options (signal names/units as the run generated them)
        method = dep.get("method", method)
        in_names, out_names = dep.get("input_names"), dep.get("output_names")
        input_units = input_units or dep.get("input_units")
    if sys.isdtime(strict=True):
        fs_file = 1.0 / float(sys.dt)
        if fs is not None and abs(float(fs) - fs_file) > 1e-9 * fs_file:
            raise InputError(
                f"{Path(controller_path).name} is a discrete controller sampled at "
                f"{fs_file:g} Hz (Ts = {float(sys.dt):g} s), but --fs {float(fs):g} was given; "
                f"drop --fs, or give the continuous controller to discretize at {float(fs):g} Hz")
        dctrl = DiscreteController.from_statespace(sys)
    else:
        fs = float(fs or dep.get("fs_hz") or meta.get("fs_hz") or 10000.0)
        if prewarp_hz is None:
            prewarp_hz = (dep.get("prewarp_hz") or meta.get("prewarp_hz")
                          or meta.get("crossover_hz"))
        if prewarp_hz is None and plant is None and method == "tustin":
            log.warning("no prewarp frequency and no plant given: plain Tustin")
        dctrl = discretize(sys, fs, method=method, prewarp_hz=prewarp_hz, plant=plant)
    lo, hi = (-u_max, u_max) if u_max != 10.0 or not dep else (dep.get("u_min", -u_max),
                                                               dep.get("u_max", u_max))
    stage = Path(tempfile.mkdtemp(prefix="rcrid-codegen-"))
    try:
        csrc = generate_c(dctrl, name, stage, u_min=lo, u_max=hi,
                          input_names=in_names, output_names=out_names,
                          input_units=tuple(input_units) if input_units else None,
                          antiwindup=antiwindup, aw_hz=aw_hz,
                          precision=precision or dep.get("precision", "double"),
                          max_error=dep.get("max_error"),
                          fault_hold=dep.get("fault_hold_samples"),
                          **codegen_provenance(dep.get("study_hash") or meta.get("study_hash"),
                                               controller_path))
        fmus = build_controller_fmus(csrc, stage, versions=versions)
        report = discretization_report(dctrl, plant=plant)
        report["unstable_poles"] = [[float(z.real), float(z.imag)] for z in bad]
        (stage / f"{name}_report.json").write_text(
            json.dumps(to_jsonable(report), indent=2, allow_nan=False) + "\n")
        out.mkdir(parents=True, exist_ok=True)
        moved = {}
        for f in sorted(stage.iterdir()):
            dst = out / f.name
            if dst.is_dir():
                shutil.rmtree(dst)
            shutil.move(str(f), str(dst))
            moved[f.name] = dst
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return {"header": moved[csrc.header.name], "source": moved[csrc.source.name],
            "fmus": {v: moved[Path(p).name] for v, p in fmus.items()}, "report": report,
            "report_path": moved[f"{name}_report.json"], "unstable_poles": bad}


def codegen_plant(plant_file=None):
    """The plant arguments of :func:`generate_controller_artifacts` from a plant data file.

    Returns ``(plant, input_units, model_unit, actuator_gain)``: the reticle stage is
    controlled in decoupled coordinates (``Ty P Tu``, DOF units); a plant whose model input
    is a force (N) with an actuator constant is seen by the loop as ``P * k_act`` and the
    controller is converted from N to V. Without a file: all None.
    """
    if plant_file is None:
        return None, None, None, None
    from rcrid.plants import load_plant_file

    defn = load_plant_file(plant_file)
    if hasattr(defn, "decoupled"):  # reticle stage: control in decoupled coordinates
        return defn.decoupled(), getattr(defn, "dof_units", None), None, None
    plant, units = defn.ss, defn.output_units
    if defn.k_act and set(defn.input_units) == {"N"}:
        # the generated controller outputs V: the loop sees plant * k_act
        gain = float(defn.k_act)
        return plant * gain, units, "N", gain
    return plant, units, None, None
