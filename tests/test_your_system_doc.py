"""docs/your-system.md: every shell command it prints runs, exactly as printed, and does
what the text says."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "your-system.md"


def shell_commands(text: str) -> list[str]:
    """The lines of the ```sh blocks, in order (comments and blank lines dropped)."""
    cmds = []
    for block in re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith("#"):
                cmds.append(line)
    return cmds


def test_the_document_prints_the_commands_this_test_runs():
    cmds = shell_commands(DOC.read_text())
    assert cmds[:2] == ["rcrid study examples/your_stage.toml",
                        "rcrid run examples/your_stage.toml --out runs/your_stage"]
    assert all(c.startswith("rcrid ") for c in cmds), cmds
    # the example files it names exist
    for f in ("your_stage_frf.csv", "your_stage.toml", "carriage_ss.toml",
              "state_space_study.toml", "make_your_stage_frf.py"):
        assert (REPO / "examples" / f).is_file(), f


def test_every_command_of_the_document_runs_as_printed(tmp_path):
    shutil.copytree(REPO / "examples", tmp_path / "examples")
    env_cmd = [sys.executable, "-m", "rcrid.cli"]
    for cmd in shell_commands(DOC.read_text()):
        argv = shlex.split(cmd)
        assert argv[0] == "rcrid"
        p = subprocess.run(env_cmd + argv[1:], cwd=tmp_path, capture_output=True, text=True,
                           timeout=900, env={"RCRID_PROGRESS": "0", "PATH": "/usr/bin:/bin",
                                             "HOME": str(tmp_path)})
        assert p.returncode == 0, (cmd, p.stdout[-2000:], p.stderr[-2000:])
    run = tmp_path / "runs" / "your_stage"
    res = json.loads((run / "results.json").read_text())
    assert all(v["status"] == "ok" for v in res["stages"].values()), res["stages"]
    assert "not against the machine" in res["verification"]["against"]
    # the files section 4 lists are there
    text = DOC.read_text()
    for rel in re.findall(r"`runs/your_stage/([^`]+)`", text):
        for name in re.split(r" and ", rel):
            name = name.strip()
            if name.startswith("_"):  # "stage_ctrl_fmi2.fmu` and `_fmi3.fmu"
                continue
            assert (run / name).exists(), name
    for stem in ("stage_ctrl.h", "stage_ctrl_fmi3.fmu"):
        assert (run / "artifacts" / "deploy" / "controller" / stem).is_file()
    assert (run / "artifacts" / "deploy" / "plant" / "your_stage_phat_fmi3.fmu").is_file()
