"""Study files: the TOML description of one rcrid study, with defaults and validation.

A study file names the plant, where its FRF comes from, the design targets, the synthesis
settings, the deployment target and the verification scenarios. It is read with
:mod:`tomllib` and validated completely on load:

* an unknown table or key is an error that lists the valid keys (and suggests the closest);
* a value of the wrong type or out of range is an error that names the dotted key path
  (``design.alpha``) and the expected value;
* all problems of a file are reported together in one :class:`~rcrid.errors.StudyError`,
  whose ``problems`` attribute holds them one by one.

The result is an immutable :class:`Study` made of frozen dataclasses, one per table, with
every default filled in. :meth:`Study.hash` is a stable SHA-256 of the normalized content
(defaults included, key order and formatting irrelevant), used to tag run folders and to
cache stages; :meth:`Study.section_hash` hashes a subset of the tables.

The full key reference is the ``SCHEMA`` text produced by :func:`schema_reference`
(``rcrid study --schema`` prints it) and the short table in README.md.

Examples
--------
>>> from rcrid.study import load_study
>>> s = load_study("studies/three_mass_3p5hz.toml")     # doctest: +SKIP
>>> s.design.fbw_hz, s.deploy.fs_hz                     # doctest: +SKIP
(3.5, 10000.0)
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

from rcrid.errors import StudyError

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
    "PLANT_KINDS",
    "RETICLE_DOFS",
]

#: plant kinds known to rcrid (see :mod:`rcrid.plants`)
PLANT_KINDS = ("three_mass", "two_mass", "reticle_stage")
#: rigid-body degrees of freedom of the reticle stage, in the order of the decoupled plant
RETICLE_DOFS = ("x", "y", "z", "Rx", "Ry", "Rz")
#: damping settings of the two-mass plant
TWO_MASS_SETTINGS = ("proportional", "general")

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


@dataclass(frozen=True, kw_only=True)
class PlantSpec:
    """``[plant]``: which plant the study designs for."""

    kind: str = _opt(
        _Enum(*PLANT_KINDS),
        doc="three_mass (SISO), two_mass (2x2) or reticle_stage (MIMO, 14x14)",
    )
    file: str | None = _opt(
        _Str(what="a file path (relative to the study file)", allow_empty=False),
        default=None,
        doc="plant data file (TOML, see fmus/); default: the shipped data of `kind`",
    )
    setting: str | None = _opt(
        _Str(what="a string", allow_empty=False),
        default=None,
        doc='two_mass only: "proportional" or "general" damping (default "general")',
    )

    def _check(self):
        if self.kind == "two_mass":
            if self.setting is not None and self.setting not in TWO_MASS_SETTINGS:
                yield "setting", 'one of "proportional", "general" for kind = "two_mass"'
        elif self.setting is not None:
            yield "setting", f'no setting for kind = "{self.kind}" (only two_mass has settings)'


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
        _Str(what="a file path (relative to the study file)", allow_empty=False),
        default=None,
        doc="FRF file (.npz, .csv or .mat) for source = \"file\"",
    )
    f_min_hz: float = _opt(_Float(gt=0, unit="Hz"), default=0.01, doc="lowest grid frequency")
    f_max_hz: float = _opt(_Float(gt=0, unit="Hz"), default=1000.0, doc="highest grid frequency")
    n_points: int = _opt(
        _Int(ge=2),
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
        _Int(ge=0, le=10), default=1, doc="computational delay of the target, in samples"
    )
    name: str = _opt(
        _Str(_C_IDENT_RE, "a C identifier (letters, digits, '_', not starting with a digit)"),
        default="ctrl",
        doc="name of the generated controller (C prefix, FMU model name)",
    )

    def _check(self):
        if not self.u_max > self.u_min:
            yield "u_max", f"a number > u_min = {self.u_min:g}"
        if self.prewarp_hz is not None and not self.prewarp_hz < self.fs_hz / 2:
            yield "prewarp_hz", f"a frequency below the Nyquist frequency {self.fs_hz / 2:g} Hz"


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
        doc="lower limit of 1/||S||_inf (the distance of the Nyquist curve to -1; MIMO: "
        "the smaller of output and input sensitivity); robustness to unmodelled dynamics",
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
        doc="half-width of the settling band of max_settling_time_s (required with it)",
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

    def _check(self):
        if self.max_settling_time_s is not None and self.settle_band_m is None:
            yield "settle_band_m", "a band in m, required with max_settling_time_s"


_SECTIONS: dict[str, type] = {
    "study": StudyInfo,
    "plant": PlantSpec,
    "frf": FRFSpec,
    "design": DesignSpec,
    "synthesis": SynthesisSpec,
    "deploy": DeploySpec,
    "cosim": CosimSpec,
    "hil": HILSpec,
    "verify": VerifySpec,
}
#: tables that must be present in every study file
_REQUIRED_SECTIONS = ("plant", "design")


@dataclass(frozen=True)
class Study:
    """A validated study: one attribute per TOML table, every default filled in.

    Attributes
    ----------
    study, plant, frf, design, synthesis, deploy, cosim, hil, verify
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
    verify: VerifySpec = field(default_factory=VerifySpec)
    source: str | None = field(default=None, compare=False)

    # -- derived values --------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.study.name

    @property
    def base_dir(self) -> Path:
        """Folder that relative paths in the study are resolved against."""
        return Path(self.source).resolve().parent if self.source else Path.cwd()

    def resolve(self, path: str | Path) -> Path:
        """Resolve a path given in the study (relative to the study file's folder)."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else self.base_dir / p

    @property
    def hil_duration_s(self) -> float:
        return self.hil.duration_s if self.hil.duration_s is not None else self.cosim.duration_s

    @property
    def hil_rate_hz(self) -> float:
        """Wall-clock HIL tick rate: ``hil.rate_hz``, else the target's ``deploy.fs_hz``."""
        return self.hil.rate_hz if self.hil.rate_hz is not None else self.deploy.fs_hz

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
        return study_from_dict(_drop_none(data), source=self.source)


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
def study_from_dict(data: Mapping[str, Any], source: str | None = None) -> Study:
    """Validate parsed TOML content and build a :class:`Study`.

    Parameters
    ----------
    data : mapping
        The parsed TOML document (tables as dicts).
    source : str, optional
        File name used in error messages and to resolve relative paths.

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
    info: StudyInfo = built["study"]
    if not info.name:
        stem = Path(source).stem if source else "study"
        name = stem if _NAME_RE.match(stem) else "study"
        info = dataclasses.replace(info, name=name)
    plant: PlantSpec = built["plant"]
    if plant.kind == "two_mass" and plant.setting is None:
        plant = dataclasses.replace(plant, setting="general")
    built.update(study=info, plant=plant)
    return Study(**built, source=source)


def _cross_checks(b: dict[str, Any]) -> list[str]:
    """Checks that involve more than one table."""
    errs = []
    kind = b["plant"].kind
    design: DesignSpec = b["design"]
    deploy: DeploySpec = b["deploy"]
    if design.block and kind != "reticle_stage":
        errs.append(
            f"design.block = {_show(design.block)}: expected an empty list for kind = "
            f'"{kind}" (a reduced block applies to the reticle_stage only)'
        )
    if design.pcc_indices and kind == "three_mass":
        errs.append(
            'design.pcc_indices: expected none for the SISO kind = "three_mass" '
            "(its p.c.c. index equals n_x)"
        )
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


def _raise(errors: list[str], source: str | None):
    where = f"{source}: " if source else ""
    if len(errors) == 1:
        msg = f"{where}{errors[0]}"
    else:
        msg = f"{where}{len(errors)} problems: " + "; ".join(errors)
    exc = StudyError(msg)
    exc.problems = list(errors)
    raise exc


def loads_study(text: str, source: str | None = None) -> Study:
    """Parse and validate a study from TOML text (see :func:`study_from_dict`)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{source or '<study>'}: not valid TOML: {exc}") from exc
    return study_from_dict(data, source=source)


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
    return loads_study(text, source=str(p))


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
