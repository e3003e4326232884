"""Study files: the TOML description of one rcrid study, with defaults and validation.

A study file names the plant, where its FRF comes from, the design targets, the synthesis
settings, the deployment target and the verification scenarios. :func:`load_study` validates
it completely (all problems together in one :class:`~rcrid.errors.StudyError`, see its
Notes) into an immutable :class:`Study` with every default filled in; the key reference is
:func:`schema_reference` (``rcrid study --schema``) and ``docs/study-reference.md``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from rcrid import cases
from rcrid.errors import InputError, StabilityError, StudyError

__all__ = [
    "Study",
    "StudyInfo",
    "PlantSpec",
    "FRFSpec",
    "ExperimentSpec",
    "DesignSpec",
    "SynthesisSpec",
    "DeploySpec",
    "Disturbance",
    "CosimSpec",
    "HILSpec",
    "VerifySpec",
    "load_study",
    "loads_study",
    "study_from_dict",
    "find_study",
    "shipped_studies",
    "schema_reference",
    "RETICLE_DOFS",
    "MAX_FRF_POINTS",
    "MAX_SAMPLES",
    "MAX_FRF_FILE_BYTES",
    "MAX_DEPLOY_NAME",
    "check_samples",
    "deploy_name_problem",
]

#: rigid-body degrees of freedom of the reticle stage, in the order of the decoupled plant
RETICLE_DOFS = ("x", "y", "z", "Rx", "Ry", "Rz")

#: at most this many FRF grid points / lines (frf.n_points, and lines in an FRF file): the
#: identification solves dense least-squares problems with 2 n_points ny nu rows per fit,
#: and 1e5 lines keep one fit of the largest shipped case within a few GB
MAX_FRF_POINTS = 100_000
#: at most this many samples in one co-simulation, HIL rehearsal or identification
#: experiment: every signal is kept for every sample (8 bytes per channel and sample),
#: 1e7 samples (1000 s at 10 kHz) stay below a few GB also for the 14-channel reticle stage
MAX_SAMPLES = 10_000_000
#: largest FRF file read (bytes): the file is read whole, and 256 MiB of text is already
#: a few million lines, far beyond MAX_FRF_POINTS
MAX_FRF_FILE_BYTES = 256 * 2**20
#: largest plant data file read (bytes): a TOML parameter file; 16 MiB is generous
MAX_PLANT_FILE_BYTES = 16 * 2**20
#: C guarantees 63 significant characters in an identifier; the generated code appends up
#: to ``DEPLOY_NAME_SUFFIX`` characters to deploy.name (``_hil`` + ``_NUM_STATES_DIM``)
C_SIGNIFICANT_CHARS = 63
DEPLOY_NAME_SUFFIX = 19
MAX_DEPLOY_NAME = C_SIGNIFICANT_CHARS - DEPLOY_NAME_SUFFIX
#: keywords of C89 to C23: not usable as deploy.name
C_KEYWORDS = frozenset("""
auto break case char const continue default do double else enum extern float for goto if
inline int long register restrict return short signed sizeof static struct switch typedef
union unsigned void volatile while _Alignas _Alignof _Atomic _Bool _Complex _Generic
_Imaginary _Noreturn _Static_assert _Thread_local alignas alignof bool constexpr false
nullptr static_assert thread_local true typeof typeof_unqual _BitInt _Decimal32 _Decimal64
_Decimal128
""".split())
#: file names Windows reserves (an FMU's binary is named after its model identifier)
_WINDOWS_DEVICES = frozenset(["con", "prn", "aux", "nul"] + [f"com{i}" for i in range(1, 10)]
                             + [f"lpt{i}" for i in range(1, 10)])

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_C_IDENT_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


# ----------------------------------------------------------------------------------------
# value checks: each turns a raw TOML value into a normalized one or raises _Bad
# ----------------------------------------------------------------------------------------
class _Bad(Exception):
    """A value does not match; ``args[0]`` says what was expected."""


class _Check:
    expected: str = "a value"

    def __call__(self, value: Any, path: str, errors: list[str]) -> Any:
        """Return the normalized value, or raise :class:`_Bad`."""
        raise NotImplementedError


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _range_text(gt=None, ge=None, lt=None, le=None) -> str:
    parts = []
    if gt is not None:
        parts.append(f"> {gt:g}")
    if ge is not None:
        parts.append(f">= {ge:g}")
    if lt is not None:
        parts.append(f"< {lt:g}")
    if le is not None:
        parts.append(f"<= {le:g}")
    return " and ".join(parts)


class _Float(_Check):
    def __init__(self, gt=None, ge=None, lt=None, le=None, unit: str = ""):
        self.gt, self.ge, self.lt, self.le = gt, ge, lt, le
        rng = _range_text(gt, ge, lt, le)
        self.expected = "a finite number" + (f" {rng}" if rng else "") + (
            f" (in {unit})" if unit else ""
        )

    def __call__(self, value, path, errors):
        if not _is_number(value) or not math.isfinite(value):
            raise _Bad(self.expected)
        v = float(value)
        if (
            (self.gt is not None and not v > self.gt)
            or (self.ge is not None and not v >= self.ge)
            or (self.lt is not None and not v < self.lt)
            or (self.le is not None and not v <= self.le)
        ):
            raise _Bad(self.expected)
        return v


class _Int(_Check):
    def __init__(self, ge=None, le=None, even: bool = False):
        self.ge, self.le, self.even = ge, le, even
        rng = _range_text(ge=ge, le=le)
        self.expected = ("an even integer" if even else "an integer") + (f" {rng}" if rng else "")

    def __call__(self, value, path, errors):
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Bad(self.expected)
        if (self.ge is not None and value < self.ge) or (self.le is not None and value > self.le):
            raise _Bad(self.expected)
        if self.even and value % 2:
            raise _Bad(self.expected)
        return int(value)


class _Bool(_Check):
    expected = "true or false"

    def __call__(self, value, path, errors):
        if not isinstance(value, bool):
            raise _Bad(self.expected)
        return value


class _Str(_Check):
    def __init__(self, pattern: re.Pattern | None = None, what: str = "a string",
                 allow_empty: bool = True):
        self.pattern, self.allow_empty = pattern, allow_empty
        self.expected = what

    def __call__(self, value, path, errors):
        if not isinstance(value, str):
            raise _Bad(self.expected)
        if not self.allow_empty and not value.strip():
            raise _Bad(self.expected)
        if self.pattern is not None and not self.pattern.match(value):
            raise _Bad(self.expected)
        return value


class _FilePath(_Str):
    """A path to an input file, relative to the study file's folder.

    Study keys with this check are input files: their content reaches the cache keys of
    the stages that read their table (:meth:`Study.input_files`).
    """

    def __init__(self):
        super().__init__(what="a file path (relative to the study file)", allow_empty=False)


class _Enum(_Check):
    def __init__(self, *choices: str):
        self.choices = choices
        self.expected = "one of " + ", ".join(f'"{c}"' for c in choices)

    def __call__(self, value, path, errors):
        if not isinstance(value, str) or value not in self.choices:
            hint = ""
            if isinstance(value, str):
                close = difflib.get_close_matches(value, self.choices, n=1)
                if close:
                    hint = f' (did you mean "{close[0]}"?)'
            raise _Bad(self.expected + hint)
        return value


class _OneOrMany(_Check):
    """A number, or a non-empty list of numbers (one per channel)."""

    def __init__(self, item: _Check):
        self.item = item
        self.expected = f"{item.expected}, or a non-empty list of such numbers (one per channel)"

    def __call__(self, value, path, errors):
        if isinstance(value, list):
            if not value:
                raise _Bad(self.expected)
            out = []
            for i, v in enumerate(value):
                try:
                    out.append(self.item(v, f"{path}[{i}]", errors))
                except _Bad as exc:
                    raise _Bad(f"{self.expected}; item {i} ({_show(v)}) is not "
                               f"{exc.args[0]}") from None
            return tuple(out)
        try:
            return self.item(value, path, errors)
        except _Bad:
            raise _Bad(self.expected) from None


class _Kind(_Enum):
    """A registered plant kind (:func:`rcrid.cases.known_kinds`, read at check time)."""

    def __init__(self):
        pass

    @property
    def choices(self):
        return cases.known_kinds()

    @property
    def expected(self):
        return "one of " + ", ".join(f'"{c}"' for c in self.choices)


class _List(_Check):
    def __init__(self, item: _Check, min_len: int = 0, increasing: bool = False,
                 unique: bool = False):
        self.item, self.min_len, self.increasing, self.unique = item, min_len, increasing, unique
        if min_len == 1:
            what = "a non-empty list"
        elif min_len > 1:
            what = f"a list of at least {min_len}"
        else:
            what = "a list"
        self.expected = f"{what} of {_plural(item.expected)}"
        if increasing:
            self.expected += ", strictly increasing"
        if unique:
            self.expected += ", without repeats"

    def __call__(self, value, path, errors):
        if not isinstance(value, list):
            raise _Bad(self.expected)
        if len(value) < self.min_len:
            raise _Bad(self.expected)
        out = []
        for i, v in enumerate(value):
            try:
                out.append(self.item(v, f"{path}[{i}]", errors))
            except _Bad as exc:
                raise _Bad(f"{self.expected}; item {i} ({_show(v)}) is not {exc.args[0]}") from None
        if self.increasing and any(b <= a for a, b in zip(out, out[1:], strict=False)):
            raise _Bad(self.expected)
        if self.unique and len(set(out)) != len(out):
            raise _Bad(self.expected)
        return tuple(out)


class _Table(_Check):
    """A nested table, built into the dataclass ``cls``."""

    def __init__(self, cls: type):
        self.cls = cls
        self.expected = f"a table with keys {', '.join(_field_names(cls))}"

    def __call__(self, value, path, errors):
        if not isinstance(value, dict):
            raise _Bad(self.expected)
        return _build(self.cls, value, path, errors)


class _TableArray(_Check):
    """An array of tables (``[[section.key]]``), each built into ``cls``."""

    def __init__(self, cls: type):
        self.cls = cls
        self.expected = f"an array of tables with keys {', '.join(_field_names(cls))}"

    def __call__(self, value, path, errors):
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise _Bad(self.expected)
        return tuple(_build(self.cls, v, f"{path}[{i}]", errors) for i, v in enumerate(value))


_NOUNS = ("number", "integer", "string", "list", "name", "identifier", "path", "table", "value")


def _plural(expected: str) -> str:
    """'an even integer >= 2' -> 'even integers >= 2' (for list descriptions)."""
    for art in ("an ", "a "):
        if expected.startswith(art):
            words = expected[len(art):].split(" ")
            for i, w in enumerate(words):
                if w in _NOUNS:
                    words[i] = w + "s"
                    return " ".join(words)
    return f"items each {expected}"


def _show(v: Any) -> str:
    try:
        text = json.dumps(_plain(v))
    except (TypeError, ValueError):
        text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


# ----------------------------------------------------------------------------------------
# schema declaration helpers
# ----------------------------------------------------------------------------------------
_REQUIRED = dataclasses.MISSING


def _opt(check: _Check, default: Any = _REQUIRED, doc: str = "") -> Any:
    """A dataclass field carrying its check and documentation."""
    meta = {"check": check, "doc": doc}
    if default is _REQUIRED:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if "check" in f.metadata]


def _build(cls: type, data: Mapping[str, Any], path: str, errors: list[str]) -> Any:
    """Build dataclass ``cls`` from the table ``data`` at dotted ``path``; record problems."""
    names = _field_names(cls)
    n_before = len(errors)
    where = f"[{path}]" if path else "the top level"
    for key in data:
        if key not in names:
            close = difflib.get_close_matches(key, names, n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else ""
            errors.append(
                f"unknown key {_dotted(path, key)!r}{hint}; valid keys in {where}: "
                + ", ".join(names)
            )
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if "check" not in f.metadata:
            continue
        key_path = _dotted(path, f.name)
        check: _Check = f.metadata["check"]
        if f.name in data:
            raw = data[f.name]
            try:
                values[f.name] = check(raw, key_path, errors)
            except _Bad as exc:
                errors.append(f"{key_path} = {_show(raw)}: expected {exc.args[0]}")
        elif f.default is not dataclasses.MISSING:
            values[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            values[f.name] = f.default_factory()
        else:
            errors.append(f"{key_path} is required: expected {check.expected}")
    if len(errors) > n_before:
        return None
    obj = cls(**values)
    post = getattr(obj, "_check", None)
    if post is not None:
        for key, expected in post():
            shown = f" = {_show(getattr(obj, key))}" if hasattr(obj, key) else ""
            errors.append(f"{_dotted(path, key)}{shown}: expected {expected}")
    return obj


def _dotted(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


# ----------------------------------------------------------------------------------------
# the schema: one frozen dataclass per table
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class StudyInfo:
    """``[study]``: what the study is called (also the default name of its artifacts)."""

    name: str = _opt(
        _Str(_NAME_RE, "a name of letters, digits, '_', '.' or '-' (used in file names)"),
        default="",
        doc="study name; defaults to the file name without .toml",
    )
    description: str = _opt(_Str(), default="", doc="free text shown in the report")


def _check_units(plant):
    """``plant.input_units`` / ``output_units``: known units (:mod:`rcrid.units`), of the
    quantity each side carries, in SI units (rcrid computes and reports in m, rad, N, V)."""
    from rcrid.units import SIDES, parse_unit, signal_unit_problem

    for key, side in (("input_units", "input"), ("output_units", "output")):
        what = SIDES[side][1]
        quantities = set()
        for i, u in enumerate(getattr(plant, key, ()) or ()):
            problem = signal_unit_problem(u, side)
            if problem is not None:
                yield key, f"{what} (item {i}: {problem})"
                continue
            quantities.add("voltage" if parse_unit(u).quantity == "voltage" else "other")
        if key == "input_units" and len(quantities) > 1:
            yield key, (f"{what} for every input alike (a plant with both voltage and force "
                        "inputs has no one actuator gain)")


@dataclass(frozen=True, kw_only=True)
class PlantSpec:
    """``[plant]``: which plant the study designs for."""

    kind: str = _opt(
        _Kind(),
        doc="the plant case (rcrid.cases): three_mass (SISO), two_mass (2x2), "
        "reticle_stage (MIMO, 14x14) or a registered one",
    )
    file: str | None = _opt(
        _FilePath(),
        default=None,
        doc="benchmark kinds: plant data file (TOML, see fmus/), default the shipped data; "
        "state_space: continuous A, B, C, D (.npz, .mat or .toml)",
    )
    setting: str | None = _opt(
        _Str(what="a string", allow_empty=False),
        default=None,
        doc='two_mass only: "proportional" or "general" damping (default "general")',
    )
    fmu: str | None = _opt(
        _FilePath(),
        default=None,
        doc="fmu: the plant FMU (FMI 2.0 or 3.0 co-simulation) the controller is verified "
        "against",
    )
    inputs: tuple[str, ...] = _opt(
        _List(_Str(what="a signal name", allow_empty=False), unique=True),
        default=(),
        doc="state_space, fmu: names of the plant inputs (fmu: its input variables)",
    )
    outputs: tuple[str, ...] = _opt(
        _List(_Str(what="a signal name", allow_empty=False), unique=True),
        default=(),
        doc="state_space, fmu: names of the plant outputs (fmu: its output variables)",
    )
    input_units: tuple[str, ...] = _opt(
        _List(_Str(what="a unit", allow_empty=False)),
        default=(),
        doc='state_space, fmu, frf: unit of each input ("N" force: the deployed controller '
        'is divided by deploy.actuator_gain_N_per_V; "V": used as is)',
    )
    output_units: tuple[str, ...] = _opt(
        _List(_Str(what="a unit", allow_empty=False)),
        default=(),
        doc='state_space, fmu, frf: unit of each output ("m" or "rad")',
    )

    def _check(self):
        yield from _check_units(self)
        yield from cases.get_case(self.kind).check_spec(self)


@dataclass(frozen=True, kw_only=True)
class ExperimentSpec:
    """``[frf.experiment]``: the closed-loop identification experiment (source = "experiment").

    The experiment runs the experimental controller in closed loop with the plant FMU and
    excites it with periodic multisines; the FRF is estimated from the steady-state periods.
    """

    periods: int = _opt(_Int(ge=1), default=4, doc="steady-state periods averaged per experiment")
    transient_periods: int = _opt(
        _Int(ge=0), default=1, doc="leading periods discarded as transient"
    )
    period_s: float | None = _opt(
        _Float(gt=0, unit="s"),
        default=None,
        doc="length of one multisine period; default 1/f_min_hz (sets the line spacing)",
    )
    channels: str = _opt(
        _Enum("r2r1", "r1"),
        default="r2r1",
        doc="excitations: r1 added to the controller output, r2 to the reference "
        "(u = r1 + C (r2 - y)); \"r1\": r1 only",
    )
    amplitude: float = _opt(
        _Float(gt=0, unit="V"),
        default=1.0,
        doc="RMS of each r1 multisine (controller-output units)",
    )
    amplitude_r2: float = _opt(
        _Float(gt=0, unit="m"),
        default=1e-6,
        doc="RMS of each r2 multisine (reference units), when channels = \"r2r1\"",
    )
    phases: str = _opt(_Enum("random", "schroeder"), default="random", doc="multisine phases")
    noise_std: float = _opt(
        _Float(ge=0, unit="m"), default=0.0, doc="standard deviation of the sensor noise"
    )
    seed: int = _opt(_Int(ge=0), default=0, doc="seed of the phases and the noise")


@dataclass(frozen=True, kw_only=True)
class FRFSpec:
    """``[frf]``: where the plant's frequency response comes from, and on which grid."""

    source: str = _opt(
        _Enum("model", "file", "experiment"),
        default="model",
        doc="model: exact FRF of the plant model; file: measured FRF; experiment: through the "
        "plant FMU",
    )
    file: str | None = _opt(
        _FilePath(),
        default=None,
        doc="FRF file (.npz, .csv or .mat) for source = \"file\"",
    )
    f_min_hz: float = _opt(_Float(gt=0, unit="Hz"), default=0.01, doc="lowest grid frequency")
    f_max_hz: float = _opt(_Float(gt=0, unit="Hz"), default=1000.0, doc="highest grid frequency")
    n_points: int = _opt(
        _Int(ge=2, le=MAX_FRF_POINTS),
        default=1000,
        doc="number of log-spaced grid points (experiment: at most this many excited lines)",
    )
    experiment: ExperimentSpec = _opt(
        _Table(ExperimentSpec), default=ExperimentSpec(), doc="see [frf.experiment]"
    )

    def _check(self):
        if not self.f_max_hz > self.f_min_hz:
            yield "f_max_hz", f"a number > f_min_hz = {self.f_min_hz:g}"
        if self.source == "file" and self.file is None:
            yield "file", 'a file path, required when source = "file"'
        if self.source != "file" and self.file is not None:
            yield "file", f'no file when source = "{self.source}" (set source = "file" to use it)'


