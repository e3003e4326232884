"""Plant case ``kind = "fmu"``: your plant as an FMI 2.0 or 3.0 co-simulation FMU.

``plant.fmu`` is the path of the FMU (built by any tool), ``plant.inputs`` /
``plant.outputs`` name its variables in loop order and ``plant.input_units`` /
``plant.output_units`` give their units. The FRF comes from the closed-loop experiment
through the FMU (C_exp from ``[controller]``) or from a file; co-simulation and the HIL
rehearsal run against the FMU itself (what is required of the FMU is in :class:`FMUCase`).
"""

from __future__ import annotations

import platform
import sys
import zipfile

from rcrid.cases.base import PlantCase
from rcrid.errors import InputError

__all__ = ["FMUCase", "fmu_platform_dirs", "same_unit"]

#: SI base-unit exponents of the units a study names (FMI ``BaseUnit`` attributes)
_SI = {"m": {"m": 1}, "rad": {"rad": 1}, "N": {"kg": 1, "m": 1, "s": -2},
       "V": {"kg": 1, "m": 2, "s": -3, "A": -1}}
_EXPONENTS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def same_unit(md, fmu_unit: str, study_unit: str) -> bool:
    """Whether the FMU's unit ``fmu_unit`` is the study's ``study_unit``: the same name, or
    a unit of the FMU's ``UnitDefinitions`` with the same SI base unit, factor 1, offset 0."""
    if fmu_unit == study_unit:
        return True
    want = _SI.get(study_unit)
    unit = next((u for u in md.unitDefinitions if u.name == fmu_unit), None)
    if want is None or unit is None or unit.baseUnit is None:
        return False
    b = unit.baseUnit
    exps = {k: int(getattr(b, k, 0) or 0) for k in _EXPONENTS}
    return (exps == {k: want.get(k, 0) for k in _EXPONENTS}
            and float(b.factor or 1.0) == 1.0 and float(b.offset or 0.0) == 0.0)


def fmu_platform_dirs() -> dict[int, str]:
    """The ``binaries/`` folder name of this platform per FMI version."""
    machine = platform.machine().lower()
    arch = {"amd64": "x86_64", "x86_64": "x86_64", "arm64": "aarch64",
            "aarch64": "aarch64"}.get(machine, machine)
    if sys.platform.startswith("linux"):
        return {2: "linux64" if arch == "x86_64" else f"linux-{arch}", 3: f"{arch}-linux"}
    if sys.platform == "darwin":
        return {2: "darwin64", 3: f"{arch}-darwin"}
    return {2: "win64", 3: f"{arch}-windows"}


class _GivenFMU(dict):
    """The given plant FMU under its own FMI version; asked for another version (the
    controller FMU's), it is still the same FMU (the master reads its version itself)."""

    def __missing__(self, key):
        return next(iter(self.values()))


