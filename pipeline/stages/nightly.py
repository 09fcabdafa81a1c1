"""aircap nightly --drop DIR: the scheduled job. Takes new logs from the drop folder into
raw/nightly/<night>/, runs the pipeline with `dvc repro`, and writes reports/nightly.json and
the trends per rig (processed/history/trends.csv) with drift alarms.

A log still being written (modified within nightly.min_age_minutes, or an MCAP without its
footer) waits for the next night. Only one job runs at a time (lock file); interrupting it
anywhere (SIGTERM, kill -9) leaves no partial file under processed/ or reports/, and the next
job produces the same results. Operations (systemd timer, cron, recovery): docs/nightly.md.

`aircap nightly --trends-only --out DIR` only recomputes DIR/trends.csv from processed/ (no
lock, no intake, no dvc): the command for a DVC `trends` stage, so that the report, which runs
inside `dvc repro`, shows tonight's trends.

Exit status: 0 every file analysed; 1 some files rejected or only partly recovered;
2 the job could not run (lock held by another job, bad parameters, drop folder missing,
unreadable drop files, disk full, dvc repro failed).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pipeline import executor
from pipeline.nightly.job import (EXIT_FAILED, compute_trends, read_tables, run_night,
                                  write_trends)
from pipeline.nightly.params import nightly_params
from pipeline.nightly.progress import Progress, printable
from pipeline.params import apply_overrides, load_params

__all__ = ["add_arguments", "run", "run_night"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--drop", metavar="DIR",
                        help="drop folder the rigs' logs land in (required unless --trends-only)")
    parser.add_argument("--trends-only", action="store_true",
                        help="only write OUT/trends.csv from processed/ (for a DVC stage)")
    parser.add_argument("--out", metavar="DIR", help="with --trends-only: output folder")
    parser.add_argument("--knee-cache", metavar="DIR",
                        help="with --trends-only: knee curves kept here by their inputs, "
                             "shared with fit and validate (pipeline.cache.curves)")
    parser.add_argument("--project", default=".", metavar="DIR",
                        help="project folder holding dvc.yaml and params.yaml (default: .)")
    parser.add_argument("--params", default=None, metavar="FILE",
                        help="parameters file (default: PROJECT/params.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a parameter, e.g. nightly.min_age_minutes=0")
    parser.add_argument("--night", default=None, metavar="YYYY-MM-DD",
                        help="label of the night (default: from the clock and "
                             "nightly.night_rollover_hour)")
    parser.add_argument("--no-dvc", action="store_true",
                        help="intake and summary only; do not run dvc repro")
    parser.add_argument("--progress", choices=("auto", "bars", "lines"), default="auto",
                        help="bars on a terminal, log lines otherwise (default: auto)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="where the stages that dvc repro runs do their per-run work: "
                             "processes, local-cluster or a dask scheduler tcp://HOST:8786 "
                             "(default: parallel.scheduler of params.yaml; docs/nightly.md)")


def _trends_only(project: Path, params: dict, out: str | None,
                 knee_cache: str | None = None) -> int:
    if not out:
        print("aircap nightly: error: --trends-only needs --out DIR", file=sys.stderr)
        return EXIT_FAILED
    np_ = nightly_params(params)
    memo = None
    if knee_cache:
        from pipeline.cache.curves import knee_memo
        memo = knee_memo(knee_cache)
    trends = compute_trends(read_tables(project, np_), params, np_, memo)
    write_trends(Path(out) / "trends.csv", trends)
    print(f"aircap nightly: {len(trends)} trend row(s), {int(trends['alarm'].sum())} alarm(s) "
          f"-> {Path(out) / 'trends.csv'}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    project = Path(args.project)
    params_path = Path(args.params) if args.params else project / "params.yaml"
    params = apply_overrides(load_params(params_path), args.set)
    if args.trends_only:
        return _trends_only(project, params, args.out, args.knee_cache)
    if not args.drop:
        print("aircap nightly: error: --drop DIR is required", file=sys.stderr)
        return EXIT_FAILED
    if args.scheduler:
        # for the stage commands dvc repro starts (pipeline.executor reads it): not a change
        # of params.yaml, so dvc re-runs nothing for it, as the outputs are the same anyway
        os.environ[executor.SCHEDULER_ENV] = executor.check_scheduler(args.scheduler,
                                                                      "--scheduler")
    bars = {"auto": None, "bars": True, "lines": False}[args.progress]
    progress = Progress(sys.stderr, bars=bars)
    result = run_night(project, Path(args.drop), params, night=args.night,
                       progress=progress, run_dvc=not args.no_dvc)
    s = result.summary
    if s is not None and s.get("counts"):
        c = s["counts"]
        print(f"aircap nightly: night {s['night']}: {c['taken_in']} taken in, {c['new']} new, "
              f"{c['analysed']} analysed, {c['recovered']} recovered, {c['rejected']} "
              f"rejected, {c['waiting']} waiting; {c['alarms']} drift alarm(s); "
              f"{s.get('seconds', 0):.1f} s -> {result.paths.get('summary', '')}",
              file=sys.stderr)
        for a in s.get("alarms", []):
            print(f"  ALARM {printable(a['source'])}/{printable(a['rig_id'])} {a['quantity']} "
                  f"{printable(a['condition'])}: "
                  f"{a['value']:.4g} vs baseline {a['baseline']:.4g} "
                  f"({a['drift_rel']:+.1%}, limit {a['limit_rel']:.0%})", file=sys.stderr)
    stream = sys.stderr
    prefix = "aircap nightly: error: " if result.exit_status == EXIT_FAILED else \
        "aircap nightly: "
    # a message may quote file names and dvc's output: each line printed without controls
    print(prefix + "\n".join(printable(line) for line in result.message.split("\n")),
          file=stream)
    return result.exit_status
