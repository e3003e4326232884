"""The plant-case protocol: what the application needs to know about one kind of plant.

A :class:`PlantCase` is bound to one study (read duck-typed: ``study.plant``,
``study.design``, ``study.deploy``, ``study.resolve``) and answers every plant-specific
question of the pipeline: design plant, true plant and plant FMU, default experimental
controller, input gain and units, decoupling Tu/Ty, and the deployment embedding. The
package sits above the core numerics, simulation, code generation and HIL, and below the
application, which it never imports.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar

from rcrid.errors import InputError

__all__ = ["PlantCase"]


def _dims(plant) -> tuple[int, int]:
    """(ny, nu) of an FRF, a python-control system or a ``(ny, nu)`` pair."""
    if isinstance(plant, tuple):
        return int(plant[0]), int(plant[1])
    if hasattr(plant, "H"):
        return int(plant.ny), int(plant.nu)
    return int(plant.noutputs), int(plant.ninputs)


def _kinds_with(key: str) -> list[str]:
    """The registered kinds that take ``plant.<key>`` (for hints in messages). The registry
    (:mod:`rcrid.cases`, which imports this module) installs the lookup."""
    return []


class PlantCase:
    """Base class of the plant cases (one subclass per ``plant.kind``).

    Subclasses set :attr:`kind` and override :meth:`design_plant` and
    :meth:`plant_model`; the defaults fit a square plant without decoupling whose model
    input is the actuator voltage times :meth:`input_gain`.

    Parameters
    ----------
    study : rcrid.study.Study
        The study the case serves (read only).

    Notes
    -----
    Units. A case's design plant ``Po`` maps *model inputs* (N for a force-input plant, V for a
    plant whose model already contains the actuator) to the controlled coordinates. The
    deployed controller outputs volts; :meth:`PlantCase.input_gain` is the number of model
    input units per volt (the actuator constant ``deploy.actuator_gain_N_per_V`` for a force
    input, 1 for a voltage input), so ``C_V = C / input_gain``.
    """

    #: the ``plant.kind`` string of the case
    kind: ClassVar[str] = ""
    #: one line for the schema reference
    summary: ClassVar[str] = ""
    #: ``[plant]`` keys (besides ``kind``) this case accepts
    plant_keys: ClassVar[tuple[str, ...]] = ("file",)
    #: ``[plant]`` keys this case requires
    required_keys: ClassVar[tuple[str, ...]] = ()
    #: whether a reduced block (``design.block``) applies
    has_block: ClassVar[bool] = False
    #: whether the study may give explicit p.c.c. index sets (``design.pcc_indices``)
    has_pcc_indices: ClassVar[bool] = True
    #: whether the plant FMU is built from the identified model (see use_identified_model)
    needs_identified_model: ClassVar[bool] = False

    def __init__(self, study):
        self.study = study
        self._cache: dict[str, Any] = {}
        # the identified nominal model and its order (cases without a model of the machine)
        self._P_hat = None
        self._nx: int | None = None

    # ------------------------------------------------------------------ study validation
    @classmethod
    def check_spec(cls, plant) -> Iterable[tuple[str, str]]:
        """Problems of the ``[plant]`` table alone: ``(key, what was expected)`` pairs."""
        for key in ("file", "setting", "fmu", "inputs", "outputs", "input_units",
                    "output_units"):
            if getattr(plant, key, None) not in (None, ()) and key not in cls.plant_keys:
                yield key, (f'no {key} for kind = "{cls.kind}" (its keys: '
                            f'{", ".join(cls.plant_keys) or "none"}; plant.{key} applies to '
                            f'kind = {", ".join(_kinds_with(key)) or "none"})')
        for key in cls.required_keys:
            if getattr(plant, key, None) in (None, ()):
                yield key, f'a value: kind = "{cls.kind}" requires plant.{key}'

    @classmethod
    def normalize_spec(cls, plant):
        """The ``[plant]`` table with this kind's defaults filled in (default: unchanged)."""
        return plant

    @classmethod
    def check_tables(cls, tables: dict) -> list[str]:
        """Cross-table problems (one message each, naming the key and the fix)."""
        errs = []
        design = tables.get("design")
        if design is not None and design.block and not cls.has_block:
            errs.append(f"design.block = {list(design.block)}: expected an empty list for "
                        f'kind = "{cls.kind}" (a reduced block applies to the reticle_stage only)')
        if design is not None and design.pcc_indices and not cls.has_pcc_indices:
            errs.append(f'design.pcc_indices: expected none for the SISO kind = "{cls.kind}" '
                        "(its p.c.c. index equals n_x)")
        return errs

    def validate(self) -> None:
        """Checks that need the plant's files or FMU (raise :class:`InputError` with one line
        naming the key and the fix). Run when the study is loaded, before anything is
        written. Default: a ``[controller]`` of the study is read, checked for its size and
        checked to stabilize the design plant (the shipped plant data itself is checked by
        the test suite)."""
        frf_spec = getattr(self.study, "frf", None)
        if frf_spec is not None and frf_spec.source == "file" and frf_spec.file:
            self._check_frf_file()
        if self.controller_source() != "table71":
            Po = self.design_plant()
            if Po is not None:
                self.check_experimental_controller(Po, self.experimental_controller(Po))

    def _check_frf_file(self) -> None:
        """The FRF file of the study agrees with the plant in its units (its size is checked
        by the study against :meth:`frf_dims`)."""
        from rcrid.frf import FRFError, load_frf

        key = f"frf.file = {self.study.frf.file!r}"
        try:
            frf = load_frf(self.resolve(self.study.frf.file))
        except FRFError as exc:
            raise InputError(f"{key}: {exc}") from None
        ins, outs = self.units()
        for what, got, want in (("input", frf.input_units, ins), ("output", frf.output_units,
                                                                   outs)):
            for i, (g, w) in enumerate(zip(got, want, strict=False)):
                if g and w and g != w:
                    raise InputError(
                        f"{key}: {what} {i + 1} of the FRF is in {g!r}, the study's plant "
                        f"{what} is in {w!r} (plant.{what}_units); convert the FRF or fix "
                        f"plant.{what}_units")

    def frf_dims(self) -> tuple[int, int]:
        """``(ny, nu)`` of the design plant's FRF (an FRF file of the study must match)."""
        Po = self.design_plant()
        return int(Po.noutputs), int(Po.ninputs)

    def loop_dims(self) -> tuple[int, int, int]:
        """``(n_ref, n_in, n_out)`` of the deployed loop: designed channels (the range of
        ``cosim.move_channel``), plant inputs and plant outputs (disturbance channels)."""
        ny, nu = self.frf_dims()
        return ny, nu, ny

    def controller_shapes(self) -> set[tuple[int, int]]:
        """``(outputs, inputs)`` sizes of a deployable controller file for this plant."""
        ny, nu = self.frf_dims()
        return {(nu, ny)}

    def controller_size_text(self) -> str:
        """The expected controller size in words (for the size error of a controller file)."""
        ny, nu = self.frf_dims()
        return f'the {self.kind} study {getattr(self.study, "name", "")!r} is {nu}x{ny}'

    def load_deploy_controller(self, path):
        """A controller file (:mod:`rcrid.ctrlio`) for this plant, outputs in V, size checked:
        ``(StateSpace, doc)``. Outputs in the plant's input unit are divided by
        :meth:`input_gain`."""
        from rcrid.ctrlio import load_for_study

        k = self.input_gain()
        unit = self.units()[0][0] if k != 1.0 else None
        return load_for_study(path, shapes=self.controller_shapes(),
                              what=self.controller_size_text(), model_unit=unit,
                              actuator_gain=k if unit else None)

    def use_identified_model(self, P_hat, nx: int | None = None) -> None:
        """Give the case the identified nominal model P_hat of order ``nx`` (used by cases
        without a model of the machine, :attr:`needs_identified_model`: the deployment is
        verified against it)."""
        self._P_hat = P_hat
        self._nx = nx

    # ------------------------------------------------------------------ helpers
    def resolve(self, path) -> Path:
        """A path of the study, relative to the study file."""
        res = getattr(self.study, "resolve", None)
        return Path(res(path)) if res is not None else Path(path)

    def cached(self, key: str, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    # ------------------------------------------------------------------ models
    def design_plant(self):
        """Continuous design plant ``Po`` (model input units -> controlled coordinates), the
        system identified and controlled; ``None`` when the case has no model."""
        raise NotImplementedError

    def definition(self):
        """The plant data file definition (:func:`rcrid.plants.load_plant_file`) or None."""
        return None

    def block_index(self) -> list[int] | None:
        """Indices of the decoupled coordinates in the designed block, or None."""
        return None

    def units(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Units of the design plant's inputs and outputs."""
        Po = self.design_plant()
        n = 1 if Po is None else Po.ninputs
        return ("N",) * n, ("m",) * n

    def controller_source(self) -> str:
        """Where C_exp comes from: ``"table71"``, ``"file"`` or ``"pid"`` (``[controller]``)."""
        spec = getattr(self.study, "controller", None)
        return "table71" if spec is None else spec.source

    def controller_name(self) -> str:
        """C_exp as named in messages, results and the report."""
        spec = getattr(self.study, "controller", None)
        src = self.controller_source()
        if src == "file":
            return f"controller.file = {spec.file!r}"
        if src == "pid":
            return "the PID of [controller]"
        return f"C_exp of Table 7.1 at {self.study.design.fbw_hz:g} Hz"

    def experimental_controller(self, plant):
        """C_exp in model units, nu x ny of ``plant`` (an FRF or a StateSpace).

        Default (no ``[controller]``): Table 7.1 at ``design.fbw_hz`` with k_c set on
        ``plant``. With ``[controller] file`` or ``kind = "pid"`` the user's controller,
        checked for its size; ``output_unit = "V"`` is converted with :meth:`input_gain`.
        """
        src = self.controller_source()
        ny, nu = _dims(plant)
        if src == "table71":
            from rcrid.controllers import experimental_controller

            return experimental_controller(self.study.design.fbw_hz, plant)
        spec = self.study.controller
        if src == "pid":
            from rcrid.controllers import pid_controller

            if ny != nu:
                raise InputError(f"[controller] kind = \"pid\": a diagonal PID needs a square "
                                 f"plant, the plant is {ny}x{nu}")
            C = pid_controller(spec.kp, spec.ki, spec.kd, spec.tau, n=ny)
        else:
            from rcrid.lti import load_state_space

            C = load_state_space(self.resolve(spec.file), "controller.file")
        if not C.isctime():
            raise InputError(f"{self.controller_name()}: C_exp must be continuous time")
        import numpy as np

        if np.any(np.asarray(C.D) != 0):
            raise InputError(f"{self.controller_name()}: C_exp must be strictly proper (D = 0; "
                             "the weight W2^-1 grows like s); add a low-pass to the controller")
        if (C.noutputs, C.ninputs) != (nu, ny):
            raise InputError(f"{self.controller_name()}: C_exp has {C.ninputs} input(s) and "
                             f"{C.noutputs} output(s), the plant {nu} input(s) and {ny} "
                             f"output(s); give a controller from the {ny} plant outputs to the "
                             f"{nu} plant inputs")
        if spec.output_unit == "V":
            C = C * self.input_gain()
        return C

    def check_experimental_controller(self, Po, C) -> None:
        """Raise :class:`StabilityError` naming C_exp and the stability margin (the largest
        real part of the closed-loop poles) when C_exp does not stabilize ``Po``."""
        from rcrid.closedloop import _closed_loop_poles, check_closed_loop_stable
        from rcrid.errors import StabilityError

        try:
            check_closed_loop_stable(Po, C)
        except StabilityError:
            _, poles = _closed_loop_poles(Po, C)
            worst = poles[int(poles.real.argmax())]
            raise StabilityError(
                f"{self.controller_name()}: C_exp does not stabilize the plant: the least "
                f"stable closed-loop pole is {worst:.4g} (real part {worst.real:+.3g} rad/s, "
                "must be < 0); retune the controller (lower gains or bandwidth)") from None

    def input_gain(self) -> float:
        """Model input units per controller-output volt (1 for a voltage-input model)."""
        return 1.0

    def input_gain_from_units(self) -> float:
        """:meth:`input_gain` of a plant whose input units are given: 1 when every input
        is in V, else the actuator constant ``deploy.actuator_gain_N_per_V``."""
        ins, _ = self.units()
        return 1.0 if all(u == "V" for u in ins) else float(
            self.study.deploy.actuator_gain_N_per_V)

    def decoupling(self) -> tuple[Any, Any]:
        """``(Tu, Ty)`` of the deployed loop (None where there is none)."""
        return None, None

    # ------------------------------------------------------------------ deployment
    @property
    def deployable(self) -> bool:
        """Whether the case has a plant FMU (the deployment and verification stages run)."""
        return True

    def verification_note(self) -> str:
        """What the deployment was verified against (one sentence for results and report)."""
        return "verified against the plant FMU of the study's plant model"

    def plant_model(self):
        """The :class:`rcrid.codegen.plantfmu.PlantModel` of the true plant (FMU input V)."""
        raise NotImplementedError

    def given_plant_fmus(self) -> dict | None:
        """Plant FMUs the case is given (FMI version -> path), or None to build them."""
        return None

    def embed_controller(self, C):
        """The controller as deployed (from ``C_deploy``, volts into the decoupled inputs);
        default: unchanged."""
        return C

    def deploy_plant(self):
        """Continuous plant from the controller outputs (V) to the controlled coordinates."""
        import control

        model = self.plant_model()
        Tu, Ty = self.decoupling()
        B = model.B * model.input_gain
        if Tu is not None:
            B = B @ Tu
        C, D = model.C, model.D * model.input_gain
        if Ty is not None:
            C, D = Ty @ C, Ty @ D
        if Tu is not None:
            D = D @ Tu
        return control.ss(model.A, B, C, D)

    def default_deploy_controller(self):
        """Continuous controller in V used when none is given: C_exp (Table 7.1 on the
        model, or the study's ``[controller]``), embedded for deployment."""
        if self.controller_source() == "table71":
            from rcrid.controllers import experimental_controller

            return experimental_controller(self.study.design.fbw_hz, self.deploy_plant())
        C = self.experimental_controller(self.design_plant())
        return self.embed_controller(C * (1.0 / self.input_gain()))

    def codegen_options(self, controller_file=None) -> dict:
        """Keyword arguments of :func:`rcrid.codegen.csource.generate_c` from ``[deploy]``: the
        precision, the fault policy and the provenance (study hash; with
        ``controller_file``, its SHA-256 and the command that regenerates the sources)."""
        from rcrid.codegen.csource import codegen_provenance

        dep = self.study.deploy
        return {"precision": dep.precision, "max_error": self.study.deploy_max_error(),
                "fault_hold": dep.fault_hold_samples,
                **codegen_provenance(self.study.hash(), controller_file)}

    def setup(self, workdir, controller=None, *, versions=(2, 3), controller_file=None,
              **overrides):
        """The co-simulation setup (:class:`rcrid.sim.setup.CosimSetup`) of the study.

        ``controller`` is a continuous or discrete controller in V (as designed: on the
        block for a reticle study; :meth:`embed_controller` is applied); default
        :meth:`default_deploy_controller`. ``controller_file``: the saved controller the
        sources are generated from (named in their provenance).
        """
        from rcrid.sim.setup import make_setup

        dep = self.study.deploy
        C = self.default_deploy_controller() if controller is None else \
            self.embed_controller(controller)
        Tu, _ = self.decoupling()
        kw = dict(fs_hz=dep.fs_hz, u_min=dep.u_min, u_max=dep.u_max, method=dep.method,
                  prewarp_hz=dep.prewarp_hz if dep.prewarp else None, name=dep.name,
                  versions=versions, Tu=Tu, plant_fmus=self.given_plant_fmus(),
                  codegen_options=self.codegen_options(controller_file),
                  delay_samples=dep.delay_samples)
        kw.update(overrides)
        return make_setup(self.plant_model(), C, workdir, **kw)

    def frf_experiment(self, workdir, *, plant_fmus: dict | None = None, engine: str = "c",
                       **overrides):
        """``(FRF, info)`` of the closed-loop experiment through the plant FMU, in the
        design plant's units (``[frf.experiment]``; ``overrides`` replace its fields, see
        :class:`rcrid.clexperiment.ExperimentConfig`).

        The experiment runs the default experimental controller on the model
        (:meth:`default_deploy_controller`) with the plant FMU (``plant_fmus``: reuse built
        ones, FMI version -> path).
        """
        from rcrid.clexperiment import ExperimentConfig, experiment_frf

        cfg = ExperimentConfig.from_study(self.study, **overrides)
        kw = {"plant_fmus": plant_fmus} if plant_fmus is not None else {}
        # the lab's C_exp, not the deployed controller: no [deploy] fault policy (its
        # plausibility limit is sized for the [cosim] scenario, not for the excitation)
        setup = self.setup(workdir, versions=(2,), name="cexp", fs_hz=cfg.fs_hz,
                           codegen_options={}, **kw)
        ins, outs = self.units()
        idx = setup.channel_index if setup.channel_index is not None else range(len(outs))
        return experiment_frf(setup, cfg, idx, input_gain=self.input_gain(),
                              input_units=ins, output_units=outs, engine=engine)
