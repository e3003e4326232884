"""Common FMU builder: render, compile and zip FMI 2.0 / 3.0 co-simulation FMUs.

Every FMU rcrid builds is the fixed FMI layer of ``templates/fmi`` (copied unchanged), a
generated ``config.h`` and ``model.c``, and optional extra sources; :func:`build_fmu`
compiles them with :data:`CFLAGS` against the FMI headers shipped with fmpy and zips the
FMU. The layer's rules (time base, ``doStep``, call sequences, FMU state) are specified in
``docs/fmus.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.resources
import os
import re
import shutil
import subprocess
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import jinja2

from rcrid import __version__
from rcrid.errors import CodegenError, InputError

__all__ = [
    "FmuVariable",
    "FmuSpec",
    "UNITS",
    "CFLAGS",
    "fmi_headers_dir",
    "template_dir",
    "render_template",
    "c_double",
    "build_fmu",
    "build_fmus",
    "number_variables",
    "fmu_filename",
]

#: compiler flags used for every FMU binary (every warning is an error)
#: ``-fvisibility=hidden``: only the ``fmi2*``/``fmi3*`` entry points (declared with
#: FMI2_Export/FMI3_Export) are exported, so two FMUs loaded with RTLD_GLOBAL cannot bind
#: each other's internal functions
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-shared", "-fPIC",
          "-fvisibility=hidden"]

#: SI base-unit exponents of the units rcrid FMUs use
UNITS: dict[str, dict[str, int]] = {
    "s": {"s": 1},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/V": {"m": -1, "s": 1, "A": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
}

_FIXED_LAYER = {2: ["fmi2Functions.c", "fmiCommon.c"], 3: ["fmi3Functions.c", "fmiCommon.c"]}
_PLATFORM_DIR = {2: "linux64", 3: "x86_64-linux"}
_KINDS = {"parameter": "KIND_PARAMETER", "input": "KIND_INPUT", "output": "KIND_OUTPUT",
          "independent": "KIND_INDEPENDENT"}
_CTYPES = {"Float64": "TYPE_FLOAT64", "Int32": "TYPE_INT32"}
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass
class FmuVariable:
    """One scalar FMU variable.

    Parameters
    ----------
    name : str
        Variable name (a C identifier; also used for ``VR_<name>`` in ``config.h``).
    type : {"Float64", "Int32"}
        FMI 3 type name; FMI 2 uses Real / Integer.
    causality : {"input", "output", "parameter", "independent"}
    variability : {"continuous", "discrete", "fixed", "tunable"}
    unit : str or None
        Key of :data:`UNITS`, or None.
    start : float or int or None
        Start value (required for inputs and parameters).
    description : str
    expr : str
        C lvalue/rvalue of the variable inside ``model.c`` (e.g. ``d->u[3]``).
    check : str
        Optional C condition on ``value`` that a set must satisfy.
    check_text : str
        Human-readable form of ``check`` for the log message.
    also : str
        Optional second C lvalue written on set.
    """

    name: str
    type: str
    causality: str
    variability: str
    unit: str | None = None
    start: float | int | None = None
    description: str = ""
    expr: str = ""
    check: str = ""
    check_text: str = ""
    also: str = ""
    vr: int = -1
    index: int = -1

    @property
    def initial(self) -> str | None:
        if self.causality == "output":
            return "calculated"
        if self.causality == "parameter":
            return "exact"
        return None

    @property
    def c_name(self) -> str:
        return self.name

    @property
    def c_type(self) -> str:
        return _CTYPES[self.type]

    @property
    def c_kind(self) -> str:
        return _KINDS[self.causality]

    @property
    def start_repr(self) -> str:
        if self.type == "Int32":
            return str(int(self.start))
        return repr(float(self.start))


@dataclass
class FmuSpec:
    """Everything :func:`build_fmu` needs for one FMU (both FMI versions).

    Parameters
    ----------
    model_identifier : str
        C identifier; name of the shared library and of the ``.fmu`` stem.
    model_name, description : str
    step : float
        Internal step h in s (fixed at build time).
    max_steps_per_dostep : int
        0: any positive multiple of h per doStep; 1: exactly h (controller FMUs).
    variables : list of FmuVariable
        Without ``time``; value references are assigned in order from 1 (0 is ``time``).
    data_fields : list of str
        C declarations of the ``ModelData`` struct members (no pointers).
    model_c : str
        Rendered ``model.c``.
    extra_sources : dict
        File name -> text of additional ``.c``/``.h`` files (e.g. the controller core).
    includes : list of str
        Headers included by ``config.h`` (e.g. the controller core header).
    stop_time : float
        DefaultExperiment stopTime in s.
    feedthrough : dict
        Output name -> input names it depends on directly (at the same communication
        point); declared as the output's ``dependencies``. Outputs not listed depend on no
        input directly (``dependencies=""``).
    """

    model_identifier: str
    model_name: str
    description: str
    step: float
    variables: list[FmuVariable]
    data_fields: list[str]
    model_c: str
    max_steps_per_dostep: int = 0
    extra_sources: dict[str, str] = field(default_factory=dict)
    includes: list[str] = field(default_factory=list)
    stop_time: float = 1.0
    feedthrough: dict[str, list[str]] = field(default_factory=dict)

    def __post_init__(self):
        if not _NAME_RE.match(self.model_identifier):
            raise InputError(f"model identifier {self.model_identifier!r} is not a C identifier")
        if not (self.step > 0 and self.step < float("inf")):
            raise InputError(f"internal step must be positive and finite, got {self.step!r}")
        time_var = FmuVariable("time", "Float64", "independent", "continuous", unit="s",
                               description="simulation time", expr="")
        seen = set()
        self.all_variables = [time_var, *self.variables]
        for i, v in enumerate(self.all_variables):
            if not _NAME_RE.match(v.name):
                raise InputError(f"FMU variable name {v.name!r} is not a C identifier")
            if v.name in seen:
                raise InputError(f"duplicate FMU variable name {v.name!r}")
            seen.add(v.name)
            if v.type not in _CTYPES or v.causality not in _KINDS:
                raise InputError(f"variable {v.name}: bad type/causality {v.type}/{v.causality}")
            if v.unit is not None and v.unit not in UNITS:
                raise InputError(f"variable {v.name}: unit {v.unit!r} not in codegen.fmu.UNITS")
            if v.causality in ("input", "parameter") and v.start is None:
                raise InputError(f"variable {v.name}: inputs and parameters need a start value")
            v.vr = i
            v.index = i + 1
        by_name = {v.name: v for v in self.all_variables}
        for out, ins in self.feedthrough.items():
            if out not in by_name or by_name[out].causality != "output":
                raise InputError(f"feedthrough: {out!r} is not an output")
            if any(i not in by_name or by_name[i].causality != "input" for i in ins):
                raise InputError(f"feedthrough of {out}: {list(ins)} must all be inputs")
        for v in self.all_variables:
            deps = [by_name[i] for i in self.feedthrough.get(v.name, ())]
            v.dep_index = " ".join(str(d.index) for d in deps)
            v.dep_vr = " ".join(str(d.vr) for d in deps)

    @property
    def token(self) -> str:
        """Instantiation token / GUID: a UUID derived from the generated content."""
        h = hashlib.sha256()
        tdir = template_dir()
        for f in sorted(tdir.iterdir()):  # the fixed layer and templates are part of it
            if f.is_file() and f.suffix in (".c", ".h", ".j2"):
                h.update(f.read_bytes())
        h.update(" ".join(CFLAGS).encode())
        for part in (self.model_identifier, repr(self.step), self.model_c, __version__,
                     repr(self.data_fields), repr(self.includes), repr(self.stop_time),
                     repr(self.max_steps_per_dostep), self.description,
                     repr(sorted(self.feedthrough.items())),
                     *[f"{v.name}:{v.type}:{v.causality}:{v.variability}:{v.unit}:{v.start}:"
                       f"{v.description}" for v in self.all_variables],
                     repr(sorted(self.extra_sources.items()))):
            h.update(part.encode())
        return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def number_variables(variables: list[FmuVariable]) -> list[FmuVariable]:
    """Assign value references 1, 2, ... in order (0 is ``time``); call before rendering
    ``model.c``. :class:`FmuSpec` assigns the same numbers."""
    for i, v in enumerate(variables):
        v.vr = i + 1
        v.index = i + 2
    return variables


def template_dir() -> Path:
    """Directory of the FMI templates (``rcrid.templates/fmi``)."""
    return Path(str(importlib.resources.files("rcrid.templates") / "fmi"))


def fmi_headers_dir() -> Path:
    """Directory of the FMI 2/3 headers shipped with fmpy (``fmpy/c-code``)."""
    import fmpy

    d = Path(os.path.dirname(fmpy.__file__)) / "c-code"
    if not (d / "fmi2Functions.h").is_file() or not (d / "fmi3Functions.h").is_file():
        raise CodegenError(f"FMI headers not found in {d}; is fmpy installed completely?")
    return d


_ENV: jinja2.Environment | None = None


def render_template(template_name: str, **context) -> str:
    """Render ``templates/fmi/<name>`` with StrictUndefined (a missing value is an error)."""
    global _ENV
    if _ENV is None:
        _ENV = jinja2.Environment(
            loader=jinja2.FileSystemLoader(str(template_dir())),
            undefined=jinja2.StrictUndefined,
            keep_trailing_newline=True,
            autoescape=False,
        )
    context.setdefault("version", __version__)
    return _ENV.get_template(template_name).render(**context)


def c_double(x: float) -> str:
    """C literal of a double that round-trips exactly (``repr`` is shortest-exact)."""
    x = float(x)
    if x != x or x in (float("inf"), float("-inf")):
        raise CodegenError(f"cannot emit non-finite coefficient {x!r} into C")
    s = repr(x)
    if "e" not in s and "." not in s:
        s += ".0"
    return s


def fmu_filename(model_identifier: str, fmi_version: int) -> str:
    """File name convention: ``<model_identifier>_fmi2.fmu`` / ``_fmi3.fmu``."""
    return f"{model_identifier}_fmi{fmi_version}.fmu"


def _sources(spec: FmuSpec, fmi_version: int) -> dict[str, str]:
    """All source files of the FMU (name -> text), fixed layer included."""
    tdir = template_dir()
    files = {name: (tdir / name).read_text() for name in [*_FIXED_LAYER[fmi_version], "model.h"]}
    files["config.h"] = render_template(
        "config.h.j2",
        model_name=spec.model_name,
        model_identifier=spec.model_identifier,
        token=spec.token,
        step_repr=c_double(spec.step),
        max_steps=int(spec.max_steps_per_dostep),
        variables=spec.all_variables,
        data_fields=spec.data_fields,
        includes=spec.includes,
    )
    files["model.c"] = spec.model_c
    files.update(spec.extra_sources)
    return files


def _c_files(files: dict[str, str]) -> list[str]:
    return sorted(n for n in files if n.endswith(".c"))


def compile_shared(files: dict[str, str], out_so: Path, *, workdir: Path | None = None,
                   extra_flags: list[str] | None = None) -> None:
    """Compile the given sources into a shared library with :data:`CFLAGS`.

    Raises
    ------
    CodegenError
        If gcc is missing or the compilation fails (the compiler output is included).
    """
    cc = shutil.which(os.environ.get("CC", "gcc"))
    if cc is None:
        raise CodegenError("C compiler not found (set CC or install gcc)")
    with tempfile.TemporaryDirectory(prefix="rcrid-fmu-src-", dir=workdir) as tmp:
        src = Path(tmp)
        for name, text in files.items():
            (src / name).write_text(text)
        cmd = [cc, *CFLAGS, *(extra_flags or []), f"-I{src}", f"-I{fmi_headers_dir()}",
               *[str(src / n) for n in _c_files(files)], "-o", str(out_so), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CodegenError(
                "FMU compilation failed:\n" + " ".join(cmd) + "\n" + proc.stderr[-4000:]
            )


def _up_to_date(path: Path, spec: FmuSpec, fmi_version: int) -> bool:
    """True if ``path`` is an FMU built from exactly this spec (same instantiation token,
    which hashes the generated sources, the fixed layer, the templates and the flags)."""
    if not path.is_file():
        return False
    try:
        with zipfile.ZipFile(path) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
            names = set(z.namelist())
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return False
    key = "guid" if fmi_version == 2 else "instantiationToken"
    so = f"binaries/{_PLATFORM_DIR[fmi_version]}/{spec.model_identifier}.so"
    return (root.get("fmiVersion") == f"{fmi_version}.0" and root.get(key) == spec.token
            and so in names)


def build_fmu(spec: FmuSpec, fmi_version: int, out_path: str | Path, *,
              reuse: bool = True) -> Path:
    """Render, compile and zip one co-simulation FMU.

    Parameters
    ----------
    spec : FmuSpec
    fmi_version : {2, 3}
    out_path : path
        The ``.fmu`` file to write (parent directories are created).
    reuse : bool
        Keep an existing ``out_path`` whose instantiation token equals ``spec.token``
        (content hash of everything that goes into the FMU) instead of recompiling.

    Returns
    -------
    Path
        ``out_path``.
    """
    if fmi_version not in (2, 3):
        raise InputError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with _build_lock(out_path):
        if reuse and _up_to_date(out_path, spec, fmi_version):
            return out_path
        return _build_fmu(spec, fmi_version, out_path)


@contextlib.contextmanager
def _build_lock(out_path: Path):
    """Exclusive lock on building ``out_path``: of two processes (or threads) building the
    same FMU at once, the second waits and then finds the first one's FMU up to date.

    The lock file lives in rcrid's per-user cache folder (``$RCRID_CACHE``, else
    ``$XDG_CACHE_HOME``, else ``~/.cache``; ``rcrid/build-locks/``, beside the compiled
    co-simulation runners), named by a hash of the FMU's absolute path: the output folder
    holds only FMUs and the system temporary directory nothing. Where file locks are not
    available, builds are not serialized; they stay correct (each writes a temporary file
    and renames it into place), only the work is done twice.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    digest = hashlib.sha256(str(out_path.resolve()).encode()).hexdigest()[:32]
    try:
        base = os.environ.get("RCRID_CACHE") or os.environ.get("XDG_CACHE_HOME")
        d = (Path(base) if base else Path.home() / ".cache") / "rcrid" / "build-locks"
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(d / f"{digest}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    except (OSError, RuntimeError):  # no writable cache folder (or no home): no lock
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _build_fmu(spec: FmuSpec, fmi_version: int, out_path: Path) -> Path:
    """The build itself (caller holds the lock of ``out_path``)."""
    files = _sources(spec, fmi_version)
    c_files = _c_files(files)
    ctx = dict(
        model_name=spec.model_name,
        model_identifier=spec.model_identifier,
        token=spec.token,
        description=spec.description,
        timestamp=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        # doStep accepts integer multiples of the internal step only: not a variable
        # communication step size in the sense of FMI (exact fractional steps)
        variable_step=False,
        step_repr=repr(float(spec.step)),
        stop_time=repr(float(spec.stop_time)),
        units=[{"name": u, "base": UNITS[u]}
               for u in sorted({v.unit for v in spec.all_variables if v.unit})],
        variables=spec.all_variables,
        c_sources=c_files,
    )
    md = render_template(f"modelDescription{fmi_version}.xml.j2", **ctx)
    with tempfile.TemporaryDirectory(prefix="rcrid-fmu-") as tmp:
        so = Path(tmp) / f"{spec.model_identifier}.so"
        compile_shared(files, so)
        fd, tmp_name = tempfile.mkstemp(prefix=out_path.name + ".", suffix=".part",
                                        dir=out_path.parent)
        os.close(fd)
        tmp_zip = Path(tmp_name)
        with zipfile.ZipFile(tmp_zip, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", md)
            z.write(so, f"binaries/{_PLATFORM_DIR[fmi_version]}/{spec.model_identifier}.so")
            for name in sorted(files):
                z.writestr(f"sources/{name}", files[name])
            if fmi_version == 3:
                z.writestr("sources/buildDescription.xml",
                           render_template("buildDescription.xml.j2", **ctx))
        os.chmod(tmp_zip, 0o644)
        os.replace(tmp_zip, out_path)
    return out_path


def build_fmus(spec: FmuSpec, out_dir: str | Path, versions=(2, 3), *,
               reuse: bool = True) -> dict[int, Path]:
    """Build the FMU for each FMI version into ``out_dir`` (see :func:`fmu_filename`);
    the versions are compiled concurrently.

    Returns
    -------
    dict
        FMI version -> path of the ``.fmu``.
    """
    out_dir = Path(out_dir)
    versions = tuple(versions)
    with ThreadPoolExecutor(max_workers=max(1, len(versions))) as pool:
        futures = {v: pool.submit(build_fmu, spec, v,
                                  out_dir / fmu_filename(spec.model_identifier, v), reuse=reuse)
                   for v in versions}
        return {v: f.result() for v, f in futures.items()}
