"""`aircap report` alone, an old commit against HEAD, alternating in one session (issue 29.3).

    .venv/bin/python bench/bench_report.py [--base COMMIT] [--runs 5] [--processed DIR] [--warm]
    .venv/bin/python bench/bench_report.py --exp DIR6 [--processed DIR] ...   (the exp-run case)

Both commits are cloned (``git clone --shared``, nothing of this repository changes) into a
temporary folder and run with this worktree's .venv as ``python -m pipeline report`` with the
report stage's arguments from dvc.yaml (the processed tables of DIR, default processed/, so
both read the same inputs: build them first with ``dvc repro trends`` or the stages by hand);
each commit's own params.yaml and reference. Every run writes HTML and PDF to a fresh folder
and, unless --warm, gets an empty --cache (the "without its cache" case); old and new
alternate, so both see the same load. --warm: nothing changed since the run that filled the
cache. --exp DIR6: the "exp run" case (`dvc exp run -S fit.knee.rise_fraction=0.06`): DIR6
is a processed/ whose fit, validation and trends were made again with the changed parameter
(the stages dvc reruns before the report); each commit's cache is filled once by a run on
--processed (untimed, the report before the change) and every timed run starts from a copy
of it and reports DIR6. Prints per run the wall time, the CPU time of the
process tree (user + sys of the stage and its workers) and the load average, then the medians
and their ratio. Nothing here is in the test suite: a run takes tens of seconds.
"""
from __future__ import annotations

import argparse
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent


def stage_args(processed: Path, out: Path, cache: Path) -> list[str]:
    """The report stage's command of dvc.yaml with its paths made absolute (inputs under
    `processed`, outputs under `out`, the figure cache `cache`)."""
    cmd = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["report"]["cmd"]
    argv = shlex.split(cmd)
    if argv[:2] != ["aircap", "report"]:
        raise SystemExit(f"dvc.yaml's report cmd does not start with 'aircap report': {cmd}")
    out_args, it = [], iter(argv[2:])
    for a in it:
        if a in ("--ingest", "--kinematics", "--fit", "--validation", "--trends"):
            out_args += [a, str(processed / Path(next(it)).name)]
        elif a in ("--html", "--pdf"):
            out_args += [a, str(out / Path(next(it)).name)]
        elif a == "--cache":
            next(it)
            out_args += [a, str(cache)]
        else:
            out_args.append(a)
    return ["report", *out_args]


def checkout(commit: str, where: Path) -> Path:
    # a name (main, HEAD) is resolved here: the clone has no branch of that name
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify",
                             f"{commit}^{{commit}}"], capture_output=True, text=True,
                            check=True).stdout.strip()
    subprocess.run(["git", "clone", "-q", "--shared", "--no-checkout", str(REPO), str(where)],
                   check=True)
    subprocess.run(["git", "-C", str(where), "checkout", "-q", "--detach", commit], check=True)
    return where


def one_run(code: Path, processed: Path, tmp: Path, warm_cache: Path | None,
            seed: Path | None = None) -> dict:
    """One `aircap report` of `code`: its outputs and cache at the same paths every run (as
    dvc's stage has them: the paths are in the report's provenance, so in its bytes), the
    outputs removed first; the cache emptied (cold), kept (`warm_cache`) or a copy of
    `seed` (the exp-run case)."""
    out = tmp / f"out-{code.name}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    cache = warm_cache or tmp / f"cache-run-{code.name}"
    if warm_cache is None:
        shutil.rmtree(cache, ignore_errors=True)
        if seed is not None:                 # the exp-run case: the cache before the change
            shutil.copytree(seed, cache)
    argv = [sys.executable, "-m", "pipeline", *stage_args(processed, out, cache)]
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=code, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{code}: exit {proc.returncode}\n{proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall": wall, "cpu": cpu, "load": load, "pdf_bytes": (out / "report.pdf").stat().st_size}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="main", help="the old commit (default: %(default)s)")
    ap.add_argument("--head", default="HEAD", help="the new commit (default: %(default)s)")
    ap.add_argument("--runs", type=int, default=5, help="runs of each (default: %(default)s)")
    ap.add_argument("--processed", type=Path, default=REPO / "processed")
    ap.add_argument("--warm", action="store_true",
                    help="keep one figure cache per commit across its runs (first run fills it)")
    ap.add_argument("--exp", type=Path, metavar="DIR6",
                    help="the exp-run case: a processed/ with fit, validation and trends "
                         "made again with the changed parameter")
    args = ap.parse_args()
    processed = args.processed.resolve()
    exp = args.exp.resolve() if args.exp else None
    if not (processed / "ingest").is_dir():
        raise SystemExit(f"{processed}/ingest is missing: build the processed tables first")
    with tempfile.TemporaryDirectory(prefix="bench-report-") as t:
        tmp = Path(t)
        codes = {"old": checkout(args.base, tmp / "old"), "new": checkout(args.head, tmp / "new")}
        names = {k: subprocess.run(["git", "-C", str(v), "rev-parse", "--short", "HEAD"],
                                   capture_output=True, text=True, check=True).stdout.strip()
                 for k, v in codes.items()}
        warm = {k: (tmp / f"cache-{k}" if args.warm or exp else None) for k in codes}
        if args.warm or exp:
            for k in codes:
                one_run(codes[k], processed, tmp, warm[k])        # fills the cache, not counted
        seeds = {k: (tmp / f"seed-{k}" if exp else None) for k in codes}
        if exp:
            for k in codes:
                warm[k].rename(seeds[k])
        if exp:
            warm = {k: None for k in codes}        # each timed run: a copy of the seed
        res = {"old": [], "new": []}
        for i in range(args.runs):
            for k in ("old", "new") if i % 2 == 0 else ("new", "old"):
                r = one_run(codes[k], exp or processed, tmp, warm[k], seeds[k])
                res[k].append(r)
                print(f"run {i + 1} {k:3s} {names[k]}: {r['wall']:6.1f} s wall, {r['cpu']:6.1f} s "
                      f"CPU, load {r['load']:.1f}, PDF {r['pdf_bytes'] / 1e6:.2f} MB", flush=True)
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("wall", "cpu", "load")}
           for k, v in res.items()}
    case = ("exp run (cache of the report before the change)" if exp else
            "warm cache, nothing changed" if args.warm else "cold: empty cache")
    print(f"\naircap report ({case}), medians of "
          f"{args.runs}, load {min(r['load'] for v in res.values() for r in v):.1f}-"
          f"{max(r['load'] for v in res.values() for r in v):.1f}:")
    for k in ("old", "new"):
        print(f"  {k} {names[k]}: {med[k]['wall']:.1f} s wall, {med[k]['cpu']:.1f} s CPU")
    print(f"  ratio old / new: {med['old']['wall'] / med['new']['wall']:.2f}x wall, "
          f"{med['old']['cpu'] / med['new']['cpu']:.2f}x CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
