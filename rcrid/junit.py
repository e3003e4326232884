"""JUnit XML for the verification checks: one test case per criterion and stage.

The dialect is that of pytest's ``--junitxml`` (the "xunit2" family that GitHub Actions
reporters, GitLab and Jenkins load); :func:`junit_tree` describes the document.
"""

from __future__ import annotations

import datetime
import re
import socket
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from rcrid import __version__
from rcrid.verify import EXIT_VERIFY_FAILED, VERIFY_STAGES, failure_lines

__all__ = ["junit_tree", "write_junit", "add_verify_arguments", "conclude",
           "check_junit_target"]


# characters XML 1.0 cannot carry (control characters other than tab, newline, return;
# surrogates; U+FFFE/U+FFFF): replaced, so that any message yields a well-formed file
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def _x(text) -> str:
    return _NOT_XML.sub("\ufffd", str(text))


def _time(x) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return "0.000"
    return f"{max(v, 0.0):.3f}"


def _num(x) -> str:
    return "n/a" if x is None else f"{x:.6g}"


def junit_tree(section: dict, study, results: dict | None = None) -> ET.ElementTree:
    """The JUnit document of a ``verify`` section.

    Notes
    -----
    A ``<testsuites>`` root holding one ``<testsuite>`` named ``rcrid.<study>`` with the
    counts ``tests``, ``failures``, ``errors``, ``skipped``, a ``time`` in seconds with at most
    three decimals, ``timestamp`` and ``hostname``, a ``<properties>`` block (study, study
    hash, command, rcrid version), and one ``<testcase classname="rcrid.<study>.<stage>"
    name="<criterion>">`` per check. A failed check holds ``<failure message=... type=...>``,
    a skipped one ``<skipped message=... type=...>``; every case carries its measured value,
    limit and margin in ``<system-out>``.

    The stage's run time (from ``results.json``) is the time of its first test case and 0 for
    the others, so that the suite's time is the time spent in the verified stages.
    """
    results = results or {}
    name = getattr(study, "name", str(study))
    stages = results.get("stages", {})
    rows = section.get("criteria", [])
    lines = iter(failure_lines(section))
    seen: set[str] = set()
    cases = []
    total = 0.0
    for row in rows:
        t = 0.0
        if row["stage"] not in seen:
            seen.add(row["stage"])
            st = stages.get(VERIFY_STAGES.get(row["stage"], row["stage"])) or {}
            t = float(st.get("seconds") or 0.0)
        total += t
        cases.append((row, t))
    suites = ET.Element("testsuites", {
        "name": "rcrid verify", "tests": str(len(rows)), "failures": str(section["failed"]),
        "errors": "0", "time": _time(total)})
    suite = ET.SubElement(suites, "testsuite", {
        "name": f"rcrid.{name}", "tests": str(len(rows)), "failures": str(section["failed"]),
        "errors": "0", "skipped": str(section["skipped"]), "time": _time(total),
        "timestamp": datetime.datetime.now().isoformat(timespec="seconds"),
        "hostname": socket.gethostname()})
    props = ET.SubElement(suite, "properties")
    for k, v in (("study", name), ("study_hash", study.hash() if hasattr(study, "hash") else ""),
                 ("command", section.get("command", "")), ("rcrid", __version__)):
        ET.SubElement(props, "property", {"name": k, "value": _x(v)})
    for row, t in cases:
        tc = ET.SubElement(suite, "testcase", {
            "classname": f"rcrid.{name}.{row['stage']}", "name": row["criterion"],
            "time": _time(t)})
        unit = "" if row["unit"] == "1" else f" {row['unit']}"
        if row["status"] == "fail":
            f = ET.SubElement(tc, "failure", {"type": "VerificationFailure",
                                              "message": _x(next(lines))})
            f.text = _x(row.get("detail") or "")
        elif row["status"] == "skipped":
            ET.SubElement(tc, "skipped", {"type": "pytest.skip",
                                          "message": _x(row.get("detail") or "skipped")})
        out = ET.SubElement(tc, "system-out")
        out.text = _x(f"measured {_num(row.get('measured'))}{unit}; limit {row['relation']} "
                    f"{_num(row.get('limit'))}{unit}; margin {_num(row.get('margin'))}{unit}"
                    + (f"; {row['detail']}" if row.get("detail") else ""))
    ET.indent(suites)
    return ET.ElementTree(suites)


def write_junit(path: str | Path, section: dict, study, results: dict | None = None) -> Path:
    """Write the JUnit file of a ``verify`` section; the folder is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tree = junit_tree(section, study, results)
    tmp = path.with_name(path.name + ".tmp")
    tree.write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
    return path


def _is_junit_file(path: Path) -> bool:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError, UnicodeDecodeError, ValueError):
        return False
    return root.tag in ("testsuites", "testsuite")


def check_junit_target(path, *, force: bool = False, inputs=()) -> None:
    """Refuse a ``--junit FILE`` that would clobber a file, before any work is done.

    Parameters
    ----------
    path : str or Path or None
        The ``--junit`` argument (None: nothing to check).
    force : bool
        ``--force``: an existing JUnit file (a ``testsuites`` or ``testsuite`` document) may
        be replaced; any other file never is.
    inputs : sequence of str or Path
        Files the command reads (the study): never a JUnit target.

    Raises
    ------
    InputError
        The target is a folder, lies below a file, is one of ``inputs``, or exists (without
        ``force``, or with it when it is not a JUnit file).
    """
    from rcrid.errors import InputError

    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise InputError(f"--junit {path}: is a folder; name a file, e.g. {p / 'junit.xml'}")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"--junit {path}: {parent} is a file, not a folder")
            break
    for src in inputs:
        if src is not None and Path(src).exists() and p.exists() and p.samefile(src):
            raise InputError(f"--junit {path}: is the study the command reads; name another "
                             "file")
    if p.exists():
        if not force:
            raise InputError(f"--junit {path}: the file exists; pass --force to replace an "
                             "earlier JUnit file, or name another file")
        if not _is_junit_file(p):
            raise InputError(f"--junit {path}: the file exists and is not a JUnit XML file; "
                             "--force replaces only those, name another file")


def add_verify_arguments(p) -> None:
    """``--junit FILE`` and ``--no-verify`` for a command that verifies."""
    p.add_argument("--junit", metavar="FILE", default=None,
                   help="write the verification checks as JUnit XML (one test case per "
                        "criterion and stage)")
    p.add_argument("--no-verify", action="store_true",
                   help="report failed [verify] criteria without failing (exit 0)")


def conclude(section: dict | None, args, study, results: dict | None = None,
             stream=None) -> int:
    """Write the JUnit file, print one line per failed check, return the exit status.

    Returns :data:`EXIT_VERIFY_FAILED` when a check failed and ``args.no_verify`` is not
    set, else 0.
    """
    stream = sys.stderr if stream is None else stream
    if section is None:
        return 0
    no_verify = bool(getattr(args, "no_verify", False))
    junit = getattr(args, "junit", None)
    if junit:
        write_junit(junit, section, study, results)
    lines = failure_lines(section)
    print(f"verify: {section['status']} ({section['failed']} failed, {section['passed']} "
          f"passed, {section['skipped']} skipped)" + (f"; JUnit {junit}" if junit else ""))
    word = "verify (not enforced)" if no_verify else "verify failed"
    for ln in lines:
        print(f"rcrid: {word}: {ln}", file=stream)
    if lines and not no_verify:
        return EXIT_VERIFY_FAILED
    return 0
