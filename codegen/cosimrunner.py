"""Compiled co-simulation runner: the loop of :class:`rcrid.sim.master.CosimMaster` in C.

A Python master cannot exceed roughly 15x real time at 10 kHz with two FMUs (each FMI call
through ctypes costs microseconds). The runner is a C program rendered from
``templates/cosim/runner.c.j2`` for one loop configuration, that dlopens both FMU binaries
and performs the same floating-point operations in the same order as the Python master
(``-ffp-contract=off``), so its :class:`~rcrid.sim.results.CosimResult` is bit-for-bit the
Python master's; its Python driver is :class:`rcrid.sim.runner.CompiledRunner`.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import uuid
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from rcrid import __version__
from rcrid.errors import CodegenError, InputError

if TYPE_CHECKING:
    from rcrid.sim.loop import LoopConfig

__all__ = ["FMUInfo", "fmu_info", "render_runner", "compile_runner", "fmi_include_dir"]

CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"]


def fmi_include_dir() -> Path:
    """Directory with the FMI 2/3 headers shipped in fmpy."""
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2FunctionTypes.h").is_file() or not (d / "fmi3FunctionTypes.h").is_file():
        raise CodegenError(f"FMI headers not found in {d}; reinstall fmpy")
    return d


@dataclass
class FMUInfo:
    version: int
    model_identifier: str
    guid: str
    vr_in: list[int]
    vr_out: list[int]
    start: list[tuple[int, float]]
    path: Path
    #: value reference of the integer output ``n_faults`` (the controller's count of faulty
    #: steps), None when the FMU has none
    vr_count: int | None = None


def fmu_info(path, inputs: list[str] | None = None, outputs: list[str] | None = None,
             start: dict | None = None) -> FMUInfo:
    """Value references and identifiers of a co-simulation FMU (what generated C needs).

    ``inputs``/``outputs``: variable names; default every real variable of that causality
    in model-description order. ``start``: values set before initialization (name -> value).
    """
    import fmpy

    path = Path(path)
    if not path.is_file():
        raise InputError(f"FMU not found: {path} (run `rcrid build-fmus`?)")
    md = fmpy.read_model_description(str(path))
    if md.coSimulation is None:
        raise InputError(f"{path.name} has no co-simulation interface")
    version = int(md.fmiVersion.split(".")[0])
    if version not in (2, 3):
        raise InputError(f"{path.name}: FMI version {md.fmiVersion} not supported")
    vars_ = {v.name: v for v in md.modelVariables}

    def pick(names, causality):
        if names is not None:
            return list(names)
        return [v.name for v in md.modelVariables
                if v.causality == causality and v.type in ("Real", "Float64")]

    def vr(name):
        if name not in vars_:
            raise InputError(f"{path.name} has no variable {name!r}")
        return int(vars_[name].valueReference)

    guid = md.guid if version == 2 else md.instantiationToken
    for ch in guid + md.coSimulation.modelIdentifier:
        if ch in '"\\\n':
            raise CodegenError(f"{path.name}: identifier/token contains a character unsafe in C")
    return FMUInfo(
        version=version,
        model_identifier=md.coSimulation.modelIdentifier,
        guid=guid,
        vr_in=[vr(n) for n in pick(inputs, "input")],
        vr_out=[vr(n) for n in pick(outputs, "output")],
        start=[(vr(n), float(v)) for n, v in (start or {}).items()],
        path=path,
        vr_count=(int(vars_["n_faults"].valueReference) if "n_faults" in vars_
                  and vars_["n_faults"].causality == "output"
                  and vars_["n_faults"].type in ("Integer", "Int32") else None),
    )


def render_runner(ctrl: FMUInfo, plant: FMUInfo, loop: LoopConfig, *, quant: float,
                  has_ref: bool, name: str = "cosim_runner") -> str:
    """Render the C source of the runner for one configuration."""
    import jinja2

    src = resources.files("rcrid.templates").joinpath("cosim/runner.c.j2").read_text()
    env = jinja2.Environment(trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
                             undefined=jinja2.StrictUndefined)
    tpl = env.from_string(src)
    ty = loop.ty_map()
    tu = loop.tu_map()
    return tpl.render(
        name=name,
        version=__version__,
        ctrl=ctrl,
        plant=plant,
        Ts=loop.Ts,
        quant=float(quant),
        n_ref=loop.n_ref,
        n_out=loop.n_out,
        n_in=loop.n_in,
        n_act=loop.n_act,
        n_cin=len(ctrl.vr_in),
        has_ref=has_ref,
        u_min=loop.u_min.tolist(),
        u_max=loop.u_max.tolist(),
        gain=loop.input_gain.tolist(),
        delay=int(loop.delay_samples),
        ty=None if ty is None else ty.rows,
        tu=None if tu is None else tu.rows,
    )


def _cache_root() -> Path:
    base = os.environ.get("RCRID_CACHE") or os.environ.get("XDG_CACHE_HOME")
    root = Path(base) if base else Path.home() / ".cache"
    return root / "rcrid" / "cosim-runner"


def compile_runner(source: str, build_dir: Path | None = None) -> Path:
    """Compile the runner (cached by the hash of source and flags); return the executable."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise CodegenError("no C compiler (gcc) found; the compiled runner needs one")
    inc = fmi_include_dir()
    key = hashlib.sha256((source + " ".join(CFLAGS) + str(inc)).encode()).hexdigest()[:16]
    d = Path(build_dir) if build_dir is not None else _cache_root() / key
    exe = d / "cosim_runner"
    if exe.is_file() and (d / "cosim_runner.c").is_file() and \
            (d / "cosim_runner.c").read_text() == source:
        return exe
    d.mkdir(parents=True, exist_ok=True)
    # several processes (and threads) may build the same runner into the shared cache at
    # once: each compiles from and to names of its own, then renames into place -- the
    # executable first, so that a matching cosim_runner.c always has its executable
    tag = f"{os.getpid()}.{uuid.uuid4().hex[:8]}"
    tmp_c, tmp_exe = d / f".cosim_runner.{tag}.c", d / f".cosim_runner.{tag}"
    try:
        tmp_c.write_text(source)
        cmd = [cc, *CFLAGS, f"-I{inc}", str(tmp_c), "-o", str(tmp_exe), "-ldl", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CodegenError(
                f"compiling the co-simulation runner failed:\n{proc.stderr[-4000:]}")
        os.replace(tmp_exe, exe)
        os.replace(tmp_c, d / "cosim_runner.c")
    finally:
        for f in (tmp_c, tmp_exe):
            f.unlink(missing_ok=True)
    return exe
