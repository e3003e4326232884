"""Shared fixtures: the plant FMUs are built once per test session into ``fmus/build``."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmus_build_dir() -> Path:
    """``fmus/build`` of the source tree (git-ignored); created if missing."""
    d = Path(__file__).resolve().parent.parent / "fmus" / "build"
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture(scope="session")
def plant_fmus(fmus_build_dir) -> dict:
    """Build the shipped plant FMUs: ``{(name, fmi_version): path}``, e.g.
    ``plant_fmus[("reticle_stage", 3)]`` -> ``fmus/build/reticle_stage_fmi3.fmu``."""
    from rcrid.codegen.plantfmu import build_default_plant_fmus

    return build_default_plant_fmus(fmus_build_dir)