@dataclass(frozen=True, kw_only=True)
class DesignSpec:
    """``[design]``: performance target, model orders and order selection."""

    fbw_hz: float = _opt(_Float(gt=0, unit="Hz"), doc="target bandwidth f_BW")
    orders: tuple[int, ...] = _opt(
        _List(_Int(ge=2, even=True), min_len=1, increasing=True),
        default=(2, 4, 6, 8),
        doc="model orders n_x identified and compared (each mode adds 2 states)",
    )
    alpha: float = _opt(
        _Float(gt=0, lt=1), default=0.05, doc="required relative improvement, (7.3)-(7.4)"
    )
    nx0: int = _opt(_Int(ge=2, even=True), default=2, doc="n_x,0 of (7.3)-(7.4)")
    nx1: int = _opt(_Int(ge=2, even=True), default=4, doc="n_x,1 of (7.3)-(7.4)")
    rigid_body_modes: int = _opt(
        _Int(ge=0), default=1, doc="rigid-body modes enforced in the model (Theorem 5)"
    )
    min_relative_degree: int = _opt(
        _Int(ge=0), default=2, doc="minimum relative degree of the model (Theorem 4)"
    )
    pcc_indices: tuple[tuple[int, ...], ...] = _opt(
        _List(_List(_Int(ge=1), min_len=1), min_len=0),
        default=(),
        doc="MIMO: explicit p.c.c. index sets, e.g. [[4, 2]]; each replaces the generic "
        "indices of the order equal to its sum",
    )
    block: tuple[str, ...] = _opt(
        _List(_Enum(*RETICLE_DOFS), unique=True),
        default=(),
        doc="reticle_stage: the decoupled DOFs designed for (the reduced block), e.g. "
        '["z", "Rx", "Ry"]; empty: all six',
    )

    def _check(self):
        if self.nx1 <= self.nx0:
            yield "nx1", f"an order > nx0 = {self.nx0}"
        for key in ("nx0", "nx1"):
            if getattr(self, key) not in self.orders:
                yield key, f"one of orders = {list(self.orders)}"
        for i, s in enumerate(self.pcc_indices):
            if sum(s) not in self.orders:
                yield f"pcc_indices[{i}]", f"indices summing to one of orders = {list(self.orders)}"


