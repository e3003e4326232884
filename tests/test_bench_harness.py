"""The benchmark harness on fake bench modules (no timing assertions)."""

from __future__ import annotations

import json
import textwrap

from benchmarks import harness

GOOD = """
def run():
    return [{"name": "fast thing", "value": 2.0, "unit": "ms", "baseline_name": "slow thing",
             "baseline": 20.0, "ratio": 10.0, "target": ">= 10x"}]
"""
BROKEN = """
def run():
    raise RuntimeError("no FMU built")
"""
MALFORMED = """
def run():
    return [{"name": "half an entry", "value": 1.0}]
"""


def _write(folder, name, text):
    (folder / f"{name}.py").write_text(textwrap.dedent(text))


def test_discovers_only_bench_modules(tmp_path):
    _write(tmp_path, "bench_b", GOOD)
    _write(tmp_path, "bench_a", GOOD)
    _write(tmp_path, "helper", GOOD)
    assert [p.stem for p in harness.discover(tmp_path)] == ["bench_a", "bench_b"]
    assert [p.stem for p in harness.discover(tmp_path, ["b"])] == ["bench_b"]


def test_table_and_json(tmp_path, capsys):
    _write(tmp_path, "bench_good", GOOD)
    out_json = tmp_path / "rows.json"
    assert harness.main(["--dir", str(tmp_path), "--json", str(out_json)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split() == ["module", "name", "value", "unit", "baseline_name", "baseline",
                                "ratio", "target"]
    row = table[2]
    for cell in ("bench_good", "fast thing", "2", "ms", "slow thing", "20", "10", ">= 10x"):
        assert cell in row
    rows = json.loads(out_json.read_text())
    assert rows == [{"module": "bench_good", "name": "fast thing", "value": 2.0, "unit": "ms",
                     "baseline_name": "slow thing", "baseline": 20.0, "ratio": 10.0,
                     "target": ">= 10x"}]


def test_failures_are_reported_and_others_still_run(tmp_path, capsys):
    _write(tmp_path, "bench_1_good", GOOD)
    _write(tmp_path, "bench_2_broken", BROKEN)
    _write(tmp_path, "bench_3_malformed", MALFORMED)
    assert harness.main(["--dir", str(tmp_path)]) == 1
    captured = capsys.readouterr()
    assert "fast thing" in captured.out
    assert "no FMU built" in captured.out and "ERROR" in captured.out
    assert "lacks keys" in captured.err and "2 benchmark module(s) failed" in captured.err


def test_empty_folder_is_an_error(tmp_path, capsys):
    assert harness.main(["--dir", str(tmp_path)]) == 1
    assert "no benchmark modules" in capsys.readouterr().err


def test_shipped_study_bench_follows_the_contract():
    from benchmarks import bench_study

    rows = bench_study.run()
    assert rows and all(set(harness.REQUIRED_KEYS) <= set(r) for r in rows)
    for r in rows:
        assert r["value"] > 0 and r["baseline"] > 0
        assert abs(r["ratio"] - r["value"] / r["baseline"]) < 1e-9
