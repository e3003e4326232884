"""Every command refuses hostile input as a user error: exit status 2, exactly one line on
stderr that names the file, and nothing written (no output folder, no stray files).

Each case runs ``python -m rcrid`` in a fresh working directory holding only the inputs.
"""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest

STUDY = """
[study]
name = "hostile"
[plant]
kind = "three_mass"
[design]
fbw_hz = 3.5
orders = [2, 4]
"""


def _study_with(frf_file=None, plant_file=None) -> str:
    text = STUDY
    if plant_file:
        text = text.replace('kind = "three_mass"', f'kind = "three_mass"\nfile = "{plant_file}"')
    if frf_file:
        text += f'[frf]\nsource = "file"\nfile = "{frf_file}"\n'
    return text


def _make_inputs(d: Path) -> None:
    """The hostile files, all in ``d``."""
    from rcrid.ctrlio import save_controller
    from rcrid.frf import FRF, save_frf
    from rcrid.plants import plant_file

    rng = np.random.default_rng(0)
    (d / "empty.toml").write_bytes(b"")
    (d / "good_study.toml").write_text(STUDY)
    (d / "empty.npz").write_bytes(b"")
    (d / "binary.toml").write_bytes(bytes(rng.integers(0, 256, 4096, dtype=np.uint8)))
    (d / "binary.csv").write_bytes(bytes(rng.integers(0, 256, 4096, dtype=np.uint8)))
    (d / "folder.toml").mkdir()
    (d / "folder.npz").mkdir()
    with open(d / "huge.csv", "wb") as fh:  # sparse, 300 MiB apparent size
        fh.truncate(300 * 2**20)
    f = np.linspace(1.0, 100.0, 50)
    good_frf = save_frf(FRF(f, 1.0 / (1j * f) ** 2), d / "good_frf.npz")
    (d / "trunc_frf.npz").write_bytes(good_frf.read_bytes()[:300])
    np.savez(d / "object_frf.npz", f_hz=f, H=np.array([None] * 50, dtype=object))
    save_frf(FRF(f, np.ones((50, 2, 2))), d / "two_by_two.npz")
    save_frf(FRF(f, np.zeros((50, 1, 1))), d / "zero.csv")
    C = control.ss([[-10.0]], [[1.0]], [[5.0]], [[0.1]])
    good = save_controller(d / "ctrl.npz", C, output_units="V")
    (d / "trunc.npz").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    np.savez(d / "object.npz", A=np.array([None], dtype=object), B=[[1.0]], C=[[1.0]],
             D=[[0.0]])
    (d / "pickle.npz").write_bytes(pickle.dumps({"A": 1}))
    save_controller(d / "ctrl2x2.npz", control.ss(-np.eye(2), np.eye(2), np.eye(2),
                                                  np.zeros((2, 2))), output_units="V")
    shutil.copy(plant_file("three_mass"), d / "ok_plant.toml")
    text = plant_file("three_mass").read_text()
    (d / "unknown_param.toml").write_text(text.replace(
        "[parameters]\n", '[parameters]\nm4 = { value = 2.0, unit = "kg", why = "typo" }\n'))
    (d / "evil_name.toml").write_text(text.replace('name = "three_mass"', 'name = "../evil"'))
    (d / "space_name.toml").write_text(text.replace('name = "three_mass"', 'name = "a b"'))
    for name in ("trunc_frf.npz", "object_frf.npz", "binary.csv", "two_by_two.npz",
                 "zero.csv", "huge.csv", "folder.npz", "missing.npz"):
        (d / f"study_{Path(name).stem}.toml").write_text(_study_with(frf_file=name))
    (d / "study_plant_unknown.toml").write_text(_study_with(plant_file="unknown_param.toml"))
    # run folders whose controller file is hostile
    for name, ctrl in (("run_trunc", "trunc.npz"), ("run_2x2", "ctrl2x2.npz")):
        r = d / name
        (r / "artifacts").mkdir(parents=True)
        (r / "study.toml").write_text(STUDY)
        shutil.copy(d / ctrl, r / "artifacts" / "controller.npz")
        (r / "results.json").write_text(json.dumps(
            {"artifacts": {"controller": "artifacts/controller.npz"}}))
    # a run folder whose last run failed (the artifacts are an earlier run's), and one whose
    # results belong to another study than its study.toml
    from rcrid.study import loads_study

    for name, status, text in (("run_failed", "failed", STUDY),
                               ("run_other_study", "ok", STUDY.replace("fbw_hz = 3.5",
                                                                       "fbw_hz = 4.0"))):
        r = d / name
        (r / "artifacts").mkdir(parents=True)
        (r / "study.toml").write_text(STUDY)
        shutil.copy(d / "ctrl.npz", r / "artifacts" / "controller.npz")
        (r / "results.json").write_text(json.dumps(
            {"status": status, "study_hash": loads_study(text).hash(),
             "artifacts": {"controller": "artifacts/controller.npz"}}))
    # a discrete controller file (its sample time would be ignored by a continuous reader)
    np.savez(d / "discrete_ctrl.npz", A=[[0.9]], B=[[1.0]], C=[[1.0]], D=[[0.0]], Ts=1e-3)
    (d / "study_discrete_ctrl.toml").write_text(
        STUDY + '[controller]\nkind = "file"\nfile = "discrete_ctrl.npz"\n')
    r = d / "run_badjson"
    (r / "artifacts").mkdir(parents=True)
    (r / "study.toml").write_text(STUDY)
    (r / "results.json").write_text("{not json")
    (d / "notarun").mkdir()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("hostile_inputs")
    _make_inputs(d)
    return d


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(d.rglob("*"))}


