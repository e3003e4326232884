"""Plant case ``kind = "two_mass"``: two masses with a diagonal damper, 2x2.

Forces [F1, F2] (N) -> positions [x1, x2] (m) (two-mass benchmark, thesis Section 4.3),
in the ``"general"`` (default) or ``"proportional"`` damping setting. It deploys like the
three-mass plant: the controller outputs volts (divided by the actuator constant
``deploy.actuator_gain_N_per_V``) and the plant FMU is the exact-ZOH FMU of the same model.
"""

from __future__ import annotations

import dataclasses

from rcrid.cases.base import PlantCase

__all__ = ["TwoMassCase", "SETTINGS"]

#: damping settings of the two-mass plant
SETTINGS = ("proportional", "general")


class TwoMassCase(PlantCase):
    """The two-mass benchmark plant (2x2, N -> m)."""

    kind = "two_mass"
    summary = "two masses with a diagonal damper, 2x2, forces (N) -> positions (m)"
    plant_keys = ("file", "setting")

    @classmethod
    def check_spec(cls, plant):
        yield from super().check_spec(plant)
        if plant.setting is not None and plant.setting not in SETTINGS:
            yield "setting", 'one of "proportional", "general" for kind = "two_mass"'

    @classmethod
    def normalize_spec(cls, plant):
        if plant.setting is None:
            return dataclasses.replace(plant, setting="general")
        return plant

    def definition(self):
        from rcrid import plants

        def load():
            path = self.resolve(self.study.plant.file) if self.study.plant.file else \
                plants.plant_file("two_mass")
            return plants.load_plant_file(path, setting=self.study.plant.setting or "general")

        return self.cached("definition", load)

    def design_plant(self):
        import control

        P = self.definition().ss
        return control.ss(P.A, P.B, P.C, P.D)

    def units(self):
        return ("N", "N"), ("m", "m")

    def frf_dims(self):
        return 2, 2

    def input_gain(self) -> float:
        return float(self.study.deploy.actuator_gain_N_per_V)

    def plant_model(self):
        from rcrid.codegen.plantfmu import plant_model_from_definition

        model = plant_model_from_definition(self.definition(), name="two_mass")
        return dataclasses.replace(model, k_act=self.input_gain())
