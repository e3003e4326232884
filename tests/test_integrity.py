"""Run-folder integrity: content-keyed cache, a cache that cannot execute code, movable run
folders, the run-folder lock, console output and file permissions."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rcrid import cli, pipeline, progress
from rcrid.cachefile import CacheEncodeError, CacheRefused, read_cache, write_cache
from rcrid.errors import RcridError
from rcrid.study import loads_study

REPO = Path(__file__).resolve().parents[1]

SMALL = """
[study]
name = "integ_small"
[plant]
kind = "three_mass"
[frf]
n_points = 300
[design]
fbw_hz = 3.5
orders = [2, 4]
[synthesis]
dk_max_iter = 2
d_order = 2
[cosim]
duration_s = 0.2
move_time_s = 0.1
[hil]
duration_s = 0.02
"""


@pytest.fixture(autouse=True)
def _restore_global_state():
    """cli.main configures logging and the progress switch: undo it after each test."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    rcrid_level = logging.getLogger("rcrid").level
    yield
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
    root.setLevel(level)
    logging.getLogger("rcrid").setLevel(rcrid_level)
    progress.set_quiet(False)


def _only(monkeypatch, *names):
    """Run only the named stages (fast end-to-end runs of the driver and its cache)."""
    monkeypatch.setattr(pipeline, "STAGES", [s for s in pipeline.STAGES if s.name in names])


def _status(res):
    return {k: v["status"] for k, v in res["stages"].items()}


def _frf_file_study(tmp_path: Path) -> tuple:
    from rcrid.frf import FRF, save_frf
    from rcrid.plants import three_mass

    data = tmp_path / "data"
    data.mkdir()
    f = np.logspace(-2, 3, 200)
    save_frf(FRF.from_system(three_mass(), f), data / "meas.npz")
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL.replace('[frf]\nn_points = 300',
                                  '[frf]\nsource = "file"\nfile = "data/meas.npz"'))
    from rcrid.study import load_study

    return load_study(toml), data / "meas.npz"


# --------------------------------------------------------------------------------------------
# the cache follows the content of input files
# --------------------------------------------------------------------------------------------
def test_an_frf_file_edited_in_place_reaches_the_frf_stage(tmp_path, monkeypatch):
    from rcrid.frf import FRF, load_frf, save_frf

    _only(monkeypatch, "frf")
    study, path = _frf_file_study(tmp_path)
    out = tmp_path / "run"
    pipeline.run_pipeline(study, out, echo=None)
    old = load_frf(path)
    # edit in place: same name, same size of grid, H scaled by 3
    save_frf(FRF(old.f_hz, 3 * old.H), path)
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert res["stages"]["frf"]["status"] == "ok"  # recomputed, not "cached"
    got = load_frf(out / res["artifacts"]["frf"])
    np.testing.assert_allclose(got.H, 3 * old.H, rtol=1e-12)
    m = json.loads((out / "manifest.json").read_text())
    from rcrid.runfolder import file_sha256

    assert file_sha256(path) in m["study"]["input_files"].values()
    # unchanged content (rewritten, new mtime): cached again
    save_frf(FRF(old.f_hz, 3 * old.H), path)
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert res["stages"]["frf"]["status"] == "cached"


def test_every_file_valued_study_key_reaches_the_stage_keys(tmp_path):
    study, path = _frf_file_study(tmp_path)
    assert set(study.input_files()) == {"frf.file"}
    k0 = pipeline.stage_keys(study)
    path.write_bytes(path.read_bytes() + b"\0")
    k1 = pipeline.stage_keys(study)
    assert all(k0[n] != k1[n] for n in k0)  # every stage depends on the FRF
    # plant.file: the same, by content
    plant = tmp_path / "three_mass.toml"
    plant.write_bytes((REPO / "fmus" / "three_mass.toml").read_bytes())
    s2 = study.replace({"plant.file": str(plant)})
    assert set(s2.input_files()) == {"frf.file", "plant.file"}
    k2 = pipeline.stage_keys(s2)
    plant.write_bytes(plant.read_bytes() + b"\n# edited\n")
    k3 = pipeline.stage_keys(s2)
    assert k2["frf"] != k3["frf"]


