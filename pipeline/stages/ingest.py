"""Read rig logs (MCAP block/sample layouts, PLC CSV; files or folders) into normalized runs.

Writes OUT/inventory.csv (one row per input file: status ok/recovered/rejected and the reason)
and OUT/runs/<run_id>.parquet. Exit status: 0 every file ok; 1 some files rejected or only
partly recovered (0 with --exit-zero, for dvc repro); 2 could not run (a given path does
not exist, bad parameters, the output cannot be written).
"""
from __future__ import annotations

import argparse
import os
import sys

from pipeline.ingest import IngestParams, IngestSummary, ingest_paths, load_runs
from pipeline.params import add_params_argument, block, build, load_params

__all__ = ["add_arguments", "run", "ingest", "ingest_paths", "load_runs", "IngestParams"]


def ingest(paths, out_dir, params: dict, *, cache_dir=None) -> IngestSummary:
    """Library entry for other commands (`aircap analyze`): ingest with params.yaml's block.

    params: the whole params.yaml mapping (its `ingest` block is used). Returns the
    IngestSummary (inventory DataFrame, exit_status, run_paths()). Raises ParamsError for a
    bad `ingest` block, OSError if out_dir cannot be written; bad input files never raise.
    """
    return ingest_paths(paths, out_dir, build(IngestParams, block(params, "ingest"), "ingest"),
                        cache_dir=cache_dir)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", metavar="PATH", help="log files or folders")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder (inventory.csv, runs/)")
    add_params_argument(parser, "ingest")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="content-hash cache folder: unchanged files are not read again")
    parser.add_argument("--exit-zero", action="store_true",
                        help="exit 0 even if files were rejected or partly recovered "
                             "(they are still listed in the inventory)")


def run(args: argparse.Namespace) -> int:
    missing = [p for p in args.paths if not os.path.exists(p)]
    if missing:  # a mistyped path: could not run (2), rather than one rejected row (1)
        print(f"aircap ingest: error: no such file or folder: {', '.join(missing)}",
              file=sys.stderr)
        return 2
    summary = ingest(args.paths, args.out, load_params(args.params), cache_dir=args.cache)
    inv = summary.inventory
    if inv.empty:
        print(f"aircap ingest: error: no .mcap or .csv files under {' '.join(args.paths)}",
              file=sys.stderr)
        return 2
    from pipeline.formats.safetext import printable   # names may hold ESC, newlines

    for row in inv[inv["status"] != "ok"].itertuples():
        print(printable(f"{row.status}: {row.file}: {row.reason}"), file=sys.stderr)
    for item in summary.ignored:
        print(printable(f"ignored: {item}"), file=sys.stderr)
    c = summary.counts
    print(f"aircap ingest: {len(inv)} file(s): {c['ok']} ok, {c['recovered']} recovered, "
          f"{c['rejected']} rejected; {summary.cache_hits} from cache; "
          f"{summary.seconds:.2f} s -> {summary.out_dir}", file=sys.stderr)
    return 0 if args.exit_zero else summary.exit_status
