"""Plant FMUs: exact ZOH co-simulation FMUs (FMI 2.0 and 3.0) of LTI plant models.

A :class:`PlantModel` (from a plant data file in ``fmus/`` through
:func:`rcrid.plants.load_plant_file`) is rendered into ``templates/fmi/plant_model.c.j2`` and
built with the fixed FMI layer (:mod:`rcrid.codegen.fmu`); the FMU's semantics (ZOH, inputs,
outputs, parameters, noise, quantization) are specified in ``docs/fmus.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rcrid.codegen.fmu import (
    FmuSpec,
    FmuVariable,
    build_fmus,
    c_double,
    number_variables,
    render_template,
)

from rcrid.errors import CodegenError, InputError
from rcrid.lti import ss_matrices as _ss_matrices
from rcrid.lti import zoh

__all__ = [
    "PlantModel",
    "plant_model_from_definition",
    "three_mass_model",
    "plant_fmu_spec",
    "build_plant_fmus",
    "build_plant_file",
    "build_default_plant_fmus",
    "load_plant_model",
    "plant_step",
    "default_build_dir",
    "plant_variable_names",
    "reference_noise",
    "DEFAULT_STEP",
    "Q_NAMES",
]

#: default internal step h in s (= Ts of the 10 kHz target)
DEFAULT_STEP = 1e-4

#: names and units of the decoupled 6-DOF outputs (rows of Ty)
Q_NAMES = (("q_x", "m"), ("q_y", "m"), ("q_z", "m"), ("q_Rx", "rad"), ("q_Ry", "rad"),
           ("q_Rz", "rad"))


@dataclass
class PlantModel:
    """What a plant FMU is generated from.

    Parameters
    ----------
    name : str
        Model identifier (C identifier), e.g. ``"reticle_stage"``.
    A, B, C, D : ndarray
        Continuous-time state-space matrices; model input in ``model_input_unit``,
        output in m.
    input_names, output_names : list of str
        Physical signal names (used in variable descriptions).
    k_nominal : float
        Force constant contained in the model input in N/V; 1.0 if the model input is a
        force.
    k_act : float
        Default actuator force constant parameter in N/V.
    u_max : float
        Default actuator (DAC/amplifier) range in V.
    Ty : ndarray or None
        (6, ny) output decoupling matrix, or None.
    x0 : ndarray or None
        Default initial state (zeros if None).
    description : str
    model_input_unit : str
        Unit of the model input ("N" or "V").
    output_units : list of str
    ts : float or None
        Deployment sample time in s (the default internal step of the FMU).
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    input_names: list[str]
    output_names: list[str]
    k_nominal: float = 1.0
    k_act: float = 1.0
    u_max: float = 10.0
    Ty: np.ndarray | None = None
    x0: np.ndarray | None = None
    description: str = ""
    model_input_unit: str = "N"
    output_units: list[str] = field(default_factory=list)
    ts: float | None = None

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.B = np.atleast_2d(np.asarray(self.B, dtype=float))
        self.C = np.atleast_2d(np.asarray(self.C, dtype=float))
        self.D = np.atleast_2d(np.asarray(self.D, dtype=float))
        nx, nu, ny = self.A.shape[0], self.B.shape[1], self.C.shape[0]
        for what, M, shape in (("A", self.A, (nx, nx)), ("B", self.B, (nx, nu)),
                               ("C", self.C, (ny, nx)), ("D", self.D, (ny, nu))):
            if M.shape != shape:
                raise InputError(f"plant {self.name}: {what} has shape {M.shape}, "
                                 f"expected {shape}")
            if not np.all(np.isfinite(M)):
                raise InputError(f"plant {self.name}: {what} has non-finite entries")
        if len(self.input_names) != nu:
            raise InputError(f"plant {self.name}: {len(self.input_names)} input names for "
                             f"{nu} inputs")
        if len(self.output_names) != ny:
            raise InputError(f"plant {self.name}: {len(self.output_names)} output names for "
                             f"{ny} outputs")
        for what, v in (("k_nominal", self.k_nominal), ("k_act", self.k_act),
                        ("u_max", self.u_max)):
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"plant {self.name}: {what} must be positive, got {v!r}")
        if self.Ty is not None:
            self.Ty = np.atleast_2d(np.asarray(self.Ty, dtype=float))
            if self.Ty.shape != (len(Q_NAMES), ny) or not np.all(np.isfinite(self.Ty)):
                raise InputError(f"plant {self.name}: Ty must be finite with shape "
                                 f"({len(Q_NAMES)}, {ny}), got {self.Ty.shape}")
        self.x0 = np.zeros(nx) if self.x0 is None else np.asarray(self.x0, dtype=float)
        if self.x0.shape != (nx,) or not np.all(np.isfinite(self.x0)):
            raise InputError(f"plant {self.name}: x0 must be finite with {nx} entries")
        if not self.output_units:
            self.output_units = ["m"] * ny

    @property
    def input_gain(self) -> float:
        """Default gain from FMU input (V) to model input: ``k_act / k_nominal``."""
        return self.k_act / self.k_nominal