# --------------------------------------------------------------------------------------------
# cache files cannot execute code
# --------------------------------------------------------------------------------------------
class _Evil:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_pickle_in_the_cache_is_refused_and_recomputed(tmp_path, monkeypatch):
    _only(monkeypatch, "frf")
    study = loads_study(SMALL)
    out = tmp_path / "run"
    pipeline.run_pipeline(study, out, echo=None)
    marker = tmp_path / "pwned"
    evil = pickle.dumps({"key": pipeline.stage_keys(study)["frf"], "payload": _Evil(marker)})
    for name in ("frf.pkl", "frf.npz"):
        (out / "cache" / name).write_bytes(evil)
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert not marker.exists()
    assert res["stages"]["frf"]["status"] == "ok"  # recomputed
    assert "refused" in (out / "log.txt").read_text()
    # the recomputed entry is valid again
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert res["stages"]["frf"]["status"] == "cached"


@pytest.mark.parametrize("content", [b"", b"garbage", b"PK\x03\x04truncated",
                                     b"\x93NUMPY\x01\x00"])
def test_garbage_cache_files_are_refused(tmp_path, content):
    p = tmp_path / "x.npz"
    p.write_bytes(content)
    with pytest.raises(CacheRefused):
        read_cache(p, "k", tmp_path)


def _write_doc(path: Path, doc, **arrays):
    """A cache file with a valid MAC under this user's key (the decoder must still refuse
    what it holds)."""
    from rcrid.cachefile import _mac, _user_key

    members = {"__doc__": np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8), **arrays}
    mac = _mac(_user_key(), members)
    np.savez(path, __mac__=np.frombuffer(mac.encode(), dtype=np.uint8), **members)


@pytest.mark.parametrize("payload", [
    {"__t": "obj", "cls": "os:system", "v": {}},
    {"__t": "obj", "cls": "subprocess:Popen", "v": {}},
    {"__t": "obj", "cls": "rcrid.pipeline:Path", "v": {}},  # re-exported, not rcrid's
    {"__t": "obj", "cls": "rcrid.__main__:x", "v": {}},
    # rcrid's own packages are rcrid.codegen and rcrid.hil: top-level packages of these names
    # belong to somebody else and are never imported from a cache file
    {"__t": "obj", "cls": "hil.dbc:HILSignals", "v": {}},
    {"__t": "obj", "cls": "codegen:X", "v": {}},
    {"__t": "obj", "cls": "rcrid.frf:FRF", "v": {"__class__": 1}},
    {"__t": "path", "rel": "../outside"},
    {"__t": "nd", "dtype": "|O", "shape": [1], "v": [1]},
    {"__t": "nd", "dtype": "<f8", "shape": [2], "ref": "a0"},  # missing member
    {"__t": "unknown"},
])
def test_crafted_cache_documents_are_refused(tmp_path, payload):
    p = tmp_path / "x.npz"
    _write_doc(p, {"format": "rcrid-stage-cache", "version": 1, "key": "k", "payload": payload})
    with pytest.raises(CacheRefused) as info:
        read_cache(p, "k", tmp_path)
    assert "cache key" not in str(info.value)  # refused by the decoder, not only the MAC


def test_object_arrays_in_a_cache_file_are_refused(tmp_path):
    p = tmp_path / "x.npz"
    doc = {"format": "rcrid-stage-cache", "version": 1, "key": "k",
           "payload": {"__t": "nd", "dtype": "<f8", "shape": [1], "ref": "a0"}}
    text = json.dumps(doc).encode()
    np.savez(p, __doc__=np.frombuffer(text, dtype=np.uint8), __mac__=np.zeros(64, np.uint8),
             a0=np.array([_Evil(tmp_path / "m")], dtype=object))
    with pytest.raises(CacheRefused):
        read_cache(p, "k", tmp_path)
    assert not (tmp_path / "m").exists()


