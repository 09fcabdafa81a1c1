"""Benchmark: "N runs already analysed + 1 new" for the nightly job, end to end (issue 8).

In scratch clones of this repository (the venv's bin first on PATH):
  1. drop `--batches` x the emulated set (other start days, new run ids) and run night 1;
  2. drop one new log and run night 2 (the night that should cost ~ one run);
  3. in a clone without raw/emulated, drop only that log: the single-run night.
Prints the wall times and the ratio night 2 / single (target: at most 2x).

    .venv/bin/python bench/bench_night_incremental.py [--batches 6] [--workdir /tmp/nightinc]
"""
from __future__ import annotations

import argparse
import copy
import os
import shutil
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


def night(project: Path, drop: Path, name: str) -> float:
    env = {**os.environ, "PATH": f"{ROOT / '.venv' / 'bin'}:{os.environ['PATH']}"}
    t0 = time.perf_counter()
    res = subprocess.run([str(ROOT / ".venv" / "bin" / "aircap"), "nightly", "--drop", str(drop),
                          "--night", name, "--set", "nightly.min_age_minutes=0"],
                         cwd=project, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    last = [l for l in res.stdout.splitlines() + res.stderr.splitlines() if "night " in l]
    print(f"  {project.name} {name}: exit {res.returncode}, {dt:.1f} s; {last[-1] if last else ''}")
    if res.returncode not in (0, 1):
        print(res.stderr[-2000:], file=sys.stderr)
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/nightinc"))
    args = ap.parse_args()
    w = args.workdir
    shutil.rmtree(w, ignore_errors=True)
    w.mkdir(parents=True)
    params = load_params(ROOT / "params.yaml")
    many, one, single = w / "many", w / "one", w / "single"
    for d in (many, one, single):
        d.mkdir()
    n = 0
    for b in range(args.batches):
        for name, data in logs_for_day(params, 1 + b):
            (many / name).write_bytes(data)
            n += 1
    step5 = [dict(params["emulate"]["runs"][3])]  # the 5 bar step sweep, one file of it
    name, data = logs_for_day(params, 28, step5)[4]
    (one / name).write_bytes(data)
    shutil.copy(one / name, single / name)
    big, small = w / "project_many", w / "project_single"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(big)], check=True)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(small)], check=True)
    shutil.rmtree(small / "raw" / "emulated")
    print(f"{n} logs dropped for night 1 (plus the {len(list((ROOT / 'raw/emulated').iterdir()))} "
          f"shipped ones and the simulator's runs)")
    t1 = night(big, many, "2026-12-20")
    t2 = night(big, one, "2026-12-21")
    ts = night(small, single, "2026-12-21")
    print(f"night 1: {t1:.1f} s; one new log: {t2:.1f} s; single-run project: {ts:.1f} s; "
          f"ratio {t2 / ts:.2f}x (target <= 2x)")


if __name__ == "__main__":
    main()