OUT = "out"

CASES = {
    # rcrid run STUDY
    "run-missing": ["run", "missing.toml", "--out", OUT],
    "run-empty": ["run", "empty.toml", "--out", OUT],
    "run-binary": ["run", "binary.toml", "--out", OUT],
    "run-folder": ["run", "folder.toml", "--out", OUT],
    "run-frf-truncated": ["run", "study_trunc_frf.toml", "--out", OUT],
    "run-frf-object": ["run", "study_object_frf.toml", "--out", OUT],
    "run-frf-binary-csv": ["run", "study_binary.toml", "--out", OUT],
    "run-frf-2x2": ["run", "study_two_by_two.toml", "--out", OUT],
    "run-frf-zero": ["run", "study_zero.toml", "--out", OUT],
    "run-frf-huge": ["run", "study_huge.toml", "--out", OUT],
    "run-frf-folder": ["run", "study_folder.toml", "--out", OUT],
    "run-frf-missing": ["run", "study_missing.toml", "--out", OUT],
    "run-plant-unknown-param": ["run", "study_plant_unknown.toml", "--out", OUT],
    # rcrid study STUDY
    "study-empty": ["study", "empty.toml"],
    "study-binary": ["study", "binary.toml"],
    "study-folder": ["study", "folder.toml"],
    "study-frf-2x2": ["study", "study_two_by_two.toml"],
    "study-frf-object": ["study", "study_object_frf.toml"],
    "study-frf-missing": ["study", "study_missing.toml"],
    "study-plant-unknown-param": ["study", "study_plant_unknown.toml"],
    "study-discrete-controller-file": ["study", "study_discrete_ctrl.toml"],
    "run-discrete-controller-file": ["run", "study_discrete_ctrl.toml", "--out", OUT],
    # rcrid sweep STUDY
    "sweep-missing": ["sweep", "missing.toml", "--fbw-min", "1", "--fbw-max", "2", "--n", "2",
                      "--out", OUT],
    "sweep-frf-object": ["sweep", "study_object_frf.toml", "--fbw-min", "1", "--fbw-max", "2",
                         "--n", "2", "--out", OUT],
    # rcrid cexp
    "cexp-missing": ["cexp", "missing.toml", "--json", f"{OUT}.json"],
    "cexp-binary": ["cexp", "binary.toml", "--json", f"{OUT}.json"],
    "cexp-negative-fbw": ["cexp", "-5", "--json", f"{OUT}.json"],
    "cexp-plant-unknown-param": ["cexp", "study_plant_unknown.toml", "--json", f"{OUT}.json"],
    # rcrid codegen CONTROLLER
    "codegen-missing": ["codegen", "missing.npz", "--out", OUT],
    "codegen-empty": ["codegen", "empty.npz", "--out", OUT],
    "codegen-truncated": ["codegen", "trunc.npz", "--out", OUT],
    "codegen-object": ["codegen", "object.npz", "--out", OUT],
    "codegen-pickle": ["codegen", "pickle.npz", "--out", OUT],
    "codegen-folder": ["codegen", "folder.npz", "--out", OUT],
    "codegen-binary": ["codegen", "binary.csv", "--out", OUT],
    "codegen-bad-name": ["codegen", "ctrl.npz", "--out", OUT, "--name", "../x"],
    # a discrete controller at 1 kHz asked for at 10 kHz: a contradiction, not the 1 kHz one
    "codegen-discrete-fs-contradiction": ["codegen", "discrete_ctrl.npz", "--out", OUT,
                                          "--fs", "10000"],
    "codegen-plant-unknown-param": ["codegen", "ctrl.npz", "--out", OUT, "--plant",
                                    "unknown_param.toml"],
    # rcrid build-fmus PLANT_FILE
    "build-fmus-missing": ["build-fmus", "missing.toml", "--out", OUT],
    "build-fmus-empty": ["build-fmus", "empty.toml", "--out", OUT],
    "build-fmus-binary": ["build-fmus", "binary.toml", "--out", OUT],
    "build-fmus-folder": ["build-fmus", "folder.toml", "--out", OUT],
    "build-fmus-unknown-param": ["build-fmus", "unknown_param.toml", "--out", OUT],
    "build-fmus-dotdot-name": ["build-fmus", "evil_name.toml", "--out", OUT],
    "build-fmus-space-name": ["build-fmus", "space_name.toml", "--out", OUT],
    # rcrid cosim STUDY_OR_RUN
    "cosim-missing": ["cosim", "missing.toml", "--out", OUT],
    "cosim-not-a-run": ["cosim", "notarun", "--out", OUT],
    "cosim-controller-truncated": ["cosim", "three_mass_345hz", "--controller-file",
                                   "trunc.npz", "--out", OUT],
    "cosim-controller-object": ["cosim", "three_mass_345hz", "--controller-file",
                                "object.npz", "--out", OUT],
    "cosim-controller-2x2": ["cosim", "three_mass_345hz", "--controller-file", "ctrl2x2.npz",
                             "--out", OUT],
    "cosim-controller-folder": ["cosim", "three_mass_345hz", "--controller-file",
                                "folder.npz", "--out", OUT],
    "cosim-run-truncated": ["cosim", "run_trunc", "--out", OUT],
    "cosim-run-bad-results": ["cosim", "run_badjson", "--out", OUT],
    # rcrid hil STUDY_OR_RUN
    "hil-missing": ["hil", "missing.toml", "--out", OUT],
    "hil-not-a-run": ["hil", "notarun", "--out", OUT],
    "hil-run-truncated": ["hil", "run_trunc", "--out", OUT],
    "hil-run-2x2": ["hil", "run_2x2", "--out", OUT],
    # a run folder is all of one run: not one whose last run failed, nor another study's
    "cosim-run-failed": ["cosim", "run_failed", "--out", OUT],
    "hil-run-failed": ["hil", "run_failed", "--out", OUT],
    "cosim-run-other-study": ["cosim", "run_other_study", "--out", OUT],
    "hil-run-other-study": ["hil", "run_other_study", "--out", OUT],
    # --junit FILE never clobbers a file, and is refused before any work
    "run-junit-existing": ["run", "three_mass_345hz", "--out", OUT, "--junit", "empty.toml"],
    "run-junit-force-not-junit": ["run", "three_mass_345hz", "--out", OUT, "--force",
                                  "--junit", "binary.toml"],
    "run-junit-folder": ["run", "three_mass_345hz", "--out", OUT, "--junit", "folder.toml"],
    "run-junit-is-the-study": ["run", "good_study.toml", "--out", OUT, "--force", "--junit",
                               "good_study.toml"],
    "cosim-junit-existing": ["cosim", "three_mass_345hz", "--out", OUT, "--junit",
                             "empty.npz"],
    "hil-junit-force-not-junit": ["hil", "three_mass_345hz", "--out", OUT, "--force",
                                  "--junit", "good_frf.npz"],
}


