"""``rcrid cexp``: experimental controller C_exp (Table 7.1) and J(Po, C_exp) per case.

For each case (a bandwidth in Hz, or a study whose ``design.fbw_hz``, ``plant`` and
``[controller]``, when it has one, are used) :func:`cexp_case` designs C_exp (or takes the
study's) and the loop-shaping weights (7.5)-(7.6), checks closed-loop stability, and
reports the bandwidth of C_exp (Definition 20, per loop) and J(Po, C_exp) on the benchmark
grid and exactly (usage in :func:`run`).
"""

from __future__ import annotations

import argparse
import json

from rcrid.cexp import DEFAULT_CASES, cexp_case


def _cases_from_args(targets, plant_kind):
    if not targets:
        return [(f, plant_kind, None) for f in DEFAULT_CASES]
    out = []
    for t in targets:
        try:
            out.append((float(t), plant_kind, None))
            continue
        except ValueError:
            pass
        from rcrid.study import load_study

        s = load_study(t)
        out.append((s.design.fbw_hz, s.plant.kind, s))
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "cexp",
        help="experimental controller C_exp: bandwidth and J(Po, C_exp) per case",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("targets", nargs="*", metavar="STUDY_OR_FBW",
                   help="bandwidths in Hz or study files/names (default: 0.45 3.5 345)")
    p.add_argument("--plant", default="three_mass", metavar="KIND",
                   help="plant kind for bandwidth arguments (default three_mass; a kind "
                        "with a shipped model: three_mass, two_mass, reticle_stage)")
    p.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``rcrid cexp``; return the exit status.

    Examples
    --------
    ::

        rcrid cexp                      # the three-mass cases 0.45, 3.5 and 345 Hz
        rcrid cexp 1.0 10 --plant two_mass
        rcrid cexp three_mass_3p5hz --json out.json
    """
    rows = [cexp_case(f, k, study=s) for f, k, s in _cases_from_args(args.targets, args.plant)]
    hdr = (f"{'plant':<14}{'fBW [Hz]':>10}{'f_bw C_exp [Hz]':>22}{'J grid':>12}"
           f"{'J exact':>12}{'f_peak [Hz]':>13}")
    print(hdr)
    print("-" * len(hdr))
    for r in rows:
        bw = r["bandwidth_hz"]
        bwt = f"{bw[0]:.6g}" if len(bw) == 1 else f"{min(bw):.4g}..{max(bw):.4g}"
        print(f"{r['plant']:<14}{r['fbw_hz']:>10.4g}{bwt:>22}{r['J_grid']:>12.6f}"
              f"{r['J_exact']:>12.6f}{r['f_peak_hz']:>13.4g}  {r['controller']}")
    print("J = ||T(Ps, Cs)||inf with Ps = W2 Po W1, Cs = W1^-1 C_exp W2^-1 (grid: 1000 "
          "log-spaced points 0.01..1000 Hz; exact: state space, SLICOT AB13DD; f_peak 0 = "
          "supremum approached as f -> 0)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=2)
    return 0