@dataclass(frozen=True, kw_only=True)
class SynthesisSpec:
    """``[synthesis]``: skewed-mu DK-iteration and controller reduction."""

    dk_max_iter: int = _opt(_Int(ge=1, le=1000), default=10, doc="maximum DK iterations")
    dk_tol: float = _opt(
        _Float(gt=0, lt=1), default=0.01, doc="stop on relative improvement below this"
    )
    d_order: int = _opt(_Int(ge=0, le=20), default=4, doc="maximum order of each fitted D-scale")
    gamma_backoff: float = _opt(
        _Float(ge=1, le=2), default=1.01, doc="design at this factor above the optimal gamma"
    )
    reduce: bool = _opt(_Bool(), default=True, doc="reduce the controller after synthesis")
    reduce_order: int | None = _opt(
        _Int(ge=1),
        default=None,
        doc="lowest order tried for the reduced (shaped) controller; default: the lowest "
        "that keeps the worst-case performance within 1 %",
    )


@dataclass(frozen=True, kw_only=True)
class DeploySpec:
    """``[deploy]``: discretization and the real-time target."""

    fs_hz: float = _opt(_Float(gt=0, unit="Hz"), default=10000.0, doc="sample rate")
    method: str = _opt(_Enum("tustin", "zoh"), default="tustin", doc="discretization method")
    prewarp: bool = _opt(_Bool(), default=True, doc="tustin: prewarp at prewarp_hz")
    prewarp_hz: float | None = _opt(
        _Float(gt=0, unit="Hz"), default=None,
        doc="prewarp frequency; default: the crossover of the loop with the deployed plant",
    )
    precision: str = _opt(
        _Enum("double", "float32"), default="double", doc="arithmetic of the generated C code"
    )
    u_min: float = _opt(_Float(unit="V"), default=-10.0, doc="lower actuator limit")
    u_max: float = _opt(_Float(unit="V"), default=10.0, doc="upper actuator limit")
    actuator_gain_N_per_V: float = _opt(
        _Float(gt=0, unit="N/V"),
        default=10.0,
        doc="force per volt, converts a controller designed in N to volts (plants whose "
        "input is already in V, like reticle_stage, include it)",
    )
    delay_samples: int = _opt(
        _Int(ge=1, le=10), default=1,
        doc="computational delay of the target, in samples: the command computed from sample "
        "k acts from sample k + delay_samples on, in the discretization check, the "
        "co-simulation and the HIL rehearsal (>= 1: the HIL target cannot answer within "
        "the tick of the measurement)",
    )
    max_error: float | None = _opt(
        _Float(gt=0, le=1e6, unit="m"), default=None,
        doc="plausibility limit of each controller error |r - y| (m or rad): a larger one is "
        "a fault of that sample; default: 10 x max(|cosim.move_m|, 1 mm)",
    )
    fault_hold_samples: int = _opt(
        _Int(ge=0, le=1_000_000), default=10,
        doc="consecutive faulty samples during which the last good output is held; then the "
        "output is the safe value (0 V) until the inputs are valid again",
    )
    name: str = _opt(
        _Str(_C_IDENT_RE, "a C identifier (letters, digits, '_', not starting with a digit)"),
        default="ctrl",
        doc="name of the generated controller (C prefix, FMU model name): a C identifier "
        "of at most 44 characters, no C keyword, no leading '_', no 'fmi' prefix",
    )

    def _check(self):
        if not self.u_max > self.u_min:
            yield "u_max", f"a number > u_min = {self.u_min:g}"
        problem = deploy_name_problem(self.name)
        if problem:
            yield "name", problem
        if self.prewarp_hz is not None and not self.prewarp_hz < self.fs_hz / 2:
            yield "prewarp_hz", f"a frequency below the Nyquist frequency {self.fs_hz / 2:g} Hz"


