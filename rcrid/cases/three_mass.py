"""Plant case ``kind = "three_mass"``: the SISO three-mass-spring-damper chain.

Force on m1 (N) -> position x1 (m) (three-mass benchmark, thesis Chapter 7); ``plant.file``
may replace the shipped ``fmus/three_mass.toml``. The model input is a force, so the
deployed controller is divided by the actuator constant ``deploy.actuator_gain_N_per_V``
and the plant FMU integrates the same model with that constant.
"""

from __future__ import annotations

from rcrid.cases.base import PlantCase

__all__ = ["ThreeMassCase"]


class ThreeMassCase(PlantCase):
    """The three-mass benchmark plant (SISO, N -> m)."""

    kind = "three_mass"
    summary = "three-mass chain, SISO, force (N) -> x1 (m)"
    plant_keys = ("file",)
    has_pcc_indices = False

    def definition(self):
        from rcrid import plants

        def load():
            path = self.resolve(self.study.plant.file) if self.study.plant.file else \
                plants.plant_file("three_mass")
            return plants.load_plant_file(path)

        return self.cached("definition", load)

    def design_plant(self):
        import control

        P = self.definition().ss
        return control.ss(P.A, P.B, P.C, P.D)

    def units(self):
        return ("N",), ("m",)

    def frf_dims(self):
        return 1, 1

    def controller_size_text(self) -> str:
        return (f"the three-mass study {self.study.name!r} is 1x1 (one force, one "
                "position)")

    def input_gain(self) -> float:
        return float(self.study.deploy.actuator_gain_N_per_V)

    def plant_model(self):
        import dataclasses

        from rcrid.codegen.plantfmu import plant_model_from_definition

        model = plant_model_from_definition(self.definition(), name="three_mass")
        return dataclasses.replace(model, k_act=self.input_gain())
