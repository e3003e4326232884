"""CLI: help/version, exit codes, one-line errors, --debug tracebacks, demo, study."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import pytest

import rcrid
from rcrid import cli, progress
from rcrid.errors import StudyError

REPO = Path(__file__).resolve().parents[1]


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


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "rcrid", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120)


def test_help_and_version_subprocess(tmp_path):
    out = _run("--help", cwd=tmp_path)
    assert out.returncode == 0
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert len(sub.choices) >= len(cli.COMMAND_MODULES)
    for name in sub.choices:
        assert name in out.stdout
    out = _run("--version", cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip() == f"rcrid {rcrid.__version__}"


def test_user_error_is_one_line_without_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[plant]\nkind = "three_mass"\n[design]\nfbw_hz = -1\n')
    out = _run("study", str(bad))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert lines[0].startswith("rcrid: error: ") and "design.fbw_hz" in lines[0]
    # --debug shows the traceback, before or after the subcommand
    for argv in (["--debug", "study", str(bad)], ["study", str(bad), "--debug"]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "Traceback" in err and "StudyError" in err


def test_no_command_and_bad_usage_exit_2(capsys):
    assert cli.main([]) == 2
    assert "usage" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        cli.main(["no-such-command"])
    assert info.value.code == 2


@pytest.fixture
def fake_command(monkeypatch):
    """Register a command module whose behaviour the test sets."""
    mod = types.ModuleType("rcrid.commands._fake")
    mod.behaviour = lambda args: 0

    def register(sub):
        p = sub.add_parser("fake")
        p.set_defaults(func=lambda args: mod.behaviour(args))

    mod.register = register
    monkeypatch.setitem(sys.modules, "rcrid.commands._fake", mod)
    monkeypatch.setattr(cli, "COMMAND_MODULES", [*cli.COMMAND_MODULES, "_fake"])
    return mod


def test_exit_codes_by_error_kind(fake_command, capsys):
    def raise_(exc):
        def f(args):
            raise exc
        return f

    cases = [
        (lambda a: 0, 0, None),
        (lambda a: 3, 3, None),
        (raise_(StudyError("design.fbw_hz is bad")), 2, "rcrid: error: design.fbw_hz is bad"),
        (raise_(FileNotFoundError(2, "No such file or directory", "x.npz")), 1,
         "No such file or directory"),
        (raise_(ZeroDivisionError("division by zero")), 70,
         "rcrid: internal error: ZeroDivisionError: division by zero"),
        (raise_(KeyboardInterrupt()), 130, "interrupted"),
    ]
    for behaviour, code, message in cases:
        fake_command.behaviour = behaviour
        assert cli.main(["fake"]) == code
        err = capsys.readouterr().err
        if message:
            assert message in err and "Traceback" not in err
            assert len(err.strip().splitlines()) == 1
    fake_command.behaviour = raise_(ZeroDivisionError("x"))
    assert cli.main(["fake", "--debug"]) == 70
    assert "Traceback" in capsys.readouterr().err


def test_quiet_switches_progress_off(fake_command):
    seen = {}
    fake_command.behaviour = lambda args: seen.setdefault("quiet", progress.is_quiet()) and 0
    try:
        cli.main(["fake", "--quiet"])
        assert seen["quiet"] is True
        seen.clear()
        cli.main(["fake"])
        assert seen["quiet"] is False
    finally:
        progress.set_quiet(False)


def test_broken_command_module_does_not_break_the_cli(monkeypatch, capsys):
    monkeypatch.setattr(cli, "COMMAND_MODULES", [*cli.COMMAND_MODULES, "_does_not_exist"])
    with pytest.raises(SystemExit) as info:
        cli.main(["--help"])
    assert info.value.code == 0
    assert "_does_not_exist" in capsys.readouterr().out
    assert cli.main(["_does_not_exist"]) == 2
    assert "not available in this installation" in capsys.readouterr().err


def test_every_registered_command_imports():
    import importlib

    for name in cli.COMMAND_MODULES:
        mod = importlib.import_module(f"rcrid.commands.{name}")
        assert callable(mod.register), name


def test_study_command(capsys):
    assert cli.main(["study", "three_mass_3p5hz", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["design"]["fbw_hz"] == 3.5 and len(data["hash"]) == 64
    assert cli.main(["study", "--list"]) == 0
    assert "reticle_stage" in capsys.readouterr().out
    assert cli.main(["study", "--schema"]) == 0
    assert "[frf.experiment]" in capsys.readouterr().out
    assert cli.main(["study"]) == 2


def test_demo_is_the_pipeline_on_the_3p5hz_study(tmp_path, monkeypatch, capsys):
    from rcrid import pipeline

    seen = {}

    def fake(study, out, *, force, command, echo):
        seen.update(study=study.name, out=str(out), force=force, command=command)
        return {"command": command, "study": study.name, "stages": {}, "artifacts": {}}

    monkeypatch.setattr(pipeline, "run_pipeline", fake)
    out = tmp_path / "demo"
    assert cli.main(["--quiet", "demo", "--out", str(out)]) == 0
    assert seen == {"study": "three_mass_3p5hz", "out": str(out), "force": False,
                    "command": "demo"}
    assert cli.main(["--quiet", "demo", "--out", str(out), "--force", "--study",
                     "three_mass_345hz"]) == 0
    assert seen["study"] == "three_mass_345hz" and seen["force"] is True


def test_demo_refuses_a_non_empty_folder_before_work(tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert cli.main(["--quiet", "demo", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "Traceback" not in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_demo_reports_unwritable_output_before_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["--quiet", "demo", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert "cannot write to output folder" in err and "Traceback" not in err


def test_foundation_commands_import_no_heavy_modules():
    """``rcrid --help`` imports every command module: these stay light."""
    code = ("import sys, rcrid.cli; rcrid.cli.build_parser();"
            "heavy = [m for m in ('control', 'scipy', 'matplotlib', 'fmpy', 'numpy', 'can',"
            " 'cantools', 'jinja2')"
            " if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


HOSTILE_STUDIES = {
    # name: (extra [plant] lines, the rest of the study, the key the error must name)
    "fbw below the grid": ("", "[design]\nfbw_hz = 0.001\n", "design.fbw_hz"),
    "C keyword name": ("", '[design]\nfbw_hz = 3.5\n[deploy]\nname = "int"\n', "deploy.name"),
    "fmi prefix": ("", '[design]\nfbw_hz = 3.5\n[deploy]\nname = "fmi2Ctrl"\n', "deploy.name"),
    "move channel": ("", "[design]\nfbw_hz = 3.5\n[cosim]\nmove_channel = 3\n",
                     "cosim.move_channel"),
    "plant file is a folder": ('file = "."\n', "[design]\nfbw_hz = 3.5\n", "plant.file"),
    "frf file is a device": ("", '[design]\nfbw_hz = 3.5\n[frf]\nsource = "file"\n'
                             'file = "/dev/zero"\n', "frf.file"),
    "huge grid": ("", "[design]\nfbw_hz = 3.5\n[frf]\nn_points = 10000000\n", "frf.n_points"),
    "huge duration": ("", "[design]\nfbw_hz = 3.5\n[cosim]\nduration_s = 1e9\n",
                      "cosim.duration_s"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_STUDIES))
@pytest.mark.parametrize("command", ["study", "run"])
def test_hostile_studies_exit_2_with_one_line_and_write_nothing(case, command, tmp_path,
                                                                capsys):
    plant, rest, key = HOSTILE_STUDIES[case]
    study = tmp_path / "hostile.toml"
    study.write_text(f'[plant]\nkind = "three_mass"\n{plant}{rest}')
    out = tmp_path / "out"
    args = [command, str(study)] + (["--out", str(out)] if command == "run" else [])
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcrid: error:") and key in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hostile.toml"]  # nothing written


def test_a_reader_that_stops_reading_is_no_error(monkeypatch, capsys):
    """`rcrid study --list | head -1`: the pipe closes while rcrid writes; no "Broken pipe"
    error and exit status 0."""
    import io
    import sys

    from rcrid import cli

    class Closed(io.StringIO):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

        def fileno(self):
            raise io.UnsupportedOperation("no file descriptor")

    monkeypatch.setattr(sys, "stdout", Closed())
    assert cli.main(["study", "--list"]) == 0
    assert "Broken pipe" not in capsys.readouterr().err
