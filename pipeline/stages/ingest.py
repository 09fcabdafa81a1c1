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
from pipeline.formats.profile import ProfileError, resolve_profile, shipped_profiles
from pipeline.params import add_params_argument, block, build, load_params

__all__ = ["add_arguments", "run", "ingest", "ingest_paths", "load_runs", "IngestParams"]


def ingest(paths, out_dir, params: dict, *, cache_dir=None, profile=None) -> IngestSummary:
    """Library entry for other commands (`aircap analyze`): ingest with params.yaml's block.

    params: the whole params.yaml mapping (its `ingest` block is used). Returns the
    IngestSummary (inventory DataFrame, exit_status, run_paths()). `profile`: a rig profile
    (pipeline.formats.profile.Profile, e.g. from `resolve_profile(NAME or FILE)`) that reads
    every file. Raises ParamsError for a bad `ingest` block, OSError if out_dir cannot be
    written; bad input files never raise.
    """
    return ingest_paths(paths, out_dir, build(IngestParams, block(params, "ingest"), "ingest"),
                        cache_dir=cache_dir, profile=profile)


def add_profile_argument(parser: argparse.ArgumentParser) -> None:
    """--profile NAME|FILE (shared by `aircap ingest` and `aircap analyze`)."""
    parser.add_argument("--profile", default=None, metavar="NAME|FILE",
                        help="rig profile that reads every input: a shipped one ("
                             + ", ".join(shipped_profiles()) + ") or a YAML file; without "
                             "it, aircap-profile.yaml in a log's folder (or above) is used")


def profile_from_args(args: argparse.Namespace, prog: str):
    """The Profile named by --profile, or None; (None, 2) after printing why it is not valid."""
    if getattr(args, "profile", None) is None:
        return None, 0
    try:
        return resolve_profile(args.profile), 0
    except ProfileError as exc:
        print(f"{prog}: error: --profile: {exc}", file=sys.stderr)
        return None, 2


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
    add_profile_argument(parser)


def run(args: argparse.Namespace) -> int:
    missing = [p for p in args.paths if not os.path.exists(p)]
    if missing:  # a mistyped path: could not run (2), rather than one rejected row (1)
        print(f"aircap ingest: error: no such file or folder: {', '.join(missing)}",
              file=sys.stderr)
        return 2
    profile, status = profile_from_args(args, "aircap ingest")
    if status:
        return status
    summary = ingest(args.paths, args.out, load_params(args.params), cache_dir=args.cache,
                     profile=profile)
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
