"""Words about the code only: no file outside the repository, no tracker numbers, and short
module docstrings.

A module docstring is "one paragraph" in the python-control sense: a one-line summary,
optionally followed by a blank line and ONE paragraph, at most :data:`MAX_MODULE_DOC_LINES`
lines in all. Method notes belong in a numpydoc ``Notes`` section of the function or class
they describe, or in ``docs/``.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: longest module docstring, in lines, quotes included
MAX_MODULE_DOC_LINES = 10

#: file names and paths that are not part of the repository, and tracker references
FORBIDDEN = re.compile(r"benchmarks\.md|thesis\.txt|lessons\.md|\.\./shared|/work/|/home/\w"
                       r"|\bissues? ?#?\d+", re.IGNORECASE)

#: packages whose module docstrings are checked
PACKAGES = ("rcrid", "codegen", "hil", "benchmarks")

#: text files of the repository that are read for FORBIDDEN
TEXT_SUFFIXES = {".py", ".md", ".toml", ".j2", ".c", ".h", ".txt", ".cfg", ".ini", ".yml",
                 ".yaml", ".json", ".dbc", ""}


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split("\n")
        files = [REPO / f for f in out if f]
    except (OSError, subprocess.CalledProcessError):  # an unpacked sdist: no git
        files = [p for p in REPO.rglob("*") if p.is_file() and ".venv" not in p.parts
                 and ".git" not in p.parts]
    return [p for p in files if p.is_file() and p.suffix in TEXT_SUFFIXES]


def _text(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return None


def test_forbidden_pattern_catches_what_it_should():
    for bad in ("see benchmarks.md sec. 1", "(lessons.md)", "/work/../shared/x", "/home/me/x",
                "thesis.txt line 3", "issue 6", "Issue 12", "issue #3", "issues 4"):
        assert FORBIDDEN.search(bad), bad
    for good in ("(3.21) in the thesis", "color: #222;", "#define N 3", "# 3 masses",
                 "&#39;", "tissue", "thesis Chapter 7", "the benchmark case"):
        assert not FORBIDDEN.search(good), good


def test_no_references_outside_the_repository_or_to_a_tracker():
    me = Path(__file__).resolve()
    hits = []
    for path in _tracked():
        if path.resolve() == me:
            continue
        text = _text(path)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            m = FORBIDDEN.search(line)
            if m:
                hits.append(f"{path.relative_to(REPO)}:{n}: {m.group(0)!r}")
    assert not hits, "text that refers outside the code:\n" + "\n".join(hits)


#: a line git leaves where a merge conflicted
CONFLICT = re.compile(r"^(<{7} |>{7} |={7}$)")


def test_no_file_holds_an_unresolved_merge_conflict():
    assert CONFLICT.search("<<<<<<< HEAD") and CONFLICT.search("=" * 7)
    assert not CONFLICT.search("=" * 8) and not CONFLICT.search("a <<<<<<< b")
    me = Path(__file__).resolve()
    hits = [f"{path.relative_to(REPO)}:{n}"
            for path in _tracked() if path.resolve() != me and (text := _text(path))
            for n, line in enumerate(text.splitlines(), 1) if CONFLICT.search(line)]
    assert not hits, "unresolved merge conflicts:\n" + "\n".join(hits)


def _module_doc(path: Path) -> tuple[str, int] | None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    if not (tree.body and isinstance(tree.body[0], ast.Expr)
            and isinstance(tree.body[0].value, ast.Constant)
            and isinstance(tree.body[0].value.value, str)):
        return None
    node = tree.body[0]
    return node.value.value, node.end_lineno - node.lineno + 1


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")
                  if "__pycache__" not in p.parts)


def module_doc_problem(doc: str, n_lines: int) -> str | None:
    """Why ``doc`` is not a one-paragraph module docstring, or ``None``."""
    paragraphs = [p for p in re.split(r"\n[ \t]*\n", doc.strip()) if p.strip()]
    if n_lines > MAX_MODULE_DOC_LINES:
        return f"{n_lines} lines (at most {MAX_MODULE_DOC_LINES})"
    if len(paragraphs) > 2:
        return f"{len(paragraphs)} paragraphs (a summary line and at most one paragraph)"
    if len(paragraphs) == 2 and "\n" in paragraphs[0].strip():
        return "the summary before the paragraph is longer than one line"
    return None


def test_module_doc_rule():
    assert module_doc_problem("One line.", 1) is None
    assert module_doc_problem("One line.\n\nA short paragraph\nof two lines.\n", 5) is None
    assert module_doc_problem("One line\nand more, no blank.\n", 3) is None
    assert module_doc_problem("A.\n\nB.\n\nC.\n", 7) is not None
    assert module_doc_problem("A\nsummary.\n\nB.\n", 6) is not None
    assert module_doc_problem("x\n" * 20, 22) is not None


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(REPO)))
def test_module_docstring_is_one_paragraph(path):
    found = _module_doc(path)
    assert found is not None, f"{path.relative_to(REPO)} has no module docstring"
    problem = module_doc_problem(*found)
    assert problem is None, f"{path.relative_to(REPO)}: module docstring has {problem}"