def three_mass_model() -> PlantModel:
    """Three-mass plant of the data file ``fmus/three_mass.toml``.

    The model input is the force F on m1 (N); the FMU input is the actuator voltage, with
    the actuator constant (N/V) and the input range (V) of the file's ``[deployment]``.
    """
    from rcrid.plants import load_plant_file

    return plant_model_from_definition(load_plant_file(_fmus_dir() / "three_mass.toml"),
                                       name="three_mass")


def _fmus_dir() -> Path:
    from rcrid.plants import _fmus_dir

    return _fmus_dir()


def _attr(defn, *names, default=None):
    """First present attribute (or mapping key) of ``defn`` among ``names``."""
    for n in names:
        if isinstance(defn, dict) and n in defn:
            return defn[n]
        if hasattr(defn, n):
            return getattr(defn, n)
    return default


def plant_model_from_definition(defn, name: str | None = None) -> PlantModel:
    """Adapt a definition returned by :func:`rcrid.plants.load_plant_file`.

    The definition carries the StateSpace ``.ss`` (or ``.P``), signal names and units and,
    for the reticle stage, ``Ty``; the force constant and actuator range are read when
    present (``k_act``/``force_constant``, ``u_max``/``u_range``).
    """
    sys = _attr(defn, "ss", "P", "sys")
    if sys is None:
        raise InputError("plant definition has no state-space model (field 'ss')")
    A, B, C, D = _ss_matrices(sys)
    name = name or _attr(defn, "name", default="plant")
    in_names = list(_attr(defn, "input_names", "inputs", default=None)
                    or [f"u{i + 1}" for i in range(B.shape[1])])
    out_names = list(_attr(defn, "output_names", "outputs", default=None)
                     or [f"y{i + 1}" for i in range(C.shape[0])])
    in_units = list(_attr(defn, "input_units", default=None) or [])
    out_units = list(_attr(defn, "output_units", default=None) or [])
    model_in_unit = in_units[0] if in_units else "N"
    k_file = _attr(defn, "k_act", "force_constant", "actuator_constant", default=None)
    if model_in_unit == "V":
        # model input already a voltage: its force constant is the nominal one
        k_nominal = float(k_file) if k_file is not None else 1.0
        k_act = k_nominal
    else:
        k_nominal = 1.0
        k_act = float(k_file) if k_file is not None else 10.0
    u_max = _attr(defn, "u_max", "u_range", "dac_range", default=None)
    if u_max is None:
        u_max = 10.0
    if isinstance(u_max, list | tuple | np.ndarray):
        u_max = float(np.max(np.abs(u_max)))
    Ty = _attr(defn, "Ty", default=None)
    deployment = _attr(defn, "deployment", default=None) or {}
    fs = deployment.get("sample_rate") if isinstance(deployment, dict) else None
    return PlantModel(
        name=name, A=A, B=B, C=C, D=D, input_names=in_names, output_names=out_names,
        k_nominal=k_nominal, k_act=k_act, u_max=float(u_max), Ty=Ty,
        x0=_attr(defn, "x0", default=None),
        description=str(_attr(defn, "description", default="") or ""),
        model_input_unit=model_in_unit, output_units=out_units,
        ts=1.0 / float(fs) if fs else None,
    )


