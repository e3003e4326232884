"""docs/ci.md: the GitHub Actions example parses, and the rcrid commands it runs exist with
those options."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from rcrid import cli

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "ci.md"


def _workflow_text() -> str:
    blocks = re.findall(r"```yaml\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 1, "docs/ci.md should hold exactly one yaml block"
    return blocks[0]


def _rcrid_commands(text: str) -> list[list[str]]:
    """The argument lists of every rcrid invocation in ``run:`` lines (one-line or block)."""
    cmds = []
    for line in text.splitlines():
        body = line.strip()
        if body.startswith("run:"):
            body = body[len("run:"):].strip()
        if not body or body.startswith(("#", "-", "|")):
            continue
        words = shlex.split(body)
        for i, w in enumerate(words):
            if Path(w).name == "rcrid":
                cmds.append(words[i + 1:])
                break
    return cmds


def _parse(args: list[str]):
    try:
        return cli.build_parser().parse_args(args)
    except SystemExit as exc:  # argparse rejects unknown commands and options this way
        raise AssertionError(f"rcrid {' '.join(args)}: rejected by the CLI ({exc})") from None


def test_the_rcrid_commands_of_the_workflow_exist_with_those_options():
    from rcrid.study import load_study

    cmds = _rcrid_commands(_workflow_text())
    assert any(c and "run" in c for c in cmds), cmds
    for args in cmds:
        ns = _parse(args)
        assert getattr(ns, "func", None) is not None, args
        study = getattr(ns, "study", None)
        if study:
            load_study(REPO / study)  # the study it names is a valid study of the repo
    run = next(_parse(c) for c in cmds if "run" in c)
    assert run.junit and run.out and not run.no_verify


def test_a_misspelt_option_would_be_caught():
    with pytest.raises(AssertionError, match="rejected"):
        _parse(["run", "studies/x.toml", "--out", "o", "--junit-xml", "j.xml"])


def test_the_workflow_parses_and_caches_runs_and_uploads():
    yaml = pytest.importorskip("yaml")
    wf = yaml.safe_load(_workflow_text())
    assert isinstance(wf, dict) and wf.get("name")
    on = wf.get("on", wf.get(True))  # YAML 1.1 reads the key `on` as true
    assert on is not None and "push" in on
    (job,) = wf["jobs"].values()
    steps = job["steps"]
    assert all(isinstance(s, dict) and ("uses" in s or "run" in s) for s in steps)
    uses = {s["uses"].split("@")[0]: s for s in steps if "uses" in s}
    assert {"actions/checkout", "actions/setup-python", "actions/cache",
            "actions/upload-artifact"} <= set(uses)
    cache = uses["actions/cache"]
    assert cache["with"]["path"] == ".venv" and "hashFiles('pyproject.toml')" in \
        cache["with"]["key"]
    install = next(s for s in steps if "pip install" in str(s.get("run", "")))
    assert "cache-hit" in install.get("if", "")
    run_step = next(s for s in steps if " run " in str(s.get("run", ""))
                    and "rcrid" in s["run"])
    ns = _parse(_rcrid_commands("run: " + run_step["run"])[0])
    upload = uses["actions/upload-artifact"]
    assert upload.get("if") == "always()"
    paths = upload["with"]["path"].split()
    assert str(Path(ns.out) / "report.html") in paths
    assert ns.junit in paths
