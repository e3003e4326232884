"""Compiled co-simulation runner: the loop of :class:`rcrid.cosim.CosimMaster` in C.

A Python master cannot exceed roughly 15x real time at 10 kHz with two FMUs
(every FMI call through ctypes costs microseconds). The runner is a small C
program rendered from ``templates/cosim/runner.c.j2`` for one loop
configuration (value references, sizes, limits, the Tu/Ty multiply-add lists,
start values are baked in), compiled with gcc, that dlopens both FMU binaries
and calls them through the standard FMI 2.0/3.0 C API.

It performs the same floating-point operations in the same order as the Python
master (``-ffp-contract=off``: no fused multiply-adds), reads the scenario's
precomputed signals from a binary file and writes the raw logs back, so the
:class:`~rcrid.cosim.CosimResult` built from its output -- and the result files
written from it -- are bit-for-bit identical to the Python master's.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import struct
import subprocess
import tempfile
import time
import uuid
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from rcrid import __version__
from rcrid.cosim import (
    ControllerPorts,
    CosimError,
    CosimResult,
    LoopConfig,
    PlantPorts,
)
from rcrid.errors import CodegenError, InputError
from rcrid.scenarios import Scenario

__all__ = ["CompiledRunner", "render_runner", "compile_runner", "fmi_include_dir"]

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


def write_input(path: Path, sc: Scenario) -> None:
    w = sc.d_out + sc.noise
    with open(path, "wb") as f:
        f.write(b"RCRIDCI1")
        f.write(struct.pack("<Q", sc.n_steps))
        for a in (sc.r, w, sc.d_in):
            f.write(np.ascontiguousarray(a, dtype="<f8").tobytes())


def read_output(path: Path, loop: LoopConfig):
    raw = Path(path).read_bytes()
    if raw[:8] != b"RCRIDCO1":
        raise CosimError(f"{path} is not a runner output file")
    N, done, status = struct.unpack("<QQq", raw[8:32])
    secs, cpu = struct.unpack("<dd", raw[32:48])
    data = np.frombuffer(raw, dtype="<f8", offset=48)
    sizes = [loop.n_out, loop.n_ref, loop.n_act, loop.n_in]
    if data.size != N * sum(sizes):
        raise CosimError(f"{path} is truncated ({data.size} values, expected {N * sum(sizes)})")
    out, off = [], 0
    for n in sizes:
        out.append(data[off:off + N * n].reshape(N, n).copy())
        off += N * n
    return out, int(done), int(status), float(secs), float(cpu)


class CompiledRunner:
    """Same interface as :class:`rcrid.cosim.CosimMaster`, running the generated C loop.

    Parameters
    ----------
    controller_fmu, plant_fmu, loop, controller_ports, plant_ports
        As for :class:`~rcrid.cosim.CosimMaster`.
    build_dir : Path, optional
        Where to write and compile the runner (default: a cache directory keyed by
        the hash of the generated source).
    """

    def __init__(self, controller_fmu, plant_fmu, loop: LoopConfig,
                 controller_ports: ControllerPorts, plant_ports: PlantPorts,
                 build_dir: Path | None = None):
        self.loop = loop
        self.cports = controller_ports
        self.pports = plant_ports
        self.controller_fmu = Path(controller_fmu)
        self.plant_fmu = Path(plant_fmu)
        cin = list(controller_ports.ref) + list(controller_ports.meas)
        self.ctrl_info = fmu_info(controller_fmu, cin, controller_ports.out,
                                   controller_ports.start)
        self.plant_info = fmu_info(plant_fmu, plant_ports.inputs, plant_ports.outputs,
                                    plant_ports.start)
        if len(plant_ports.inputs) != loop.n_in or len(plant_ports.outputs) != loop.n_out:
            raise InputError("plant ports do not match the loop")
        if len(controller_ports.out) != loop.n_act or len(controller_ports.meas) != loop.n_ref:
            raise InputError("controller ports do not match the loop")
        self.build_dir = build_dir
        self._exe: dict[float, Path] = {}

    def source(self, quant: float) -> str:
        return render_runner(self.ctrl_info, self.plant_info, self.loop, quant=quant,
                             has_ref=bool(self.cports.ref))

    def executable(self, quant: float = 0.0) -> Path:
        if quant not in self._exe:
            self._exe[quant] = compile_runner(self.source(quant), self.build_dir)
        return self._exe[quant]

    def run(self, scenario: Scenario, *, quiet: bool = True) -> CosimResult:
        import fmpy

        self.loop.check_scenario(scenario)
        exe = self.executable(scenario.quant)
        t_start = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="rcrid-runner-") as tmp:
            tmp = Path(tmp)
            cdir = fmpy.extract(str(self.controller_fmu), unzipdir=str(tmp / "ctrl"))
            pdir = fmpy.extract(str(self.plant_fmu), unzipdir=str(tmp / "plant"))
            fin, fout = tmp / "in.bin", tmp / "out.bin"
            write_input(fin, scenario)
            env = dict(os.environ)
            if quiet:
                env["RCRID_RUNNER_QUIET"] = "1"
            proc = subprocess.run([str(exe), cdir, pdir, str(fin), str(fout)],
                                  capture_output=True, text=True, env=env)
            if proc.returncode not in (0, 4) or not fout.is_file():
                raise CosimError(
                    f"co-simulation runner failed (exit {proc.returncode}): "
                    f"{proc.stderr.strip()[-2000:]}"
                )
            (Y, M, U, V), done, status, secs, cpu = read_output(fout, self.loop)
        total = time.perf_counter() - t_start
        if status != 0:
            raise CosimError(
                f"an FMI call failed at step {done} in the compiled runner: "
                f"{proc.stderr.strip()[-2000:]}"
            )
        meta = {"controller_fmu": str(self.controller_fmu), "plant_fmu": str(self.plant_fmu),
                "fmi_versions": [self.ctrl_info.version, self.plant_info.version],
                "runner": str(exe), "process_wall_time_s": total}
        return CosimResult.from_raw(scenario, self.loop, Y, M, U, V, wall_time=secs,
                                    cpu_time=cpu, engine="c-runner", meta=meta)
