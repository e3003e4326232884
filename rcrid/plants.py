"""Benchmark plant models, built from mass, damping and stiffness matrices.

All models are continuous-time python-control :class:`~control.StateSpace` objects with
states ``[q; dq/dt]`` (positions first, then velocities) unless stated: :func:`three_mass`
(SISO chain, force (N) -> x1 (m)), :func:`two_mass` (2x2, diagonal damper),
:func:`reticle_stage` (representative 14x14 stage) and :func:`load_plant_file`, the validated
reader of the plant data files under ``fmus/`` that hold every parameter with unit and reason.
"""

from __future__ import annotations

import importlib.resources
import keyword
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np

from rcrid.cnames import C_KEYWORDS
from rcrid.errors import InputError

__all__ = [
    "DOF_NAMES",
    "DOF_UNITS",
    "PlantDefinition",
    "ReticleStage",
    "load_plant_file",
    "mechanical_ss",
    "plant_file",
    "reticle_stage",
    "shipped_plants",
    "three_mass",
    "two_mass",
]

#: names and units of the 6 rigid-body degrees of freedom (rows of Ty, columns of Tu)
DOF_NAMES = ("x", "y", "z", "Rx", "Ry", "Rz")
DOF_UNITS = ("m", "m", "m", "rad", "rad", "rad")
#: generalized force names/units (inputs of the decoupled plant)
GEN_FORCE_NAMES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
GEN_FORCE_UNITS = ("N", "N", "N", "N m", "N m", "N m")


