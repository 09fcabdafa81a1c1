"""`python -m bench` (`make bench`): every benchmark of bench/, in its quick form.

    .venv/bin/python -m bench [--full] [--only NAME ...] [--list]

Each benchmark runs in its own process (bench/<name>.py with the arguments below) so that one
does not warm the caches or the memory of the next; their output is printed as it comes. The
quick forms take a few minutes in all on 2 cores and show that the benchmarks still run;
numbers worth quoting come from `--full` (each script's own defaults, much longer) or from the
scripts run by hand with more repeats (see each script's docstring). Exit status 1 if any
benchmark failed, naming it.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# name -> arguments of the quick form (small inputs, one repeat)
QUICK: dict[str, list[str]] = {
    "bench_simulate": ["--repeats", "1", "--baseline-repeats", "1"],
    "bench_velocity": ["--repeats", "5", "--samples", "100000"],
    "bench_fit": ["--runs", "20", "--repeats", "1"],
    "bench_knee": ["--base", "HEAD", "--rounds", "1", "--calls", "2"],
    "bench_knee_batch": ["--rounds", "1", "--curves", "4", "--draws", "20"],
    "bench_ingest": ["--minutes", "1", "--repeat", "1"],
    "bench_nightly": ["--files", "4", "--hours", "0.01", "--repeat", "1", "--no-baseline"],
    # whole pipelines in scratch clones: 5 min even with one batch here; with --full or --only
    "bench_night_incremental": ["--batches", "1", "--repeat", "1", "--workdir", "{tmp}"],
    # three codes (286c700, the previous main, HEAD) in scratch clones: nights of 1 and 2
    # tiny logs and a dvc exp run each, about 10 min here; with --full or --only
    "bench_night_cost": ["--quick"],
    "compare_differentiators": ["--quick"],
    "bench_scaling": ["--files", "1", "--hours", "0.02", "--repeat", "1"],
    # seeded coverage trials (minutes to tens of minutes): with --full or --only; the quick
    # form only shows they run (two trials, no target)
    "bench_calibration_coverage": ["--trials", "2", "--target", "0"],
    "trials_predicted_cre": ["--trials", "2", "--target", "0"],
    "trials_fit": ["--step-trials", "5", "--sweeps", "5"],
    # the mutation run: one mutant of one module, to show it runs (full: tens of minutes)
    "mutate": ["--module", "pipeline/analysis/airbalance.py", "--max-per-module", "1",
               "--jobs", "1", "--target", "0"],
}

# not here: the benchmarks that need a project's processed/ or a second commit's clone made by
# hand (bench_exp_stages, bench_report, bench_marginal, bench_stage_night), the BLAS check
# (check_blas: child processes under other BLAS kernels), the kill loop (kill_loop), the
# velocity's bit comparison (velocity_bits: --save/--compare files) and the long seeded trials
# (trials_knee_curve, trials_tau_c): each script's docstring says how to run it
SLOW = {"bench_night_incremental", "bench_calibration_coverage", "trials_predicted_cre",
        "trials_fit", "bench_night_cost"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", action="store_true", help="each script with its own defaults")
    ap.add_argument("--only", nargs="*", default=None, choices=sorted(QUICK), metavar="NAME")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = ap.parse_args(argv)
    if args.list:
        for name, quick in QUICK.items():
            print(f"{name}: bench/{name}.py {' '.join(quick)}")
        return 0
    failed = []
    with tempfile.TemporaryDirectory(prefix="aircap-bench-") as tmp:
        for name, quick in QUICK.items():
            if args.only is not None and name not in args.only:
                continue
            if args.only is None and not args.full and name in SLOW:
                print(f"== {name}: skipped in the quick form (--only {name} or --full)")
                continue
            extra = [] if args.full else [a.replace("{tmp}", str(Path(tmp) / name))
                                          for a in quick]
            cmd = [sys.executable, str(HERE / f"{name}.py"), *extra]
            print(f"== {name}: {' '.join(cmd[1:])}  (load {os.getloadavg()[0]:.2f})", flush=True)
            t0 = time.perf_counter()
            rc = subprocess.run(cmd, cwd=HERE.parent).returncode
            print(f"== {name}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
            if rc != 0:
                failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
