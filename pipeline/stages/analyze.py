"""aircap analyze PATH... --out DIR: ingest, kinematics and fits on any files or folders of logs,
outside DVC (the DVC stages call the same code).

Writes into DIR: inventory.csv and runs/ (as `aircap ingest`), strokes.csv and the other
kinematics tables (as `aircap kinematics DIR`), steps.csv and knee.csv (as `aircap fit DIR`).
Exit status: 0 all good; 1 some files rejected or partly recovered, or some step runs excluded
from the knee; 2 could not run (bad parameters, no input files, a stage missing or failing).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.params import add_params_argument, apply_overrides, load_params

EXIT_OK, EXIT_PARTIAL, EXIT_FAILED = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("paths", nargs="+", metavar="PATH", help="log files or folders")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_params_argument(parser, "ingest, kinematics, fit, parallel")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="ingest's content-hash cache folder (unchanged files are not re-read)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter of any block, e.g. fit.knee.confidence=0.9")
    from pipeline.stages.ingest import add_profile_argument
    add_profile_argument(parser)


def _kinematics(out_dir: Path, params_path: str | None, overrides: list[str]) -> int:
    """Run the kinematics stage on the ingest output in out_dir through its own interface,
    as `aircap kinematics DIR --out DIR --params FILE --set ...` (it writes its own tables)."""
    from pipeline.stages import kinematics

    parser = argparse.ArgumentParser(prog="aircap kinematics")
    kinematics.add_arguments(parser)
    argv = [str(out_dir), "--out", str(out_dir)]
    argv += ["--params", str(params_path)] if params_path is not None else []
    argv += [x for o in overrides for x in ("--set", o)]
    return int(kinematics.run(parser.parse_args(argv)))


def run(args: argparse.Namespace) -> int:
    from pipeline.stages.fit import fit_ingest_dir, fit_params, write_tables
    from pipeline.stages.ingest import IngestParams, ingest, profile_from_args
    from pipeline.stages.kinematics import kinematics_params
    from pipeline.params import block, build

    params = apply_overrides(load_params(args.params), args.set)
    # every block is checked before any work is done
    build(IngestParams, block(params, "ingest"), "ingest")
    kinematics_params(params)
    fp = fit_params(params)
    profile, status = profile_from_args(args, "aircap analyze")
    if status:
        return EXIT_FAILED
    out = Path(args.out)
    summary = ingest(args.paths, out, params, cache_dir=args.cache, profile=profile)
    if summary.inventory.empty:
        print(f"aircap analyze: error: no .mcap or .csv files under {' '.join(args.paths)}",
              file=sys.stderr)
        return EXIT_FAILED
    c = summary.counts
    print(f"aircap analyze: ingest: {len(summary.inventory)} file(s): {c['ok']} ok, "
          f"{c['recovered']} recovered, {c['rejected']} rejected", file=sys.stderr)
    for row in summary.inventory[summary.inventory["status"] != "ok"].itertuples():
        print(f"  {row.status}: {row.file}: {row.reason}", file=sys.stderr)
    status = summary.exit_status
    status = max(status, _kinematics(out, args.params, args.set))
    steps, knee, n_problems = fit_ingest_dir(out, fp)
    write_tables(out, steps, knee)
    roles = steps["knee_role"] if "knee_role" in steps.columns else steps["status"]
    n_meas = int((roles == "measured").sum())
    n_cens = int((roles == "censored").sum())
    print(f"aircap analyze: fit: {len(steps)} step run(s), {len(steps) - n_problems} ok, "
          f"{n_meas} measured + {n_cens} censored in the knee curves; "
          f"{int((knee['status'] == 'ok').sum())} of {len(knee)} curve(s) with a knee -> {out}",
          file=sys.stderr)
    return max(status, EXIT_PARTIAL if n_problems else EXIT_OK)
