"""Plant cases: one module per ``plant.kind``, found through a registry.

A plant case (:class:`~rcrid.cases.base.PlantCase`) answers every plant-specific question of
the pipeline, so that no module outside this package looks at ``plant.kind``;
:func:`case_for` gives the case of a study. A new case is one module and one
:func:`register_case` call (or an entry point in the group ``rcrid.plant_cases``); the
shipped cases are registered lazily by module path, so importing this package does not
import python-control.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points

from rcrid.cases import base as _base
from rcrid.cases.base import PlantCase
from rcrid.errors import InputError

__all__ = [
    "PlantCase",
    "register_case",
    "unregister_case",
    "get_case",
    "case_for",
    "known_kinds",
    "setup_for_study",
    "load_controller_for_study",
    "cosim_study",
    "scenario_from_study",
    "ENTRY_POINT_GROUP",
]

log = logging.getLogger(__name__)

#: entry-point group of externally provided plant cases
ENTRY_POINT_GROUP = "rcrid.plant_cases"

#: kind -> case class, or ``"module:Class"`` (imported on first use)
_REGISTRY: dict[str, type[PlantCase] | str] = {
    "three_mass": "rcrid.cases.three_mass:ThreeMassCase",
    "two_mass": "rcrid.cases.two_mass:TwoMassCase",
    "reticle_stage": "rcrid.cases.reticle_stage:ReticleStageCase",
    "state_space": "rcrid.cases.state_space:StateSpaceCase",
    "frf": "rcrid.cases.frf:FRFCase",
    "fmu": "rcrid.cases.fmu:FMUCase",
}
_entry_points_loaded = False


def register_case(kind: str, cls: type[PlantCase] | str) -> None:
    """Register the plant case class ``cls`` (or its ``"module:Class"`` path) for ``kind``.

    A later registration of the same kind replaces the earlier one.

    Examples
    --------
    ::

        from rcrid.cases import PlantCase, register_case

        class MyCase(PlantCase):
            kind = "my_stage"
            ...

        register_case("my_stage", MyCase)

    Installed packages can also register cases through the entry-point group
    ``rcrid.plant_cases`` (name = kind, value = ``module:Class``), loaded on first use.
    """
    if not isinstance(kind, str) or not kind.isidentifier():
        raise InputError(f"a plant kind must be an identifier, got {kind!r}")
    if not isinstance(cls, str):
        if not (isinstance(cls, type) and issubclass(cls, PlantCase)):
            raise InputError(f"register_case({kind!r}, ...): expected a PlantCase subclass, "
                             f"got {cls!r}")
        if cls.kind != kind:
            cls.kind = kind
    _REGISTRY[kind] = cls


def unregister_case(kind: str) -> None:
    """Remove ``kind`` from the registry (no error if absent)."""
    _REGISTRY.pop(kind, None)


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        _REGISTRY.setdefault(ep.name, ep.value)


def known_kinds() -> tuple[str, ...]:
    """The registered plant kinds, sorted."""
    _load_entry_points()
    return tuple(sorted(_REGISTRY))


def get_case(kind: str) -> type[PlantCase]:
    """The case class of ``kind`` (imported on first use)."""
    _load_entry_points()
    entry = _REGISTRY.get(kind)
    if entry is None:
        raise InputError(f"plant.kind = {kind!r}: unknown plant kind; known: "
                         + ", ".join(known_kinds()))
    if isinstance(entry, str):
        mod, _, name = entry.partition(":")
        cls = getattr(importlib.import_module(mod), name)
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls
    return entry


def _kinds_with(key: str) -> list[str]:
    return [k for k in known_kinds() if key in get_case(k).plant_keys]


# the base class names the kinds that take a plant key in its messages; it does not import
# the registry (which imports it)
_base._kinds_with = _kinds_with


def case_for(study) -> PlantCase:
    """The plant case bound to ``study`` (a new instance; it caches what it loads)."""
    return get_case(study.plant.kind)(study)


def load_controller_for_study(path, study):
    """A controller file for ``study``: outputs in V, size checked against the plant
    (:meth:`PlantCase.load_deploy_controller`); returns ``(StateSpace, doc)``."""
    return case_for(study).load_deploy_controller(path)


def setup_for_study(study, workdir, controller=None, *, versions=(2, 3), run_dir=None):
    """The co-simulation setup of a study (:meth:`PlantCase.setup`).

    ``controller`` is a continuous or discrete controller in V as designed (on the block
    for a reticle study); default: the case's experimental controller on its model.
    ``run_dir``: the run folder the controller comes from; a case without a model of the
    machine (``kind = "frf"``, ``"fmu"``) takes the identified model from it
    (``artifacts/identified_model.npz``).
    """
    case = case_for(study)
    if case.needs_identified_model and run_dir is not None:
        from pathlib import Path

        import control
        import numpy as np

        p = Path(run_dir) / "artifacts" / "identified_model.npz"
        if not p.is_file():
            raise InputError(f"{run_dir}: no identified model (artifacts/identified_model.npz)"
                             "; run the study first (rcrid run)")
        with np.load(p, allow_pickle=False) as z:
            case.use_identified_model(control.ss(z["A"], z["B"], z["C"], z["D"]), int(z["nx"]))
    return case.setup(workdir, controller, versions=versions)


def cosim_study(study, workdir, *, controller=None, engine: str = "c",
                fmi_version: int = 2, duration_s: float | None = None):
    """Build the FMUs of a study and run its ``[cosim]`` scenario.

    Returns ``(CosimResult, CosimSetup)``; see :func:`setup_for_study` for ``controller``.
    """
    setup = setup_for_study(study, workdir, controller=controller, versions=(fmi_version,))
    sc = scenario_from_study(study, setup, duration_s=duration_s)
    return setup.run(sc, engine=engine, fmi_version=fmi_version), setup


def scenario_from_study(study, setup, *, duration_s: float | None = None):
    """The ``[cosim]`` scenario of a study for a setup
    (:meth:`rcrid.sim.setup.CosimSetup.scenario` of ``study.cosim``, named after the study);
    ``duration_s`` overrides ``cosim.duration_s``."""
    return setup.scenario(study.cosim, name=f"{study.name}:cosim", duration_s=duration_s)