def deploy_max_error(study) -> float:
    """The plausibility limit of the controller errors of ``study`` (``deploy.max_error``,
    m); see :meth:`Study.deploy_max_error`."""
    return study.deploy_max_error()


@dataclass(frozen=True, kw_only=True)
class Disturbance:
    """One entry of ``[[cosim.disturbances]]``: a step disturbance."""

    kind: str = _opt(
        _Enum("input_step", "output_step"), doc="at the plant input (N) or output (m)"
    )
    time_s: float = _opt(_Float(ge=0, unit="s"), doc="time of the step")
    amplitude: float = _opt(_Float(), doc="step height in plant-input (N) or output (m) units")
    channel: int = _opt(_Int(ge=0), default=0, doc="input or output channel (0-based)")


@dataclass(frozen=True, kw_only=True)
class CosimSpec:
    """``[cosim]``: the verification scenario (co-simulation; also used by the HIL rehearsal)."""

    duration_s: float = _opt(_Float(gt=0, unit="s"), default=1.0, doc="simulated time")
    move_m: float = _opt(_Float(unit="m"), default=1e-3, doc="distance of the reference move")
    move_start_s: float = _opt(_Float(ge=0, unit="s"), default=0.0, doc="start of the move")
    move_time_s: float = _opt(
        _Float(gt=0, unit="s"), default=0.05, doc="duration of the jerk-limited move"
    )
    move_channel: int = _opt(_Int(ge=0), default=0, doc="which controlled output moves (0-based)")
    disturbances: tuple[Disturbance, ...] = _opt(
        _TableArray(Disturbance), default=(), doc="step disturbances, see [[cosim.disturbances]]"
    )
    noise_std: float = _opt(
        _Float(ge=0, unit="m"), default=0.0, doc="standard deviation of white sensor noise"
    )
    seed: int = _opt(_Int(ge=0), default=0, doc="seed of the sensor noise")
    quantization_m: float = _opt(
        _Float(ge=0, unit="m"), default=0.0, doc="sensor quantization step; 0: off"
    )

    def _check(self):
        if self.move_start_s + self.move_time_s > self.duration_s:
            yield "move_time_s", (
                f"a move that ends within duration_s = {self.duration_s:g} s "
                f"(move_start_s + move_time_s <= duration_s)"
            )
        for i, d in enumerate(self.disturbances):
            if d is not None and d.time_s > self.duration_s:
                yield f"disturbances[{i}].time_s", f"a time <= duration_s = {self.duration_s:g} s"


@dataclass(frozen=True, kw_only=True)
class HILSpec:
    """``[hil]``: the hardware-in-the-loop rehearsal over a virtual bus."""

    transport: str = _opt(
        _Enum("virtual", "socket", "socketcan"), default="virtual", doc="bus between the nodes"
    )
    mode: str = _opt(_Enum("lockstep", "wallclock"), default="lockstep", doc="pacing")
    rate_hz: float | None = _opt(
        _Float(gt=0, le=100000, unit="Hz"), default=None,
        doc="wall-clock mode tick rate; default deploy.fs_hz (true real time), lower for "
        "slowed-down real time",
    )
    duration_s: float | None = _opt(
        _Float(gt=0, unit="s"), default=None, doc="rehearsal length; default cosim.duration_s"
    )
    watchdog_ticks: int = _opt(
        _Int(ge=1), default=10, doc="ticks without a valid frame before the safe state"
    )
    recover_frames: int = _opt(
        _Int(ge=1), default=5, doc="good frames needed to leave the safe state"
    )
    can_fd: bool = _opt(_Bool(), default=False, doc="CAN FD (64-byte) frames instead of classic")
    nodes: str = _opt(
        _Enum("python", "compiled"), default="python",
        doc="target emulator and controller node: the Python nodes (reference) or the "
        "compiled C nodes (lock-step in one program over virtual; otherwise, and always in "
        "wall-clock, two processes over 127.0.0.1 UDP or socketcan)",
    )


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """``[controller]``: your experimental controller C_exp (default: Table 7.1 at f_BW).

    C_exp drives the closed-loop identification experiment, defines the coprime
    factorization of the model set and gives the baseline rows. It is continuous time, from
    the errors ``e = r - y`` (plant outputs) to the plant inputs, in the plant's input units
    (``output_unit = "plant"``) or in volts (``output_unit = "V"``: multiplied by the
    actuator constant of a force-input plant).
    """

    kind: str = _opt(
        _Enum("table71", "file", "pid"), default="table71",
        doc='"table71": C_exp of Table 7.1 at design.fbw_hz (default; "file" when file is '
        'given); "file": read from file; "pid": (kp + ki/s + kd s/(tau s + 1))/(tau s + 1) '
        "per channel",
    )
    file: str | None = _opt(
        _FilePath(),
        default=None,
        doc="controller file: A, B, C, D, or num/den for SISO (.npz, .mat or .toml); "
        "strictly proper (D = 0)",
    )
    kp: float | tuple[float, ...] = _opt(
        _OneOrMany(_Float()), default=0.0,
        doc="pid: proportional gain (one for all channels, or one per channel)",
    )
    ki: float | tuple[float, ...] = _opt(
        _OneOrMany(_Float()), default=0.0, doc="pid: integral gain (1/s)",
    )
    kd: float | tuple[float, ...] = _opt(
        _OneOrMany(_Float()), default=0.0, doc="pid: derivative gain (s)",
    )
    tau: float | tuple[float, ...] = _opt(
        _OneOrMany(_Float(unit="s")), default=0.0,
        doc="pid: time constant (> 0) of the derivative low-pass, which also filters the "
        "output (C_exp must be strictly proper)",
    )
    output_unit: str = _opt(
        _Enum("plant", "V"), default="plant",
        doc='unit of the controller output: "plant" (the plant input unit) or "V"',
    )

    def _check(self):
        pid_keys = ("kp", "ki", "kd", "tau")
        if self.kind != "pid":
            for k in pid_keys:
                if getattr(self, k) != 0.0:
                    yield k, f'no {k} unless kind = "pid" (set controller.kind = "pid")'
        if self.kind == "file" and self.file is None:
            yield "file", 'a controller file for kind = "file"'
        if self.kind == "pid" and self.file is not None:
            yield "file", 'no file for kind = "pid" (drop one of them)'
        if self.kind == "pid":
            vals = {k: getattr(self, k) for k in pid_keys}
            lens = {len(v) for v in vals.values() if isinstance(v, tuple)}
            if len(lens) > 1:
                yield "kp", ("lists of one length for kp, ki, kd, tau (one entry per "
                             f"channel), got lengths {sorted(lens)}")
            taus = vals["tau"] if isinstance(vals["tau"], tuple) else (vals["tau"],)
            if any(t < 0 for t in taus):
                yield "tau", "a time constant > 0 s (the low-pass pole is -1/tau)"
            elif any(t == 0 for t in taus):
                yield "tau", ("a time constant > 0 s: the low-pass of the derivative and "
                              "the output keeps C_exp strictly proper, as the method needs")
            if all(all(x == 0 for x in (v if isinstance(v, tuple) else (v,)))
                   for k, v in vals.items() if k != "tau"):
                yield "kp", "a non-zero gain in at least one of kp, ki, kd"

    @property
    def source(self) -> str:
        """``"table71"``, ``"file"`` or ``"pid"`` (a file makes kind ``"file"``)."""
        return "file" if self.file is not None and self.kind == "table71" else self.kind