def mechanical_ss(M, D, K, Bq, Cq, Cv=None, *, input_names=None, output_names=None, name=None):
    """State-space model of ``M q'' + D q' + K q = Bq u``, ``y = Cq q (+ Cv q')``.

    Parameters
    ----------
    M, D, K : array_like, shape (n, n)
        Mass (symmetric positive definite), damping and stiffness matrices.
    Bq : array_like, shape (n, nu)
        Input matrix mapping inputs to generalized forces.
    Cq : array_like, shape (ny, n)
        Output matrix on the generalized positions.
    Cv : array_like, shape (ny, n), optional
        Output matrix on the generalized velocities (default zero).

    Returns
    -------
    control.StateSpace
        States ``[q; q']`` (2n), inputs nu, outputs ny, continuous time.
    """
    M = np.atleast_2d(np.asarray(M, float))
    D = np.atleast_2d(np.asarray(D, float))
    K = np.atleast_2d(np.asarray(K, float))
    n = M.shape[0]
    for name_, X in (("M", M), ("D", D), ("K", K)):
        if X.shape != (n, n):
            raise InputError(f"{name_} must be {n}x{n}, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise InputError(f"{name_} contains non-finite entries")
    if not np.allclose(M, M.T, rtol=1e-12, atol=0):
        raise InputError("mass matrix M must be symmetric")
    try:
        Lc = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise InputError("mass matrix M must be positive definite") from None
    Bq = np.asarray(Bq, float).reshape(n, -1)
    Cq = np.asarray(Cq, float).reshape(-1, n)
    Cv = np.zeros_like(Cq) if Cv is None else np.asarray(Cv, float).reshape(Cq.shape)

    def minv(X):
        return np.linalg.solve(Lc.T, np.linalg.solve(Lc, X))

    A = np.block([[np.zeros((n, n)), np.eye(n)], [-minv(K), -minv(D)]])
    B = np.vstack([np.zeros_like(Bq), minv(Bq)])
    C = np.hstack([Cq, Cv])
    Dm = np.zeros((C.shape[0], B.shape[1]))
    kw = {}
    if input_names is not None:
        kw["inputs"] = list(input_names)
    if output_names is not None:
        kw["outputs"] = list(output_names)
    if name is not None:
        kw["name"] = name
    return control.ss(A, B, C, Dm, **kw)


# =========================================================================== definitions
@dataclass
class PlantDefinition:
    """A plant model read from a data file (see :func:`load_plant_file`).

    Attributes
    ----------
    name, kind, description : str
    ss : control.StateSpace
        Continuous-time model (inputs in ``input_units``, outputs in ``output_units``).
    input_names, input_units, output_names, output_units : tuple of str
    params : dict
        Parameter values (SI, as in the file) by name.
    deployment : dict
        Deployment numbers (sample rate, actuator constant, range, quantization) when given.
    k_act : float or None
        Actuator constant in N/V (three-mass: the deployment actuator; reticle: force constant).
    u_max : float or None
        Actuator input range in V (symmetric).
    path : pathlib.Path
    representative : bool
        True for models that are representative, not measured.
    """

    name: str
    kind: str
    description: str
    ss: control.StateSpace
    input_names: tuple
    input_units: tuple
    output_names: tuple
    output_units: tuple
    params: dict = field(default_factory=dict)
    deployment: dict = field(default_factory=dict)
    k_act: float | None = None
    u_max: float | None = None
    path: Path | None = None
    representative: bool = False
    setting: str | None = None

    @property
    def P(self) -> control.StateSpace:
        """Alias of :attr:`ss`."""
        return self.ss


@dataclass
class ReticleStage(PlantDefinition):
    """Reticle-stage definition: the 14x14 plant plus its rigid-body decoupling.

    Attributes
    ----------
    Tu : ndarray (nu, 6)
        Input decoupling: generalized forces [Fx, Fy, Fz, Mx, My, Mz] (N, N m) -> actuator
        voltages (V); minimum-norm right inverse of the rigid-body force map.
    Ty : ndarray (6, ny)
        Output decoupling: sensor readings (m) -> [x, y, z, Rx, Ry, Rz] (m, rad);
        least-squares left inverse of the rigid-body sensor map.
    dof_names, dof_units : tuple of str
    mode_names : tuple of str
    mode_freqs_hz, mode_damping : ndarray
    modal_masses : ndarray (kg)
    """

    Tu: np.ndarray = None
    Ty: np.ndarray = None
    dof_names: tuple = DOF_NAMES
    dof_units: tuple = DOF_UNITS
    mode_names: tuple = ()
    mode_freqs_hz: np.ndarray = None
    mode_damping: np.ndarray = None
    modal_masses: np.ndarray = None
    rigid_mass: np.ndarray = None

    def decoupled(self) -> control.StateSpace:
        """Decoupled 6x6 plant Ty P Tu: generalized forces (N, N m) -> DOF positions (m, rad).

        At low frequency it is diag(1/(m s^2), 1/(m s^2), 1/(m s^2), 1/(Jx s^2), 1/(Jy s^2),
        1/(Jz s^2)).
        """
        P = self.ss
        return control.ss(P.A, P.B @ self.Tu, self.Ty @ P.C, self.Ty @ P.D @ self.Tu,
                          inputs=list(GEN_FORCE_NAMES), outputs=list(self.dof_names),
                          name="reticle_decoupled")


# =========================================================================== file reading
_UNIT_ALIASES = {"N s/m": {"N s/m", "N*s/m", "Ns/m"}, "kg m^2": {"kg m^2", "kg*m^2", "kg m2"},
                 "1": {"1", "-", ""}}


class _Reader:
    def __init__(self, path: Path, data: dict):
        self.path = path
        self.data = data

    def err(self, where: str, msg: str) -> InputError:
        return InputError(f"{self.path.name}: field '{where}': {msg}")

    def only(self, tbl: dict, allowed, where: str) -> dict:
        """Refuse keys of ``tbl`` not in ``allowed`` (a misspelt key must not be ignored)."""
        if not isinstance(tbl, dict):
            return tbl
        unknown = sorted(set(tbl) - set(allowed))
        if unknown:
            raise self.err(f"{where}{unknown[0]}",
                           f"unknown key; known here: {', '.join(sorted(allowed))}")
        return tbl

    def table(self, parent: dict, key: str, where: str) -> dict:
        if key not in parent:
            raise self.err(f"{where}{key}", "missing")
        val = parent[key]
        if not isinstance(val, dict):
            raise self.err(f"{where}{key}", f"must be a table, got {type(val).__name__}")
        return val

    def string(self, parent: dict, key: str, where: str, default=None) -> str:
        if key not in parent:
            if default is not None:
                return default
            raise self.err(f"{where}{key}", "missing")
        val = parent[key]
        if not isinstance(val, str):
            raise self.err(f"{where}{key}", f"must be a string, got {val!r}")
        return val

    def num(self, parent: dict, key: str, where: str, unit: str, *, positive=False,
            nonneg=False, lo=None, hi=None, integer=False) -> float:
        full = f"{where}{key}"
        if key not in parent:
            raise self.err(full, "missing")
        ent = parent[key]
        if not isinstance(ent, dict) or "value" not in ent:
            raise self.err(full, "must be a table {value = ..., unit = ..., why = ...}")
        self.only(ent, ("value", "unit", "why"), f"{full}.")
        for k in ("unit", "why"):
            if k not in ent:
                raise self.err(full, f"missing '{k}' (every number needs a unit and a reason)")
        got = str(ent["unit"]).strip()
        ok = _UNIT_ALIASES.get(unit, {unit})
        if got not in ok:
            raise self.err(full, f"unit must be {unit!r}, got {got!r}")
        if not str(ent["why"]).strip():
            raise self.err(full, "empty 'why'")
        v = ent["value"]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.err(full, f"value must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.err(full, f"value must be finite, got {v}")
        if integer and v != int(v):
            raise self.err(full, f"value must be an integer, got {v}")
        if positive and v <= 0:
            raise self.err(full, f"must be positive, got {v}")
        if nonneg and v < 0:
            raise self.err(full, f"must be non-negative, got {v}")
        if lo is not None and v < lo:
            raise self.err(full, f"must be >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise self.err(full, f"must be <= {hi}, got {v}")
        return v

    def signals(self, model: dict, key: str) -> tuple[tuple, tuple]:
        where = f"model.{key}"
        if key not in model:
            raise self.err(where, "missing")
        lst = model[key]
        if not isinstance(lst, list) or not lst:
            raise self.err(where, "must be a non-empty list of {name, unit}")
        names, units = [], []
        for i, e in enumerate(lst):
            if not isinstance(e, dict) or "name" not in e or "unit" not in e:
                raise self.err(f"{where}[{i}]", "needs 'name' and 'unit'")
            self.only(e, ("name", "unit"), f"{where}[{i}].")
            names.append(str(e["name"]))
            units.append(str(e["unit"]))
        if len(set(names)) != len(names):
            raise self.err(where, f"duplicate names {names}")
        return tuple(names), tuple(units)


def _fmus_dir() -> Path:
    return Path(str(importlib.resources.files("rcrid.fmus")))


def shipped_plants() -> tuple[str, ...]:
    """Names of the plant data files shipped in ``fmus/`` (sorted)."""
    return tuple(sorted(p.stem for p in _fmus_dir().glob("*.toml")))


def plant_file(name: str) -> Path:
    """Path of a shipped plant data file (``"three_mass"``, ``"two_mass"``, ``"reticle_stage"``)."""
    p = _fmus_dir() / f"{name}.toml"
    if not p.is_file():
        raise InputError(f"no shipped plant data file {p.name}; available: "
                         + ", ".join(shipped_plants()))
    return p


def load_plant_file(path, setting: str | None = None) -> PlantDefinition:
    """Read and validate a plant data file (TOML) under ``fmus/``.

    Parameters
    ----------
    path : str or Path
        The file; supported ``model.kind``: ``three_mass_chain``,
        ``two_mass_diagonal_damper``, ``rigid_flexible_6dof``.
    setting : str, optional
        For the two-mass model: ``"proportional"`` or ``"general"`` (default: the file's
        ``deployment.default_setting``).

    Returns
    -------
    PlantDefinition (or ReticleStage for the reticle stage)

    Raises
    ------
    InputError
        Naming the file and the missing or inconsistent field.
    """
    from rcrid.safeio import read_text

    path = Path(path)
    text = read_text(path, "plant file", max_bytes=MAX_PLANT_FILE_BYTES,
                     reason="a plant data file is a few kB of TOML")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path.name}: not valid TOML ({exc})") from None
    r = _Reader(path, data)
    model = r.table(data, "model", "")
    kind = r.string(model, "kind", "model.")
    builders = {
        "three_mass_chain": _build_three_mass,
        "two_mass_diagonal_damper": _build_two_mass,
        "rigid_flexible_6dof": _build_reticle,
    }
    if kind not in builders:
        raise r.err("model.kind", f"unknown kind {kind!r}; known: {sorted(builders)}")
    r.only(data, _TABLES[kind], "")
    r.only(model, ("name", "kind", "description", "inputs", "outputs", "representative"),
           "model.")
    _check_name(r, r.string(model, "name", "model."))
    if kind != "two_mass_diagonal_damper" and setting is not None:
        raise InputError(f"{path.name}: 'setting' only applies to the two-mass model")
    return builders[kind](r, model, setting) if kind == "two_mass_diagonal_damper" else \
        builders[kind](r, model)


#: top-level tables of a plant data file, per model kind
_TABLES = {
    "three_mass_chain": ("model", "parameters", "deployment"),
    "two_mass_diagonal_damper": ("model", "parameters", "settings", "deployment"),
    "rigid_flexible_6dof": ("model", "plate", "actuators", "sensors", "modes",
                            "damping_coupling", "amplifier", "realtime"),
}
#: largest plant data file read (bytes)
MAX_PLANT_FILE_BYTES = 4 * 2**20
#: the model name becomes the FMU model identifier and a C symbol prefix
_PLANT_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,47}$")


def _check_name(r: _Reader, name: str) -> str:
    if not _PLANT_NAME.match(name) or name in C_KEYWORDS or keyword.iskeyword(name):
        raise r.err("model.name", f"{name!r} must be a C identifier (a letter, then letters, "
                    "digits or _, at most 48 characters, not a keyword): it names the FMU, "
                    "its shared library and its C symbols")
    return name


def _deployment(r: _Reader, data: dict) -> dict:
    dep = data.get("deployment", {})
    out = {}
    spec = {"sample_rate": "Hz", "actuator_constant": "N/V", "input_range": "V",
            "quantization": "m"}
    r.only(dep, spec, "deployment.")
    for key, unit in spec.items():
        if key in dep:
            out[key] = r.num(dep, key, "deployment.", unit, nonneg=True)
    return out


def _build_three_mass(r: _Reader, model: dict) -> PlantDefinition:
    prm = r.only(r.table(r.data, "parameters", ""), ("m1", "m2", "m3", "k1", "k2", "d1", "d2"),
                 "parameters.")
    m = [r.num(prm, f"m{i}", "parameters.", "kg", positive=True) for i in (1, 2, 3)]
    k = [r.num(prm, f"k{i}", "parameters.", "N/m", positive=True) for i in (1, 2)]
    d = [r.num(prm, f"d{i}", "parameters.", "N s/m", nonneg=True) for i in (1, 2)]
    ins, in_units = r.signals(model, "inputs")
    outs, out_units = r.signals(model, "outputs")
    if len(ins) != 1 or len(outs) != 1:
        raise r.err("model.inputs", "the three-mass chain has one input (F) and one output (x1)")
    if in_units != ("N",) or out_units != ("m",):
        raise r.err("model.inputs", f"units must be N -> m, got {in_units} -> {out_units}")

    def chain(c1, c2):
        return np.array([[c1, -c1, 0.0], [-c1, c1 + c2, -c2], [0.0, -c2, c2]])

    ss = mechanical_ss(np.diag(m), chain(*d), chain(*k), [1.0, 0.0, 0.0], [[1.0, 0.0, 0.0]],
                       input_names=ins, output_names=outs, name=r.string(model, "name", "model."))
    dep = _deployment(r, r.data)
    return PlantDefinition(
        name=r.string(model, "name", "model."), kind="three_mass_chain",
        description=r.string(model, "description", "model.", default=""), ss=ss,
        input_names=ins, input_units=in_units, output_names=outs, output_units=out_units,
        params=dict(m1=m[0], m2=m[1], m3=m[2], k1=k[0], k2=k[1], d1=d[0], d2=d[1]),
        deployment=dep, k_act=dep.get("actuator_constant"), u_max=dep.get("input_range"),
        path=r.path,
    )


def _build_two_mass(r: _Reader, model: dict, setting: str | None) -> PlantDefinition:
    prm = r.only(r.table(r.data, "parameters", ""), ("m1", "m2", "k1", "d1", "k2", "d2"),
                 "parameters.")
    m1 = r.num(prm, "m1", "parameters.", "kg", positive=True)
    m2 = r.num(prm, "m2", "parameters.", "kg", positive=True)
    k1 = r.num(prm, "k1", "parameters.", "N/m", positive=True)
    d1 = r.num(prm, "d1", "parameters.", "N s/m", nonneg=True)
    k2 = r.num(prm, "k2", "parameters.", "N/m", positive=True)
    d2 = r.num(prm, "d2", "parameters.", "N s/m", nonneg=True)
    settings = r.table(r.data, "settings", "")
    dep = r.only(r.data.get("deployment", {}), ("default_setting",), "deployment.")
    if setting is None:
        setting = dep.get("default_setting", "general")
    if setting not in settings:
        raise InputError(
            f"{r.path.name}: unknown setting {setting!r}; available: {sorted(settings)}"
        )
    for key, val in settings.items():
        r.only(val, ("theta", "d3"), f"settings.{key}.")
    st = r.table(settings, setting, "settings.")
    theta = r.num(st, "theta", f"settings.{setting}.", "deg", lo=-180, hi=180)
    d3 = r.num(st, "d3", f"settings.{setting}.", "N s/m", nonneg=True)
    ins, in_units = r.signals(model, "inputs")
    outs, out_units = r.signals(model, "outputs")
    if len(ins) != 2 or len(outs) != 2:
        raise r.err("model.inputs", "the two-mass model is 2x2 (F1, F2 -> x1, x2)")
    ss = _two_mass_ss(m1, m2, k1, d1, k2, d2, theta, d3, ins, outs)
    return PlantDefinition(
        name=r.string(model, "name", "model."), kind="two_mass_diagonal_damper",
        description=r.string(model, "description", "model.", default=""), ss=ss,
        input_names=ins, input_units=in_units, output_names=outs, output_units=out_units,
        params=dict(m1=m1, m2=m2, k1=k1, d1=d1, k2=k2, d2=d2, theta_deg=theta, d3=d3),
        path=r.path, setting=setting,
    )


def _two_mass_ss(m1, m2, k1, d1, k2, d2, theta_deg, d3, ins, outs):
    """Two masses with a diagonal damper; q = [x1, xm2, z] (see fmus/two_mass.toml)."""
    M = np.diag([m1, m2, m1 + m2])
    K = np.array([[k1, -k1, 0.0], [-k1, k1, 0.0], [0.0, 0.0, k2]])
    D = np.array([[d1, -d1, 0.0], [-d1, d1, 0.0], [0.0, 0.0, d2]])
    th = np.deg2rad(theta_deg)
    n = np.array([np.cos(th), 0.0, np.sin(th)])  # damper direction in (x1, -, z)
    D = D + d3 * np.outer(n, n)
    Bq = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    Cq = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return mechanical_ss(M, D, K, Bq, Cq, input_names=ins, output_names=outs, name="two_mass")


_MONO = re.compile(r"^(1|x*y*)$")


def _shape(r: _Reader, tbl: dict, where: str) -> dict:
    if not isinstance(tbl, dict) or not tbl:
        raise r.err(where, "must be a non-empty table of monomial = coefficient")
    out = {}
    for k, v in tbl.items():
        if not _MONO.match(k) or k == "":
            raise r.err(f"{where}.{k}", "monomial keys are '1' or x's followed by y's, e.g. 'xxy'")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise r.err(f"{where}.{k}", f"coefficient must be a finite number, got {v!r}")
        p = 0 if k == "1" else k.count("x")
        q = 0 if k == "1" else k.count("y")
        out[(p, q)] = out.get((p, q), 0.0) + float(v)
    return out


def _eval_poly(poly: dict, xi: float, eta: float) -> float:
    return float(sum(c * xi**p * eta**q for (p, q), c in poly.items()))


def _mean_square(poly: dict) -> float:
    """Exact mean over [-1, 1]^2 of poly(xi, eta)^2."""

    def emom(k):
        return 0.0 if k % 2 else 1.0 / (k + 1)

    tot = 0.0
    for (p1, q1), c1 in poly.items():
        for (p2, q2), c2 in poly.items():
            tot += c1 * c2 * emom(p1 + p2) * emom(q1 + q2)
    return tot


_AXIS = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]),
         "z": np.array([0.0, 0.0, 1.0])}