def plant_variable_names(model: PlantModel) -> dict[str, list[str]]:
    """FMU variable names: ``inputs``, ``outputs``, ``decoupled``, ``parameters``."""
    nx, nu, ny = model.A.shape[0], model.B.shape[1], model.C.shape[0]
    return {
        "inputs": [f"u{i + 1}" for i in range(nu)],
        "outputs": [f"y{i + 1}" for i in range(ny)],
        "decoupled": [q for q, _ in Q_NAMES] if model.Ty is not None else [],
        "parameters": ["k_act", "u_max", "noise_std", "noise_seed", "quant_step",
                       *[f"x0_{i + 1}" for i in range(nx)]],
    }


def plant_fmu_spec(model: PlantModel, step: float = DEFAULT_STEP, *,
                   stop_time: float = 1.0) -> FmuSpec:
    """The :class:`rcrid.codegen.fmu.FmuSpec` of the plant FMU (renders ``model.c``)."""
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"internal step must be positive, got {step!r}")
    nx, nu, ny = model.A.shape[0], model.B.shape[1], model.C.shape[0]
    nq = 0 if model.Ty is None else model.Ty.shape[0]
    Ad, Bd = zoh(model.A, model.B, step)
    if not (np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd))):
        raise CodegenError(f"ZOH discretization of {model.name} with h={step} is not finite")

    def rows(M):
        return [[c_double(v) for v in r] for r in np.atleast_2d(M)]

    variables: list[FmuVariable] = []
    for i in range(nu):
        variables.append(FmuVariable(
            f"u{i + 1}", "Float64", "input", "continuous", unit="V", start=0.0,
            description=f"actuator voltage {i + 1} ({model.input_names[i]})",
            expr=f"d->u[{i}]"))
    for i in range(ny):
        unit = model.output_units[i] if model.output_units[i] in ("m", "rad") else "m"
        variables.append(FmuVariable(
            f"y{i + 1}", "Float64", "output", "continuous", unit=unit,
            description=f"sensor {i + 1} ({model.output_names[i]})", expr=f"d->y[{i}]"))
    for i in range(nq):
        qn, qu = Q_NAMES[i]
        variables.append(FmuVariable(
            qn, "Float64", "output", "continuous", unit=qu,
            description=f"decoupled coordinate {qn[2:]} = row {i + 1} of Ty times the sensors",
            expr=f"d->q[{i}]"))
    variables.append(FmuVariable(
        "n_clamped", "Int32", "output", "discrete",
        description="number of channel-steps whose input was clamped to +-u_max",
        expr="d->n_clamped"))
    variables += [
        FmuVariable("k_act", "Float64", "parameter", "fixed", unit="N/V", start=model.k_act,
                    description=f"actuator force constant (model contains "
                                f"{model.k_nominal:g} N/V)",
                    expr="d->k_act", check="value > 0.0", check_text="k_act > 0"),
        FmuVariable("u_max", "Float64", "parameter", "fixed", unit="V", start=model.u_max,
                    description="actuator input range; inputs are clamped to +-u_max",
                    expr="d->u_max", check="value > 0.0", check_text="u_max > 0"),
        FmuVariable("noise_std", "Float64", "parameter", "fixed", unit="m", start=0.0,
                    description="standard deviation of white sensor noise",
                    expr="d->noise_std", check="value >= 0.0", check_text="noise_std >= 0"),
        FmuVariable("noise_seed", "Int32", "parameter", "fixed", start=1,
                    description="seed of the counter-based noise generator",
                    expr="d->noise_seed", check="value >= 0", check_text="noise_seed >= 0"),
        FmuVariable("quant_step", "Float64", "parameter", "fixed", unit="m", start=0.0,
                    description="sensor quantization step (0: off)",
                    expr="d->quant_step", check="value >= 0.0", check_text="quant_step >= 0"),
    ]
    for i in range(nx):
        variables.append(FmuVariable(
            f"x0_{i + 1}", "Float64", "parameter", "fixed", start=float(model.x0[i]),
            description=f"initial value of state {i + 1}", expr=f"d->x0[{i}]",
            also=f"d->x[{i}]"))
    number_variables(variables)
    data_fields = [f"double x[{nx}];", f"double x0[{nx}];", f"double u[{nu}];",
                   f"double y[{ny}];"]
    if nq:
        data_fields.append(f"double q[{nq}];")
    data_fields += ["double k_act;", "double u_max;", "double noise_std;",
                    "double quant_step;", "int noise_seed;", "int n_clamped;",
                    "int y_valid;"]
    desc = model.description or f"LTI plant {model.name}"
    model_c = render_template(
        "plant_model.c.j2",
        model_name=model.name, description=desc.replace("*/", "* /"),
        nx=nx, nu=nu, ny=ny, nq=nq, step_repr=c_double(step),
        Ad=rows(Ad), Bd=rows(Bd), C=rows(model.C), D=rows(model.D),
        has_d=bool(np.any(model.D != 0)),
        Ty=rows(model.Ty) if nq else [], x0=[c_double(v) for v in model.x0],
        k_nominal_repr=c_double(model.k_nominal), k_act_repr=c_double(model.k_act),
        noise_std_repr="0.0", noise_seed=1, quant_step_repr="0.0",
        u_max_repr=c_double(model.u_max), variables=variables,
    )
    # direct feedthrough y = C x + D u: y_i depends on u_j where D[i, j] != 0 (q = Ty y on
    # the union of its rows)
    Dnz = np.atleast_2d(model.D) != 0
    feed = {f"y{i + 1}": [f"u{j + 1}" for j in range(nu) if Dnz[i, j]] for i in range(ny)}
    for i in range(nq):
        rows_used = np.flatnonzero(np.asarray(model.Ty)[i] != 0)
        feed[Q_NAMES[i][0]] = [f"u{j + 1}" for j in range(nu) if Dnz[rows_used, j].any()]
    return FmuSpec(
        model_identifier=model.name, model_name=model.name,
        description=f"{desc} Exact ZOH plant FMU, internal step {step:g} s.",
        step=step, variables=variables, data_fields=data_fields, model_c=model_c,
        max_steps_per_dostep=0, stop_time=stop_time,
        feedthrough={k: v for k, v in feed.items() if v},
    )


