"""Provenance of the generated C: header contents, and `rcrid codegen` on a run's deployed
controller file regenerates the run's C sources byte for byte."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys

import pytest

from rcrid import __version__, pipeline
from rcrid.study import loads_study

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not available")

SMALL = """
[study]
name = "prov_small"
[plant]
kind = "three_mass"
[frf]
n_points = 300
[design]
fbw_hz = 3.5
orders = [2, 4]
[synthesis]
dk_max_iter = 1
d_order = 2
[deploy]
name = "pctl"
fault_hold_samples = 7
[cosim]
duration_s = 0.1
move_time_s = 0.05
[hil]
duration_s = 0.02
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("prov") / "run"
    study = loads_study(SMALL)
    pipeline.run_pipeline(study, out, echo=None)
    return study, out


def test_header_names_its_provenance(run):
    study, out = run
    dep = out / "artifacts" / "deploy"
    h = (dep / "controller" / "pctl.h").read_text()
    ctrl = dep / "controller.npz"
    core = (dep / "controller" / "rcrid_ctrl_core.h").read_bytes()
    assert f"rcrid {__version__}" in h
    assert f"Study hash      : {study.hash()}" in h
    assert f"Controller file : sha256 {hashlib.sha256(ctrl.read_bytes()).hexdigest()}" in h
    assert f"sha256 {hashlib.sha256(core).hexdigest()}" in h
    assert "Discretization  : Tustin, prewarped at " in h and "fs = 10000 Hz; prewarp " in h
    assert "Coefficients    : sha256 " in h
    assert "pctl_FAULT_HOLD 7u" in h
    # default plausibility limit: 10 x max(|move|, 1 mm) = 10 mm
    assert "|r - y| <= 0.01 (plausibility limit)" in h


def test_rcrid_codegen_reproduces_the_deployed_sources(run, tmp_path):
    _, out = run
    dep = out / "artifacts" / "deploy"
    # the run folder may move: regenerate from a copy elsewhere
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    shutil.copy2(dep / "controller.npz", moved / "controller.npz")
    res = subprocess.run([sys.executable, "-m", "rcrid", "codegen", str(moved / "controller.npz"),
                          "--out", str(tmp_path / "regen"), "--fmi", "2"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for f in ("pctl.h", "pctl.c", "rcrid_ctrl_core.h"):
        a = (dep / "controller" / f).read_bytes()
        b = (tmp_path / "regen" / f).read_bytes()
        assert a == b, f