class FMUCase(PlantCase):
    """A plant given as a co-simulation FMU.

    Notes
    -----
    FMUs rcrid did not build. Only the co-simulation interface is used (an FMI 2 FMU that also
    offers Model Exchange is fine); the master steps it at the controller's ``Ts`` with a
    constant step (so ``canHandleVariableCommunicationStepSize = false`` and another default
    step size do not matter); inputs not named in ``plant.inputs`` keep their start values.
    Checked when the study is loaded: a co-simulation interface, a binary for this platform,
    and every named variable with the right causality and a Real/Float64 type, in the
    study's unit where the FMU declares one (``plant.input_units`` / ``plant.output_units``,
    default V and m; a unit the FMU defines as the same SI unit with factor 1 counts as
    equal).

    The reference loop of the co-simulation (``max_rel_deviation_from_reference``) runs on the
    identified nominal model P_hat: its deviation measures how well P_hat reproduces the FMU in
    the loop, not a code-generation error.
    """

    kind = "fmu"
    summary = "your plant as an FMI 2.0/3.0 co-simulation FMU (any tool)"
    plant_keys = ("fmu", "inputs", "outputs", "input_units", "output_units")
    required_keys = ("fmu", "inputs", "outputs")
    needs_identified_model = True

    @classmethod
    def check_tables(cls, tables):
        errs = super().check_tables(tables)
        plant, frf, ctrl = tables.get("plant"), tables.get("frf"), tables.get("controller")
        if plant is not None and plant.inputs and plant.outputs and \
                len(plant.inputs) != len(plant.outputs):
            errs.append(f"plant.outputs: {len(plant.outputs)} names for {len(plant.inputs)} "
                        "plant.inputs; rcrid designs square plants: name as many outputs as "
                        "inputs")
        if frf is not None and frf.source == "model":
            errs.append('frf.source = "model": expected "experiment" or "file" for kind = '
                        '"fmu" (no model: the FRF is measured through the FMU or read)')
        if frf is not None and frf.source == "experiment" and (
                ctrl is None or ctrl.source == "table71"):
            errs.append('[controller]: kind = "fmu" with frf.source = "experiment" needs your '
                        'C_exp (controller.file or kind = "pid"); Table 7.1 needs a model to '
                        "tune k_c on")
        return errs

    # ------------------------------------------------------------------ the FMU
    def fmu_path(self):
        return self.resolve(self.study.plant.fmu)

    def model_description(self):
        def read():
            import fmpy

            p = self.fmu_path()
            key = f"plant.fmu = {self.study.plant.fmu!r}"
            if not p.is_file():
                raise InputError(f"{key}: file not found; give the path of the plant FMU "
                                 "relative to the study file")
            try:
                md = fmpy.read_model_description(str(p))
            except Exception as exc:  # not an FMU: one line
                raise InputError(f"{key}: not a readable FMU ({exc})") from None
            return md

        return self.cached("md", read)

    def fmi_version(self) -> int:
        return int(self.model_description().fmiVersion.split(".")[0])

    def validate(self) -> None:
        md = self.model_description()
        key = f"plant.fmu = {self.study.plant.fmu!r}"
        v = self.fmi_version()
        if v not in (2, 3):
            raise InputError(f"{key}: FMI {md.fmiVersion} is not supported; export FMI 2.0 or "
                             "3.0")
        if md.coSimulation is None:
            raise InputError(f"{key}: the FMU has no co-simulation interface (Model Exchange "
                             "only); export it as a Co-Simulation FMU")
        ident = md.coSimulation.modelIdentifier
        pdir = fmu_platform_dirs()[v]
        with zipfile.ZipFile(self.fmu_path()) as z:
            names = z.namelist()
        if not any(n.startswith(f"binaries/{pdir}/{ident}.") for n in names):
            have = sorted({n.split("/")[1] for n in names
                           if n.startswith("binaries/") and n.count("/") >= 2})
            raise InputError(f"{key}: no binary for this platform (binaries/{pdir}/{ident}); "
                             f"it has {', '.join(have) or 'none'}: export the FMU for "
                             f"{pdir} or build it from its sources")
        mv = {x.name: x for x in md.modelVariables}
        real = ("Real",) if v == 2 else ("Float64",)
        for what, names_, caus in (("inputs", self.study.plant.inputs, "input"),
                                   ("outputs", self.study.plant.outputs, "output")):
            for n in names_:
                if n not in mv:
                    cand = [x.name for x in md.modelVariables if x.causality == caus]
                    raise InputError(f"plant.{what}: the FMU has no variable {n!r}; its "
                                     f"{caus}s are {', '.join(cand) or 'none'}")
                if mv[n].causality != caus or mv[n].type not in real:
                    raise InputError(f"plant.{what}: FMU variable {n!r} is a {mv[n].type} "
                                     f"{mv[n].causality}; name {real[0]} {caus}s")
        self._check_units(md, mv)
        super().validate()

    def _check_units(self, md, mv) -> None:
        """Every named variable that declares a unit declares the study's unit (or one the
        FMU defines as equal to it: same SI base unit, factor 1, offset 0)."""
        ins, outs = self.units()
        pl = self.study.plant
        for key, names_, want in (("input_units", pl.inputs, ins),
                                  ("output_units", pl.outputs, outs)):
            for n, u in zip(names_, want, strict=True):
                have = mv[n].unit or (mv[n].declaredType.unit if mv[n].declaredType else None)
                if have and not same_unit(md, have, u):
                    given = "gives" if getattr(pl, key) else "assumes (default)"
                    raise InputError(
                        f"plant.{key}: FMU variable {n!r} is in {have!r}, the study {given} "
                        f"{u!r}; export the variable in {u!r} or state its unit in "
                        f"plant.{key}")

    # ------------------------------------------------------------------ models
    def design_plant(self):
        return None

    def frf_dims(self):
        return self.n(), self.n()

    def n(self) -> int:
        return len(self.study.plant.inputs)

    def units(self):
        pl = self.study.plant
        return (tuple(pl.input_units) or ("V",) * self.n(),
                tuple(pl.output_units) or ("m",) * self.n())

    input_gain = PlantCase.input_gain_from_units

    def verification_note(self) -> str:
        return (f"verified against the plant FMU {self.study.plant.fmu} (co-simulation and "
                "HIL); the reference loop runs on the identified model P_hat")

    def deploy_plant(self):
        if self._P_hat is None:
            return None
        import control

        k = self.input_gain()
        P = self._P_hat
        return control.ss(P.A, P.B * k, P.C, P.D * k)

    def default_deploy_controller(self):
        C = self.experimental_controller((self.n(), self.n()))
        return C * (1.0 / self.input_gain())

    def setup(self, workdir, controller=None, *, versions=(2, 3), controller_file=None,
              **overrides):
        """Controller FMUs for ``controller`` and the given plant FMU (see the class Notes)."""
        from pathlib import Path

        import numpy as np

        from rcrid.codegen.controllerfmu import build_controller_fmus, controller_variable_names
        from rcrid.codegen.csource import generate_c
        from rcrid.codegen.discretize import discretize
        from rcrid.sim.fmu import ControllerPorts, PlantPorts
        from rcrid.sim.loop import LoopConfig
        from rcrid.sim.setup import CosimSetup

        dep = self.study.deploy
        fs = overrides.get("fs_hz", dep.fs_hz)
        name = overrides.get("name", dep.name)
        C = self.default_deploy_controller() if controller is None else controller
        import control

        if isinstance(C, control.StateSpace) and C.isctime():
            pw = dep.prewarp_hz if dep.prewarp else None
            if dep.method == "tustin" and dep.prewarp and pw is None:
                pw = self.study.design.fbw_hz  # no model for the crossover: the target
            C = discretize(C, fs, dep.method, prewarp_hz=pw if dep.method == "tustin" else None)
        work = Path(workdir)
        csrc = generate_c(C, name, work / "controller", u_min=dep.u_min, u_max=dep.u_max,
                          **overrides.get("codegen_options",
                                          self.codegen_options(controller_file)))
        cfmus = build_controller_fmus(csrc, work / "controller", versions=versions)
        real = csrc.realization
        cn = controller_variable_names(real)
        pl = self.study.plant
        n = self.n()
        loop = LoopConfig(Ts=1.0 / fs, n_in=n, n_out=n, u_min=dep.u_min, u_max=dep.u_max,
                          input_names=list(pl.inputs), output_names=list(pl.outputs),
                          ref_names=list(pl.outputs), ref_units=list(self.units()[1]),
                          delay_samples=overrides.get("delay_samples", dep.delay_samples))
        plant_ss = self.deploy_plant()
        # a copy of the plant FMU goes with the run: what the controller was verified against
        import shutil

        (work / "plant").mkdir(parents=True, exist_ok=True)
        pfmu = work / "plant" / self.fmu_path().name
        if not pfmu.is_file() or pfmu.read_bytes() != self.fmu_path().read_bytes():
            shutil.copyfile(self.fmu_path(), pfmu)
        return CosimSetup(
            loop=loop, plant_ss=plant_ss, controller_fmus=cfmus,
            plant_fmus=_GivenFMU({self.fmi_version(): pfmu}),
            controller_ports=ControllerPorts(ref=cn["ref"], meas=cn["meas"], out=cn["out"]),
            plant_ports=PlantPorts(inputs=list(pl.inputs), outputs=list(pl.outputs)),
            realization=real, model_input_per_volt=np.full(n, self.input_gain()),
            info={"plant": str(self.fmu_path()), "name": name, "fs_hz": fs,
                  "design_plant": plant_ss},
        )
