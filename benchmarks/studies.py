"""``python -m benchmarks.studies``: run the shipped studies, print their key figures.

Every shipped study runs at full size through all pipeline stages into ``OUT/<study>``
(default ``runs/studies``) and its key figures (:func:`key_figures`) are compared, with the
tolerances of :func:`within`, against the table "Shipped studies: expected key figures" of
``docs/results.md``, which is parsed (the one source of the expectations). The exit status is
non-zero when a figure is out of tolerance, a stage fails, or an ``xfail`` expectation holds;
options are in ``--help``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["FIGURES", "key_figures", "within", "parse_expectations", "check", "run_study",
           "format_table", "main"]

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "results.md"
HEADING = "## Shipped studies: expected key figures"

#: key figure -> meaning (the order of the table)
FIGURES = {
    "stages_ok": "pipeline stages with status ok or cached (of 9)",
    "selected_order": "selected model order n_x*",
    "gamma_selected": "gamma at the selected order",
    "J_exp_true": "J(Po, C_exp), exact H-infinity norm",
    "J_exp_wc": "J_WC(P_RCR, C_exp), skewed-mu",
    "J_rp_true": "J(Po, C_RP), exact H-infinity norm",
    "J_rp_wc": "J_WC(P_RCR, C_RP), skewed-mu",
    "bw_rp_hz": "closed-loop bandwidth of C_RP with Po (smallest loop)",
    "order_rp": "order of the reduced C_RP",
    "discrete_stable": "discrete closed loop with the delay stable (1 = yes)",
    "cosim_peak_error_m": "co-simulation: peak tracking error (largest coordinate)",
    "cosim_peak_command_V": "co-simulation: peak actuator command",
    "cosim_saturation": "co-simulation: saturated samples (all actuators)",
    "cosim_ref_deviation": "co-simulation: FMU loop against the pure-Python loop (relative)",
    "hil_ticks": "HIL rehearsal: ticks run",
    "hil_faults": "HIL rehearsal: missed + late + incomplete + CRC + stale + watchdog + safe",
    "hil_peak_command_V": "HIL rehearsal: peak actuator command",
}


def _max_abs(d: dict | None) -> float | None:
    if not d:
        return None
    vals = [abs(float(v)) for v in d.values() if v is not None]
    return max(vals) if vals else None


def key_figures(results: dict, run_dir: str | Path | None = None) -> dict[str, Any]:
    """The key figures of one run (``FIGURES``) from its ``results.json`` content.

    A figure that the run did not compute is ``None``. ``run_dir`` is needed for the HIL
    command peak (read from ``artifacts/hil/signals.npz``).
    """
    import numpy as np

    st = results.get("stages") or {}
    out: dict[str, Any] = dict.fromkeys(FIGURES)
    out["stages_ok"] = sum(1 for e in st.values() if e.get("status") in ("ok", "cached"))
    out["selected_order"] = results.get("selected_order")
    out["gamma_selected"] = results.get("gamma_selected")
    ex, rob = results.get("experimental") or {}, results.get("robust") or {}
    out["J_exp_true"], out["J_exp_wc"] = ex.get("J_true"), ex.get("J_worst_case")
    out["J_rp_true"], out["J_rp_wc"] = rob.get("J_true"), rob.get("J_worst_case")
    bw = rob.get("bandwidth_hz")
    if bw is not None:
        bws = [b for b in (bw if isinstance(bw, list) else [bw]) if b is not None]
        out["bw_rp_hz"] = min(bws) if bws else None
    out["order_rp"] = rob.get("order_reduced", rob.get("order"))
    disc = results.get("discrete") or {}
    if disc.get("closed_loop_stable") is not None:
        out["discrete_stable"] = int(bool(disc["closed_loop_stable"]))
    cs = results.get("cosim") or {}
    if cs:
        out["cosim_peak_error_m"] = _max_abs(cs.get("peak_error"))
        out["cosim_peak_command_V"] = _max_abs(cs.get("peak_command"))
        out["cosim_saturation"] = cs.get("saturation_total")
        out["cosim_ref_deviation"] = cs.get("max_rel_deviation_from_reference")
    hil = results.get("hil") or {}
    if hil:
        out["hil_ticks"] = hil.get("ticks")
        out["hil_faults"] = sum(int(hil.get(k) or 0) for k in (
            "missed", "late", "incomplete", "crc_errors", "stale", "wd_trips", "safe_ticks"))
        rel = (results.get("artifacts") or {}).get("hil_npz")
        if run_dir is not None and rel and (Path(run_dir) / rel).is_file():
            with np.load(Path(run_dir) / rel) as sig:
                out["hil_peak_command_V"] = float(np.max(np.abs(sig["v"])))
    return out


def within(value, expected, tol: str) -> bool:
    """Whether ``value`` meets ``expected`` under the tolerance text ``tol`` (see Notes).

    Notes
    -----
    Tolerances: ``exact`` (equality), ``rel X`` (``|v - e| <= X |e|``), ``abs X``
    (``|v - e| <= X``), ``max`` (``v <= e``). The same functions check the reduced runs of
    ``tests/test_studies_e2e.py`` against its own expected values.
    """
    if value is None or expected is None:
        return value is None and expected is None
    kind, _, arg = tol.strip().partition(" ")
    if kind == "exact":
        return value == expected
    v, e = float(value), float(expected)
    if not (math.isfinite(v) and math.isfinite(e)):
        return False
    if kind == "rel":
        return abs(v - e) <= float(arg) * abs(e)
    if kind == "abs":
        return abs(v - e) <= float(arg)
    if kind == "max":
        return v <= e
    raise ValueError(f"unknown tolerance {tol!r} (exact, rel X, abs X or max)")


def _number(text: str):
    text = text.strip().strip("`")
    if text in ("", "-", "none", "null"):
        return None
    try:
        return int(text)
    except ValueError:
        return float(text)


def parse_expectations(path: str | Path = DOC) -> dict[str, dict[str, dict]]:
    """Expected key figures by study from the markdown table under ``HEADING``.

    The table has one row per key figure, ``| figure | tolerance | <study> | ... |``, with
    one column per study (named in the header row). ``-`` means no expectation; a value
    followed by ``(xfail)`` is an expectation known not to hold yet (the reason is given
    under the table).
    """
    text = Path(path).read_text(encoding="utf-8")
    if HEADING not in text:
        raise ValueError(f"{path}: no section {HEADING!r}")
    body = re.split(r"\n## ", text.split(HEADING, 1)[1], maxsplit=1)[0]
    rows: list[list[str]] = []
    for ln in body.splitlines():  # the table whose header starts | figure | tolerance |
        cells = [c.strip().strip("`") for c in ln.strip().strip("|").split("|")]
        if rows and not ln.lstrip().startswith("|"):
            break
        if rows or (ln.lstrip().startswith("|") and cells[:2] == ["figure", "tolerance"]):
            rows.append(cells)
    if len(rows) < 3:
        raise ValueError(f"{path}: no table | figure | tolerance | <study> ... under "
                         f"{HEADING!r}")
    studies = rows[0][2:]
    out: dict[str, dict[str, dict]] = {s: {} for s in studies}
    for cells in rows[2:]:  # rows[1] is the |---| separator
        fig, tol = cells[0], cells[1]
        if fig not in FIGURES:
            raise ValueError(f"{path}: unknown key figure {fig!r}")
        if len(cells) != len(studies) + 2:
            raise ValueError(f"{path}: row {fig!r} has {len(cells) - 2} study cells, "
                             f"expected {len(studies)}")
        for study, cell in zip(studies, cells[2:], strict=True):
            xfail = cell.endswith("(xfail)")
            value = cell[: -len("(xfail)")] if xfail else cell
            if value.strip() in ("-", ""):
                continue
            out[study][fig] = {"expected": _number(value), "tol": tol, "xfail": xfail,
                               "note": "xfail (see docs/results.md)" if xfail else ""}
    return out


def check(study: str, figures: dict, expected: dict[str, dict]) -> list[dict]:
    """One row per expected figure: value, expectation and verdict
    (``ok``, ``FAIL``, ``xfail`` or ``XPASS``)."""
    rows = []
    for fig, exp in expected.items():
        ok = within(figures.get(fig), exp["expected"], exp["tol"])
        verdict = ("XPASS" if ok else "xfail") if exp["xfail"] else ("ok" if ok else "FAIL")
        rows.append({"study": study, "figure": fig, "value": figures.get(fig),
                     "expected": exp["expected"], "tol": exp["tol"], "verdict": verdict,
                     "note": exp["note"]})
    return rows


def _cpu_seconds() -> float:
    """CPU time of this process and its finished child processes (compilers, runners)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def run_study(name: str, out: Path) -> tuple[dict, dict]:
    """Run a shipped study into ``out`` (``--force``).

    Returns results.json and ``{"wall_s", "cpu_s"}`` (CPU time of this process and its
    children, which tells the work apart from waiting on a shared machine).
    """
    from rcrid.pipeline import PipelineError, run_pipeline
    from rcrid.study import load_study

    t0, c0 = time.perf_counter(), _cpu_seconds()
    try:
        res = run_pipeline(load_study(name), out, force=True, echo=None)
    except PipelineError:
        res = json.loads((out / "results.json").read_text())
    return res, {"wall_s": time.perf_counter() - t0, "cpu_s": _cpu_seconds() - c0}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(rows: list[dict], times: dict[str, dict]) -> str:
    """The rows as one text table; ``times`` (by study) adds the measured run times."""
    cols = ("study", "figure", "value", "expected", "tol", "verdict")
    cells = [[_fmt(r[c]) for c in cols] for r in rows]
    for name, t in times.items():
        for key in ("wall_s", "cpu_s"):
            cells.append([name, f"runtime {key}", f"{t[key]:.1f}", "-", "-", "(measured)"])
    w = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(cols)),
             "  ".join("-" * x for x in w)]
    lines += ["  ".join(r[i].ljust(w[i]) for i in range(len(cols))) for r in cells]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from rcrid.study import shipped_studies

    ap = argparse.ArgumentParser(prog="python -m benchmarks.studies", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--only", action="append", default=[], help="study name (repeatable)")
    ap.add_argument("--out", default="runs/studies", help="parent folder of the run folders")
    ap.add_argument("--check", action="store_true",
                    help="check existing run folders in --out instead of running")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    expected = parse_expectations()
    names = list(shipped_studies())
    unknown = [n for n in args.only if n not in names]
    if unknown:
        print(f"unknown study {unknown[0]!r}; shipped: {', '.join(names)}", file=sys.stderr)
        return 2
    names = args.only or names
    rows: list[dict] = []
    times: dict[str, dict] = {}
    for name in names:
        run_dir = Path(args.out) / name
        if args.check:
            res = json.loads((run_dir / "results.json").read_text())
        else:
            print(f"running {name} ...", flush=True)
            res, times[name] = run_study(name, run_dir)
            print(f"  {res.get('status')} in {times[name]['wall_s']:.1f} s "
                  f"(CPU {times[name]['cpu_s']:.1f} s)", flush=True)
        if res.get("status") != "ok":
            print(f"{name}: run {res.get('status')}: {res.get('error')}", flush=True)
        if name not in expected:
            rows.append({"study": name, "figure": "-", "value": None, "expected": None,
                         "tol": "-", "verdict": "FAIL", "note": "no expectations documented"})
            continue
        rows += check(name, key_figures(res, run_dir), expected[name])
    print(format_table(rows, times))
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "runtime_s": times}, indent=1))
    bad = [r for r in rows if r["verdict"] in ("FAIL", "XPASS")]
    known = sum(r["verdict"] == "xfail" for r in rows)
    print(f"\n{len(rows) - len(bad)} of {len(rows)} figures as documented"
          + (f" ({known} known to fail, marked xfail)" if known else "")
          + (f"; {len(bad)} not: " + ", ".join(f"{r['study']}.{r['figure']}" for r in bad)
             if bad else ""))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
