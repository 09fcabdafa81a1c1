"""Benchmark: "N runs already analysed + 1 new" for the nightly job, end to end (issue 8).

In scratch clones of this repository (the venv's bin first on PATH):
  1. drop `--batches` x the emulated set (other start days, new run ids) and run night 1;
  2. drop one new log and run the next night (the night that should cost ~ one run);
  3. in a fresh clone without raw/emulated, drop only that log: the single-run night;
  2 and 3 are repeated `--repeat` times (another new log each time).
Prints the wall times, medians, the report stage's own time, and the ratio one-new-log night /
single-run night, with and without the report stages (target: at most 2x plus the report's
fixed cost).

    .venv/bin/python bench/bench_night_incremental.py [--batches 6] [--repeat 3] [--workdir /tmp/nightinc]
"""
from __future__ import annotations

import argparse
import copy
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from pipeline.params import load_params
from pipeline.stages.emulate import emulated_logs

ROOT = Path(__file__).resolve().parents[1]


def logs_for_day(params: dict, day: int, runs=None) -> list[tuple[str, bytes]]:
    p = copy.deepcopy(params)
    p["emulate"]["started_at"] = f"2026-11-{day:02d}T03:00:00+01:00"
    p["emulate"]["runs"] = [r for r in p["emulate"]["runs"] if not r.get("damage")] \
        if runs is None else runs
    return emulated_logs(p)


def drop_folder(folder: Path, logs: list[tuple[str, bytes]]) -> Path:
    """A new drop folder holding `logs` ((file name, bytes) pairs)."""
    folder.mkdir()
    for name, data in logs:
        (folder / name).write_bytes(data)
    return folder


def night(project: Path, drop: Path, name: str) -> tuple[float, float]:
    """Run one night; return (wall seconds, seconds of the report stage from its log line)."""
    # the clone's own code, not the (editable) checkout's working tree, which may change
    env = {**os.environ, "PATH": f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}",
           "PYTHONPATH": str(project)}
    t0 = time.perf_counter()
    res = subprocess.run([str(ROOT / ".venv" / "bin" / "aircap"), "nightly", "--drop", str(drop),
                          "--night", name, "--set", "nightly.min_age_minutes=0"],
                         cwd=project, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    out = res.stdout.splitlines() + res.stderr.splitlines()
    last = [l for l in out if "night " in l]
    report_s = math.nan
    logs = sorted((project / "processed" / "history" / "logs").glob(f"{name}-*-dvc.log"))
    if logs:
        for line in logs[-1].read_text(errors="replace").splitlines():
            m = re.match(r"aircap report: .* in ([0-9.]+) s;", line)
            if m:
                report_s = float(m.group(1))
    print(f"  {project.name} {name}: exit {res.returncode}, {dt:.1f} s (report stage "
          f"{report_s:.1f} s); {last[-1] if last else ''}", flush=True)
    if res.returncode not in (0, 1):
        print(res.stderr[-2000:], file=sys.stderr)
    return dt, report_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=3,
                    help="new-log nights and single-run projects to time (medians)")
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/nightinc"))
    args = ap.parse_args()
    w = args.workdir
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir(parents=True)
    params = load_params(ROOT / "params.yaml")
    first = [log for b in range(args.batches) for log in logs_for_day(params, 1 + b)]
    many, n = drop_folder(w / "many", first), len(first)
    step5 = [dict(params["emulate"]["runs"][3])]  # the 5 bar step sweep: one new file a night
    new_logs = logs_for_day(params, 28, step5)
    big = w / "project_many"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(big)], check=True)
    print(f"{n} logs dropped for night 1 (plus the {len(list((ROOT / 'raw/emulated').iterdir()))} "
          f"shipped ones and the simulator's runs)", flush=True)
    t1, _ = night(big, many, "2026-12-20")
    inc, inc_rep, single, single_rep = [], [], [], []
    for k in range(args.repeat):
        log = new_logs[(4 + k) % len(new_logs)]
        t, r = night(big, drop_folder(w / f"one{k}", [log]), f"2026-12-{21 + k}")
        inc.append(t)
        inc_rep.append(r)
        # the same log alone in a fresh project (no raw/emulated): the single-run night
        small = w / f"project_single{k}"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(small)], check=True)
        shutil.rmtree(small / "raw" / "emulated")
        t, r = night(small, drop_folder(w / f"single{k}", [log]), f"2026-12-{21 + k}")
        single.append(t)
        single_rep.append(r)
        shutil.rmtree(small)
    mi, ms = statistics.median(inc), statistics.median(single)
    ri, rs = statistics.median(inc_rep), statistics.median(single_rep)
    print(f"night 1 ({n} + shipped logs): {t1:.1f} s")
    print(f"one new log, {args.repeat} nights: median {mi:.1f} s (report stage {ri:.1f} s); "
          f"single-run project: median {ms:.1f} s (report stage {rs:.1f} s)")
    print(f"ratio {mi / ms:.2f}x; without the report stages {(mi - ri) / (ms - rs):.2f}x "
          f"(target: at most 2x plus the report's fixed cost)")


if __name__ == "__main__":
    main()
