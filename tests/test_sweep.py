"""Bandwidth sweeps: parallel, resumable after a kill, local pool and Dask."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rcrid.errors import InputError
from rcrid.study import loads_study
from rcrid.sweep import bandwidth_grid, point_file, run_sweep

SMALL = """
[study]
name = "sweep_small"
[plant]
kind = "three_mass"
[frf]
n_points = 400
[design]
fbw_hz = 3.5
orders = [2, 4]
"""


def test_bandwidth_grid_validation():
    g = bandwidth_grid(0.01, 1000, 40)
    assert g.size == 40 and g[0] == pytest.approx(0.01) and g[-1] == pytest.approx(1000)
    for bad in ((0, 1, 3), (1, 1, 3), (2, 1, 3), (1, 2, 0), (float("nan"), 2, 3)):
        with pytest.raises(InputError):
            bandwidth_grid(*bad)


def _fake_point(study, fbw):
    return {"fbw_hz": fbw, "selected_order": 2 if fbw < 10 else 4, "gamma": {"2": 1.0 / fbw},
            "pid": os.getpid(), "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS")}


def test_run_sweep_local_and_resume(tmp_path):
    study = loads_study(SMALL)
    fbw = bandwidth_grid(1, 100, 5)
    env_before = os.environ.get("OPENBLAS_NUM_THREADS")
    res = run_sweep(study, fbw, tmp_path, workers=2, point_fn=_fake_point)
    assert res["computed"] == 5 and res["reused"] == 0
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert [p["fbw_hz"] for p in sweep] == sorted(fbw.tolist())
    assert (tmp_path / "figures" / "order_vs_fbw.png").stat().st_size > 0
    # the points ran in worker processes, not in this one, each with one BLAS thread
    assert all(p["pid"] != os.getpid() for p in sweep)
    assert all(p["blas_threads"] == "1" for p in sweep)
    assert os.environ.get("OPENBLAS_NUM_THREADS") == env_before  # parent env restored
    # remove one point: only that one is recomputed
    point_file(tmp_path, fbw[2]).unlink()
    res2 = run_sweep(study, fbw, tmp_path, workers=1, point_fn=_fake_point)
    assert res2["computed"] == 1 and res2["reused"] == 4


def _failing_point(study, fbw):
    if fbw > 10:
        raise RuntimeError("boom")
    return _fake_point(study, fbw)


def test_failed_point_does_not_lose_the_others(tmp_path):
    study = loads_study(SMALL)
    fbw = bandwidth_grid(1, 100, 3)
    res = run_sweep(study, fbw, tmp_path, workers=1, point_fn=_failing_point)
    assert len(res["failed"]) == 1 and "boom" in next(iter(res["failed"].values()))
    assert len(res["points"]) == 2


def test_real_point_selects_an_order():
    from rcrid.sweep import sweep_point

    pt = sweep_point(loads_study(SMALL), 3.5)
    assert pt["selected_order"] in (2, 4)
    assert set(pt["gamma"]) == {"2", "4"}
    assert pt["gamma"]["4"] <= pt["gamma"]["2"]


def test_sweep_resumes_after_kill(tmp_path):
    study_file = tmp_path / "s.toml"
    study_file.write_text(SMALL)
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "rcrid.cli", "--quiet", "sweep", str(study_file),
           "--fbw-min", "1", "--fbw-max", "5", "--n", "6", "--out", str(out),
           "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            done = list((out / "points").glob("*.json")) if (out / "points").is_dir() else []
            if len(done) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = {p.name: p.read_bytes() for p in (out / "points").glob("*.json")}
    assert 2 <= len(before) < 6, "the sweep should have been killed halfway"
    out2 = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out2.returncode == 0, out2.stderr
    assert f"reused {len(before)}" in out2.stdout
    after = {p.name: p.read_bytes() for p in (out / "points").glob("*.json")}
    assert len(after) == 6
    for name, blob in before.items():  # finished points were not recomputed
        assert after[name] == blob
    assert len(json.loads((out / "sweep.json").read_text())) == 6


def test_sweep_refuses_a_foreign_folder(tmp_path):
    from rcrid.cli import main

    (tmp_path / "other.txt").write_text("x")
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    rc = main(["--quiet", "sweep", str(f), "--fbw-min", "1", "--fbw-max", "2", "--n", "2",
               "--out", str(tmp_path)])
    assert rc != 0


def test_sweep_on_dask_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    study = loads_study(SMALL)
    fbw = bandwidth_grid(1, 10, 2)
    res = run_sweep(study, fbw, tmp_path, executor="dask", workers=1, point_fn=_fake_point)
    assert res["computed"] == 2
    assert res["executor"] == "dask"
    assert Path(tmp_path / "sweep.json").is_file()


def test_unidentifiable_case_is_recorded_not_raised():
    from rcrid.sweep import sweep_point

    # near the first resonance the Table 7.1 controller does not stabilize the plant
    pt = sweep_point(loads_study(SMALL), 10.4564)
    assert pt["selected_order"] is None
    assert "stabiliz" in pt["error"]
