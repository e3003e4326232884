"""What the console shows: at the default level only progress lines (and warnings) on stderr,
the INFO records in the folder's ``log.txt``, and INFO on the console too with ``--verbose``;
for ``rcrid run``, ``rcrid sweep``, ``rcrid cosim`` and ``rcrid hil``."""

from __future__ import annotations

import contextlib
import io
import re

import pytest

from rcrid.cli import main

SMALL = """
[study]
name = "console_small"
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
duration_s = 0.05
"""

#: a stage line of ``rcrid run``: ``[3/9] identification: ...``
PROGRESS = re.compile(r"^\[\d+/\d+\] [a-z_]+: ")
#: a log record as the console handler formats it
RECORD = re.compile(r"^(DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ")


def _cli(args) -> tuple[int, list[str], str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = main(args)
    return rc, err.getvalue().splitlines(), out.getvalue()


def _levels(lines) -> set[str]:
    return {m.group(1) for m in map(RECORD.match, lines) if m}


def _file_levels(path) -> set[str]:
    return {line.split()[1] for line in path.read_text().splitlines() if len(line.split()) > 1}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("console")
    study = d / "console_small.toml"
    study.write_text(SMALL)
    out = d / "run"
    rc, err, _ = _cli(["run", str(study), "--out", str(out)])
    assert rc == 0, "\n".join(err)
    return study, out, err


def test_run_shows_only_progress_lines_and_logs_info_to_the_file(run_dir):
    _, out, err = run_dir
    assert err and not _levels(err) - {"WARNING", "ERROR"}, err
    assert [line for line in err if not PROGRESS.match(line) and not RECORD.match(line)] == []
    assert sum(bool(PROGRESS.match(line)) for line in err) >= 9
    log = (out / "log.txt").read_text()
    assert "INFO" in _file_levels(out / "log.txt") and "stage frf: start" in log


@pytest.mark.parametrize("command", ["cosim", "hil"])
def test_cosim_and_hil_keep_info_off_the_console_unless_verbose(run_dir, tmp_path, command):
    _, run, _ = run_dir
    rc, err, out = _cli([command, str(run), "--out", str(tmp_path / "default")])
    assert rc == 0, "\n".join(err)
    assert not _levels(err) - {"WARNING", "ERROR"}, err
    assert out.strip()  # the summary goes to stdout
    assert "INFO" in _file_levels(tmp_path / "default" / "log.txt")
    rc, err, _ = _cli([command, str(run), "--out", str(tmp_path / "verbose"), "--verbose"])
    assert rc == 0, "\n".join(err)
    assert "INFO" in _levels(err)
    assert any(f"stage {command}: start" in line for line in err)


def test_sweep_logs_info_to_its_folder_and_to_the_console_only_when_verbose(run_dir, tmp_path):
    study, _, _ = run_dir
    out = tmp_path / "sweep"
    args = ["sweep", str(study), "--fbw-min", "2", "--fbw-max", "4", "--n", "2",
            "--out", str(out), "--workers", "1"]
    rc, err, _ = _cli(args)
    assert rc == 0, "\n".join(err)
    assert not _levels(err) - {"WARNING", "ERROR"}, err
    log = out / "log.txt"
    assert "INFO" in _file_levels(log) and "2 to compute" in log.read_text()
    rc, err, _ = _cli(args + ["--verbose"])  # resumes: nothing left to compute
    assert rc == 0, "\n".join(err)
    assert "INFO" in _levels(err) and any("2 already done" in line for line in err)
    assert "2 already done" in log.read_text()  # appended to the same log
