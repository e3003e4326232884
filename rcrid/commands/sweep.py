"""``rcrid sweep``: identification and order selection over a range of target bandwidths.

Runs :func:`rcrid.sweep.run_sweep` on a local process pool (default) or a Dask distributed
cluster (``--executor dask``: an existing scheduler with ``--scheduler ADDRESS``, or a
LocalCluster on 127.0.0.1) and logs to ``DIR/log.txt``. The sweep folder is resumable:
rerunning the same command after an interruption computes only the points that are missing
(and appends to the log).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from rcrid.errors import RunFolderError
from rcrid.logsetup import attach_file, detach_file
from rcrid.runfolder import check_output_dir, folder_lock, write_json
from rcrid.study import load_study

META = "sweep_meta.json"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="order selection over a range of bandwidths (parallel, resumable)",
        description="Identify the model sets and select the order for N log-spaced target "
                    "bandwidths, in parallel. Writes sweep.json and the figure of the "
                    "selected order against the bandwidth (Fig. 7.3). Rerunning into the "
                    "same folder resumes: finished points are not recomputed.",
    )
    p.add_argument("study", metavar="STUDY", help="study file or shipped study name")
    p.add_argument("--fbw-min", type=float, required=True, metavar="F", help="lowest fBW [Hz]")
    p.add_argument("--fbw-max", type=float, required=True, metavar="F", help="highest fBW [Hz]")
    p.add_argument("--n", type=int, required=True, metavar="N", help="number of bandwidths")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep folder")
    p.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local process pool (default) or Dask distributed")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of an existing Dask scheduler (with --executor dask)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                   help="worker processes (default: min(2, cores))")
    p.add_argument("--force", action="store_true",
                   help="use DIR even if it holds something other than this sweep")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rcrid.sweep import bandwidth_grid, run_sweep

    study = load_study(args.study)
    from rcrid.pipeline import check_study_inputs

    check_study_inputs(study)
    fbw = bandwidth_grid(args.fbw_min, args.fbw_max, args.n)
    if args.workers < 1:
        raise RunFolderError(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    meta = {"study": study.name, "study_hash": study.hash(), "fbw_hz": [float(f) for f in fbw]}
    meta_path = out / META
    resuming = meta_path.is_file() and _same(meta_path, meta)
    check_output_dir(out, force=args.force or resuming)
    with folder_lock(out):
        write_json(meta_path, meta)
        handler = attach_file(out / "log.txt")  # INFO stays off the console unless --verbose
        try:
            res = run_sweep(study, fbw, out, executor=args.executor, workers=args.workers,
                            scheduler=args.scheduler)
        finally:
            detach_file(handler)
    print(f"rcrid sweep: {study.name}, {len(fbw)} bandwidths {fbw[0]:.4g}..{fbw[-1]:.4g} Hz "
          f"-> {out}")
    print(f"  computed {res['computed']}, reused {res['reused']}, failed {len(res['failed'])}, "
          f"wall {res['wall_s']:.1f} s on {res['workers']} {res['executor']} worker(s)")
    print("      fBW [Hz]  selected nx   gamma(nx)")
    for pt in res["points"]:
        if pt.get("error"):
            print(f"  {pt['fbw_hz']:12.5g}  {'-':>11}   {pt['error']}")
            continue
        g = ", ".join(f"{k}: {v:.3g}" if v is not None else f"{k}: -"
                      for k, v in pt["gamma"].items())
        print(f"  {pt['fbw_hz']:12.5g}  {pt['selected_order']:11d}   {g}")
    for k, v in res["failed"].items():
        print(f"  fBW {k} Hz failed: {v}")
    return 1 if res["failed"] else 0


def _same(path: Path, meta: dict) -> bool:
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return old.get("study_hash") == meta["study_hash"] and old.get("fbw_hz") == meta["fbw_hz"]
