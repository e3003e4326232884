"""JUnit XML of the verification checks, validated against the rules of the JUnit schema
that pytest's --junitxml output follows (tests/_junit_schema.py)."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rcrid import verify
from rcrid.junit import junit_tree, write_junit
from rcrid.study import loads_study
from tests._junit_schema import JUnitSchemaError, validate_junit

STUDY = loads_study("""
[study]
name = "junit_case"
[plant]
kind = "three_mass"
[design]
fbw_hz = 3.5
""")


def _section():
    rows = [verify._check("max_tracking_error_m", 1e-4, 2e-4, 'coordinate <x1> & "q"'),
            verify._check("min_bandwidth_hz", 3.0, 3.4),
            verify._skip("max_latency_p99_s", 1e-3, "latency is measured in wall-clock mode"),
            verify._check("max_overshoot", 0.1, 0.2)]
    return verify.summarize(rows, "run")


def test_pytest_junitxml_output_passes_the_validator(tmp_path):
    """The validator accepts the reference producer: pytest's own --junitxml (xunit2)."""
    (tmp_path / "test_x.py").write_text(
        "import pytest\n"
        "def test_ok():\n    pass\n"
        "def test_bad():\n    assert 1 == 2, 'a <message> & more'\n"
        "@pytest.mark.skip(reason='not today')\n"
        "def test_skip():\n    pass\n")
    out = tmp_path / "pytest.xml"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                    "-o", "junit_family=xunit2", f"--junitxml={out}", "test_x.py"],
                   cwd=tmp_path, capture_output=True, text=True, timeout=120)
    root = validate_junit(out)
    assert root.find("./testsuite").get("failures") == "1"


@pytest.mark.parametrize("mutate, rule", [
    (lambda r: r.find("./testsuite").attrib.pop("name"), "required"),
    (lambda r: r.find("./testsuite").set("time", "1.2345"), "pattern"),
    (lambda r: r.find("./testsuite/testcase").set("status", "x"), "not allowed"),
    (lambda r: r.find("./testsuite/testcase").attrib.pop("name"), "required"),
    (lambda r: ET.SubElement(r.find("./testsuite/testcase"), "verdict"), "not allowed"),
    (lambda r: ET.SubElement(r.find("./testsuite/properties"), "testcase"), "not allowed"),
    (lambda r: r.find("./testsuite/properties/property").attrib.pop("value"), "required"),
    (lambda r: ET.SubElement(r.find(".//failure"), "system-out"), "not allowed"),
    (lambda r: r.find("./testsuite").set("failures", "0"), "failures=0"),
    (lambda r: setattr(r.find("./testsuite"), "text", "loose text"), "text content"),
])
def test_validator_rejects_what_the_schema_forbids(mutate, rule):
    root = junit_tree(_section(), STUDY).getroot()
    validate_junit(root)  # valid before the change
    mutate(root)
    with pytest.raises(JUnitSchemaError, match=rule):
        validate_junit(root)


def test_one_test_case_per_criterion_and_stage(tmp_path):
    sec = _section()
    path = write_junit(tmp_path / "sub" / "junit.xml", sec, STUDY,
                       {"stages": {"cosim": {"seconds": 1.23456}}})
    root = validate_junit(path)
    suite = root.find("./testsuite")
    assert suite.get("name") == "rcrid.junit_case"
    assert (suite.get("tests"), suite.get("failures"), suite.get("skipped"),
            suite.get("errors")) == ("4", "2", "1", "0")
    cases = suite.findall("testcase")
    assert [(c.get("classname"), c.get("name")) for c in cases] == [
        ("rcrid.junit_case.cosim", "max_tracking_error_m"),
        ("rcrid.junit_case.cosim", "max_overshoot"),
        ("rcrid.junit_case.robust", "min_bandwidth_hz"),
        ("rcrid.junit_case.hil", "max_latency_p99_s")]
    fail = cases[0].find("failure")
    # the message is the stderr line; XML-special characters survive the round trip
    assert fail.get("message") == verify.failure_lines(sec)[0]
    assert 'coordinate <x1> & "q"' in fail.get("message")
    assert "measured 0.0002 m" in cases[0].find("system-out").text
    assert cases[3].find("skipped").get("message").startswith("latency is measured")
    assert cases[2].find("failure") is None and cases[2].find("skipped") is None
    # the stage time goes to its first case only, and the suite's time is their sum
    assert cases[0].get("time") == "1.235" and cases[1].get("time") == "0.000"
    assert suite.get("time") == "1.235"
    props = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert props["study"] == "junit_case" and props["study_hash"] == STUDY.hash()
    assert not (tmp_path / "sub" / "junit.xml.tmp").exists()


def test_all_passing_section_has_no_failure():
    sec = verify.summarize([verify._check("min_bandwidth_hz", 3.0, 3.4)], "cosim")
    root = validate_junit(junit_tree(sec, STUDY).getroot())
    assert root.find("./testsuite").get("failures") == "0"
    assert root.find(".//failure") is None


@given(detail=st.text(max_size=80))
@settings(max_examples=80, deadline=None)
def test_any_message_text_gives_a_well_formed_valid_file(detail, tmp_path_factory):
    sec = verify.summarize([verify._check("max_overshoot", 0.1, 0.2, detail),
                            verify._skip("max_latency_p99_s", 1e-3, detail)], "run")
    path = write_junit(tmp_path_factory.mktemp("j") / "j.xml", sec, STUDY)
    root = validate_junit(path)
    got = root.find(".//failure").text or ""
    if all(c == "\t" or c == "\n" or (" " <= c and c not in "\ufffe\uffff"
                                      and not "\ud800" <= c <= "\udfff") for c in detail):
        # nothing to replace: the text survives (XML parsers turn CR LF and CR into LF)
        assert got == detail.replace("\r\n", "\n").replace("\r", "\n")


def test_junit_target_replaces_only_an_earlier_junit_file_with_force(tmp_path):
    from rcrid.errors import InputError
    from rcrid.junit import check_junit_target

    earlier = write_junit(tmp_path / "checks.xml", _section(), STUDY)
    check_junit_target(tmp_path / "new.xml")                      # a new file: fine
    check_junit_target(earlier, force=True)                       # an earlier JUnit file
    with pytest.raises(InputError, match="exists; pass --force"):
        check_junit_target(earlier)
    other = tmp_path / "results.json"
    other.write_text("{}")
    with pytest.raises(InputError, match="not a JUnit XML file"):
        check_junit_target(other, force=True)
    with pytest.raises(InputError, match="is the study"):
        check_junit_target(earlier, force=True, inputs=[earlier])
    with pytest.raises(InputError, match="is a file, not a folder"):
        check_junit_target(other / "x.xml")
    assert other.read_text() == "{}"