def test_cache_round_trip_keeps_types_values_and_relative_paths(tmp_path):
    import control

    from rcrid.frf import FRF

    root = tmp_path / "run"
    (root / "artifacts").mkdir(parents=True)
    (root / "artifacts" / "a.bin").write_bytes(b"x")
    ss = control.ss([[-1.0, 0], [0, -2]], [[1.0], [0]], [[1.0, 1]], [[0.0]], 0.01,
                    inputs=["u"], outputs=["y"], name="G")
    frf = FRF(np.logspace(0, 2, 100), np.ones(100) * (1 + 2j))
    payload = {"t": (1, 2.5, None, "s"), "i": {2: "two", (1, 2): [np.float32(1.5)]},
               "c": 1 - 1j, "b": bytearray(b"\x00\xff"), "set": frozenset({1, 2}),
               "big": np.arange(1000.0).reshape(10, 100), "small": np.array([1 + 1j, 2]),
               "nan": float("nan"), "ss": ss, "frf": frf, "strs": np.array(["a", "bc"]),
               "file": root / "artifacts" / "a.bin", "sfile": str(root / "artifacts/a.bin"),
               "outside": Path("/usr/lib"), "__t": "not a tag"}
    write_cache(root / "cache" / "s.npz", "k", payload, root)
    assert read_cache(root / "cache" / "s.npz", "other", root) is None
    moved = tmp_path / "moved"
    shutil.move(root, moved)
    back = read_cache(moved / "cache" / "s.npz", "k", moved)
    assert back["t"] == (1, 2.5, None, "s") and back["i"][2] == "two"
    assert back["i"][(1, 2)][0] == np.float32(1.5) and isinstance(back["i"][(1, 2)][0],
                                                                  np.float32)
    assert back["c"] == 1 - 1j and back["b"] == bytearray(b"\x00\xff")
    assert back["set"] == frozenset({1, 2}) and np.isnan(back["nan"])
    np.testing.assert_array_equal(back["big"], payload["big"])
    np.testing.assert_array_equal(back["small"], payload["small"])
    assert back["small"].dtype == complex and list(back["strs"]) == ["a", "bc"]
    assert isinstance(back["ss"], control.StateSpace) and back["ss"].dt == 0.01
    assert back["ss"].input_labels == ["u"] and back["ss"].name == "G"
    np.testing.assert_array_equal(back["ss"].A, ss.A)
    assert isinstance(back["frf"], FRF)
    np.testing.assert_array_equal(back["frf"].H, frf.H)
    assert back["file"] == moved / "artifacts" / "a.bin"  # follows the folder
    assert back["sfile"] == str(moved / "artifacts" / "a.bin")
    assert back["outside"] == Path("/usr/lib") and back["__t"] == "not a tag"
    # an entry whose files are gone is refused (recomputed)
    (moved / "artifacts" / "a.bin").unlink()
    with pytest.raises(CacheRefused, match="no longer exists"):
        read_cache(moved / "cache" / "s.npz", "k", moved)


def test_what_the_format_cannot_hold_is_not_cached(tmp_path):
    with pytest.raises(CacheEncodeError):
        write_cache(tmp_path / "x.npz", "k", {"f": lambda: 1}, tmp_path)
    with pytest.raises(CacheEncodeError):
        write_cache(tmp_path / "x.npz", "k", {"a": np.array([object()])}, tmp_path)
    assert not (tmp_path / "x.npz").exists()


# --------------------------------------------------------------------------------------------
# run folders can be moved and copied
# --------------------------------------------------------------------------------------------
def test_a_moved_or_copied_run_folder_reruns_from_its_cache(tmp_path, monkeypatch):
    # every stage but the (uncached, slow) report; the report once, at the end
    full = list(pipeline.STAGES)
    _only(monkeypatch, *[s.name for s in pipeline.STAGES if s.name != "report"])
    study = loads_study(SMALL)
    first = tmp_path / "first"
    res0 = pipeline.run_pipeline(study, first, echo=None)
    assert set(_status(res0).values()) == {"ok"}
    moved = tmp_path / "moved"
    shutil.move(first, moved)
    res1 = pipeline.run_pipeline(study, moved, force=True, echo=None)
    assert set(_status(res1).values()) == {"cached"}, _status(res1)
    assert res1["artifacts"] == res0["artifacts"]
    copy = tmp_path / "copy"
    subprocess.run(["cp", "-a", str(moved), str(copy)], check=True)
    # with the report: it is rebuilt (never cached) from the cached payloads of the copy
    monkeypatch.setattr(pipeline, "STAGES", full)
    res2 = pipeline.run_pipeline(study, copy, force=True, echo=None)
    st2 = _status(res2)
    assert st2.pop("report") == "ok" and set(st2.values()) == {"cached"}, st2
    assert res2["artifacts"].pop("report") == "report.html"
    assert res2["artifacts"] == res0["artifacts"]
    assert str(moved) not in (copy / "report.html").read_text()
    # a lost cosim cache reruns cosim with the FMUs of the copy (cached artifacts stage;
    # a [cosim] change would rerun artifacts too, since the frame layout is sized from it)
    for f in (copy / "cache").glob("cosim.*"):
        f.unlink()
    res3 = pipeline.run_pipeline(study, copy, force=True, echo=None)
    assert res3["stages"]["artifacts"]["status"] == "cached"
    assert res3["stages"]["cosim"]["status"] == "ok"
    assert res3["cosim"]["max_rel_deviation_from_reference"] < 1e-9
    text = json.dumps(res3)
    assert str(moved) not in text and str(first) not in text


