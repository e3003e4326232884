"""Plant case ``kind = "state_space"``: your plant as a continuous-time A, B, C, D.

``plant.file`` (``.npz``, ``.mat`` or ``.toml`` with arrays ``A``, ``B``, ``C``, ``D``) is read
by :func:`rcrid.lti.load_state_space`; ``plant.inputs`` / ``plant.outputs`` name the signals
and ``plant.input_units`` / ``plant.output_units`` give their units (default ``N`` in, ``m``
out). Any square size works; the same model is the design plant, the true plant and the
plant FMU (:mod:`rcrid.codegen.plantfmu`). Units: see :class:`StateSpaceCase`.
"""

from __future__ import annotations

import re

from rcrid.cases.base import PlantCase
from rcrid.errors import InputError

__all__ = ["StateSpaceCase"]

_C_IDENT = re.compile(r"[^A-Za-z0-9_]")


class StateSpaceCase(PlantCase):
    """A user plant given as continuous-time state-space matrices.

    Notes
    -----
    Input units. If every input is in ``V``, the model already contains the actuator and the
    deployed controller drives it directly (input gain 1). Otherwise (``N``, ``N m``, ``A``,
    ...) the model input is what the actuator delivers and the deployed controller is divided
    by ``deploy.actuator_gain_N_per_V``, the actuator constant in model input units per volt;
    the plant FMU multiplies its voltage inputs by the same constant.
    """

    kind = "state_space"
    summary = "your plant as continuous A, B, C, D (.npz, .mat or .toml)"
    plant_keys = ("file", "inputs", "outputs", "input_units", "output_units")
    required_keys = ("file",)

    @classmethod
    def check_spec(cls, plant):
        yield from super().check_spec(plant)
        for key, names in (("input_units", plant.inputs), ("output_units", plant.outputs)):
            units = getattr(plant, key)
            if units and names and len(units) != len(names):
                yield key, (f"one unit per name in plant.{key.split('_')[0]}s "
                            f"({len(names)}), got {len(units)}")
        bad = [u for u in plant.output_units if u not in ("m", "rad")]
        if bad:
            yield "output_units", f'"m" or "rad" for every output (got {bad[0]!r})'

    # ------------------------------------------------------------------ the model
    def _ss(self):
        from rcrid.lti import load_state_space

        def load():
            P = load_state_space(self.resolve(self.study.plant.file), "plant.file")
            self._check_square_and_names(P)
            return P

        return self.cached("ss", load)

    def _check_square_and_names(self, P) -> None:
        pl = self.study.plant
        if P.ninputs != P.noutputs:
            raise InputError(f"plant.file = {pl.file!r}: the plant has {P.ninputs} inputs and "
                             f"{P.noutputs} outputs; rcrid designs square plants (as many "
                             "actuators as controlled outputs): give a square B/C/D")
        for key, names, n in (("inputs", pl.inputs, P.ninputs),
                              ("outputs", pl.outputs, P.noutputs),
                              ("input_units", pl.input_units, P.ninputs),
                              ("output_units", pl.output_units, P.noutputs)):
            if names and len(names) != n:
                raise InputError(f"plant.{key}: {len(names)} entries for the {n} "
                                 f"{key.split('_')[0].rstrip('s')}s of plant.file; give {n}")

    def validate(self) -> None:
        self._ss()
        super().validate()

    def names(self) -> tuple[list[str], list[str]]:
        P = self._ss()
        pl = self.study.plant
        return (list(pl.inputs) or [f"u{i + 1}" for i in range(P.ninputs)],
                list(pl.outputs) or [f"y{i + 1}" for i in range(P.noutputs)])

    def design_plant(self):
        import control

        P = self._ss()
        ins, outs = self.names()
        return control.ss(P.A, P.B, P.C, P.D, inputs=ins, outputs=outs)

    def units(self):
        P = self._ss()
        pl = self.study.plant
        return (tuple(pl.input_units) or ("N",) * P.ninputs,
                tuple(pl.output_units) or ("m",) * P.noutputs)

    input_gain = PlantCase.input_gain_from_units

    def plant_model(self):
        from rcrid.codegen.plantfmu import PlantModel

        P = self._ss()
        ins, outs = self.names()
        in_units, out_units = self.units()
        k = self.input_gain()
        name = _C_IDENT.sub("_", str(getattr(self.study, "name", "") or "plant"))
        if not name[0].isalpha():
            name = "p_" + name
        return PlantModel(
            name=name, A=P.A, B=P.B, C=P.C, D=P.D, input_names=ins, output_names=outs,
            k_nominal=1.0, k_act=k, model_input_unit=in_units[0],
            output_units=list(out_units),
            description=f"State-space plant from {self.study.plant.file}",
        )