@dataclass(frozen=True, kw_only=True)
class VerifySpec:
    """``[verify]``: acceptance criteria; a failed one makes the command exit with status 3.

    Every criterion is optional (unset: not checked). Closed-loop stability of the robust
    and of the discretized loop, a clean link in a HIL rehearsal without injected faults and
    the safe state under injected faults are always checked. :mod:`rcrid.verify` computes
    the measured values; ``docs/study-reference.md`` explains each one.
    """

    # robust controller (stage "robust": the continuous C_RP with the plant model)
    max_J_worst_case: float | None = _opt(
        _Float(gt=0), default=None,
        doc="upper limit of J_WC(P_RCR, C_RP), the certified worst-case criterion over the "
        "model set (dimensionless); the robust-performance guarantee of the design",
    )
    min_bandwidth_hz: float | None = _opt(
        _Float(gt=0, unit="Hz"), default=None,
        doc="lower limit of the closed-loop bandwidth of C_RP with the plant model (the "
        "smallest over the loops); the tracking performance that was asked for",
    )
    min_modulus_margin: float | None = _opt(
        _Float(gt=0, le=1), default=None,
        doc="lower limit of 1/||S||_inf of the deployed loop (the discrete controller, the "
        "ZOH plant model and deploy.delay_samples of delay; the distance of the Nyquist "
        "curve to -1; MIMO: the smaller of output and input sensitivity); robustness to "
        "unmodelled dynamics. results.json discrete.modulus_margin_continuous gives the "
        "continuous loop's for comparison",
    )
    # discretization (stage "discretization": the deployed discrete controller)
    max_freqresp_error: float | None = _opt(
        _Float(gt=0), default=None,
        doc="upper limit of the relative frequency-response error |Cd - C| / |C| of the "
        "discrete controller up to freqresp_error_up_to_hz; the fidelity of the deployed law",
    )
    freqresp_error_up_to_hz: float | None = _opt(
        _Float(gt=0, unit="Hz"), default=None,
        doc="highest frequency of max_freqresp_error; default deploy.fs_hz / 4",
    )
    # co-simulation (stage "cosim": controller FMU against the plant FMU, [cosim] scenario)
    max_tracking_error_m: float | None = _opt(
        _Float(gt=0, unit="m"), default=None,
        doc="upper limit of the peak |r - y| over the whole scenario and the translational "
        "coordinates; the positioning accuracy during the move",
    )
    max_rms_error_m: float | None = _opt(
        _Float(gt=0, unit="m"), default=None,
        doc="upper limit of the RMS of r - y from settle_after_s on (the largest over the "
        "translational coordinates); the standstill accuracy",
    )
    settle_after_s: float | None = _opt(
        _Float(ge=0, unit="s"), default=None,
        doc="start of the max_rms_error_m window; default the end of the move",
    )
    max_settling_time_s: float | None = _opt(
        _Float(ge=0, unit="s"), default=None,
        doc="upper limit of the time from the end of the move until the moving coordinate's "
        "error stays within settle_band_m (until the next disturbance); move-and-settle time",
    )
    settle_band_m: float | None = _opt(
        _Float(gt=0, unit="m"), default=None,
        doc="half-width of the settling band of max_settling_time_s and max_recovery_time_s "
        "(required with them)",
    )
    max_overshoot: float | None = _opt(
        _Float(ge=0), default=None,
        doc="upper limit of the overshoot of the moving coordinate beyond the end of the "
        "move, as a fraction of the move distance",
    )
    max_saturation_fraction: float | None = _opt(
        _Float(ge=0, le=1), default=None,
        doc="upper limit of the fraction of samples with any actuator at or beyond its DAC "
        "limit; a loop that rides the rails is not the designed loop",
    )
    max_recovery_time_s: float | None = _opt(
        _Float(ge=0, unit="s"), default=None,
        doc="upper limit of the time from the last sample with an actuator at its limit until "
        "the error stays within settle_band_m (the translational coordinates); passes when "
        "nothing saturates; recovery from saturation",
    )
    max_reference_deviation: float | None = _opt(
        _Float(ge=0), default=None,
        doc="upper limit of max|m - m_ref| / max|m_ref| between the FMU co-simulation and "
        "the pure-Python reference loop; the generated code and FMUs do what the model says",
    )
    # HIL rehearsal (stage "hil")
    max_deadline_miss_fraction: float | None = _opt(
        _Float(ge=0, le=1), default=None,
        doc="upper limit of the fraction of ticks without an on-time actuator set",
    )
    max_latency_p99_s: float | None = _opt(
        _Float(gt=0, unit="s"), default=None,
        doc="upper limit of the 99th percentile of sensor-to-actuator latency (measured in "
        "wall-clock mode only)",
    )
    max_sensor_clamps: int | None = _opt(
        _Int(ge=0), default=None,
        doc="upper limit of sensor values clamped to the frame range (counts); a clamped "
        "sensor hides the true position from the controller",
    )

    allow_skip: tuple[str, ...] = _opt(
        _List(_Str(what="a criterion name", allow_empty=False), unique=True),
        default=(),
        doc="criteria of this table that may be skipped when they cannot be evaluated (e.g. "
        "max_latency_p99_s in a lock-step rehearsal); any other set criterion that cannot "
        "be evaluated fails",
    )

    def _check(self):
        names = [f.name for f in dataclasses.fields(self) if f.name.startswith(("max_", "min_"))]
        for i, n in enumerate(self.allow_skip):
            if n not in names:
                close = difflib.get_close_matches(n, names, n=1)
                hint = f' (did you mean "{close[0]}"?)' if close else ""
                yield "allow_skip", f"names of criteria of [verify] (item {i}: {n!r}{hint})"
            elif getattr(self, n) is None:
                yield "allow_skip", (f"criteria that are set (item {i}: {n} is not set in "
                                     "[verify])")
        if self.max_settling_time_s is not None and self.settle_band_m is None:
            yield "settle_band_m", "a band in m, required with max_settling_time_s"
        if self.max_recovery_time_s is not None and self.settle_band_m is None:
            yield "settle_band_m", "a band in m, required with max_recovery_time_s"


_SECTIONS: dict[str, type] = {
    "study": StudyInfo,
    "plant": PlantSpec,
    "frf": FRFSpec,
    "design": DesignSpec,
    "synthesis": SynthesisSpec,
    "deploy": DeploySpec,
    "cosim": CosimSpec,
    "hil": HILSpec,
    "controller": ControllerSpec,
    "verify": VerifySpec,
}
#: tables that must be present in every study file
_REQUIRED_SECTIONS = ("plant", "design")