#: run as a real ``python -m rcrid`` process (one per command); the rest run in-process
#: through :func:`rcrid.cli.main`, which is what the process runs, to keep the suite fast
SUBPROCESS = {"run-frf-2x2", "study-binary", "sweep-frf-object", "cexp-binary",
              "codegen-truncated", "build-fmus-dotdot-name", "cosim-controller-object",
              "hil-run-truncated"}


def _workdir(inputs: Path, tmp_path: Path) -> Path:
    work = tmp_path / "work"
    shutil.copytree(inputs, work, symlinks=True, ignore=shutil.ignore_patterns("huge.csv"))
    with open(work / "huge.csv", "wb") as fh:  # sparse (a copy would write 300 MiB)
        fh.truncate(300 * 2**20)
    return work


def _check(rc: int, stderr: str, before: dict, after: dict) -> None:
    lines = stderr.strip().splitlines()
    assert rc == 2, (rc, stderr)
    assert len(lines) == 1, stderr
    assert lines[0].startswith("rcrid: error: "), lines[0]
    assert "Traceback" not in stderr
    assert after == before, sorted(set(after) ^ set(before))


@pytest.mark.parametrize("case", sorted(SUBPROCESS))
def test_hostile_input_process(inputs, tmp_path, case):
    work = _workdir(inputs, tmp_path)
    before = _snapshot(work)
    r = subprocess.run([sys.executable, "-m", "rcrid", *CASES[case]], cwd=work,
                       capture_output=True, text=True, timeout=300)
    _check(r.returncode, r.stderr, before, _snapshot(work))


@pytest.mark.parametrize("case", sorted(set(CASES) - SUBPROCESS))
def test_hostile_input(inputs, tmp_path, case, monkeypatch, capfd):
    from rcrid.cli import main

    work = _workdir(inputs, tmp_path)
    before = _snapshot(work)
    monkeypatch.chdir(work)
    rc = main(list(CASES[case]))
    _check(rc, capfd.readouterr().err, before, _snapshot(work))


def test_every_command_is_covered():
    from rcrid.cli import COMMAND_MODULES

    covered = {c.split("-")[0] if not c.startswith("build-fmus") else "build_fmus"
               for c in CASES}
    assert set(COMMAND_MODULES) - {"demo"} <= covered
    assert {CASES[c][0] for c in SUBPROCESS} == {a[0] for a in CASES.values()}
