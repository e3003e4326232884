"""Shared fixtures (the plant FMUs, built once per test session into ``fmus/build``; one
small study run) and the scheduling of the tests on pytest-xdist workers.

``make test`` runs the suite on one worker per core (``-n auto --dist loadgroup``). Every
test file is then one work unit (as ``--dist loadfile``), so that module fixtures -- a
reduced study run, built FMUs -- are made once, unless tests name an ``xdist_group``
themselves: the reduced run of each shipped study is a group of its own (test_studies_e2e),
and test_pipeline and test_api share one. The most expensive units are handed out first
(:data:`HEAVY_FIRST`), so that no worker starts a long one when the others are done.
Each worker keeps BLAS to one thread: the workers already use every core.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

#: work units (xdist group or test file) scheduled first, most expensive first
#: (measured with ``--durations``); the rest follow in file order
HEAVY_FIRST = (
    "test_cases.py",
    "test_integrity.py",
    "study_reticle_stage",
    "study_two_mass",
    "test_verify.py",
    "test_your_system_doc.py",
    "small_run",
    "test_cosim_cli.py",
    "test_hil_cli.py",
    "study_three_mass_3p5hz",
    "test_certify.py",
    "study_three_mass_345hz",
    "study_three_mass_0p45hz",
)

_BLAS_LIMIT = None


def pytest_configure(config):
    global _BLAS_LIMIT
    if hasattr(config, "workerinput"):  # an xdist worker: one BLAS thread
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            return
        _BLAS_LIMIT = threadpool_limits(limits=1, user_api="blas")


def pytest_xdist_auto_num_workers(config):
    """Workers for ``-n auto``: the CPUs this process may run on (its affinity, capped by a
    cgroup v2 CPU quota as in a container), not the machine's physical cores (xdist's
    default counts one core for two hyper-threads, and a container's host's cores)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        n = os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        pass
    return max(1, n)


def _group(item) -> str | None:
    names = sorted({str(m.args[0] if m.args else m.kwargs.get("name", "default"))
                    for m in item.iter_markers("xdist_group")})
    return "_".join(names) or None


def pytest_collection_modifyitems(config, items):
    """On an xdist worker with ``--dist loadgroup``: a test without an ``xdist_group`` is
    put in the group of its file, and the groups of :data:`HEAVY_FIRST` come first (every
    worker collects the same order, as xdist requires)."""
    if not (hasattr(config, "workerinput") and config.getoption("loadgroup", False)):
        return
    for item in items:
        if _group(item) is None:
            item.add_marker(pytest.mark.xdist_group(Path(str(item.path)).name))
    rank = {g: i for i, g in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda it: rank.get(_group(it), len(rank)))  # stable: file order kept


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


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """The small three-mass study of ``_small_study.SMALL`` run through every stage with
    :func:`rcrid.run_study`: ``(study, run folder, results)``. Shared by test_pipeline and
    test_api (both in the xdist group ``small_run``, so one worker runs it once); tests
    must not change the folder (copy it first)."""
    from _small_study import SMALL

    import rcrid
    from rcrid.study import loads_study

    out = tmp_path_factory.mktemp("small") / "run"
    study = loads_study(SMALL)
    return study, out, rcrid.run_study(study, out)
