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

from rcrid.errors import InputError, RunFolderError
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
    assert pt["gap"].startswith("C_exp does not stabilize the plant")


def test_point_grid_reaches_two_decades_either_side():
    from rcrid.sweep import point_grid

    s = loads_study(SMALL)
    assert point_grid(s, 3.5) == {}  # 0.035..350 Hz lies inside 0.01..1000 Hz
    lo = point_grid(s, 0.01)
    assert lo["frf.f_min_hz"] == pytest.approx(1e-4) and lo["frf.f_max_hz"] == 1000.0
    hi = point_grid(s, 1000.0)
    assert hi["frf.f_min_hz"] == 0.01 and hi["frf.f_max_hz"] == pytest.approx(1e5)
    # the study's density (points per decade) is kept
    per_dec = (s.frf.n_points - 1) / 5
    assert (lo["frf.n_points"] - 1) / 7 == pytest.approx(per_dec, rel=0.01)


# the three holes of the 40-point 0.01-1000 Hz sweep of the three-mass benchmark: the FRF
# grid ended above 0.85 fBW (0.01 Hz), C_exp is unstable (38.9 Hz), and no model of order
# nx0 = 2 was stabilized by C_exp (52.2 Hz); plus the thesis' three cases
SWEEP_POINTS = (0.01, 0.45, 3.5, 38.88155180308085, 52.19411484660288, 345.0)


@pytest.mark.parametrize("fbw", SWEEP_POINTS)
def test_sweep_points_fail_only_where_c_exp_is_unstable(fbw):
    from rcrid.closedloop import check_closed_loop_stable
    from rcrid.controllers import experimental_controller
    from rcrid.errors import StabilityError
    from rcrid.plants import three_mass
    from rcrid.sweep import sweep_point

    # the benchmark grid density (200 lines per decade): at 80 per decade the Nyquist test
    # on the data finds the grid too coarse near 52 Hz (a property of the grid, reported
    # as such, not of the case)
    s = loads_study(SMALL.replace("orders = [2, 4]", "orders = [2, 4, 6]")
                    .replace("n_points = 400", "n_points = 1000"))
    pt = sweep_point(s, fbw)
    assert pt["grid"]["f_min_hz"] <= fbw / 100 * (1 + 1e-12)
    assert pt["grid"]["f_max_hz"] >= fbw * 100 * (1 - 1e-12)
    Po = three_mass()
    try:
        check_closed_loop_stable(Po, experimental_controller(fbw, Po))
        unstable = False
    except StabilityError:
        unstable = True
    if unstable:
        assert pt["selected_order"] is None and "C_exp does not stabilize" in pt["gap"]
        return
    assert pt["selected_order"] is not None, pt.get("error")
    # the J of a sweep point are bounds: Po and P^ lie in the set at the selected order
    assert pt["J_true"] <= pt["J_worst_case"]
    assert pt["J_nominal"] <= pt["J_worst_case"]
    assert pt["J_worst_case_lower"] <= pt["J_worst_case"]
    if fbw == SWEEP_POINTS[4]:  # the case of the rule below
        assert "2" in pt["failed"]
    if "2" in pt["failed"]:  # no model of order nx0 = 2: phi from the lowest valid order
        assert "nx0 = 2" in pt["order_rule_note"]
        assert pt["gamma"]["2"] is None


def test_a_sweep_holds_its_folder_so_a_run_cannot_write_into_it(tmp_path, monkeypatch):
    """While a sweep computes, its folder is locked like a run folder."""
    from rcrid import sweep as sweep_mod
    from rcrid.cli import main
    from rcrid.runfolder import RunFolder

    seen = {}

    def probing_sweep(study, fbw, out, **kw):
        with pytest.raises(RunFolderError, match="in use by another rcrid run"):
            RunFolder(out, command="run", force=True)
        seen["probed"] = True
        return {"computed": 0, "reused": 0, "failed": {}, "wall_s": 0.0, "workers": 1,
                "executor": "local", "points": []}

    monkeypatch.setattr(sweep_mod, "run_sweep", probing_sweep)
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    out = tmp_path / "sw"
    rc = main(["--quiet", "sweep", str(f), "--fbw-min", "1", "--fbw-max", "2", "--n", "2",
               "--out", str(out)])
    assert rc == 0 and seen.get("probed")
    with RunFolder(out / "after", command="run"):  # released at the end
        pass


def test_a_sweep_into_a_busy_folder_fails_at_once(tmp_path, capsys):
    from rcrid.cli import main
    from rcrid.runfolder import RunFolder

    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    out = tmp_path / "sw"
    with RunFolder(out, command="run"):
        rc = main(["sweep", str(f), "--fbw-min", "1", "--fbw-max", "2", "--n", "2",
                   "--out", str(out), "--force"])
    assert rc == 2
    assert "in use by another rcrid run" in capsys.readouterr().err
    assert not (out / "sweep_meta.json").exists() and not (out / "points").exists()
