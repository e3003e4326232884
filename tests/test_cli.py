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


def test_demo_runs_honestly_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["--quiet", "demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    results = json.loads((out / "results.json").read_text())
    assert results["schema_version"] == 1 and results["status"] == "ok"
    assert results["fbw_hz"] == 3.5 and results["fs_hz"] == 10000.0
    stages = {s["stage"]: s["status"] for s in results["demo"]["stages"]}
    assert stages["study"] == "done"
    # every stage the demo says it ran is recorded as run, and nothing else
    ran = {n for n, s in stages.items() if s == "done"}
    assert ran == {n for n, e in results["stages"].items() if e["status"] == "ok"}
    not_run = [n for n, s in stages.items() if s != "done"]
    if not_run:
        assert "not yet available in the demo: " + ", ".join(not_run) in text
    else:
        assert "all stages ran" in text
    if stages.get("frf") == "done":
        assert (out / results["artifacts"]["frf"]).is_file()
    for name in ("manifest.json", "log.txt", "figures", "artifacts"):
        assert (out / name).exists()
    # a second run into the same folder is refused, unless --force
    assert cli.main(["--quiet", "demo", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert cli.main(["--quiet", "demo", "--out", str(out), "--force"]) == 0


def test_demo_reports_unwritable_output_before_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["--quiet", "demo", "--out", str(blocker / "run")]) == 2
    err = capsys.readouterr().err
    assert "cannot write to output folder" in err and "Traceback" not in err


def test_demo_stage_failure_names_the_stage_and_keeps_earlier_ones(tmp_path, monkeypatch,
                                                                   capsys):
    from rcrid.commands import demo

    def boom(ctx):
        raise RuntimeError("solver diverged")

    def fake_stages(study):
        return [
            demo.Stage("study", "load", ("rcrid.study:load_study",), demo._stage_study),
            demo.Stage("broken", "fails", ("rcrid.study",), boom, ("study",)),
            demo.Stage("after", "needs broken", ("rcrid.study",), demo._stage_study,
                       ("broken",)),
            demo.Stage("absent", "not there", ("rcrid.no_such_module",)),
        ]

    monkeypatch.setattr(demo, "stages_for", fake_stages)
    out = tmp_path / "demo"
    assert cli.main(["--quiet", "demo", "--out", str(out)]) == 1
    text = capsys.readouterr().out
    assert "stage 'broken' failed" in text and "solver diverged" in text
    results = json.loads((out / "results.json").read_text())
    assert results["stages"]["study"]["status"] == "ok"
    assert results["stages"]["broken"]["status"] == "failed"
    status = {s["stage"]: s["status"] for s in results["demo"]["stages"]}
    assert status == {"study": "done", "broken": "FAILED", "after": "skipped",
                      "absent": "not yet available"}


@pytest.mark.parametrize("name", ["three_mass_0p45hz", "three_mass_345hz", "two_mass",
                                  "reticle_stage"])
def test_demo_stages_succeed_on_every_shipped_study(name, tmp_path, capsys):
    """The shipped studies are consistent: C_exp stabilizes each plant at its f_BW."""
    assert cli.main(["--quiet", "demo", "--study", name, "--out", str(tmp_path / name)]) == 0
    results = json.loads((tmp_path / name / "results.json").read_text())
    assert all(e["status"] == "ok" for e in results["stages"].values())
    if "experimental" in results:
        bw = results["experimental"]["bandwidth_hz"]
        bws = bw if isinstance(bw, list) else [bw]
        assert all(b > 0 for b in bws), bws
        # C_exp is tuned to cross over at 0.85 f_BW; plants with a rigid body in every loop
        # (not the two-mass suspension axis) cross there first
        if name != "two_mass":
            assert all(abs(b / (0.85 * results["fbw_hz"]) - 1) < 1e-3 for b in bws), bws


def test_foundation_commands_import_no_heavy_modules():
    """``rcrid --help`` imports every command module: these stay light."""
    code = ("import sys, rcrid.cli, rcrid.commands.demo, rcrid.commands.study;"
            "heavy = [m for m in ('control', 'scipy', 'matplotlib', 'fmpy', 'numpy')"
            " if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