def _points(r: _Reader, sect: dict, where: str, a: float, b: float):
    if "list" not in sect:
        raise r.err(f"{where}.list", "missing")
    lst = sect["list"]
    if not isinstance(lst, list) or not lst:
        raise r.err(f"{where}.list", "must be a non-empty list")
    unit = r.string(sect, "position_unit", f"{where}.")
    if unit != "m":
        raise r.err(f"{where}.position_unit", f"must be 'm', got {unit!r}")
    r.string(sect, "why_positions", f"{where}.")
    names, axes, pos = [], [], []
    for i, e in enumerate(lst):
        w = f"{where}.list[{i}]"
        if not isinstance(e, dict):
            raise r.err(w, "must be a table {name, axis, position}")
        for k in ("name", "axis", "position"):
            if k not in e:
                raise r.err(f"{w}.{k}", "missing")
        r.only(e, ("name", "axis", "position"), f"{w}.")
        if e["axis"] not in _AXIS:
            raise r.err(f"{w}.axis", f"must be 'x', 'y' or 'z', got {e['axis']!r}")
        p = e["position"]
        if (not isinstance(p, list) or len(p) != 3
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)):
            raise r.err(f"{w}.position", f"must be 3 numbers [x, y, z] in m, got {p!r}")
        p = np.array(p, float)
        if not np.all(np.isfinite(p)):
            raise r.err(f"{w}.position", "must be finite")
        if abs(p[0]) > a / 2 * (1 + 1e-9) or abs(p[1]) > b / 2 * (1 + 1e-9):
            raise r.err(f"{w}.position", f"{p.tolist()} lies outside the {a} x {b} m plate")
        names.append(str(e["name"]))
        axes.append(e["axis"])
        pos.append(p)
    if len(set(names)) != len(names):
        raise r.err(f"{where}.list", "duplicate names")
    return names, axes, pos


