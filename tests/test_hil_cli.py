"""``rcrid hil`` end to end (short runs)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from rcrid.hil.record import replay

from rcrid.cli import main


def test_cli_hil_lockstep_three_mass(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["--quiet", "hil", "three_mass_3p5hz", "--out", str(out), "--duration", "0.1",
               "--log-format", "asc", "--fault", "drop=0.03", "--fault-seed", "3",
               "--no-verify"])  # the injected drops are deadline misses beyond [verify]
    assert rc == 0
    text = capsys.readouterr().out
    assert "rcrid hil: three_mass_3p5hz" in text and "deadline misses" in text
    res = json.loads((out / "results.json").read_text())
    h = res["hil"]
    dropped = h["faults_injected"]["actuator"]["drop"]
    assert dropped > 10 and "faults injected (actuator)" in text
    assert h["ticks"] == 1000 and h["missed"] == dropped and h["final_state"] == "run"
    assert h["mode"] == "lockstep" and h["transport"] == "virtual"
    arts = res["artifacts"]
    for key in ("hil_dbc", "hil_traffic", "hil_npz", "hil_csv", "hil_summary"):
        assert (out / arts[key]).is_file()
    sig = np.load(out / arts["hil_npz"])
    rp = replay(out / arts["hil_traffic"], out / arts["hil_dbc"])
    np.testing.assert_array_equal(rp["v"], sig["v"])
    np.testing.assert_array_equal(rp["s"], sig["s"])
    # the move is on: the plant moved towards the reference
    assert sig["y"][-1, 0] > 0


def test_cli_hil_errors(tmp_path, capsys):
    if not os.path.exists("/sys/class/net/vcan0"):
        rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "a"), "--transport",
                   "socketcan"])
        assert rc == 2 and "vcan" in capsys.readouterr().err
    rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "b"), "--transport", "socket",
               "--controller", "python"])
    assert rc == 2 and "--controller c" in capsys.readouterr().err
    rc = main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "d"), "--fault", "drop=2"])
    assert rc == 2 and "[0, 1]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["hil", "three_mass_3p5hz", "--out", str(tmp_path / "c"), "--transport", "udp"])


SMALL_RUN = """
[study]
name = "hil_small"
[plant]
kind = "three_mass"
[frf]
n_points = 400
[design]
fbw_hz = 3.5
orders = [2, 4]
[synthesis]
dk_max_iter = 2
d_order = 2
[cosim]
duration_s = 0.3
move_time_s = 0.1
[hil]
duration_s = 0.05
"""


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A complete (reduced) run folder made by the pipeline, with its own HIL stage."""
    d = tmp_path_factory.mktemp("hilrun")
    (d / "small.toml").write_text(SMALL_RUN)
    assert main(["--quiet", "run", str(d / "small.toml"), "--out", str(d / "run")]) == 0
    return d / "run"


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """A fresh, empty system temp directory for this process and its children."""
    import tempfile

    d = tmp_path / "systmp"
    d.mkdir()
    monkeypatch.setenv("TMPDIR", str(d))
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def test_cli_hil_on_a_run_folder_rehearses_the_runs_controller(small_run, tmp_path, capsys,
                                                               private_tmp):
    out = tmp_path / "h"
    rc = main(["--quiet", "hil", str(small_run), "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    h = json.loads((out / "results.json").read_text())["hil"]
    assert h["controller"].endswith("controller.npz")
    # the same controller, scenario and settings as the run's own HIL stage: same signals
    # (a controller in the wrong units, or C_exp instead of the run's, would differ)
    mine = np.load(out / "artifacts" / "hil" / "signals.npz")
    runs = np.load(small_run / "artifacts" / "hil" / "signals.npz")
    assert mine["v"].shape == runs["v"].shape and np.any(runs["v"] != 0)
    np.testing.assert_array_equal(mine["v"], runs["v"])
    np.testing.assert_array_equal(mine["s"], runs["s"])
    assert list(private_tmp.iterdir()) == []


@pytest.mark.parametrize("transport", ["virtual", "socket"])
def test_cli_hil_leaves_nothing_in_the_system_temp_dir(tmp_path, private_tmp, transport):
    rc = main(["--quiet", "hil", "three_mass_3p5hz", "--out", str(tmp_path / "a"),
               "--duration", "0.02", "--transport", transport])
    assert rc == 0
    assert list(private_tmp.iterdir()) == []


def _study_with_disturbance(tmp_path, amplitude_N: float, t_s: float = 0.1) -> str:
    """three_mass_3p5hz with a short scenario: a 1 mm move and an input step disturbance."""
    from rcrid.study import shipped_studies

    text = shipped_studies()["three_mass_3p5hz"].read_text()
    head = text[:text.index("[cosim]")]
    p = tmp_path / "dist.toml"
    p.write_text(head + f"""
[cosim]
duration_s = 0.3
move_m = 1e-3
move_time_s = 0.05
noise_std = 1e-9
seed = 1
quantization_m = 1e-9

[[cosim.disturbances]]
kind = "input_step"
time_s = {t_s}
amplitude = {amplitude_N}
channel = 0

[hil]
duration_s = 0.3
""")
    return str(p)


def test_cli_hil_sizes_the_sensor_frames_for_the_scenario(tmp_path, capsys):
    """A 15 N disturbance drives the sensor beyond the +-8.39 mm of classic 24-bit frames
    at 1 nm: the layout must switch to CAN FD, say so, clip nothing, and reproduce the
    frame-free co-simulation reference."""
    from rcrid.cases import scenario_from_study, setup_for_study
    from rcrid.study import load_study

    path = _study_with_disturbance(tmp_path, 15.0)
    out = tmp_path / "h"
    rc = main(["--quiet", "hil", path, "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    h = json.loads((out / "results.json").read_text())["hil"]
    lay = h["frame_layout"]
    assert lay["variant"] == "fd" and lay["sensor_lsb_m"] == 1e-9
    assert "classic" in lay["reason"] and lay["sensor_range_m"] >= lay["needed_range_m"]
    assert h["sensor_clamps"] == [0] and h["sensor_clamps_total"] == 0
    assert "sensor clamps" in text and "CAN FD" in text
    sig = np.load(out / "artifacts" / "hil" / "signals.npz")
    assert np.abs(sig["s"]).max() > 8.4e-3  # it did leave the classic range
    assert lay["scenario_peak_m"] == pytest.approx(np.abs(sig["s"]).max(), rel=1e-3)
    # equal to the co-simulation reference up to the DAC/frame quantization (0.3 mV steps:
    # ~50 nm here; the clipped classic frames gave millimetres)
    study = load_study(path)
    setup = setup_for_study(study, tmp_path / "ref", versions=(2,))
    ref = setup.reference(scenario_from_study(study, setup, duration_s=0.3))
    dev = np.abs(sig["y"] - ref.y).max()
    assert dev < 1e-5 * np.abs(ref.y).max(), dev


def test_cli_hil_fails_when_the_sensor_leaves_the_frame_range(tmp_path, capsys, private_tmp):
    """A controller that never answers (every actuator frame dropped) lets a 1 N disturbance
    push the plant out of the range sized for the nominal scenario: the stage fails with
    the reason on one line, exit 2, and the evidence (signals, counts) is kept."""
    path = _study_with_disturbance(tmp_path, 1.0, t_s=0.0)
    out = tmp_path / "h"
    rc = main(["--quiet", "hil", path, "--out", str(out), "--fault", "drop=1"])
    err = capsys.readouterr().err.strip().splitlines()[-1]  # the final one-line error
    assert rc == 2
    assert err.startswith("rcrid: error:") and "frame range" in err and "clipped" in err
    res = json.loads((out / "results.json").read_text())
    assert res["stages"]["hil"]["status"] == "failed"
    h = res["hil"]
    assert h["frame_layout"]["variant"] == "classic"
    sig = np.load(out / res["artifacts"]["hil_npz"])
    top = h["frame_layout"]["sensor_range_m"]
    n_out = int(np.sum(np.abs(sig["s"][:, 0]) > top))
    assert n_out > 0 and h["sensor_clamps"] == [n_out] == [h["sensor_clamps_total"]]
    assert f"{n_out} of {h['ticks']} ticks" in err
    assert list(private_tmp.iterdir()) == []


def test_cli_hil_wallclock_rate_defaults_to_the_target_sample_rate(tmp_path):
    """Without hil.rate_hz the wall-clock rehearsal runs at deploy.fs_hz (true real time);
    an explicit rate (the slowed-down mode) is kept."""
    from rcrid.study import load_study, shipped_studies

    st = load_study("three_mass_3p5hz")
    assert st.hil.rate_hz is None and st.hil_rate_hz == st.deploy.fs_hz == 10000.0
    out = tmp_path / "a"
    # --no-verify: the deadline misses of a loaded machine are not what this test is about
    assert main(["--quiet", "hil", "three_mass_3p5hz", "--out", str(out), "--duration", "0.02",
                 "--mode", "wallclock", "--no-verify"]) == 0
    assert json.loads((out / "results.json").read_text())["hil"]["rate_hz"] == 10000.0
    slow = tmp_path / "slow.toml"
    slow.write_text(shipped_studies()["three_mass_3p5hz"].read_text().replace(
        "[hil]\n", "[hil]\nrate_hz = 1000.0\n"))
    assert load_study(slow).hil_rate_hz == 1000.0
    out = tmp_path / "b"
    assert main(["--quiet", "hil", str(slow), "--out", str(out), "--duration", "0.02",
                 "--mode", "wallclock", "--no-verify"]) == 0
    assert json.loads((out / "results.json").read_text())["hil"]["rate_hz"] == 1000.0
