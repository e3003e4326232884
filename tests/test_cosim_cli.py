"""``rcrid cosim``: study -> FMUs -> co-simulation -> run folder with results and summary."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from rcrid.commands import cosim as cmd
from rcrid.errors import InputError, RunFolderError


def _parse(argv):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    cmd.register(sub)
    return p.parse_args(["cosim", *argv])


def test_cli_cosim_three_mass_345(tmp_path, capsys):
    out = tmp_path / "run"
    # C_exp, not the design the study's [verify] criteria are for: report, do not fail
    args = _parse(["three_mass_345hz", "--out", str(out), "--duration", "0.04", "--no-verify"])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    for key in ("RMS tracking error", "peak tracking error", "saturation count",
                "real-time factor"):
        assert key in text
    res = json.loads((out / "results.json").read_text())
    assert res["status"] == "ok"
    summ = res["cosim"]
    assert summ["engine"] == "c-runner" and summ["n_steps"] == 400
    assert summ["saturation_total"] > 0  # the 345 Hz move saturates briefly
    z = np.load(out / res["artifacts"]["cosim_npz"])
    assert z["e"].shape == (400, 1)
    assert summ["peak_error"]["x1"] == pytest.approx(np.max(np.abs(z["e"])))
    for k in ("cosim_plot_error", "cosim_plot_voltage", "cosim_plot_saturation",
              "controller_fmu", "plant_fmu", "cosim_csv"):
        assert (out / res["artifacts"][k]).is_file()
    # a run folder is accepted as the target (C_exp when it holds no controller)
    study, run_dir = cmd._resolve(str(out))
    assert study.name == "three_mass_345hz" and run_dir == out
    assert cmd._run_controller(run_dir) == (None, None)


def test_cli_cosim_controller_file_in_newtons(tmp_path, capsys):
    """A stored three-mass controller (N/m) is converted to V with the actuator gain and
    gives the same loop as C_exp designed in V."""
    from rcrid.controllers import experimental_controller
    from rcrid.ctrlio import save_controller
    from rcrid.plants import three_mass

    C_N = experimental_controller(345.0, three_mass())
    path = save_controller(tmp_path / "c.npz", C_N, output_units="N")
    out = tmp_path / "run"
    args = _parse(["three_mass_345hz", "--out", str(out), "--duration", "0.03",
                   "--controller-file", str(path), "--engine", "reference", "--no-verify"])
    assert args.func(args) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["cosim"]["controller"] == str(path)
    assert res["cosim"]["saturation_total"] > 0  # same saturating loop as with C_exp in V
    # the run folder is not overwritten without --force
    args = _parse(["three_mass_345hz", "--out", str(out), "--duration", "0.01"])
    with pytest.raises(RunFolderError):
        args.func(args)


def test_cli_cosim_bad_input(tmp_path):
    args = _parse(["three_mass_345hz", "--out", str(tmp_path / "r"), "--duration", "-1"])
    with pytest.raises(InputError):
        args.func(args)
    d = tmp_path / "notarun"
    d.mkdir()
    args = _parse([str(d), "--out", str(tmp_path / "r2")])
    with pytest.raises(InputError, match="not a run folder"):
        args.func(args)


RUN_SMALL = """
[study]
name = "cosim_of_run"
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
[cosim]
duration_s = 0.2
move_time_s = 0.1
[hil]
duration_s = 0.02
"""


def test_cosim_of_a_run_folder_equals_the_runs_own_cosim(tmp_path):
    """``rcrid cosim RUN`` reads the run's controller file (outputs in V) and reproduces the
    pipeline's own co-simulation stage to rounding; the controller is not rescaled again."""
    import subprocess
    import sys

    study = tmp_path / "s.toml"
    study.write_text(RUN_SMALL)
    run = tmp_path / "run"
    subprocess.run([sys.executable, "-m", "rcrid", "--quiet", "run", str(study), "--out",
                    str(run)], check=True, capture_output=True)
    out = tmp_path / "again"
    subprocess.run([sys.executable, "-m", "rcrid", "--quiet", "cosim", str(run), "--out",
                    str(out)], check=True, capture_output=True)
    own = json.loads((run / "results.json").read_text())
    again = json.loads((out / "results.json").read_text())
    a = np.load(run / own["artifacts"]["cosim_npz"])
    b = np.load(out / again["artifacts"]["cosim_npz"])
    for k in ("y", "u", "v", "e"):
        scale = max(float(np.max(np.abs(a[k]))), 1e-300)
        assert np.max(np.abs(a[k] - b[k])) <= 1e-9 * scale, k
    assert again["cosim"]["controller"].endswith("controller.npz")
