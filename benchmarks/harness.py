"""Benchmark harness: discover ``bench_*.py`` modules, run them, print one table.

A benchmark module ``benchmarks/bench_<topic>.py`` defines ``run() -> list[dict]`` whose
rows have ``name``, ``value``, ``unit``, ``baseline_name``, ``baseline`` (measured in the
same process run), ``ratio`` (as the row defines it, typically baseline / value) and
``target`` (a short text). A module that raises is reported in the table and makes the
harness exit non-zero; the other modules still run.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
import sys
import time
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["REQUIRED_KEYS", "discover", "run_modules", "format_table", "main"]

REQUIRED_KEYS = ("name", "value", "unit", "baseline_name", "baseline", "ratio", "target")
COLUMNS = ("module", "name", "value", "unit", "baseline_name", "baseline", "ratio", "target")
HERE = Path(__file__).resolve().parent


def discover(folder: str | Path = HERE, only: Iterable[str] = ()) -> list[Path]:
    """The ``bench_*.py`` files in ``folder``, sorted.

    ``only`` keeps the modules whose topic (the name after ``bench_``) contains one of its
    strings.
    """
    files = sorted(Path(folder).glob("bench_*.py"))
    only = list(only)
    if only:
        files = [f for f in files if any(o in f.stem[len("bench_"):] for o in only)]
    return files


def _load(path: Path):
    if path.parent.resolve() == HERE:
        return importlib.import_module(f"benchmarks.{path.stem}")
    spec = importlib.util.spec_from_file_location(f"_bench_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_row(row: Any, where: str) -> dict:
    if not isinstance(row, dict):
        raise TypeError(f"{where}: each entry must be a dict, got {type(row).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in row]
    if missing:
        raise TypeError(f"{where}: entry {row.get('name', '?')!r} lacks keys {missing}")
    for k in ("value", "baseline", "ratio"):
        v = row[k]
        if v is not None and not isinstance(v, int | float):
            raise TypeError(f"{where}: {k} of {row['name']!r} must be a number, got {v!r}")
    return row


def run_modules(paths: Iterable[Path]) -> tuple[list[dict], list[str]]:
    """Run each module's ``run()``; return the rows and the error messages."""
    rows: list[dict] = []
    errors: list[str] = []
    for path in paths:
        t0 = time.perf_counter()
        try:
            module = _load(path)
            entries = module.run()
            if not isinstance(entries, list):
                raise TypeError(f"run() must return a list, got {type(entries).__name__}")
            for e in entries:
                rows.append({"module": path.stem, **_check_row(e, path.name)})
        except Exception as exc:
            errors.append(f"{path.name}: {type(exc).__name__}: {exc}")
            rows.append({"module": path.stem, "name": "ERROR", "value": None, "unit": "",
                         "baseline_name": "", "baseline": None, "ratio": None,
                         "target": f"{type(exc).__name__}: {exc}"[:60]})
            traceback.print_exc(file=sys.stderr)
        print(f"[bench] {path.name}: {time.perf_counter() - t0:.2f} s", file=sys.stderr)
    return rows, errors


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def format_table(rows: list[dict]) -> str:
    """One plain-text table of all rows."""
    cells = [list(COLUMNS)] + [[_fmt(r.get(c)) for c in COLUMNS] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    numeric = {"value", "baseline", "ratio"}
    lines = []
    for n, row in enumerate(cells):
        parts = [
            cell.rjust(w) if COLUMNS[i] in numeric and n else cell.ljust(w)
            for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        ]
        lines.append("  ".join(parts).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    p.add_argument("only", nargs="*", help="run only the modules whose topic contains one of these")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.add_argument("--dir", default=str(HERE), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    paths = discover(args.dir, args.only)
    if not paths:
        print(f"no benchmark modules bench_*.py found in {args.dir}", file=sys.stderr)
        return 1
    rows, errors = run_modules(paths)
    print(format_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=str) + "\n")
    if errors:
        print(f"{len(errors)} benchmark module(s) failed: " + "; ".join(errors), file=sys.stderr)
        return 1
    return 0
