"""``rcrid codegen``: refuses unstable controllers, checks its output folder first, and writes
nothing when it fails."""

from __future__ import annotations

import subprocess
import sys

import control
import numpy as np
import pytest

from rcrid.ctrlio import save_controller


def _rcrid(*argv, cwd=None):
    return subprocess.run([sys.executable, "-m", "rcrid", *map(str, argv)], capture_output=True,
                          text=True, cwd=cwd)


@pytest.fixture(scope="module")
def ctrl_files(tmp_path_factory):
    from rcrid.controllers import experimental_controller
    from rcrid.plants import three_mass

    d = tmp_path_factory.mktemp("ctrl")
    C = experimental_controller(10.0, three_mass()) * 0.1  # in V
    stable = save_controller(d / "stable", C, {"prewarp_hz": 8.5}, output_units="V")
    shifted = control.ss(C.A + 50 * np.eye(C.nstates), C.B, C.C, C.D)
    unstable = save_controller(d / "unstable", shifted, {"prewarp_hz": 8.5}, output_units="V")
    return stable, unstable, shifted


def test_unstable_controller_is_refused_with_its_poles(ctrl_files, tmp_path):
    _, unstable, shifted = ctrl_files
    out = tmp_path / "out"
    r = _rcrid("codegen", unstable, "--out", out)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "unstable" in lines[0] and "--allow-unstable" in lines[0]
    worst = max(np.linalg.eigvals(shifted.A), key=lambda p: p.real)
    assert f"{worst.real:.4g}" in lines[0]
    assert not out.exists()


def test_allow_unstable_generates_and_warns(ctrl_files, tmp_path):
    _, unstable, _ = ctrl_files
    out = tmp_path / "out"
    r = _rcrid("codegen", unstable, "--out", out, "--allow-unstable", "--fmi", "2")
    assert r.returncode == 0, r.stderr
    assert "unstable" in r.stderr and "pole" in r.stderr
    assert (out / "unstable_fmi2.fmu").is_file()


def test_output_folder_is_checked_before_anything_is_written(ctrl_files, tmp_path):
    stable, _, _ = ctrl_files
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("earlier output")
    r = _rcrid("codegen", stable, "--out", out, "--fmi", "2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--force" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    r = _rcrid("codegen", stable, "--out", out, "--fmi", "2", "--force")
    assert r.returncode == 0, r.stderr
    assert (out / "stable_fmi2.fmu").is_file() and (out / "keep.txt").is_file()
    asfile = tmp_path / "file"
    asfile.write_text("x")
    r = _rcrid("codegen", stable, "--out", asfile)
    assert r.returncode == 2 and "not a folder" in r.stderr
    assert asfile.read_text() == "x"


def test_a_failing_codegen_writes_nothing(ctrl_files, tmp_path):
    stable, _, _ = ctrl_files
    out = tmp_path / "out"
    r = _rcrid("codegen", stable, "--out", out, "--prewarp", "7000")  # above fs/2
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"] or not list(tmp_path.iterdir())
    r = _rcrid("codegen", stable, "--out", out, "--name", "int")  # a C keyword
    assert r.returncode == 2 and "--name" in r.stderr, r.stderr
    assert not out.exists()


def test_controller_in_newtons_needs_the_actuator_constant(tmp_path):
    from rcrid.controllers import experimental_controller
    from rcrid.plants import three_mass

    p = save_controller(tmp_path / "cn", experimental_controller(10.0, three_mass()),
                        {"prewarp_hz": 8.5}, output_units="N")
    r = _rcrid("codegen", p, "--out", tmp_path / "o")
    assert r.returncode == 2 and "--plant" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_controller_in_newtons_is_converted_with_the_plant_file(tmp_path):
    """With --plant, a controller in N is divided by the file's actuator constant once (the
    generated D is C_N.D / 10)."""
    import re

    from rcrid.controllers import experimental_controller
    from rcrid.plants import plant_file, three_mass

    C_N = experimental_controller(10.0, three_mass())
    pn = save_controller(tmp_path / "cn", C_N, {"prewarp_hz": 8.5}, output_units="N")
    pv = save_controller(tmp_path / "cv", C_N * 0.1, {"prewarp_hz": 8.5}, output_units="V")
    for p, out in ((pn, "on"), (pv, "ov")):
        r = _rcrid("codegen", p, "--out", tmp_path / out, "--fmi", "2", "--plant",
                   plant_file("three_mass"), "--name", "k")
        assert r.returncode == 0, r.stderr
    a = (tmp_path / "on" / "k.c").read_text()
    b = (tmp_path / "ov" / "k.c").read_text()
    nums = re.compile(r"(?<![\w.])[-+]?\d+\.\d+(?:e[-+]?\d+)?")
    body = (t.split("*/", 1)[1] for t in (a, b))  # after the header comment
    xa, xb = (np.array([float(x) for x in nums.findall(t)]) for t in body)
    assert xa.size > 0 and xa.shape == xb.shape
    np.testing.assert_allclose(xa, xb, rtol=1e-12, atol=1e-300)


def test_antiwindup_hint_points_to_an_existing_option(tmp_path):
    """A controller whose slow mode is unobservable cannot get the observer anti-windup; the
    error names the --antiwindup option, and that option exists and works."""
    # the slowest mode (0.01 rad/s, below every corner tried) is unobservable
    C = control.ss(np.diag([-0.01, -2.0]), [[1.0], [1.0]], [[0.0, 1.0]], [[0.5]])
    p = save_controller(tmp_path / "unobs", C, {"prewarp_hz": 50.0}, output_units="V")
    r = _rcrid("codegen", p, "--out", tmp_path / "o", "--fmi", "2")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--antiwindup none" in r.stderr
    assert not (tmp_path / "o").exists()
    r = _rcrid("codegen", p, "--out", tmp_path / "o", "--fmi", "2", "--antiwindup", "none")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "unobs_fmi2.fmu").is_file()
