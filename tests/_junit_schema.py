"""A structural validator for the JUnit XML dialect that pytest's ``--junitxml`` writes.

pytest validates its own output against the Jenkins xUnit plugin's ``junit-10.xsd``. This
module checks the rules of that schema with :mod:`xml.etree` (no schema file, no extra
dependency):

* global elements: ``testsuites``, ``testsuite``, ``testcase``, ``properties``, ``property``,
  ``failure``, ``errors``, ``skipped``, ``system-out``, ``system-err``, ``rerunFailure``,
  ``rerunError``, ``flakyFailure``, ``flakyError``; the root is ``testsuites`` or
  ``testsuite``;
* for each element: the attributes it may carry, those it must carry, the child elements it
  may contain (and in which order, for sequences), and whether it may contain text;
* ``time`` of a suite is the schema's SUREFIRE_TIME pattern (digits with optional thousands
  separators and at most three decimals).

On top of the schema (which leaves the counts free-form strings) :func:`validate_junit`
checks that the counts of each suite are non-negative integers equal to its test cases.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

__all__ = ["JUnitSchemaError", "validate_junit", "validate_element"]

# the SUREFIRE_TIME restriction of the schema
SUREFIRE_TIME = re.compile(r"(([0-9]{0,3},)*[0-9]{3}|[0-9]{0,3})*(\.[0-9]{0,3})?")

_OUTCOMES = ("skipped", "errors", "failure", "rerunFailure", "rerunError", "flakyFailure",
             "flakyError", "system-out", "system-err")
_RERUN = {"attrs": {"message", "type"}, "required": {"type"}, "mixed": True,
          "sequence": ["stackTrace", "system-out", "system-err"]}

#: per element: allowed attributes, required attributes, allowed children (any order and
#: count, or an ordered optional ``sequence``), text allowed, attribute patterns
RULES: dict[str, dict] = {
    "testsuites": {"attrs": {"name", "time", "tests", "failures", "errors"}, "required": set(),
                   "children": {"testsuite"}, "mixed": False,
                   "patterns": {"time": SUREFIRE_TIME}},
    "testsuite": {"attrs": {"name", "tests", "failures", "errors", "group", "time", "skipped",
                            "timestamp", "hostname", "id", "package", "file", "log", "url",
                            "version"},
                  "required": {"name", "tests", "failures", "errors"},
                  "children": {"testsuite", "properties", "testcase", "system-out",
                               "system-err"},
                  "mixed": False, "patterns": {"time": SUREFIRE_TIME}},
    "properties": {"attrs": set(), "required": set(), "children": {"property"},
                   "mixed": False},
    "property": {"attrs": {"name", "value"}, "required": {"name", "value"},
                 "children": set(), "mixed": False},
    "testcase": {"attrs": {"name", "time", "classname", "group"}, "required": {"name"},
                 "children": set(_OUTCOMES), "mixed": False},
    "failure": {"attrs": {"type", "message"}, "required": set(), "children": set(),
                "mixed": True},
    "errors": {"attrs": {"type", "message"}, "required": set(), "children": set(),
               "mixed": True},
    "skipped": {"attrs": {"type", "message"}, "required": set(), "children": set(),
                "mixed": True},
    "system-out": {"attrs": set(), "required": set(), "children": set(), "mixed": True},
    "system-err": {"attrs": set(), "required": set(), "children": set(), "mixed": True},
    "stackTrace": {"attrs": set(), "required": set(), "children": set(), "mixed": True},
    "rerunFailure": _RERUN, "rerunError": _RERUN, "flakyFailure": _RERUN,
    "flakyError": _RERUN,
}


class JUnitSchemaError(AssertionError):
    """The document breaks a rule of the schema; the message names the element path."""


def _blank(text: str | None) -> bool:
    return text is None or not text.strip()


def validate_element(el: ET.Element, path: str = "") -> None:
    """Check ``el`` and its subtree against :data:`RULES`."""
    where = f"{path}/{el.tag}"
    rule = RULES.get(el.tag)
    if rule is None:
        raise JUnitSchemaError(f"{where}: element {el.tag!r} is not in the schema")
    extra = set(el.attrib) - rule["attrs"]
    if extra:
        raise JUnitSchemaError(f"{where}: attribute(s) {sorted(extra)} not allowed")
    missing = rule["required"] - set(el.attrib)
    if missing:
        raise JUnitSchemaError(f"{where}: required attribute(s) {sorted(missing)} missing")
    for attr, pat in rule.get("patterns", {}).items():
        if attr in el.attrib and not pat.fullmatch(el.attrib[attr]):
            raise JUnitSchemaError(f"{where}: {attr}={el.attrib[attr]!r} does not match the "
                                   "schema's pattern")
    if not rule["mixed"]:
        if not _blank(el.text) or any(not _blank(c.tail) for c in el):
            raise JUnitSchemaError(f"{where}: text content is not allowed")
    kids = list(el)
    if "sequence" in rule:
        seq = rule["sequence"]
        pos = -1
        for c in kids:
            if c.tag not in seq or seq.index(c.tag) <= pos:
                raise JUnitSchemaError(f"{where}: child {c.tag!r} out of the sequence {seq}")
            pos = seq.index(c.tag)
    else:
        for c in kids:
            if c.tag not in rule["children"]:
                raise JUnitSchemaError(f"{where}: child {c.tag!r} not allowed (allowed: "
                                       f"{sorted(rule['children'])})")
    if rule.get("mixed") and el.tag in ("system-out", "system-err", "stackTrace", "failure",
                                        "errors", "skipped") and kids:
        raise JUnitSchemaError(f"{where}: {el.tag} holds text only")
    for c in kids:
        validate_element(c, where)


def _check_counts(suite: ET.Element, where: str) -> None:
    cases = suite.findall("testcase")
    counts = {}
    for key in ("tests", "failures", "errors", "skipped"):
        v = suite.get(key)
        if v is None:
            continue
        if not v.isdigit():
            raise JUnitSchemaError(f"{where}: {key}={v!r} is not a non-negative integer")
        counts[key] = int(v)
    real = {"tests": len(cases),
            "failures": sum(c.find("failure") is not None for c in cases),
            "errors": sum(c.find("errors") is not None or c.find("error") is not None
                          for c in cases),
            "skipped": sum(c.find("skipped") is not None for c in cases)}
    for key, v in counts.items():
        if v != real[key]:
            raise JUnitSchemaError(f"{where}: {key}={v} but {real[key]} such test cases")


def validate_junit(source) -> ET.Element:
    """Parse and validate a JUnit file (path) or element; return the root element."""
    root = source if isinstance(source, ET.Element) else ET.parse(Path(source)).getroot()
    if root.tag not in ("testsuites", "testsuite"):
        raise JUnitSchemaError(f"root element {root.tag!r}: expected testsuites or testsuite")
    validate_element(root)
    for i, suite in enumerate(root.iter("testsuite")):
        _check_counts(suite, f"testsuite[{i}]")
    return root