@dataclass(frozen=True)
class Study:
    """A validated study: one attribute per TOML table, every default filled in.

    Attributes
    ----------
    study, plant, frf, design, synthesis, deploy, cosim, hil, controller, verify
        The tables, see the dataclass of each.
    source : str or None
        The file it was loaded from (not part of the content or the hash).
    """

    study: StudyInfo
    plant: PlantSpec
    frf: FRFSpec
    design: DesignSpec
    synthesis: SynthesisSpec
    deploy: DeploySpec
    cosim: CosimSpec
    hil: HILSpec
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    verify: VerifySpec = field(default_factory=VerifySpec)
    source: str | None = field(default=None, compare=False)
    base: str | None = field(default=None, compare=False)
    #: input files a run folder keeps: original resolved path -> path of the kept copy
    copies: Mapping[str, str] | None = field(default=None, compare=False, repr=False)

    # -- derived values --------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.study.name

    @property
    def base_dir(self) -> Path:
        """Folder that relative paths in the study are resolved against."""
        if self.base:
            return Path(self.base)
        return Path(self.source).resolve().parent if self.source else Path.cwd()

    def resolve(self, path: str | Path) -> Path:
        """Resolve a path given in the study (relative to the study file's folder).

        For the study copy in a run folder, an input file the run kept (``DIR/inputs``)
        resolves to that copy: it holds the content the run used, also after the folder
        was moved or sent elsewhere.
        """
        p = self.original_path(path)
        kept = (self.copies or {}).get(str(p))
        if kept is not None and Path(kept).is_file():
            return Path(kept)
        return p

    def original_path(self, path: str | Path) -> Path:
        """Where a path given in the study points, ignoring kept copies."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else self.base_dir / p

    def input_files(self, *sections: str) -> dict[str, Path]:
        """Every input file the study names, by dotted key (``{"frf.file": Path}``).

        Parameters
        ----------
        *sections : str
            Tables to look in; default: all.

        Returns
        -------
        dict
            Dotted key -> resolved path, for every file-valued key that is set (keys whose
            check is a file path, in nested tables and arrays of tables too).
        """
        out: dict[str, Path] = {}
        for name in sections or tuple(_SECTIONS):
            _collect_files(getattr(self, name), name, self.resolve, out)
        return out

    def original_input_files(self) -> dict[str, Path]:
        """:meth:`input_files` as the study names them, ignoring a run folder's kept
        copies (:meth:`original_path`)."""
        out: dict[str, Path] = {}
        for name in _SECTIONS:
            _collect_files(getattr(self, name), name, self.original_path, out)
        return out

    @property
    def hil_duration_s(self) -> float:
        return self.hil.duration_s if self.hil.duration_s is not None else self.cosim.duration_s

    @property
    def hil_rate_hz(self) -> float:
        """Wall-clock HIL tick rate: ``hil.rate_hz``, else the target's ``deploy.fs_hz``."""
        return self.hil.rate_hz if self.hil.rate_hz is not None else self.deploy.fs_hz

    def deploy_max_error(self) -> float:
        """The plausibility limit of the controller errors (``deploy.max_error``, m).

        Default: 10 x the larger of the reference move and 1 mm. The error of a loop that
        follows its scenario never exceeds the move by much (a saturating move starts with
        an error of at most the move); ten times it cannot come from the scenario, only from
        a wild sample or a broken sensor. The 1 mm floor covers disturbance-only studies.
        """
        if self.deploy.max_error is not None:
            return float(self.deploy.max_error)
        return 10.0 * max(abs(float(self.cosim.move_m)), 1e-3)

    # -- content and hashing ---------------------------------------------------------------
    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The normalized content as plain JSON-compatible data (lists, dicts, None)."""
        return {name: _plain(getattr(self, name)) for name in _SECTIONS}

    def hash(self) -> str:
        """SHA-256 (hex) of the normalized content: stable across formatting and key order."""
        return self.section_hash(*_SECTIONS)

    def section_hash(self, *sections: str) -> str:
        """SHA-256 (hex) of the normalized content of the named tables only.

        Stage caches use it, e.g. the FRF depends on ``section_hash("plant", "frf")``.
        """
        unknown = [s for s in sections if s not in _SECTIONS]
        if unknown:
            raise StudyError(
                f"unknown study table(s) {unknown}; valid tables: {', '.join(_SECTIONS)}"
            )
        content = self.to_dict()
        payload = {s: content[s] for s in sections}
        text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()

    def replace(self, values: Mapping[str, Any]) -> Study:
        """A new, re-validated study with dotted keys replaced, e.g. ``{"design.fbw_hz": 2.0}``."""
        data = self.to_dict()
        for dotted, value in values.items():
            table, _, key = dotted.partition(".")
            if table not in data or not key or "." in key:
                raise StudyError(
                    f"cannot replace {dotted!r}: use 'table.key' with a table among "
                    + ", ".join(_SECTIONS)
                )
            data[table][key] = _plain(value)
        return study_from_dict(_drop_none(data), source=self.source, base=self.base)


def _collect_files(obj: Any, path: str, resolve, out: dict[str, Path]) -> None:
    if obj is None or not dataclasses.is_dataclass(obj):
        return
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        value = getattr(obj, f.name)
        key = _dotted(path, f.name)
        if isinstance(check, _FilePath) and value is not None:
            out[key] = resolve(value)
        elif isinstance(check, _Table):
            _collect_files(value, key, resolve, out)
        elif isinstance(check, _TableArray):
            for i, item in enumerate(value or ()):
                _collect_files(item, f"{key}[{i}]", resolve, out)


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [_plain(v) for v in obj]
    return obj


def _drop_none(obj: Any) -> Any:
    """TOML has no null: drop None values so that a dict round-trips through the loader."""
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


# ----------------------------------------------------------------------------------------
# loading
# ----------------------------------------------------------------------------------------
def study_from_dict(data: Mapping[str, Any], source: str | None = None,
                    base: str | None = None, copies: Mapping[str, str] | None = None) -> Study:
    """Validate parsed TOML content and build a :class:`Study`.

    Parameters
    ----------
    data : mapping
        The parsed TOML document (tables as dicts).
    source : str, optional
        File name used in error messages and to resolve relative paths.
    base : str, optional
        Folder that relative paths are resolved against instead of the folder of
        ``source`` (the study copy in a run folder resolves against the original's).
    copies : mapping, optional
        Input files kept by a run folder: original resolved path -> kept copy (see
        :meth:`Study.resolve`).

    Raises
    ------
    StudyError
        Listing every problem found; ``exc.problems`` holds them one by one.
    """
    errors: list[str] = []
    if not isinstance(data, Mapping):
        raise StudyError(f"{source or '<study>'}: expected a TOML document (a table)")
    for key, value in data.items():
        if key not in _SECTIONS:
            close = difflib.get_close_matches(key, list(_SECTIONS), n=1)
            hint = f' (did you mean "[{close[0]}]"?)' if close else ""
            errors.append(
                f"unknown table or key {key!r}{hint}; valid tables: "
                + ", ".join(f"[{s}]" for s in _SECTIONS)
            )
        elif not isinstance(value, dict):
            errors.append(f"{key} = {_show(value)}: expected a table [{key}]")
    for name in _REQUIRED_SECTIONS:
        if name not in data:
            errors.append(f"table [{name}] is required")
    built: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        raw = data.get(name, {})
        if isinstance(raw, dict) and (name in data or name not in _REQUIRED_SECTIONS):
            built[name] = _build(cls, raw, name, errors)
    if not errors:
        errors.extend(_cross_checks(built))
    if errors:
        _raise(errors, source)
    study = _finish(built, source, base, copies)
    errors.extend(_environment_checks(study))
    if errors:
        _raise(errors, source)
    return study


def _finish(built: dict[str, Any], source: str | None, base: str | None,
            copies: Mapping[str, str] | None = None) -> Study:
    info: StudyInfo = built["study"]
    if not info.name:
        stem = Path(source).stem if source else "study"
        name = stem if _NAME_RE.match(stem) else "study"
        info = dataclasses.replace(info, name=name)
    plant: PlantSpec = built["plant"]
    plant = cases.get_case(plant.kind).normalize_spec(plant)
    return Study(**{**built, "study": info, "plant": plant}, source=source, base=base,
                 copies=dict(copies) if copies else None)


def _cross_checks(b: dict[str, Any]) -> list[str]:
    """Checks that involve more than one table."""
    errs = list(cases.get_case(b["plant"].kind).check_tables(b))
    design: DesignSpec = b["design"]
    deploy: DeploySpec = b["deploy"]
    nyquist = deploy.fs_hz / 2
    if not design.fbw_hz < nyquist:
        errs.append(
            f"design.fbw_hz = {design.fbw_hz:g}: expected a bandwidth below the Nyquist "
            f"frequency deploy.fs_hz / 2 = {nyquist:g} Hz"
        )
    errs.extend(_verify_checks(b))
    return errs


def _verify_checks(b: dict[str, Any]) -> list[str]:
    """[verify] keys that depend on other tables."""
    v: VerifySpec = b["verify"]
    errs = []
    duration = b["cosim"].duration_s
    if v.settle_after_s is not None and not v.settle_after_s < duration:
        errs.append(f"verify.settle_after_s = {v.settle_after_s:g}: expected a time before "
                    f"the end of the scenario, cosim.duration_s = {duration:g} s")
    nyquist = b["deploy"].fs_hz / 2
    if v.freqresp_error_up_to_hz is not None and not v.freqresp_error_up_to_hz < nyquist:
        errs.append(f"verify.freqresp_error_up_to_hz = {v.freqresp_error_up_to_hz:g}: expected "
                    f"a frequency below the Nyquist frequency deploy.fs_hz / 2 = {nyquist:g} Hz")
    return errs


def deploy_name_problem(name: str) -> str | None:
    """What is wrong with ``name`` as the generated controller's name, or None.

    The name prefixes every C identifier of the generated code and is the FMU's model
    identifier (also the file name of its binary): a C identifier, no C keyword, not a name
    C reserves (leading underscore), no ``fmi`` prefix (the FMI standard's functions and
    types: ``fmi2...``, ``fmi3...``), no Windows device name, and short enough that every
    generated identifier keeps within C's 63 significant characters.
    """
    fix = "; choose another deploy.name"
    if not _C_IDENT_RE.match(name):
        return "a C identifier (letters, digits, '_', not starting with a digit)"
    if name in C_KEYWORDS:
        return f"a name that is not a C keyword ({name!r} is one){fix}"
    if name.startswith("_"):
        return f"a name without a leading underscore (reserved in C){fix}"
    if name.lower().startswith("fmi"):
        return (f"a name without the prefix 'fmi' (reserved for the FMI standard's functions "
                f"and types, fmi2.../fmi3...){fix}")
    if name.lower() in _WINDOWS_DEVICES:
        return f"a name that is not a Windows device name (the FMU binary is named after it){fix}"
    if len(name) > MAX_DEPLOY_NAME:
        return (f"a name of at most {MAX_DEPLOY_NAME} characters, got {len(name)} (C keeps "
                f"{C_SIGNIFICANT_CHARS} significant characters, and the generated identifiers "
                f"append up to {DEPLOY_NAME_SUFFIX})")
    return None


def check_samples(duration_s: float, rate_hz: float, key: str) -> None:
    """Refuse a simulated duration whose number of samples exceeds :data:`MAX_SAMPLES`.

    Raises
    ------
    StudyError
        Naming ``key`` and the largest duration allowed at ``rate_hz``.
    """
    problem = _samples_problem(duration_s, rate_hz)
    if problem:
        raise StudyError(f"{key} = {duration_s:g}: {problem}")


def _samples_problem(duration_s: float, rate_hz: float) -> str | None:
    n = duration_s * rate_hz
    if not math.isfinite(n) or n > MAX_SAMPLES:
        return (f"expected at most {MAX_SAMPLES:.0e} samples at {rate_hz:g} Hz, i.e. a duration "
                f"<= {MAX_SAMPLES / rate_hz:g} s (every sample of every signal is kept in "
                f"memory)")
    return None


def _environment_checks(study: Study) -> list[str]:
    """Checks that need the input files or the plant's dimensions.

    The files first (present, regular, readable, not too large); then the plant case reads
    them (:meth:`rcrid.cases.PlantCase.validate`: matrices, FMU, FRF units, C_exp size and
    stability), and the channel and grid checks use its dimensions.
    """
    errs: list[str] = _file_checks(study)
    if errs:
        return errs
    if study.frf.source == "file":  # an unreadable or too long FRF file: before any parsing
        got = _file_grid(study.resolve(study.frf.file))
        if isinstance(got, str):
            return [f"frf.file = {_show(study.frf.file)}: {got}"]
    case = cases.case_for(study)
    try:
        case.validate()
        dims = case.loop_dims(), case.frf_dims()
    except (InputError, StabilityError) as exc:
        return [str(exc)]
    errs.extend(_channel_checks(study, case, dims[0]))
    errs.extend(_duration_checks(study))
    if not errs:
        errs.extend(_grid_checks(study, dims[1]))
    return errs


def _file_checks(study: Study) -> list[str]:
    import os
    import stat

    errs = []
    limits = {"frf.file": MAX_FRF_FILE_BYTES, "plant.file": MAX_PLANT_FILE_BYTES}
    for key, path in study.input_files().items():
        shown = f"{key} = {_show(_get(study, key))}"
        try:
            st = os.stat(path)
        except FileNotFoundError:
            errs.append(f"{shown}: no such file ({path}); paths are relative to the study "
                        f"file's folder")
            continue
        except OSError as exc:
            errs.append(f"{shown}: cannot read {path}: {exc.strerror or exc}")
            continue
        if stat.S_ISDIR(st.st_mode):
            errs.append(f"{shown}: {path} is a folder; expected a data file")
            continue
        if not stat.S_ISREG(st.st_mode):
            errs.append(f"{shown}: {path} is not a regular file (a device, pipe or socket); "
                        f"expected a data file")
            continue
        limit = limits.get(key, MAX_FRF_FILE_BYTES)
        if st.st_size > limit:
            errs.append(f"{shown}: {path} has {st.st_size / 2**20:.1f} MiB; at most "
                        f"{limit / 2**20:g} MiB are read (the file is read whole into memory)")
            continue
        if not os.access(path, os.R_OK):
            errs.append(f"{shown}: {path} is not readable")
    return errs


def _get(study: Study, dotted: str) -> Any:
    table, _, key = dotted.partition(".")
    return getattr(getattr(study, table), key)


def _channel_checks(study: Study, case, dims: tuple[int, int, int]) -> list[str]:
    n_ref, n_in, n_out = dims
    errs = []
    cs = study.cosim
    what = "design.block" if case.has_block and study.design.block else \
        f'the {n_ref} controlled output(s) of kind = "{study.plant.kind}"'
    if cs.move_channel >= n_ref:
        errs.append(f"cosim.move_channel = {cs.move_channel}: expected a channel in "
                    f"0..{n_ref - 1} ({what})")
    for i, d in enumerate(cs.disturbances):
        n = n_in if d.kind == "input_step" else n_out
        side = "inputs" if d.kind == "input_step" else "outputs"
        if d.channel >= n:
            errs.append(f"cosim.disturbances[{i}].channel = {d.channel}: expected a channel in "
                        f"0..{n - 1} (the {n} plant {side} of kind = \"{study.plant.kind}\")")
    return errs


def _duration_checks(study: Study) -> list[str]:
    fs = study.deploy.fs_hz
    errs = []
    p = _samples_problem(study.cosim.duration_s, fs)
    if p:
        errs.append(f"cosim.duration_s = {study.cosim.duration_s:g}: {p}")
    h = study.hil
    # lock-step ticks at fs; wall-clock at hil.rate_hz (default fs); the plant steps at fs
    rate = study.hil_rate_hz if h.mode == "wallclock" else fs
    key = "hil.duration_s" if h.duration_s is not None else "cosim.duration_s (the HIL length)"
    p = _samples_problem(study.hil_duration_s, max(rate, fs))
    if p:
        errs.append(f"{key} = {study.hil_duration_s:g}: {p}")
    if study.frf.source == "experiment":
        ex = study.frf.experiment
        period = ex.period_s if ex.period_s is not None else 1.0 / study.frf.f_min_hz
        length = period * (ex.periods + ex.transient_periods)
        p = _samples_problem(length, fs)
        if p:
            errs.append(f"frf.experiment.periods = {ex.periods}: the experiment lasts "
                        f"{length:g} s ((periods + transient_periods) x period); {p}")
    return errs


_GRID_CACHE: dict[tuple, tuple[float, float, int, tuple[int, int]] | str] = {}


def _file_grid(path: Path) -> tuple[float, float, int, tuple[int, int]] | str:
    """(f_min, f_max, n_lines, (ny, nu)) of an FRF file, or the reason it cannot be read."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _GRID_CACHE:
        from rcrid.errors import RcridError
        from rcrid.frf import load_frf

        n = _count_lines(path)
        if n is not None and n > MAX_FRF_POINTS:
            return (f"more than {MAX_FRF_POINTS} lines; at most {MAX_FRF_POINTS} are "
                    f"identified (dense least-squares fits); decimate the data")
        try:
            frf = load_frf(path)
            _GRID_CACHE[key] = (float(frf.f_hz[0]), float(frf.f_hz[-1]), int(frf.f_hz.size),
                                (int(frf.ny), int(frf.nu)))
        except (RcridError, OSError, ValueError, MemoryError) as exc:
            _GRID_CACHE[key] = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if len(_GRID_CACHE) > 32:
            _GRID_CACHE.pop(next(iter(_GRID_CACHE)))
    return _GRID_CACHE[key]


def _count_lines(path: Path) -> int | None:
    """Number of frequency lines of an FRF file without parsing it (None: not known).

    CSV: data rows, counted in blocks and only up to just past the limit; npz: the length
    of ``f_hz`` from its array header. Either way the file is not read into memory.
    """
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            rows = 0
            with open(path, "rb") as fh:
                while block := fh.read(1 << 20):
                    rows += block.count(b"\n")
                    if rows > MAX_FRF_POINTS + 2:
                        break
            return max(rows - 1, 0)  # the header row
        if suffix == ".npz":
            import zipfile

            import numpy as np

            with zipfile.ZipFile(path) as z, z.open("f_hz.npy") as fh:
                fmt = np.lib.format
                major, _ = fmt.read_magic(fh)
                read = fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0
                shape, _, _ = read(fh)
            return int(shape[0]) if len(shape) >= 1 else None
    except Exception:  # not countable here: the reader reports what is wrong
        return None
    return None


def _grid_checks(study: Study, want: tuple[int, int]) -> list[str]:
    """f_BW against the FRF grid: the identification needs the FRF at 0.85 f_BW (the
    crossover of C_exp, Table 7.1) and at f_BW (the loop-shaping weights (7.5)-(7.6));
    the FRF is interpolated there and never extrapolated."""
    fr, fbw = study.frf, study.design.fbw_hz
    if fr.source == "file":
        got = _file_grid(study.resolve(fr.file))
        if isinstance(got, str):
            return [f"frf.file = {_show(fr.file)}: {got}"]
        lo, hi, n, dims = got
        where = f"the grid of frf.file {lo:g}..{hi:g} Hz"
        errs = []
        if n > MAX_FRF_POINTS:
            errs.append(f"frf.file = {_show(fr.file)}: {n} lines; at most {MAX_FRF_POINTS} "
                        f"are identified (dense least-squares fits); decimate the data")
        if dims != want:
            errs.append(f"frf.file = {_show(fr.file)}: a {dims[0]}x{dims[1]} FRF; kind = "
                        f'"{study.plant.kind}" needs {want[0]}x{want[1]} (outputs x inputs)')
        if errs:
            return errs
    elif fr.source == "experiment":
        ex = fr.experiment
        period = ex.period_s if ex.period_s is not None else 1.0 / fr.f_min_hz
        df = 1.0 / period
        lo = max(math.ceil(fr.f_min_hz / df - 1e-9), 1) * df
        hi = math.floor(fr.f_max_hz / df + 1e-9) * df
        nyq = study.deploy.fs_hz / 2
        if not fr.f_max_hz < nyq:
            return [f"frf.f_max_hz = {fr.f_max_hz:g}: expected a frequency below the Nyquist "
                    f"frequency deploy.fs_hz / 2 = {nyq:g} Hz (the experiment samples at fs)"]
        where = f"the excited lines {lo:g}..{hi:g} Hz (frf.f_min_hz, frf.f_max_hz, period)"
    else:
        lo, hi = fr.f_min_hz, fr.f_max_hz
        where = f"the FRF grid frf.f_min_hz..frf.f_max_hz = {lo:g}..{hi:g} Hz"
    tol = 1e-12
    if 0.85 * fbw < lo * (1 - tol) or fbw > hi * (1 + tol):
        return [f"design.fbw_hz = {fbw:g}: expected a bandwidth with 0.85 f_BW and f_BW "
                f"inside {where}, i.e. {lo / 0.85:.6g} <= f_BW <= {hi:.6g} Hz (C_exp crosses "
                f"over at 0.85 f_BW and the weights are set at f_BW from the FRF, never "
                f"extrapolated); change design.fbw_hz or the grid"]
    return []


def _raise(errors: list[str], source: str | None):
    where = f"{source}: " if source else ""
    if len(errors) == 1:
        msg = f"{where}{errors[0]}"
    else:
        msg = f"{where}{len(errors)} problems: " + "; ".join(errors)
    exc = StudyError(msg)
    exc.problems = list(errors)
    raise exc


def loads_study(text: str, source: str | None = None, base: str | None = None,
                copies: Mapping[str, str] | None = None) -> Study:
    """Parse and validate a study from TOML text (see :func:`study_from_dict`)."""
    if text.startswith("\ufeff"):  # a UTF-8 byte-order mark (some editors write one)
        text = text[1:]
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{source or '<study>'}: not valid TOML: {exc}") from exc
    return study_from_dict(data, source=source, base=base, copies=copies)


def _run_folder_context(p: Path) -> tuple[str | None, dict[str, str] | None]:
    """For the ``study.toml`` copy in a run folder: the folder its relative paths meant, and
    the input files the run kept (original resolved path -> copy in the folder).

    A run folder records both in ``manifest.json`` (``study.base_dir``, else the folder of
    ``study.path``; ``study.input_copies``); ``(None, None)`` for any other file.
    """
    if p.name != "study.toml":
        return None, None
    try:
        doc = json.loads((p.parent / "manifest.json").read_text(encoding="utf-8"))
        info = doc["study"]
        base = info.get("base_dir") or (str(Path(info["path"]).parent) if info.get("path")
                                         else None)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None, None
    copies: dict[str, str] = {}
    kept = info.get("input_copies")
    if isinstance(kept, dict):
        for entry in kept.values():
            if isinstance(entry, dict) and isinstance(entry.get("original"), str) and \
                    isinstance(entry.get("copy"), str) and not Path(entry["copy"]).is_absolute():
                copies[entry["original"]] = str(p.parent / entry["copy"])
    return (base if isinstance(base, str) and base else None), (copies or None)


def load_study(path: str | Path) -> Study:
    """Read and validate a study file.

    Parameters
    ----------
    path : str or Path
        A ``.toml`` file, or the name of a shipped study (see :func:`find_study`).

    Raises
    ------
    StudyError
        The file is missing, unreadable, not TOML, or does not match the schema.

    Notes
    -----
    Relative paths in the study resolve against the study file's folder; for the copy of
    a study in a run folder (``DIR/study.toml``), against the folder of the original study
    (recorded in ``DIR/manifest.json``), except for the input files the run kept in
    ``DIR/inputs``, which resolve to those copies.

    The file is read with :mod:`tomllib` and validated completely on load:

    * an unknown table or key is an error that lists the valid keys (and suggests the closest);
    * a value of the wrong type or out of range is an error that names the dotted key path
      (``design.alpha``) and the expected value;
    * all problems of a file are reported together in one :class:`~rcrid.errors.StudyError`,
      whose ``problems`` attribute holds them one by one.

    :meth:`Study.hash` is a stable SHA-256 of the normalized content (defaults included, key
    order and formatting irrelevant), used to tag run folders and to cache stages;
    :meth:`Study.section_hash` hashes a subset of the tables.

    Examples
    --------
    >>> from rcrid.study import load_study
    >>> s = load_study("studies/three_mass_3p5hz.toml")     # doctest: +SKIP
    >>> s.design.fbw_hz, s.deploy.fs_hz                     # doctest: +SKIP
    (3.5, 10000.0)
    """
    p = find_study(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise StudyError(f"cannot read study file {str(p)!r}: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{p}: not UTF-8 text (byte {exc.start})") from exc
    base, copies = _run_folder_context(p)
    return loads_study(text, source=str(p), base=base, copies=copies)


def shipped_studies() -> dict[str, Path]:
    """The studies installed with rcrid (package ``rcrid.studies``), by name."""
    out: dict[str, Path] = {}
    try:
        root = resources.files("rcrid.studies")
    except ModuleNotFoundError:  # pragma: no cover - broken installation
        return out
    for entry in root.iterdir():
        if entry.name.endswith(".toml"):
            out[entry.name[: -len(".toml")]] = Path(str(entry))
    return dict(sorted(out.items()))


def find_study(name_or_path: str | Path) -> Path:
    """Locate a study: an existing file path, or the name of a shipped study.

    Raises
    ------
    StudyError
        Neither a file nor a shipped study name; the message lists the shipped ones.
    """
    p = Path(name_or_path).expanduser()
    if p.is_file():
        return p
    if p.exists():
        raise StudyError(f"study path {str(p)!r} is not a file")
    shipped = shipped_studies()
    if len(p.parts) == 1 or p.parent.name == "studies":
        key = p.stem if p.suffix == ".toml" else p.name
        if key in shipped:
            return shipped[key]
    names = ", ".join(shipped) or "none installed"
    raise StudyError(f"study file not found: {str(p)!r} (shipped studies: {names})")


def schema_reference() -> str:
    """Human-readable reference of every table and key, with defaults and expected values."""
    lines = []

    def emit(cls: type, prefix: str):
        summary = re.sub(r"^``\[+[\w.]+\]+``:\s*", "", cls.__doc__.strip().splitlines()[0])
        lines.append(f"[{prefix}]  {summary}")
        nested = []
        for f in dataclasses.fields(cls):
            if "check" not in f.metadata:
                continue
            check = f.metadata["check"]
            if isinstance(check, _Table):
                nested.append((check.cls, f"{prefix}.{f.name}"))
                continue
            if isinstance(check, _TableArray):
                nested.append((check.cls, f"[{prefix}.{f.name}]"))
                continue
            if f.default is dataclasses.MISSING:
                default = "required"
            elif f.default is None:
                default = "optional"
            else:
                default = "default " + json.dumps(_plain(f.default))
            lines.append(f"  {f.name:<22} {default}; {check.expected}")
            if f.metadata.get("doc"):
                lines.append(f"  {'':<22} {f.metadata['doc']}")
        lines.append("")
        for sub, sub_prefix in nested:
            emit(sub, sub_prefix)

    for name, cls in _SECTIONS.items():
        emit(cls, name)
    return "\n".join(lines).rstrip() + "\n"
