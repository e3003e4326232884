"""Controller FMUs: FMI 2.0 / 3.0 co-simulation FMUs of a generated controller C core.

The FMU is the C core of :func:`rcrid.codegen.csource.generate_c` (unchanged) plus the fixed
FMI layer (:mod:`rcrid.codegen.fmu`) and a ``model.c`` rendered from
``templates/fmi/controller_model.c.j2``. It has one sample of computational delay, as on the
real-time target, and accepts only the communication step ``Ts``; its variables and
semantics are specified in ``docs/fmus.md``.
"""

from __future__ import annotations

from pathlib import Path

from rcrid.codegen.csource import CORE_FILE, core_source
from rcrid.codegen.fmu import FmuSpec, FmuVariable, build_fmus, number_variables, render_template

from rcrid.errors import InputError

__all__ = ["controller_fmu_spec", "build_controller_fmus", "controller_variable_names"]


def _unit(u: str | None, default: str) -> str:
    return u if u in ("m", "rad", "V") else default


def controller_variable_names(real) -> dict[str, list[str]]:
    """FMU variable names: ``ref``, ``meas``, ``out``, ``sat`` (in signal order)."""
    m, p = real.ninputs, real.noutputs
    return {"ref": [f"r{i + 1}" for i in range(m)], "meas": [f"y{i + 1}" for i in range(m)],
            "out": [f"u{j + 1}" for j in range(p)], "sat": [f"sat{j + 1}" for j in range(p)]}


def controller_fmu_spec(csrc) -> FmuSpec:
    """The :class:`rcrid.codegen.fmu.FmuSpec` of the controller FMU for generated C sources.

    Parameters
    ----------
    csrc : codegen.csource.CSources
        Result of :func:`rcrid.codegen.csource.generate_c` (``.name``, ``.header``, ``.source``,
        ``.realization``).
    """
    real = csrc.realization
    name = csrc.name
    m, p = real.ninputs, real.noutputs
    in_names = list(real.input_names) or [f"e{i + 1}" for i in range(m)]
    in_units = list(real.input_units) or ["m"] * m
    out_names = list(real.output_names) or [f"u{j + 1}" for j in range(p)]
    variables: list[FmuVariable] = []
    for i in range(m):
        variables.append(FmuVariable(
            f"r{i + 1}", "Float64", "input", "continuous", unit=_unit(in_units[i], "m"),
            start=0.0, description=f"reference {i + 1} ({in_names[i]})", expr=f"d->r[{i}]"))
    for i in range(m):
        variables.append(FmuVariable(
            f"y{i + 1}", "Float64", "input", "continuous", unit=_unit(in_units[i], "m"),
            start=0.0, description=f"measurement {i + 1} ({in_names[i]})", expr=f"d->y[{i}]"))
    for j in range(p):
        variables.append(FmuVariable(
            f"u{j + 1}", "Float64", "output", "discrete", unit="V",
            description=f"actuator command {j + 1} ({out_names[j]}), limits "
                        f"[{real.u_min[j]:g}, {real.u_max[j]:g}] V", expr=f"d->u[{j}]"))
    for j in range(p):
        variables.append(FmuVariable(
            f"sat{j + 1}", "Int32", "output", "discrete",
            description=f"1 if command {j + 1} was clamped in the last step",
            expr=f"d->sat[{j}]"))
    variables.append(FmuVariable(
        "fault", "Int32", "output", "discrete",
        description=f"fault bits of the last step ({name}_FAULT_INPUT=1, STATE=2, ARG=4, "
                    "RANGE=8)",
        expr="d->fault"))
    variables.append(FmuVariable(
        "n_faults", "Int32", "output", "discrete",
        description="number of faulty steps since initialization (saturating)",
        expr="(d->ctrl.fault_count > 2147483647ul ? 2147483647 : (int)d->ctrl.fault_count)"))
    number_variables(variables)
    header = Path(csrc.header).read_text()
    source = Path(csrc.source).read_text()
    if name == "model" or name.startswith("fmi"):
        raise InputError(f"controller name {name!r} collides with the FMI layer file names")
    model_c = render_template("controller_model.c.j2", name=name, m=m, p=p,
                              ts_repr=repr(float(real.ts)), variables=variables)
    data_fields = [f"{name}_t ctrl;", f"double r[{m}];", f"double y[{m}];", f"double u[{p}];",
                   f"int sat[{p}];", "int fault;"]
    return FmuSpec(
        model_identifier=name, model_name=name,
        description=f"Discrete controller {name}: {m} measurement(s), {p} actuator(s), "
                    f"Ts = {real.ts:g} s; u is computed in doStep from r, y sampled at its "
                    f"start (one sample of computational delay).",
        step=float(real.ts), variables=variables, data_fields=data_fields, model_c=model_c,
        max_steps_per_dostep=1, extra_sources={f"{name}.h": header, f"{name}.c": source,
                                                  CORE_FILE: core_source()},
        includes=[f"{name}.h"], stop_time=1000 * float(real.ts),
    )


def build_controller_fmus(csrc, out_dir, versions=(2, 3)) -> dict[int, Path]:
    """Build ``<out_dir>/<NAME>_fmi2.fmu`` and ``<NAME>_fmi3.fmu``; returns version -> path.

    ``csrc`` is the result of :func:`rcrid.codegen.csource.generate_c`.
    """
    return build_fmus(controller_fmu_spec(csrc), out_dir, versions)
