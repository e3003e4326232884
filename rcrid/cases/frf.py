"""Plant case ``kind = "frf"``: a measured FRF and nothing else.

The study gives the FRF of the machine (``[frf] source = "file"``, read by
:func:`rcrid.frf.load_frf`) and optionally its units (a file whose units contradict them is
refused). Without a model, the figures that need the true system are computed on the
measured FRF (grid values, no exact norm, no closed-loop poles), and the deployment is
verified against a plant FMU of the identified nominal model P_hat; results and report say
so. Input units as for ``state_space`` (see :class:`FRFCase`).
"""

from __future__ import annotations

import re

from rcrid.cases.base import PlantCase
from rcrid.errors import InputError

__all__ = ["FRFCase"]

_C_IDENT = re.compile(r"[^A-Za-z0-9_]")


class FRFCase(PlantCase):
    """A plant known only by its measured FRF.

    Notes
    -----
    Input units as for ``state_space``: all inputs in ``V`` means the FRF already contains the
    actuator (input gain 1); any other unit is divided out with ``deploy.actuator_gain_N_per_V``
    when the controller is deployed.
    """

    kind = "frf"
    summary = "a measured FRF only; verification against the identified model P_hat"
    plant_keys = ("inputs", "outputs", "input_units", "output_units")
    needs_identified_model = True

    @classmethod
    def check_tables(cls, tables):
        errs = super().check_tables(tables)
        frf = tables.get("frf")
        if frf is not None and frf.source != "file":
            errs.append(f'frf.source = "{frf.source}": expected "file" for kind = "frf" (a '
                        'measured FRF, no model); set [frf] source = "file" and file = "..."')
        return errs

    # ------------------------------------------------------------------ the data
    def measured_frf(self):
        from rcrid.frf import FRFError, load_frf

        def load():
            try:
                return load_frf(self.resolve(self.study.frf.file))
            except FRFError as exc:
                raise InputError(f"frf.file = {self.study.frf.file!r}: {exc}") from None

        return self.cached("frf", load)

    def validate(self) -> None:
        frf = self.measured_frf()
        if frf.ny != frf.nu:
            raise InputError(f"frf.file = {self.study.frf.file!r}: the FRF is {frf.ny}x{frf.nu};"
                             " rcrid designs square plants (as many inputs as outputs): give a "
                             "square FRF")
        from rcrid.units import signal_unit_problem

        pl = self.study.plant
        for side, own, units in (("input", pl.input_units, frf.input_units),
                                 ("output", pl.output_units, frf.output_units)):
            if own:
                continue  # the study's plant.*_units say what the data are
            for i, u in enumerate(units or ()):
                problem = u and signal_unit_problem(u, side)
                if problem:
                    raise InputError(
                        f"frf.file = {self.study.frf.file!r}: {side} {i} of the FRF has unit "
                        f"{problem}; or give plant.{side}_units")
        super().validate()

    def design_plant(self):
        return None

    def frf_dims(self):
        frf = self.measured_frf()
        return int(frf.ny), int(frf.nu)

    def units(self):
        frf = self.measured_frf()
        pl = self.study.plant
        ins = tuple(pl.input_units) or tuple(u or "V" for u in frf.input_units)
        outs = tuple(pl.output_units) or tuple(u or "m" for u in frf.output_units)
        return ins, outs

    input_gain = PlantCase.input_gain_from_units

    # ------------------------------------------------------------------ verification
    def verification_note(self) -> str:
        nx = f" of order {self._nx}" if self._nx is not None else ""
        return (f"verified against a plant FMU of the identified nominal model P_hat{nx}, "
                "not against the machine (kind = \"frf\": the study has no model of it)")

    def plant_model(self):
        from rcrid.codegen.plantfmu import PlantModel

        if self._P_hat is None:
            raise InputError('kind = "frf": the plant FMU is built from the identified model; '
                             "give the run folder of `rcrid run` instead of the study")
        P = self._P_hat
        frf = self.measured_frf()
        ins, outs = self.units()
        name = _C_IDENT.sub("_", f"{getattr(self.study, 'name', '') or 'plant'}_phat")
        if not name[0].isalpha():
            name = "p_" + name
        pl = self.study.plant
        return PlantModel(
            name=name, A=P.A, B=P.B, C=P.C, D=P.D,
            input_names=list(pl.inputs) or list(frf.input_names),
            output_names=list(pl.outputs) or list(frf.output_names),
            k_nominal=1.0, k_act=self.input_gain(), model_input_unit=ins[0],
            output_units=[u if u in ("m", "rad") else "m" for u in outs],
            description=f"Identified nominal model P_hat (n_x = {self._nx}) of the FRF "
                        f"{self.study.frf.file}",
        )

    def setup(self, workdir, controller=None, *, versions=(2, 3), controller_file=None,
              **overrides):
        self.plant_model()  # needs the identified model: a clear error without it
        return super().setup(workdir, controller, versions=versions,
                              controller_file=controller_file, **overrides)

    def deploy_plant(self):
        if self._P_hat is None:
            return None
        return super().deploy_plant()