# --------------------------------------------------------------------------------------------
# the run-folder lock
# --------------------------------------------------------------------------------------------
def test_a_second_run_into_a_busy_folder_fails_at_once(tmp_path):
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "rcrid", "run", str(toml), "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "manifest.json").exists():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        # freeze the first run while it holds the folder, so that it cannot finish before
        # the second one has tried (on a fast machine the small study takes seconds)
        os.kill(first.pid, signal.SIGSTOP)
        try:
            for extra in ([], ["--force"]):
                t0 = time.monotonic()
                second = subprocess.run(cmd + extra, capture_output=True, text=True,
                                        timeout=60)
                assert first.poll() is None, "the first run ended before the second started"
                assert second.returncode == 2, second.stderr
                lines = second.stderr.strip().splitlines()
                assert len(lines) == 1 and "in use by another rcrid run" in lines[0], lines
                assert f"pid {first.pid}" in lines[0]
                assert time.monotonic() - t0 < 30
        finally:
            os.kill(first.pid, signal.SIGCONT)
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, err
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "ok" and res["study"] == "integ_small"
    assert set(_status(res).values()) == {"ok"}
    for rel in res["artifacts"].values():
        assert (out / rel).is_file()


def test_the_lock_is_released_at_the_end_and_a_lone_lock_file_is_empty(tmp_path):
    from rcrid.runfolder import LOCK_NAME, RunFolder

    out = tmp_path / "run"
    with RunFolder(out, command="test"):
        with pytest.raises(RcridError, match="in use"):
            RunFolder(out, command="test", force=True)
    with RunFolder(out, command="test", force=True):
        pass
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / LOCK_NAME).write_text("123\n")
    with RunFolder(lone, command="test"):  # only a stale lock file: empty, and free
        pass


# --------------------------------------------------------------------------------------------
# console: one error line, --quiet, --verbose, interrupted stages
# --------------------------------------------------------------------------------------------
def _failing(monkeypatch, exc):
    def boom(ctx, p):
        raise exc

    st = [s for s in pipeline.STAGES if s.name == "frf"][0]
    monkeypatch.setattr(pipeline, "STAGES",
                        [pipeline.StageDef(st.name, st.what, st.sections, st.needs, boom)])


