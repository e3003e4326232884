"""Run folders: layout, manifest, refusal to overwrite, unwritable output, failures."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from rcrid.errors import RunFolderError
from rcrid.runfolder import (
    MANIFEST_PACKAGES,
    SCHEMA_VERSION,
    RunFolder,
    check_output_dir,
    file_sha256,
)
from rcrid.study import load_study

REPO = Path(__file__).resolve().parents[1]
STUDY = REPO / "studies" / "three_mass_3p5hz.toml"


def _read(p: Path) -> dict:
    return json.loads(p.read_text())


def test_layout_manifest_and_results(tmp_path):
    study = load_study(STUDY)
    out = tmp_path / "run"
    handlers_before = list(logging.getLogger().handlers)
    with RunFolder(out, command="test", study=study, argv=["rcrid", "test"]) as run:
        logging.getLogger("rcrid.something").debug("a debug line from rcrid")
        run.results["fbw_hz"] = study.design.fbw_hz
        np.save(run.artifact("x.npy"), np.arange(3))
        run.add_artifact("x", run.artifact("x.npy"))
    assert logging.getLogger().handlers == handlers_before  # log file detached
    for name in ("results.json", "manifest.json", "log.txt", "study.toml", "study.json"):
        assert (out / name).is_file(), name
    assert (out / "figures").is_dir() and (out / "artifacts").is_dir()

    m = _read(out / "manifest.json")
    assert m["schema_version"] == SCHEMA_VERSION and m["status"] == "ok"
    assert set(MANIFEST_PACKAGES) <= set(m["packages"])
    assert m["packages"]["numpy"] == np.__version__
    assert m["study"]["file_sha256"] == file_sha256(STUDY)
    assert m["study"]["content_hash"] == study.hash()
    assert m["start_time"] <= m["end_time"] and m["duration_s"] >= 0
    assert m["platform"]["system"] and m["python"]["version"]
    assert m["argv"] == ["rcrid", "test"]

    r = _read(out / "results.json")
    assert r["schema_version"] == SCHEMA_VERSION and r["status"] == "ok"
    assert r["fbw_hz"] == 3.5 and r["artifacts"] == {"x": "artifacts/x.npy"}
    assert r["study"] == "three_mass_3p5hz" and r["study_hash"] == study.hash()
    assert r["versions"]["scipy"] is not None
    assert "a debug line from rcrid" in (out / "log.txt").read_text()
    assert _read(out / "study.json")["design"]["fbw_hz"] == 3.5
    assert (out / "study.toml").read_bytes() == STUDY.read_bytes()


def test_refuses_non_empty_folder_without_force(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    with pytest.raises(RunFolderError, match="not empty.*--force"):
        RunFolder(out, command="test")
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]  # untouched
    # a finished run folder is refused too
    done = tmp_path / "done"
    with RunFolder(done, command="test"):
        pass
    with pytest.raises(RunFolderError, match="not empty"):
        RunFolder(done, command="test")


def test_force_writes_into_folder_and_deletes_nothing(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    (out / "results.json").write_text("{}")
    with RunFolder(out, command="test", force=True) as run:
        run.results["x"] = 1
    assert (out / "precious.txt").read_text() == "keep me"
    assert _read(out / "results.json")["x"] == 1


def test_empty_existing_folder_is_fine(tmp_path):
    with RunFolder(tmp_path, command="test"):
        pass
    assert (tmp_path / "manifest.json").is_file()


def test_unwritable_output_reported_before_work(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    with pytest.raises(RunFolderError, match="not a folder"):
        RunFolder(a_file, command="test")
    with pytest.raises(RunFolderError, match="cannot write to output folder"):
        check_output_dir(a_file / "sub")


def test_permission_denied_is_reported_before_work(tmp_path, monkeypatch):
    # as root, folder permissions do not stop writes, so emulate the OS refusing
    def deny(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("rcrid.runfolder.tempfile.mkstemp", deny)
    with pytest.raises(RunFolderError, match="cannot write to output folder.*Permission denied"):
        RunFolder(tmp_path / "run", command="test")
    assert not (tmp_path / "run" / "manifest.json").exists()


def test_failure_is_recorded_and_propagates(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ZeroDivisionError), RunFolder(out, command="test") as run:
        with run.stage("first"):
            run.results["first"] = 1
        with run.stage("second"):
            1 / 0  # noqa: B018
    r = _read(out / "results.json")
    assert r["status"] == "failed" and "ZeroDivisionError" in r["error"]
    assert r["stages"]["first"]["status"] == "ok" and r["first"] == 1
    assert r["stages"]["second"]["status"] == "failed"
    assert "ZeroDivisionError" in r["stages"]["second"]["error"]
    assert r["stages"]["first"]["seconds"] >= 0
    m = _read(out / "manifest.json")
    assert m["status"] == "failed" and m["end_time"]
    assert "stage second failed" in (out / "log.txt").read_text()


def test_paths_stay_inside_the_folder(tmp_path):
    with RunFolder(tmp_path / "run", command="test") as run:
        assert run.figure("bode.png").parent == (tmp_path / "run" / "figures").resolve()
        assert run.artifact("c/ctrl.c").parent.name == "c"
        with pytest.raises(RunFolderError):
            run.artifact("../escape.txt")
        with pytest.raises(RunFolderError, match="outside"):
            run.add_artifact("x", tmp_path / "elsewhere.txt")


def test_a_caught_stage_failure_still_marks_the_run_failed(tmp_path):
    out = tmp_path / "run"
    with RunFolder(out, command="test") as run:
        try:
            with run.stage("flaky"):
                raise RuntimeError("no convergence")
        except RuntimeError:
            pass  # the command goes on with the other stages
        with run.stage("after"):
            pass
    r = _read(out / "results.json")
    assert r["status"] == "failed" and "flaky" in r["error"]
    assert r["stages"]["after"]["status"] == "ok"
    assert _read(out / "manifest.json")["status"] == "failed"