def _build_reticle(r: _Reader, model: dict) -> ReticleStage:
    plate = r.only(r.table(r.data, "plate", ""),
                   ("mass", "length_x", "width_y", "thickness", "Jx", "Jy", "Jz"), "plate.")
    m = r.num(plate, "mass", "plate.", "kg", positive=True)
    a = r.num(plate, "length_x", "plate.", "m", positive=True)
    b = r.num(plate, "width_y", "plate.", "m", positive=True)
    r.num(plate, "thickness", "plate.", "m", positive=True)
    J = [r.num(plate, k, "plate.", "kg m^2", positive=True) for k in ("Jx", "Jy", "Jz")]
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        if J[i] + J[j] < J[k] * (1 - 1e-9):
            raise r.err(f"plate.J{'xyz'[k]}", f"violates the triangle inequality "
                        f"J{'xyz'[i]} + J{'xyz'[j]} >= J{'xyz'[k]} of a rigid body")
    act = r.only(r.table(r.data, "actuators", ""),
                 ("force_constant", "input_range", "list", "position_unit", "why_positions"),
                 "actuators.")
    kf = r.num(act, "force_constant", "actuators.", "N/V", positive=True)
    umax = r.num(act, "input_range", "actuators.", "V", positive=True)
    an, aax, apos = _points(r, act, "actuators", a, b)
    sen = r.only(r.table(r.data, "sensors", ""), ("list", "position_unit", "why_positions"),
                 "sensors.")
    sn, sax, spos = _points(r, sen, "sensors", a, b)

    def rigid_row(axis, p):
        nvec = _AXIS[axis]
        return np.r_[nvec, np.cross(p, nvec)]

    G = np.array([rigid_row(ax, p) for ax, p in zip(aax, apos, strict=True)]).T  # 6 x nu
    S = np.array([rigid_row(ax, p) for ax, p in zip(sax, spos, strict=True)])  # ny x 6
    if np.linalg.matrix_rank(G, tol=1e-9) < 6:
        raise r.err("actuators.list", "the actuator geometry cannot produce all 6 rigid-body "
                    "forces/torques (rank < 6)")
    if np.linalg.matrix_rank(S, tol=1e-9) < 6:
        raise r.err("sensors.list", "the sensor geometry cannot observe all 6 rigid-body DOF "
                    "(rank < 6)")
    # ---- modes
    modes = r.data.get("modes", [])
    if not isinstance(modes, list) or not modes:
        raise r.err("modes", "missing: at least one flexible mode")
    mnames, freqs, zetas, shapes = [], [], [], []
    for i, md in enumerate(modes):
        w = f"modes[{i}]."
        mnames.append(r.string(md, "name", w))
        freqs.append(r.num(md, "frequency", w, "Hz", positive=True))
        zetas.append(r.num(md, "damping_ratio", w, "1", positive=True, hi=0.999))
        comp = {}
        for c in ("x", "y", "z"):
            key = f"shape_{c}"
            if key in md:
                comp[c] = _shape(r, md[key], f"{w}{key}")
        if not comp:
            raise r.err(f"{w}shape_z", "missing: a mode needs at least one of shape_x/y/z")
        unknown = set(md) - {"name", "frequency", "damping_ratio", "shape_x", "shape_y",
                             "shape_z"}
        if unknown:
            raise r.err(f"{w}{sorted(unknown)[0]}", "unknown field")
        shapes.append(comp)
    if len(set(mnames)) != len(mnames):
        raise r.err("modes", f"duplicate mode names {mnames}")
    nm = len(modes)
    mu = np.array([m * sum(_mean_square(p) for p in sh.values()) for sh in shapes])
    if np.any(mu <= 0):
        raise r.err("modes", "a mode shape is identically zero")

    def modal_row(axis, p, sh):
        xi, eta = 2 * p[0] / a, 2 * p[1] / b
        return sum(_eval_poly(sh[c], xi, eta) * _AXIS[axis][k]
                   for k, c in enumerate("xyz") if c in sh)

    Bf = np.array([[modal_row(ax, p, sh) for ax, p in zip(aax, apos, strict=True)]
                   for sh in shapes])  # nm x nu
    Cf = np.array([[modal_row(ax, p, sh) for ax, p in zip(sax, spos, strict=True)]
                   for sh in shapes]).T  # ny x nm
    wn = 2 * np.pi * np.array(freqs)
    dii = 2 * np.array(zetas) * wn * mu
    Deta = np.diag(dii)
    for j, cp in enumerate(r.data.get("damping_coupling", [])):
        w = f"damping_coupling[{j}]."
        pair = cp.get("modes")
        if not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]:
            raise r.err(f"{w}modes", "must name two different modes")
        try:
            i1, i2 = (mnames.index(x) for x in pair)
        except ValueError:
            raise r.err(f"{w}modes", f"unknown mode in {pair}; modes are {mnames}") from None
        r.only(cp, ("modes", "kappa"), w)
        kap = r.num(cp, "kappa", w, "1", lo=-0.999, hi=0.999)
        Deta[i1, i2] = Deta[i2, i1] = kap * np.sqrt(dii[i1] * dii[i2])
    if np.min(np.linalg.eigvalsh(Deta)) < 0:
        raise r.err("damping_coupling", "the modal damping matrix is not positive semi-definite")
    n = 6 + nm
    M = np.diag(np.r_[m, m, m, J, mu])
    K = np.diag(np.r_[np.zeros(6), mu * wn**2])
    D = np.zeros((n, n))
    D[6:, 6:] = Deta
    Bq = np.vstack([G, Bf]) * kf
    Cq = np.hstack([S, Cf])
    amp = r.only(r.data.get("amplifier", {}), ("enabled", "bandwidth"), "amplifier.")
    enabled = bool(amp.get("enabled", False))
    if not isinstance(amp.get("enabled", False), bool):
        raise r.err("amplifier.enabled", "must be true or false")
    fa = r.num(amp, "bandwidth", "amplifier.", "Hz", positive=True) if amp else None
    if enabled and fa < 2000:
        raise r.err("amplifier.bandwidth",
                    f"must be >= 2000 Hz (the benchmark's amplifier), got {fa}")
    name = r.string(model, "name", "model.")
    mech = mechanical_ss(M, D, K, Bq, Cq)
    if enabled:
        wa = 2 * np.pi * fa
        nu = len(an)
        ampss = control.ss(-wa * np.eye(nu), wa * np.eye(nu), np.eye(nu), np.zeros((nu, nu)))
        mech = control.series(ampss, mech)
    ss = control.ss(mech.A, mech.B, mech.C, mech.D, inputs=an, outputs=sn, name=name)
    Tu = np.linalg.pinv(kf * G)  # nu x 6, minimum-norm right inverse
    Ty = np.linalg.pinv(S)  # 6 x ny, least-squares left inverse
    rt = r.only(r.data.get("realtime", {}), ("sample_rate", "delay_samples", "quantization"),
                "realtime.")
    dep = {}
    for key, unit in (("sample_rate", "Hz"), ("delay_samples", "1"), ("quantization", "m")):
        if key in rt:
            dep[key] = r.num(rt, key, "realtime.", unit, nonneg=True)
    dep["actuator_constant"] = kf
    dep["input_range"] = umax
    return ReticleStage(
        name=name, kind="rigid_flexible_6dof",
        description=r.string(model, "description", "model.", default=""), ss=ss,
        input_names=tuple(an), input_units=("V",) * len(an),
        output_names=tuple(sn), output_units=("m",) * len(sn),
        params=dict(mass=m, Jx=J[0], Jy=J[1], Jz=J[2], length_x=a, width_y=b,
                    amplifier_hz=fa if enabled else None),
        deployment=dep, k_act=kf, u_max=umax, path=r.path,
        representative=bool(model.get("representative", False)),
        Tu=Tu, Ty=Ty, mode_names=tuple(mnames), mode_freqs_hz=np.array(freqs),
        mode_damping=np.array(zetas), modal_masses=mu, rigid_mass=np.r_[m, m, m, J],
    )