@pytest.mark.parametrize("flags", [[], ["--quiet"]])
def test_an_error_is_printed_once(tmp_path, monkeypatch, capsys, flags):
    _failing(monkeypatch, RcridError("synthetic failure"))
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL)
    out = tmp_path / "run"
    assert cli.main([*flags, "run", str(toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    hits = [ln for ln in err.splitlines() if "synthetic failure" in ln]
    assert len(hits) == 1, err
    assert hits[0].startswith("rcrid: error:")
    if flags:
        assert err.strip().splitlines() == hits  # --quiet: nothing but the error
    assert "synthetic failure" in (out / "log.txt").read_text()  # still logged


def test_an_interrupted_stage_is_recorded_as_interrupted(tmp_path, monkeypatch, capsys):
    _failing(monkeypatch, KeyboardInterrupt())
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL)
    out = tmp_path / "run"
    assert cli.main(["--quiet", "run", str(toml), "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rcrid: interrupted"]
    res = json.loads((out / "results.json").read_text())
    assert res["stages"]["frf"]["status"] == "interrupted"
    assert res["status"] == "interrupted" and "KeyboardInterrupt" not in json.dumps(res)
    assert res["interrupted_stage"] == "frf"


def test_console_levels_default_quiet_verbose(tmp_path, monkeypatch, capsys):
    _only(monkeypatch, "frf")
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL)
    assert cli.main(["run", str(toml), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "[1/1] frf" in err and "INFO" not in err  # stage lines, no log lines
    assert "stage frf: start" in (tmp_path / "a" / "log.txt").read_text()
    assert cli.main(["--quiet", "run", str(toml), "--out", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""
    assert cli.main(["run", "--verbose", str(toml), "--out", str(tmp_path / "c")]) == 0
    err = capsys.readouterr().err
    assert "INFO rcrid.runfolder: stage frf: start" in err and "[1/1] frf" in err


# --------------------------------------------------------------------------------------------
# file permissions
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_json_files_get_normal_permissions(tmp_path, umask):
    from rcrid.runfolder import RunFolder

    old = os.umask(umask)
    try:
        out = tmp_path / "run"
        with RunFolder(out, command="test", study=loads_study(SMALL)) as run:
            run.results["x"] = 1
        (tmp_path / "plain").write_text("x")
    finally:
        os.umask(old)
    want = stat.S_IMODE((tmp_path / "plain").stat().st_mode)
    assert want == 0o666 & ~umask
    for name in ("results.json", "manifest.json", "study.json", "log.txt"):
        assert stat.S_IMODE((out / name).stat().st_mode) == want, name


def test_a_cache_written_under_another_users_key_is_refused(tmp_path, monkeypatch):
    _only(monkeypatch, "frf")
    study = loads_study(SMALL)
    out = tmp_path / "run"
    monkeypatch.setenv("RCRID_CACHE_KEY_FILE", str(tmp_path / "their-key"))
    pipeline.run_pipeline(study, out, echo=None)  # "someone else" made this folder
    assert (tmp_path / "their-key").is_file()
    assert stat.S_IMODE((tmp_path / "their-key").stat().st_mode) == 0o600
    monkeypatch.setenv("RCRID_CACHE_KEY_FILE", str(tmp_path / "my-key"))
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert res["stages"]["frf"]["status"] == "ok"  # refused, recomputed
    assert "cache key" in (out / "log.txt").read_text()
    res = pipeline.run_pipeline(study, out, force=True, echo=None)
    assert res["stages"]["frf"]["status"] == "cached"  # now under my key
    # an altered array (same document) is refused as well
    p = out / "cache" / "frf.npz"
    with np.load(p) as z:
        members = {n: z[n] for n in z.files}
    big = next(n for n in members if n.startswith("a"))
    members[big] = members[big] * 2
    np.savez(p, **members)
    with pytest.raises(CacheRefused, match="cache key"):
        read_cache(p, pipeline.stage_keys(study)["frf"], out)


def test_classes_with_a_finalizer_are_never_rebuilt(tmp_path):
    from rcrid.cachefile import _mac, _user_key

    doc = {"format": "rcrid-stage-cache", "version": 1, "key": "k",
           "payload": {"__t": "obj", "cls": "rcrid.runfolder:RunFolder",
                       "v": {"_lock_fd": 0}}}
    text = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    mac = np.frombuffer(_mac(_user_key(), {"__doc__": text}).encode(), dtype=np.uint8)
    np.savez(tmp_path / "x.npz", __doc__=text, __mac__=mac)
    with pytest.raises(CacheRefused, match="finalizer"):
        read_cache(tmp_path / "x.npz", "k", tmp_path)


def test_the_study_copy_in_a_run_folder_resolves_paths_like_the_original(tmp_path, monkeypatch):
    from rcrid.study import load_study

    _only(monkeypatch, "frf")
    study, path = _frf_file_study(tmp_path)
    out = tmp_path / "runs" / "one"
    pipeline.run_pipeline(study, out, echo=None)
    again = load_study(out / "study.toml")  # relative "data/meas.npz" of the original
    assert again.original_input_files() == {"frf.file": path} and again == study
    # ... read from the copy the run kept, which has the content the run used
    kept = again.input_files()["frf.file"]
    assert kept == out / "inputs" / "frf.file" / "meas.npz"
    assert kept.read_bytes() == path.read_bytes()
    # a run of the copy records the original folder again, and keeps its own copy
    out2 = tmp_path / "runs" / "two"
    pipeline.run_pipeline(again, out2, echo=None)
    two = load_study(out2 / "study.toml")
    assert two.original_input_files() == {"frf.file": path}
    assert two.input_files()["frf.file"] == out2 / "inputs" / "frf.file" / "meas.npz"
    # a rerun into the folder itself reads its copy and leaves it as it is
    pipeline.run_pipeline(two, out2, force=True, echo=None)
    assert two.input_files()["frf.file"].read_bytes() == path.read_bytes()


def test_a_received_run_folder_cosimulates_without_the_original_inputs(tmp_path, monkeypatch):
    """A run folder sent to someone else (the input files not sent along): `rcrid cosim
    DIR` reads the inputs the run kept and equals the run's own co-simulation."""
    from rcrid.cli import main
    from rcrid.controllers import experimental_controller
    from rcrid.ctrlio import save_controller
    from rcrid.plants import three_mass

    data = tmp_path / "data"
    data.mkdir()
    # C_exp as a controller file: an input file that reaches the deployed controller
    save_controller(data / "cexp.npz", experimental_controller(3.5, three_mass()))
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL + '[controller]\nfile = "data/cexp.npz"\n')
    run = tmp_path / "run"
    monkeypatch.setattr(pipeline, "STAGES", [s for s in pipeline.STAGES
                                             if s.name not in ("hil", "report")])
    assert main(["--quiet", "run", str(toml), "--out", str(run)]) == 0
    received = tmp_path / "elsewhere" / "run"
    shutil.copytree(run, received)
    shutil.rmtree(data)
    toml.unlink()
    assert main(["--quiet", "cosim", str(received), "--out", str(tmp_path / "cs")]) == 0
    res_own = json.loads((run / "results.json").read_text())
    res_again = json.loads((tmp_path / "cs" / "results.json").read_text())
    own = np.load(run / res_own["artifacts"]["cosim_npz"])
    again = np.load(tmp_path / "cs" / res_again["artifacts"]["cosim_npz"])
    for k in ("y", "u", "v", "e"):
        scale = max(float(np.max(np.abs(own[k]))), 1e-300)
        assert np.max(np.abs(own[k] - again[k])) <= 1e-9 * scale, k


# --------------------------------------------------------------------------------------------
# the cache encoding, property-tested
# --------------------------------------------------------------------------------------------
_ROOT = Path("/nonexistent-run-root")
_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70),
    st.floats(allow_nan=False), st.text(max_size=8), st.binary(max_size=8),
    st.complex_numbers(allow_nan=False),
    st.builds(lambda parts: Path("/elsewhere", *parts),
              st.lists(st.sampled_from(["a", "b c", "d.e"]), max_size=3)),
)
_arrays = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32, np.int64, np.uint8, np.bool_,
                           np.complex128, np.dtype("<U3")]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=9),
)
_values = st.recursive(
    st.one_of(_scalars, _arrays),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.lists(inner, max_size=4).map(tuple),
        st.dictionaries(st.text(max_size=4), inner, max_size=4),
        st.dictionaries(st.integers(-5, 5), inner, max_size=3),
    ),
    max_leaves=12,
)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and bool(np.all((a == b) | ((a != a) & (b != b)))))
    if isinstance(a, dict):
        return (type(b) is dict and list(a) == list(b)
                and all(_same(a[k], b[k]) for k in a))
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(value=_values)
def test_cache_encoding_round_trips_any_supported_value(tmp_path, value):
    p = tmp_path / "v.npz"
    write_cache(p, "k", {"v": value}, _ROOT)
    back = read_cache(p, "k", _ROOT)
    assert _same(value, back["v"]), (value, back["v"])


def test_a_refused_cache_warns_once_on_the_console(tmp_path, monkeypatch, capsys):
    _only(monkeypatch, "frf", "experimental")
    toml = tmp_path / "s.toml"
    toml.write_text(SMALL)
    out = tmp_path / "run"
    monkeypatch.setenv("RCRID_CACHE_KEY_FILE", str(tmp_path / "their-key"))
    assert cli.main(["--quiet", "run", str(toml), "--out", str(out)]) == 0
    monkeypatch.setenv("RCRID_CACHE_KEY_FILE", str(tmp_path / "my-key"))
    capsys.readouterr()
    assert cli.main(["--quiet", "run", str(toml), "--out", str(out), "--force"]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if "refused" in ln]
    assert len(err) == 1 and "frf.npz" in err[0], err
    log = (out / "log.txt").read_text()
    assert "frf.npz refused" in log and "experimental.npz refused" in log


def test_a_compressed_cache_file_is_refused_before_reading(tmp_path):
    p = tmp_path / "bomb.npz"
    np.savez_compressed(p, __doc__=np.zeros(10**6, np.uint8), __mac__=np.zeros(64, np.uint8))
    with pytest.raises(CacheRefused, match="compressed"):
        read_cache(p, "k", tmp_path)