def build_plant_fmus(model: PlantModel, out_dir, *, step: float = DEFAULT_STEP,
                     versions=(2, 3)) -> dict[int, Path]:
    """Build ``<out_dir>/<name>_fmi2.fmu`` and ``<name>_fmi3.fmu``; returns version -> path."""
    return build_fmus(plant_fmu_spec(model, step), out_dir, versions)


# --- the noise generator, mirrored in Python (for tests and reference simulations) ----

_M64 = (1 << 64) - 1


def _splitmix64(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & _M64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def _uniform01(seed: int, step: int, stream: int) -> float:
    h = _splitmix64((_splitmix64((_splitmix64(seed & 0xFFFFFFFF) + step) & _M64)
                     + stream) & _M64)
    return ((h >> 11) + 1.0) * (1.0 / 9007199254740992.0)


def reference_noise(seed: int, step: int, channel: int) -> float:
    """Standard normal sample ``n_channel[step]`` exactly as the plant FMU draws it."""
    u1 = _uniform01(seed, step, 2 * channel)
    u2 = _uniform01(seed, step, 2 * channel + 1)
    return float(np.sqrt(-2.0 * np.log(u1)) * np.cos(6.283185307179586 * u2))


def default_build_dir() -> Path:
    """``fmus/build`` next to the shipped plant data files."""
    from rcrid.plants import _fmus_dir

    return _fmus_dir() / "build"


def load_plant_model(path) -> PlantModel:
    """Read and validate a plant data file into a :class:`PlantModel`.

    Validation (missing or inconsistent fields, named in the error) is done by
    :func:`rcrid.plants.load_plant_file`; a file that fails it is refused here, before
    anything is generated.
    """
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
    """Build the plant FMUs of one data file; returns FMI version -> ``.fmu`` path
    (default folder :func:`default_build_dir`, default step :func:`plant_step`)."""
    model = load_plant_model(path)
    out = Path(out_dir) if out_dir is not None else default_build_dir()
    return build_plant_fmus(model, out, step=step or plant_step(model), versions=versions)


def build_default_plant_fmus(out_dir=None, versions=(2, 3)) -> dict[tuple[str, int], Path]:
    """Build every shipped plant FMU; returns ``(name, version) -> path``."""
    from rcrid.plants import plant_file, shipped_plants

    paths = {}
    for name in shipped_plants():
        for v, p in build_plant_file(plant_file(name), out_dir, versions=versions).items():
            paths[(name, v)] = p
    return paths
