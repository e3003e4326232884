"""Python driver of the compiled co-simulation runner (:class:`CompiledRunner`): renders and
compiles the C loop of :mod:`rcrid.codegen.cosimrunner` for one setup, writes the
scenario's signals to its input file, runs it and reads the raw logs back into a
:class:`~rcrid.sim.results.CosimResult`."""

from __future__ import annotations

import os
import struct
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from rcrid.codegen.cosimrunner import compile_runner, fmu_info, render_runner
from rcrid.errors import InputError
from rcrid.scenarios import Scenario
from rcrid.sim.fmu import ControllerPorts, CosimError, PlantPorts
from rcrid.sim.loop import LoopConfig
from rcrid.sim.results import CosimResult

__all__ = ["CompiledRunner", "write_input", "read_output"]


def write_input(path: Path, sc: Scenario) -> None:
    w = sc.d_out + sc.noise
    with open(path, "wb") as f:
        f.write(b"RCRIDCI1")
        f.write(struct.pack("<Q", sc.n_steps))
        for a in (sc.r, w, sc.d_in):
            f.write(np.ascontiguousarray(a, dtype="<f8").tobytes())


def read_output(path: Path, loop: LoopConfig):
    """The runner's logs: ``(Y, M, U, V), done, status, secs, cpu, n_faults``.

    ``RCRIDCO2`` files end with the controller's count of faulty steps (``n_faults``,
    None when the controller FMU has no such output); ``RCRIDCO1`` files have none.
    """
    raw = Path(path).read_bytes()
    if raw[:8] not in (b"RCRIDCO1", b"RCRIDCO2"):
        raise CosimError(f"{path} is not a runner output file")
    N, done, status = struct.unpack("<QQq", raw[8:32])
    secs, cpu = struct.unpack("<dd", raw[32:48])
    sizes = [loop.n_out, loop.n_ref, loop.n_act, loop.n_in]
    n_val = N * sum(sizes)
    tail = 8 if raw[:8] == b"RCRIDCO2" else 0
    if len(raw) != 48 + 8 * n_val + tail:
        raise CosimError(f"{path} is truncated ({(len(raw) - 48 - tail) // 8} values, "
                         f"expected {n_val})")
    data = np.frombuffer(raw, dtype="<f8", offset=48, count=n_val)
    n_faults = None
    if tail:
        (cnt,) = struct.unpack("<q", raw[-8:])
        n_faults = int(cnt) if cnt >= 0 else None
    out, off = [], 0
    for n in sizes:
        out.append(data[off:off + N * n].reshape(N, n).copy())
        off += N * n
    return out, int(done), int(status), float(secs), float(cpu), n_faults


class CompiledRunner:
    """Same interface as :class:`rcrid.sim.master.CosimMaster`, running the generated C loop.

    Parameters
    ----------
    controller_fmu, plant_fmu, loop, controller_ports, plant_ports
        As for :class:`~rcrid.sim.master.CosimMaster`.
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
            (Y, M, U, V), done, status, secs, cpu, n_faults = read_output(fout, self.loop)
        total = time.perf_counter() - t_start
        if status != 0:
            raise CosimError(
                f"an FMI call failed at step {done} in the compiled runner: "
                f"{proc.stderr.strip()[-2000:]}"
            )
        meta = {"controller_fmu": str(self.controller_fmu), "plant_fmu": str(self.plant_fmu),
                "fmi_versions": [self.ctrl_info.version, self.plant_info.version],
                "runner": str(exe), "process_wall_time_s": total,
                "controller_faults": n_faults}
        return CosimResult.from_raw(scenario, self.loop, Y, M, U, V, wall_time=secs,
                                    cpu_time=cpu, engine="c-runner", meta=meta)