# =========================================================================== shipped plants
def three_mass() -> control.StateSpace:
    """Three-mass-spring-damper chain of the three-mass benchmark (thesis Fig. 7.1).

    m1 -(k1, d1)- m2 -(k2, d2)- m3; the force F (N) acts on m1, the output is x1 (m).
    One rigid-body mode and two flexible modes: resonances 12.0 and 28.4 Hz,
    anti-resonances 8.5 and 26.0 Hz (undamped). Parameters from ``fmus/three_mass.toml``
    (m = 1.0, 0.48682, 0.891195 kg; k = 7986.88, 4134.93 N/m; d = 2.856, 2.856 N s/m).

    Returns
    -------
    control.StateSpace
        6 states ``[x1, x2, x3, v1, v2, v3]``, input ``F`` (N), output ``x1`` (m).
    """
    return load_plant_file(plant_file("three_mass")).ss


def three_mass_custom(m, k, d) -> control.StateSpace:
    """Three-mass chain with user parameters (masses kg, stiffnesses N/m, dampers N s/m)."""
    m, k, d = tuple(m), tuple(k), tuple(d)
    if len(m) != 3 or len(k) != 2 or len(d) != 2:
        raise InputError("three_mass needs 3 masses, 2 stiffnesses and 2 dampers")
    if min(m) <= 0 or min(k) <= 0 or min(d) < 0:
        raise InputError("masses and stiffnesses must be positive, dampers non-negative")

    def chain(c1, c2):
        return np.array([[c1, -c1, 0.0], [-c1, c1 + c2, -c2], [0.0, -c2, c2]])

    return mechanical_ss(np.diag(m), chain(*d), chain(*k), [1.0, 0.0, 0.0], [[1.0, 0.0, 0.0]],
                         input_names=["F"], output_names=["x1"], name="three_mass")


def two_mass(setting: str = "proportional") -> control.StateSpace:
    """Two masses with a diagonal damper (two-mass benchmark, thesis Section 4.3), 2x2, 6 states.

    Parameters
    ----------
    setting : {"proportional", "general"}
        ``"proportional"``: theta = 0, d3 = 0 (decoupled, proportional damping);
        ``"general"``: theta = 30 deg, d3 = 5 N s/m (general damping).

    Returns
    -------
    control.StateSpace
        Inputs [F1, F2] (N), outputs [x1, x2] (m); states ``[x1, xm2, z, x1', xm2', z']``.
    """
    if setting not in ("proportional", "general"):
        raise InputError(f"setting must be 'proportional' or 'general', got {setting!r}")
    return load_plant_file(plant_file("two_mass"), setting=setting).ss


def reticle_stage() -> ReticleStage:
    """Representative reticle stage from ``fmus/reticle_stage.toml`` (14x14, V -> m).

    Returns
    -------
    ReticleStage
        ``.P`` (14x14 StateSpace), ``.Tu`` (14x6), ``.Ty`` (6x14), ``.decoupled()`` (6x6).
    """
    return load_plant_file(plant_file("reticle_stage"))
